"""Every subcommand driven with generated arguments (hypothesis over the argparse spec):
numbers at the edges of float64, huge integers, junk strings, paths that do not exist or
cannot be written. Each run ends in exit 0, 1, 2 or 130 with no traceback.

The quick test replaces each command's work by a stub (what is tested is everything
before the work: parsing, the argument checks, the size and memory checks); the slow one
runs the commands, with durations and sample counts kept short."""

import argparse
import contextlib
import io
import os
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hydrojax import cli

NUMBERS = ["0", "-1", "1", "2", "0.5", "1e-9", "1e-320", "1e308", "-1e308", "1e309", "nan",
           "inf", "-inf", "99999999999999999999", "4294967296", "1000000000", "abc", "",
           "1:2:3", "1:24:8", "6,12", "x=1", "0x10", " 3 "]
PATH_DESTS = {"out", "log", "plant", "file", "a", "b", "resume", "plot"}


def _subparsers(parser):
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            return a.choices
    return {}


def _commands():
    """``[(argv prefix, parser)]`` of every leaf command (``plant init`` etc. included)."""
    out = []
    for name, p in _subparsers(cli.build_parser()).items():
        inner = _subparsers(p)
        out += [([name, k], q) for k, q in inner.items()] if inner else [([name], p)]
    return out


COMMANDS = _commands()
FILES = None  # a folder with a valid rig.toml and poses.npz (the fixture ``files``)


@pytest.fixture(scope="module", autouse=True)
def files(tmp_path_factory):
    global FILES
    d = tmp_path_factory.mktemp("files")
    assert cli.main(["plant", "init", "--out", str(d / "rig.toml"), "--rig", "--quiet"]) == 0
    assert cli.main(["make-log", "--scenario", "poses", "--out", str(d / "poses.npz"),
                     "--duration", "1", "--quiet"]) == 0
    FILES = str(d)
    return d


def _value(draw, action, tmp):
    if action.dest in PATH_DESTS:
        ext = draw(st.sampled_from([".toml", ".npz", ".csv", ".png", ""]))
        good = {"plant": "rig.toml", "file": "rig.toml", "a": "rig.toml", "b": "rig.toml",
                "log": "poses.npz"}.get(action.dest)
        return draw(st.sampled_from([
            os.path.join(tmp, "f" + ext), os.path.join(tmp, "none", "f" + ext), tmp,
            "/dev/full", "/proc/version", "", "-"]
            + ([os.path.join(FILES, good)] * 6 if good else [])))
    if action.choices is not None and draw(st.integers(0, 4)):
        return draw(st.sampled_from(list(action.choices)))
    if action.dest in ("gains", "set"):
        return draw(st.sampled_from(["KE[0]=1e4,2e4", "rho=1:2:3", "wE=60,100", "x",
                                     "valve.Ps=13.79e6", "actuator.beta=-1", "params.valve.KQ=",
                                     "mismatch.inertia=0.8:1:2", "backhoe.phi[9]=1"]))
    return draw(st.sampled_from(NUMBERS))


@st.composite
def argvs(draw, tmp):
    prefix, parser = draw(st.sampled_from(COMMANDS))
    argv = list(prefix)
    for a in parser._actions:
        if isinstance(a, argparse._HelpAction):
            continue
        required = a.required or not a.option_strings
        if not (draw(st.integers(0, 9)) < (9 if required else 3)):
            continue
        flag = [] if not a.option_strings else [a.option_strings[-1]]
        if a.nargs == 0:
            argv += flag
            continue
        n = draw(st.integers(1, 2)) if a.nargs in ("+", "*") else 1
        argv += flag + [_value(draw, a, tmp) for _ in range(n)]
    return argv


def _run(argv):
    out, err = io.StringIO(), io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli.main(argv)  # an exception here is the traceback the test looks for
    return rc, err.getvalue(), time.perf_counter() - t0


def _check(rc, err, argv):
    assert rc in (0, 1, 2, 130), (argv, rc, err)
    assert "Traceback" not in err, (argv, err)
    if rc == 2:
        assert err.strip(), (argv, "exit 2 with nothing on stderr")


@pytest.fixture
def stubbed(monkeypatch):
    """Every command's ``run`` does nothing: what is tested is the checking before it."""
    from hydrojax.cli import app

    for command in app.COMMANDS:
        monkeypatch.setattr(command, "run", lambda args: 0)
    monkeypatch.setattr(app, "_plant", lambda args: 0)


@settings(max_examples=150, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture,
                                 HealthCheck.too_slow])
@given(data=st.data())
def test_arguments_are_checked_without_a_traceback(stubbed, tmp_path, data):
    argv = data.draw(argvs(str(tmp_path)))
    rc, err, wall = _run(argv)
    _check(rc, err, argv)
    assert wall < 5.0, (argv, wall)


def _short(argv):
    """The generated command with its work kept small: short runs, few samples."""
    fixed = {"--duration": "0.05", "--samples": "64", "--steps": "2"}
    out = []
    skip = False
    for i, a in enumerate(argv):
        if skip:
            skip = False
            continue
        if a in fixed and i + 1 < len(argv):
            out += [a, fixed[a]]
            skip = True
        else:
            out.append(a)
    if out[0] in ("simulate", "demo", "sweep", "make-log", "verify") and "--duration" not in out:
        out += ["--duration", "0.2" if out[0] == "verify" else "0.05"]
    return out


@pytest.mark.slow
@settings(max_examples=200, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture,
                                 HealthCheck.too_slow])
@given(data=st.data())
def test_commands_run_without_a_traceback(tmp_path, monkeypatch, data):
    monkeypatch.chdir(tmp_path)  # default output folders (hydrojax-demo/) land here
    argv = _short(data.draw(argvs(str(tmp_path))))
    rc, err, wall = _run(argv)
    _check(rc, err, argv)
    assert wall < 300.0, (argv, wall)
