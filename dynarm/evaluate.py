"""Evaluate a trained run on the fixed seeded scenarios (SPEC §5).

    python -m dynarm.evaluate <run dir> [--trials 500] [--rate 1.0] [--force]

Deterministic actions, ``rate`` = 1 by default (the policy alone, as at the end of
training; the run's execution mode — guided or not — is kept). Every step is recorded to
``<run>/mcap/eval-*.mcap`` like training; the paper's Table 3 columns plus collision and
timeout rates go to ``<run>/eval/results.json`` and ``results.md`` and are printed.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch
import yaml

from dynarm.config import ConfigError, load_task_config


def evaluate_run(run_dir: Path, *, trials: int | None = None, rate: float | None = None, force: bool = False,
                 progress: bool = True) -> dict:
    from tqdm import tqdm

    from dynarm.algos import make_algo
    from dynarm.envs import make_env
    from dynarm.recording import RunRecorder
    from dynarm.train import episode_summary, step_records

    run_dir = Path(run_dir)
    cfg_path = run_dir / "config.yaml"
    if not cfg_path.is_file():
        raise ConfigError(f"{run_dir} is not a run directory (no config.yaml)")
    c = yaml.safe_load(cfg_path.read_text())
    agent_path = run_dir / "checkpoints" / "final_agent.pt"
    if not agent_path.is_file():
        agent_path = run_dir / "checkpoints" / "latest.pt"
    if not agent_path.is_file():
        raise ConfigError(f"{run_dir} has no trained agent (checkpoints/final_agent.pt or latest.pt)")
    trials = c["eval"]["trials"] if trials is None else trials
    rate = c["eval"]["rate"] if rate is None else rate
    if trials <= 0 or not 0 <= rate <= 1:
        raise ConfigError(f"need trials > 0 and rate in [0, 1], got trials={trials} rate={rate}")
    mcap_dir = run_dir / "mcap"
    existing = sorted(mcap_dir.glob("eval-*.mcap"))
    if existing:
        if not force:
            raise ConfigError(f"{run_dir} already has an evaluation ({len(existing)} file(s)); --force sets it aside and evaluates again")
        from dynarm.train import _set_aside

        _set_aside(mcap_dir, "eval-*.mcap", "replaced-eval")

    torch.set_num_threads(c.get("torch_threads", 1))
    device = torch.device(c["device"])
    # Evaluation scenarios come from eval.task; the run's execution switches are kept.
    eval_task = load_task_config(c["eval"]["task"])
    for k in ("guidance", "adaptive_reward", "obs_mode", "done_outside_blend", "ee_only", "ik_orientation"):
        eval_task[k] = c["task"][k]
    env = make_env(eval_task["name"], num_envs=c["num_envs"], sim_backend=c["sim_backend"], task_config=eval_task)
    if env.obs_dim != (obs_dim := _obs_dim(c)):
        raise ConfigError(f"observation size {env.obs_dim} of the eval task differs from the run's {obs_dim}")
    state = torch.load(agent_path, map_location=device, weights_only=True)
    agent_state = state["agent"] if "agent" in state else state
    hp = {k: v for k, v in c["algo"].items() if k != "name"}
    agent = make_algo(c["algo"]["name"], env.obs_dim, 6, hp, device=device, seed=c["seed"])
    agent.load_state_dict(agent_state)
    env.set_rate(rate)
    n = env.num_envs
    # The eval files carry the scene they were recorded in (eval_task_config) beside the run's config.
    recorder = RunRecorder(mcap_dir, "eval", {**c, "eval_task_config": eval_task})
    queue = list(range(trials))
    active = queue[:n]
    queue = queue[n:]
    obs, _ = env.reset(options={"scenario": torch.tensor(active + [0] * (n - len(active)))})
    ep_steps: list[list[dict]] = [[] for _ in range(n)]
    summaries = []
    t0 = time.perf_counter()
    bar = tqdm(total=trials, unit="trial", disable=not progress, desc=f"eval {run_dir.name}", dynamic_ncols=True)
    running = [i < len(active) for i in range(n)]
    while any(running):
        action = agent.act(obs.to(device), deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        step_idx = [len(s) for s in ep_steps]
        ids = [active[i] if running[i] else -1 for i in range(n)]
        for i, rec in enumerate(step_records(info, terminated, truncated, ids, step_idx, env.dt)):
            if running[i]:
                ep_steps[i].append(rec)
        done = (terminated | truncated).cpu()
        finished = [i for i in range(n) if running[i] and done[i]]
        for i in finished:
            s = episode_summary(ep_steps[i], time.perf_counter() - t0)
            recorder.write_episode(ep_steps[i], s)
            summaries.append(s)
            ep_steps[i] = []
            bar.update(1)
            if queue:
                active[i] = queue.pop(0)
            else:
                running[i] = False
        if finished and any(running):
            idx = torch.tensor([i for i in finished if running[i]], dtype=torch.long)
            if len(idx):
                reset_obs, _ = env.reset(options={"env_idx": idx.to(env.device),
                                                  "scenario": torch.tensor([active[i] for i in idx.tolist()])})
                obs = obs.clone()
                obs[idx.to(obs.device)] = reset_obs[idx.to(obs.device)]
    bar.close()
    recorder.close()
    env.close()
    summaries.sort(key=lambda s: s["episode"])
    results = table3(summaries)
    results.update(run=run_dir.name, trials=trials, rate=rate, eval_task=eval_task["name"],
                   scenario_seed=eval_task["eval"]["scenario_seed"])
    out = run_dir / "eval"
    out.mkdir(exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=2))
    (out / "results.md").write_text(results_markdown(results))
    print(results_markdown(results))
    return results


def _obs_dim(c: dict) -> int:
    from dynarm.envs import OBS_DIM

    return OBS_DIM[c["task"]["obs_mode"]]


def table3(summaries: list[dict]) -> dict:
    """The paper's Table 3 columns (population variances) plus collision and timeout rates."""
    ret = [s["return"] for s in summaries]
    steps = [s["length"] for s in summaries]
    k = len(summaries)
    return {
        "success_pct": 100.0 * sum(s["success"] for s in summaries) / k,
        "avg_reward": statistics.fmean(ret),
        "reward_var": statistics.pvariance(ret),
        "avg_steps": statistics.fmean(steps),
        "step_var": statistics.pvariance(steps),
        "collision_pct": 100.0 * sum(s["collision"] for s in summaries) / k,
        "timeout_pct": 100.0 * sum(s["timeout"] for s in summaries) / k,
    }


def results_markdown(r: dict) -> str:
    return (
        f"Evaluation of {r['run']}: {r['trials']} {r['eval_task']} scenarios (seed {r['scenario_seed']}), rate {r['rate']}\n\n"
        "| Success % | Avg reward | Reward var | Avg steps | Step var | Collision % | Timeout % |\n"
        "|---|---|---|---|---|---|---|\n"
        f"| {r['success_pct']:.2f} | {r['avg_reward']:.4f} | {r['reward_var']:.4f} | {r['avg_steps']:.2f} | "
        f"{r['step_var']:.2f} | {r['collision_pct']:.2f} | {r['timeout_pct']:.2f} |\n"
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Evaluate a trained dynarm run on the seeded scenarios.")
    p.add_argument("run_dir", type=Path)
    p.add_argument("--trials", type=int, default=None, help="default: the run's eval.trials (500)")
    p.add_argument("--rate", type=float, default=None, help="guidance rate in evaluation (default: the run's eval.rate, 1)")
    p.add_argument("--force", action="store_true", help="set an earlier evaluation aside and evaluate again")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    try:
        evaluate_run(a.run_dir, trials=a.trials, rate=a.rate, force=a.force, progress=not a.no_progress)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
