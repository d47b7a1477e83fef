"""Benchmarks that print numbers (not tests).

    python -m dynarm.bench env [--steps 2000] [--backend physx_cpu] [--num-envs 1]

    python -m dynarm.bench baselines [--trials 500]

    python -m dynarm.bench updates [--threads 1 2] [--rounds 10] [--calls 20] [--env] [--cpu-time]

    python -m dynarm.bench train [--task DynArmEnv2] [--episodes 200] [--threads 1]
    python -m dynarm.bench train --agents 1 2 4 8 --threads 1 2 [--episodes 10] [--learning-starts 100]

    python -m dynarm.bench startup [--commands train evaluate watch] [--episodes 2] [--trials 5] [--run RUN]

``baselines``: the evaluation protocol (seeded DynArmEnv2 scenarios) run by two policies that
need no training: uniform random actions (traditional execution) and IK alone (guided
execution at rate 0) — the floor and the scripted reference for a learned policy.

``env``: DynArmEnv2 steps/s (random actions in [-1, 1], guided execution at rate 0.5,
contacts, distances and reward included; episodes reset when they end) next to
ManiSkill's own ``Empty-v1`` (its default robot, random actions) in the same process,
and their ratio. With ``--backend physx_cuda --num-envs N`` both run batched on the GPU
and the figures are env-steps/s (N envs per step).

``updates``: dynarm's SAC and DDPG updates (buffer sample included; 12-dim obs, 6-dim action,
256x256, batch 256; DDPG with one critic), as they are (autograd) and with their losses
``torch.compile``d, beside a plain reference loop written below in CleanRL's style (two
separate critic MLPs, ``torch.optim.Adam``, a Python Polyak loop). All in one process and
thread count, in alternating rounds: the median milliseconds per update and the ratios, as
a markdown table. ``--env`` adds a step of a SAC training loop on DynArmEnv2 (act, env step,
store, update), end to end.

``train``: a short improved-SAC run of the trainer at its defaults (updates_per_step 1,
step math compiled), twice — recording every step to MCAP, and not recording — with
env steps/s, updates/s, what recording costs, and the wall clock projected for the
task's full budget. With ``--agents K ...``: K agents trained side by side in one process
(``seeds=[0..K-1]``, :func:`dynarm.train.train_group`) for each K and thread count, as a markdown
table of per-agent rates and the group's agent env steps per wall second in all, against K = 1.

``startup``: what a user waits for. Each command (a short training run, ``dynarm.evaluate RUN
--set crossing``, ``dynarm-watch RUN --set crossing --save``) runs in a fresh process twice:
cold (empty compile caches: a fresh temporary cache directory) and warm (again, with the
caches the cold run left). Printed, as a markdown table: seconds from the command to the end
of its first env step (the env writes that time to ``DYNARM_STARTUP_MARK``) and in all. The
evaluated run is copied to a temporary directory first, so the committed one is left alone.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import torch

from dynarm import cli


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


# ---------------------------------------------------------------------------- updates
OBS, ACT, HIDDEN, BATCH = 12, 6, 256, 256
SAC_PRODUCTS = 16  # HIDDEN x HIDDEN x BATCH matrix products in one SAC update (forward, backward, targets)


def _mlp(i: int, o: int):
    """The references' networks: a CleanRL MLP, two hidden ReLU layers."""
    import torch.nn as nn

    return nn.Sequential(nn.Linear(i, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, o))


def _reference_sac():
    """CleanRL's sac_continuous_action.py update, on random data: the yardstick."""
    import torch.nn as nn
    import torch.nn.functional as F

    class Actor(nn.Module):
        def __init__(self):
            super().__init__()
            self.trunk = nn.Sequential(nn.Linear(OBS, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, HIDDEN), nn.ReLU())
            self.mean, self.log_std = nn.Linear(HIDDEN, ACT), nn.Linear(HIDDEN, ACT)

        def sample(self, o):
            h = self.trunk(o)
            mean, log_std = self.mean(h), self.log_std(h).clamp(-5, 2)
            std = log_std.exp()
            x = mean + std * torch.randn_like(mean)
            a = torch.tanh(x)
            log_pi = (-0.5 * ((x - mean) / std) ** 2 - log_std - 0.9189385).sum(1) - torch.log(1 - a.pow(2) + 1e-6).sum(1)
            return a, log_pi

    actor, q1, q2, q1_t, q2_t = Actor(), _mlp(OBS + ACT, 1), _mlp(OBS + ACT, 1), _mlp(OBS + ACT, 1), _mlp(OBS + ACT, 1)
    q1_t.load_state_dict(q1.state_dict())
    q2_t.load_state_dict(q2.state_dict())
    q_opt = torch.optim.Adam(list(q1.parameters()) + list(q2.parameters()), lr=3e-4)
    actor_opt = torch.optim.Adam(actor.parameters(), lr=3e-4)
    log_alpha = torch.zeros(1, requires_grad=True)
    alpha_opt = torch.optim.Adam([log_alpha], lr=3e-4)
    data = _random_data()

    def update():
        i = torch.randint(0, len(data[0]), (BATCH,))
        o, a, r, o2, d = (x[i] for x in data)
        alpha = log_alpha.exp().detach()
        with torch.no_grad():
            a2, lp2 = actor.sample(o2)
            x2 = torch.cat([o2, a2], 1)
            y = r + 0.99 * (1 - d) * (torch.min(q1_t(x2), q2_t(x2)).squeeze(1) - alpha * lp2)
        x = torch.cat([o, a], 1)
        q_loss = F.mse_loss(q1(x).squeeze(1), y) + F.mse_loss(q2(x).squeeze(1), y)
        q_opt.zero_grad()
        q_loss.backward()
        q_opt.step()
        pi, lp = actor.sample(o)
        xp = torch.cat([o, pi], 1)
        actor_loss = (alpha * lp - torch.min(q1(xp), q2(xp)).squeeze(1)).mean()
        actor_opt.zero_grad()
        actor_loss.backward()
        actor_opt.step()
        alpha_loss = (-log_alpha.exp() * (lp.detach() - ACT)).mean()
        alpha_opt.zero_grad()
        alpha_loss.backward()
        alpha_opt.step()
        with torch.no_grad():
            for net, tgt in ((q1, q1_t), (q2, q2_t)):
                for p, tp in zip(net.parameters(), tgt.parameters()):
                    tp.mul_(0.995).add_(0.005 * p)

    return update


def _reference_ddpg():
    """CleanRL's ddpg_continuous_action.py update, on random data."""
    import copy

    import torch.nn.functional as F

    actor, qf = _mlp(OBS, ACT), _mlp(OBS + ACT, 1)
    actor_t, qf_t = copy.deepcopy(actor), copy.deepcopy(qf)
    q_opt, actor_opt = torch.optim.Adam(qf.parameters(), lr=3e-4), torch.optim.Adam(actor.parameters(), lr=3e-4)
    data = _random_data()

    def update():
        i = torch.randint(0, len(data[0]), (BATCH,))
        o, a, r, o2, d = (x[i] for x in data)
        with torch.no_grad():
            y = r + 0.99 * (1 - d) * qf_t(torch.cat([o2, torch.tanh(actor_t(o2))], 1)).squeeze(1)
        q_loss = F.mse_loss(qf(torch.cat([o, a], 1)).squeeze(1), y)
        q_opt.zero_grad()
        q_loss.backward()
        q_opt.step()
        actor_loss = -qf(torch.cat([o, torch.tanh(actor(o))], 1)).mean()
        actor_opt.zero_grad()
        actor_loss.backward()
        actor_opt.step()
        with torch.no_grad():
            for net, tgt in ((actor, actor_t), (qf, qf_t)):
                for p, tp in zip(net.parameters(), tgt.parameters()):
                    tp.mul_(0.995).add_(0.005 * p)

    return update


def _random_data(n: int = 100_000):
    g = torch.Generator().manual_seed(0)
    return (torch.randn(n, OBS, generator=g), 2 * torch.rand(n, ACT, generator=g) - 1, torch.randn(n, generator=g),
            torch.randn(n, OBS, generator=g), (torch.rand(n, generator=g) < 0.02).float())


PATHS = ("autograd", "compiled")  # the agent's update as it is, and with its losses compiled


def _agent(name: str, obs_dim: int, hp: dict, path: str):
    """A dynarm agent and its update by ``path``: as it is (autograd), or with its losses
    (forward passes and loss math; Adam and the target update stay eager) ``torch.compile``d,
    their backward generated with them."""
    import torch._dynamo

    from dynarm.algos import make_algo

    agent = make_algo(name, obs_dim, ACT, hp, "cpu", seed=0)
    if path == "compiled":
        torch._dynamo.config.recompile_limit = 64  # a graph per agent, loss and input shape
        agent.critic_loss, agent.actor_loss = torch.compile(agent.critic_loss), torch.compile(agent.actor_loss)
    return agent, agent.update


def _ours(name: str, hp: dict, path: str):
    """One update of a dynarm agent by ``path`` on random data, buffer sample included."""
    from dynarm.algos import ReplayBuffer

    update = _agent(name, OBS, hp, path)[1]
    buffer = ReplayBuffer(100_000, OBS, ACT)
    buffer.add(*_random_data())
    gen = torch.Generator().manual_seed(1)
    return lambda: update(buffer.sample(BATCH, gen))


def _training_step(path: str):
    """One step of a training loop on DynArmEnv2 (SAC acts, the env steps, the buffer stores,
    one update by ``path``): what the trainer does per env step."""
    from dynarm.algos import ReplayBuffer
    from dynarm.task import make_env

    env = make_env("DynArmEnv2")
    agent, update = _agent("sac", env.obs_dim, {}, path)
    buffer, gen = ReplayBuffer(100_000, env.obs_dim, ACT), torch.Generator().manual_seed(1)
    state = {"obs": env.reset(seed=0)[0]}

    def step():
        obs = state["obs"]
        action = agent.act(obs)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        buffer.add(obs, action, reward, next_obs, terminated)
        done = terminated | truncated
        state["obs"] = env.reset()[0] if done.any() else next_obs
        if len(buffer) >= BATCH:
            update(buffer.sample(BATCH, gen))

    for _ in range(BATCH):  # fill the buffer enough to sample
        step()
    return step


def interleaved_ms(fns: dict, rounds: int, calls: int, clock=time.perf_counter) -> dict[str, float]:
    """Median milliseconds per call of each of ``fns`` by ``clock``, timed in alternating
    rounds of ``calls`` calls each: on a busy machine the load slows all of them alike."""
    import statistics

    for f in fns.values():
        for _ in range(20):  # warm-up: buffers, and compilation
            f()
    ms: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(rounds):
        for k, f in fns.items():
            t0 = clock()
            for _ in range(calls):
                f()
            ms[k].append((clock() - t0) / calls * 1e3)
    return {k: statistics.median(v) for k, v in ms.items()}


def bench_updates(threads: list[int], rounds: int, calls: int, env: bool, clock=time.perf_counter) -> list[dict]:
    """Milliseconds per update of each path (and of the CleanRL-style reference where it
    computes the same thing), per algorithm, critic LayerNorm and thread count; with ``env``,
    also per step of a training loop."""
    rows = []
    for t in threads:
        torch.set_num_threads(t)
        for algo, reference in (("SAC", _reference_sac), ("DDPG", _reference_ddpg)):
            # like for like: the reference has one critic per Q (DDPG's default has two)
            single = {"twin_critics": False} if algo == "DDPG" else {}
            for layer_norm in (False, True):
                fns = {path: _ours(algo.lower(), {**single, "critic_layer_norm": layer_norm}, path) for path in PATHS}
                if not layer_norm:
                    fns["reference"] = reference()
                rows.append(dict(what=algo + (" + critic_layer_norm" if layer_norm else ""), threads=t,
                                 **interleaved_ms(fns, rounds, calls, clock)))
        if env:
            rows.append(dict(what="SAC training step (DynArmEnv2)", threads=t,
                             **interleaved_ms({path: _training_step(path) for path in PATHS}, rounds, calls, clock)))
    return rows


def print_updates(rows: list[dict]) -> None:
    """The table of bench_updates, in markdown."""
    print("| ms per call (median) | threads | autograd | compiled | compiled / autograd | CleanRL-style reference"
          " | reference / autograd |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        ref = f"{r['reference']:.2f} | **{r['reference'] / r['autograd']:.2f}**" if "reference" in r else "— | —"
        print(f"| {r['what']} | {r['threads']} | {r['autograd']:.2f} | {r['compiled']:.2f} "
              f"| {r['compiled'] / r['autograd']:.3f} | {ref} |")


def products_floor_ms(threads: int, reps: int = 200) -> float:
    """Milliseconds of SAC_PRODUCTS plain HIDDEN x HIDDEN x BATCH products (into a reused
    output): what one SAC update's matrix work alone costs, the floor under its time."""
    torch.set_num_threads(threads)
    g = torch.Generator().manual_seed(0)
    x, w = torch.randn(BATCH, HIDDEN, generator=g), torch.randn(HIDDEN, HIDDEN, generator=g)
    out = torch.empty(BATCH, HIDDEN)
    for _ in range(20):
        torch.mm(x, w, out=out)
    t0 = time.perf_counter()
    for _ in range(reps * SAC_PRODUCTS):
        torch.mm(x, w, out=out)
    return (time.perf_counter() - t0) / reps * 1e3


def adam_step_ms(threads: int, rounds: int = 7, calls: int = 200) -> dict[str, float]:
    """Milliseconds per optimizer step over an improved SAC agent's critics' parameters: torch.optim's fused
    Adam beside dynarm.algos.adam.Adam (the same kernel, which tests/test_adam.py checks bit for bit), alternating."""
    from dynarm.algos import make_algo
    from dynarm.algos.adam import Adam

    torch.set_num_threads(threads)
    critics = list(make_algo("sac", 12, 6, {}, "cpu", 0).q.parameters())

    def stepper(build):
        params = [p.detach().clone().requires_grad_() for p in critics]
        for p in params:
            p.grad = torch.full_like(p, 1e-3)
        return build(params).step

    return interleaved_ms({"torch.optim": stepper(lambda ps: torch.optim.Adam(ps, lr=3e-4, fused=True)),
                           "dynarm": stepper(lambda ps: Adam(ps, 3e-4))}, rounds, calls)


# ---------------------------------------------------------------------------- train
# Average episode length of a full improved-SAC run, for the projection: the learning check's
# DynArmEnv1 seeds 0 and 1 ran 230,325 and 235,763 env steps in 5,000 episodes.
STEPS_PER_EPISODE = 46.6


def bench_train(task: str, episodes: int, threads: int, learning_starts: int) -> dict:
    import tempfile

    from hydra import compose, initialize_config_dir

    from dynarm import train as trainer

    conf = str(Path(trainer.__file__).parent / "conf")
    resolve_config, train = trainer.resolve_config, trainer.train
    out = {}
    with tempfile.TemporaryDirectory() as tmp, initialize_config_dir(config_dir=conf, version_base=None):
        # A first, untimed run compiles the step math (the later ones reuse its kernels).
        for name, n, record in (("warm-up", 3, False), ("record", episodes, True), ("no_record", episodes, False)):
            cfg = compose("train", overrides=[
                f"task={task}", f"episodes={n}", f"train.learning_starts={learning_starts}",
                f"torch_threads={threads}", f"record={str(record).lower()}", "eval.at_end=false", "progress=false",
                "compile=true",  # as a full run compiles: a short one would not (compile=auto)
                f"run_dir={tmp}/{name}"])
            out[name] = train(resolve_config(cfg))
        full = compose("train", overrides=[f"task={task}"]).task.train_episodes
    on, off = out["record"], out["no_record"]
    if on["updates"] == 0:
        raise SystemExit(f"error: no updates in {on['env_steps']} env steps: use more --episodes or a smaller --learning-starts")
    per_step_on, per_step_off = on["seconds"] / on["env_steps"], off["seconds"] / off["env_steps"]
    # full run: env time per step + one update per step (updates_per_step = 1)
    per_step_full = 1 / on["env_steps_per_s"] + 1 / on["updates_per_s"]
    return dict(task=task, threads=threads, full_episodes=full, on=on, off=off,
                recording_share=(per_step_on - per_step_off) / per_step_on,
                projected_min=full * STEPS_PER_EPISODE * per_step_full / 60)


def bench_train_group(task: str, episodes: int, threads: list[int], agents: list[int], learning_starts: int) -> list[dict]:
    """Short trainings of K agents side by side in one process (``seeds=[0..K-1]``, recording,
    eager env steps) for each thread count and K: each row's per-agent rates (env steps/s outside
    updates, updates/s in them, as a run's metrics give them) and the group's in all (agent env
    steps per wall second)."""
    import tempfile

    from hydra import compose, initialize_config_dir

    from dynarm import train as trainer

    conf = str(Path(trainer.__file__).parent / "conf")
    rows = []
    with tempfile.TemporaryDirectory() as tmp, initialize_config_dir(config_dir=conf, version_base=None):
        for t in threads:
            for k in agents:
                cfg = compose("train", overrides=[
                    f"task={task}", f"episodes={episodes}", f"train.learning_starts={learning_starts}",
                    f"torch_threads={t}", "eval.at_end=false", "progress=false", "compile=false",
                    f"seeds=[{','.join(str(i) for i in range(k))}]", f"out_dir={tmp}/t{t}-k{k}"])
                t0 = time.perf_counter()
                stats = trainer.train_group(trainer.resolve_configs(cfg))
                wall = time.perf_counter() - t0
                steps, updates = sum(s["env_steps"] for s in stats), sum(s["updates"] for s in stats)
                rows.append(dict(threads=t, agents=k, env_steps=steps, updates=updates, wall_s=wall,
                                 env_steps_per_s=sum(s["env_steps_per_s"] for s in stats) / k,
                                 updates_per_s=sum(s["updates_per_s"] for s in stats) / k,
                                 loop_steps_per_s=steps / max(s["seconds"] for s in stats)))
    return rows


def print_train_group(rows: list[dict]) -> None:
    """The table of bench_train_group, in markdown; the ``/ K=1`` ratios against K = 1 at that thread count."""
    print("| threads | agents K | env steps/s per agent | updates/s per agent | agent updates/s in all | / K=1 "
          "| agent env steps/s in all (loop) | / K=1 | wall s (build included) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        one = next((x for x in rows if x["threads"] == r["threads"] and x["agents"] == 1), None)
        ups = r["agents"] * r["updates_per_s"]
        up_ratio = f"{ups / one['updates_per_s']:.2f}" if one and one["updates_per_s"] else "—"
        loop_ratio = f"{r['loop_steps_per_s'] / one['loop_steps_per_s']:.2f}" if one else "—"
        print(f"| {r['threads']} | {r['agents']} | {r['env_steps_per_s']:.0f} | {r['updates_per_s']:.0f} | {ups:.0f} "
              f"| {up_ratio} | {r['loop_steps_per_s']:.0f} | {loop_ratio} | {r['wall_s']:.0f} |")


# ---------------------------------------------------------------------------- startup
STARTUP_COMMANDS = ("train", "evaluate", "watch")
# a committed run (compile: true), in the repository beside this package
STARTUP_RUN = Path(__file__).resolve().parents[1] / "results/runs/matrix/DynArmEnv2-varied-sac-improved-s0"


def _startup_argv(what: str, work: Path, run: Path, episodes: int, trials: int, set_name: str) -> list[str]:
    """The command line of ``what``, its outputs under ``work``."""
    if what == "train":
        return ["-m", "dynarm.train", "task=DynArmEnv2", f"episodes={episodes}", "eval.at_end=false", "progress=false",
                f"run_dir={work / 'run'}"]
    import shutil

    copy = work / run.name
    shutil.copytree(run, copy, ignore=shutil.ignore_patterns("mcap", "suite"))  # no earlier results to refuse
    if what == "evaluate":
        return ["-m", "dynarm.evaluate", str(copy), "--set", set_name, "--trials", str(trials), "--no-progress"]
    return ["-m", "dynarm.tools.watch", str(copy), "--set", set_name, "--trials", str(trials), "--save",
            str(work / "watch.rrd"), "--quiet"]


def time_command(argv: list[str], env: dict, mark: Path) -> tuple[float, float, float]:
    """(seconds to the end of the first env step, seconds in all, CPU seconds in all) of
    ``python argv`` in a fresh process with environment ``env``; SystemExit with its last error
    line if it fails. CPU seconds (the process and its compile workers, user and system) are
    steadier than the wall clock where other processes load the machine."""
    import resource
    import subprocess

    def cpu() -> float:
        r = resource.getrusage(resource.RUSAGE_CHILDREN)
        return r.ru_utime + r.ru_stime

    cpu0, t0 = cpu(), time.monotonic()
    p = subprocess.run([sys.executable, *argv], env={**env, "DYNARM_STARTUP_MARK": str(mark)}, capture_output=True,
                       text=True)
    total, cpu_total = time.monotonic() - t0, cpu() - cpu0
    if p.returncode != 0 or not mark.is_file():
        last = (p.stderr.strip().splitlines() or ["no env step taken"])[-1]
        raise SystemExit(f"error: python {' '.join(argv[:2])} failed (exit {p.returncode}): {last}")
    return float(mark.read_text()) - t0, total, cpu_total


def bench_startup(commands: list[str], run: Path, episodes: int, trials: int, set_name: str) -> list[dict]:
    """Cold and warm start-up of each of ``commands`` (rows of :func:`print_startup`)."""
    import os
    import tempfile

    rows = []
    for what in commands:
        with tempfile.TemporaryDirectory(prefix=f"dynarm-startup-{what}-") as tmp:
            cache = Path(tmp) / "cache"
            # Every compile cache of the process under one fresh directory, kept for the warm run.
            env = {**os.environ, "XDG_CACHE_HOME": str(cache), "TORCHINDUCTOR_CACHE_DIR": str(cache / "inductor"),
                   "PYTHONUNBUFFERED": "1"}
            for caches in ("cold", "warm"):
                work = Path(tmp) / caches
                work.mkdir()
                argv = _startup_argv(what, work, run, episodes, trials, set_name)
                first, total, cpu = time_command(argv, env, work / "first_step")
                rows.append(dict(command=what, caches=caches, first_step_s=first, total_s=total, cpu_s=cpu))
    return rows


def print_startup(rows: list[dict]) -> None:
    """The table of bench_startup, in markdown."""
    print("| command | caches | to first env step (s) | in all (s) | CPU in all (s) |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['command']} | {r['caches']} | {r['first_step_s']:.1f} | {r['total_s']:.1f} | {r['cpu_s']:.1f} |")


@cli.entry_point()
def main(argv: list[str] | None = None) -> int:
    p = cli.OneLineParser(prog="python -m dynarm.bench", description="dynarm benchmarks")
    sub = p.add_subparsers(dest="what", required=True)
    e = sub.add_parser("env", help="DynArmEnv2 steps/s next to ManiSkill's Empty-v1")
    e.add_argument("--steps", type=int, default=2000)
    e.add_argument("--backend", default="physx_cpu", choices=["physx_cpu", "physx_cuda"])
    e.add_argument("--num-envs", type=int, default=1)
    e.add_argument("--threads", type=int, default=1, help="torch CPU threads (1 is fastest for one env)")
    e.add_argument("--profile", action="store_true", help="also profile DynArmEnv2's step (cProfile, top functions by cumulative time)")
    u = sub.add_parser("updates", help="SAC and DDPG updates, eager and compiled, next to plain CleanRL-style loops")
    u.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    u.add_argument("--rounds", type=int, default=10, help="alternating timing rounds (the median is reported)")
    u.add_argument("--calls", type=int, default=20, help="updates per variant in one round")
    u.add_argument("--env", action="store_true", help="also time a step of a SAC training loop on DynArmEnv2")
    u.add_argument("--cpu-time", action="store_true", help="time by the process's CPU time, not the wall clock: "
                   "steadier where other processes load the CPUs (with threads > 1 it adds up every thread's time)")
    t = sub.add_parser("train", help="a short training run: env steps/s, updates/s, recording cost, projection")
    t.add_argument("--task", default="DynArmEnv2", choices=["DynArmEnv1", "DynArmEnv2"])
    t.add_argument("--episodes", type=int, default=200)
    t.add_argument("--threads", type=int, nargs="+", default=[1], help="torch threads of the training process")
    t.add_argument("--learning-starts", type=int, default=500, help="env steps before the first update")
    t.add_argument("--agents", type=int, nargs="+", help="instead: K agents side by side in one process (seeds=[...]) "
                   "for each K and thread count, e.g. --agents 1 2 4 8 --threads 1 2")
    st = sub.add_parser("startup", help="seconds from a command to its first env step, cold and warm compile caches")
    st.add_argument("--commands", nargs="+", default=list(STARTUP_COMMANDS), choices=STARTUP_COMMANDS)
    st.add_argument("--episodes", type=int, default=2, help="episodes of the short training run")
    st.add_argument("--trials", type=int, default=5, help="trials of evaluate and watch")
    st.add_argument("--set", dest="set_name", default="crossing", help="suite set of evaluate and watch")
    st.add_argument("--run", type=Path, default=STARTUP_RUN, help="run that evaluate and watch load "
                    "(default: results/runs/matrix/DynArmEnv2-varied-sac-improved-s0)")
    b = sub.add_parser("baselines", help="random and IK-only policies on the evaluation scenarios")
    b.add_argument("--trials", type=int, default=500)
    a = p.parse_args(argv)
    if a.what == "updates":
        print_updates(bench_updates(a.threads, a.rounds, a.calls, a.env,
                                    time.process_time if a.cpu_time else time.perf_counter))
        for t in a.threads:
            ms = products_floor_ms(t)
            print(f"floor, {t} thread(s): {SAC_PRODUCTS} products {HIDDEN}x{HIDDEN}x{BATCH} alone take "
                  f"{ms:.2f} ms = {1e3 / ms:.0f} SAC updates/s at most")
        for t in a.threads:
            adam = adam_step_ms(t)
            print(f"Adam step over the SAC critics' parameters, {t} thread(s): torch.optim {adam['torch.optim']:.3f} ms, "
                  f"dynarm.algos.adam {adam['dynarm']:.3f} ms")
        return 0
    if a.what == "train" and a.agents:
        print(f"{a.task}, {a.episodes} episodes of improved SAC per agent, updates_per_step 1, learning_starts "
              f"{a.learning_starts}, recording, eager env steps; agents trained side by side in one process")
        rows = bench_train_group(a.task, a.episodes, a.threads, a.agents, a.learning_starts)
        if not all(r["updates"] for r in rows):
            raise SystemExit("error: a group made no updates: use more --episodes or a smaller --learning-starts")
        print_train_group(rows)
        return 0
    if a.what == "train":
        if len(a.threads) != 1:
            p.error("train without --agents times one thread count: give one --threads")
        r = bench_train(a.task, a.episodes, a.threads[0], a.learning_starts)
        print(f"{a.task}, {a.episodes} episodes of improved SAC, updates_per_step 1, torch threads {a.threads[0]}")
        print(f"{'recording':<10} {'env steps':>9} {'updates':>8} {'seconds':>8} {'env steps/s':>11} {'updates/s':>9}")
        for name, x in (("on", r["on"]), ("off", r["off"])):
            print(f"{name:<10} {x['env_steps']:>9} {x['updates']:>8} {x['seconds']:>8.1f} {x['env_steps_per_s']:>11.0f} "
                  f"{x['updates_per_s']:>9.1f}")
        print(f"recording costs {100 * r['recording_share']:.1f} % of a training step's wall clock (target <= 5 %)")
        print(f"projected full run ({r['full_episodes']} episodes x {STEPS_PER_EPISODE} steps, one update per step): "
              f"{r['projected_min']:.0f} min")
        return 0
    if a.what == "startup":
        if not (a.run / "config.yaml").is_file():
            p.error(f"{a.run}: no run directory (config.yaml)")
        print(f"start-up in a fresh process, cold (empty compile caches) and warm (the same caches again): "
              f"train = {a.episodes} DynArmEnv2 episodes; evaluate, watch = {a.run.name} --set {a.set_name} "
              f"--trials {a.trials}")
        print_startup(bench_startup(a.commands, a.run.resolve(), a.episodes, a.trials, a.set_name))
        return 0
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
