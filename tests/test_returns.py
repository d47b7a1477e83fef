"""tools.returns: composed episode returns against hand values, and the random-exploration probe."""

from __future__ import annotations

import pytest

from dynarm.config import load_task_config
from dynarm.variants import switches
from dynarm.tools.returns import episode_return, random_exploration


def test_composed_returns_equal_hand_values():
    trad = {**load_task_config("DynArmEnv1"), **switches("traditional")}
    # collision at step 1, no progress: R_avoid(0) = -1, R_done = -15
    assert episode_return(trad, d_tar0=1.0, steps=1, d_obs=0.03, speed=0.0, end="collision", qdot=0.2) == pytest.approx(-16.0)
    # 100 steps clear at 0.5 m: 100 * -1 / 1.5^2
    assert episode_return(trad, d_tar0=1.0, steps=100, d_obs=0.5, speed=0.0, end="timeout", qdot=0.2) == pytest.approx(-44.444, abs=1e-3)
    improved = {**load_task_config("DynArmEnv1"), **switches("improved")}
    r = episode_return(improved, d_tar0=1.0, steps=1, d_obs=0.03, speed=0.0, end="collision", qdot=0.0)
    beta0 = (pytest.importorskip("math").tanh(5.0 * (0.0 - 0.2)) + 1) / 2  # beta at contact, R_energy = 0
    assert r == pytest.approx(beta0 * -16.0, rel=1e-5)


def test_an_action_cost_adds_its_weight_times_minus_the_mean_square_action_each_step():
    cfg = {**load_task_config("DynArmEnv1"), **switches("traditional")}
    priced = {**cfg, "reward": {**cfg["reward"], "action_cost": 2.0}}
    kw = dict(d_tar0=1.0, steps=10, d_obs=0.5, speed=0.0, end="timeout", qdot=0.5 * cfg["a_max"])
    # a = qdot / a_max = 0.5 on every joint: R_action = -0.25 a step, paid at weight 2 for 10 steps
    assert episode_return(priced, **kw) - episode_return(cfg, **kw) == pytest.approx(10 * 2.0 * -0.25)


def test_random_exploration_probe():
    r = random_exploration("DynArmEnv1", episodes=3)
    assert 0 <= r["within_eta"] <= r["within_0.2"] <= 1 and r["closest_min"] <= r["closest_median"]
    assert r["mean_length"] >= 1
