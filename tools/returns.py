"""What an episode is worth under each variant's reward — crashing at once, timing out at a
given clearance, reaching the target — and how close random exploration comes to the target.

    python -m dynarm.tools.returns [--task DynArmEnv1] [--episodes 200]

The three kinds of episode are composed from the task's own reward terms and table
(:mod:`dynarm.task.rewards`), with the arm at a constant clearance ``d_obs`` and moving
straight toward the target at a constant speed; random exploration is rolled out in the
env (uniform actions, traditional execution, training resets).
"""

from __future__ import annotations

import statistics
import sys

import torch

from dynarm import cli
from dynarm.config import apply_overrides, load_task_config
from dynarm.readings import READINGS, task_overrides
from dynarm.task import rewards
from dynarm.variants import VARIANTS, switches

from .tables import PAPER_TABLE3, policy_label


def episode_return(cfg: dict, *, d_tar0: float, steps: int, d_obs: float, speed: float, end: str,
                   qdot: float) -> float:
    """Return of an episode of ``steps`` steps at clearance ``d_obs`` (m) whose tip approaches
    the target by ``speed`` m per step from ``d_tar0``, every joint turning at ``qdot`` rad/s
    (for R_energy) under the action that turns it so with no guide, ``qdot / a_max`` (for R_action);
    ``end``: "collision", "timeout" or "success" (at the last step)."""
    rw, table = cfg["reward"], rewards.reward_table(cfg)
    action = max(-1.0, min(1.0, qdot / cfg["a_max"]))
    total, d_tar = 0.0, d_tar0
    for k in range(steps):
        last = k == steps - 1
        d_next = rw["eta"] / 2 if (last and end == "success") else max(d_tar - speed, rw["eta"])
        state = {
            "d_tar": torch.tensor([d_next]), "d_obs": torch.tensor([0.0 if (last and end == "collision") else d_obs]),
            "success": torch.tensor([last and end == "success"]), "collision": torch.tensor([last and end == "collision"]),
            "qdot": torch.full((1, 6), qdot), "action": torch.full((1, 6), action),
            # the tip on the straight line to the target (at the origin): no detour
            "ee_prev": torch.tensor([[d_tar, 0.0, 0.0]]), "ee_pos": torch.tensor([[d_next, 0.0, 0.0]]),
        }
        t = rewards.terms(state, torch.tensor([d_tar]), rw)
        total += float(rewards.compose(table, t, t["beta"])[0])
        d_tar = d_next
    return total


def random_exploration(task: str, episodes: int, seed: int = 0, reading: str = "paper") -> dict:
    """Uniform random actions from the training starts of ``reading``: the closest each
    episode gets to the target."""
    from dynarm.task import make_env

    cfg = apply_overrides(load_task_config(task), task_overrides(reading))
    env = make_env(task, task_config={**cfg, "guidance": False, "adaptive_reward": False})
    env.reset(seed=seed)
    g = torch.Generator().manual_seed(seed)
    closest, lengths, collisions = [], [], 0
    for _ in range(episodes):
        env.reset()
        best, n = float("inf"), 0
        while True:
            _, _, term, trunc, info = env.step(2 * torch.rand(1, 6, generator=g) - 1)
            best, n = min(best, float(info["d_tar"][0])), n + 1
            if term.any() or trunc.any():
                collisions += int(info["collision"][0])
                break
        closest.append(best)
        lengths.append(n)
    eta = env.cfg["reward"]["eta"]
    env.close()
    return {"closest_median": statistics.median(closest), "closest_min": min(closest),
            "within_eta": sum(c < eta for c in closest) / episodes, "within_0.2": sum(c < 0.2 for c in closest) / episodes,
            "mean_length": statistics.fmean(lengths), "collision": collisions / episodes}


def variance_floor(success: float, spread: float) -> float:
    """The variance of a two-valued outcome: ``success`` (a share) of the trials ``spread`` apart
    from the others. Over all trials a return's variance is at least this much when the rest
    of the return does not depend on the outcome."""
    return success * (1 - success) * spread**2


@cli.entry_point()
def main(argv: list[str] | None = None) -> int:
    p = cli.OneLineParser(prog="python -m dynarm.tools.returns", description=__doc__.splitlines()[0])
    p.add_argument("--task", default="DynArmEnv1", choices=["DynArmEnv1", "DynArmEnv2"])
    p.add_argument("--reading", default="paper", choices=READINGS, help="the task's reading (dynarm/conf/reading)")
    p.add_argument("--episodes", type=int, default=200, help="random-exploration episodes")
    p.add_argument("--qdot", type=float, default=0.2, help="rad/s every joint turns at in the composed episodes")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    base = apply_overrides(load_task_config(a.task), task_overrides(a.reading))
    d0 = 1.0  # m: the start tip is about 1.0 m from the nominal target
    cases = [("collision at step 1", dict(steps=1, d_obs=0.03, speed=0.0, end="collision"))]
    cases += [(f"timeout, 100 steps at d_obs {d:.2f} m", dict(steps=100, d_obs=d, speed=0.0, end="timeout"))
              for d in (0.05, 0.1, 0.2, 0.3, 0.5)]
    cases += [(f"success in {n} steps at d_obs {d:.2f} m", dict(steps=n, d_obs=d, speed=(d0 - 0.05) / n, end="success"))
              for n, d in ((35, 0.1), (35, 0.2), (60, 0.2))]
    print(f"{a.task}, reading {a.reading}: episode returns under each variant's reward (tip starting {d0} m from the target, "
          f"joints at {a.qdot} rad/s)")
    print(f"{'episode':<34}" + "".join(f"{v:>14}" for v in VARIANTS))
    for name, kw in cases:
        row = [episode_return({**base, **switches(v)}, d_tar0=d0, qdot=a.qdot, **kw) for v in VARIANTS]
        print(f"{name:<34}" + "".join(f"{r:>14.2f}" for r in row))
    r = random_exploration(a.task, a.episodes, reading=a.reading)
    print(f"\nuniform random actions, {a.episodes} training episodes: closest approach to the target median "
          f"{r['closest_median']:.3f} m, best {r['closest_min']:.3f} m; within eta {100 * r['within_eta']:.1f} %, "
          f"within 0.2 m {100 * r['within_0.2']:.1f} %; mean length {r['mean_length']:.1f} steps, "
          f"{100 * r['collision']:.1f} % end in a collision")
    rw = base["reward"]
    spread = rw["success_bonus"] - rw["collision_penalty"]
    print(f"\nThe paper's Table 3 variances against the least a mix of successes and failures implies over all trials "
          f"(terminal rewards {spread:g} apart; failures as 100-step timeouts for the steps):")
    print(f"{'policy':<18}{'success %':>10}{'reward var':>12}{'floor':>9}{'step var':>10}{'floor':>9}")
    for (algo, variant), (succ, _, rvar, steps, svar) in PAPER_TABLE3.items():
        name, p = policy_label(algo, variant), succ / 100
        print(f"{name:<18}{succ:>10.2f}{rvar:>12.2f}{variance_floor(p, spread):>9.1f}{svar:>10.2f}"
              f"{variance_floor(p, base['max_episode_steps'] - steps):>9.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
