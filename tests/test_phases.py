"""tools.phases: a training curve in windows of episodes."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from synthetic import write_run

from dynarm.tools import phases
from dynarm.tools.load import load


def test_phases_of_a_run(tmp_path, capsys):
    run = write_run(tmp_path, variant="traditional", train_episodes=40, train_returns=[float(i) for i in range(40)])
    ds = load([str(run)], tables={"train": ["episodes", "metrics"]}, progress=False)
    ep = ds.episodes.filter(ds.episodes["split"] == "train")
    table = phases.phases(ep, ds.metrics, [0, 20], 20)
    assert table["episodes"].to_list() == ["0–19", "20–39"]
    assert table["return"].to_list() == [9.5, 29.5]  # means of 0..19 and 20..39
    rates = table["success %"] + table["collision %"] + table["timeout %"]
    assert all(abs(r - 100.0) < 1e-9 for r in rates)
    assert phases.main([str(run), "--window", "10"]) == 0
    assert "| 30–39" in capsys.readouterr().out


def test_phases_bad_input(tmp_path, capsys):
    assert phases.main([str(tmp_path / "nothing"), "--window", "10"]) == 2
    assert phases.main([str(tmp_path), "--at", "0,x"]) == 2
    assert "error:" in capsys.readouterr().err


def test_dips_finds_the_collapse(tmp_path):
    import polars as pl

    success = [False] * 10 + [True] * 20 + [False] * 5 + [True] * 15  # reaches 90 %, dips, recovers
    ep = pl.DataFrame({"episode": list(range(50)), "success": success})
    d = phases.dips(ep, trail=10, fall_after=0)
    assert d["first"] == 18  # episodes 9..18 hold 9 successes: the first window at 90 %
    assert abs(d["worst after"] - 0.5) < 1e-9 and d["final"] == 1.0
    assert abs(d["fall"] - 0.5) < 1e-9 and d["from"] == 1.0 and abs(d["to"] - 0.5) < 1e-9 and d["at"] == 34


def test_dips_finds_a_fall_before_the_run_reaches_90_percent():
    import polars as pl

    success = [True, False] * 10 + [False] * 10 + [True] * 10  # 50 %, falls to 0, climbs to 100 %
    ep = pl.DataFrame({"episode": list(range(40)), "success": success})
    d = phases.dips(ep, trail=10, fall_after=0)
    assert d["first"] == 38 and d["worst after"] == 0.9  # "worst after 90 %" sees nothing
    assert abs(d["from"] - 0.5) < 1e-9 and d["to"] == 0.0 and d["at"] == 28 and abs(d["fall"] - 0.5) < 1e-9
    late = phases.dips(ep, trail=10, fall_after=30)  # peaks only from episode 30: the climb has no fall
    assert late["fall"] == 0.0 and late["at"] >= 30
    assert phases.dips(ep, trail=10, fall_after=100)["fall"] is None  # no window that late


def test_scene_kind_tells_the_paper_scene_from_placed_cylinders():
    import polars as pl

    centres = [[0.9, -0.4, 0.3], [1.05, -0.3, 0.3]]
    moved = [[0.5, -0.2, 0.3], [1.05, -0.3, 0.3]]
    steps = pl.DataFrame({"episode": [0, 0, 1, 1], "step": [1, 0, 0, 1],
                          "obstacle_pos": [centres, centres, moved, centres]},
                         schema={"episode": pl.Int64, "step": pl.Int64, "obstacle_pos": pl.Array(pl.Float64, (2, 3))})
    kinds = phases.scene_kind(steps, centres)
    assert kinds.sort("episode")["scene"].to_list() == ["nominal", "placed"]  # by each episode's first step


def test_actions_measures_size_speed_and_alignment_with_ik():
    import polars as pl

    ik = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    steps = pl.DataFrame({
        "episode": [0, 0, 1, 1],
        "action": [[0.5] + [0.0] * 5, [1.0] + [0.0] * 5, [0.0, 0.5] + [0.0] * 4, [0.0] * 6],
        "qdot": [[0.5] + [0.0] * 5, [1.0] + [0.0] * 5, [0.0, 0.3, 0.4] + [0.0] * 3, [0.0] * 6],
        "qdot_inv": [ik] * 4,
    })
    table = phases.actions(steps, [0, 1], 1)
    assert table["episodes"].to_list() == ["0–0", "1–1"]
    assert table["|a|"].to_list() == [0.75, 0.25]
    assert table["|qdot| rad/s"].to_list() == [0.75, 0.25]
    # episode 0 points where IK does; episode 1 at right angles (its zero action is left out)
    assert table["cos(a, qdot_inv)"].to_list() == [1.0, 0.0]


def test_actions_option_needs_recorded_steps(tmp_path, capsys):
    run = write_run(tmp_path, variant="improved", train_episodes=12, train_returns=[0.0] * 12)
    assert phases.main([str(run), "--actions", "--window", "6"]) == 0
    assert "cos(a, qdot_inv)" in capsys.readouterr().out
    # an export has no recorded steps: said, with a non-zero exit
    export = tmp_path / "export"
    export.mkdir()
    (export / "config.yaml").write_text((run / "config.yaml").read_text())
    ds = load([str(run)], tables={"train": ["episodes"]}, progress=False)
    ds.episodes.filter(ds.episodes["split"] == "train").drop("run", "task", "algo", "variant", "setting", "seed",
                                                            "split").write_csv(export / "train_episodes.csv")
    assert phases.main([str(export), "--actions"]) == 2
    assert "need the recorded training steps" in capsys.readouterr().err
