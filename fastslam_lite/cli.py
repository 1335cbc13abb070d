"""Command line: ``fastslam-lite run`` (one configuration), ``sweep`` (the grid), ``status`` (a run set)
and ``tum`` (trajectories for evo).

Bad input is refused before any work with exit status 2 and a message that names the parameter.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .experiment import ALL_VARIANTS, MISS_MODELS, ConfigError, ExperimentConfig
from .sweep import add_commands
from .world import MapFormatError

EXIT_USAGE = 2


def _csv_list(text):
    return tuple(v.strip() for v in text.split(",") if v.strip())


class _DefaultsHelp(argparse.ArgumentDefaultsHelpFormatter):
    """Every option's help ends with its default, except options without one (None) or required."""

    def _get_help_string(self, action):
        if action.default is None or action.required:
            return action.help
        return super()._get_help_string(action)


def _add_run(sub):
    p = sub.add_parser("run", help="run all variants of one configuration and write a parquet file",
                       description="Run every requested variant of one (environment, density, miss rate) "
                                   "with common random numbers; write one tidy parquet file.",
                       formatter_class=_DefaultsHelp)
    p.add_argument("--environment", default="5", help="study environment 1..6")
    p.add_argument("--landmarks", type=int, default=50, help="landmark density: 25, 50 or 75")
    p.add_argument("--miss-rate", type=float, default=0.25, help="miss probability p in [0, 1]")
    p.add_argument("--seed", type=int, default=0, help="first seed")
    p.add_argument("--seeds", type=int, default=1, help="number of consecutive seeds from --seed")
    p.add_argument("--particles", type=int, default=100, help="particles per run")
    # A string default goes through type=, so the help shows it as the user would type it.
    p.add_argument("--variants", type=_csv_list, default="original-nomiss,original,counter,ellipse",
                   help=f"comma-separated, from: {', '.join(ALL_VARIANTS)}")
    p.add_argument("--counter-threshold", type=float, default=1.0, help="method 1: prune when seen/missed < this")
    p.add_argument("--ellipse-factor", type=float, default=2.0, help="method 2: covariance factor per miss")
    p.add_argument("--ellipse-threshold", type=float, default=0.5, help="method 2: prune when P00*P11 > this")
    p.add_argument("--miss-model", default="per-pass", help=f"one of: {', '.join(MISS_MODELS)}")
    p.add_argument("--laps", type=int, default=3, help="laps to drive, >= 2")
    p.add_argument("--map", dest="map_path", default=None,
                   help="your own kind,x,y map CSV instead of --environment (default: none)")
    p.add_argument("--out", required=True, help="output file, ending in .parquet (required)")
    p.set_defaults(func=_cmd_run)


def _cmd_run(args) -> int:
    from .experiment import check_writable, load_world, run_configuration, write_parquet
    from .metrics import headline

    if args.seeds < 1:
        raise ConfigError(f"seeds: must be >= 1, got {args.seeds}")
    if args.seed < 0:
        raise ConfigError(f"seed: must be >= 0, got {args.seed}")
    config = ExperimentConfig(
        environment=args.environment, landmarks=args.landmarks, miss_rate=args.miss_rate,
        seeds=tuple(range(args.seed, args.seed + args.seeds)), particles=args.particles,
        variants=args.variants, counter_threshold=args.counter_threshold, ellipse_factor=args.ellipse_factor,
        ellipse_threshold=args.ellipse_threshold, miss_model=args.miss_model, laps=args.laps,
        map_path=args.map_path,
    )
    if not Path(args.out).is_dir() and Path(args.out).suffix.lower() != ".parquet":
        raise ConfigError(f"out: --out {args.out!r} must end in .parquet; run writes only parquet files "
                          "(read one with pandas.read_parquet, or export trajectories with `fastslam-lite tum`)")
    out = check_writable(args.out)
    load_world(config)  # a malformed map is refused here, before any work
    df = run_configuration(config)
    write_parquet(df, out)
    table = headline(df).pivot_table(index="seed", columns="variant", values="last_lap_error")
    table = table[[v for v in config.variants]]
    print(f"last-lap mean position error (m): environment {config.label}, {int(df['landmarks'].iloc[0])} landmarks, "
          f"p = {config.miss_rate}, N = {config.particles}; filter {df.attrs['seconds']:.2f} s")
    print(table.to_string(float_format=lambda v: f"{v:.3f}"))
    print(f"wrote {out} ({len(df)} rows)")
    return 0


def _add_tum(sub):
    p = sub.add_parser("tum", help="export one run's true and estimated trajectories in TUM format (for evo)",
                       formatter_class=_DefaultsHelp)
    p.add_argument("run", help="a run parquet file")
    p.add_argument("--variant", default="original", help="variant to export")
    p.add_argument("--seed", type=int, default=0, help="seed to export")
    p.add_argument("--estimate", default="est", help="est: highest-weight particle; mean: weighted mean")
    p.add_argument("--out-dir", default=".", help="folder for the two .tum files")
    p.set_defaults(func=_cmd_tum)


def _cmd_tum(args) -> int:
    from .experiment import read_run
    from .export import write_tum

    if not Path(args.run).is_file():
        raise ConfigError(f"run: no such file: {args.run!r}")
    try:
        df, _ = read_run(args.run)
    except (OSError, ValueError) as e:
        raise ConfigError(f"run: cannot read {args.run!r} as a run file ({e})") from None
    try:
        paths = write_tum(df, args.out_dir, args.variant, args.seed, args.estimate)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    for path in paths:
        print(f"wrote {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fastslam-lite",
        description="FastSLAM 1.0 with negative landmark information: run one configuration or the study grid.",
    )
    sub = parser.add_subparsers(dest="command", required=True)
    _add_run(sub)
    _add_tum(sub)
    add_commands(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except (ConfigError, MapFormatError) as e:
        print(f"fastslam-lite {args.command}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"fastslam-lite {args.command}: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
