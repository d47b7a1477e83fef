"""Deep Deterministic Policy Gradient (Lillicrap et al. 2016), CleanRL-style.

The paper we reproduce gives no hyper-parameters; these are the usual ones (CleanRL's
defaults except ``policy_frequency``: CleanRL delays the actor and target updates to every
second critic step, TD3's trick; here they follow every critic step, as in the original
DDPG; and ``twin_critics``, on), all fields of `DDPGConfig`:

    hidden            (256, 256)  MLP widths, ReLU, for the actor and the critic
    actor_lr          3e-4        Adam
    critic_lr         3e-4        Adam
    gamma             0.99        discount
    tau               0.005       Polyak factor for both target networks
    batch_size        256         read by the trainer when it samples the buffer
    exploration_noise 0.1         std of the Gaussian added to actions in `act`, in action
                                  units (actions in [-1, 1]); the result is clipped to [-1, 1]
    policy_frequency  1           actor and targets updated on every k-th critic update
    critic_layer_norm False       LayerNorm after each hidden layer of the critic and its target
                                  (Linear -> LayerNorm -> ReLU; actor unchanged), as in SAC
    twin_critics      True        two critics and the clipped double-Q target: the Bellman
                                  target takes the smaller of the two target critics, and the
                                  actor ascends the first (TD3's rule, Fujimoto et al. 2018;
                                  no target-policy smoothing or delay). On because with one
                                  critic its Q diverged on this task (docs/experiments/matrix.md: DDPG's
                                  critic diverges)

Actor: deterministic, tanh output in [-1, 1]. Two critics Q1, Q2 (one without
``twin_critics``, the original DDPG), with target copies of actor and critics. No
target-policy smoothing or delayed actor (with them, this would be TD3).

The update is CleanRL's, in the same order, each loss a method and its gradient
autograd's, as in SAC (``nets.EnsembleMLP``, the critics one ensemble). Seeding, acting, metrics and state dicts are
shared with SAC (`base.py`); the exploration noise comes from the agent's own generator.
"""

from __future__ import annotations


import torch

from dynarm.config import DDPGConfig

from .adam import Adam
from .base import Agent, frozen_copy, polyak
from .nets import EnsembleMLP, Stack


class DDPG(Agent):
    name = "ddpg"
    NETS = ("actor", "q", "actor_target", "q_target")
    OPTIMIZERS = ("actor_opt", "q_opt")

    def __init__(self, obs_dim: int, act_dim: int, cfg: DDPGConfig, device, seed: int, learner: bool = True):
        super().__init__(obs_dim, act_dim, cfg, device, seed, learner)
        self.actor, self.q = self.build(EnsembleMLP(1, (obs_dim, *cfg.hidden, act_dim)),
                                        EnsembleMLP(2 if cfg.twin_critics else 1, (obs_dim + act_dim, *cfg.hidden, 1),
                                                    layer_norm=cfg.critic_layer_norm))
        self.actor_target, self.q_target = frozen_copy(self.actor), frozen_copy(self.q)
        self.init_optimizers(actor_opt=lambda: Adam(self.actor.parameters(), cfg.actor_lr),
                             q_opt=lambda: Adam(self.q.parameters(), cfg.critic_lr))

    def policy(self, obs: torch.Tensor, deterministic: bool) -> torch.Tensor:
        action = torch.tanh(self.actor(obs)[0])
        if not deterministic:
            noise = torch.randn(action.shape, generator=self.generator, device=self.device, dtype=action.dtype)
            action = (action + self.cfg.exploration_noise * noise).clamp(-1.0, 1.0)
        return action

    @staticmethod
    def update_group(group, agents: list[DDPG], batches: list[dict[str, torch.Tensor]]) -> None:
        """One critic step of each agent (and, every policy_frequency-th update, one actor step
        and a target update). Metrics accumulate (see ``metrics``)."""
        a0 = agents[0]
        batch = {k: torch.stack([b[k] for b in batches]) for k in batches[0]}  # (K, B, ...)
        critic_loss, q = a0.critic_loss(batch, Stack([a.actor_target for a in agents]), Stack([a.q for a in agents]),
                                        Stack([a.q_target for a in agents]))
        group.step("q_opt", critic_loss.sum(), [p for a in agents for p in a.q.parameters()])
        q_mean = q.mean((1, 2))
        for i, a in enumerate(agents):
            a.record_metrics(critic_loss=critic_loss[i], q_mean=q_mean[i])
        act = [i for i, a in enumerate(agents) if a.num_updates % a0.cfg.policy_frequency == 0]
        if act:  # targets right after (CleanRL / TD3 order)
            stepping = [agents[i] for i in act]
            actor_loss = a0.actor_loss(batch["obs"][act], Stack([a.actor for a in stepping]), Stack([a.q for a in stepping]))
            group.step("actor_opt", actor_loss.sum(), [p for a in stepping for p in a.actor.parameters()])
            for j, a in enumerate(stepping):
                a.record_metrics(actor_loss=actor_loss[j])
            polyak([a.actor_target for a in stepping] + [a.q_target for a in stepping],
                   [a.actor for a in stepping] + [a.q for a in stepping], a0.cfg.tau)
        for a in agents:
            a.num_updates += 1

    def critic_loss(self, batch: dict[str, torch.Tensor], actor_target: Stack, q_net: Stack, q_target: Stack):
        """Per agent (the leading dim K of ``batch``; the nets of those K agents): the sum of each
        critic's mse to the Bellman target of the target nets (bootstrapped unless the episode
        truly ended), (K,); and the critics' values (K, critics, B)."""
        obs, action, next_obs = batch["obs"], batch["action"], batch["next_obs"]
        with torch.no_grad():
            next_action = torch.tanh(actor_target(next_obs)[:, 0])
            # clipped double Q with twin critics: the smaller (with one critic, its own value)
            q_next = q_target(torch.cat([next_obs, next_action], -1))[..., 0].amin(1)
            target = batch["reward"] + (1.0 - batch["terminated"].float()) * self.cfg.gamma * q_next
        q = q_net(torch.cat([obs, action], -1))[..., 0]
        return (q - target[:, None]).pow(2).mean(2).sum(1), q.detach()

    def actor_loss(self, obs: torch.Tensor, actor: Stack, q_net: Stack) -> torch.Tensor:
        """Per agent: -Q1(s, mu(s)) (the actor ascends the first critic, TD3's rule with twin
        critics), (K,)."""
        return -q_net(torch.cat([obs, torch.tanh(actor(obs)[:, 0])], -1))[:, 0, :, 0].mean(1)
