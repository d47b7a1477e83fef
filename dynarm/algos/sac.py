"""Soft Actor-Critic (Haarnoja et al. 2018, "SAC v2": twin critics, learned temperature).

The paper we reproduce gives no hyper-parameters; these are the usual ones (CleanRL /
Stable-Baselines3 defaults), all fields of `SACConfig`:

    hidden           (256, 256)  MLP widths, ReLU, for the actor and each critic
    actor_lr         3e-4        Adam
    critic_lr        3e-4        Adam, one optimizer over both critics
    alpha_lr         3e-4        Adam on log(alpha)
    gamma            0.99        discount
    tau              0.005       Polyak factor for the target critics (every update)
    batch_size       256         read by the trainer when it samples the buffer
    init_alpha       1.0         initial temperature (log_alpha = 0, as CleanRL/SB3 "auto");
                                 with autotune it falls quickly toward the target entropy
    autotune         True        learn alpha; False keeps alpha = init_alpha
    target_entropy   None        None -> -act_dim
    policy_frequency 1           actor (and alpha) updated on every k-th critic update

Policy: tanh-squashed diagonal Gaussian, log_std clamped to [-5, 2]; actions in [-1, 1]
(the environment scales them). Deterministic action = tanh(mean).

Seeding, acting, the metrics dict and the state dict are shared with DDPG (`base.py`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from .base import Agent, frozen_copy, metrics, normalise_config
from .nets import QNetwork, mlp

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


@dataclass
class SACConfig:
    hidden: tuple[int, ...] | list[int] = (256, 256)
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    alpha_lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    batch_size: int = 256
    init_alpha: float = 1.0
    autotune: bool = True
    target_entropy: float | None = None
    policy_frequency: int = 1

    def __post_init__(self):
        normalise_config(self, floats=("actor_lr", "critic_lr", "alpha_lr", "gamma", "tau", "init_alpha"),
                         ints=("batch_size", "policy_frequency"))
        self.autotune = bool(self.autotune)
        if self.target_entropy is not None:
            self.target_entropy = float(self.target_entropy)
        if self.init_alpha <= 0:
            raise ValueError(f"SACConfig: init_alpha must be positive, got {self.init_alpha}")


class Actor(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.trunk = mlp(obs_dim, hidden[:-1], hidden[-1])
        self.mean = nn.Linear(hidden[-1], act_dim)
        self.log_std = nn.Linear(hidden[-1], act_dim)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = F.relu(self.trunk(obs))
        return self.mean(h), self.log_std(h).clamp(LOG_STD_MIN, LOG_STD_MAX)

    def sample(self, obs: torch.Tensor, generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterised sample a = tanh(u), u ~ N(mean, std); returns (a, log pi(a|s))."""
        mean, log_std = self(obs)
        std = log_std.exp()
        eps = torch.randn(mean.shape, generator=generator, device=mean.device, dtype=mean.dtype)
        u = mean + std * eps
        # Gaussian log-density of u, then the tanh change of variables:
        # log(1 - tanh(u)^2) = 2 * (log 2 - u - softplus(-2u)), stable for large |u|.
        log_prob = (-0.5 * eps.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        log_prob = log_prob - (2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))).sum(-1)
        return torch.tanh(u), log_prob


class SAC(Agent):
    name = "sac"
    NETS = ("actor", "qf1", "qf2", "qf1_target", "qf2_target")
    OPTIMIZERS = ("actor_opt", "q_opt")

    def __init__(self, obs_dim: int, act_dim: int, cfg: SACConfig, device, seed: int):
        super().__init__(obs_dim, act_dim, cfg, device, seed)
        self.actor, self.qf1, self.qf2 = self.build(
            lambda: [Actor(obs_dim, act_dim, cfg.hidden)] + [QNetwork(obs_dim, act_dim, cfg.hidden) for _ in range(2)])
        self.qf1_target, self.qf2_target = frozen_copy(self.qf1), frozen_copy(self.qf2)

        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.actor_lr)
        self.q_opt = torch.optim.Adam(list(self.qf1.parameters()) + list(self.qf2.parameters()), lr=cfg.critic_lr)

        # Temperature: optimise log(alpha) so alpha stays positive.
        self.target_entropy = float(-act_dim if cfg.target_entropy is None else cfg.target_entropy)
        self.log_alpha = torch.tensor(math.log(cfg.init_alpha), device=self.device, requires_grad=cfg.autotune)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=cfg.alpha_lr) if cfg.autotune else None

    @property
    def alpha(self) -> float:
        return float(self.log_alpha.exp())

    def policy(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        if deterministic:
            return torch.tanh(self.actor(obs)[0])
        return self.actor.sample(obs, self.generator)[0]

    def update(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """One gradient step on the critics (and, every policy_frequency-th call, on the
        actor and alpha). Metrics that do not apply this step are NaN."""
        cfg = self.cfg
        obs, action, next_obs = batch["obs"], batch["action"], batch["next_obs"]
        reward, terminated = batch["reward"], batch["terminated"].float()
        alpha = self.log_alpha.detach().exp()  # the alpha used in this step's losses

        # --- critics: soft Bellman target, bootstrapped unless the episode truly ended
        with torch.no_grad():
            next_action, next_log_pi = self.actor.sample(next_obs, self.generator)
            q_next = torch.min(self.qf1_target(next_obs, next_action), self.qf2_target(next_obs, next_action))
            target = reward + (1.0 - terminated) * cfg.gamma * (q_next - alpha * next_log_pi)
        q1, q2 = self.qf1(obs, action), self.qf2(obs, action)
        critic_loss = F.mse_loss(q1, target) + F.mse_loss(q2, target)
        self.q_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.q_opt.step()

        nan = torch.tensor(float("nan"), device=self.device)
        actor_loss = alpha_loss = entropy = nan
        # --- actor and temperature (delayed if policy_frequency > 1)
        if self.num_updates % cfg.policy_frequency == 0:
            pi, log_pi = self.actor.sample(obs, self.generator)
            q_pi = torch.min(self.qf1(obs, pi), self.qf2(obs, pi))
            actor_loss = (alpha * log_pi - q_pi).mean()
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_opt.step()  # (the critics' stray grads from this are zeroed before their next step)
            entropy = -log_pi.detach().mean()
            if self.alpha_opt is not None:
                alpha_loss = -(self.log_alpha.exp() * (log_pi.detach() + self.target_entropy)).mean()
                self.alpha_opt.zero_grad(set_to_none=True)
                alpha_loss.backward()
                self.alpha_opt.step()

        # --- target critics: Polyak averaging every update
        with torch.no_grad():
            for net, tgt in ((self.qf1, self.qf1_target), (self.qf2, self.qf2_target)):
                for p, tp in zip(net.parameters(), tgt.parameters()):
                    tp.lerp_(p, cfg.tau)  # tp <- tp + tau * (p - tp)
        self.num_updates += 1

        # One device sync for all metrics.
        critic_v, actor_v, alpha_v, alpha_loss_v, q_v, entropy_v = torch.stack([
            critic_loss.detach(), actor_loss.detach(), alpha, alpha_loss.detach(),
            0.5 * (q1.detach().mean() + q2.detach().mean()), entropy,
        ]).tolist()
        return metrics(critic_loss=critic_v, actor_loss=actor_v, alpha=alpha_v, alpha_loss=alpha_loss_v,
                       q_mean=q_v, entropy=entropy_v)

    def state_dict(self) -> dict:
        return {**super().state_dict(), "log_alpha": self.log_alpha.detach().clone(),
                "alpha_opt": None if self.alpha_opt is None else self.alpha_opt.state_dict()}

    def load_state_dict(self, sd: dict) -> None:
        super().load_state_dict(sd)
        with torch.no_grad():
            self.log_alpha.copy_(sd["log_alpha"])
        if self.alpha_opt is not None:
            if sd["alpha_opt"] is None:
                raise ValueError("SAC.load_state_dict: checkpoint has no alpha optimizer (autotune was off)")
            self.alpha_opt.load_state_dict(sd["alpha_opt"])
