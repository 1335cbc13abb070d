"""Helpers of the two benchmark scripts, ``bench.py`` and ``bench_study.py`` (not a benchmark itself).

* :func:`machine_info`, :func:`machine_header`: date, cores, CPU model, RAM, Python and library
  versions, the package measured (its folder, code hash and git commit) and the load average at the
  start, during (:func:`sample_load`) and at the end of a script's run.
* :func:`child_env`, :func:`command`: the environment of a child process, so that it imports the
  package beside these scripts, and the venv's console scripts (``fastslam-lite``).
* :func:`write_section`: replace one script's section of ``benchmarks/results.md``.
* :func:`md_table`, :func:`fmt`: a markdown pipe table and its number format.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
import platform
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results.md"
#: The sections of results.md, in this order; a section of any other name (of a script that no
#: longer exists) is dropped when one is written.
SECTION_ORDER = ("bench", "bench_profile", "bench_study", "bench_study_dynamic", "bench_fastslam2")

PREAMBLE = """# Benchmark results

Written by the scripts in `benchmarks/` (see `benchmarks/README.md`): `make bench` replaces the
section *bench*, `make bench-study` the sections *whole study* and *whole dynamic study*.  Each
section starts with the machine it ran on, the package's code hash and the load average.  The
machine is a shared 2-core VM on which other engineers run tests and sweeps at the same time, so a
time depends on the load; where two engines are compared, both ran in the same script run,
interleaved repeat by repeat, and their ratio is the figure that carries over.
"""


# --------------------------------------------------------------------------- machine


def _cpu_model() -> str:
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown"


def _ram_gib() -> float:
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return int(line.split()[1]) / 2**20
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30


#: 1-minute load averages sampled during a script's run (:func:`sample_load`).
LOADS: list[float] = []


def sample_load() -> None:
    """Record the 1-minute load average now (for :func:`machine_header`'s *during*)."""
    LOADS.append(os.getloadavg()[0])


def machine_info() -> dict:
    """The machine and the package at the start of a script's run.

    Returns
    -------
    dict
        ``date``, ``nproc``, ``cpu``, ``ram_gib``, the versions of Python, numpy, numba and pandas,
        ``package`` (the folder ``fastslam_lite`` was imported from), ``code_hash``
        (:func:`fastslam_lite.experiment.records.code_hash`), ``git_commit``, ``git_dirty`` and
        ``loadavg`` (1, 5, 15 minutes).
    """
    import numba
    import numpy
    import pandas

    import fastslam_lite
    from fastslam_lite.experiment import records

    prov = records.provenance()
    return {
        "date": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "nproc": len(os.sched_getaffinity(0)),
        "cpu": _cpu_model(),
        "ram_gib": round(_ram_gib(), 1),
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "numba": numba.__version__,
        "pandas": pandas.__version__,
        "package": str(Path(fastslam_lite.__file__).resolve().parent),
        "code_hash": records.code_hash(),
        "git_commit": prov["git_commit"],
        "git_dirty": prov["git_dirty"],
        "loadavg": os.getloadavg(),
    }


def machine_header(info: dict) -> str:
    """Markdown bullet lines: ``info`` (:func:`machine_info`), the loads sampled since and the
    load average now (the end of the run)."""
    end = os.getloadavg()
    commit = (f"git commit `{info['git_commit'][:12]}`{' with uncommitted changes' if info['git_dirty'] else ''}"
              if info["git_commit"] else "git commit unknown")
    during = (f"; sampled {len(LOADS)} time{'s' if len(LOADS) != 1 else ''} during the run: max {max(LOADS):.2f} (the benchmark itself "
              "accounts for about 1; above 2 another process competed for the 2 cores)") if LOADS else ""
    return (
        f"- date: {info['date']}\n"
        f"- machine: {info['nproc']} cores (`os.sched_getaffinity`), CPU {info['cpu']}, RAM {info['ram_gib']} GiB\n"
        f"- Python {info['python']}, numpy {info['numpy']}, numba {info['numba']}, pandas {info['pandas']}\n"
        f"- package: `{info['package']}`, code hash `{info['code_hash']}`, {commit}\n"
        f"- load average (1/5/15 min) at start {'/'.join(f'{v:.2f}' for v in info['loadavg'])}, "
        f"at end {'/'.join(f'{v:.2f}' for v in end)}{during}\n"
    )


def child_env() -> dict:
    """``os.environ`` with :data:`ROOT` first on ``PYTHONPATH``: a child process (``python``, the
    ``fastslam-lite`` command, papermill's kernels) imports the package beside these scripts, whatever
    folder the venv installed."""
    path = os.environ.get("PYTHONPATH")
    return {**os.environ, "PYTHONPATH": str(ROOT) + (os.pathsep + path if path else "")}


def command(name: str) -> Path:
    """The venv's console script ``name`` (beside this interpreter), e.g. ``fastslam-lite``."""
    exe = Path(sys.executable).parent / name
    if not exe.exists():
        sys.exit(f"{exe} not found; install the package in this venv (make test builds it)")
    return exe


# --------------------------------------------------------------------------- results.md


def write_section(name: str, body: str, path: Path = RESULTS) -> Path:
    """Replace (or add) the section ``name`` of results.md, keep the other sections of
    :data:`SECTION_ORDER` as they are and drop any other."""
    if name not in SECTION_ORDER:
        raise ValueError(f"section: {name!r} is not one of {SECTION_ORDER}")
    path = Path(path)
    text = path.read_text() if path.exists() else ""
    sections = {m.group(1): m.group(2)
                for m in re.finditer(r"<!-- BEGIN (\S+) -->\n(.*?)<!-- END \1 -->\n?", text, re.S)}
    sections[name] = body.rstrip("\n") + "\n"
    text = PREAMBLE + "".join(f"\n<!-- BEGIN {n} -->\n{sections[n]}<!-- END {n} -->\n"
                              for n in SECTION_ORDER if n in sections)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)
    return path


def md_table(rows: list[dict], columns: list[tuple[str, str]]) -> str:
    """A pipe table: ``columns`` = [(key, header)]; values by :func:`fmt`, a column of numbers only
    right-aligned, any other left-aligned."""
    def numeric(key):
        return all(isinstance(r.get(key), (int, float)) and not isinstance(r.get(key), bool) for r in rows)

    lines = ["| " + " | ".join(h for _, h in columns) + " |",
             "|" + "|".join("---:" if rows and numeric(k) else "---" for k, _ in columns) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(fmt(r.get(k)) for k, _ in columns) + " |")
    return "\n".join(lines) + "\n"


def fmt(v) -> str:
    """A table cell: '' for None and NaN, yes/no for a bool, about three significant digits for a float."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if v != v:
            return ""
        a = abs(v)
        if a >= 100:
            return f"{v:,.0f}"
        if a >= 10:
            return f"{v:.1f}"
        if a >= 1:
            return f"{v:.2f}"
        if a >= 0.01:
            return f"{v:.3f}"
        return f"{v:.4f}"
    if isinstance(v, int):
        return f"{v:,}"
    return str(v)
