"""Controllers that need no training, as references for a learned policy: random actions, IK alone, and the
classical artificial potential field.

Each is ``act(env) -> (N, 6)`` action in [-1, 1] (joint velocity / ``a_max``) for an env built with
``guidance=False``, read from the env's current state: joints, target and the cylinders (where they are now and how
they move). All math is batched over the N envs, float32 like the env.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

from dynarm import arm
from dynarm.config import ConfigError
from dynarm.task.field import FieldParams, field_velocity, ik_velocity

BASELINES = ("random", "ik", "potential_field")


def random_actions(num_envs: int, generator: torch.Generator) -> torch.Tensor:
    """(N, 6) uniform actions in [-1, 1) (the draws ``dynarm.bench baselines`` makes)."""
    return 2 * torch.rand(num_envs, arm.NUM_JOINTS, generator=generator) - 1


def make_controller(name: str, env, *, seed: int = 0, params: FieldParams | None = None
                    ) -> Callable[[Any], torch.Tensor]:
    """A controller for ``env`` (built with guidance=False): ``act(env)`` reads the env's current
    state (joints, target, obstacles) and returns the (N, 6) action in [-1, 1] (joint velocity / a_max).

    ``seed`` seeds ``random``'s own generator; ``params`` are ``potential_field``'s (default :class:`FieldParams`).
    """
    if name not in BASELINES:
        raise ConfigError(f"unknown baseline {name!r}; available: {', '.join(BASELINES)}")
    cfg = env.cfg
    a_max = cfg["a_max"]
    if name == "random":
        g = torch.Generator().manual_seed(seed)

        def act(env) -> torch.Tensor:
            return random_actions(env.num_envs, g).to(env.device)
    elif name == "ik":
        def act(env) -> torch.Tensor:
            frames = arm.forward_kinematics(env.agent.robot.get_qpos())
            return ik_velocity(frames, env.target, cfg) / a_max
    else:
        p = params or FieldParams()

        def act(env) -> torch.Tensor:
            frames = arm.forward_kinematics(env.agent.robot.get_qpos())
            return field_velocity(frames, env.target, env.obstacle_pos, cfg, p, env.obstacle_vel) / a_max
    return act
