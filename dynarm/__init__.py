"""dynarm: a 6-DOF arm learns to reach a target among moving obstacles (Yan et al. 2025).

Importing the package registers the tasks ``DynArmEnv1-v1`` / ``DynArmEnv2-v1`` with
gymnasium by entry-point strings, so ManiSkill and SAPIEN load only when an env is made
(``gym.make`` imports :mod:`dynarm.task.env`, which also registers them with ManiSkill).
"""

import warnings

import gymnasium as gym
from gymnasium.envs.registration import WrapperSpec

from dynarm import startup

startup.defer()  # in `python -m dynarm.<command>`, no garbage collection until the command runs (dynarm/startup.py)

# SAPIEN warns at import that no system Vulkan exists; dynarm never renders unless a device is present.
warnings.filterwarnings("ignore", message="Failed to find system libvulkan")

__version__ = "0.1.0"


def load_policy(path, device="cpu"):
    """A shipped policy (``results/runs/<run>/policy.pt`` or its folder): ``act(obs, deterministic=True)``
    maps (N, obs_dim) observations to (N, 6) actions in [-1, 1]. See :func:`dynarm.rundir.load_policy`."""
    from dynarm.rundir import load_policy as _load

    return _load(path, device)

TASK_IDS = {"DynArmEnv1": "DynArmEnv1-v1", "DynArmEnv2": "DynArmEnv2-v1"}

for _task, _id in TASK_IDS.items():
    # As ManiSkill's register_env does: its batched time limit (none here: the env itself
    # reports truncation), no gymnasium env checker (observations are batched tensors).
    gym.register(
        _id,
        entry_point=f"dynarm.task.env:{_task}",
        max_episode_steps=None,
        disable_env_checker=True,
        additional_wrappers=(WrapperSpec("MSTimeLimit", "mani_skill.utils.registration:TimeLimitWrapper",
                                         {"max_episode_steps": None}),),
    )
