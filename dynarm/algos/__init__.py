"""Off-policy agents for dynarm: SAC and DDPG, plus a uniform replay buffer.

`make_algo(name, obs_dim, act_dim, cfg, device, seed)` builds one from a plain dict of
hyper-parameters (e.g. a Hydra node converted with OmegaConf.to_container). Missing keys
take the defaults documented in `sac.py` / `ddpg.py`; unknown keys are an error, so a typo
in a config cannot silently fall back to a default.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

from .buffer import ReplayBuffer
from .ddpg import DDPG, DDPGConfig
from .sac import SAC, SACConfig

ALGOS = {"sac": (SAC, SACConfig), "ddpg": (DDPG, DDPGConfig)}

__all__ = ["ALGOS", "DDPG", "DDPGConfig", "ReplayBuffer", "SAC", "SACConfig", "make_algo"]


def make_algo(name: str, obs_dim: int, act_dim: int, cfg: Mapping | None, device, seed: int) -> SAC | DDPG:
    if name not in ALGOS:
        raise ValueError(f"unknown algorithm {name!r}; expected one of {sorted(ALGOS)}")
    algo_cls, cfg_cls = ALGOS[name]
    cfg = dict(cfg or {})
    known = {f.name for f in dataclasses.fields(cfg_cls)}
    for key in cfg:
        if key not in known:
            raise ValueError(f"unknown {name} hyper-parameter {key!r}; known: {sorted(known)}")
    return algo_cls(obs_dim, act_dim, cfg_cls(**cfg), device=device, seed=seed)
