"""dynarm.algos.adam.Adam against torch.optim.Adam: the same numbers, state dicts that load either
way, and no torch._dynamo import (the reason it exists)."""

from __future__ import annotations

import copy

import pytest
import torch

from dynarm.algos import ReplayBuffer, make_algo
from dynarm.algos.adam import Adam

from test_algos import ACT_DIM, OBS_DIM, SMALL, imports_torch_dynamo, params_equal, run_steps

SHAPES = [(5, 3), (3,), (2, 4, 4), ()]


def make_params(seed: int = 0) -> list[torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(s, generator=g).requires_grad_() for s in SHAPES]


def set_grads(params: list[torch.Tensor], step: int) -> None:
    """Gradients from a fixed generator; on odd steps the second parameter has none (as an agent
    not updated in a group's step), so its moments and step count must stay."""
    g = torch.Generator().manual_seed(100 + step)
    for i, p in enumerate(params):
        p.grad = None if (i == 1 and step % 2) else torch.randn(p.shape, generator=g).to(p.device)


def torch_adam(params, lr, **kw):
    return torch.optim.Adam(params, lr=lr, **kw)


@pytest.mark.parametrize("lr", [3e-4, 1e-2])
def test_steps_are_torch_optims_fused_adam_bit_for_bit(lr):
    ours, ref = make_params(), make_params()
    opt, ref_opt = Adam(ours, lr), torch_adam(ref, lr, fused=True)
    for step in range(7):
        set_grads(ours, step), set_grads(ref, step)
        opt.step(), ref_opt.step()
        assert all(torch.equal(a, b) for a, b in zip(ours, ref)), step
    for a, b in zip(ours, ref):
        sa, sb = opt.state[a], ref_opt.state[b]
        assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
    assert float(opt.state[ours[1]]["step"]) == 4 and float(opt.state[ours[0]]["step"]) == 7


@pytest.mark.parametrize("ref_kw", [{"fused": True}, {"foreach": True}, {"foreach": False}])
def test_state_dicts_load_either_way(ref_kw):
    # torch.optim's state dict into ours (checkpoints written before this class), and ours into torch.optim's:
    # each loaded into an optimizer over copies of the parameters, which then steps as the saved one does.
    cases = [(lambda ps: torch_adam(ps, 1e-3, **ref_kw), lambda ps: Adam(ps, 1e-3)),
             (lambda ps: Adam(ps, 1e-3), lambda ps: torch_adam(ps, 1e-3, fused=True))]
    for build_saved, build_loaded in cases:
        params = make_params()
        saved = build_saved(params)
        for step in range(3):
            set_grads(params, step)
            saved.step()
        copies = [p.detach().clone().requires_grad_() for p in params]
        loaded = build_loaded(copies)
        # a deep copy, as from a checkpoint file: torch.optim's load keeps the saved tensors where it can
        loaded.load_state_dict(copy.deepcopy(saved.state_dict()))
        assert loaded.param_groups[0]["lr"] == 1e-3
        for p, c in zip(params, copies):
            mine, theirs = loaded.state[c], saved.state[p]
            assert mine.keys() == theirs.keys() and all(torch.equal(mine[k].float(), theirs[k].float()) for k in mine)
        exact = isinstance(saved, Adam) or ref_kw.get("fused")  # foreach's arithmetic differs from the fused kernel's
        for step in range(3, 6):
            set_grads(params, step), set_grads(copies, step)
            saved.step(), loaded.step()
            same = all(torch.equal(x, y) for x, y in zip(params, copies))
            close = all(torch.allclose(x, y, rtol=0, atol=1e-6) for x, y in zip(params, copies))
            assert same if exact else close, (type(saved).__name__, step)


def test_load_refuses_another_optimizers_shape():
    opt = Adam(make_params(), 1e-3)
    other = Adam(make_params()[:2], 1e-3)
    with pytest.raises(ValueError, match="parameters per group"):
        other.load_state_dict(opt.state_dict())
    amsgrad = torch_adam(make_params(), 1e-3, amsgrad=True)
    with pytest.raises(ValueError, match="amsgrad"):
        opt.load_state_dict(amsgrad.state_dict())


@pytest.mark.parametrize("name", ["sac", "ddpg"])
def test_an_agent_trains_as_it_did_with_torch_optim(monkeypatch, name):
    # The agents' own updates (one optimizer each, and joint ones sharing state) with torch.optim's
    # fused Adam swapped in: the same parameters after every step.
    import dynarm.algos.base as base
    import dynarm.algos.ddpg as ddpg
    import dynarm.algos.sac as sac

    ours = make_algo(name, OBS_DIM, ACT_DIM, SMALL, "cpu", 3)
    run_steps(ours, ReplayBuffer(500, OBS_DIM, ACT_DIM), torch.Generator().manual_seed(0), 12)
    for module in (base, sac, ddpg):
        monkeypatch.setattr(module, "Adam", lambda params, lr: torch_adam(list(params), lr, fused=True))
    ref = make_algo(name, OBS_DIM, ACT_DIM, SMALL, "cpu", 3)
    assert isinstance(ref.q_opt, torch.optim.Adam)
    run_steps(ref, ReplayBuffer(500, OBS_DIM, ACT_DIM), torch.Generator().manual_seed(0), 12)
    assert params_equal(ours.actor, ref.actor) and params_equal(ours.q, ref.q)


def test_a_learning_agent_never_imports_torch_dynamo():
    # What the class is for: building and updating an agent (a short eager training run) loads no compiler.
    assert not imports_torch_dynamo(
        "import torch; from dynarm.algos import make_algo; "
        "b = dict(obs=torch.randn(8, 12), action=torch.rand(8, 6), reward=torch.randn(8), "
        "next_obs=torch.randn(8, 12), terminated=torch.zeros(8)); "
        "[make_algo(n, 12, 6, {'hidden': (16, 16), 'batch_size': 8}, 'cpu', 0).update(b) for n in ('sac', 'ddpg')]")


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_steps_are_torch_optims_fused_adam_bit_for_bit():
    ours, ref = [p.detach().cuda().requires_grad_() for p in make_params()], [p.detach().cuda().requires_grad_()
                                                                              for p in make_params()]
    opt, ref_opt = Adam(ours, 3e-4), torch_adam(ref, 3e-4, fused=True)
    for step in range(5):
        set_grads(ours, step), set_grads(ref, step)
        opt.step(), ref_opt.step()
        assert all(torch.equal(a, b) for a, b in zip(ours, ref)), step
    assert opt.state[ours[0]]["step"].device.type == "cuda"
