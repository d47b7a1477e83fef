"""Train one of the paper's variants, evaluate it, and leave a self-describing dataset.

    python -m dynarm.train task=DynArmEnv2 algo=sac variant=improved seed=0 [episodes=N]
    python -m dynarm.train -m seed=0,1,2 variant=improved,traditional     # a sweep
    python -m dynarm.train task=DynArmEnv1 seed=0 resume=true             # continue a run

Reads top to bottom: config -> run directory -> env, agent, buffer -> the loop (act,
step, store, update, record, reset) -> checkpoints -> evaluation. The guidance ``rate``
comes from the count of completed training episodes (SPEC §3); the buffer stores the
policy's own action ``a_t`` whatever was executed.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import hydra
import torch
import yaml
from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig, OmegaConf

from dynarm.config import TASKS_DIR, ConfigError, apply_overrides, available_tasks, load_task_config

VARIANTS = {  # variant -> (guidance, adaptive_reward)
    "improved": (True, True),
    "traditional": (False, False),
    "guidance_only": (True, False),
    "reward_only": (False, True),
}
CHECKPOINT_FORMAT = 1
ALGO_METRICS = ("critic_loss", "actor_loss", "alpha", "alpha_loss", "q_mean", "entropy")

# The task configs live in tasks/ (the single source); register them as Hydra's `task` group.
_cs = ConfigStore.instance()
for _name in available_tasks():
    _cs.store(group="task", name=_name, node=OmegaConf.load(TASKS_DIR / f"{_name}.yaml"))


# ---------------------------------------------------------------------------- config
def resolve_config(cfg: DictConfig) -> dict:
    """Validated plain-dict config; raises ConfigError with a one-line message."""
    try:
        c = OmegaConf.to_container(cfg, resolve=True)
    except Exception as e:  # interpolation errors and the like
        raise ConfigError(f"bad config: {e}") from None
    c.pop("hydra", None)

    def want(key, ok, what):
        if not ok(c[key]):
            raise ConfigError(f"{key}={c[key]!r} must be {what}")

    want("variant", lambda v: v in VARIANTS, "one of " + ", ".join(VARIANTS))
    want("seed", lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0, "an integer >= 0")
    want("episodes", lambda v: isinstance(v, int) and not isinstance(v, bool) and v > 0, "an integer > 0")
    want("num_envs", lambda v: isinstance(v, int) and not isinstance(v, bool) and v > 0, "an integer > 0")
    want("sim_backend", lambda v: v in ("physx_cpu", "physx_cuda"), "physx_cpu or physx_cuda")
    want("device", lambda v: v in ("auto", "cpu", "cuda"), "auto, cpu or cuda")
    want("torch_threads", lambda v: isinstance(v, int) and v > 0, "an integer > 0")
    want("resume", lambda v: isinstance(v, bool), "true or false")
    if c["sim_backend"] == "physx_cpu" and c["num_envs"] != 1:
        raise ConfigError("physx_cpu runs one env per process: use num_envs=1, or sim_backend=physx_cuda")
    if c["sim_backend"] == "physx_cuda" and not torch.cuda.is_available():
        raise ConfigError("sim_backend=physx_cuda needs a CUDA device, and torch sees none")
    if c["device"] == "auto":
        c["device"] = "cuda" if c["sim_backend"] == "physx_cuda" else "cpu"
    if c["device"] == "cuda" and not torch.cuda.is_available():
        raise ConfigError("device=cuda but torch sees no CUDA device")
    t = c["train"]
    for key, lo in (("buffer_size", 1), ("learning_starts", 0), ("checkpoint_every", 1), ("metrics_every", 1)):
        if not isinstance(t[key], int) or isinstance(t[key], bool) or t[key] < lo:
            raise ConfigError(f"train.{key}={t[key]!r} must be an integer >= {lo}")
    if not isinstance(t["updates_per_step"], (int, float)) or not 0 <= t["updates_per_step"] <= 64:
        raise ConfigError(f"train.updates_per_step={t['updates_per_step']!r} must be a number in [0, 64]")
    e = c["eval"]
    if not isinstance(e["trials"], int) or e["trials"] < 0:
        raise ConfigError(f"eval.trials={e['trials']!r} must be an integer >= 0")
    if not isinstance(e["rate"], (int, float)) or not 0 <= e["rate"] <= 1:
        raise ConfigError(f"eval.rate={e['rate']!r} must be in [0, 1]")
    if e["task"] not in available_tasks():
        raise ConfigError(f"unknown eval.task {e['task']!r}; available: {', '.join(available_tasks())}")
    # Task: check against the YAML defaults (types, shapes, ranges); the variant sets the switches.
    task = c["task"]
    base = load_task_config(task["name"])
    task = apply_overrides(base, {k: v for k, v in task.items() if k != "name"})
    task["guidance"], task["adaptive_reward"] = VARIANTS[c["variant"]]
    c["task"] = task
    # Algorithm: unknown or bad hyper-parameters are refused here; check early, build nothing.
    algo = dict(c["algo"])
    name = algo.pop("name")
    _check_algo(name, algo)
    if c["run_dir"] is None:
        c["run_dir"] = str(Path(c["out_dir"]) / f"{task['name']}-{name}-{c['variant']}-s{c['seed']}")
    return c


def _check_algo(name: str, hp: dict) -> None:
    import dataclasses

    from dynarm.algos import ALGOS

    if name not in ALGOS:
        raise ConfigError(f"unknown algo {name!r}; available: {', '.join(ALGOS)}")
    known = {f.name for f in dataclasses.fields(ALGOS[name][1])}
    for k in hp:
        if k not in known:
            raise ConfigError(f"unknown {name} hyper-parameter {k!r}; known: {', '.join(sorted(known))}")
    try:
        ALGOS[name][1](**hp)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"bad {name} hyper-parameter: {e}") from None


# Keys that may differ between an interrupted run and its resumption.
_RESUME_FREE = ("resume", "progress", "torch_threads", "run_dir", "out_dir")


def config_identity(c: dict) -> str:
    """Hash of everything that determines the run (checkpoints carry it)."""
    core = {k: v for k, v in c.items() if k not in _RESUME_FREE}
    return hashlib.sha256(json.dumps(core, sort_keys=True).encode()).hexdigest()[:16]


def _config_diff(a: dict, b: dict, prefix: str = "") -> list[str]:
    out = []
    for k in sorted(set(a) | set(b)):
        if not prefix and k in _RESUME_FREE:
            continue
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _config_diff(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append(f"{prefix}{k}: {va!r} (run) vs {vb!r} (now)")
    return out


# ---------------------------------------------------------------------------- checkpoints
def save_checkpoint(path: Path, state: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)  # atomic: a crash mid-save leaves the previous checkpoint whole


def load_checkpoint(path: Path, identity: str) -> dict:
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        raise ConfigError(f"cannot read checkpoint {path}: {type(e).__name__}: {e}") from None
    if state.get("format") != CHECKPOINT_FORMAT:
        raise ConfigError(f"checkpoint {path} has format {state.get('format')!r}, expected {CHECKPOINT_FORMAT}")
    if state.get("config_identity") != identity:
        raise ConfigError(f"checkpoint {path} is from a different config (identity {state.get('config_identity')} != {identity})")
    return state


# ---------------------------------------------------------------------------- step records
STEP_KEYS = ("q", "q_next", "action", "qdot_inv", "qdot", "ee_pos", "target_pos", "obstacle_pos", "obstacle_vel",
             "d_tar", "d_obs", "collision", "R_target", "R_avoid", "R_done", "R_energy", "R_t", "reward", "beta", "rate")


def step_records(info: dict, terminated, truncated, episode_ids: list[int], step_idx: list[int], dt: float) -> list[dict]:
    """One dict per env with the SPEC §6 step fields, as plain Python values."""
    cols = {k: info[k].detach().cpu().tolist() for k in STEP_KEYS}
    scen = info["scenario"].cpu().tolist()
    term, trunc = terminated.cpu().tolist(), truncated.cpu().tolist()
    out = []
    for i in range(len(term)):
        rec = {k: cols[k][i] for k in STEP_KEYS}
        rec.update(env=i, episode=episode_ids[i], step=step_idx[i], sim_time=(step_idx[i] + 1) * dt,
                   scenario=scen[i], terminated=bool(term[i]), truncated=bool(trunc[i]))
        out.append(rec)
    return out


def episode_summary(steps: list[dict], wall_time: float) -> dict:
    last = steps[-1]
    return dict(
        env=last["env"], episode=last["episode"], scenario=last["scenario"],
        **{"return": float(sum(s["reward"] for s in steps))}, length=len(steps),
        success=bool(last["terminated"] and not last["collision"]), collision=bool(last["collision"]),
        timeout=bool(last["truncated"] and not last["terminated"]), rate=last["rate"],
        beta_mean=sum(s["beta"] for s in steps) / len(steps), d_obs_min=min(s["d_obs"] for s in steps),
        wall_time=wall_time,
    )


# ---------------------------------------------------------------------------- training
def train(c: dict) -> Path:
    from tqdm import tqdm

    from dynarm.algos import ReplayBuffer, make_algo
    from dynarm.envs import make_env
    from dynarm.recording import RunRecorder
    from dynarm.rewards import guidance_rate

    torch.set_num_threads(c["torch_threads"])
    run_dir = Path(c["run_dir"])
    identity = config_identity(c)
    ckpt_dir, mcap_dir = run_dir / "checkpoints", run_dir / "mcap"
    ckpt_path = ckpt_dir / "latest.pt"
    state = None
    if c["resume"]:
        if not (run_dir / "config.yaml").is_file():
            raise ConfigError(f"resume=true but {run_dir} holds no run (no config.yaml)")
        old = yaml.safe_load((run_dir / "config.yaml").read_text())
        diff = _config_diff(old, c)
        if diff:
            raise ConfigError(f"{run_dir} was run with another config: " + "; ".join(diff[:4]))
        if ckpt_path.is_file():
            state = load_checkpoint(ckpt_path, identity)
    elif run_dir.exists():
        raise ConfigError(f"{run_dir} already exists; pass resume=true to continue it, or pick another seed/out_dir/run_dir")

    device = torch.device(c["device"])
    task = c["task"]
    env = make_env(task["name"], num_envs=c["num_envs"], sim_backend=c["sim_backend"], task_config=task)
    n = env.num_envs
    algo_hp = {k: v for k, v in c["algo"].items() if k != "name"}
    agent = make_algo(c["algo"]["name"], env.obs_dim, 6, algo_hp, device=device, seed=c["seed"])
    buffer = ReplayBuffer(c["train"]["buffer_size"], env.obs_dim, 6, device=device)
    gen = torch.Generator().manual_seed(c["seed"] + 12345)  # random warm-up actions, buffer sampling
    guided = task["guidance"]

    # Only now, with everything built, does the run directory appear.
    if state is None:
        if mcap_dir.exists() and any(mcap_dir.glob("train-*.mcap")):
            _set_aside(mcap_dir, "train-*.mcap", "restarted")  # resume=true with no checkpoint yet
        run_dir.mkdir(parents=True, exist_ok=True)
        ckpt_dir.mkdir(exist_ok=True)
        (run_dir / "config.yaml").write_text(yaml.safe_dump(c, sort_keys=False))
        episodes_done = global_step = updates = 0
        update_credit = 0.0
        wall_offset = 0.0
        env.reset(seed=c["seed"])
        file_index = 0
    else:
        agent.load_state_dict(state["agent"])
        buffer.load_state_dict(state["buffer"])
        gen.set_state(state["gen"])
        episodes_done, global_step, updates = state["episodes_done"], state["global_step"], state["updates"]
        update_credit, wall_offset = state["update_credit"], state["wall_time"]
        file_index = state["file_index"]
        env.reset(seed=c["seed"])
        # Files written after the checkpoint hold episodes that will be run again: keep them aside.
        later = [p for p in mcap_dir.glob("train-*.mcap") if int(p.stem.split("-")[1]) >= file_index]
        if later:
            _set_aside(mcap_dir, None, "after-checkpoint", files=later)
        env.set_rng_state(state["env_rng"])
    recorder = RunRecorder(mcap_dir, "train", c, start_index=file_index)

    def rate_now() -> float:
        return guidance_rate(episodes_done, c["episodes"]) if guided else 1.0

    env.set_rate(rate_now())
    obs, _ = env.reset(options={"env_idx": torch.arange(n, device=env.device)})
    ep_ids = list(range(episodes_done, episodes_done + n))
    next_ep_id = episodes_done + n
    ep_steps: list[list[dict]] = [[] for _ in range(n)]
    recent: list[dict] = []
    metrics_acc: dict[str, list[float]] = {}
    every = c["train"]["checkpoint_every"]
    next_checkpoint = (episodes_done // every + 1) * every
    t0 = time.perf_counter()
    t_updates = 0.0
    steps_at_start, updates_at_start = global_step, updates
    bar = tqdm(total=c["episodes"], initial=episodes_done, unit="ep", disable=not c["progress"], dynamic_ncols=True,
               desc=f"{task['name']} {c['algo']['name']} {c['variant']} s{c['seed']}")
    while episodes_done < c["episodes"]:
        # act: uniform random during warm-up, then the policy (its own seeded noise)
        if global_step < c["train"]["learning_starts"]:
            action = (2 * torch.rand(n, 6, generator=gen) - 1).to(device)
        else:
            action = agent.act(obs.to(device))
        next_obs, reward, terminated, truncated, info = env.step(action)
        global_step += n
        # next_obs is the real last observation even when the episode ends: the reset below
        # writes into a copy of it, and the buffer copies what it stores.
        buffer.add(obs.to(device), action, reward.to(device), next_obs.to(device), terminated.to(device))
        # update
        if global_step >= c["train"]["learning_starts"] and len(buffer) >= agent.cfg.batch_size:
            update_credit += c["train"]["updates_per_step"] * n
            tu = time.perf_counter()
            while update_credit >= 1.0:
                m = agent.update(buffer.sample(agent.cfg.batch_size, gen))
                for k, v in m.items():
                    metrics_acc.setdefault(k, []).append(v)
                updates += 1
                update_credit -= 1.0
            t_updates += time.perf_counter() - tu
        # record
        step_idx = [len(s) for s in ep_steps]
        for i, rec in enumerate(step_records(info, terminated, truncated, ep_ids, step_idx, env.dt)):
            ep_steps[i].append(rec)
        done = (terminated | truncated).cpu()
        obs = next_obs
        if done.any():
            idx = torch.nonzero(done).flatten()
            for i in idx.tolist():
                summ = episode_summary(ep_steps[i], wall_offset + time.perf_counter() - t0)
                recorder.write_episode(ep_steps[i], summ)
                recent = (recent + [summ])[-100:]
                ep_steps[i] = []
                ep_ids[i] = next_ep_id
                next_ep_id += 1
                episodes_done += 1
                bar.update(1)
                if episodes_done % c["train"]["metrics_every"] == 0:
                    el = time.perf_counter() - t0
                    recorder.write_metrics(dict(
                        episode=episodes_done, env_steps=global_step, updates=updates,
                        # None before the first update (and for terms an algorithm lacks: NaN -> null)
                        **{k: (sum(metrics_acc[k]) / len(metrics_acc[k]) if metrics_acc.get(k) else None)
                           for k in ALGO_METRICS},
                        updates_per_s=(updates - updates_at_start) / max(t_updates, 1e-9),
                        env_steps_per_s=(global_step - steps_at_start) / max(el - t_updates, 1e-9),
                        wall_time=wall_offset + el,
                    ))
                    metrics_acc = {}
            if c["progress"]:
                el = time.perf_counter() - t0
                bar.set_postfix_str(
                    f"steps/s {(global_step - steps_at_start) / el:.0f}  "
                    f"succ {sum(r['success'] for r in recent) / len(recent):.0%}  "
                    f"ret {sum(r['return'] for r in recent) / len(recent):.1f}  rate {rate_now():.2f}"
                )
            if episodes_done >= next_checkpoint or episodes_done >= c["episodes"]:
                next_checkpoint = (episodes_done // every + 1) * every
                file_index = recorder.rotate()
                save_checkpoint(ckpt_path, dict(
                    format=CHECKPOINT_FORMAT, config_identity=identity, agent=agent.state_dict(),
                    buffer=buffer.state_dict(), gen=gen.get_state(), env_rng=env.rng_state(),
                    episodes_done=episodes_done, global_step=global_step, updates=updates,
                    update_credit=update_credit, wall_time=wall_offset + time.perf_counter() - t0,
                    file_index=file_index,
                ))
            if episodes_done >= c["episodes"]:
                break
            env.set_rate(rate_now())
            reset_obs, _ = env.reset(options={"env_idx": idx.to(env.device)})
            obs = obs.clone()
            obs[idx] = reset_obs[idx]
    bar.close()
    recorder.close()
    el = time.perf_counter() - t0
    sps = (global_step - steps_at_start) / max(el - t_updates, 1e-9)
    ups = (updates - updates_at_start) / max(t_updates, 1e-9)
    n_recent = max(len(recent), 1)
    print(f"trained {episodes_done} episodes ({global_step} env steps, {updates} updates) in {el:.0f} s: "
          f"env {sps:.0f} steps/s, {ups:.0f} updates/s; last {len(recent)} episodes "
          f"{sum(r['success'] for r in recent) / n_recent:.0%} success -> {run_dir}")
    torch.save(agent.state_dict(), run_dir / "checkpoints" / "final_agent.pt")
    env.close()
    return run_dir


def _set_aside(mcap_dir: Path, pattern: str | None, why: str, files=None) -> None:
    """Move recorded files out of the way instead of deleting them."""
    dest = mcap_dir / f"set-aside-{why}-{time.strftime('%Y%m%d-%H%M%S')}"
    dest.mkdir(parents=True, exist_ok=True)
    for p in files if files is not None else sorted(mcap_dir.glob(pattern)):
        shutil.move(str(p), dest / p.name)
    print(f"note: moved {len(list(dest.iterdir()))} MCAP file(s) to {dest} ({why})", file=sys.stderr)


@hydra.main(version_base=None, config_path="conf", config_name="train")
def main(cfg: DictConfig) -> None:
    try:
        c = resolve_config(cfg)
        run_dir = train(c)
        if c["eval"]["at_end"] and c["eval"]["trials"] > 0:
            from dynarm.evaluate import evaluate_run

            evaluate_run(run_dir, progress=c["progress"])
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
