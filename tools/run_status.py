"""``python -m dynarm.tools.run_status results/runs/matrix`` — print the markdown status table of
committed runs: one row per run without its seed (seeds, commits, training hours, evaluation
success %), read from each run's commit.txt, config.yaml, train_metrics.csv and eval/results.json.

A run not yet trained to its end or not yet evaluated shows "–" where its file is missing; the
table is what the committed files say, so it replaces a hand-kept log of which run finished when.
"""

from __future__ import annotations

import json
import re
from collections import defaultdict
from pathlib import Path

import polars as pl

from dynarm import cli
from dynarm.rundir import read_config

from .runs import find_runs

SEED_IN_NAME = re.compile(r"-s\d+(?=-|$)")  # "...-improved-s3-d3b3b40f" -> "...-improved-d3b3b40f"
MISSING = "–"


def run_status(run: Path) -> dict:
    """What the committed files of one run say: its seed, commit (short), training hours (the
    trainer's wall clock at its last logged episode, which resume carries on) and evaluation
    success % on the run's own trials."""
    commit = run / "commit.txt"
    metrics = run / "train_metrics.csv"
    results = run / "eval" / "results.json"
    hours = None
    if metrics.is_file():
        wall = pl.read_csv(metrics, columns=["wall_time"])["wall_time"].drop_nulls()
        hours = float(wall.max()) / 3600.0 if len(wall) else None
    return {
        "group": SEED_IN_NAME.sub("", run.name),
        "seed": read_config(run).get("seed"),
        "commit": commit.read_text().strip()[:7] if commit.is_file() else None,
        "hours": hours,
        "success": json.loads(results.read_text()).get("success_pct") if results.is_file() else None,
    }


def _cell(values: list, fmt: str) -> str:
    return " / ".join(MISSING if v is None else format(v, fmt) for v in values)


def status_table(runs: list[Path]) -> str:
    """The markdown table: rows sorted by run name, seeds in order; hours and success % per seed,
    in the order of the seeds column."""
    groups: dict[str, list[dict]] = defaultdict(list)
    for run in runs:
        s = run_status(run)
        groups[s["group"]].append(s)
    lines = ["| run | seeds | commit | hours | success % |", "|---|---|---|---|---|"]
    for name in sorted(groups):
        rows = sorted(groups[name], key=lambda s: (s["seed"] is None, s["seed"]))
        commits = sorted({s["commit"] for s in rows if s["commit"]})
        lines.append(f"| {name} | {', '.join(str(s['seed']) for s in rows)} | {', '.join(commits) or MISSING} "
                     f"| {_cell([s['hours'] for s in rows], '.2f')} | {_cell([s['success'] for s in rows], '.1f')} |")
    return "\n".join(lines) + "\n"


@cli.entry_point()
def main(argv: list[str] | None = None) -> int:
    p = cli.OneLineParser(prog="python -m dynarm.tools.run_status",
                          description="Print the status table (run, seeds, commit, hours, success %) of committed runs.")
    p.add_argument("runs", nargs="+", help="runs or folders of runs, e.g. results/runs/matrix")
    a = p.parse_args(argv)
    runs, errors = find_runs(a.runs)
    if errors or not runs:
        raise cli.BadInput(errors[0] if errors else f"no run directory under {' '.join(a.runs)}")
    print(status_table(runs), end="")
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
