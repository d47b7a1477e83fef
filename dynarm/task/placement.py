"""Where training puts the cylinders (``obstacles.train_placement``).

``nominal``: at ``obstacles.centres`` every episode (the paper's scene). ``between``: each
episode both cylinders stand anywhere near the straight path from the start tip to the
episode's target — at a fraction ``between_at`` along it, up to ``between_offset`` to
either side — so a policy must see where they are instead of memorising one detour. Of
the candidates per episode the first is taken whose cylinders are apart, clear of
the target (by ``target.wide_clearance``, from the whole training box when they move) and
clear of the start arm (:func:`dynarm.task.starts.first_clear`); with the paper reading's
start, whose forearm hangs over the first part of the path, about a third of 16 candidates
are valid, so :data:`PLACEMENTS` are tried (each start candidate with several placements).
With ``between_fraction`` below 1, only that share of the episodes is placed so; the others
keep the cylinders at their nominal centres (the paper's scene), where IK guidance reaches
the target, so the agent still sees successes while it meets cylinders elsewhere.
"""

from __future__ import annotations

import torch

APART = 0.02  # m between the two cylinders' surfaces at the start
PLACEMENTS = 64  # candidate placements per episode (a multiple of dynarm.task.starts.TRIES)


def between_placements(u: torch.Tensor, tip0: torch.Tensor, target: torch.Tensor, cfg: dict
                       ) -> tuple[torch.Tensor, torch.Tensor]:
    """Candidate centres (K, T, 2, 3) and whether each candidate pair is valid (K, T), from
    ``u`` (K, T, 2, 2) uniform in [-1, 1) (per cylinder: the fraction, then the offset), the
    start tip ``tip0`` (3,) and the targets (K, 3)."""
    o, t = cfg["obstacles"], cfg["target"]
    lo, hi = o["between_at"]
    f = lo + (u[..., 0] + 1) / 2 * (hi - lo)  # (K, T, 2)
    side = u[..., 1] * o["between_offset"]
    along = target[:, :2] - tip0[:2]  # (K, 2)
    unit = along / along.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    normal = torch.stack([-unit[:, 1], unit[:, 0]], dim=-1)
    xy = tip0[:2] + f[..., None] * along[:, None, None] + side[..., None] * normal[:, None, None]
    z = torch.full_like(xy[..., :1], sum(c[2] for c in o["centres"]) / len(o["centres"]))
    pos = torch.cat([xy, z], dim=-1)
    r = o["radius"]
    apart = (xy[..., 0, :] - xy[..., 1, :]).norm(dim=-1) >= 2 * r + APART
    reach = r + t["wide_clearance"] + (o["box_half_width"] if cfg["dynamic_obstacles"] else 0.0)
    free = ((xy - target[:, None, None, :2]).norm(dim=-1) >= reach).all(dim=-1)
    return pos, apart & free
