"""The reward: the paper's terms (eqs. 7-14, Table 2), one small function each, declared once
(:data:`PAPER_TABLE`: name, function, parameters, weight, share), and the table that says how
a task config composes them. The env, the step records and the replay take the names from here.

All arguments are batched tensors of shape (N,) (``qdot`` and the tip positions ``ee`` are (N, 6)
and (N, 3)); parameters come
from the task config's ``reward`` block. Signs the paper's text leaves ambiguous are read
as: approaching pays, obstacles and energy cost (docs/reading.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Literal

import torch


def r_target(d_tar_prev: torch.Tensor, d_tar: torch.Tensor, delta: float) -> torch.Tensor:
    """Progress toward the target, amplified by delta/d_tar inside the delta ball."""
    gain = delta / d_tar.clamp(1e-6, delta)  # 1 outside the ball (delta / delta), delta / d_tar inside
    return (d_tar_prev - d_tar) * gain


def r_avoid(d_obs: torch.Tensor, rho: float, d_b: float | None = None) -> torch.Tensor:
    """Proximity penalty, -1 at contact, fading as 1/(1+d)^rho (the paper's, never zero).

    ``d_b`` given: the bounded reading, the same curve shifted and rescaled to reach 0 at
    ``d_b`` and 0 beyond it (continuous there), so an episode spent clear of the obstacles
    costs nothing and cannot be worse than a collision (docs/reading.md).
    """
    paper = 1.0 / (1.0 + d_obs.clamp_min(0.0)) ** rho
    if d_b is None:
        return -paper
    floor = 1.0 / (1.0 + d_b) ** rho
    return -((paper - floor) / (1.0 - floor)).clamp_min(0.0)


def r_done(success: torch.Tensor, collision: torch.Tensor, success_bonus: float, collision_penalty: float) -> torch.Tensor:
    """Terminal bonus on reaching the target, penalty on collision (collision wins a tie)."""
    # python numbers: the result takes the default dtype and the flags' device
    return torch.where(collision, collision_penalty, torch.where(success, success_bonus, 0.0))


def r_energy(qdot: torch.Tensor) -> torch.Tensor:
    """Energy cost of the executed joint velocities, each joint's share bounded by tanh."""
    return -torch.tanh(qdot**2).sum(dim=-1)


def r_detour(ee_prev: torch.Tensor, ee: torch.Tensor, d_tar_prev: torch.Tensor, d_tar: torch.Tensor) -> torch.Tensor:
    """Minus the tip's path this step beyond its progress toward the target (m): 0 for a step
    straight at the target, never positive (a triangle inequality) up to rounding. Not the
    paper's: an option (``reward.detour``, its weight) against the wide detours of learned paths."""
    return -((ee - ee_prev).norm(dim=-1) - (d_tar_prev - d_tar))


def r_step(d_tar: torch.Tensor) -> torch.Tensor:
    """-1 every step: the cost of time. Not the paper's: an option (``reward.step_cost``, its
    weight) that, beside the bounded R_avoid, makes finishing sooner pay without paying distance."""
    return -torch.ones_like(d_tar)


def r_action(action: torch.Tensor) -> torch.Tensor:
    """Minus the mean square of the policy's action a in [-1, 1] over the joints: 0 for no action, -1 at
    full action. Under the residual guide the action is the correction to the field, so this is what
    a correction costs; the field's own velocity is free. Not the paper's: an option
    (``reward.action_cost``, its weight) against corrections the task does not need."""
    return -(action**2).mean(dim=-1)


def beta(d_obs: torch.Tensor, k_o: float, d_b: float) -> torch.Tensor:
    """Blend weight: ~1 far from obstacles (task reward), ~0 near them (energy reward)."""
    return (torch.tanh(k_o * (d_obs - d_b)) + 1.0) / 2.0


def guidance_rate(episode: int, max_episode: int) -> float:
    """Share of the policy in the executed velocity: ln(e+1)/ln(E+1), 0 -> 1 over training."""
    if max_episode <= 0:
        return 1.0
    return min(1.0, math.log(episode + 1) / math.log(max_episode + 1))


# ---------------------------------------------------------------------- the table
Blend = Literal["beta", "energy", "outside"]


def _no_params(rw: dict) -> dict:
    return {}


@dataclass(frozen=True)
class RewardTerm:
    """One term of the reward, declared as Isaac Lab's ``RewTerm(func, weight, params)``:
    its value is ``func(*(state[k] for k in inputs), **params(reward block))``, and
    ``weight * value`` goes into β's share (``beta``), into (1 - β)'s share (``energy``) or
    is added after the blend (``outside``)."""

    name: str  # the term's key in ``terms()``, the env's info, the step records and the replay's plots
    weight: float
    blend: Blend
    func: Callable[..., torch.Tensor] | None = None  # None: a term whose value is given (compose only)
    inputs: tuple[str, ...] = ()  # state entries passed to func, in order; d_tar_prev: d_tar before the step
    params: Callable[[dict], dict] = _no_params  # the task's reward block -> func's keyword arguments
    description: str = ""  # what the step records say of it


# Each term's keyword arguments from the task's reward block (functions the tests reach when they
# compute a reward, unlike a factory called once at import).
def _target_params(rw: dict) -> dict:
    return {"delta": rw["delta"]}


def _avoid_params(rw: dict) -> dict:
    return {"rho": rw["rho"], "d_b": rw["d_b"] if rw["avoid"] == "bounded" else None}


def _done_params(rw: dict) -> dict:
    return {"success_bonus": rw["success_bonus"], "collision_penalty": rw["collision_penalty"]}


R_TARGET = RewardTerm("R_target", 1.0, "beta", r_target, ("d_tar_prev", "d_tar"), _target_params,
                      "approach reward term")
R_AVOID = RewardTerm("R_avoid", 1.0, "beta", r_avoid, ("d_obs",), _avoid_params, "obstacle-distance penalty term")
R_DONE = RewardTerm("R_done", 1.0, "beta", r_done, ("success", "collision"),
                    _done_params,
                    "terminal term: +30 success, -15 collision, else 0")
R_ENERGY = RewardTerm("R_energy", 1.0, "energy", r_energy, ("qdot",), _no_params,
                      "energy penalty term, -sum tanh(qdot^2)")
R_DETOUR = RewardTerm("R_detour", 0.0, "outside", r_detour, ("ee_prev", "ee_pos", "d_tar_prev", "d_tar"),
                      description="detour term, -(tip path - progress to the target) this step (m); paid with weight reward.detour")
R_STEP = RewardTerm("R_step", 0.0, "outside", r_step, ("d_tar",),
                    description="time term, -1 each step; paid with weight reward.step_cost")
R_ACTION = RewardTerm("R_action", 0.0, "outside", r_action, ("action",),
                      description="action term, -mean over the joints of a^2 (the residual guide's correction); "
                                  "paid with weight reward.action_cost")
# The paper's reward (eq. 14): beta * R_t + (1 - beta) * R_energy, R_t the sum of the beta terms.
PAPER_TABLE: tuple[RewardTerm, ...] = (R_TARGET, R_AVOID, R_DONE, R_ENERGY)
# Every variant computes and records every term; reward_table says which it pays, and how.
TERMS: tuple[RewardTerm, ...] = (*PAPER_TABLE, R_DETOUR, R_STEP, R_ACTION)
TERM_NAMES = tuple(t.name for t in TERMS)
# The totals each step records beside the terms: the paper's task reward R_t and what the learner gets.
TASK_TERMS = tuple(t for t in PAPER_TABLE if t.blend == "beta")
TASK_REWARD = "R_t"
REWARD = "reward"
RECORDED: dict[str, str] = {  # name -> description of every reward value a step records, in record order
    **{t.name: t.description for t in TERMS},
    TASK_REWARD: " + ".join(t.name for t in TASK_TERMS),
    REWARD: "reward given to the learner (beta blend or R_t, per variant)",
}


def terms(state: dict[str, torch.Tensor], d_tar_prev: torch.Tensor, rw: dict) -> dict[str, torch.Tensor]:
    """Every term of :data:`TERMS` and ``beta`` of one step from the env's state after it
    (``d_tar``, ``d_obs``, ``success``, ``collision``, the executed ``qdot``, the tip ``ee_pos``
    and the tip before it ``ee_prev``, the policy's ``action``) and ``d_tar`` before it."""
    state = {**state, "d_tar_prev": d_tar_prev}
    out = {t.name: t.func(*(state[k] for k in t.inputs), **t.params(rw)) for t in TERMS}
    out["beta"] = beta(state["d_obs"], rw["k_o"], rw["d_b"])
    return out


def reward_table(cfg: dict) -> tuple[RewardTerm, ...]:
    """The reward of task config ``cfg``, declared: the terms it pays, each with its share.

    Adaptive reward: :data:`PAPER_TABLE`; ``done_outside_blend`` moves R_done after the
    blend. Traditional: ``R_t`` alone (the beta terms, added outside any blend). Either way a
    ``reward.detour``, ``reward.step_cost`` or ``reward.action_cost`` weight above 0 adds R_detour,
    R_step or R_action after the blend, at that weight.
    """
    if not cfg["adaptive_reward"]:
        table = tuple(replace(t, blend="outside") for t in TASK_TERMS)
    elif cfg["done_outside_blend"]:
        table = tuple(replace(t, blend="outside") if t is R_DONE else t for t in PAPER_TABLE)
    else:
        table = PAPER_TABLE
    rw = cfg["reward"]
    for term, weight in ((R_DETOUR, rw["detour"]), (R_STEP, rw["step_cost"]), (R_ACTION, rw["action_cost"])):
        if weight > 0:
            table += (replace(term, weight=weight),)
    return table


def with_totals(values: dict, table: tuple[RewardTerm, ...]) -> dict:
    """``values`` (every term and ``beta``) plus ``R_t`` and their composition by ``table``, ``reward``."""
    r_t = values[TASK_TERMS[0].name]
    for t in TASK_TERMS[1:]:
        r_t = r_t + values[t.name]
    values[TASK_REWARD] = r_t
    values[REWARD] = compose(table, values, values["beta"])
    return values


def compose(table: tuple[RewardTerm, ...], values: dict[str, torch.Tensor], b: torch.Tensor) -> torch.Tensor:
    """``b * (sum of beta terms) + (1 - b) * (sum of energy terms) + (sum of outside terms)``,
    each sum in the table's order; an empty share is left out (not added as zero)."""
    share: dict[str, torch.Tensor] = {}
    for term in table:
        v = term.weight * values[term.name]
        share[term.blend] = v if term.blend not in share else share[term.blend] + v
    parts = []
    if "beta" in share:
        parts.append(b * share["beta"])
    if "energy" in share:
        parts.append((1 - b) * share["energy"])
    if "outside" in share:
        parts.append(share["outside"])
    out = parts[0]
    for p in parts[1:]:
        out = out + p
    return out
