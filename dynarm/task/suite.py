"""The evaluation suite: named sets of seeded scenarios (``suite.yaml`` beside this file).

A set is a generator of scenarios — start configuration, target, the two cylinders'
initial centres and constant velocities — of one kind:

* ``paper``: the tasks' own evaluation scenarios (:mod:`dynarm.task.scenarios`), with
  the set's parameters in place of the task's ``eval`` block;
* ``crossing``: each cylinder moves across the straight path from the start tip to the
  target so that its centre crosses it about when the arm's tip would (IK timing);
* ``scattered``: the cylinders stand (or creep) anywhere near that path.

Scenario ``i`` of a set comes from ``numpy.random.default_rng([seed, i])`` and depends on
its index only. Of :data:`TRIES` candidate (start, cylinder placement) pairs the first
valid one is taken: the arm clear by ``start.min_clearance``, the cylinders apart, and
neither passing over the target in the episode's time. A set's :attr:`ScenarioSet.digest`
hashes everything its scenarios depend on; results record it with the set's parameters.
"""

from __future__ import annotations

import copy
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import yaml

from dynarm import arm
from dynarm.config import ConfigError
from dynarm.task import geometry
from dynarm.task.scenarios import make_scenarios

SUITE_PATH = Path(__file__).resolve().with_name("suite.yaml")
TRIES = 64  # candidates per scenario
KINDS = ("paper", "crossing", "scattered")
TARGET_CLEARANCE = 0.05  # m: a cylinder's line of motion keeps this far from the target (beyond its radius)
APART = 0.02  # m: the two cylinders' initial surfaces at least this far apart


def load_suite(path: Path = SUITE_PATH) -> dict:
    """The suite file, checked: ``version``, ``trials``, ``starts``, ``nominal_target``, ``sets``."""
    try:
        suite = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as e:
        raise ConfigError(f"{path}: not a readable suite file ({type(e).__name__})") from None
    if not isinstance(suite, dict) or not all(k in suite for k in ("version", "trials", "starts", "nominal_target", "sets")):
        raise ConfigError(f"{path}: a suite file needs version, trials, starts, nominal_target and sets")
    for name, s in suite["sets"].items():
        if not isinstance(s, dict) or s.get("kind") not in KINDS:
            raise ConfigError(f"{path}: set {name!r} needs a kind, one of {', '.join(KINDS)}")
        for start in _start_names(s):
            if start not in suite["starts"]:
                raise ConfigError(f"{path}: set {name!r} names start {start!r}; known: {', '.join(suite['starts'])}")
    return suite


def set_names(path: Path = SUITE_PATH) -> list[str]:
    return list(load_suite(path)["sets"])


def _start_names(s: dict) -> list[str]:
    return [s["start"]] if isinstance(s.get("start"), str) else list(s.get("start", []))


@dataclass(frozen=True)
class ScenarioSet:
    """Set ``name`` of the suite, for scenes of task config ``cfg`` (cylinder size, table,
    start clearance)."""

    name: str
    params: dict
    version: int
    starts: dict
    nominal_target: list
    cfg: dict

    @property
    def seed(self) -> int:
        return int(self.params["seed"])

    @property
    def digest(self) -> str:
        """sha256 (first 12 hex digits) of everything the scenarios depend on."""
        o, t = self.cfg["obstacles"], self.cfg["table"]
        scene = {"obstacles": {k: o[k] for k in ("radius", "height", "centres")}, "table": t,
                 "min_clearance": self.cfg["start"]["min_clearance"], "episode_s": self.cfg["max_episode_steps"] * self.cfg["dt"]}
        key = {"version": self.version, "set": {k: v for k, v in self.params.items() if k != "about"}, "starts": {k: self.starts[k] for k in _start_names(self.params)},
               "nominal_target": self.nominal_target, "scene": scene, "tries": TRIES}
        return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:12]

    def describe(self) -> dict:
        """What results record of the set."""
        return {"name": self.name, "suite_version": self.version, "seed": self.seed, "hash": self.digest,
                "params": copy.deepcopy(self.params)}

    def __call__(self, indices) -> dict[str, torch.Tensor]:
        """Scenarios ``indices`` (integers, any shape, read flattened) as float64 CPU tensors, keys as
        :func:`make_scenarios`'."""
        idx = [int(i) for i in np.asarray(indices, dtype=np.int64).reshape(-1)]
        if any(i < 0 for i in idx):
            raise ValueError(f"scenario indices must be >= 0, got {idx}")
        if self.params["kind"] == "paper":
            return make_scenarios(self._paper_cfg(), idx)
        rows = [self._one(i) for i in idx]
        return {k: torch.as_tensor(np.stack([r[k] for r in rows])) for k in ("q0", "target", "obstacle_pos", "obstacle_vel")}

    def _paper_cfg(self) -> dict:
        p, cfg = self.params, copy.deepcopy(self.cfg)
        cfg["dynamic_obstacles"] = True
        cfg["start"]["q"] = list(self.starts[p["start"]])
        cfg["target"]["nominal"] = list(self.nominal_target)
        cfg["eval"].update(scenario_seed=p["seed"], start_half_range=p["start_half_range"],
                           target_half_range=p["target_half_range"], obstacle_offset=p["obstacle_offset"], speed=p["speed"])
        return cfg

    def _one(self, i: int) -> dict[str, np.ndarray]:
        p, cfg = self.params, self.cfg
        o = cfg["obstacles"]
        rng = np.random.default_rng([self.seed, i])
        names = _start_names(p)
        start = names[int(rng.integers(len(names)))]
        q_nom = np.asarray(self.starts[start], dtype=np.float64)
        lo, hi = arm.Q_MIN.numpy(), arm.Q_MAX.numpy()
        q_cand = np.clip(q_nom + rng.uniform(-1, 1, (TRIES, 6)) * p["start_half_range"], lo, hi)
        if "target_box" in p:
            box_lo, box_hi = (np.asarray(v, dtype=np.float64) for v in p["target_box"])
            target = box_lo + rng.uniform(0, 1, 3) * (box_hi - box_lo)
        else:
            target = np.asarray(self.nominal_target) + rng.uniform(-1, 1, 3) * np.asarray(p["target_half_range"])
        tip0 = arm.ee_position(arm.forward_kinematics(torch.as_tensor(q_nom)[None])).numpy()[0]
        along = target[:2] - tip0[:2]
        length = float(np.linalg.norm(along))
        u = along / max(length, 1e-9)
        normal = np.array([-u[1], u[0]])
        z = float(np.mean([c[2] for c in o["centres"]]))
        if p["kind"] == "crossing":
            f = rng.uniform(*p["cross_at"], (TRIES, 2))
            delay = rng.uniform(*p["cross_delay"], (TRIES, 2))
            speed = rng.uniform(*p["speed"], (TRIES, 2))
            side = np.where(rng.uniform(0, 1, (TRIES, 2)) < 0.5, -1.0, 1.0)
            dev = rng.uniform(-1, 1, (TRIES, 2)) * p["heading_spread"]
            cross = tip0[:2] + f[..., None] * along  # (T, 2, 2): where each cylinder crosses the path
            n = side[..., None] * normal
            heading = np.cos(dev)[..., None] * n + np.sin(dev)[..., None] * u
            vel_xy = speed[..., None] * heading
            t_cross = np.clip(f * length / p["tip_speed"] + delay, 0.0, None)
            pos_xy = cross - vel_xy * t_cross[..., None]
        else:  # scattered
            f = rng.uniform(*p["place_at"], (TRIES, 2))
            offset = rng.uniform(*p["side_offset"], (TRIES, 2))
            speed = rng.uniform(*p["speed"], (TRIES, 2))
            heading = rng.uniform(0, 2 * np.pi, (TRIES, 2))
            pos_xy = tip0[:2] + f[..., None] * along + offset[..., None] * normal
            vel_xy = speed[..., None] * np.stack([np.cos(heading), np.sin(heading)], -1)
        pos = np.concatenate([pos_xy, np.full((TRIES, 2, 1), z)], -1)
        vel = np.concatenate([vel_xy, np.zeros((TRIES, 2, 1))], -1)
        ok = self._valid(pos, vel, target) & self._clear(q_cand, pos)
        k = int(np.argmax(ok)) if ok.any() else TRIES - 1  # never observed to fall back (tests check)
        return {"q0": q_cand[k], "target": target, "obstacle_pos": pos[k], "obstacle_vel": vel[k], "valid": ok.any()}

    def _valid(self, pos: np.ndarray, vel: np.ndarray, target: np.ndarray) -> np.ndarray:
        """(T,) cylinders apart at the start and never over the target within the episode."""
        r = self.cfg["obstacles"]["radius"]
        apart = np.linalg.norm(pos[:, 0, :2] - pos[:, 1, :2], axis=-1) >= 2 * r + APART
        horizon = self.cfg["max_episode_steps"] * self.cfg["dt"]
        rel = target[None, None, :2] - pos[..., :2]  # (T, 2, 2)
        v = vel[..., :2]
        t = np.clip((rel * v).sum(-1) / np.maximum((v * v).sum(-1), 1e-12), 0.0, horizon)
        closest = np.linalg.norm(rel - v * t[..., None], axis=-1)
        return apart & (closest >= r + TARGET_CLEARANCE).all(-1)

    def _clear(self, q: np.ndarray, pos: np.ndarray) -> np.ndarray:
        clear = geometry.start_clearance(torch.as_tensor(q), torch.as_tensor(pos), self.cfg)
        return (clear >= self.cfg["start"]["min_clearance"]).numpy()


def get_set(name: str, cfg: dict, path: Path = SUITE_PATH) -> ScenarioSet:
    """Set ``name`` for task config ``cfg``; ConfigError naming the sets if unknown."""
    suite = load_suite(path)
    if name not in suite["sets"]:
        raise ConfigError(f"unknown scenario set {name!r}; the suite has: {', '.join(suite['sets'])}")
    return ScenarioSet(name, copy.deepcopy(suite["sets"][name]), int(suite["version"]), suite["starts"],
                       suite["nominal_target"], cfg)
