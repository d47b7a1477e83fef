"""dynarm.startup: the garbage collector is off while a `python -m dynarm.<command>` process imports its
modules, back on (what was imported frozen) once the command runs, and untouched in any other process."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from dynarm.startup import is_dynarm_command

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("orig_argv, argv, expected", [
    (["python", "-m", "dynarm.train", "task=DynArmEnv2"], ["-m", "task=DynArmEnv2"], True),
    (["python", "-X", "importtime", "-m", "dynarm.tools.analyze"], ["-m"], True),
    (["python", "-m", "dynarm.train"], ["/x/dynarm/train.py"], False),  # the module found: it is running
    (["python", "-m", "pytest", "-m", "dynarm.x"], ["-m", "-m", "dynarm.x"], False),  # another package's -m
    (["python", "-c", "import dynarm"], ["-c"], False),
    (["python", "script.py", "-m", "dynarm.train"], ["script.py", "-m", "dynarm.train"], False),
])
def test_a_dynarm_command_is_told_from_other_processes(orig_argv, argv, expected):
    assert is_dynarm_command(orig_argv, argv) is expected


def probe(prelude: str, body: str) -> list[str]:
    """Lines printed by a fresh Python that runs ``prelude`` (before dynarm is imported), then ``body``."""
    out = subprocess.run([sys.executable, "-c", f"import gc, sys\n{prelude}\nimport dynarm\n{body}"],
                         capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return out.stdout.split()


def test_a_command_imports_without_collections_and_runs_with_them():
    # As Python sets them while it looks up `python -m dynarm.train` (and imports the package).
    lines = probe("sys.orig_argv = ['python', '-m', 'dynarm.train']; sys.argv = ['-m']",
                  "print(gc.isenabled())\n"
                  "from dynarm import cli\n"
                  "cli.run(lambda: print(gc.isenabled(), gc.get_freeze_count() > 0))\n"
                  "frozen = gc.get_freeze_count()\n"
                  "from dynarm.task import make_env\n"
                  "env = make_env('DynArmEnv2')\n"
                  "print(gc.isenabled(), gc.get_freeze_count() > frozen + 100_000)\n"
                  "env.close()\n")
    assert lines == ["False", "True", "True", "True", "True"]


@pytest.mark.parametrize("prelude", ["", "sys.orig_argv = ['python', '-m', 'otherpkg.cmd']; sys.argv = ['-m']"])
def test_any_other_process_keeps_its_collector(prelude):
    lines = probe(prelude, "from dynarm import cli\n"
                           "from dynarm.task import make_env\n"
                           "env = make_env('DynArmEnv2')\n"
                           "cli.run(lambda: None)\n"
                           "print(gc.isenabled(), gc.get_freeze_count())\n"
                           "env.close()\n")
    assert lines == ["True", "0"]
