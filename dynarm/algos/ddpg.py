"""Deep Deterministic Policy Gradient (Lillicrap et al. 2016), CleanRL-style.

The paper we reproduce gives no hyper-parameters; these are the usual ones (CleanRL
defaults, but Adam 3e-4 for both nets), all fields of `DDPGConfig`:

    hidden            (256, 256)  MLP widths, ReLU, for the actor and the critic
    actor_lr          3e-4        Adam
    critic_lr         3e-4        Adam
    gamma             0.99        discount
    tau               0.005       Polyak factor for both target networks
    batch_size        256         read by the trainer when it samples the buffer
    exploration_noise 0.1         std of the Gaussian added to actions in `act`, in action
                                  units (actions in [-1, 1]); the result is clipped to [-1, 1]
    policy_frequency  1           actor and targets updated on every k-th critic update

Actor: deterministic, tanh output in [-1, 1]. One critic Q(s, a), with target copies of
actor and critic. No target-policy smoothing or twin critics (that would be TD3).

Seeding, acting, the metrics dict and the state dict are shared with SAC (`base.py`); the
exploration noise comes from the agent's own generator.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from .base import Agent, frozen_copy, metrics, normalise_config
from .nets import QNetwork, mlp


@dataclass
class DDPGConfig:
    hidden: tuple[int, ...] | list[int] = (256, 256)
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    batch_size: int = 256
    exploration_noise: float = 0.1
    policy_frequency: int = 1

    def __post_init__(self):
        normalise_config(self, floats=("actor_lr", "critic_lr", "gamma", "tau", "exploration_noise"),
                         ints=("batch_size", "policy_frequency"))
        if self.exploration_noise < 0:
            raise ValueError(f"DDPGConfig: exploration_noise must be >= 0, got {self.exploration_noise}")


class Actor(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.net = mlp(obs_dim, hidden, act_dim)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(obs))


class DDPG(Agent):
    name = "ddpg"
    NETS = ("actor", "qf", "actor_target", "qf_target")
    OPTIMIZERS = ("actor_opt", "q_opt")

    def __init__(self, obs_dim: int, act_dim: int, cfg: DDPGConfig, device, seed: int):
        super().__init__(obs_dim, act_dim, cfg, device, seed)
        self.actor, self.qf = self.build(lambda: [Actor(obs_dim, act_dim, cfg.hidden), QNetwork(obs_dim, act_dim, cfg.hidden)])
        self.actor_target, self.qf_target = frozen_copy(self.actor), frozen_copy(self.qf)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.actor_lr)
        self.q_opt = torch.optim.Adam(self.qf.parameters(), lr=cfg.critic_lr)

    def policy(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        action = self.actor(obs)
        if not deterministic:
            noise = torch.randn(action.shape, generator=self.generator, device=self.device, dtype=action.dtype)
            action = (action + self.cfg.exploration_noise * noise).clamp(-1.0, 1.0)
        return action

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """One critic step (and, every policy_frequency-th call, one actor step and a target
        update). Metrics that do not apply this step are NaN."""
        cfg = self.cfg
        obs, action, next_obs = batch["obs"], batch["action"], batch["next_obs"]
        reward, terminated = batch["reward"], batch["terminated"].float()

        # --- critic: Bellman target from the target nets, bootstrapped unless truly terminal
        with torch.no_grad():
            q_next = self.qf_target(next_obs, self.actor_target(next_obs))
            target = reward + (1.0 - terminated) * cfg.gamma * q_next
        q = self.qf(obs, action)
        critic_loss = F.mse_loss(q, target)
        self.q_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.q_opt.step()

        actor_loss = torch.tensor(float("nan"), device=self.device)
        # --- actor: ascend Q(s, mu(s)); targets follow right after (CleanRL / TD3 order)
        if self.num_updates % cfg.policy_frequency == 0:
            actor_loss = -self.qf(obs, self.actor(obs)).mean()
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_opt.step()  # (the critic's stray grads from this are zeroed before its next step)
            with torch.no_grad():
                for net, tgt in ((self.actor, self.actor_target), (self.qf, self.qf_target)):
                    for p, tp in zip(net.parameters(), tgt.parameters()):
                        tp.lerp_(p, cfg.tau)  # tp <- tp + tau * (p - tp)
        self.num_updates += 1

        critic_v, actor_v, q_v = torch.stack([critic_loss.detach(), actor_loss.detach(), q.detach().mean()]).tolist()
        return metrics(critic_loss=critic_v, actor_loss=actor_v, q_mean=q_v)
