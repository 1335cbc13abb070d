"""FastSLAM 2.0's proposal and weight, and tentative landmarks (issue 23).

The proposal is checked against a joint EKF of pose and landmark built here from numerical
Jacobians, its weight against a brute-force marginal likelihood, its prediction against the
FastSLAM 1.0 sampler it linearises; tentative landmarks against what they promise: a detection
never seen again never joins the map, a true landmark joins at exactly its ``confirm_hits``-th
detection, a tentative entry moves no weight, and the neutral setting changes nothing.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy import stats

from fastslam_lite.experiment.config import ExperimentConfig
from fastslam_lite.experiment.run import run_configuration
from fastslam_lite.model.sensor import SensorParams
from fastslam_lite.model.vehicle import VehicleParams
from fastslam_lite.slam import kernel
from fastslam_lite.slam.filter import BatchInput, FilterParams, make_settings, run_batch
from fastslam_lite.slam.policies import Original

R = np.diag([0.1 ** 2, math.radians(1.0) ** 2])


def h(pose, landmark):
    """Range and bearing of ``landmark`` (2,) from ``pose`` (3,), written here."""
    dx, dy = landmark[0] - pose[0], landmark[1] - pose[1]
    return np.array([math.hypot(dx, dy), (math.atan2(dy, dx) - pose[2] + math.pi) % (2 * math.pi) - math.pi])


def numerical_jacobian(f, x, eps=1e-6):
    cols = []
    for i in range(len(x)):
        d = np.zeros(len(x))
        d[i] = eps
        cols.append((f(x + d) - f(x - d)) / (2 * eps))
    return np.stack(cols, axis=1)


def upper(P):
    return np.array([P[0, 0], P[0, 1], P[0, 2], P[1, 1], P[1, 2], P[2, 2]])


def full(c):
    return np.array([[c[0], c[1], c[2]], [c[1], c[3], c[4]], [c[2], c[4], c[5]]])


GATE = 9.21  # the association's chi^2 gate at 0.99


def refine(pose, Pv, landmarks, Pfs, zs, R=R, gate=np.inf):
    """The kernel's proposal after the detections ``zs`` of ``landmarks``: (mean, covariance, the sum
    of the returned log likelihoods)."""
    L = len(landmarks)
    poses = np.array(pose, dtype=float).reshape(1, 1, 3).copy()
    means = np.array(landmarks, dtype=float).reshape(1, 1, L, 2)
    covs = np.array(Pfs, dtype=float).reshape(1, 1, L, 2, 2)
    cov = upper(np.asarray(Pv, dtype=float)).reshape(1, 6).copy()
    total = 0.0
    for m, z in enumerate(zs):
        total += kernel.refine_proposal(poses, means, covs, 0, 0, m, float(z[0]), float(z[1]), np.ascontiguousarray(R),
                                        cov, gate)
    return poses[0, 0], full(cov[0]), total


POSE = np.array([1.0, 2.0, 0.3])
PV = np.array([[0.02, 0.004, 0.001], [0.004, 0.03, -0.002], [0.001, -0.002, 0.004]])
LANDMARK = np.array([4.0, 3.5])
PF = np.array([[0.05, 0.01], [0.01, 0.08]])


def test_one_landmark_proposal_is_the_pose_block_of_the_joint_ekf_posterior():
    z = h(POSE, LANDMARK) + np.array([0.12, -0.03])
    mean, cov, loglik = refine(POSE, PV, [LANDMARK], [PF], [z])
    # The joint EKF of (x, y, phi, m_x, m_y), its Jacobian taken numerically.
    s = np.r_[POSE, LANDMARK]
    P = np.zeros((5, 5))
    P[:3, :3], P[3:, 3:] = PV, PF
    H = numerical_jacobian(lambda q: h(q[:3], q[3:]), s)
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    nu = z - h(POSE, LANDMARK)
    post_mean, post_cov = s + K @ nu, P - K @ S @ K.T
    np.testing.assert_allclose(mean, post_mean[:3], rtol=0, atol=1e-8)
    np.testing.assert_allclose(cov, post_cov[:3, :3], rtol=0, atol=1e-9)
    assert loglik == pytest.approx(stats.multivariate_normal(np.zeros(2), S).logpdf(nu), abs=1e-7)
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def test_the_scans_weight_is_its_marginal_likelihood_not_a_product_of_marginals():
    """Two landmarks share the pose's uncertainty: the sequential likelihoods add up to the
    marginal likelihood of the scan (brute force here: p(z | x) averaged over x drawn from the
    prior), while the product of each detection's marginal counts the pose twice."""
    Pv = 4.0 * PV  # enough pose uncertainty for the difference to show
    landmarks = [LANDMARK, np.array([2.5, 5.0])]
    Pfs = [PF, 0.5 * PF]
    zs = [h(POSE, m) + d for m, d in zip(landmarks, ([0.15, 0.02], [-0.1, -0.04]))]
    _, _, sequential = refine(POSE, Pv, landmarks, Pfs, zs)
    naive = sum(refine(POSE, Pv, [m], [P], [z])[2] for m, P, z in zip(landmarks, Pfs, zs))

    rng = np.random.default_rng(7)
    x = rng.multivariate_normal(POSE, Pv, size=400_000)
    log_like = np.zeros(len(x))
    for m, P, z in zip(landmarks, Pfs, zs):
        dx, dy = m[0] - x[:, 0], m[1] - x[:, 1]
        q = dx * dx + dy * dy
        r = np.sqrt(q)
        Hf = np.stack([np.stack([dx / r, dy / r], -1), np.stack([-dy / q, dx / q], -1)], axis=1)  # (n, 2, 2)
        S = Hf @ P @ np.swapaxes(Hf, 1, 2) + R
        nu = np.stack([z[0] - r, (z[1] - (np.arctan2(dy, dx) - x[:, 2]) + np.pi) % (2 * np.pi) - np.pi], -1)
        sol = np.linalg.solve(S, nu[..., None])[..., 0]
        log_like += -0.5 * np.sum(nu * sol, -1) - 0.5 * np.log(np.linalg.det(S)) - math.log(2 * math.pi)
    top = log_like.max()
    w = np.exp(log_like - top)
    brute = top + math.log(w.mean())
    se = w.std() / w.mean() / math.sqrt(len(w))  # standard error of the log of the mean
    assert abs(sequential - brute) < max(6 * se, 0.02)
    assert abs(naive - brute) > 10 * max(se, abs(sequential - brute))


def test_a_detection_outside_the_gate_weighs_but_does_not_move_the_proposal():
    """A landmark that moved 2 m: its innovation is far outside the gate of L, so the proposal stays
    the prior while the returned likelihood (the weight) is the Gaussian's, as inside the gate."""
    z = h(POSE, LANDMARK + np.array([2.0, 0.0]))
    mean, cov, loglik = refine(POSE, PV, [LANDMARK], [PF], [z], gate=GATE)
    np.testing.assert_array_equal(mean, POSE)
    np.testing.assert_array_equal(cov, PV)
    _, _, ungated = refine(POSE, PV, [LANDMARK], [PF], [z])
    assert loglik == ungated < -0.5 * GATE
    # Inside the gate the same call refines.
    z_near = h(POSE, LANDMARK) + np.array([0.12, -0.03])
    assert not np.array_equal(refine(POSE, PV, [LANDMARK], [PF], [z_near], gate=GATE)[0], POSE)


def test_with_an_exact_landmark_and_an_uninformative_sensor_the_proposal_is_the_motion_model():
    z = h(POSE, LANDMARK) + np.array([0.5, 0.2])
    for r_scale in (1e4, 1e8):
        mean, cov, _ = refine(POSE, PV, [LANDMARK], [1e-12 * np.eye(2)], [z], R=R * r_scale)
        rel = 1.0 / r_scale
        np.testing.assert_allclose(mean, POSE, atol=1e2 * rel)
        np.testing.assert_allclose(cov, PV, atol=1e2 * rel * np.abs(PV).max())


def _settings():
    return make_settings(VehicleParams(), SensorParams(), FilterParams(), n_true=1, has_truth=False)


def test_the_predicted_covariance_is_the_spread_of_fastslam1s_samples():
    """``predict_proposal_row`` linearises the sampler of FastSLAM 1.0: over 8 control steps of a
    turning drive its mean is the noiseless pose and its covariance that of 40,000 FastSLAM 1.0
    samples (bounds from the sampling distribution of a covariance)."""
    settings = _settings()
    N, K = 40_000, 8
    odometry = np.tile([3.0, 0.25], (K, 1))
    rng = np.random.default_rng(11)
    sampled = np.tile(POSE, (1, N, 1))
    kernel.predict_row(sampled, 0, odometry, 0, K, rng.standard_normal(2 * N * K), settings, np.zeros(4 * K))
    mean = POSE.reshape(1, 1, 3).copy()
    cov = np.zeros((1, 6))
    kernel.predict_proposal_row(mean, 0, odometry, 0, K, settings, cov)
    P = full(cov[0])
    d = sampled[0] - mean[0, 0]
    d[:, 2] = (d[:, 2] + np.pi) % (2 * np.pi) - np.pi
    # The samples' mean lies short of the noiseless pose by the second-order term of the turns,
    # E cos(a + e) = cos(a) exp(-var / 2): at most the path times half the heading variance.
    step = 3.0 * VehicleParams().dt
    second_order = K * step * (VehicleParams().sigma_steer ** 2 + P[2, 2]) / 2
    assert np.all(np.abs(d.mean(axis=0)) < 5 * np.sqrt(np.diag(P) / N) + second_order)
    empirical = np.cov(d.T)
    sd = np.sqrt((P ** 2 + np.outer(np.diag(P), np.diag(P))) / N)  # sd of a Gaussian sample covariance
    assert np.all(np.abs(empirical - P) < 5 * sd + 1e-3 * np.abs(P).max())
    assert np.all(np.linalg.eigvalsh(P) > 0)


def test_samples_of_the_proposal_have_its_mean_and_covariance():
    N = 40_000
    poses = np.tile(POSE, (1, N, 1))
    cov = np.tile(upper(PV), (N, 1))
    noise = np.random.default_rng(5).standard_normal(3 * N)
    for n in range(N):
        kernel.sample_proposal(poses, 0, n, cov, noise)
    assert np.all(cov == 0)
    d = poses[0] - POSE
    assert np.all(np.abs(d.mean(axis=0)) < 5 * np.sqrt(np.diag(PV) / N))
    sd = np.sqrt((PV ** 2 + np.outer(np.diag(PV), np.diag(PV))) / N)
    assert np.all(np.abs(np.cov(d.T) - PV) < 5 * sd)
    # A proposal with no spread (no control step since the last sample) draws its mean (the
    # heading wrapped, to its last bit).
    poses = np.tile(POSE, (1, 1, 1))
    kernel.sample_proposal(poses, 0, 0, np.zeros((1, 6)), noise)
    np.testing.assert_allclose(poses[0, 0], POSE, rtol=0, atol=1e-15)


def _accuracy(df, laps=None):
    if laps is not None:
        df = df[df["lap"].isin(laps)]
    return df["associations_correct"].sum() / df["associations"].sum()


def test_a_loop_closure_fastslam1_gets_wrong_and_fastslam2_gets_right():
    """Environment 4 with 75 landmarks, seed 0, unknown association (found by a scan of seeds):
    FastSLAM 1.0 associates the first lap right and then closes the loop wrongly, from the pose it
    drifted to; FastSLAM 2.0, whose particles correct their poses by every scan, stays right."""
    config = dict(environment="4", landmarks=75, seeds=1, variants=("original",), miss_rate=0.0,
                  association="unknown")
    one = run_configuration(ExperimentConfig(**config, proposal="fastslam1"))
    two = run_configuration(ExperimentConfig(**config, proposal="fastslam2", confirm_hits=1))
    assert _accuracy(one, [1]) > 0.99
    assert _accuracy(one, [2, 3]) < 0.7
    assert _accuracy(two) > 0.99
    last = one["lap"] == one["lap"].max()
    assert two.loc[last, "position_error"].mean() < one.loc[last, "position_error"].mean()


def test_fastslam2_resamples_from_the_first_lap_and_fastslam1_never_in_it():
    """The default first resampling lap is the proposal's: FastSLAM 1.0 never resamples in lap 1 (the
    thesis), FastSLAM 2.0 from its first scan.  Given explicitly, it holds for either, and a run that
    may resample in lap 1 equals one that may not, bit for bit, up to its first resampling."""
    config = dict(environment="5", landmarks=25, seeds=1, variants=("original",), miss_rate=0.0)
    assert FilterParams().first_resampling_lap == 2
    assert FilterParams(proposal="fastslam2").first_resampling_lap == 1
    assert FilterParams(proposal="fastslam2", resample_from_lap=3).first_resampling_lap == 3
    one = run_configuration(ExperimentConfig(**config))
    two = run_configuration(ExperimentConfig(**config, proposal="fastslam2"))
    first = one["lap"] == 1
    assert not one.loc[first, "resampled"].any() and one.loc[~first, "resampled"].any()
    assert two.loc[first, "resampled"].any()

    inp = _tentative_batch(None, J=30)
    inp = dataclasses.replace(inp, obs_lap=np.ones(30, int))
    early, late = (_run(inp, proposal="fastslam2", resample_from_lap=lap) for lap in (1, 2))
    assert not late.records["resampled"].any()
    j = int(np.argmax(early.records["resampled"][:, 0]))
    assert early.records["resampled"][j, 0]
    for name in ("x_est", "y_est", "neff", "map_size"):
        np.testing.assert_array_equal(early.records[name][:j + 1], late.records[name][:j + 1], err_msg=name)


# --------------------------------------------------------------------------- tentative landmarks


def _tentative_batch(detected_clutter_at=2, J=10, unknown=False, clutter_z=(4.0, 1.2)):
    """One row, a vehicle commanded to stand (its particles spread by the control noise) that
    sees landmark 0 at every step and a false detection (id 1) once, at step
    ``detected_clutter_at`` (None: never)."""
    detected = np.zeros((J, 1, 2), dtype=bool)
    detected[:, 0, 0] = True
    if detected_clutter_at is not None:
        detected[detected_clutter_at, 0, 1] = True
    z = np.zeros((J, 1, 2, 2))
    rng = np.random.default_rng(3)
    z[:, 0, 0] = [3.0, 0.2] + rng.normal(0.0, [0.1, math.radians(1.0)], (J, 2))
    z[:, 0, 1] = clutter_z
    return BatchInput(start_pose=np.zeros(3), odometry=np.zeros((1, 8 * J, 2)), group=np.zeros(1, int),
                      obs_step=8 * np.arange(1, J + 1), obs_lap=np.full(J, 2), z=z, detected=detected,
                      policies=(Original(),), n_true=1, unknown_association=np.array([unknown]))


def _run(inp, **params):
    return run_batch(inp, [np.random.default_rng(1)], [np.random.default_rng(2)],
                     params=FilterParams(n_particles=20, **params), truth_landmarks=np.array([[3.0, 0.6]]))


@pytest.mark.parametrize("unknown", [False, True])
@pytest.mark.parametrize("proposal", ["fastslam1", "fastslam2"])
def test_a_landmark_joins_at_its_confirm_hits_th_detection_and_a_single_false_one_never(unknown, proposal):
    res = _run(_tentative_batch(unknown=unknown), confirm_hits=3, confirm_window=5, proposal=proposal)
    size = res.records["map_size"][:, 0]
    # Landmark 0 is detected at every step: tentative after one and two, in the map from the third.
    np.testing.assert_array_equal(size[:2], 0)
    np.testing.assert_array_equal(size[2:], 1)
    final = res.final
    held = final.exists[0] & (final.born[0] < 0)
    assert held.sum(axis=1).tolist() == [1] * 20
    # The false detection (step 2) was dropped at the end of step 6, unconfirmed.
    assert not np.any(final.exists[0] & (final.born[0] >= 0))
    if not unknown:
        assert not final.exists[0, :, 1].any()


def test_a_tentative_entry_is_associated_but_moves_no_weight():
    """While landmark 0 is tentative its detections weigh log p0 (here 1) for every particle, so
    the weights stay uniform (Neff = N); from its confirmation its innovations weigh."""
    res = _run(_tentative_batch(None), confirm_hits=3, confirm_window=5)
    neff = res.records["neff"][:, 0]
    np.testing.assert_allclose(neff[:3], 20.0, rtol=1e-12)
    assert neff[3] < 20.0 - 1e-3
    assert res.records["updates"][1, 0] == 20  # the second detection updated every particle's entry


def test_joining_at_once_is_the_neutral_setting():
    inp = _tentative_batch()
    base = _run(inp)
    for params in ({"confirm_hits": 1, "confirm_window": 7}, {"confirm_window": 1}):
        other = _run(inp, **params)
        for name, value in base.records.items():
            np.testing.assert_array_equal(other.records[name], value, err_msg=name)
        np.testing.assert_array_equal(other.final.poses, base.final.poses)
        np.testing.assert_array_equal(other.final.means, base.final.means)


@pytest.mark.parametrize("params, message", [
    ({"proposal": "fastslam3"}, "proposal: unknown 'fastslam3'"),
    ({"confirm_hits": 0}, "confirm_hits: must be an integer >= 1"),
    ({"resample_from_lap": 0}, "resample_from_lap: must be an integer >= 1 or None"),
    ({"resample_from_lap": 1.5}, "resample_from_lap: must be an integer >= 1 or None"),
    ({"confirm_hits": 3, "confirm_window": 2}, "confirm_hits: 3 detections cannot come within confirm_window 2"),
])
def test_the_filter_refuses_bad_settings_by_name(params, message):
    with pytest.raises(ValueError, match=message):
        FilterParams(**params)
