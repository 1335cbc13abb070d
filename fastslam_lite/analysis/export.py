"""Export run tables to formats other tools read: TUM trajectories for ``evo``.

A TUM trajectory file has one pose per line, ``timestamp tx ty tz qx qy qz qw``; our planar pose
``(x, y, phi)`` becomes ``tz = 0`` and the yaw quaternion ``(0, 0, sin(phi/2), cos(phi/2))``.
Compare with, for example, ``evo_ape tum truth.tum estimate.tum``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from fastslam_lite.files import atomic_target


def tum_lines(time, x, y, heading):
    """Format planar poses as TUM lines; arrays of shape (T,) -> list of T strings."""
    half = np.asarray(heading) / 2.0
    rows = np.column_stack([time, x, y, np.zeros_like(half), np.zeros_like(half), np.zeros_like(half),
                            np.sin(half), np.cos(half)])
    return [" ".join(f"{v:.9f}" for v in row) for row in rows]


def write_tum(df: pd.DataFrame, directory, variant: str, seed: int, estimate: str = "est",
              association: str | None = None) -> tuple[Path, Path]:
    """Write one run's true and estimated trajectories as TUM files; returns (truth, estimate) paths.

    Parameters
    ----------
    df : DataFrame
        A run table (:data:`fastslam_lite.experiment.records.SCHEMA`).
    variant, seed : the run to export.
    estimate : {'est', 'mean'}
        The highest-weight particle (``*_est``) or the weighted mean (``*_mean``).
    association : {'known', 'unknown'}, optional
        The run's data association; needed when the table holds the variant with both.
    """
    if estimate not in ("est", "mean"):
        raise ValueError(f"estimate: unknown {estimate!r}; allowed: est, mean")
    run = df[(df["variant"] == variant) & (df["seed"] == seed)]
    modes = sorted(set(run["association"]))
    if association is None and len(modes) > 1:
        raise ValueError(f"association: the table holds {variant!r}, seed {seed} with {' and '.join(modes)} "
                         "association; give one (--association)")
    if association is not None:
        run = run[run["association"] == association]
    if run.empty:
        have = sorted(set(zip(df["variant"], df["association"], df["seed"])))
        raise ValueError(f"variant/seed: no run {variant!r}, seed {seed}"
                         + (f", {association} association" if association else "") + f" in the table; it holds {have}")
    run = run.sort_values("step")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    mode = f"_{association}" if association else ""
    stem = f"{run['environment'].iloc[0]}_{variant}{mode}_seed{seed}"
    paths = []
    for kind, cols in (("truth", ("x_true", "y_true", "heading_true")),
                       (estimate, (f"x_{estimate}", f"y_{estimate}", f"heading_{estimate}"))):
        path = directory / f"{stem}_{kind}.tum"
        lines = tum_lines(run["time"].to_numpy(), *(run[c].to_numpy() for c in cols))
        with atomic_target(path) as tmp:
            tmp.write_text("\n".join(lines) + "\n")
        paths.append(path)
    return paths[0], paths[1]
