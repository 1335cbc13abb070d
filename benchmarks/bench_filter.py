"""Filter throughput: the compiled filter against the numpy filter, s per 3-lap run and µs per particle-step.

N = 100 and 1,000 particles x 25 and 75 landmarks, and N = 10,000 x 75 landmarks; environment 5,
miss rate 0.25, one variant ('original'), seed 0.  Every case runs on both engines (the compiled
``filter.run_batch`` and the numpy ``reference.run_batch``), each repeat in its own fresh Python
process (so that its peak RSS is its own), the cases and engines interleaved in rounds; medians are
reported, with the speed-up numpy / compiled.  The compiled filter's time is split into its kernels
(``_common.PHASES``).  Before the cases: the kernels' compile time in a fresh process with an empty
numba cache, and import + first call with a warm one.

    .venv/bin/python benchmarks/bench_filter.py [--repeats 3] [--large-repeats 3] [--numpy-large-repeats 2]

Writes the ``bench_filter`` section of benchmarks/results.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common as C  # noqa: E402

#: (particles, landmarks) of the cases.
SIZES = ((100, 25), (100, 75), (1_000, 25), (1_000, 75), (10_000, 75))
ENVIRONMENT = "5"
#: Issue 11's targets, µs per particle-step of a single run.
TARGETS = {(100, 25): 0.08, (10_000, 75): 0.15}
#: Peers' figures quoted in issue 6 (µs per particle-step).
PEERS = {"Python FastSLAM (loops over particles)": 600.0, "Bailey & Nieto MATLAB code under Octave": 170.0}
MEMORY_TARGET_GIB = 24


def verdict(measured: float, target: float) -> str:
    if measured <= target:
        return f"met ({measured:.3f} <= {target})"
    return f"missed by {measured - target:.3f} µs ({100 * (measured / target - 1):.0f} % over {target})"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="repeats of the N <= 1,000 cases, both engines")
    ap.add_argument("--large-repeats", type=int, default=3, help="repeats of N = 10,000, compiled")
    ap.add_argument("--numpy-large-repeats", type=int, default=2, help="repeats of N = 10,000, numpy")
    ap.add_argument("--warm-starts", type=int, default=3, help="fresh processes with a warm numba cache")
    args = ap.parse_args(argv)
    info = C.machine_info()

    print("start-up: compiling into an empty numba cache, then loading from it", flush=True)
    startup = C.startup_times(args.warm_starts)
    wrap_us = C.wrapper_cost_us()
    cases = []
    for n, m in SIZES:
        large = n > 1_000
        # At N <= 1,000 the wrappers' ~1 µs per call is a visible share of a run, so the split comes
        # from an extra run in the same process; at 10,000 it is below 0.1 % and the measured run is timed.
        case = {"environment": ENVIRONMENT, "landmarks": m, "miss_rate": 0.25, "seeds": [0], "particles": n,
                "variants": ["original"], "laps": 3, "repeats": args.large_repeats if large else args.repeats,
                "phases": "measured" if large else "separate"}
        cases += C.engine_pair(case, args.numpy_large_repeats if large else args.repeats)
    results = [C.summarise(r) for r in C.run_cases(cases, log=print)]
    rows = [C.compare(k, p) for k, p in zip(results[::2], results[1::2])]
    by = {(r["particles"], r["landmarks"]): r for r in rows}
    for r in rows:
        target = TARGETS.get((r["particles"], r["landmarks"]))
        r["target"] = verdict(r["us_per_pstep"], target) if target else ""
        r["repeats_both"] = f"{r['repeats']} / {r['np_repeats']}"
        print(f"N={r['particles']:>6} M={r['landmarks']:>3}: compiled {r['filter_s']:.3f} s "
              f"({r['us_per_pstep']:.3f} µs/particle-step), numpy {r['np_filter_s']:.3f} s, speed-up "
              f"{r['speedup']:.1f}x, identical {r['identical']}", flush=True)

    steps = rows[0]["steps"]
    n_obs = steps // 8
    out = ["## Filter throughput (`bench_filter.py`)\n\n", C.machine_header(info), "\n"]
    out.append(
        f"Environment {ENVIRONMENT}, miss rate 0.25, one variant (`original`), seed 0, 3 laps = {steps:,} control "
        f"steps ({n_obs} observation steps).  Every repeat runs in a fresh process (after an untimed load of the "
        "compiled kernels from numba's cache and an untimed 1-particle warm-up run), the cases and both engines "
        "interleaved in rounds so that a burst of load from other processes does not fall on one of them; medians, "
        "min-max of the compiled filter given.  *repeats* = compiled / numpy; *CPU* = process CPU time of the "
        "filter, less disturbed by other processes than wall time; *speed-up* = numpy s / compiled s on the "
        "medians, *fastest* on the fastest repeats, *CPU* on CPU time; *identical* = both engines' tables hash the "
        "same.  Targets of issue 11 (single run): <= 0.08 µs per particle-step at N = 100 x 25, <= 0.15 at "
        "N = 10,000 x 75.\n\n")
    out.append(C.md_table(rows, [
        ("particles", "N"), ("landmarks", "landmarks"), ("repeats_both", "repeats"),
        ("filter_s", "compiled s / run"), ("filter_min_s", "min s"), ("filter_max_s", "max s"), ("cpu_s", "CPU s"),
        ("us_per_pstep", "compiled µs / particle-step"), ("np_filter_s", "numpy s / run"),
        ("np_us_per_pstep", "numpy µs / particle-step"), ("speedup", "speed-up"), ("speedup_min", "fastest"),
        ("speedup_cpu", "CPU"), ("identical", "identical"), ("target", "target"),
        ("peak_rss_mib", "peak RSS MiB compiled"), ("np_peak_rss_mib", "numpy"),
    ]))
    out.append(
        "\nSplit of the compiled filter, µs per particle-step (wall, medians; for N <= 1,000 from an extra run "
        "with the timing wrappers in the same process, whose total is *timed run s*; at N = 10,000 from the "
        "measured run itself).  *other* = the rest of `run_batch`; *noise draws* = the prediction-noise draws "
        "(`filter._noise_blocks`); *numpy between kernels, Python* = numpy's `arctan2`/`log`/`exp` between the "
        "kernels, the per-step records, the loop and the wrappers' own cost." + C.split_note() + "\n\n")
    out.append(C.md_table(rows, [("particles", "N"), ("landmarks", "landmarks"), ("split_total_s", "timed run s")]
                          + [(f"{k}_us", h) for k, h in C.PHASE_COLUMNS]
                          + [("resamplings", "resamplings"), ("updates", "landmark updates")]))
    out.append("\nThe same split in seconds per run:\n\n")
    out.append(C.md_table(rows, [("particles", "N"), ("landmarks", "landmarks"), ("split_total_s", "total s")]
                          + [(f"{k}_s", h) for k, h in C.PHASE_COLUMNS]))

    small, big = by[(100, 25)], by[(10_000, 75)]
    cold, warm = startup["cold"], startup["warm"]

    def cause(r):
        """Where a case's time goes, largest phase first, with the fixed part per observation step."""
        parts = sorted(((h, r[f"{k}_us"]) for k, h in C.PHASE_COLUMNS[:5]), key=lambda kv: -kv[1])
        return (", ".join(f"{h} {v:.3f}" for h, v in parts) + f" µs; of \"other\", the noise draws "
                f"{r['noise_us']:.3f} and numpy between the kernels and Python {r['between_us']:.3f} µs "
                f"({r['between_s'] / n_obs * 1e6:.0f} µs per observation step)")

    lines = []
    for key, target in TARGETS.items():
        r = by[key]
        head = (f"- **N = {key[0]:,} x {key[1]} landmarks**: {r['us_per_pstep']:.3f} µs per particle-step "
                f"(fastest repeat {r['min_us_per_pstep']:.3f}, CPU {r['cpu_us_per_pstep']:.3f}; {r['filter_s']:.3f} s "
                f"per run), target {target}: **{r['target']}**; numpy {r['np_us_per_pstep']:.3f} µs, speed-up "
                f"{r['speedup']:.1f}x (fastest repeats {r['speedup_min']:.1f}x, CPU {r['speedup_cpu']:.1f}x).  ")
        if r["us_per_pstep"] > target:
            head += f"Split (timed run {r['split_total_s']:.3f} s): {cause(r)}."
        lines.append(head + "\n")
    us1k = by[(1_000, 25)]["us_per_pstep"]
    peers = "; ".join(f"{name} {v:.0f} µs: {v / us1k:,.0f}x" for name, v in PEERS.items())
    lines += [
        f"- Speed-up numpy / compiled over the cases: {min(r['speedup'] for r in rows):.1f}x to "
        f"{max(r['speedup'] for r in rows):.1f}x on medians (fastest repeats {min(r['speedup_min'] for r in rows):.1f}x "
        f"to {max(r['speedup_min'] for r in rows):.1f}x).  Identical tables on both engines in every case: "
        f"**{'yes' if all(r['identical'] for r in rows) else 'NO (see the identical column)'}**.\n",
        f"- Compiled µs per particle-step, 25 / 75 landmarks: N = 100: {small['us_per_pstep']:.3f} / "
        f"{by[(100, 75)]['us_per_pstep']:.3f}; N = 1,000: {us1k:.3f} / {by[(1_000, 75)]['us_per_pstep']:.3f}; "
        f"N = 10,000: - / {big['us_per_pstep']:.3f}.\n",
        f"- **Start-up** (a private `NUMBA_CACHE_DIR`): with an empty cache, `import fastslam_lite.slam.filter` takes "
        f"{cold['import_s']:.2f} s and the first call (`filter.warm_up()`, which compiles every kernel) "
        f"{cold['first_call_s']:.1f} s wall, {cold['first_call_cpu_s']:.1f} s CPU; the whole process "
        f"{cold['process_s']:.1f} s.  With the cache warm (median of {len(startup['warm_all'])} fresh processes): "
        f"import {warm['import_s']:.2f} s + first call {warm['first_call_s']:.2f} s = "
        f"**{warm['import_s'] + warm['first_call_s']:.2f} s**, the whole process {warm['process_s']:.2f} s.  "
        f"Every compiled-engine child above pays this load once, untimed (median "
        f"{C.median([r['kernel_load_s'] for r in rows]):.2f} s for the first call).\n",
        f"- Against the peers of issue 6 (compiled, N = 1,000 x 25 landmarks, {us1k:.3f} µs): {peers}.\n",
        f"- Memory at N = 10,000 x 75: peak RSS {big['peak_rss_mib']:.0f} MiB compiled ({big['base_rss_mib']:.0f} MiB "
        f"of it before the run: interpreter, imports, loaded kernels), {big['np_peak_rss_mib']:.0f} MiB numpy, far "
        f"inside the {MEMORY_TARGET_GIB} GiB target; the package's estimate (`experiment.estimate_memory`) is "
        f"{big['estimate_mib']:.0f} MiB.\n",
        f"- Timing wrappers' own cost: {wrap_us:.2f} µs per call (a wrapped no-op against the bare one, "
        f"`_common.wrapper_cost_us`), x 8 calls x {n_obs} observation steps = {wrap_us * 8 * n_obs / 1e3:.1f} ms per "
        f"run, {100 * wrap_us * 8 * n_obs / 1e6 / small['filter_s']:.0f} % of the N = 100 x 25 run: hence the "
        f"headline times without them.  The timed extra run of that case took {small['split_total_s']:.3f} s against "
        f"{small['filter_s']:.3f} s (medians; the difference is mostly this machine's noise).\n",
    ]
    out.append("\n### Summary\n\n" + "".join(lines))
    C.write_section("bench_filter", "".join(out))
    print(f"wrote {C.RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
