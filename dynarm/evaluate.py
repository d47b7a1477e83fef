"""Evaluate a trained run on its fixed seeded scenarios, or on the evaluation suite.

    python -m dynarm.evaluate <run dir> [--trials 500] [--rate 1.0] [--force]
    python -m dynarm.evaluate <run dir>... --suite | --set NAME [--set NAME ...]
    python -m dynarm.evaluate --baselines [--suite | --set NAME]

The scenarios are those the run recorded when it was trained (``eval.task_config`` in its
``config.yaml``: the evaluation task with the run's execution switches), so editing
``tasks/*.yaml`` later does not change an old run's evaluation. Deterministic actions,
``rate`` = 1 by default (the policy alone, as at the end of training; the run's execution
mode — guided or not — is kept). Every step is recorded to ``<run>/mcap/eval-*.mcap`` like
training; the paper's Table 3 columns plus collision and timeout rates go to
``<run>/eval/results.json`` and ``results.md`` and are printed. A broken run directory is
one ``error:`` line and exit status 2.

``--suite`` / ``--set`` evaluate on the named sets of :mod:`dynarm.task.suite` instead
(``<run>/suite/``), in the run's evaluation task with its execution switches and reward;
``--baselines`` evaluates the controllers that need no training (:mod:`dynarm.baselines`)
on them once, and every run's suite table shows them beside the policy. Each suite result
also keeps every trial's outcome, steps, return, path length and clearance (``per_trial``,
:func:`per_trial`), so a run's summary compares it with the baselines scene by scene
(:mod:`dynarm.head_to_head`): scenario *i* is the same scene for both.
"""

from __future__ import annotations

import json
import re
import sys
import time
from pathlib import Path

import torch

from dynarm import cli, config, rundir
from dynarm.config import ConfigError
from dynarm.head_to_head import head_to_head_markdown
from dynarm.trial_stats import table3


def compiles(c: dict, episodes: int) -> bool:
    """Whether an evaluation of ``episodes`` episodes of run config ``c`` compiles its step math: as the run
    trained (``compile``), and only from :data:`~dynarm.config.EVAL_COMPILE_FROM_EPISODES` episodes, where the
    faster steps repay the wait (a few trials start in seconds, eagerly: the same math to float32 rounding)."""
    return c["compile"] in (True, "auto") and episodes >= config.EVAL_COMPILE_FROM_EPISODES


def evaluate_run(run_dir: Path, *, trials: int | None = None, rate: float | None = None, force: bool = False,
                 progress: bool = True, sets: list[str] | None = None, baselines_dir: Path | None = None) -> dict:
    """The run's own evaluation (``sets=None``), or its evaluation on the named sets of the
    suite (:func:`evaluate_sets`), as the run directory's one writer (:func:`dynarm.rundir.writer`)."""
    with rundir.writer(run_dir, make=False):
        return _evaluate_run(Path(run_dir), trials=trials, rate=rate, force=force, progress=progress, sets=sets,
                             baselines_dir=baselines_dir)


def _evaluate_run(run_dir: Path, *, trials: int | None, rate: float | None, force: bool, progress: bool,
                  sets: list[str] | None, baselines_dir: Path | None) -> dict:
    from dynarm.recording import RunRecorder
    from dynarm.task import make_env, obs_dim

    c = rundir.load_config(run_dir)
    rundir.check_files(run_dir)
    if sets is not None:
        return evaluate_sets(run_dir, c, sets, trials=trials, rate=rate, force=force, progress=progress,
                             baselines_dir=baselines_dir)
    trials = c["eval"]["trials"] if trials is None else trials
    rate = c["eval"]["rate"] if rate is None else rate
    _check_trials_rate(trials, rate)
    torch.set_num_threads(c["torch_threads"])
    device = torch.device(c["device"])
    agent = rundir.load_agent(run_dir, c, obs_dim(c["task"]), device)
    mcap_dir, out = run_dir / "mcap", run_dir / "eval"
    # An earlier evaluation is its recording and its results (an exported run has the results alone).
    recorded = sorted(mcap_dir.glob("eval-*.mcap"))
    written = [p for p in (out / "results.json", out / "results.md") if p.is_file()]
    if (recorded or written) and not force:
        names = ", ".join(str(p.relative_to(run_dir)) for p in (*written, *recorded)[:3])
        more = f" and {len(recorded) + len(written) - 3} more" if len(recorded) + len(written) > 3 else ""
        raise ConfigError(f"{run_dir} already has an evaluation ({names}{more}); "
                          "--force sets it aside and evaluates again")
    for files in (recorded, written):
        rundir.set_aside(files, "replaced-eval")

    task = c["eval"]["task_config"]
    c = {**c, "compile": compiles(c, trials)}
    env = make_env(task["name"], num_envs=c["num_envs"], sim_backend=c["sim_backend"], task_config=task,
                   compile=c["compile"])
    env.set_rate(rate)
    # The eval files carry the scene they were recorded in (eval_task_config) beside the run's config.
    recorder = RunRecorder(mcap_dir, "eval", {**c, "eval_task_config": task})
    try:
        summaries = rollout(env, _policy(agent, device), range(trials), recorder, progress=progress,
                            desc=f"eval {run_dir.name}")
    except KeyboardInterrupt as e:  # (and SIGTERM) the file closed whole, no results written
        raise cli.Interrupted(f"interrupted at trial {recorder.episodes_written} of {trials} of the evaluation",
                              "no results written; evaluate again with --force", cli.interrupt_status(e)) from None
    finally:
        recorder.close()
        env.close()
    results = table3(summaries)
    results.update(run=run_dir.name, trials=trials, rate=rate, eval_task=task["name"],
                   scenario_seed=task["eval"]["scenario_seed"])
    out.mkdir(exist_ok=True)
    rundir.write_text(out / "results.json", json.dumps(results, indent=2))
    rundir.write_text(out / "results.md", results_markdown(results))
    print(results_markdown(results))
    return results


def _check_trials_rate(trials: int, rate: float) -> None:
    if trials <= 0 or not 0 <= rate <= 1:
        raise ConfigError(f"need trials > 0 and rate in [0, 1], got trials={trials} rate={rate}")


def _policy(agent, device):
    """``act(env, obs)`` of a trained agent: its deterministic action."""
    return lambda env, obs: agent.act(obs.to(device), deterministic=True)


def rollout(env, act, scenarios, recorder, *, progress: bool, desc: str) -> list[dict]:
    """Run ``act(env, obs) -> actions`` on each of ``scenarios`` (their ids) in ``env``; the
    episode summaries, in scenario order, each with the end effector's ``path_length`` added
    (:func:`path_length`, from the episode's steps before they are dropped)."""
    from tqdm import tqdm

    from dynarm.rollout import Episodes

    scenarios = list(scenarios)
    t0 = time.perf_counter()
    episodes = Episodes(env, recorder, scenarios=scenarios, clock=lambda: time.perf_counter() - t0)
    obs = episodes.start()
    summaries = []
    bar = tqdm(total=len(scenarios), unit="trial", disable=not progress, desc=desc, dynamic_ncols=True, leave=False)
    while episodes.any_running:
        obs, _, terminated, truncated, info = env.step(act(env, obs))
        finished = episodes.record(info, terminated, truncated)
        for i in finished:
            length = path_length(episodes.steps[i])
            summaries.append({**episodes.finish(i), "path_length": length})
            bar.update(1)
        obs = episodes.restart(obs, finished)
    bar.close()
    summaries.sort(key=lambda s: s["episode"])
    return summaries


def path_length(steps: list[dict]) -> float:
    """The end effector's polyline in m, from the start tip (FK of step 0's ``q``) through every
    step's ``ee_pos`` (as ``dynarm.tools.stats.episode_metrics`` measures it from recorded steps)."""
    from dynarm import arm

    start = arm.ee_position(arm.forward_kinematics(torch.tensor([steps[0]["q"]], dtype=torch.float64)))
    pts = torch.cat([start, torch.tensor([s["ee_pos"] for s in steps], dtype=torch.float64)])
    return float(pts.diff(dim=0).norm(dim=-1).sum())


def per_trial(summaries: list[dict]) -> dict:
    """Every trial of :func:`rollout`'s summaries, in scenario order, compactly: ``outcome`` one
    letter a trial (``s`` success, ``c`` collision, ``t`` timeout), ``steps``, ``return``,
    ``path_length`` (m) and ``clearance`` (the smallest d_obs, m), floats to 3 decimals."""
    return {"outcome": "".join("s" if s["success"] else "c" if s["collision"] else "t" for s in summaries),
            "steps": [int(s["length"]) for s in summaries],
            "return": [_round3(s["return"]) for s in summaries],
            "path_length": [_round3(s["path_length"]) for s in summaries],
            "clearance": [_round3(s["d_obs_min"]) for s in summaries]}


def _round3(v: float) -> float:
    return round(v, 3) + 0.0  # + 0.0: no "-0.0" in the files


def suite_json(r: dict) -> str:
    """``r`` as ``json.dumps(r, indent=2)``, but each field of a ``per_trial`` object on one line:
    500 numbers a line rather than 500 lines keeps a set's file at a few tens of KB."""
    inline: list[str] = []

    def hide(obj):
        if not isinstance(obj, dict):
            return obj
        out = {}
        for k, v in obj.items():
            if k == "per_trial" and isinstance(v, dict):
                out[k] = {}
                for f, x in v.items():  # a placeholder string, swapped below for the line
                    out[k][f] = f"\0{len(inline)}\0"
                    inline.append(json.dumps(x, separators=(",", ":")))
            else:
                out[k] = hide(v)
        return out

    text = json.dumps(hide(r), indent=2)
    return re.sub(r'"\\u0000(\d+)\\u0000"', lambda m: inline[int(m.group(1))], text)


# ---------------------------------------------------------------------------- the suite
def evaluate_sets(run_dir: Path, c: dict, sets: list[str], *, trials: int | None, rate: float | None, force: bool,
                  progress: bool, baselines_dir: Path | None) -> dict:
    """The run's policy on each named set of the suite: ``<run>/suite/<set>.json`` per set (the
    rates and Table 3 columns, and every trial in ``per_trial``) and ``<run>/suite/summary.md``
    (:func:`suite_markdown`: the baselines beside the policy, when ``baselines_dir`` holds them
    for the same sets, and scene by scene against them). A dataset run also records the
    episodes, to ``<run>/mcap/suite-<set>/eval-*.mcap``; an exported run records nothing."""
    from dynarm.recording import NullRecorder, RunRecorder
    from dynarm.task import make_env, obs_dim
    from dynarm.task.suite import get_set, load_suite

    suite = load_suite()
    trials = suite["trials"] if trials is None else trials
    rate = c["eval"]["rate"] if rate is None else rate
    _check_trials_rate(trials, rate)
    task = c["eval"]["task_config"]
    chosen = [get_set(name, task) for name in sets]  # unknown names fail before any work
    out = run_dir / "suite"
    done = [s.name for s in chosen if (out / f"{s.name}.json").exists()]
    if done and not force:
        raise ConfigError(f"{run_dir} already has suite results for {', '.join(done)}; --force sets them aside "
                          "and evaluates again")
    # summary.md covers every set evaluated: rewriting it for a new set also needs --force
    if (out / "summary.md").is_file() and not force:
        raise ConfigError(f"{out / 'summary.md'} exists (the table of the sets evaluated so far); "
                          "--force sets it aside and writes it anew with these sets")
    torch.set_num_threads(c["torch_threads"])
    device = torch.device(c["device"])
    agent = rundir.load_agent(run_dir, c, obs_dim(c["task"]), device)
    c = {**c, "compile": compiles(c, trials * len(chosen))}
    env = make_env(task["name"], num_envs=c["num_envs"], sim_backend=c["sim_backend"], task_config=task,
                   compile=c["compile"])
    env.set_rate(rate)
    rundir.set_aside([p for p in (*(out / f"{s.name}.json" for s in chosen), out / "summary.md") if p.is_file()],
                     "replaced-suite")
    out.mkdir(exist_ok=True)
    results = {}
    for scenario_set in chosen:
        env.use_scenarios(scenario_set)
        mcap = run_dir / "mcap" / f"suite-{scenario_set.name}"
        if (run_dir / "mcap").is_dir():
            rundir.set_aside(sorted(mcap.glob("eval-*.mcap")), "replaced-suite")
            recorder = RunRecorder(mcap, "eval", {**c, "eval_task_config": task, "scenario_set": scenario_set.describe()})
        else:
            recorder = NullRecorder()
        try:
            summaries = rollout(env, _policy(agent, device), range(trials), recorder, progress=progress,
                                desc=f"{run_dir.name} on {scenario_set.name}")
        except KeyboardInterrupt as e:  # (and SIGTERM) the set's file closed whole, the sets before it kept
            env.close()
            at = getattr(recorder, "episodes_written", None)
            where = (f"interrupted at trial {at} of {trials} of suite set {scenario_set.name}" if at is not None
                     else f"interrupted in suite set {scenario_set.name}")
            kept = ", ".join(results) or "none"
            raise cli.Interrupted(where,
                                  f"sets written: {kept}; evaluate the rest again with --set", cli.interrupt_status(e)) from None
        finally:
            recorder.close()
        r = {"run": run_dir.name, "set": scenario_set.describe(), "trials": trials, "rate": rate, **table3(summaries),
             "per_trial": per_trial(summaries)}
        rundir.write_text(out / f"{scenario_set.name}.json", suite_json(r))
        results[scenario_set.name] = r
    env.close()
    everything = load_suite_results(run_dir)
    base = load_baselines(baselines_dir) if baselines_dir is not None else {}
    table = suite_markdown(run_dir.name, everything, base)
    rundir.write_text(out / "summary.md", table)
    print(table)
    return results


def baseline_task_config() -> dict:
    """The scene the baselines run in: DynArmEnv2 with plain execution (their action is the
    joint velocity) and the traditional reward R_t of the paper reading."""
    from dynarm.config import load_task_config

    return {**load_task_config("DynArmEnv2"), "guidance": False, "adaptive_reward": False}


def evaluate_baselines(sets: list[str], out: Path, *, trials: int | None = None, progress: bool = True,
                       force: bool = False) -> dict:
    """The no-training controllers of :mod:`dynarm.baselines` on each named set:
    ``<out>/<set>.json`` ({controllers: {name: results and ``per_trial``}}), reused by every
    run's suite table. A set's file that exists is refused, or with ``force`` set aside."""
    from dynarm.baselines import BASELINES, make_controller
    from dynarm.recording import NullRecorder
    from dynarm.task import make_env
    from dynarm.task.suite import get_set, load_suite

    trials = load_suite()["trials"] if trials is None else trials
    _check_trials_rate(trials, 1.0)
    torch.set_num_threads(1)
    task = baseline_task_config()
    chosen = [get_set(name, task) for name in sets]
    out = Path(out)
    earlier = [out / f"{s.name}.json" for s in chosen if (out / f"{s.name}.json").is_file()]
    rundir.set_aside(earlier, "replaced-baselines", force=force)  # without force: refused, before any work
    env = make_env("DynArmEnv2", task_config=task)
    out.mkdir(parents=True, exist_ok=True)
    results = {}
    for scenario_set in chosen:
        env.use_scenarios(scenario_set)
        r = {"set": scenario_set.describe(), "trials": trials, "controllers": {}}
        for name in BASELINES:
            controller = make_controller(name, env, seed=0)
            summaries = rollout(env, lambda e, obs: controller(e), range(trials), NullRecorder(), progress=progress,
                                desc=f"{name} on {scenario_set.name}")
            r["controllers"][name] = {**table3(summaries), "per_trial": per_trial(summaries)}
            print(f"{scenario_set.name:<10} {name:<16} success {r['controllers'][name]['success_pct']:6.1f} %", flush=True)
        rundir.write_text(out / f"{scenario_set.name}.json", suite_json(r))
        results[scenario_set.name] = r
    env.close()
    return results


def load_suite_results(run_dir: Path) -> dict:
    """{set name: result} of a run's suite evaluation (``<run>/suite/<set>.json``), sets in name order;
    empty if it has none."""
    return {p.stem: json.loads(p.read_text()) for p in sorted((Path(run_dir) / "suite").glob("*.json"))}


def load_baselines(directory: Path) -> dict:
    """{set name: baseline results} from ``directory``, for the sets whose hash matches the suite's now."""
    from dynarm.task.suite import get_set, set_names

    directory, task, out = Path(directory), baseline_task_config(), {}
    for name in set_names():
        path = directory / f"{name}.json"
        if path.is_file():
            r = json.loads(path.read_text())
            if r.get("set", {}).get("hash") == get_set(name, task).digest:
                out[name] = r
    return out


def _num(v, fmt: str) -> str:
    return "–" if v is None else format(v, fmt)


def results_markdown(r: dict) -> str:
    return (
        f"Evaluation of {r['run']}: {r['trials']} {r['eval_task']} scenarios (seed {r['scenario_seed']}), rate {r['rate']}\n\n"
        "| | Success % | Avg reward | Reward var | Avg steps | Step var | Collision % | Timeout % |\n"
        "|---|---|---|---|---|---|---|---|\n"
        f"| all trials | {r['success_pct']:.2f} | {r['avg_reward']:.4f} | {r['reward_var']:.4f} | {r['avg_steps']:.2f} | "
        f"{r['step_var']:.2f} | {r['collision_pct']:.2f} | {r['timeout_pct']:.2f} |\n"
        f"| successes only | | {_num(r.get('avg_reward_success'), '.4f')} | {_num(r.get('reward_var_success'), '.4f')} | "
        f"{_num(r.get('avg_steps_success'), '.2f')} | {_num(r.get('step_var_success'), '.2f')} | | |\n"
    )


def _rate(r: dict, key: str) -> str:
    lo, hi = r[f"{key}_ci"]
    return f"{r[f'{key}_pct']:.1f} [{lo:.1f}, {hi:.1f}]"


def suite_markdown(run: str, results: dict, baselines: dict) -> str:
    """One table: per set, the policy's outcome rates (Wilson 95 % intervals), its Table 3
    columns over all trials and over successes, and the baselines' success beside it; then
    the policy against the potential field and IK alone scene by scene
    (:func:`dynarm.head_to_head.head_to_head_markdown`)."""
    lines = [f"Suite evaluation of {run} (success / collision / timeout in %, Wilson 95 % intervals; "
             "reward and steps over all trials | over successes)", "",
             "| Set | Success % | Collision % | Timeout % | Avg reward | Avg steps | Avg reward (succ.) | Avg steps (succ.) "
             "| Random | IK alone | Potential field | Policy vs potential field |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in results.items():
        b = baselines.get(name, {}).get("controllers", {})
        cols = [f"{b[k]['success_pct']:.1f}" if k in b else "–" for k in ("random", "ik", "potential_field")]
        verdict = "–"
        if "potential_field" in b:
            pf_lo, pf_hi = b["potential_field"]["success_ci"]
            lo, hi = r["success_ci"]
            verdict = "loses" if hi < pf_lo else ("wins" if lo > pf_hi else "ties (intervals overlap)")
        lines.append(f"| {name} | {_rate(r, 'success')} | {_rate(r, 'collision')} | {_rate(r, 'timeout')} | "
                     f"{r['avg_reward']:.2f} | {r['avg_steps']:.1f} | {_num(r['avg_reward_success'], '.2f')} | "
                     f"{_num(r['avg_steps_success'], '.1f')} | {' | '.join(cols)} | {verdict} |")
    return "\n".join(lines) + "\n\n" + head_to_head_markdown(results, baselines)


# Where --baselines writes and the suite tables read them. Committed results, not a cache: no
# command refreshes them on its own (a policy's suite evaluation only reads them), and
# --baselines replaces an existing set's file only with --force, setting the old one aside.
BASELINES_DIR = Path("results/suite/baselines")


@cli.entry_point()
def main(argv: list[str] | None = None) -> None:
    p = cli.OneLineParser(prog="python -m dynarm.evaluate",
                          description="Evaluate trained dynarm runs on their seeded scenarios or on the suite.")
    p.add_argument("run_dirs", type=Path, nargs="*", help="run directories (datasets/<run> or exported results/runs/<run>)")
    p.add_argument("--suite", action="store_true", help="every set of the evaluation suite (dynarm/task/suite.yaml)")
    p.add_argument("--set", dest="sets", action="append", metavar="NAME", help="one set of the suite (repeatable)")
    p.add_argument("--baselines", action="store_true",
                   help="evaluate the no-training controllers (random, IK alone, potential field) on the chosen sets")
    p.add_argument("--baselines-dir", type=Path, default=BASELINES_DIR, help=f"default: {BASELINES_DIR}")
    p.add_argument("--trials", type=int, default=None, help="default: the run's eval.trials, or the suite's (500)")
    p.add_argument("--rate", type=float, default=None, help="guidance rate in evaluation (default: the run's eval.rate, 1)")
    p.add_argument("--force", action="store_true",
                   help="set an earlier evaluation (or baselines' results) aside and evaluate again")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    from dynarm.task.suite import set_names

    sets = set_names() if a.suite else a.sets
    if a.baselines:
        evaluate_baselines(sets or set_names(), a.baselines_dir, trials=a.trials, progress=not a.no_progress,
                           force=a.force)
    elif not a.run_dirs:
        raise ConfigError("name a run directory (or --baselines)")
    for run_dir in a.run_dirs:
        evaluate_run(run_dir, trials=a.trials, rate=a.rate, force=a.force, progress=not a.no_progress, sets=sets,
                     baselines_dir=a.baselines_dir)


if __name__ == "__main__":
    sys.exit(main())
