"""The per-step math of the env as four pure functions, fused by ``torch.compile``.

For one CPU env a control step's kinematics, distances and reward are a few hundred
tensor ops on tensors of a few dozen numbers: dispatch, not arithmetic, is their cost.
:class:`StepKernels` binds a task config's constants to

* :func:`plan` — before physics: ``d_tar``, the IK velocity ``qdot_inv`` and the executed
  joint step, from the frames of the current configuration;
* :func:`measure` — after physics: the frames of the new configuration (computed once per
  step: the next ``plan`` reuses them), ``ee``, ``d_tar`` and ``d_obs``;
* :func:`reward` — every reward term, ``beta``, ``R_t`` and the composed reward;
* :func:`~dynarm.task.obstacles.fold_path` — the cylinders' path over the physics sub-steps;

and, with ``compile=True``, runs each through ``torch.compile`` (one fused kernel each
instead of many small ops; ``python -m dynarm.bench env`` prints both). Compiled and eager
results agree to float32 rounding, not bit for bit, so a run records which it used. Where
compilation fails (no C++ toolchain, say) the kernels warn once and stay eager. The compiled
kernels are kept in the user's cache (:func:`use_user_cache`): only a process's first compile
on a machine builds them; later ones load them (``python -m dynarm.bench startup``).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import warnings
from collections.abc import Callable

import torch

from dynarm import arm
from dynarm.task import field, geometry, guidance, rewards
from dynarm.task.obstacles import fold_path


def plan(frames, q, action, target, rate, R_hold, q_min, q_max, obstacle_pos, obstacle_vel, *, cfg: dict):
    """(d_tar, qdot_inv, q_next, qdot) at joints ``q`` whose FK is ``frames``; the cylinders'
    ``obstacle_pos`` and ``obstacle_vel`` (N, 2, 3) feed the potential field of the guides that use it."""
    ik = cfg["ik"]
    d_tar = (arm.ee_position(frames) - target).norm(dim=-1)
    qdot_inv = arm.dls_velocity(
        frames, target, gain=ik["gain"], v_max=ik["v_max"], damping=ik["damping"], qdot_max=cfg["a_max"],
        orientation_target=R_hold if cfg["ik_orientation"] == "hold" else None, w_max=ik["w_max"],
    )
    guide = cfg["guide"]
    qdot_field = None
    if guide == "residual" or (guide == "field" and cfg["guidance"]):
        qdot_field = field.field_velocity(frames, target, obstacle_pos, cfg, field.FieldParams(), obstacle_vel)
    share = cfg["residual_scale"]
    if guide == "residual" and cfg["residual_near"] > 0:  # the clearance the policy observes at q
        share = guidance.correction_share(geometry.d_obs(frames, obstacle_pos, cfg), scale=share,
                                          scale_near=cfg["residual_scale_near"], near=cfg["residual_near"])
    q_next = guidance.next_q(q, action, qdot_inv, d_tar, rate, guidance=cfg["guidance"], a_max=cfg["a_max"],
                             delta=cfg["reward"]["delta"], dt=cfg["dt"], q_min=q_min, q_max=q_max,
                             guide=guide, qdot_field=qdot_field, residual_scale=share)
    return d_tar, qdot_inv, q_next, (q_next - q) / cfg["dt"]


def measure(q, target, obstacle_pos, *, cfg: dict):
    """(frames, ee, d_tar, d_obs) of joints ``q``."""
    frames = arm.forward_kinematics(q)
    ee = arm.ee_position(frames)
    return frames, ee, (ee - target).norm(dim=-1), geometry.d_obs(frames, obstacle_pos, cfg)


def reward(d_tar_before, d_tar, d_obs, success, collision, qdot, ee_before, ee, action, *, cfg: dict, table: tuple):
    """Every reward term, ``beta`` and the totals (:func:`~dynarm.task.rewards.with_totals`) of one step (a dict)."""
    state = {"d_tar": d_tar, "d_obs": d_obs, "success": success, "collision": collision, "qdot": qdot,
             "ee_prev": ee_before, "ee_pos": ee, "action": action}
    return rewards.with_totals(rewards.terms(state, d_tar_before, cfg["reward"]), table)


class StepKernels:
    """:func:`plan`, :func:`measure` and :func:`reward` with task config ``cfg`` and its
    reward ``table`` bound, and ``fold``."""

    def __init__(self, cfg: dict, table: tuple, *, compile: bool):
        self.compiled = compile
        # Fresh term objects: rewards.terms reaches the declared terms through the module's own
        # table, and torch.compile guards an object only under the first path it reached it by,
        # so a table sharing them would be taken for any other table of the same length.
        table = tuple(dataclasses.replace(t) for t in table)
        bound = {
            "plan": functools.partial(plan, cfg=cfg),
            "measure": functools.partial(measure, cfg=cfg),
            "reward": functools.partial(reward, cfg=cfg, table=table),
            "fold": fold_path,
        }
        for name, fn in bound.items():
            setattr(self, name, _Compiled(fn, self) if compile else fn)

    def _fall_back(self, error: Exception) -> None:
        if self.compiled:
            warnings.warn(f"torch.compile failed ({type(error).__name__}: {str(error).splitlines()[0][:200]}); "
                          "the env's step math runs eagerly", RuntimeWarning, stacklevel=3)
        self.compiled = False


def use_user_cache() -> str:
    """Point torch inductor's on-disk cache at ``$XDG_CACHE_HOME/dynarm/inductor`` (default
    ``~/.cache/dynarm/inductor``) unless ``TORCHINDUCTOR_CACHE_DIR`` already names one; returns
    the directory. Inductor's own default is under /tmp, which a reboot or a cleaner empties,
    and then every command compiles its kernels again. Inductor reads the variable when it
    first compiles (and hands it to its compile workers)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.environ.setdefault("TORCHINDUCTOR_CACHE_DIR", os.path.join(base, "dynarm", "inductor"))


class _Compiled:
    """``torch.compile(fn)``, or ``fn`` itself once compilation has failed."""

    def __init__(self, fn: Callable, owner: StepKernels):
        use_user_cache()
        self.eager, self.owner = fn, owner
        self.fn = torch.compile(fn, dynamic=False)

    def __call__(self, *args, **kwargs):
        if not self.owner.compiled:
            return self.eager(*args, **kwargs)
        try:
            return self.fn(*args, **kwargs)
        except Exception as e:  # a backend that cannot compile here: say so once, go on eagerly
            if not _is_compile_error(e):
                raise
            self.owner._fall_back(e)
            return self.eager(*args, **kwargs)


def _is_compile_error(e: Exception) -> bool:
    import torch._dynamo.exc as dynamo_exc

    return isinstance(e, (dynamo_exc.BackendCompilerFailed, dynamo_exc.InternalTorchDynamoError, OSError))
