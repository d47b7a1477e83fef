"""The fused per-step math (dynarm.task.kernels): compiled and eager agree, batched and in
the env, and a backend that cannot compile falls back to eager with a warning."""

from __future__ import annotations

import pytest
import torch

from dynarm import arm
from dynarm.config import load_task_config
from dynarm.task import kernels, make_env, rewards
from dynarm.task.obstacles import fold_path

torch.set_num_threads(1)
N = 64


def _batch(cfg, g):
    q = torch.tensor(cfg["start"]["q"]) + 0.3 * (2 * torch.rand(N, 6, generator=g) - 1)
    target = torch.tensor(cfg["target"]["nominal"]) + 0.1 * (2 * torch.rand(N, 3, generator=g) - 1)
    obstacles = torch.tensor(cfg["obstacles"]["centres"]) + 0.1 * (2 * torch.rand(N, 2, 3, generator=g) - 1)
    return q, target, obstacles


@pytest.mark.parametrize("switch", [{}, {"ik_orientation": "hold"}, {"ee_only": True}, {"guidance": False},
                                    {"adaptive_reward": False}, {"done_outside_blend": True}, {"guide": "field"},
                                    {"guide": "residual"}, {"reward.detour": 2.0},
                                    {"guide": "residual", "residual_scale": 0.3, "residual_near": 0.15}])
def test_compiled_kernels_equal_eager_batched(switch):
    cfg = load_task_config("DynArmEnv2", switch)
    g = torch.Generator().manual_seed(1)
    q, target, obstacles = _batch(cfg, g)
    table = rewards.reward_table(cfg)
    eager, fused = kernels.StepKernels(cfg, table, compile=False), kernels.StepKernels(cfg, table, compile=True)
    frames = arm.forward_kinematics(q)
    args = (frames, q, 2 * torch.rand(N, 6, generator=g) - 1, target, torch.rand(N, generator=g),
            frames[:, -1, :3, :3], arm.Q_MIN.float(), arm.Q_MAX.float(), obstacles, 0.1 * torch.randn(N, 2, 3, generator=g))
    for a, b in zip(eager.plan(*args), fused.plan(*args)):
        torch.testing.assert_close(b, a, atol=1e-5, rtol=1e-4)  # float32 rounding, amplified by the 6x6 solve
    m_eager, m_fused = eager.measure(q, target, obstacles), fused.measure(q, target, obstacles)
    for a, b in zip(m_eager, m_fused):
        torch.testing.assert_close(b, a, atol=1e-5, rtol=1e-4)  # float32 rounding, amplified by the 6x6 solve
    d_tar, d_obs = m_eager[2], m_eager[3]
    success, collision = d_tar < 0.3, d_obs < 0.02
    ee = m_eager[1]
    rargs = (d_tar + 0.01, d_tar, d_obs, success, collision, 2 * torch.rand(N, 6, generator=g) - 1,
             ee + 0.01 * torch.randn(N, 3, generator=g), ee, 2 * torch.rand(N, 6, generator=g) - 1)
    r_eager, r_fused = eager.reward(*rargs), fused.reward(*rargs)
    assert r_eager.keys() == r_fused.keys() == {"R_target", "R_avoid", "R_done", "R_energy", "R_detour", "R_step", "R_action", "beta", "R_t",
                                                "reward"}
    for k in r_eager:
        torch.testing.assert_close(r_fused[k], r_eager[k], atol=2e-6, rtol=1e-5)
    # and the eager kernel is the declared composition of the terms
    torch.testing.assert_close(r_eager["reward"], rewards.compose(rewards.reward_table(cfg), r_eager, r_eager["beta"]))
    assert fused.compiled


def test_compiled_fold_equals_eager():
    g = torch.Generator().manual_seed(2)
    pos = torch.rand(N, 2, 3, generator=g)
    vel = 2 * torch.rand(N, 2, 3, generator=g) - 1
    eval_mask = torch.arange(N) % 3 == 0
    cfg = load_task_config("DynArmEnv2")
    fused = kernels.StepKernels(cfg, rewards.reward_table(cfg), compile=True)
    for a, b in zip(fold_path(pos, vel, pos, eval_mask, substeps=5, h=0.01, half=0.15),
                    fused.fold(pos, vel, pos, eval_mask, substeps=5, h=0.01, half=0.15)):
        torch.testing.assert_close(b, a, atol=1e-6, rtol=1e-6)


def test_compiled_env_follows_the_eager_env():
    envs = [make_env("DynArmEnv2", compile=c) for c in (False, True)]
    for env in envs:
        env.set_rate(0.5)
        env.reset(seed=3)
    g = torch.Generator().manual_seed(0)
    for _ in range(60):
        a = 2 * torch.rand(1, 6, generator=g) - 1
        (o0, r0, t0, _, i0), (o1, r1, t1, _, i1) = (env.step(a) for env in envs)
        torch.testing.assert_close(o1, o0, atol=1e-4, rtol=1e-4)
        torch.testing.assert_close(r1, r0, atol=1e-4, rtol=1e-4)
        assert torch.equal(t0, t1)
        if t0.any():
            for env in envs:
                env.reset()
    assert envs[1].kernels.compiled
    for env in envs:
        env.close()


def test_a_backend_that_cannot_compile_falls_back_to_eager(monkeypatch):
    import torch._dynamo.exc as dynamo_exc

    def broken_compile(fn, **kw):
        def call(*a, **k):
            raise dynamo_exc.BackendCompilerFailed(lambda: None, RuntimeError("no C++ compiler"), None)
        return call

    monkeypatch.setattr(kernels.torch, "compile", broken_compile)
    cfg = load_task_config("DynArmEnv2")
    table = rewards.reward_table(cfg)
    fused, eager = kernels.StepKernels(cfg, table, compile=True), kernels.StepKernels(cfg, table, compile=False)
    q, target, obstacles = _batch(cfg, torch.Generator().manual_seed(4))
    with pytest.warns(RuntimeWarning, match="torch.compile failed"):
        out = fused.measure(q, target, obstacles)
    assert not fused.compiled
    for a, b in zip(eager.measure(q, target, obstacles), out):
        assert torch.equal(a, b)
