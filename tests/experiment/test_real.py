"""The real-data runs (issue 25): bad input refused by name before any work (exit 2), the true-map
localisation within the issue's 0.35 m on a slice of a real drive, and a configuration that gives the
same numbers twice and in another process.  The tests that need MRCLAM data set 6 skip, naming the
folder, when it is absent."""

import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pandas as pd
import pytest

from fastslam_lite.cli import main
from fastslam_lite.errors import ConfigError, DatasetError
from fastslam_lite.experiment.real_config import RealConfig, check_real_configurations
from fastslam_lite.model.datasets import default_folder


def _mrclam_folder():
    folder = default_folder("mrclam6")
    if not any((folder / f"Barcodes{ext}").is_file() for ext in (".dat", ".dat.xz")):
        pytest.skip(f"MRCLAM data set 6 not found at {folder}")
    return folder


# A slice of robot 5's drive: 90 s, two seeds, the methods that need no tuning; about a second to run.
SLICE = dict(recording="mrclam-5", start=60.0, duration=90.0, seeds=2, association="known",
             variants=("original", "existence", "weigh"))


@pytest.mark.parametrize("values, name", [
    ({"recording": "mrclam-9"}, "recording"),
    ({"seeds": 0}, "seeds"),
    ({"particles": 0}, "particles"),
    ({"variants": ("original", "magic")}, "variants"),
    ({"association": "maybe"}, "association"),
    ({"recording": "victoria-park", "association": "known"}, "association"),
    ({"recording": "victoria-park", "start": 10.0}, "start"),
    ({"motion_noise": 0.0}, "motion_noise"),
    ({"presence": 1.5}, "presence"),
    ({"duration": -1.0}, "duration"),
    ({"proposal": "fastslam3"}, "proposal"),
    ({"proposal": "fastslam2", "confirm_window": 1}, "confirm_hits"),
])
def test_bad_configuration_is_refused_by_name(values, name):
    with pytest.raises(ConfigError, match=name):
        RealConfig(**values)


def test_missing_data_folder_is_refused_by_name_before_any_work(tmp_path, capsys):
    missing = tmp_path / "no-such-folder"
    with pytest.raises(DatasetError, match="dataset_folder"):
        check_real_configurations([RealConfig(dataset_folder=str(missing))])
    code = main(["sweep", "--study", "real", "--recordings", "mrclam-1", "--seeds", "1", "--workers", "1",
                 "--set", f"dataset_folder={missing}", "--root", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2
    assert "dataset_folder" in err and "no-such-folder" in err
    assert not (tmp_path / "data").exists() and not (tmp_path / "reports").exists()


def _run(values):
    from fastslam_lite.experiment.real import run_recording

    return run_recording(RealConfig(**values))


def test_true_map_localisation_within_the_issue_bound_and_original_below_dead_reckoning():
    _mrclam_folder()
    df = _run(SLICE)
    rmse = df.groupby(["variant", "seed"])["position_error"].apply(lambda e: float(np.sqrt(np.mean(e ** 2))))
    assert (rmse["true-map"] <= 0.35).all(), rmse["true-map"]
    # The slice starts at Vicon's pose: dead reckoning drifts from it, the filters are pulled back.
    assert (rmse["original"] < rmse["dead-reckoning"]).all(), rmse
    assert np.isfinite(df[["x_est", "y_est", "heading_est", "position_error"]].to_numpy()).all()


@pytest.mark.slow
def test_real_configuration_is_deterministic_in_process_and_in_another_process():
    _mrclam_folder()
    first = _run(SLICE)
    again = _run(SLICE)
    pd.testing.assert_frame_equal(first, again, check_exact=True)
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        other = pool.submit(_run, SLICE).result()
    pd.testing.assert_frame_equal(first, other, check_exact=True)
    # A seed's rows do not depend on the other seeds of the batch (common random numbers per seed).
    alone = _run({**SLICE, "seeds": 1, "first_seed": 1})
    pick = first[(first["seed"] == 1)].reset_index(drop=True)
    pd.testing.assert_frame_equal(pick, alone.reset_index(drop=True), check_exact=True)


def test_fastslam2_on_a_real_drive_is_finite_beats_dead_reckoning_and_repeats():
    """FastSLAM 2.0 with the recording's own motion model (the unicycle): the slice with known
    association, every position finite, below dead reckoning in every seed, the same numbers twice,
    and other numbers than FastSLAM 1.0's (the proposal is used)."""
    _mrclam_folder()
    values = {**SLICE, "variants": ("original",), "references": ("dead-reckoning",), "proposal": "fastslam2"}
    df = _run(values)
    assert np.isfinite(df[["x_est", "y_est", "heading_est", "position_error"]].to_numpy()).all()
    rmse = df.groupby(["variant", "seed"])["position_error"].apply(lambda e: float(np.sqrt(np.mean(e ** 2))))
    assert (rmse["original"] < rmse["dead-reckoning"]).all(), rmse
    pd.testing.assert_frame_equal(df, _run(values), check_exact=True)
    fs1 = _run({**values, "proposal": "fastslam1"})
    assert not np.array_equal(fs1["x_est"].to_numpy(), df["x_est"].to_numpy())
