"""The likelihood of what was not seen in the particle weight (issue 24): the detection models against
their closed forms, the kernel's weight factors against numbers computed here, the aliased corridor
that only the miss term can resolve, the numerics at Pd = r = 1, and the neutral setting."""

import math

import numpy as np
import pytest

from fastslam_lite.errors import ConfigError
from fastslam_lite.experiment.config import ExperimentConfig
from fastslam_lite.experiment.run import run_configuration
from fastslam_lite.model.detection import DetectionModel, edge_distance, inscribed_radius, smoothstep
from fastslam_lite.model.sensor import SensorParams, jacobian_landmark, observe
from fastslam_lite.model.vehicle import VehicleParams
from fastslam_lite.slam import filter as flt
from fastslam_lite.slam import kernel, state
from fastslam_lite.slam.filter import FilterParams, ParticleSet
from fastslam_lite.slam.policies import Existence, Original

SENSOR = SensorParams()
NARROW = SensorParams(fov_half_angle=math.radians(40.0), max_range=8.0)
WIDE = SensorParams(fov_half_angle=math.radians(135.0))
ROUND = SensorParams(fov_half_angle=math.pi)


# --------------------------------------------------------------------------- the detection models


def test_constant_and_range_models_take_their_closed_forms_away_from_the_border():
    rng = np.random.default_rng(1)
    # Points at least 1 m inside the front half-disc of 5 m (range <= 4, along >= 1).
    r = rng.uniform(1.5, 4.0, 200)
    b = rng.uniform(-1.0, 1.0, 200) * np.arccos(1.0 / r)
    pts = np.stack([r * np.cos(b), r * np.sin(b)], axis=-1)
    assert np.all(edge_distance(pts[:, 0], pts[:, 1], SENSOR) >= 1.0 - 1e-12)
    const = DetectionModel("constant", 0.8, edge=0.5).probability(pts, SENSOR)
    ranged = DetectionModel("range", 0.9, edge=0.5).probability(pts, SENSOR)
    np.testing.assert_allclose(const, 0.8, rtol=0, atol=0)
    np.testing.assert_allclose(ranged, 0.9 * (1.0 - r / 5.0), rtol=1e-14)


@pytest.mark.parametrize("sensor", [SENSOR, NARROW, WIDE, ROUND], ids=["half-disc", "narrow", "wide", "round"])
def test_edge_buffer_is_continuous_zero_at_the_border_and_full_inside(sensor):
    model = DetectionModel("constant", 0.9, edge=0.5)
    # Rays from inside the view out through the range limit and through a bearing edge.
    alpha = min(sensor.fov_half_angle, math.pi - 1e-9)
    for direction in (0.0, 0.5 * alpha, 0.999 * alpha):
        t = np.linspace(0.0, 1.2 * sensor.max_range, 24001)
        pts = np.stack([t * math.cos(direction), t * math.sin(direction)], axis=-1)
        pd = model.probability(pts, sensor)
        d = edge_distance(pts[:, 0], pts[:, 1], sensor)
        assert np.all(pd[d <= 0] == 0.0)
        assert np.all(pd[d >= 0.5] == 0.9)
        # Continuity: the taper's slope is at most 1.5 / edge, so a step dt moves Pd by <= 0.9 * 1.5 dt / 0.5.
        dt = t[1] - t[0]
        assert np.max(np.abs(np.diff(pd))) <= 0.9 * 1.5 * dt / 0.5 * 1.0001
    # Sideways across a bearing edge of the half-disc: lateral offset fixed, along crossing 0.
    along = np.linspace(-1.0, 1.0, 20001)
    pts = np.stack([along, np.full_like(along, 2.0)], axis=-1)
    pd = model.probability(pts, SENSOR)
    assert pd[along <= 0].max() == 0.0 and pd[along >= 0.5].min() == 0.9
    np.testing.assert_allclose(pd[(along > 0) & (along < 0.5)],
                               0.9 * smoothstep(along[(along > 0) & (along < 0.5)] / 0.5), rtol=1e-12, atol=1e-15)


def test_smoothstep_closed_form():
    u = np.array([-1.0, 0.0, 0.25, 0.5, 0.75, 1.0, 2.0])
    np.testing.assert_allclose(smoothstep(u), [0, 0, 0.15625, 0.5, 0.84375, 1, 1], rtol=0, atol=1e-15)


def test_inscribed_radius_of_sectors():
    assert inscribed_radius(SENSOR) == pytest.approx(2.5)
    s = math.sin(math.radians(40.0))
    assert inscribed_radius(NARROW) == pytest.approx(8.0 * s / (1 + s))
    assert inscribed_radius(WIDE) == pytest.approx(2.5)
    assert inscribed_radius(ROUND) == pytest.approx(5.0)


def test_table_model_looks_up_its_bins_and_round_trips_through_csv(tmp_path):
    r_edges = [0.0, 1.0, 3.0, 5.0]
    b_edges = [-math.pi / 2, 0.0, math.pi / 2]
    table = [[0.1, 0.2], [0.3, 0.4], [0.5, 0.6]]
    model = DetectionModel("table", edge=0.0, range_edges=r_edges, bearing_edges=b_edges, table=table)
    path = tmp_path / "pd.csv"
    model.to_csv(path)
    assert DetectionModel.from_csv(path) == model
    pts = np.array([[0.5, -0.1], [0.5, 0.1], [2.0, -1.0], [2.0, 1.0], [4.0, -0.5], [4.0, 0.5]])
    np.testing.assert_allclose(model.probability(pts, SENSOR), [0.1, 0.2, 0.3, 0.4, 0.5, 0.6])


@pytest.mark.parametrize("text, what", [
    ("range_lo,range_hi,pd\n0,1,0.5\n", "header"),
    ("range_lo,range_hi,bearing_lo,bearing_hi,pd\n0,1,-1,1,x\n", "line 2"),
    ("range_lo,range_hi,bearing_lo,bearing_hi,pd\n0,1,-1,1,0.5\n0,1,-1,1,0.5\n", "overlaps"),
    ("range_lo,range_hi,bearing_lo,bearing_hi,pd\n0,1,-1,0,0.5\n1,2,0,1,0.5\n", "missing"),
    ("range_lo,range_hi,bearing_lo,bearing_hi,pd\n0,1,-1,1,1.5\n", "[0, 1]"),
])
def test_malformed_tables_are_refused_by_name(tmp_path, text, what):
    path = tmp_path / "pd.csv"
    path.write_text(text)
    with pytest.raises(ConfigError, match="detection_table") as e:
        DetectionModel.from_csv(path)
    assert what in str(e.value)


@pytest.mark.parametrize("sensor", [SENSOR, NARROW, WIDE, ROUND], ids=["half-disc", "narrow", "wide", "round"])
@pytest.mark.parametrize("kind", ["constant", "range", "table"])
def test_kernel_detection_probability_is_the_models(sensor, kind):
    model = (DetectionModel(kind, 0.85, edge=0.6) if kind != "table" else
             DetectionModel("table", edge=0.6, range_edges=[0.0, 2.0, 4.0, 9.0],
                            bearing_edges=[-math.pi, -0.5, 0.5, math.pi], table=np.arange(9).reshape(3, 3) / 9))
    settings = flt.make_settings(VehicleParams(), sensor, FilterParams(detection=model), 1, False)
    rng = np.random.default_rng(7)
    pts = rng.uniform(-1.1 * sensor.max_range, 1.1 * sensor.max_range, (400, 2))
    heading = rng.uniform(-math.pi, math.pi, 400)
    c, s = np.cos(heading), np.sin(heading)
    # World offsets whose sensor-frame coordinates are ``pts``.
    dx, dy = pts[:, 0] * c - pts[:, 1] * s, pts[:, 0] * s + pts[:, 1] * c
    got = np.array([kernel.detection_probability(dx[i], dy[i], c[i], s[i], settings) for i in range(400)])
    np.testing.assert_allclose(got, model.probability(pts, sensor), rtol=1e-12, atol=1e-12)
    assert got.min() >= 0.0 and got.max() <= 1.0 and np.any(got > 0) and np.any(got == 0)


# --------------------------------------------------------------------------- the weight factors


def _step_known(means, exists, z, detected, pd=0.8, presence=0.9, kind=Original(), logodds=None, weigh=True,
                floor=1e-3):
    """One known-association observation step (expect_row, update_known) of one row whose particles
    sit at the origin heading along x; returns the particle set after it."""
    means = np.asarray(means, float)
    N, M = means.shape[:2]
    ps = ParticleSet.start(np.zeros(3), 1, N, M, existence=logodds is not None)
    ps.means[0] = means
    ps.exists[0] = exists
    ps.seen[0] = 1
    ps.covs[0] = np.diag([0.02, 0.03])
    ps.logw[0] = 0.0
    if logodds is not None:
        ps.logodds[0] = logodds
    ps.anchor[0] = means[0]
    ps.spread[0] = np.max(np.linalg.norm(means - means[0], axis=-1), axis=0)
    params = FilterParams(n_particles=N, detection=DetectionModel("constant", pd, edge=0.5), miss_floor=floor)
    settings = flt.make_settings(VehicleParams(), SENSOR, params, M, False)
    policies = flt.policy_arrays([kind], 2, [0.0], [weigh], presence)
    inputs = state.Inputs(odometry=np.zeros((1, 2)), intervals=np.ones(1, dtype=np.int64),
                          obs_lap=np.ones(1, dtype=np.int64), z=np.asarray(z, float)[None],
                          detected=np.asarray(detected, bool)[None, None], unknown=np.zeros(1, dtype=bool),
                          travelled=np.zeros(1), scan_size=np.array([int(np.sum(detected))]),
                          truth=np.zeros((1, M, 2)), truth_index=np.zeros(1, dtype=np.int64))
    scratch = flt.make_scratch(N, M, M, 1, M)
    rec = flt.make_records(1, 1, M, 0, M)
    kernel.expect_row(ps, 0, settings, scratch)
    kernel.update_known(ps, policies, 0, inputs, 0, settings, scratch, rec)
    return ps


# Particle 0 holds landmark j = 0 in view (2 m ahead), particle 1 behind it; both hold k = 1.
MEANS = [[[2.0, 0.0], [3.0, 1.0]], [[-2.0, 0.0], [3.0, 1.0]]]
Z_K = observe(np.zeros(3), np.array([3.05, 0.97]))


def test_a_scan_without_j_divides_the_weights_by_exactly_one_minus_r_pd():
    z = np.zeros((2, 2))
    z[1] = Z_K
    ps = _step_known(MEANS, np.ones((2, 2), bool), z, [False, True], pd=0.8, presence=0.9)
    ratio = ps.logw[0, 0] - ps.logw[0, 1]
    assert ratio == pytest.approx(math.log(1.0 - 0.9 * 0.8), rel=1e-12)
    # The existence filter's r is the logistic of the entry's log odds before the scan.
    l0 = 1.3
    ps = _step_known(MEANS, np.ones((2, 2), bool), z, [False, True], pd=0.8,
                     kind=Existence(initial=0.5, hit=1.0, miss=-1.0, prune=-50.0),
                     logodds=np.array([[l0, 2.0], [0.0, 2.0]]))
    r = 1.0 / (1.0 + math.exp(-l0))
    assert ps.logw[0, 0] - ps.logw[0, 1] == pytest.approx(math.log(1.0 - r * 0.8), rel=1e-12)
    # Off: the weights do not see the miss.
    ps = _step_known(MEANS, np.ones((2, 2), bool), z, [False, True], weigh=False)
    assert ps.logw[0, 0] == ps.logw[0, 1]


def test_a_detected_j_weighs_by_r_pd_times_the_gaussian_likelihood():
    z = np.zeros((2, 2))
    z[0] = observe(np.zeros(3), np.array([2.04, -0.03]))
    z[1] = Z_K
    held = np.array([[True, True], [False, True]])  # particle 1 starts j (p0 = 1: no factor)
    ps = _step_known(MEANS, held, z, [True, True], pd=0.8, presence=0.9)
    # The Gaussian likelihood of j for particle 0, from the sensor model's own functions.
    m = np.array([2.0, 0.0])
    H = jacobian_landmark(np.zeros(3)[None], m[None])[0]
    S = H @ np.diag([0.02, 0.03]) @ H.T + SENSOR.R
    nu = z[0] - observe(np.zeros(3), m)
    nu[1] = (nu[1] + math.pi) % (2 * math.pi) - math.pi
    log_g = -0.5 * nu @ np.linalg.solve(S, nu) - math.log(2 * math.pi) - 0.5 * math.log(np.linalg.det(S))
    assert ps.logw[0, 0] - ps.logw[0, 1] == pytest.approx(log_g + math.log(0.9 * 0.8), rel=1e-9)


def test_every_particle_missing_what_it_expects_at_pd_one_keeps_finite_weights():
    N = 6
    means = np.tile(np.array([[2.0, 0.0], [3.0, 1.0]]), (N, 1, 1))
    ps = _step_known(means, np.ones((N, 2), bool), np.zeros((2, 2)), [False, False], pd=1.0, presence=1.0)
    assert np.all(np.isfinite(ps.logw))
    np.testing.assert_allclose(ps.logw[0], 2 * math.log(1e-3), rtol=1e-15)
    scratch = flt.make_scratch(N, 2, 2, 1, 2)
    neff = kernel.normalise_weights(ps.logw, 0, scratch)
    assert neff == pytest.approx(N) and np.allclose(ps.logw[0], -math.log(N))


def test_whole_runs_at_pd_one_never_produce_nan_or_infinite_weights():
    config = ExperimentConfig(environment="3", landmarks=25, miss_rate=0.5, seeds=1, particles=20, laps=2,
                              variants=("weigh", "existence+weigh"), association="both", detection_pd=1.0,
                              existence_probability=1.0, detection_edge=0.0)
    df, result = run_configuration(config, return_result=True)
    assert np.all(np.isfinite(result.final.logw))
    assert df[["x_est", "y_est", "neff"]].notna().all().all() and (df["neff"] >= 1 - 1e-9).all()


# --------------------------------------------------------------------------- the aliased corridor


def _corridor(seed, weigh):
    """Half the particles at the true pose, half one landmark spacing ahead, in a row of landmarks
    3 m apart; a landmark off the row lies in view of the shifted half only.  The one detection fits
    both halves alike (unknown association takes the aliased landmark); returns the weight mass of
    the right half after the scan."""
    rng = np.random.default_rng(seed)
    row = [[x, 1.0] for x in (0.0, 3.0, 6.0, 9.0, 12.0)]
    landmarks = np.array(row + [[6.5, -2.0]])
    N, M = 40, len(landmarks)
    ps = ParticleSet.start(np.zeros(3), 1, N, M, origin=True)
    truth = np.array([0.5, 0.0, 0.0])
    ps.poses[0] = truth + np.where(np.arange(N)[:, None] < N // 2, 0.0, [3.0, 0.0, 0.0])
    ps.poses[0] += rng.normal(0.0, [0.05, 0.05, 0.01], (N, 3))
    ps.means[0] = landmarks
    ps.exists[0] = True
    ps.seen[0] = 5
    ps.covs[0] = np.diag([0.01, 0.01])
    ps.logw[0] = -math.log(N)
    ps.anchor[0] = landmarks
    ps.spread[0] = 0.0
    z = observe(truth, np.array([3.0, 1.0])) + rng.normal(0.0, [SENSOR.sigma_range, SENSOR.sigma_bearing])
    params = FilterParams(n_particles=N, gate_drift=0.0, detection=DetectionModel("constant", 0.9, edge=0.5))
    settings = flt.make_settings(VehicleParams(), SENSOR, params, 1, False)
    policies = flt.policy_arrays([Original()], 2, [math.log(1e-3)], [weigh], 1.0)
    inputs = state.Inputs(odometry=np.zeros((1, 2)), intervals=np.ones(1, dtype=np.int64),
                          obs_lap=np.ones(1, dtype=np.int64), z=z[None, None], detected=np.ones((1, 1, 1), bool),
                          unknown=np.ones(1, dtype=bool), travelled=np.zeros(1), scan_size=np.ones(1, dtype=np.int64),
                          truth=np.zeros((1, 1, 2)), truth_index=np.zeros(1, dtype=np.int64))
    scratch = flt.make_scratch(N, M, 1, 1, 1)
    rec = flt.make_records(1, 1, M, 0, 1)
    kernel.expect_row(ps, 0, settings, scratch)
    kernel.associate_row(ps, policies, 0, inputs, 0, settings, scratch, rec)
    assert rec.updates[0, 0] == N  # every particle took the detection for a landmark of its map
    w = np.exp(ps.logw[0] - ps.logw[0].max())
    return w[: N // 2].sum() / w.sum()


def test_only_the_miss_term_tells_the_aliased_hypotheses_apart():
    seeds = range(40)
    with_term = np.array([_corridor(s, True) for s in seeds])
    without = np.array([_corridor(s, False) for s in seeds])
    # With it, the right half holds most of the weight in every seed (stated share: all 40).
    assert np.all(with_term > 0.5)
    assert np.median(with_term) > 0.85
    # Without it, the halves are alike: which one wins is a coin toss (P(outside 8..32 of 40) < 1e-4).
    assert 8 <= np.sum(without > 0.5) <= 32


# --------------------------------------------------------------------------- the neutral setting and bad input


def test_term_parameters_change_nothing_while_the_term_is_off():
    base = dict(environment="2", landmarks=25, miss_rate=0.25, seeds=1, particles=15, laps=2,
                variants=("original", "counter", "existence"), association="both")
    a = run_configuration(ExperimentConfig(**base))
    b = run_configuration(ExperimentConfig(**base, detection_model="range", detection_pd=0.3, detection_edge=1.0,
                                           existence_probability=0.4, miss_floor=0.2))
    assert a.equals(b)
    # And the term, on, changes the weights of the variant that has it.
    c = run_configuration(ExperimentConfig(**base, miss_likelihood=True))
    assert not np.array_equal(a["neff"].to_numpy(), c["neff"].to_numpy())


@pytest.mark.parametrize("kwargs, name", [
    ({"detection_pd": 1.5}, "detection_pd"),
    ({"detection_pd": -0.1}, "detection_pd"),
    ({"existence_probability": 1.2}, "existence_probability"),
    ({"miss_floor": 0.0}, "miss_floor"),
    ({"miss_floor": 1.0}, "miss_floor"),
    ({"detection_model": "sigmoid"}, "detection_model"),
    ({"detection_edge": 2.5}, "detection_edge"),
    ({"detection_model": "table"}, "detection_table"),
    ({"detection_table": "pd.csv"}, "detection_table"),
])
def test_bad_term_parameters_are_refused_by_name(kwargs, name):
    with pytest.raises(ConfigError, match=name):
        ExperimentConfig(**kwargs)
