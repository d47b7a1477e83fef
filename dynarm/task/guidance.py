"""The executed joint step: the policy's action, alone or guided by the IK velocity, and
the action that stands for what was executed.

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


def executed_action(action: torch.Tensor, qdot_inv: torch.Tensor, rate: torch.Tensor, *, guidance: bool,
                    a_max: float) -> torch.Tensor:
    """(N, 6) the blend of eq. 15 in action units, ``a rate + (qdot_inv / a_max) (1 - rate)``
    (the policy's ``action`` itself without guidance): the commanded velocity over ``a_max``
    before the slow-down ``g``. The step from a state depends on it alone, not on ``rate``,
    so a transition stored with it means the same at every rate (``train.buffer_action``).
    In [-1, 1]: ``qdot_inv`` is scaled so no joint exceeds ``a_max``."""
    if not guidance:
        return action
    r = rate[:, None]
    return action * r + qdot_inv / a_max * (1 - r)
