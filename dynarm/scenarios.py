"""Seeded evaluation scenarios (SPEC §5): the same 500 for every policy, machine and backend.

Scenario ``i`` is drawn from ``numpy.random.default_rng([scenario_seed, i])``: PCG64 with
a seed sequence gives the same numbers on every platform, and each scenario depends on
its own index only, so any subset can be generated alone.
"""

from __future__ import annotations

import numpy as np
import torch

from dynarm import arm, geometry

TRIES = 16  # (start, obstacle placement) candidates per scenario; the first clear one is used


def make_scenarios(cfg: dict, indices) -> dict[str, torch.Tensor]:
    """Scenarios ``indices`` of task config ``cfg`` as float64 CPU tensors.

    Keys: ``q0`` (K, 6) start configuration, ``target`` (K, 3), ``obstacle_pos`` (K, 2, 3)
    initial obstacle centres, ``obstacle_vel`` (K, 2, 3) constant velocities (zero when the
    task's obstacles are static).

    The start perturbation and the obstacles' initial offsets are drawn as TRIES pairs at
    once and the first pair whose arm is ``start.min_clearance`` clear of obstacles and
    table is used (a start in contact would be a collision before the policy acts); if
    none is, the nominal start and centres (clear by construction).
    """
    ev = cfg["eval"]
    q_nom = np.asarray(cfg["start"]["q"])
    t_nom = np.asarray(cfg["target"]["nominal"])
    centres = np.asarray(cfg["obstacles"]["centres"])
    lo, hi = arm.Q_MIN.numpy(), arm.Q_MAX.numpy()
    out = {"q0": [], "target": [], "obstacle_pos": [], "obstacle_vel": []}
    for i in np.asarray(indices, dtype=np.int64).reshape(-1):
        if i < 0:
            raise ValueError(f"scenario index must be >= 0, got {i}")
        rng = np.random.default_rng([int(ev["scenario_seed"]), int(i)])
        q_cand = np.clip(q_nom + rng.uniform(-1, 1, (TRIES, 6)) * ev["start_half_range"], lo, hi)
        pos_cand = np.repeat(centres[None], TRIES, axis=0)
        pos_cand[..., :2] += rng.uniform(-1, 1, (TRIES, 2, 2)) * ev["obstacle_offset"]
        target = t_nom + rng.uniform(-1, 1, 3) * np.asarray(ev["target_half_range"])
        heading = rng.uniform(0, 2 * np.pi, 2)
        speed = rng.uniform(*ev["speed"], 2) if cfg["dynamic_obstacles"] else np.zeros(2)
        clear = geometry.start_clearance(torch.as_tensor(q_cand), torch.as_tensor(pos_cand), cfg).numpy()
        ok = np.flatnonzero(clear >= cfg["start"]["min_clearance"])
        q0, pos = (q_cand[ok[0]], pos_cand[ok[0]]) if len(ok) else (q_nom, centres.copy())
        vel = np.zeros((2, 3))
        vel[:, 0], vel[:, 1] = speed * np.cos(heading), speed * np.sin(heading)
        out["q0"].append(q0)
        out["target"].append(target)
        out["obstacle_pos"].append(pos)
        out["obstacle_vel"].append(vel)
    return {k: torch.as_tensor(np.stack(v)) for k, v in out.items()}
