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

Determinism: weights drawn from a CPU generator seeded with `seed` (global RNG untouched);
exploration noise from the agent's own `self.generator` (seed + 1), saved in `state_dict`.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from .nets import QNetwork, init_from_generator, mlp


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
        # YAML may hand us lists and strings such as "3e-4"; normalise and check once here.
        self.hidden = tuple(int(h) for h in self.hidden)
        for k in ("actor_lr", "critic_lr", "gamma", "tau", "exploration_noise"):
            setattr(self, k, float(getattr(self, k)))
        self.batch_size, self.policy_frequency = int(self.batch_size), int(self.policy_frequency)
        if not self.hidden or min(self.hidden) <= 0:
            raise ValueError(f"DDPGConfig.hidden must be non-empty positive widths, got {self.hidden}")
        if not (0.0 <= self.gamma <= 1.0 and 0.0 < self.tau <= 1.0):
            raise ValueError(f"DDPGConfig: need 0 <= gamma <= 1 and 0 < tau <= 1, got {self.gamma}, {self.tau}")
        if self.exploration_noise < 0 or self.batch_size <= 0 or self.policy_frequency <= 0:
            raise ValueError("DDPGConfig: exploration_noise >= 0, batch_size > 0 and policy_frequency > 0 required")


class Actor(nn.Module):
    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.net = mlp(obs_dim, hidden, act_dim)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(obs))


class DDPG:
    name = "ddpg"

    def __init__(self, obs_dim: int, act_dim: int, cfg: DDPGConfig, device, seed: int):
        self.obs_dim, self.act_dim, self.cfg = int(obs_dim), int(act_dim), cfg
        self.device = torch.device(device)
        self.seed = int(seed)

        # Build on the CPU from our own generator, then move: same weights on any device,
        # and the caller's global RNG stream is not consumed (fork_rng restores it).
        init_gen = torch.Generator().manual_seed(self.seed)
        with torch.random.fork_rng(devices=[]):
            actor, qf = Actor(obs_dim, act_dim, cfg.hidden), QNetwork(obs_dim, act_dim, cfg.hidden)
        init_from_generator(actor, init_gen)
        init_from_generator(qf, init_gen)
        self.actor, self.qf = actor.to(self.device), qf.to(self.device)
        self.actor_target, self.qf_target = copy.deepcopy(self.actor), copy.deepcopy(self.qf)
        for p in list(self.actor_target.parameters()) + list(self.qf_target.parameters()):
            p.requires_grad_(False)

        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.actor_lr)
        self.q_opt = torch.optim.Adam(self.qf.parameters(), lr=cfg.critic_lr)

        # Exploration noise comes from here (seed + 1: not the stream that drew the weights).
        self.generator = torch.Generator(device=self.device).manual_seed(self.seed + 1)
        self.num_updates = 0

    @torch.no_grad()
    def act(self, obs: torch.Tensor, deterministic: bool = False) -> torch.Tensor:
        """(N, obs_dim) -> (N, act_dim) in [-1, 1], returned on obs' device."""
        out_device = obs.device if isinstance(obs, torch.Tensor) else self.device
        obs = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        action = self.actor(obs)
        if not deterministic:
            noise = torch.randn(action.shape, generator=self.generator, device=self.device, dtype=action.dtype)
            action = (action + self.cfg.exploration_noise * noise).clamp(-1.0, 1.0)
        return action.to(out_device)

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

        nan = float("nan")
        critic_v, actor_v, q_v = torch.stack([critic_loss.detach(), actor_loss.detach(), q.detach().mean()]).tolist()
        return {"critic_loss": critic_v, "actor_loss": actor_v, "alpha": nan, "alpha_loss": nan, "q_mean": q_v, "entropy": nan}

    def state_dict(self) -> dict:
        return {
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "actor": self.actor.state_dict(),
            "qf": self.qf.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "qf_target": self.qf_target.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "q_opt": self.q_opt.state_dict(),
            "generator": self.generator.get_state(),
            "num_updates": self.num_updates,
        }

    def load_state_dict(self, sd: dict) -> None:
        if (int(sd["obs_dim"]), int(sd["act_dim"])) != (self.obs_dim, self.act_dim):
            raise ValueError(f"DDPG.load_state_dict: checkpoint is for obs/act dims {sd['obs_dim']}/{sd['act_dim']}, agent has {self.obs_dim}/{self.act_dim}")
        for k in ("actor", "qf", "actor_target", "qf_target"):
            getattr(self, k).load_state_dict(sd[k])
        self.actor_opt.load_state_dict(sd["actor_opt"])
        self.q_opt.load_state_dict(sd["q_opt"])
        self.generator.set_state(sd["generator"].cpu())
        self.num_updates = int(sd["num_updates"])
