"""Small synthetic runs written through the real ``dynarm.recording.RunRecorder``.

Episodes are built so that every statistic has a value a test can compute by hand:

* joints follow ``q(t) = q0 + c * t**3`` (t = k * dt after step k), so the third finite
  difference of q is exactly ``6 c dt**3`` and the jerk is ``6 c`` everywhere;
* the end effector is the forward kinematics of ``q_next`` (so replays look right) unless
  ``ee_line`` asks for a straight line of known length;
* per-step rewards are ``return / length`` so summaries and steps agree.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Callable, Sequence

import numpy as np
import torch
import yaml

from dynarm.algos import DDPGConfig
from dynarm.arm import ee_position, forward_kinematics
from dynarm.config import flatten_keys
from dynarm.readings import task_overrides
from dynarm.recording import RunRecorder

Q0 = np.array([0.3, 0.2, 0.5, 0.0, 0.4, 0.0])
OBSTACLES0 = np.array([[0.90, -0.40, 0.30], [1.05, -0.30, 0.30]])
TARGET = np.array([0.10, -0.35, 0.30])


@dataclass
class EpisodeSpec:
    length: int
    ret: float
    success: bool = False
    collision: bool = False
    scenario: int = -1
    env: int = 0
    jerk: float | Sequence[float] = 0.0  # c in q = q0 + c t^3 (rad/s^3 / 6)
    q0: Sequence[float] = field(default_factory=lambda: Q0.copy())
    ee_line: float | None = None  # if set: ee moves along +x by this many m per step, from FK(q0)
    d_obs: Sequence[float] | None = None
    rate: float = 1.0
    beta: float = 0.5
    obstacle_vel: Sequence[Sequence[float]] = ((0.05, 0.0, 0.0), (0.0, -0.05, 0.0))


def fk_ee(q: np.ndarray) -> np.ndarray:
    """End-effector position(s) for joint vector(s) q (numpy in, numpy out)."""
    qt = torch.as_tensor(np.atleast_2d(q), dtype=torch.float64)
    return ee_position(forward_kinematics(qt)).numpy()


def episode(episode_id: int, spec: EpisodeSpec, dt: float = 0.05, wall_time: float = 0.0) -> tuple[list[dict], dict]:
    """The step messages and summary of one synthetic episode."""
    T = spec.length
    c = np.broadcast_to(np.asarray(spec.jerk, dtype=float), (6,))
    k = np.arange(T + 1)
    qs = np.asarray(spec.q0, float)[None, :] + c[None, :] * (k[:, None] * dt) ** 3  # q_0..q_T
    if spec.ee_line is not None:
        p0 = fk_ee(qs[0])[0]
        ee = p0[None, :] + np.outer(k[1:], [spec.ee_line, 0.0, 0.0])
    else:
        ee = fk_ee(qs[1:])
    vel = np.asarray(spec.obstacle_vel, float)
    d_obs = np.asarray(spec.d_obs, float) if spec.d_obs is not None else 0.3 + 0.01 * np.arange(T)
    r = spec.ret / T if T else 0.0
    steps = []
    for t in range(T):
        last = t == T - 1
        d_tar = float(np.linalg.norm(ee[t] - TARGET))
        steps.append(
            {
                "env": spec.env,
                "episode": episode_id,
                "step": t,
                "sim_time": (t + 1) * dt,
                "scenario": spec.scenario,
                "q": qs[t],
                "q_next": qs[t + 1],
                "action": np.clip((qs[t + 1] - qs[t]) / dt, -1, 1),
                "qdot_inv": np.zeros(6),
                "qdot": (qs[t + 1] - qs[t]) / dt,
                "ee_pos": ee[t],
                "target_pos": TARGET,
                "obstacle_pos": OBSTACLES0 + vel * (t + 1) * dt,
                "obstacle_vel": vel,
                "d_tar": d_tar,
                "d_obs": float(d_obs[t]),
                "collision": bool(last and spec.collision),
                "R_target": r,
                "R_avoid": 0.0,
                "R_done": (30.0 if spec.success else -15.0 if spec.collision else 0.0) if last else 0.0,
                "R_energy": 0.0,
                "R_detour": 0.0,
                "R_step": -1.0,
                "R_action": 0.0,
                "R_t": r,
                "reward": r,
                "beta": spec.beta,
                "rate": spec.rate,
                "terminated": bool(last and (spec.success or spec.collision)),
                "truncated": bool(last and not (spec.success or spec.collision)),
            }
        )
    summary = {
        "env": spec.env,
        "episode": episode_id,
        "scenario": spec.scenario,
        "return": float(spec.ret),
        "length": T,
        "success": spec.success,
        "collision": spec.collision,
        "timeout": not (spec.success or spec.collision),
        "rate": spec.rate,
        "beta_mean": spec.beta,
        "d_obs_min": float(d_obs[:T].min()) if T else math.inf,
        "wall_time": wall_time,
    }
    return steps, summary


def learning_curve(n: int, *, start: float = -10.0, end: float = 10.0, tau: float = 0.2, noise: float = 0.0,
                   seed: int = 0) -> np.ndarray:
    """Returns rising from ``start`` to ``end`` with time constant ``tau * n`` episodes."""
    rng = np.random.default_rng(seed)
    i = np.arange(n)
    return start + (end - start) * (1 - np.exp(-i / max(tau * n, 1e-9))) + noise * rng.standard_normal(n)


def config(task="DynArmEnv2", algo="sac", variant="improved", seed=0, episodes=20, dt=0.05) -> dict:
    # The keys tools read (a real run's config.yaml has many more): task geometry for the
    # replay and figures, eval.task for the table, the identity of the run.
    return {
        "task": {
            "name": task, "dt": dt, "reward": {"delta": 0.1, "eta": 0.05},
            "obstacles": {"radius": 0.075, "height": 0.3, "centres": OBSTACLES0.tolist()},
            "table": {"top_z": 0.15, "thickness": 0.05, "x": [-0.7, 1.7], "y": [-1.3, 0.9], "hole_half_width": 0.3},
        },
        "algo": {"name": algo, **({"twin_critics": DDPGConfig.twin_critics} if algo == "ddpg" else {})},
        "variant": variant,
        "seed": seed,
        "episodes": episodes,
        "eval": {"task": task, "trials": 4},
    }


def set_keys(cfg: dict, overrides: dict | None) -> dict:
    """``cfg`` with each dotted key of ``overrides`` set (parents created), in place."""
    for dotted, value in (overrides or {}).items():
        node = cfg
        *parents, leaf = dotted.split(".")
        for part in parents:
            node = node.setdefault(part, {})
        node[leaf] = value
    return cfg


def write_run(
    root: Path,
    *,
    task: str = "DynArmEnv2",
    algo: str = "sac",
    variant: str = "improved",
    seed: int = 0,
    train_returns: Sequence[float] | None = None,
    train_episodes: int = 20,
    train_length: int = 5,
    eval_specs: Sequence[EpisodeSpec] | None = None,
    eval_trials: int = 4,
    rotate_every: int | None = None,
    metrics_every: int = 5,
    dt: float = 0.05,
    name: str | None = None,
    success_fn: Callable[[int], bool] | None = None,
    overrides: dict | None = None,
) -> Path:
    """Write one run directory (config.yaml + mcap/train-*.mcap + mcap/eval-*.mcap);
    ``overrides``: dotted config keys to set (e.g. ``{"reading": "reachable"}``, which sets
    the reading's task parameters too)."""
    returns = np.asarray(train_returns if train_returns is not None else learning_curve(train_episodes), float)
    n = len(returns)
    run = Path(root) / (name or f"{task}-{algo}-{variant}-s{seed}")
    (run / "mcap").mkdir(parents=True, exist_ok=False)
    cfg = config(task, algo, variant, seed, n, dt)
    if overrides and "reading" in overrides:  # the reading's task parameters, as training sets them
        cfg = set_keys(cfg, flatten_keys(task_overrides(overrides["reading"]), "task."))
    cfg = set_keys(cfg, overrides)
    (run / "config.yaml").write_text(yaml.safe_dump(cfg))
    succ = success_fn or (lambda i: returns[i] > 0)
    with RunRecorder(run / "mcap", "train", cfg) as rec:
        for i in range(n):
            rate = math.log(i + 1) / math.log(n + 1) if variant in ("improved", "guidance_only") else 1.0
            spec = EpisodeSpec(length=train_length, ret=float(returns[i]), success=bool(succ(i)),
                               env=i % 2, rate=rate, beta=0.4 + 0.2 * i / max(n - 1, 1))
            rec.write_episode(*episode(i, spec, dt, wall_time=0.1 * i))
            if metrics_every and (i + 1) % metrics_every == 0:
                rec.write_metrics({
                    "episode": i + 1, "env_steps": (i + 1) * train_length, "updates": (i + 1) * train_length,
                    "critic_loss": 1.0 / (i + 1), "actor_loss": -float(i), "alpha": 0.2 if algo == "sac" else None,
                    "alpha_loss": 0.0 if algo == "sac" else None, "q_mean": float(i),
                    "entropy": 1.0 if algo == "sac" else None, "updates_per_s": 100.0,
                    "env_steps_per_s": 500.0, "wall_time": 0.1 * i,
                })
            if rotate_every and (i + 1) % rotate_every == 0 and i + 1 < n:
                rec.rotate()
    if eval_specs is None:
        eval_specs = [EpisodeSpec(length=6 + s, ret=5.0 + s, success=s % 2 == 0, collision=s % 2 == 1, scenario=s)
                      for s in range(eval_trials)]
    if eval_specs:
        with RunRecorder(run / "mcap", "eval", cfg) as rec:
            for spec in eval_specs:
                rec.write_episode(*episode(spec.scenario, spec, dt))
    return run


def finish_eval(run: Path, trials: int) -> Path:
    """The ``eval/results.json`` that ``dynarm.evaluate`` writes after its last trial, here only the fields
    naming the run: export refuses a run whose eval MCAP has no results beside it (an evaluation cut short)."""
    (run / "eval").mkdir(exist_ok=True)
    path = run / "eval" / "results.json"
    path.write_text(json.dumps({"run": run.name, "trials": trials}))
    return path
