"""FastSLAM 1.0 and 2.0 batched over runs and particles, on a compiled kernel: the parameters, the
input, and :func:`run_batch`.

A batch is B independent runs (the variants and seeds of one configuration) that share G odometry
streams (the seeds): the rows of one group share its odometry and prediction noise.  :func:`run_batch`
runs each group's rows through every observation step in one call of the compiled kernel
(:func:`fastslam_lite.slam.kernel.run_group`, which draws the random numbers from the groups' and
rows' numpy Generators), grows unknown association's maps between calls when they fill, and then
evaluates the snapshots the kernel took (:mod:`fastslam_lite.slam.evaluation`).  The state is the
named tuples of :mod:`fastslam_lite.slam.state`.

Every observation step runs, in this order (``docs/protocol.md``): prediction through the step's
control steps -> expected set from the map before the update -> weights and EKF updates of the
re-observed landmarks -> initialisation of new ones -> misses (count, then the policy: inflate and/or
prune) -> weight normalisation, estimate and the resampling test.  FastSLAM 2.0 (``FilterParams.proposal``)
predicts each pose's mean and covariance instead of sampling it, and draws the pose at the update from
the proposal that the scan's associated landmarks refine (Montemerlo et al. 2003).

The vectorised-numpy filter the kernel replaced lives on in :mod:`fastslam_lite.slam.oracle` as the
test oracle: both give bit-identical results.

References
----------
M. Montemerlo, S. Thrun, D. Koller, B. Wegbreit, "FastSLAM: A factored solution to the simultaneous
localization and mapping problem", AAAI 2002.  M. Montemerlo, S. Thrun, D. Koller, B. Wegbreit,
"FastSLAM 2.0: An improved particle filtering algorithm for simultaneous localization and mapping that
provably converges", IJCAI 2003.  T. Bailey, J. Nieto, FastSLAM 1.0 and 2.0 MATLAB code (2004).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fastslam_lite.model.detection import DetectionModel
from fastslam_lite.model.sensor import SensorParams, chi2_gate
from fastslam_lite.model.vehicle import VehicleParams
from fastslam_lite.slam import kernel, state
from fastslam_lite.slam.evaluation import EVALUATION_FIELDS, TrueMaps, evaluate_maps, nees
from fastslam_lite.slam.state import RESAMPLERS, ParticleSet


@dataclass(frozen=True)
class FilterParams:
    """FastSLAM parameters.

    Attributes
    ----------
    n_particles : int
        N, particles per run.
    neff_fraction : float
        Resample when ``Neff < neff_fraction * N``.
    resampler : {'stratified', 'systematic'}
    resample_from_lap : int or None
        First lap in which resampling may happen; 2 means never in lap 1 (thesis, 2.2.3).  None
        (the default): 2 with FastSLAM 1.0, the thesis's filter, and 1 with FastSLAM 2.0, which
        resamples from the first scan as Montemerlo et al. (2003) do (:attr:`first_resampling_lap`).
    gate_probability : float
        Unknown association: a detection may go to a landmark when its squared Mahalanobis
        distance is within the chi^2 (2 dof) quantile of this probability (0.99: d^2 <= 9.21).
    gate_drift : float
        Unknown association: the gate of a landmark also allows for the dead-reckoning drift since
        the particle last saw it where its own S expected it, and the sighting test for the drift
        since its last sighting (:func:`drift_rates` times this factor; 0 leaves both out).
    detection : DetectionModel
        ``Pd(x, m)`` of the weight's miss term (:mod:`fastslam_lite.model.detection`), for the rows
        that weigh what they did not see (``BatchInput.miss_likelihood``).
    miss_floor : float
        epsilon in (0, 1): ``r Pd`` and ``1 - r Pd`` are clamped below by it, so that a miss at
        ``Pd = r = 1`` (or a detection at ``Pd = 0``) costs ``log epsilon`` instead of ``-inf``.
    proposal : {'fastslam1', 'fastslam2'}
        Where each particle's pose is drawn from: the motion model (FastSLAM 1.0), or the motion
        model refined by the scan's associated landmarks (FastSLAM 2.0; any motion model).
    confirm_hits, confirm_window : int
        Tentative landmarks: a new entry joins the map at its ``confirm_hits``-th detection and is
        dropped when that has not come within ``confirm_window`` observation steps of its start;
        until then it takes part in association but not in the weight, and is never expected
        (1, 1: every new entry joins at once).
    """

    n_particles: int = 100
    neff_fraction: float = 0.75
    resampler: str = "stratified"
    resample_from_lap: int | None = None
    gate_probability: float = 0.99
    gate_drift: float = 1.0
    detection: DetectionModel = DetectionModel()
    miss_floor: float = 1e-3
    proposal: str = "fastslam1"
    confirm_hits: int = 1
    confirm_window: int = 1

    def __post_init__(self):
        if isinstance(self.n_particles, bool) or not isinstance(self.n_particles, (int, np.integer)) or self.n_particles < 1:
            raise ValueError(f"particles: must be an integer >= 1, got {self.n_particles!r}")
        if not (0.0 <= self.neff_fraction <= 1.0):
            raise ValueError(f"neff_fraction: must be in [0, 1], got {self.neff_fraction!r}")
        if self.resampler not in RESAMPLERS:
            raise ValueError(f"resampler: unknown {self.resampler!r}; allowed: {', '.join(RESAMPLERS)}")
        lap = self.resample_from_lap
        if lap is not None and (isinstance(lap, bool) or not isinstance(lap, int) or lap < 1):
            raise ValueError(f"resample_from_lap: must be an integer >= 1 or None, got {lap!r}")
        g = self.gate_probability
        if isinstance(g, bool) or not isinstance(g, (int, float)) or not 0.0 < g < 1.0:
            raise ValueError(f"gate_probability: must be in (0, 1), got {g!r}")
        d = self.gate_drift
        if isinstance(d, bool) or not isinstance(d, (int, float)) or not (math.isfinite(d) and d >= 0):
            raise ValueError(f"gate_drift: must be a finite number >= 0, got {d!r}")
        e = self.miss_floor
        if isinstance(e, bool) or not isinstance(e, (int, float)) or not 0.0 < e < 1.0:
            raise ValueError(f"miss_floor: must be in (0, 1), got {e!r}")
        if not isinstance(self.detection, DetectionModel):
            raise ValueError(f"detection: must be a DetectionModel, got {self.detection!r}")
        if self.proposal not in state.PROPOSALS:
            raise ValueError(f"proposal: unknown {self.proposal!r}; allowed: {', '.join(state.PROPOSALS)}")
        for name in ("confirm_hits", "confirm_window"):
            k = getattr(self, name)
            if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
                raise ValueError(f"{name}: must be an integer >= 1, got {k!r}")
        state.check_confirm_window(self.confirm_hits, self.confirm_window)

    @property
    def first_resampling_lap(self) -> int:
        """``resample_from_lap`` in effect: as given, else 2 with FastSLAM 1.0 and 1 with FastSLAM 2.0.

        The thesis never resamples in lap 1, so that its FastSLAM 1.0 particles keep their
        dead-reckoned diversity for the first loop closure.  A FastSLAM 2.0 particle has no such
        diversity to keep (its proposal is refined by every scan), and without resampling its
        cloud of independent lap-1 trajectories is mostly spent weight when the loop closes:
        resampling from lap 1 cut its median last-lap error at N = 10 from 0.96 to 0.86 m and at
        N = 100 from 0.54 to 0.37 m (static world, known association, six environments x 5 seeds),
        and raised its association accuracy at 75 landmarks from 0.956 to 0.971 in the worst
        environment (docs/protocol.md, "FastSLAM 2.0 and tentative landmarks")."""
        if self.resample_from_lap is not None:
            return int(self.resample_from_lap)
        return 1 if self.proposal == "fastslam2" else 2

    @property
    def gate(self) -> float:
        """The chi^2 gate on ``d^2`` (:func:`fastslam_lite.model.sensor.chi2_gate`)."""
        return chi2_gate(self.gate_probability)


@dataclass(frozen=True)
class RecordedMotion:
    """A recording's motion model as the filter predicts with it (instead of Bailey's bicycle).

    Attributes
    ----------
    model : {'unicycle', 'ackermann'}
        MRCLAM's robots (controls ``(v [m/s], w [rad/s])``) or the Victoria Park car (controls
        ``(V [m/s], G [rad])``, the published model of the laser's pose).
    segment_dt : (T,) ndarray
        Each control step's duration (s), all > 0 (``Recording.control_dt``).
    sigma : (float, float)
        Standard deviations of the two controls' noise averaged over ``noise_window`` seconds
        (white noise: over a step of ``dt`` seconds their standard deviation is ``sigma sqrt(window
        / dt)``).
    noise_window : float
        The window (s) that ``sigma`` refers to.
    wheelbase, encoder_offset, laser_ahead, laser_side : float
        Ackermann only: L, H, a, b of :class:`fastslam_lite.model.datasets.motion.AckermannParams`.
    """

    model: str
    segment_dt: np.ndarray
    sigma: tuple
    noise_window: float
    wheelbase: float = 2.83
    encoder_offset: float = 0.76
    laser_ahead: float = 3.78
    laser_side: float = 0.50

    def __post_init__(self):
        if self.model not in state.MOTION_MODELS[1:]:
            raise ValueError(f"model: expected one of {state.MOTION_MODELS[1:]}, got {self.model!r}")
        dt = np.asarray(self.segment_dt, dtype=float)
        if dt.ndim != 1 or not np.all(dt > 0) or not np.all(np.isfinite(dt)):
            raise ValueError("segment_dt: every control step must last a finite time > 0")
        if len(self.sigma) != 2 or not all(math.isfinite(x) and x >= 0 for x in self.sigma):
            raise ValueError(f"sigma: two finite numbers >= 0, got {self.sigma!r}")
        if not (math.isfinite(self.noise_window) and self.noise_window > 0):
            raise ValueError(f"noise_window: must be > 0, got {self.noise_window!r}")

    @property
    def code(self) -> int:
        return state.MOTION_MODELS.index(self.model)

    def noise_scale(self) -> np.ndarray:
        """``sqrt(noise_window / dt)`` per control step, (T,)."""
        return np.sqrt(self.noise_window / np.asarray(self.segment_dt, dtype=float))

    def drift_rates(self, odometry) -> np.ndarray:
        """Dead reckoning's variance growth per metre, ``(q_s, q_phi)``, at the mean speed of the
        moving steps of ``odometry`` (T, 2), as :func:`drift_rates` for the bicycle.

        The controls' noise densities are ``sigma^2 window`` per second; a metre takes ``1 / V``
        seconds, so ``q_s = sigma_V^2 window / V``, and the heading's ``q_phi = sigma_w^2 window / V``
        (unicycle) or ``V sigma_G^2 window / L^2`` (Ackermann, ``dphi = V tan G / L dt``).
        """
        speed = np.abs(np.asarray(odometry, dtype=float)[:, 0])
        moving = speed > 1e-3
        v = float(np.sum(speed[moving] * self.segment_dt[moving]) / max(np.sum(self.segment_dt[moving]), 1e-12)) \
            if moving.any() else 1.0
        q_s = self.sigma[0] ** 2 * self.noise_window / v
        if self.model == "unicycle":
            return np.array([q_s, self.sigma[1] ** 2 * self.noise_window / v])
        return np.array([q_s, v * self.sigma[1] ** 2 * self.noise_window / self.wheelbase ** 2])


@dataclass(frozen=True)
class SensorSector:
    """A recorded sensor's field of view as the expected set tests it: bearings in ``[bearing_min,
    bearing_max]`` (rad) and ranges in ``[min_range, SensorParams.max_range]`` (m)."""

    bearing_min: float
    bearing_max: float
    min_range: float = 0.0

    def __post_init__(self):
        if not (-math.pi <= self.bearing_min < self.bearing_max <= math.pi):
            raise ValueError(f"bearing_min, bearing_max: need -pi <= min < max <= pi, got "
                             f"{self.bearing_min!r}, {self.bearing_max!r}")
        if not (math.isfinite(self.min_range) and self.min_range >= 0):
            raise ValueError(f"min_range: must be >= 0, got {self.min_range!r}")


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
    miss_likelihood : (B,) bool array, optional
        Rows whose weights take the likelihood of what was and was not detected (``r Pd`` per
        detected entry, ``1 - r Pd`` per expected one not detected; ``FilterParams.detection``);
        default none.
    presence : float or (B,) array
        ``r``, the probability that an entry exists, for those rows without an existence filter.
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
    miss_likelihood: np.ndarray | None = None
    presence: float | np.ndarray = 1.0


#: The records of every run (the filter's and the evaluation's), each (J, B).
RECORD_FIELDS = state.RECORD_FIELDS
#: Resamplings per block of each row's uniforms (:class:`~fastslam_lite.slam.state.ResampleDraws`):
#: a run resamples a few hundred times, so a few returns from the kernel per run.
RESAMPLE_BLOCK = 32
ASSOCIATION_FIELDS = EVALUATION_FIELDS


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





def policy_arrays(policies, n_steps, log_new, weigh=None, presence=1.0):
    """The kernel's encoding of B policies (:class:`~fastslam_lite.slam.state.Policies`): codes,
    parameters, the ``factor^(2k)`` tables, ``log p0`` of a new landmark, which rows weigh their
    misses (default none) and their ``r``.

    The table (B, n_steps + 2) serves the prune-only ellipse ablation, whose bound is
    ``P00 P11 factor^(2 streak)``; it is computed with numpy's ``power`` and is all ones for every
    other policy.
    """
    B = len(policies)
    kind = np.array([p.code for p in policies], dtype=np.int64)
    par = np.zeros((B, state.N_PARAMETERS))
    for b, p in enumerate(policies):
        par[b, :len(p.parameters)] = p.parameters
    virtual = np.ones((B, n_steps + 2))
    exponents = 2.0 * np.arange(n_steps + 2, dtype=np.int32)
    with np.errstate(over="ignore"):
        for b, p in enumerate(policies):
            if p.code == state.ELLIPSE and par[b, state.ELLIPSE_INFLATES] == 0.0:
                virtual[b] = par[b, state.ELLIPSE_FACTOR] ** exponents
    weigh = np.zeros(B, dtype=bool) if weigh is None else np.asarray(weigh, dtype=bool)
    presence = np.asarray(presence, dtype=float) * np.ones(B)
    if weigh.shape != (B,):
        raise ValueError(f"miss_likelihood: one flag per row ({B}), got shape {weigh.shape}")
    if not np.all((presence >= 0) & (presence <= 1)):
        raise ValueError(f"presence: must be in [0, 1], got {presence}")
    return state.Policies(kind, par, virtual, np.asarray(log_new, dtype=float), weigh, presence)


def evaluation_steps(obs_lap, every: int):
    """The snapshot each step's evaluation goes to, -1 for a step not evaluated: every ``every``-th
    step (the ``every``-th, the ``2 every``-th, ...) and the last step of every lap."""
    J = len(obs_lap)
    last_of_lap = np.r_[obs_lap[1:] != obs_lap[:-1], True] if J else np.zeros(0, dtype=bool)
    evaluated = ((np.arange(J) + 1) % int(every) == 0) | last_of_lap
    return np.where(evaluated, np.cumsum(evaluated) - 1, -1).astype(np.int64)


def make_settings(vehicle: VehicleParams, sensor: SensorParams, params: FilterParams, n_true: int,
                  has_truth: bool, motion: RecordedMotion | None = None, sector: SensorSector | None = None,
                  drift: np.ndarray | None = None) -> state.Settings:
    """The kernel's :class:`~fastslam_lite.slam.state.Settings` of a run: Bailey's bicycle
    (``vehicle``) unless a recording's ``motion`` is given, the symmetric field of view of
    ``sensor`` unless a ``sector``; ``drift`` overrides the bicycle's drift rates."""
    settings = state.Settings(
        n_particles=params.n_particles, sigma_speed=float(vehicle.sigma_speed), sigma_steer=float(vehicle.sigma_steer),
        dt=float(vehicle.dt), wheelbase=float(vehicle.wheelbase), max_range=float(sensor.max_range),
        cos_fov=math.cos(sensor.fov_half_angle), half_disc=sensor.fov_half_angle == math.pi / 2,
        R=np.ascontiguousarray(sensor.R), gate=float(params.gate),
        drift=drift_rates(vehicle) * params.gate_drift, neff_fraction=float(params.neff_fraction),
        resample_from_lap=params.first_resampling_lap, stratified=params.resampler == "stratified",
        n_true=int(n_true), has_truth=bool(has_truth), log_n=math.log(params.n_particles),
        pd_kind=params.detection.code, pd0=float(params.detection.pd), pd_edge=float(params.detection.edge),
        sin_fov=math.sin(sensor.fov_half_angle), miss_floor=float(params.miss_floor),
        pd_range_edges=params.detection.arrays()[0], pd_bearing_edges=params.detection.arrays()[1],
        pd_table=params.detection.arrays()[2], proposal=state.PROPOSALS.index(params.proposal),
        confirm_hits=int(params.confirm_hits), confirm_window=int(params.confirm_window))
    if motion is not None:
        settings = settings._replace(
            motion=motion.code, sigma_speed=float(motion.sigma[0]), sigma_steer=float(motion.sigma[1]), dt=0.0,
            noise_window=float(motion.noise_window), wheelbase=float(motion.wheelbase),
            encoder_offset=float(motion.encoder_offset), laser_ahead=float(motion.laser_ahead),
            laser_side=float(motion.laser_side))
    if drift is not None:
        settings = settings._replace(drift=np.asarray(drift, dtype=float) * params.gate_drift)
    if sector is not None:
        settings = settings._replace(sector=True, bearing_min=float(sector.bearing_min),
                                     bearing_max=float(sector.bearing_max), min_range=float(sector.min_range))
    return settings


def make_scratch(N, M, n_ids, K, D):
    """Working memory for N particles, M map slots, ``n_ids`` ids, at most K control steps and D
    detections per step."""
    D, W = max(D, 1), max(M, 1)
    return state.Scratch(
        noise=np.zeros(max(2 * N * K, 3 * N, 1)), work=np.zeros(max(4 * K, N, n_ids, M)), trig=np.zeros((N, 2)),
        expect=np.zeros((N, M), dtype=bool), cand=np.zeros(M, dtype=bool), shifted=np.zeros(N), w=np.zeros(N),
        w2=np.zeros(N), cdf=np.zeros(N), ancestors=np.zeros(N, dtype=np.int64),
        pose_cov=np.zeros((3, 3)), obs=np.zeros(max(n_ids, 1), dtype=np.int64), slots=np.zeros(W, dtype=np.int64),
        pair_ok=np.zeros((D, W), dtype=bool), pair_ll=np.zeros((D, W)), pair_d2=np.zeros((D, W)),
        taken_obs=np.zeros(D, dtype=np.int64), taken_k=np.zeros(D, dtype=np.int64), slot_used=np.zeros(W, dtype=bool),
        near=np.zeros(W, dtype=np.int64), geo=np.zeros((W, kernel.N_GEO)), opened=np.zeros(W, dtype=bool),
        cos_zb=np.zeros(D), sin_zb=np.zeros(D), at_x=np.zeros(D), at_y=np.zeros(D), proposal_cov=np.zeros((N, 6)))


def make_records(J, V, M, n_snapshots, n_ids):
    """Zeroed :class:`~fastslam_lite.slam.state.Records` of one group."""
    per_step = {name: np.zeros((J, V), dtype=bool if name == "resampled" else float) for name in state.RECORD_FIELDS}
    return state.Records(**per_step, cloud=np.zeros((J, V, 9)), best=np.zeros((J, V), dtype=np.int64),
                         snapshot_means=np.zeros((n_snapshots, V, M, 2)),
                         snapshot_exists=np.zeros((n_snapshots, V, M), dtype=bool),
                         snapshot_origin=np.full((n_snapshots, V, M), -1, dtype=np.int32),
                         pruned_ids=np.zeros((V, n_ids), dtype=np.int64))


def _with_slots(rec: state.Records, M):
    """``rec`` with its snapshots widened to M map slots (empty)."""
    S, V, old = rec.snapshot_exists.shape
    grow = {"snapshot_means": np.zeros((S, V, M, 2)), "snapshot_exists": np.zeros((S, V, M), dtype=bool),
            "snapshot_origin": np.full((S, V, M), -1, dtype=np.int32)}
    for name, to in grow.items():
        to[:, :, :old] = getattr(rec, name)
    return rec._replace(**grow)


def run_batch(inp: BatchInput, motion_rngs, resample_rngs, vehicle: VehicleParams = VehicleParams(),
              sensor: SensorParams = SensorParams(), params: FilterParams = FilterParams(),
              truth_landmarks=None, truth_present=None, map_capacity=None, evaluate_every: int = 1,
              motion: RecordedMotion | None = None, sector: SensorSector | None = None,
              initial_map=None, map_limit: int | None = None) -> BatchResult:
    """Run FastSLAM (1.0 or 2.0, ``params.proposal``) for every row of a batch.

    Parameters
    ----------
    inp : BatchInput
    motion_rngs : sequence of G numpy.random.Generator
        Prediction noise of each group: per observation interval of K control steps one
        ``(2, N, K)`` standard-normal block, shared by the rows of the group (the same draws an
        identically seeded stream per row would give); with FastSLAM 2.0 one ``(N, 3)`` block per
        observation step instead, the samples of the particles' proposals.
    resample_rngs : sequence of B numpy.random.Generator
        Resampling draws of each row: N uniforms (stratified) or 1 (systematic) per resampling, drawn
        ahead in blocks of :data:`RESAMPLE_BLOCK` resamplings, so a Generator ends up to a block
        further on than the resamplings used.
    truth_landmarks : (n_true, 2) or (J, n_true, 2) ndarray, optional
        Only to score the best particle's map (``map_rmse``, spurious and missing entries, GOSPA);
        it never enters the estimate.  Per observation step when the world changes.
    truth_present : (J, n_true) bool ndarray, optional
        Which true landmarks exist at each step (default: all); an entry of a vanished landmark
        counts as spurious, and GOSPA scores the map against the existing ones.
    map_capacity : int, optional
        Unknown association: the map slots allocated at the start (default: the true landmarks
        plus the largest scan); the maps grow as they fill, and the results do not depend on it.
    evaluate_every : int
        The evaluation records (:data:`ASSOCIATION_FIELDS` but the association counts: GOSPA, its
        parts, spurious and missing entries, NEES) at every this many steps and at the last step of
        every lap, NaN at the others (1: every step).  The filter never reads them.
    motion : RecordedMotion, optional
        A recording's motion model (its control steps' durations, noise and geometry) instead of
        ``vehicle``'s bicycle; ``inp.odometry`` then holds the recorded controls, ``obs_step`` the
        steps after which each scan comes, and the drift rates of the association gate come from it.
    sector : SensorSector, optional
        The expected set's field of view as a sector (asymmetric bearings, a minimum range) instead
        of ``sensor.fov_half_angle``.
    initial_map : ((n_true, 2) ndarray, float), optional
        Known association only: every particle starts with the true landmarks ``0 .. n_true - 1``
        at these means with the covariance ``sigma^2 I`` of the given ``sigma`` (m).  With a tiny
        ``sigma`` the updates leave them where they are and weigh each detection by ``N(z; h(x,
        m), R)``: localisation with a known map (the lower bound of a mapping filter).
    map_limit : int, optional
        Unknown association: the most map slots a particle may hold (default three per true
        landmark plus one per false-detection id).  A recording's ids are the detections of one
        scan, reused at every scan, so its maps need a limit of their own.

    Neither stream's use depends on the size or content of any map.  The estimate of a step is taken
    from the weighted particles just before the resampling test: after a resampling every weight is
    1/N and "the highest-weight particle" would be an arbitrary one.
    """
    G, T, _ = inp.odometry.shape
    J, B, I = inp.detected.shape
    N = params.n_particles
    unknown = (np.zeros(B, dtype=bool) if inp.unknown_association is None
               else np.asarray(inp.unknown_association, dtype=bool))
    n_true = I if inp.n_true is None else int(inp.n_true)
    policies = policy_arrays(inp.policies, J, np.log(np.asarray(inp.new_landmark_likelihood, dtype=float) * np.ones(B)),
                             inp.miss_likelihood, inp.presence)
    existence = bool(np.any(policies.kind == state.EXISTENCE))
    group = np.asarray(inp.group, dtype=np.int64)
    detected = np.asarray(inp.detected, dtype=bool)
    obs_step = np.asarray(inp.obs_step, dtype=np.int64)
    intervals = np.diff(obs_step, prepend=0)
    drift = None if motion is None else motion.drift_rates(inp.odometry[0])
    settings = make_settings(vehicle, sensor, params, n_true, truth_landmarks is not None, motion, sector, drift)
    if motion is not None and len(motion.segment_dt) != T:
        raise ValueError(f"motion: segment_dt has {len(motion.segment_dt)} steps, the odometry {T}")
    # Writable copies: a recording's arrays are read-only, and numba would compile the kernel again
    # for read-only inputs (one type per input keeps one compiled kernel).
    segment_dt = np.zeros(1) if motion is None else np.array(motion.segment_dt, dtype=float)
    noise_scale = np.zeros(1) if motion is None else np.array(motion.noise_scale(), dtype=float)
    step_length = vehicle.dt if motion is None else segment_dt
    truth_steps = (np.asarray(truth_landmarks, dtype=float) if truth_landmarks is not None
                   else np.zeros((n_true, 2)))
    if truth_steps.ndim == 2:
        truth_steps = np.broadcast_to(truth_steps, (J, *truth_steps.shape))
    if truth_steps.shape != (J, n_true, 2):
        raise ValueError(f"truth_landmarks: expected shape ({n_true}, 2) or ({J}, {n_true}, 2), got "
                         f"{truth_steps.shape}")
    maps = TrueMaps.of(truth_steps, np.ones((J, n_true), dtype=bool) if truth_present is None else truth_present)
    snapshot_of = evaluation_steps(np.asarray(inp.obs_lap), evaluate_every)
    evaluated = snapshot_of >= 0
    n_snapshots = int(evaluated.sum())
    truth_poses = None if inp.truth_poses is None else np.asarray(inp.truth_poses, dtype=float)
    # The distance before each step (a recording's first scan may come before any control step).
    travelled = np.concatenate([np.zeros((G, 1)), np.cumsum(np.abs(inp.odometry[:, :, 0]) * step_length, axis=1)],
                               axis=1)[:, obs_step] \
        if unknown.any() else np.zeros((G, J))
    records = {name: np.zeros((J, B), dtype=bool if name == "resampled" else float)
               for name in RECORD_FIELDS + ASSOCIATION_FIELDS}
    pruned_ids = np.zeros((B, I), dtype=np.int64)
    finals, rows_done = [], []
    for g in dict.fromkeys(group.tolist()):
        rows = np.flatnonzero(group == g)
        mine = detected[:, rows]
        scan_size = mine.sum(axis=2).max(axis=1, initial=0).astype(np.int64)
        # Known association keeps landmark id m in slot m; unknown association fills free slots and
        # may hold duplicates (a loop closed outside the gate duplicates a lap's landmarks), so its
        # maps get room for up to three times the true landmarks, plus one slot per false detection;
        # a fuller map drops new landmarks (``map_overflow``).  That room is allocated as the maps
        # fill: the arrays start with the true landmarks and the largest scan and grow by a quarter
        # ahead of any scan that could fill them, so the kernel only touches memory a map can use.
        # New entries take the first free slot, so the slots, and every number, do not depend on it.
        any_unknown = bool(unknown[rows].any())
        max_slots = (3 * n_true + (I - n_true) if map_limit is None else max(int(map_limit), I)) if any_unknown \
            else I
        M = I if not any_unknown else min(max_slots, n_true + int(scan_size.max(initial=0)) if map_capacity is None
                                         else max(int(map_capacity), 1))
        ps = ParticleSet.start(inp.start_pose, len(rows), N, M, existence=existence, origin=bool(unknown.any()),
                               tentative=params.confirm_hits > 1)
        if initial_map is not None:
            _start_with_map(ps, initial_map, n_true, any_unknown)
        inputs = state.Inputs(
            odometry=np.ascontiguousarray(inp.odometry[g], dtype=float), intervals=intervals,
            obs_lap=np.asarray(inp.obs_lap, dtype=np.int64), z=np.ascontiguousarray(inp.z[:, g], dtype=float),
            detected=np.ascontiguousarray(mine), unknown=np.ascontiguousarray(unknown[rows]),
            travelled=np.ascontiguousarray(travelled[g]), scan_size=scan_size, truth=maps.truth,
            truth_index=maps.state_of, segment_dt=segment_dt, noise_scale=noise_scale)
        group_policies = state.Policies(*(np.ascontiguousarray(a[rows]) for a in policies))
        scratch = make_scratch(N, M, I, int(intervals.max(initial=1)), int(scan_size.max(initial=0)))
        rec = make_records(J, len(rows), M, n_snapshots, I)
        rngs = [resample_rngs[b] for b in rows]
        draws = state.ResampleDraws(uniforms=np.zeros((len(rows), RESAMPLE_BLOCK, N if settings.stratified else 1)),
                                    used=np.full(len(rows), RESAMPLE_BLOCK, dtype=np.int64))
        j, done = 0, 0
        while True:
            for v in np.flatnonzero(draws.used == RESAMPLE_BLOCK):
                draws.uniforms[v] = rngs[v].random(draws.uniforms.shape[1:])
                draws.used[v] = 0
            j, done = kernel.run_group(ps, group_policies, inputs, settings, motion_rngs[g], draws, scratch, rec,
                                       snapshot_of, j, done, max_slots)
            if j == J:
                break
            if kernel.needs_room(ps.exists, scan_size, j, max_slots):  # else it stopped for resampling draws
                need = kernel.slots_in_use(ps.exists) + int(scan_size[j])
                M = min(max_slots, max(need, M + M // 4))
                ps = ps.grown(M)
                scratch = make_scratch(N, M, I, int(intervals.max(initial=1)), int(scan_size.max(initial=0)))
                rec = _with_slots(rec, M)
        for name in state.RECORD_FIELDS:
            records[name][:, rows] = getattr(rec, name)
        maps_of = evaluate_maps(rec.snapshot_means, rec.snapshot_exists, rec.snapshot_origin,
                                maps.state_of[evaluated], maps, settings.has_truth)
        for name, value in maps_of.items():
            records[name][:, rows] = np.nan
            records[name][np.ix_(evaluated, rows)] = value
        mean = np.stack([rec.x_mean, rec.y_mean, rec.heading_mean], axis=-1)
        records["nees"][:, rows] = np.nan
        if truth_poses is not None:
            records["nees"][np.ix_(evaluated, rows)] = nees(rec.cloud[evaluated], mean[evaluated],
                                                            truth_poses[evaluated][:, None, :])
        pruned_ids[rows] = rec.pruned_ids
        finals.append(ps)
        rows_done.append(rows)
    final = concatenate_sets(finals, np.argsort(np.concatenate(rows_done)))
    return BatchResult(records=records, pruned_ids=pruned_ids, final=final, best=np.argmax(final.logw, axis=1))


def localise(start_pose, odometry, obs_step, z, detected, landmarks, rngs, n_particles: int,
             vehicle: VehicleParams = VehicleParams(), sensor: SensorParams = SensorParams(),
             neff_fraction: float = 0.5):
    """Monte Carlo localisation with a known map and known association, compiled
    (:func:`fastslam_lite.slam.kernel.localise_run`, one call per run).

    Parameters
    ----------
    start_pose : (3,) ndarray
    odometry : (S, T, 2) ndarray
    obs_step : (J,) int ndarray
        Control steps after which each scan comes, increasing from at least 1.
    z : (J, S, M, 2) ndarray
    detected : (J, S, M) bool ndarray
    landmarks : (J, S, M, 2) ndarray
        The true landmark positions at each step of each run.
    rngs : sequence of S numpy.random.Generator
        Each run's stream: per observation interval of K steps a ``(2, N, K)`` standard-normal
        block, then N uniforms when it resamples.

    Returns
    -------
    est : (J, S, 7) ndarray
        Best particle's x, y, heading; the weighted mean x, y and circular heading; Neff.
    cloud : (J, S, 9) ndarray
        The weighted covariance of the particle poses about the mean, row-major.
    resampled : (J, S) bool ndarray
    """
    S = odometry.shape[0]
    obs_step = np.asarray(obs_step, dtype=np.int64)
    intervals = np.diff(obs_step, prepend=0)
    if len(intervals) and intervals.min() < 1:
        raise ValueError(f"obs_step: must increase from at least 1, got {obs_step[:5].tolist()}...")
    J = len(obs_step)
    settings = make_settings(vehicle, sensor, FilterParams(n_particles=n_particles), 0, False)
    log_norm = -math.log(2 * math.pi * sensor.sigma_range * sensor.sigma_bearing)
    r_inv = 1.0 / np.array([sensor.sigma_range, sensor.sigma_bearing]) ** 2
    est, cloud = np.zeros((S, J, 7)), np.zeros((S, J, 9))
    resampled = np.zeros((S, J), dtype=bool)
    for s in range(S):
        poses = np.tile(np.asarray(start_pose, dtype=float), (1, n_particles, 1))
        # Writable C-ordered copies, one type per input (the one warm_up compiles): numba would compile
        # the kernel again for read-only or differently laid out arrays (a study's z is not C-ordered).
        kernel.localise_run(rngs[s], poses, np.array(odometry[s], dtype=float, order="C"), intervals,
                            np.array(z[:, s], dtype=float, order="C"), np.array(detected[:, s], dtype=bool, order="C"),
                            np.array(landmarks[:, s], dtype=float, order="C"), settings, log_norm, r_inv,
                            float(neff_fraction), est[s], cloud[s], resampled[s])
    return est.transpose(1, 0, 2), cloud.transpose(1, 0, 2), resampled.T


def _start_with_map(ps: ParticleSet, initial_map, n_true: int, any_unknown: bool):
    """Every particle of ``ps`` holds the landmarks ``initial_map = (means (n_true, 2), sigma)`` in
    their id's slots, seen once, with the covariance ``sigma^2 I`` (known association only)."""
    means, sigma = initial_map
    means = np.asarray(means, dtype=float)
    if any_unknown:
        raise ValueError("initial_map: only for rows with known association")
    if means.shape != (n_true, 2) or not np.all(np.isfinite(means)):
        raise ValueError(f"initial_map: expected finite means of shape ({n_true}, 2), got {means.shape}")
    if not (math.isfinite(sigma) and sigma > 0):
        raise ValueError(f"initial_map: sigma must be > 0, got {sigma!r}")
    ps.means[:, :, :n_true] = means
    ps.covs[:, :, :n_true] = np.eye(2) * float(sigma) ** 2
    ps.exists[:, :, :n_true] = True
    ps.seen[:, :, :n_true] = 1
    ps.anchor[:, :n_true] = means
    ps.spread[:, :n_true] = 0.0


def concatenate_sets(sets, order):
    """One :class:`ParticleSet` of several sets' rows, taken in ``order`` (indices into their
    concatenation).  A set with fewer map slots is widened with empty ones, and a field a set did
    not need (its placeholder) is filled with zeros where another set has it."""
    if len(sets) == 1:
        ps = sets[0]
        return ps if np.array_equal(order, np.arange(len(order))) else ParticleSet(**{
            name: a if ParticleSet.slot_axis(name) == 2 and a.shape[:2] != ps.logw.shape else a[order]
            for name, a in zip(ParticleSet._fields, ps)})
    M = max(ps.exists.shape[2] for ps in sets)
    sets = [ps if ps.exists.shape[2] == M else ps.grown(M) for ps in sets]
    fields = {}
    for name in ParticleSet._fields:
        parts = [getattr(ps, name) for ps in sets]
        per_particle = ParticleSet.slot_axis(name) == 2
        full = [not per_particle or a.shape[:2] == ps.logw.shape for a, ps in zip(parts, sets)]
        if not any(full):
            fields[name] = parts[0]  # a placeholder in every set
            continue
        like = parts[full.index(True)]
        parts = [a if f else np.zeros((ps.logw.shape[0],) + like.shape[1:], dtype=like.dtype)
                 for a, f, ps in zip(parts, full, sets)]
        fields[name] = np.concatenate(parts)[order]
    return ParticleSet(**fields)


def concatenate_results(results, order):
    """One :class:`BatchResult` of batches run apart: their rows concatenated, then taken in ``order``."""
    records = {k: np.concatenate([r.records[k] for r in results], axis=1)[:, order] for k in results[0].records}
    n_ids = max(r.pruned_ids.shape[1] for r in results)
    pruned = np.concatenate([np.pad(r.pruned_ids, ((0, 0), (0, n_ids - r.pruned_ids.shape[1]))) for r in results])
    return BatchResult(records=records, pruned_ids=pruned[order],
                       final=concatenate_sets([r.final for r in results], order),
                       best=np.concatenate([r.best for r in results])[order])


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
        policies=(Original(), Existence(), Ellipse(inflate=False)), truth_poses=np.zeros((J, 3)),
        unknown_association=np.array([False, True, False]))
    run_batch(inp, [rng], [np.random.default_rng(1) for _ in range(3)], params=FilterParams(n_particles=4),
              truth_landmarks=np.zeros((M, 2)))
    localise(np.zeros(3), inp.odometry, inp.obs_step, inp.z, inp.detected[:, :1],
             np.tile([[[[6.0, 1.0]]]], (J, 1, M, 1)), [rng], 4)
    return time.perf_counter() - tic
