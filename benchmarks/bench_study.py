"""``make bench-study``: the wall time of what ``make reproduce`` and ``make reproduce-dynamic`` run.

``bench_study.py`` runs ``fastslam-lite sweep --name bench-study --seeds 10 --workers 2
--sensitivity`` (the canonical study with its reports, as ``make reproduce``; target 120 s) and
``bench_study.py --study dynamic`` runs ``fastslam-lite sweep --study dynamic --name bench-dynamic
--seeds 10 --workers 2`` (``make reproduce-dynamic``; target 360 s), from this venv, in a fresh root
folder (default: a new temporary folder, removed afterwards; a resumed run set would skip its
finished configurations and time nothing), and records

* the wall time, split as the sweep's last line reports it (sweep, then each report step and html);
* per configuration notebook: papermill's wall time (``metadata.papermill.duration`` of the
  executed notebook, kernel start to shutdown), the filter's seconds (the ``seconds`` field of the
  parquet metadata, :func:`fastslam_lite.experiment.records.read_metadata`) and their difference,
  papermill's overhead, split into kernel start/shutdown (duration - sum of cell durations), the run
  cell beyond the filter (simulated measurements, tidy table, parquet) and the other cells (plots,
  tables, provenance).

    .venv/bin/python benchmarks/bench_study.py                # make reproduce's sweep (minutes)
    .venv/bin/python benchmarks/bench_study.py --study dynamic   # make reproduce-dynamic's (minutes more)
    .venv/bin/python benchmarks/bench_study.py --environments 1 --landmarks 25 --miss-rates 0.5 \\
        --seeds 1 --particles 8 --no-sensitivity              # a smoke run; printed, not written
    .venv/bin/python benchmarks/bench_study.py --existing --name thesis   # overhead of a finished set

Only the canonical grid (every configuration, 10 seeds, the notebook's particles) writes the
``bench_study`` (``bench_study_dynamic``) section of benchmarks/results.md, unless ``--write`` is
given.  The sweep and papermill's kernels import the package beside this script
(``_common.child_env``).
"""

from __future__ import annotations

import argparse
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path[:0] = [str(HERE), str(HERE.parent)]  # _common, and the package beside this script

import _common as C  # noqa: E402

#: Issue 22's targets: everything make reproduce runs (sweep and reports), and make reproduce-dynamic.
TARGET_S = 120.0
TARGET_DYNAMIC_S = 360.0
SUMMARY_RE = re.compile(r"sweep (?P<name>\S+): (?P<total>\d+) configurations: (?P<done>\d+) done, "
                        r"(?P<skipped>\d+) skipped, (?P<failed>\d+) failed in (?P<seconds>\S+)(?: \((?P<phases>.*)\))?\s*$")


def parse_duration(text: str) -> float:
    """``'1m02.5s'`` or ``'12.3s'`` -> seconds."""
    m = re.fullmatch(r"(?:(\d+)m)?([\d.]+)s", text.strip())
    if not m:
        raise ValueError(f"not a duration: {text!r}")
    return 60.0 * int(m.group(1) or 0) + float(m.group(2))


def parse_summary(stdout: str) -> dict | None:
    """The sweep's last summary line: counts, total and phase seconds (None if it printed none)."""
    for line in reversed(stdout.splitlines()):
        m = SUMMARY_RE.search(line)
        if m:
            phases = {}
            for part in (m.group("phases") or "").split(","):
                part = part.strip()
                if part:
                    key, _, value = part.rpartition(" ")
                    try:
                        phases[key] = parse_duration(value)
                    except ValueError:
                        pass
            return {"configurations": int(m.group("total")), "done": int(m.group("done")),
                    "skipped": int(m.group("skipped")), "failed": int(m.group("failed")),
                    "total_s": parse_duration(m.group("seconds")), "phases": phases, "line": line.strip()}
    return None


def notebook_rows(root: Path, name: str) -> list[dict]:
    """Per configuration: papermill duration, cell durations, filter seconds and the overhead."""
    import nbformat

    from fastslam_lite.experiment import records

    rows = []
    for pq in sorted((root / "data" / "runs" / name).glob("*.parquet")):
        nb_path = root / "reports" / name / "runs" / f"{pq.stem}.ipynb"
        meta = records.read_metadata(pq)
        row = {"config": pq.stem, "filter_s": meta.get("seconds")}
        if nb_path.is_file():
            nb = nbformat.read(nb_path, as_version=4)
            row["notebook_s"] = (nb.metadata.get("papermill") or {}).get("duration")
            cells = [c for c in nb.cells if c.cell_type == "code"]
            durations = [((c.metadata.get("papermill") or {}).get("duration") or 0.0) for c in cells]
            run_cell = [d for c, d in zip(cells, durations) if "run_configuration(" in c.source]
            row["cells_s"] = sum(durations)
            row["run_cell_s"] = sum(run_cell)
        rows.append(row)
    for r in rows:
        if r.get("notebook_s") is not None and r.get("filter_s") is not None:
            r["overhead_s"] = r["notebook_s"] - r["filter_s"]
            r["kernel_s"] = r["notebook_s"] - r["cells_s"]
            r["run_cell_extra_s"] = r["run_cell_s"] - r["filter_s"]
            r["other_cells_s"] = r["cells_s"] - r["run_cell_s"]
    return rows


def stats(rows, key) -> dict:
    vals = [r[key] for r in rows if r.get(key) is not None]
    if not vals:
        return {"key": key, "n": 0}
    return {"key": key, "n": len(vals), "median": statistics.median(vals), "min": min(vals), "max": max(vals),
            "sum": sum(vals)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--study", default="thesis", choices=("thesis", "dynamic"))
    ap.add_argument("--name", default=None, help="run set name (default: bench-study, bench-dynamic)")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--particles", type=int, default=None, help="passed to the sweep (smoke runs)")
    ap.add_argument("--environments", default=None, help="passed to the sweep (smoke runs)")
    ap.add_argument("--landmarks", default=None, help="passed to the sweep (smoke runs)")
    ap.add_argument("--miss-rates", default=None, help="passed to the sweep (smoke runs; thesis)")
    ap.add_argument("--scenarios", default=None, help="passed to the sweep (smoke runs; dynamic)")
    ap.add_argument("--no-sensitivity", action="store_true",
                    help="thesis: leave out the sensitivity report, which make reproduce runs (smoke runs; it "
                         "runs its own grid, about 2 minutes whatever the sweep's)")
    ap.add_argument("--root", default=None, help="run in this folder (must not hold the run set yet); "
                                                 "default: a fresh temporary folder")
    ap.add_argument("--keep", action="store_true", help="keep the temporary root folder")
    ap.add_argument("--write", action="store_true", help="write results.md even for a non-canonical grid")
    ap.add_argument("--existing", action="store_true",
                    help="run no sweep: only measure papermill's overhead on the finished run set NAME under "
                         "--root (default: the repository); printed, not written")
    args = ap.parse_args(argv)
    dynamic = args.study == "dynamic"
    args.name = args.name or ("bench-dynamic" if dynamic else "bench-study")
    if args.existing:
        root = Path(args.root or C.ROOT).resolve()
        rows = notebook_rows(root, args.name)
        if not rows:
            sys.exit(f"bench_study: no run files under {root / 'data' / 'runs' / args.name}")
        print(f"papermill overhead per notebook, existing run set {args.name} under {root} (seconds):\n")
        print(C.md_table([{"what": k, **stats(rows, k)} for k in ("notebook_s", "filter_s", "overhead_s",
                                                                  "kernel_s", "run_cell_extra_s", "other_cells_s")],
                         [("what", "per notebook"), ("n", "notebooks"), ("median", "median"), ("min", "min"),
                          ("max", "max"), ("sum", "sum")]))
        return 0

    exe = C.command("fastslam-lite")
    probe = subprocess.run([str(exe), "sweep", "--help"], capture_output=True, text=True, env=C.child_env())
    if probe.returncode != 0:
        sys.exit(f"bench_study: `fastslam-lite sweep --help` failed (exit {probe.returncode}):\n{probe.stderr[-2000:]}")

    info = C.machine_info()
    temporary = args.root is None
    root = Path(tempfile.mkdtemp(prefix="fastslam-bench-study-")) if temporary else Path(args.root).resolve()
    if (root / "data" / "runs" / args.name).exists():
        sys.exit(f"bench_study: {root / 'data' / 'runs' / args.name} exists; a resumed sweep skips finished "
                 "configurations and would time nothing.  Remove it or choose another --root/--name")
    root.mkdir(parents=True, exist_ok=True)
    # What the Makefile's target runs: make reproduce adds the sensitivity report to the thesis study.
    cmd = [str(exe), "sweep", "--study", args.study, "--name", args.name, "--seeds", str(args.seeds),
           "--workers", str(args.workers)] + ([] if dynamic or args.no_sensitivity else ["--sensitivity"])
    for flag, value in (("--particles", args.particles), ("--environments", args.environments),
                        ("--landmarks", args.landmarks), ("--miss-rates", args.miss_rates),
                        ("--scenarios", args.scenarios)):
        if value is not None:
            cmd += [flag, str(value)]
    canonical = all(v is None for v in (args.particles, args.environments, args.landmarks, args.miss_rates,
                                        args.scenarios)) and args.seeds == 10 and not args.no_sensitivity
    print(f"bench_study: running {' '.join(cmd[1:])} in {root}", flush=True)
    try:
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=str(root), capture_output=True, text=True, env=C.child_env())
        wall = time.perf_counter() - t0
        C.sample_load()
        (root / "bench-study.stdout.txt").write_text(proc.stdout)
        (root / "bench-study.stderr.txt").write_text(proc.stderr)
        summary = parse_summary(proc.stdout)
        rows = notebook_rows(root, args.name)
    finally:
        if temporary and not args.keep:
            shutil.rmtree(root, ignore_errors=True)

    print(proc.stdout[-2000:])
    if proc.returncode != 0:
        print(f"bench_study: the sweep exited with {proc.returncode}:\n{proc.stderr[-3000:]}", file=sys.stderr)

    target = TARGET_DYNAMIC_S if dynamic else TARGET_S
    total = summary["total_s"] if summary else wall
    phases = ", ".join(f"{k} {v:.1f} s" for k, v in summary["phases"].items()) if summary else "no phase split printed"
    verdict = "**met**" if total <= target and proc.returncode == 0 else "**not met**"
    what = ("`make reproduce-dynamic`: the dynamic study's sweep and reports" if dynamic else
            f"`make reproduce`: the thesis study's sweep and reports (`--sensitivity` "
            f"{'left out' if args.no_sensitivity else 'included'})")
    out = [f"## Whole {'dynamic ' if dynamic else ''}study (`bench_study.py{' --study dynamic' if dynamic else ''}`)\n\n",
           C.machine_header(info), "\n",
           f"Command: `fastslam-lite {' '.join(cmd[1:])}` from the existing venv, in a fresh root folder "
           f"({'a temporary folder' if temporary else root}); exit status {proc.returncode}.  One run, not "
           "repeated (it takes minutes); *measured* is the total the sweep reports (its own clock, the sum of "
           "its phases), the wall time around the command adds interpreter start-up and planning.\n\n"]
    if not canonical:
        out.append("**Not the canonical study** (a smoke run on a reduced grid).\n\n")
    out.append(C.md_table([{"workload": what, "measured": f"{total:.1f} s ({phases}; {wall:.1f} s around the command)",
                            "target": f"≤ {target:.0f} s", "met": verdict}],
                          [("workload", "workload"), ("measured", "measured"), ("target", "target"), ("met", "met")]))
    if summary:
        out.append(f"\n- sweep's summary: `{summary['line']}`; the sweep phase includes starting the worker "
                   "processes.\n")
    keys = [("notebook_s", "notebook (papermill duration)"), ("filter_s", "filter (parquet `seconds`)"),
            ("overhead_s", "overhead = notebook - filter"), ("kernel_s", "of it: kernel start/shutdown, papermill"),
            ("run_cell_extra_s", "of it: run cell beyond the filter"), ("other_cells_s", "of it: other cells")]
    table = [{"what": label, **stats(rows, key)} for key, label in keys]
    if rows and table[0]["n"]:
        filt, nb = stats(rows, "filter_s"), stats(rows, "notebook_s")
        sweep_s = (summary or {}).get("phases", {}).get("sweep", wall)
        out.append(
            f"- {len(rows)} configuration notebooks: sum of notebook time {nb['sum']:.1f} s, of filter time "
            f"{filt['sum']:.1f} s ({100 * filt['sum'] / nb['sum']:.0f} % of notebook time); with "
            f"{args.workers} workers the sweep phase ({sweep_s:.1f} s) keeps them "
            f"{100 * nb['sum'] / (args.workers * sweep_s):.0f} % busy with notebooks.\n\n")
        out.append("Per configuration notebook (seconds):\n\n")
        out.append(C.md_table(table, [("what", "per notebook"), ("n", "notebooks"), ("median", "median"),
                                      ("min", "min"), ("max", "max"), ("sum", "sum")]))
    else:
        out.append("- no executed notebooks or run files to measure papermill's overhead.\n")
    body = "".join(out)
    print(body)
    if canonical or args.write:
        print(f"wrote {C.write_section('bench_study_dynamic' if dynamic else 'bench_study', body)}")
    return 0 if proc.returncode == 0 else 1

if __name__ == "__main__":
    sys.exit(main())
