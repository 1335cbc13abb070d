"""Scaling of the compiled filter: time against the particle count N and against the map size M.

* N = 100, 300, 1,000, 3,000, 10,000 (environment 1, 25 landmarks, one variant 'original', seed 0).
* M = 100, 300, 1,000 landmarks at N = 100, in two layouts built on environment 1 (its own 25
  landmarks first, then M - 25 more, written as a map file); M = 25 is the N = 100 case above:

  - ``far``: the extra landmarks lie 100-400 m from the loop, never in view.  The filter's arrays
    (B, N, M) grow, the observations do not: the pure map-size effect.
  - ``along``: the extra landmarks lie along the true path (1-4 m either side, uniform in arc length,
    without the study's one-pass checks), so every particle's map holds them and the number of
    observations per step grows with M as well.

Every case runs on the compiled filter (3 repeats; 2 at N = 3,000 and 10,000) and, for the speed-up,
once on the numpy filter, each repeat in its own process (its peak RSS is its own), all cases
interleaved in rounds.  Cost in N is checked with a least-squares slope on log-log axes (1 = linear)
and a fit ``t = a + b N`` (a = fixed cost per run, b = marginal cost per particle).

    .venv/bin/python benchmarks/bench_scaling.py [--repeats 3] [--large-repeats 2] [--numpy-repeats 1]

Writes the ``bench_scaling`` section of benchmarks/results.md.
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common as C  # noqa: E402

PARTICLES = (100, 300, 1_000, 3_000, 10_000)
#: Map sizes beyond environment 1's own 25 landmarks (M = 25 is the N = 100 case).
MAP_SIZES = (100, 300, 1_000)
ENVIRONMENT = "1"
BASE = {"miss_rate": 0.25, "seeds": [0], "variants": ["original"], "laps": 3}
PHASE_KEYS = [k for k, _ in C.PHASE_COLUMNS[:5]]


def along_path_landmarks(world, extra: int, seed: int = 0) -> np.ndarray:
    """``extra`` landmarks 1-4 m either side of lap 2 of the world's true path, uniform in arc length."""
    from fastslam_lite.model.vehicle import simulate_truth

    truth = simulate_truth(world, laps=3)
    ref = truth.poses[truth.lap == 2, :2]
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(ref, axis=0), axis=1))])
    tangent = np.gradient(ref, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    left = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    rng = np.random.default_rng(seed)
    at = np.minimum(np.searchsorted(s, rng.uniform(0, s[-1], extra)), len(ref) - 1)
    side = rng.choice((-1.0, 1.0), extra)
    offset = rng.uniform(1.0, 4.0, extra)
    return ref[at] + (side * offset)[:, None] * left[at]


def far_landmarks(world, extra: int) -> np.ndarray:
    """``extra`` landmarks on a sunflower spiral 100-400 m from the loop's centre (never in view)."""
    centre = world.waypoints.mean(axis=0)
    i = np.arange(extra)
    radius = 100.0 + 300.0 * np.sqrt((i + 0.5) / max(extra, 1))
    angle = i * math.pi * (3.0 - math.sqrt(5.0))
    return centre + radius[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)


def loglog_slope(x, y) -> float:
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="compiled repeats of N <= 1,000 and the map-size cases")
    ap.add_argument("--large-repeats", type=int, default=2, help="compiled repeats of N = 3,000 and 10,000")
    ap.add_argument("--numpy-repeats", type=int, default=1, help="numpy repeats of every case (the speed-up)")
    args = ap.parse_args(argv)
    info = C.machine_info()

    from fastslam_lite.model.environments import make_world

    base_world = make_world(ENVIRONMENT, 25)
    tmp = Path(tempfile.mkdtemp(prefix="fastslam-bench-maps-"))
    try:
        cases = []
        for n in PARTICLES:
            # The wrappers' cost matters below N = 3,000: the split comes from an extra run there.
            cases += C.engine_pair({**BASE, "environment": ENVIRONMENT, "landmarks": 25, "particles": n,
                                    "repeats": args.repeats if n <= 1_000 else args.large_repeats,
                                    "phases": "separate" if n <= 1_000 else "measured"}, args.numpy_repeats)
        m_specs = []
        for layout in ("far", "along"):
            for m in MAP_SIZES:
                extra = m - base_world.n_landmarks
                add = (far_landmarks(base_world, extra) if layout == "far"
                       else along_path_landmarks(base_world, extra))
                path = C.write_world(tmp / f"env1-{layout}-{m}.csv", base_world.waypoints,
                                     np.vstack([base_world.landmarks, add]))
                m_specs.append(layout)
                cases += C.engine_pair({**BASE, "map_path": str(path), "particles": 100, "repeats": args.repeats,
                                        "phases": "separate"}, args.numpy_repeats)
        results = [C.summarise(r) for r in C.run_cases(cases, log=print)]
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    rows = [C.compare(k, p) for k, p in zip(results[::2], results[1::2])]
    for r in rows:
        r["repeats_both"] = f"{r['repeats']} / {r['np_repeats']}"

    # ------------------------------------------------------------------ N
    n_rows = rows[:len(PARTICLES)]
    ns = np.array([r["particles"] for r in n_rows], float)
    big = ns >= 1_000
    steps = n_rows[0]["steps"]
    n_obs = steps // 8
    fits = {}
    for label, key in (("median wall", "filter_s"), ("min wall", "filter_min_s"), ("median CPU", "cpu_s")):
        ts = np.array([r[key] for r in n_rows])
        b, a = np.polyfit(ns, ts, 1)
        fit = a + b * ns
        fits[label] = {"slope_big": loglog_slope(ns[big], ts[big]), "slope_all": loglog_slope(ns, ts), "a": a, "b": b,
                       "r2": 1 - np.sum((ts - fit) ** 2) / np.sum((ts - ts.mean()) ** 2),
                       "resid": float(np.max(np.abs(ts - fit) / ts))}
    phase_slopes = {k: loglog_slope(ns[big], [r[f"{k}_s"] for r, keep in zip(n_rows, big) if keep])
                    for k in PHASE_KEYS}
    for s in n_rows:
        print(f"N={s['particles']:>6}: {s['filter_s']:.3f} s, {s['us_per_pstep']:.3f} µs/particle-step, "
              f"speed-up {s['speedup']:.1f}x, peak RSS {s['peak_rss_mib']:.0f} MiB", flush=True)

    # ------------------------------------------------------------------ M
    m_rows = []
    for layout, r in [(layout, n_rows[0]) for layout in ("far", "along")] + list(zip(m_specs, rows[len(PARTICLES):])):
        s = {**r, "layout": layout}
        obs = s["observed"] * s["particles"]  # particle-observations (update or initialise)
        for suffix in ("", "_min"):
            s[f"update_per_obs{suffix}_us"] = s[f"update{suffix}_s"] / obs * 1e6 if obs else float("nan")
            s[f"resample_per_event{suffix}_ms"] = (s[f"resample{suffix}_s"] / s["resamplings"] * 1e3
                                                   if s["resamplings"] else float("nan"))
        s["obs_per_step"] = s["observed"] / n_obs
        m_rows.append(s)
    m_rows.sort(key=lambda r: (r["layout"] != "far", r["landmarks"]))
    for s in m_rows[1:]:
        print(f"{s['layout']:>5} M={s['landmarks']:>5}: {s['filter_s']:.3f} s, speed-up {s['speedup']:.1f}x, "
              f"peak RSS {s['peak_rss_mib']:.0f} MiB", flush=True)

    # The statements below compare cases on their fastest repeat (see _common.summarise).
    def minkey(key):
        for suffix in ("_us", "_ms", "_s"):
            if key.endswith(suffix):
                return key[: -len(suffix)] + "_min" + suffix
        return key

    def of(layout):
        return {r["landmarks"]: r for r in m_rows if r["layout"] == layout}

    def m_slope(layout, key):
        rows_ = of(layout).values()
        return loglog_slope([r["landmarks"] for r in rows_], [r[minkey(key)] for r in rows_])

    def ratio(layout, key):
        rows_ = of(layout)
        return rows_[MAP_SIZES[-1]][minkey(key)] / rows_[25][minkey(key)]

    def flat(r):
        """Words for a ratio of per-unit costs between M = 25 and M = 1,000 (within 25 %: noise here)."""
        return "does not depend on the map size" if 0.8 <= r <= 1.25 else (
            "grows with the map size" if r > 1.25 else "falls with the map size")

    # ------------------------------------------------------------------ write
    out = ["## Scaling (`bench_scaling.py`)\n\n", C.machine_header(info), "\n"]
    out.append(f"### Time against N\n\nEnvironment {ENVIRONMENT}, 25 landmarks, miss rate 0.25, one variant "
               f"(`original`), seed 0, 3 laps ({steps:,} control steps).  Compiled filter: median of {args.repeats} "
               f"repeats for N <= 1,000, {args.large_repeats} at N = 3,000 and 10,000; numpy filter: "
               f"{args.numpy_repeats} (*repeats* = compiled / numpy); every repeat in a fresh process after an untimed "
               "kernel load and 1-particle warm-up, all cases of this script interleaved in rounds.  *CPU*: the "
               "filter's process CPU time.  Phase columns (compiled): µs per particle-step, for N <= 1,000 from an "
               "extra run with the timing wrappers.  *speed-up* = numpy / compiled filter s.\n\n")
    out.append(C.md_table(n_rows, [
        ("particles", "N"), ("repeats_both", "repeats"), ("filter_s", "compiled s"), ("filter_min_s", "min"),
        ("filter_max_s", "max"), ("cpu_s", "CPU s"), ("us_per_pstep", "µs / particle-step"),
        ("cpu_us_per_pstep", "CPU µs / particle-step")] + [(f"{k}_us", h) for k, h in C.PHASE_COLUMNS] + [
        ("np_filter_s", "numpy s"), ("speedup", "speed-up"), ("identical", "identical"),
        ("peak_rss_mib", "peak RSS MiB"),
    ]))
    fw, fc = fits["median wall"], fits["median CPU"]
    out.append(
        f"\n- log-log slope of the compiled filter's time on N over N = 1,000-10,000: **{fw['slope_big']:.2f}** "
        f"(median wall), {fits['min wall']['slope_big']:.2f} (min wall), {fc['slope_big']:.2f} (CPU); over "
        f"N = 100-10,000: {fw['slope_all']:.2f} / {fits['min wall']['slope_all']:.2f} / {fc['slope_all']:.2f} "
        "(1 = proportional).\n"
        f"- Fit `t = a + b N` over all five points (median wall): a = {fw['a'] * 1e3:.1f} ms fixed per run (about "
        f"{fw['a'] / n_obs * 1e6:.0f} µs per observation step, the same for any N), b = {fw['b'] * 1e3:.4f} ms per "
        f"particle per run = {fw['b'] / steps * 1e6:.3f} µs per particle-step; R^2 = {fw['r2']:.4f}, largest relative "
        f"residual {fw['resid'] * 100:.0f} %.  On CPU time: a = {fc['a'] * 1e3:.1f} ms, {fc['b'] / steps * 1e6:.3f} µs "
        f"per particle-step, R^2 = {fc['r2']:.4f}, largest residual {fc['resid'] * 100:.0f} %.\n"
        "- Per-phase log-log slopes over N = 1,000-10,000: "
        + ", ".join(f"{h} {phase_slopes[k]:.2f}" for k, h in C.PHASE_COLUMNS[:5]) + ".\n"
        f"- Speed-up numpy / compiled: " + ", ".join(f"{r['speedup']:.1f}x at N = {r['particles']:,}" for r in n_rows)
        + f"; identical tables in every case: {'yes' if all(r['identical'] for r in rows) else 'NO'}.\n")

    out.append(
        "\n### Time against map size\n\nN = 100, environment 1's path and its 25 landmarks plus M - 25 more "
        f"(a map file; M = 25 is the N = 100 row above), miss rate 0.25, `original`, seed 0, compiled median of "
        f"{args.repeats} repeats.  *far*: the extra landmarks are 100-400 m away and never seen (pure size of the "
        "(B, N, M) arrays); *along*: they lie along the path, so the particles' maps hold them and more are "
        "observed per step.  Phase columns: µs per particle-step; *update / obs*: update + misses/policies per "
        "particle-observation (µs, its time / (observations x N)); *resample / event*: resample + map size per "
        "resampling (ms; the kernel also counts the map sizes at every step).\n\n")
    out.append(C.md_table(m_rows, [
        ("layout", "layout"), ("landmarks", "M"), ("filter_s", "compiled s"), ("cpu_s", "CPU s"),
        ("us_per_pstep", "µs / particle-step")] + [(f"{k}_us", h) for k, h in C.PHASE_COLUMNS[:5]] + [
        ("update_per_obs_us", "update / obs"), ("obs_per_step", "obs / step"), ("checks", "exact checks"),
        ("resample_per_event_ms", "resample / event ms"), ("resamplings", "resamplings"),
        ("np_filter_s", "numpy s"), ("speedup", "speed-up"), ("identical", "identical"),
        ("peak_rss_mib", "peak RSS MiB"), ("estimate_mib", "estimate MiB"),
    ]))
    out.append("\nThe same cases in seconds per run (compiled, timed run)." + C.split_note() + "\n\n")
    out.append(C.md_table(m_rows, [("layout", "layout"), ("landmarks", "M"), ("split_total_s", "total s")]
                          + [(f"{k}_s", h) for k, h in C.PHASE_COLUMNS]))
    lo, hi = of("far")[25], of("far")[MAP_SIZES[-1]]
    out.append(
        "\nRatios and slopes below compare the cases' fastest repeats (other processes only add time, so "
        "minima are steadier than medians on this shared machine); the tables show medians.\n"
        f"\n- **predict + expected set** per particle-step {flat(ratio('far', 'predict_us'))} (far layout): "
        f"{ratio('far', 'predict_us'):.2f}x from M = 25 to 1,000 (log-log slope {m_slope('far', 'predict_us'):.2f}); "
        f"along the path {ratio('along', 'predict_us'):.2f}x (slope {m_slope('along', 'predict_us'):.2f}), where "
        "every landmark near the path becomes a candidate for the exact in-view test (exact checks "
        f"{of('along')[25]['checks']:,} -> {of('along')[MAP_SIZES[-1]]['checks']:,}; far layout "
        f"{lo['checks']:,} -> {hi['checks']:,}).\n"
        f"- **update + misses/policies** per particle-observation {flat(ratio('far', 'update_per_obs_us'))} (far "
        f"layout): {ratio('far', 'update_per_obs_us'):.2f}x (far, slope {m_slope('far', 'update_per_obs_us'):.2f}) and "
        f"{ratio('along', 'update_per_obs_us'):.2f}x (along, slope {m_slope('along', 'update_per_obs_us'):.2f}) from "
        f"M = 25 to 1,000; along the path {ratio('along', 'obs_per_step'):.0f}x as many landmarks are observed per "
        "step.\n"
        f"- **resample + map size** per resampling: {ratio('far', 'resample_per_event_ms'):.1f}x (far, slope "
        f"{m_slope('far', 'resample_per_event_ms'):.2f}) / {ratio('along', 'resample_per_event_ms'):.1f}x (along) "
        "from M = 25 to 1,000: it copies every resampled particle's whole (M-sized) map arrays and counts every "
        "map's size at every step (B x N x M per step), so it is the part that grows with the map.\n"
        f"- **weights + estimate** (far): {lo['weights_min_s'] * 1e3:.1f} -> {hi['weights_min_s'] * 1e3:.1f} ms per run "
        f"(the best particle's map RMSE runs over M); **other**: {lo['other_min_s'] * 1e3:.1f} -> "
        f"{hi['other_min_s'] * 1e3:.1f} ms (noise draws {lo['noise_min_s'] * 1e3:.1f} -> {hi['noise_min_s'] * 1e3:.1f}, "
        f"numpy between kernels and Python {lo['between_min_s'] * 1e3:.1f} -> {hi['between_min_s'] * 1e3:.1f}).\n"
        f"- Speed-up numpy / compiled at M = 1,000: {hi['speedup']:.1f}x (far), "
        f"{of('along')[MAP_SIZES[-1]]['speedup']:.1f}x (along); at M = 25 {lo['speedup']:.1f}x.\n"
        f"- Peak RSS (compiled): {lo['peak_rss_mib']:.0f} MiB at M = 25 and {hi['peak_rss_mib']:.0f} MiB at M = 1,000 "
        f"(N = 100; the package's estimate with room for resampling is {hi['estimate_mib']:.0f} MiB there, so the "
        f"growth is mostly the simulated measurements, arrays of observation steps x M); at N = 10,000 x 25 "
        f"landmarks it is {n_rows[-1]['peak_rss_mib']:.0f} MiB.  {n_rows[0]['base_rss_mib']:.0f} MiB is the "
        "interpreter with numpy/pandas/scipy/numba and the loaded kernels before any run.\n")
    C.write_section("bench_scaling", "".join(out))
    print(f"wrote {C.RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
