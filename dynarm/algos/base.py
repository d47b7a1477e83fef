"""What SAC and DDPG share around their update rules: the hyper-parameter check (against
dynarm.config's schema), seeded construction, the optimizer and its step by autograd, the
target update, acting, metrics and state dicts.

Determinism: network weights are drawn on the CPU from a generator seeded with ``seed``
(the caller's global RNG is left untouched) and then moved, so they are the same on any
device; all sampling noise comes from the agent's own ``self.generator`` (``seed + 1``),
which is part of ``state_dict``, so a save / load continues bit-identically.
"""

from __future__ import annotations

import copy
import math

import torch
import torch.nn as nn

from dynarm.records import ALGO_METRICS

from .nets import EnsembleMLP


def adam(params, lr: float) -> torch.optim.Adam:
    """Adam, fused into one kernel where this PyTorch supports it for the params' device, else foreach."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, ValueError, TypeError):
        return torch.optim.Adam(params, lr=lr, foreach=True)


def step(opt: torch.optim.Optimizer, loss: torch.Tensor) -> None:
    """One step of ``opt`` down ``loss``'s gradient, computed by autograd for the optimizer's
    parameters only (the actor's loss computes none for the critics' weights)."""
    params = opt.param_groups[0]["params"]
    for p, grad in zip(params, torch.autograd.grad(loss, params)):
        p.grad = grad
    opt.step()


@torch.no_grad()
def polyak(target: nn.Module, net: nn.Module, tau: float) -> None:
    """The target network follows ``net``: tp <- tp + tau (p - tp), all parameters in one op."""
    torch._foreach_lerp_(list(target.parameters()), list(net.parameters()), tau)


def frozen_copy(net: nn.Module) -> nn.Module:
    """A target network: a copy that takes no gradients (it follows by Polyak averaging)."""
    target = copy.deepcopy(net)
    for p in target.parameters():
        p.requires_grad_(False)
    return target


class Agent:
    """Subclasses set ``NETS`` and ``OPTIMIZERS`` (attribute names saved in the state dict)
    and define ``policy(obs, deterministic)`` and ``update(batch)``."""

    NETS: tuple[str, ...] = ()
    OPTIMIZERS: tuple[str, ...] = ()

    def __init__(self, obs_dim: int, act_dim: int, cfg, device, seed: int):
        self.obs_dim, self.act_dim, self.cfg = int(obs_dim), int(act_dim), cfg
        self.device = torch.device(device)
        self.seed = int(seed)
        self.generator = torch.Generator(device=self.device).manual_seed(self.seed + 1)
        self.num_updates = 0
        # Metric sums and counts since the last metrics() read, kept on the device: an
        # update never waits for the device to report a number.
        self._metric_sum = torch.zeros(len(ALGO_METRICS), dtype=torch.float64, device=self.device)
        self._metric_count = [0] * len(ALGO_METRICS)

    def record_metrics(self, **values: torch.Tensor) -> None:
        """Add this update's value of each named metric (0-dim tensors) to the period's sums."""
        for k, v in values.items():
            i = ALGO_METRICS.index(k)
            self._metric_sum[i] += v.detach()
            self._metric_count[i] += 1

    def metrics(self) -> dict[str, float]:
        """Mean of each metric over the updates since the last call (NaN for a metric no update
        computed, e.g. an algorithm's terms it lacks); starts a new period."""
        sums = self._metric_sum.tolist()  # the one read from the device per period
        out = {k: (s / n if n else math.nan) for k, s, n in zip(ALGO_METRICS, sums, self._metric_count)}
        self._metric_sum.zero_()
        self._metric_count = [0] * len(ALGO_METRICS)
        return out

    def build(self, *nets: EnsembleMLP) -> list[EnsembleMLP]:
        """``nets`` initialised in order from the seeded CPU generator (the global RNG is not
        touched: EnsembleMLP draws nothing when it is constructed), on the device."""
        init_gen = torch.Generator().manual_seed(self.seed)
        for net in nets:
            net.reset_parameters(init_gen)
        return [net.to(self.device) for net in nets]

    @torch.no_grad()
    def act(self, obs: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        """(N, obs_dim) -> (N, act_dim) in [-1, 1], returned on obs' device."""
        out_device = obs.device if isinstance(obs, torch.Tensor) else self.device
        obs = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        return self.policy(obs, deterministic).to(out_device)

    def state_dict(self) -> dict:
        return {
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            **{k: getattr(self, k).state_dict() for k in self.NETS + self.OPTIMIZERS},
            "generator": self.generator.get_state(),
            "num_updates": self.num_updates,
        }

    def load_state_dict(self, sd: dict) -> None:
        name = type(self).__name__
        if (int(sd["obs_dim"]), int(sd["act_dim"])) != (self.obs_dim, self.act_dim):
            raise ValueError(f"{name}.load_state_dict: checkpoint is for obs/act dims {sd['obs_dim']}/{sd['act_dim']}, "
                             f"agent has {self.obs_dim}/{self.act_dim}")
        for k in self.NETS + self.OPTIMIZERS:
            getattr(self, k).load_state_dict(sd[k])
        self.generator.set_state(sd["generator"].cpu())
        self.num_updates = int(sd["num_updates"])
