"""Property tests of numerical robustness (issue 7, "Numerical robustness" and "Bad input ... property tests").

Hypothesis draws the *structure* of each case (sizes, policies, the kind of every step, seeds); the
bulk arrays come from numpy Generators seeded with hypothesis-drawn integers, so that every case is
reproducible from its printed example and no global random state is touched.

Each test states in a comment what it guards, i.e. which defect would make it fail.
"""

import math
import warnings

import numpy as np
import pandas as pd
import pytest
from hypothesis import event, example, given, settings
from hypothesis import strategies as st

from fastslam_lite.experiment.config import ALL_VARIANTS, MISS_MODELS, ExperimentConfig
from fastslam_lite.experiment.run import run_configuration
from fastslam_lite.model.angles import wrap_angle
from fastslam_lite.model.sensor import SensorParams, in_view, observe
from fastslam_lite.model.vehicle import VehicleParams
from fastslam_lite.slam.filter import RESAMPLERS, FilterParams, ParticleSet
from fastslam_lite.slam.oracle import initialise_landmark, log_normalise, neff, observation_step, predict, resample_due
from fastslam_lite.slam.policies import Counter, Ellipse, Original, expected

SENSOR = SensorParams()
VEHICLE = VehicleParams()
SIGMA = np.array([VEHICLE.sigma_speed, VEHICLE.sigma_steer])
HALF_PI = math.pi / 2
#: Variants that can remove landmarks from a map (the others never prune).
PRUNING_VARIANTS = {"counter", "ellipse", "ellipse-prune-only", "existence"}


# --------------------------------------------------------------------------- helpers


def random_z(rng, shape):
    """Measurements with range in [0.2, 5] m and bearing strictly inside (-pi/2, pi/2)."""
    rng_ = rng.uniform(0.2, 5.0, shape)
    bearing = (2.0 * rng.random(shape) - 1.0) * np.nextafter(HALF_PI, 0.0)
    return np.stack([rng_, bearing], axis=-1)


def assert_particle_invariants(ps: ParticleSet, normalised: bool = True):
    """The invariants every particle set must satisfy between observation steps."""
    B, N, M = ps.exists.shape
    covs = ps.covs[ps.exists]                                   # (E, 2, 2), existing landmarks only
    assert np.all(np.isfinite(covs)), "non-finite covariance of an existing landmark"
    # Exactly symmetric (the package builds covariances with _symmetric and scales them as a whole).
    assert np.array_equal(covs[:, 0, 1], covs[:, 1, 0]), "covariance not exactly symmetric"
    if len(covs):
        eig = np.linalg.eigvalsh(covs)
        assert np.all(np.isfinite(eig)) and np.all(eig > 0), f"covariance not positive-definite: {eig.min()}"
    assert np.all(np.isfinite(ps.means[ps.exists])), "non-finite landmark mean"
    assert np.all(np.isfinite(ps.poses)), "non-finite pose"
    heading = ps.poses[..., 2]
    assert np.all((heading >= -math.pi) & (heading < math.pi)), "heading outside [-pi, pi)"
    assert np.all(np.isfinite(ps.logw)), "non-finite log weight"
    if normalised:
        np.testing.assert_allclose(np.exp(ps.logw).sum(axis=1), 1.0, rtol=0, atol=1e-12)
    assert np.all(ps.seen[ps.exists] >= 1), "existing landmark with seen < 1"
    assert np.all(ps.missed >= 0), "negative miss count"


def policy_strategy():
    return st.one_of(
        st.just(Original()),
        st.builds(Counter, st.floats(1e-6, 10.0)),
        st.builds(Ellipse, st.floats(1.0, 4.0), st.one_of(st.floats(1e-6, 10.0), st.just(math.inf))),
    )


STEP = st.tuples(
    st.sampled_from(["predict", "teleport", "still"]),   # how the particles move before the step
    st.floats(0.0, 1.0),                                  # detection probability of each landmark
    st.booleans(),                                        # consistent (True) or random (False) z
    st.booleans(),                                        # resampling test after this step
)


# --------------------------------------------------------------------------- 1. random sequences


@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_particles=st.integers(2, 20),
    n_landmarks=st.integers(1, 8),
    policies=st.lists(policy_strategy(), min_size=1, max_size=3),
    steps=st.lists(STEP, min_size=5, max_size=40),
    neff_fraction=st.floats(0.5, 1.0),
    resampler=st.sampled_from(RESAMPLERS),
)
def test_random_observation_sequences_keep_every_invariant(seed, n_particles, n_landmarks, policies, steps,
                                                           neff_fraction, resampler):
    # Guards: covariances that lose symmetry or positive-definiteness through updates, inflation or
    # resampling; NaN/inf in means, poses or weights; weights that do not sum to 1 after normalisation;
    # headings leaving [-pi, pi); broken seen/missed counts.  Also guards the conservative candidate
    # bound of expected_candidates (its expected/missed counts must equal the brute-force expected set)
    # and the policies' prune rules on the entries missed at each step.
    rng = np.random.default_rng(seed)
    B, N, M = len(policies), n_particles, n_landmarks
    policies = tuple(policies)
    ps = ParticleSet.start([0.0, 0.0, rng.uniform(-math.pi, math.pi)], B, N, M)
    truth = rng.uniform(-4.0, 4.0, (M, 2))
    fparams = FilterParams(n_particles=N, neff_fraction=neff_fraction, resampler=resampler)
    resample_rngs = [np.random.default_rng([seed, b]) for b in range(B)]
    tally = {"updates": 0, "missed": 0, "pruned": 0, "resampled": 0}
    for kind, p_detect, consistent, resample in steps:
        if kind == "predict":
            K = int(rng.integers(1, 10))
            odo = np.stack([rng.uniform(0.0, 3.0, (B, K)), rng.uniform(-0.5, 0.5, (B, K))], axis=-1)
            predict(ps, odo, rng.standard_normal((B, 2, N, K)), SIGMA, VEHICLE)
        elif kind == "teleport":
            ps.poses[..., :2] += rng.normal(0.0, 1.0, (B, N, 2))
            ps.poses[..., 2] = wrap_angle(ps.poses[..., 2] + rng.uniform(-20.0, 20.0, (B, N)))
        detected = rng.random((B, M)) < p_detect
        if consistent:
            # What a sensor at each row's first particle would report (noise included).
            ref = ps.poses[:, 0]
            z = observe(ref[:, None, :], truth[None, :, :]) + rng.normal(0, 1, (B, M, 2)) * [0.1, 0.02]
            z[..., 1] = wrap_angle(z[..., 1])
            detected &= in_view(ref[:, None, :], truth[None, :, :], SENSOR) & (z[..., 0] > 0.2)
        else:
            z = random_z(rng, (B, M))

        exists0, covs0 = ps.exists.copy(), ps.covs.copy()
        expect = expected(ps.poses, ps.means, ps.exists, SENSOR)           # brute force (B, N, M)
        out = observation_step(ps, detected, z, policies, SENSOR)
        missed = expect & ~detected[:, None, :]
        for name in ("updates", "missed", "pruned"):
            tally[name] += int(np.sum(out[name]) > 0)
        np.testing.assert_allclose(out["expected"], expect.sum(axis=(1, 2)) / N, rtol=0, atol=1e-12)
        np.testing.assert_allclose(out["missed"], missed.sum(axis=(1, 2)) / N, rtol=0, atol=1e-12)
        for b, policy in enumerate(policies):
            mb = missed[b]
            if isinstance(policy, Original):
                assert np.array_equal(ps.exists[b][mb], exists0[b][mb])
                assert np.array_equal(ps.covs[b][mb], covs0[b][mb])
            elif isinstance(policy, Counter):
                keep = ps.seen[b][mb] / ps.missed[b][mb] >= policy.threshold
                assert np.array_equal(ps.exists[b][mb], keep)
            else:
                assert np.array_equal(ps.covs[b][mb], covs0[b][mb] * policy.factor)
                area = ps.covs[b][mb][:, 0, 0] * ps.covs[b][mb][:, 1, 1]
                assert np.array_equal(ps.exists[b][mb], ~(area > policy.threshold))
        # Landmarks observed now are held by every particle.
        assert np.all(ps.exists.transpose(0, 2, 1)[detected])

        ps.logw[...] = log_normalise(ps.logw)
        assert_particle_invariants(ps)
        if resample:
            n_eff = neff(ps.logw)
            assert np.all((n_eff >= 1 - 1e-9) & (n_eff <= N * (1 + 1e-12)))
            due = resample_due(ps, n_eff, fparams, resample_rngs)
            tally["resampled"] += int(due.any())
            assert np.all(ps.logw[due] == -math.log(N))
            assert_particle_invariants(ps)
    # Coverage of the generated cases (shown by --hypothesis-show-statistics).
    for name, count in tally.items():
        event(f"steps with {name}: {'0' if count == 0 else '1-4' if count < 5 else '5+'}")


# --------------------------------------------------------------------------- 2. underflow


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_rows=st.integers(1, 3),
    n_particles=st.integers(2, 20),
    n_landmarks=st.integers(1, 8),
    far=st.floats(50.0, 500.0),
    rounds=st.integers(1, 5),
)
def test_weights_stay_normalised_when_every_likelihood_underflows(seed, n_rows, n_particles, n_landmarks,
                                                                  far, rounds):
    # Guards: naive normalisation exp(logw) / sum(exp(logw)), which is 0/0 = NaN when every particle's
    # likelihood underflows (here loglik << -745 for all particles), and Neff outside [1, N].
    rng = np.random.default_rng(seed)
    B, N, M = n_rows, n_particles, n_landmarks
    ps = ParticleSet.start([0.0, 0.0, 0.0], B, N, M)
    policies = (Original(),) * B
    everything = np.ones((B, M), dtype=bool)
    observation_step(ps, everything, random_z(rng, (B, M)), policies, SENSOR)       # maps within 5 m
    ps.poses[..., :2] += rng.normal(0.0, 0.05, (B, N, 2))                           # particles differ
    for _ in range(rounds):
        # Ranges tens to hundreds of metres beyond every mapped landmark: wildly inconsistent.
        z = np.stack([rng.uniform(far, 2 * far, (B, M)), rng.uniform(-math.pi, math.pi, (B, M))], axis=-1)
        observation_step(ps, everything, z, policies, SENSOR)
    assert np.all(np.isfinite(ps.logw))
    assert np.all(ps.logw < -1e4), "precondition: every particle's likelihood underflows exp()"
    assert np.all(np.exp(ps.logw) == 0.0)
    ps.logw[...] = log_normalise(ps.logw)
    assert_particle_invariants(ps)
    n_eff = neff(ps.logw)
    assert np.all(np.isfinite(n_eff)) and np.all((n_eff >= 1 - 1e-9) & (n_eff <= N * (1 + 1e-12)))
    # Resampling from those weights works and resets them.
    due = resample_due(ps, n_eff, FilterParams(n_particles=N, neff_fraction=1.0),
                       [np.random.default_rng([seed, b]) for b in range(B)])
    assert np.all(ps.logw[due] == -math.log(N))
    assert_particle_invariants(ps)


@settings(max_examples=50, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 50),
    level=st.floats(-1e300, 0.0),
    spread=st.floats(0.0, 1e6),
)
@example(seed=0, n=20, level=-1e300, spread=0.0)
@example(seed=1, n=20, level=-1e6, spread=1e6)
def test_log_normalise_of_tiny_weights(seed, n, level, spread):
    # Guards: log_normalise/neff returning NaN, inf or unnormalised weights for log weights far below
    # exp()'s range (down to -1e300), equal or spread out.
    logw = level - spread * np.random.default_rng(seed).random((3, n))
    out = log_normalise(logw)
    assert np.all(np.isfinite(out)) and np.all(out <= 0)
    np.testing.assert_allclose(np.exp(out).sum(axis=-1), 1.0, rtol=0, atol=1e-12)
    n_eff = neff(out)
    assert np.all((n_eff >= 1 - 1e-9) & (n_eff <= n * (1 + 1e-12)))


# --------------------------------------------------------------------------- 3. inflation


def _map_then_miss(rng, B, N, M, factor, misses):
    """Landmarks observed once from the start pose, then expected-but-missed ``misses`` times."""
    ps = ParticleSet.start([0.0, 0.0, 0.0], B, N, M)
    z = np.stack([rng.uniform(0.5, 4.5, (B, M)), rng.uniform(-1.2, 1.2, (B, M))], axis=-1)
    policies = (Ellipse(factor, math.inf),) * B
    observation_step(ps, np.ones((B, M), bool), z, policies, SENSOR)
    for _ in range(misses):
        out = observation_step(ps, np.zeros((B, M), bool), z, policies, SENSOR)
        assert np.all(out["missed"] == M)           # every landmark stays expected and is missed
    return ps, z, policies


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    n_rows=st.integers(1, 3),
    n_particles=st.integers(1, 10),
    n_landmarks=st.integers(1, 4),
    factor=st.floats(1.0, 4.0),
    misses=st.integers(1, 200),
)
@example(seed=0, n_rows=1, n_particles=3, n_landmarks=2, factor=2.0, misses=200)
@example(seed=1, n_rows=2, n_particles=5, n_landmarks=4, factor=4.0, misses=200)
def test_inflation_then_update_stays_finite_and_spd(seed, n_rows, n_particles, n_landmarks, factor, misses):
    # Guards: overflow or loss of positive-definiteness of covariances inflated up to 4**200 times, and
    # an EKF update of such a landmark that is not finite or not SPD (the P - K S K^T cancellation the
    # information form is there to avoid), or whose posterior is not the flat-prior G R G^T.
    rng = np.random.default_rng(seed)
    B, N, M = n_rows, n_particles, n_landmarks
    ps, z, policies = _map_then_miss(rng, B, N, M, factor, misses)
    assert np.all(ps.exists) and np.all(ps.missed == misses) and np.all(ps.seen == 1)
    init = initialise_landmark(ps.poses[:, :, None, :], np.broadcast_to(z[:, None], (B, N, M, 2)), SENSOR.R)[1]
    np.testing.assert_allclose(ps.covs, init * factor ** misses, rtol=1e-12)
    assert_particle_invariants(ps)
    observation_step(ps, np.ones((B, M), bool), z, policies, SENSOR)
    assert_particle_invariants(ps, normalised=False)
    if factor ** misses > 1e12:
        # A flat prior: the posterior is the fresh landmark's G R G^T (the measurement alone).
        np.testing.assert_allclose(ps.covs, init, rtol=1e-4)
    ps.logw[...] = log_normalise(ps.logw)
    assert_particle_invariants(ps)


@pytest.mark.parametrize("scale, misses", [(1e-200, 1), (1.0, 530)])
def test_update_after_extreme_rescaling_stays_finite(scale, misses):
    # Guards the scaled 2x2 inverses of ekf_update: Ellipse(2, inf) inflates without bound, and a
    # long-observed landmark's covariance only shrinks.  With det(P) formed unscaled, a covariance of
    # 1e-200 x its initial size (det underflows to 0 -> 0/0) or 530 misses with factor 2 (det overflows
    # -> inf - inf) made the next update return a NaN covariance, then a NaN log weight for the row.
    rng = np.random.default_rng(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ps, z, policies = _map_then_miss(rng, 1, 2, 1, 2.0, misses)
        ps.covs[...] *= scale
        for _ in range(2):
            observation_step(ps, np.ones((1, 1), bool), z, policies, SENSOR)
    assert_particle_invariants(ps, normalised=False)


# --------------------------------------------------------------------------- 4. valid configurations


def assert_run_table_is_finite(df: pd.DataFrame, particles: int, n_landmarks: int):
    """No NaN or inf in any numeric column; map_rmse NaN only where the best particle's map may be
    empty, NEES only where the weights sit on too few particles (a singular cloud covariance)."""
    numeric = df.select_dtypes(include=["number", "bool"]).drop(columns=["map_rmse", "nees"])
    bad = [c for c in numeric if not np.all(np.isfinite(numeric[c].to_numpy(dtype=float)))]
    assert not bad, f"non-finite values in {bad}"
    # A 3-D covariance needs at least 4 particles of non-zero weight, so then Neff < 4; with only 4
    # particles in all, 4 nearly coplanar poses are numerically singular too (hypothesis found one).
    if particles > 4:
        assert (df.loc[~np.isfinite(df["nees"]), "neff"] < 4).all()
    assert np.all((df["neff"] >= 1 - 1e-9) & (df["neff"] <= particles * (1 + 1e-12)))
    assert np.all((df["heading_est"] >= -math.pi) & (df["heading_est"] < math.pi))
    assert np.all((df["map_size"] >= 0) & (df["map_size"] <= n_landmarks))
    assert np.all(df.loc[~df["variant"].isin(PRUNING_VARIANTS), "pruned"] == 0)
    # map_rmse is NaN exactly when the best particle holds no landmark.  Guaranteed non-empty: any step
    # that observed something (observed landmarks are created in every particle and cannot be pruned in
    # that step) and, for variants that never prune, every step after the first observation.  A pruning
    # variant may empty maps later, but only after a prune.
    g = df.groupby(["variant", "seed"], sort=False)
    seen_any = g["observed"].cumsum() > 0
    pruned_any = g["pruned"].cumsum() > 0
    nan = df["map_rmse"].isna()
    ok = ~seen_any | (df["variant"].isin(PRUNING_VARIANTS) & pruned_any & (df["observed"] == 0))
    assert not np.any(nan & ~ok), df.loc[nan & ~ok, ["variant", "seed", "step", "observed", "map_size"]]
    assert np.all(np.isfinite(df.loc[~nan, "map_rmse"]))


@settings(max_examples=10, deadline=None)
@given(
    environment=st.sampled_from([str(i) for i in range(1, 7)]),
    landmarks=st.sampled_from([25, 50, 75]),
    miss_rate=st.floats(0.0, 1.0),
    counter_threshold=st.floats(0.0, 10.0, exclude_min=True),
    ellipse_factor=st.floats(1.0, 8.0),
    ellipse_threshold=st.floats(0.0, 10.0, exclude_min=True),
    miss_model=st.sampled_from(MISS_MODELS),
    particles=st.integers(1, 20),
    variants=st.lists(st.sampled_from(ALL_VARIANTS), min_size=1, max_size=len(ALL_VARIANTS), unique=True),
    resampler=st.sampled_from(RESAMPLERS),
    first_seed=st.integers(0, 1000),
    seeds=st.integers(1, 2),
)
@example(environment="6", landmarks=75, miss_rate=1.0, counter_threshold=10.0, ellipse_factor=8.0,
         ellipse_threshold=1e-300, miss_model="per-observation", particles=1, variants=list(ALL_VARIANTS),
         resampler="systematic", first_seed=0, seeds=1)
def test_any_valid_configuration_runs_without_nan(environment, landmarks, miss_rate, counter_threshold,
                                                  ellipse_factor, ellipse_threshold, miss_model, particles,
                                                  variants, resampler, first_seed, seeds):
    # Guards: a combination of valid parameters that raises, or that leaves NaN/inf in the run table
    # (issue 7, "property tests that any combination of valid parameters runs without error or NaN").
    config = ExperimentConfig(environment=environment, landmarks=landmarks, miss_rate=miss_rate,
                              seeds=seeds, first_seed=first_seed, particles=particles, variants=tuple(variants),
                              counter_threshold=counter_threshold, ellipse_factor=ellipse_factor,
                              ellipse_threshold=ellipse_threshold, miss_model=miss_model, laps=2,
                              resampler=resampler)
    df = run_configuration(config)
    assert len(df) > 0 and set(df["variant"]) == set(variants) and set(df["seed"]) == set(config.seed_list)
    assert_run_table_is_finite(df, particles, landmarks)


# --------------------------------------------------------------------------- 5. a long run


@pytest.mark.slow
def test_long_run_ends_with_finite_numbers_everywhere():
    # Guards: slow drift to NaN/inf (weights, poses, covariances under repeated inflation and
    # resampling) over 20 laps with 1,000 particles: the "long run" criterion.  ~12-17 s.
    config = ExperimentConfig(environment="1", landmarks=25, miss_rate=0.5, seeds=1, particles=1000,
                              variants=("original", "counter", "ellipse"), laps=20)
    df, result = run_configuration(config, return_result=True)
    assert df["lap"].max() == 20
    assert_run_table_is_finite(df, 1000, 25)
    ps = result.final
    assert_particle_invariants(ps)
    assert np.all(ps.map_size.mean(axis=1) > 0)


# --------------------------------------------------------------------------- edge of the angle wrap


def test_wrap_angle_is_half_open():
    # Guards the fold-back in wrap_angle: (x + pi) % 2pi rounds up to 2pi for x = nextafter(-pi, -inf),
    # which returned exactly +pi, outside the documented [-pi, pi).
    x = np.array([np.nextafter(-math.pi, -math.inf), -math.pi, math.pi, 3 * math.pi])
    w = wrap_angle(x)
    assert np.all((w >= -math.pi) & (w < math.pi)), w
