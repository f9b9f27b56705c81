"""The command line's error classes: each gives one clear message and its exit status, no
traceback (unless --debug)."""

import argparse
import subprocess
import sys

import pytest

import vfkit
from vfkit import cli
from vfkit.cli import MAX_RUN_SECONDS, build_parser, main
from vfkit.station.session import MAX_SESSION_SECONDS


def usage_error(argv, capsys) -> str:
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize(
    "argv, message",
    [
        (["run", "--task", "plane", "--seconds", "inf"], "argument --seconds: must be a number"),
        (["run", "--task", "plane", "--seconds", "1e308"], "argument --seconds: must be a number"),
        (["run", "--task", "plane", "--seconds", "nan"], "argument --seconds"),
        (["run", "--task", "plane", "--seconds", "ten"], "expected a number of seconds, got 'ten'"),
        (["demo", "--seconds", "0"], "argument --seconds: must be a number of seconds in (0, 600]"),
        (["demo", "--seconds", "-1"], "argument --seconds"),
        (["run", "--task", "plane", "--seed", "-1"], "argument --seed: must be >= 0, got -1"),
        (["soak", "--ticks", "0"], "argument --ticks: must be >= 1"),
        (["run", "--task", "tunnel"], "argument --task: invalid choice: 'tunnel'"),
        (["run", "--task", "plane", "--deadline-misses", "x"], "expected an integer, got 'x'"),
        (["export"], "the following arguments are required: --format"),
        ([], "the following arguments are required: COMMAND"),
    ],
)
def test_bad_options_are_usage_errors_naming_the_option(argv, message, capsys):
    assert message in usage_error(argv, capsys)


def input_error(argv, capsys) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("vfkit: error: ") and "Traceback" not in err
    return err


def test_output_paths_are_checked_before_any_work(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("x")
    assert "--out: " in input_error(["demo", "--out", str(f)], capsys)
    assert "is a file; give a folder" in input_error(["demo", "--out", str(f)], capsys)
    err = input_error(["demo", "--out", str(f / "sub")], capsys)
    assert "--out: cannot create folder" in err
    missing = tmp_path / "nope" / "puma.urdf"
    err = input_error(["export", "--format", "urdf", "-o", str(missing)], capsys)
    assert f"-o/--output: folder {missing.parent} does not exist" in err
    err = input_error(["export", "--format", "urdf", "-o", str(tmp_path)], capsys)
    assert "is a folder; give a file name" in err


def test_bad_input_files_are_usage_errors(tmp_path, capsys):
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(b"# caf\xe9\n")
    assert "not UTF-8 text" in input_error(["scene", str(bad)], capsys)
    assert "cannot read scene file" in input_error(["scene", str(tmp_path / "no.toml")], capsys)
    nan = tmp_path / "nan.toml"
    nan.write_text("[controller]\nkp = [nan, 1, 1, 1, 1, 1]\n")
    assert "controller.kp.0" in input_error(["scene", str(nan)], capsys)
    err = input_error(["run", "--task", "plane", "--scene", str(nan)], capsys)
    assert "controller.kp.0" in err


def test_station_refuses_an_open_igtl_host_without_an_allow_list(tmp_path, capsys):
    err = input_error(["station", "--headless", "--igtl-host", "0.0.0.0"], capsys)
    assert "--igtl-allow" in err and "no authentication" in err
    err = input_error(
        ["station", "--headless", "--igtl-host", "0.0.0.0", "--igtl-allow", "10.0.0.300"],
        capsys,
    )
    assert "not an address or network" in err
    short = tmp_path / "token"
    short.write_text("abc\n")
    err = input_error(["station", "--token-file", str(short)], capsys)
    assert "at least 22" in err
    err = input_error(["station", "--no-token", "--host", "0.0.0.0"], capsys)
    assert "loopback only" in err
    assert "must be in [1, 64]" in usage_error(["station", "--igtl-max-clients", "99"], capsys)


def test_a_session_shorter_than_one_tick_is_refused(capsys):
    err = input_error(["run", "--task", "plane", "--seconds", "1e-9", "--json"], capsys)
    assert "seconds must be between one control period (0.001 s)" in err


def test_runtime_failures_exit_1_and_debug_shows_the_traceback(tmp_path, capsys, monkeypatch):
    def fails(*_):
        raise PermissionError(13, "Permission denied", "puma.urdf")

    monkeypatch.setattr(cli, "_write_atomic", fails)
    argv = ["export", "--format", "urdf", "-o", str(tmp_path / "puma.urdf")]
    assert main(argv) == 1
    assert capsys.readouterr().err == "vfkit: error: Permission denied puma.urdf\n"

    def bug(_):
        raise KeyError("x")

    p = build_parser()
    monkeypatch.setattr(cli, "build_parser", lambda: _with_func(p, "scene", bug))
    assert main(["scene", "f.toml"]) == 1
    err = capsys.readouterr().err
    assert "KeyError" in err and "rerun with vfkit --debug" in err and "Traceback" not in err
    with pytest.raises(KeyError):
        main(["--debug", "scene", "f.toml"])


def test_interrupt_exits_130(monkeypatch, capsys):
    def interrupted(_):
        raise KeyboardInterrupt

    p = build_parser()
    monkeypatch.setattr(cli, "build_parser", lambda: _with_func(p, "scene", interrupted))
    assert main(["scene", "f.toml"]) == 130
    assert "interrupted" in capsys.readouterr().err


def _with_func(parser: argparse.ArgumentParser, command: str, func) -> argparse.ArgumentParser:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    sub.choices[command].set_defaults(func=func)
    return parser


def test_every_option_has_help_text():
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    parsers = {"vfkit": parser, **sub.choices}
    for name, p in parsers.items():
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                continue
            assert action.help, f"{name} {action.option_strings or action.dest} has no help"


def test_version_and_python_dash_m(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"vfkit {vfkit.__version__}"
    r = subprocess.run(
        [sys.executable, "-m", "vfkit", "--version"], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0 and r.stdout.strip() == f"vfkit {vfkit.__version__}"


def test_cli_and_session_agree_on_the_longest_run():
    assert MAX_RUN_SECONDS == MAX_SESSION_SECONDS


def test_help_vfkit_is_a_map_of_the_package():
    doc = vfkit.__doc__
    for pkg in ("geometry", "fixtures", "robot", "control", "sim", "station", "scene"):
        assert f":mod:`vfkit.{pkg}`" in doc, pkg
    assert "vfkit demo" in doc and "run_task" in doc
