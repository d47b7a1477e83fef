"""Training, checkpoints, resume and evaluation, through the command line users type."""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
import yaml
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

torch.set_num_threads(1)

# A short run: a few episodes, updates from the first 100 steps, a checkpoint every 3 episodes.
SHORT = ["task=DynArmEnv1", "train.learning_starts=100", "algo.batch_size=64", "train.checkpoint_every=3", "train.metrics_every=1",
         "eval.trials=3", "progress=false"]
ENV = dict(os.environ, PYTHONHASHSEED="0", OMP_NUM_THREADS="1")

# What every step record must hold (the fields of docs/data.md the paper needs).
PAPER_STEP_FIELDS = ("q", "q_next", "action", "qdot_inv", "qdot", "ee_pos", "target_pos", "obstacle_pos", "d_tar",
                    "d_obs", "collision", "R_target", "R_avoid", "R_done", "R_energy", "beta", "rate",
                    "terminated", "truncated", "reward")
PAPER_EPISODE_FIELDS = ("return", "length", "success", "collision", "timeout", "rate")


def train(out: Path, *args: str, check: bool = True, **popen) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "dynarm.train", f"out_dir={out}", *SHORT, *args]
    p = subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=600, **popen)
    if check and p.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} failed ({p.returncode}):\n{p.stderr[-3000:]}")
    return p


def read_mcap(path: Path) -> dict[str, list[dict]]:
    """Decode a whole file with the stock reader only: schema + JSON, nothing of ours."""
    out: dict[str, list[dict]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            json.loads(schema.data)  # the schema itself is valid JSON
            out.setdefault(channel.topic, []).append(json.loads(message.data))
    return out


def train_steps(run: Path) -> list[dict]:
    steps = []
    for p in sorted((run / "mcap").glob("train-*.mcap")):
        steps += read_mcap(p).get("/train/step", [])
    return steps


def run_name(base: str, other_overrides: str) -> str:
    """A run directory's name: <task>-<algo>-<variant>-s<seed>, then 8 hex digits of the sha256 of
    the command's other overrides as Hydra's override_dirname lists them (sorted, "," between)."""
    return f"{base}-{hashlib.sha256(other_overrides.encode()).hexdigest()[:8]}"


def one_run(out: Path) -> Path:
    runs = [p for p in out.iterdir() if p.is_dir()]
    assert len(runs) == 1, runs
    return runs[0]


@pytest.fixture(scope="module")
def smoke(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("smoke")
    train(out, "episodes=7", "seed=3")
    return one_run(out)


def test_smoke_run_writes_a_complete_dataset(smoke):
    assert smoke.name == run_name("DynArmEnv1-sac-improved-s3", "algo.batch_size=64,episodes=7,eval.trials=3,"
                                  "train.checkpoint_every=3,train.learning_starts=100,train.metrics_every=1")
    files = sorted((smoke / "mcap").glob("train-*.mcap"))
    assert len(files) >= 3  # rotated at the checkpoints (episodes 3, 6, 7)
    topics: dict[str, list[dict]] = {}
    for p in files:
        for k, v in read_mcap(p).items():
            topics.setdefault(k, []).extend(v)
        with open(p, "rb") as f:
            meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
        cfg = json.loads(meta["config"]["json"])
        assert cfg["task"]["name"] == "DynArmEnv1" and cfg["variant"] == "improved" and cfg["seed"] == 3
    steps, episodes, metrics = topics["/train/step"], topics["/train/episode"], topics["/train/metrics"]
    assert len(episodes) == 7 and sorted(e["episode"] for e in episodes) == list(range(7))
    assert sum(e["length"] for e in episodes) == len(steps)
    for s in steps:
        missing = [k for k in PAPER_STEP_FIELDS if k not in s]
        assert not missing, missing
        assert len(s["q"]) == 6 and len(s["obstacle_pos"]) == 2 and len(s["obstacle_pos"][0]) == 3
        # the reward is the beta blend of the logged terms (improved variant)
        r_t = s["R_target"] + s["R_avoid"] + s["R_done"]
        assert s["R_t"] == pytest.approx(r_t, abs=1e-5)
        assert s["reward"] == pytest.approx(s["beta"] * r_t + (1 - s["beta"]) * s["R_energy"], abs=1e-5)
    for e in episodes:
        assert all(k in e for k in PAPER_EPISODE_FIELDS)
        ep_steps = [s for s in steps if s["episode"] == e["episode"]]
        assert e["return"] == pytest.approx(sum(s["reward"] for s in ep_steps), abs=1e-4)
        assert ep_steps[-1]["terminated"] or ep_steps[-1]["truncated"]
    assert {"critic_loss", "actor_loss", "alpha", "q_mean", "updates_per_s", "env_steps_per_s"} <= set(metrics[-1])
    assert any(m["critic_loss"] is not None for m in metrics)  # updates did happen
    # the rate follows the completed-episode count: ln(e+1)/ln(E+1)
    import math

    for e in episodes:
        assert e["rate"] == pytest.approx(math.log(e["episode"] + 1) / math.log(8), abs=1e-6)
    res = json.loads((smoke / "eval" / "results.json").read_text())
    assert res["trials"] == 3 and 0 <= res["success_pct"] <= 100
    ev = read_mcap(next((smoke / "mcap").glob("eval-*.mcap")))
    assert len(ev["/eval/episode"]) == 3 and all(s["rate"] == 1.0 for s in ev["/eval/step"])


def test_traditional_reward_is_r_t(tmp_path):
    train(tmp_path, "episodes=2", "variant=traditional", "eval.at_end=false")
    steps = train_steps(one_run(tmp_path))
    assert steps and all(s["reward"] == pytest.approx(s["R_t"], abs=1e-6) for s in steps)
    assert all(s["rate"] == 1.0 for s in steps)
    # no guidance: the executed velocity is the policy's a * a_max (a_max = 1)
    assert all(s["qdot"] == pytest.approx(s["action"], abs=1e-5) for s in steps)


def test_existing_run_is_refused_and_untouched(smoke, tmp_path):
    before = {p: p.stat().st_mtime_ns for p in smoke.rglob("*") if p.is_file()}
    p = train(smoke.parent, "episodes=7", "seed=3", check=False)
    assert p.returncode != 0 and "already exists" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
    assert {q: q.stat().st_mtime_ns for q in smoke.rglob("*") if q.is_file()} == before


@pytest.mark.parametrize("override, match", [
    ("task=DynArmEnv9", "DynArmEnv9"),
    ("algo=ppo", "ppo"),
    ("variant=best", "variant"),
    ("seed=-1", "seed"),
    ("episodes=abc", "episodes"),
    ("no_such_key=1", "no_such_key"),
    ("task.dt=fast", "dt"),
    ("task.reward.eta=-1", "eta"),
    ("algo.gamma=2", "gamma"),
    ("num_envs=4", "num_envs"),
])
def test_bad_overrides_fail_before_anything_is_written(tmp_path, override, match):
    out = tmp_path / "out"
    p = train(out, "episodes=2", override, check=False)
    assert p.returncode == 2  # bad input, Hydra's composition errors too
    assert match in p.stderr and len(p.stderr.strip().splitlines()) == 1
    assert "Traceback" not in p.stderr
    assert not out.exists() or not any(out.iterdir())


def test_evaluation_is_deterministic(smoke):
    from dynarm.evaluate import evaluate_run

    first = json.loads((smoke / "eval" / "results.json").read_text())
    first_steps = read_mcap(next((smoke / "mcap").glob("eval-*.mcap")))["/eval/step"]
    again = evaluate_run(smoke, force=True, progress=False)  # the first evaluation is set aside, not deleted
    assert any((smoke / "mcap").glob("set-aside-replaced-eval-*/eval-*.mcap"))
    for k in ("success_pct", "avg_reward", "reward_var", "avg_steps", "step_var", "collision_pct", "timeout_pct"):
        assert again[k] == first[k], k
    steps = read_mcap(next((smoke / "mcap").glob("eval-*.mcap")))["/eval/step"]
    assert steps == first_steps


def test_evaluate_cli_errors(tmp_path):
    p = subprocess.run([sys.executable, "-m", "dynarm.evaluate", str(tmp_path)], capture_output=True, text=True,
                       env=ENV, timeout=120)
    assert p.returncode != 0 and "not a run directory" in p.stderr and "Traceback" not in p.stderr


def _strip_wall(steps_or_eps: list[dict]) -> list[dict]:
    return [{k: v for k, v in s.items() if k != "wall_time"} for s in steps_or_eps]


def test_kill_then_resume_reproduces_the_uninterrupted_run(tmp_path):
    """kill -9 mid-run: closed files read back whole, the open one is recoverable; resume=true
    then finishes the same run bit for bit (steps, episodes and final weights)."""
    args = ("episodes=12", "seed=1", "eval.at_end=false")
    ref_out, cut_out = tmp_path / "ref", tmp_path / "cut"
    train(ref_out, *args)
    ref = one_run(ref_out)

    cmd = [sys.executable, "-m", "dynarm.train", f"out_dir={cut_out}", *SHORT, *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=ENV)
    ckpt = cut_out / ref.name / "checkpoints" / "latest.pt"  # the same command: the same run name
    deadline = time.time() + 300
    while not ckpt.exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.02)
    time.sleep(0.3)  # into the next checkpoint period: some episodes written after the checkpoint
    if proc.poll() is not None:
        pytest.fail("the run finished before it could be killed; make it longer")
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    cut = one_run(cut_out)
    files = sorted((cut / "mcap").glob("train-*.mcap"))
    assert len(files) >= 2
    for p in files[:-1]:  # closed at a checkpoint: whole files with a summary
        with open(p, "rb") as f:
            assert make_reader(f).get_summary() is not None
        read_mcap(p)
    records = []
    with open(files[-1], "rb") as f:  # the open one: readable as a stream up to the kill
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                records.append(rec)
        except EndOfFile:  # no footer: the process died before closing the file
            pass
    assert any(type(r).__name__ == "Metadata" for r in records)

    started = (cut / "commit.txt").read_text().strip()
    (cut / "commit.txt").write_text("0123abc\n")  # as if it had started on another commit
    p = train(cut_out, *args, "resume=true")
    assert "started on 0123abc and goes on from episode " in p.stderr  # the code it goes on with is said ...
    assert re.search(r"trained \d+ episodes \(.*\) in \d+ s in all \(\d+ s in this process\)", p.stdout), p.stdout
    assert re.fullmatch(rf"episode \d+: {re.escape(started)}\n", (cut / "resumed.txt").read_text())  # ... and kept
    assert any((cut / "mcap").glob("set-aside-after-checkpoint-*"))  # episodes past the checkpoint kept aside
    assert _strip_wall(train_steps(cut)) == _strip_wall(train_steps(ref))
    eps = lambda run: _strip_wall(sum((read_mcap(p).get("/train/episode", [])  # noqa: E731
                                       for p in sorted((run / "mcap").glob("train-*.mcap"))), []))
    assert eps(cut) == eps(ref)
    a = torch.load(ref / "checkpoints" / "final_agent.pt", weights_only=True)
    b = torch.load(cut / "checkpoints" / "final_agent.pt", weights_only=True)
    for k in ("actor", "q", "q_target"):
        for name, t in a[k].items():
            assert torch.equal(t, b[k][name]), f"{k}.{name}"


def test_resume_refuses_another_config_and_a_foreign_checkpoint(tmp_path):
    train(tmp_path, "episodes=3", "seed=0", "eval.at_end=false")
    run = one_run(tmp_path)
    # another override is another run (directory) ...
    p = train(tmp_path, "episodes=3", "seed=0", "eval.at_end=false", "algo.gamma=0.9", "resume=true", check=False)
    assert p.returncode == 2 and "holds no run" in p.stderr
    # ... and pointed at this run explicitly, it is refused for its config
    p = train(tmp_path, "episodes=3", "seed=0", "eval.at_end=false", "algo.gamma=0.9", f"run_dir={run}", "resume=true",
              check=False)
    assert p.returncode != 0 and "another config" in p.stderr and "gamma" in p.stderr
    # a checkpoint from a different run (seed 5) dropped into this one
    other = tmp_path / "other"
    train(other, "episodes=3", "seed=5", "eval.at_end=false")
    foreign = one_run(other) / "checkpoints" / "latest.pt"
    before = (run / "checkpoints" / "latest.pt").read_bytes()
    (run / "checkpoints" / "latest.pt").write_bytes(foreign.read_bytes())
    p = train(tmp_path, "episodes=3", "seed=0", "eval.at_end=false", "resume=true", check=False)
    assert p.returncode != 0 and "different config" in p.stderr and "Traceback" not in p.stderr
    (run / "checkpoints" / "latest.pt").write_bytes(before)
    # a corrupt checkpoint: a clear error, nothing else touched
    (run / "checkpoints" / "latest.pt").write_bytes(b"not a checkpoint")
    p = train(tmp_path, "episodes=3", "seed=0", "eval.at_end=false", "resume=true", check=False)
    assert p.returncode != 0 and "cannot read checkpoint" in p.stderr


def test_multirun_makes_one_run_per_combination(tmp_path):
    out, cwd = tmp_path / "runs", tmp_path / "cwd"
    cwd.mkdir()
    cmd = [sys.executable, "-m", "dynarm.train", "-m", f"out_dir={out}", *SHORT, "episodes=2", "eval.at_end=false",
           "seed=0,1", "variant=improved,traditional"]
    p = subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=600, cwd=cwd)
    assert p.returncode == 0, p.stderr[-2000:]
    rest = ("algo.batch_size=64,episodes=2,eval.at_end=False,eval.trials=3,train.checkpoint_every=3,"
            "train.learning_starts=100,train.metrics_every=1")
    runs = sorted(d for d in out.iterdir() if d.name != "sweeps")
    assert [d.name for d in runs] == [run_name(f"DynArmEnv1-sac-{v}-s{s}", rest) for v in ("improved", "traditional")
                                      for s in (0, 1)]
    for d in runs:
        assert (d / "config.yaml").is_file() and any((d / "mcap").glob("train-*.mcap"))
    assert len(list((out / "sweeps").glob("*/multirun.yaml"))) == 1  # Hydra's record of the sweep, beside the runs
    assert not any(cwd.iterdir())  # nothing in the working directory


def test_sweep_runs_differ_by_any_override_and_a_failing_job_spares_the_others(tmp_path):
    """-m over a non-seed key: one run directory per value; a job with a bad value fails with
    its one-line error, the others finish, and the sweep exits non-zero."""
    cmd = [sys.executable, "-m", "dynarm.train", "-m", f"out_dir={tmp_path}", *SHORT, "episodes=2", "eval.at_end=false",
           "train.updates_per_step=0.5,1", "task.reward.delta=-1,0.1"]
    p = subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=600)
    assert p.returncode != 0
    assert p.stderr.count("error: task parameter reward.delta=-1.0 out of range") == 2
    runs = [d for d in tmp_path.iterdir() if d.name != "sweeps"]
    configs = [yaml.safe_load((d / "config.yaml").read_text()) for d in runs]
    assert len(runs) == 2 and all(c["task"]["reward"]["delta"] == 0.1 for c in configs)
    assert sorted(c["train"]["updates_per_step"] for c in configs) == [0.5, 1.0]
    assert all((d / "checkpoints" / "final_agent.pt").is_file() for d in runs)


def test_ddpg_trains_and_evaluates(tmp_path):
    train(tmp_path, "algo=ddpg", "episodes=4", "eval.trials=2")
    run = one_run(tmp_path)
    assert run.name.startswith("DynArmEnv1-ddpg-improved-s0-")
    metrics = sum((read_mcap(p).get("/train/metrics", []) for p in sorted((run / "mcap").glob("train-*.mcap"))), [])
    updated = [m for m in metrics if m["critic_loss"] is not None]
    assert updated and all(m["alpha"] is None for m in updated)  # DDPG has no temperature: null, not a number
    assert json.loads((run / "eval" / "results.json").read_text())["trials"] == 2

    # the critic probe reads the same run's checkpoint and buffer: its rewards are the recorded ones
    from dynarm.tools import critic_probe

    rows = critic_probe.probe(run, steps=10_000, draws=4)
    rewards = [s["reward"] for s in train_steps(run)]
    assert [r["slice"] for r in rows] == [f"first {len(rewards)}", f"last {len(rewards)}"]
    assert rows[0]["mean r"] == pytest.approx(sum(rewards) / len(rewards), rel=1e-5)
    assert all(math.isfinite(r["Q(s, mu(s))"]) for r in rows)
    assert critic_probe.main([str(run), str(tmp_path / "no-run")]) == 2  # one bad run: an error, exit 2


def test_critic_probe_reads_a_run_older_than_twin_critics(tmp_path):
    """A one-critic DDPG run recorded before algo.twin_critics existed (its config.yaml lacks the
    key, its checkpoint carries that config's identity) is probed with one critic, not today's two."""
    import torch
    import yaml

    from dynarm import rundir
    from dynarm.tools import critic_probe

    train(tmp_path, "algo=ddpg", "algo.twin_critics=false", "episodes=2", "eval.at_end=false")
    run = one_run(tmp_path)
    c = yaml.safe_load((run / "config.yaml").read_text())
    del c["algo"]["twin_critics"], c["config_version"]  # as written then: before config versions too
    (run / "config.yaml").write_text(yaml.safe_dump(c))
    ckpt = run / "checkpoints" / "latest.pt"
    state = torch.load(ckpt, weights_only=True)
    state["config_identity"] = rundir.config_identity(c)
    torch.save(state, ckpt)
    rows = critic_probe.probe(run, steps=10_000, draws=2)
    assert len(rows) == 2 and all(math.isfinite(r["Q(s, a stored)"]) for r in rows)


# ---------------------------------------------------------------------------- variants and switches
TINY = ("episodes=3", "train.learning_starts=50", "algo.batch_size=32", "eval.at_end=false")
SWITCHES = {
    "improved": (),
    "reward_only": ("variant=reward_only",),
    "guidance_only": ("variant=guidance_only",),
    "done_outside_blend": ("task.done_outside_blend=true",),
    "ee_only": ("task.ee_only=true",),
    "ik_hold": ("task.ik_orientation=hold",),
}


@pytest.fixture(scope="module")
def switch_runs(tmp_path_factory) -> dict[str, list[dict]]:
    """The training steps of one tiny run per variant / switch (same seed)."""
    out = {}
    for name, args in SWITCHES.items():
        root = tmp_path_factory.mktemp(name)
        train(root, *TINY, *args)
        out[name] = train_steps(one_run(root))
        assert out[name]
    return out


def _r_t(s: dict) -> float:
    return s["R_target"] + s["R_avoid"] + s["R_done"]


def test_reward_only_executes_the_action_and_blends_the_reward(switch_runs):
    for s in switch_runs["reward_only"]:
        assert s["rate"] == 1.0
        assert s["qdot"] == pytest.approx(s["action"], abs=1e-5)  # a * a_max, a_max = 1: no guidance
        assert s["reward"] == pytest.approx(s["beta"] * _r_t(s) + (1 - s["beta"]) * s["R_energy"], abs=1e-5)


def test_guidance_only_is_guided_and_rewarded_with_r_t(switch_runs):
    steps = switch_runs["guidance_only"]
    for s in steps:
        assert s["reward"] == pytest.approx(s["R_t"], abs=1e-6) and s["R_t"] == pytest.approx(_r_t(s), abs=1e-5)
        assert s["rate"] == pytest.approx(math.log(s["episode"] + 1) / math.log(4), abs=1e-6)
    # episode 0 runs at rate 0, far from the target (g = 1): the executed velocity is the IK's alone
    first = steps[0]
    assert first["episode"] == 0 and first["step"] == 0 and first["rate"] == 0.0
    assert first["qdot"] == pytest.approx(first["qdot_inv"], abs=1e-3)
    assert first["qdot"] != pytest.approx(first["action"], abs=1e-3)


def test_done_outside_blend_adds_r_done_after_the_blend(switch_runs):
    steps = switch_runs["done_outside_blend"]
    for s in steps:
        b = s["beta"]
        want = b * (s["R_target"] + s["R_avoid"]) + (1 - b) * s["R_energy"] + s["R_done"]
        assert s["reward"] == pytest.approx(want, abs=1e-5)
    assert any(s["R_done"] != 0 for s in steps)  # an episode ended by success or collision: the term was there


def test_ee_only_measures_d_obs_from_the_tip(switch_runs):
    from dynarm.config import load_task_config

    o = load_task_config("DynArmEnv1")["obstacles"]
    for s in switch_runs["ee_only"]:
        rel = [[p - c for p, c in zip(s["ee_pos"], centre)] for centre in s["obstacle_pos"]]
        dist = []
        for r in rel:
            dr, dz = math.hypot(r[0], r[1]) - o["radius"], abs(r[2]) - o["height"] / 2
            dist.append(math.hypot(max(dr, 0.0), max(dz, 0.0)) + min(max(dr, dz), 0.0))
        assert s["d_obs"] == pytest.approx(max(min(dist), 0.0), abs=1e-5)


def test_ik_orientation_hold_changes_only_the_ik_velocity(switch_runs):
    hold, plain = switch_runs["ik_hold"][0], switch_runs["improved"][0]
    assert hold["q"] == plain["q"] and hold["target_pos"] == plain["target_pos"]  # same start, same seed
    assert hold["qdot_inv"] != pytest.approx(plain["qdot_inv"], abs=1e-4)


def test_improved_blends_the_reward(switch_runs):
    for s in switch_runs["improved"]:
        assert s["reward"] == pytest.approx(s["beta"] * _r_t(s) + (1 - s["beta"]) * s["R_energy"], abs=1e-5)


# ---------------------------------------------------------------------------- determinism
WALL = {"wall_time", "updates_per_s", "env_steps_per_s"}  # the clock's figures differ from run to run


def recorded_messages(run: Path, files: str = "*.mcap") -> dict[str, list[dict]]:
    """The decoded messages of ``run``'s MCAP files matching ``files``, topic by topic, in file
    order, without the clock's figures."""
    out: dict[str, list[dict]] = {}
    for p in sorted((run / "mcap").glob(files)):
        for topic, msgs in read_mcap(p).items():
            out.setdefault(topic, []).extend({k: v for k, v in m.items() if k not in WALL} for m in msgs)
    return out


def test_same_seed_same_run(smoke, tmp_path):
    """The same command again: identical decoded messages (but wall-clock fields), weights and results."""
    train(tmp_path, "episodes=7", "seed=3")
    again = one_run(tmp_path)
    a, b = recorded_messages(smoke), recorded_messages(again)
    assert set(a) == {"/train/step", "/train/episode", "/train/metrics", "/train/scene", "/eval/step", "/eval/episode",
                      "/eval/scene"}
    for topic in a:
        assert a[topic] == b[topic], topic
    assert json.loads((smoke / "eval" / "results.json").read_text()) == json.loads((again / "eval" / "results.json").read_text())
    wa = torch.load(smoke / "checkpoints" / "final_agent.pt", weights_only=True)
    wb = torch.load(again / "checkpoints" / "final_agent.pt", weights_only=True)
    for k in ("actor", "q", "q_target"):
        for name, t in wa[k].items():
            assert torch.equal(t, wb[k][name]), f"{k}.{name}"


def test_export_copies_the_small_results(smoke, tmp_path, capsys):
    import polars as pl

    from dynarm.tools import export

    assert export.main([str(smoke), "--out", str(tmp_path), "--commit", "abc1234"]) == 0
    dest = tmp_path / smoke.name
    assert (dest / "config.yaml").read_text() == (smoke / "config.yaml").read_text()
    assert json.loads((dest / "eval" / "results.json").read_text()) == json.loads((smoke / "eval" / "results.json").read_text())
    episodes = pl.read_csv(dest / "train_episodes.csv")
    assert episodes["episode"].to_list() == list(range(7)) and set(export.EPISODE_COLUMNS) == set(episodes.columns)
    policy = torch.load(dest / "policy.pt", weights_only=True)
    agent = torch.load(smoke / "checkpoints" / "final_agent.pt", weights_only=True)
    assert all(torch.equal(policy["actor"][k], v) for k, v in agent["actor"].items())
    assert policy["observation"] == "paper" and policy["algo"]["name"] == "sac"
    assert (dest / "commit.txt").read_text() == "abc1234\n"
    # an existing export is refused, a run without a trained agent too
    assert export.main([str(smoke), "--out", str(tmp_path), "--commit", "abc1234"]) == 2
    unfinished = tmp_path / "unfinished"
    unfinished.mkdir()
    (unfinished / "config.yaml").write_text((smoke / "config.yaml").read_text())
    assert export.main([str(unfinished), "--out", str(tmp_path / "x"), "--commit", "abc"]) == 2
    # --force with a run whose agent file is broken: refused, and the earlier export stays whole
    broken = tmp_path / "broken" / smoke.name
    shutil.copytree(smoke, broken)
    (broken / "checkpoints" / "final_agent.pt").write_bytes(b"truncated")
    before = {p.name: p.read_bytes() for p in dest.iterdir() if p.is_file()}
    assert export.main([str(broken), "--out", str(tmp_path), "--commit", "def", "--force"]) == 2
    assert {p.name: p.read_bytes() for p in dest.iterdir() if p.is_file()} == before
    assert "error:" in capsys.readouterr().err


def test_suite_evaluation_of_a_dataset_and_of_its_export_agree(smoke, tmp_path):
    from dynarm import load_policy
    from dynarm.config import ConfigError
    from dynarm.evaluate import evaluate_run
    from dynarm.rundir import RunDirError
    from dynarm.tools import export

    data = tmp_path / "data" / smoke.name
    shutil.copytree(smoke, data)
    assert export.main([str(data), "--out", str(tmp_path / "exp"), "--commit", "abc"]) == 0
    shipped = tmp_path / "exp" / smoke.name
    a = evaluate_run(data, sets=["crossing", "paper"], trials=4, progress=False)
    b = evaluate_run(shipped, sets=["crossing", "paper"], trials=4, progress=False)
    for name in ("crossing", "paper"):
        assert a[name] == b[name]
        assert a[name]["set"]["hash"] and a[name]["trials"] == 4
        assert json.loads((shipped / "suite" / f"{name}.json").read_text()) == b[name]
    assert sorted(p.name for p in (data / "mcap" / "suite-crossing").glob("*.mcap")) == ["eval-00000.mcap"]
    assert not (shipped / "mcap").exists()  # an export records nothing
    assert "| crossing |" in (shipped / "suite" / "summary.md").read_text()
    with pytest.raises(ConfigError, match="already has suite results for crossing"):
        evaluate_run(shipped, sets=["crossing"], trials=4, progress=False)
    # the shipped policy acts as the trained agent does
    obs = torch.randn(5, 12, generator=torch.Generator().manual_seed(0))
    agent = torch.load(smoke / "checkpoints" / "final_agent.pt", weights_only=True)
    from dynarm.algos import make_algo

    c = yaml.safe_load((smoke / "config.yaml").read_text())
    full = make_algo("sac", 12, 6, {k: v for k, v in c["algo"].items() if k != "name"}, device=torch.device("cpu"), seed=0)
    full.load_state_dict(agent)
    assert torch.equal(load_policy(shipped).act(obs, deterministic=True), full.act(obs, deterministic=True))
    (tmp_path / "bad.pt").write_bytes(b"nope")
    with pytest.raises(RunDirError, match="cannot read checkpoint"):
        load_policy(tmp_path / "bad.pt")


def test_reading_reachable_names_the_run_and_sets_the_task(tmp_path):
    train(tmp_path, *TINY, "reading=reachable")
    run = one_run(tmp_path)
    assert run.name.startswith("DynArmEnv1-reachable-sac-improved-s0")
    c = yaml.safe_load((run / "config.yaml").read_text())
    assert c["reading"] == "reachable" and c["task"]["reward"]["avoid"] == "bounded"
    assert c["task"]["target"]["train_region"] == "wide"
    assert c["eval"]["task_config"]["reward"]["avoid"] == "bounded"  # the evaluation reports the run's own reward
    steps = train_steps(run)
    assert max(s["R_avoid"] for s in steps) == 0.0
    p = train(tmp_path / "bad", *TINY, "reading=nope", check=False)
    assert p.returncode != 0 and "reading" in p.stderr


def test_reading_varied_names_the_run_and_trains_on_varied_scenes(tmp_path):
    train(tmp_path, *TINY, "reading=varied")
    run = one_run(tmp_path)
    assert run.name.startswith("DynArmEnv1-varied-sac-improved-s0")
    c = yaml.safe_load((run / "config.yaml").read_text())
    t = c["task"]
    assert c["reading"] == "varied" and t["done_outside_blend"] and t["target"]["train_region"] == "wide"
    assert t["obstacles"]["train_placement"] == "between" and t["obstacles"]["between_fraction"] == 0.5
    assert c["eval"]["task_config"]["done_outside_blend"]  # the evaluation reports the run's own reward


def test_resume_auto_starts_continues_or_skips(tmp_path):
    """resume=auto: a sweep can be started again as it is, session after session."""
    args = ("episodes=3", "seed=0", "eval.trials=2", "resume=auto")
    train(tmp_path, *args)  # not begun: starts
    run = one_run(tmp_path)
    import re  # the commit it started on, for tools.export
    assert re.fullmatch(r"[0-9a-f]{40}(-dirty)?|unknown", (run / "commit.txt").read_text().strip())
    results = run / "eval" / "results.json"
    before = (results.read_bytes(), sorted(p.name for p in (run / "mcap").iterdir()))
    p = train(tmp_path, *args)  # finished and evaluated: nothing to do, nothing touched
    assert "nothing to do" in p.stdout
    assert (results.read_bytes(), sorted(p.name for p in (run / "mcap").iterdir())) == before
    results.unlink()  # trained but not evaluated (killed during the evaluation): evaluates
    p = train(tmp_path, *args)
    assert results.is_file() and "nothing to do" not in p.stdout
    # another config in that run directory is refused, as with resume=true
    p = train(tmp_path, *args, f"run_dir={run}", "algo.gamma=0.9", check=False)
    assert p.returncode == 2 and "another config" in p.stderr
    # a directory holding files but no run is not taken for one
    odd = tmp_path / "odd"
    odd.mkdir()
    (odd / "notes.txt").write_text("mine")
    p = train(tmp_path, *args, f"run_dir={odd}", check=False)
    assert p.returncode == 2 and "holds files and no run" in p.stderr and (odd / "notes.txt").read_text() == "mine"
    p = train(tmp_path, "episodes=3", "resume=maybe", check=False)
    assert p.returncode == 2 and "true, false or auto" in p.stderr


def test_an_evaluation_of_few_trials_runs_eagerly_even_for_a_compiled_run(smoke, tmp_path, monkeypatch):
    import shutil

    import yaml

    import dynarm.task
    from dynarm.evaluate import compiles, evaluate_run

    assert compiles({"compile": True}, 200) and not compiles({"compile": True}, 199)
    assert compiles({"compile": "auto"}, 2500) and not compiles({"compile": False}, 2500)
    run = tmp_path / smoke.name
    shutil.copytree(smoke, run, ignore=shutil.ignore_patterns("mcap", "eval", "suite"))
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    (run / "config.yaml").write_text(yaml.safe_dump({**cfg, "compile": True}))
    asked = []

    class Stop(Exception):
        pass

    def make_env(*args, compile, **kwargs):
        asked.append(compile)
        raise Stop

    monkeypatch.setattr(dynarm.task, "make_env", make_env)
    for trials, sets in ((3, None), (500, None), (5, ["crossing"]), (40, ["crossing", "fast", "paper", "wide", "scattered"])):
        with pytest.raises(Stop):
            evaluate_run(run, trials=trials, sets=sets, progress=False)
    assert asked == [False, True, False, True]
