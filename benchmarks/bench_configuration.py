"""One configuration: environment 5, 50 landmarks, miss rate 0.25, all four variants, N = 100.

1 and 10 seeds, all (seed, variant) rows in one filter batch as ``run_configuration`` does, on both
engines (the compiled ``filter.run_batch`` and the numpy ``reference.run_batch``), interleaved, with
the speed-up numpy / compiled and the compiled filter's split into its kernels; issue 11's target is
1.0 s for 10 seeds (issue 6's was 0.25 s for 1 seed).  Also on the compiled filter: the 10 seeds
unbatched (one run per (seed, variant)), to see what batching still gains; and the 1-seed batch with
1 particle on both engines, the fixed cost per run that does not shrink with N.  Median of 3
repeats, each in its own fresh process.

    .venv/bin/python benchmarks/bench_configuration.py [--repeats 3] [--run-repeats 2]

Writes the ``bench_configuration`` section of benchmarks/results.md.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common as C  # noqa: E402

VARIANTS = ["original-nomiss", "original", "counter", "ellipse"]
BASE = {"environment": "5", "landmarks": 50, "miss_rate": 0.25, "particles": 100, "variants": VARIANTS, "laps": 3}
#: Filter seconds of the batched configuration, by number of seeds: issue 11 (10 seeds), issue 6 (1 seed).
TARGETS = {10: 1.0, 1: 0.25}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="repeats of the batched cases, both engines")
    ap.add_argument("--run-repeats", type=int, default=2, help="repeats of the unbatched compiled case")
    args = ap.parse_args(argv)
    info = C.machine_info()

    cases = []
    for n_seeds in (1, 10):
        cases += C.engine_pair({**BASE, "seeds": list(range(n_seeds)), "repeats": args.repeats, "phases": "separate"})
    cases += C.engine_pair({**BASE, "particles": 1, "seeds": [0], "repeats": args.repeats, "phases": "separate"})
    cases.append({**BASE, "seeds": list(range(10)), "groups": "run", "repeats": args.run_repeats, "digest": True})
    results = [C.summarise(r) for r in C.run_cases(cases, log=print)]
    one, ten, fixed = (C.compare(k, p) for k, p in zip(results[0:6:2], results[1:6:2]))
    unbatched = results[6]
    rows = [one, ten]
    for r, n_seeds in ((one, 1), (ten, 10)):
        r["seeds"] = n_seeds
        r["per_seed_s"] = r["filter_s"] / n_seeds
        r["repeats_both"] = f"{r['repeats']} / {r['np_repeats']}"
        target = TARGETS[n_seeds]
        r["target"] = (f"{target} s: " + ("met" if r["filter_s"] <= target else
                                          f"missed by {r['filter_s'] - target:.3f} s "
                                          f"({100 * (r['filter_s'] / target - 1):.0f} %)"))
        print(f"{n_seeds:>2} seed(s): compiled {r['filter_s']:.3f} s, numpy {r['np_filter_s']:.3f} s, speed-up "
              f"{r['speedup']:.1f}x, identical {r['identical']}", flush=True)
    unbatched["slower"] = unbatched["filter_s"] / ten["filter_s"]
    unbatched["identical"] = unbatched["digests"] == ten["digests"]

    steps = one["steps"]
    n_obs = steps // 8
    out = ["## One configuration (`bench_configuration.py`)\n\n", C.machine_header(info), "\n"]
    out.append(
        f"Environment 5, 50 landmarks, miss rate 0.25, N = 100, 3 laps ({steps:,} control steps, {n_obs} observation "
        f"steps), variants {', '.join(VARIANTS)}, all (seed, variant) rows in one batch.  Median of the repeats "
        "(*repeats* = compiled / numpy), each in a fresh process after an untimed load of the compiled kernels "
        "(*kernel load s*, compiled engine only) and an untimed 1-particle warm-up run (*warm-up s*: world, true "
        "path, first calls), the cases and engines interleaved in rounds.  *filter s* = `df.attrs['seconds']`; "
        "*CPU s* = the filter's process CPU time; *run_configuration s* adds the simulated measurements and the "
        "tidy table; *speed-up* = numpy / compiled filter s (*fastest*: on the fastest repeats); *identical* = every "
        "(variant, seed) table hashes the same on both engines.\n\n")
    out.append(C.md_table(rows, [
        ("seeds", "seeds"), ("rows", "rows"), ("repeats_both", "repeats"), ("filter_s", "compiled filter s"),
        ("filter_min_s", "min"), ("filter_max_s", "max"), ("per_seed_s", "s / seed"), ("cpu_s", "CPU s"),
        ("wall_s", "run_configuration s"), ("kernel_load_s", "kernel load s"), ("warmup_s", "warm-up s"),
        ("us_per_pstep", "µs / particle-step"), ("np_filter_s", "numpy filter s"),
        ("np_us_per_pstep", "numpy µs / particle-step"), ("speedup", "speed-up"), ("speedup_min", "fastest"),
        ("identical", "identical"), ("target", "target"),
    ]))
    out.append(
        "\nSplit of the compiled filter (seconds; from an extra run with the timing wrappers in the same process, "
        "whose total is *timed run s*; phases as in the preamble):" + C.split_note() + "\n\n")
    out.append(C.md_table(rows, [("seeds", "seeds"), ("split_total_s", "timed run s")]
                          + [(f"{k}_s", h) for k, h in C.PHASE_COLUMNS]))

    def cause(r):
        parts = sorted(((h, r[f"{k}_s"]) for k, h in C.PHASE_COLUMNS[:5]), key=lambda kv: -kv[1])
        return ", ".join(f"{h} {v:.3f} s" for h, v in parts)

    lines = []
    for r in (ten, one):
        target = TARGETS[r["seeds"]]
        line = (f"- **{r['seeds']} seed{'s' if r['seeds'] > 1 else ''}, all four variants, batched**: compiled filter "
                f"{r['filter_s']:.3f} s (fastest {r['filter_min_s']:.3f} s, CPU {r['cpu_s']:.3f} s; run_configuration "
                f"{r['wall_s']:.3f} s), numpy {r['np_filter_s']:.3f} s: speed-up **{r['speedup']:.1f}x** (fastest "
                f"repeats {r['speedup_min']:.1f}x).  Target {target} s: **{r['target'].split(': ', 1)[1]}**.")
        if r["filter_s"] > target:
            line += (f"  It needs {target / r['particle_steps'] * 1e6:.3f} µs per particle-step; measured "
                     f"{r['us_per_pstep']:.3f}.  Where the time goes (timed run {r['split_total_s']:.3f} s): {cause(r)}; "
                     f"the fixed cost per run is small (the 1-particle batch below: {fixed['filter_s']:.3f} s for "
                     f"{one['rows']} rows), so the gap is in the per-particle work of the kernels.")
        lines.append(line + "\n")
    marginal = one["filter_s"] - fixed["filter_s"]
    lines += [
        f"- Fixed cost per run: the same 1-seed batch with **1 particle** takes {fixed['filter_s']:.3f} s compiled "
        f"({fixed['filter_s'] / n_obs * 1e6:.0f} µs per observation step; its timed run {fixed['split_total_s']:.3f} s, of "
        f"it \"other\" {fixed['other_s']:.3f} s: the numpy calls between the kernels and Python) and "
        f"{fixed['np_filter_s']:.3f} s numpy ({fixed['np_filter_s'] / n_obs * 1e6:.0f} µs per step; speed-up "
        f"{fixed['speedup']:.1f}x); the 400 particle-rows of the real run add {marginal:.3f} s compiled "
        f"({marginal / (one['rows'] * 99 * steps) * 1e6:.3f} µs per added particle-step).\n",
        f"- Batching on the compiled filter: one run per (seed, variant), 40 runs, takes {unbatched['filter_s']:.3f} s "
        f"of filter time (median of {unbatched['repeats']}; {unbatched['filter_s'] / 40:.3f} s per run), "
        f"{unbatched['slower']:.2f}x the batched {ten['filter_s']:.3f} s; run_configuration {unbatched['wall_s']:.2f} s "
        f"against {ten['wall_s']:.2f} s.  Same tables as batched: "
        f"{'yes' if unbatched['identical'] else 'NO'}.\n",
        f"- Identical tables on both engines: **{'yes' if all(r['identical'] for r in (one, ten, fixed)) else 'NO'}** "
        "(1 seed, 10 seeds, 1 particle).\n",
    ]
    out.append("\n### Summary\n\n" + "".join(lines))
    C.write_section("bench_configuration", "".join(out))
    print(f"wrote {C.RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
