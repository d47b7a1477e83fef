"""Hand values for the science code that the mutation check (`nox -s mutants`) found unpinned: each
reward term, beta, the guidance rate, the executed joint step and the statistics at inputs chosen so
that a changed constant, operator, comparison or argument gives another number. The expected values
are written out here (numbers, or numpy/math formulas), never computed by the code under test."""

from __future__ import annotations

import math
import os
import warnings

import numpy as np
import pytest
import torch

from dynarm.task import geometry, guidance, rewards
from dynarm.tools import stats
from dynarm.trial_stats import table3, wilson_interval

torch.set_num_threads(1)


def _t(*values) -> torch.Tensor:
    return torch.tensor(values, dtype=torch.float64)


# ------------------------------------------------------------------------- reward terms
def test_r_target_hand_values():
    # outside the delta ball (d > delta): plain progress; at the edge the gain is 1 either way;
    # inside: progress * delta / d; at d = 0 the gain is capped by d >= 1e-6.
    got = rewards.r_target(_t(0.5, 0.3, 0.10, 0.05, 1e-7), _t(0.3, 0.5, 0.08, 0.02, 0.0), 0.1)
    expect = [0.2, -0.2, 0.02 * 0.1 / 0.08, 0.03 * 0.1 / 0.02, 1e-7 * 0.1 / 1e-6]
    assert got.tolist() == pytest.approx(expect, rel=1e-12)


def test_r_avoid_hand_values_paper_and_bounded():
    d = _t(-0.5, 0.0, 0.05, 0.2, 1.0)
    assert rewards.r_avoid(d, 2.0).tolist() == pytest.approx([-1.0, -1.0, -1 / 1.05**2, -1 / 1.2**2, -0.25])
    floor = 1 / 1.1**3  # d_b = 0.1, rho = 3: -1 at contact, 0 from d_b on
    expect = [-1.0, -1.0, -(1 / 1.05**3 - floor) / (1 - floor), 0.0, 0.0]
    assert rewards.r_avoid(d, 3.0, 0.1).tolist() == pytest.approx(expect, rel=1e-12)


def test_r_done_hand_values():
    success = torch.tensor([True, False, True, False])
    collision = torch.tensor([False, True, True, False])
    assert rewards.r_done(success, collision, 30.0, -15.0).tolist() == [30.0, -15.0, -15.0, 0.0]
    assert rewards.r_done(success, collision, 7.0, -2.0).dtype == torch.get_default_dtype()


def test_r_energy_hand_values_over_the_last_axis():
    qdot = _t(0.0, 0.5, -1.0, 2.0, 0.0, 0.0)[None].repeat(2, 1)
    qdot[1] = 0.1
    e = -(math.tanh(0.25) + math.tanh(1.0) + math.tanh(4.0))
    assert rewards.r_energy(qdot).tolist() == pytest.approx([e, -6 * math.tanh(0.01)], rel=1e-12)
    # batched over leading axes: each row of the last axis is one step's six joints
    assert rewards.r_energy(qdot[None].repeat(3, 1, 1)).shape == (3, 2)


def test_r_detour_hand_values_over_the_last_axis():
    # steps of 0.05 m (a 3-4-5 triangle) with 0.01 m of progress, and one straight at the target
    ee_prev = torch.zeros(2, 2, 3, dtype=torch.float64)
    ee = _t(0.0, 0.03, 0.04, 0.0, 0.0, 0.02).reshape(1, 2, 3).repeat(2, 1, 1)
    got = rewards.r_detour(ee_prev, ee, _t(0.5, 0.3).expand(2, 2), _t(0.49, 0.28).expand(2, 2))
    assert got.shape == (2, 2)  # batched over leading axes: each row of the last axis is one tip
    assert got.flatten().tolist() == pytest.approx([-0.04, 0.0, -0.04, 0.0], abs=1e-12)


def test_r_done_takes_the_default_dtype_and_the_flags_device():
    flags = torch.zeros(4, dtype=torch.bool, device="meta")
    out = rewards.r_done(flags, flags, 30.0, -15.0)
    assert out.device.type == "meta" and out.dtype == torch.get_default_dtype()


def test_beta_hand_values():
    # (tanh(k_o (d - d_b)) + 1) / 2 = 1 / (1 + exp(-2 k_o (d - d_b)))
    d = _t(0.0, 0.05, 0.1, 0.3)
    expect = [1 / (1 + math.exp(-2 * 20.0 * (x - 0.1))) for x in d.tolist()]
    assert rewards.beta(d, 20.0, 0.1).tolist() == pytest.approx(expect, rel=1e-12)
    assert float(rewards.beta(_t(0.1), 5.0, 0.1)) == 0.5


@pytest.mark.parametrize("episode, max_episode, rate", [
    (0, 7, 0.0), (3, 7, 2 / 3), (7, 7, 1.0), (100, 7, 1.0), (1, 1, 1.0), (0, 1, 0.0), (5, 0, 1.0), (5, -3, 1.0),
])
def test_guidance_rate_hand_values(episode, max_episode, rate):
    assert rewards.guidance_rate(episode, max_episode) == pytest.approx(rate, abs=1e-15)


# ------------------------------------------------------------------------- the table and its totals
def _values():
    return {"R_target": _t(1.0, 2.0), "R_avoid": _t(-0.5, -0.25), "R_done": _t(0.0, 30.0),
            "R_energy": _t(-2.0, -4.0), "beta": _t(0.25, 0.75)}


def test_paper_table_declares_each_terms_share_and_weight():
    assert [(t.name, t.weight, t.blend) for t in rewards.PAPER_TABLE] == [
        ("R_target", 1.0, "beta"), ("R_avoid", 1.0, "beta"), ("R_done", 1.0, "beta"), ("R_energy", 1.0, "energy")]


@pytest.mark.parametrize("adaptive, outside, expect", [
    (True, False, [0.25 * 0.5 + 0.75 * -2.0, 0.75 * 31.75 + 0.25 * -4.0]),
    (True, True, [0.25 * 0.5 + 0.75 * -2.0 + 0.0, 0.75 * 1.75 + 0.25 * -4.0 + 30.0]),
    (False, False, [0.5, 31.75]),
    (False, True, [0.5, 31.75]),
])
def test_with_totals_hand_values(adaptive, outside, expect):
    cfg = {"adaptive_reward": adaptive, "done_outside_blend": outside, "reward": {"detour": 0.0, "step_cost": 0.0, "action_cost": 0.0}}
    out = rewards.with_totals(_values(), rewards.reward_table(cfg))
    assert out["R_t"].tolist() == [0.5, 31.75]
    assert out["reward"].tolist() == pytest.approx(expect, rel=1e-12)


def test_reward_table_shares():
    blends = {(a, o): [(t.name, t.blend) for t in rewards.reward_table({"adaptive_reward": a, "done_outside_blend": o,
                                                                        "reward": {"detour": 0.0, "step_cost": 0.0, "action_cost": 0.0}})]
              for a in (True, False) for o in (True, False)}
    assert blends[True, False] == [("R_target", "beta"), ("R_avoid", "beta"), ("R_done", "beta"), ("R_energy", "energy")]
    assert blends[True, True] == [("R_target", "beta"), ("R_avoid", "beta"), ("R_done", "outside"),
                                  ("R_energy", "energy")]
    assert blends[False, False] == blends[False, True] == [("R_target", "outside"), ("R_avoid", "outside"),
                                                           ("R_done", "outside")]


def test_terms_hand_values():
    state = {"d_tar": _t(0.2), "d_obs": _t(0.05), "success": torch.tensor([False]),
             "collision": torch.tensor([True]), "qdot": _t(1.0, 0, 0, 0, 0, 0)[None],
             "ee_prev": _t(0.0, 0.0, 0.0)[None], "ee_pos": _t(0.06, 0.08, 0.0)[None],
             "action": _t(1.0, -0.5, 0, 0, 0, 0.5)[None]}
    rw = {"delta": 0.1, "rho": 2.0, "d_b": 0.1, "avoid": "paper", "success_bonus": 30.0, "collision_penalty": -15.0,
          "k_o": 20.0}
    t = rewards.terms(state, _t(0.25), rw)
    assert {k: round(float(v[0]), 9) for k, v in t.items()} == {
        "R_target": 0.05, "R_avoid": round(-1 / 1.05**2, 9), "R_done": -15.0, "R_energy": round(-math.tanh(1.0), 9),
        "R_detour": round(-(0.1 - 0.05), 9), "R_step": -1.0, "R_action": -0.25, "beta": round(1 / (1 + math.exp(2.0)), 9)}
    bounded = rewards.terms(state, _t(0.25), dict(rw, avoid="bounded"))["R_avoid"]
    floor = 1 / 1.1**2
    assert float(bounded[0]) == pytest.approx(-(1 / 1.05**2 - floor) / (1 - floor), rel=1e-12)


# ------------------------------------------------------------------------- the executed joint step
Q_MIN, Q_MAX = _t(*[-3.0] * 6), _t(*[3.0] * 6)
STEP = {"a_max": 2.0, "delta": 0.1, "dt": 0.5, "q_min": Q_MIN, "q_max": Q_MAX}


def _step(guide, guided, d_tar, rate=0.25):
    q = torch.zeros(1, 6, dtype=torch.float64)
    action = _t(0.5, -0.5, 0, 0, 0, 0)[None]
    qdot_inv = _t(0, 0, 1.0, 0, 0, 0)[None]
    qdot_field = _t(0, 0, 0, -1.0, 0, 0)[None]
    return guidance.next_q(q, action, qdot_inv, _t(d_tar), _t(rate), guidance=guided, guide=guide,
                           qdot_field=qdot_field, **STEP)[0].tolist()


@pytest.mark.parametrize("guide, guided, d_tar, qdot", [
    # ik: (qdot_inv (1 - r) + a a_max r) g, g = min(1, d_tar / delta); a a_max = (1, -1, 0, ...)
    ("ik", True, 0.3, [0.25, -0.25, 0.75, 0, 0, 0]),
    ("ik", True, 0.05, [0.125, -0.125, 0.375, 0, 0, 0]),
    # field: qdot_field (1 - r) + a a_max r g
    ("field", True, 0.3, [0.25, -0.25, 0, -0.75, 0, 0]),
    ("field", True, 0.05, [0.125, -0.125, 0, -0.75, 0, 0]),
    # residual: bound(qdot_field + a a_max r g) (r = 1 without guidance); here no joint exceeds a_max
    ("residual", True, 0.3, [0.25, -0.25, 0, -1.0, 0, 0]),
    ("residual", True, 0.05, [0.125, -0.125, 0, -1.0, 0, 0]),
    ("residual", False, 0.3, [1.0, -1.0, 0, -1.0, 0, 0]),
    ("residual", False, 0.05, [0.5, -0.5, 0, -1.0, 0, 0]),
    # traditional: a a_max
    ("ik", False, 0.05, [1.0, -1.0, 0, 0, 0, 0]),
    ("field", False, 0.05, [1.0, -1.0, 0, 0, 0, 0]),
])
def test_next_q_hand_values(guide, guided, d_tar, qdot):
    assert _step(guide, guided, d_tar) == pytest.approx([0.5 * v for v in qdot], abs=1e-15)


def test_next_q_residual_is_bounded_to_a_max():
    q = torch.zeros(1, 6, dtype=torch.float64)
    got = guidance.next_q(q, _t(1.0, 0, 0, 0, 0, 0)[None], torch.zeros(1, 6, dtype=torch.float64), _t(0.3), _t(1.0),
                          guidance=True, guide="residual", qdot_field=_t(3.0, 2.0, 0, 0, 0, 0)[None], **STEP)
    # field + action = (5, 2) scaled down uniformly so its largest joint is a_max = 2: (2, 0.8)
    assert got[0].tolist() == pytest.approx([1.0, 0.4, 0, 0, 0, 0], abs=1e-15)


def test_next_q_residual_scale_hand_values():
    # field velocity 0.2 on joint 1, the action 1 on joint 2: at scale 0.25 and a_max 0.8 the correction
    # adds 0.25 * 0.8 = 0.2 rad/s (rate 1, far from the target: g = 1); the sum stays inside a_max
    q, field_v = torch.zeros(1, 6, dtype=torch.float64), _t(0.2, 0, 0, 0, 0, 0)[None]
    kw = dict(guidance=True, a_max=0.8, delta=0.1, dt=0.1, q_min=torch.full((6,), -3.0, dtype=torch.float64),
              q_max=torch.full((6,), 3.0, dtype=torch.float64), guide="residual", qdot_field=field_v)
    action, none = _t(0, 1.0, 0, 0, 0, 0)[None], torch.zeros(1, 6, dtype=torch.float64)
    got = guidance.next_q(q, action, none, _t(0.3), _t(1.0), residual_scale=0.25, **kw)
    assert got[0].tolist() == pytest.approx([0.02, 0.02, 0, 0, 0, 0], abs=1e-12)
    assert guidance.next_q(q, action, none, _t(0.3), _t(1.0), **kw)[0].tolist() == pytest.approx([0.02, 0.08, 0, 0, 0, 0])


def test_correction_share_hand_values():
    # 0.3 from 0.15 m on, 1 at contact, halfway between at 0.075 m; the shares below 0 m are contact's
    d = _t(0.3, 0.15, 0.075, 0.0, -0.01)
    got = guidance.correction_share(d, scale=0.3, scale_near=1.0, near=0.15)
    assert got.tolist() == pytest.approx([0.3, 0.3, 0.65, 1.0, 1.0], abs=1e-12)


def test_next_q_takes_a_share_per_env():
    # two envs, the same field velocity and action: shares 0.25 and 1 add 0.2 and 0.8 rad/s on joint 2
    q, field_v = torch.zeros(2, 6, dtype=torch.float64), _t(0.2, 0, 0, 0, 0, 0).expand(2, 6)
    kw = dict(guidance=True, a_max=0.8, delta=0.1, dt=0.1, q_min=torch.full((6,), -3.0, dtype=torch.float64),
              q_max=torch.full((6,), 3.0, dtype=torch.float64), guide="residual", qdot_field=field_v)
    action = _t(0, 1.0, 0, 0, 0, 0).expand(2, 6)
    got = guidance.next_q(q, action, torch.zeros(2, 6, dtype=torch.float64), _t(0.3, 0.3), _t(1.0, 1.0),
                          residual_scale=_t(0.25, 1.0), **kw)
    assert got.tolist() == [pytest.approx([0.02, 0.02, 0, 0, 0, 0], abs=1e-12),
                            pytest.approx([0.02, 0.08, 0, 0, 0, 0], abs=1e-12)]


def test_next_q_clips_each_joint_to_its_own_limits():
    q = _t(2.9, -2.9, 0, 0, 0, 0)[None]
    got = guidance.next_q(q, _t(1.0, -1.0, 0, 0, 0, 0)[None], torch.zeros(1, 6, dtype=torch.float64), _t(0.3),
                          _t(1.0), guidance=False, a_max=2.0, delta=0.1, dt=0.5, q_min=_t(-3, -2.95, -3, -3, -3, -3),
                          q_max=_t(3.0, 3, 3, 3, 3, 3))
    assert got[0].tolist() == pytest.approx([3.0, -2.95, 0, 0, 0, 0], abs=1e-15)


# ------------------------------------------------------------------------- statistics
def test_wilson_interval_hand_values_and_levels():
    assert wilson_interval(2, 4) == pytest.approx((0.15003899, 0.84996101), abs=1e-7)
    z, p, n = 1.6448536269514722, 0.5, 4  # 90 %
    centre, half = (p + z * z / (2 * n)) / (1 + z * z / n), z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    assert wilson_interval(2, 4, 0.90) == pytest.approx((centre - half, centre + half), abs=1e-12)
    assert all(math.isnan(v) for v in wilson_interval(0, 0)) and all(math.isnan(v) for v in wilson_interval(3, -1))


def test_table3_columns_hand_values():
    trials = [{"success": True, "collision": False, "timeout": False, "return": 10.0, "length": 4},
              {"success": False, "collision": True, "timeout": False, "return": -2.0, "length": 2},
              {"success": True, "collision": False, "timeout": False, "return": None, "length": 6},
              {"success": False, "collision": False, "timeout": True, "return": 4.0, "length": None}]
    r = table3(trials)
    assert (r["success_pct"], r["collision_pct"], r["timeout_pct"]) == (50.0, 25.0, 25.0)
    assert r["success_ci"] == pytest.approx([15.003899, 84.996101], abs=1e-5)
    assert (r["avg_reward"], r["reward_var"]) == pytest.approx((4.0, 24.0))  # 10, -2, 4: ddof 0
    assert (r["avg_steps"], r["step_var"]) == pytest.approx((4.0, 8 / 3))  # 4, 2, 6
    assert (r["avg_reward_success"], r["reward_var_success"]) == (10.0, 0.0)
    assert (r["avg_steps_success"], r["step_var_success"]) == (5.0, 1.0)
    none = table3([dict(trials[1])])
    assert none["avg_reward_success"] is None and none["step_var_success"] is None


def test_iqm_hand_values():
    assert stats.iqm([1, 2, 3, 4, 5, 6, 7, 100]) == 4.5  # the middle half: 3, 4, 5, 6
    assert stats.iqm([[1, 2], [np.nan, 3], [4, np.inf]]) == 2.5  # non-finite left out: 1, 2, 3, 4
    assert math.isnan(stats.iqm([np.nan]))


def test_bootstrap_hand_values():
    x = np.array([[0.0, 10.0], [1.0, 20.0], [2.0, 30.0], [3.0, 40.0]])
    point, lo, hi = stats.stratified_bootstrap_ci(x, "mean", reps=4, rng=np.random.default_rng(0))
    assert point == 13.25
    # the 4 replicates by hand: each column resampled with its own indices from rng.integers(0, 4, (4, 4, 2))
    idx = np.random.default_rng(0).integers(0, 4, size=(4, 4, 2))
    reps = np.array([np.mean([x[idx[r, :, k], k] for k in range(2)]) for r in range(4)])
    assert (lo, hi) == pytest.approx(tuple(np.percentile(reps, [2.5, 97.5])), rel=1e-12)
    assert stats.stratified_bootstrap_ci(x[:, 0], "iqm", reps=4)[0] == 1.5
    assert stats.stratified_bootstrap_ci(x[:, 0], lambda a: a.max(axis=(-2, -1)), reps=4)[0] == 3.0
    one = stats.stratified_bootstrap_ci([[5.0, 6.0]])
    assert one[0] == 5.5 and math.isnan(one[1]) and math.isnan(one[2])


def test_bootstrap_level_is_the_confidence():
    x = np.arange(10.0)
    lo90, hi90 = stats.stratified_bootstrap_ci(x, reps=500, confidence=0.9, rng=np.random.default_rng(1))[1:]
    idx = np.random.default_rng(1).integers(0, 10, size=(500, 10, 1))
    reps = x[idx[..., 0]].mean(axis=1)
    assert (lo90, hi90) == pytest.approx(tuple(np.percentile(reps, [5, 95])), rel=1e-12)
    # the default generator is seed 0 and the default level 95 %
    idx = np.random.default_rng(0).integers(0, 10, size=(2000, 10, 1))
    reps = x[idx[..., 0]].mean(axis=1)
    assert stats.stratified_bootstrap_ci(x)[1:] == pytest.approx(tuple(np.percentile(reps, [2.5, 97.5])), rel=1e-12)


def test_bootstrap_defaults_are_2000_resamples_of_seed_0_and_two_runs_have_an_interval():
    x = np.array([0.805, 0.808, 0.515, 0.286, 0.054, 0.383, 0.408, 0.045, 0.049, 0.999, 0.652])
    idx = np.random.default_rng(0).integers(0, len(x), size=(2000, len(x)))
    want = tuple(np.percentile(x[idx].mean(axis=1), [2.5, 97.5]))
    assert stats.stratified_bootstrap_ci(x)[1:] == pytest.approx(want, rel=1e-12)
    assert stats.stratified_bootstrap_ci(x, reps=2001)[1:] != stats.stratified_bootstrap_ci(x)[1:]
    assert stats.stratified_bootstrap_ci(x, rng=np.random.default_rng(1))[1:] != stats.stratified_bootstrap_ci(x)[1:]
    point, lo, hi = stats.stratified_bootstrap_ci([0.2, 0.8])  # two runs: resampled, an interval
    assert point == 0.5 and lo == pytest.approx(0.2) and hi == pytest.approx(0.8)


def test_probability_of_improvement_hand_values():
    # task 1: pairs (3>1, 3>2, 1=1, 1<2): (2 + 0.5) / 4; task 2: all greater, 1
    x, y = [[3.0, 1.0], [5.0]], [[1.0, 2.0], [4.0, 0.0]]
    point, lo, hi = stats.probability_of_improvement(x, y, reps=3, rng=np.random.default_rng(2))
    assert point == (0.625 + 1.0) / 2
    rng = np.random.default_rng(2)
    per_task = []
    for a, b in zip(x, y):
        a, b = np.asarray(a), np.asarray(b)
        ra, rb = a[rng.integers(0, len(a), size=(3, len(a)))], b[rng.integers(0, len(b), size=(3, len(b)))]
        per_task.append([np.mean([(u > v) + 0.5 * (u == v) for u in ra[r] for v in rb[r]]) for r in range(3)])
    samples = np.mean(per_task, axis=0)
    assert (lo, hi) == pytest.approx(tuple(np.percentile(samples, [2.5, 97.5])), rel=1e-12)
    default = stats.probability_of_improvement(x, y, reps=3, confidence=0.5)
    assert default[0] == point and default[1] <= default[2]


def test_probability_of_improvement_defaults_are_2000_resamples_of_seed_0_at_95_percent():
    # enough distinct runs that 2,001 resamples or another level would move the percentiles
    x = [[0.805, 0.808, 0.515, 0.286, 0.054, 0.383, 0.408], [0.045, 0.049, 0.999, 0.652, 0.235, 0.435]]
    y = [[0.974, 0.898, 0.844, 0.392, 0.493, 0.677], [0.061, 0.556, 0.271, 0.88, 0.064, 0.679, 0.87]]
    assert stats.probability_of_improvement(x, y, reps=2001)[1:] != stats.probability_of_improvement(x, y)[1:]
    rng = np.random.default_rng(0)
    per_task = []
    for a, b in zip(x, y):
        a, b = np.asarray(a), np.asarray(b)
        ra, rb = a[rng.integers(0, len(a), size=(2000, len(a)))], b[rng.integers(0, len(b), size=(2000, len(b)))]
        per_task.append(((ra[:, :, None] > rb[:, None, :]) + 0.5 * (ra[:, :, None] == rb[:, None, :])).mean(axis=(1, 2)))
    want = tuple(np.percentile(np.mean(per_task, axis=0), [2.5, 97.5]))
    assert stats.probability_of_improvement(x, y)[1:] == pytest.approx(want, rel=1e-12)


def test_probability_of_improvement_undefined_cases():
    nan3 = [stats.probability_of_improvement([[1.0]], [[2.0], [3.0]]),
            stats.probability_of_improvement([], []), stats.probability_of_improvement([[1.0], []], [[0.0], [1.0]])]
    assert all(math.isnan(v) for r in nan3 for v in r)
    point, lo, hi = stats.probability_of_improvement([[1.0]], [[0.0]])  # one run each: no interval
    assert point == 1.0 and math.isnan(lo) and math.isnan(hi)
    point, lo, hi = stats.probability_of_improvement([[1.0]], [[0.0, 2.0]], reps=50)  # Y has two runs
    assert point == 0.5 and not math.isnan(lo) and lo <= hi
    point, lo, hi = stats.probability_of_improvement([[0.0, 2.0]], [[1.0]], reps=50)  # X has two runs
    assert point == 0.5 and not math.isnan(lo) and lo <= hi


def test_smooth_hand_values():
    assert stats.smooth([1.0, 3.0, 5.0, 7.0], 2).tolist() == [1.0, 2.0, 4.0, 6.0]
    assert stats.smooth([1.0, 3.0, 5.0], 0).tolist() == [1.0, 3.0, 5.0]  # a window under 1 is 1
    assert stats.smooth([1.0, 3.0, 5.0], 5).tolist() == [1.0, 2.0, 3.0]
    assert stats.smooth([], 3).size == 0


@pytest.mark.parametrize("n, window", [(0, 1), (3, 1), (4, 1), (5, 1), (49, 9), (50, 10), (1000, 100), (10_000, 100)])
def test_effective_window_hand_values(n, window):
    assert stats.effective_window(n, stats.ConvergenceParams(window=100, min_windows=5)) == window


def test_convergence_episode_hand_values():
    # window 2 (10 episodes / 5): smoothed 0, 0, 0, 0, 5, 10, 10, 10, 10, 10; band 0.1 * 10 = 1
    returns = [0, 0, 0, 0, 10, 10, 10, 10, 10, 10]
    c = stats.convergence_episode(list(range(100, 110)), returns, stats.ConvergenceParams(window=2))
    assert c == {"episode": 105, "final_level": 10.0, "band": 1.0, "window": 2}
    # settling only inside the last window is no evidence
    late = stats.convergence_episode(list(range(10)), [0] * 9 + [10], stats.ConvergenceParams(window=2))
    assert late["episode"] is None and late["final_level"] == 5.0
    # exactly at the band's edge counts as inside
    edge = stats.convergence_episode(list(range(10)), [9.0] + [10.0] * 9, stats.ConvergenceParams(window=1, band=1.0))
    assert edge["episode"] == 0 and edge["band"] == 1.0
    flat = stats.convergence_episode([3, 4, 5, 6, 7], [2.0] * 5, stats.ConvergenceParams(window=1))
    assert flat == {"episode": 3, "final_level": 2.0, "band": 0.0, "window": 1}
    empty = stats.convergence_episode([], [])
    assert empty["episode"] is None and empty["window"] == 0 and math.isnan(empty["final_level"])
    assert set(empty) == set(c) and math.isnan(empty["band"])
    # the same curve at a hundredth of the scale: the band scales with it (no absolute slack)
    small = stats.convergence_episode(list(range(100, 110)), [v / 100 for v in returns], stats.ConvergenceParams(window=2))
    assert small["episode"] == 105 and small["band"] == pytest.approx(0.01)


# ------------------------------------------------------------------------- geometry
def test_cylinder_sdf_hand_values():
    centre = _t(0.0, 0.0, 1.0)
    p = _t(0.5, 0.0, 1.0, 0.0, 0.3, 1.0, 0.0, 0.0, 1.6, 0.5, 0.0, 1.8, 0.05, 0.0, 1.0, 0.0, 0.0, 1.45).reshape(6, 3)
    # beside it in x and in y, above its cap, off its rim (radial 0.4 and vertical 0.3), inside nearer
    # the side, inside nearer the cap (radius 0.1, half height 0.5)
    got = geometry.cylinder_sdf(p, centre, 0.1, 0.5)
    assert got.tolist() == pytest.approx([0.4, 0.2, 0.1, math.hypot(0.4, 0.3), -0.05, -0.05], abs=1e-12)


def test_segment_cylinder_distance_hand_values():
    # a segment from (0.5, -1, 1) to (0.5, 1, 1) passes the cylinder's axis at 0.5: distance 0.5 - 0.1;
    # one from (0.3, 0.2, 1) to (0.9, 0.8, 1) is nearest at its first end: |(0.3, 0.2)| - 0.1
    seg = _t(0.5, -1.0, 1.0, 0.5, 1.0, 1.0, 0.3, 0.2, 1.0, 0.9, 0.8, 1.0).reshape(1, 2, 2, 3)
    centres = _t(0.0, 0.0, 1.0, 5.0, 0.0, 1.0).reshape(1, 2, 3)
    got = geometry.segment_cylinder_distance(seg, centres, 0.1, 0.5)
    assert got.shape == (1, 2, 2)
    assert got[0, :, 0].tolist() == pytest.approx([0.4, math.hypot(0.3, 0.2) - 0.1], abs=1e-6)
    assert got[0, 0, 1].item() == pytest.approx(4.4, abs=1e-6)
    capsules = geometry.arm_obstacle_distance(seg, _t(0.05, 0.02), centres, 0.1, 0.5)
    assert capsules[0, :, 0].tolist() == pytest.approx([0.35, math.hypot(0.3, 0.2) - 0.12], abs=1e-6)


def test_table_slabs_hand_values():
    table = {"x": [-1.0, 1.0], "y": [-0.5, 0.5], "top_z": 0.0, "thickness": 0.1, "hole_half_width": 0.2}
    assert geometry.table_slabs(table) == [((0.0, 0.35, -0.05), (1.0, 0.15, 0.05)), ((0.0, -0.35, -0.05), (1.0, 0.15, 0.05)),
                                           ((-0.6, 0.0, -0.05), (0.4, 0.2, 0.05)), ((0.6, 0.0, -0.05), (0.4, 0.2, 0.05))]
    assert geometry.table_slabs(dict(table, hole_half_width=0.0)) == [((0.0, 0.0, -0.05), (1.0, 0.5, 0.05))]
    # an opening as wide as the table in y leaves only the slabs beside it in x
    assert [c for c, _ in geometry.table_slabs(dict(table, hole_half_width=0.5))] == [(-0.75, 0.0, -0.05),
                                                                                       (0.75, 0.0, -0.05)]


def test_table_clearance_hand_values():
    table = {"top_z": 0.1, "hole_half_width": 0.2}
    # capsule 0 lies over the opening (ignored), capsule 1 slopes from z 0.5 down to 0.3 outside it
    seg = _t(0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.5, 0.0, 0.5, 0.9, 0.0, 0.3).reshape(1, 2, 2, 3)
    assert geometry.table_clearance(seg, _t(0.05, 0.04), table).tolist() == pytest.approx([0.3 - 0.04 - 0.1])
    over_hole = _t(0.0, 0.0, 0.0, 0.1, 0.1, 0.0).reshape(1, 1, 2, 3)
    assert geometry.table_clearance(over_hole, _t(0.05), table).tolist() == [9.0]
    # a point just outside the opening in x or y only counts
    edge = _t(0.25, 0.0, 0.3, 0.25, 0.0, 0.3, 0.0, -0.25, 0.2, 0.0, -0.25, 0.2).reshape(1, 2, 2, 3)
    assert geometry.table_clearance(edge, _t(0.0, 0.0), table).tolist() == pytest.approx([0.1])


def test_table_clearance_reads_the_opening_in_x_and_y_and_samples_the_whole_segment():
    table = {"top_z": 0.1, "hole_half_width": 0.2}
    # over the opening in x and y, high above it: ignored; beside it in y, low (z 0.15 below the
    # opening's half width, so reading z for y would call it over the opening): counted
    high = _t(0.0, 0.0, 0.5, 0.1, 0.1, 0.6).reshape(1, 1, 2, 3)
    assert geometry.table_clearance(high, _t(0.0), table).tolist() == [9.0]
    low = _t(0.0, 0.25, 0.15, 0.1, 0.25, 0.15).reshape(1, 1, 2, 3)
    assert geometry.table_clearance(low, _t(0.0), table).tolist() == pytest.approx([0.05])
    # lowest at its first end, not its last
    rising = _t(0.5, 0.0, 0.3, 0.9, 0.0, 0.5).reshape(1, 1, 2, 3)
    assert geometry.table_clearance(rising, _t(0.0), table).tolist() == pytest.approx([0.2])
    # from the base (over an opening of half width 0.23) out to x 1, rising as z = 0.1 + x: the lowest
    # point counted is the first of the 21 samples (spacing 1/20) outside the opening, x 0.25
    out = _t(0.0, 0.0, 0.1, 1.0, 0.0, 1.1).reshape(1, 1, 2, 3)
    got = geometry.table_clearance(out, _t(0.0), {"top_z": 0.0, "hole_half_width": 0.23})
    assert got.tolist() == pytest.approx([0.35], abs=1e-12)


def test_segment_cylinder_distance_is_within_a_hundredth_of_a_millimetre_wherever_the_minimum_lies():
    # an upper arm's length (0.73 m) passing 2 cm from a cylinder's side, its nearest point swept along
    # it: the two rounds of sampling leave a second-order error under 1e-5 m
    t0 = torch.linspace(0.0, 1.0, 201, dtype=torch.float64)
    a = torch.stack([torch.full_like(t0, 0.12), -0.73 * t0, torch.ones_like(t0)], -1)
    seg = torch.stack([a, a + _t(0.0, 0.73, 0.0)], 1)[:, None]  # (201, 1, 2, 3)
    centres = _t(0.0, 0.0, 1.0).expand(201, 1, 3)
    err = geometry.segment_cylinder_distance(seg, centres, 0.1, 0.5)[:, 0, 0] - 0.02
    assert err.min().item() >= -1e-12 and err.max().item() < 1e-5


# ------------------------------------------------------------------------- the step kernels (eager)
def _kernel_cfg(**overrides):
    from dynarm.config import load_task_config

    # IK constants unlike each other, so that one passed for another shows
    base = {"ik": {"gain": 2.0, "v_max": 0.3, "damping": 0.1, "w_max": 0.5}, "a_max": 0.8, "dt": 0.04}
    return load_task_config("DynArmEnv2", {**base, **overrides})


def _kernel_inputs(n=3):
    from dynarm import arm

    g = torch.Generator().manual_seed(5)
    q = arm.Q_MIN.float() + (arm.Q_MAX - arm.Q_MIN).float() * (0.3 + 0.4 * torch.rand(n, 6, generator=g))
    frames = arm.forward_kinematics(q)
    target = arm.ee_position(frames) + 0.3 * (torch.rand(n, 3, generator=g) - 0.5)
    action = 2 * torch.rand(n, 6, generator=g) - 1
    obstacle_pos = torch.tensor([[0.5, 0.2, 0.3], [0.4, -0.3, 0.3]]).expand(n, 2, 3).clone()
    obstacle_vel = torch.tensor([[0.0, 0.1, 0.0], [0.1, 0.0, 0.0]]).expand(n, 2, 3).clone()
    r_hold = torch.eye(3).expand(n, 3, 3).clone()  # an orientation to hold unlike the tip's
    return q, frames, target, action, torch.full((n,), 0.4), r_hold, obstacle_pos, obstacle_vel


@pytest.mark.parametrize("overrides", [{}, {"ik_orientation": "hold"}, {"guidance": False},
                                       {"guide": "field"}, {"guide": "residual", "guidance": False},
                                       {"guide": "residual", "residual_scale": 0.25},
                                       {"guide": "residual", "residual_scale": 0.25, "residual_near": 0.6,
                                        "residual_scale_near": 0.9}])
def test_plan_is_the_ik_and_the_guided_step_of_the_config(overrides):
    from dynarm import arm
    from dynarm.task import field, kernels

    cfg = _kernel_cfg(**overrides)
    q, frames, target, action, rate, r_hold, pos, vel = _kernel_inputs()
    q_min, q_max = arm.Q_MIN.float(), arm.Q_MAX.float()
    d_tar, qdot_inv, q_next, qdot = kernels.plan(frames, q, action, target, rate, r_hold, q_min, q_max, pos, vel, cfg=cfg)
    assert torch.allclose(d_tar, (arm.ee_position(frames) - target).norm(dim=-1))
    hold = r_hold if cfg["ik_orientation"] == "hold" else None
    expect_inv = arm.dls_velocity(frames, target, gain=2.0, v_max=0.3, damping=0.1, qdot_max=0.8,
                                  orientation_target=hold, w_max=0.5)
    assert torch.allclose(qdot_inv, expect_inv)
    fv = field.field_velocity(frames, target, pos, cfg, field.FieldParams(), vel)
    r, g, a = rate[:, None], torch.clamp(d_tar / 0.1, max=1.0)[:, None], action * 0.8
    if not cfg["guidance"] and cfg["guide"] != "residual":
        expect = a
    elif cfg["guide"] == "ik":
        expect = (qdot_inv * (1 - r) + a * r) * g
    elif cfg["guide"] == "field":
        expect = fv * (1 - r) + a * r * g
    else:  # the residual: the rate applies only with guidance; the share may rise near the cylinders
        share = torch.full((len(q), 1), cfg["residual_scale"])
        if cfg["residual_near"]:
            from dynarm.task import geometry

            d = geometry.d_obs(frames, pos, cfg)
            assert (d < 0.6).any() and (d > 0).all()  # the inputs reach into the band and not to contact
            share = 0.25 + 0.65 * (1 - d / 0.6).clamp(0, 1)[:, None]
        expect = field.bound(fv + share * a * (r if cfg["guidance"] else 1.0) * g, 0.8)
    expect_q = torch.clamp(q + expect * 0.04, q_min, q_max)
    assert torch.allclose(q_next, expect_q, atol=1e-6)
    assert torch.allclose(qdot, (expect_q - q) / 0.04, atol=1e-4)


def test_measure_and_reward_of_the_kernels():
    from dynarm import arm
    from dynarm.task import kernels

    cfg = _kernel_cfg()
    q, _, target, _, _, _, pos, _ = _kernel_inputs()
    k = kernels.StepKernels(cfg, rewards.reward_table(cfg), compile=False)
    assert k.compiled is False
    frames, ee, d_tar, d_obs = k.measure(q, target, pos)
    assert torch.allclose(frames, arm.forward_kinematics(q)) and torch.allclose(ee, arm.ee_position(frames))
    assert torch.allclose(d_tar, (ee - target).norm(dim=-1))
    assert torch.allclose(d_obs, geometry.d_obs(frames, pos, cfg))
    success, collision = torch.tensor([True, False, False]), torch.tensor([False, True, False])
    qdot = torch.full((3, 6), 0.5)
    action = torch.tensor([[1.0, 0, 0, 0, 0, 0], [0.5] * 6, [0.0] * 6])
    out = k.reward(d_tar + 0.01, d_tar, d_obs, success, collision, qdot, ee - torch.tensor([0.0, 0.03, 0.04]), ee, action)
    assert torch.allclose(out["R_action"], torch.tensor([-1 / 6, -0.25, 0.0]))  # -mean(a^2), the action passed
    assert torch.allclose(out["R_detour"], -(0.05 - 0.01) * torch.ones(3), atol=1e-6)  # path 0.05, progress 0.01
    b = (torch.tanh(5.0 * (d_obs - 0.2)) + 1) / 2
    r_t = 0.01 * torch.where(d_tar > 0.1, 1.0, 0.1 / d_tar) - 1 / (1 + d_obs) ** 2 + torch.tensor([30.0, -15.0, 0.0])
    assert torch.allclose(out["R_t"], r_t, atol=1e-6)
    assert torch.allclose(out["reward"], b * r_t + (1 - b) * -6 * math.tanh(0.25), atol=1e-6)


def test_step_kernels_bind_the_config_to_each_kernel_and_compile_each_once_with_static_shapes(monkeypatch):
    from dynarm import arm
    from dynarm.task import kernels
    from dynarm.task.obstacles import fold_path

    cfg = _kernel_cfg(guide="residual")
    table = rewards.reward_table(cfg)
    q, frames, target, action, rate, r_hold, pos, vel = _kernel_inputs()
    plan_args = (frames, q, action, target, rate, r_hold, arm.Q_MIN.float(), arm.Q_MAX.float(), pos)
    fold_args = (pos, vel, pos.clone(), torch.tensor([False, True, False]))
    fold_kw = {"substeps": 3, "h": 0.01, "half": 0.2}
    expect_plan = kernels.plan(*plan_args, vel, cfg=cfg)
    expect_fold = fold_path(*fold_args, **fold_kw)
    compiled = []

    def fake_compile(fn, **kwargs):  # records what would be compiled; runs it as it is
        compiled.append((fn, kwargs))
        return lambda *args, **kw: fn(*args, **kw)

    monkeypatch.setattr(torch, "compile", fake_compile)
    for compile in (False, True):
        k = kernels.StepKernels(cfg, table, compile=compile)
        got_plan = k.plan(*plan_args, obstacle_vel=vel)  # a keyword argument reaches the kernel
        assert all(torch.equal(a, b) for a, b in zip(got_plan, expect_plan, strict=True))
        got_fold = k.fold(*fold_args, **fold_kw)
        assert all(torch.equal(a, b) for a, b in zip(got_fold, expect_fold, strict=True))
    # compile=True compiled each of the four kernels once, with static shapes
    assert len(compiled) == 4 and all(kw == {"dynamic": False} for _, kw in compiled)
    bound = [getattr(fn, "func", fn) for fn, _ in compiled]
    assert bound == [kernels.plan, kernels.measure, kernels.reward, fold_path]
    assert [fn.keywords for fn, _ in compiled[:3]] == [{"cfg": cfg}, {"cfg": cfg}, {"cfg": cfg, "table": compiled[2][0].keywords["table"]}]
    assert [t.name for t in compiled[2][0].keywords["table"]] == [t.name for t in table]


def test_compiled_kernels_fall_back_to_eager_once_with_a_warning():
    from dynarm.task import kernels

    cfg = _kernel_cfg()
    k = kernels.StepKernels(cfg, rewards.reward_table(cfg), compile=True)
    assert k.compiled is True and isinstance(k.reward, kernels._Compiled)
    values = (_t(0.3), _t(0.2), _t(0.1), torch.tensor([False]), torch.tensor([False]), torch.zeros(1, 6), torch.zeros(1, 3),
              torch.zeros(1, 3), torch.zeros(1, 6))
    expect = k.reward.eager(*values)

    def broken(*args, **kwargs):
        raise OSError("no compiler\nsecond line")

    k.reward.fn = broken
    with pytest.warns(RuntimeWarning, match=r"^torch.compile failed \(OSError: no compiler\); the env's step math runs eagerly$"):
        out = k.reward(*values)
    assert k.compiled is False and out.keys() == expect.keys()
    assert all(torch.equal(out[key], expect[key]) for key in out)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        k._fall_back(OSError("again"))  # once eager, no second warning
    assert k.compiled is False and not caught

    def wrong(*args, **kwargs):
        raise ValueError("a bug, not a compiler")

    k2 = kernels.StepKernels(cfg, rewards.reward_table(cfg), compile=True)
    k2.measure.fn = wrong
    with pytest.raises(ValueError, match="a bug"):
        k2.measure(torch.zeros(1, 6), torch.zeros(1, 3), torch.zeros(1, 2, 3))
    assert k2.compiled is True
    assert kernels._is_compile_error(OSError()) and not kernels._is_compile_error(ValueError())


# ------------------------------------------------------------------------- what the geometry/kernels re-run left
def test_geometry_makes_its_tensors_on_the_device_of_its_inputs():
    # The meta device computes shapes only and refuses to mix with another device's tensors, so a
    # helper tensor made on the default device (CPU) instead of the inputs' fails here as on CUDA.
    from dynarm import arm

    cfg = _kernel_cfg()
    meta = {"device": "meta", "dtype": torch.float64}
    q, centres, seg = torch.empty(4, 6, **meta), torch.empty(4, 2, 3, **meta), torch.empty(4, 3, 2, 3, **meta)
    assert geometry.segment_cylinder_distance(seg, centres, 0.1, 0.2).shape == (4, 3, 2)
    assert geometry.table_clearance(seg, torch.empty(3, **meta), cfg["table"]).shape == (4,)
    frames = arm.forward_kinematics(q)
    assert geometry.obstacle_distances(frames, centres, cfg).shape == (4, 6, 2)
    assert geometry.obstacle_distances(frames, centres, dict(cfg, ee_only=True)).shape == (4, 1, 2)
    assert geometry.start_clearance(q, centres, cfg).device.type == "meta"


def test_table_clearance_keeps_the_segments_dtype():
    # float64 throughout: samples at k/20 that are not binary fractions (here 6/20) move by ~1e-8 m
    # if made in float32. From the base out to x 1 rising as z = 0.1 + x, over an opening of half
    # width 0.28: the lowest point counted is the sample at x 0.3.
    out = _t(0.0, 0.0, 0.1, 1.0, 0.0, 1.1).reshape(1, 1, 2, 3)
    got = geometry.table_clearance(out, _t(0.0), {"top_z": 0.0, "hole_half_width": 0.28})
    assert got.dtype == torch.float64 and abs(got.item() - 0.4) < 1e-15
    # float32 segments stay float32 whatever the radii's dtype
    assert geometry.table_clearance(out.float(), _t(0.0), {"top_z": 0.0, "hole_half_width": 0.28}).dtype == torch.float32


@pytest.mark.parametrize("edge", [(0.3, 0.0), (0.3, 0.1), (0.0, -0.3), (-0.1, 0.3)])
def test_the_openings_edge_belongs_to_the_table(edge):
    # a capsule standing exactly on the opening's edge in x or in y (and inside it in the other) is
    # over the table: its lowest point, z 0.4, counts
    x, y = edge
    seg = _t(x, y, 0.6, x, y, 0.4).reshape(1, 1, 2, 3)
    got = geometry.table_clearance(seg, _t(0.0), {"top_z": 0.1, "hole_half_width": 0.3})
    assert got.tolist() == pytest.approx([0.3], abs=1e-12)


@pytest.mark.parametrize("overrides, field_calls", [({}, 0), ({"guidance": False}, 0), ({"guide": "field"}, 1),
                                                    ({"guide": "field", "guidance": False}, 0), ({"guide": "residual"}, 1),
                                                    ({"guide": "residual", "guidance": False}, 1)])
def test_plan_computes_the_potential_field_only_for_the_steps_that_use_it(monkeypatch, overrides, field_calls):
    # the field costs about as much as the IK step; the IK guide and the unguided field never read it
    from dynarm import arm
    from dynarm.task import field, kernels

    calls = []
    real = field.field_velocity
    monkeypatch.setattr(field, "field_velocity", lambda *a, **kw: calls.append(1) or real(*a, **kw))
    q, frames, target, action, rate, r_hold, pos, vel = _kernel_inputs()
    kernels.plan(frames, q, action, target, rate, r_hold, arm.Q_MIN.float(), arm.Q_MAX.float(), pos, vel,
                 cfg=_kernel_cfg(**overrides))
    assert len(calls) == field_calls


def test_eager_kernels_receive_every_positional_and_keyword_argument():
    from dynarm.task import kernels

    cfg = _kernel_cfg()
    q, _, target, _, _, _, pos, _ = _kernel_inputs()
    expect = kernels.measure(q, target, pos, cfg=cfg)

    def broken(*args, **kwargs):
        raise OSError("no compiler")

    eager = kernels.StepKernels(cfg, rewards.reward_table(cfg), compile=True)
    eager.compiled = False  # after a fall-back: every call goes to the eager kernel
    falling = kernels.StepKernels(cfg, rewards.reward_table(cfg), compile=True)
    falling.measure.fn = broken  # the call that falls back runs the eager kernel itself
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        for k in (eager, falling):
            got = k.measure(q, target, obstacle_pos=pos)
            assert all(torch.equal(a, b) for a, b in zip(got, expect, strict=True))


def test_the_fall_back_warning_points_at_the_caller_and_quotes_200_characters_of_the_error():
    from dynarm.task import kernels

    cfg = _kernel_cfg()
    q, _, target, _, _, _, pos, _ = _kernel_inputs()
    k = kernels.StepKernels(cfg, rewards.reward_table(cfg), compile=True)

    def broken(*args, **kwargs):
        raise OSError("x" * 199 + "yz\nsecond line")

    k.measure.fn = broken
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        k.measure(q, target, pos)
    (w,) = caught
    # the line that stepped (here, this file), not the kernels' own; under the mutation check
    # (`nox -s mutants`) mutmut's trampoline stands between the two, one frame in
    assert w.filename == __file__ or w.filename.endswith(os.path.join("mutmut", "mutation", "trampoline.py"))
    assert not w.filename.endswith("kernels.py")
    assert str(w.message).startswith("torch.compile failed (OSError: " + "x" * 199 + "y); ")


# ------------------------------------------------------------------------- the suite's scenarios
# Scenarios 0-5 of each set for DynArmEnv2, recorded once from the generator: per array, the sum over
# each scenario of value x (its 1-based position in the flattened array). A change to the generator
# changes the scenes that every recorded suite result was measured on, so it must show here.
SCENARIO_SUMS = {
    'paper': {'q0': [0.9713601384, 0.9350828179, 0.8808940519, 0.8307367535, 1.2197268066, 0.9030246491], 'target': [0.2496516414, 0.3457041471, 0.3633247693, 0.3848090889, 0.2870715856, 0.2268800258], 'obstacle_pos': [5.6757912743, 5.3459442343, 5.683906106, 5.4870182195, 5.6692967656, 5.7927312884], 'obstacle_vel': [0.5502981741, 0.4341992455, 0.5879564058, -0.2072502068, -0.0767617065, -0.8240529405]},
    'crossing': {'q0': [0.6459831918, 0.6427820885, 1.3331340024, 0.4684119797, 1.3097525613, 0.6452938968], 'target': [0.2225784427, 0.3741815024, 0.2502246919, 0.3080472908, 0.3429310665, 0.3195606938], 'obstacle_pos': [1.1325946713, 3.067718676, -0.5091845333, 0.2753132667, 1.1946972986, 3.3999938304], 'obstacle_vel': [0.4294076713, -0.3983976499, 0.7095617345, 0.8264557608, 0.5631930898, -0.5802445307]},
    'fast': {'q0': [0.4767197534, 0.8781223008, 0.5568862519, 0.9552217086, 1.3220880216, 0.5983128187], 'target': [0.3752563496, 0.2326619289, 0.22128989, 0.2581203498, 0.2964741951, 0.1830755426], 'obstacle_pos': [4.7332703092, -1.5308915471, -0.8402994288, 0.0763900727, -0.0892672761, 3.022585368], 'obstacle_vel': [-2.4265726938, 1.1432477088, 2.5194369972, 0.7975824295, 3.3296046529, -1.3314347254]},
    'scattered': {'q0': [0.6657627462, 1.1008704164, 0.77636127, 0.8791736128, 0.5835028797, 0.902018567], 'target': [0.2169697126, 0.3999973748, 0.3270387245, 0.3132159938, 0.3947882197, 0.3015656175], 'obstacle_pos': [1.4718206516, 4.1831477089, 0.6798074017, 1.7810987255, 1.3194827555, 2.1136095772], 'obstacle_vel': [0.0346504837, -0.2248917744, -0.1680503949, -0.0583063465, 0.0325053366, 0.0932040133]},
    'wide': {'q0': [-0.0649084735, 1.6977155909, -1.7689826501, -0.1036585293, -0.4207735367, -0.2697964901], 'target': [1.0022925343, 1.3563259685, 1.7455717097, 1.477894889, 1.7580333349, 0.0339086871], 'obstacle_pos': [4.2097307459, 6.3723952871, 5.4798934306, 4.818451748, 4.7167160498, 2.3788538699], 'obstacle_vel': [-0.7569103075, -0.7266092255, -0.9196362885, -0.7077715981, -0.3058613601, 0.3531601465]},
}


@pytest.mark.parametrize("name", list(SCENARIO_SUMS))
def test_suite_scenarios_are_the_recorded_ones(name):
    from dynarm.config import load_task_config
    from dynarm.task.suite import get_set

    s = get_set(name, load_task_config("DynArmEnv2"))(range(6))
    for key, sums in SCENARIO_SUMS[name].items():
        x = s[key].numpy().reshape(6, -1)
        assert s[key].dtype == torch.float64
        assert (x * np.arange(1, x.shape[1] + 1)).sum(1).tolist() == pytest.approx(sums, abs=1e-8), key


def test_suite_indices_of_any_shape_are_read_flattened_and_negative_ones_refused():
    from dynarm.config import load_task_config
    from dynarm.task.suite import get_set

    crossing = get_set("crossing", load_task_config("DynArmEnv2"))
    flat, square = crossing([0, 1, 2, 3]), crossing(np.arange(4).reshape(2, 2))
    assert all(torch.equal(flat[k], square[k]) for k in flat)
    with pytest.raises(ValueError, match=r"^scenario indices must be >= 0, got \[3, -1\]$"):
        crossing([3, -1])


# ------------------------------------------------------------------------- statistics: inputs and edges
def test_statistics_read_none_as_a_missing_value():
    # scores arrive as lists with None for a run without the metric: None is NaN (float dtype), not an error
    assert stats.iqm([1.0, None, 3.0, 5.0]) == 3.0  # finite 1, 3, 5: trim_mean cuts int(0.75) = 0 each end
    assert all(math.isnan(v) for v in stats.stratified_bootstrap_ci([1.0, None, 3.0], reps=5))
    assert stats.probability_of_improvement([[1.0, None]], [[0.0]], reps=5)[0] == 0.5  # NaN beats nothing
    assert stats.probability_of_improvement([[1.0]], [[0.0, None]], reps=5)[0] == 0.5
    smoothed = stats.smooth([1.0, None], 1)
    assert smoothed[0] == 1.0 and math.isnan(smoothed[1])


def test_iqm_of_nothing_finite_is_nan_without_a_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # scipy warns on an empty sample; iqm must not ask it
        assert math.isnan(stats.iqm([np.nan, np.inf]))


def test_probability_of_improvement_is_undefined_when_a_task_has_no_runs():
    # other tasks with two runs each must not make the empty one resampled (or averaged in)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = stats.probability_of_improvement([[1.0, 2.0], []], [[0.0, 1.0], [1.0, 2.0]], reps=5)
    assert all(math.isnan(v) for v in got)


def test_smooth_differences_are_exact_for_small_values():
    # the running sum starts at 0: values far below 1 keep their digits (a start of 1 would round them away)
    e = 2.0**-70  # powers of two: every sum and halving below is exact
    assert stats.smooth([e, 3 * e], 1).tolist() == [e, 3 * e]
    assert stats.smooth([e, 3 * e], 2).tolist() == [e, 2 * e]


def test_convergence_boundaries_hand_values():
    # a deviation of exactly band + 1e-12 (the slack for rounding) still counts as inside:
    # range 1, band (1 - 1e-12) x 1, first point 1 from the final level 0
    at_slack = stats.convergence_episode(list(range(5)), [1.0, 0.0, 0.0, 0.0, 0.0],
                                         stats.ConvergenceParams(window=1, band=1.0 - 1e-12))
    assert at_slack["episode"] == 0
    # settling exactly at the start of the last window (window 1: the last episode) is converged
    last = stats.convergence_episode(list(range(10, 15)), [0.0, 0.0, 0.0, 0.0, 10.0], stats.ConvergenceParams(window=1))
    assert last == {"episode": 14, "final_level": 10.0, "band": 1.0, "window": 1}


# ------------------------------------------------------------------------- the step kernels: look-ahead, limits
def _mid_arm():
    from dynarm import arm

    q = ((arm.Q_MIN + arm.Q_MAX) / 2).float()[None]
    frames = arm.forward_kinematics(q)
    return q, frames, arm.ee_position(frames)[0]


def test_plan_moves_the_field_cylinders_by_their_look_ahead():
    from dynarm import arm
    from dynarm.task import field, kernels

    cfg = _kernel_cfg(guide="field")
    q, frames, tip = _mid_arm()
    # a cylinder 0.2 m beside the tip's surface, coming at 1 m/s: only 0.1 s later is it inside the field's d0
    pos = torch.stack([tip + torch.tensor([0.075 + 0.2, 0.0, 0.0]), torch.tensor([2.0, 2.0, float(tip[2])])])[None]
    vel = torch.tensor([[[-1.0, 0.0, 0.0], [0.0, 0.0, 0.0]]])
    target = (tip + torch.tensor([0.0, 0.0, -0.2]))[None]
    lookahead = field.FieldParams().lookahead
    ahead = field.field_velocity(frames, target, pos + lookahead * vel, cfg, field.FieldParams())
    assert not torch.allclose(ahead, field.field_velocity(frames, target, pos, cfg, field.FieldParams()), atol=1e-3)
    q_min, q_max = arm.Q_MIN.float(), arm.Q_MAX.float()
    # rate 0: the executed step is the field's velocity alone
    _, _, q_next, qdot = kernels.plan(frames, q, torch.zeros(1, 6), target, torch.zeros(1), torch.eye(3)[None],
                                      q_min, q_max, pos, vel, cfg=cfg)
    assert torch.allclose(qdot, ahead, atol=1e-5)


def test_plan_clips_the_step_to_each_joints_limits():
    from dynarm import arm
    from dynarm.task import kernels

    cfg = _kernel_cfg(guidance=False)
    q_min, q_max = arm.Q_MIN.float(), arm.Q_MAX.float()
    q, frames, tip = _mid_arm()
    q = q.clone()
    q[0, 0], q[0, 1] = q_min[0], q_max[1]  # two joints at opposite limits, pushed further out
    frames = arm.forward_kinematics(q)
    action = torch.tensor([[-1.0, 1.0, 0.0, 0.0, 0.0, 0.0]])
    pos = torch.tensor([[[2.0, 2.0, 0.3], [-2.0, 2.0, 0.3]]])
    _, _, q_next, qdot = kernels.plan(frames, q, action, tip[None], torch.ones(1), torch.eye(3)[None], q_min, q_max,
                                      pos, torch.zeros(1, 2, 3), cfg=cfg)
    assert q_next[0].tolist() == q[0].tolist() and qdot.abs().max() == 0.0


# ------------------------------------------------------------------------- geometry: caps, dtype, slabs
def _dense_capsule_cylinder_distance(seg, seg_radii, centre, radius, half_height, samples=20001):
    """min over densely sampled capsule axes of the exact finite-cylinder SDF, minus the capsule radii (C, M)."""
    t = np.linspace(0.0, 1.0, samples)[:, None]
    out = np.empty((seg.shape[0], centre.shape[0]))
    for c, (a, b) in enumerate(seg):
        pts = a + t * (b - a)
        for m, cen in enumerate(centre):
            rel = pts - cen
            dr = np.hypot(rel[:, 0], rel[:, 1]) - radius
            dz = np.abs(rel[:, 2]) - half_height
            sdf = np.hypot(np.maximum(dr, 0), np.maximum(dz, 0)) + np.minimum(np.maximum(dr, dz), 0)
            out[c, m] = sdf.min() - seg_radii[c]
    return out


def test_obstacle_distances_reach_the_cylinders_caps():
    from dynarm import arm
    from dynarm.config import load_task_config

    cfg = load_task_config("DynArmEnv2")
    q = ((arm.Q_MIN + arm.Q_MAX) / 2)[None]
    frames = arm.forward_kinematics(q)
    seg = arm.capsule_segments(frames)[0].numpy()
    lowest = seg[..., 2].min()
    r, h = cfg["obstacles"]["radius"], cfg["obstacles"]["height"]
    # one cylinder straight below the arm's lowest axis point (its cap is nearest), one beside the arm
    low = seg.reshape(-1, 3)[seg.reshape(-1, 3)[:, 2].argmin()]
    centres = np.array([[low[0], low[1], lowest - 0.1 - h / 2], [low[0] + 0.3, low[1], low[2]]])
    got = geometry.obstacle_distances(frames, torch.as_tensor(centres)[None], cfg)[0].numpy()
    want = _dense_capsule_cylinder_distance(seg, arm.CAPSULE_RADII.numpy(), centres, r, h / 2)
    assert got == pytest.approx(want, abs=2e-4)


def test_d_obs_keeps_the_frames_dtype():
    from dynarm import arm
    from dynarm.config import load_task_config

    cfg = load_task_config("DynArmEnv2")
    q = ((arm.Q_MIN + arm.Q_MAX) / 2)[None]
    pos = torch.tensor([[[0.5, 0.2, 0.3], [0.4, -0.3, 0.3]]])
    for dtype in (torch.float32, torch.float64):
        frames = arm.forward_kinematics(q.to(dtype))
        assert geometry.d_obs(frames, pos.to(dtype), cfg).dtype == dtype
        assert geometry.obstacle_distances(frames, pos.to(dtype), cfg).dtype == dtype


def test_table_slabs_leave_out_a_slab_of_no_width_in_x():
    # an opening as wide as the table in x leaves only the slabs beside it in y
    table = {"x": [-0.5, 0.5], "y": [-1.0, 1.0], "top_z": 0.0, "thickness": 0.1, "hole_half_width": 0.5}
    assert geometry.table_slabs(table) == [((0.0, 0.75, -0.05), (0.5, 0.25, 0.05)), ((0.0, -0.75, -0.05), (0.5, 0.25, 0.05))]


# ------------------------------------------------------------------------- the suite: its file, paper cfg, generator
_SUITE_HEAD = "version: 3\ntrials: 5\nstarts: {near: [-0.338, 0.871, -0.454, -1.369, 1.273, 0.0], far: [-0.469, 0.797, -0.469, -1.357, 1.282, 0.0]}\n"


def _suite_file(tmp_path, sets: str, head: str = _SUITE_HEAD, nominal="[0.10, -0.35, 0.30]"):
    path = tmp_path / "suite.yaml"
    path.write_text(f"{head}nominal_target: {nominal}\nsets:\n{sets}")
    return path


def test_suite_file_errors_name_what_is_wrong(tmp_path):
    from dynarm.config import ConfigError
    from dynarm.task.suite import get_set, load_suite

    cases = [("version: 1\nsets: [\n", r"suite.yaml: not a readable suite file \(ParserError\)$"),
             ("- a list\n", r"suite.yaml: a suite file needs version, trials, starts, nominal_target and sets$"),
             ("version: 1\nsets: {}\n", r"suite.yaml: a suite file needs version, trials, starts, nominal_target and sets$")]
    for text, message in cases:
        (tmp_path / "suite.yaml").write_text(text)
        with pytest.raises(ConfigError, match=message):
            load_suite(tmp_path / "suite.yaml")
    with pytest.raises(ConfigError, match=r"set 'x' needs a kind, one of paper, crossing, scattered$"):
        load_suite(_suite_file(tmp_path, "  x: {kind: spiral}\n"))
    with pytest.raises(ConfigError, match=r"set 'x' names start 'mid'; known: near, far$"):
        load_suite(_suite_file(tmp_path, "  x: {kind: paper, start: mid}\n"))
    with pytest.raises(ConfigError, match=r"unknown scenario set 'nope'; the suite has: paper, crossing, fast, scattered"):
        get_set("nope", _kernel_cfg())


def test_paper_set_puts_its_own_parameters_in_the_tasks_eval_block(tmp_path):
    import copy

    from dynarm.config import load_task_config
    from dynarm.task.scenarios import make_scenarios
    from dynarm.task.suite import get_set

    path = _suite_file(tmp_path, "  p: {kind: paper, seed: 7, start: far, start_half_range: 0.2, target_half_range: "
                                 "[0.1, 0.02, 0.03], obstacle_offset: 0.1, speed: [0.2, 0.3]}\n", nominal="[0.12, -0.3, 0.28]")
    cfg = load_task_config("DynArmEnv2", {"dynamic_obstacles": False})
    before = copy.deepcopy(cfg)
    got = get_set("p", cfg, path)(range(4))
    assert cfg == before  # the caller's config is not touched
    by_hand = copy.deepcopy(cfg)
    by_hand["dynamic_obstacles"] = True
    by_hand["start"]["q"] = [-0.469, 0.797, -0.469, -1.357, 1.282, 0.0]
    by_hand["target"]["nominal"] = [0.12, -0.3, 0.28]
    by_hand["eval"].update(scenario_seed=7, start_half_range=0.2, target_half_range=[0.1, 0.02, 0.03],
                           obstacle_offset=0.1, speed=[0.2, 0.3])
    want = make_scenarios(by_hand, range(4))
    assert all(torch.equal(got[k], want[k]) for k in want)
    assert float(got["obstacle_vel"].norm(dim=-1).min()) >= 0.2 - 1e-12  # moving, at the set's speeds


def test_start_names_of_a_set_hand_values():
    from dynarm.task import suite

    assert suite._start_names({"start": "nominal"}) == ["nominal"]  # one name, not its letters
    assert suite._start_names({"start": ["a", "b"]}) == ["a", "b"]
    assert suite._start_names({"start": ("a",)}) == ["a"]
    assert suite._start_names({"kind": "paper"}) == []  # a set that names no start


def test_set_describes_itself_with_a_copy_of_its_parameters():
    from dynarm.config import load_task_config
    from dynarm.task.suite import get_set

    s = get_set("paper", load_task_config("DynArmEnv2"))
    d = s.describe()
    assert d == {"name": "paper", "suite_version": 1, "seed": 20250416, "hash": s.digest, "params": s.params}
    d["params"]["speed"].append(9.0)
    assert s.params["speed"] == [0.03, 0.15]


_CROSSING = ("kind: crossing, seed: 5, start: {start}, start_half_range: {half}, target_half_range: [0.05, 0.05, 0.0], "
             "cross_at: [0.2, 0.8], tip_speed: 0.55, cross_delay: {delay}, speed: [0.05, 0.15], heading_spread: 0.5")


def test_generator_reads_integer_starts_and_clips_candidates_to_both_limits(tmp_path):
    from dynarm import arm
    from dynarm.task.suite import get_set

    head = _SUITE_HEAD.replace("far:", "whole: [0, 1, 0, -1, 1, 0], top: [3.1, 1.4, 3.8, 1.5, 1.5, 6.2], far:")
    sets = "".join(f"  {n}: {{{_CROSSING.format(start=s, half=h, delay='[0.5, 2.5]')}}}\n"
                   for n, s, h in (("ints", "whole", 0.05), ("floats", "near", 0.05), ("top", "top", 0.5)))
    sets = sets.replace("start: near", "start: wholef")
    head = head.replace("far:", "wholef: [0.0, 1.0, 0.0, -1.0, 1.0, 0.0], far:")
    path = _suite_file(tmp_path, sets, head=head)
    cfg = _kernel_cfg()
    ints, floats = get_set("ints", cfg, path)(range(2)), get_set("floats", cfg, path)(range(2))
    assert all(torch.equal(ints[k], floats[k]) for k in ints) and ints["q0"].dtype == torch.float64
    q0 = get_set("top", cfg, path)(range(3))["q0"]
    assert bool((q0 <= arm.Q_MAX).all()) and bool((q0 >= arm.Q_MIN).all())
    assert bool((q0 == arm.Q_MAX).any())  # a start 0.05 below the limits +- 0.5: some candidates clipped


def test_crossing_cylinders_start_on_the_path_when_they_would_cross_before_time_zero(tmp_path):
    from dynarm import arm
    from dynarm.task.suite import get_set

    path = _suite_file(tmp_path, f"  early: {{{_CROSSING.format(start='near', half=0.0, delay='[-9.0, -8.0]')}}}\n")
    s = get_set("early", _kernel_cfg(), path)(range(3))
    q_near = torch.tensor([[-0.338, 0.871, -0.454, -1.369, 1.273, 0.0]], dtype=torch.float64)
    tip = arm.ee_position(arm.forward_kinematics(q_near))[0, :2].numpy()
    for target, pos in zip(s["target"].numpy(), s["obstacle_pos"].numpy()):
        along = target[:2] - tip
        for c in pos[:, :2]:  # the crossing time is clipped to 0: each centre is its crossing point, on the path
            rel = c - tip
            assert abs(along[0] * rel[1] - along[1] * rel[0]) / np.hypot(*along) == pytest.approx(0.0, abs=1e-12)


def test_compiled_kernels_are_cached_under_the_users_cache_dir(monkeypatch):
    from dynarm.task import kernels

    monkeypatch.delenv("TORCHINDUCTOR_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", "/x/cache")
    assert kernels.use_user_cache() == "/x/cache/dynarm/inductor" == os.environ["TORCHINDUCTOR_CACHE_DIR"]
    monkeypatch.delenv("TORCHINDUCTOR_CACHE_DIR")
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", "/home/u")
    assert kernels.use_user_cache() == "/home/u/.cache/dynarm/inductor"
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", "/mine")
    assert kernels.use_user_cache() == "/mine"  # one already named is kept


def test_valid_keeps_cylinders_apart_and_off_the_target_within_the_episode():
    from dynarm.task.suite import get_set

    s = get_set("crossing", _kernel_cfg())  # radius 0.075, horizon 100 x 0.04 s = 4 s
    target = np.array([0.0, 0.0, 0.3])
    far = [5.0, 5.0, 0.3]
    pos = np.array([[[2 * 0.075 + 0.02, 3.0, 0.3], [0.0, 3.0, 0.3]],  # apart by exactly 2 r + APART
                    [[0.075 + 0.05, 0.0, 0.3], far],  # at exactly r + TARGET_CLEARANCE from the target, still
                    [[-8.0, 0.0, 0.3], far],  # over the target only at t = 8 s, after the episode
                    [[-0.5, 0.0, 0.3], far]])  # over it at t = 0.5 s, gone at 1 s
    vel = np.zeros((4, 2, 3))
    vel[2:, 0, 0] = 1.0
    assert s._valid(pos, vel, target).tolist() == [True, True, True, False]
