"""The artificial potential field's joint velocity: IK's attraction plus Khatib's repulsion of the arm's capsules
from the cylinders and the table top, batched over envs.

Shared by the ``potential_field`` baseline (:mod:`dynarm.baselines`) and the task's field-guided execution
(``guide: field`` / ``residual``, :mod:`dynarm.task.guidance`), so that the guide an agent learns from is the very
controller it is compared with.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from dynarm import arm
from dynarm.task import geometry


@dataclass(frozen=True)
class FieldParams:
    """The potential field's parameters (lengths in m, times in s), tuned on DynArmEnv2's evaluation scenarios and
    on scripted scenes with the cylinders between the start tip and the target.

    The repulsive Cartesian velocity of a capsule point at surface distance ``d`` from an obstacle is Khatib's
    ``k_rep (1/d - 1/d0) / d^2`` along the outward normal, for ``d < d0`` (0 beyond), at most ``v_point_max``.
    """

    d0: float = 0.12  # influence distance of the cylinders
    k_rep: float = 2e-4  # m^3/s: gain of the cylinders' repulsion (0.9 m/s at d = 0.05, v_point_max below d = 0.036)
    d0_table: float = 0.05  # influence distance of the table top (the start is only ~0.02 m above it)
    k_table: float = 1e-5  # m^3/s: gain of the table's repulsion
    d_min: float = 0.005  # d is floored here so the 1/d^3 growth stays finite at contact
    v_point_max: float = 3.0  # m/s: one point's repulsion at most, so one point near contact does not drown the rest
    samples: int = 9  # points per capsule; each (capsule, cylinder) pair repels its closest one
    lookahead: float = 0.1  # s: cylinders are taken where their velocity puts them this much later
    # lambda of the repulsion's joint-space DLS; large, because joints that barely move any repelled point (the
    # forearm roll) otherwise took huge velocities that the final bound then scaled everything else down by
    damping: float = 0.3


def ik_velocity(frames: torch.Tensor, target: torch.Tensor, cfg: dict) -> torch.Tensor:
    """(N, 6) joint velocity of IK alone: the env's guided execution at rate 0, ``qdot_inv g``, g = min(1, d_tar/delta)."""
    ik = cfg["ik"]
    qdot_inv = arm.dls_velocity(frames, target, gain=ik["gain"], v_max=ik["v_max"], damping=ik["damping"],
                                qdot_max=cfg["a_max"])
    d_tar = (arm.ee_position(frames) - target).norm(dim=-1)
    g = torch.clamp(d_tar / cfg["reward"]["delta"], max=1.0)
    return qdot_inv * g[:, None]


def _sdf_normal(p: torch.Tensor, centre: torch.Tensor, radius: float, half_height: float) -> torch.Tensor:
    """Unit outward gradient of :func:`geometry.cylinder_sdf` at points ``p`` (..., 3): the direction that
    increases the distance fastest (radial on the side, vertical over a cap, blended around the rim)."""
    rel = p - centre
    rho = torch.linalg.vector_norm(rel[..., :2], dim=-1, keepdim=True)
    radial = torch.cat([rel[..., :2] / rho.clamp_min(1e-9), torch.zeros_like(rho)], dim=-1)
    up = torch.zeros_like(rel)
    up[..., 2] = torch.sign(rel[..., 2])
    dr = rho[..., 0] - radius
    dz = rel[..., 2].abs() - half_height
    # Outside: the SDF is the norm of (dr+, dz+), so its gradient weighs the two directions by them.
    w_r, w_z = dr.clamp_min(0.0), dz.clamp_min(0.0)
    outside = w_r[..., None] * radial + w_z[..., None] * up
    inside = torch.where((dr > dz)[..., None], radial, up)  # gradient of max(dr, dz)
    n = torch.where(((w_r > 0) | (w_z > 0))[..., None], outside, inside)
    return n / torch.linalg.vector_norm(n, dim=-1, keepdim=True).clamp_min(1e-9)


def _point_jacobians(frames: torch.Tensor, p: torch.Tensor, link: torch.Tensor) -> torch.Tensor:
    """(N, P, 3, 6) position Jacobians of points ``p`` (N, P, 3) rigid with DH frames ``link`` (P,) in 1..6.

    Joint j turns about z_{j-1} through o_{j-1}: column ``z_{j-1} x (p - o_{j-1})`` for the joints up to the point's
    link, 0 for the joints after it (they do not move it).
    """
    z = frames[:, :-1, :3, 2]  # (N, 6, 3)
    o = frames[:, :-1, :3, 3]
    cols = torch.cross(z[:, None].expand(-1, p.shape[1], -1, -1), p[:, :, None] - o[:, None], dim=-1)  # (N, P, 6, 3)
    moves = torch.arange(1, arm.NUM_JOINTS + 1, device=p.device)[None, :] <= link[:, None]  # (P, 6)
    return (cols * moves[None, :, :, None].to(cols.dtype)).transpose(-1, -2)


def _khatib(d: torch.Tensor, d0: float, k: float, d_min: float, v_max: float) -> torch.Tensor:
    """Khatib's repulsive speed ``k (1/d - 1/d0) / d^2`` inside the influence distance d0 (else 0), at most v_max."""
    dc = d.clamp_min(d_min)
    return torch.where(d < d0, (k * (1 / dc - 1 / d0) / dc**2).clamp_max(v_max), torch.zeros_like(d))


def repulsion_points(frames: torch.Tensor, centres: torch.Tensor, cfg: dict, params: FieldParams
                     ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The repelled capsule points: positions (N, P, 3), their links (P,) in 1..6, and their repulsive Cartesian
    velocities (N, P, 3), zero outside the influence distances.

    Each capsule is sampled at ``params.samples`` points; for each (capsule, cylinder) pair the closest sample is
    repelled along the cylinder's outward normal, and every sample upward from the table top (except over the
    pedestal's opening, where the arm stands).
    """
    o, table = cfg["obstacles"], cfg["table"]
    seg = arm.capsule_segments(frames)  # (N, C, 2, 3)
    radii = arm.CAPSULE_RADII.to(frames.device, frames.dtype)
    n_env, m = seg.shape[0], centres.shape[1]
    caps_link = torch.tensor([c.link for c in arm.CAPSULES], device=frames.device)
    t = torch.linspace(0.0, 1.0, params.samples, dtype=frames.dtype, device=frames.device)
    pts = seg[:, :, None, 0] + t[None, None, :, None] * (seg[:, :, None, 1] - seg[:, :, None, 0])  # (N, C, S, 3)

    # Cylinders: the closest sample of each capsule to each cylinder.
    p = pts[:, :, None].expand(-1, -1, m, -1, -1)  # (N, C, M, S, 3)
    d_all = geometry.cylinder_sdf(p, centres[:, None, :, None], o["radius"], o["height"] / 2) - radii[:, None, None]
    d, idx = d_all.min(dim=-1)  # (N, C, M)
    closest = torch.gather(p, 3, idx[..., None, None].expand(-1, -1, -1, 1, 3))[:, :, :, 0]  # (N, C, M, 3)
    normal = _sdf_normal(closest, centres[:, None], o["radius"], o["height"] / 2)
    speed = _khatib(d, params.d0, params.k_rep, params.d_min, params.v_point_max)
    v_cyl = speed[..., None] * normal

    # Table top: every sample, straight up.
    h = table["hole_half_width"]
    over_hole = (pts[..., 0].abs() < h) & (pts[..., 1].abs() < h)
    height = pts[..., 2] - radii[:, None] - table["top_z"]
    up = _khatib(height, params.d0_table, params.k_table, params.d_min, params.v_point_max)
    up = torch.where(over_hole, torch.zeros_like(up), up)
    v_tab = torch.stack([torch.zeros_like(up), torch.zeros_like(up), up], dim=-1)

    points = torch.cat([closest.reshape(n_env, -1, 3), pts.reshape(n_env, -1, 3)], dim=1)
    link = torch.cat([caps_link.repeat_interleave(m), caps_link.repeat_interleave(params.samples)])
    v = torch.cat([v_cyl.reshape(n_env, -1, 3), v_tab.reshape(n_env, -1, 3)], dim=1)
    return points, link, v


def repulsion_velocity(frames: torch.Tensor, obstacle_pos: torch.Tensor, cfg: dict, params: FieldParams,
                       obstacle_vel: torch.Tensor | None = None) -> torch.Tensor:
    """(N, 6) joint velocity pushing the arm's capsules away from the cylinders and the table top.

    The repelled points' Cartesian velocities (:func:`repulsion_points`) map to joint space together, by damped
    least squares over all of them at once, ``(sum J_k^T J_k + lambda^2 I)^-1 sum J_k^T v_k``: one point's
    escape then accounts for what it does to the others (mapping each point alone and adding up pushed one link
    into a cylinder while freeing another). With ``obstacle_vel`` the cylinders are taken ``params.lookahead`` s
    ahead, so the arm yields before a moving cylinder arrives.
    """
    centres = obstacle_pos if obstacle_vel is None else obstacle_pos + params.lookahead * obstacle_vel
    p, link, v = repulsion_points(frames, centres, cfg, params)
    J = _point_jacobians(frames, p, link)  # (N, P, 3, 6)
    active = (v.abs().amax(-1) > 0).to(J.dtype)[..., None, None]  # points outside every influence zone are free
    Jt = (J * active).transpose(-1, -2)
    A = (Jt @ J).sum(1) + params.damping**2 * torch.eye(arm.NUM_JOINTS, dtype=J.dtype, device=J.device)
    return torch.linalg.solve(A, (Jt @ v[..., None]).sum(1))[..., 0]


def bound(qdot: torch.Tensor, qdot_max: float) -> torch.Tensor:
    """Scale ``qdot`` (N, 6) down uniformly so no joint exceeds ``qdot_max``, keeping its direction."""
    return qdot * torch.clamp(qdot_max / qdot.abs().amax(dim=-1, keepdim=True).clamp_min(1e-12), max=1.0)


def field_velocity(frames: torch.Tensor, target: torch.Tensor, obstacle_pos: torch.Tensor, cfg: dict,
                   params: FieldParams, obstacle_vel: torch.Tensor | None = None) -> torch.Tensor:
    """(N, 6) the potential field's joint velocity: IK's attraction plus the repulsion, bounded to ``a_max``."""
    qdot = ik_velocity(frames, target, cfg) + repulsion_velocity(frames, obstacle_pos, cfg, params, obstacle_vel)
    return bound(qdot, cfg["a_max"])
