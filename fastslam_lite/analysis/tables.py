"""Report tables, one writer: :func:`write_table` (a table as CSV, full precision, and Markdown),
and the formatting of the statistics tables (:func:`format_table`, :func:`save_table`,
:func:`show`: short headers, p-values in scientific notation, intervals beside estimates)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from fastslam_lite.files import atomic_write_bytes, atomic_write_text

#: Short headers of the report tables, by column name (other names: underscores become spaces).
SHORT_NAMES = {
    "mean_reference": "original (m)", "mean_method": "method (m)", "t_stat": "t", "t_p": "p", "thesis_p": "thesis p",
    "log_t_stat": "t (log)", "log_t_p": "p (log)", "wilcoxon_stat": "W", "wilcoxon_p": "p (Wilcoxon)",
    "gm_ratio": "gm ratio", "median_ratio": "median ratio", "gm_ci_method": "CI method",
    "share_diverged": "diverged", "cohen_dz": "d_z", "share_worse": "worse in", "tost_p_lower": "p (TOST low)",
    "tost_p_upper": "p (TOST high)", "tost_p": "p (TOST)", "holm_p": "p Holm", "holm_t_p": "p Holm (t)",
    "holm_log_t_p": "p Holm (log)", "conclusion": "verdict", "miss_rate": "miss rate", "configurations": "configs",
    "t_p": "t-test p", "p_verdict": "p (verdict)", "ci_level": "CI level", "equivalence_p": "p (equivalence)",
    "log_mean": "mean log ratio", "log_sd": "sd log ratio",
}


#: Units of the report tables' columns, by the end of the column's name ("(m)" in the header).
UNITS = (("_deg", "°"), ("_error", "m"), ("_rmse", "m"), ("_error_mean", "m"), ("median_time", "s"),
         ("seconds", "s"), ("_m", "m"), ("gospa", "m"))


def header(column) -> str:
    """A column's header: :data:`SHORT_NAMES`, else its name with spaces, with its unit (:data:`UNITS`)."""
    if column in SHORT_NAMES:
        return SHORT_NAMES[column]
    name = str(column)
    for end, unit in UNITS:
        if name.endswith(end):
            stem = name[: -len(end)] if end in ("_deg", "_m") else name
            return f"{stem.replace('_', ' ')} ({unit})"
    return name.replace("_", " ")


#: Columns holding shares in [0, 1], shown as percentages.
SHARE_COLUMNS = ("share_diverged", "share_worse", "identical", "same_lap1", "before_prune")


def is_p_column(name):
    """Whether a column holds p-values: ``p``, ``thesis_p``, ``*_p``, ``*_p_lower`` / ``*_p_upper``,
    ``p_verdict`` (the verdict rule's)."""
    name = str(name)
    return name in ("p", "p_verdict") or name.endswith(("_p", "_p_lower", "_p_upper"))


def setting_text(value) -> str:
    """A setting as a reader writes it: ``10``, ``original, counter``, ``default`` for None (no Python
    reprs on a reader's page)."""
    if value is None:
        return "default"
    if isinstance(value, (list, tuple)):
        return ", ".join(setting_text(v) for v in value) or "none"
    if isinstance(value, dict):
        return "; ".join(f"{k} = {setting_text(v)}" for k, v in value.items()) or "none"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def format_share(share):
    """A share in [0, 1] as a percentage: one decimal below 10 % (``0.6 %``), none above (``89 %``)."""
    if share is None or not np.isfinite(share):
        return ""
    pct = 100 * float(share)
    return f"{pct:.1f} %" if 0 < pct < 10 else f"{pct:.0f} %"


def format_p(p):
    """A p-value with 2 significant digits: ``0.42``, ``0.0013``, then ``8.6e-06`` below 0.001."""
    if p is None or not np.isfinite(p):
        return ""
    return f"{p:.2g}" if p >= 1e-3 else f"{p:.1e}"


def _format_value(value, column, digits):
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        if not np.isfinite(value):
            return ""
        if column == "thesis_p":  # quoted as the thesis reported it
            return f"{value:g}"
        if is_p_column(column):
            return format_p(float(value))
        if column in SHARE_COLUMNS:
            return format_share(value)
        if column == "ci_level":
            from fastslam_lite.analysis.verdicts import format_level

            return format_level(value)
        if "ratio" in column or column.endswith(("_ci_low", "_ci_high")):
            return f"{value:.3f}"
        return f"{value:.{digits}g}"
    return str(value)


def format_table(df, columns=None, digits=4, confidence_level=0.95):
    """A report table of strings: short headers, p-values as :func:`format_p`, intervals beside estimates.

    A column ``X`` with companions ``X_ci_low`` and ``X_ci_high`` (``gm_ratio`` and ``gm_ci_*``,
    ``median_ratio`` and ``median_ci_*``) becomes one column ``"X [95 % CI]"`` reading
    ``"1.028 [1.018, 1.045]"``; the verdict rule's ``ratio`` with ``ratio_low`` and ``ratio_high``
    becomes ``"ratio [CI]"`` (its level is the column ``ci_level``). Ratios and interval bounds get 3 decimals, shares are
    percentages, p-values (:func:`is_p_column`) 2 significant digits, other floats ``digits``
    significant digits, booleans yes / no, NaN an empty cell. Strings are kept whole.

    Parameters
    ----------
    df : pandas.DataFrame
        A table of this module (or any frame).
    columns : sequence of str, optional
        The columns to show, in order (companion interval columns need not be listed).
    digits : int
        Significant digits of other floats.
    confidence_level : float
        Level named in the interval headers.

    Returns
    -------
    pandas.DataFrame
        Strings only, a fresh RangeIndex.
    """
    columns = list(df.columns) if columns is None else list(columns)
    missing = [c for c in columns if c not in df.columns]
    if missing:
        raise ValueError(f"columns: {missing} are not in the table")
    level = f"{100 * confidence_level:g} %"
    out = {}
    for col in columns:
        if col.endswith(("_ci_low", "_ci_high")) or col in ("ratio_low", "ratio_high"):
            continue
        cells = [_format_value(v, col, digits) for v in df[col]]
        head = header(col)
        if col == "ratio" and {"ratio_low", "ratio_high"} <= set(df.columns):
            # The verdict rule's ratio and its interval (analysis.verdicts), whose level is per row.
            low = [_format_value(v, "ratio_low", digits) for v in df["ratio_low"]]
            high = [_format_value(v, "ratio_high", digits) for v in df["ratio_high"]]
            out["ratio [CI]"] = [f"{c} [{lo}, {hi}]" if lo and hi else c for c, lo, hi in zip(cells, low, high)]
            continue
        stem = col[: -len("_ratio")] if col.endswith("_ratio") else None
        if stem and {f"{stem}_ci_low", f"{stem}_ci_high"} <= set(df.columns):
            low = [_format_value(v, f"{stem}_ci_low", digits) for v in df[f"{stem}_ci_low"]]
            high = [_format_value(v, f"{stem}_ci_high", digits) for v in df[f"{stem}_ci_high"]]
            cells = [f"{c} [{lo}, {hi}]" if lo and hi else c for c, lo, hi in zip(cells, low, high)]
            head = f"{head} [{level} CI]"
        out[head] = cells
    return pd.DataFrame(out)


def markdown(shown):
    """A GitHub pipe table of a frame of strings (:func:`format_table`), ``|`` escaped, cells whole."""
    def row(cells):
        return "| " + " | ".join(str(c).replace("|", "\\|").replace("\n", " ") for c in cells) + " |"

    lines = [row(shown.columns), "|" + "|".join(" --- " for _ in shown.columns) + "|"]
    lines += [row(r) for r in shown.itertuples(index=False)]
    return "\n".join(lines) + "\n"


def save_table(df, directory, name, columns=None, **format_kwargs):
    """Write ``directory/name.csv`` (every column, full precision) and ``name.md`` (:func:`format_table`
    of ``columns``), each atomically; returns the two paths."""
    directory = Path(directory)
    csv = atomic_write_bytes(directory / f"{name}.csv", df.to_csv(index=False).encode("utf-8"))
    md = atomic_write_bytes(directory / f"{name}.md",
                            markdown(format_table(df, columns, **format_kwargs)).encode("utf-8"))
    return [csv, md]


def show(df, columns=None, **format_kwargs):
    """:func:`format_table` as a left-aligned pandas Styler without the index, for notebooks (cells
    are never truncated, unlike the plain DataFrame display)."""
    return (format_table(df, columns, **format_kwargs).style.hide(axis="index")
            .set_properties(**{"text-align": "left", "white-space": "pre-wrap"}))


def markdown_table(df: pd.DataFrame, digits: int = 4) -> str:
    """A GitHub pipe table of ``df`` (floats with ``digits`` significant digits)."""
    def cell(v):
        if isinstance(v, float):
            return "" if math.isnan(v) else f"{v:.{digits}g}"
        return str(v).replace("|", "\\|")

    header = [str(c) for c in df.columns]
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in df.itertuples(index=False)]
    return "\n".join(lines) + "\n"


def write_table(df: pd.DataFrame, directory, name: str, digits: int = 4, markdown_columns=None) -> list:
    """Write ``directory/name.csv`` (all columns, full precision) and ``name.md`` (Markdown, the
    ``markdown_columns`` if given), each atomically; returns the two paths."""
    directory = Path(directory)
    csv = atomic_write_text(directory / f"{name}.csv", df.to_csv(index=False))
    shown = df if markdown_columns is None else df[list(markdown_columns)]
    md = atomic_write_text(directory / f"{name}.md", markdown_table(shown, digits))
    return [csv, md]

