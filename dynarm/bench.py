"""Benchmarks that print numbers (not tests).

    python -m dynarm.bench env [--steps 2000] [--backend physx_cpu] [--num-envs 1]

    python -m dynarm.bench baselines [--trials 500]

``baselines``: the evaluation protocol (seeded DynArmEnv2 scenarios) run by two policies that
need no training: uniform random actions (traditional execution) and IK alone (guided
execution at rate 0) — the floor and the scripted reference for a learned policy.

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
    for _ in range(20):  # warm-up: first steps allocate buffers (and compile)
        reset_done(*env.step(act())[2:4])
    t = time.perf_counter()
    for _ in range(steps):
        reset_done(*env.step(act())[2:4])
    if torch.cuda.is_available():
        torch.cuda.synchronize()
    return steps * env.unwrapped.num_envs / (time.perf_counter() - t)


def bench_env(steps: int, backend: str, num_envs: int, rounds: int = 3) -> dict:
    """Steps/s of DynArmEnv2 with its step math compiled and eager, and of Empty-v1, built
    side by side in one process and timed in alternating rounds (medians)."""
    import statistics

    import gymnasium as gym
    import mani_skill.envs  # noqa: F401  (registers Empty-v1)

    from dynarm.task import make_env

    g = torch.Generator().manual_seed(0)
    runs = {}
    for name, compiled in (("DynArmEnv2", True), ("DynArmEnv2 eager", False)):
        env = make_env("DynArmEnv2", num_envs=num_envs, sim_backend=backend, compile=compiled)
        env.set_rate(0.5)
        env.reset(seed=0)

        def reset_done(term, trunc, env=env):
            done = term | trunc
            if done.any():
                env.reset(options={"env_idx": torch.nonzero(done).flatten()})

        def act(env=env):
            return (2 * torch.rand(num_envs, 6, generator=g) - 1).to(env.device)

        runs[name] = (env, act, reset_done)
    empty = gym.make("Empty-v1", num_envs=num_envs, sim_backend=backend, render_backend="none", obs_mode="state")
    empty.reset(seed=0)
    space = empty.unwrapped.single_action_space
    low, high = torch.as_tensor(space.low), torch.as_tensor(space.high)

    def act_empty():
        return (low + (high - low) * torch.rand(num_envs, *space.shape, generator=g)).to(empty.unwrapped.device)

    runs["Empty-v1"] = (empty, act_empty, lambda term, trunc: None)  # Empty-v1 never terminates
    rates: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(rounds):
        for name, (env, act, reset_done) in runs.items():
            rates[name].append(_time_steps(env, steps // rounds, act, reset_done))
    for env, _, _ in runs.values():
        env.close()
    out = {k: statistics.median(v) for k, v in rates.items()}
    out["ratio"] = out["DynArmEnv2"] / out["Empty-v1"]
    out["ratio eager"] = out["DynArmEnv2 eager"] / out["Empty-v1"]
    return out


def profile_env(steps: int, backend: str, num_envs: int, top: int = 25) -> None:
    """Where a DynArmEnv2 step's time goes (profiling inflates each Python call a little)."""
    import cProfile
    import pstats

    from dynarm.task import make_env

    env = make_env("DynArmEnv2", num_envs=num_envs, sim_backend=backend, compile=True)
    env.set_rate(0.5)
    g = torch.Generator().manual_seed(0)

    def reset_done(term, trunc):
        done = term | trunc
        if done.any():
            env.reset(options={"env_idx": torch.nonzero(done).flatten()})

    act = lambda: (2 * torch.rand(num_envs, 6, generator=g) - 1).to(env.device)  # noqa: E731
    prof = cProfile.Profile()
    prof.enable()
    _time_steps(env, steps, act, reset_done)
    prof.disable()
    env.close()
    print(f"\nprofile of {steps} DynArmEnv2 steps (cumulative seconds; divide by {steps} for per step):")
    pstats.Stats(prof).sort_stats("cumulative").print_stats(top)


def bench_baselines(trials: int, task: str = "DynArmEnv2") -> dict[str, dict]:
    from dynarm.task import make_env

    out = {}
    for name, guided in (("random", False), ("ik_only", True)):
        env = make_env(task, guidance=guided)
        env.set_rate(0.0 if guided else 1.0)
        g = torch.Generator().manual_seed(0)
        succ = coll = steps = 0
        returns = []
        for k in range(trials):
            env.reset(options={"scenario": torch.tensor([k])})
            ret = 0.0
            while True:
                a = 2 * torch.rand(1, 6, generator=g) - 1 if name == "random" else torch.zeros(1, 6)
                _, r, term, trunc, info = env.step(a)
                ret += float(r[0])
                steps += 1
                if term.any() or trunc.any():
                    break
            succ += int(info["success"][0])
            coll += int(info["collision"][0])
            returns.append(ret)
        env.close()
        out[name] = dict(success_pct=100 * succ / trials, collision_pct=100 * coll / trials,
                         avg_steps=steps / trials, avg_reward=sum(returns) / trials)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="dynarm benchmarks")
    sub = p.add_subparsers(dest="what", required=True)
    e = sub.add_parser("env", help="DynArmEnv2 steps/s next to ManiSkill's Empty-v1")
    e.add_argument("--steps", type=int, default=2000)
    e.add_argument("--backend", default="physx_cpu", choices=["physx_cpu", "physx_cuda"])
    e.add_argument("--num-envs", type=int, default=1)
    e.add_argument("--threads", type=int, default=1, help="torch CPU threads (1 is fastest for one env)")
    e.add_argument("--profile", action="store_true", help="also profile DynArmEnv2's step (cProfile, top functions by cumulative time)")
    b = sub.add_parser("baselines", help="random and IK-only policies on the evaluation scenarios")
    b.add_argument("--trials", type=int, default=500)
    a = p.parse_args(argv)
    if a.what == "baselines":
        torch.set_num_threads(1)
        print(f"{a.trials} DynArmEnv2 evaluation scenarios (improved reward)")
        print(f"{'policy':<10} {'success %':>9} {'collision %':>11} {'avg steps':>9} {'avg reward':>10}")
        for name, r in bench_baselines(a.trials).items():
            print(f"{name:<10} {r['success_pct']:>9.1f} {r['collision_pct']:>11.1f} {r['avg_steps']:>9.1f} {r['avg_reward']:>10.2f}")
        return 0
    if a.backend == "physx_cpu" and a.num_envs != 1:
        p.error("physx_cpu runs one env per process: use --num-envs 1, or --backend physx_cuda")
    if a.backend == "physx_cuda" and not torch.cuda.is_available():
        p.error("--backend physx_cuda needs a CUDA device, and torch sees none")
    torch.set_num_threads(a.threads)
    r = bench_env(a.steps, a.backend, a.num_envs)
    unit = "steps/s" if a.num_envs == 1 else f"env-steps/s ({a.num_envs} envs)"
    print(f"backend {a.backend}, {a.steps} steps, torch threads {a.threads}")
    print(f"{'env':<18} {unit}")
    for name in ("DynArmEnv2", "DynArmEnv2 eager", "Empty-v1"):
        print(f"{name:<18} {r[name]:.0f}")
    print(f"ratio DynArmEnv2 / Empty-v1 = {r['ratio']:.2f} compiled, {r['ratio eager']:.2f} eager  (target >= 0.5)")
    if a.profile:
        profile_env(a.steps, a.backend, a.num_envs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
