"""Benchmarks that print numbers (not tests).

    python -m dynarm.bench env [--steps 2000] [--backend physx_cpu] [--num-envs 1]

``env``: DynArmEnv2 steps/s (random actions in [-1, 1], guided execution at rate 0.5,
contacts, distances and reward included; episodes reset when they end) next to
ManiSkill's own ``Empty-v1`` (its default robot, random actions) in the same process,
and their ratio. With ``--backend physx_cuda --num-envs N`` both run batched on the GPU
and the figures are env-steps/s (N envs per step).
"""

from __future__ import annotations

import argparse
import sys
import time

import torch


def _time_steps(env, steps: int, act, reset_done) -> float:
    env.reset(seed=0)
    for _ in range(20):  # warm-up: first steps allocate buffers
        reset_done(*env.step(act())[2:4])
    t = time.perf_counter()
    for _ in range(steps):
        reset_done(*env.step(act())[2:4])
    if torch.cuda.is_available():
        torch.cuda.synchronize()
    return steps * env.unwrapped.num_envs / (time.perf_counter() - t)


def bench_env(steps: int, backend: str, num_envs: int) -> dict:
    import gymnasium as gym
    import mani_skill.envs  # noqa: F401  (registers Empty-v1)

    from dynarm.envs import make_env

    g = torch.Generator().manual_seed(0)
    ours = make_env("DynArmEnv2", num_envs=num_envs, sim_backend=backend)
    ours.set_rate(0.5)

    def reset_ours(term, trunc):
        done = term | trunc
        if done.any():
            ours.reset(options={"env_idx": torch.nonzero(done).flatten()})

    act_ours = lambda: (2 * torch.rand(num_envs, 6, generator=g) - 1).to(ours.device)  # noqa: E731
    ours_sps = _time_steps(ours, steps, act_ours, reset_ours)
    ours.close()

    empty = gym.make("Empty-v1", num_envs=num_envs, sim_backend=backend, render_backend="none", obs_mode="state")
    space = empty.unwrapped.single_action_space
    low, high = torch.as_tensor(space.low), torch.as_tensor(space.high)
    act_empty = lambda: (low + (high - low) * torch.rand(num_envs, *space.shape, generator=g)).to(empty.unwrapped.device)  # noqa: E731
    empty_sps = _time_steps(empty, steps, act_empty, lambda term, trunc: None)  # Empty-v1 never terminates
    empty.close()
    return {"DynArmEnv2": ours_sps, "Empty-v1": empty_sps, "ratio": ours_sps / empty_sps}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="dynarm benchmarks")
    sub = p.add_subparsers(dest="what", required=True)
    e = sub.add_parser("env", help="DynArmEnv2 steps/s next to ManiSkill's Empty-v1")
    e.add_argument("--steps", type=int, default=2000)
    e.add_argument("--backend", default="physx_cpu", choices=["physx_cpu", "physx_cuda"])
    e.add_argument("--num-envs", type=int, default=1)
    e.add_argument("--threads", type=int, default=1, help="torch CPU threads (1 is fastest for one env)")
    a = p.parse_args(argv)
    if a.backend == "physx_cpu" and a.num_envs != 1:
        p.error("physx_cpu runs one env per process: use --num-envs 1, or --backend physx_cuda")
    if a.backend == "physx_cuda" and not torch.cuda.is_available():
        p.error("--backend physx_cuda needs a CUDA device, and torch sees none")
    torch.set_num_threads(a.threads)
    r = bench_env(a.steps, a.backend, a.num_envs)
    unit = "steps/s" if a.num_envs == 1 else f"env-steps/s ({a.num_envs} envs)"
    print(f"backend {a.backend}, {a.steps} steps, torch threads {a.threads}")
    print(f"{'env':<12} {unit}")
    print(f"{'DynArmEnv2':<12} {r['DynArmEnv2']:.0f}")
    print(f"{'Empty-v1':<12} {r['Empty-v1']:.0f}")
    print(f"ratio DynArmEnv2 / Empty-v1 = {r['ratio']:.2f}  (target >= 0.5)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
