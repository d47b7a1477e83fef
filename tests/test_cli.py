"""The command line every entry point shares (dynarm.cli): one-line errors, exit status 2 for bad
input and 1 for anything else, --debug / DYNARM_DEBUG=1 for the traceback, Ctrl-C; and the
trainer's Hydra composition errors as one line and status 2."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from dynarm import cli
from dynarm.config import ConfigError
from dynarm.rundir import RunDirError

ENV = dict(os.environ, PYTHONHASHSEED="0", OMP_NUM_THREADS="1")
ENV.pop(cli.DEBUG_ENV, None)


@pytest.fixture(autouse=True)
def no_debug(monkeypatch):
    monkeypatch.delenv(cli.DEBUG_ENV, raising=False)


def _raise(e: BaseException):
    def main():
        raise e

    return main


def err_lines(capsys) -> list[str]:
    return capsys.readouterr().err.strip().splitlines()


def test_a_usage_error_is_one_line_and_status_2(capsys):
    @cli.entry_point()
    def main(argv=None):
        p = cli.OneLineParser(prog="x")
        p.add_argument("--n", type=int, required=True)
        sub = p.add_subparsers(dest="what")
        sub.add_parser("go").add_argument("--k", type=int)
        p.parse_args(argv)
        return 0

    assert main(["--n", "zwei"]) == cli.BAD_INPUT
    assert err_lines(capsys) == ["error: argument --n: invalid int value: 'zwei' (see --help)"]
    assert main(["--n", "1", "go", "--k", "x"]) == cli.BAD_INPUT  # a subcommand's parser too
    assert len(err_lines(capsys)) == 1
    assert main(["--n", "1", "--debug"]) == 0  # every parser knows --debug
    capsys.readouterr()
    assert main(["--help"]) == 0  # the help on stdout, status 0
    out = capsys.readouterr()
    assert out.out.startswith("usage: x") and "--debug" in out.out and out.err == ""


@pytest.mark.parametrize("error, line", [
    (ConfigError("task parameter dt=-1 out of range"), "error: task parameter dt=-1 out of range"),
    (RunDirError("runs/x is not a run directory (no config.yaml)"), "error: runs/x is not a run directory (no config.yaml)"),
    (FileNotFoundError(2, "No such file or directory", "runs/nope"), "error: runs/nope: No such file or directory"),
    (cli.BadInput("nothing to analyse:\n  no readable recordings"), "error: nothing to analyse: no readable recordings"),
])
def test_bad_input_is_one_line_and_status_2(capsys, error, line):
    assert cli.run(_raise(error), []) == cli.BAD_INPUT
    assert err_lines(capsys) == [line]


def test_an_error_type_the_caller_names_is_bad_input(capsys):
    class DamagedFile(Exception):
        pass

    assert cli.run(_raise(DamagedFile("x.mcap: truncated")), [], bad_input=(DamagedFile,)) == cli.BAD_INPUT
    assert err_lines(capsys) == ["error: x.mcap: truncated"]
    assert cli.run(_raise(DamagedFile("x.mcap: truncated")), []) == cli.FAILED  # not named: unexpected


def test_an_unexpected_error_is_one_line_and_status_1_and_debug_shows_the_traceback(capsys, monkeypatch):
    assert cli.run(_raise(ZeroDivisionError("division by zero")), []) == cli.FAILED
    lines = err_lines(capsys)
    assert lines == ["error: ZeroDivisionError: division by zero (--debug shows where)"]
    assert cli.run(_raise(ZeroDivisionError("division by zero")), ["run", "--debug"]) == cli.FAILED
    err = capsys.readouterr().err
    assert "Traceback" in err and err.strip().splitlines()[-1] == "error: ZeroDivisionError: division by zero"
    assert cli.run(_raise(ConfigError("bad")), ["--debug"]) == cli.BAD_INPUT  # bad input keeps its status
    err = capsys.readouterr().err
    assert "Traceback" in err and err.strip().splitlines()[-1] == "error: bad"
    monkeypatch.setenv(cli.DEBUG_ENV, "1")
    assert cli.run(_raise(ConfigError("bad")), []) == cli.BAD_INPUT and "Traceback" in capsys.readouterr().err
    monkeypatch.setenv(cli.DEBUG_ENV, "0")
    assert cli.run(_raise(ConfigError("bad")), []) == cli.BAD_INPUT and "Traceback" not in capsys.readouterr().err


def test_interrupt_and_exit_statuses(capsys):
    assert cli.run(_raise(KeyboardInterrupt()), []) == cli.INTERRUPTED == 130
    assert err_lines(capsys) == ["error: interrupted"]
    assert cli.run(_raise(KeyboardInterrupt()), [], on_interrupt=lambda: 0) == 0  # the entry point's own hook
    assert cli.run(lambda: None, []) == 0 and cli.run(lambda: 3, []) == 3
    assert cli.run(_raise(SystemExit(2)), []) == 2 and cli.run(_raise(SystemExit()), []) == 0
    with pytest.raises(SystemExit):
        cli.run(_raise(SystemExit("error: a message for Python to print")), [])


@pytest.mark.parametrize("override, says", [
    ("task=DynArmEnv3", "Could not find 'task/DynArmEnv3'; the choices of task: DynArmEnv1, DynArmEnv2"),
    ("algo=ppo", "Could not find 'algo/ppo'; the choices of algo: ddpg, sac"),
    ("reading=bogus", "Could not find 'reading/bogus'; the choices of reading: paper, reachable, varied"),
    ("nosuchkey=1", "Could not override 'nosuchkey'"),
    ("seed=[1", "no viable alternative at input '[1'"),
])
def test_train_refuses_a_composition_error_in_one_line(tmp_path, override, says):
    p = subprocess.run([sys.executable, "-m", "dynarm.train", f"out_dir={tmp_path}", override], capture_output=True,
                       text=True, env=ENV, timeout=120)
    assert p.returncode == cli.BAD_INPUT, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and says in lines[0], p.stderr
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_train_debug_shows_the_traceback_of_a_composition_error(tmp_path):
    p = subprocess.run([sys.executable, "-m", "dynarm.train", "--debug", f"out_dir={tmp_path}", "task=DynArmEnv3"],
                       capture_output=True, text=True, env=ENV, timeout=120)
    assert p.returncode == cli.BAD_INPUT and "Traceback" in p.stderr and "MissingConfigException" in p.stderr
    assert p.stderr.strip().splitlines()[-1].startswith("error: In 'train': Could not find 'task/DynArmEnv3'")
