"""One configuration: environment 5, 50 landmarks, miss rate 0.25, all four variants, N = 100.

Batched (all (seed, variant) rows in one filter batch, as ``run_configuration`` does) against the
one-variant-at-a-time path (4 separate runs, each with all seeds) and, for 10 seeds, fully unbatched
(one run per (seed, variant)), for 1 and 10 seeds.  Median of 3 repeats, each path in its own
process; the target of issue 6 is 0.25 s for 1 seed, all four variants.

    .venv/bin/python benchmarks/bench_configuration.py [--repeats 3]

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
TARGET_S = 0.25
PATHS = {
    "batch": "batched: 1 run of all (seed, variant) rows",
    "variant": "one variant at a time: 4 runs (seeds batched)",
    "run": "unbatched: 1 run per (seed, variant)",
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    info = C.machine_info()

    specs = [(n_seeds, mode) for n_seeds in (1, 10) for mode in ("batch", "variant", "run")
             if not (mode == "run" and n_seeds == 1)]  # 1 seed: "run" is the same runs as "variant"
    cases = [{**BASE, "seeds": list(range(n_seeds)), "groups": mode, "repeats": args.repeats, "timers": False,
              "digest": True} for n_seeds, mode in specs]
    # Where the time of the headline case goes (timing wrappers on; their cost is negligible, see bench_filter).
    split_case = {**BASE, "seeds": [0], "groups": "batch", "repeats": args.repeats}
    # The same batch with 1 particle: the fixed cost per run, which does not shrink with N.
    fixed_case = {**BASE, "particles": 1, "seeds": [0], "groups": "batch", "repeats": args.repeats, "timers": False}
    results = C.run_cases(cases + [split_case, fixed_case], log=print)
    split, fixed = C.summarise(results[-2]), C.summarise(results[-1])
    rows = []
    for (n_seeds, mode), res in zip(specs, results):
        s = C.summarise(res)
        s.update(seeds=n_seeds, path=PATHS[mode], mode=mode, runs=1 if mode == "batch" else (
            len(VARIANTS) if mode == "variant" else len(VARIANTS) * n_seeds))
        s["per_seed_s"] = s["filter_s"] / n_seeds
        rows.append(s)
        print(f"{n_seeds:>2} seed(s), {mode:>7}: filter {s['filter_s']:.3f} s (median of {s['repeats']}), "
              f"CPU {s['cpu_s']:.3f} s, run_configuration {s['wall_s']:.3f} s", flush=True)
    by = {(r["seeds"], r["mode"]): r for r in rows}
    for r in rows:
        ref = by[(r["seeds"], "batch")]
        r["speedup"] = r["filter_s"] / ref["filter_s"]
        r["identical"] = r["digests"] == ref["digests"]
        r["target"] = ("met" if r["filter_s"] <= TARGET_S else f"missed by {r['filter_s'] - TARGET_S:.3f} s") \
            if r["seeds"] == 1 and r["mode"] == "batch" else ""

    one, ten = by[(1, "batch")], by[(10, "batch")]
    out = ["## One configuration (`bench_configuration.py`)\n\n", C.machine_header(info), "\n"]
    out.append(
        f"Environment 5, 50 landmarks, miss rate 0.25, N = 100, 3 laps ({one['steps']:,} control steps), variants "
        f"{', '.join(VARIANTS)}.  Median of {args.repeats} repeats, each in a fresh process after an untimed "
        "1-particle warm-up run (which builds the world and caches the true path), the paths interleaved in "
        "rounds.  *filter s* = sum of `df.attrs['seconds']` over the path's runs; *CPU s* = the filter's process "
        "CPU time; *run_configuration s* adds the simulated measurements and the tidy table; *warm-up s* = the "
        "1-particle run (a fresh process's one-off cost: world, true path, first calls).  *slower* = filter "
        "time / the batched path's; *identical* = every (variant, seed) table hashes the same as in the batched "
        "run.\n\n")
    out.append(C.md_table(rows, [
        ("seeds", "seeds"), ("path", "path"), ("runs", "runs"), ("rows", "rows"), ("filter_s", "filter s"),
        ("filter_min_s", "min"), ("filter_max_s", "max"), ("per_seed_s", "filter s / seed"),
        ("cpu_s", "CPU s"), ("wall_s", "run_configuration s"), ("warmup_s", "warm-up s"),
        ("us_per_pstep", "µs / particle-step"),
        ("speedup", "slower"), ("identical", "identical"), ("target", "target 0.25 s"),
    ]))
    out.append(
        f"\nSplit of the batched 1-seed case (timing wrappers on, median of {split['repeats']}; seconds): "
        f"total {split['filter_s']:.3f}, predict {split['predict_s']:.3f}, update {split['update_s']:.3f}, "
        f"expected-set {split['expected-set_s']:.3f}, resample {split['resample_s']:.3f}, other "
        f"{split['other_s']:.3f} (misses/policies {split['misses_s']:.3f}, weights+estimate "
        f"{split['weights+estimate_s']:.3f}, remainder {split['remainder_s']:.3f}).\n")
    verdict = (f"met: {one['filter_s']:.3f} s <= {TARGET_S} s" if one["filter_s"] <= TARGET_S
               else f"not met: {one['filter_s']:.3f} s > {TARGET_S} s")
    n_obs = one["steps"] // 8
    marginal = one["filter_s"] - fixed["filter_s"]
    cause = (
        f"Where the time goes: the same 4-row batch with **1 particle** takes {fixed['filter_s']:.3f} s "
        f"(CPU {fixed['cpu_s']:.3f} s), i.e. {fixed['filter_s'] / n_obs * 1e3:.2f} ms per observation step "
        f"x {n_obs} steps of fixed cost: the Python and numpy call overhead of the many small array operations of a step, which does not depend "
        f"on the particles.  The 400 particle-rows add {marginal:.3f} s "
        f"({marginal / (one['rows'] * 99 * one['steps']) * 1e6:.3f} µs per added particle-step).  ")
    if one["filter_s"] > TARGET_S:
        cause += (f"The gap to 0.25 s is therefore in both parts: the fixed cost alone is "
                  f"{fixed['filter_s'] / TARGET_S * 100:.0f} % of the target.  Phases of the 100-particle run, largest "
                  "first: " + ", ".join(f"{k} {split[k + '_s']:.3f} s" for k in sorted(
                      ("predict", "update", "expected-set", "resample", "other"), key=lambda k: -split[k + "_s"]))
                  + " (\"other\": weights, estimate, miss bookkeeping, noise draws, records).")
    out.append(
        "\n### Summary\n\n"
        f"- 1 seed, all four variants, batched: filter {one['filter_s']:.3f} s (run_configuration "
        f"{one['wall_s']:.3f} s; filter CPU {one['cpu_s']:.3f} s).  Target 0.25 s (filter): **{verdict}**.  "
        f"{cause}\n"
        f"- 10 seeds, batched: filter {ten['filter_s']:.3f} s ({ten['per_seed_s']:.3f} s per seed, all four "
        f"variants), run_configuration {ten['wall_s']:.3f} s.\n"
        f"- Gain of batching: one variant at a time is {by[(1, 'variant')]['speedup']:.1f}x slower for 1 seed "
        f"({by[(1, 'variant')]['filter_s']:.3f} s) and {by[(10, 'variant')]['speedup']:.1f}x for 10 seeds "
        f"({by[(10, 'variant')]['filter_s']:.3f} s); one run per (seed, variant) is "
        f"{by[(10, 'run')]['speedup']:.1f}x slower ({by[(10, 'run')]['filter_s']:.2f} s for the 40 runs, "
        f"{by[(10, 'run')]['filter_s'] / 40:.3f} s per run; issue 6 quotes 0.3-0.4 s per run for a plain "
        "numpy version run one variant at a time).\n"
        f"- Batched and separate paths give identical tables: "
        f"{'yes' if all(r['identical'] for r in rows) else 'NO (see the identical column)'}.\n")
    C.write_section("bench_configuration", "".join(out))
    print(f"wrote {C.RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
