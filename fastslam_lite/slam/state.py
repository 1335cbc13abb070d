"""The filter's state and the kernel's inputs as named tuples of arrays: what the compiled kernel reads
and writes, by name.

Every array has a leading *row* axis ``V``: the runs (variants) of one odometry group, which the
kernel advances together (:func:`fastslam_lite.slam.kernel.run_group`).  Named tuples, not classes:
numba compiles functions that take them and caches that code on disk (a ``jitclass`` is not cached).

* :class:`ParticleSet` - the particles and their maps;
* :class:`Policies` - each row's negative-information policy as the kernel applies it;
* :class:`Inputs` - a group's odometry and measurements, step by step;
* :class:`Settings` - the scalars of the filter, the vehicle and the sensor;
* :class:`Records` - what the kernel writes per (step, row), evaluation snapshots included;
* :class:`Scratch` - working memory, allocated once per group.

Shapes: ``V`` rows, ``N`` particles, ``M`` map slots, ``I`` landmark ids of the measurements
(``n_true`` true landmarks then false detections), ``J`` observation steps, ``T`` control steps.
"""

from __future__ import annotations

import math
from collections import namedtuple

import numpy as np

from fastslam_lite.errors import ConfigError

_PARTICLE_FIELDS = ("poses", "logw", "means", "covs", "exists", "seen", "missed", "streak", "logodds", "origin",
                    "last_seen", "sighting", "anchor", "spread", "born")


class ParticleSet(namedtuple("ParticleSet", _PARTICLE_FIELDS)):
    """The particles of V runs and their maps.

    Attributes
    ----------
    poses : (V, N, 3)
        x, y, phi of each particle.
    logw : (V, N)
        Log weights, normalised after every observation step.
    means, covs : (V, N, M, 2), (V, N, M, 2, 2)
        Landmark means and symmetric positive-definite covariances.
    exists : (V, N, M) bool
        Which slots each particle's map holds.
    seen, missed, streak : (V, N, M) int32
        Observations, misses and misses since the last observation of each entry.
    logodds : (V, N, M)
        The existence policy's log odds; a (1, 1, 1) placeholder when no row uses that policy.
    origin : (V, N, M) int32
        Unknown association, for evaluation only: the true id of the detection that created each
        entry (-1 for a false detection); the filter never reads it.  A placeholder otherwise, as are
        ``last_seen`` (V, N, M), the distance travelled when the particle last saw the entry where
        its own S expected it, and ``sighting`` (V, N, M, 3), where and when (travelled, x, y) it
        placed the detection it last associated with the entry.
    anchor, spread : (V, M, 2), (V, M)
        A bound on the entries' means: every particle's mean of slot m lies within ``spread[v, m]``
        of ``anchor[v, m]`` (``-inf``: no particle holds it yet), for the expected set's candidates.
    born : (V, N, M) int32
        Tentative landmarks (``Settings.confirm_hits`` > 1): the observation step at which a still
        tentative entry was started, -1 for an entry of the map.  A (1, 1, 1) placeholder otherwise.
    """

    __slots__ = ()

    @classmethod
    def start(cls, start_pose, n_rows, n_particles, n_slots, existence=False, origin=False, tentative=False):
        """All particles at ``start_pose`` with weight 1/N and an empty map (``existence``, ``origin``,
        ``tentative``: with those arrays rather than their placeholders)."""
        V, N, M = n_rows, n_particles, n_slots
        poses = np.broadcast_to(np.asarray(start_pose, float), (V, N, 3)).copy()
        covs = np.zeros((V, N, M, 2, 2))
        covs[..., 0, 0] = covs[..., 1, 1] = 1.0
        return cls(
            poses=poses,
            logw=np.full((V, N), -math.log(N)),
            means=np.zeros((V, N, M, 2)),
            covs=covs,
            exists=np.zeros((V, N, M), dtype=bool),
            seen=np.zeros((V, N, M), dtype=np.int32),
            missed=np.zeros((V, N, M), dtype=np.int32),
            streak=np.zeros((V, N, M), dtype=np.int32),
            logodds=np.zeros((V, N, M) if existence else (1, 1, 1)),
            origin=np.full((V, N, M) if origin else (1, 1, 1), -1, dtype=np.int32),
            last_seen=np.zeros((V, N, M) if origin else (1, 1, 1)),
            sighting=np.zeros((V, N, M, 3) if origin else (1, 1, 1, 3)),
            anchor=np.zeros((V, M, 2)),
            spread=np.full((V, M), -np.inf),
            born=np.full((V, N, M) if tentative else (1, 1, 1), -1, dtype=np.int32),
        )

    @staticmethod
    def slot_axis(name):
        """The map-slot axis of field ``name``: 2 for the (V, N, M, ...) fields, 1 for the rows'
        candidate bound ``anchor``, ``spread`` (V, M, ...), None for ``poses`` and ``logw``."""
        return {"poses": None, "logw": None, "anchor": 1, "spread": 1}.get(name, 2)

    @property
    def has_existence(self) -> bool:
        return self.logodds.shape == self.exists.shape

    @property
    def has_origin(self) -> bool:
        return self.origin.shape == self.exists.shape

    @property
    def has_tentative(self) -> bool:
        return self.born.shape == self.exists.shape

    def grown(self, n_slots):
        """The same particles with ``n_slots`` map slots (no fewer than now), the new ones empty as in
        :meth:`start`."""
        V, N, M = self.exists.shape
        if n_slots < M:
            raise ValueError(f"n_slots: {n_slots} is fewer than the {M} slots held")
        new = ParticleSet.start(np.zeros(3), V, N, n_slots, existence=self.has_existence, origin=self.has_origin,
                               tentative=self.has_tentative)
        for name in self._fields:
            old, to = getattr(self, name), getattr(new, name)
            if old.shape == to.shape:  # no slot axis, or a placeholder
                to[...] = old
                continue
            axis = self.slot_axis(name)
            to[(slice(None),) * axis + (slice(0, M),)] = old
        return new

    @property
    def map_size(self):
        """Landmarks per particle map, (V, N), tentative ones not counted."""
        if self.has_tentative:
            return (self.exists & (self.born < 0)).sum(axis=2)
        return self.exists.sum(axis=2)


#: Resampling schemes (``Settings.stratified``: stratified, else systematic).
RESAMPLERS = ("stratified", "systematic")
#: The kernel's policy codes (``Policy.code`` of :mod:`fastslam_lite.slam.policies`).
ORIGINAL, COUNTER, ELLIPSE, EXISTENCE = 0, 1, 2, 3
#: Columns of ``Policies.par``, per policy: what each number means to the kernel's rules.
COUNTER_THRESHOLD = 0
ELLIPSE_FACTOR, ELLIPSE_THRESHOLD, ELLIPSE_INFLATES = 0, 1, 2
EXISTENCE_INITIAL, EXISTENCE_HIT, EXISTENCE_MISS, EXISTENCE_PRUNE, EXISTENCE_CLAMP = 0, 1, 2, 3, 4
N_PARAMETERS = 5

Policies = namedtuple("Policies", ("kind", "par", "virtual", "log_new", "weigh", "presence"))
Policies.__doc__ = """Each row's negative-information policy as the kernel applies it.

kind : (V,) int64
    The policy code (:data:`ORIGINAL`, :data:`COUNTER`, :data:`ELLIPSE`, :data:`EXISTENCE`).
par : (V, N_PARAMETERS)
    Its numbers, by the columns above (``par[v, ELLIPSE_THRESHOLD]``).
virtual : (V, J + 2)
    ``factor^(2k)`` of the prune-only ellipse ablation (numpy's ``power``; ones for every other row).
log_new : (V,)
    ``log p0``, the weight factor of a detection that starts a landmark.
weigh : (V,) bool
    Rows whose weights take the likelihood of what was and was not detected: ``r Pd`` per detected
    entry, ``1 - r Pd`` per expected and undetected one (:func:`fastslam_lite.slam.kernel.log_detection`).
presence : (V,)
    ``r``, the probability that an entry exists, for the rows without an existence filter (whose ``r``
    comes from its log odds).
"""

Inputs = namedtuple("Inputs", ("odometry", "intervals", "obs_lap", "z", "detected", "unknown", "travelled",
                               "scan_size", "truth", "truth_index", "segment_dt", "noise_scale"),
                    # The bicycle's placeholders (writable like every input, so that numba sees one type).
                    defaults=(np.zeros(1), np.zeros(1)))
Inputs.__doc__ = """One odometry group's inputs.

odometry : (T, 2)
    ``[V, G]`` per control step.
intervals : (J,) int64
    Control steps before each observation step.
obs_lap : (J,) int64
    The lap of each observation step (no resampling before ``Settings.resample_from_lap``).
z : (J, I, 2)
    Every id's measurement at every step (only the detected are read).
detected : (J, V, I) bool
    Which ids each row detects at each step.
unknown : (V,) bool
    Rows with unknown data association.
travelled : (J,)
    Distance the odometry has travelled at each step (the association gate's drift).
scan_size : (J,) int64
    The most ids any row detects at each step (how many map slots a scan can fill).
truth : (C, n_true, 2)
    The true landmarks, one array per change of the world (only to score the map).
truth_index : (J,) int64
    Which of them holds at each step.
segment_dt : (T,) or (1,)
    A recorded motion model (``Settings.motion`` not :data:`BICYCLE`): the duration of each control
    step (s).  A (1,) placeholder for the bicycle, whose step is ``Settings.dt``.
noise_scale : (T,) or (1,)
    A recorded motion model: ``sqrt(Settings.noise_window / segment_dt)``, the factor of the
    control noise of each step (white noise of the given standard deviation over the window).  A
    (1,) placeholder for the bicycle.
"""

Settings = namedtuple("Settings", ("n_particles", "sigma_speed", "sigma_steer", "dt", "wheelbase", "max_range",
                                   "cos_fov", "half_disc", "R", "gate", "drift", "neff_fraction",
                                   "resample_from_lap", "stratified", "n_true", "has_truth", "log_n",
                                   "pd_kind", "pd0", "pd_edge", "sin_fov", "miss_floor", "pd_range_edges",
                                   "pd_bearing_edges", "pd_table",
                                   "motion", "noise_window", "encoder_offset", "laser_ahead", "laser_side",
                                   "sector", "bearing_min", "bearing_max", "min_range",
                                   "proposal", "confirm_hits", "confirm_window"),
                      # Neutral: the bicycle, the symmetric field of view, FastSLAM 1.0, no tentative
                      # landmarks (one type per field for every model, so that numba compiles the
                      # kernel once).
                      defaults=(0, 1.0, 0.0, 0.0, 0.0, False, -math.pi, math.pi, 0.0, 0, 1, 1))
Settings.__doc__ = """The scalars of one run of the kernel: N; the vehicle's prediction noise, control step and
wheelbase; the sensor's range, ``cos`` of its half field of view (``half_disc`` when that is 90 deg)
and noise ``R`` (2, 2); the association gate on d^2 and the drift rates ``(q_s, q_phi)`` per metre;
the resampling threshold ``neff_fraction * N`` applies from lap ``resample_from_lap``, stratified or
systematic; ids below ``n_true`` are true landmarks; ``log_n = log N``.  The detection model of the
weight's miss term (:mod:`fastslam_lite.model.detection`): its code ``pd_kind``, ``Pd`` (``pd0``), the
edge buffer in metres, ``sin`` of the half field of view, the floor ``epsilon`` of ``r Pd`` and
``1 - r Pd``, and the table's bins (Br + 1,), (Bb + 1,) and values (Br, Bb).

Recorded data (:mod:`fastslam_lite.model.datasets`) add, at the end: ``motion``, the motion model's
code (:data:`BICYCLE`, Bailey's vehicle at the fixed ``dt``; :data:`UNICYCLE`, ``(v, w)`` on the
exact arc; :data:`ACKERMANN`, the Victoria Park car's published model of the laser's pose), whose
control noise ``sigma_speed``, ``sigma_steer`` (the second control: steering angle or turn rate) is
the standard deviation of its average over ``noise_window`` seconds; the Ackermann geometry
``wheelbase`` (L), ``encoder_offset`` (H), ``laser_ahead`` (a), ``laser_side`` (b); and, with
``sector``, a field of view that is the sector ``bearing_min <= bearing <= bearing_max``,
``min_range <= range <= max_range`` instead of the symmetric ``cos_fov`` test.

Last, the filter: ``proposal``, :data:`FASTSLAM1` (the pose sampled from the motion model) or
:data:`FASTSLAM2` (from the proposal refined by the scan, :func:`fastslam_lite.slam.kernel.refine_proposal`);
``confirm_hits``, ``confirm_window``: a new entry is tentative until it has been detected
``confirm_hits`` times, and is dropped when that has not happened within ``confirm_window``
observation steps of its start (1, 1: every new entry joins the map at once)."""

#: The filter's proposals (``Settings.proposal``): FastSLAM 1.0 samples the pose from the motion
#: model; FastSLAM 2.0 from the motion model refined by the scan's associated landmarks.
PROPOSALS = ("fastslam1", "fastslam2")
FASTSLAM1, FASTSLAM2 = 0, 1


def check_confirm_window(hits: int, window: int) -> None:
    """Refuse a tentative-landmark rule that can never confirm: ``hits`` detections within ``window``
    observation steps (``Settings.confirm_hits``, ``Settings.confirm_window``); the filter's and every
    configuration's check."""
    if hits > window:
        raise ConfigError(f"confirm_hits: {hits} detections cannot come within confirm_window {window} "
                          "observation steps; need confirm_hits <= confirm_window")

#: Motion models of the kernel (``Settings.motion``): Bailey's bicycle at a fixed step, and the
#: recorded data's unicycle and Ackermann car at per-step durations (``Inputs.segment_dt``).
BICYCLE, UNICYCLE, ACKERMANN = 0, 1, 2
MOTION_MODELS = ("bicycle", "unicycle", "ackermann")

RECORD_FIELDS = ("x_est", "y_est", "heading_est", "x_mean", "y_mean", "heading_mean", "map_size",
                 "map_rmse", "pruned", "pruned_streak", "observed", "missed", "expected", "updates", "checks", "neff",
                 "resampled", "associations", "associations_correct", "map_overflow")
Records = namedtuple("Records", RECORD_FIELDS + ("cloud", "best", "snapshot_means", "snapshot_exists",
                                                 "snapshot_origin", "pruned_ids"))
Records.__doc__ = """What the kernel writes: one (J, V) array per record of :data:`RECORD_FIELDS` (float64;
``resampled`` bool), and for the evaluation after the run (:mod:`fastslam_lite.slam.evaluation`):
``cloud`` (J, V, 9) the weighted covariance of the particle poses about their weighted mean
(row-major), ``best`` (J, V) the highest-weight particle, and a snapshot
of its map: ``snapshot_means`` (J, V, M, 2), ``snapshot_exists`` (J, V, M), ``snapshot_origin``
(J, V, M) (ids; -1 for false detections).  ``pruned_ids`` (V, I) counts the prunes of each id."""

Scratch = namedtuple("Scratch", ("noise", "work", "trig", "expect", "cand", "shifted", "w", "w2", "cdf",
                                 "ancestors", "pose_cov", "obs", "slots", "pair_ok", "pair_ll", "pair_d2",
                                 "taken_obs", "taken_k", "slot_used", "near", "geo", "opened", "cos_zb", "sin_zb",
                                 "at_x", "at_y", "proposal_cov"))
Scratch.__doc__ = """Working memory of one group's run, allocated once (and again when the maps grow):
the step's prediction noise (2 N K_max), per-particle work arrays, the expected set (V, N, M) and its
candidates (V, M), the weights, the resampling CDF and ancestors, and the association's arrays
(:func:`fastslam_lite.slam.kernel.associate_row`; ``geo`` holds one row of named columns per
entry near a detection, ``GEO_*`` in the kernel), and FastSLAM 2.0's pose covariance of each
particle, ``proposal_cov`` (N, 6): ``P00, P01, P02, P11, P12, P22`` of the pose (x, y, phi)."""

ResampleDraws = namedtuple("ResampleDraws", ("uniforms", "used"))
ResampleDraws.__doc__ = """Each row's resampling uniforms, drawn ahead from its numpy Generator in blocks:
``uniforms`` (V, C, U) holds the row's next C resamplings' U uniforms (U = N stratified, 1 systematic)
in the order ``rng.random((C, U))`` gives them, which is the order of C x U calls of ``rng.random()``;
``used`` (V,) int64 counts the resamplings taken from the block.  The kernel takes them in turn and
stops before a step when a row's block is used up; the caller then draws the row's next block from
its Generator (:func:`fastslam_lite.slam.filter.run_batch`).  Blocks rather than a Generator per
row: a list of Generators must be a ``numba.typed.List``, which numba compiles afresh, for about a
second, in every process."""
