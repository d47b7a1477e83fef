"""The task package: DynArmEnv1 (static cylinders) and DynArmEnv2 (moving), built on ManiSkill.

:mod:`~dynarm.task.env` is the env (ManiSkill's hooks only); each part it composes is
its own module: :mod:`~dynarm.task.scene` (actors), :mod:`~dynarm.task.obstacles`
(obstacle motion), :mod:`~dynarm.task.guidance` (executed joint step),
:mod:`~dynarm.task.rewards` (terms and their composition), :mod:`~dynarm.task.geometry`
(distances), :mod:`~dynarm.task.starts` (clear starts), :mod:`~dynarm.task.scenarios`
(evaluation scenarios). Only ``env`` and ``scene`` import ManiSkill/SAPIEN, and only
when :func:`make_env` first runs.
"""

from __future__ import annotations

import importlib.util
import sys
from typing import TYPE_CHECKING

from dynarm import TASK_IDS, startup
from dynarm.config import ConfigError

if TYPE_CHECKING:
    from dynarm.task.env import DynArmEnv

OBS_DIMS = {"paper": 12, "extended": 24}


def obs_dim(task_config: dict) -> int:
    """Length of the observation vector of ``task_config`` (its ``observation`` mode)."""
    return OBS_DIMS[task_config["observation"]]


def _import_on_first_use(name: str) -> None:
    """Module ``name`` in sys.modules, to be executed when an attribute of it is first read (the
    standard library's recipe, importlib.util.LazyLoader); nothing if it is imported already."""
    if name in sys.modules or (spec := importlib.util.find_spec(name)) is None:
        return
    spec.loader = importlib.util.LazyLoader(spec.loader)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)


def make_env(task: str, *, num_envs: int = 1, sim_backend: str = "physx_cpu", task_config: dict | None = None,
             **overrides) -> DynArmEnv:
    """The unwrapped task env (the trainer handles time limits and resets itself).

    ``task_config`` replaces the task's YAML defaults (e.g. a run's saved config);
    ``overrides`` are task parameters (dotted keys for nested ones) or ManiSkill keywords.
    """
    if task not in TASK_IDS:
        raise ConfigError(f"unknown task {task!r}; available: {', '.join(TASK_IDS)}")
    import gymnasium as gym

    # ManiSkill's controllers import pytorch_kinematics, whose IK module imports pyplot for its
    # plots: about a quarter of ManiSkill's import time, for a module no env uses.
    _import_on_first_use("matplotlib.pyplot")
    with startup.imports():  # ManiSkill's import, without garbage collections walking it (dynarm/startup.py)
        importlib.import_module("dynarm.task.env")
    if task_config is not None:
        overrides["task_config"] = task_config
    env = gym.make(TASK_IDS[task], num_envs=num_envs, sim_backend=sim_backend, render_backend="none", **overrides)
    return env.unwrapped
