"""The controllers that need no training: random, IK alone, and the potential field."""

from __future__ import annotations

import functools

import pytest
import torch

from dynarm import arm, baselines
from dynarm.config import ConfigError, load_task_config
from dynarm.task import field, geometry, make_env, suite
from dynarm.task.scenarios import make_scenarios

torch.set_num_threads(1)  # small tensors: one thread is far faster than two here

FAR = torch.tensor([[[3.0, 3.0, 0.3], [3.0, -3.0, 0.3]]])  # both cylinders out of every influence zone
Q_START = torch.tensor([[-0.338, 0.871, -0.454, -1.369, 1.273, 0.0]])  # the task's nominal start


@pytest.fixture(scope="module")
def env():
    env = make_env("DynArmEnv2", guidance=False, adaptive_reward=False)
    yield env
    env.close()


def reset(env, k: int):
    return env.reset(options={"scenario": torch.tensor([k])})


def test_random_is_seeded_and_bounded(env):
    reset(env, 0)
    a = baselines.make_controller("random", env, seed=3)
    b = baselines.make_controller("random", env, seed=3)
    c = baselines.make_controller("random", env, seed=4)
    xs = torch.cat([a(env) for _ in range(50)])
    assert xs.shape == (50, 6) and xs.min() >= -1 and xs.max() <= 1
    assert torch.equal(xs, torch.cat([b(env) for _ in range(50)]))
    assert not torch.equal(xs[:1], c(env))


def test_unknown_baseline_is_a_config_error(env):
    with pytest.raises(ConfigError, match="unknown baseline 'sac'"):
        baselines.make_controller("sac", env)


def test_ik_is_the_guided_env_at_rate_0(env):
    guided = make_env("DynArmEnv2")
    try:
        guided.set_rate(0.0)
        act = baselines.make_controller("ik", env)
        a_max = env.cfg["a_max"]
        for k in (0, 7):
            reset(env, k)
            reset(guided, k)
            for _ in range(15):
                a = act(env)
                assert a.abs().max() <= 1
                _, _, term, trunc, _ = env.step(a)
                _, _, g_term, _, g_info = guided.step(torch.zeros(6))
                # what the guided env executed (no joint limit is reached on these steps)
                assert torch.allclose(a * a_max, g_info["qdot"], atol=1e-5)
                if term.any() or trunc.any() or g_term.any():
                    break
    finally:
        guided.close()


def test_repulsion_pushes_the_arm_away_from_a_near_cylinder(env):
    _, info = reset(env, 0)
    # Cylinder 0 beside the forearm's middle, 0.03 m from its surface, horizontally square to it (north side).
    frames = arm.forward_kinematics(env.agent.robot.get_qpos())
    seg = arm.capsule_segments(frames)[0, 3]
    mid, along = seg.mean(0), seg[1] - seg[0]
    out = torch.tensor([-along[1], along[0], 0.0]) / along[:2].norm()
    centre = mid + out * (env.cfg["obstacles"]["radius"] + float(arm.CAPSULE_RADII[3]) + 0.03)
    centre[2] = 0.30
    env.set_obstacles(torch.stack([centre, FAR[0, 1]])[None])
    params = field.FieldParams()
    d_before = float(geometry.d_obs(frames, env.obstacle_pos, env.cfg)[0])
    assert 0 < d_before < params.d0
    rep = field.repulsion_velocity(frames, env.obstacle_pos, env.cfg, params)
    _, _, _, _, info = env.step(field.bound(rep, env.cfg["a_max"]) / env.cfg["a_max"])
    assert not info["collision"][0]
    assert float(info["d_obs"][0]) > d_before + 0.005


def test_far_from_everything_the_field_is_ik(env):
    cfg = env.cfg
    q = Q_START + torch.tensor([0.0, -0.2, 0.0, 0.0, 0.0, 0.0])  # shoulder raised: the arm is 0.24 m above the table
    frames = arm.forward_kinematics(q)
    params = field.FieldParams()
    assert geometry.table_clearance(arm.capsule_segments(frames), arm.CAPSULE_RADII, cfg["table"]) > params.d0_table
    target = torch.tensor([[0.1, -0.35, 0.3]])
    assert torch.count_nonzero(field.repulsion_velocity(frames, FAR, cfg, params)) == 0
    qdot_field = field.field_velocity(frames, target, FAR, cfg, params, torch.zeros_like(FAR))
    assert torch.equal(qdot_field, field.ik_velocity(frames, target, cfg))
    # and through the controllers, on the env
    reset(env, 0)
    env.set_obstacles(FAR)
    env.agent.robot.set_qpos(q)
    pf, ik = baselines.make_controller("potential_field", env), baselines.make_controller("ik", env)
    assert torch.equal(pf(env), ik(env))


def test_field_is_batched():
    cfg = load_task_config("DynArmEnv2")
    g = torch.Generator().manual_seed(0)
    q = Q_START + 0.1 * (2 * torch.rand(3, 6, generator=g) - 1)
    target = torch.tensor([[0.1, -0.35, 0.3]]).expand(3, 3)
    pos = torch.tensor(cfg["obstacles"]["centres"]).expand(3, 2, 3) + 0.03 * torch.rand(3, 2, 3, generator=g)
    vel = 0.1 * torch.rand(3, 2, 3, generator=g)
    params = field.FieldParams()
    frames = arm.forward_kinematics(q)
    batched = field.field_velocity(frames, target, pos, cfg, params, vel)
    assert batched.dtype == torch.float32 and batched.shape == (3, 6)
    assert batched.abs().max() <= cfg["a_max"] + 1e-6
    for i in range(3):
        one = field.field_velocity(frames[i:i + 1], target[i:i + 1], pos[i:i + 1], cfg, params, vel[i:i + 1])
        assert torch.allclose(one, batched[i:i + 1], atol=1e-5)


def test_potential_field_solves_the_evaluation_scenarios(env):
    act = baselines.make_controller("potential_field", env)
    successes = 0
    for k in range(20):
        reset(env, k)
        while True:
            _, _, term, trunc, info = env.step(act(env))
            if term.any() or trunc.any():
                break
        successes += int(info["success"][0])
    # measured: 20 of 20 (and 100 of the first 100; IK alone: 70); a margin for float rounding across machines
    assert successes >= 18


@pytest.mark.parametrize("guide", ["field", "residual"])
def test_field_guides_at_rate_0_move_as_the_potential_field(env, guide):
    """guide=field at rate 0, and guide=residual at rate 0 (any action), execute the potential
    field's step: the baseline the field-guided agents learn from is the one they are judged against."""
    guided = make_env("DynArmEnv2", guide=guide)
    try:
        guided.set_rate(0.0)
        act = baselines.make_controller("potential_field", env)
        moved = False
        for k in (0, 7):
            reset(env, k)
            reset(guided, k)
            for _ in range(15):
                a = act(env)
                _, _, term, trunc, info = env.step(a)
                # a random action must not matter at rate 0
                _, _, g_term, _, g_info = guided.step(2 * torch.rand(6) - 1)
                assert torch.allclose(info["qdot"], g_info["qdot"], atol=1e-5)
                moved |= bool(info["qdot"].abs().max() > 0.1)
                if term.any() or trunc.any() or g_term.any():
                    break
        assert moved
        # at rate 1 the action counts: field adds it (residual) or replaces the field (field)
        reset(guided, 0)
        guided.set_rate(1.0)
        _, _, _, _, g_info = guided.step(torch.zeros(6))
        if guide == "field":
            assert torch.count_nonzero(g_info["qdot"]) == 0
        else:
            reset(env, 0)
            _, _, _, _, info = env.step(act(env))
            assert torch.allclose(info["qdot"], g_info["qdot"], atol=1e-5) and g_info["qdot"].abs().max() > 0.1
    finally:
        guided.close()


def _field_episode(env, set_name: str, k: int, params) -> str:
    env.use_scenarios(suite.get_set(set_name, env.cfg))
    try:
        env.reset(options={"scenario": torch.tensor([k])})
        act = baselines.make_controller("potential_field", env, params=params)
        for _ in range(env.max_episode_steps):
            _, _, term, trunc, info = env.step(act(env))
            if term.any() or trunc.any():
                break
        return "success" if info["success"].item() else "collision" if info["collision"].item() else "timeout"
    finally:
        env.use_scenarios(functools.partial(make_scenarios, env.cfg))


@pytest.mark.parametrize("k", [34, 72])
def test_field_look_ahead_is_what_solves_a_crossing_scene(env, k):
    """Crossing scenarios 34 and 72: a cylinder comes at the arm; the field yields in time only by
    taking it ``lookahead`` s ahead (without it, a collision). Elsewhere the look-ahead also costs
    (it lost 11 of the first 100 crossing scenes and won these 2), so the test pins the mechanism,
    not a claim that it helps on average."""
    assert _field_episode(env, "crossing", k, field.FieldParams()) == "success"
    assert _field_episode(env, "crossing", k, field.FieldParams(lookahead=0.0)) == "collision"
