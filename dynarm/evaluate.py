"""Evaluate a trained run on its fixed seeded scenarios.

    python -m dynarm.evaluate <run dir> [--trials 500] [--rate 1.0] [--force]

The scenarios are those the run recorded when it was trained (``eval.task_config`` in its
``config.yaml``: the evaluation task with the run's execution switches), so editing
``tasks/*.yaml`` later does not change an old run's evaluation. Deterministic actions,
``rate`` = 1 by default (the policy alone, as at the end of training; the run's execution
mode — guided or not — is kept). Every step is recorded to ``<run>/mcap/eval-*.mcap`` like
training; the paper's Table 3 columns plus collision and timeout rates go to
``<run>/eval/results.json`` and ``results.md`` and are printed. A broken run directory is
one ``error:`` line and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

from dynarm import rundir
from dynarm.config import ConfigError


def evaluate_run(run_dir: Path, *, trials: int | None = None, rate: float | None = None, force: bool = False,
                 progress: bool = True) -> dict:
    from tqdm import tqdm

    from dynarm.recording import RunRecorder
    from dynarm.rollout import Episodes
    from dynarm.task import make_env, obs_dim

    run_dir = Path(run_dir)
    c = rundir.load_config(run_dir)
    rundir.check_files(run_dir)
    trials = c["eval"]["trials"] if trials is None else trials
    rate = c["eval"]["rate"] if rate is None else rate
    if trials <= 0 or not 0 <= rate <= 1:
        raise ConfigError(f"need trials > 0 and rate in [0, 1], got trials={trials} rate={rate}")
    torch.set_num_threads(c["torch_threads"])
    device = torch.device(c["device"])
    agent = rundir.load_agent(run_dir, c, obs_dim(c["task"]), device)
    mcap_dir = run_dir / "mcap"
    existing = sorted(mcap_dir.glob("eval-*.mcap"))
    if existing:
        if not force:
            raise ConfigError(f"{run_dir} already has an evaluation ({len(existing)} file(s)); --force sets it aside and evaluates again")
        rundir.set_aside(existing, "replaced-eval")

    task = c["eval"]["task_config"]
    env = make_env(task["name"], num_envs=c["num_envs"], sim_backend=c["sim_backend"], task_config=task,
                   compile=c["compile"])
    env.set_rate(rate)
    # The eval files carry the scene they were recorded in (eval_task_config) beside the run's config.
    recorder = RunRecorder(mcap_dir, "eval", {**c, "eval_task_config": task})
    t0 = time.perf_counter()
    episodes = Episodes(env, recorder, scenarios=range(trials), clock=lambda: time.perf_counter() - t0)
    obs = episodes.start()
    summaries = []
    bar = tqdm(total=trials, unit="trial", disable=not progress, desc=f"eval {run_dir.name}", dynamic_ncols=True)
    while episodes.any_running:
        obs, _, terminated, truncated, info = env.step(agent.act(obs.to(device), deterministic=True))
        finished = episodes.record(info, terminated, truncated)
        for i in finished:
            summaries.append(episodes.finish(i))
            bar.update(1)
        obs = episodes.restart(obs, finished)
    bar.close()
    recorder.close()
    env.close()
    summaries.sort(key=lambda s: s["episode"])
    results = table3(summaries)
    results.update(run=run_dir.name, trials=trials, rate=rate, eval_task=task["name"],
                   scenario_seed=task["eval"]["scenario_seed"])
    out = run_dir / "eval"
    out.mkdir(exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=2))
    (out / "results.md").write_text(results_markdown(results))
    print(results_markdown(results))
    return results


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
    except ConfigError as e:  # (RunDirError is one)
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
