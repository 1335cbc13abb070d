"""``make bench-fastslam2``: FastSLAM 2.0 against FastSLAM 1.0 (issue 23), into benchmarks/results.md.

Not timed tests but the issue's table of numbers, each from the configurations' seeds (every run is
reproducible with ``fastslam-lite run`` and the options named in the section):

A. **association accuracy**, unknown association, lambda = 0, Pd = 1, p = 0, three laps, the six
   environments x 30 seeds, 50 and 75 landmarks, ``original``: correct associations of true
   landmarks' detections over all of them, pooled and per environment (the worst one shown), for
   the issue's 10 seeds and for all 30.
B. **clutter**, lambda = 0.5 false detections per scan (the dynamic study's ``clutter`` scenario,
   with no injected misses, p = 0, as there), unknown association, 30 seeds (and the issue's first
   10): ``original``'s last-lap error per environment against dead reckoning on the same odometry,
   with each proposal, with and without tentative landmarks (confirm_hits 2 of confirm_window 3).
C. **particles**: the last-lap error against N = 1 ... 1,000, static world, known association,
   p = 0, ``original``, the six environments x 20 seeds, both proposals (figure
   ``benchmarks/fastslam2_particles.png``), the verdict rule on FastSLAM 2.0 at N = 10 against
   FastSLAM 1.0 at N = 100, in the last lap and in lap 1, the error lap by lap at every N beside
   dead reckoning's on the same odometry, and the NEES of the particle cloud per lap at N = 100.
D. **cost**: the filter's seconds per particle-step of each proposal, environment 5, 50 landmarks,
   p = 0.25, the four thesis variants x 10 seeds in one batch, N = 100; the two alternate over the
   repeats and the minimum counts (as in ``bench.py``).

    .venv/bin/python benchmarks/bench_fastslam2.py            # about 7 minutes; writes its section
    .venv/bin/python benchmarks/bench_fastslam2.py --quick    # smoke run, printed, nothing written
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import pandas as pd

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

from _common import fmt, machine_header, machine_info, md_table, sample_load, write_section  # noqa: E402

from fastslam_lite.analysis import verdicts  # noqa: E402
from fastslam_lite.experiment.config import ExperimentConfig  # noqa: E402
from fastslam_lite.experiment.run import run_configuration  # noqa: E402
from fastslam_lite.model.environments import ENVIRONMENTS  # noqa: E402
from fastslam_lite.slam.filter import warm_up  # noqa: E402

PROPOSALS = ("fastslam1", "fastslam2")


def _run(kwargs: dict) -> pd.DataFrame:
    df = run_configuration(ExperimentConfig(**kwargs))
    df.attrs = {}
    return df


def _runs(jobs: list[dict], workers: int) -> list[pd.DataFrame]:
    sample_load()
    if workers <= 1:
        out = [_run(j) for j in jobs]
    else:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            out = list(pool.map(_run, jobs))
    sample_load()
    return out


#: The issue's targets count the first 10 seeds; the benchmark runs more, to show how much of a
#: miss is one seed's loop closure (a per-environment figure of 10 seeds hangs on its worst seed).
TARGET_SEEDS = 10


def _target_and_all(summarise, per_seed, seeds):
    """``summarise``'s rows for the issue's first :data:`TARGET_SEEDS` seeds, then, when more
    seeds ran, for all of them, as one table."""
    rows = summarise(per_seed[per_seed["seed"] < TARGET_SEEDS])
    return pd.DataFrame(rows + (summarise(per_seed) if seeds > TARGET_SEEDS else []))


def subset_pass_rate(values, passes, k=TARGET_SEEDS, draws=10_000, seed=0):
    """Share of ``draws`` random ``k``-seed subsets on which a target holds: how often the issue's
    measure would pass had its ``k`` seeds been another ``k`` of those that ran.

    Each draw takes ``k`` of the S seeds without replacement, the same seeds in every environment
    (as the issue's seeds 0-9 are), from a ``numpy.random.Generator`` seeded with ``seed``.  The
    subsets overlap, so this is the spread of a ``k``-seed figure, not an independent probability.

    Parameters
    ----------
    values : dict of str -> (E, S) ndarray
        Per environment and seed quantities (counts, errors).
    passes : callable
        Takes the dict of their means over each draw's seeds, (D, E) arrays, and returns the (D,)
        bool outcomes of the target.
    """
    rng = np.random.default_rng(seed)
    n_seeds = next(iter(values.values())).shape[1]
    chosen = rng.random((draws, n_seeds)).argsort(axis=1)[:, :k]
    mask = np.zeros((draws, n_seeds))
    np.put_along_axis(mask, chosen, 1.0 / k, axis=1)
    return float(np.mean(passes({name: mask @ a.T for name, a in values.items()})))


#: The issue's accuracy targets: landmarks -> (pooled at least, every environment at least).
ACCURACY_TARGETS = {50: (0.995, 0.99), 75: (0.0, 0.98)}
#: The issue's clutter target: pooled last-lap error at most (m), below dead reckoning on every layout.
CLUTTER_TARGET = 1.0

TARGET_NOTE = (f"*Target*: on a row of the issue's {TARGET_SEEDS} seeds, whether they meet it; on a row of "
               f"more seeds, the share of 10,000 random draws of {TARGET_SEEDS} of them (the same seeds in every "
               "environment) that would, which says how much the verdict of 10 seeds hangs on which 10.")
ACCURACY_NOTE = (f"Targets ({TARGET_SEEDS} seeds): fastslam2 at 50 landmarks >= {ACCURACY_TARGETS[50][0]} pooled and "
                 f">= {ACCURACY_TARGETS[50][1]} in every environment; at 75 >= {ACCURACY_TARGETS[75][1]} in every "
                 "environment.  " + TARGET_NOTE)
CLUTTER_NOTE = (f"Targets ({TARGET_SEEDS} seeds): below dead reckoning on every layout; <= {CLUTTER_TARGET} m pooled "
                "with fastslam2 and tentative landmarks.  " + TARGET_NOTE)


def accuracy_passes(landmarks):
    """The accuracy target at ``landmarks`` on per-environment means of correct and all associations."""
    pooled_min, every_min = ACCURACY_TARGETS[landmarks]

    def passes(means):
        pooled = means["correct"].sum(axis=1) / means["all"].sum(axis=1)
        return (pooled >= pooled_min) & ((means["correct"] / means["all"]).min(axis=1) >= every_min)
    return passes


def clutter_passes(means):
    """The clutter target on per-environment means of the last-lap errors."""
    below = (means["original"] < means["dead_reckoning"]).all(axis=1)
    return below & (means["original"].mean(axis=1) <= CLUTTER_TARGET)


def _by_environment(g, columns):
    """(E, S) arrays of ``columns`` (environments x seeds) of one filter's per-seed rows."""
    return {c: g.pivot(index="environment", columns="seed", values=c).to_numpy(float) for c in columns}


def _target_column(values, passes, n_seeds):
    """Whether these seeds meet the target (the issue's 10), or how many 10-seed draws of them do."""
    if n_seeds <= TARGET_SEEDS:
        return "met" if passes({k: v.mean(axis=1)[None, :] for k, v in values.items()})[0] else "not met"
    return f"{100 * subset_pass_rate(values, passes):.0f} % of draws"


def _accuracy_summary(per_seed):
    out = []
    for (d, p), g in per_seed.groupby(["landmarks", "proposal"]):
        env = g.groupby("environment")[["correct", "all"]].sum()
        env_acc = env["correct"] / env["all"]
        seed_acc = g["correct"] / g["all"]
        out.append({"landmarks": d, "proposal": p, "seeds": g["seed"].nunique(),
                    "pooled": g["correct"].sum() / g["all"].sum(),
                    "worst_environment": f"{env_acc.min():.4f} (environment {env_acc.idxmin()})",
                    "worst_seed": seed_acc.min(), "seeds_below": int((seed_acc < 0.95).sum()),
                    "target": _target_column(_by_environment(g, ("correct", "all")), accuracy_passes(d),
                                             g["seed"].nunique())})
    return out


def accuracy(envs, seeds, workers, densities=(50, 75)):
    jobs = [dict(environment=e, landmarks=d, seeds=seeds, variants=("original",), miss_rate=0.0,
                 association="unknown", proposal=p) for d in densities for p in PROPOSALS for e in envs]
    rows = []
    for job, df in zip(jobs, _runs(jobs, workers)):
        for seed, g in df.groupby("seed"):
            rows.append({"landmarks": job["landmarks"], "proposal": job["proposal"], "environment": job["environment"],
                         "seed": seed, "correct": g["associations_correct"].sum(), "all": g["associations"].sum()})
    per_seed = pd.DataFrame(rows)
    return _target_and_all(_accuracy_summary, per_seed, seeds), per_seed


CLUTTER_FILTERS = (("fastslam1", 1), ("fastslam1", 2), ("fastslam2", 1), ("fastslam2", 2))


def _clutter_summary(per_seed):
    out = []
    for (p, h), g in per_seed.groupby(["proposal", "confirm_hits"]):
        env = g.groupby("environment").agg(original=("original", "mean"), dead_reckoning=("dead_reckoning", "mean"),
                                             correct=("correct", "sum"), all=("all", "sum"))
        out.append({"proposal": p, "confirm_hits": h, "seeds": g["seed"].nunique(),
                    "pooled_error": g["original"].mean(), "dead_reckoning": g["dead_reckoning"].mean(),
                    "layouts_below_dead_reckoning":
                        f"{int((env['original'] < env['dead_reckoning']).sum())} of {len(env)}",
                    "worst_layout": env["original"].max(), "accuracy": (env["correct"] / env["all"]).mean(),
                    "target": _target_column(_by_environment(g, ("original", "dead_reckoning")),
                                             clutter_passes, g["seed"].nunique())})
    return out


def clutter(envs, seeds, workers):
    jobs = [dict(environment=e, landmarks=50, seeds=seeds, variants=("original",), miss_rate=0.0,
                 scenario="clutter", association="unknown", proposal=p, confirm_hits=h, confirm_window=3,
                 references=("dead-reckoning",)) for p, h in CLUTTER_FILTERS for e in envs]
    rows = []
    for job, df in zip(jobs, _runs(jobs, workers)):
        last = df[df["lap"] == df["lap"].max()]
        err = last.groupby(["seed", "variant"])["position_error"].mean().unstack("variant")
        runs = df[df["variant"] == "original"].groupby("seed")[["associations_correct", "associations"]].sum()
        for seed in err.index:
            rows.append({"proposal": job["proposal"], "confirm_hits": job["confirm_hits"],
                         "environment": job["environment"], "seed": seed, "original": err.at[seed, "original"],
                         "dead_reckoning": err.at[seed, "dead-reckoning"],
                         "correct": runs.at[seed, "associations_correct"], "all": runs.at[seed, "associations"]})
    per_seed = pd.DataFrame(rows)
    return _target_and_all(_clutter_summary, per_seed, seeds), per_seed


def particles(envs, seeds, workers, counts):
    # Dead reckoning integrates the seed's odometry and draws nothing, so one job per environment gives it.
    jobs = [dict(environment=e, landmarks=50, seeds=seeds, variants=("original",), miss_rate=0.0, particles=n,
                 proposal=p, references=("dead-reckoning",) if (p, n) == (PROPOSALS[0], counts[0]) else ())
            for p in PROPOSALS for n in counts for e in envs]
    rows, dead, nees = [], [], []
    for job, df in zip(jobs, _runs(jobs, workers)):
        for (variant, seed, lap), g in df.groupby(["variant", "seed", "lap"]):
            row = {"environment": job["environment"], "seed": seed, "lap": lap, "error": g["position_error"].mean()}
            if variant == "original":
                rows.append({"proposal": job["proposal"], "particles": job["particles"], **row})
            else:
                dead.append(row)
        if job["particles"] == 100:
            nees.append(df[df["variant"] == "original"].assign(proposal=job["proposal"])[["proposal", "lap", "nees"]])
    laps = pd.DataFrame(rows)
    curve = laps[laps["lap"] == laps["lap"].max()].drop(columns="lap")
    table = curve.groupby(["proposal", "particles"])["error"].agg(["mean", "median"]).reset_index()
    by_lap = pd.concat(nees).groupby(["proposal", "lap"])["nees"].median().unstack("lap")
    return table, curve, by_lap, laps, pd.DataFrame(dead).groupby("lap")["error"].median()


def error_by_lap(laps):
    """The median over runs of each lap's mean position error, one row per (proposal, N): whether
    FastSLAM 2.0's few particles fall behind already while the first lap maps, or only when the
    later laps close the loop, where FastSLAM relies on the hypotheses it keeps."""
    return laps.groupby(["proposal", "particles", "lap"])["error"].median().unstack("lap")


def lap_table(frame, keys):
    """``frame`` (indexed by the ``keys`` of ``md_table``'s (key, header) pairs, a column per lap) as a
    pipe table with a column "lap k" for each."""
    table = frame.rename(columns=lambda k: f"lap {int(k)}").reset_index()
    return md_table(table.to_dict("records"), keys + [(c, c) for c in table.columns[len(keys):]])


def few_against_many(curve, few=("fastslam2", 10), many=("fastslam1", 100)):
    """The project's one verdict rule (``analysis.verdicts``, the environments as units) on the ratio
    of the last-lap error of ``few`` to ``many``: each environment's mean over its seeds, the log of
    their ratio, a t interval at the ±5 % margin.  "No worse" is *helps* or *equivalent*."""
    def env_means(proposal, n):
        g = curve[(curve["proposal"] == proposal) & (curve["particles"] == n)]
        return g.groupby("environment")["error"].mean()

    a, b = env_means(*few), env_means(*many)
    row = verdicts.decide(pd.DataFrame([verdicts.log_ratio_summary(np.log(a / b).dropna().to_numpy())]))
    return row.iloc[0]


def cost(repeats):
    config = dict(environment="5", landmarks=50, miss_rate=0.25, seeds=10,
                  variants=("original-nomiss", "original", "counter", "ellipse"))
    seconds = {p: [] for p in PROPOSALS}
    steps = None
    for _ in range(repeats + 1):  # the first round untimed
        for p in PROPOSALS:
            df = run_configuration(ExperimentConfig(**config, proposal=p))
            seconds[p].append(df.attrs["seconds"])
            steps = int(df["step"].max()) * 40
    sample_load()
    per = {p: min(s[1:]) / (100 * steps) * 1e6 for p, s in seconds.items()}
    return per, per["fastslam2"] / per["fastslam1"]


def figure(curve, path, first_lap=None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4))
    colours = {"fastslam1": "#E69F00", "fastslam2": "#0072B2"}
    for p, g in curve.groupby("proposal"):
        s = g.groupby("particles")["error"]
        ax.plot(s.median().index, s.median().values, "o-", color=colours[p], label=f"{p}, last lap (median)")
        ax.fill_between(s.median().index, s.quantile(0.25).values, s.quantile(0.75).values, color=colours[p],
                        alpha=0.2, label=f"{p}, last lap (quartiles)")
    if first_lap is not None:
        for p, g in first_lap.groupby("proposal"):
            s = g.groupby("particles")["error"].median()
            ax.plot(s.index, s.values, "s--", color=colours[p], alpha=0.7, label=f"{p}, lap 1 (median)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("particles N")
    ax.set_ylabel("mean position error (m)")
    ax.set_title("Static world, known association: error against N")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="tiny cases; printed, nothing written")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args(argv)
    info = machine_info()
    warm_up()
    envs, seeds, curve_seeds = (("5",), 1, 2) if args.quick else (ENVIRONMENTS, 30, 20)
    counts = (1, 10, 100) if args.quick else (1, 3, 10, 30, 100, 300, 1000)
    tic = time.perf_counter()
    acc, acc_env = accuracy(envs, seeds, args.workers)
    clut, clut_env = clutter(envs, seeds, args.workers)
    curve_table, curve, nees, laps, dead_by_lap = particles(envs, curve_seeds, args.workers, counts)
    few = few_against_many(curve)
    first_lap = laps[laps["lap"] == 1].drop(columns="lap")
    few_lap1 = few_against_many(first_lap)
    per, ratio = cost(1 if args.quick else 3)
    took = time.perf_counter() - tic

    def n_le(p, n):
        row = curve_table[(curve_table["proposal"] == p) & (curve_table["particles"] == n)]
        return float(row["median"].iloc[0]) if len(row) else float("nan")

    body = [machine_header(info), f"Took {took:.0f} s (`{' '.join(['benchmarks/bench_fastslam2.py', *(argv or [])])}`).",
            "", f"### A. Association accuracy (unknown association, lambda = 0, Pd = 1, {seeds} seeds per environment)",
            "", f"Rows of {TARGET_SEEDS} seeds are the issue's measure (seeds 0-{TARGET_SEEDS - 1}); rows of {seeds} "
            "add seeds from the same streams (each seed's run does not depend on the others).  *Seeds below* "
            "counts the runs under 0.95, the loop closures that went onto a neighbour.", "",
            md_table(acc.to_dict("records"), [("landmarks", "landmarks"), ("proposal", "proposal"), ("seeds", "seeds"),
                                               ("pooled", "pooled"), ("worst_environment", "worst environment"),
                                               ("worst_seed", "worst seed"), ("seeds_below", "seeds below 0.95"),
                                               ("target", "target")]),
            "", ACCURACY_NOTE, "",
            f"### B. Clutter, lambda = 0.5, p = 0, unknown association (`original`, last lap, {seeds} seeds)", "",
            md_table(clut.to_dict("records"), [("proposal", "proposal"), ("confirm_hits", "confirm_hits (of 3)"),
                                                ("seeds", "seeds"), ("pooled_error", "pooled error (m)"),
                                                ("dead_reckoning", "dead reckoning (m)"),
                                                ("layouts_below_dead_reckoning", "layouts below dead reckoning"),
                                                ("worst_layout", "worst layout (m)"), ("accuracy", "accuracy"),
                                                ("target", "target")]),
            "", CLUTTER_NOTE, "",
            "### C. Last-lap error against N (static world, known association, p = 0, "
            f"{curve_seeds} seeds per environment)", "",
            md_table([{"particles": int(n), **{p: n_le(p, n) for p in PROPOSALS}} for n in counts],
                     [("particles", "N"), ("fastslam1", "fastslam1 median (m)"), ("fastslam2", "fastslam2 median (m)")]),
            "", f"FastSLAM 2.0 with N = 10: {fmt(n_le('fastslam2', 10))} m; FastSLAM 1.0 with N = 100: "
            f"{fmt(n_le('fastslam1', 100))} m (medians; target: no worse).  The verdict rule on their ratio, the "
            f"{few['n']} environments as units: ratio {few['ratio']:.3f} [{few['ratio_low']:.3f}, "
            f"{few['ratio_high']:.3f}], **{few['verdict']}** (no worse would be *helps* or *equivalent*).  "
            "Figure: `benchmarks/fastslam2_particles.png`.", "",
            "The same runs lap by lap (median over runs of each lap's mean position error, m):", "",
            lap_table(error_by_lap(laps), [("proposal", "proposal"), ("particles", "N")]),
            "", f"In lap 1 alone, FastSLAM 2.0 with N = 10 against FastSLAM 1.0 with N = 100: ratio "
            f"{few_lap1['ratio']:.3f} [{few_lap1['ratio_low']:.3f}, {few_lap1['ratio_high']:.3f}], "
            f"**{few_lap1['verdict']}**.  Dead reckoning on the same odometry (median): "
            + ", ".join(f"lap {int(k)} {fmt(float(v))} m" for k, v in dead_by_lap.items()) + ".  "
            "Lap 1 maps new ground and its loop closes at its end; its error hardly depends on N or the "
            "proposal (dashed in the figure).  The later laps re-observe that map, which no particle "
            "corrects: what they gain over lap 1 is the choice among the lap-1 trajectories the cloud still "
            "holds at the loop closure.", "",
            "NEES of the weighted particle cloud (median over the steps and runs of each lap, N = 100; 3 is "
            "consistent):", "",
            lap_table(nees, [("proposal", "proposal")]),
            "", "### D. Cost (environment 5, 50 landmarks, p = 0.25, 4 variants x 10 seeds, N = 100)", "",
            f"fastslam1 {per['fastslam1']:.4f} µs per particle-step, fastslam2 {per['fastslam2']:.4f}: ratio "
            f"{ratio:.2f} (target <= 2).", ""]
    text = "\n".join(body)
    print(text)
    if not args.quick:
        figure(curve, HERE / "fastslam2_particles.png", first_lap=first_lap)
        write_section("bench_fastslam2", text)
        pd.concat([acc_env.assign(table="accuracy"), clut_env.assign(table="clutter")]).to_csv(
            HERE / "fastslam2_detail.csv", index=False)


if __name__ == "__main__":
    main(sys.argv[1:])
