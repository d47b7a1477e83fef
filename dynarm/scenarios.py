"""Seeded evaluation scenarios (SPEC §5): the same 500 for every policy, machine and backend.

Scenario ``i`` is drawn from ``numpy.random.default_rng([scenario_seed, i])``: PCG64 with
a seed sequence gives the same numbers on every platform, and each scenario depends on
its own index only, so any subset can be generated alone.
"""

from __future__ import annotations

import numpy as np
import torch


def make_scenarios(cfg: dict, indices) -> dict[str, torch.Tensor]:
    """Scenarios ``indices`` of task config ``cfg`` as float64 CPU tensors.

    Keys: ``q0`` (K, 6) start configuration, ``target`` (K, 3), ``obstacle_pos`` (K, 2, 3)
    initial obstacle centres, ``obstacle_vel`` (K, 2, 3) constant velocities (zero when the
    task's obstacles are static).
    """
    ev = cfg["eval"]
    q_nom = np.asarray(cfg["start"]["q"])
    t_nom = np.asarray(cfg["target"]["nominal"])
    centres = np.asarray(cfg["obstacles"]["centres"])
    out = {"q0": [], "target": [], "obstacle_pos": [], "obstacle_vel": []}
    for i in np.asarray(indices, dtype=np.int64).reshape(-1):
        if i < 0:
            raise ValueError(f"scenario index must be >= 0, got {i}")
        rng = np.random.default_rng([int(ev["scenario_seed"]), int(i)])
        out["q0"].append(q_nom + rng.uniform(-1, 1, 6) * ev["start_half_range"])
        out["target"].append(t_nom + rng.uniform(-1, 1, 3) * np.asarray(ev["target_half_range"]))
        pos = centres.copy()
        pos[:, :2] += rng.uniform(-1, 1, (2, 2)) * ev["obstacle_offset"]
        heading = rng.uniform(0, 2 * np.pi, 2)
        speed = rng.uniform(*ev["speed"], 2) if cfg["dynamic_obstacles"] else np.zeros(2)
        vel = np.zeros((2, 3))
        vel[:, 0], vel[:, 1] = speed * np.cos(heading), speed * np.sin(heading)
        out["obstacle_pos"].append(pos)
        out["obstacle_vel"].append(vel)
    return {k: torch.as_tensor(np.stack(v)) for k, v in out.items()}
