"""``benchmarks/bench.py --quick`` (the smoke run of ``make bench``) produces every row of the table with
finite numbers and writes nothing.  A structure and sanity check: no speed is asserted."""

import importlib
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks" / "bench.py"
RESULTS = ROOT / "benchmarks" / "results.md"
#: Row key -> the values it reports.
ROWS = {
    "run": {"compiled_us", "numpy_us", "ratio"},
    "configuration": {"compiled_s", "numpy_s", "ratio"},
    "process": {"compiled_s", "numpy_s", "ratio", "fixed_s", "fixed_ratio"},
    "memory": {"peak_rss_mib", "before_run_mib", "run_s", "estimate_mib"},
    "association": {"known_us", "unknown_us", "ratio"},
}


@pytest.mark.slow
def test_quick_bench_gives_every_row(tmp_path):
    before = RESULTS.read_bytes() if RESULTS.exists() else None
    out = tmp_path / "rows.json"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    proc = subprocess.run([sys.executable, str(BENCH), "--quick", "--json", str(out)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = json.loads(out.read_text())
    assert [r["key"] for r in rows] == list(ROWS)
    for r in rows:
        assert set(r["values"]) == ROWS[r["key"]], r["key"]
        assert all(isinstance(v, float) and math.isfinite(v) and v > 0 for v in r["values"].values()), r
        assert r["workload"] and r["target"]
        assert r["met"] in (True, False, None)
        if r["key"] in ("run", "configuration", "process"):
            assert r["identical"] is True, r["key"]  # both engines gave the same numbers
    memory = next(r for r in rows if r["key"] == "memory")["values"]
    assert memory["before_run_mib"] <= memory["peak_rss_mib"]
    # The section it prints has the table's five rows; --quick writes nothing.
    for i in range(1, len(ROWS) + 1):
        assert f"\n| {i}. " in proc.stdout
    assert (RESULTS.read_bytes() if RESULTS.exists() else None) == before


def _benchmark(name: str):
    """The script ``benchmarks/<name>.py`` as a module (imported with its folder on the path)."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))


def test_the_profiles_instrumented_copy_still_fits_the_kernel(tmp_path):
    # bench_profile.py patches run_group's phases by text: every pattern must still match the kernel
    # once, and the copy must count each of the eight phases; the package itself stays untouched.
    bench_profile = _benchmark("bench_profile")
    kernel = (ROOT / "fastslam_lite" / "slam" / "kernel.py").read_text()
    bench_profile.instrumented_copy(tmp_path)
    copy = (tmp_path / "fastslam_lite" / "slam" / "kernel.py").read_text()
    assert "_cycles" not in kernel and "prof" not in kernel.split("def run_group(")[1].split("return J, done")[0]
    loop = copy.split("def run_group(")[1].split("return J, done")[0]
    assert all(f"prof[{i}] +=" in loop for i in range(len(bench_profile.PHASES)))
    compile(copy, "kernel.py", "exec")
    assert '"prof"))' in (tmp_path / "fastslam_lite" / "slam" / "state.py").read_text()
    assert "prof=PHASE_CYCLES" in (tmp_path / "fastslam_lite" / "slam" / "filter.py").read_text()


def test_the_profiles_library_shares_group_perfs_symbols():
    # A perf report as perf 6 prints it with -t '\t': the kernels' JIT addresses, glibc's symbol
    # variants of one function, numpy's generator, the interpreter; shares renormalised to 1.
    bench_profile = _benchmark("bench_profile")
    report = "\n".join([
        " 40.00%  \t[JIT] tid 7                 \t[.] 0x00007f53dc795059",
        " 10.00%  \t[JIT] tid 7                 \t[.] 0x00007f53dc795069",
        " 12.00%  \tlibm.so.6                   \t[.] __sincos_fma",
        "  8.00%  \tlibm.so.6                   \t[.] __sin_fma",
        "  4.00%  \tlibm.so.6                   \t[.] __ieee754_atan2_fma",
        "  2.00%  \tlibm.so.6                   \t[.] exp@GLIBC_2.2.5",
        "  1.00%  \tlibm.so.6                   \t[.] __ieee754_exp_fma",
        "  1.00%  \tlibm.so.6                   \t[.] __w_log1p",
        "  1.00%  \tlibm.so.6                   \t[.] hypot@@GLIBC_2.35",
        "  5.00%  \t_pcg64.cpython-311-x86_64-linux-gnu.so\t[.] __pyx_f_pcg64_uint64",
        "  4.00%  \tlibpython3.11.so.1.0        \t[.] _PyEval_EvalFrameDefault",
        "  2.00%  \t[kernel.kallsyms]           \t[k] exc_page_fault",
        "",
        "# a comment line perf may print",
    ])
    shares = bench_profile.shares_from_report(report)
    total = 90.0
    expected = {"kernels": 50 / total, "sin, cos": 20 / total, "atan2": 4 / total, "exp": 3 / total,
                "log": 1 / total, "other libm": 1 / total, "random": 5 / total, "python": 4 / total,
                "other": 2 / total}
    assert shares.keys() == expected.keys()
    for key, value in expected.items():
        assert abs(shares[key] - value) < 1e-12, key
    # The bound column: the filter's time less the share of the calls that would cost nothing.
    table = bench_profile.library_table([{"label": "w", "seconds": 2.0, "repeats": 3, "shares": shares}])
    row = table.splitlines()[2].split("|")
    assert float(row[-3]) == round(2.0 * (1 - 20 / total), 2)
    assert float(row[-2]) == round(2.0 * (1 - 29 / total), 2)
    assert bench_profile.shares_from_report("") == {}


def test_subset_pass_rate_matches_every_subset_counted():
    # 2 environments x 6 seeds, subsets of 3: the share of all 20 subsets on which the worst
    # environment's mean stays below 0.5, counted one by one, against the random draws (binomial bound).
    import itertools

    import numpy as np

    bench = _benchmark("bench_fastslam2")
    values = {"x": np.array([[0.1, 0.9, 0.3, 0.7, 0.2, 0.8], [0.4, 0.1, 0.9, 0.2, 0.6, 0.3]])}
    exact = np.mean([values["x"][:, list(c)].mean(axis=1).max() < 0.5 for c in itertools.combinations(range(6), 3)])
    assert 0.0 < exact < 1.0
    draws = 20_000
    rate = bench.subset_pass_rate(values, lambda means: means["x"].max(axis=1) < 0.5, k=3, draws=draws)
    assert abs(rate - exact) <= 4 * math.sqrt(exact * (1 - exact) / draws)
    # Seeded: the same draws again.
    assert rate == bench.subset_pass_rate(values, lambda means: means["x"].max(axis=1) < 0.5, k=3, draws=draws)


def test_the_targets_read_as_the_issue_states_them():
    import numpy as np

    bench = _benchmark("bench_fastslam2")
    # 50 landmarks: pooled >= 0.995 and every environment >= 0.99; 75: every environment >= 0.98.
    means = {"correct": np.array([[995.0, 995.0], [999.0, 989.0], [985.0, 985.0]]),
             "all": np.full((3, 2), 1000.0)}
    assert bench.accuracy_passes(50)(means).tolist() == [True, False, False]
    assert bench.accuracy_passes(75)(means).tolist() == [True, True, True]
    means["correct"][2] = [979.0, 1000.0]
    assert not bench.accuracy_passes(75)(means)[2]
    # Clutter: below dead reckoning in every layout and a pooled mean <= 1.0 m.
    original = np.array([[0.9, 1.0], [0.9, 1.2], [1.1, 1.05]])
    dead = np.array([[1.4, 1.4], [1.4, 1.1], [1.4, 1.4]])
    assert bench.clutter_passes({"original": original, "dead_reckoning": dead}).tolist() == [True, False, False]


def test_error_by_lap_is_the_median_of_each_laps_runs():
    import numpy as np
    import pandas as pd

    bench = _benchmark("bench_fastslam2")
    rng = np.random.default_rng(3)
    rows = [{"proposal": p, "particles": n, "environment": e, "seed": s, "lap": lap, "error": rng.random()}
            for p in ("fastslam1", "fastslam2") for n in (1, 10, 100) for e in "12" for s in range(3)
            for lap in (1, 2, 3)]
    laps = pd.DataFrame(rows)
    table = bench.error_by_lap(laps)
    assert sorted(table.index) == [(p, n) for p in ("fastslam1", "fastslam2") for n in (1, 10, 100)]
    for (p, n), row in table.iterrows():
        for lap in (1, 2, 3):
            errors = [r["error"] for r in rows if (r["proposal"], r["particles"], r["lap"]) == (p, n, lap)]
            assert row[lap] == np.median(errors)
    # As a pipe table: one line per (proposal, N), each cell the table's value as md_table writes it.
    from _common import fmt

    lines = bench.lap_table(table, [("proposal", "proposal"), ("particles", "N")]).splitlines()
    assert lines[0] == "| proposal | N | lap 1 | lap 2 | lap 3 |"
    assert lines[1] == "|---|---:|---:|---:|---:|"
    for line, ((p, n), row) in zip(lines[2:], table.iterrows(), strict=True):
        assert line == "| " + " | ".join([p, fmt(int(n))] + [fmt(float(row[lap])) for lap in (1, 2, 3)]) + " |"
