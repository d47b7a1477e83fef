"""The picture of recorded steps, for any viewer: the primitives of each step (arm capsules,
obstacle cylinders, table slabs, target, tip path) computed once from the step records, and the
one palette they are drawn in.

Foxglove (:mod:`dynarm.scene_msgs`, ``foxglove.SceneUpdate`` messages in the MCAP files) and
Rerun (:mod:`dynarm.tools.rerun_scene`) draw from this model and add only what their format
needs: Foxglove has no capsule, so a capsule is a cylinder with a sphere at each end; Rerun
draws the arm as the URDF generated from the same capsules (:mod:`dynarm.urdf`) and adds the
start pose, the obstacles' paths and the tip as a point. Positions are in the world frame
(= DH frame 0, z up), metres. A value that was not logged or is not finite (a diverged
simulation) is NaN here, and its primitive is left out of that step.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import torch

from dynarm.arm import capsule_segments, ee_position, forward_kinematics
from dynarm.task.geometry import table_slabs

RGBA = tuple[int, int, int, int]  # 8-bit sRGB and alpha, as Rerun takes colours (Foxglove: /255)


@dataclass(frozen=True)
class Palette:
    """The colour of every primitive, in both viewers."""

    arm: RGBA = (200, 200, 210, 255)
    obstacles: tuple[RGBA, RGBA] = ((230, 60, 60, 255), (240, 120, 180, 255))  # obstacle 0, obstacle 1
    target: RGBA = (255, 30, 30, 255)
    target_zone: RGBA = (255, 30, 30, 64)  # the success distance around the target, translucent
    tip: RGBA = (40, 120, 230, 255)  # the end effector and its path
    table: RGBA = (150, 120, 90, 90)
    start_pose: RGBA = (120, 120, 120, 255)


PALETTE = Palette()
TARGET_RADIUS = 0.02  # m, the target marker
PATH_THICKNESS = 0.004  # m, the width of the tip's path


def unit_rgba(c: RGBA) -> tuple[float, float, float, float]:
    """A palette colour with channels in [0, 1] (Foxglove's ``Color``)."""
    r, g, b, a = c
    return r / 255, g / 255, b / 255, a / 255


@dataclass(frozen=True)
class SceneGeometry:
    """What a task config fixes of the picture: obstacle size, the target's success zone, the table."""

    obstacle_radius: float
    obstacle_height: float
    target_zone_radius: float | None  # reward.eta; None where the config has no usable one
    table_slabs: tuple  # ((centre, half size), ...) of the table top's slabs, () without a usable table

    @classmethod
    def of(cls, task_config: dict) -> SceneGeometry:
        """The geometry of a recorded task config (defaults where an old config lacks a value)."""
        ob = task_config.get("obstacles") or {}
        eta = (task_config.get("reward") or {}).get("eta")
        zone = float(eta) if isinstance(eta, (int, float)) and math.isfinite(eta) and eta > 0 else None
        slabs: tuple = ()
        table = task_config.get("table")
        if isinstance(table, dict):
            try:  # the slabs the simulator builds, so the arm's base visibly stands in the opening
                slabs = tuple(table_slabs({"hole_half_width": 0.0, **table}))
            except (KeyError, TypeError, ValueError):
                slabs = ()  # a config without a usable table: no table drawn
        return cls(float(ob.get("radius", 0.075)), float(ob.get("height", 0.3)), zone, slabs)


def _stack(steps: list[dict], name: str, shape: tuple[int, ...]) -> np.ndarray:
    """(T, *shape) float array of a step-record field, NaN where it is null."""
    a = np.full((len(steps), *shape), np.nan)
    for i, s in enumerate(steps):
        v = s.get(name)
        if v is not None:
            a[i] = np.asarray(v, dtype=np.float64).reshape(shape)
    return a


def _finite(a: np.ndarray) -> np.ndarray:
    return np.isfinite(a.reshape(len(a), -1)).all(axis=1)


def _fk(q: np.ndarray) -> torch.Tensor:
    return forward_kinematics(torch.as_tensor(np.nan_to_num(np.asarray(q, dtype=np.float64))))


@dataclass(frozen=True, eq=False)
class EpisodeScene:
    """The moving primitives of an episode's T steps, each after its step."""

    q_next: np.ndarray  # (T, 6) joints after each step: the arm's pose
    obstacles: np.ndarray  # (T, 2, 3) cylinder centres
    target: np.ndarray  # (T, 3)
    ee: np.ndarray  # (T, 3) the tip (the arm's torch tip)
    path: np.ndarray  # (P, 3) the tip's path: FK of step 0's q, then every finite ee_pos
    path_count: np.ndarray  # (T,) how many points of ``path`` lie behind the tip after step i
    arm_ok: np.ndarray  # (T,) bool, per step: q_next is finite (else no arm is drawn)
    obstacles_ok: np.ndarray  # (T,) both centres are finite
    target_ok: np.ndarray
    ee_ok: np.ndarray

    @classmethod
    def of(cls, q0, q_next, ee_pos, target_pos, obstacle_pos) -> EpisodeScene:
        """From arrays (NaN where not logged): step 0's joints ``q0`` (6,), then per step
        ``q_next`` (T, 6), ``ee_pos`` (T, 3), ``target_pos`` (T, 3), ``obstacle_pos`` (T, 2, 3)."""
        q0 = np.asarray(q0, dtype=np.float64).reshape(1, 6)
        q_next = np.asarray(q_next, dtype=np.float64).reshape(-1, 6)
        ee = np.asarray(ee_pos, dtype=np.float64).reshape(-1, 3)
        target = np.asarray(target_pos, dtype=np.float64).reshape(-1, 3)
        obstacles = np.asarray(obstacle_pos, dtype=np.float64).reshape(-1, 2, 3)
        start, ee_ok = _finite(q0), _finite(ee)
        path = np.concatenate([ee_position(_fk(q0)).numpy()[start], ee[ee_ok]])
        return cls(q_next, obstacles, target, ee, path, np.cumsum(ee_ok) + int(start[0]),
                   _finite(q_next), _finite(obstacles), _finite(target), ee_ok)

    @classmethod
    def from_records(cls, steps: list[dict], q0=None) -> EpisodeScene:
        """From step records (docs/data.md's ``dynarm.Step``; null = not logged); ``q0``
        defaults to step 0's ``q``."""
        q0 = _stack(steps[:1], "q", (6,))[0] if q0 is None else q0
        return cls.of(q0, _stack(steps, "q_next", (6,)), _stack(steps, "ee_pos", (3,)),
                      _stack(steps, "target_pos", (3,)), _stack(steps, "obstacle_pos", (2, 3)))

    def __len__(self) -> int:
        return len(self.q_next)

    @functools.cached_property
    def capsules(self) -> np.ndarray:
        """(T, C, 2, 3) end points of the arm's collision capsules (:data:`dynarm.arm.CAPSULES`
        order): the shapes PhysX collides, posed by forward kinematics of ``q_next``."""
        return capsule_segments(_fk(self.q_next)).numpy()

    def path_until(self, i: int) -> np.ndarray:
        """(n, 3) the tip's path up to and including step ``i``."""
        return self.path[: self.path_count[i]]
