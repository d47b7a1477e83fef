"""Reward terms of the paper (eqs. 7-14, Table 2), one small function each.

All arguments are batched tensors of shape (N,) (``qdot`` is (N, 6)); parameters come
from the task config's ``reward`` block. Signs lost in the paper's text extraction are
restored as SPEC §3 reads them: approaching pays, obstacles and energy cost.
"""

from __future__ import annotations

import math

import torch


def r_target(d_tar_prev: torch.Tensor, d_tar: torch.Tensor, delta: float) -> torch.Tensor:
    """Progress toward the target, amplified by delta/d_tar inside the delta ball."""
    gain = torch.where(d_tar > delta, torch.ones_like(d_tar), delta / d_tar.clamp_min(1e-6))
    return (d_tar_prev - d_tar) * gain


def r_avoid(d_obs: torch.Tensor, rho: float) -> torch.Tensor:
    """Proximity penalty, -1 at contact, fading as 1/(1+d)^rho."""
    return -1.0 / (1.0 + d_obs.clamp_min(0.0)) ** rho


def r_done(success: torch.Tensor, collision: torch.Tensor, success_bonus: float, collision_penalty: float) -> torch.Tensor:
    """Terminal bonus on reaching the target, penalty on collision (collision wins a tie)."""
    zero = torch.zeros(success.shape, dtype=torch.get_default_dtype(), device=success.device)
    out = torch.where(success, zero + success_bonus, zero)
    return torch.where(collision, zero + collision_penalty, out)


def r_energy(qdot: torch.Tensor) -> torch.Tensor:
    """Energy cost of the executed joint velocities, each joint's share bounded by tanh."""
    return -torch.tanh(qdot**2).sum(dim=-1)


def beta(d_obs: torch.Tensor, k_o: float, d_b: float) -> torch.Tensor:
    """Blend weight: ~1 far from obstacles (task reward), ~0 near them (energy reward)."""
    return (torch.tanh(k_o * (d_obs - d_b)) + 1.0) / 2.0


def guidance_rate(episode: int, max_episode: int) -> float:
    """Share of the policy in the executed velocity: ln(e+1)/ln(E+1), 0 -> 1 over training."""
    if max_episode <= 0:
        return 1.0
    return min(1.0, math.log(episode + 1) / math.log(max_episode + 1))
