"""Off-policy agents for dynarm: SAC and DDPG, plus a uniform replay buffer.

`make_algo(name, obs_dim, act_dim, cfg, device, seed)` builds one from a plain dict of
hyper-parameters (e.g. a Hydra node converted with OmegaConf.to_container); `algo_config`
checks such a dict without building anything, against the schema in `dynarm.config`
(`SACConfig`, `DDPGConfig`). Missing keys take the schema's defaults (what each does: `sac.py`, `ddpg.py`);
unknown keys are an error, so a typo in a config cannot silently fall back to a default.
"""

from __future__ import annotations

from collections.abc import Mapping

from dynarm.config import ALGO_CONFIGS, DDPGConfig, SACConfig

from .buffer import ReplayBuffer
from .ddpg import DDPG
from .sac import SAC

ALGOS = {"sac": (SAC, ALGO_CONFIGS["sac"]), "ddpg": (DDPG, ALGO_CONFIGS["ddpg"])}

__all__ = ["ALGOS", "DDPG", "DDPGConfig", "ReplayBuffer", "SAC", "SACConfig", "algo_config", "make_algo"]


def algo_config(name: str, hp: Mapping | None) -> SACConfig | DDPGConfig:
    """The checked hyper-parameters of algorithm ``name`` (its dynarm.config schema); a
    one-line ConfigError (a ValueError) if bad."""
    from dynarm.config import algo_hyperparameters

    return algo_hyperparameters(name, dict(hp or {}))


def make_algo(name: str, obs_dim: int, act_dim: int, cfg: Mapping | None, device, seed: int,
              learner: bool = True) -> SAC | DDPG:
    """The agent; ``learner=False``: one built only to act (no optimizers, so no update and no state dict)."""
    hp = algo_config(name, cfg)
    return ALGOS[name][0](obs_dim, act_dim, hp, device=device, seed=seed, learner=learner)
