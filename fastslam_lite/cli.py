"""Command line: ``fastslam-lite run`` (one configuration), ``sweep`` (a study's grid, ``--study``),
``status`` (a run set) and ``tum`` (trajectories for evo).

The ``sweep`` flags of the grid (``--environments``, ...) and of optional reports (``--sensitivity``)
are those of the registered studies (:data:`fastslam_lite.study.studies.STUDIES`).

Bad input is refused before any work with exit status 2 and a message that names the parameter;
an unknown flag shows the usage of its sub-command.  Ctrl-C ends a command with exit status 130
and a message that says what the command leaves behind (only ``sweep`` resumes); output into a
closed pipe (``fastslam-lite status | head``) ends it quietly with exit status 141, as SIGPIPE
would.
"""

from __future__ import annotations

import argparse
import os
import re
import shlex
import sys
from pathlib import Path

from fastslam_lite.errors import ConfigError, MapFormatError
from fastslam_lite.experiment import parameters
from fastslam_lite.experiment.config import ExperimentConfig
from fastslam_lite.study.executors import SCHEDULER_ENV
from fastslam_lite.study.notebooks import parse_assignments
from fastslam_lite.study.spec import value_text
from fastslam_lite.study.studies import STUDIES, get_study
from fastslam_lite.study.thesis import THESIS

EXIT_USAGE = 2
#: The states of a configuration (``fastslam_lite.study.runsets.STATES``), in the order ``status`` counts them.
STATES = ("done", "missing", "failed", "stale")
EXIT_INTERRUPTED = 130
#: 128 + SIGPIPE, what a shell reports for a command killed by writing into a closed pipe.
EXIT_BROKEN_PIPE = 141


class _DefaultsHelp(argparse.ArgumentDefaultsHelpFormatter):
    """Every option's help ends with its default ("none" for None), except required options."""

    def _get_help_string(self, action):
        if action.required or not action.option_strings or action.dest == "help":
            return action.help
        if action.default is None:
            return f"{action.help} (default: none)"
        return super()._get_help_string(action)


def _add_run(sub):
    p = sub.add_parser("run", help="run all variants of one configuration and write a parquet file",
                       description="Run every requested variant of one configuration with common random numbers; "
                                   "write one tidy parquet file. Every option is a parameter of the configuration "
                                   "notebook (docs/parameters.md).",
                       formatter_class=_DefaultsHelp)
    parameters.add_options(p, ExperimentConfig)
    p.add_argument("--out", required=True, help="output file, ending in .parquet (required)")
    p.set_defaults(func=_cmd_run, parser=p,
                   interrupted="interrupted; run does not resume (it writes its file only once every "
                               "run has finished): rerun the command to start again")


def _cmd_run(args) -> int:
    from fastslam_lite.analysis.metrics import headline
    from fastslam_lite.experiment.config import load_world
    from fastslam_lite.experiment.records import check_writable, write_parquet
    from fastslam_lite.experiment.run import run_configuration

    config = parameters.from_options(ExperimentConfig, args)
    if not Path(args.out).is_dir() and Path(args.out).suffix.lower() != ".parquet":
        raise ConfigError(f"out: --out {args.out!r} must end in .parquet; run writes only parquet files "
                          "(read one with pandas.read_parquet, or export trajectories with `fastslam-lite tum`)")
    out = check_writable(args.out)
    load_world(config)  # a malformed map is refused here, before any work
    df = run_configuration(config)
    write_parquet(df, out)
    head = headline(df)
    runs = list(dict.fromkeys(zip(head["variant"], head["association"])))
    columns = ["association", "variant"] if len(config.associations) > 1 else "variant"
    order = [(a, v) for v, a in runs] if len(config.associations) > 1 else [v for v, _ in runs]
    table = head.pivot_table(index="seed", columns=columns, values="last_lap_error")[order]
    print(f"last-lap mean position error (m): environment {config.label}, {int(df['landmarks'].iloc[0])} landmarks, "
          f"p = {config.miss_rate}, scenario {config.scenario}, N = {config.particles}; filter {df.attrs['seconds']:.2f} s")
    print(table.to_string(float_format=lambda v: f"{v:.3f}"))
    per_run = head.groupby(["association", "variant"], sort=False)[
        ["last_lap_error", "association_accuracy", "spurious", "missing", "last_lap_gospa", "pruned"]].mean()
    print(f"per variant, mean over seeds ({config.association} association; spurious, missing: final best map; "
          "GOSPA: last lap, m):")
    print(per_run.loc[[(a, v) for v, a in runs]].to_string(float_format=lambda v: f"{v:.3f}"))
    print(f"wrote {out} ({len(df)} rows)")
    return 0


def _add_tum(sub):
    p = sub.add_parser("tum", help="export one run's true and estimated trajectories in TUM format (for evo)",
                       formatter_class=_DefaultsHelp)
    p.add_argument("run", help="a run parquet file")
    p.add_argument("--variant", default="original", help="variant to export")
    p.add_argument("--seed", type=int, default=0, help="seed to export")
    p.add_argument("--association", default=None,
                   help="known or unknown: the run's data association, when the file holds both")
    p.add_argument("--estimate", default="est", help="est: highest-weight particle; mean: weighted mean")
    p.add_argument("--out-dir", default=".", help="folder for the two .tum files")
    p.set_defaults(func=_cmd_tum, parser=p, interrupted="interrupted; rerun the command to export again")


def _cmd_tum(args) -> int:
    from fastslam_lite.analysis.export import write_tum
    from fastslam_lite.experiment.records import read_run

    if not Path(args.run).is_file():
        raise ConfigError(f"run: no such file: {args.run!r}")
    try:
        df, _ = read_run(args.run)
    except (OSError, ValueError) as e:
        raise ConfigError(f"run: cannot read {args.run!r} as a run file ({e})") from None
    try:
        paths = write_tum(df, args.out_dir, args.variant, args.seed, args.estimate, args.association)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    for path in paths:
        print(f"wrote {path}")
    return 0


def _list(cast):
    def parse(text):
        items = [t.strip() for t in text.split(",") if t.strip()]
        try:
            return [cast(t) for t in items]
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a comma-separated list, got {text!r}") from None
    return parse


def _grid_axes() -> dict:
    """Every axis key of the registered studies, with ``(study name, Axis)`` for each study that has it."""
    out = {}
    for study in STUDIES.values():
        for axis in study.axes:
            out.setdefault(axis.key, []).append((study.name, axis))
    return out


def _optional_reports() -> dict:
    """Every optional report step of the registered studies by name (the first one's help text)."""
    out = {}
    for study in STUDIES.values():
        for step in study.reports:
            if step.optional:
                out.setdefault(step.name, step)
    return out


def _add_sweep(sub):
    p = sub.add_parser(
        "sweep", help="run a study's configuration notebook over its grid, then its reports and HTML",
        description="Execute the study's configuration notebook (thesis: notebooks/10_configuration.ipynb) "
                    "once per grid point with papermill in long-lived worker processes, write "
                    "data/runs/NAME/*.parquet and reports/NAME/, then the study's report notebooks (thesis: "
                    "environments and aggregate) and the HTML reports: per notebook a page without code and one "
                    "with it (NAME-code.html), all linked from reports/NAME/index.html. Finished configurations "
                    "(same parameters, same code) are skipped.")
    p.add_argument("--study", default=THESIS.name,
                   help=f"the study to run, one of: {', '.join(STUDIES)} (default: {THESIS.name})")
    p.add_argument("--name", default=None,
                   help="run set name (default: the study's name, e.g. thesis); a set is never redefined")
    p.add_argument("--seeds", type=int, default=None, metavar="K",
                   help=f"seeds per configuration, consecutive from the notebook's first_seed (0); "
                        f"default: the study's ({THESIS.name}: {THESIS.defaults['seeds']}, the canonical study)")
    p.add_argument("--particles", type=int, default=None, metavar="N",
                   help="particles per run (default: the notebook's; thesis: 100)")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, metavar="W",
                   help="worker processes (default: the number of CPUs)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="PARAM=VALUE",
                   help="override a parameter of the configuration notebook (a Python literal, else text); "
                        "repeatable, e.g. --set ellipse_threshold=0.05; not the grid's own parameters (thesis: "
                        "environment, landmarks, miss_rate: use --environments, --landmarks, --miss-rates) "
                        "nor out")
    for key, owners in _grid_axes().items():
        axis = owners[0][1]
        if len({a.kind for _, a in owners}) > 1:
            raise TypeError(f"the studies {', '.join(s for s, _ in owners)} read the axis {key!r} as different types")
        defaults = [(s, ",".join(value_text(v) for v in a.values)) for s, a in owners]
        default = defaults[0][1] if len(defaults) == 1 else "; ".join(f"{v} ({s})" for s, v in defaults)
        p.add_argument(axis.flag, dest=f"axis_{key}", type=_list(axis.kind), default=None,
                       metavar=f"{axis.prefix.upper()},...", help=f"{axis.label}, default {default}")
    p.add_argument("--scheduler", default=None, metavar="local|tcp://HOST:PORT",
                   help=f"'local' (a Dask LocalCluster) or tcp://HOST:PORT of a Dask scheduler; default: "
                        f"${SCHEDULER_ENV} if set, else a local process pool")
    p.add_argument("--fresh", action="store_true",
                   help="start the run set afresh: move its existing files aside (to NAME.moved-<date> under "
                        "data/runs/ and reports/) instead of refusing a set with other parameters")
    p.add_argument("--allow-mixed", action="store_true",
                   help="let the aggregate analyse run files of different parameters or code versions")
    p.add_argument("--no-reports", action="store_true",
                   help="only compute the run files; skip the report notebooks and HTML")
    for name, step in _optional_reports().items():
        p.add_argument(f"--{name}", dest=f"report_{name}", action="store_true", help=step.description)
    p.add_argument("--root", default=".", metavar="DIR",
                   help="folder holding data/ and reports/ (default: the current folder)")
    p.add_argument("--notebook", default=None, metavar="PATH",
                   help="configuration notebook to execute (default: the study's; thesis: "
                        "notebooks/10_configuration.ipynb)")
    p.set_defaults(func=_cmd_sweep, parser=p,
                   interrupted="interrupted; finished configurations are kept: rerun the same command to resume")


def run_sweep(plan, **kwargs):
    """:func:`fastslam_lite.study.sweep.run_sweep`, imported when a sweep runs (it brings numba,
    papermill and nbconvert, which the other commands and ``--help`` do without)."""
    from fastslam_lite.study.sweep import run_sweep as run

    return run(plan, **kwargs)


def _cmd_sweep(args) -> int:
    from fastslam_lite.study.runsets import make_plan, move_aside

    study = get_study(args.study)
    scheduler = args.scheduler or os.environ.get(SCHEDULER_ENV) or None
    if scheduler is not None and scheduler != "local" and not re.match(r"^(tcp|tls|inproc|ucx)://", scheduler):
        raise ConfigError(f"scheduler: expected 'local' or tcp://HOST:PORT, got {scheduler!r}")
    if args.workers < 1:
        raise ConfigError(f"workers: must be >= 1, got {args.workers}")
    plan = make_plan(study, name=args.name, root=args.root, seeds=args.seeds, particles=args.particles,
                     overrides=parse_assignments(args.overrides), notebook=args.notebook,
                     grid={key: getattr(args, f"axis_{key}") for key in _grid_axes()}, fresh=args.fresh)
    if args.fresh:
        for folder in move_aside(plan):
            print(f"moved the old set aside: {folder}", flush=True)
    if plan.notebook_changes:
        print(f"fastslam-lite sweep: warning: {plan.notebook_note()}", file=sys.stderr, flush=True)
    asked = [name for name in _optional_reports() if getattr(args, f"report_{name}")]
    where = "a local process pool" if scheduler is None else (
        "a Dask LocalCluster" if scheduler == "local" else f"the Dask scheduler {scheduler}")
    shape = f"{len(plan.configurations)} configurations"
    if "seeds" in plan.settings:
        shape += f" x {plan.settings['seeds']} seeds"
    if "particles" in plan.settings:
        shape += f", {plan.settings['particles']} particles"
    print(f"sweep {plan.name}: {shape}, on {where} with {args.workers} worker(s)", flush=True)
    summary = run_sweep(plan, workers=args.workers, scheduler=scheduler, reports=not args.no_reports,
                        allow_mixed=args.allow_mixed, optional_reports=asked, command=args.command_line)
    for cid, error in summary.failed.items():
        print(f"FAILED {cid}: {error}", file=sys.stderr)
    print(summary.line(), flush=True)
    if study.front_page in summary.pages:
        print(f"reports: {summary.pages[study.front_page]}")
    if summary.index is not None:
        print(f"every page of the set: {summary.index}")
    return summary.exit_code


def _add_status(sub):
    s = sub.add_parser("status", help="list each configuration of a run set: done, missing, failed or stale",
                       description="done: its parquet file matches the set's parameters and the current code; "
                                   "missing: not run yet; failed: the last attempt failed; stale: a parquet "
                                   "file made with other parameters or another code version.")
    s.add_argument("--name", default=None, help="run set (default: every set under ROOT/data/runs)")
    s.add_argument("--root", default=".", metavar="DIR", help="folder holding data/ (default: the current folder)")
    s.set_defaults(func=_cmd_status, parser=s, interrupted="interrupted")


def _cmd_status(args) -> int:
    from fastslam_lite.study.runsets import load_plan, run_set_names, status

    root = Path(args.root).resolve()
    if args.name is not None:
        names = [args.name]
    else:
        names = run_set_names(root)
        if not names:
            print(f"no run sets under {root / 'data' / 'runs'}")
            return 0
    for name in names:
        table = status(load_plan(name, root))
        counts = table["state"].value_counts()
        print(f"{name}: {len(table)} configurations: "
              + ", ".join(f"{int(counts.get(s, 0))} {s}" for s in STATES))
        for row in table.itertuples(index=False):
            print(f"  {row.config_id:<24} {row.state:<8} {row.detail}".rstrip())
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fastslam-lite",
        description="FastSLAM 1.0 with negative landmark information: run one configuration or the study grid.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _add_run(sub)
    _add_tum(sub)
    _add_sweep(sub)
    _add_status(sub)
    return parser


def _run_command(argv) -> int:
    parser = build_parser()
    args, unknown = parser.parse_known_args(argv)
    if unknown:  # the top-level parser would show its own usage; the sub-command's is the useful one
        args.parser.error(f"unrecognized arguments: {' '.join(unknown)}")
    # The command as typed, for the provenance line of the pages a sweep writes.
    args.command_line = shlex.join(["fastslam-lite", *(sys.argv[1:] if argv is None else argv)])
    try:
        return args.func(args)
    except (ConfigError, MapFormatError) as e:
        print(f"fastslam-lite {args.command}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"fastslam-lite {args.command}: {args.interrupted}", file=sys.stderr)
        return EXIT_INTERRUPTED


def main(argv=None) -> int:
    """The ``fastslam-lite`` command; returns its exit status."""
    try:
        try:
            return _run_command(argv)
        finally:
            # Flushed here, also after --help, so that a closed pipe raises inside this handler
            # rather than as "Exception ignored" at interpreter exit.
            sys.stdout.flush()
    except BrokenPipeError:
        # Nothing more can reach the reader; point stdout at /dev/null so that the interpreter's
        # own final flush stays quiet too.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return EXIT_BROKEN_PIPE


if __name__ == "__main__":
    sys.exit(main())
