"""The benchmarks run and print numbers; what ``bench baselines`` measures agrees with the suite's
own evaluation of the same controllers on the same scenes (results/suite/baselines/paper.json)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


def bench(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dynarm.bench", *args], capture_output=True, text=True, timeout=600,
                          cwd=ROOT)


def test_bench_baselines_agree_with_the_suites_evaluation():
    p = bench("baselines", "--trials", "3")
    assert p.returncode == 0, p.stderr[-2000:]
    rows = {m[0]: (float(m[1]), float(m[2]), float(m[3]))
            for m in re.findall(r"^(random|ik_only)\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)\s", p.stdout, re.M)}
    suite = json.loads((ROOT / "results/suite/baselines/paper.json").read_text())["controllers"]
    for name, key in (("random", "random"), ("ik_only", "ik")):
        t = suite[key]["per_trial"]
        outcome, steps = t["outcome"][:3], t["steps"][:3]
        success = 100 * outcome.count("s") / 3
        collision = 100 * outcome.count("c") / 3
        assert rows[name] == pytest.approx((success, collision, sum(steps) / 3), abs=0.06), (name, p.stdout)


def test_bench_env_prints_rates_and_their_ratio():
    p = bench("env", "--steps", "20")
    assert p.returncode == 0, p.stderr[-2000:]
    rates = dict(re.findall(r"^(DynArmEnv2|DynArmEnv2 eager|Empty-v1)\s+(\d+)$", p.stdout, re.M))
    assert set(rates) == {"DynArmEnv2", "DynArmEnv2 eager", "Empty-v1"} and all(int(v) > 0 for v in rates.values())
    assert re.search(r"ratio DynArmEnv2 / Empty-v1 = [\d.]+ compiled, [\d.]+ eager", p.stdout)


def test_bench_adam_step_times_torch_optims_and_ours():
    from dynarm.bench import adam_step_ms

    ms = adam_step_ms(1, rounds=1, calls=2)
    assert set(ms) == {"torch.optim", "dynarm"} and all(v > 0 for v in ms.values())


def test_bench_startup_prints_cold_and_warm_seconds_to_the_first_step():
    # One short training run (eager at one episode: no compile wait), cold then warm.
    p = bench("startup", "--commands", "train", "--episodes", "1")
    assert p.returncode == 0, p.stderr[-2000:]
    rows = re.findall(r"^\| train \| (cold|warm) \| ([\d.]+) \| ([\d.]+) \| ([\d.]+) \|$", p.stdout, re.M)
    assert [r[0] for r in rows] == ["cold", "warm"], p.stdout
    for _, first, total, cpu in rows:
        assert 0 < float(first) <= float(total) and float(cpu) > 0


@pytest.mark.parametrize("args", [["nosuch"], ["baselines", "--trials", "x"], [], ["startup", "--run", "nosuch"]])
def test_bench_bad_arguments_are_one_line_and_exit_2(args):
    p = bench(*args)
    assert p.returncode == 2
    assert len(p.stderr.strip().splitlines()) == 1 and p.stderr.startswith("error:"), p.stderr


@pytest.mark.skipif(torch.cuda.is_available(), reason="on a GPU machine the script runs its checks")
def test_the_gpu_check_refuses_a_machine_without_cuda_in_one_line():
    script = Path(__file__).resolve().parents[1] / "tools" / "gpu_check.sh"
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    p = subprocess.run(["bash", str(script)], capture_output=True, text=True, timeout=120, env=env)
    assert p.returncode == 2 and p.stdout == ""
    assert p.stderr.strip().count("\n") == 0 and p.stderr.startswith("error: no CUDA device")


def test_the_gpu_checks_training_command_composes():
    """The script's training run is a valid config (Hydra's --cfg job: nothing runs)."""
    text = (Path(__file__).resolve().parents[1] / "tools" / "gpu_check.sh").read_text()
    args = re.search(r"python -m dynarm\.train (.*?)out_dir=", text, re.S).group(1).replace("\\\n", " ").split()
    p = subprocess.run([sys.executable, "-m", "dynarm.train", *args, "out_dir=/tmp/unused", "--cfg", "job"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "num_envs: 256" in p.stdout and "sim_backend: physx_cuda" in p.stdout
