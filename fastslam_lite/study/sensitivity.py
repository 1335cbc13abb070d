"""Sensitivity and ablation: how the methods' results move with their parameters.

Each environment is one batch: ``original`` and every parameter value of the counter and the
ellipse method (and the ablations of method 2) run side by side on common random numbers, so a
value's normalised error is paired with the same seed's ``original``.

The documented ranges (defaults below):

- counter threshold on seen / missed: 0.25 ... 4 (the thesis: 1, prune when missed more than seen);
- ellipse threshold on P[0,0] P[1,1] (m^4): 1e-3 ... 10 (the thesis: 0.5); a fresh landmark's
  product is about 1e-4 and shrinks with updates, each miss multiplies it by factor^2;
- ellipse inflation factor per miss: 1.25 ... 4 (the thesis: 2), at the thesis threshold;
- ablations: inflation without pruning (threshold inf) and pruning without inflation (the bound
  applied to the covariance the method would have after its consecutive misses, the filter's own
  covariance left alone; :class:`fastslam_lite.slam.policies.Ellipse`).
"""

from __future__ import annotations

import math
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pandas as pd

from fastslam_lite.analysis import verdicts
from fastslam_lite.analysis.inference import normalise
from fastslam_lite.analysis.metrics import headline
from fastslam_lite.experiment.config import MISS_MODELS, ExperimentConfig, policy_for
from fastslam_lite.experiment.run import run_configuration
from fastslam_lite.model.environments import ENVIRONMENTS
from fastslam_lite.slam.policies import Counter, Ellipse, Original
from fastslam_lite.slam.state import PROPOSALS
from fastslam_lite.study.weight_hypotheses import h1_verdicts

COUNTER_THRESHOLDS = (0.25, 0.5, 1.0, 2.0, 4.0)
ELLIPSE_THRESHOLDS = (1e-3, 1e-2, 0.1, 0.5, 2.0, 10.0)
ELLIPSE_FACTORS = (1.25, 1.5, 2.0, 3.0, 4.0)


def policy_grid(counter_thresholds=COUNTER_THRESHOLDS, ellipse_thresholds=ELLIPSE_THRESHOLDS,
                ellipse_factors=ELLIPSE_FACTORS, ellipse_factor=2.0, ellipse_threshold=0.5):
    """The variants of one sensitivity batch.

    Returns
    -------
    list of (label, policy, inject_misses, parameter, value)
        ``parameter`` is ``'reference'``, ``'counter_threshold'``, ``'ellipse_threshold'``,
        ``'ellipse_factor'`` or ``'ablation'``.
    """
    grid = [("original", Original(), True, "reference", math.nan)]
    grid += [(f"counter t={t:g}", Counter(t), True, "counter_threshold", t) for t in counter_thresholds]
    grid += [(f"ellipse t={t:g}", Ellipse(ellipse_factor, t), True, "ellipse_threshold", t)
             for t in ellipse_thresholds]
    grid += [(f"ellipse f={f:g}", Ellipse(f, ellipse_threshold), True, "ellipse_factor", f) for f in ellipse_factors]
    grid += [("ellipse-inflate-only", Ellipse(ellipse_factor, math.inf), True, "ablation", 0.0),
             ("ellipse-prune-only", Ellipse(ellipse_factor, ellipse_threshold, inflate=False), True, "ablation", 1.0)]
    return grid


def _run_one(args):
    config, grid = args
    df = run_configuration(config, policies=[g[:3] for g in grid])
    h = headline(df)
    meta = pd.DataFrame([{"variant": g[0], "parameter": g[3], "value": g[4]} for g in grid])
    return h.merge(meta, on="variant", how="left")


def _map(jobs, workers):
    if workers <= 1:
        return [_run_one(j) for j in jobs]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(_run_one, jobs))


def parameter_sweep(environments=ENVIRONMENTS, landmarks=50, miss_rate=0.25, seeds=3, particles=100,
                    miss_model="per-pass", workers=1, **grid_kwargs) -> pd.DataFrame:
    """Headline metrics of every grid variant (:func:`policy_grid`) in each environment, seeds
    ``0 .. seeds - 1``.

    Returns
    -------
    DataFrame
        :func:`fastslam_lite.analysis.metrics.headline` rows plus ``parameter``, ``value`` and ``normalised``
        (last-lap error over the same seed's ``original``).  Independent of ``workers``.
    """
    grid = policy_grid(**grid_kwargs)
    jobs = [(ExperimentConfig(environment=e, landmarks=landmarks, miss_rate=miss_rate, seeds=seeds,
                              particles=particles, miss_model=miss_model), grid) for e in environments]
    return normalise(pd.concat(_map(jobs, workers), ignore_index=True), reference="original")


def miss_model_comparison(environments=ENVIRONMENTS, landmarks=50, miss_rates=(0.1, 0.25, 0.5), seeds=3,
                          particles=100, workers=1) -> pd.DataFrame:
    """The four study variants under both miss models; headline rows with ``miss_model`` and ``normalised``."""
    jobs = []
    for model in MISS_MODELS:
        for e in environments:
            for p in miss_rates:
                cfg = ExperimentConfig(environment=e, landmarks=landmarks, miss_rate=p, seeds=seeds,
                                       particles=particles, miss_model=model)
                jobs.append((cfg, [(v, *policy_for(v, cfg), "variant", math.nan) for v in cfg.variants]))
    parts = [normalise(part, reference="original").assign(miss_model=cfg.miss_model) for part, (cfg, _) in zip(_map(jobs, workers), jobs)]
    return pd.concat(parts, ignore_index=True)


#: The miss term's variants, each beside the variant it adds the term to (H1 of
#: :mod:`fastslam_lite.study.weight_hypotheses`).
WEIGHT_PAIRS = (("weigh", "original"), ("existence+weigh", "existence"))


def weight_term_comparison(environments=ENVIRONMENTS, landmarks=50, miss_rates=(0.1, 0.25, 0.5), seeds=3,
                           particles=100, workers=1) -> pd.DataFrame:
    """The miss term under the thesis's protocol: ``original``, ``existence`` and their weighed twins
    (:data:`WEIGHT_PAIRS`) on common random numbers, per environment and miss rate.

    Returns
    -------
    DataFrame
        Headline rows plus ``twin`` (the variant without the term; None for the twins themselves)
        and ``ratio``: the last-lap error over the same seed's twin's (NaN for the twins).
    """
    variants = [v for pair in WEIGHT_PAIRS for v in (pair[1], pair[0])]
    jobs = []
    for e in environments:
        for p in miss_rates:
            cfg = ExperimentConfig(environment=e, landmarks=landmarks, miss_rate=p, seeds=seeds,
                                   particles=particles, variants=variants)
            jobs.append((cfg, [(v, *policy_for(v, cfg), "variant", math.nan) for v in variants]))
    head = pd.concat(_map(jobs, workers), ignore_index=True)
    twins = dict(WEIGHT_PAIRS)
    keys = ["environment", "landmarks", "miss_rate", "seed"]
    base = head.set_index([*keys, "variant"])["last_lap_error"]
    head["twin"] = head["variant"].map(twins).astype(object).where(head["variant"].isin(twins), None)
    index = pd.MultiIndex.from_frame(head[keys].assign(variant=head["twin"]))
    head["ratio"] = head["last_lap_error"].to_numpy() / base.reindex(index).to_numpy()
    return head


def weight_term_verdict(frame: pd.DataFrame, margin: float = 0.05) -> pd.DataFrame:
    """H1 on a :func:`weight_term_comparison` by the one verdict rule: per weighed variant, the
    environments' log ratios to the twin (each environment's mean over its seeds and miss rates:
    the environments are the independent units), the geometric-mean ratio, the interval and the
    verdict (:func:`~fastslam_lite.study.weight_hypotheses.h1_verdicts`: *held* when equivalent
    within +-``margin``)."""
    log_ratios = {}
    for method, _ in WEIGHT_PAIRS:
        sub = frame[frame["variant"] == method]
        log_ratios[method] = np.log(sub["ratio"]).groupby(sub["environment"]).mean().to_numpy()
    out = h1_verdicts(log_ratios, margin=margin)
    out.insert(1, "twin", [dict(WEIGHT_PAIRS)[m] for m in out["method"]])
    out.insert(2, "runs", [int((frame["variant"] == m).sum()) for m in out["method"]])
    return out[["method", "twin", "runs", "n", "ratio", "ratio_low", "ratio_high", "ci_level", "p_verdict",
                "verdict", "held"]]


#: The thesis's two methods and their reference, run under each proposal by :func:`proposal_comparison`.
PROPOSAL_METHODS = ("original", "counter", "ellipse")


def proposal_comparison(environments=ENVIRONMENTS, landmarks=50, miss_rates=(0.1, 0.25, 0.5), seeds=3,
                        particles=100, workers=1) -> pd.DataFrame:
    """The thesis's methods under FastSLAM 1.0 and 2.0: ``original``, ``counter`` and ``ellipse``
    with each proposal on the same seeds (the thesis's protocol otherwise, FastSLAM 2.0 without
    tentative landmarks: with known ids and no false detections they have nothing to reject), per
    environment and miss rate.

    Returns
    -------
    DataFrame
        Headline rows plus ``proposal`` and ``ratio``: the last-lap error over the same seed's
        ``original`` with the same proposal (1 for ``original`` itself).
    """
    jobs = []
    for proposal in PROPOSALS:
        for e in environments:
            for p in miss_rates:
                cfg = ExperimentConfig(environment=e, landmarks=landmarks, miss_rate=p, seeds=seeds,
                                       particles=particles, variants=PROPOSAL_METHODS, proposal=proposal,
                                       confirm_hits=1)
                jobs.append((cfg, [(v, *policy_for(v, cfg), "variant", math.nan) for v in PROPOSAL_METHODS]))
    parts = [normalise(part, reference="original").assign(proposal=cfg.proposal)
             for part, (cfg, _) in zip(_map(jobs, workers), jobs)]
    return pd.concat(parts, ignore_index=True).rename(columns={"normalised": "ratio"})


def proposal_verdict(frame: pd.DataFrame, margin: float = 0.05) -> pd.DataFrame:
    """Does method 1 or 2 still lose with FastSLAM 2.0?  The one verdict rule on a
    :func:`proposal_comparison`, per (proposal, method): the environments' log ratios to
    ``original`` (each environment's mean over its seeds and miss rates), Holm over the four rows."""
    rows = []
    for proposal in PROPOSALS:
        for method in PROPOSAL_METHODS[1:]:
            sub = frame[(frame["proposal"] == proposal) & (frame["variant"] == method)]
            d = np.log(sub["ratio"]).groupby(sub["environment"]).mean().to_numpy()
            rows.append({"proposal": proposal, "method": method, **verdicts.log_ratio_summary(d[np.isfinite(d)])})
    out = verdicts.decide(pd.DataFrame(rows), margin=margin)
    original = frame[frame["variant"] == "original"].groupby("proposal")["last_lap_error"].mean()
    out.insert(2, "original_error", out["proposal"].map(original).to_numpy())
    return out[["proposal", "method", "original_error", "n", "ratio", "ratio_low", "ratio_high", "ci_level",
                "p_verdict", "verdict"]]


def summarise(grid: pd.DataFrame) -> pd.DataFrame:
    """One row per grid variant: median normalised error, the share of runs worse than ``original``,
    mean final map size and prunes per run."""
    g = grid.groupby(["parameter", "value", "variant"], dropna=False, sort=True)
    out = pd.DataFrame({
        "runs": g["normalised"].size(),
        "median_normalised": g["normalised"].median(),
        "share_worse": g["normalised"].apply(lambda r: float((r > 1).mean())),
        "map_size": g["map_size"].mean(),
        "pruned": g["pruned"].mean(),
    }).reset_index()
    order = {"reference": 0, "counter_threshold": 1, "ellipse_threshold": 2, "ellipse_factor": 3, "ablation": 4}
    return out.sort_values(["parameter", "value"], key=lambda c: c.map(order) if c.name == "parameter" else c,
                           ignore_index=True)
