"""TUM export: the poses read back from the files are the run's poses."""


import numpy as np
import pytest

from fastslam_lite.analysis.export import write_tum
from fastslam_lite.experiment.config import ExperimentConfig
from fastslam_lite.experiment.run import run_configuration


@pytest.fixture(scope="module")
def run():
    return run_configuration(ExperimentConfig(seeds=1, particles=10, laps=2, variants=("original", "ellipse")))


def test_tum_files_hold_the_run_poses(run, tmp_path):
    truth, est = write_tum(run, tmp_path, "ellipse", 0)
    t = np.loadtxt(truth)
    e = np.loadtxt(est)
    g = run[(run.variant == "ellipse") & (run.seed == 0)]
    assert t.shape == (len(g), 8) and e.shape == (len(g), 8)
    np.testing.assert_allclose(t[:, 0], g["time"], atol=1e-9)
    np.testing.assert_allclose(e[:, 1:3], g[["x_est", "y_est"]], atol=1e-8)
    # Unit yaw quaternions whose angle is the heading.
    np.testing.assert_allclose(np.linalg.norm(e[:, 4:8], axis=1), 1.0, atol=1e-8)
    yaw = 2 * np.arctan2(e[:, 6], e[:, 7])
    np.testing.assert_allclose(np.angle(np.exp(1j * (yaw - g["heading_est"].to_numpy()))), 0, atol=1e-8)
    assert np.all(e[:, 3] == 0) and np.all(e[:, 4:6] == 0)


def test_unknown_run_is_refused(run, tmp_path):
    with pytest.raises(ValueError, match="no run 'counter'"):
        write_tum(run, tmp_path, "counter", 0)
    with pytest.raises(ValueError, match="estimate"):
        write_tum(run, tmp_path, "ellipse", 0, estimate="median")


def test_tum_command(run, tmp_path, capsys):
    from fastslam_lite.cli import main
    from fastslam_lite.experiment.records import write_parquet

    path = write_parquet(run, tmp_path / "r.parquet")
    assert main(["tum", str(path), "--variant", "ellipse", "--seed", "0", "--out-dir", str(tmp_path / "tum")]) == 0
    assert len(list((tmp_path / "tum").glob("*.tum"))) == 2
    assert main(["tum", str(path), "--variant", "counter", "--out-dir", str(tmp_path / "tum")]) == 2
    assert "no run 'counter'" in capsys.readouterr().err


def test_a_file_with_both_associations_exports_the_one_asked_for(tmp_path):
    both = run_configuration(ExperimentConfig(environment="1", landmarks=25, seeds=1, particles=5, laps=2,
                                              variants=("original",), association="both", miss_rate=0.0))
    with pytest.raises(ValueError, match="association: the table holds 'original', seed 0 with known and unknown"):
        write_tum(both, tmp_path, "original", 0)
    for mode in ("known", "unknown"):
        _, est = write_tum(both, tmp_path, "original", 0, association=mode)
        g = both[(both.variant == "original") & (both.association == mode)]
        e = np.loadtxt(est)
        assert len(e) == len(g) and mode in est.name
        np.testing.assert_allclose(e[:, 1:3], g[["x_est", "y_est"]], atol=1e-8)
