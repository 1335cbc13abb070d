"""``make bench``: the filter's five benchmark workloads (issue 22), into benchmarks/results.md.

Two engines give bit-identical results: *compiled* = :func:`fastslam_lite.slam.filter.run_batch`
(each group of runs through every observation step in one call of the numba kernel
:func:`fastslam_lite.slam.kernel.run_group`) and *numpy* = :func:`fastslam_lite.slam.oracle.run_batch`
(the vectorised-numpy filter, the test oracle; thesis variants and known association only).  The
rows of the table:

1. **one run**: environment 5, 25 landmarks, ``original``, seed 0, N = 100, 3 laps; µs per
   particle-step (particle-steps = N x the control steps filtered) on both engines, their ratio.
2. **one configuration**: environment 5, 50 landmarks, p = 0.25, the four thesis variants x 10
   seeds in one batch (one ``run_configuration`` call), N = 100, 3 laps; seconds on both engines.
3. **whole process**: ``fastslam-lite run --map MAP --seeds 10 --variants
   original-nomiss,original,counter,ellipse`` (the compiled filter, the parquet file and the printed
   summary) against a ``python -c`` process that runs the same configuration with
   ``run_configuration(config, engine=oracle.run_batch)``; wall seconds of each whole process (from
   start to exit, seen from here).  MAP: environment 5's waypoints and 45 of its 75 landmarks
   (every 75/45-th, :func:`map_45`), written into a temporary folder.  A third job, the same
   command on one run of N = 1 particle over 2 laps, measures a process's fixed cost (interpreter,
   imports, numba loading the kernels, writing the file): no filter makes the ratio smaller than it.
4. **memory**: peak RSS (``ru_maxrss``) of a fresh process that runs one run of N = 10,000
   particles x 75 landmarks (environment 5, ``original``, seed 0, 3 laps) on the compiled engine.
5. **association**: the cost per particle-step of ``association="unknown"`` over ``"known"``,
   environment 5, 50 landmarks, p = 0, ``original``, 3 seeds in one batch, N = 100, 3 laps, in this
   one process (compiled engine only: the oracle has no unknown association).

How it measures: rows 1, 2 and 5 run in this process, after :func:`fastslam_lite.slam.filter.warm_up`
(loads the kernels from numba's cache) and one untimed run of every timed job (first calls,
cached true path); then ``repeats`` rounds that run each job of the row once in turn (ABAB...), so
that a burst of load from other processes hits both.  Their time is the filter's own,
``df.attrs["seconds"]`` (the engine calls of ``run_configuration``).  Row 3 times whole child
processes the same way (one untimed round first), row 4 runs one child.  Every figure in the table is
the **minimum** over the repeats (other processes only ever add time; the median and maximum are in
the detail table), and a ratio is the ratio of the minima.  Rows 1-3 also check that both engines
gave the same numbers.  Every random draw comes from the configurations' seeds.

    .venv/bin/python benchmarks/bench.py             # a few minutes; writes the bench section
    .venv/bin/python benchmarks/bench.py --quick     # tiny cases in seconds; printed, nothing written
                                                     # (rows 3 and 4 in threads beside the others)
    .venv/bin/python benchmarks/bench.py --quick --json rows.json   # and the rows as JSON

Child processes import the package beside this script (``_common.child_env``), and so does this
script: the header names the folder it was imported from.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE), str(HERE.parent)]  # _common, and the package beside this script

import _common as C  # noqa: E402
import numpy as np  # noqa: E402

from fastslam_lite.experiment.config import VARIANTS, ExperimentConfig, estimate_memory  # noqa: E402
from fastslam_lite.experiment.run import run_configuration  # noqa: E402
from fastslam_lite.model.environments import make_world  # noqa: E402
from fastslam_lite.model.world import World  # noqa: E402
from fastslam_lite.slam import filter as compiled  # noqa: E402
from fastslam_lite.slam import oracle  # noqa: E402

ENGINES = {"compiled": compiled.run_batch, "numpy": oracle.run_batch}
TARGET_RUN_US = 0.06
TARGET_CONFIGURATION_S = 1.2
TARGET_PROCESS_RATIO = 0.2
TARGET_RSS_GIB = 1.0
#: How the section of a smoke run says that rows 3 and 4 ran beside the others.
SIDE_BY_SIDE = " (in a smoke run, rows 3 and 4 run in threads beside the others)"
#: Numeric columns of a run table whose bytes the whole-process row compares between the engines.
DIGEST_COLUMNS = ("x_est", "y_est", "heading_est", "x_mean", "y_mean", "map_size", "map_rmse", "neff", "gospa")
#: The numpy process of row 3: runs the configuration (JSON in argv[1]) on the oracle and prints the
#: digest of :data:`DIGEST_COLUMNS` (the same bytes as :func:`digest`).
NUMPY_PROCESS = f"""
import hashlib, json, sys
from fastslam_lite.experiment.config import ExperimentConfig
from fastslam_lite.experiment.run import run_configuration
from fastslam_lite.slam import oracle
df = run_configuration(ExperimentConfig(**json.loads(sys.argv[1])), engine=oracle.run_batch)
print(hashlib.sha256(df[{list(DIGEST_COLUMNS)!r}].to_numpy().tobytes()).hexdigest())
"""


@dataclasses.dataclass(frozen=True)
class Sizes:
    """The cases' sizes: the benchmark's own (:data:`FULL`) or a smoke run's (:data:`QUICK`).

    ``*_particles``, ``*_landmarks``, ``*_seeds``, ``*_laps`` size each row's configuration;
    ``*_repeats`` is its number of timed rounds; ``warm`` runs every timed job once, untimed, first.
    """

    run_particles: int = 100
    run_laps: int = 3
    run_repeats: int = 7
    configuration_particles: int = 100
    configuration_seeds: int = 10
    configuration_laps: int = 3
    configuration_repeats: int = 3
    process_particles: int = 100
    process_seeds: int = 10
    process_variants: tuple = VARIANTS
    process_laps: int = 3
    process_repeats: int = 3
    memory_particles: int = 10_000
    memory_landmarks: int = 75
    memory_laps: int = 3
    association_particles: int = 100
    association_seeds: int = 3
    association_laps: int = 3
    association_repeats: int = 7
    warm: bool = True


FULL = Sizes()
QUICK = Sizes(run_particles=20, run_laps=2, run_repeats=1, configuration_particles=10, configuration_seeds=2,
              configuration_laps=2, configuration_repeats=1, process_particles=10, process_seeds=1,
              process_variants=("original", "counter"), process_laps=2, process_repeats=1, memory_particles=300,
              memory_landmarks=25, memory_laps=2, association_particles=20, association_seeds=1,
              association_laps=2, association_repeats=1, warm=False)


# --------------------------------------------------------------------------- measuring


def interleave(jobs: dict, repeats: int, warm: bool):
    """Time ``jobs`` in rounds.

    Parameters
    ----------
    jobs : dict of name -> callable
        Each returns ``(seconds, payload)``.
    repeats : int
        Timed rounds; each runs every job once, in the dict's order.
    warm : bool
        Run every job once, untimed, first.

    Returns
    -------
    times : dict of name -> list of float
        The seconds of each job, one per round.
    payloads : dict of name -> object
        The first payload of each job.
    """
    payloads = {name: job()[1] for name, job in jobs.items()} if warm else {}
    times = {name: [] for name in jobs}
    for _ in range(repeats):
        for name, job in jobs.items():
            seconds, payload = job()
            times[name].append(seconds)
            payloads.setdefault(name, payload)
        C.sample_load()
    return times, payloads


def filter_job(config: ExperimentConfig, engine: str):
    """A job of :func:`interleave`: ``run_configuration`` on ``engine``; the filter's seconds and the table."""
    def job():
        df = run_configuration(config, engine=ENGINES[engine])
        return df.attrs["seconds"], df
    return job


def process_job(cmd: list, cwd: Path):
    """A job of :func:`interleave`: the child process ``cmd``; its wall seconds and its stdout."""
    def job():
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=cwd, env=C.child_env(), capture_output=True, text=True)
        seconds = time.perf_counter() - t0
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(map(str, cmd[:3]))} ... failed (exit {proc.returncode}):\n"
                               f"{proc.stderr[-3000:]}")
        return seconds, proc.stdout
    return job


def digest(df) -> str:
    """SHA-256 of the bytes of :data:`DIGEST_COLUMNS` of a run table."""
    return hashlib.sha256(df[list(DIGEST_COLUMNS)].to_numpy().tobytes()).hexdigest()


def spread(label: str, what: str, runs: int, values: list, unit: str, scale: float = 1.0) -> dict:
    """A row of the detail table: min, median and max of ``values`` times ``scale``."""
    v = [x * scale for x in values]
    return {"row": label, "timed": what, "runs": runs, "repeats": len(v), "min": min(v),
            "median": statistics.median(v), "max": max(v), "unit": unit}


def control_steps(df) -> int:
    """Control steps the filter ran through: those up to the last observation step."""
    return int(df["step"].max())


# --------------------------------------------------------------------------- the rows


def row_run(s: Sizes) -> dict:
    """Row 1: one run on both engines, µs per particle-step."""
    config = ExperimentConfig(environment="5", landmarks=25, variants=("original",), seeds=1,
                              particles=s.run_particles, laps=s.run_laps)
    times, dfs = interleave({e: filter_job(config, e) for e in ENGINES}, s.run_repeats, s.warm)
    steps = control_steps(dfs["compiled"])
    per = 1e6 / (s.run_particles * steps)
    us = {e: min(t) * per for e, t in times.items()}
    return {
        "key": "run",
        "workload": f"one run: env 5, N = {s.run_particles} x 25 landmarks, `original`, seed 0, {s.run_laps} laps "
                    f"({steps:,} control steps)",
        "values": {"compiled_us": us["compiled"], "numpy_us": us["numpy"], "ratio": us["compiled"] / us["numpy"]},
        "measured": f"compiled **{us['compiled']:.3f} µs**, numpy {us['numpy']:.3f} µs per particle-step; "
                    f"compiled / numpy {us['compiled'] / us['numpy']:.3f}",
        "target": f"compiled ≤ {TARGET_RUN_US} µs", "met": us["compiled"] <= TARGET_RUN_US,
        "identical": dfs["compiled"].equals(dfs["numpy"]),
        "details": [spread("1", f"{e}: filter", 1, t, "µs / particle-step", per) for e, t in times.items()],
    }


def row_configuration(s: Sizes) -> dict:
    """Row 2: one configuration, four variants x the seeds in one batch, on both engines."""
    config = ExperimentConfig(environment="5", landmarks=50, miss_rate=0.25, variants=VARIANTS,
                              seeds=s.configuration_seeds, particles=s.configuration_particles,
                              laps=s.configuration_laps)
    times, dfs = interleave({e: filter_job(config, e) for e in ENGINES}, s.configuration_repeats, s.warm)
    sec = {e: min(t) for e, t in times.items()}
    return {
        "key": "configuration",
        "workload": f"one configuration: env 5, 50 landmarks, p = 0.25, {len(VARIANTS)} variants x "
                    f"{s.configuration_seeds} seeds batched, N = {s.configuration_particles}, "
                    f"{s.configuration_laps} laps",
        "values": {"compiled_s": sec["compiled"], "numpy_s": sec["numpy"], "ratio": sec["compiled"] / sec["numpy"]},
        "measured": f"compiled **{sec['compiled']:.2f} s**, numpy {sec['numpy']:.2f} s; "
                    f"compiled / numpy {sec['compiled'] / sec['numpy']:.3f}",
        "target": f"compiled ≤ {TARGET_CONFIGURATION_S} s", "met": sec["compiled"] <= TARGET_CONFIGURATION_S,
        "identical": dfs["compiled"].equals(dfs["numpy"]),
        "details": [spread("2", f"{e}: filter", len(VARIANTS) * s.configuration_seeds, t, "s")
                    for e, t in times.items()],
    }


def map_45(path: Path) -> Path:
    """Write environment 5's waypoints and 45 of its 75 landmarks (indices ``round(linspace(0, 74,
    45))``: evenly along the path, no random draw) as a ``kind,x,y`` map."""
    world = make_world("5", 75)
    keep = np.round(np.linspace(0, 74, 45)).astype(int)
    World(world.waypoints, world.landmarks[keep], name="env5-45").to_csv(path)
    return path


def row_process(s: Sizes, tmp: Path) -> dict:
    """Row 3: the whole ``fastslam-lite run`` process against a numpy process doing the same runs."""
    csv = map_45(tmp / "env5-45.csv")
    fields = {"map_path": str(csv), "seeds": s.process_seeds, "variants": list(s.process_variants),
              "particles": s.process_particles, "laps": s.process_laps}
    out = tmp / "run.parquet"
    cli = [str(C.command("fastslam-lite")), "run", "--map", str(csv), "--seeds", str(s.process_seeds),
           "--variants", ",".join(s.process_variants), "--particles", str(s.process_particles),
           "--laps", str(s.process_laps), "--out", str(out)]
    numpy_cmd = [sys.executable, "-c", NUMPY_PROCESS, json.dumps(fields)]
    # The same command on the least work it accepts: what a process costs before its filter (the
    # interpreter, the imports, numba loading the kernels, the map, writing the file).
    fixed = cli[:2] + ["--map", str(csv), "--seeds", "1", "--variants", "original", "--particles", "1",
                       "--laps", "2", "--out", str(tmp / "fixed.parquet")]
    times, stdout = interleave({"compiled": process_job(cli, tmp), "numpy": process_job(numpy_cmd, tmp),
                                "fixed": process_job(fixed, tmp)}, s.process_repeats, s.warm)
    import pandas as pd

    sec = {e: min(t) for e, t in times.items()}
    runs = s.process_seeds * len(s.process_variants)
    runs_of = {"compiled": runs, "numpy": runs, "fixed": 1}
    labels = {"compiled": "compiled: whole process", "numpy": "numpy: whole process",
              "fixed": "compiled: 1 run, N = 1, 2 laps (fixed cost)"}
    return {
        "key": "process",
        "workload": f"whole process, {s.process_seeds} seeds x {len(s.process_variants)} variants on a 45-landmark "
                    f"map (env 5), N = {s.process_particles}, {s.process_laps} laps: `fastslam-lite run` against a "
                    "numpy `python -c` process",
        "values": {"compiled_s": sec["compiled"], "numpy_s": sec["numpy"], "ratio": sec["compiled"] / sec["numpy"],
                   "fixed_s": sec["fixed"], "fixed_ratio": sec["fixed"] / sec["numpy"]},
        "measured": f"`fastslam-lite run` {sec['compiled']:.2f} s, numpy process {sec['numpy']:.2f} s; "
                    f"ratio **{sec['compiled'] / sec['numpy']:.3f}**; the same command on one run of N = 1 "
                    f"(its fixed cost) {sec['fixed']:.2f} s, {sec['fixed'] / sec['numpy']:.3f} of the numpy process",
        "target": f"ratio ≤ {TARGET_PROCESS_RATIO}", "met": sec["compiled"] / sec["numpy"] <= TARGET_PROCESS_RATIO,
        "identical": digest(pd.read_parquet(out)) == stdout["numpy"].strip().splitlines()[-1],
        "details": [spread("3", labels[e], runs_of[e], t, "s") for e, t in times.items()],
    }


def memory_child(fields: dict) -> dict:
    """Row 4's child side (``--memory JSON``): one run of ``fields`` on the compiled engine in this
    fresh process; its peak RSS, the RSS before the run (interpreter, imports, loaded kernels) and
    the filter's seconds."""
    compiled.warm_up()
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    config = ExperimentConfig(**fields)
    df = run_configuration(config)
    return {"rss_before_kib": before, "rss_peak_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
            "seconds": df.attrs["seconds"], "steps": control_steps(df),
            "estimate_bytes": estimate_memory(config, config.landmarks)}


def row_memory(s: Sizes) -> dict:
    """Row 4: peak RSS of one large run in a fresh process (this script with ``--memory``)."""
    fields = {"environment": "5", "landmarks": s.memory_landmarks, "variants": ["original"], "seeds": 1,
              "particles": s.memory_particles, "laps": s.memory_laps}
    _, stdout = process_job([sys.executable, str(Path(__file__).resolve()), "--memory", json.dumps(fields)],
                            HERE)()
    C.sample_load()
    res = json.loads(stdout.strip().splitlines()[-1])
    peak, before = res["rss_peak_kib"] / 1024, res["rss_before_kib"] / 1024
    us = res["seconds"] / (s.memory_particles * res["steps"]) * 1e6
    return {
        "key": "memory",
        "workload": f"memory: one run, N = {s.memory_particles:,} x {s.memory_landmarks} landmarks, env 5, "
                    f"`original`, seed 0, {s.memory_laps} laps, compiled, fresh process",
        "values": {"peak_rss_mib": peak, "before_run_mib": before, "run_s": res["seconds"],
                   "estimate_mib": res["estimate_bytes"] / 2**20},
        "measured": f"peak RSS **{peak:,.0f} MiB** ({before:,.0f} MiB of it before the run: interpreter, imports, "
                    f"loaded kernels; the package's estimate of the particle arrays "
                    f"{res['estimate_bytes'] / 2**20:,.0f} MiB); the run took {res['seconds']:.1f} s "
                    f"({us:.3f} µs per particle-step, one repeat)",
        "target": f"≤ {TARGET_RSS_GIB:g} GiB", "met": peak <= TARGET_RSS_GIB * 1024,
        "details": [],
    }


def row_association(s: Sizes) -> dict:
    """Row 5: unknown against known association on the compiled engine, in this process."""
    configs = {mode: ExperimentConfig(environment="5", landmarks=50, miss_rate=0.0, variants=("original",),
                                      seeds=s.association_seeds, particles=s.association_particles,
                                      laps=s.association_laps, association=mode)
               for mode in ("known", "unknown")}
    times, dfs = interleave({mode: filter_job(c, "compiled") for mode, c in configs.items()},
                            s.association_repeats, s.warm)
    steps = control_steps(dfs["known"])
    per = 1e6 / (s.association_seeds * s.association_particles * steps)
    us = {mode: min(t) * per for mode, t in times.items()}
    return {
        "key": "association",
        "workload": f"unknown vs known association: env 5, 50 landmarks, p = 0, `original`, "
                    f"{s.association_seeds} seeds batched, N = {s.association_particles}, {s.association_laps} laps, "
                    "compiled",
        "values": {"known_us": us["known"], "unknown_us": us["unknown"], "ratio": us["unknown"] / us["known"]},
        "measured": f"known {us['known']:.3f} µs, unknown {us['unknown']:.3f} µs per particle-step; "
                    f"unknown / known **{us['unknown'] / us['known']:.2f}**",
        "target": "report the ratio", "met": None,
        "details": [spread("5", f"{mode}: filter", s.association_seeds, t, "µs / particle-step", per)
                    for mode, t in times.items()],
    }


# --------------------------------------------------------------------------- the report


def report(rows: list, info: dict, sizes: Sizes, kernel_load_s: float, quick: bool) -> str:
    """The markdown of the bench section."""
    table = [{"workload": f"{i}. {r['workload']}", "measured": r["measured"], "target": r["target"],
              "met": "—" if r["met"] is None else ("**met**" if r["met"] else "**not met**")}
             for i, r in enumerate(rows, 1)]
    same = "; ".join(f"row {i}: {'yes' if r['identical'] else '**no**'}" for i, r in enumerate(rows, 1)
                     if "identical" in r)
    out = [f"## Benchmarks (`bench.py{' --quick' if quick else ''}`)\n\n", C.machine_header(info), "\n"]
    if quick:
        out.append("**A smoke run (`--quick`): tiny cases, not the benchmark.**\n\n")
    out += [
        "Every figure is the **minimum** over the repeats (median and maximum below); a ratio is that of "
        "the minima.  Rows 1, 2 and 5 time the filter alone (`df.attrs['seconds']`: the engine calls of "
        "`run_configuration`) in this process, after loading the kernels from numba's cache "
        f"({kernel_load_s:.2f} s) and {'one untimed run of every job' if sizes.warm else 'no untimed run'}; "
        "the two jobs of a row run in turn, repeat by repeat.  Row 3 times whole child processes (start to "
        f"exit) the same way; row 4 is one fresh process{SIDE_BY_SIDE if quick else ''}.  A particle-step is one particle "
        "through one control step (runs x N x control steps).\n\n",
        C.md_table(table, [("workload", "workload"), ("measured", "measured"), ("target", "target"), ("met", "met")]),
        "\n",
        f"- Same numbers on both engines: {same} (rows 1-2: the whole run tables; row 3: the columns "
        f"{', '.join(DIGEST_COLUMNS)} of the parquet file against the numpy process's table).\n",
        f"- Row 3's map: environment 5's waypoints and its 75-landmark layout's landmarks "
        "`round(linspace(0, 74, 45))`; the numpy process imports `run_configuration` and writes no file, "
        "the `fastslam-lite run` process also writes the parquet file and prints its summary.\n\n",
        "Repeats (each repeat of rows 2 and 3 covers *runs* runs):\n\n",
        C.md_table([d for r in rows for d in r["details"]],
                   [("row", "row"), ("timed", "timed"), ("runs", "runs"), ("repeats", "repeats"), ("min", "min"),
                    ("median", "median"), ("max", "max"), ("unit", "unit")]),
    ]
    return "".join(out)


def check_finite(rows: list) -> None:
    """Refuse a row whose values are not finite positive numbers."""
    for r in rows:
        bad = {k: v for k, v in r["values"].items() if not (isinstance(v, float) and math.isfinite(v) and v > 0)}
        if bad:
            raise RuntimeError(f"row {r['key']}: values not finite and positive: {bad}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny cases (seconds); print the section, write nothing")
    ap.add_argument("--json", metavar="PATH", help="also write the rows as JSON to PATH")
    ap.add_argument("--memory", metavar="JSON", help="child mode of row 4: one run of these configuration fields")
    args = ap.parse_args(argv)
    if args.memory:
        print(json.dumps(memory_child(json.loads(args.memory))))
        return 0
    sizes = QUICK if args.quick else FULL
    info = C.machine_info()
    kernel_load_s = compiled.warm_up()
    done = {}
    with tempfile.TemporaryDirectory(prefix="fastslam-bench-") as tmp, ThreadPoolExecutor(2) as pool:
        makers = {"run": lambda: row_run(sizes), "configuration": lambda: row_configuration(sizes),
                  "process": lambda: row_process(sizes, Path(tmp)), "memory": lambda: row_memory(sizes),
                  "association": lambda: row_association(sizes)}
        # The benchmark runs the rows one after the other; a smoke run runs the two rows of child
        # processes in threads beside the others (on 2 cores it takes half the time, and its figures
        # mean nothing anyway).
        pending = {k: pool.submit(makers[k]) for k in ("process", "memory")} if args.quick else {}
        for key, make in makers.items():
            if key not in pending:
                t0 = time.perf_counter()
                done[key] = make()
                print(f"{key} ({time.perf_counter() - t0:.1f} s): {done[key]['measured']}", flush=True)
        for key, future in pending.items():
            done[key] = future.result()
            print(f"{key}: {done[key]['measured']}", flush=True)
    rows = [done[key] for key in makers]
    check_finite(rows)
    body = report(rows, info, sizes, kernel_load_s, args.quick)
    if args.json:
        Path(args.json).write_text(json.dumps([{k: r[k] for k in ("key", "workload", "values", "target", "met")}
                                               | ({"identical": r["identical"]} if "identical" in r else {})
                                               for r in rows], indent=1))
    if args.quick:
        print(body)
    else:
        print(f"wrote {C.write_section('bench', body)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
