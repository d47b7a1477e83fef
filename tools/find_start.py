"""Search a start configuration: tip at a given point, clear of the obstacles and the
table, away from joint limits.

    python -m dynarm.tools.find_start [--tip 1.10 -0.60 0.30] [--tries 300]

Gradient descent (Adam, autograd through :mod:`dynarm.arm`) from random configurations
on: tip error, a soft-min of the obstacle clearance, table clearance and a joint-limit
barrier; prints the best candidates. The task configs' ``start.q`` came from this.
"""

from __future__ import annotations

import sys

import torch

from dynarm import arm, cli
from dynarm.config import load_task_config
from dynarm.task import geometry


def table_clearance(frames: torch.Tensor, cfg: dict) -> torch.Tensor:
    """(N,) smallest height of the arm's capsules above the table top, outside the opening."""
    return geometry.table_clearance(arm.capsule_segments(frames), arm.CAPSULE_RADII, cfg["table"])


def obstacle_clearance(frames: torch.Tensor, cfg: dict) -> torch.Tensor:
    """(N, C*2) signed capsule-cylinder distances at the obstacles' initial centres."""
    o = cfg["obstacles"]
    centres = torch.tensor(o["centres"], dtype=frames.dtype).expand(frames.shape[0], 2, 3)
    seg = arm.capsule_segments(frames)
    return geometry.arm_obstacle_distance(seg, arm.CAPSULE_RADII.to(frames.dtype), centres, o["radius"], o["height"] / 2).flatten(1)


@cli.entry_point()
def main(argv: list[str] | None = None) -> None:
    p = cli.OneLineParser(prog="python -m dynarm.tools.find_start", description=__doc__.splitlines()[0])
    p.add_argument("--tip", type=float, nargs=3, default=[1.10, -0.60, 0.30])
    p.add_argument("--tries", type=int, default=300)
    p.add_argument("--iters", type=int, default=1500)
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)
    cfg = load_task_config("DynArmEnv2")
    torch.set_default_dtype(torch.float64)
    g = torch.Generator().manual_seed(args.seed)
    n = args.tries
    span = arm.Q_MAX - arm.Q_MIN - 0.2
    q = (arm.Q_MIN + 0.1 + span * torch.rand(n, 6, generator=g)).requires_grad_()
    tip = torch.tensor(args.tip).expand(n, 3)
    opt = torch.optim.Adam([q], lr=0.02)
    for _ in range(args.iters):
        F = arm.forward_kinematics(q)
        err = ((arm.ee_position(F) - tip) ** 2).sum(-1)
        soft_clear = -0.02 * torch.logsumexp(-obstacle_clearance(F, cfg) / 0.02, dim=1)
        margin = torch.minimum(q - arm.Q_MIN, arm.Q_MAX - q)
        loss = 1000 * err - soft_clear.clamp(max=0.15) - 0.5 * table_clearance(F, cfg).clamp(max=0.1)
        loss = (loss + 10 * torch.relu(0.2 - margin).sum(-1)).sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        F = arm.forward_kinematics(q)
        err = (arm.ee_position(F) - tip).norm(dim=-1)
        clear = obstacle_clearance(F, cfg).amin(1)
        margin = torch.minimum(q - arm.Q_MIN, arm.Q_MAX - q).amin(-1)
        tbl = table_clearance(F, cfg)
        J = arm.geometric_jacobian(F)[:, :3]
        manip = torch.sqrt(torch.det(J @ J.transpose(1, 2)).clamp_min(0))
        ok = (err < 2e-3) & (margin > 0.1) & (tbl > 0.02)
        order = torch.argsort(torch.where(ok, clear, torch.full_like(clear, -9.0)), descending=True)
        print("clearance(m) joint-margin(rad) manipulability table(m) tip-error(mm)  q(rad)")
        for i in order[:6].tolist():
            if ok[i]:
                print(f"{clear[i]:.3f}        {margin[i]:.3f}            {manip[i]:.3f}          {tbl[i]:.3f}    {err[i] * 1000:.2f}"
                      f"          {[round(v, 3) for v in q[i].tolist()]}")


if __name__ == "__main__":
    sys.exit(main())
