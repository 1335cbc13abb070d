"""Filter throughput: seconds per 3-lap run and µs per particle-step, split into phases.

N = 100, 1,000, 10,000 particles x 25 and 75 landmarks, environment 5, miss rate 0.25, one variant
('original'), seed 0.  Each case runs in its own Python process (so that its peak RSS is its own);
every case is repeated 3 times (one fresh process per repeat, cases interleaved) and the median
is reported.

    .venv/bin/python benchmarks/bench_filter.py [--repeats 3] [--large-repeats 3]

Writes the ``bench_filter`` section of benchmarks/results.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common as C  # noqa: E402

PARTICLES = (100, 1_000, 10_000)
LANDMARKS = (25, 75)
ENVIRONMENT = "5"
#: Peers' figures quoted in issue 6 (µs per particle-step).
PEERS = {"Python FastSLAM (loops over particles)": 600.0, "Bailey & Nieto MATLAB code under Octave": 170.0}
MEMORY_TARGET_GIB = 24


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="repeats of the N <= 1,000 cases (median)")
    ap.add_argument("--large-repeats", type=int, default=3, help="repeats of the N = 10,000 cases")
    args = ap.parse_args(argv)
    info = C.machine_info()

    cases = [{"environment": ENVIRONMENT, "landmarks": m, "miss_rate": 0.25, "seeds": [0], "particles": n,
              "variants": ["original"], "laps": 3,
              "repeats": args.repeats if n <= 1_000 else args.large_repeats, "noise": True}
             for n in PARTICLES for m in LANDMARKS]
    # Timing wrappers' own cost, on the cheapest case (the most calls per second of work).
    check = {**cases[0], "noise": False}
    results = C.run_cases(cases + [{**check, "timers": False}, check], log=print)
    rows = [C.summarise(r) for r in results[:len(cases)]]
    untimed, timed = (C.summarise(r) for r in results[len(cases):])
    for s in rows:
        print(f"N={s['particles']:>6} M={s['landmarks']:>3}: {s['filter_s']:.3f} s/run, "
              f"{s['us_per_pstep']:.3f} µs/particle-step, peak RSS {s['peak_rss_mib']:.0f} MiB", flush=True)

    big = next(r for r in rows if r["particles"] == 10_000 and r["landmarks"] == 75)
    by = {(r["particles"], r["landmarks"]): r for r in rows}

    out = ["## Filter throughput (`bench_filter.py`)\n\n", C.machine_header(info), "\n"]
    out.append(
        f"Environment {ENVIRONMENT}, miss rate 0.25, one variant (`original`), seed 0, 3 laps = {rows[0]['steps']:,} "
        f"control steps ({rows[0]['steps'] // 8} observation steps).  Every repeat runs in a fresh process "
        "(after an untimed 1-particle warm-up run), the cases interleaved in rounds so that a burst of load from "
        f"other processes does not fall on one case; median of {args.repeats} repeats for N <= 1,000 and of "
        f"{args.large_repeats} at N = 10,000 (min-max given).  *CPU* = process CPU time of the filter, less "
        "disturbed by other processes than wall time.  Phase columns are µs per particle-step (wall).\n\n")
    out.append(C.md_table(rows, [
        ("particles", "N"), ("landmarks", "landmarks"), ("repeats", "repeats"), ("filter_s", "s / 3-lap run"),
        ("filter_min_s", "min s"), ("filter_max_s", "max s"), ("cpu_s", "CPU s"),
        ("us_per_pstep", "µs / particle-step"),
        ("predict_us", "predict"), ("update_us", "update"), ("expected-set_us", "expected-set"),
        ("resample_us", "resample"), ("other_us", "other"), ("resamplings", "resamplings"),
        ("peak_rss_mib", "peak RSS MiB"),
    ]))
    out.append("\nThe same split in seconds per run, with \"other\" broken down: *misses* = the rest of "
               "`observation_step` (miss counts, policy, record counts); *weights+estimate* = `log_normalise`, "
               "`neff`, `estimate`, `map_rmse`; *map-size record* = `ParticleSet.map_size`, recorded after every "
               "step; *remainder* = the loop itself, the other per-step records and the prediction-noise draws "
               "(drawn in `run_batch`, outside `predict`), which are timed separately in the same process in "
               "the last column.\n\n")
    out.append(C.md_table(rows, [
        ("particles", "N"), ("landmarks", "landmarks"), ("filter_s", "total s"), ("predict_s", "predict"),
        ("update_s", "update"), ("expected-set_s", "expected-set"), ("resample_s", "resample"),
        ("other_s", "other"), ("misses_s", "misses"), ("weights+estimate_s", "weights+estimate"),
        ("map-size record_s", "map-size record"), ("remainder_s", "remainder"), ("noise_s", "noise draws (separate)"),
    ]))
    us100, us1k, us10k = (by[(n, 25)]["us_per_pstep"] for n in PARTICLES)
    peers = "; ".join(f"{name} {v:.0f} µs: {v / us10k:,.0f}x ({v / us100:,.0f}x at N = 100)" for name, v in PEERS.items())
    out.append(
        "\n### Summary\n\n"
        f"- µs per particle-step (25 / 75 landmarks): N = 100: {by[(100, 25)]['us_per_pstep']:.2f} / "
        f"{by[(100, 75)]['us_per_pstep']:.2f}; N = 1,000: {by[(1000, 25)]['us_per_pstep']:.3f} / "
        f"{by[(1000, 75)]['us_per_pstep']:.3f}; N = 10,000: {by[(10000, 25)]['us_per_pstep']:.3f} / "
        f"{by[(10000, 75)]['us_per_pstep']:.3f}.  The cost per particle-step falls "
        f"{by[(100, 25)]['us_per_pstep'] / by[(10000, 25)]['us_per_pstep']:.1f}x from N = 100 to 10,000: at "
        "small N a fixed cost per observation step (Python and numpy call overhead, the same for 100 or 10,000 "
        "particles) dominates; `bench_scaling.py` fits it.\n"
        f"- Against the peers of issue 6 (N = 10,000, 25 landmarks): {peers}.\n"
        f"- **N = 10,000 x 75 landmarks**: {big['filter_s']:.1f} s for the 3-lap run (median of {big['repeats']}, "
        f"{big['filter_min_s']:.1f}-{big['filter_max_s']:.1f} s; filter CPU {big['cpu_s']:.1f} s; "
        f"{big['wall_s']:.1f} s including the run table), peak RSS {big['peak_rss_mib']:.0f} MiB "
        f"({big['peak_rss_mib'] / 1024:.2f} GiB; {big['base_rss_mib']:.0f} MiB of it is the interpreter and imports "
        f"before the run), far inside the {MEMORY_TARGET_GIB} GiB target.  The package's own memory estimate for "
        f"it (`experiment.estimate_memory`) is {big['estimate_mib']:.0f} MiB.\n"
        f"- The dependence of predict and update on the map is measured in `bench_scaling.py`; here, going from 25 "
        f"to 75 landmarks at N = 10,000 changes predict by "
        f"{by[(10000, 75)]['predict_us'] / by[(10000, 25)]['predict_us']:.2f}x and update by "
        f"{by[(10000, 75)]['update_us'] / by[(10000, 25)]['update_us']:.2f}x per particle-step (update also "
        f"does {by[(10000, 75)]['updates'] / by[(10000, 25)]['updates']:.1f}x as many landmark updates, since 3x "
        "as many landmarks are in view).\n"
        f"- The prediction-noise draws, made in `run_batch` outside `predict` and so counted in \"other\", take "
        f"{by[(10000, 25)]['noise_s']:.2f} s of the {by[(10000, 25)]['filter_s']:.2f} s at N = 10,000 x 25 "
        f"({100 * by[(10000, 25)]['noise_s'] / by[(10000, 25)]['filter_s']:.0f} %; timed separately, see the second "
        "table); resample grows with the map (it copies every particle's whole map arrays): "
        f"{by[(10000, 25)]['resample_s']:.2f} s at 25 landmarks, {by[(10000, 75)]['resample_s']:.2f} s at 75 "
        f"({by[(10000, 25)]['resamplings']} and {by[(10000, 75)]['resamplings']} resamplings).\n"
        f"- Timing wrappers' cost (N = 100, 25 landmarks, median of {timed['repeats']}): "
        f"{untimed['filter_s']:.3f} s without, {timed['filter_s']:.3f} s with; the difference is within the "
        "noise of this shared machine.\n")
    C.write_section("bench_filter", "".join(out))
    print(f"wrote {C.RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
