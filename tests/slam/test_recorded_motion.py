"""The kernel's recorded motion models and sector field of view (issue 25), against independent
computations: the numpy motion models of :mod:`fastslam_lite.model.datasets.motion`, the closed form of
the heading's spread under white control noise, and numpy's arctan2 for the sector."""

import math

import numpy as np
import pytest
from scipy import stats

from fastslam_lite.model.datasets.motion import AckermannParams, ackermann, unicycle
from fastslam_lite.model.sensor import SensorParams
from fastslam_lite.model.vehicle import VehicleParams
from fastslam_lite.slam import kernel
from fastslam_lite.slam.filter import BatchInput, FilterParams, RecordedMotion, SensorSector, make_settings, run_batch
from fastslam_lite.slam.policies import Original


def _batch(controls, obs_step, n_rows=1):
    """A batch of one odometry group without detections (the particles only predict)."""
    J = len(obs_step)
    return BatchInput(start_pose=np.array([1.0, -2.0, 0.3]), odometry=controls[None].copy(),
                      group=np.zeros(n_rows, dtype=np.int64), obs_step=np.asarray(obs_step, dtype=np.int64),
                      obs_lap=np.ones(J, dtype=np.int64), z=np.zeros((J, 1, 1, 2)),
                      detected=np.zeros((J, n_rows, 1), dtype=bool), policies=(Original(),) * n_rows, n_true=1)


@pytest.mark.parametrize("model", ["unicycle", "ackermann"])
def test_noise_free_prediction_is_the_numpy_motion_model(model):
    rng = np.random.default_rng(3)
    T = 40
    dt = rng.uniform(0.005, 0.4, T)
    if model == "unicycle":
        controls = np.column_stack([rng.uniform(-0.1, 0.4, T), rng.uniform(-1.0, 1.0, T)])
        controls[5] = (0.3, 0.0)  # the straight-line limit
    else:
        controls = np.column_stack([rng.uniform(0.0, 4.0, T), rng.uniform(-0.4, 0.4, T)])
    obs_step = np.array([3, 10, 11, 25, 40])
    motion = RecordedMotion(model, dt, (0.0, 0.0), 0.5)
    result = run_batch(_batch(controls, obs_step), [np.random.default_rng(0)], [np.random.default_rng(1)],
                       params=FilterParams(n_particles=3), motion=motion)
    pose = np.array([1.0, -2.0, 0.3])
    expected = []
    for t in range(T):
        if model == "unicycle":
            pose = unicycle(pose, controls[t], dt[t])
        else:
            pose = ackermann(pose, controls[t], dt[t], AckermannParams())
        if t + 1 in obs_step:
            expected.append(pose.copy())
    expected = np.array(expected)
    rec = result.records
    np.testing.assert_allclose(rec["x_est"][:, 0], expected[:, 0], atol=1e-9)
    np.testing.assert_allclose(rec["y_est"][:, 0], expected[:, 1], atol=1e-9)
    np.testing.assert_allclose(np.cos(rec["heading_est"][:, 0] - expected[:, 2]), 1.0, atol=1e-12)
    # Every particle drove the same path.
    assert np.ptp(result.final.poses[0], axis=0).max() < 1e-12


def test_heading_spread_does_not_depend_on_how_the_log_cuts_time():
    """White turn-rate noise of standard deviation sigma over a window W: after T seconds at rest the
    heading's variance is sigma^2 W T, however the T seconds are cut into control steps."""
    sigma, window, total, N = 0.1, 0.5, 6.0, 4000
    expected = sigma ** 2 * window * total
    for cuts in (np.full(60, total / 60), np.random.default_rng(5).dirichlet(np.ones(7)) * total):
        controls = np.zeros((len(cuts), 2))
        motion = RecordedMotion("unicycle", cuts, (0.0, sigma), window)
        result = run_batch(_batch(controls, [len(cuts)]), [np.random.default_rng(11)], [np.random.default_rng(12)],
                           params=FilterParams(n_particles=N), motion=motion)
        heading = result.final.poses[0, :, 2] - 0.3
        ratio = np.var(heading, ddof=1) / expected
        lo, hi = stats.chi2.ppf([0.0005, 0.9995], N - 1) / (N - 1)
        assert lo < ratio < hi, (len(cuts), ratio)
        # No speed: the position does not move.
        assert np.abs(result.final.poses[0, :, :2] - np.array([1.0, -2.0])).max() < 1e-12


def test_in_sector_against_arctan2():
    rng = np.random.default_rng(8)
    pts = rng.uniform(-9, 9, (4000, 2))
    heading = 0.7
    c, s = math.cos(heading), math.sin(heading)
    bmin, bmax, rmin, rmax = -0.13, 0.57, 1.0, 7.4
    got = np.array([kernel.in_sector(dx, dy, c, s, rmin, rmax, bmin, bmax) for dx, dy in pts])
    r = np.hypot(pts[:, 0], pts[:, 1])
    bearing = np.arctan2(pts[:, 1], pts[:, 0]) - heading
    bearing = (bearing + np.pi) % (2 * np.pi) - np.pi
    want = (r >= rmin) & (r <= rmax) & (bearing >= bmin) & (bearing <= bmax)
    assert got.sum() > 100 and np.array_equal(got, want)


def test_miss_term_pd_is_zero_outside_the_sector_and_the_model_inside():
    sensor = SensorParams(max_range=7.4, fov_half_angle=0.6)
    settings = make_settings(VehicleParams(), sensor, FilterParams(), 1, False, sector=SensorSector(-0.13, 0.57, 1.0))
    settings = settings._replace(pd0=0.4)  # the constant model
    for bearing, rng_, inside in ((0.0, 3.0, True), (0.5, 6.0, True), (-0.3, 3.0, False), (0.2, 0.5, False),
                                  (0.58, 3.0, False), (0.0, 7.5, False)):
        dx, dy = rng_ * math.cos(bearing), rng_ * math.sin(bearing)
        pd = kernel.detection_probability(dx, dy, 1.0, 0.0, settings)
        assert pd == (0.4 if inside else 0.0), (bearing, rng_, pd)


def test_recorded_motion_refuses_bad_input_by_name():
    with pytest.raises(ValueError, match="model"):
        RecordedMotion("bicycle", np.ones(3), (0.1, 0.1), 0.5)
    with pytest.raises(ValueError, match="segment_dt"):
        RecordedMotion("unicycle", np.array([0.1, 0.0]), (0.1, 0.1), 0.5)
    with pytest.raises(ValueError, match="bearing_min"):
        SensorSector(0.5, 0.2)


@pytest.mark.parametrize("model", ["unicycle", "ackermann"])
def test_fastslam2s_recorded_prediction_linearises_the_recorded_sampler(model):
    """``predict_proposal_recorded`` is the noiseless model with the covariance of
    ``predict_recorded``'s samples to first order: over 12 control steps of uneven length, its mean
    is the noiseless pose and its covariance that of 40,000 FastSLAM 1.0 samples, within the sampling
    distribution of a covariance (the noise is small enough for the linearisation to hold)."""
    N, K = 40_000, 12
    rng = np.random.default_rng(21)
    dt = rng.uniform(0.02, 0.3, K)
    if model == "unicycle":
        controls = np.column_stack([np.full(K, 0.3), rng.uniform(-0.8, 0.8, K)])
        controls[4, 1] = 0.0  # the straight-line limit of sinc
        sigma = (0.02, 0.05)
    else:
        controls = np.column_stack([np.full(K, 3.0), rng.uniform(-0.3, 0.3, K)])
        sigma = (0.1, 0.01)
    motion = RecordedMotion(model, dt, sigma, 0.5)  # Ackermann: the Victoria Park car's geometry
    settings = make_settings(VehicleParams(), SensorParams(), FilterParams(proposal="fastslam2"), n_true=1,
                             has_truth=False, motion=motion)
    start = np.array([1.0, -2.0, 0.3])
    sampled = np.tile(start, (1, N, 1))
    kernel.predict_recorded(sampled, 0, controls, dt, motion.noise_scale(), 0, K, rng.standard_normal(2 * N * K),
                            settings)
    mean, cov = start.reshape(1, 1, 3).copy(), np.zeros((1, 6))
    kernel.predict_proposal_recorded(mean, 0, controls, dt, motion.noise_scale(), 0, K, settings, cov)
    noiseless = np.tile(start, (1, 1, 1))
    kernel.predict_recorded(noiseless, 0, controls, dt, motion.noise_scale(), 0, K, np.zeros(2 * K), settings)
    np.testing.assert_allclose(mean[0, 0], noiseless[0, 0], rtol=0, atol=1e-12)
    p = cov[0]
    P = np.array([[p[0], p[1], p[2]], [p[1], p[3], p[4]], [p[2], p[4], p[5]]])
    assert np.all(np.linalg.eigvalsh(P) > 0)
    d = sampled[0] - mean[0, 0]
    d[:, 2] = (d[:, 2] + np.pi) % (2 * np.pi) - np.pi
    empirical = np.cov(d.T)
    sd = np.sqrt((P ** 2 + np.outer(np.diag(P), np.diag(P))) / N)  # sd of a Gaussian sample covariance
    assert np.all(np.abs(empirical - P) < 5 * sd + 0.02 * np.abs(P).max()), (empirical, P)
    # And it is no accident of a loose bound: leaving out the steering (turn-rate) noise fails it.
    cov_v = np.zeros((1, 6))
    kernel.predict_proposal_recorded(start.reshape(1, 1, 3).copy(), 0, controls, dt, motion.noise_scale(), 0, K,
                                     settings._replace(sigma_steer=0.0), cov_v)
    assert abs(cov_v[0, 5] - empirical[2, 2]) > 10 * sd[2, 2]
