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

Determinism: network weights are drawn from a CPU generator seeded with `seed` (the global
RNG is left untouched), and all sampling noise (in `act` and `update`) comes from the
agent's own `self.generator`, seeded with `seed + 1`. Its state is part of `state_dict`,
so a save / load continues bit-identically on the same device.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from .nets import QNetwork, init_from_generator, mlp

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
        # YAML may hand us lists and strings such as "3e-4"; normalise and check once here.
        self.hidden = tuple(int(h) for h in self.hidden)
        for k in ("actor_lr", "critic_lr", "alpha_lr", "gamma", "tau", "init_alpha"):
            setattr(self, k, float(getattr(self, k)))
        self.batch_size, self.policy_frequency = int(self.batch_size), int(self.policy_frequency)
        self.autotune = bool(self.autotune)
        if self.target_entropy is not None:
            self.target_entropy = float(self.target_entropy)
        if not self.hidden or min(self.hidden) <= 0:
            raise ValueError(f"SACConfig.hidden must be non-empty positive widths, got {self.hidden}")
        if not (0.0 <= self.gamma <= 1.0 and 0.0 < self.tau <= 1.0):
            raise ValueError(f"SACConfig: need 0 <= gamma <= 1 and 0 < tau <= 1, got {self.gamma}, {self.tau}")
        if self.init_alpha <= 0 or self.batch_size <= 0 or self.policy_frequency <= 0:
            raise ValueError("SACConfig: init_alpha, batch_size and policy_frequency must be positive")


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


class SAC:
    name = "sac"

    def __init__(self, obs_dim: int, act_dim: int, cfg: SACConfig, device, seed: int):
        self.obs_dim, self.act_dim, self.cfg = int(obs_dim), int(act_dim), cfg
        self.device = torch.device(device)
        self.seed = int(seed)

        # Build on the CPU from our own generator, then move: same weights on any device,
        # and the caller's global RNG stream is not consumed (fork_rng restores it).
        init_gen = torch.Generator().manual_seed(self.seed)
        with torch.random.fork_rng(devices=[]):
            nets = [Actor(obs_dim, act_dim, cfg.hidden)] + [QNetwork(obs_dim, act_dim, cfg.hidden) for _ in range(2)]
        for net in nets:
            init_from_generator(net, init_gen)
        self.actor, self.qf1, self.qf2 = (n.to(self.device) for n in nets)
        self.qf1_target, self.qf2_target = copy.deepcopy(self.qf1), copy.deepcopy(self.qf2)
        for p in list(self.qf1_target.parameters()) + list(self.qf2_target.parameters()):
            p.requires_grad_(False)

        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.actor_lr)
        self.q_opt = torch.optim.Adam(list(self.qf1.parameters()) + list(self.qf2.parameters()), lr=cfg.critic_lr)

        # Temperature: optimise log(alpha) so alpha stays positive.
        self.target_entropy = float(-act_dim if cfg.target_entropy is None else cfg.target_entropy)
        self.log_alpha = torch.tensor(math.log(cfg.init_alpha), device=self.device, requires_grad=cfg.autotune)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=cfg.alpha_lr) if cfg.autotune else None

        # All sampling noise comes from here (seed + 1: not the stream that drew the weights).
        self.generator = torch.Generator(device=self.device).manual_seed(self.seed + 1)
        self.num_updates = 0

    @property
    def alpha(self) -> float:
        return float(self.log_alpha.exp())

    @torch.no_grad()
    def act(self, obs: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        """(N, obs_dim) -> (N, act_dim) in [-1, 1], returned on obs' device."""
        out_device = obs.device if isinstance(obs, torch.Tensor) else self.device
        obs = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        if deterministic:
            action = torch.tanh(self.actor(obs)[0])
        else:
            action = self.actor.sample(obs, self.generator)[0]
        return action.to(out_device)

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
        vals = torch.stack([
            critic_loss.detach(), actor_loss.detach(), alpha, alpha_loss.detach(),
            0.5 * (q1.detach().mean() + q2.detach().mean()), entropy,
        ]).tolist()
        return dict(zip(("critic_loss", "actor_loss", "alpha", "alpha_loss", "q_mean", "entropy"), vals))

    def state_dict(self) -> dict:
        return {
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "actor": self.actor.state_dict(),
            "qf1": self.qf1.state_dict(),
            "qf2": self.qf2.state_dict(),
            "qf1_target": self.qf1_target.state_dict(),
            "qf2_target": self.qf2_target.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "q_opt": self.q_opt.state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
            "alpha_opt": None if self.alpha_opt is None else self.alpha_opt.state_dict(),
            "generator": self.generator.get_state(),
            "num_updates": self.num_updates,
        }

    def load_state_dict(self, sd: dict) -> None:
        if (int(sd["obs_dim"]), int(sd["act_dim"])) != (self.obs_dim, self.act_dim):
            raise ValueError(f"SAC.load_state_dict: checkpoint is for obs/act dims {sd['obs_dim']}/{sd['act_dim']}, agent has {self.obs_dim}/{self.act_dim}")
        for k in ("actor", "qf1", "qf2", "qf1_target", "qf2_target"):
            getattr(self, k).load_state_dict(sd[k])
        self.actor_opt.load_state_dict(sd["actor_opt"])
        self.q_opt.load_state_dict(sd["q_opt"])
        with torch.no_grad():
            self.log_alpha.copy_(sd["log_alpha"])
        if self.alpha_opt is not None:
            if sd["alpha_opt"] is None:
                raise ValueError("SAC.load_state_dict: checkpoint has no alpha optimizer (autotune was off)")
            self.alpha_opt.load_state_dict(sd["alpha_opt"])
        self.generator.set_state(sd["generator"].cpu())
        self.num_updates = int(sd["num_updates"])
