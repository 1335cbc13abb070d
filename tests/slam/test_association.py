"""Unknown data association (per-particle maximum likelihood with a chi^2 gate): hand-built cases
whose answer the likelihoods dictate, the gate against scipy, and whole runs."""

import dataclasses
import math

import numpy as np
import pandas as pd
import pytest
from scipy.stats import chi2, multivariate_normal

from fastslam_lite.experiment.config import ExperimentConfig
from fastslam_lite.experiment.run import run_configuration
from fastslam_lite.model.sensor import SensorParams, jacobian_landmark, jacobian_pose, observe
from fastslam_lite.model.vehicle import VehicleParams, propagate
from fastslam_lite.slam import filter as flt
from fastslam_lite.slam import kernel, state
from fastslam_lite.slam.filter import FilterParams, ParticleSet, drift_rates, run_batch
from fastslam_lite.slam.policies import Original

SENSOR = SensorParams()
R = SENSOR.R


@pytest.mark.parametrize("p", [0.5, 0.9, 0.99, 0.999])
def test_gate_is_the_chi2_quantile(p):
    assert FilterParams(gate_probability=p).gate == pytest.approx(chi2.ppf(p, 2), rel=1e-12)


@pytest.mark.parametrize("p", [0.0, 1.0, -0.1, 1.5, math.nan, True])
def test_bad_gate_probability_is_refused(p):
    with pytest.raises(ValueError, match="gate_probability"):
        FilterParams(gate_probability=p)


def _associate(ps, z, detected, gate=FilterParams().gate, log_new=0.0, pose_cov=np.zeros((3, 3)), travelled=0.0,
               drift=np.zeros(2), expect=None):
    """One unknown-association step of row 0 of ``ps`` (kernel.associate_scan) with the cloud's pose
    covariance ``pose_cov``: every slot a candidate, expected as ``expect`` (default: the slots held);
    ``z`` (I, 2) and ``detected`` (I,) by id.  Returns the kernel's records of the step."""
    N, M = ps.exists.shape[1:]
    I = len(z)
    policies = flt.policy_arrays([Original()], 2, [log_new])
    inputs = state.Inputs(odometry=np.zeros((1, 2)), intervals=np.ones(1, dtype=np.int64),
                          obs_lap=np.ones(1, dtype=np.int64), z=np.asarray(z, float)[None],
                          detected=np.asarray(detected, bool)[None, None], unknown=np.ones(1, dtype=bool),
                          travelled=np.array([float(travelled)]), scan_size=np.array([int(np.sum(detected))]),
                          truth=np.zeros((1, I, 2)), truth_index=np.zeros(1, dtype=np.int64))
    settings = flt.make_settings(VehicleParams(), SENSOR, FilterParams(n_particles=N), I, False)._replace(
        gate=float(gate), drift=np.asarray(drift, float))
    scratch = flt.make_scratch(N, M, I, 1, int(np.sum(detected)))
    scratch.cand[:] = True
    scratch.expect[:] = ps.exists[0] if expect is None else expect
    scratch.pose_cov[:] = pose_cov
    rec = flt.make_records(1, 1, M, 1, I)
    kernel.associate_scan(ps, policies, 0, inputs, 0, settings, scratch, rec)
    return rec


def _one_step(landmarks, covs, z_list, gate=FilterParams().gate, log_new=0.0, pose_cov=np.zeros((3, 3))):
    """One association step of one particle at the origin (heading 0) with the given map; the
    particle cloud's pose covariance for the gate is ``pose_cov``."""
    M = len(landmarks) + len(z_list) + 1
    ps = ParticleSet.start(np.zeros(3), 1, 1, M, origin=True)
    for m, (mu, P) in enumerate(zip(landmarks, covs)):
        ps.means[0, 0, m], ps.covs[0, 0, m], ps.exists[0, 0, m] = mu, P, True
        ps.seen[0, 0, m], ps.origin[0, 0, m] = 1, m
    z = np.zeros((M, 2))
    detected = np.zeros(M, dtype=bool)
    for s, zz in enumerate(z_list):  # detections carry ids after the map's (the filter never reads them)
        z[len(landmarks) + s], detected[len(landmarks) + s] = zz, True
    return ps, _associate(ps, z, detected, gate=gate, log_new=log_new, pose_cov=pose_cov)


def test_the_gate_widens_with_the_clouds_pose_uncertainty_and_the_weight_does_not():
    # A detection 0.6 m beside a well-known landmark 3 m ahead: outside the gate of S = H P H^T + R
    # alone, inside it once a pose covariance of 0.5 m (x, y) and 0.03 rad is added, which is what
    # a cloud that drifted for a lap looks like.  Inside, the weight is the particle's own Gaussian
    # likelihood of the innovation (S without the pose term), computed here independently.
    P = np.diag([0.001, 0.001])
    z = observe(np.zeros(3), np.array([3.0, 0.6]))
    ps, counts = _one_step([np.array([3.0, 0.0])], [P], [z])
    assert ps.exists[0, 0].sum() == 2 and counts.updates[0, 0] == 0
    ps, counts = _one_step([np.array([3.0, 0.0])], [P], [z], pose_cov=np.diag([0.25, 0.25, 0.03 ** 2]))
    assert ps.exists[0, 0].sum() == 1 and counts.updates[0, 0] == 1
    H = jacobian_landmark(np.zeros(3), np.array([3.0, 0.0]))
    S = H @ P @ H.T + R
    v = z - observe(np.zeros(3), np.array([3.0, 0.0]))
    assert ps.logw[0, 0] == pytest.approx(multivariate_normal(np.zeros(2), S).logpdf(v), rel=1e-9)


def test_two_landmarks_in_each_others_gate_associate_as_the_likelihoods_say():
    # Two landmarks 0.15 m apart, both within the gate of both detections; the joint assignment
    # that maximises the likelihoods greedily is: the detection closest in Mahalanobis terms to
    # the tighter landmark first.
    P_tight, P_wide = np.diag([0.004, 0.004]), np.diag([0.05, 0.05])
    l0, l1 = np.array([3.0, 0.0]), np.array([3.0, 0.15])
    z_a = observe(np.zeros(3), np.array([3.02, 0.01]))     # close to l0
    z_b = observe(np.zeros(3), np.array([3.0, 0.12]))      # close to l1
    ps, counts = _one_step([l0, l1], [P_tight, P_wide], [z_a, z_b])
    # Expected: likelihoods of all four pairs computed independently from the textbook formulas.
    def loglik(mu, P, z):
        H = np.array([[mu[0] / 3.0, mu[1] / 3.0], [-mu[1] / 9.0, mu[0] / 9.0]])
        r = np.hypot(*mu)
        H = np.array([[mu[0] / r, mu[1] / r], [-mu[1] / r ** 2, mu[0] / r ** 2]])
        S = H @ P @ H.T + R
        v = z - observe(np.zeros(3), mu)
        return -0.5 * v @ np.linalg.solve(S, v) - 0.5 * np.log(np.linalg.det(S)) - np.log(2 * np.pi), v @ np.linalg.solve(S, v)
    ll = {(i, j): loglik(mu, P, z) for i, (mu, P) in enumerate([(l0, P_tight), (l1, P_wide)])
          for j, z in enumerate([z_a, z_b])}
    assert all(d2 <= chi2.ppf(0.99, 2) for _, d2 in ll.values())  # the case really is ambiguous
    first = max(ll, key=lambda k: ll[k][0])
    second = (1 - first[0], 1 - first[1])
    # Both landmarks were updated (seen 2), nothing was created, and the weight is the sum of the
    # two chosen pairs' log likelihoods.
    assert list(ps.seen[0, 0, :2]) == [2, 2] and ps.exists[0, 0].sum() == 2
    assert ps.logw[0, 0] - math.log(1.0) == pytest.approx(ll[first][0] + ll[second][0], rel=1e-9)
    assert counts.updates[0, 0] == 2


def test_a_detection_outside_every_gate_starts_a_landmark_with_weight_p0():
    P = np.diag([0.004, 0.004])
    z_far = observe(np.zeros(3), np.array([3.0, 2.0]))
    ps, counts = _one_step([np.array([3.0, 0.0])], [P], [z_far], log_new=math.log(0.3))
    assert ps.exists[0, 0].sum() == 2 and ps.seen[0, 0, 0] == 1   # the old one missed, not updated
    assert ps.logw[0, 0] == pytest.approx(math.log(0.3))
    assert ps.missed[0, 0, 0] == 1                                  # it was expected and missed
    np.testing.assert_allclose(ps.means[0, 0, 1], [3.0, 2.0], atol=1e-12)


def _run(config, unknown=True):
    """run_configuration with every row's association set to unknown."""
    out = {}

    def with_unknown(inp, *args, **kwargs):
        inp = dataclasses.replace(inp, unknown_association=np.full(len(inp.policies), unknown))
        out["result"] = run_batch(inp, *args, **kwargs)
        return out["result"]

    df = run_configuration(config, engine=with_unknown)
    return df, out["result"]


@pytest.mark.slow
def test_counter_equals_original_before_its_first_prune_under_unknown_association():
    config = ExperimentConfig(environment="3", landmarks=25, miss_rate=0.5, seeds=1, first_seed=1, variants=("original", "counter"))
    df, _ = _run(config)
    a, b = (df[df.variant == v].reset_index(drop=True) for v in ("original", "counter"))
    first = int(np.argmax(b["pruned"].to_numpy() > 0))
    assert b["pruned"].sum() > 0 and first > 0
    for col in ("x_est", "y_est", "heading_est", "neff", "map_size"):
        assert np.array_equal(a[col].to_numpy()[:first], b[col].to_numpy()[:first]), col


@pytest.mark.slow
def test_unknown_association_on_the_six_environments_is_right_99_percent_and_costs_little_accuracy():
    # lambda = 0, Pd = 1, 50 landmarks, three laps, 10 seeds, known and unknown association on the
    # same data.  Stated bounds (docs/protocol.md, "Unknown association across loop closures"):
    # - lap 1, before any loop closes: at least 99 % of detections (particles x detections) go to
    #   their true landmark's entry in every environment, and no map overflows;
    # - the whole run, loop closures included: at least 99 % over the six environments together and
    #   at least 98 % in each (one seed of environment 3 closes its first loop 2.2 m off, with a
    #   neighbour's entry nearer than its own; no per-scan association recovers that);
    # - the last lap's mean position error: at most 20 % above known association's in each
    #   environment and 10 % over all 60 runs.
    correct = total = 0
    err = {"known": 0.0, "unknown": 0.0}
    for environment in "123456":
        config = ExperimentConfig(environment=environment, landmarks=50, miss_rate=0.0, seeds=10,
                                  variants=("original",), association="both")
        df = run_configuration(config)
        unknown = df[df.association == "unknown"]
        lap1 = unknown[unknown.lap == 1]
        assert lap1["associations_correct"].sum() / lap1["associations"].sum() >= 0.99, environment
        assert not unknown["map_overflow"].any(), environment
        accuracy = unknown["associations_correct"].sum() / unknown["associations"].sum()
        assert accuracy >= 0.98, (environment, accuracy)
        correct += unknown["associations_correct"].sum()
        total += unknown["associations"].sum()
        last = df[df.lap == config.laps].groupby("association")["position_error"].mean()
        assert last["unknown"] <= 1.2 * last["known"], (environment, last)
        for mode in err:
            err[mode] += last[mode]
    assert correct / total >= 0.99, correct / total
    assert err["unknown"] <= 1.1 * err["known"], err


def test_drift_rates_match_dead_reckoning_simulated_here():
    # 4,000 straight drives of 400 control steps (120 m) with Bailey's odometry noise: the heading's
    # variance grows by q_phi per metre and the along-track position's by q_s (chi^2 bands on the
    # sample variances, 99.9 %).
    veh = VehicleParams()
    rng = np.random.default_rng(5)
    K, n = 400, 4000
    speeds = veh.speed + veh.sigma_speed * rng.standard_normal((n, K))
    steers = veh.sigma_steer * rng.standard_normal((n, K))
    poses = propagate(np.zeros((n, 3)), speeds, steers, veh.dt, veh.wheelbase)
    distance = veh.speed * veh.dt * K
    q_s, q_phi = drift_rates(veh)
    for sample, expected in ((poses[:, 2], q_phi * distance), (poses[:, 0], q_s * distance)):
        ratio = np.var(sample, ddof=1) / expected
        low, high = chi2.ppf([0.0005, 0.9995], n - 1) / (n - 1)
        # The position's variance also holds a small share from the heading (second order).
        assert low < ratio < high * 1.05, ratio


def test_the_gate_of_a_landmark_seen_long_ago_allows_for_the_drift_since():
    # The same detection 0.6 m beside a landmark: refused when the particle saw the landmark a
    # moment ago, associated when it last saw it a lap (120 m) ago.
    P = np.diag([0.001, 0.001])
    z = observe(np.zeros(3), np.array([3.0, 0.6]))
    drift = drift_rates(VehicleParams())
    for travelled, associated in ((0.0, False), (120.0, True)):
        M = 3
        ps = ParticleSet.start(np.zeros(3), 1, 1, M, origin=True)
        ps.means[0, 0, 0], ps.covs[0, 0, 0], ps.exists[0, 0, 0], ps.seen[0, 0, 0], ps.origin[0, 0, 0] = [3.0, 0], P, True, 1, 0
        zz = np.zeros((M, 2))
        zz[1] = z
        detected = np.array([False, True, False])
        counts = _associate(ps, zz, detected, travelled=travelled, drift=drift)
        assert (counts.updates[0, 0] == 1) == associated
        assert ps.exists[0, 0].sum() == (1 if associated else 2)
        # Either way the particle now holds a sighting of the detection where it placed it.  An
        # association by the drift's allowance is not one the particle's own S expected (d2 > gate),
        # so the drift keeps counting from the last sighting that was.
        slot = 0 if associated else 1
        assert ps.sighting[0, 0, slot, 0] == travelled
        np.testing.assert_allclose(ps.sighting[0, 0, slot, 1:], [3.0, 0.6], atol=1e-12)
        assert ps.last_seen[0, 0, slot] == (0.0 if associated else travelled)


def _d2(mu, P, z):
    """v^T S^-1 v of observation z for a landmark (mu, P) seen from the origin, from the textbook formulas."""
    r = np.hypot(*mu)
    H = np.array([[mu[0] / r, mu[1] / r], [-mu[1] / r ** 2, mu[0] / r ** 2]])
    v = z - observe(np.zeros(3), mu)
    v[1] = (v[1] + np.pi) % (2 * np.pi) - np.pi
    return v @ np.linalg.solve(H @ P @ H.T + R, v)


@pytest.mark.parametrize("offset, sighted, associated", [
    (0.2, True, True),     # mean between the gate and twice it, sighting on the spot: associated
    (0.2, False, False),   # the same without a sighting there: a new landmark
    (0.6, True, False),    # mean beyond twice the gate: the sighting alone does not associate
])
def test_an_entry_is_associated_through_its_last_sighting_only_if_its_mean_is_within_twice_the_gate(
        offset, sighted, associated):
    # A landmark mapped 3 m ahead, seen consistently a moment ago (no drift), whose mean now sits
    # ``offset`` m beside the detection: the offset a cloud that closed a loop off its old map keeps
    # in every innovation.  Its last sighting, if any, is where the detection is.
    P = np.diag([0.001, 0.001])
    z = observe(np.zeros(3), np.array([3.0, offset]))
    gate = FilterParams().gate
    d2 = _d2(np.array([3.0, 0.0]), P, z)
    assert (gate < d2 <= 2 * gate) if offset == 0.2 else d2 > 2 * gate     # the case is what it claims
    M = 3
    ps = ParticleSet.start(np.zeros(3), 1, 1, M, origin=True)
    ps.means[0, 0, 0], ps.covs[0, 0, 0], ps.exists[0, 0, 0], ps.seen[0, 0, 0] = [3.0, 0.0], P, True, 5
    ps.sighting[0, 0, 0] = [0.0, 3.0, offset if sighted else -offset]
    zz = np.zeros((M, 2))
    zz[1] = z
    counts = _associate(ps, zz, np.array([False, True, False]), gate=gate, drift=drift_rates(VehicleParams()))
    assert (counts.updates[0, 0] == 1) == associated
    assert ps.exists[0, 0].sum() == (1 if associated else 2)
    if associated:  # weighted by the particle's own likelihood, S without the sighting's allowance
        H = jacobian_landmark(np.zeros(3), np.array([3.0, 0.0]))
        v = z - observe(np.zeros(3), np.array([3.0, 0.0]))
        assert ps.logw[0, 0] == pytest.approx(multivariate_normal(np.zeros(2), H @ P @ H.T + R).logpdf(v), rel=1e-9)


def test_a_landmark_one_particle_associates_is_still_missed_by_another_that_expected_it():
    # Two particles hold slot 0, both expect it; the detection lies on particle 0's estimate and far
    # beyond every gate of particle 1's (4 m away), so particle 0 updates the landmark and particle 1
    # misses it (and starts a new entry for the detection).
    P = np.diag([0.001, 0.001])
    M = 3
    ps = ParticleSet.start(np.zeros(3), 1, 2, M, origin=True)
    ps.means[0, :, 0] = [[3.0, 0.0], [3.0, 4.0]]
    ps.covs[0, :, 0], ps.exists[0, :, 0], ps.seen[0, :, 0] = P, True, 1
    zz = np.zeros((M, 2))
    zz[1] = observe(np.zeros(3), np.array([3.0, 0.0]))
    counts = _associate(ps, zz, np.array([False, True, False]), drift=drift_rates(VehicleParams()))
    assert list(ps.seen[0, :, 0]) == [2, 1] and list(ps.missed[0, :, 0]) == [0, 1]
    assert counts.missed[0, 0] == 1 and ps.exists[0, 1].sum() == 2


def _random_spd(rng, n, scale):
    a = rng.normal(size=(n, n)) * scale
    return a @ a.T + 1e-6 * np.eye(n)


def test_the_prefilter_passes_every_pair_in_the_gate_and_stops_most_pairs_beyond_it():
    # Random particles, entries and detections, some near and most far.  The gate covariance
    # S' = H P H^T + R + H_x Sigma H_x^T and the innovation are computed here from the textbook
    # Jacobians; the kernel's bounds must cover S's diagonal, and its cheap tests must pass every
    # pair with v^T S'^-1 v <= twice the gate (the loosest gate associate_row uses), while stopping
    # most of the others: the atan2 they save is the point of them.
    rng = np.random.default_rng(7)
    d2_max = 2 * FilterParams().gate
    inside = stopped = outside = 0
    for _ in range(4000):
        pose = np.array([*rng.uniform(-50, 50, 2), rng.uniform(-np.pi, np.pi)])
        r_true, b_true = rng.uniform(0.3, 5.0), rng.uniform(-np.pi / 2, np.pi / 2)
        mu = pose[:2] + r_true * np.array([np.cos(pose[2] + b_true), np.sin(pose[2] + b_true)])
        P = _random_spd(rng, 2, rng.choice([0.01, 0.1, 0.5]))
        pose_cov = _random_spd(rng, 3, rng.choice([0.0, 0.02, 0.2]))
        q_xy, q_h = rng.choice([0.0, 0.01, 0.5]), rng.choice([0.0, 1e-4, 1e-2])
        where = mu + rng.normal(size=2) * rng.choice([0.05, 0.3, 1.0, 3.0])
        z = observe(pose, where) + rng.normal(size=2) * np.sqrt(np.diag(R))
        H, Hx = jacobian_landmark(pose, mu), jacobian_pose(pose, mu)
        Sigma = pose_cov + np.diag([q_xy, q_xy, q_h])
        S = H @ P @ H.T + R + Hx @ Sigma @ Hx.T
        v = z - observe(pose, mu)
        v[1] = (v[1] + np.pi) % (2 * np.pi) - np.pi
        d2 = v @ np.linalg.solve(S, v)
        r = np.hypot(*(mu - pose[:2]))
        s_rr, s_bb = kernel.gate_bounds(np.trace(P), r, pose_cov, np.hypot(pose_cov[0, 2], pose_cov[1, 2]),
                                        q_xy, q_h, R)
        assert s_rr >= S[0, 0] * (1 - 1e-12) and s_bb >= S[1, 1] * (1 - 1e-12)
        placed = pose[:2] + z[0] * np.array([np.cos(pose[2] + z[1]), np.sin(pose[2] + z[1])])
        dx, dy = placed - mu
        for bound_rr, bound_bb in ((S[0, 0], S[1, 1]), (s_rr, s_bb)):
            passes = v[0] ** 2 <= d2_max * bound_rr and kernel.near_detection(z[0], r, dx, dy, bound_rr, bound_bb,
                                                                             d2_max)
            if d2 <= d2_max:
                assert passes, (d2, bound_rr, bound_bb)
                inside += bound_rr == S[0, 0]
            elif bound_rr == S[0, 0]:
                outside += 1
                stopped += not passes
    assert inside > 1000 and outside > 800, (inside, outside)
    assert stopped > 0.5 * outside, (stopped, outside)   # 78 % here


def test_maps_that_grow_as_they_fill_give_the_numbers_of_maps_allocated_in_full():
    # Unknown association allocates map slots as its maps fill (ParticleSet.grown); from one slot,
    # from the default, or from the full three per true landmark plus one per false detection,
    # every number and every final map is the same.
    config = ExperimentConfig(environment="3", landmarks=25, miss_rate=0.5, seeds=1, particles=20,
                              variants=("original", "counter", "existence"), association="unknown", clutter_rate=0.5)
    runs = {}
    for capacity in (1, None, 10 ** 6):
        def with_capacity(*args, **kwargs):
            runs[capacity] = run_batch(*args, map_capacity=capacity, **kwargs)
            return runs[capacity]
        runs[capacity, "df"] = run_configuration(config, engine=with_capacity)
    full = runs[10 ** 6].final
    for capacity in (1, None):
        pd.testing.assert_frame_equal(runs[capacity, "df"], runs[10 ** 6, "df"])
        grown = runs[capacity].final
        M = grown.exists.shape[2]
        assert M < full.exists.shape[2] and not full.exists[:, :, M:].any()   # it did stop short of the full room
        for name in ("poses", "logw", "means", "covs", "exists", "seen", "missed", "streak", "logodds", "origin",
                     "last_seen", "sighting"):
            a, b = getattr(grown, name), getattr(full, name)
            if a.shape[:3] == grown.exists.shape:
                b = b[:, :, :M]
            np.testing.assert_array_equal(a, b, err_msg=name)


def test_a_grown_particle_set_keeps_its_maps_and_adds_empty_slots():
    rng = np.random.default_rng(3)
    ps = ParticleSet.start(np.array([1.0, 2.0, 0.3]), 2, 3, 4, existence=True, origin=True, tentative=True)
    for name in ParticleSet._fields:
        a = getattr(ps, name)
        a[...] = rng.integers(0, 2, a.shape) if a.dtype == bool else rng.integers(-5, 5, a.shape)
    big = ps.grown(7)
    empty = ParticleSet.start(np.zeros(3), 2, 3, 7, existence=True, origin=True, tentative=True)
    np.testing.assert_array_equal(big.poses, ps.poses)
    np.testing.assert_array_equal(big.logw, ps.logw)
    for name in ParticleSet._fields:
        if name in ("poses", "logw"):
            continue
        axis = 1 if name in ("anchor", "spread") else 2
        a, b, e = getattr(ps, name), getattr(big, name), getattr(empty, name)
        assert b.shape[axis] == 7 and b.dtype == a.dtype
        np.testing.assert_array_equal(np.take(b, range(4), axis=axis), a, err_msg=name)
        np.testing.assert_array_equal(np.take(b, range(4, 7), axis=axis), np.take(e, range(4, 7), axis=axis),
                                      err_msg=name)
    with pytest.raises(ValueError, match="n_slots"):
        ps.grown(3)
