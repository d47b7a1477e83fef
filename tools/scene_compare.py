"""Which suite scenes a learned policy solves and the potential field fails, and the other way round; and one such
scene re-run with both, drawn (Figure 9-style) and recorded for Rerun.

    python -m dynarm.tools.scene_compare RUN [RUN ...] [--baselines-dir DIR] [--set crossing --out DIR [--force]]

Trial *i* of a suite set is the same scene for a policy and for the baselines (:mod:`dynarm.head_to_head`), so the
``per_trial`` outcomes of ``<run>/suite/<set>.json`` and of the potential field's baseline results split the scenes
into those both solve, only the policy, only the field, neither. Printed for every run and set: the policy's and the
field's success, the margin between them (points), the one-sided counts with how the loser failed (collision or
timeout) and the scene indices themselves.

With ``--out``, one scene is re-run, chosen by a rule fixed before looking: **the first scene in index order, on
``--set`` (default crossing), of the first run named, that the policy solves and the potential field fails by a
collision**. The policy runs in the run's evaluation task (deterministic actions, rate 1), the field in the
baselines' task (:func:`dynarm.evaluate.baseline_task_config`), as the suite ran them; each re-run must give the
outcome and steps (and, to 3 decimals, return, path length, clearance) the suite recorded for that scene, or
nothing is written. Written to ``DIR``: ``scenes.md`` (the listing), ``<set>-scene<k>.png`` (both x–y paths side
by side, :func:`dynarm.tools.figures.draw_paths`) and ``<set>-scene<k>.rrd`` (the policy's episode, then the
field's, in the scene of :class:`dynarm.tools.rerun_scene.Scene`). Files already there are refused, or with
``--force`` set aside. Bad input is one ``error:`` line and exit status 2; a scene that does not reproduce, exit 1.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import torch

from dynarm import cli, rundir
from dynarm.config import ConfigError
from dynarm.head_to_head import comparable, split_scenes

FIELD = "potential_field"
PER_TRIAL_EXACT = ("outcome", "steps")
PER_TRIAL_ROUNDED = ("return", "path_length", "clearance")  # per_trial keeps these to 3 decimals
TOLERANCE = 1.5e-3  # one unit of the 3rd decimal, and a little: a value next to a rounding boundary
OUTCOME_WORD = {"s": "success", "c": "collision", "t": "timeout"}


# ---------------------------------------------------------------------------- (a) the listing
def suite_results(run_dir: Path) -> dict:
    """{set: the run's suite result} from ``<run>/suite/*.json``; a one-line error if it has none."""
    from dynarm.evaluate import load_suite_results

    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise rundir.RunDirError(f"{run_dir}: no such run directory")
    results = load_suite_results(run_dir)
    if not results:
        raise rundir.RunDirError(f"{run_dir}: no suite results (suite/*.json); evaluate it with "
                                 f"python -m dynarm.evaluate {run_dir} --suite")
    return results


def compare_set(r: dict, baseline_set: dict) -> dict:
    """One set of a run against the potential field, scene by scene (check :func:`comparable` first): the scene
    indices only the policy solves and only the field, how the loser failed in each, both sides' success % and
    the margin policy − field in points."""
    policy, field = r["per_trial"]["outcome"], baseline_set["controllers"][FIELD]["per_trial"]["outcome"]
    _, only_policy, only_field = split_scenes(policy, field)
    n = len(policy)
    p_pct, f_pct = 100 * policy.count("s") / n, 100 * field.count("s") / n
    return {"trials": n, "policy_pct": p_pct, "field_pct": f_pct, "margin_points": p_pct - f_pct,
            "only_policy": only_policy, "only_field": only_field,
            "field_failed": {w: sum(field[i] == k for i in only_policy) for k, w in OUTCOME_WORD.items() if k != "s"},
            "policy_failed": {w: sum(policy[i] == k for i in only_field) for k, w in OUTCOME_WORD.items() if k != "s"}}


def compare_runs(runs: list[Path], baselines: dict) -> tuple[dict, list[str]]:
    """{run name: {set: :func:`compare_set`}} for every set of every run that can be compared, and a note per
    set left out (why, from :func:`comparable`)."""
    out, notes = {}, []
    for run_dir in runs:
        results = suite_results(run_dir)
        out[Path(run_dir).name] = per_set = {}
        for name, r in results.items():
            why = comparable(r, baselines.get(name, {}), FIELD)
            if why is not None:
                notes.append(f"{Path(run_dir).name} on {name}: left out, {why}")
                continue
            per_set[name] = compare_set(r, baselines[name])
    return out, notes


def _failed(counts: dict) -> str:
    return ", ".join(f"{v} {k}{'s' if v != 1 else ''}" for k, v in counts.items() if v) or "–"


def listing_markdown(compared: dict, notes: list[str]) -> str:
    """:func:`compare_runs` as a table (a row per run and set), then every run's scene indices."""
    lines = ["Against the potential field, scene by scene (trial i of a set is the same scene for both). Margin: "
             "policy − field success, points. Only policy / only field: scenes one solves and the other fails, "
             "with how the other failed.", "",
             "| Run | Set | Policy % | Field % | Margin | Only policy | field failed by | Only field | policy failed by |",
             "|---|---|---|---|---|---|---|---|---|"]
    for run, sets in compared.items():
        for name, c in sets.items():
            lines.append(f"| {run} | {name} | {c['policy_pct']:.1f} | {c['field_pct']:.1f} | "
                         f"{c['margin_points']:+.1f} | {len(c['only_policy'])} | {_failed(c['field_failed'])} | "
                         f"{len(c['only_field'])} | {_failed(c['policy_failed'])} |")
    lines += [""] + [f"- {n}." for n in notes] + ([""] if notes else [])
    for run, sets in compared.items():
        lines += [f"## {run}", ""]
        for name, c in sets.items():
            lines += [f"- {name}, only the policy: {', '.join(map(str, c['only_policy'])) or 'none'}",
                      f"- {name}, only the field: {', '.join(map(str, c['only_field'])) or 'none'}"]
        lines.append("")
    return "\n".join(lines)


# ---------------------------------------------------------------------------- (b) one scene
def pick_scene(r: dict, baseline_set: dict) -> int:
    """The rule of the module's docstring: the first scene the policy solves and the field fails by a collision."""
    policy, field = r["per_trial"]["outcome"], baseline_set["controllers"][FIELD]["per_trial"]["outcome"]
    for i, (p, f) in enumerate(zip(policy, field)):
        if p == "s" and f == "c":
            return i
    raise ConfigError(f"{r['run']} on {r['set']['name']}: no scene that the policy solves and the potential field "
                      "fails by a collision")


class KeptEpisodes:
    """A recorder (the interface :func:`dynarm.evaluate.rollout` writes to) that keeps each episode's steps and
    summary in memory, for the picture and the recording."""

    def __init__(self):
        self.episodes: list[tuple[list[dict], dict]] = []

    def write_episode(self, steps, summary) -> None:
        self.episodes.append((steps, summary))


def rerun_scene(run_dir: Path, set_name: str, k: int) -> dict:
    """Scene ``k`` of set ``set_name`` re-run with the run's policy and with the potential field, each as the
    suite ran it: {"policy" | "potential_field": (steps, summary, per_trial of the one trial)}."""
    from dynarm.baselines import make_controller
    from dynarm.evaluate import baseline_task_config, per_trial, rollout
    from dynarm.task import make_env, obs_dim
    from dynarm.task.suite import get_set

    torch.set_num_threads(1)
    c = rundir.load_config(run_dir)
    agent = rundir.load_agent(run_dir, c, obs_dim(c["task"]), torch.device("cpu"))
    out = {}
    # The envs as dynarm.evaluate builds them for the run and for the baselines, but with compile off: the
    # compiled step kernels are the same math (tests/test_task_kernels.py), without the compile wait, and
    # check_reproduced holds the re-run to the suite's record anyway.
    envs = (("policy", c["eval"]["task_config"], {"num_envs": c["num_envs"], "sim_backend": c["sim_backend"]}),
            (FIELD, baseline_task_config(), {}))
    for who, task, how in envs:
        env = make_env(task["name"], task_config=task, compile=False, **how)
        try:
            env.use_scenarios(get_set(set_name, task))
            env.set_rate(1.0)
            if who == "policy":
                act = lambda e, obs: agent.act(obs, deterministic=True)  # noqa: E731
            else:
                controller = make_controller(FIELD, env, seed=0)
                act = lambda e, obs: controller(e)  # noqa: E731
            kept = KeptEpisodes()
            summaries = rollout(env, act, [k], kept, progress=False, desc="")
        finally:
            env.close()
        (steps, _), = kept.episodes
        out[who] = (steps, summaries[0], per_trial(summaries))
    return out


def check_reproduced(recorded: dict, again: dict, k: int, who: str) -> None:
    """``again`` (the per_trial of scene ``k`` re-run) must match trial ``k`` of the ``recorded`` per_trial; a
    :class:`dynarm.cli.Failure` naming the first field that differs otherwise."""
    for key in PER_TRIAL_EXACT + PER_TRIAL_ROUNDED:
        was, now = recorded[key][k], again[key][0]
        same = was == now if key in PER_TRIAL_EXACT else abs(was - now) <= TOLERANCE
        if not same:
            raise cli.Failure(f"scene {k} re-run with the {who.replace('_', ' ')} gives {key} {now}, the suite "
                              f"recorded {was}: not the suite's scene, nothing written")


def scene_title(who: str, summary: dict) -> str:
    outcome = "success" if summary["success"] else "collision" if summary["collision"] else "timeout"
    return f"{'policy' if who == 'policy' else 'potential field'}: {outcome}, {summary['length']} steps"


def scene_figure(episodes: dict, set_name: str, k: int, run: str, radius: float, path: Path) -> Path:
    """Both controllers' x–y paths of the scene, side by side on the same axes (Figure 9's panels), each with
    the arm at its last step (its DH frame origins, grey): a collision is often a link's, not the tip's."""
    import textwrap

    import numpy as np

    from dynarm.arm import forward_kinematics

    from .figures import draw_paths, plt

    fig, axes = plt.subplots(1, 2, figsize=(10.0, 4.8), sharex=True, sharey=True, squeeze=False,
                             layout="constrained")
    for ax, (who, (steps, summary, _)) in zip(axes[0], episodes.items()):
        col = lambda key: np.array([s[key] for s in steps], dtype=np.float64)  # noqa: E731
        draw_paths(ax, np.array(steps[0]["q"]), col("ee_pos"), col("obstacle_pos"), col("target_pos")[-1], radius)
        arm = forward_kinematics(torch.as_tensor(col("q_next")[-1:]))[0, :, :2, 3].numpy()
        ax.plot(arm[:, 0], arm[:, 1], "-o", color="grey", lw=1.2, ms=3, label="arm at the last step")
        ax.set_title(scene_title(who, summary), fontsize=9)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_aspect("equal", adjustable="box")  # ("datalim" cannot hold two shared axes)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=4, fontsize=8)
    fig.suptitle(textwrap.fill(f"{set_name} scene {k}, paths in the x–y plane (Figure 9), policy {run} against "
                               "the potential field; obstacle outline dashed at the start, solid at the end",
                               width=120), fontsize=9)
    fig.savefig(path)
    plt.close(fig)
    return path


def scene_recording(episodes: dict, task: dict, set_name: str, k: int, path: Path) -> Path:
    """The policy's episode, then the field's, one after the other on the timelines, to an ``.rrd``."""
    import rerun as rr

    from .rerun_scene import Scene, blueprint

    rec = rr.RecordingStream("dynarm_scene_compare")
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        rec.save(tmp, default_blueprint=blueprint())
        scene = Scene(rec, task)
        for who, (steps, summary, _) in episodes.items():
            scene.begin(steps[0]["q"], f"{set_name} scene {k}, {scene_title(who, summary)}")
            for r in steps:
                scene.step(r)
            scene.end(summary)
        rec.flush()
        rec.disconnect()  # closes the file: the footer is written
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def show_scene(run_dir: Path, set_name: str, baselines: dict, out: Path, *, force: bool = False,
               listing: str | None = None) -> dict:
    """Pick the scene (:func:`pick_scene`), re-run it with both controllers, check it against the suite's
    records, and write the listing, the picture and the recording to ``out``; returns what was written."""
    from dynarm.scene_primitives import SceneGeometry

    results = suite_results(run_dir)
    if set_name not in results:
        raise ConfigError(f"{run_dir}: no suite results for set {set_name!r} (it has {', '.join(results)})")
    r = results[set_name]
    why = comparable(r, baselines.get(set_name, {}), FIELD)
    if why is not None:
        raise ConfigError(f"{run_dir} on {set_name}: cannot compare with the potential field, {why}")
    k = pick_scene(r, baselines[set_name])
    out = Path(out)
    files = {"listing": out / "scenes.md", "figure": out / f"{set_name}-scene{k}.png",
             "recording": out / f"{set_name}-scene{k}.rrd"}
    rundir.set_aside([p for p in files.values() if p.exists()], "replaced-scenes", force=force)
    episodes = rerun_scene(run_dir, set_name, k)
    for who, recorded in (("policy", r["per_trial"]), (FIELD, baselines[set_name]["controllers"][FIELD]["per_trial"])):
        check_reproduced(recorded, episodes[who][2], k, who)
    task = rundir.load_config(run_dir)["eval"]["task_config"]
    out.mkdir(parents=True, exist_ok=True)
    scene_figure(episodes, set_name, k, Path(run_dir).name, SceneGeometry.of(task).obstacle_radius, files["figure"])
    scene_recording(episodes, task, set_name, k, files["recording"])
    if listing is not None:
        rundir.write_text(files["listing"], listing)
    else:
        del files["listing"]
    for who, (_, summary, _) in episodes.items():
        print(f"{set_name} scene {k}, {scene_title(who, summary)} (as the suite recorded)")
    for p in files.values():
        print(f"wrote {p} ({p.stat().st_size / 1e3:.0f} kB)")
    return {"scene": k, "files": files, "episodes": episodes}


@cli.entry_point()
def main(argv: list[str] | None = None) -> int:
    from dynarm.evaluate import BASELINES_DIR, load_baselines
    from dynarm.task.suite import set_names

    p = cli.OneLineParser(prog="python -m dynarm.tools.scene_compare", description=__doc__.split("\n\n")[0])
    p.add_argument("runs", type=Path, nargs="+", help="run directories with suite results (suite/*.json)")
    p.add_argument("--baselines-dir", type=Path, default=BASELINES_DIR, help=f"default: {BASELINES_DIR}")
    p.add_argument("--set", dest="set_name", default="crossing",
                   help="the set of the scene re-run with --out (default: crossing)")
    p.add_argument("--out", type=Path, default=None,
                   help="re-run the chosen scene of the first run and write the listing, picture and recording here")
    p.add_argument("--force", action="store_true", help="set files already in --out aside and write anew")
    a = p.parse_args(argv)
    if a.set_name not in set_names():
        raise ConfigError(f"unknown scenario set {a.set_name!r}; the suite has: {', '.join(set_names())}")
    if not a.baselines_dir.is_dir():
        raise ConfigError(f"{a.baselines_dir}: no such baselines directory")
    baselines = load_baselines(a.baselines_dir)
    listing = listing_markdown(*compare_runs(a.runs, baselines))
    print(listing, end="")
    if a.out is not None:
        show_scene(a.runs[0], a.set_name, baselines, a.out, force=a.force, listing=listing)
    return 0


if __name__ == "__main__":
    sys.exit(main())
