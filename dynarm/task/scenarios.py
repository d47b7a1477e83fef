"""Seeded evaluation scenarios: the same 500 for every policy, machine and backend.

Scenario ``i`` is drawn from ``numpy.random.default_rng([scenario_seed, i])``: PCG64 with
a seed sequence gives the same numbers on every platform, and each scenario depends on
its own index only, so any subset can be generated alone.
"""

from __future__ import annotations

import numpy as np
import torch

from dynarm import arm
from dynarm.task.starts import TRIES, first_clear


def make_scenarios(cfg: dict, indices) -> dict[str, torch.Tensor]:
    """Scenarios ``indices`` of task config ``cfg`` as float64 CPU tensors.

    Keys: ``q0`` (K, 6) start configuration, ``target`` (K, 3), ``obstacle_pos`` (K, 2, 3)
    initial obstacle centres, ``obstacle_vel`` (K, 2, 3) constant velocities (zero when the
    task's obstacles are static).

    Each scenario draws TRIES (start perturbation, obstacle offsets) pairs; the first clear
    one is used (:func:`dynarm.task.starts.first_clear`), else the nominal start and centres.
    """
    ev = cfg["eval"]
    q_nom = np.asarray(cfg["start"]["q"])
    t_nom = np.asarray(cfg["target"]["nominal"])
    centres = np.asarray(cfg["obstacles"]["centres"])
    lo, hi = arm.Q_MIN.numpy(), arm.Q_MAX.numpy()
    q_cand, pos_cand, target, vel = [], [], [], []
    for i in np.asarray(indices, dtype=np.int64).reshape(-1):
        if i < 0:
            raise ValueError(f"scenario index must be >= 0, got {i}")
        rng = np.random.default_rng([int(ev["scenario_seed"]), int(i)])
        q_cand.append(np.clip(q_nom + rng.uniform(-1, 1, (TRIES, 6)) * ev["start_half_range"], lo, hi))
        pos = np.repeat(centres[None], TRIES, axis=0)
        pos[..., :2] += rng.uniform(-1, 1, (TRIES, 2, 2)) * ev["obstacle_offset"]
        pos_cand.append(pos)
        target.append(t_nom + rng.uniform(-1, 1, 3) * np.asarray(ev["target_half_range"]))
        heading = rng.uniform(0, 2 * np.pi, 2)
        speed = rng.uniform(*ev["speed"], 2) if cfg["dynamic_obstacles"] else np.zeros(2)
        v = np.zeros((2, 3))
        v[:, 0], v[:, 1] = speed * np.cos(heading), speed * np.sin(heading)
        vel.append(v)
    q0, pos0 = first_clear(torch.as_tensor(np.stack(q_cand)), torch.as_tensor(np.stack(pos_cand)),
                           torch.as_tensor(q_nom), torch.as_tensor(centres), cfg)
    return {"q0": q0, "target": torch.as_tensor(np.stack(target)), "obstacle_pos": pos0,
            "obstacle_vel": torch.as_tensor(np.stack(vel))}
