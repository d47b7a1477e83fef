"""What one step and one episode of a run are: the recorded fields (name, kind, shape, unit,
description), the step records built from the env's ``info``, and the episode summary.

The field tables are the one description of the data: the MCAP JSON schemas
(``dynarm.recording``), the loader's polars schema (``dynarm.tools.mcap_file``), ``docs/data.md``
(``dynarm.tools.datadoc``) and the algorithms' metric names are derived from them.
"""

from __future__ import annotations

from dynarm.task import rewards

# name: (kind, shape, unit, description). kind: int | float | bool | vec.
STEP_FIELDS: dict[str, tuple[str, tuple[int, ...], str, str]] = {
    "env": ("int", (), "", "index of the vectorised env that ran the episode"),
    "episode": ("int", (), "", "global training-episode id (train) or evaluation trial index (eval)"),
    "step": ("int", (), "", "0-based control step within the episode"),
    "sim_time": ("float", (), "s", "simulated time at the end of the step"),
    "scenario": ("int", (), "", "evaluation scenario id; -1 in training"),
    "q": ("vec", (6,), "rad", "joint positions before the step"),
    "q_next": ("vec", (6,), "rad", "joint positions after the step"),
    "action": ("vec", (6,), "", "policy output a_t in [-1, 1] (scaled by a_max to rad/s)"),
    "qdot_inv": ("vec", (6,), "rad/s", "damped-least-squares IK joint velocity toward the target"),
    "qdot": ("vec", (6,), "rad/s", "joint velocity executed, (q_next - q) / dt"),
    "ee_pos": ("vec", (3,), "m", "end-effector (torch tip) position after the step, world frame"),
    "target_pos": ("vec", (3,), "m", "target position, world frame"),
    "obstacle_pos": ("vec", (2, 3), "m", "centres of the two cylinders after the step"),
    "obstacle_vel": ("vec", (2, 3), "m/s", "velocities of the two cylinders"),
    "d_tar": ("float", (), "m", "distance end effector to target after the step"),
    "d_obs": ("float", (), "m", "smallest distance arm geometry to obstacle surfaces after the step"),
    "collision": ("bool", (), "", "any arm link touches an obstacle or the table (physics contacts)"),
    **{name: ("float", (), "", desc) for name, desc in rewards.RECORDED.items()},  # the reward terms and totals
    "beta": ("float", (), "", "adaptive-reward weight beta in [0, 1]"),
    "rate": ("float", (), "", "exploration-guidance rate in [0, 1] (1 = policy only)"),
    "terminated": ("bool", (), "", "episode ended by success or collision at this step"),
    "truncated": ("bool", (), "", "episode cut at the step limit at this step"),
}

EPISODE_FIELDS: dict[str, tuple[str, tuple[int, ...], str, str]] = {
    "env": ("int", (), "", "index of the vectorised env"),
    "episode": ("int", (), "", "global training-episode id (train) or evaluation trial index (eval)"),
    "scenario": ("int", (), "", "evaluation scenario id; -1 in training"),
    "return": ("float", (), "", "sum of `reward` over the episode"),
    "length": ("int", (), "steps", "number of control steps"),
    "success": ("bool", (), "", "target reached (d_tar < eta)"),
    "collision": ("bool", (), "", "episode ended by a collision"),
    "timeout": ("bool", (), "", "episode truncated at the step limit"),
    "rate": ("float", (), "", "exploration-guidance rate used in the episode"),
    "beta_mean": ("float", (), "", "mean of beta over the episode's steps"),
    "d_obs_min": ("float", (), "m", "smallest d_obs in the episode"),
    "wall_time": ("float", (), "s", "wall-clock seconds since the run started"),
}

# What an algorithm's update reports (SAC and DDPG return these keys; NaN where a term does
# not apply), recorded as the mean over a logging period.
ALGO_METRIC_FIELDS: dict[str, tuple[str, tuple[int, ...], str, str]] = {
    "critic_loss": ("float", (), "", "critic loss (mean over the logging period)"),
    "actor_loss": ("float", (), "", "actor loss"),
    "alpha": ("float", (), "", "SAC entropy temperature; null for DDPG"),
    "alpha_loss": ("float", (), "", "SAC temperature loss; null for DDPG"),
    "q_mean": ("float", (), "", "mean Q value of the sampled batch"),
    "entropy": ("float", (), "nat", "policy entropy estimate; null where it does not apply"),
}
ALGO_METRICS = tuple(ALGO_METRIC_FIELDS)

METRICS_FIELDS: dict[str, tuple[str, tuple[int, ...], str, str]] = {
    "episode": ("int", (), "", "completed training episodes at this point"),
    "env_steps": ("int", (), "steps", "environment steps so far"),
    "updates": ("int", (), "", "gradient updates so far"),
    **ALGO_METRIC_FIELDS,
    "updates_per_s": ("float", (), "1/s", "update throughput"),
    "env_steps_per_s": ("float", (), "1/s", "environment-step throughput"),
    "wall_time": ("float", (), "s", "wall-clock seconds since the run started"),
}

# Step fields the loop sets; every other step field is read from the env's info.
_LOOP_FIELDS = ("env", "episode", "step", "sim_time", "scenario", "terminated", "truncated")
INFO_FIELDS = tuple(k for k in STEP_FIELDS if k not in _LOOP_FIELDS)


def step_records(info: dict, terminated, truncated, episode_ids: list[int], step_idx: list[int], dt: float) -> list[dict]:
    """One step record per env (every STEP_FIELDS key), as plain Python values."""
    cols = {k: info[k].detach().cpu().tolist() for k in INFO_FIELDS}
    scen = info["scenario"].cpu().tolist()
    term, trunc = terminated.cpu().tolist(), truncated.cpu().tolist()
    out = []
    for i in range(len(term)):
        rec = {k: cols[k][i] for k in INFO_FIELDS}
        rec.update(env=i, episode=episode_ids[i], step=step_idx[i], sim_time=(step_idx[i] + 1) * dt,
                   scenario=scen[i], terminated=bool(term[i]), truncated=bool(trunc[i]))
        out.append(rec)
    return out


def episode_summary(steps: list[dict], wall_time: float) -> dict:
    """The EPISODE_FIELDS record of one finished episode's step records."""
    last = steps[-1]
    return dict(
        env=last["env"], episode=last["episode"], scenario=last["scenario"],
        **{"return": float(sum(s[rewards.REWARD] for s in steps))}, length=len(steps),
        success=bool(last["terminated"] and not last["collision"]), collision=bool(last["collision"]),
        timeout=bool(last["truncated"] and not last["terminated"]), rate=last["rate"],
        beta_mean=sum(s["beta"] for s in steps) / len(steps), d_obs_min=min(s["d_obs"] for s in steps),
        wall_time=wall_time,
    )
