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
