"""The paper's 6-DOF welding arm (Yan et al. 2025, Table 1), from one DH table.

Everything about the arm's geometry is derived from :data:`DH` here: the URDF that
ManiSkill loads (:mod:`dynarm.urdf`), the batched torch kinematics the task uses for
observations, rewards and the IK guidance, and the capsules used both as PhysX collision
shapes and for the analytic distance to obstacles.

Convention (standard DH)::

    T_{i-1,i} = Rz(theta_i) · Tz(d_i) · Tx(a_i) · Rx(alpha_i),   theta_i = q_i + offset_i

World frame = DH frame 0. Frame 6 is the welding-torch tip (the end effector).

Link ``i`` is rigid with DH frame ``i``; its body runs from the origin of frame ``i-1``
along ``z_{i-1}`` by ``d_i`` and then along ``x_i`` by ``a_i`` to the origin of frame
``i``. Each non-zero leg is one collision capsule.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

# offset (rad), d (m), a (m), alpha (rad), q_min (rad), q_max (rad)
_DEG = math.pi / 180.0
DH = (
    (0.0, 0.0, 0.0, -90 * _DEG, -180 * _DEG, 180 * _DEG),
    (-90 * _DEG, -0.1265, 0.726, 0.0, -85 * _DEG, 85 * _DEG),
    (180 * _DEG, -0.096, 0.0, 90 * _DEG, -40 * _DEG, 220 * _DEG),
    (0.0, 0.6305, 0.0, 90 * _DEG, -90 * _DEG, 90 * _DEG),
    (0.0, 0.091, 0.0, -90 * _DEG, -90 * _DEG, 90 * _DEG),
    (0.0, 0.122, 0.0, 0.0, -360 * _DEG, 360 * _DEG),
)
NUM_JOINTS = 6
OFFSET = torch.tensor([r[0] for r in DH], dtype=torch.float64)
D = torch.tensor([r[1] for r in DH], dtype=torch.float64)
A = torch.tensor([r[2] for r in DH], dtype=torch.float64)
ALPHA = torch.tensor([r[3] for r in DH], dtype=torch.float64)
Q_MIN = torch.tensor([r[4] for r in DH], dtype=torch.float64)
Q_MAX = torch.tensor([r[5] for r in DH], dtype=torch.float64)

# Capsule radii per link (m). The paper gives no geometry; these are plausible for a
# 1.4 m-reach welding arm: a stout shoulder offset and upper arm, a slimmer forearm,
# a compact wrist and a thin torch.
LINK_RADIUS = (0.08, 0.06, 0.05, 0.04, 0.035, 0.02)
# The torch capsule stops this far short of the tip so the tip itself (frame 6, where
# d_tar is measured) is the capsule's surface, not buried inside it.
TORCH_TIP_CLEARANCE = LINK_RADIUS[5]


@dataclass(frozen=True)
class Capsule:
    """One collision capsule, rigid with DH frame ``link`` (1..6).

    ``p0``/``p1`` are the segment endpoints in the URDF frame of that link, which is DH
    frame ``link-1`` rotated by theta_link about its z axis: there the link's legs are
    ``(0,0,0) -> (0,0,d)`` and ``(0,0,d) -> (a,0,d)``.
    """

    link: int
    leg: str  # "d" (along the joint axis) or "a" (along the common normal)
    p0: tuple[float, float, float]
    p1: tuple[float, float, float]
    radius: float

    @property
    def length(self) -> float:
        return math.dist(self.p0, self.p1)


def _capsules() -> tuple[Capsule, ...]:
    caps = []
    for i, (_, d, a, _, _, _) in enumerate(DH, start=1):
        r = LINK_RADIUS[i - 1]
        if abs(d) > 1e-9:
            d_end = d - math.copysign(TORCH_TIP_CLEARANCE, d) if i == NUM_JOINTS else d
            caps.append(Capsule(i, "d", (0.0, 0.0, 0.0), (0.0, 0.0, d_end), r))
        if abs(a) > 1e-9:
            caps.append(Capsule(i, "a", (0.0, 0.0, d), (a, 0.0, d), r))
    return tuple(caps)


CAPSULES = _capsules()
# Link 1 (a = d = 0) has no leg: it is the shoulder housing, a sphere at the origin.
SHOULDER_RADIUS = 0.1


def _dh_matrices(theta: torch.Tensor) -> torch.Tensor:
    """(N, 6) joint angles theta -> (N, 6, 4, 4) DH transforms T_{i-1,i}."""
    dt = theta.dtype
    dev = theta.device
    d = D.to(dev, dt).expand_as(theta)
    a = A.to(dev, dt).expand_as(theta)
    ca = torch.cos(ALPHA).to(dev, dt).expand_as(theta)
    sa = torch.sin(ALPHA).to(dev, dt).expand_as(theta)
    ct, st = torch.cos(theta), torch.sin(theta)
    zero, one = torch.zeros_like(theta), torch.ones_like(theta)
    # Rz(t) Tz(d) Tx(a) Rx(al), written out so the whole chain is one stack.
    rows = (
        ct, -st * ca, st * sa, a * ct,
        st, ct * ca, -ct * sa, a * st,
        zero, sa, ca, d,
        zero, zero, zero, one,
    )
    return torch.stack(rows, dim=-1).reshape(*theta.shape, 4, 4)


def forward_kinematics(q: torch.Tensor) -> torch.Tensor:
    """Batched FK: (N, 6) joint positions -> (N, 7, 4, 4) world poses of DH frames 0..6."""
    T = _dh_matrices(q + OFFSET.to(q.device, q.dtype))
    frames = [torch.eye(4, dtype=q.dtype, device=q.device).expand(q.shape[0], 4, 4)]
    for i in range(NUM_JOINTS):
        frames.append(frames[-1] @ T[:, i])
    return torch.stack(frames, dim=1)


def ee_position(frames: torch.Tensor) -> torch.Tensor:
    """(N, 7, 4, 4) frames -> (N, 3) end-effector (torch tip) position."""
    return frames[:, -1, :3, 3]


def geometric_jacobian(frames: torch.Tensor) -> torch.Tensor:
    """(N, 7, 4, 4) frames -> (N, 6, 6) geometric Jacobian of the tip: rows (v, omega).

    Joint i turns about z_{i-1} through o_{i-1}: J_v = z x (p_e - o), J_w = z.
    """
    z = frames[:, :-1, :3, 2]  # (N, 6, 3)
    o = frames[:, :-1, :3, 3]
    p_e = frames[:, -1:, :3, 3]
    jv = torch.cross(z, p_e - o, dim=-1)
    return torch.cat([jv, z], dim=-1).transpose(1, 2)


def capsule_segments(frames: torch.Tensor) -> torch.Tensor:
    """(N, 7, 4, 4) frames -> (N, C, 2, 3) world endpoints of the CAPSULES (same order).

    A link's legs are O_{i-1} -> O_{i-1} + d_i z_{i-1} (the "d" leg) and from there to
    O_i (the "a" leg); the torch leg is shortened by TORCH_TIP_CLEARANCE. Every endpoint
    is ``O_{i-1} + alpha z_{i-1} + beta (O_i - O_{i-1} - d_i z_{i-1})`` with per-capsule
    (alpha, beta) from _CAPSULE_COEF: one gather instead of a loop over capsules.
    """
    L = _CAPSULE_LINK.to(frames.device)
    coef = _CAPSULE_COEF.to(frames.device, frames.dtype)  # (C, 2 endpoints, 2: alpha, beta)
    o_prev = frames[:, :-1, :3, 3][:, L]  # (N, C, 3)
    z_prev = frames[:, :-1, :3, 2][:, L]
    leg_a = frames[:, 1:, :3, 3][:, L] - o_prev - D.to(frames.device, frames.dtype)[L, None] * z_prev
    return (o_prev[:, :, None] + coef[None, :, :, 0, None] * z_prev[:, :, None]
            + coef[None, :, :, 1, None] * leg_a[:, :, None])


_CAPSULE_LINK = torch.tensor([c.link - 1 for c in CAPSULES])
_CAPSULE_COEF = torch.tensor(
    [[[0.0, 0.0], [c.p1[2], 0.0]] if c.leg == "d" else [[c.p0[2], 0.0], [c.p0[2], 1.0]] for c in CAPSULES],
    dtype=torch.float64,
)
CAPSULE_RADII = torch.tensor([c.radius for c in CAPSULES], dtype=torch.float64)


def dls_velocity(
    frames: torch.Tensor,
    target: torch.Tensor,
    *,
    gain: float,
    v_max: float,
    damping: float,
    qdot_max: float,
    orientation_target: torch.Tensor | None = None,
    w_max: float = 1.0,
) -> torch.Tensor:
    """Damped-least-squares IK joint velocity ``qdot_inv`` toward ``target``.

    The position error drives a Cartesian velocity ``gain * (target - p_e)`` bounded to
    ``v_max`` (m/s); ``qdot = J^T (J J^T + damping^2 I)^-1 v`` with the Jacobian's
    position rows, or all six rows when ``orientation_target`` (N, 3, 3) is given (the
    rotation error then drives an angular velocity bounded to ``w_max``). The result is
    scaled down uniformly so no joint exceeds ``qdot_max`` (keeps the direction).
    """
    J = geometric_jacobian(frames)
    err = target - ee_position(frames)
    v = gain * err
    v = v * torch.clamp(v_max / v.norm(dim=-1, keepdim=True).clamp_min(1e-12), max=1.0)
    if orientation_target is not None:
        R = frames[:, -1, :3, :3]
        R_err = orientation_target @ R.transpose(1, 2)
        # Small-angle axis from the skew part of the rotation error.
        w = 0.5 * torch.stack(
            [R_err[:, 2, 1] - R_err[:, 1, 2], R_err[:, 0, 2] - R_err[:, 2, 0], R_err[:, 1, 0] - R_err[:, 0, 1]],
            dim=-1,
        )
        w = gain * w
        w = w * torch.clamp(w_max / w.norm(dim=-1, keepdim=True).clamp_min(1e-12), max=1.0)
        v = torch.cat([v, w], dim=-1)
    else:
        J = J[:, :3]
    eye = torch.eye(J.shape[1], dtype=J.dtype, device=J.device)
    JJt = J @ J.transpose(1, 2) + (damping**2) * eye
    qdot = (J.transpose(1, 2) @ torch.linalg.solve(JJt, v.unsqueeze(-1))).squeeze(-1)
    scale = torch.clamp(qdot_max / qdot.abs().amax(dim=-1, keepdim=True).clamp_min(1e-12), max=1.0)
    return qdot * scale
