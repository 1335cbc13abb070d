"""The compiled filter against the vectorised-numpy oracle, bit for bit, and the kernel's pieces.

:mod:`fastslam_lite.slam.kernel` promises the very doubles that :mod:`fastslam_lite.slam.oracle` (the numpy
filter that produced the committed thesis tables) gives.  These tests hold it to that on whole runs
of the study (every variant and ablation, both miss models, both resamplers, N = 100 and 1,000), on
random small batches drawn by hypothesis, and piece by piece: numpy's summation order, the angle wrap,
the in-place resampling copy, the random streams drawn inside the kernel and numba's on-disk cache.
"""

import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fastslam_lite.experiment.config import ABLATIONS, VARIANTS, ExperimentConfig
from fastslam_lite.experiment.run import run_configuration
from fastslam_lite.model.angles import wrap_angle
from fastslam_lite.model.sensor import SensorParams
from fastslam_lite.slam import kernel, oracle
from fastslam_lite.slam.filter import BatchInput, FilterParams, run_batch
from fastslam_lite.slam.policies import Counter, Ellipse, Original
from fastslam_lite.slam.state import ParticleSet

#: The variants the numpy oracle knows (the thesis study and the ablations of method 2).
ORACLE_VARIANTS = VARIANTS + ABLATIONS
STATE = ("poses", "logw", "means", "covs", "exists", "seen", "missed", "streak", "anchor", "spread")
MAP_STATE = ("means", "covs", "seen", "missed", "streak")


def assert_identical(compiled, oracle):
    """Every record, the final particle sets and the prune counts equal as doubles (NaN = NaN)."""
    # Both record association counts (known association: all correct) and the evaluation-only map
    # records, which both compute with the same functions.
    assert set(oracle.records) == set(compiled.records)
    assert np.array_equal(compiled.records["associations"], compiled.records["associations_correct"])
    assert not compiled.records["map_overflow"].any()
    for name in oracle.records:
        a, b = compiled.records[name], oracle.records[name]
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), \
            f"record {name!r} differs at {np.argwhere(a != b)[:3].tolist()}"
    # A map slot no particle holds is not state: nothing reads it before a new entry initialises it
    # (and the compiled resampling does not copy the slots past the last one held).
    held = oracle.final.exists
    assert np.array_equal(compiled.final.exists, held)
    for name in STATE:
        a, b = getattr(compiled.final, name), getattr(oracle.final, name)
        if name in MAP_STATE:
            a, b = a[held], b[held]
        assert np.array_equal(a, b, equal_nan=True), name
    assert np.array_equal(compiled.pruned_ids, oracle.pruned_ids)
    assert np.array_equal(compiled.best, oracle.best)


def both_configuration(config):
    _, compiled = run_configuration(config, return_result=True)
    _, numpy_filter = run_configuration(config, return_result=True, engine=oracle.run_batch)
    return compiled, numpy_filter


@pytest.mark.slow
@pytest.mark.parametrize("environment, landmarks, miss_rate, miss_model, particles, resampler, variants, first, seeds", [
    ("5", 50, 0.25, "per-pass", 100, "stratified", ORACLE_VARIANTS, 0, 2),
    ("2", 75, 0.50, "per-observation", 100, "stratified", ORACLE_VARIANTS, 3, 1),
    ("3", 25, 0.10, "per-pass", 1000, "stratified", ("original", "counter", "ellipse"), 2, 1),
    ("6", 50, 0.50, "per-observation", 1000, "systematic", ("counter", "ellipse-prune-only"), 4, 1),
    ("4", 50, 0.50, "per-pass", 100, "systematic", ORACLE_VARIANTS, 1, 1),
])
def test_compiled_filter_equals_numpy_filter_on_study_runs(environment, landmarks, miss_rate, miss_model,
                                                           particles, resampler, variants, first, seeds):
    config = ExperimentConfig(environment=environment, landmarks=landmarks, miss_rate=miss_rate,
                              miss_model=miss_model, particles=particles, resampler=resampler,
                              variants=variants, first_seed=first, seeds=seeds)
    compiled, numpy_filter = both_configuration(config)
    # The runs must exercise what they compare: resamplings and, for the pruning variants, prunes.
    assert compiled.records["resampled"].any()
    assert compiled.records["pruned"].sum() > 0 or set(variants) <= {"original", "original-nomiss",
                                                                     "ellipse-inflate-only"}
    assert_identical(compiled, numpy_filter)


policies = st.one_of(
    st.just(Original()),
    st.builds(Counter, threshold=st.sampled_from([0.5, 1.0, 2.0])),
    st.builds(Ellipse, factor=st.sampled_from([1.0, 1.5, 2.0, 4.0]), threshold=st.sampled_from([0.01, 0.5, math.inf]),
              inflate=st.booleans()),
)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), n_particles=st.integers(1, 12), n_landmarks=st.integers(1, 6),
       n_steps=st.integers(1, 25), every=st.integers(1, 4), row_policies=st.lists(policies, min_size=1, max_size=4),
       groups=st.integers(1, 2), resampler=st.sampled_from(["stratified", "systematic"]),
       fov=st.sampled_from([90.0, 60.0, 180.0]), p_detect=st.floats(0.0, 1.0))
def test_compiled_filter_equals_numpy_filter_on_random_batches(seed, n_particles, n_landmarks, n_steps, every,
                                                               row_policies, groups, resampler, fov, p_detect):
    # Random worlds the study never builds: landmarks all around a short straight drive, random
    # detections (with misses of landmarks that are in view), several rows per odometry group.
    rng = np.random.default_rng(seed)
    B, M, J = len(row_policies) * groups, n_landmarks, n_steps
    T = J * every
    sensor = SensorParams(fov_half_angle=math.radians(fov), every=every)
    odometry = np.stack([np.c_[rng.uniform(1, 4, T), rng.uniform(-0.5, 0.5, T)] for _ in range(groups)])
    z = np.stack([rng.uniform([0.2, -1.5], [6.0, 1.5], (J, groups, M, 2))[..., 0],
                  rng.uniform(-1.5, 1.5, (J, groups, M))], axis=-1)
    inp = BatchInput(
        start_pose=rng.uniform(-1, 1, 3), odometry=odometry,
        group=np.repeat(np.arange(groups), len(row_policies)),
        obs_step=np.arange(1, J + 1) * every, obs_lap=np.minimum(1 + np.arange(J) * 3 // max(J, 1), 3),
        z=z, detected=rng.random((J, B, M)) < p_detect, policies=tuple(row_policies) * groups)
    params = FilterParams(n_particles=n_particles, resampler=resampler)
    truth = rng.uniform(-5, 5, (M, 2)) if seed % 2 else None
    results = []
    for run in (run_batch, oracle.run_batch):
        motion = [np.random.default_rng([seed, g]) for g in range(groups)]
        resample = [np.random.default_rng([seed, 99]) for _ in range(B)]
        results.append(run(inp, motion, resample, sensor=sensor, params=params,
                           truth_landmarks=truth))
    assert_identical(*results)


@pytest.mark.parametrize("n", [0, 1, 7, 8, 9, 127, 128, 129, 256, 1000, 4097, 100_003])
def test_pairwise_sum_is_numpys_sum(n):
    # Terms over eight decades, so that any other order of the additions shows in the last bits.
    rng = np.random.default_rng(n)
    for _ in range(5):
        x = rng.standard_normal(n) * 10.0 ** rng.uniform(-4, 4, n)
        assert kernel.pairwise_sum(x, 0, n) == np.sum(x)
        if n > 3:
            assert kernel.pairwise_sum(x, 3, n - 3) == np.sum(x[3:])


def test_wrap_is_wrap_angle_on_edges_and_random_angles():
    eps = np.finfo(float).eps
    edges = [0.0, -0.0, math.pi, -math.pi, math.pi - eps, -math.pi - 4 * eps, -math.pi + eps, 3 * math.pi,
             -3 * math.pi, 1e6, -1e6, 2 * math.pi, -2 * math.pi, 1e-300]
    angles = np.r_[edges, np.random.default_rng(0).uniform(-50, 50, 10_000)]
    expected = wrap_angle(angles)
    got = np.array([kernel.wrap(a) for a in angles])
    assert np.array_equal(got, expected)
    assert np.all((got >= -math.pi) & (got < math.pi))


@pytest.mark.parametrize("seed", range(5))
def test_in_place_resampling_equals_a_gather(seed):
    # Random particle sets whose last two map slots no particle holds (as in a map that has room
    # to grow): every slot a particle holds, and every existence flag, must equal a gather.  The
    # slots beyond the last one held are not copied, so they are left out of the comparison.
    rng = np.random.default_rng(seed)
    B, N, M = 3, 9, 6
    ps = ParticleSet.start(np.zeros(3), B, N, M, existence=seed % 2 == 1, origin=seed >= 2)
    ps.poses[:] = rng.standard_normal(ps.poses.shape)
    for name in ("logodds", "means", "covs", "last_seen", "sighting"):
        getattr(ps, name)[:] = rng.standard_normal(getattr(ps, name).shape)
    ps.exists[:] = rng.random(ps.exists.shape) < 0.5
    ps.exists[:, :, M - 2:] = False
    for name in ("seen", "missed", "streak", "origin"):
        getattr(ps, name)[:] = rng.integers(0, 9, getattr(ps, name).shape)
    due = np.array([0, 2])
    ancestors = np.sort(rng.integers(0, N, (2, N)), axis=1)
    names = (("poses", "means", "covs", "exists", "seen", "missed", "streak") + (("logodds",) if seed % 2 else ())
             + (("origin", "last_seen", "sighting") if seed >= 2 else ()))
    expected = {name: getattr(ps, name).copy() for name in names}
    for name, arr in expected.items():
        arr[due] = arr[due[:, None], ancestors]
    for b, a in zip(due, ancestors):
        kernel.resample_row(ps, b, a)
    assert np.array_equal(ps.exists, expected["exists"])
    for name, arr in expected.items():
        held = slice(None) if name in ("poses", "exists") else (slice(None), slice(None), slice(0, M - 2))
        assert np.array_equal(getattr(ps, name)[held], arr[held]), name
    with pytest.raises(ValueError, match="sorted"):
        kernel.resample_row(ps, 0, ancestors[0, ::-1].copy())


def test_used_slots_is_one_past_the_last_slot_any_particle_holds():
    exists = np.zeros((2, 3, 7), dtype=bool)
    exists[0, 1, 4] = exists[0, 2, 1] = True
    assert kernel.used_slots(exists, 0) == 5 and kernel.used_slots(exists, 1) == 0
    exists[1, 0, 6] = True
    assert kernel.used_slots(exists, 1) == 7


@pytest.mark.parametrize("stratified", [True, False])
def test_kernel_ancestors_are_numpys_inverse_cdf(stratified):
    # Weights with zeros, ties and one dominant particle; the CDF may end a hair below 1.
    rng = np.random.default_rng(3)
    for N in (1, 2, 7, 100):
        for w in (rng.dirichlet(np.ones(N)), rng.dirichlet(np.full(N, 0.05)), np.eye(N)[N // 2]):
            u = rng.random(N)
            want = (oracle.stratified_resample(w, u) if stratified
                    else oracle.systematic_resample(w, u[0]))
            got = np.zeros(N, dtype=np.int64)
            kernel.ancestors_from_weights(w, u, stratified, np.zeros(N), got)
            assert np.array_equal(got, want)
            # side 'left' (the true-map localisation's resampling): numpy's searchsorted, capped.
            points = (np.arange(N) + (u if stratified else u[0])) / N
            kernel.ancestors_from_weights(w, u, stratified, np.zeros(N), got, False)
            assert np.array_equal(got, np.minimum(np.searchsorted(np.cumsum(w), points, side="left"), N - 1))
            # A point on a CDF value itself: left and right differ by the ties.
            cdf = np.cumsum(w)
            assert kernel.search_sorted(cdf, cdf[0], False) == np.searchsorted(cdf, cdf[0], side="left")
            assert kernel.search_sorted(cdf, cdf[0], True) == np.searchsorted(cdf, cdf[0], side="right")


def test_the_kernels_draws_continue_numpys_streams():
    # The kernel draws the prediction noise from the group's numpy Generator itself: the very
    # numbers of rng.standard_normal, and the Generator's state moves on with them, so that numpy's
    # next draws continue the same stream (and the kernel's, numpy's).
    ours, theirs = np.random.default_rng(7), np.random.default_rng(7)
    for n in (1, 16, 1600, 3):
        got = np.zeros(n + 2)
        kernel.draw_noise(ours, got, n)
        assert np.array_equal(got[:n], theirs.standard_normal(n)) and not got[n:].any()
        assert np.array_equal(ours.standard_normal(5), theirs.standard_normal(5))


def test_the_kernel_loads_from_the_on_disk_cache_in_a_fresh_process():
    # Guards the cache itself (a recursive kernel once compiled fine but crashed when loaded from
    # the cache): a fresh process must load the kernel from the cache the tests already filled (make
    # warms it), compile nothing, and give the run of this process bit for bit.
    config = ExperimentConfig(seeds=1, variants=("ellipse",), laps=2)
    here = run_configuration(config)["x_est"].sum().hex()
    code = ("from fastslam_lite.experiment.config import ExperimentConfig; "
            "from fastslam_lite.experiment.run import run_configuration; from fastslam_lite.slam import kernel; "
            "df = run_configuration(ExperimentConfig(seeds=1, variants=('ellipse',), laps=2)); "
            "print(df['x_est'].sum().hex(), sum(kernel.run_group.stats.cache_hits.values()), "
            "sum(kernel.run_group.stats.cache_misses.values()))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    there, hits, misses = out.stdout.split()
    assert there == here and int(hits) >= 1 and int(misses) == 0


@pytest.mark.parametrize("resampler", ["stratified", "systematic"])
def test_resampling_uniforms_drawn_ahead_in_blocks_are_the_generators_stream(resampler, monkeypatch):
    # The kernel takes each row's resampling uniforms from a block drawn ahead from its Generator and
    # returns for the next block when one is used up: with blocks of one resampling (a return before
    # every step after a resampling) the numbers must be those of the default blocks, and the run
    # must resample more often than one block holds, or the refill is not exercised.
    from fastslam_lite.slam import filter as compiled_filter

    config = ExperimentConfig(environment="5", landmarks=25, seeds=2, laps=2, resampler=resampler,
                              variants=("original", "counter"))
    block = compiled_filter.RESAMPLE_BLOCK
    _, blocks = run_configuration(config, return_result=True)
    monkeypatch.setattr(compiled_filter, "RESAMPLE_BLOCK", 1)
    _, single = run_configuration(config, return_result=True)
    assert blocks.records["resampled"].sum(axis=0).min() > block  # the default block: refilled at least once
    for name in blocks.records:
        assert np.array_equal(blocks.records[name], single.records[name], equal_nan=True), name
    assert np.array_equal(blocks.final.poses, single.final.poses)


@pytest.mark.parametrize("association", ["known", "unknown"])
@pytest.mark.parametrize("proposal", ["fastslam1", "fastslam2"])
def test_the_estimate_is_the_weighted_mean_of_the_particles_it_was_taken_from(proposal, association):
    # The estimate takes the headings' cosines and sines from the kernel's scratch, where the
    # prediction (and FastSLAM 2.0's update, which moves the poses) left them: at a last step without
    # resampling, the records must be the weighted mean of the final particles, computed here.
    config = ExperimentConfig(environment="3", landmarks=25, seeds=3, laps=2, miss_rate=0.0, proposal=proposal,
                              association=association, variants=("original",))
    _, result = run_configuration(config, return_result=True)
    rec, final = result.records, result.final
    checked = 0
    for b in np.flatnonzero(~rec["resampled"][-1]):
        w = np.exp(final.logw[b])
        phi = final.poses[b, :, 2]
        heading = math.atan2(float(np.sum(w * np.sin(phi))), float(np.sum(w * np.cos(phi))))
        assert abs(wrap_angle(rec["heading_mean"][-1, b] - heading)) < 1e-12
        assert np.allclose([rec["x_mean"][-1, b], rec["y_mean"][-1, b]], w @ final.poses[b, :, :2], rtol=0,
                           atol=1e-9)
        assert rec["heading_est"][-1, b] == phi[np.argmax(final.logw[b])]
        checked += 1
    assert checked >= 1
