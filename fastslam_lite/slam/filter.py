"""FastSLAM 1.0 with known data association, batched over runs and particles, on a compiled kernel.

The particle set is a handful of arrays.  A leading *batch* axis ``B`` holds independent runs (the
variants and seeds of one configuration), so one pass advances all of them::

    poses   (B, N, 3)        x, y, phi of each particle
    logw    (B, N)           log weights, normalised after every observation step
    means   (B, N, M, 2)     landmark means, M = number of landmark ids in the world (known
                             association) or the map slots allocated so far (unknown)
    covs    (B, N, M, 2, 2)  landmark covariances, symmetric positive-definite
    exists  (B, N, M)        which landmarks each particle's map holds
    seen, missed (B, N, M)   observation and miss counts (negative information)
    streak  (B, N, M)        misses since the landmark was last observed

Every observation step runs, in this order (``../shared/protocol.md``): prediction through the
step's control steps -> expected set from the map before the update -> weights and EKF updates of the
re-observed landmarks -> initialisation of new ones -> misses (count, then the policy: inflate and/or
prune) -> weight normalisation, estimate and the resampling test.  The per-particle and per-landmark
work is done by the numba kernels of :mod:`fastslam_lite.slam.kernel`; this module holds the parameters,
the weight arithmetic (log-sum-exp, Neff, the resampling ancestors), the estimate, and
:func:`run_batch`, which drives the kernels step by step and draws the random numbers they use.

The vectorised-numpy filter this replaced lives on in :mod:`fastslam_lite.slam.oracle` as the test
oracle: both give bit-identical results.

References
----------
M. Montemerlo, S. Thrun, D. Koller, B. Wegbreit, "FastSLAM: A factored solution to the simultaneous
localization and mapping problem", AAAI 2002.  T. Bailey, J. Nieto, FastSLAM 1.0 MATLAB code (2004).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from fastslam_lite.model.angles import wrap_angle
from fastslam_lite.model.sensor import SensorParams, chi2_gate
from fastslam_lite.model.vehicle import VehicleParams
from fastslam_lite.slam import evaluation_kernel, kernel

RESAMPLERS = ("stratified", "systematic")
#: Standard normals drawn per call for the prediction noise (about 32 MB), bounding memory at large N.
NOISE_CHUNK = 1 << 22


@dataclass(frozen=True)
class FilterParams:
    """FastSLAM 1.0 parameters.

    Attributes
    ----------
    n_particles : int
        N, particles per run.
    neff_fraction : float
        Resample when ``Neff < neff_fraction * N``.
    resampler : {'stratified', 'systematic'}
    resample_from_lap : int
        First lap in which resampling may happen; 2 means never in lap 1 (thesis, 2.2.3).
    gate_probability : float
        Unknown association: a detection may go to a landmark when its squared Mahalanobis
        distance is within the chi^2 (2 dof) quantile of this probability (0.99: d^2 <= 9.21).
    gate_drift : float
        Unknown association: the gate of a landmark also allows for the dead-reckoning drift since
        the particle last saw it where its own S expected it, and the sighting test for the drift
        since its last sighting (:func:`drift_rates` times this factor; 0 leaves both out).
    """

    n_particles: int = 100
    neff_fraction: float = 0.75
    resampler: str = "stratified"
    resample_from_lap: int = 2
    gate_probability: float = 0.99
    gate_drift: float = 1.0

    def __post_init__(self):
        if isinstance(self.n_particles, bool) or not isinstance(self.n_particles, (int, np.integer)) or self.n_particles < 1:
            raise ValueError(f"particles: must be an integer >= 1, got {self.n_particles!r}")
        if not (0.0 <= self.neff_fraction <= 1.0):
            raise ValueError(f"neff_fraction: must be in [0, 1], got {self.neff_fraction!r}")
        if self.resampler not in RESAMPLERS:
            raise ValueError(f"resampler: unknown {self.resampler!r}; allowed: {', '.join(RESAMPLERS)}")
        if not (isinstance(self.resample_from_lap, int) and self.resample_from_lap >= 1):
            raise ValueError(f"resample_from_lap: must be an integer >= 1, got {self.resample_from_lap!r}")
        g = self.gate_probability
        if isinstance(g, bool) or not isinstance(g, (int, float)) or not 0.0 < g < 1.0:
            raise ValueError(f"gate_probability: must be in (0, 1), got {g!r}")
        d = self.gate_drift
        if isinstance(d, bool) or not isinstance(d, (int, float)) or not (math.isfinite(d) and d >= 0):
            raise ValueError(f"gate_drift: must be a finite number >= 0, got {d!r}")

    @property
    def gate(self) -> float:
        """The chi^2 gate on ``d^2`` (:func:`fastslam_lite.model.sensor.chi2_gate`)."""
        return chi2_gate(self.gate_probability)


def drift_rates(vehicle: VehicleParams) -> np.ndarray:
    """Dead reckoning's variance growth per metre travelled, ``(q_s, q_phi)``.

    One control step moves ``V dt``; its speed noise adds ``(sigma_V dt)^2`` along the track and its
    steering noise ``(V dt sigma_G / B)^2`` to the heading (``d phi = V dt sin G / B``, linearised
    at ``G = 0``).  Per metre there are ``1 / (V dt)`` steps::

        q_s = sigma_V^2 dt / V,      q_phi = V dt sigma_G^2 / B^2

    (7.5e-4 m^2/m and 1.3e-5 rad^2/m for Bailey's vehicle; :func:`fastslam_lite.slam.kernel.drift_covariance`
    turns them into a pose covariance after a distance).
    """
    v, dt = vehicle.speed, vehicle.dt
    return np.array([vehicle.sigma_speed ** 2 * dt / v, v * dt * vehicle.sigma_steer ** 2 / vehicle.wheelbase ** 2])


# --------------------------------------------------------------------------- the particle set


@dataclass
class ParticleSet:
    """Arrays of a batch of particle filters (shapes in the module docstring)."""

    poses: np.ndarray
    logw: np.ndarray
    means: np.ndarray
    covs: np.ndarray
    exists: np.ndarray
    seen: np.ndarray
    missed: np.ndarray
    streak: np.ndarray
    # Conservative bound for the expected-set candidate filter: every particle's mean of landmark m
    # in row b lies within ``spread[b, m]`` of ``anchor[b, m]``.
    anchor: np.ndarray = field(repr=False)
    spread: np.ndarray = field(repr=False)
    # Log odds that each landmark exists (the existence policy); a (1, 1, 1) placeholder when no
    # row of the batch uses that policy, so that the others pay nothing for it.
    logodds: np.ndarray = field(default_factory=lambda: np.zeros((1, 1, 1)), repr=False)
    # For evaluation only (unknown association): the true id of the detection that created each
    # entry, -1 for a false detection; the filter never reads it.
    origin: np.ndarray = field(default_factory=lambda: np.zeros((1, 1, 1), dtype=np.int32), repr=False)
    # Unknown association: the distance the row's odometry had travelled when the particle last
    # saw each entry where its own S expected it (for the drift term of its gate); with
    # ``origin``, or a placeholder.
    last_seen: np.ndarray = field(default_factory=lambda: np.zeros((1, 1, 1)), repr=False)
    # Unknown association: where each particle placed the detection it last associated with each
    # entry, and when, ``(travelled, x, y)`` (B, N, M, 3) (the sighting test of its gate); likewise.
    sighting: np.ndarray = field(default_factory=lambda: np.zeros((1, 1, 1, 3)), repr=False)

    @classmethod
    def start(cls, start_pose, n_rows, n_particles, n_landmarks, existence=False, origin=False):
        """All particles at ``start_pose`` with weight 1/N and an empty map (``existence``,
        ``origin``: with those arrays)."""
        B, N, M = n_rows, n_particles, n_landmarks
        poses = np.broadcast_to(np.asarray(start_pose, float), (B, N, 3)).copy()
        covs = np.zeros((B, N, M, 2, 2))
        covs[..., 0, 0] = covs[..., 1, 1] = 1.0
        return cls(
            poses=poses,
            logw=np.full((B, N), -math.log(N)),
            means=np.zeros((B, N, M, 2)),
            covs=covs,
            exists=np.zeros((B, N, M), dtype=bool),
            seen=np.zeros((B, N, M), dtype=np.int32),
            missed=np.zeros((B, N, M), dtype=np.int32),
            streak=np.zeros((B, N, M), dtype=np.int32),
            anchor=np.zeros((B, M, 2)),
            spread=np.full((B, M), -np.inf),
            logodds=np.zeros((B, N, M) if existence else (1, 1, 1)),
            origin=np.full((B, N, M) if origin else (1, 1, 1), -1, dtype=np.int32),
            last_seen=np.zeros((B, N, M) if origin else (1, 1, 1)),
            sighting=np.zeros((B, N, M, 3) if origin else (1, 1, 1, 3)),
        )

    @staticmethod
    def slot_axis(name):
        """The map-slot axis of field ``name``: 2 for the (B, N, M, ...) fields, 1 for the row's
        candidate bound ``anchor``, ``spread`` (B, M, ...), None for ``poses`` and ``logw``."""
        return {"poses": None, "logw": None, "anchor": 1, "spread": 1}.get(name, 2)

    def grown(self, n_landmarks):
        """The same particles with ``n_landmarks`` map slots (no fewer than now), the new ones empty
        as in :meth:`start`."""
        B, N, M = self.exists.shape
        if n_landmarks < M:
            raise ValueError(f"n_landmarks: {n_landmarks} is fewer than the {M} slots held")
        new = ParticleSet.start(np.zeros(3), B, N, n_landmarks, existence=self.logodds.shape == self.exists.shape,
                                origin=self.origin.shape == self.exists.shape)
        for f in dataclasses.fields(self):
            old, to = getattr(self, f.name), getattr(new, f.name)
            if old.shape == to.shape:  # no slot axis, or a placeholder
                to[...] = old
                continue
            axis = self.slot_axis(f.name)
            to[(slice(None),) * axis + (slice(0, M),)] = old
        return new

    @property
    def map_size(self):
        """Landmarks per particle map, (B, N)."""
        return self.exists.sum(axis=2)


# --------------------------------------------------------------------------- the run


@dataclass(frozen=True)
class BatchInput:
    """Everything the filter is given for a batch of B runs that share G odometry streams.

    Attributes
    ----------
    start_pose : (3,) ndarray
        Known start pose of every particle.
    odometry : (G, T, 2) ndarray
        Odometry ``[V, G]`` per control step of each group (a group = a seed).
    group : (B,) int ndarray
        Group of each row.
    obs_step : (J,) int ndarray
        Control step (1-based) after which each observation step happens, increasing.
    obs_lap : (J,) int ndarray
        Lap of each observation step (for the no-resampling-in-lap-1 rule).
    z : (J, G, M, 2) ndarray
        Measurement of every landmark at every observation step and group (noise drawn for all).
    detected : (J, B, M) bool ndarray
        Which landmarks each row observes at each step.
    policies : tuple of B policy objects
        Negative-information policy of each row (:mod:`fastslam_lite.slam.policies`).
    n_true : int, optional
        Ids ``0 .. n_true - 1`` are true landmarks; the ids above are false detections (clutter),
        each observed once (known association: a false detection is a landmark of its own).
        Default: every id is a true landmark.
    new_landmark_likelihood : float or (B,) array
        p0, the weight factor of an observation that creates a landmark (a density in the
        observation space); 1 (no factor) in the thesis.
    unknown_association : (B,) bool array, optional
        Rows whose filter does not know which landmark an observation comes from and associates
        it per particle (:func:`fastslam_lite.slam.kernel.associate_row`); default none.
    truth_poses : (J, 3) ndarray, optional
        True pose at each observation step, only to score the particle cloud's consistency (NEES).
    """

    start_pose: np.ndarray
    odometry: np.ndarray
    group: np.ndarray
    obs_step: np.ndarray
    obs_lap: np.ndarray
    z: np.ndarray
    detected: np.ndarray
    policies: tuple
    n_true: int | None = None
    new_landmark_likelihood: float | np.ndarray = 1.0
    unknown_association: np.ndarray | None = None
    truth_poses: np.ndarray | None = None


RECORD_FIELDS = ("x_est", "y_est", "heading_est", "x_mean", "y_mean", "heading_mean", "map_size",
                 "map_rmse", "pruned", "pruned_streak", "observed", "missed", "expected", "updates", "checks", "neff", "resampled")
#: Records of association, kept apart so that the numpy oracle's records stay what they were.
ASSOCIATION_FIELDS = ("associations", "associations_correct", "map_overflow", "spurious", "missing", "gospa",
                      "gospa_localisation", "gospa_false", "gospa_missed", "nees")
#: GOSPA's cut-off c (m): an estimate farther than this from every true landmark is a false one.
GOSPA_CUTOFF = 1.0


@dataclass
class BatchResult:
    """Per observation step and row records ``(J, B)`` and the final particle set.

    ``records`` holds the arrays named in ``RECORD_FIELDS``: best-particle and weighted-mean pose,
    mean map size per particle, the best particle's map RMSE against ``truth_landmarks`` (NaN when
    its map is empty or no truth is given), prunes and the consecutive misses of the pruned landmarks
    (both summed over particles), (summed over particles), observations, misses and expected
    landmarks (means per particle), landmark EKF updates and exact expected-set tests of map
    entries (summed over particles), Neff before the
    resampling test, and whether the row resampled.  ``pruned_ids`` (B, M) counts prunes per landmark.
    """

    records: dict
    pruned_ids: np.ndarray
    final: ParticleSet
    best: np.ndarray



def policy_arrays(policies, n_steps):
    """The kernel's encoding of B policies: codes (B,), parameters (B, N_PARAMETERS), the
    ``factor^(2k)`` tables and ``log p0`` of a new landmark (B,).

    The table (B, n_steps + 2) serves the prune-only ellipse ablation, whose bound is
    ``P00 P11 factor^(2 streak)``; it is computed here with numpy's ``power`` (as the numpy filter
    did) and is all ones for every other policy.
    """
    B = len(policies)
    kind = np.array([p.code for p in policies], dtype=np.int64)
    par = np.zeros((B, kernel.N_PARAMETERS))
    for b, p in enumerate(policies):
        par[b, :len(p.parameters)] = p.parameters
    virtual = np.ones((B, n_steps + 2))
    exponents = 2.0 * np.arange(n_steps + 2, dtype=np.int32)
    with np.errstate(over="ignore"):
        for b, p in enumerate(policies):
            if p.code == kernel.ELLIPSE and par[b, 2] == 0.0:
                virtual[b] = par[b, 0] ** exponents
    return kind, par, virtual


def _noise_blocks(motion_rngs, n_particles, intervals):
    """Yield, per observation step, the prediction noise and the column its ``(2, N, K)`` block starts.

    The noise of several steps is drawn in one call per group (at most ``NOISE_CHUNK`` normals)
    into one reused buffer: consecutive ``standard_normal`` calls continue one stream, so the blocks
    are the very draws of one ``rng.standard_normal((2, N, K))`` call per step.
    """
    J = len(intervals)
    per_step = 2 * n_particles * np.asarray(intervals, dtype=np.int64)
    buffer = np.empty((len(motion_rngs), max(int(per_step.max(initial=0)), NOISE_CHUNK)))
    j = 0
    while j < J:
        end, size = j, 0
        while end < J and (end == j or size + per_step[end] <= NOISE_CHUNK):
            size += per_step[end]
            end += 1
        for g, rng in enumerate(motion_rngs):
            rng.standard_normal(out=buffer[g, :size])
        off = 0
        for k in range(j, end):
            yield buffer, off
            off += per_step[k]
        j = end


def pose_nees(poses, w, mean_xy, mean_heading, truth_pose):
    """NEES of the weighted particle cloud's pose, per row: ``e^T P^-1 e``.

    With normalised weights w (B, N), the weighted mean pose (circular mean heading) and
    ``d_n = (x_n - x_mean, y_n - y_mean, wrap(phi_n - phi_mean))``::

        P = sum_n w_n d_n d_n^T,     e = (x_mean - x, y_mean - y, wrap(phi_mean - phi))

    NaN for a row whose cloud has collapsed to a singular covariance (too few distinct particles).
    (B, N, 3), (B, N), (B, 2), (B,), (3,) -> (B,).
    """
    mean = np.concatenate([mean_xy, mean_heading[:, None]], axis=1)
    d = poses - mean[:, None, :]
    d[..., 2] = wrap_angle(d[..., 2])
    P = np.einsum("bn,bni,bnj->bij", w, d, d)
    e = mean - truth_pose
    e[:, 2] = wrap_angle(e[:, 2])
    out = np.full(len(P), np.nan)
    eig = np.linalg.eigvalsh(P)
    ok = eig[:, 0] > 1e-12 * np.maximum(eig[:, -1], np.finfo(float).tiny)  # numerically rank 3
    if ok.any():
        out[ok] = np.einsum("bi,bi->b", e[ok], np.linalg.solve(P[ok], e[ok][..., None])[..., 0])
    return out


def evaluate_step(ps: ParticleSet, best, w, mean_xy, mean_heading, unknown, alive, present, present_order, has_truth,
                  truth_pose):
    """The evaluation-only records of one step, which the filter never reads: the best particle's
    ``spurious`` and ``missing`` entries and its map's GOSPA with its parts
    (:func:`fastslam_lite.slam.kernel.map_quality`), and the cloud's ``nees`` (:func:`pose_nees`; NaN
    without ``truth_pose``).  Shapes: ``best`` (B,), ``w`` (B, N), ``mean_xy`` (B, 2),
    ``mean_heading`` (B,), ``alive`` (n_true,) the true landmarks that exist now, ``present``
    (n_alive, 2) their positions, sorted by x through ``present_order``."""
    B = len(best)
    spurious, missing, parts = np.zeros(B), np.zeros(B), np.zeros((B, 3))
    evaluation_kernel.map_quality(ps.means, ps.exists, ps.origin, unknown, best, alive, present, present_order, has_truth,
                       GOSPA_CUTOFF, spurious, missing, parts, np.zeros(max(len(alive), 1), dtype=np.int64))
    nees = np.full(B, np.nan) if truth_pose is None else pose_nees(ps.poses, w, mean_xy, mean_heading, truth_pose)
    return {"spurious": spurious, "missing": missing, "gospa_localisation": parts[:, 0], "gospa_false": parts[:, 1],
            "gospa_missed": parts[:, 2], "gospa": np.sqrt(parts[:, 0] + GOSPA_CUTOFF ** 2 / 2.0 * (parts[:, 1] + parts[:, 2])),
            "nees": nees}


def run_batch(inp: BatchInput, motion_rngs, resample_rngs, vehicle: VehicleParams = VehicleParams(),
              sensor: SensorParams = SensorParams(), params: FilterParams = FilterParams(),
              truth_landmarks=None, truth_present=None, map_capacity=None) -> BatchResult:
    """Run FastSLAM 1.0 for every row of a batch.

    Parameters
    ----------
    inp : BatchInput
    motion_rngs : sequence of G numpy.random.Generator
        Prediction noise of each group: per observation interval of K control steps one
        ``(2, N, K)`` standard-normal block, shared by the rows of the group (the same draws an
        identically seeded stream per row would give).
    resample_rngs : sequence of B numpy.random.Generator
        Resampling draws of each row: N uniforms (stratified) or 1 (systematic) per resampling.
    truth_landmarks : (n_true, 2) or (J, n_true, 2) ndarray, optional
        Only to score the best particle's map (``map_rmse``, spurious and missing entries, GOSPA);
        it never enters the estimate.  Per observation step when the world changes.
    truth_present : (J, n_true) bool ndarray, optional
        Which true landmarks exist at each step (default: all); an entry of a vanished landmark
        counts as spurious, and GOSPA scores the map against the existing ones.
    map_capacity : int, optional
        Unknown association: the map slots allocated at the start (default: the true landmarks
        plus the largest scan); the maps grow as they fill, and the results do not depend on it.

    Neither stream's use depends on the size or content of any map.  The estimate of a step is taken
    from the weighted particles just before the resampling test: after a resampling every weight is
    1/N and "the highest-weight particle" would be an arbitrary one.
    """
    G, T, _ = inp.odometry.shape
    J, B, M = inp.detected.shape
    N = params.n_particles
    kind, par, virtual = policy_arrays(inp.policies, J)
    unknown = (np.zeros(B, dtype=bool) if inp.unknown_association is None
               else np.ascontiguousarray(inp.unknown_association, dtype=bool))
    n_true = M if inp.n_true is None else int(inp.n_true)
    # Known association keeps landmark id m in slot m; unknown association fills free slots and
    # may hold duplicates (a loop closed outside the gate duplicates a lap's landmarks), so its
    # maps get room for up to three times the true landmarks, plus one slot per false detection; a
    # fuller map drops new landmarks (``map_overflow``).  That room is allocated as the maps fill:
    # the arrays start with the true landmarks and the largest scan and grow by a quarter ahead of any
    # scan that could fill them, so the kernels only touch memory a map can use.  New entries take
    # the first free slot, so the slots, and every number, do not depend on the allocation.
    scan_size = np.asarray(inp.detected).sum(axis=2).max(axis=1, initial=0)
    M_max = 3 * n_true + (M - n_true) if unknown.any() else M
    M_map = M if not unknown.any() else \
        min(M_max, n_true + int(scan_size.max(initial=0)) if map_capacity is None else max(int(map_capacity), 1))
    ps = ParticleSet.start(inp.start_pose, B, N, M_map, existence=bool(np.any(kind == kernel.EXISTENCE)),
                           origin=bool(unknown.any()))
    log_new = np.log(np.asarray(inp.new_landmark_likelihood, dtype=float) * np.ones(B))
    group = np.ascontiguousarray(inp.group, dtype=np.int64)
    odometry = np.ascontiguousarray(inp.odometry, dtype=float)
    detected = np.ascontiguousarray(inp.detected, dtype=bool)
    obs_step = np.asarray(inp.obs_step, dtype=np.int64)
    intervals = np.diff(obs_step, prepend=0)
    R = np.ascontiguousarray(sensor.R)
    half_disc = sensor.fov_half_angle == math.pi / 2
    cos_fov = math.cos(sensor.fov_half_angle)

    # Scratch of the kernels, allocated once for the largest step.
    P = max(int(detected.sum(axis=(1, 2)).max(initial=0)), 1)

    def slot_scratch(slots):
        return (np.zeros((B, N, slots), dtype=bool), np.zeros((B, slots), dtype=bool),
                np.zeros(max(2 * int(intervals.max(initial=1)), N, slots)))

    expect, cand, work = slot_scratch(M_map)
    pair_row = np.zeros(P, dtype=np.int64)
    pair_id = np.zeros(P, dtype=np.int64)
    dx, dy, det, scale, bearing, logdet = (np.zeros((P, N)) for _ in range(6))
    log_scale = np.zeros((P, N))
    counts = np.zeros((B, kernel.N_COUNTS))
    shifted, w, w2 = np.zeros((B, N)), np.zeros((B, N)), np.zeros((B, N))
    sums, n_eff, rmse = np.zeros(B), np.zeros(B), np.zeros(B)
    best, best_pose, sin_cos = np.zeros(B, dtype=np.int64), np.zeros((B, 3)), np.zeros((B, 2))
    uniforms, cdf, ancestors = np.zeros((B, N)), np.zeros(N), np.zeros(N, dtype=np.int64)
    no_rows = np.zeros(0, dtype=np.int64)
    trig = np.zeros((N, 2))
    pose_cov = np.zeros((B, 3, 3))
    # Distance travelled by each group's odometry at each observation step, for the gate's drift.
    travelled = np.cumsum(np.abs(odometry[:, :, 0]) * vehicle.dt, axis=1)[:, obs_step - 1].T.copy() \
        if unknown.any() else np.zeros((J, G))
    drift = drift_rates(vehicle) * params.gate_drift
    stratified = params.resampler == "stratified"
    has_truth = truth_landmarks is not None
    truth_steps = np.asarray(truth_landmarks, dtype=float) if has_truth else np.zeros((n_true, 2))
    if truth_steps.ndim == 2:
        truth_steps = np.broadcast_to(truth_steps, (J, *truth_steps.shape))
    if truth_steps.shape != (J, n_true, 2):
        raise ValueError(f"truth_landmarks: expected shape ({n_true}, 2) or ({J}, {n_true}, 2), got "
                         f"{truth_steps.shape}")
    present = np.ones((J, n_true), dtype=bool) if truth_present is None else np.asarray(truth_present, dtype=bool)
    # The truth changes rarely (at a lap); its sorted order is recomputed only then.
    changes = np.ones(J, dtype=bool)
    changes[1:] = np.any(truth_steps[1:] != truth_steps[:-1], axis=(1, 2)) | np.any(present[1:] != present[:-1], axis=1)
    truth_poses = None if inp.truth_poses is None else np.asarray(inp.truth_poses, dtype=float)
    map_size = np.zeros(B)
    pruned_ids = np.zeros((B, M), dtype=np.int64)

    rec = {k: np.zeros((J, B)) for k in RECORD_FIELDS + ASSOCIATION_FIELDS}
    rec["resampled"] = np.zeros((J, B), dtype=bool)
    sigma_v, sigma_g = float(vehicle.sigma_speed), float(vehicle.sigma_steer)
    noise_blocks = _noise_blocks(motion_rngs, N, intervals)
    done = 0
    for j in range(J):
        if changes[j]:
            truth = np.ascontiguousarray(truth_steps[j])
            alive = np.ascontiguousarray(present[j])
            existing = np.ascontiguousarray(truth[alive])
            existing_order = np.argsort(existing[:, 0], kind="stable").astype(np.int64)
        need = kernel.slots_in_use(ps.exists) + int(scan_size[j]) if M_map < M_max else 0
        if need > M_map:
            M_map = min(M_max, max(need, M_map + M_map // 4))
            ps = ps.grown(M_map)
            expect, cand, work = slot_scratch(M_map)
        noise, off = next(noise_blocks)
        K = int(intervals[j])
        z = np.ascontiguousarray(inp.z[j])
        n_pairs = kernel.predict_and_expect(
            ps.poses, odometry, group, done, K, noise, off, sigma_v, sigma_g, vehicle.dt, vehicle.wheelbase,
            ps.means, ps.covs, ps.exists, ps.anchor, ps.spread, detected[j], sensor.max_range, cos_fov,
            half_disc, R, expect, cand, pair_row, pair_id, dx, dy, det, scale, counts, work, trig, unknown)
        done += K
        if n_pairs:
            # The numpy functions whose SIMD results the kernel's libm calls would not reproduce.
            np.arctan2(dy[:n_pairs], dx[:n_pairs], out=bearing[:n_pairs])
            np.log(det[:n_pairs], out=logdet[:n_pairs])
            np.log(scale[:n_pairs], out=log_scale[:n_pairs])
            logdet[:n_pairs] += 2.0 * log_scale[:n_pairs]
        if unknown.any():
            kernel.pose_covariance(ps.poses, unknown, pose_cov)
        kernel.update_and_miss(
            ps.poses, ps.logw, ps.means, ps.covs, ps.exists, ps.seen, ps.missed, ps.streak, ps.logodds,
            ps.origin, ps.anchor, ps.spread, z, group, n_pairs, pair_row, pair_id, bearing, logdet, R,
            detected[j], expect, cand, kind, par, virtual, log_new, pruned_ids, counts, unknown, n_true, params.gate,
            pose_cov, ps.last_seen, ps.sighting, travelled[j], drift)
        rec["observed"][j] = counts[:, kernel.COUNT_OBSERVED]
        rec["updates"][j] = counts[:, kernel.COUNT_UPDATES]
        rec["expected"][j] = counts[:, kernel.COUNT_EXPECTED] / N
        rec["checks"][j] = counts[:, kernel.COUNT_CHECKS]
        rec["missed"][j] = counts[:, kernel.COUNT_MISSED] / N
        rec["pruned"][j] = counts[:, kernel.COUNT_PRUNED]
        rec["pruned_streak"][j] = counts[:, kernel.COUNT_PRUNED_STREAK]
        rec["associations"][j] = counts[:, kernel.COUNT_TRUE_DETECTIONS]
        rec["associations_correct"][j] = counts[:, kernel.COUNT_CORRECT]
        rec["map_overflow"][j] = counts[:, kernel.COUNT_OVERFLOW]
        # Log-sum-exp normalisation and Neff, the exponentials and logarithms taken by numpy.
        kernel.shift_weights(ps.logw, shifted)
        np.exp(shifted, out=w)
        kernel.row_sums(w, sums)
        np.log(sums, out=sums)
        kernel.normalise_weights(shifted, sums, ps.logw, w2)
        np.exp(w2, out=w2)
        np.exp(ps.logw, out=w)
        kernel.estimate(ps.poses, ps.logw, w, w2, ps.means, ps.exists, ps.origin, unknown, truth, has_truth, n_eff,
                        best, best_pose, sin_cos, rmse, work)
        rec["neff"][j] = n_eff
        rec["x_est"][j], rec["y_est"][j], rec["heading_est"][j] = best_pose.T
        mean_xy = np.einsum("bn,bnk->bk", w, ps.poses[..., :2])
        rec["x_mean"][j], rec["y_mean"][j] = mean_xy.T
        rec["heading_mean"][j] = np.arctan2(sin_cos[:, 0], sin_cos[:, 1])
        rec["map_rmse"][j] = rmse
        for name, value in evaluate_step(ps, best, w, mean_xy, rec["heading_mean"][j], unknown, alive, existing,
                                         existing_order, has_truth,
                                         None if truth_poses is None else truth_poses[j]).items():
            rec[name][j] = value
        if inp.obs_lap[j] >= params.resample_from_lap:
            due = np.flatnonzero(n_eff < params.neff_fraction * N)
            for i, b in enumerate(due):
                if stratified:
                    resample_rngs[b].random(out=uniforms[i])
                else:
                    uniforms[i, 0] = resample_rngs[b].random()
            rec["resampled"][j, due] = True
        else:
            due = no_rows
        kernel.resample_and_count(ps.poses, ps.logw, w, ps.means, ps.covs, ps.exists, ps.seen, ps.missed,
                                  ps.streak, ps.logodds, ps.origin, ps.last_seen, ps.sighting, due, uniforms, stratified, map_size,
                                  cdf, ancestors)
        rec["map_size"][j] = map_size
    return BatchResult(records=rec, pruned_ids=pruned_ids, final=ps, best=np.argmax(ps.logw, axis=1))


def warm_up():
    """Compile the kernels (or load them from numba's cache) with a tiny batch; returns seconds taken.

    The sweep calls this once before it starts its workers, so that no two workers compile at once.
    """
    import time

    from fastslam_lite.slam.policies import Ellipse, Existence, Original

    tic = time.perf_counter()
    rng = np.random.default_rng(0)
    J, M = 3, 2
    inp = BatchInput(
        start_pose=np.zeros(3), odometry=np.tile([3.0, 0.0], (1, 3 * J, 1)), group=np.zeros(3, dtype=np.int64),
        obs_step=np.arange(1, J + 1) * 3, obs_lap=np.array([1, 2, 2]),
        z=np.tile([[[[2.0, 0.1]]]], (J, 1, M, 1)),
        detected=np.array([[[True, False]] * 3, [[False, True]] * 3, [[False, False]] * 3]),
        policies=(Original(), Existence(), Ellipse(inflate=False)))
    run_batch(inp, [rng], [np.random.default_rng(1) for _ in range(3)], params=FilterParams(n_particles=4))
    return time.perf_counter() - tic
