"""Sweeps on existing engines: Hydra's joblib launcher (local cores) and its Ray launcher
(a Ray cluster; here a local one the test starts and stops)."""

from __future__ import annotations

import hashlib
import os
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

ARGS = ["task=DynArmEnv1", "episodes=2", "train.learning_starts=50", "algo.batch_size=32", "eval.at_end=false",
        "progress=false", "seed=0,1"]
ENV = dict(os.environ, PYTHONHASHSEED="0", OMP_NUM_THREADS="1")
# the hash that ends the run names: the overrides other than task, algo, variant, seed, ...
REST = hashlib.sha256(b"algo.batch_size=32,episodes=2,eval.at_end=False,train.learning_starts=50").hexdigest()[:8]


def sweep(out: Path, *extra: str, env=None) -> subprocess.CompletedProcess:
    cwd = out / "cwd"
    cwd.mkdir(parents=True)
    cmd = [sys.executable, "-m", "dynarm.train", "-m", f"out_dir={out / 'runs'}", *ARGS, *extra]
    p = subprocess.run(cmd, capture_output=True, text=True, env=env or ENV, timeout=900, cwd=cwd)
    assert p.returncode == 0, p.stderr[-3000:]
    assert not any(cwd.iterdir())  # Hydra wrote nothing into the working directory
    return p


def finished_runs(out: Path) -> list[str]:
    runs = sorted(d for d in (out / "runs").iterdir() if d.name != "sweeps")
    assert all((d / "checkpoints" / "final_agent.pt").is_file() for d in runs)
    return [d.name for d in runs]


def test_joblib_launcher_runs_the_jobs_in_parallel_processes(tmp_path):
    # each job records its pid and waits for the other to start (tests/sweep_callbacks.py): jobs run
    # one after another in one process would time out there, whatever the machine's speed
    started = tmp_path / "started"
    env = dict(ENV, PYTHONPATH=os.pathsep.join(filter(None, [str(Path(__file__).parent), ENV.get("PYTHONPATH")])))
    sweep(tmp_path, "hydra/launcher=joblib", "hydra.launcher.n_jobs=2",
          "+hydra.callbacks.together._target_=sweep_callbacks.StartTogether",
          f"+hydra.callbacks.together.directory={started}", "+hydra.callbacks.together.jobs=2",
          "+hydra.callbacks.together.timeout=300", env=env)
    assert finished_runs(tmp_path) == [f"DynArmEnv1-sac-improved-s{s}-{REST}" for s in (0, 1)]
    pids = {int(f.stem) for f in started.glob("*.pid")}
    assert len(pids) == 2 and os.getpid() not in pids, pids


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def ray_cluster():
    """A one-node Ray cluster with token authentication, as Ray 2.61+ runs by default."""
    pytest.importorskip("ray")
    pytest.importorskip("hydra_plugins.hydra_ray_launcher")
    ray = shutil.which("ray") or str(Path(sys.executable).with_name("ray"))
    port = _free_port()
    temp = tempfile.mkdtemp(prefix="ray")  # short: Ray's unix sockets live below it (107-byte limit)
    env = dict(ENV, RAY_AUTH_MODE="token", RAY_AUTH_TOKEN=secrets.token_hex(16), RAY_ADDRESS=f"127.0.0.1:{port}")
    start = subprocess.run([ray, "start", "--head", f"--port={port}", "--num-cpus=2", "--include-dashboard=false",
                            "--disable-usage-stats", f"--temp-dir={temp}"],
                           capture_output=True, text=True, env=env, timeout=180)
    assert start.returncode == 0, start.stderr[-2000:]
    try:
        yield env
    finally:
        subprocess.run([ray, "stop", "--force"], capture_output=True, env=env, timeout=120)
        shutil.rmtree(temp, ignore_errors=True)


def test_ray_launcher_runs_the_sweep_on_a_ray_cluster(tmp_path, ray_cluster):
    p = sweep(tmp_path, "hydra/launcher=ray_cluster", env=ray_cluster)
    assert finished_runs(tmp_path) == [f"DynArmEnv1-sac-improved-s{s}-{REST}" for s in (0, 1)]
    assert "_run_job pid=" in p.stdout + p.stderr  # the jobs ran as Ray tasks
