"""``benchmarks/bench.py --quick`` (the smoke run of ``make bench``) produces every row of the table with
finite numbers and writes nothing.  A structure and sanity check: no speed is asserted."""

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
    "process": {"compiled_s", "numpy_s", "ratio"},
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


def test_the_profiles_instrumented_copy_still_fits_the_kernel(tmp_path):
    # bench_profile.py patches run_group's phases by text: every pattern must still match the kernel
    # once, and the copy must count each of the eight phases; the package itself stays untouched.
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import bench_profile
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    kernel = (ROOT / "fastslam_lite" / "slam" / "kernel.py").read_text()
    bench_profile.instrumented_copy(tmp_path)
    copy = (tmp_path / "fastslam_lite" / "slam" / "kernel.py").read_text()
    assert "_cycles" not in kernel and "prof" not in kernel.split("def run_group(")[1].split("return J, done")[0]
    loop = copy.split("def run_group(")[1].split("return J, done")[0]
    assert all(f"prof[{i}] +=" in loop for i in range(len(bench_profile.PHASES)))
    compile(copy, "kernel.py", "exec")
    assert '"prof"))' in (tmp_path / "fastslam_lite" / "slam" / "state.py").read_text()
    assert "prof=PHASE_CYCLES" in (tmp_path / "fastslam_lite" / "slam" / "filter.py").read_text()


def _bench_fastslam2():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import bench_fastslam2
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    return bench_fastslam2


def test_subset_pass_rate_matches_every_subset_counted():
    # 2 environments x 6 seeds, subsets of 3: the share of all 20 subsets on which the worst
    # environment's mean stays below 0.5, counted one by one, against the random draws (binomial bound).
    import itertools

    import numpy as np

    bench = _bench_fastslam2()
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

    bench = _bench_fastslam2()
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
