"""Reading the data sets' whitespace-separated text tables, plain (``.dat``) or xz-compressed
(``.dat.xz``), with errors that name the file.

Both data sets ship as ``.dat`` text (``#`` comments, columns separated by blanks); the copies at
``../shared/datasets`` are the same text compressed with xz.  :func:`find_table` looks for both
spellings, :func:`read_table` checks the column count and that every value is a finite number.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from fastslam_lite.errors import DatasetError

#: The spellings of one table, in the order they are looked for.
SUFFIXES = (".dat", ".dat.xz")


def find_table(folder, stem: str) -> Path:
    """The path of table ``stem`` in ``folder``: ``stem.dat`` or, failing that, ``stem.dat.xz``.

    Raises
    ------
    DatasetError
        If ``folder`` is not a folder or holds neither file (the message names both).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"folder: {str(folder)!r} is not a folder (looking for {stem}.dat)")
    for suffix in SUFFIXES:
        path = folder / f"{stem}{suffix}"
        if path.is_file():
            return path
    names = " or ".join(f"{stem}{s}" for s in SUFFIXES)
    raise DatasetError(f"{names}: no such file in {str(folder)!r}")


def read_table(folder, stem: str, columns: int) -> np.ndarray:
    """Read table ``stem`` of ``folder`` as a float array of ``columns`` columns.

    Parameters
    ----------
    folder : str or Path
    stem : str
        File name without ``.dat`` / ``.dat.xz``.
    columns : int
        The number of columns the format documents.

    Returns
    -------
    (N, columns) float ndarray
        The rows in file order (comments and blank lines skipped).

    Raises
    ------
    DatasetError
        Missing file, ragged or wrong column count, a value that is not a finite number, or no rows;
        the message names the file.
    """
    path = find_table(folder, stem)
    try:
        frame = pd.read_csv(path, comment="#", sep=r"\s+", header=None)
    except pd.errors.EmptyDataError:
        raise DatasetError(f"{path}: no data rows") from None
    except (pd.errors.ParserError, UnicodeDecodeError, OSError, EOFError) as e:
        # A ragged row ("Expected 4 fields in line 9, saw 5") or a damaged xz stream.
        raise DatasetError(f"{path}: cannot be read as a table of {columns} columns ({e})") from None
    if frame.shape[0] == 0:
        raise DatasetError(f"{path}: no data rows")
    if frame.shape[1] != columns:
        raise DatasetError(f"{path}: expected {columns} columns, found {frame.shape[1]}")
    values = frame.apply(pd.to_numeric, errors="coerce").to_numpy(dtype=float)
    bad = ~np.isfinite(values)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        raise DatasetError(f"{path}: data row {row + 1}, column {col + 1}: {frame.iat[row, col]!r} is not "
                           f"a finite number (or the row has fewer than {columns} columns)")
    return values


def check_time_order(path_label: str, time: np.ndarray, strict: bool = False) -> None:
    """Raise :class:`DatasetError` if ``time`` (N,) decreases (or, with ``strict``, repeats).

    The message names ``path_label`` and the first offending data row (1-based).
    """
    step = np.diff(time)
    bad = np.flatnonzero(step <= 0 if strict else step < 0)
    if bad.size:
        k = bad[0] + 1
        word = "does not increase" if strict else "decreases"
        raise DatasetError(f"{path_label}: time {word} at data row {k + 1} "
                           f"({time[k - 1]!r} then {time[k]!r})")


def read_log(folder, stem: str, columns: int) -> np.ndarray:
    """:func:`read_table` of a log whose first column is time, checked not to decrease."""
    table = read_table(folder, stem, columns)
    check_time_order(str(find_table(folder, stem)), table[:, 0])
    return table


def first_of_each_time(table: np.ndarray) -> np.ndarray:
    """The rows of a time-ordered ``table`` (N, m) whose time differs from the previous row's."""
    keep = np.ones(len(table), dtype=bool)
    keep[1:] = np.diff(table[:, 0]) > 0
    return table[keep]
