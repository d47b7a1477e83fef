"""Copy a finished run's small results out of its dataset, for committing: the config, the
evaluation, the training curve and the policy; the MCAP stays where it is.

    python -m dynarm.tools.export datasets/<run> [--out results/runs] [--commit SHA]

Writes ``<out>/<run>/``: ``config.yaml``; ``eval/results.{json,md}`` (when evaluated);
``train_episodes.csv`` and ``train_metrics.csv`` (one row per training episode / metrics
record, from the run's MCAP); ``policy.pt`` (the actor's weights only, a few hundred KB,
loadable with ``torch.load(weights_only=True)``); ``commit.txt``, the commit the run ran on.
An existing export of the same run is refused (``--force`` replaces it).
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import torch

from dynarm import rundir
from .load import RUN_COLUMNS, load

EPISODE_COLUMNS = ("episode", "return", "length", "success", "collision", "timeout", "rate", "beta_mean", "d_obs_min",
                   "wall_time")


def export_run(run: Path, out: Path, commit: str, *, force: bool = False) -> Path:
    run = Path(run)
    c = rundir.read_config(run)  # as it was written: a run from an older commit is exported too
    agent_path = run / "checkpoints" / "final_agent.pt"
    if not agent_path.is_file():
        raise rundir.RunDirError(f"{run} has not finished training (no checkpoints/final_agent.pt)")
    dest = Path(out) / run.name
    if dest.exists() and not force:
        raise rundir.RunDirError(f"{dest} exists; --force replaces it")
    # Everything is read before anything is written: a bad run leaves an earlier export whole.
    with rundir.reading(agent_path):
        actor = torch.load(agent_path, map_location="cpu", weights_only=True)["actor"]
    ds = load([str(run)], tables={"train": ["episodes", "metrics"]}, progress=False)
    if ds.errors:
        raise rundir.RunDirError(f"{run}: {ds.errors[0]}")
    episodes = ds.episodes.sort("episode").select(EPISODE_COLUMNS)
    metrics = ds.metrics.sort("episode").drop(RUN_COLUMNS)
    task = c.get("task", {})
    tmp = dest.with_name(dest.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    shutil.copy2(run / "config.yaml", tmp / "config.yaml")
    if (run / "eval").is_dir():
        shutil.copytree(run / "eval", tmp / "eval")
    episodes.write_csv(tmp / "train_episodes.csv", float_precision=5)
    metrics.write_csv(tmp / "train_metrics.csv", float_precision=5)
    torch.save({"algo": c.get("algo"), "observation": task.get("observation", task.get("obs_mode")), "actor": actor},
               tmp / "policy.pt")
    (tmp / "commit.txt").write_text(commit.strip() + "\n")
    if dest.exists():
        shutil.rmtree(dest)
    tmp.rename(dest)
    return dest


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="Copy a run's small results (config, evaluation, curve, policy) for committing.")
    p.add_argument("run", type=Path)
    p.add_argument("--out", type=Path, default=Path("results/runs"))
    p.add_argument("--commit", required=True, help="the commit the run ran on")
    p.add_argument("--force", action="store_true")
    a = p.parse_args(argv)
    try:
        dest = export_run(a.run, a.out, a.commit, force=a.force)
    except rundir.RunDirError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"exported {a.run} -> {dest}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
