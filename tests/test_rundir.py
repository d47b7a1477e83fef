"""Broken run directories: every entry point answers with one ``error:`` line and exit status 2,
and leaves the run's files as they were; evaluation uses the scenario definition recorded with
the run, whatever tasks/*.yaml says later."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

from dynarm import rundir

torch.set_num_threads(1)

# <task>-<algo>-<variant>-s<seed>-<sha256 of the other overrides, as Hydra's override_dirname lists them>
RUN_NAME = "DynArmEnv1-sac-improved-s0-" + hashlib.sha256(
    b"algo.batch_size=32,episodes=3,eval.trials=2,train.learning_starts=50").hexdigest()[:8]
ARGS = ["task=DynArmEnv1", "episodes=3", "train.learning_starts=50", "algo.batch_size=32", "eval.trials=2",
        "progress=false"]
ENV = dict(os.environ, PYTHONHASHSEED="0", OMP_NUM_THREADS="1")


def train_cli(out: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "dynarm.train", f"out_dir={out}", *ARGS, *args]
    return subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=600)


@pytest.fixture(scope="module")
def good_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("good")
    p = train_cli(out)
    assert p.returncode == 0, p.stderr[-3000:]
    return out / RUN_NAME


def snapshot(run: Path) -> dict[str, str]:
    return {str(p.relative_to(run)): hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(run.rglob("*"))
            if p.is_file()}


# ---------------------------------------------------------------------------- the ways to break a run
def _config(run: Path) -> dict:
    return yaml.safe_load((run / "config.yaml").read_text())


def _write_config(run: Path, c) -> None:
    (run / "config.yaml").write_text(c if isinstance(c, str) else yaml.safe_dump(c))


def _drop_seed(run: Path) -> None:
    c = _config(run)
    del c["seed"]
    _write_config(run, c)


def _seed_text(run: Path) -> None:
    _write_config(run, {**_config(run), "seed": "zero"})


def _corrupt(path: Path) -> None:  # flip bytes inside the tensor data: only the CRCs notice
    b = bytearray(path.read_bytes())
    for i in range(len(b) // 2, len(b) // 2 + 16):
        b[i] ^= 0xFF
    path.write_bytes(bytes(b))


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


BREAKS = {
    "config not yaml": lambda r: _write_config(r, "task: [DynArmEnv1\nseed: {{\n"),
    "config empty": lambda r: _write_config(r, ""),
    "config not a mapping": lambda r: _write_config(r, "- task\n- seed\n"),
    "config foreign": lambda r: _write_config(r, {"name": "webapp", "version": "2.1", "dependencies": ["flask"]}),
    "config missing key": _drop_seed,
    "config wrong type": _seed_text,
    "final_agent corrupt": lambda r: _corrupt(r / "checkpoints" / "final_agent.pt"),
    "final_agent truncated": lambda r: _truncate(r / "checkpoints" / "final_agent.pt"),
    "latest corrupt": lambda r: _corrupt(r / "checkpoints" / "latest.pt"),
    "latest truncated": lambda r: _truncate(r / "checkpoints" / "latest.pt"),
    "latest not a checkpoint": lambda r: (r / "checkpoints" / "latest.pt").write_bytes(b"not a checkpoint"),
}
# Only the trainer and the evaluator need these (the analysis tools read the config stored in
# the MCAP files, and no checkpoint); the trainer starts afresh when there is no checkpoint yet.
NEED_CONFIG = {"config missing": lambda r: (r / "config.yaml").unlink()}
NEED_AGENT = {"no agent": lambda r: [(r / "checkpoints" / n).unlink() for n in ("final_agent.pt", "latest.pt")]}


def broken_copy(good_run: Path, tmp_path: Path, how) -> Path:
    run = tmp_path / "runs" / RUN_NAME
    shutil.copytree(good_run, run)
    how(run)
    return run


def check_refused(rc: int, err: str, run: Path, before: dict) -> None:
    lines = err.strip().splitlines()
    errors = [ln for ln in lines if ln.startswith("error:")]
    assert rc == 2, err
    assert len(errors) == 1 and "Traceback" not in err, err
    assert snapshot(run) == before  # nothing written, moved or removed


# ---------------------------------------------------------------------------- each entry point
@pytest.mark.parametrize("case", [*BREAKS, *NEED_CONFIG])
def test_train_resume_refuses_a_broken_run(good_run, tmp_path, case):
    run = broken_copy(good_run, tmp_path, {**BREAKS, **NEED_CONFIG}[case])
    before = snapshot(run)
    p = train_cli(run.parent, "resume=true")
    check_refused(p.returncode, p.stderr, run, before)
    assert len(p.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("case", [*BREAKS, *NEED_CONFIG, *NEED_AGENT])
def test_evaluate_refuses_a_broken_run(good_run, tmp_path, case, capsys):
    from dynarm import evaluate

    run = broken_copy(good_run, tmp_path, {**BREAKS, **NEED_CONFIG, **NEED_AGENT}[case])
    before = snapshot(run)
    rc = evaluate.main([str(run), "--force", "--no-progress"])
    check_refused(rc, capsys.readouterr().err, run, before)


def test_evaluate_cli_refuses_a_corrupt_agent(good_run, tmp_path):
    run = broken_copy(good_run, tmp_path, BREAKS["final_agent corrupt"])
    before = snapshot(run)
    p = subprocess.run([sys.executable, "-m", "dynarm.evaluate", str(run), "--force"], capture_output=True, text=True,
                       env=ENV, timeout=300)
    check_refused(p.returncode, p.stderr, run, before)
    assert "final_agent.pt" in p.stderr and len(p.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("edit, match", [
    (lambda c: c["eval"].pop("task_config"), "eval.task_config"),
    (lambda c: c["train"].update(buffer_size="big"), "train.buffer_size"),
    (lambda c: c["task"].update(dt="fast"), "dt"),
    (lambda c: c["task"].pop("a_max"), "a_max"),
    (lambda c: c["algo"].update(gamma=7), "gamma"),
    (lambda c: c.update(device="tpu"), "device"),
])
def test_evaluate_checks_every_key_it_reads(good_run, tmp_path, capsys, edit, match):
    from dynarm import evaluate

    def how(run):
        c = _config(run)
        edit(c)
        _write_config(run, c)

    run = broken_copy(good_run, tmp_path, how)
    before = snapshot(run)
    rc = evaluate.main([str(run), "--force", "--no-progress"])
    err = capsys.readouterr().err
    check_refused(rc, err, run, before)
    assert match in err


@pytest.mark.parametrize("case", BREAKS)
def test_replay_refuses_a_broken_run(good_run, tmp_path, case, capsys):
    from dynarm.tools import replay

    run = broken_copy(good_run, tmp_path, BREAKS[case])
    before = snapshot(run)
    rc = replay.main([str(run), "-q"])
    check_refused(rc, capsys.readouterr().err, run, before)


@pytest.mark.parametrize("case", BREAKS)
def test_analyze_reports_a_broken_run(good_run, tmp_path, case, capsys):
    from dynarm.tools import analyze

    run = broken_copy(good_run, tmp_path, BREAKS[case])
    before = snapshot(run)
    rc = analyze.main([str(run), "--out", str(tmp_path / "results"), "--reps", "20", "--no-cache", "-q"])
    check_refused(rc, capsys.readouterr().err, run, before)


def test_the_good_run_passes_every_check(good_run):
    assert rundir.problems(good_run) == []
    c = rundir.load_config(good_run)
    assert c["eval"]["task_config"]["name"] == c["eval"]["task"] == "DynArmEnv2"


# ---------------------------------------------------------------------------- provenance
def test_evaluation_uses_the_scenarios_recorded_with_the_run(good_run, tmp_path, monkeypatch):
    """Editing tasks/*.yaml after training must not change an old run's evaluation."""
    from dynarm import config
    from dynarm.evaluate import evaluate_run
    from dynarm.recording import step_topic
    from dynarm.tools.load import read_mcap_file

    run = tmp_path / RUN_NAME
    shutil.copytree(good_run, run)
    first = json.loads((run / "eval" / "results.json").read_text())
    first_steps = read_mcap_file(next((run / "mcap").glob("eval-*.mcap")), ["steps"], use_cache=False)[0]

    tasks = tmp_path / "tasks"
    shutil.copytree(config.TASKS_DIR, tasks)
    env2 = yaml.safe_load((tasks / "DynArmEnv2.yaml").read_text())
    env2["eval"] = {"scenario_seed": config.load_task_config("DynArmEnv2")["eval"]["scenario_seed"] + 1}  # other scenarios
    env2["obstacles"] = {"radius": 0.05}  # another scene
    (tasks / "DynArmEnv2.yaml").write_text(yaml.safe_dump(env2))
    monkeypatch.setattr(config, "TASKS_DIR", tasks)
    c = rundir.load_config(run)
    assert rundir.eval_task_config(c) != c["eval"]["task_config"]  # the edit would matter if it were read

    again = evaluate_run(run, force=True, progress=False)
    assert again == first
    steps = read_mcap_file(next((run / "mcap").glob("eval-*.mcap")), ["steps"], use_cache=False)[0]
    assert steps.tables["steps"].equals(first_steps.tables["steps"])
    assert step_topic("eval") == "/eval/step"


def test_set_aside_never_overwrites(tmp_path):
    for k in range(2):
        f = tmp_path / "eval-00000.mcap"
        f.write_text(f"evaluation {k}")
        rundir.set_aside([f], "replaced-eval")
    kept = sorted(p.read_text() for p in tmp_path.glob("set-aside-*/eval-00000.mcap"))
    assert kept == ["evaluation 0", "evaluation 1"]
