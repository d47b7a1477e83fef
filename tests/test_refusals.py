"""Every entry point refuses a run whose config names what training would refuse (an unknown
algorithm or task): one line, exit status 2, nothing written."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from dynarm import rundir

ROOT = Path(__file__).resolve().parents[1]
EXPORT = ROOT / "results" / "runs" / "matrix" / "DynArmEnv2-varied-sac-improved-s0-d3b3b40f"


@pytest.fixture(params=[("algo:\n  name: sac\n", "algo:\n  name: ppo\n", "algo.name='ppo'"),
                        ("task:\n  name: DynArmEnv2\n", "task:\n  name: DynArmEnv3\n", "task.name='DynArmEnv3'")],
                ids=["algorithm", "task"])
def bad_run(request, tmp_path):
    good, bad, says = request.param
    run = tmp_path / "runs" / EXPORT.name
    shutil.copytree(EXPORT, run, ignore=shutil.ignore_patterns("suite"))
    text = (run / "config.yaml").read_text()
    assert good in text
    (run / "config.yaml").write_text(text.replace(good, bad, 1))
    return run, says


def one_line_exit_2(p: subprocess.CompletedProcess, says: str) -> None:
    assert p.returncode == 2, (p.returncode, p.stderr[-1500:])
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and says in lines[0], p.stderr


def test_read_config_refuses_it(bad_run):
    run, says = bad_run
    with pytest.raises(rundir.RunDirError, match=says.replace("'", ".")):
        rundir.read_config(run)


def test_analyze_refuses_it_and_writes_nothing(bad_run, tmp_path):
    run, says = bad_run
    out = tmp_path / "analysis"
    p = subprocess.run([sys.executable, "-m", "dynarm.tools.analyze", str(run.parent), "--out", str(out), "-q"],
                       capture_output=True, text=True, timeout=300)
    one_line_exit_2(p, says)
    assert not out.exists()


def test_replay_refuses_it(bad_run):
    run, says = bad_run
    p = subprocess.run([sys.executable, "-m", "dynarm.tools.replay", str(run), "-q"], capture_output=True, text=True,
                       timeout=300)
    one_line_exit_2(p, says)
    assert not (run / "replay").exists()


def test_evaluate_refuses_it(bad_run):
    run, says = bad_run
    p = subprocess.run([sys.executable, "-m", "dynarm.evaluate", str(run), "--trials", "2", "--no-progress"],
                       capture_output=True, text=True, timeout=300)
    one_line_exit_2(p, says)
    assert (run / "eval" / "results.json").read_bytes() == (EXPORT / "eval" / "results.json").read_bytes()
    assert not (run / "mcap").exists()
