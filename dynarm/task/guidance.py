"""The executed joint step: the policy's action, alone, guided by a reference velocity, or added to the field's.

``guide`` says what the guided execution blends the action with:

* ``ik`` (the paper, eqs. 15-17): ``qdot = (qdot_inv (1 - rate) + a a_max rate) g`` with
  ``g = min(1, d_tar / delta)`` (slows down inside the delta ball);
* ``field``: the potential field's velocity in place of IK's,
  ``qdot = qdot_field (1 - rate) + a a_max rate g`` (``qdot_field`` already slows its attraction by ``g``,
  so at rate 0 the arm moves exactly as the ``potential_field`` baseline);
* ``residual``: the field is kept, at training and at test time, and the action is a correction added to it,
  ``qdot = bound(qdot_field + s a a_max rate g)`` (uniformly scaled so no joint exceeds ``a_max``), ``s`` the
  correction's share of ``a_max``: ``residual_scale`` everywhere, or rising near the cylinders
  (:func:`correction_share`). Without guidance the rate is 1 throughout. A residual policy is no longer the
  policy alone: it is its own variant.

Traditional execution (``guidance=false``, guide ``ik`` or ``field``) is ``qdot = a a_max``. Then
``q' = q + qdot dt``, clipped to the joint limits.
"""

from __future__ import annotations

import torch

from dynarm.task.field import bound

GUIDES = ("ik", "field", "residual")


def correction_share(d_obs: torch.Tensor, *, scale: float, scale_near: float, near: float) -> torch.Tensor:
    """(N,) share of ``a_max`` a residual correction may add at clearance ``d_obs`` (N,) from the cylinders:
    ``scale + (scale_near - scale) clamp(1 - d_obs / near, 0, 1)``, ``scale`` from ``near`` on, ``scale_near``
    at contact, linear between (``near`` > 0)."""
    return scale + (scale_near - scale) * torch.clamp(1 - d_obs / near, 0.0, 1.0)


def next_q(q: torch.Tensor, action: torch.Tensor, qdot_inv: torch.Tensor, d_tar: torch.Tensor, rate: torch.Tensor, *,
           guidance: bool, a_max: float, delta: float, dt: float, q_min: torch.Tensor, q_max: torch.Tensor,
           guide: str = "ik", qdot_field: torch.Tensor | None = None,
           residual_scale: float | torch.Tensor = 1.0) -> torch.Tensor:
    """(N, 6) ``q'`` from joints ``q``, action ``a`` in [-1, 1] and ``qdot_inv`` (N, 6),
    ``d_tar`` (N,) at ``q`` and the guidance ``rate`` (N,); ``qdot_field`` (N, 6) for the guides
    ``field`` and ``residual``; ``residual_scale`` (a number, or (N,) from :func:`correction_share`) is the
    share of ``a_max`` a residual correction may add. The executed velocity is ``(q' - q) / dt`` (less than
    commanded where a joint limit clips)."""
    qdot = action * a_max
    if guide == "residual":
        g = torch.clamp(d_tar / delta, max=1.0)
        r = rate[:, None] if guidance else 1.0
        s = residual_scale[:, None] if isinstance(residual_scale, torch.Tensor) else residual_scale
        qdot = bound(qdot_field + s * qdot * r * g[:, None], a_max)
    elif guidance:
        g = torch.clamp(d_tar / delta, max=1.0)
        r = rate[:, None]
        if guide == "field":
            qdot = qdot_field * (1 - r) + qdot * r * g[:, None]
        elif guide == "ik":  # the paper's; kept as written so that runs before the other guides replay bit for bit
            qdot = (qdot_inv * (1 - r) + qdot * r) * g[:, None]
        else:  # the config allows only GUIDES; a misspelt guide must not pass for IK
            raise ValueError(f"unknown guide {guide!r}; one of {', '.join(GUIDES)}")
    return torch.clamp(q + qdot * dt, q_min, q_max)
