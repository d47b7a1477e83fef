"""The executed joint step: the policy's action, alone or guided by the IK velocity.

Traditional execution ``qdot = a a_max``; guided (paper eqs. 15-17)
``qdot = (qdot_inv (1 - rate) + a a_max rate) g`` with ``g = min(1, d_tar / delta)``
(slows down inside the delta ball). Then ``q' = q + qdot dt``, clipped to the joint limits.
"""

from __future__ import annotations

import torch


def next_q(q: torch.Tensor, action: torch.Tensor, qdot_inv: torch.Tensor, d_tar: torch.Tensor, rate: torch.Tensor, *,
           guidance: bool, a_max: float, delta: float, dt: float, q_min: torch.Tensor, q_max: torch.Tensor) -> torch.Tensor:
    """(N, 6) ``q'`` from joints ``q``, action ``a`` in [-1, 1] and ``qdot_inv`` (N, 6),
    ``d_tar`` (N,) at ``q`` and the guidance ``rate`` (N,). The executed velocity is
    ``(q' - q) / dt`` (less than commanded where a joint limit clips)."""
    qdot = action * a_max
    if guidance:
        g = torch.clamp(d_tar / delta, max=1.0)
        r = rate[:, None]
        qdot = (qdot_inv * (1 - r) + qdot * r) * g[:, None]
    return torch.clamp(q + qdot * dt, q_min, q_max)
