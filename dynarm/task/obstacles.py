"""How the two cylinders move: the training random walk and the evaluation straight lines.

Pure batched torch over envs, no simulator: the env draws the random numbers and moves
the actors along the :meth:`ObstacleMotion.plan` path.

* Training envs: every control step a new horizontal velocity (uniform heading, speed
  U[0, ``train_speed_max``]) from :meth:`~ObstacleMotion.resample`; each obstacle stays in
  the box of half width ``box_half_width`` around its initial centre (``origin``),
  reflecting at the walls.
* Evaluation envs (``eval_mask``): constant velocity on a straight line.
"""

from __future__ import annotations

import math

import torch


class ObstacleMotion:
    """Centres ``pos``, velocities ``vel`` and box centres ``origin``, each (N, 2, 3), and
    ``eval_mask`` (N,) of the envs on straight lines."""

    def __init__(self, centres: torch.Tensor, num_envs: int, *, train_speed_max: float, box_half_width: float):
        """``centres`` (2, 3): where every env starts before its first reset."""
        self.train_speed_max = train_speed_max
        self.box_half_width = box_half_width
        start = centres.expand(num_envs, 2, 3)
        self.pos = start.clone()
        self.vel = torch.zeros_like(self.pos)
        self.origin = start.clone()
        self.eval_mask = torch.zeros(num_envs, dtype=torch.bool, device=centres.device)

    def reset(self, env_idx, pos: torch.Tensor, vel: torch.Tensor, eval_mask: torch.Tensor | bool | None = None) -> None:
        """Envs ``env_idx`` start at ``pos`` with ``vel`` (K, 2, 3); their training box is
        centred on ``pos``. ``eval_mask``: straight lines (True) or random walk (False);
        None keeps each env's mode."""
        self.pos[env_idx] = pos
        self.vel[env_idx] = vel
        self.origin[env_idx] = pos
        if eval_mask is not None:
            self.eval_mask[env_idx] = eval_mask

    def resample(self, u: torch.Tensor) -> None:
        """New velocities of the training envs from ``u`` (N, 4) uniform in [-1, 1): the
        headings of both obstacles, then their speeds. Evaluation envs keep theirs."""
        heading = (u[:, :2] + 1) * math.pi
        speed = (u[:, 2:] + 1) / 2 * self.train_speed_max
        vel = torch.stack([speed * torch.cos(heading), speed * torch.sin(heading), torch.zeros_like(speed)], dim=-1)
        self.vel = torch.where(self.eval_mask[:, None, None], self.vel, vel)

    def plan(self, substeps: int, h: float, fold=None) -> torch.Tensor:
        """Advance by one control step of ``substeps`` physics steps of ``h`` s; returns the
        centres at the end of each physics step, (N, substeps, 2, 3). ``fold``:
        :func:`fold_path` or a compiled version of it."""
        path, self.vel = (fold or fold_path)(self.pos, self.vel, self.origin, self.eval_mask, substeps=substeps, h=h,
                                             half=self.box_half_width)
        self.pos = path[:, -1]
        return path


def fold_path(pos, vel, origin, eval_mask, *, substeps: int, h: float, half: float):
    """(path (N, substeps, 2, 3), velocities after the step) of one control step.

    Training envs fold the straight motion into their box (reflection at the walls is a
    triangle wave of the unfolded coordinate; an odd number of folds flips the
    velocity). All sub-steps at once: one set of tensor ops per control step.
    """
    ticks = torch.arange(1, substeps + 1, device=pos.device, dtype=torch.float32).view(1, substeps, 1, 1)
    unfolded = pos[:, None] + vel[:, None] * h * ticks  # (N, substeps, 2, 3)
    lo = origin[:, None, :, :2] - half
    width = 2 * half
    if width > 0:
        u = (unfolded[..., :2] - lo) / width
        folds = torch.floor(u)
        frac = u - folds
        odd = torch.remainder(folds, 2) == 1
        folded = lo + width * torch.where(odd, 1 - frac, frac)
    else:
        folded, odd = lo.expand_as(unfolded[..., :2]), torch.zeros_like(unfolded[..., :2], dtype=torch.bool)
    train = ~eval_mask[:, None, None, None]
    path = torch.cat([torch.where(train, folded, unfolded[..., :2]), unfolded[..., 2:]], dim=-1)
    flip = odd[:, -1] & train[:, 0]
    vel = torch.cat([torch.where(flip, -vel[..., :2], vel[..., :2]), vel[..., 2:]], dim=-1)
    return path, vel
