"""The task through the env: arm model, URDF in SAPIEN, rewards, env contract, the switches.

The env's parts are tested on their own, batched and without a simulator, in
tests/test_task_parts.py."""

from __future__ import annotations

import itertools
import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from dynarm import arm
from dynarm.config import ConfigError, load_task_config
from dynarm.task import geometry, make_env, rewards
from dynarm.task.scenarios import make_scenarios

torch.set_num_threads(1)  # small tensors: one thread is ~100x faster than two here


@pytest.fixture(scope="module")
def env2():
    env = make_env("DynArmEnv2")
    yield env
    env.close()


@pytest.fixture(scope="module")
def env1():
    env = make_env("DynArmEnv1", guidance=False, adaptive_reward=False)
    yield env
    env.close()


def random_q(rng: np.random.Generator, n: int) -> np.ndarray:
    lo, hi = arm.Q_MIN.numpy(), arm.Q_MAX.numpy()
    return rng.uniform(lo, hi, size=(n, 6))


# ------------------------------------------------------------------ kinematics
def numpy_dh_frames(q: np.ndarray) -> list[np.ndarray]:
    """Independent plain-numpy DH product (standard convention), straight from the paper's Table 1."""
    deg = math.pi / 180
    table = [  # offset, d, a, alpha
        (0.0, 0.0, 0.0, -90 * deg),
        (-90 * deg, -0.1265, 0.726, 0.0),
        (180 * deg, -0.096, 0.0, 90 * deg),
        (0.0, 0.6305, 0.0, 90 * deg),
        (0.0, 0.091, 0.0, -90 * deg),
        (0.0, 0.122, 0.0, 0.0),
    ]
    T = np.eye(4)
    out = [T]
    for qi, (off, d, a, al) in zip(q, table):
        th = qi + off
        A = np.array([
            [math.cos(th), -math.sin(th) * math.cos(al), math.sin(th) * math.sin(al), a * math.cos(th)],
            [math.sin(th), math.cos(th) * math.cos(al), -math.cos(th) * math.sin(al), a * math.sin(th)],
            [0, math.sin(al), math.cos(al), d],
            [0, 0, 0, 1],
        ])
        T = T @ A
        out.append(T)
    return out


def test_fk_at_zero_matches_spec():
    tip = arm.ee_position(arm.forward_kinematics(torch.zeros(1, 6, dtype=torch.float64)))[0]
    assert torch.allclose(tip, torch.tensor([0.7525, -0.3135, 0.726], dtype=torch.float64), atol=1e-9)


def test_sapien_link_poses_equal_numpy_dh(env2):
    """The generated URDF, loaded by SAPIEN, puts every link where the DH table says."""
    rng = np.random.default_rng(0)
    links = env2.agent.robot.links_map
    worst = 0.0
    for q in random_q(rng, 25):
        env2.agent.robot.set_qpos(torch.tensor(q[None], dtype=torch.float32))
        q_sim = env2.agent.robot.get_qpos()[0].double().numpy()  # what SAPIEN holds (float32)
        frames = numpy_dh_frames(q_sim)
        for i in range(1, 7):  # URDF link i sits at the origin of DH frame i-1
            p = links[f"link{i}"].pose.p[0].double().numpy()
            worst = max(worst, float(np.abs(p - frames[i - 1][:3, 3]).max()))
        tcp = links["tcp"].pose
        worst = max(worst, float(np.abs(tcp.p[0].double().numpy() - frames[6][:3, 3]).max()))
        R = _quat_wxyz_to_matrix(tcp.q[0].double().numpy())
        assert np.abs(R - frames[6][:3, :3]).max() < 1e-5
    print(f"max |SAPIEN link position - numpy DH| = {worst:.2e} m")
    assert worst <= 1e-5


def _quat_wxyz_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def test_torch_fk_equals_numpy_dh():
    rng = np.random.default_rng(1)
    q = random_q(rng, 50)
    frames = arm.forward_kinematics(torch.tensor(q)).numpy()
    for k in range(len(q)):
        ref = numpy_dh_frames(q[k])
        for i in range(7):
            assert np.abs(frames[k, i] - ref[i]).max() < 1e-12


def test_jacobian_against_finite_differences():
    rng = np.random.default_rng(2)
    q = torch.tensor(random_q(rng, 20))
    J = arm.geometric_jacobian(arm.forward_kinematics(q))
    h = 1e-6
    for j in range(6):
        dq = torch.zeros_like(q)
        dq[:, j] = h
        fp, fm = arm.forward_kinematics(q + dq), arm.forward_kinematics(q - dq)
        dp = (arm.ee_position(fp) - arm.ee_position(fm)) / (2 * h)
        assert torch.allclose(J[:, :3, j], dp, atol=1e-7)
        # angular part: dR R^T is skew(omega)
        dR = (fp[:, -1, :3, :3] - fm[:, -1, :3, :3]) / (2 * h)
        W = dR @ arm.forward_kinematics(q)[:, -1, :3, :3].transpose(1, 2)
        omega = torch.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], dim=-1)
        assert torch.allclose(J[:, 3:, j], omega, atol=1e-7)


@pytest.mark.parametrize("orientation", [False, True])
def test_qdot_inv_reaches_a_reachable_target(orientation):
    """Integrating qdot_inv alone brings the tip onto targets the arm can reach."""
    c = load_task_config("DynArmEnv2")
    rng = np.random.default_rng(3)
    q0 = torch.tensor(c["start"]["q"], dtype=torch.float64).expand(8, 6).clone()
    q_goal = q0 + torch.tensor(rng.uniform(-0.4, 0.4, size=(8, 6)))
    target = arm.ee_position(arm.forward_kinematics(q_goal))
    q = q0.clone()
    R_hold = arm.forward_kinematics(q0)[:, -1, :3, :3] if orientation else None
    for _ in range(300):
        qdot = arm.dls_velocity(arm.forward_kinematics(q), target, gain=3.0, v_max=1.0, damping=0.05, qdot_max=1.0,
                                orientation_target=R_hold)
        assert qdot.abs().max() <= 1.0 + 1e-9
        q = q + 0.05 * qdot
    err = (arm.ee_position(arm.forward_kinematics(q)) - target).norm(dim=-1)
    assert err.max() < 1e-3, err


def test_ik_only_in_the_env_reaches_target_without_obstacles():
    env = make_env("DynArmEnv1", **{"obstacles.centres": [[3.0, 3.0, 0.3], [3.0, -3.0, 0.3]]})
    try:
        env.set_rate(0.0)
        for seed in range(3):
            env.reset(seed=seed)
            for t in range(100):
                _, _, term, trunc, info = env.step(torch.zeros(6))
                if term.any() or trunc.any():
                    break
            assert bool(info["success"][0]), f"seed {seed}: d_tar {float(info['d_tar'][0]):.3f} after {t + 1} steps"
    finally:
        env.close()


# ------------------------------------------------------------------ reward terms (hand values)
def t(*v):
    return torch.tensor(v, dtype=torch.float32)


def test_r_target_outside_and_inside_delta():
    # outside delta (0.1): plain progress; inside: progress * delta / d_tar
    out = rewards.r_target(t(0.50, 0.08, 0.30), t(0.40, 0.05, 0.35), delta=0.1)
    assert torch.allclose(out, t(0.10, 0.03 * 0.1 / 0.05, -0.05), atol=1e-6)


def test_r_avoid_r_done_r_energy_beta():
    assert torch.allclose(rewards.r_avoid(t(0.0, 1.0, -0.2), rho=2.0), t(-1.0, -0.25, -1.0))
    done = rewards.r_done(torch.tensor([True, False, True, False]), torch.tensor([False, True, True, False]), 30.0, -15.0)
    assert torch.equal(done, t(30.0, -15.0, -15.0, 0.0))
    qdot = torch.tensor([[1.0, 0, 0, 0, 0, 0], [0.5, -0.5, 0, 0, 0, 2.0]])
    e = rewards.r_energy(qdot)
    assert torch.allclose(e, t(-math.tanh(1.0), -(2 * math.tanh(0.25) + math.tanh(4.0))))
    b = rewards.beta(t(0.2, 0.0, 1.0), k_o=5.0, d_b=0.2)
    assert torch.allclose(b, t(0.5, (math.tanh(-1.0) + 1) / 2, (math.tanh(4.0) + 1) / 2))


def test_rate_schedule():
    assert rewards.guidance_rate(0, 5000) == 0.0
    assert rewards.guidance_rate(5000, 5000) == 1.0
    assert rewards.guidance_rate(99, 9999) == pytest.approx(0.5)  # ln 100 / ln 10000
    assert rewards.guidance_rate(20000, 5000) == 1.0
    vals = [rewards.guidance_rate(e, 100) for e in range(101)]
    assert all(a < b for a, b in itertools.pairwise(vals))


def test_info_reward_is_the_blend_of_its_terms(env2):
    _, info = env2.reset(seed=5)
    env2.set_rate(0.5)
    delta, a_max = env2.cfg["reward"]["delta"], env2.cfg["a_max"]
    g_actions = torch.Generator().manual_seed(5)  # the same actions whatever ran before
    for _ in range(20):
        d_tar_before = info["d_tar"]
        _, reward, term, trunc, info = env2.step(torch.rand(6, generator=g_actions) * 2 - 1)
        # executed velocity = the guided blend (paper eqs. 15-17), slowed inside delta, and
        # cut where the step would pass a joint limit
        g = torch.clamp(d_tar_before / delta, max=1.0)[:, None]
        blend = (info["qdot_inv"] * 0.5 + info["action"] * a_max * 0.5) * g
        limited = (torch.clamp(info["q"] + blend * env2.dt, arm.Q_MIN.float(), arm.Q_MAX.float()) - info["q"]) / env2.dt
        assert torch.allclose(info["qdot"], limited, atol=1e-4)
        b = info["beta"]
        expect = b * (info["R_target"] + info["R_avoid"] + info["R_done"]) + (1 - b) * info["R_energy"]
        assert torch.allclose(reward, expect, atol=1e-6)
        assert torch.allclose(info["R_t"], info["R_target"] + info["R_avoid"] + info["R_done"])
        # the stiff PD drive puts the arm at q + qdot dt (unless a contact holds it back)
        if not info["collision"].any():
            q_next = info["q"] + info["qdot"] * env2.dt
            assert torch.allclose(q_next, info["q_next"], atol=1e-4)
        if term.any() or trunc.any():
            env2.reset()


# ------------------------------------------------------------------ collision: contacts vs analytic distance
def _place_obstacle_at_clearance(env, s: float) -> float:
    """Move obstacle 0 horizontally toward the arm until its analytic clearance is s
    (obstacle 1 is parked far away). Returns the clearance reached."""
    frames = arm.forward_kinematics(env.agent.robot.get_qpos().double()).float()
    pos = torch.tensor(env.cfg["obstacles"]["centres"], dtype=torch.float32)[None]
    pos[0, 1] = torch.tensor([3.0, 3.0, 0.3])
    start = pos[0, 0].clone()
    seg = arm.capsule_segments(frames)[0]
    # aim at the nearest point of the arm at the obstacle's height band
    pts = (seg[:, 0, None] + torch.linspace(0, 1, 50)[None, :, None] * (seg[:, 1] - seg[:, 0])[:, None]).reshape(-1, 3)
    band = pts[(pts[:, 2] - start[2]).abs() < env.cfg["obstacles"]["height"] / 2]
    aim = band[torch.argmin((band[:, :2] - start[:2]).norm(dim=-1))]
    direction = aim - start
    direction[2] = 0
    length = float(direction.norm())
    direction = direction / length

    def clearance(alpha: float) -> float:
        pos[0, 0] = start + alpha * direction
        return float(geometry.obstacle_distances(frames, pos, env.cfg)[0, :, 0].min())

    lo, hi = -0.3, length  # clearance decreases from lo to hi (the centre on the arm)
    assert clearance(lo) > s > clearance(hi)
    for _ in range(50):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if clearance(mid) > s else (lo, mid)
    got = clearance(lo)
    env.set_obstacles(pos)
    return got


@pytest.mark.parametrize("s", [0.02, 0.005, -0.005, -0.02])
def test_contact_collision_agrees_with_analytic_distance(env1, s):
    """PhysX contacts (arm link vs cylinder) flag collision exactly when d_obs says contact."""
    for trial in range(4):
        env1.reset(seed=trial)  # a perturbed start, clear of the table
        got = _place_obstacle_at_clearance(env1, s)
        assert got == pytest.approx(s, abs=1e-4)
        # hold still: zero action, traditional execution (env1 fixture has guidance off)
        _, _, _, _, info = env1.step(torch.zeros(6))
        assert bool(info["collision"][0]) == (s < 0), f"s={s} d_obs={float(info['d_obs'][0]):.4f}"
        if s > 0:
            assert float(info["d_obs"][0]) == pytest.approx(s, abs=2e-3)


def test_table_contact_is_a_collision(env1):
    """Pressing the torch down through the table top is a collision too."""
    env1.reset(seed=0)
    c = env1.cfg
    # Move the obstacles out of the way, then drive the tip down with the IK velocity.
    env1.set_obstacles(torch.tensor([[[3.0, 3.0, 0.3], [3.0, -3.0, 0.3]]]))
    env1.target[:] = torch.tensor([1.10, -0.60, c["table"]["top_z"] - 0.1])
    collided = False
    for _ in range(60):
        frames = arm.forward_kinematics(env1.agent.robot.get_qpos())
        qdot = arm.dls_velocity(frames, env1.target, gain=3.0, v_max=0.5, damping=0.05, qdot_max=1.0)
        _, _, _, _, info = env1.step(qdot / c["a_max"])
        if bool(info["collision"][0]):
            collided = True
            break
    assert collided
    # and the analytic table clearance agrees that the arm is at the table surface
    seg = arm.capsule_segments(arm.forward_kinematics(env1.agent.robot.get_qpos().double()))
    clear = float(geometry.table_clearance(seg, arm.CAPSULE_RADII, c["table"])[0])
    assert -0.01 < clear < c["collision_margin"] + 0.002, clear


def test_perturbed_starts_are_clear_of_obstacles_and_table():
    """Training and evaluation starts never begin in contact (start.min_clearance)."""
    for task in ("DynArmEnv1", "DynArmEnv2"):
        c = load_task_config(task)
        sc = make_scenarios(c, range(200))
        clear = geometry.start_clearance(sc["q0"], sc["obstacle_pos"], c)
        assert clear.min() >= c["start"]["min_clearance"]
        assert (sc["q0"] - torch.tensor(c["start"]["q"])).abs().max() <= c["eval"]["start_half_range"] + 1e-12
        offset = (sc["obstacle_pos"] - torch.tensor(c["obstacles"]["centres"])).abs()
        assert offset[..., :2].max() <= c["eval"]["obstacle_offset"] + 1e-12 and offset[..., 2].max() < 1e-6
    env = make_env("DynArmEnv2")
    try:
        for seed in range(50):
            env.reset(seed=seed)
            q0 = env.agent.robot.get_qpos().double()
            assert geometry.start_clearance(q0, env.obstacle_pos, env.cfg).item() >= env.cfg["start"]["min_clearance"] - 1e-4
    finally:
        env.close()


# ------------------------------------------------------------------ env contract
def test_spaces_and_shapes(env2):
    assert env2.single_action_space.shape == (6,)
    assert float(env2.single_action_space.low.min()) == -1.0 and float(env2.single_action_space.high.max()) == 1.0
    assert env2.single_observation_space.shape == (12,)
    obs, info = env2.reset(seed=0)
    assert obs.shape == (1, 12) and obs.dtype == torch.float32
    obs, reward, term, trunc, info = env2.step(torch.zeros(1, 6))
    assert obs.shape == (1, 12) and reward.shape == (1,) and term.dtype == torch.bool and trunc.dtype == torch.bool
    shapes = {"q": (1, 6), "qdot_inv": (1, 6), "qdot": (1, 6), "action": (1, 6), "ee_pos": (1, 3), "target_pos": (1, 3),
              "obstacle_pos": (1, 2, 3), "d_tar": (1,), "d_obs": (1,), "collision": (1,), "R_target": (1,),
              "R_avoid": (1,), "R_done": (1,), "R_energy": (1,), "beta": (1,), "rate": (1,)}
    for key, shape in shapes.items():
        assert tuple(info[key].shape) == shape, key
    ext = make_env("DynArmEnv2", observation="extended")
    try:
        assert ext.reset(seed=0)[0].shape == (1, 24)
    finally:
        ext.close()


def test_gym_make_registered():
    env = gym.make("DynArmEnv2-v1", num_envs=1, a_max=0.5)
    try:
        assert env.unwrapped.cfg["a_max"] == 0.5
        obs, _ = env.reset(seed=0)
        assert obs.shape == (1, 12)
    finally:
        env.close()


def _rollout(env, seed: int, steps: int) -> tuple[torch.Tensor, list[dict[str, torch.Tensor]]]:
    """Observations (resets included) and every step's reward and info tensors."""
    g = torch.Generator().manual_seed(seed)
    obs, _ = env.reset(seed=seed)
    env.set_rate(0.5)
    out, records = [obs], []
    for _ in range(steps):
        obs, reward, term, trunc, info = env.step(torch.rand(1, 6, generator=g) * 2 - 1)
        out.append(obs)
        records.append({"reward": reward, **{k: v.clone() for k, v in info.items() if isinstance(v, torch.Tensor)}})
        if term.any() or trunc.any():
            obs, _ = env.reset()
            out.append(obs)
    return torch.cat(out), records


def test_determinism_same_seed_same_observations(env2):
    a, rec_a = _rollout(env2, 11, 200)
    b, rec_b = _rollout(env2, 11, 200)
    c, rec_c = _rollout(env2, 12, 200)
    assert torch.equal(a, b)
    assert not torch.equal(a[: min(len(a), len(c))], c[: min(len(a), len(c))])
    # same seed -> identical step records, key by key (rewards, every term, q, obstacles, ...)
    assert len(rec_a) == len(rec_b) == 200
    for ra, rb in zip(rec_a, rec_b):
        assert ra.keys() == rb.keys()
        for k in ra:
            assert torch.equal(ra[k], rb[k]), k
    assert int(sum(r["terminated"].sum() for r in rec_a)) >= 1  # the rollout crossed a reset
    # another seed: another start and target from the first reset on
    assert not torch.equal(rec_a[0]["target_pos"], rec_c[0]["target_pos"])
    assert not torch.equal(rec_a[0]["q"], rec_c[0]["q"])


def test_eval_scenarios_are_fixed(env2):
    obs_a, _ = env2.reset(options={"scenario": torch.tensor([17])})
    pos_a = env2.obstacle_pos.clone()
    env2.reset(seed=99)
    obs_b, _ = env2.reset(options={"scenario": torch.tensor([17])})
    assert torch.equal(obs_a, obs_b) and torch.equal(pos_a, env2.obstacle_pos)
    speed = env2.obstacle_vel[0].norm(dim=-1)
    lo, hi = env2.cfg["eval"]["speed"]
    assert torch.all((speed >= lo - 1e-6) & (speed <= hi + 1e-6))


# ------------------------------------------------------------------ bad input
def test_unknown_task():
    with pytest.raises(ConfigError, match="unknown task"):
        make_env("DynArmEnv3")


@pytest.mark.parametrize("override, match", [
    ({"dt": "fast"}, "dt"),
    ({"dt": -0.05}, "dt"),
    ({"reward.eta": 0.0}, "eta"),
    ({"observation": "pixels"}, "observation"),
    ({"no_such_key": 1}, "no_such_key"),
    ({"obstacles.centres": [[1, 2, 3]]}, "centres"),
])
def test_bad_parameters(override, match):
    with pytest.raises(ConfigError, match=match):
        make_env("DynArmEnv2", **override)


def test_bad_actions(env2):
    env2.reset(seed=0)
    with pytest.raises(ValueError, match="NaN"):
        env2.step(torch.tensor([0.0, float("nan"), 0, 0, 0, 0]))
    with pytest.raises(ValueError, match="shape"):
        env2.step(torch.zeros(5))
    with pytest.raises(ValueError, match="rate"):
        env2.set_rate(1.5)


# ------------------------------------------------------------------ benchmark sanity
def test_ik_only_controller_is_not_enough():
    """IK alone (rate = 0) must solve some but not all of the 100 DynArmEnv2 eval scenarios."""
    env = make_env("DynArmEnv2")
    try:
        env.set_rate(0.0)
        successes = 0
        for k in range(100):
            env.reset(options={"scenario": torch.tensor([k])})
            while True:
                _, _, term, trunc, info = env.step(torch.zeros(6))
                if term.any() or trunc.any():
                    break
            successes += int(info["success"][0])
    finally:
        env.close()
    print(f"IK-only success on 100 DynArmEnv2 eval scenarios: {successes}%")
    assert 20 <= successes <= 80
    assert 65 <= successes <= 75  # measured: 70 (README); the obstacles are in IK's way, the task is possible


# ------------------------------------------------------------------ the switches and variants, through the env
def _episode_steps(env, scenarios, rate: float, action=None, max_steps: int = 100):
    """Step records of evaluation scenarios with a fixed (default: random) action."""
    g = torch.Generator().manual_seed(0)
    env.set_rate(rate)
    out = []
    for k in scenarios:
        _, info = env.reset(options={"scenario": torch.tensor([k])})
        for _ in range(max_steps):
            d_tar_before = info["d_tar"]
            a = torch.rand(1, 6, generator=g) * 2 - 1 if action is None else action
            _, reward, term, trunc, info = env.step(a)
            out.append(dict(info, reward_returned=reward, d_tar_before=d_tar_before))
            if term.any() or trunc.any():
                break
    return out


def _shares(table):
    """Names of the declared table's terms per share (every term in exactly one)."""
    share = {k: [t.name for t in table if t.blend == k] for k in ("beta", "energy", "outside")}
    assert sorted(n for names in share.values() for n in names) == sorted(t.name for t in table)
    return share


@pytest.mark.parametrize("variant, overrides", [
    ("improved", {}),
    ("traditional", {"guidance": False, "adaptive_reward": False}),
    ("guidance_only", {"guidance": True, "adaptive_reward": False}),
    ("reward_only", {"guidance": False, "adaptive_reward": True}),
    ("done_outside_blend", {"done_outside_blend": True}),
])
def test_variants_execute_and_reward_as_declared(variant, overrides):
    """Each variant/switch: the executed qdot follows its execution formula and the reward
    equals its hand formula from the info terms, bit for bit."""
    env = make_env("DynArmEnv2", **overrides)
    try:
        c = env.cfg
        table = env.reward_table
        steps = _episode_steps(env, range(4), rate=0.3)
    finally:
        env.close()
    assert len(steps) > 10
    done_seen = False
    for info in steps:
        R_t, b = info["R_target"] + info["R_avoid"] + info["R_done"], info["beta"]
        assert torch.equal(info["R_t"], R_t)
        assert torch.equal(info["reward_returned"], info["reward"])
        if not c["adaptive_reward"]:
            expect = R_t
        elif c["done_outside_blend"]:
            expect = b * (info["R_target"] + info["R_avoid"]) + (1 - b) * info["R_energy"] + info["R_done"]
        else:
            expect = b * R_t + (1 - b) * info["R_energy"]
        assert torch.equal(info["reward"], expect), variant
        done_seen |= bool(info["R_done"].abs().max() > 0)
        # execution: guided blend slowed inside delta, or the plain policy velocity
        if c["guidance"]:
            g = torch.clamp(info["d_tar_before"] / c["reward"]["delta"], max=1.0)[:, None]
            cmd = (info["qdot_inv"] * 0.7 + info["action"] * c["a_max"] * 0.3) * g
        else:
            cmd = info["action"] * c["a_max"]
        q_cmd = info["q"] + cmd * env.dt
        inside = ((q_cmd > arm.Q_MIN.float()) & (q_cmd < arm.Q_MAX.float())).all()
        if inside:
            assert torch.allclose(info["qdot"], cmd, atol=1e-5), variant
    assert done_seen  # every episode ends in success or collision here: R_done was paid
    share = _shares(table)
    assert share["energy"] == (["R_energy"] if c["adaptive_reward"] else [])
    assert ("R_done" in share["outside"]) == (c["done_outside_blend"] or not c["adaptive_reward"])


def test_ee_only_measures_d_obs_from_the_tip():
    env = make_env("DynArmEnv2", ee_only=True)
    try:
        steps = _episode_steps(env, range(3), rate=1.0)
        cfg = env.cfg
    finally:
        env.close()
    o = cfg["obstacles"]
    for info in steps:
        tip = info["ee_pos"][:, None, None, :].expand(-1, 1, 2, 3)
        expect = geometry.segment_cylinder_distance(tip, info["obstacle_pos"], o["radius"], o["height"] / 2)
        assert torch.equal(info["d_obs"], expect.flatten(1).amin(1).clamp_min(0.0))
        # the whole arm is never farther from the cylinders than its tip
        frames = arm.forward_kinematics(info["q_next"])
        whole = geometry.d_obs(frames, info["obstacle_pos"], dict(cfg, ee_only=False))
        assert bool((whole <= info["d_obs"] + 1e-6).all())


def test_ik_orientation_hold_steers_toward_the_start_orientation():
    env = make_env("DynArmEnv2", ik_orientation="hold")
    try:
        ik, a_max = env.cfg["ik"], env.cfg["a_max"]
        steps = _episode_steps(env, [0], rate=0.0, action=torch.zeros(6), max_steps=40)
    finally:
        env.close()
    R_start = arm.forward_kinematics(steps[0]["q"])[:, -1, :3, :3]
    for info in steps:
        frames = arm.forward_kinematics(info["q"])
        expect = arm.dls_velocity(frames, info["target_pos"], gain=ik["gain"], v_max=ik["v_max"], damping=ik["damping"],
                                  qdot_max=a_max, orientation_target=R_start, w_max=ik["w_max"])
        assert torch.allclose(info["qdot_inv"], expect, atol=1e-6)
        position_only = arm.dls_velocity(frames, info["target_pos"], gain=ik["gain"], v_max=ik["v_max"],
                                         damping=ik["damping"], qdot_max=a_max)
        assert not torch.allclose(info["qdot_inv"], position_only, atol=1e-4)
