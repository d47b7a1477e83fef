"""What a training run prints last: what it did, where its files are, what to run next — and, for
a run too short to learn the task, a shipped policy's result on the same scenes beside its own.

The shipped policies are the Table 3 matrix's final policies, committed under
``results/runs/matrix/`` of the repository (a wheel install has none; then the lines say where
they are). Evaluating one here writes nothing: its committed results stay as they are.
"""

from __future__ import annotations

import sys
from pathlib import Path

import dynarm

# The repository's committed runs (absent from a wheel install: dynarm/ is then in site-packages).
MATRIX = Path(dynarm.__file__).resolve().parents[1] / "results" / "runs" / "matrix"


def shipped_run(c: dict) -> Path | None:
    """The matrix's seed-0 run of the same task, algorithm, variant and observation as config ``c``,
    if the checkout holds it."""
    task = c["task"]
    name = f"{task['name']}-varied-{c['algo']['name']}-{c['variant']}-s0"
    candidates = [MATRIX / name] if task["observation"] == "paper" else []
    for run in candidates:
        if (run / "policy.pt").is_file() and (run / "config.yaml").is_file():
            return run
    return None


def shipped_success(run: Path, trials: int) -> dict:
    """Table 3's columns of the shipped policy in ``run`` on the first ``trials`` scenarios of its
    own evaluation (deterministic actions, rate 1), recorded nowhere."""
    from dynarm import rundir
    from dynarm.evaluate import rollout
    from dynarm.recording import NullRecorder
    from dynarm.task import make_env
    from dynarm.trial_stats import table3

    c = rundir.load_config(run)
    agent = rundir.load_policy(run)
    task = c["eval"]["task_config"]
    env = make_env(task["name"], num_envs=1, sim_backend="physx_cpu", task_config=task, compile=False)
    env.set_rate(1.0)
    try:
        summaries = rollout(env, lambda env, obs: agent.act(obs, deterministic=True), range(trials), NullRecorder(),
                            progress=False, desc="")
    finally:
        env.close()
    return table3(summaries)


def short_of_budget(c: dict) -> bool:
    """Whether the run trained fewer episodes than its task's budget (the paper's)."""
    return c["episodes"] < c["task"]["train_episodes"]


def report(c: dict, stats: dict, results: dict | None, out=sys.stdout) -> None:
    """The closing lines of the run of config ``c``: ``stats`` are :func:`dynarm.train.train`'s,
    ``results`` the evaluation's Table 3 columns (None: not evaluated)."""
    run = Path(c["run_dir"])
    say = lambda s="": print(s, file=out)  # noqa: E731
    say()
    say(f"done: {c['algo']['name']} {c['variant']} on {c['task']['name']}, seed {c['seed']}: "
        f"{stats['episodes']} episodes, {stats['env_steps']} env steps, {stats['updates']} gradient updates"
        + (f"; evaluated on {results['trials']} trials: {results['success_pct']:.1f} % success" if results else ""))
    say(f"files: {run}/")
    say("  config.yaml             the whole run config (the run's identity)")
    if c["record"]:
        say("  mcap/train-*.mcap       every training step and episode (docs/data.md)")
    say("  checkpoints/            latest.pt (resume=true continues from it), final_agent.pt")
    if results:
        say("  mcap/eval-*.mcap, eval/results.{json,md}   the evaluation, every step and its Table 3 columns")
    if results and short_of_budget(c):
        say()
        # "too few" only where the run shows it: a shorter screen of an easier variant can learn
        few = "far too few to learn this task" if results["success_pct"] < 50 else "fewer than the paper's budget"
        say(f"{stats['episodes']} episodes are {few}: the paper trains "
            f"{c['task']['train_episodes']:,} (about an hour on two CPU cores).")
        shipped = shipped_run(c)
        if shipped is None:
            say("The trained policies shipped with the repository are under results/runs/matrix/.")
        else:
            r = shipped_success(shipped, results["trials"])
            say(f"The shipped policy {shipped.relative_to(MATRIX.parents[2])} ({c['task']['train_episodes']:,} episodes) "
                f"on the same {results['trials']} scenes: {r['success_pct']:.1f} % success "
                f"(this run: {results['success_pct']:.1f} %).")
    say()
    say("next:")
    if short_of_budget(c):  # a run at the budget is the full run already
        say(f"  python -m dynarm.train task={c['task']['name']} seed={c['seed']}          "
            f"# the full run, {c['task']['train_episodes']:,} episodes")
    say(f"  python -m dynarm.evaluate {run} --suite   # the evaluation suite (docs/suite.md)")
    if c["record"]:
        say(f"  python -m dynarm.tools.replay {run}        # a Rerun recording of an evaluation episode")
    say(f"  python -m dynarm.tools.analyze {run} --out {run}/analysis   # tables and figures")
