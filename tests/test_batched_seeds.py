"""Seeds trained side by side in one process (``seeds=[...]``): each run is what it is alone."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from test_train import ENV, SHORT, recorded_messages

torch.set_num_threads(1)

# Updates from the 20th env step on, so that the runs' updates overlap; one seed ends its 12
# episodes before the other, which then trains on alone.
ARGS = ("episodes=12", "train.learning_starts=20", "algo.batch_size=16", "eval.at_end=false")


def command(out: Path, *args: str) -> list[str]:
    return [sys.executable, "-m", "dynarm.train", f"out_dir={out}", *SHORT, *ARGS, *args]


def train(out: Path, *args: str) -> subprocess.CompletedProcess:
    p = subprocess.run(command(out, *args), capture_output=True, text=True, env=ENV, timeout=600)
    if p.returncode != 0:
        raise AssertionError(f"{' '.join(command(out, *args))} failed ({p.returncode}):\n{p.stderr[-3000:]}")
    return p


def run_of(out: Path, seed: int) -> Path:
    (run,) = out.glob(f"DynArmEnv1-sac-improved-s{seed}-*")
    return run


def equal(a, b) -> bool:
    """Checkpoint contents equal bit for bit (tensors by torch.equal)."""
    if isinstance(a, dict):
        return set(a) == set(b) and all(equal(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(equal(x, y) for x, y in zip(a, b))
    if isinstance(a, torch.Tensor):
        return torch.equal(a, b)
    return a == b


def assert_same_run(alone: Path, batched: Path) -> None:
    """Same records, config.yaml (but the output folder), final weights and last checkpoint."""
    assert alone.name == batched.name
    ra, rb = recorded_messages(alone, "train-*.mcap"), recorded_messages(batched, "train-*.mcap")
    assert set(ra) == {"/train/step", "/train/episode", "/train/metrics", "/train/scene"}
    for topic in ra:
        assert ra[topic] == rb[topic], topic
    assert (alone / "config.yaml").read_text().replace(str(alone.parent), "OUT") == \
        (batched / "config.yaml").read_text().replace(str(batched.parent), "OUT")
    for name in ("final_agent.pt", "latest.pt"):
        a = torch.load(alone / "checkpoints" / name, weights_only=True)
        b = torch.load(batched / "checkpoints" / name, weights_only=True)
        differ = [k for k in a if k != "wall_time" and not equal(a[k], b[k])]
        assert not differ, f"{name}: {differ}"


@pytest.fixture(scope="module")
def alone(tmp_path_factory) -> Path:
    """Seeds 0 and 1, each trained alone (the ordinary single run)."""
    out = tmp_path_factory.mktemp("alone")
    for seed in (0, 1):
        train(out, f"seed={seed}")
    return out


def test_a_seed_trains_alike_alone_and_beside_another(alone, tmp_path):
    """seeds=[0,1]: each seed's run directory is the one seed=k alone writes (records, config,
    checkpoints, weights), also for the one that trains on after the other has left the group."""
    p = train(tmp_path, "seeds=[0,1]")
    steps = {k: len(recorded_messages(run_of(tmp_path, k), "train-*.mcap")["/train/step"]) for k in (0, 1)}
    assert steps[0] != steps[1], steps  # one went on alone: the group shrank
    for seed in (0, 1):
        assert_same_run(run_of(alone, seed), run_of(tmp_path, seed))
    assert p.stdout.count("trained 12 episodes") == 2


def kill_after_first_checkpoint(out: Path, *args: str) -> None:
    """Start a training and kill -9 it in the checkpoint period after seed 1's first checkpoint."""
    proc = subprocess.Popen(command(out, *args), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=ENV)
    deadline = time.time() + 300
    while not list(out.glob("*-s1-*/checkpoints/latest.pt")) and proc.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    time.sleep(0.3)
    if proc.poll() is not None:
        pytest.fail("the run finished before it could be killed; make it longer")
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()


def test_an_interrupted_group_resumes_together_or_run_by_run(alone, tmp_path):
    """kill -9 in a group of two: resumed together (each from its own checkpoint) or seed 1 by
    the ordinary resume=true of seed=1, each run ends bit for bit as it does uninterrupted alone."""
    together, one_by_one = tmp_path / "together", tmp_path / "one"
    kill_after_first_checkpoint(together, "seeds=[0,1]")
    train(together, "seeds=[0,1]", "resume=true")
    for seed in (0, 1):
        assert_same_run(run_of(alone, seed), run_of(together, seed))

    kill_after_first_checkpoint(one_by_one, "seeds=[0,1]")
    train(one_by_one, "seed=1", "resume=true")
    assert_same_run(run_of(alone, 1), run_of(one_by_one, 1))


@pytest.mark.parametrize("args, match", [
    (("seeds=[0,0]",), "seeds=[0, 0] must be a list of distinct seeds >= 0"),
    (("seeds=[]",), "must be a list of distinct seeds"),
    (("seeds=3",), "must be a list of distinct seeds"),
    (("seed=1", "seeds=[0,1]"), "give seed=k or seeds=[k, ...], not both"),
    (("seeds=[0,1]", "run_dir=x"), "run_dir names one run"),
])
def test_bad_seeds_are_refused_before_anything_is_written(tmp_path, args, match):
    p = subprocess.run(command(tmp_path / "out", *args), capture_output=True, text=True, env=ENV, timeout=300)
    assert p.returncode == 2, p.stderr
    assert p.stderr.startswith("error: ") and match in p.stderr and p.stderr.count("\n") == 1, p.stderr
    assert not (tmp_path / "out").exists() and not (Path.cwd() / "x").exists()


@pytest.mark.parametrize("algo, hp", [("sac", {}), ("sac", {"policy_frequency": 2, "critic_layer_norm": True}),
                                      ("ddpg", {}), ("ddpg", {"policy_frequency": 2, "twin_critics": False})])
def test_an_agent_updated_in_a_group_is_the_agent_updated_alone(algo, hp):
    """AgentGroup: an agent's weights, optimizer state and metrics after updates beside others
    (some of which sit some updates out) are those of the same updates alone."""
    from dynarm.algos import ReplayBuffer, make_algo
    from dynarm.algos.base import AgentGroup

    def buffer(seed: int) -> ReplayBuffer:
        g, n = torch.Generator().manual_seed(seed), 2000
        b = ReplayBuffer(n, 20, 6)
        b.add(torch.randn(n, 20, generator=g), 2 * torch.rand(n, 6, generator=g) - 1, torch.randn(n, generator=g),
              torch.randn(n, 20, generator=g), (torch.rand(n, generator=g) < 0.05).float())
        return b

    hp = {"batch_size": 32, "hidden": [64, 64], **hp}
    lone, lone_buffer, lone_gen = make_algo(algo, 20, 6, hp, "cpu", 1), buffer(1), torch.Generator().manual_seed(1)
    agents = [make_algo(algo, 20, 6, hp, "cpu", s) for s in (7, 1, 9)]
    group = AgentGroup(agents)
    buffers, gens = [buffer(s) for s in (7, 1, 9)], [torch.Generator().manual_seed(s) for s in (7, 1, 9)]
    for u in range(12):
        lone.update(lone_buffer.sample(32, lone_gen))
        group.update({i: buffers[i].sample(32, gens[i]) for i in range(3) if not (i != 1 and u % (i + 2) == 0)})
    a, b = lone.state_dict(), agents[1].state_dict()
    assert [k for k in a if not equal(a[k], b[k])] == []
    ma, mb = lone.metrics(), agents[1].metrics()
    assert all(ma[k] == mb[k] or (math.isnan(ma[k]) and math.isnan(mb[k])) for k in ma), (ma, mb)
