"""Scaling: filter time against the particle count N and against the map size M, with peak memory.

* N = 100, 300, 1,000, 3,000, 10,000 (environment 1, 25 landmarks, one variant 'original', seed 0).
* M = 25, 100, 300, 1,000 landmarks at N = 100, in two layouts built on environment 1 (its own 25
  landmarks first, then M - 25 more, written as a map file):

  - ``far``: the extra landmarks lie 100-400 m from the loop, never in view.  The filter's arrays
    (B, N, M) grow, the observations do not: the pure map-size effect.
  - ``along``: the extra landmarks lie along the true path (1-4 m either side, uniform in arc length,
    without the study's one-pass checks), so every particle's map holds them and the number of
    observations per step grows with M as well.

Every case runs in its own process (its peak RSS is its own); cases of N <= 1,000 (and every map-size
case) are repeated 5 times, N = 3,000 and 10,000 3 times (medians).  Cost in N is checked with a least-squares slope on log-log axes (1 = linear) and a fit
``t = a + b N`` (a = fixed cost per run, b = marginal cost per particle).

    .venv/bin/python benchmarks/bench_scaling.py [--repeats 5] [--mid-repeats 3] [--large-repeats 3]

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
MAP_SIZES = (25, 100, 300, 1_000)
ENVIRONMENT = "1"
BASE = {"miss_rate": 0.25, "seeds": [0], "variants": ["original"], "laps": 3, "noise": True}
PHASE_KEYS = ("predict", "update", "expected-set", "resample", "other")


def along_path_landmarks(world, extra: int, seed: int = 0) -> np.ndarray:
    """``extra`` landmarks 1-4 m either side of lap 2 of the world's true path, uniform in arc length."""
    from fastslam_lite.vehicle import simulate_truth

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
    ap.add_argument("--repeats", type=int, default=5, help="repeats of the N <= 1,000 and map-size cases (median)")
    ap.add_argument("--mid-repeats", type=int, default=3, help="repeats of the N = 3,000 case")
    ap.add_argument("--large-repeats", type=int, default=3, help="repeats of the N = 10,000 case")
    args = ap.parse_args(argv)
    info = C.machine_info()

    from fastslam_lite.environments import make_world

    base_world = make_world(ENVIRONMENT, 25)
    tmp = Path(tempfile.mkdtemp(prefix="fastslam-bench-maps-"))
    try:
        n_cases = [{**BASE, "environment": ENVIRONMENT, "landmarks": 25, "particles": n,
                    "repeats": args.repeats if n <= 1_000 else args.mid_repeats if n <= 3_000 else args.large_repeats}
                   for n in PARTICLES]
        m_specs, m_cases = [], []
        for layout in ("far", "along"):
            for m in MAP_SIZES:
                extra = m - base_world.n_landmarks
                add = (far_landmarks(base_world, extra) if layout == "far"
                       else along_path_landmarks(base_world, extra))
                path = C.write_world(tmp / f"env1-{layout}-{m}.csv", base_world.waypoints,
                                     np.vstack([base_world.landmarks, add]))
                m_specs.append(layout)
                m_cases.append({**BASE, "map_path": str(path), "particles": 100, "repeats": args.repeats})
        results = C.run_cases(n_cases + m_cases, log=print)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    # ------------------------------------------------------------------ N
    n_rows = [C.summarise(r) for r in results[:len(n_cases)]]
    ns = np.array([r["particles"] for r in n_rows], float)
    big = ns >= 1_000
    steps = n_rows[0]["steps"]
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
              f"peak RSS {s['peak_rss_mib']:.0f} MiB", flush=True)

    # ------------------------------------------------------------------ M
    m_rows = []
    for layout, res in zip(m_specs, results[len(n_cases):]):
        s = C.summarise(res)
        s["layout"] = layout
        obs = s["observed"] * s["particles"]  # particle-observations (update or initialise)
        s["update_per_obs_us"] = s["update_s"] / obs * 1e6 if obs else float("nan")
        s["update_per_obs_min_us"] = s["update_min_s"] / obs * 1e6 if obs else float("nan")
        s["obs_per_step"] = s["observed"] / (s["steps"] // 8)
        s["resample_per_event_ms"] = (s["resample_s"] / s["resamplings"] * 1e3 if s["resamplings"]
                                      else float("nan"))
        s["resample_per_event_min_ms"] = (s["resample_min_s"] / s["resamplings"] * 1e3 if s["resamplings"]
                                          else float("nan"))
        m_rows.append(s)
        print(f"{layout:>5} M={s['landmarks']:>5}: {s['filter_s']:.3f} s, predict {s['predict_us']:.3f} µs/p-step, "
              f"update {s['update_per_obs_us']:.3f} µs/particle-observation, "
              f"peak RSS {s['peak_rss_mib']:.0f} MiB", flush=True)

    # The statements below compare cases on their fastest repeat (see _common.summarise).
    def minkey(key):
        for suffix in ("_us", "_ms", "_s"):
            if key.endswith(suffix) and key != "obs_per_step":
                return key[: -len(suffix)] + "_min" + suffix
        return key

    def m_slope(layout, key):
        key = minkey(key)
        rows = [r for r in m_rows if r["layout"] == layout]
        return loglog_slope([r["landmarks"] for r in rows], [r[key] for r in rows])

    def flat(r):
        """Words for a ratio of per-unit costs between M = 25 and M = 1,000 (within 25 %: noise here)."""
        return "does not depend on the map size" if 0.8 <= r <= 1.25 else (
            "grows with the map size" if r > 1.25 else "falls with the map size")

    def ratio(layout, key):
        key = minkey(key)
        rows = {r["landmarks"]: r for r in m_rows if r["layout"] == layout}
        return rows[MAP_SIZES[-1]][key] / rows[MAP_SIZES[0]][key]

    # ------------------------------------------------------------------ write
    out = ["## Scaling (`bench_scaling.py`)\n\n", C.machine_header(info), "\n"]
    out.append(f"### Time against N\n\nEnvironment {ENVIRONMENT}, 25 landmarks, miss rate 0.25, one variant "
               f"(`original`), seed 0, 3 laps ({steps:,} control steps).  Median of {args.repeats} repeats for "
               f"N <= 1,000, {args.mid_repeats} at N = 3,000, {args.large_repeats} at N = 10,000; every repeat in a "
               "fresh process after an untimed 1-particle warm-up, all cases of this script interleaved in "
               "rounds.  *CPU*: the filter's process CPU time.  Phase columns: µs per particle-step.\n\n")
    out.append(C.md_table(n_rows, [
        ("particles", "N"), ("repeats", "repeats"), ("filter_s", "filter s"), ("filter_min_s", "min"),
        ("filter_max_s", "max"), ("cpu_s", "CPU s"), ("us_per_pstep", "µs / particle-step"),
        ("cpu_us_per_pstep", "CPU µs / particle-step"), ("predict_us", "predict"),
        ("update_us", "update"), ("expected-set_us", "expected-set"), ("resample_us", "resample"),
        ("other_us", "other"), ("noise_s", "noise draws s"), ("peak_rss_mib", "peak RSS MiB"),
    ]))
    fw, fc = fits["median wall"], fits["median CPU"]
    out.append(
        f"\n- log-log slope of filter time on N over N = 1,000-10,000: **{fw['slope_big']:.2f}** (median wall), "
        f"{fits['min wall']['slope_big']:.2f} (min wall), {fc['slope_big']:.2f} (CPU); over N = 100-10,000: "
        f"{fw['slope_all']:.2f} / {fits['min wall']['slope_all']:.2f} / {fc['slope_all']:.2f} (1 = proportional).  "
        "Below 1 because of a fixed cost per run, not a sub-linear term: the cost is affine in N (next line) and "
        "tends to proportional as N grows.\n"
        f"- Fit `t = a + b N` over all five points (median wall): a = {fw['a']:.3f} s fixed per run (about "
        f"{fw['a'] / (steps // 8) * 1e3:.2f} ms per observation step, the same for any N: Python and numpy call overhead), "
        f"b = {fw['b'] * 1e3:.3f} ms per particle per run = {fw['b'] / steps * 1e6:.3f} µs per particle-step; "
        f"R^2 = {fw['r2']:.4f}, largest relative residual {fw['resid'] * 100:.0f} %.  On CPU time: a = {fc['a']:.3f} s, "
        f"{fc['b'] / steps * 1e6:.3f} µs per particle-step, R^2 = {fc['r2']:.4f}, largest residual "
        f"{fc['resid'] * 100:.0f} %.\n"
        "- Per-phase log-log slopes over N = 1,000-10,000: "
        + ", ".join(f"{k} {v:.2f}" for k, v in phase_slopes.items()) + ".\n")

    out.append(
        "\n### Time against map size\n\nN = 100, environment 1's path and its 25 landmarks plus M - 25 more "
        f"(a map file), miss rate 0.25, `original`, seed 0, median of {args.repeats} repeats.  *far*: the extra "
        "landmarks are 100-400 m away and never seen (pure size of the (B, N, M) arrays); *along*: they lie "
        "along the path, so the particles' maps hold them and more are observed per step.  predict, "
        "expected-set, resample, other: µs per particle-step; *update / obs*: µs per particle-observation "
        "(`observe_landmarks` time / (observations x N)); *resample / event*: ms per resampling.\n\n")
    out.append(C.md_table(m_rows, [
        ("layout", "layout"), ("landmarks", "M"), ("filter_s", "filter s"), ("cpu_s", "CPU s"),
        ("us_per_pstep", "µs / particle-step"),
        ("predict_us", "predict"), ("update_us", "update"), ("update_per_obs_us", "update / obs"),
        ("obs_per_step", "obs / step"), ("expected-set_us", "expected-set"), ("checks", "exact checks"),
        ("resample_us", "resample"), ("resample_per_event_ms", "resample / event ms"), ("resamplings", "resamplings"),
        ("other_us", "other"), ("peak_rss_mib", "peak RSS MiB"), ("estimate_mib", "estimate MiB"),
    ]))
    out.append("\nThe same cases in seconds per run, \"other\" broken down as in `bench_filter.py`:\n\n")
    out.append(C.md_table(m_rows, [
        ("layout", "layout"), ("landmarks", "M"), ("filter_s", "total s"), ("filter_min_s", "min"),
        ("filter_max_s", "max"), ("predict_s", "predict"), ("update_s", "update"),
        ("expected-set_s", "expected-set"), ("resample_s", "resample"), ("other_s", "other"),
        ("misses_s", "misses"), ("weights+estimate_s", "weights+estimate"), ("map-size record_s", "map-size record"),
        ("remainder_s", "remainder"),
    ]))
    far = {r["landmarks"]: r for r in m_rows if r["layout"] == "far"}
    lo, hi = far[MAP_SIZES[0]], far[MAP_SIZES[-1]]
    out.append(
        "\nRatios and slopes below compare the cases' fastest repeats (other processes only add time, so "
        "minima are steadier than medians on this shared machine); the tables show medians.\n"
        f"\n- **predict** {flat(ratio('far', 'predict_us'))} (far layout): {ratio('far', 'predict_us'):.2f}x from "
        f"M = 25 to 1,000 (log-log slope {m_slope('far', 'predict_us'):.2f}); along the path "
        f"{ratio('along', 'predict_us'):.2f}x (slope {m_slope('along', 'predict_us'):.2f}), although predict "
        "touches only the poses.\n"
        f"- **update** per particle-observation {flat(ratio('far', 'update_per_obs_us'))} (far layout): "
        f"{ratio('far', 'update_per_obs_us'):.2f}x (far, slope "
        f"{m_slope('far', 'update_per_obs_us'):.2f}) and {ratio('along', 'update_per_obs_us'):.2f}x (along, slope "
        f"{m_slope('along', 'update_per_obs_us'):.2f}) from M = 25 to 1,000; per particle-step update grows "
        f"{ratio('along', 'update_us'):.1f}x in the along layout because {ratio('along', 'obs_per_step'):.0f}x as "
        "many landmarks are observed per step; per observation it gets cheaper there, since the fixed cost of "
        "each call is shared by more observations.\n"
        f"- **expected-set**: {ratio('far', 'expected-set_us'):.2f}x (far) / {ratio('along', 'expected-set_us'):.2f}x "
        f"(along) from M = 25 to 1,000.  Never-seen landmarks are ruled out by the cheap bound: the exact checks "
        f"{'stay at ' + format(lo['checks'], ',') if lo['checks'] == hi['checks'] else 'go from ' + format(lo['checks'], ',') + ' to ' + format(hi['checks'], ',')} in the far layout; in the along layout every landmark near "
        "the path becomes a candidate, and the exact checks grow with the number of landmarks near the vehicle.\n"
        f"- **resample** per resampling event: {ratio('far', 'resample_per_event_ms'):.1f}x (far, slope "
        f"{m_slope('far', 'resample_per_event_ms'):.2f}) / {ratio('along', 'resample_per_event_ms'):.1f}x (along) "
        "from M = 25 to 1,000: it copies every particle's whole (M-sized) map arrays, so it is the part that "
        "grows with the map.\n"
        f"- **other** (far layout): {lo['other_min_s']:.3f} s at M = 25, {hi['other_min_s']:.3f} s at M = 1,000; of it the "
        f"per-step `map_size` record (a sum over the (B, N, M) existence array) {lo['map-size record_min_s']:.3f} -> "
        f"{hi['map-size record_min_s']:.3f} s, misses {lo['misses_min_s']:.3f} -> {hi['misses_min_s']:.3f} s, weights+estimate "
        f"{lo['weights+estimate_min_s']:.3f} -> {hi['weights+estimate_min_s']:.3f} s, remainder {lo['remainder_min_s']:.3f} -> "
        f"{hi['remainder_min_s']:.3f} s.\n"
        f"- Peak RSS: {lo['peak_rss_mib']:.0f} MiB at M = 25 and {hi['peak_rss_mib']:.0f} MiB at M = 1,000 (N = 100; "
        f"the particle arrays themselves are about {hi['estimate_mib'] / 3:.0f} MiB there, the package's estimate "
        f"with room for resampling {hi['estimate_mib']:.0f} MiB, so the growth is mostly the simulated measurements, "
        f"arrays of observation steps x M); at N = 10,000 x 25 landmarks it is {n_rows[-1]['peak_rss_mib']:.0f} MiB.  "
        f"{n_rows[0]['base_rss_mib']:.0f} MiB is the interpreter with numpy/pandas/scipy before any run.\n")
    C.write_section("bench_scaling", "".join(out))
    print(f"wrote {C.RESULTS}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
