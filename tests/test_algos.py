"""Tests for dynarm.algos: replay buffer, SAC, DDPG (CPU, a few seconds each)."""

from __future__ import annotations

import json
import math
from dataclasses import fields
from pathlib import Path

import pytest
import torch

from dynarm.algos import DDPG, SAC, DDPGConfig, ReplayBuffer, SACConfig, make_algo
from dynarm.algos.nets import EnsembleMLP
from dynarm.algos.sac import squashed_gaussian

torch.set_num_threads(1)  # small nets: one thread is about as fast and keeps timings steady

ALGOS = ["sac", "ddpg"]
SMALL = {"hidden": (32, 32), "batch_size": 32}  # for tests that do not measure learning
OBS_DIM, ACT_DIM = 12, 6


def random_batch(n: int, g: torch.Generator, obs_dim: int = OBS_DIM, act_dim: int = ACT_DIM) -> dict[str, torch.Tensor]:
    return {
        "obs": torch.randn(n, obs_dim, generator=g),
        "action": torch.rand(n, act_dim, generator=g) * 2 - 1,
        "reward": torch.randn(n, generator=g),
        "next_obs": torch.randn(n, obs_dim, generator=g),
        "terminated": (torch.rand(n, generator=g) < 0.2).float(),
    }


def params_equal(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    return all(torch.equal(p, q) for p, q in zip(a.state_dict().values(), b.state_dict().values()))


def metrics_equal(m1: dict[str, float], m2: dict[str, float]) -> bool:
    return m1.keys() == m2.keys() and all((math.isnan(m1[k]) and math.isnan(m2[k])) or m1[k] == m2[k] for k in m1)


# ----------------------------------------------------------------------------- buffer


def test_buffer_add_wraparound_and_oversized_batch():
    buf = ReplayBuffer(5, obs_dim=2, act_dim=1)
    ids = torch.arange(7, dtype=torch.float32)

    def add(lo, hi):
        x = ids[lo:hi]
        buf.add(torch.stack([x, -x], 1), x[:, None], x, torch.stack([x + 0.5, x], 1), x.remainder(2) == 0)

    add(0, 3)
    assert len(buf) == 3 and buf.ptr == 3
    add(3, 7)  # 4 more into 2 free slots: wraps, overwrites ids 0 and 1
    assert len(buf) == 5 and buf.ptr == 2
    assert buf.reward.tolist() == [5, 6, 2, 3, 4]
    assert buf.obs[:, 1].tolist() == [-5, -6, -2, -3, -4]
    assert buf.terminated.dtype == torch.float32 and buf.terminated.tolist() == [0, 1, 1, 0, 1]

    # A batch larger than the capacity keeps its newest rows, in ring order.
    big = ReplayBuffer(5, obs_dim=2, act_dim=1)
    big.add(torch.zeros(3, 2), torch.zeros(3, 1), torch.zeros(3), torch.zeros(3, 2), torch.zeros(3))
    x = torch.arange(10, 17, dtype=torch.float32)
    big.add(torch.zeros(7, 2), torch.zeros(7, 1), x, torch.zeros(7, 2), torch.zeros(7))
    assert len(big) == 5 and big.ptr == (3 + 7) % 5
    assert sorted(big.reward.tolist()) == [12, 13, 14, 15, 16]
    assert big.reward[big.ptr - 1].item() == 16  # the newest row sits just before ptr


def test_buffer_sample_rows_consistent_and_only_valid():
    buf = ReplayBuffer(100, obs_dim=3, act_dim=2)
    x = torch.arange(40, dtype=torch.float32)  # row id encoded in every field
    buf.add(x[:, None].repeat(1, 3), x[:, None].repeat(1, 2), x, x[:, None].repeat(1, 3) + 1000, x.remainder(3) == 0)
    g = torch.Generator().manual_seed(0)
    s = buf.sample(4000, g)
    assert set(s) == {"obs", "action", "reward", "next_obs", "terminated"}
    assert s["obs"].shape == (4000, 3) and s["action"].shape == (4000, 2) and s["reward"].shape == (4000,)
    assert s["terminated"].dtype == torch.float32
    rid = s["reward"]
    assert torch.equal(s["obs"], rid[:, None].expand(-1, 3))
    assert torch.equal(s["action"], rid[:, None].expand(-1, 2))
    assert torch.equal(s["next_obs"], rid[:, None].expand(-1, 3) + 1000)
    assert torch.equal(s["terminated"], (rid.remainder(3) == 0).float())
    assert set(rid.long().tolist()) == set(range(40))  # unfilled rows (40..99) never drawn, all filled ones are
    # same generator seed -> same sample
    s2 = buf.sample(4000, torch.Generator().manual_seed(0))
    assert all(torch.equal(s[k], s2[k]) for k in s)


@pytest.mark.parametrize("n_added", [7, 23])  # partly filled, and wrapped around
def test_buffer_state_dict_round_trip(tmp_path, n_added):
    g = torch.Generator().manual_seed(1)
    buf = ReplayBuffer(16, OBS_DIM, ACT_DIM)
    for _ in range(n_added):
        b = random_batch(1, g)
        buf.add(b["obs"], b["action"], b["reward"], b["next_obs"], b["terminated"].bool())
    torch.save(buf.state_dict(), tmp_path / "buf.pt")
    sd = torch.load(tmp_path / "buf.pt", weights_only=True)
    assert sd["obs"].shape[0] == min(n_added, 16)  # only the filled part is stored
    buf2 = ReplayBuffer(16, OBS_DIM, ACT_DIM)
    buf2.load_state_dict(sd)
    assert len(buf2) == len(buf) and buf2.ptr == buf.ptr
    # identical future: same adds and same samples
    b = random_batch(3, g)
    for bb in (buf, buf2):
        bb.add(b["obs"], b["action"], b["reward"], b["next_obs"], b["terminated"])
    s1, s2 = buf.sample(64, torch.Generator().manual_seed(5)), buf2.sample(64, torch.Generator().manual_seed(5))
    assert all(torch.equal(s1[k], s2[k]) for k in s1)
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(17, OBS_DIM, ACT_DIM).load_state_dict(sd)


# ----------------------------------------------------------------------------- construction


def test_make_algo_types_defaults_and_bad_keys():
    sac = make_algo("sac", OBS_DIM, ACT_DIM, {}, "cpu", 0)
    ddpg = make_algo("ddpg", OBS_DIM, ACT_DIM, None, "cpu", 0)
    assert isinstance(sac, SAC) and isinstance(ddpg, DDPG)
    assert sac.cfg == SACConfig() and ddpg.cfg == DDPGConfig()
    assert sac.target_entropy == -ACT_DIM and sac.alpha == pytest.approx(SACConfig().init_alpha)
    # YAML-ish values: list widths and "3e-4" strings are normalised
    a = make_algo("sac", OBS_DIM, ACT_DIM, {"hidden": [64, 32], "actor_lr": "1e-3", "target_entropy": -3}, "cpu", 0)
    assert a.cfg.hidden == (64, 32) and a.cfg.actor_lr == 1e-3 and a.target_entropy == -3.0
    with pytest.raises(ValueError, match="'actor_learning_rate'"):
        make_algo("sac", OBS_DIM, ACT_DIM, {"actor_learning_rate": 1e-3}, "cpu", 0)
    with pytest.raises(ValueError, match="'init_alpha'"):  # a SAC key is unknown to DDPG
        make_algo("ddpg", OBS_DIM, ACT_DIM, {"init_alpha": 0.2}, "cpu", 0)
    with pytest.raises(ValueError, match="td3"):
        make_algo("td3", OBS_DIM, ACT_DIM, {}, "cpu", 0)
    with pytest.raises(ValueError, match="critic_layer_norm"):  # a string is refused, not read as truthy
        make_algo("sac", OBS_DIM, ACT_DIM, {"critic_layer_norm": "false"}, "cpu", 0)


@pytest.mark.parametrize("name", ALGOS)
def test_algo_yaml_matches_config_defaults(name):
    from pathlib import Path

    from omegaconf import OmegaConf

    import dynarm
    from dynarm.algos import algo_config

    hp = OmegaConf.to_container(OmegaConf.load(Path(dynarm.__file__).parent / "conf" / "algo" / f"{name}.yaml"))
    assert hp.pop("name") == name
    assert algo_config(name, hp) == algo_config(name, {})
    assert set(hp) == {f.name for f in fields(algo_config(name, {}))}  # every hyper-parameter is in the yaml


@pytest.mark.parametrize("name", ALGOS)
def test_construction_leaves_global_rng_alone(name):
    before = torch.get_rng_state()
    make_algo(name, OBS_DIM, ACT_DIM, SMALL, "cpu", 3)
    assert torch.equal(before, torch.get_rng_state())


# ----------------------------------------------------------------------------- acting


@pytest.mark.parametrize("name", ALGOS)
def test_act_shapes_bounds_and_no_grad(name):
    algo = make_algo(name, OBS_DIM, ACT_DIM, SMALL, "cpu", 0)
    obs = 50 * torch.randn(64, OBS_DIM, generator=torch.Generator().manual_seed(0))  # large: saturates tanh
    for det in (False, True):
        a = algo.act(obs, deterministic=det)
        assert a.shape == (64, ACT_DIM) and a.dtype == torch.float32 and not a.requires_grad
        assert a.abs().max() <= 1.0
    assert algo.act(obs[:1].double()).shape == (1, ACT_DIM)  # dtype is converted


def test_sac_deterministic_act_is_tanh_mean():
    algo = make_algo("sac", OBS_DIM, ACT_DIM, SMALL, "cpu", 0)
    obs = torch.randn(16, OBS_DIM)
    state = algo.generator.get_state()
    a = algo.act(obs, deterministic=True)
    with torch.no_grad():
        assert torch.equal(a, torch.tanh(algo.actor(obs)[0, :, :ACT_DIM]))  # the actor's first head: the mean
    assert torch.equal(state, algo.generator.get_state())  # deterministic acting draws no noise
    s1, s2 = algo.act(obs), algo.act(obs)
    assert not torch.equal(s1, a) and not torch.equal(s1, s2)  # stochastic: fresh noise each call


def test_ddpg_deterministic_act_and_noise_scale():
    algo = make_algo("ddpg", OBS_DIM, ACT_DIM, SMALL, "cpu", 0)
    obs = 0.1 * torch.randn(4000, OBS_DIM)
    det = algo.act(obs, deterministic=True)
    with torch.no_grad():
        assert torch.equal(det, torch.tanh(algo.actor(obs)[0]))
    noise = algo.act(obs) - det
    inside = det.abs() < 0.5  # far from the clip, the noise is the plain Gaussian
    assert noise[inside].std().item() == pytest.approx(0.1, rel=0.05)
    assert noise[inside].mean().abs().item() < 0.01


# ----------------------------------------------------------------------------- determinism


def run_steps(algo, buf, g, n):
    """A miniature training loop: act on random obs, store, update. Returns everything it saw."""
    actions, metrics = [], []
    for _ in range(n):
        obs = torch.randn(8, algo.obs_dim, generator=g)
        a = algo.act(obs)
        buf.add(obs, a, -a.pow(2).sum(-1), obs.roll(1, 0), torch.rand(8, generator=g) < 0.1)
        algo.update(buf.sample(algo.cfg.batch_size, g))
        metrics.append(algo.metrics())
        actions.append(a)
    return torch.stack(actions), metrics


@pytest.mark.parametrize("name", ALGOS)
def test_same_seed_identical_different_seed_differs(name):
    runs = []
    for seed in (7, 7, 8):
        algo = make_algo(name, OBS_DIM, ACT_DIM, SMALL, "cpu", seed)
        buf = ReplayBuffer(1000, OBS_DIM, ACT_DIM)
        runs.append((algo, *run_steps(algo, buf, torch.Generator().manual_seed(0), 15)))
    (a1, act1, m1), (a2, act2, m2), (a3, act3, _) = runs
    assert torch.equal(act1, act2) and all(metrics_equal(x, y) for x, y in zip(m1, m2))
    assert params_equal(a1.actor, a2.actor)
    assert not torch.equal(act1, act3) and not params_equal(a1.actor, a3.actor)


@pytest.mark.parametrize("name", ALGOS)
def test_update_metric_names(name):
    algo = make_algo(name, OBS_DIM, ACT_DIM, {**SMALL, "policy_frequency": 2}, "cpu", 0)
    g = torch.Generator().manual_seed(0)
    algo.update(random_batch(32, g))
    m0 = algo.metrics()
    algo.update(random_batch(32, g))
    m1 = algo.metrics()
    keys = {"critic_loss", "actor_loss", "alpha", "alpha_loss", "q_mean", "entropy"}
    assert m0.keys() == m1.keys() == keys and all(type(v) is float for v in m0.values())
    assert not math.isnan(m0["actor_loss"]) and math.isnan(m1["actor_loss"])  # actor only every 2nd update
    assert not math.isnan(m1["critic_loss"]) and not math.isnan(m1["q_mean"])
    if name == "sac":
        assert not math.isnan(m0["entropy"]) and not math.isnan(m0["alpha_loss"]) and m1["alpha"] > 0
    else:
        assert all(math.isnan(m0[k]) for k in ("alpha", "alpha_loss", "entropy"))
    assert algo.num_updates == 2


@pytest.mark.parametrize("name", ALGOS)
def test_an_agent_built_to_act_loads_a_learners_state_and_acts_the_same(name):
    algo = make_algo(name, OBS_DIM, ACT_DIM, SMALL, "cpu", 11)
    run_steps(algo, ReplayBuffer(200, OBS_DIM, ACT_DIM), torch.Generator().manual_seed(0), 13)
    actor = make_algo(name, OBS_DIM, ACT_DIM, SMALL, "cpu", 5, learner=False)
    assert all(getattr(actor, k) is None for k in (*type(actor).OPTIMIZERS, *type(actor).JOINT_EXTRA))
    actor.load_state_dict(algo.state_dict())  # the optimizers' states are left unread
    obs = torch.randn(7, OBS_DIM, generator=torch.Generator().manual_seed(1))
    assert torch.equal(actor.act(obs, deterministic=True), algo.act(obs, deterministic=True))
    assert torch.equal(actor.act(obs), algo.act(obs))  # the sampling generator's state came with it
    with pytest.raises(ValueError, match="built only to act"):
        actor.state_dict()


def imports_torch_dynamo(code: str) -> bool:
    """Whether ``code``, run in a fresh Python from the repository root, has imported torch._dynamo (seconds
    of start-up: torch.compile and every torch.optim optimizer import it)."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", f"import sys\n{code}\nprint('torch._dynamo' in sys.modules)"],
                         capture_output=True, text=True, cwd=Path(__file__).parents[1], timeout=300)
    assert out.stdout.strip() in ("True", "False"), out.stderr[-2000:]
    return out.stdout.strip() == "True"


def test_evaluating_a_run_never_imports_torch_dynamo(tmp_path):
    # An evaluation of a few trials runs eagerly and builds no optimizer: it needs no compiler.
    assert not imports_torch_dynamo(
        "import torch; from pathlib import Path; from dynarm import rundir; from dynarm.task import obs_dim; "
        "run = Path('results/runs/matrix/DynArmEnv2-varied-sac-improved-s0'); c = rundir.load_config(run); "
        "a = rundir.load_agent(run, c, obs_dim(c['task']), torch.device('cpu')); "
        "a.act(torch.zeros(1, obs_dim(c['task'])), deterministic=True)")


@pytest.mark.parametrize("layer_norm", [False, True])
@pytest.mark.parametrize("name", ALGOS)
def test_save_load_resume_is_bit_identical(tmp_path, name, layer_norm):
    # policy_frequency=2 and an odd save point: the update counter must be restored too.
    cfg = {**SMALL, "policy_frequency": 2, "critic_layer_norm": layer_norm}
    algo = make_algo(name, OBS_DIM, ACT_DIM, cfg, "cpu", 11)
    buf = ReplayBuffer(200, OBS_DIM, ACT_DIM)
    g = torch.Generator().manual_seed(0)
    run_steps(algo, buf, g, 13)
    torch.save({"algo": algo.state_dict(), "buf": buf.state_dict(), "g": g.get_state()}, tmp_path / "ckpt.pt")
    act_a, met_a = run_steps(algo, buf, g, 12)  # uninterrupted

    ckpt = torch.load(tmp_path / "ckpt.pt", weights_only=True)
    algo2 = make_algo(name, OBS_DIM, ACT_DIM, cfg, "cpu", 999)  # another seed: all state must come from the file
    algo2.load_state_dict(ckpt["algo"])
    buf2 = ReplayBuffer(200, OBS_DIM, ACT_DIM)
    buf2.load_state_dict(ckpt["buf"])
    g2 = torch.Generator()
    g2.set_state(ckpt["g"])
    act_b, met_b = run_steps(algo2, buf2, g2, 12)  # resumed

    assert torch.equal(act_a, act_b)
    assert all(metrics_equal(x, y) for x, y in zip(met_a, met_b))
    sd_a, sd_b = algo.state_dict(), algo2.state_dict()
    nets = ["actor", "q", "q_target"] if name == "sac" else ["actor", "q", "actor_target", "q_target"]
    for k in nets:
        assert params_equal(getattr(algo, k), getattr(algo2, k)), k
    assert torch.equal(sd_a["generator"], sd_b["generator"]) and sd_a["num_updates"] == sd_b["num_updates"] == 25
    if name == "sac":
        assert torch.equal(sd_a["log_alpha"], sd_b["log_alpha"])
    assert any(k.startswith("norm_") for k in sd_a["q"]) == layer_norm  # the LayerNorm parameters are saved
    if layer_norm:  # and a checkpoint does not load into an agent built without them
        with pytest.raises(RuntimeError, match="norm_weights"):
            make_algo(name, OBS_DIM, ACT_DIM, {**cfg, "critic_layer_norm": False}, "cpu", 0).load_state_dict(sd_a)


# ----------------------------------------------------------------------------- bootstrapping


def constant_q(net: torch.nn.Module, *values: float) -> None:
    """Make each member of a Q ensemble output its `value` for every input (zero weights,
    last bias = value)."""
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
        for k, v in enumerate(values):
            net.biases[-1][k].fill_(v)


def tiny_batch():
    # row 0: terminated -> target = r; row 1: not terminated (e.g. truncated) -> bootstrap
    return {
        "obs": torch.zeros(2, 3),
        "action": torch.zeros(2, 1),
        "reward": torch.tensor([1.0, 0.5]),
        "next_obs": torch.ones(2, 3),
        "terminated": torch.tensor([True, False]),  # bool accepted, used as float
    }


def test_ddpg_critic_target_bootstraps_on_terminated_only():
    algo = make_algo("ddpg", 3, 1, {"hidden": (8,), "gamma": 0.9, "twin_critics": False}, "cpu", 0)
    constant_q(algo.q, 2.0)  # Q(s, a) = 2
    constant_q(algo.q_target, 10.0)  # Q'(s', mu'(s')) = 10
    algo.update(tiny_batch())
    m = algo.metrics()
    target = torch.tensor([1.0, 0.5 + 0.9 * 10.0])  # = [1.0, 9.5]
    expected = ((2.0 - target) ** 2).mean().item()  # (1 + 56.25) / 2
    assert m["critic_loss"] == pytest.approx(expected, rel=1e-6)
    assert m["q_mean"] == pytest.approx(2.0)
    bootstrapped_both = ((2.0 - torch.tensor([1.0 + 9.0, 9.5])) ** 2).mean().item()
    assert abs(m["critic_loss"] - bootstrapped_both) > 1.0  # the test can tell the difference


def test_ddpg_twin_critics_take_the_smaller_target_and_the_actor_the_first():
    algo = make_algo("ddpg", 3, 1, {"hidden": (8,), "gamma": 0.9, "twin_critics": True}, "cpu", 0)
    assert algo.q.n == 2
    constant_q(algo.q, 2.0, 4.0)
    constant_q(algo.q_target, 12.0, 10.0)  # the min of the twins (10) must be used
    algo.update(tiny_batch())
    m = algo.metrics()
    target = torch.tensor([1.0, 0.5 + 0.9 * 10.0])
    expected = ((2.0 - target) ** 2).mean().item() + ((4.0 - target) ** 2).mean().item()
    assert m["critic_loss"] == pytest.approx(expected, rel=1e-6)
    assert m["q_mean"] == pytest.approx(3.0)
    # the actor ascends Q1 (constant 2 before the critic step moved it a little), not Q2 (4)
    assert m["actor_loss"] == pytest.approx(-2.0, abs=0.1)


def test_sac_critic_target_bootstraps_on_terminated_only():
    algo = make_algo("sac", 3, 1, {"hidden": (8,), "gamma": 0.9, "init_alpha": 0.5}, "cpu", 0)
    constant_q(algo.q, 2.0, 2.0)
    constant_q(algo.q_target, 10.0, 12.0)  # the min of the twins (10) must be used
    batch = tiny_batch()
    # The soft target needs log pi(a'|s'): replay the agent's own noise stream (its first draw).
    g = torch.Generator()
    g.set_state(algo.generator.get_state())
    with torch.no_grad():
        eps = torch.randn(2, 1, generator=g)
        _, next_log_pi = squashed_gaussian(algo.actor(batch["next_obs"])[0], eps)
    soft_v = 10.0 - 0.5 * next_log_pi[1].item()
    target = torch.tensor([1.0, 0.5 + 0.9 * soft_v])
    expected = 2 * ((2.0 - target) ** 2).mean().item()  # critic_loss = loss(Q1) + loss(Q2)
    algo.update(batch)
    m = algo.metrics()
    assert m["critic_loss"] == pytest.approx(expected, rel=1e-5)
    assert m["alpha"] == pytest.approx(0.5) and m["q_mean"] == pytest.approx(2.0)


# ----------------------------------------------------------------------------- learning


A_STAR = torch.tensor([0.5, -0.3])


def random_policy_cost() -> float:
    # E||a - a*||^2 for a ~ U[-1, 1]^2: per dimension Var + bias^2 = 1/3 + a*_i^2
    return (2 / 3 + A_STAR.pow(2).sum()).item()  # ~1.01


@pytest.mark.parametrize("name,n_updates", [("sac", 400), ("ddpg", 500)])
def test_learns_continuous_bandit(name, n_updates):
    """One-step task: reward = -||a - a*||^2, observations are distracting noise. With the
    default hyper-parameters the greedy policy must get close to a* (initial policy ~0.34,
    uniform random ~1.01)."""
    algo = make_algo(name, 3, 2, {}, "cpu", 0)
    g = torch.Generator().manual_seed(100)
    buf = ReplayBuffer(20_000, 3, 2)

    def env_step(policy):
        obs = torch.randn(16, 3, generator=g)
        a = policy(obs)
        buf.add(obs, a, -(a - A_STAR).pow(2).sum(-1), obs, torch.ones(16, dtype=torch.bool))

    for _ in range(16):  # warm-up with uniform random actions, as a trainer's learning_starts would
        env_step(lambda o: torch.rand(o.shape[0], 2, generator=g) * 2 - 1)
    for _ in range(n_updates):
        env_step(algo.act)
        algo.update(buf.sample(algo.cfg.batch_size, g))
    m = algo.metrics()
    assert all(math.isfinite(m[k]) for k in ("critic_loss", "actor_loss", "q_mean"))

    eval_obs = torch.randn(1000, 3, generator=g)
    cost = (algo.act(eval_obs, deterministic=True) - A_STAR).pow(2).sum(-1).mean().item()
    assert cost < 0.1, f"{name}: greedy cost {cost:.3f} (random {random_policy_cost():.2f})"
    if name == "sac":  # sampled actions beat random too, though alpha is still ~0.9 here (wide policy)
        cost_stoch = (algo.act(eval_obs) - A_STAR).pow(2).sum(-1).mean().item()
        assert cost_stoch < 0.8 * random_policy_cost()


# ----------------------------------------------------------------------------- CUDA (skipped on CPU)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
@pytest.mark.parametrize("layer_norm", [False, True])
@pytest.mark.parametrize("name", ALGOS)
def test_cuda_smoke(name, layer_norm, tmp_path):
    cfg = {**SMALL, "critic_layer_norm": layer_norm}
    algo = make_algo(name, OBS_DIM, ACT_DIM, cfg, "cuda", 0)
    cpu = make_algo(name, OBS_DIM, ACT_DIM, cfg, "cpu", 0)
    assert all(torch.equal(p.cpu(), q) for p, q in zip(algo.actor.parameters(), cpu.actor.parameters()))  # same init
    buf = ReplayBuffer(500, OBS_DIM, ACT_DIM, device="cuda")
    g = torch.Generator(device="cuda").manual_seed(0)
    for _ in range(5):
        obs = torch.randn(8, OBS_DIM, device="cuda", generator=g)
        a = algo.act(obs)
        assert a.device.type == "cuda"
        buf.add(obs, a, a.sum(-1), obs, torch.zeros(8, device="cuda", dtype=torch.bool))
        algo.update(buf.sample(32, g))
    assert algo.act(torch.zeros(2, OBS_DIM)).device.type == "cpu"  # returned on the obs' device
    torch.save(algo.state_dict(), tmp_path / "a.pt")
    algo.load_state_dict(torch.load(tmp_path / "a.pt", weights_only=True))

    # The numbers, not only the devices: the CUDA agent's state on the CPU computes the same
    # losses on one batch and one noise draw, and (DDPG: no noise in its update) the same step.
    cpu.load_state_dict(algo.state_dict())
    g_cpu = torch.Generator().manual_seed(1)
    batch = {"obs": torch.randn(32, OBS_DIM, generator=g_cpu),
             "action": 2 * torch.rand(32, ACT_DIM, generator=g_cpu) - 1,
             "reward": torch.randn(32, generator=g_cpu), "next_obs": torch.randn(32, OBS_DIM, generator=g_cpu),
             "terminated": torch.rand(32, generator=g_cpu) < 0.2}
    on_cuda = {k: v.cuda() for k, v in batch.items()}
    if name == "sac":
        eps_next, eps = torch.randn(32, ACT_DIM, generator=g_cpu), torch.randn(32, ACT_DIM, generator=g_cpu)
        a_cpu, a_cuda = cpu.log_alpha.detach().exp(), algo.log_alpha.detach().exp()
        pairs = [(cpu.critic_loss(batch, eps_next, a_cpu)[0], algo.critic_loss(on_cuda, eps_next.cuda(), a_cuda)[0]),
                 (cpu.actor_loss(batch["obs"], eps, a_cpu)[0], algo.actor_loss(on_cuda["obs"], eps.cuda(), a_cuda)[0])]
    else:
        pairs = [(cpu.critic_loss(batch)[0], algo.critic_loss(on_cuda)[0]),
                 (cpu.actor_loss(batch["obs"]), algo.actor_loss(on_cuda["obs"]))]
    for on_cpu, gpu in pairs:
        torch.testing.assert_close(gpu.detach().cpu(), on_cpu.detach(), rtol=1e-4, atol=1e-5)
    if name == "ddpg":  # two fresh agents of one seed, three identical steps
        fresh_cpu = make_algo(name, OBS_DIM, ACT_DIM, cfg, "cpu", 0)
        fresh_cuda = make_algo(name, OBS_DIM, ACT_DIM, cfg, "cuda", 0)
        for _ in range(3):
            fresh_cpu.update(batch)
            fresh_cuda.update(on_cuda)
        for p, q in zip(fresh_cuda.actor.parameters(), fresh_cpu.actor.parameters()):
            torch.testing.assert_close(p.detach().cpu(), q.detach(), rtol=1e-4, atol=1e-5)


# ----------------------------------------------------------------------------- against torch modules


def torch_reference(net: EnsembleMLP, k: int) -> torch.nn.Sequential:
    """Member ``k`` of ``net`` as plain torch modules: Linear (-> LayerNorm) -> ReLU per hidden layer."""
    layers = []
    for i, (w, b) in enumerate(zip(net.weights, net.biases)):
        lin = torch.nn.Linear(w.shape[1], w.shape[2], dtype=w.dtype)
        with torch.no_grad():
            lin.weight.copy_(w[k].T)
            lin.bias.copy_(b[k, 0])
        layers.append(lin)
        if i < len(net.weights) - 1:
            if net.layer_norm:
                norm = torch.nn.LayerNorm(w.shape[2], dtype=w.dtype)  # eps 1e-5, affine
                with torch.no_grad():
                    norm.weight.copy_(net.norm_weights[i][k, 0])
                    norm.bias.copy_(net.norm_biases[i][k, 0])
                layers.append(norm)
            layers.append(torch.nn.ReLU())
    return torch.nn.Sequential(*layers)


def stacked_grads(refs: list[torch.nn.Sequential]) -> list[torch.Tensor]:
    """The references' parameter gradients (one reference per member) in EnsembleMLP's layout."""
    def member(ref):
        lins = [m for m in ref if isinstance(m, torch.nn.Linear)]
        norms = [m for m in ref if isinstance(m, torch.nn.LayerNorm)]
        return ([m.weight.grad.T for m in lins] + [m.bias.grad[None] for m in lins]
                + [m.weight.grad[None] for m in norms] + [m.bias.grad[None] for m in norms])
    return [torch.stack(grads) for grads in zip(*(member(ref) for ref in refs))]


@pytest.mark.parametrize("layer_norm", [False, True])
@pytest.mark.parametrize("shared_input", [True, False])
def test_ensemble_equals_torch_modules(shared_input, layer_norm):
    """Forward and (autograd) gradients equal those of each member built from nn.Linear,
    nn.LayerNorm and nn.ReLU: the stacked layout computes what it claims to."""
    g = torch.Generator().manual_seed(0)
    net = EnsembleMLP(2, (7, 16, 16, 3), layer_norm=layer_norm).double()
    net.reset_parameters(g)
    if layer_norm:
        with torch.no_grad():  # away from gamma = 1, beta = 0, so that the test sees them used
            for p in [*net.norm_weights, *net.norm_biases]:
                p.add_(0.5 * torch.randn(p.shape, generator=g, dtype=p.dtype))
    x = torch.randn(9, 7, generator=g, dtype=torch.float64)
    if not shared_input:
        x = torch.stack([x, torch.randn(9, 7, generator=g, dtype=torch.float64)])
    weight = torch.randn(2, 9, 3, generator=g, dtype=torch.float64)

    x_net, x_ref = x.clone().requires_grad_(True), x.clone().requires_grad_(True)
    out = net(x_net)
    (out * weight).sum().backward()
    refs = [torch_reference(net, k) for k in range(2)]
    out_ref = torch.stack([ref(x_ref if shared_input else x_ref[k]) for k, ref in enumerate(refs)])
    (out_ref * weight).sum().backward()
    assert torch.allclose(out, out_ref, rtol=1e-12, atol=1e-12)
    assert torch.allclose(x_net.grad, x_ref.grad, rtol=1e-10, atol=1e-12)
    expected = stacked_grads(refs)
    assert len(expected) == len(list(net.parameters()))
    for p, ref in zip(net.parameters(), expected):
        assert torch.allclose(p.grad, ref, rtol=1e-10, atol=1e-12), p.shape


# ----------------------------------------------------------------------------- the update against CleanRL's


def reference_sample(actor: torch.nn.Sequential, obs: torch.Tensor, eps: torch.Tensor):
    """CleanRL's tanh-Gaussian sample with the noise ``eps``, its log-density by torch.distributions."""
    from torch.distributions import Normal
    from torch.distributions.transforms import TanhTransform

    mean, log_std = actor(obs).chunk(2, -1)
    std = log_std.clamp(-5, 2).exp()
    u = mean + std * eps
    log_pi = Normal(mean, std).log_prob(u).sum(-1) - TanhTransform().log_abs_det_jacobian(u, torch.tanh(u)).sum(-1)
    return torch.tanh(u), log_pi


def assert_grads(net: EnsembleMLP, refs: list[torch.nn.Sequential], loss: torch.Tensor) -> None:
    """``net``'s parameter gradients (left by the update) equal those of ``loss`` on ``refs``."""
    loss.backward()
    for p, ref in zip(net.parameters(), stacked_grads(refs)):
        assert torch.allclose(p.grad, ref, atol=1e-5, rtol=1e-4), p.shape


def assert_polyak(target: EnsembleMLP, target_before: EnsembleMLP, net: EnsembleMLP, tau: float) -> None:
    for tp, tp0, p in zip(target.parameters(), target_before.parameters(), net.parameters()):
        assert torch.allclose(tp, tp0 + tau * (p - tp0), rtol=0, atol=1e-7)
        assert not torch.equal(tp, tp0)


@pytest.mark.parametrize("layer_norm", [False, True])
def test_sac_update_equals_cleanrl_losses(layer_norm):
    """One update's gradients are those of CleanRL's SAC losses written with torch modules and
    torch.distributions; the targets then move by Polyak averaging."""
    import copy

    import torch.nn.functional as F

    algo = make_algo("sac", OBS_DIM, ACT_DIM, {**SMALL, "critic_layer_norm": layer_norm}, "cpu", 0)
    before = copy.deepcopy(algo)
    batch = random_batch(32, torch.Generator().manual_seed(1))
    noise = torch.Generator()
    noise.set_state(algo.generator.get_state())
    algo.update(batch)
    eps_next, eps = torch.randn(32, ACT_DIM, generator=noise), torch.randn(32, ACT_DIM, generator=noise)
    actor = torch_reference(before.actor, 0)
    q, q_target = ([torch_reference(net, k) for k in range(2)] for net in (before.q, before.q_target))
    alpha = before.log_alpha.detach().exp()
    obs, act, r, nxt, d = (batch[k] for k in ("obs", "action", "reward", "next_obs", "terminated"))
    with torch.no_grad():
        a2, lp2 = reference_sample(actor, nxt, eps_next)
        x2 = torch.cat([nxt, a2], -1)
        y = r + (1 - d) * 0.99 * (torch.min(q_target[0](x2), q_target[1](x2))[:, 0] - alpha * lp2)
    x = torch.cat([obs, act], -1)
    assert_grads(algo.q, q, F.mse_loss(q[0](x)[:, 0], y) + F.mse_loss(q[1](x)[:, 0], y))
    # the actor's loss uses the critics after their step, as CleanRL's update does
    q_after = [torch_reference(algo.q, k) for k in range(2)]
    pi, lp = reference_sample(actor, obs, eps)
    xp = torch.cat([obs, pi], -1)
    assert_grads(algo.actor, [actor], (alpha * lp - torch.min(q_after[0](xp), q_after[1](xp))[:, 0]).mean())
    alpha_loss = (-before.log_alpha.exp() * (lp.detach() + algo.target_entropy)).mean()
    (ref,) = torch.autograd.grad(alpha_loss, [before.log_alpha])
    assert torch.allclose(algo.log_alpha.grad, ref, atol=1e-6)
    assert_polyak(algo.q_target, before.q_target, algo.q, algo.cfg.tau)


@pytest.mark.parametrize("layer_norm, twin", [(False, False), (True, False), (False, True)])
def test_ddpg_update_equals_cleanrl_losses(layer_norm, twin):
    """As for SAC: CleanRL's DDPG losses (with twin critics the smaller target and the first
    critic for the actor), then both targets by Polyak averaging."""
    import copy

    import torch.nn.functional as F

    algo = make_algo("ddpg", OBS_DIM, ACT_DIM, {**SMALL, "critic_layer_norm": layer_norm, "twin_critics": twin},
                     "cpu", 0)
    before = copy.deepcopy(algo)
    batch = random_batch(32, torch.Generator().manual_seed(2))
    algo.update(batch)
    n = 2 if twin else 1
    actor, actor_target = torch_reference(before.actor, 0), torch_reference(before.actor_target, 0)
    q, q_target = ([torch_reference(net, k) for k in range(n)] for net in (before.q, before.q_target))
    obs, act, r, nxt, d = (batch[k] for k in ("obs", "action", "reward", "next_obs", "terminated"))
    with torch.no_grad():
        x2 = torch.cat([nxt, torch.tanh(actor_target(nxt))], -1)
        y = r + (1 - d) * 0.99 * torch.stack([qt(x2)[:, 0] for qt in q_target]).min(0).values
    x = torch.cat([obs, act], -1)
    assert_grads(algo.q, q, sum(F.mse_loss(qk(x)[:, 0], y) for qk in q))
    q1_after = torch_reference(algo.q, 0)
    assert_grads(algo.actor, [actor], -q1_after(torch.cat([obs, torch.tanh(actor(obs))], -1)).mean())
    assert_polyak(algo.actor_target, before.actor_target, algo.actor, algo.cfg.tau)
    assert_polyak(algo.q_target, before.q_target, algo.q, algo.cfg.tau)


# ----------------------------------------------------------------------------- committed policies


POLICY_ACTIONS = Path(__file__).parent / "data" / "policy_actions.json"


def forward_as_recorded(net: EnsembleMLP, x: torch.Tensor) -> torch.Tensor:
    """EnsembleMLP's forward op for op as it was when the committed policies were trained
    (no LayerNorm: actors have none)."""
    h = x.expand(net.n, *x.shape)
    for i, (w, b) in enumerate(zip(net.weights, net.biases)):
        h = torch.baddbmm(b, h, w)
        if i < len(net.weights) - 1:
            h = torch.relu(h)
    return h


@pytest.mark.parametrize("path", sorted(json.loads(POLICY_ACTIONS.read_text())))
def test_committed_policy_acts_as_recorded(path):
    """A shipped policy (old SAC layout, SAC, DDPG) loads and acts as it did: bit for bit like
    the forward it was trained with, and like the actions recorded then (to rounding: other
    CPUs round matrix products differently)."""
    from dynarm.rundir import load_policy

    record = json.loads(POLICY_ACTIONS.read_text())[path]
    agent = load_policy(Path(__file__).parents[1] / path)
    obs = torch.tensor(record["obs"])
    det, sampled = agent.act(obs, deterministic=True), agent.act(obs)
    with torch.no_grad():
        out = forward_as_recorded(agent.actor, obs)[0]
    assert torch.equal(det, torch.tanh(out[:, :ACT_DIM]))
    torch.testing.assert_close(det, torch.tensor(record["deterministic"]), rtol=1e-6, atol=1e-7)
    torch.testing.assert_close(sampled, torch.tensor(record["sampled"]), rtol=1e-6, atol=1e-7)
    assert not torch.equal(det, sampled)  # the sampled actions are the policy's own, seeded noise


# ----------------------------------------------------------------------------- critic layer norm


def test_layer_norm_init_draws_and_parameters():
    plain, normed = EnsembleMLP(2, (5, 8, 8, 1)), EnsembleMLP(2, (5, 8, 8, 1), layer_norm=True)
    plain.reset_parameters(torch.Generator().manual_seed(4))
    normed.reset_parameters(torch.Generator().manual_seed(4))
    assert not hasattr(plain, "norm_weights")  # off: no new parameters
    for p, q in zip(plain.parameters(), normed.parameters()):  # the linear layers come first, drawn the same
        assert torch.equal(p, q)
    assert [tuple(p.shape) for p in normed.norm_weights] == [(2, 1, 8), (2, 1, 8)]
    assert all(torch.equal(p, torch.ones_like(p)) for p in normed.norm_weights)  # nn.LayerNorm's init
    assert all(torch.equal(p, torch.zeros_like(p)) for p in normed.norm_biases)
    # An agent's default critics keep exactly their old state-dict entries.
    assert list(make_algo("sac", OBS_DIM, ACT_DIM, SMALL, "cpu", 0).q.state_dict()) == [
        "weights.0", "weights.1", "weights.2", "biases.0", "biases.1", "biases.2"]


@pytest.mark.parametrize("name", ALGOS)
def test_critic_layer_norm_update_moves_norm_and_targets(name):
    import copy

    cfg = {**SMALL, "critic_layer_norm": True}
    algo = make_algo(name, OBS_DIM, ACT_DIM, cfg, "cpu", 0)
    assert not hasattr(algo.actor, "norm_weights")  # the actor is unchanged
    n_q = len(list(algo.q.parameters()))
    assert sum(len(group["params"]) for group in algo.q_opt.param_groups) == n_q == 6 + 4
    g = torch.Generator().manual_seed(1)
    for _ in range(3):
        before = copy.deepcopy(algo)
        algo.update(random_batch(32, g))
        for net in ("q", "q_target"):
            for p, p0 in zip([*getattr(algo, net).norm_weights, *getattr(algo, net).norm_biases],
                             [*getattr(before, net).norm_weights, *getattr(before, net).norm_biases]):
                assert not torch.equal(p, p0), net
        # targets: tp <- tp + tau (p - tp), with the critics after this step
        for tp, tp0, p in zip(algo.q_target.parameters(), before.q_target.parameters(), algo.q.parameters()):
            assert torch.allclose(tp, tp0 + algo.cfg.tau * (p - tp0), rtol=0, atol=1e-7)
    m = algo.metrics()
    assert all(math.isfinite(m[k]) for k in ("critic_loss", "actor_loss", "q_mean"))


# (algo, twin_critics): losses and Q after each update, then the greedy action. One critic:
# recorded with the code before critic_layer_norm and twin_critics existed, so that update
# must not move; DDPG's two critics: recorded when they became its default.
UPDATE_RECORD = {
    ("sac", None): ([28.197189331, -0.036751252, 25.036165237, 0.035238028, 25.597171783, 0.113332398],
                    [-0.0985655, 0.0167719, -0.222286, -0.0176239, -0.0975254, -0.059532]),
    ("ddpg", False): ([1.066741705, 0.107146613, 1.163417101, 0.09053243, 1.005577207, 0.074839771],
                      [-0.2168274, 0.1395695, -0.1831116, -0.1485216, -0.0189429, -0.1593093]),
    ("ddpg", True): ([2.149674416, 0.045322478, 2.332106113, 0.022872571, 2.002019405, 0.002620426],
                     [-0.2181825, 0.1546267, -0.1836635, -0.1381134, -0.0158622, -0.1439209]),
}


@pytest.mark.parametrize("name, twin", UPDATE_RECORD)
def test_update_matches_record(name, twin):
    """Three updates at the defaults, DDPG with one critic and with two (256-wide nets, batch 256):
    critic loss and mean Q after each, then a greedy action. A tolerance, not bit equality:
    other CPUs and BLAS round differently."""
    algo = make_algo(name, OBS_DIM, ACT_DIM, {} if twin is None else {"twin_critics": twin}, "cpu", 5)
    g = torch.Generator().manual_seed(3)
    seen = []
    for _ in range(3):
        algo.update(random_batch(256, g))
        m = algo.metrics()
        seen += [m["critic_loss"], m["q_mean"]]
    action = algo.act(torch.randn(4, OBS_DIM, generator=g), deterministic=True)[0].tolist()
    losses, expected_action = UPDATE_RECORD[(name, twin)]
    assert seen == pytest.approx(losses, rel=1e-5, abs=1e-6)
    assert action == pytest.approx(expected_action, rel=1e-4, abs=1e-6)
