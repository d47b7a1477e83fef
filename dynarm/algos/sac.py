"""Soft Actor-Critic (Haarnoja et al. 2018, "SAC v2": twin critics, learned temperature).

The paper we reproduce gives no hyper-parameters; these are the usual ones
(Stable-Baselines3's defaults; CleanRL's too, except its critic rate 1e-3 and its actor
updates delayed to every second step), all fields of `SACConfig`:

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
    critic_layer_norm False      LayerNorm after each hidden layer of the critics and their
                                 targets (Linear -> LayerNorm -> ReLU; actor unchanged): a remedy
                                 to try for late collapse with rising Q (value overestimation)

Policy: tanh-squashed diagonal Gaussian, log_std clamped to [-5, 2]; actions in [-1, 1]
(the environment scales them). Deterministic action = tanh(mean).

The update is CleanRL's, in the same order (critics, then actor and alpha against the
updated critics, then the targets), each loss a method and its gradient autograd's
(``nets.EnsembleMLP``: both critics in one batched pass, the actor's two heads in one
layer). Seeding, acting, metrics and state dicts: ``base.py``.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from dynarm.config import SACConfig

from .adam import Adam
from .base import Agent, frozen_copy, polyak
from .nets import EnsembleMLP, Stack

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


def squashed_gaussian(z: torch.Tensor, eps: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Actor output ``z`` = [mean, log_std] (B, 2A) and noise ``eps`` (B, A) ->
    ``a = tanh(u)``, ``u = mean + std eps``, and log pi(a|s)."""
    mean, log_std_raw = z.chunk(2, dim=-1)
    log_std = log_std_raw.clamp(LOG_STD_MIN, LOG_STD_MAX)
    std = log_std.exp()
    u = mean + std * eps
    # Gaussian log-density of u, then the tanh change of variables:
    # log(1 - tanh(u)^2) = 2 * (log 2 - u - softplus(-2u)), stable for large |u|.
    log_pi = (-0.5 * eps.pow(2) - log_std - HALF_LOG_2PI).sum(-1)
    log_pi = log_pi - (2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))).sum(-1)
    return torch.tanh(u), log_pi


class SAC(Agent):
    name = "sac"
    NETS = ("actor", "q", "q_target")
    OPTIMIZERS = ("actor_opt", "q_opt")
    JOINT_EXTRA = ("alpha_opt",)

    def __init__(self, obs_dim: int, act_dim: int, cfg: SACConfig, device, seed: int, learner: bool = True):
        super().__init__(obs_dim, act_dim, cfg, device, seed, learner)
        self.actor, self.q = self.build(
            EnsembleMLP(1, (obs_dim, *cfg.hidden, 2 * act_dim), head_split=(act_dim, act_dim)),  # [mean, log_std]
            EnsembleMLP(2, (obs_dim + act_dim, *cfg.hidden, 1), layer_norm=cfg.critic_layer_norm),  # Q1, Q2
        )
        self.q_target = frozen_copy(self.q)
        # Temperature: optimise log(alpha) so alpha stays positive.
        self.target_entropy = float(-act_dim if cfg.target_entropy is None else cfg.target_entropy)
        self.log_alpha = torch.tensor(math.log(cfg.init_alpha), device=self.device, requires_grad=cfg.autotune)
        self.init_optimizers(actor_opt=lambda: Adam(self.actor.parameters(), cfg.actor_lr),
                             q_opt=lambda: Adam(self.q.parameters(), cfg.critic_lr),
                             alpha_opt=lambda: Adam([self.log_alpha], cfg.alpha_lr) if cfg.autotune else None)

    @property
    def alpha(self) -> float:
        return float(self.log_alpha.exp())

    def policy(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        z = self.actor(obs)[0]
        if deterministic:
            return torch.tanh(z[:, : self.act_dim])
        eps = torch.randn(z.shape[0], self.act_dim, generator=self.generator, device=self.device, dtype=z.dtype)
        return squashed_gaussian(z, eps)[0]

    @staticmethod
    def update_group(group, agents: list[SAC], batches: list[dict[str, torch.Tensor]]) -> None:
        """One gradient step of each agent on its critics (and, every policy_frequency-th update,
        on its actor and alpha), then its target critics. Metrics accumulate (see ``metrics``)."""
        a0, K = agents[0], len(agents)
        batch = {k: torch.stack([b[k] for b in batches]) for k in batches[0]}  # (K, B, ...)
        B, A = batch["obs"].shape[1], a0.act_dim
        alpha = torch.stack([a.log_alpha.detach().exp() for a in agents])  # the alpha used in this step's losses
        actor_step = [a.num_updates % a0.cfg.policy_frequency == 0 for a in agents]
        eps_next, eps = [], []
        for a, act in zip(agents, actor_step):  # each agent's draws in the order it makes them alone
            eps_next.append(torch.randn(B, A, generator=a.generator, device=a.device))
            if act:
                eps.append(torch.randn(B, A, generator=a.generator, device=a.device))

        actors = Stack([a.actor for a in agents])  # its weights serve both losses: the critic step leaves them
        critic_loss, q = a0.critic_loss(batch, torch.stack(eps_next), alpha, actors,
                                        Stack([a.q for a in agents]), Stack([a.q_target for a in agents]))
        group.step("q_opt", critic_loss.sum(), [p for a in agents for p in a.q.parameters()])
        q_mean = q.mean((1, 2))
        for i, a in enumerate(agents):
            a.record_metrics(critic_loss=critic_loss[i], alpha=alpha[i], q_mean=q_mean[i])
        if any(actor_step):  # against the updated critics, as CleanRL's update
            act = [i for i, s in enumerate(actor_step) if s]
            stepping = [agents[i] for i in act]
            if len(act) < K:
                actors = Stack([a.actor for a in stepping])
            actor_loss, log_pi = a0.actor_loss(batch["obs"][act], torch.stack(eps), alpha[act], actors,
                                               Stack([a.q for a in stepping]))
            group.step("actor_opt", actor_loss.sum(), [p for a in stepping for p in a.actor.parameters()])
            entropy = -log_pi.mean(1)
            for j, a in enumerate(stepping):
                a.record_metrics(actor_loss=actor_loss[j], entropy=entropy[j])
            if a0.alpha_opt is not None:
                log_alphas = [a.log_alpha for a in stepping]
                alpha_loss = -(torch.stack([la.exp() for la in log_alphas])[:, None] * (log_pi + a0.target_entropy)).mean(1)
                group.step("alpha_opt", alpha_loss.sum(), log_alphas)
                for j, a in enumerate(stepping):
                    a.record_metrics(alpha_loss=alpha_loss[j])
        polyak([a.q_target for a in agents], [a.q for a in agents], a0.cfg.tau)  # every update
        for a in agents:
            a.num_updates += 1

    def critic_loss(self, batch: dict[str, torch.Tensor], eps_next: torch.Tensor, alpha: torch.Tensor,
                    actor: Stack, q_net: Stack, q_target: Stack):
        """Per agent (the leading dim K of ``batch``, ``eps_next`` and ``alpha``; the nets of
        those K agents): mse(Q1, y) + mse(Q2, y) for the soft Bellman target y, bootstrapped
        unless the episode truly ended, (K,); and the critics' values (K, 2, B)."""
        obs, action, next_obs = batch["obs"], batch["action"], batch["next_obs"]
        with torch.no_grad():
            next_action, next_log_pi = squashed_gaussian(actor(next_obs)[:, 0], eps_next)
            q_next = q_target(torch.cat([next_obs, next_action], -1)).squeeze(-1).amin(1)
            not_done = 1.0 - batch["terminated"].float()
            target = batch["reward"] + not_done * self.cfg.gamma * (q_next - alpha[:, None] * next_log_pi)
        q = q_net(torch.cat([obs, action], -1)).squeeze(-1)
        return (q - target[:, None]).pow(2).mean(2).sum(1), q.detach()

    def actor_loss(self, obs: torch.Tensor, eps: torch.Tensor, alpha: torch.Tensor, actor: Stack, q_net: Stack):
        """Per agent: E[alpha log pi(a|s) - min(Q1, Q2)(s, a)], a = the actor's sample with noise
        ``eps``, (K,); and log pi (K, B, no gradient)."""
        pi, log_pi = squashed_gaussian(actor(obs)[:, 0], eps)
        q_pi = q_net(torch.cat([obs, pi], -1)).squeeze(-1).min(1).values
        return (alpha[:, None] * log_pi - q_pi).mean(1), log_pi.detach()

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
