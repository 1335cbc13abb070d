"""The run command: it works, and every bad input is refused before any work, naming the parameter."""

import os
import subprocess
import sys

import pandas as pd
import pytest

from fastslam_lite.cli import main

BASE = ["run", "--environment", "5", "--landmarks", "50", "--miss-rate", "0.25", "--seed", "0",
        "--particles", "8", "--laps", "2"]


def test_run_writes_a_parquet_and_prints_the_table(tmp_path, capsys):
    out = tmp_path / "r.parquet"
    assert main(BASE + ["--seeds", "2", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    df = pd.read_parquet(out)
    assert sorted(df["variant"].unique()) == ["counter", "ellipse", "original", "original-nomiss"]
    assert sorted(df["seed"].unique()) == [0, 1]
    assert "original-nomiss" in text and "last-lap mean position error" in text


def test_run_with_both_associations_and_the_references_prints_each_run_once(tmp_path, capsys):
    out = tmp_path / "r.parquet"
    args = ["run", "--environment", "1", "--landmarks", "25", "--miss-rate", "0", "--particles", "6", "--laps", "2",
            "--seeds", "2", "--variants", "original,counter", "--association", "both",
            "--references", "dead-reckoning,true-map,unchanged", "--out", str(out)]
    assert main(args) == 0
    text = capsys.readouterr().out
    lines = text.splitlines()
    seed0 = lines[next(i for i, line in enumerate(lines) if line.split() == ["seed"]) + 1].split()
    # Columns in the order of the runs: each method with known, then with unknown association, then
    # the references (dead reckoning has no association).
    assert seed0[0] == "0" and len(seed0) == 1 + 7
    df = pd.read_parquet(out)
    run = df[(df["seed"] == 0) & (df["variant"] == "counter") & (df["association"] == "unknown")]
    last_lap = run[run["lap"] == run["lap"].max()]["position_error"].mean()
    assert float(seed0[4]) == pytest.approx(last_lap, abs=5e-4)
    assert "dead-reckoning" in text and "unchanged" in text


def test_user_map_sets_the_environment_to_the_file_stem(tmp_path):
    m = tmp_path / "my_loop.csv"
    m.write_text("kind,x,y\nwaypoint,0,0\nwaypoint,30,0\nwaypoint,30,30\nwaypoint,0,30\n"
                 "landmark,15,2\nlandmark,28,15\nlandmark,15,28\nlandmark,2,15\n")
    out = tmp_path / "r.parquet"
    assert main(["run", "--map", str(m), "--particles", "5", "--laps", "2", "--out", str(out)]) == 0
    df = pd.read_parquet(out)
    assert set(df["environment"]) == {"my_loop"} and set(df["landmarks"]) == {4}


BAD = [
    (["--environment", "7"], "environment"),
    (["--landmarks", "30"], "landmarks"),
    (["--miss-rate", "1.5"], "miss_rate"),
    (["--miss-rate", "-0.1"], "miss_rate"),
    (["--miss-rate", "nan"], "miss_rate"),
    (["--counter-threshold", "0"], "counter_threshold"),
    (["--counter-threshold", "inf"], "counter_threshold"),
    (["--ellipse-factor", "-2"], "ellipse_factor"),
    (["--ellipse-factor", "0.5"], "ellipse_factor"),
    (["--ellipse-threshold", "nan"], "ellipse_threshold"),
    (["--particles", "0"], "particles"),
    (["--particles", "2000000000"], "particles"),
    (["--variants", "original,magic"], "variants"),
    (["--miss-model", "sometimes"], "miss_model"),
    (["--laps", "1"], "laps"),
    (["--seed", "-3"], "seed"),
    (["--seeds", "0"], "seeds"),
    (["--scenario", "earthquake"], "scenario"),
    (["--scenario", "vanish", "--severity", "1.5"], "severity"),
    (["--scenario", "static", "--severity", "0.3"], "severity"),
    (["--association", "maybe"], "association"),
    (["--references", "oracle"], "references"),
    (["--gate-drift", "-1"], "gate_drift"),
    (["--detection-pd", "1.5"], "detection_pd"),
    (["--existence-probability", "-0.5"], "existence_probability"),
    (["--miss-floor", "0"], "miss_floor"),
    (["--detection-model", "sigmoid"], "detection_model"),
    (["--detection-edge", "3"], "detection_edge"),
    (["--detection-model", "table"], "detection_table"),
    (["--proposal", "fastslam3"], "proposal"),
    (["--confirm-hits", "0"], "confirm_hits"),
    (["--confirm-hits", "4", "--confirm-window", "3"], "confirm_hits"),
    (["--confirm-window", "0"], "confirm_window"),
]


@pytest.mark.parametrize("extra, name", BAD)
def test_bad_input_is_refused_with_exit_2_and_no_output(tmp_path, capsys, extra, name):
    out = tmp_path / "r.parquet"
    assert main(BASE + extra + ["--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert name in err and "error" in err
    assert not out.exists() and not list(tmp_path.iterdir())


def test_malformed_map_is_refused(tmp_path, capsys):
    m = tmp_path / "bad.csv"
    m.write_text("kind,x,y\nwaypoint,0,0\nwaypoint,1,0\n")
    out = tmp_path / "r.parquet"
    assert main(["run", "--map", str(m), "--out", str(out)]) == 2
    assert "at least 3 waypoints" in capsys.readouterr().err and not out.exists()


def test_unwritable_output_folder_is_refused(tmp_path, capsys, monkeypatch):
    # CI runs as root, for whom chmod cannot make a folder unwritable; ask the permission check instead.
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: False if mode == os.W_OK else real_access(p, mode))
    assert main(BASE + ["--out", str(tmp_path / "r.parquet")]) == 2
    assert "not writable" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_output_that_cannot_be_created_is_refused(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(BASE + ["--out", str(blocker / "sub" / "r.parquet")]) == 2
    assert "out" in capsys.readouterr().err
    assert main(BASE + ["--out", str(tmp_path)]) == 2
    assert "is a directory" in capsys.readouterr().err


def test_console_script_exit_status_and_help():
    exe = os.path.join(os.path.dirname(sys.executable), "fastslam-lite")
    assert subprocess.run([exe, "--help"], capture_output=True).returncode == 0
    bad = subprocess.run([exe, *BASE, "--miss-rate", "1.5", "--out", "/tmp/never.parquet"], capture_output=True, text=True)
    assert bad.returncode == 2 and "miss_rate" in bad.stderr


def test_out_must_be_a_parquet_name(tmp_path, capsys):
    for name in ("r.csv", "r", "r.parquet.bak"):
        assert main(BASE + ["--out", str(tmp_path / "sub" / name)]) == 2
        err = capsys.readouterr().err
        assert "--out" in err and ".parquet" in err and name in err
    assert not list(tmp_path.iterdir())  # not even the folder was created
    assert main(BASE + ["--out", str(tmp_path / "R.PARQUET")]) == 0  # the suffix is case-insensitive


def test_tum_on_a_missing_file_says_so(tmp_path, capsys):
    assert main(["tum", str(tmp_path / "nope.parquet"), "--out-dir", str(tmp_path / "t")]) == 2
    err = capsys.readouterr().err
    assert "no such file" in err and "nope.parquet" in err
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("command", ["run", "tum"])
def test_every_option_help_shows_its_default(command, monkeypatch):
    from fastslam_lite.cli import build_parser

    monkeypatch.setenv("COLUMNS", "1000")  # no line wrapping (it would break "original-nomiss" at the hyphen)
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command").choices[command]
    text = " ".join(sub.format_help().split())  # unwrapped
    shown = 0
    for action in sub._actions:
        if not action.option_strings or action.dest == "help" or action.required:
            continue
        default = "none" if action.default is None else action.default
        assert f"(default: {default})" in text, action.option_strings
        shown += 1
    assert shown >= (10 if command == "run" else 4)  # the loop did look at the options
    # The shown default of --variants is what a user types, and parses to the variants run by default.
    if command == "run":
        args = parser.parse_args(["run", "--out", "x.parquet"])
        assert args.variants == ("original-nomiss", "original", "counter", "ellipse")


# --------------------------------------------------------------------------- rough edges


def test_ctrl_c_during_run_does_not_promise_a_resume(tmp_path, capsys, monkeypatch):
    from fastslam_lite import cli
    from fastslam_lite.experiment import run

    def interrupted(config):
        raise KeyboardInterrupt

    monkeypatch.setattr(run, "run_configuration", interrupted)
    assert main(BASE + ["--out", str(tmp_path / "r.parquet")]) == 130
    err = capsys.readouterr().err
    assert "fastslam-lite run: interrupted" in err and "does not resume" in err and "to resume" not in err
    assert not list(tmp_path.iterdir())
    # The sweep, which does resume, still says so.
    monkeypatch.setattr(cli, "run_sweep", lambda *a, **k: interrupted(None))
    assert main(["sweep", "--root", str(tmp_path), "--environments", "1", "--landmarks", "25",
                 "--miss-rates", "0.5"]) == 130
    assert "rerun the same command to resume" in capsys.readouterr().err


@pytest.mark.parametrize("args", [["status"], ["sweep", "--help"], ["run", "--help"]], ids=" ".join)
def test_output_into_a_closed_pipe_ends_quietly(tmp_path, args):
    """As in `fastslam-lite status | head`: the reader is gone before the command writes."""
    exe = os.path.join(os.path.dirname(sys.executable), "fastslam-lite")
    extra = ["--root", str(tmp_path)] if args == ["status"] else []
    proc = subprocess.Popen([exe, *args, *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # nobody reads: every write to stdout fails with EPIPE
    err = proc.stderr.read().decode()
    proc.stderr.close()
    # 141 as for SIGPIPE; argparse itself drops a help text it cannot write whole, and exits with 0.
    assert proc.wait(timeout=60) == (0 if "--help" in args else 141) or proc.returncode == 141, err
    assert err == ""  # no BrokenPipeError traceback, no "Exception ignored"


@pytest.mark.parametrize("command, args", [
    ("run", ["--out", "x.parquet", "--partciles", "5"]),
    ("sweep", ["--seedz", "2"]),
    ("status", ["--nmae", "thesis"]),
    ("tum", ["r.parquet", "--varaint", "ellipse"]),
])
def test_a_typo_in_a_flag_shows_the_sub_commands_usage(capsys, command, args):
    with pytest.raises(SystemExit) as exit_:
        main([command, *args])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert f"usage: fastslam-lite {command} " in err and "unrecognized arguments" in err
    assert args[-2] in err or args[-1] in err


def test_sweep_help_gives_an_example_that_changes_the_result():
    from fastslam_lite.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command").choices["sweep"]
    text = " ".join(sub.format_help().split())
    assert "--set ellipse_threshold=0.05" in text and "ellipse_threshold=0.3" not in text
    assert "not the grid's own parameters" in text and "--miss-rates" in text


def test_the_command_lines_states_are_the_run_sets():
    # cli keeps its own copy so that --help imports no run-set machinery; they must agree.
    from fastslam_lite import cli
    from fastslam_lite.study import runsets

    assert cli.STATES == runsets.STATES
