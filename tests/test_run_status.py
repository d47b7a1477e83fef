"""tools.run_status: the status table of committed runs, from each run's own files."""

from __future__ import annotations

import json
from pathlib import Path

import yaml
from fixtures import FIXTURE_RUNS

from dynarm.tools import run_status

CONFIG = yaml.safe_load((FIXTURE_RUNS / "DynArmEnv1-sac-traditional-s0" / "config.yaml").read_text())


def _run(root: Path, name: str, seed: int, *, wall: float | None, success: float | None) -> Path:
    run = root / name
    run.mkdir(parents=True)
    (run / "config.yaml").write_text(yaml.safe_dump({**CONFIG, "seed": seed}))
    (run / "commit.txt").write_text("0123456789abcdef\n")
    (run / "train_episodes.csv").write_text("episode,return,length,success\n0,1.0,10,1\n")
    if wall is not None:
        (run / "train_metrics.csv").write_text(f"episode,wall_time\n10,4.0\n20,{wall}\n")
    if success is not None:
        (run / "eval").mkdir()
        (run / "eval" / "results.json").write_text(json.dumps({"success_pct": success}))
    return run


def test_one_row_per_run_without_its_seed_with_hours_and_success_per_seed(tmp_path, capsys):
    _run(tmp_path, "DynArmEnv1-varied-sac-improved-s1", 1, wall=7200.0, success=91.0)
    _run(tmp_path, "DynArmEnv1-varied-sac-improved-s0", 0, wall=5400.0, success=100.0)
    _run(tmp_path, "DynArmEnv1-varied-sac-improved-s0-d3b3b40f", 0, wall=None, success=None)
    assert run_status.main([str(tmp_path)]) == 0
    assert capsys.readouterr().out.splitlines() == [
        "| run | seeds | commit | hours | success % |",
        "|---|---|---|---|---|",
        "| DynArmEnv1-varied-sac-improved | 0, 1 | 0123456 | 1.50 / 2.00 | 100.0 / 91.0 |",
        "| DynArmEnv1-varied-sac-improved-d3b3b40f | 0 | 0123456 | – | – |",
    ]


def test_no_run_is_a_one_line_error(tmp_path, capsys):
    assert run_status.main([str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:")


def test_the_matrix_page_holds_the_table_the_committed_runs_give():
    """docs/experiments/matrix.md's status table is generated: rerun the command it names after
    committing a run."""
    root = Path(__file__).resolve().parents[1]
    table = run_status.status_table(run_status.find_runs([root / "results" / "runs" / "matrix"])[0])
    assert table in (root / "docs" / "experiments" / "matrix.md").read_text()
