"""The env's reward recomputed from its state by formulas written out here, independently of
dynarm.task.rewards: each step's tip, target, cylinder centres and executed joint step give
d_tar, d_obs, every reward term, beta and the reward the learner gets, for each reward reading.

The formulas are the paper's (eqs. 7-14) as the docs read them; beta is written as the logistic
1 / (1 + exp(-2 k_o (d - d_b))), which equals (tanh(k_o (d - d_b)) + 1) / 2, so a change of its
steepness or form in the code shows here.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dynarm import arm, baselines
from dynarm.task import make_env

torch.set_num_threads(1)


def _d_obs_sampled(q: np.ndarray, centres: np.ndarray, radius: float, height: float) -> float:
    """Smallest surface distance of the arm's capsules to the upright cylinders, by dense sampling
    of each capsule's axis (an upper bound on the exact one, within ~1e-4 m at 801 samples)."""
    seg = arm.capsule_segments(arm.forward_kinematics(torch.as_tensor(q, dtype=torch.float64)[None]))[0].numpy()
    t = np.linspace(0.0, 1.0, 801)[None, :, None]
    pts = seg[:, None, 0] + t * (seg[:, None, 1] - seg[:, None, 0])  # (C, S, 3)
    best = np.inf
    for c in centres:
        rel = pts - c
        dr = np.hypot(rel[..., 0], rel[..., 1]) - radius
        dz = np.abs(rel[..., 2]) - height / 2
        outside = np.hypot(np.maximum(dr, 0), np.maximum(dz, 0))
        sdf = np.where((dr > 0) | (dz > 0), outside, np.maximum(dr, dz))
        best = min(best, float((sdf - arm.CAPSULE_RADII.numpy()[:, None]).min()))
    return max(best, 0.0)


def _expected(info: dict, d_tar_prev: float, tip_prev: np.ndarray, cfg: dict) -> dict[str, float]:
    rw = cfg["reward"]
    tip, target = info["ee_pos"][0].double().numpy(), info["target_pos"][0].double().numpy()
    d_tar = float(np.linalg.norm(tip - target))
    d_obs = _d_obs_sampled(info["q_next"][0].double().numpy(), info["obstacle_pos"][0].double().numpy(),
                           cfg["obstacles"]["radius"], cfg["obstacles"]["height"])
    success, collision = bool(info["success"][0]), bool(info["collision"][0])
    qdot = info["qdot"][0].double().numpy()  # the executed joint step (the PD drive then tracks it)
    r_target = (d_tar_prev - d_tar) * (rw["delta"] / d_tar if d_tar <= rw["delta"] else 1.0)
    if rw["avoid"] == "paper":
        r_avoid = -((1.0 + d_obs) ** -rw["rho"])
    else:
        floor = (1.0 + rw["d_b"]) ** -rw["rho"]
        r_avoid = -max(0.0, ((1.0 + d_obs) ** -rw["rho"] - floor) / (1.0 - floor))
    r_done = rw["collision_penalty"] if collision else rw["success_bonus"] if success else 0.0
    r_energy = -float(np.sum(np.tanh(qdot**2)))
    # the tip's path this step beyond its progress toward the target
    r_detour = -(float(np.linalg.norm(tip - tip_prev)) - (d_tar_prev - d_tar))
    beta = 1.0 / (1.0 + np.exp(-2.0 * rw["k_o"] * (d_obs - rw["d_b"])))
    if not cfg["adaptive_reward"]:
        reward = r_target + r_avoid + r_done
    elif cfg["done_outside_blend"]:
        reward = beta * (r_target + r_avoid) + (1 - beta) * r_energy + r_done
    else:
        reward = beta * (r_target + r_avoid + r_done) + (1 - beta) * r_energy
    r_action = -float(np.mean(info["action"][0].double().numpy() ** 2))  # the policy's action, as it chose it
    reward += rw["detour"] * r_detour - rw["step_cost"] + rw["action_cost"] * r_action  # R_step is -1 a step
    return {"d_tar": d_tar, "d_obs": d_obs, "R_target": r_target, "R_avoid": r_avoid, "R_done": r_done,
            "R_energy": r_energy, "R_detour": r_detour, "R_step": -1.0, "R_action": r_action,
            "R_t": r_target + r_avoid + r_done, "beta": beta, "reward": reward}


READINGS = {
    "improved": {},
    "traditional": {"guidance": False, "adaptive_reward": False},
    "R_done outside the blend": {"done_outside_blend": True},
    "bounded R_avoid": {"reward.avoid": "bounded"},
    "detour paid": {"reward.detour": 4.0},
    "step cost, bounded": {"reward.step_cost": 0.3, "reward.avoid": "bounded"},
    "action cost": {"reward.action_cost": 2.0},
}


@pytest.mark.parametrize("reading", list(READINGS))
def test_reward_terms_recomputed_from_the_state(reading):
    env = make_env("DynArmEnv2", **READINGS[reading])
    cfg = env.cfg
    g = torch.Generator().manual_seed(5)
    seen = {"success": 0, "collision": 0, "near": 0}
    ik = baselines.make_controller("ik", env)
    try:
        for k in range(8):
            _, info = env.reset(options={"scenario": torch.tensor([k])})
            # IK alone reaches or hits; random actions spend energy
            env.set_rate(1.0)
            d_prev, tip_prev = float(info["d_tar"][0]), info["ee_pos"][0].double().numpy()
            for _ in range(100):
                a = ik(env) if k % 2 == 0 else 2 * torch.rand(6, generator=g) - 1
                _, reward, term, trunc, info = env.step(a)
                want = _expected(info, d_prev, tip_prev, cfg)
                for key in ("d_tar", "R_target", "R_done", "R_energy", "R_detour", "R_step", "R_action"):
                    assert float(info[key][0]) == pytest.approx(want[key], abs=2e-5), key
                # d_obs and what depends on it: the sampled distance is within 1e-4 m of the exact one
                for key, tol in (("d_obs", 2e-4), ("R_avoid", 4e-4), ("beta", 2e-3), ("R_t", 5e-4), ("reward", 5e-3)):
                    assert float(info[key][0]) == pytest.approx(want[key], abs=tol), key
                assert float(reward[0]) == float(info["reward"][0])
                seen["near"] += want["d_obs"] < cfg["reward"]["d_b"]
                d_prev, tip_prev = float(info["d_tar"][0]), info["ee_pos"][0].double().numpy()
                if term.any() or trunc.any():
                    seen["success"] += bool(info["success"][0])
                    seen["collision"] += bool(info["collision"][0])
                    break
    finally:
        env.close()
    # the episodes went through every case the formulas distinguish
    assert seen["success"] > 0 and seen["collision"] > 0 and seen["near"] > 0, seen
