"""Everything random a configuration's world draws, per seed: the streams and the draws from them.

Random streams, per seed ``s`` (:func:`seed_streams`)::

    SeedSequence(s) -> world -> odometry, sensor, misses, detection, clutter, change
                    -> filter -> motion (shared by the seed's variants), resampling (one per variant,
                                 all identically seeded), reference (true-map localisation)

``SeedSequence.spawn`` numbers its children, so adding one later left the earlier ones, and every
result made before it, unchanged.  :func:`seed_data` draws one seed's world (:class:`SeedData`):
odometry, the scenario's change, sensor noise, the thesis's misses (:func:`draw_misses`), the sensor's
detections (:func:`draw_detections`) and clutter (:func:`draw_clutter`).  No draw depends on a map's
size or content, so variants of one seed see the same world (common random numbers).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from fastslam_lite.errors import ConfigError
from fastslam_lite.experiment.config import ExperimentConfig, check_memory, load_world
from fastslam_lite.model.angles import wrap_angle
from fastslam_lite.model.scenarios import WORLD_CHANGES, WorldChange, draw_world_change
from fastslam_lite.model.sensor import SensorParams, in_view, observe
from fastslam_lite.model.vehicle import VehicleParams, odometry, simulate_truth
from fastslam_lite.model.world import World

#: Candidate false detections drawn per scan, whatever the clutter rate, so that the positions do not
#: depend on it; a scan's count exceeds it with probability below 1e-12 for rates up to 40 per scan.
CLUTTER_POOL = 100


def seed_streams(seed: int):
    """The seed's independent streams.

    World: odometry, sensor (noise), misses, detection (Pd dropouts), clutter, change (the
    scenario's world change); filter: motion, resampling, reference (the true-map localisation of
    :mod:`fastslam_lite.experiment.baselines`).  Later children leave the earlier ones unchanged
    (``SeedSequence.spawn`` numbers its children), so each addition kept every result before it.
    """
    world, filt = np.random.SeedSequence(seed).spawn(2)
    odo, sens, miss, detection, clutter, change = world.spawn(6)
    motion, resample, reference = filt.spawn(3)
    return {"odometry": odo, "sensor": sens, "misses": miss, "detection": detection, "clutter": clutter,
            "change": change, "motion": motion, "resample": resample, "reference": reference}


def draw_misses(rng: np.random.Generator, model: str, p: float, obs_lap, n_landmarks: int):
    """Which landmarks the sensor drops at each observation step, (J, M) bool.

    Both models draw all their uniforms whatever p is, so that the draws are nested across p: a
    landmark dropped at p = 0.10 is also dropped at 0.25 and 0.50.  Lap 1 never drops anything.
    Draws are landmark-major, so landmark m's draws do not change when landmarks are appended.

    ``per-pass``: one uniform per (landmark, lap); the landmark is not detected at all during that
    lap when it is below p.  ``per-observation``: one uniform per (landmark, observation step).
    """
    obs_lap = np.asarray(obs_lap)
    laps = int(obs_lap.max())
    per_pass = rng.random((n_landmarks, laps))
    per_obs = rng.random((n_landmarks, len(obs_lap)))
    u = per_pass[:, obs_lap - 1] if model == "per-pass" else per_obs
    return (u.T < p) & (obs_lap[:, None] >= 2)


def draw_detections(rng: np.random.Generator, detection_probability: float, n_steps: int, n_landmarks: int):
    """Which landmarks the sensor would detect if in view, (J, M) bool: ``u[m, j] < Pd``.

    One uniform per (landmark, observation step), drawn whatever Pd is and landmark-major (as the
    sensor noise), so detections are nested across Pd (detected at Pd = 0.8 implies detected at 0.9)
    and landmark m's draws do not change when landmarks are appended.  ``u < 1`` always holds, so
    Pd = 1 detects everything.
    """
    return rng.random((n_landmarks, n_steps)).T < detection_probability


@dataclass(frozen=True)
class Clutter:
    """One seed's false detections, in scan order (and pool order within a scan).

    Attributes
    ----------
    counts : (J,) int ndarray
        False detections per scan.
    scan : (C,) int ndarray
        Observation step index of each false detection, ``C = counts.sum()``, non-decreasing.
    z : (C, 2) ndarray
        Its noisy measurement ``[range, bearing]`` (bearing wrapped).
    """

    counts: np.ndarray
    scan: np.ndarray
    z: np.ndarray


def _clutter_counts(u, rate: float):
    """Poisson(rate) counts by the inverse CDF of the uniforms ``u``; refuses a count above the pool."""
    if rate == 0:  # F(0; 0) = 1 >= u for every u: no clutter, and no second of importing scipy.stats
        return np.zeros(np.shape(u), dtype=np.int64)
    from scipy.stats import poisson  # scipy.stats takes most of a second to import: only when drawing

    # ppf(0) is -1 (one below the support); the smallest k with F(k) >= 0 is 0.
    counts = np.maximum(poisson.ppf(u, rate), 0).astype(np.int64)
    if counts.size and counts.max() > CLUTTER_POOL:
        raise ConfigError(f"clutter_rate: {rate!r} gave {int(counts.max())} false detections in one scan, "
                          f"more than the {CLUTTER_POOL} drawn per scan; use a clutter_rate of at most 40")
    return counts


def draw_clutter(rng: np.random.Generator, rate: float, n_steps: int, sensor: SensorParams) -> Clutter:
    """Poisson false detections per scan, uniform in area over the field of view, with sensor noise.

    The stream is consumed in a fixed order whatever the rate: J count uniforms ``u_j``, then a pool
    of ``CLUTTER_POOL`` candidates per scan (range uniforms, bearing uniforms, then the (J, K, 2)
    standard normals of their noise).  Scan j's count is the inverse CDF
    ``c_j = F^-1(u_j; lambda) = min{k : F(k; lambda) >= u_j}``, non-decreasing in lambda because the
    Poisson CDF decreases in lambda, and its detections are the first ``c_j`` of its pool: so the
    clutter at a lower rate is a subset of the clutter at a higher one.

    A candidate is uniform over the sector of radius ``r_max`` and half-angle ``alpha``: its area
    element is ``r dr db``, so ``P(range <= r) = (r / r_max)^2`` and ``r = r_max sqrt(u)``, with the
    bearing ``b = alpha (2 u' - 1)`` uniform.  Noise as for a landmark: ``[r + sigma_r n, wrap(b +
    sigma_b n')]``.

    Raises
    ------
    ConfigError
        If a scan's count exceeds the pool (the rate is far beyond any study's).
    """
    counts = _clutter_counts(rng.random(n_steps), rate)
    u_range = rng.random((n_steps, CLUTTER_POOL))
    u_bearing = rng.random((n_steps, CLUTTER_POOL))
    noise = rng.standard_normal((n_steps, CLUTTER_POOL, 2))
    take = np.arange(CLUTTER_POOL)[None, :] < counts[:, None]
    r = sensor.max_range * np.sqrt(u_range[take]) + sensor.sigma_range * noise[take][:, 0]
    b = sensor.fov_half_angle * (2.0 * u_bearing[take] - 1.0) + sensor.sigma_bearing * noise[take][:, 1]
    return Clutter(counts=counts, scan=np.nonzero(take)[0], z=np.stack([r, wrap_angle(b)], axis=-1))


def count_false_detections(config: ExperimentConfig, world: World, vehicle: VehicleParams = VehicleParams()) -> int:
    """C: the most false detections of any seed of the configuration, the batch's extra landmark ids.

    The counts :func:`run_configuration` will draw (so that memory can be checked before a sweep
    starts): :func:`draw_clutter` takes them from the first J uniforms of the seed's clutter stream,
    so only those are drawn here.  0 without clutter.
    """
    rate = config.sensor_clutter_rate
    if rate == 0:
        return 0
    sensor = SensorParams(every=config.sensor_every)
    n_scans = len(_visibility(world, config.laps, vehicle, sensor)[1])
    return max(int(_clutter_counts(np.random.default_rng(seed_streams(s)["clutter"]).random(n_scans),
                                   rate).sum()) for s in config.seed_list)


@lru_cache(maxsize=32)
def _visibility(world: World, laps: int, vehicle: VehicleParams, sensor: SensorParams):
    truth = simulate_truth(world, laps, vehicle)
    obs_step = np.arange(sensor.every, truth.n_steps + 1, sensor.every)
    poses = truth.poses[obs_step]
    visible = in_view(poses[:, None, :], world.landmarks[None, :, :], sensor)
    z_true = observe(poses[:, None, :], world.landmarks[None, :, :])
    return truth, obs_step, visible, z_true


@dataclass(frozen=True)
class SeedData:
    """Everything one seed's world draws for a configuration (the same for all its variants).

    ``visible`` (J, M) and ``z_true`` (J, M, 2) are the true landmarks' visibility and noise-free
    measurements in the seed's world (after its change, if any); ``z`` the noisy ones; ``dropped``
    the injected misses, ``sensed`` the sensor's detections (Pd), ``clutter`` its false detections.
    """

    seed: int
    odometry: np.ndarray
    change: WorldChange
    visible: np.ndarray
    z: np.ndarray
    dropped: np.ndarray
    sensed: np.ndarray
    clutter: "Clutter"

    def detections(self, inject: bool) -> np.ndarray:
        """(J, M) true landmarks detected: in view and sensed, and not dropped when misses are injected."""
        seen = self.visible & self.sensed
        return seen & ~self.dropped if inject else seen


def seed_data(config: ExperimentConfig, seed: int, world: World, truth, obs_step, visible, z_true,
              vehicle: VehicleParams, sensor: SensorParams) -> SeedData:
    """Draw one seed's world: odometry, the scenario's change, sensor noise, misses, detections, clutter."""
    st = seed_streams(seed)
    J, M = visible.shape
    obs_lap = truth.lap[obs_step]
    change = (draw_world_change(np.random.default_rng(st["change"]), config.scenario, config.level,
                                world.landmarks, truth, truth.poses[obs_step], obs_lap, sensor)
              if config.scenario in WORLD_CHANGES else WorldChange.none(world.landmarks))
    if len(change.changed):
        positions = change.positions(obs_lap)
        poses = truth.poses[obs_step][:, None, :]
        visible = in_view(poses, positions, sensor) & change.exists(obs_lap)
        z_true = observe(poses, positions)
    # Landmark-major draws: a landmark's noise does not depend on how many others the world has.
    noise = np.random.default_rng(st["sensor"]).standard_normal((M, J, 2)).swapaxes(0, 1)
    z = z_true + noise * np.array([sensor.sigma_range, sensor.sigma_bearing])
    z[..., 1] = wrap_angle(z[..., 1])
    return SeedData(
        seed=seed,
        odometry=odometry(truth.controls, vehicle, np.random.default_rng(st["odometry"])),
        change=change,
        visible=visible,
        z=z,
        dropped=draw_misses(np.random.default_rng(st["misses"]), config.miss_model, config.miss_rate, obs_lap, M),
        sensed=draw_detections(np.random.default_rng(st["detection"]), config.sensor_detection_probability, J, M),
        clutter=draw_clutter(np.random.default_rng(st["clutter"]), config.sensor_clutter_rate, J, sensor),
    )


def check_configurations(configs) -> None:
    """Load every distinct world once (a broken map file is refused) and check the memory estimate,
    with the ids of the configuration's false detections."""
    worlds = {}
    for config in configs:
        key = (config.environment, config.landmarks, config.map_path)
        if key not in worlds:
            worlds[key] = load_world(config)
        world = worlds[key]
        check_memory(config, world.n_landmarks, n_false=count_false_detections(config, world))
