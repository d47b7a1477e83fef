"""The task's parts on their own, batched over N >= 64 envs on the CPU, without a
simulator: the math the ``physx_cuda`` path runs (obstacle motion, guided execution,
reward composition, distances, clear starts, table geometry) and the lazy package."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
import torch

from dynarm import arm
from dynarm.config import load_task_config
from dynarm.task import geometry, guidance, obs_dim, rewards
from dynarm.task.obstacles import ObstacleMotion
from dynarm.task.starts import TRIES, first_clear

torch.set_num_threads(1)
N = 64
CFG = load_task_config("DynArmEnv2")


# ------------------------------------------------------------------ obstacle motion
def _motion(n=N, half=0.15, speed=0.15):
    centres = torch.tensor(CFG["obstacles"]["centres"], dtype=torch.float32)
    return ObstacleMotion(centres, n, train_speed_max=speed, box_half_width=half), centres


def test_training_obstacles_stay_in_their_boxes():
    m, centres = _motion()
    g = torch.Generator().manual_seed(0)
    for _ in range(300):
        m.resample(2 * torch.rand(N, 4, generator=g, dtype=torch.float64).float() - 1)
        speed = m.vel.norm(dim=-1)
        assert bool((speed <= 0.15 + 1e-6).all()) and bool((m.vel[..., 2] == 0).all())
        path = m.plan(5, 0.01)
        assert path.shape == (N, 5, 2, 3)
        assert bool(((path[..., :2] - centres[:, :2]).abs() <= 0.15 + 1e-5).all())
        assert torch.equal(path[..., 2], centres[:, 2].expand(N, 5, 2))
        assert torch.equal(m.pos, path[:, -1])
    # they do wander over the box, not stay at the centre
    assert float((m.pos[..., :2] - centres[:, :2]).abs().max()) > 0.05


def test_training_obstacles_reflect_at_the_wall():
    m, centres = _motion()
    x0 = centres[:, 0] + 0.15 - 0.004  # 4 mm from the +x wall ...
    pos = centres.expand(N, 2, 3).clone()
    pos[..., 0] = x0
    vel = torch.zeros(N, 2, 3)
    vel[..., 0] = torch.linspace(0.5, 1.5, N)[:, None]  # ... moving toward it at 0.5 to 1.5 m/s
    m.reset(torch.arange(N), pos, vel, eval_mask=False)
    m.origin[:] = centres  # box around the nominal centre
    path = m.plan(5, 0.01)
    wall = centres[:, 0] + 0.15
    unfolded = x0 + vel[..., 0] * 0.05
    assert torch.allclose(path[:, -1, :, 0], wall - (unfolded - wall), atol=1e-5)  # mirrored
    assert torch.allclose(m.vel[..., 0], -vel[..., 0])  # and flipped
    assert bool((path[..., 0] <= wall + 1e-6).all())


def test_evaluation_obstacles_move_on_straight_lines():
    m, centres = _motion()
    g = torch.Generator().manual_seed(1)
    pos = centres + 0.05 * (2 * torch.rand(N, 2, 3, generator=g) - 1)
    pos[..., 2] = centres[:, 2]
    vel = 0.15 * (2 * torch.rand(N, 2, 3, generator=g) - 1)
    vel[..., 2] = 0
    eval_mask = torch.arange(N) % 2 == 0  # half the envs evaluate, half train
    m.reset(torch.arange(N), pos, vel, eval_mask=eval_mask)
    for step in range(1, 41):  # 2 s: well past the 0.15 m box walls
        m.resample(2 * torch.rand(N, 4, generator=g) - 1)
        path = m.plan(5, 0.01)
        t = (step - 1) * 0.05 + 0.01 * torch.arange(1, 6).view(1, 5, 1, 1)
        line = pos[eval_mask, None] + vel[eval_mask, None] * t
        assert torch.allclose(path[eval_mask], line, atol=1e-5)
        assert torch.equal(m.vel[eval_mask], vel[eval_mask])  # never resampled, never reflected
    assert not torch.allclose(m.vel[~eval_mask], vel[~eval_mask])


def test_obstacle_reset_touches_only_its_envs():
    m, centres = _motion()
    idx = torch.tensor([3, 10])
    m.reset(idx, torch.ones(2, 2, 3), torch.full((2, 2, 3), 0.1), eval_mask=True)
    assert torch.equal(m.pos[idx], torch.ones(2, 2, 3)) and torch.equal(m.origin[idx], torch.ones(2, 2, 3))
    assert bool(m.eval_mask[idx].all()) and int(m.eval_mask.sum()) == 2
    others = torch.ones(N, dtype=torch.bool)
    others[idx] = False
    assert torch.equal(m.pos[others], centres.expand(N - 2, 2, 3))
    m.reset(slice(None), m.pos.clone(), m.vel.clone())  # eval_mask=None keeps each env's mode
    assert int(m.eval_mask.sum()) == 2


# ------------------------------------------------------------------ guided execution
def _execution_inputs(seed=0):
    g = torch.Generator().manual_seed(seed)
    q = arm.Q_MIN.float() + (arm.Q_MAX - arm.Q_MIN).float() * torch.rand(N, 6, generator=g)
    a = 2 * torch.rand(N, 6, generator=g) - 1
    qdot_inv = 2 * torch.rand(N, 6, generator=g) - 1
    d_tar = 0.3 * torch.rand(N, generator=g)  # inside and outside delta = 0.1
    rate = torch.rand(N, generator=g)
    return q, a, qdot_inv, d_tar, rate


@pytest.mark.parametrize("guided", [True, False])
def test_guided_execution_matches_the_formula_per_env(guided):
    q, a, qdot_inv, d_tar, rate = _execution_inputs()
    a_max, delta, dt = 1.0, 0.1, 0.05
    q_min, q_max = arm.Q_MIN.float(), arm.Q_MAX.float()
    q_next = guidance.next_q(q, a, qdot_inv, d_tar, rate, guidance=guided, a_max=a_max, delta=delta, dt=dt,
                             q_min=q_min, q_max=q_max)
    for i in range(N):
        if guided:
            g = min(1.0, float(d_tar[i]) / delta)
            qdot = (qdot_inv[i] * (1 - float(rate[i])) + a[i] * a_max * float(rate[i])) * g
        else:
            qdot = a[i] * a_max
        expect = torch.clamp(q[i] + qdot * dt, q_min, q_max)
        assert torch.allclose(q_next[i], expect, atol=1e-6), i
    assert bool(((q_next >= q_min) & (q_next <= q_max)).all())


def test_the_default_guide_is_ik_and_an_unknown_one_is_refused():
    q, a, qdot_inv, d_tar, rate = _execution_inputs(2)
    kw = dict(guidance=True, a_max=1.0, delta=0.1, dt=0.05, q_min=arm.Q_MIN.float(), q_max=arm.Q_MAX.float())
    assert torch.equal(guidance.next_q(q, a, qdot_inv, d_tar, rate, **kw),
                       guidance.next_q(q, a, qdot_inv, d_tar, rate, guide="ik", **kw))
    with pytest.raises(ValueError, match="^unknown guide 'IK'; one of ik, field, residual$"):
        guidance.next_q(q, a, qdot_inv, d_tar, rate, guide="IK", **kw)


def test_guided_execution_clips_at_the_joint_limits():
    _, _, qdot_inv, d_tar, rate = _execution_inputs(1)
    q = arm.Q_MAX.float().expand(N, 6).clone()
    q_next = guidance.next_q(q, torch.ones(N, 6), qdot_inv, d_tar, rate, guidance=False, a_max=1.0, delta=0.1,
                             dt=0.05, q_min=arm.Q_MIN.float(), q_max=arm.Q_MAX.float())
    assert torch.equal(q_next, q)


# ------------------------------------------------------------------ reward composition
def _terms(seed=0):
    g = torch.Generator().manual_seed(seed)
    v = {k: torch.randn(N, generator=g) for k in ("R_target", "R_avoid", "R_energy")}
    v["R_done"] = torch.where(torch.rand(N, generator=g) < 0.3, torch.tensor(30.0), torch.tensor(0.0))
    return v, torch.rand(N, generator=g)


@pytest.mark.parametrize("adaptive, outside", [(True, False), (True, True), (False, False), (False, True)])
def test_composition_equals_the_hand_formula(adaptive, outside):
    v, b = _terms()
    table = rewards.reward_table(dict(CFG, adaptive_reward=adaptive, done_outside_blend=outside))
    got = rewards.compose(table, v, b)
    R_t = v["R_target"] + v["R_avoid"] + v["R_done"]
    if not adaptive:
        expect = R_t
    elif outside:
        expect = b * (v["R_target"] + v["R_avoid"]) + (1 - b) * v["R_energy"] + v["R_done"]
    else:
        expect = b * R_t + (1 - b) * v["R_energy"]
    assert torch.equal(got, expect)  # bit for bit: same operations in the same order


def test_composition_weights_scale_their_term():
    v, b = _terms(1)
    table = (rewards.RewardTerm("R_target", 2.0, "beta"), rewards.RewardTerm("R_energy", 0.5, "energy"),
             rewards.RewardTerm("R_done", -1.0, "outside"))
    expect = b * (2.0 * v["R_target"]) + (1 - b) * (0.5 * v["R_energy"]) + (-1.0 * v["R_done"])
    assert torch.equal(rewards.compose(table, v, b), expect)


def test_terms_batched_equal_the_single_term_functions():
    g = torch.Generator().manual_seed(2)
    state = {"d_tar": 0.5 * torch.rand(N, generator=g), "d_obs": 0.3 * torch.rand(N, generator=g),
             "success": torch.rand(N, generator=g) < 0.2, "collision": torch.rand(N, generator=g) < 0.2,
             "qdot": 2 * torch.rand(N, 6, generator=g) - 1, "ee_prev": torch.rand(N, 3, generator=g),
             "ee_pos": torch.rand(N, 3, generator=g), "action": 2 * torch.rand(N, 6, generator=g) - 1}
    d_prev = 0.5 * torch.rand(N, generator=g)
    rw = CFG["reward"]
    t = rewards.terms(state, d_prev, rw)
    for i in range(N):
        assert math.isclose(float(t["R_target"][i]), float(rewards.r_target(d_prev[i:i + 1], state["d_tar"][i:i + 1],
                                                                             rw["delta"])), rel_tol=1e-6)
        assert float(t["R_done"][i]) == (-15.0 if state["collision"][i] else 30.0 if state["success"][i] else 0.0)
    assert torch.equal(t["beta"], rewards.beta(state["d_obs"], rw["k_o"], rw["d_b"]))
    assert torch.equal(t["R_energy"], rewards.r_energy(state["qdot"]))
    assert torch.equal(t["R_detour"], rewards.r_detour(state["ee_prev"], state["ee_pos"], d_prev, state["d_tar"]))
    assert torch.equal(t["R_action"], rewards.r_action(state["action"]))


def test_the_detour_term_by_hand():
    """0 straight at the target, minus the excess path otherwise, and paid only at its weight."""
    target = torch.zeros(1, 3)
    prev, straight, sideways = torch.tensor([[0.3, 0.0, 0.0]]), torch.tensor([[0.25, 0.0, 0.0]]), torch.tensor([[0.3, 0.04, 0.0]])
    d = lambda p: (p - target).norm(dim=-1)  # noqa: E731
    assert float(rewards.r_detour(prev, straight, d(prev), d(straight))) == pytest.approx(0.0, abs=1e-7)
    # 0.04 m sideways: path 0.04, progress 0.3 - sqrt(0.3^2 + 0.04^2) = -0.002656...
    assert float(rewards.r_detour(prev, sideways, d(prev), d(sideways))) == pytest.approx(-(0.04 + (0.30265492 - 0.3)), abs=1e-6)
    assert "R_detour" not in [t.name for t in rewards.reward_table(CFG)]  # the paper's reward pays no detour
    for w in (0.5, 3.0):  # any weight above 0 is paid, at that weight
        paid = rewards.reward_table(dict(CFG, reward=dict(CFG["reward"], detour=w)))
        assert [(t.name, t.weight, t.blend) for t in paid if t.name == "R_detour"] == [("R_detour", w, "outside")]


def test_the_step_term_is_minus_one_a_step_and_paid_only_at_its_weight():
    d_tar = torch.tensor([0.5, 0.01, 2.0])
    assert rewards.r_step(d_tar).tolist() == [-1.0, -1.0, -1.0]
    assert "R_step" not in [t.name for t in rewards.reward_table(CFG)]  # the paper's reward has no time cost
    for w in (0.3, 2.0):
        paid = rewards.reward_table(dict(CFG, reward=dict(CFG["reward"], step_cost=w, detour=1.0)))
        assert [(t.name, t.weight, t.blend) for t in paid[-2:]] == [("R_detour", 1.0, "outside"), ("R_step", w, "outside")]
        values = {**{t.name: torch.zeros(3) for t in rewards.TERMS}, "R_step": rewards.r_step(d_tar), "beta": torch.ones(3)}
        assert rewards.with_totals(values, paid)["reward"].tolist() == pytest.approx([-w] * 3)


def test_the_action_term_is_minus_the_mean_square_action_and_paid_only_at_its_weight():
    action = torch.tensor([[1.0, -1.0, 0.0, 0.0, 0.0, 0.0], [0.5, 0.5, 0.5, 0.5, 0.5, 0.5]])
    assert rewards.r_action(action).tolist() == pytest.approx([-2 / 6, -0.25])
    assert "R_action" not in [t.name for t in rewards.reward_table(CFG)]  # the paper's reward has no action cost
    for w in (0.5, 2.0):
        paid = rewards.reward_table(dict(CFG, reward=dict(CFG["reward"], action_cost=w, step_cost=0.3)))
        assert [(t.name, t.weight, t.blend) for t in paid[-2:]] == [("R_step", 0.3, "outside"), ("R_action", w, "outside")]
        values = {**{t.name: torch.zeros(2) for t in rewards.TERMS}, "R_action": rewards.r_action(action),
                  "beta": torch.ones(2)}
        assert rewards.with_totals(values, paid)["reward"].tolist() == pytest.approx([-w * 2 / 6, -w * 0.25])


def test_the_declared_parameters_reach_each_term():
    g = torch.Generator().manual_seed(3)
    state = {"d_tar": 0.5 * torch.rand(N, generator=g), "d_obs": 0.1 * torch.rand(N, generator=g),
             "success": torch.rand(N, generator=g) < 0.5, "collision": torch.rand(N, generator=g) < 0.3,
             "qdot": torch.rand(N, 6, generator=g), "ee_prev": torch.rand(N, 3, generator=g),
             "ee_pos": torch.rand(N, 3, generator=g), "action": torch.rand(N, 6, generator=g)}
    d_prev = 0.5 * torch.rand(N, generator=g)
    rw = dict(CFG["reward"], avoid="bounded", delta=0.07, rho=3.0, d_b=0.06, success_bonus=7.0, collision_penalty=-2.0)
    t = rewards.terms(state, d_prev, rw)
    assert tuple(t) == (*rewards.TERM_NAMES, "beta")
    assert torch.equal(t["R_target"], rewards.r_target(d_prev, state["d_tar"], 0.07))
    assert torch.equal(t["R_avoid"], rewards.r_avoid(state["d_obs"], 3.0, 0.06))
    assert torch.equal(t["R_done"], rewards.r_done(state["success"], state["collision"], 7.0, -2.0))
    assert torch.equal(t["R_energy"], rewards.r_energy(state["qdot"]))
    paper = rewards.terms(state, d_prev, dict(rw, avoid="paper"))["R_avoid"]
    assert torch.equal(paper, rewards.r_avoid(state["d_obs"], 3.0)) and not torch.equal(paper, t["R_avoid"])


def test_each_reward_name_has_one_home():
    """The step records, their descriptions and the replay's plots are the declared table's."""
    from dynarm.records import STEP_FIELDS
    from dynarm.tools.rerun_scene import REWARD_TERMS

    names = [*rewards.TERM_NAMES, rewards.TASK_REWARD, rewards.REWARD]
    assert list(rewards.RECORDED) == names == [t.name for t in rewards.TERMS] + ["R_t", "reward"]
    fields = list(STEP_FIELDS)
    i = fields.index(names[0])
    assert fields[i: i + len(names)] == names  # where the records always had them
    assert {k: STEP_FIELDS[k] for k in names} == {k: ("float", (), "", d) for k, d in rewards.RECORDED.items()}
    assert rewards.RECORDED["R_t"] == "R_target + R_avoid + R_done"
    assert REWARD_TERMS == tuple(names)


# ------------------------------------------------------------------ distances
def _random_frames(seed=0, n=N, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    q0 = torch.tensor(CFG["start"]["q"], dtype=torch.float64)
    q = q0 + 0.3 * (2 * torch.rand(n, 6, generator=g, dtype=torch.float64) - 1)
    pos = torch.tensor(CFG["obstacles"]["centres"], dtype=torch.float64) + 0.1 * (2 * torch.rand(n, 2, 3, generator=g,
                                                                                                  dtype=torch.float64) - 1)
    return arm.forward_kinematics(q.to(dtype)), pos.to(dtype), q


@pytest.mark.parametrize("ee_only", [False, True])
def test_batched_distance_equals_per_env_distance(ee_only):
    cfg = dict(CFG, ee_only=ee_only)
    frames, pos, _ = _random_frames()
    d = geometry.obstacle_distances(frames, pos, cfg)
    assert d.shape == (N, 1 if ee_only else len(arm.CAPSULES), 2)
    for i in range(N):
        assert torch.allclose(d[i], geometry.obstacle_distances(frames[i:i + 1], pos[i:i + 1], cfg)[0], atol=1e-7)
    assert torch.equal(geometry.d_obs(frames, pos, cfg), d.flatten(1).amin(1).clamp_min(0.0))
    assert (d.flatten(1).amin(1) < 0).any() and (d.flatten(1).amin(1) > 0).any()  # both cases covered


def test_ee_only_distance_is_the_tip_point_distance():
    frames, pos, _ = _random_frames(1, dtype=torch.float64)
    o = CFG["obstacles"]
    d = geometry.obstacle_distances(frames, pos, dict(CFG, ee_only=True))[:, 0]
    tip = arm.ee_position(frames)[:, None]
    assert torch.allclose(d, geometry.cylinder_sdf(tip, pos, o["radius"], o["height"] / 2), atol=1e-12)


# ------------------------------------------------------------------ clear starts
def test_sampler_returns_the_first_clear_candidate_per_env():
    g = torch.Generator().manual_seed(3)
    q_nom = torch.tensor(CFG["start"]["q"], dtype=torch.float64)
    q_cand = q_nom + 0.15 * (2 * torch.rand(N, TRIES, 6, generator=g, dtype=torch.float64) - 1)
    centres = torch.tensor(CFG["obstacles"]["centres"], dtype=torch.float64)
    pos_cand = centres.expand(N, TRIES, 2, 3).clone()
    pos_cand[..., :2] += 0.05 * (2 * torch.rand(N, TRIES, 2, 2, generator=g, dtype=torch.float64) - 1)
    # rows 0..3: every candidate in contact (obstacle 0 on the tip) -> the nominal start
    tips = arm.ee_position(arm.forward_kinematics(q_cand[:4].reshape(-1, 6))).reshape(4, TRIES, 3)
    pos_cand[:4, :, 0] = tips
    q, pos = first_clear(q_cand, pos_cand, q_nom, centres, CFG)
    m = CFG["start"]["min_clearance"]
    n_first = n_later = 0
    for i in range(N):
        clear = [float(geometry.start_clearance(q_cand[i, j:j + 1], pos_cand[i, j:j + 1], CFG)[0]) >= m
                 for j in range(TRIES)]
        j = clear.index(True) if any(clear) else None
        if j is None:
            assert torch.equal(q[i], q_nom) and torch.equal(pos[i], centres), i
        else:
            assert torch.equal(q[i], q_cand[i, j]) and torch.equal(pos[i], pos_cand[i, j]), i
            n_first += j == 0
            n_later += j > 0
    assert all(not torch.equal(q[i], q_cand[i, 0]) for i in range(4))
    assert n_first > 0 and n_later > 0  # accepted first candidates and redraws both covered


def test_sampler_keeps_the_candidates_dtype_and_device():
    q_nom = torch.tensor(CFG["start"]["q"])
    centres = torch.tensor(CFG["obstacles"]["centres"]).expand(N, 2, 3)
    q, pos = first_clear(q_nom.expand(N, TRIES, 6), centres[:, None].expand(N, TRIES, 2, 3), q_nom, centres, CFG)
    assert q.dtype == torch.float32 and torch.equal(q, q_nom.expand(N, 6)) and torch.equal(pos, centres)


# ------------------------------------------------------------------ table, observation size, the lazy package
def test_table_slabs_frame_the_opening():
    t = CFG["table"]
    slabs = geometry.table_slabs(t)
    assert len(slabs) == 4
    area = sum(4 * hx * hy for _, (hx, hy, _) in slabs)
    (x0, x1), (y0, y1), h = t["x"], t["y"], t["hole_half_width"]
    assert math.isclose(area, (x1 - x0) * (y1 - y0) - (2 * h) ** 2)
    for (cx, cy, cz), (hx, hy, hz) in slabs:
        assert cz + hz == pytest.approx(t["top_z"]) and 2 * hz == pytest.approx(t["thickness"])
        assert cx - hx >= x0 - 1e-12 and cx + hx <= x1 + 1e-12 and cy - hy >= y0 - 1e-12 and cy + hy <= y1 + 1e-12
        assert abs(cx) >= h - 1e-12 or abs(cy) >= h - 1e-12  # outside the opening
    assert len(geometry.table_slabs(dict(t, hole_half_width=0.0))) == 1


def test_the_viewers_draw_the_simulated_table():
    from dynarm.scene_primitives import SceneGeometry

    drawn = SceneGeometry.of({"table": CFG["table"]}).table_slabs
    slabs = geometry.table_slabs(CFG["table"])
    assert np.array_equal(np.array([s[0] for s in drawn]), np.array([s[0] for s in slabs]))
    assert np.array_equal(np.array([s[1] for s in drawn]), np.array([s[1] for s in slabs]))
    assert SceneGeometry.of({}).table_slabs == () and SceneGeometry.of({"table": {}}).table_slabs == ()


def test_obs_dim():
    assert obs_dim(CFG) == 12 and obs_dim(dict(CFG, observation="extended")) == 24


def test_import_dynarm_loads_no_simulator():
    code = ("import sys, dynarm, dynarm.task, dynarm.task.scenarios, dynarm.task.starts, dynarm.task.obstacles, "
            "dynarm.task.guidance, dynarm.task.rewards, dynarm.task.geometry, dynarm.tools.replay, "
            "dynarm.tools.stats, dynarm.tools.load; "
            "assert 'mani_skill' not in sys.modules and 'sapien' not in sys.modules, 'simulator imported'")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_gym_ids_are_registered_once():
    """Loading the env module (as gym.make does) does not register the ids a second time."""
    code = (
        "import warnings\n"
        "warnings.simplefilter('always')\n"
        "import gymnasium as gym, dynarm\n"
        "spec = gym.spec('DynArmEnv2-v1')\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always')\n"
        "    import dynarm.task.env\n"
        "    from mani_skill.utils.registration import REGISTERED_ENVS\n"
        "assert not [x for x in w if 'registry' in str(x.message) or 'registered' in str(x.message)], [str(x.message) for x in w]\n"
        "assert gym.spec('DynArmEnv2-v1') is spec and 'DynArmEnv2-v1' in REGISTERED_ENVS\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
