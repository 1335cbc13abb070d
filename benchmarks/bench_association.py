"""What unknown data association costs: known against unknown association, per particle-step.

Environment 5, 50 landmarks, miss rate 0.25, no clutter, Pd = 1, the four methods of the dynamic
study in one batch, one seed, at N = 100 and N = 1,000; known and unknown association interleaved
repeat by repeat in this one process (after a warm-up that loads the compiled kernels), median of
``--repeats``.  Issue 13's target: unknown costs at most 2x known at both N.

    .venv/bin/python benchmarks/bench_association.py [--repeats 5]

Writes the ``bench_association`` section of benchmarks/results.md.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import _common as C  # noqa: E402

from fastslam_lite.experiment.config import ExperimentConfig  # noqa: E402
from fastslam_lite.experiment.run import run_configuration
from fastslam_lite.slam.filter import warm_up  # noqa: E402

METHODS = ("original", "counter", "ellipse", "existence")
TARGET_RATIO = 2.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    info = C.machine_info()
    warm_up()
    rows = []
    for n in (100, 1000):
        times = {"known": [], "unknown": []}
        steps = None
        for _ in range(args.repeats):
            for mode in times:
                config = ExperimentConfig(environment="5", landmarks=50, miss_rate=0.25, seeds=1, particles=n,
                                          variants=METHODS, association=mode)
                df = run_configuration(config)
                times[mode].append(df.attrs["seconds"])
                steps = int(df["step"].max())
        particle_steps = len(METHODS) * n * steps
        known, unknown = (statistics.median(times[m]) for m in ("known", "unknown"))
        rows.append({"N": n, "known_s": known, "unknown_s": unknown,
                     "known_us": 1e6 * known / particle_steps, "unknown_us": 1e6 * unknown / particle_steps,
                     "ratio": unknown / known, "met": "met" if unknown / known <= TARGET_RATIO else "missed"})
        print(rows[-1], flush=True)
    out = ["## Association cost (`bench_association.py`)\n\n", C.machine_header(info), "\n",
           f"Environment 5, 50 landmarks, p = 0.25, no clutter, Pd = 1; the four methods "
           f"({', '.join(METHODS)}) as one batch of one seed; median of {args.repeats} repeats, known and unknown "
           "interleaved in one process.  Unknown association gates every detection against the map entries "
           "in reach (an entry is opened only if some detection passes cheap range and distance tests that "
           "every pair in the gate passes; the geometry of each particle-entry pair computed once per scan; "
           "the sighting test only where the mean's gate fails), and each of its map slots carries three more "
           "arrays (origin, last consistent sighting, last sighting: 97 bytes a slot against 61), which "
           "resampling copies for the slots in use; its maps are allocated as they fill; the EKF update of an "
           "associated pair reuses the association's geometry.\n\n",
           C.md_table(rows, [("N", "N"), ("known_s", "known s"), ("unknown_s", "unknown s"),
                             ("known_us", "known µs/particle-step"), ("unknown_us", "unknown µs/particle-step"),
                             ("ratio", "unknown / known"), ("met", f"target <= {TARGET_RATIO:g}x")])]
    C.write_section("bench_association", "".join(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
