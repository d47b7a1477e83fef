"""The task's geometry as pure math: the table's slabs, and the analytic distances of the
arm's capsules to the upright cylinders and to the table top.

Batched torch, no Python loops over envs, no simulator: PhysX computes the same
separations for its contacts (a test checks the collision flag against ``d_obs``), and the
replay draws the same table without loading SAPIEN.
"""

from __future__ import annotations

import torch

from dynarm import arm


def table_slabs(table: dict) -> list[tuple[tuple[float, float, float], tuple[float, float, float]]]:
    """(centre, half size) of each box of the table top: four slabs framing the square
    opening of half width ``hole_half_width`` around the base axis (one slab without an
    opening); slabs of zero extent are left out."""
    (x0, x1), (y0, y1) = table["x"], table["y"]
    top, th, h = float(table["top_z"]), float(table["thickness"]), float(table["hole_half_width"])
    z = top - th / 2
    spans = [((x0, x1), (h, y1)), ((x0, x1), (y0, -h)), ((x0, -h), (-h, h)), ((h, x1), (-h, h))] if h > 0 \
        else [((x0, x1), (y0, y1))]
    return [(((a + b) / 2, (u + v) / 2, z), ((b - a) / 2, (v - u) / 2, th / 2))
            for (a, b), (u, v) in spans if b > a and v > u]


def cylinder_sdf(p: torch.Tensor, centre: torch.Tensor, radius: float, half_height: float) -> torch.Tensor:
    """Signed distance from points ``p`` (..., 3) to upright cylinders ``centre`` (..., 3).

    Negative inside. The exact SDF of a finite cylinder: radial and vertical excess
    combined, so rims and flat caps are handled, not only the curved side.
    """
    rel = p - centre
    dr = torch.linalg.vector_norm(rel[..., :2], dim=-1) - radius
    dz = rel[..., 2].abs() - half_height
    outside = torch.sqrt(dr.clamp_min(0.0) ** 2 + dz.clamp_min(0.0) ** 2)
    inside = torch.maximum(dr, dz).clamp_max(0.0)
    return outside + inside


# Two rounds of sampling: the SDF is convex along a segment (a convex set's distance
# function is convex), so the finest sample's neighbourhood brackets the minimum. 33
# then 17 samples put the sample spacing under 3 mm on the 0.73 m upper arm; near a
# smooth minimum the error is second order (well under 0.1 mm).
# Each round: (samples, half width of the window around the previous round's nearest sample;
# None: the whole segment).
_ROUNDS = ((33, None), (17, 1.0 / 32))


def segment_cylinder_distance(
    seg: torch.Tensor, centre: torch.Tensor, radius: float, half_height: float
) -> torch.Tensor:
    """Signed distance between segments and upright cylinders.

    seg: (N, C, 2, 3) segment endpoints; centre: (N, M, 3) cylinder centres.
    Returns (N, C, M): min over each segment of the cylinder SDF.
    """
    a = seg[:, :, None, 0, :]  # (N, C, 1, 3)
    ab = seg[:, :, None, 1, :] - a
    cen = centre[:, None, :, None, :]  # (N, 1, M, 1, 3)
    lo = None  # the previous round's nearest sample along each segment, (N, C, M, 1)
    for k, half_width in _ROUNDS:
        u = torch.linspace(0.0, 1.0, k, dtype=seg.dtype, device=seg.device)
        if lo is None:
            t = u.expand(seg.shape[0], seg.shape[1], centre.shape[1], k)
        else:
            t = (lo - half_width + 2 * half_width * u).clamp(0.0, 1.0)
        pts = a[..., None, :] + t[..., None] * ab[..., None, :]  # (N, C, M, k, 3)
        d = cylinder_sdf(pts, cen, radius, half_height)
        best, idx = d.min(dim=-1)
        lo = torch.gather(t, -1, idx[..., None])
    return best


def arm_obstacle_distance(
    seg: torch.Tensor, seg_radii: torch.Tensor, centre: torch.Tensor, radius: float, half_height: float
) -> torch.Tensor:
    """Signed surface distance of capsules to cylinders: (N, C, M). Negative = penetration."""
    return segment_cylinder_distance(seg, centre, radius, half_height) - seg_radii[None, :, None]


def obstacle_distances(frames: torch.Tensor, obstacle_pos: torch.Tensor, cfg: dict) -> torch.Tensor:
    """(N, C, 2) signed surface distances of the arm to each cylinder at ``obstacle_pos``
    (N, 2, 3): one row per capsule, or (``ee_only``) a single row for the torch tip."""
    o = cfg["obstacles"]
    if cfg["ee_only"]:
        tip = arm.ee_position(frames)[:, None, None, :].expand(-1, 1, 2, 3)
        return segment_cylinder_distance(tip, obstacle_pos, o["radius"], o["height"] / 2)
    radii = arm.CAPSULE_RADII.to(frames.device, frames.dtype)
    return arm_obstacle_distance(arm.capsule_segments(frames), radii, obstacle_pos, o["radius"], o["height"] / 2)


def d_obs(frames: torch.Tensor, obstacle_pos: torch.Tensor, cfg: dict) -> torch.Tensor:
    """(N,) the observation's and reward's ``d_obs``: the smallest of
    :func:`obstacle_distances`, 0 at contact or penetration."""
    return obstacle_distances(frames, obstacle_pos, cfg).flatten(1).amin(dim=1).clamp_min(0.0)


def table_clearance(seg: torch.Tensor, seg_radii: torch.Tensor, table: dict, samples: int = 21) -> torch.Tensor:
    """(N,) smallest height of the capsules' surfaces above the table top, ignoring the
    part of the arm over the square opening around the base (where the pedestal stands)."""
    t = torch.linspace(0, 1, samples, dtype=seg.dtype, device=seg.device)
    pts = seg[:, :, None, 0] + t[None, None, :, None] * (seg[:, :, None, 1] - seg[:, :, None, 0])
    h = table["hole_half_width"]
    over_hole = (pts[..., 0].abs() < h) & (pts[..., 1].abs() < h)
    z = pts[..., 2] - seg_radii.to(seg.dtype)[None, :, None] - table["top_z"]
    return torch.where(over_hole, torch.full_like(z, 9.0), z).flatten(1).amin(1)


def start_clearance(q: torch.Tensor, obstacle_pos: torch.Tensor, cfg: dict) -> torch.Tensor:
    """(N,) clearance of configurations q (N, 6) from the cylinders at obstacle_pos (N, 2, 3)
    and from the table: what a start configuration must keep (``start.min_clearance``)."""
    frames = arm.forward_kinematics(q.double())
    seg = arm.capsule_segments(frames)
    radii = arm.CAPSULE_RADII.to(seg.device)
    o = cfg["obstacles"]
    d_obs = arm_obstacle_distance(seg, radii, obstacle_pos.double(), o["radius"], o["height"] / 2).flatten(1).amin(1)
    return torch.minimum(d_obs, table_clearance(seg, radii, cfg["table"]))
