"""Copy a finished run's small results out of its dataset, for committing: the config, the
evaluation, the training curve and the policy; the MCAP stays where it is.

    python -m dynarm.tools.export datasets/<run>... [--out results/runs] [--commit SHA] [--skip-existing]

Writes ``<out>/<run>/``:

* ``config.yaml``; ``eval/results.{json,md}`` (when evaluated; a run whose evaluation was cut short,
  its eval MCAP without ``eval/results.json``, is refused); ``commit.txt``, the commit
  the run ran on (and ``resumed.txt``, the commit of each resume, when it was resumed); ``policy.pt`` (the actor's weights only, a few hundred KB, loadable with
  ``torch.load(weights_only=True)``);
* ``train_episodes.csv`` and ``train_metrics.csv``: one row per training episode / metrics
  record, from the run's MCAP (floats to 5 decimals);
* ``eval_trials.csv``: one row per evaluation trial, the trials ``dynarm.tools.stats.eval_episodes``
  keeps (a scenario recorded twice: the latest file's), with the recording's ``file_index``
  and the trial's ``path_length``, ``jerk_ms`` and ``clearance`` from
  ``dynarm.tools.stats.episode_metrics``; floats written exactly, so statistics of an export equal
  those of its dataset. Header only for a run never evaluated;
* ``eval_paths.csv``: the steps of the first :data:`PATH_SCENARIOS` of those trials (by
  scenario id), only the fields the path figure draws (``dynarm.tools.figures.path_figures``),
  vectors flattened to ``q_0``.. ``q_5``, ``obstacle_pos_0_0``.. ``obstacle_pos_1_2``;
  floats rounded to :data:`PATH_DECIMALS` decimals (0.1 mm, far below a pixel).

``dynarm.tools.load`` reads such a directory as it reads a dataset, so ``python -m
dynarm.tools.analyze results/runs`` works without the MCAP. Everything is read before
anything is written; an existing export of the same run is refused (``--force`` sets it
aside, whole, in ``<out>/<run>/set-aside-replaced-export-<time>/``, and keeps its ``suite/``
results unless the dataset has its own). Folders that commands set aside in the dataset's
``eval/`` and ``suite/`` are not exported.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import polars as pl
import polars.selectors as cs
import torch

from dynarm import cli, rundir
from .exported import EXPORT_FILES, TRIAL_METRICS, flatten
from .load import load
from .runs import RUN_COLUMNS, config_problem
from .stats import EPISODE_KEYS, episode_metrics, eval_episodes

EPISODE_COLUMNS = ("episode", "return", "length", "success", "collision", "timeout", "rate", "beta_mean", "d_obs_min",
                   "wall_time")
TRIAL_COLUMNS = ("file_index", "scenario", "env", "episode", "return", "length", "success", "collision", "timeout",
                 *TRIAL_METRICS)
PATH_COLUMNS = ("file_index", "scenario", "env", "episode", "step", "q", "ee_pos", "obstacle_pos", "target_pos")
PATH_SCENARIOS = 4  # the path figure's default is the smallest scenario; a few more for --scenario (~13 KB each)
PATH_DECIMALS = 4
SET_ASIDE = shutil.ignore_patterns("set-aside-*")  # what commands moved aside is the dataset's record, not a result


def eval_tables(ds) -> tuple[pl.DataFrame, pl.DataFrame]:
    """(trials, paths) of a loaded run's evaluation split, as eval_trials.csv / eval_paths.csv hold them."""
    ev, _ = eval_episodes(ds.episodes)
    steps = ds.steps.filter(pl.col("split") == "eval")
    em = episode_metrics(steps, {name: info.dt for name, info in ds.infos.items()})  # as dynarm.tools.stats.run_stats
    keys = list(EPISODE_KEYS)
    trials = ev.join(em, on=keys, how="left").sort("scenario", "file_index", "env", "episode")
    first = trials.select(keys).head(PATH_SCENARIOS)
    paths = steps.join(first, on=keys, how="semi").sort("scenario", "file_index", "env", "episode", "step")
    paths = flatten(paths.select(PATH_COLUMNS), "steps").with_columns(cs.float().round(PATH_DECIMALS))
    return trials.select(TRIAL_COLUMNS), paths


def export_run(run: Path, out: Path, commit: str, *, force: bool = False) -> Path:
    run = Path(run)
    c = rundir.read_config(run)  # as it was written: a run from an older commit is exported too
    if why := config_problem(c):  # what training refuses is not shipped
        raise rundir.RunDirError(f"{run / 'config.yaml'}: {why}")
    agent_path = run / "checkpoints" / "final_agent.pt"
    if not agent_path.is_file():
        raise rundir.RunDirError(f"{run} has not finished training (no checkpoints/final_agent.pt)")
    recorded = sorted((run / "mcap").glob("eval-*.mcap"))
    if recorded and not rundir.evaluated(run):  # evaluate stopped before writing its results
        raise rundir.RunDirError(f"{run}: its evaluation did not finish ({recorded[-1].name}, no eval/results.json); "
                                 f"python -m dynarm.evaluate {run} --force evaluates it again")
    dest = Path(out) / run.name
    if dest.exists() and not force:
        raise rundir.RunDirError(f"{dest} exists; --force sets it aside and exports again")
    # Everything is read before anything is written: a bad run leaves an earlier export whole.
    with rundir.reading(agent_path):
        actor = torch.load(agent_path, map_location="cpu", weights_only=True)["actor"]
    ds = load([str(run)], tables={"train": ["episodes", "metrics"], "eval": ["episodes", "steps"]}, progress=False)
    if ds.errors:
        raise rundir.RunDirError(f"{run}: {ds.errors[0]}")
    episodes = ds.episodes.filter(pl.col("split") == "train").sort("episode").select(EPISODE_COLUMNS)
    metrics = ds.metrics.sort("episode").drop(RUN_COLUMNS)
    trials, paths = eval_tables(ds)
    task = c.get("task", {})
    tmp = dest.with_name(dest.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    shutil.copy2(run / "config.yaml", tmp / "config.yaml")
    if (run / "eval").is_dir():
        shutil.copytree(run / "eval", tmp / "eval", ignore=SET_ASIDE)
    episodes.write_csv(tmp / EXPORT_FILES["train", "episodes"], float_precision=5)
    metrics.write_csv(tmp / EXPORT_FILES["train", "metrics"], float_precision=5)
    # floats in their shortest exact form: the statistics of the export are the dataset's
    trials.write_csv(tmp / EXPORT_FILES["eval", "episodes"])
    paths.write_csv(tmp / EXPORT_FILES["eval", "steps"])
    torch.save({"algo": c.get("algo"), "observation": task.get("observation", task.get("obs_mode")), "actor": actor},
               tmp / "policy.pt")
    (tmp / "commit.txt").write_text(commit.strip() + "\n")
    if (run / "resumed.txt").is_file():  # the commits its resumes ran on, beside the one it started on
        shutil.copy2(run / "resumed.txt", tmp / "resumed.txt")
    # Suite results belong to the policy, which a re-export does not change: the dataset's
    # (when it was evaluated there), else those an earlier export already holds.
    for suite in (run / "suite", dest / "suite"):
        if suite.is_dir():
            shutil.copytree(suite, tmp / "suite", ignore=SET_ASIDE)
            break
    aside = None
    if dest.exists():  # inside the new export: the run finders do not look into a run directory
        aside = rundir.set_aside([dest], "replaced-export", under=tmp)
    tmp.rename(dest)
    if aside is not None:
        print(f"note: the earlier export of {run.name} is in {dest / aside.name}")
    return dest


def run_commit(run: Path, given: str | None) -> str:
    """The commit to record: ``given``, else the run's own ``commit.txt`` (written when it started)."""
    if given:
        return given
    recorded = rundir.started_commit(run)
    if not recorded or recorded == "unknown" or recorded.endswith("-dirty"):
        why = "has no commit.txt" if not recorded else f"was started on {recorded}"
        raise rundir.RunDirError(f"{run} {why}; pass --commit SHA (the commit it ran on)")
    return recorded


@cli.entry_point()
def main(argv: list[str] | None = None) -> int:
    p = cli.OneLineParser(prog="python -m dynarm.tools.export",
                          description="Copy runs' small results (config, evaluation, curve, policy) for committing.")
    p.add_argument("runs", type=Path, nargs="+", metavar="run")
    p.add_argument("--out", type=Path, default=Path("results/runs"))
    p.add_argument("--commit", default=None,
                   help="the commit the run ran on (default: the run's commit.txt, written when it started)")
    p.add_argument("--force", action="store_true", help="set an existing export aside and export again")
    p.add_argument("--skip-existing", action="store_true",
                   help="leave runs already exported, and runs not finished, as they are (for a sweep's directory)")
    a = p.parse_args(argv)
    failed = 0
    for run in a.runs:
        if a.skip_existing and ((a.out / run.name).exists() or not rundir.evaluated(run)):
            print(f"skipped {run} ({'exported already' if (a.out / run.name).exists() else 'not finished'})")
            continue
        try:
            dest = export_run(run, a.out, run_commit(run, a.commit), force=a.force)
        except rundir.RunDirError as e:
            cli.print_error(e)
            failed += 1
            continue
        print(f"exported {run} -> {dest}")
    return 2 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
