"""What SAC and DDPG share around their update rules: the hyper-parameter check (against
dynarm.config's schema), seeded construction, the optimizer and its step by autograd, the
target update, acting, metrics, state dicts, and :class:`AgentGroup`, which updates several
agents as one.

Determinism: network weights are drawn on the CPU from a generator seeded with ``seed``
(the caller's global RNG is left untouched) and then moved, so they are the same on any
device; all sampling noise comes from the agent's own ``self.generator`` (``seed + 1``),
which is part of ``state_dict``, so a save / load continues bit-identically.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable

import torch
import torch.nn as nn

from dynarm.records import ALGO_METRICS

from .adam import Adam
from .nets import EnsembleMLP


def step(opt: Adam, loss: torch.Tensor, params: list[torch.Tensor]) -> None:
    """One step of ``opt`` down ``loss``'s gradient, computed by autograd for ``params`` only (the
    actor's loss computes none for the critics' weights); the optimizer's other parameters (agents
    of a group not updated now) get none, so Adam leaves them and their moments as they are."""
    grads = torch.autograd.grad(loss, params)
    if len(params) != len(opt.param_groups[0]["params"]):
        for p in opt.param_groups[0]["params"]:
            p.grad = None
    for p, grad in zip(params, grads):
        p.grad = grad
    opt.step()


@torch.no_grad()
def polyak(targets: list[nn.Module], nets: list[nn.Module], tau: float) -> None:
    """Each target network follows its net: tp <- tp + tau (p - tp), all parameters in one op."""
    torch._foreach_lerp_([p for t in targets for p in t.parameters()], [p for n in nets for p in n.parameters()], tau)


def joint(opts: list[Adam]) -> Adam:
    """One Adam over the parameters of ``opts`` (one per agent, of one learning rate) whose
    per-parameter state is theirs (the same dicts), so one step updates every agent and each
    agent's own optimizer still saves and shows its state. Adam's update is elementwise, per
    parameter tensor: each agent's numbers are those its own optimizer would compute."""
    if len(opts) == 1:
        return opts[0]
    one = Adam([p for o in opts for p in o.param_groups[0]["params"]], opts[0].param_groups[0]["lr"])
    for o in opts:
        for p in o.param_groups[0]["params"]:
            one.state[p] = o.state[p]  # (a defaultdict: creates the agent's empty state dict if new)
    return one


def frozen_copy(net: nn.Module) -> nn.Module:
    """A target network: a copy that takes no gradients (it follows by Polyak averaging)."""
    target = copy.deepcopy(net)
    for p in target.parameters():
        p.requires_grad_(False)
    return target


class Agent:
    """Subclasses set ``NETS`` and ``OPTIMIZERS`` (attribute names saved in the state dict)
    and define ``policy(obs, deterministic)`` and ``update_group(group, agents, batches)``: one
    update of ``agents`` (some of the :class:`AgentGroup`'s) on their ``batches``."""

    NETS: tuple[str, ...] = ()
    OPTIMIZERS: tuple[str, ...] = ()
    JOINT_EXTRA: tuple[str, ...] = ()  # other optimizers a group steps jointly (not in the state dict's loop)

    def __init__(self, obs_dim: int, act_dim: int, cfg, device, seed: int, learner: bool = True):
        self.obs_dim, self.act_dim, self.cfg = int(obs_dim), int(act_dim), cfg
        self.learner = learner  # False: built only to act (no optimizers; its state dict's are not read)
        self.device = torch.device(device)
        self.seed = int(seed)
        self.generator = torch.Generator(device=self.device).manual_seed(self.seed + 1)
        self.num_updates = 0
        # Metric sums and counts since the last metrics() read, kept on the device: an
        # update never waits for the device to report a number.
        self._metric_sum = torch.zeros(len(ALGO_METRICS), dtype=torch.float64, device=self.device)
        self._metric_count = [0] * len(ALGO_METRICS)

    def init_optimizers(self, **make: Callable[[], Adam | None]) -> None:
        """Each named optimizer from its thunk, or None in an agent built only to act (which never
        reads or saves an optimizer's state)."""
        for name, build in make.items():
            setattr(self, name, build() if self.learner else None)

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

    @property
    def group(self) -> AgentGroup:
        """The group of this agent alone (what ``update`` runs)."""
        if getattr(self, "_group", None) is None:
            self._group = AgentGroup([self])
        return self._group

    def update(self, batch: dict[str, torch.Tensor]) -> None:
        """One update on ``batch`` (see the subclass's ``update_group``)."""
        self.group.update({0: batch})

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
        if not self.learner:
            raise ValueError(f"{type(self).__name__} built only to act (learner=False) has no optimizers to save")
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
        for k in self.NETS + (self.OPTIMIZERS if self.learner else ()):
            getattr(self, k).load_state_dict(sd[k])
        self.generator.set_state(sd["generator"].cpu())
        self.num_updates = int(sd["num_updates"])


class AgentGroup:
    """K agents of one algorithm, hyper-parameters and network shape, updated as one: each
    agent's networks keep their own parameters (its state dict, checkpoint and policy are a lone
    agent's), the updates run them side by side (:class:`dynarm.algos.nets.Stack`) and one
    optimizer step (:func:`joint`) serves all. An agent's numbers are those it computes alone:
    its own batch, noise (its generator) and Adam state; nothing is summed across agents but
    losses, whose gradients are each agent's own. Build the group after loading the agents'
    state dicts (loading replaces an optimizer's state, which :func:`joint` shares)."""

    def __init__(self, agents: list[Agent]):
        a0 = agents[0]
        for a in agents[1:]:
            if type(a) is not type(a0) or a.cfg != a0.cfg or (a.obs_dim, a.act_dim) != (a0.obs_dim, a0.act_dim):
                raise ValueError("an AgentGroup's agents must share their algorithm, hyper-parameters and shape")
        self.agents = list(agents)
        self.opts = {k: joint([getattr(a, k) for a in agents]) for k in type(a0).OPTIMIZERS + type(a0).JOINT_EXTRA
                     if getattr(a0, k, None) is not None}

    def update(self, batches: dict[int, dict[str, torch.Tensor]]) -> None:
        """One update of each agent ``i`` in ``batches`` on its batch ``batches[i]`` (B rows each);
        the others stay as they are."""
        idx = sorted(batches)
        type(self.agents[0]).update_group(self, [self.agents[i] for i in idx], [batches[i] for i in idx])

    def step(self, opt: str, loss: torch.Tensor, params: list[torch.Tensor]) -> None:
        step(self.opts[opt], loss, params)
