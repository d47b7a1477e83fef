"""Tests for the analysis tools (dynarm.tools.load and its parts, stats, tables, figures,
tools.analyze, tools.datadoc) on small synthetic runs written through the real
``dynarm.recording.RunRecorder``. Expected values are worked out by hand in the comments.
"""

from __future__ import annotations

import math
import os
import sys
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
import synthetic
from synthetic import EpisodeSpec, write_run

from dynarm.recording import EPISODE_FIELDS, METRICS_FIELDS, STEP_FIELDS
from dynarm.tools import analyze, datadoc
from dynarm.tools.load import load
from dynarm.tools.mcap_file import read_mcap_file
from dynarm.tools.runs import find_runs
from dynarm.tools.stats import (
    ConvergenceParams,
    aggregate,
    convergence_episode,
    improvement,
    iqm,
    probability_of_improvement,
    run_stats,
    smooth,
    stratified_bootstrap_ci,
)
from dynarm.trial_stats import wilson_interval

torch.set_num_threads(1)

DT = 0.05
# Four evaluation trials with hand-set outcomes (see test_run_stats for the expected values).
EVAL_SPECS = [
    EpisodeSpec(length=6, ret=5.0, success=True, scenario=0, jerk=0.5, ee_line=0.01,
                d_obs=[0.30, 0.05, 0.30, 0.30, 0.30, 0.30]),
    EpisodeSpec(length=7, ret=6.0, collision=True, scenario=1, jerk=0.5, ee_line=0.01, d_obs=[0.07] * 7),
    EpisodeSpec(length=8, ret=7.0, success=True, scenario=2, jerk=0.5, ee_line=0.01, d_obs=[0.2] * 7 + [0.09]),
    EpisodeSpec(length=9, ret=8.0, scenario=3, jerk=0.5, ee_line=0.01, d_obs=[0.11] * 9),
]


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    """Two variants × two seeds of one task, plus a DDPG improved run."""
    root = tmp_path_factory.mktemp("datasets")
    group = root / "group"  # nested one level: find_runs must look below
    for variant in ("improved", "traditional"):
        for seed in (0, 1):
            write_run(group, variant=variant, seed=seed, train_episodes=40, rotate_every=15, eval_specs=EVAL_SPECS,
                      train_returns=synthetic.learning_curve(40, seed=seed, noise=0.5))
    return root


# ----------------------------------------------------------------------------------------
# small statistics against hand-computed values


def test_wilson_interval_hand_computed():
    # 8/10, z = 1.959964: centre (0.8 + z²/20)/(1 + z²/10) = 0.716738,
    # half width z·sqrt(0.016 + z²/400)/(1 + z²/10) = 0.226577.
    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.490162, abs=1e-5) and hi == pytest.approx(0.943315, abs=1e-5)
    # 0/20: lower bound 0, upper z²/(n + z²) = 3.841459/23.841459 = 0.161125
    lo, hi = wilson_interval(0, 20)
    assert lo == pytest.approx(0.0, abs=1e-12) and hi == pytest.approx(0.161125, abs=1e-5)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))


def test_iqm_hand_computed():
    assert iqm([1, 2, 3, 4, 5, 6, 7, 8]) == pytest.approx(4.5)  # mean of 3, 4, 5, 6
    assert iqm([1, 2, 3, 100]) == pytest.approx(2.5)  # mean of 2, 3: robust to the outlier
    assert iqm([4.0]) == 4.0


def test_probability_of_improvement_hand_computed():
    # x = [3, 5] vs y = [1, 3, 4]: 3 beats 1, ties 3 (½), loses to 4; 5 beats all three:
    # (1 + ½ + 0 + 3) / 6 = 0.75
    p, lo, hi = probability_of_improvement([[3, 5]], [[1, 3, 4]], reps=500)
    assert p == pytest.approx(0.75)
    assert 0.0 <= lo <= p <= hi <= 1.0
    # two tasks: P = 1 on the first, 0 on the second -> average 0.5
    p, _, _ = probability_of_improvement([[2, 3], [0]], [[1], [5, 6]], reps=100)
    assert p == pytest.approx(0.5)


def test_stratified_bootstrap_hand_computed():
    # two runs [0, 1]: resampled means are 0, ½, 1 with probability ¼, ½, ¼, so the 2.5 and
    # 97.5 percentiles are 0 and 1 and the point estimate is ½.
    point, lo, hi = stratified_bootstrap_ci([0.0, 1.0], reps=4000)
    assert (point, lo, hi) == (0.5, 0.0, 1.0)
    # stratified: runs are resampled within each task column; columns constant within
    # themselves give a zero-width interval (pooling all values would not).
    x = np.array([[0.0, 1.0], [0.0, 1.0], [0.0, 1.0]])
    assert stratified_bootstrap_ci(x, reps=500) == (0.5, 0.5, 0.5)
    # IQM statistic over a (runs, tasks) matrix: all 8 values [1..8] -> 4.5
    assert stratified_bootstrap_ci(np.arange(1, 9.0).reshape(4, 2), "iqm", reps=10)[0] == pytest.approx(4.5)
    p, lo, hi = stratified_bootstrap_ci([3.0])
    assert p == 3.0 and math.isnan(lo) and math.isnan(hi)


def test_smooth_is_trailing_mean():
    assert np.allclose(smooth([0, 2, 4, 6], 2), [0, 1, 3, 5])


# ----------------------------------------------------------------------------------------
# convergence on curves with a known answer


def test_convergence_step_curve():
    # -10 for 60 episodes, then +10 (200 episodes, ids 1000..1199). Window 10, band 0.1:
    # the smoothed curve spans -10..10, so the band is ±2 around the final level 10. At
    # index 60+k the window holds k+1 tens and 9-k minus-tens: mean 2k - 8 >= 8 from k = 8,
    # i.e. index 68 -> episode 1068.
    r = np.r_[np.full(60, -10.0), np.full(140, 10.0)]
    c = convergence_episode(np.arange(1000, 1200), r, ConvergenceParams(window=10, band=0.1))
    assert c["episode"] == 1068
    assert c["final_level"] == pytest.approx(10.0) and c["band"] == pytest.approx(2.0) and c["window"] == 10


def test_convergence_not_converged_when_still_rising():
    # a straight ramp 0..99, window 10: smoothed value i - 4.5 (i >= 9), final 94.5, range
    # 94.5; band 0.05 -> ±4.725, reached from i = 95, which lies in the last window: None.
    c = convergence_episode(np.arange(100), np.arange(100.0), ConvergenceParams(window=10, band=0.05))
    assert c["episode"] is None
    # with band 0.1 (±9.45) it settles at i = 90 = n - window: just converged
    c = convergence_episode(np.arange(100), np.arange(100.0), ConvergenceParams(window=10, band=0.1))
    assert c["episode"] == 90


def test_convergence_short_run_shrinks_window():
    # 50 episodes < 5 windows of 100: window 50 // 5 = 10
    c = convergence_episode(np.arange(50), np.r_[np.zeros(20), np.ones(30)], ConvergenceParams(window=100))
    assert c["window"] == 10
    # band 0.1 of range 1: smoothed (k+1)/10 >= 0.9 from k = 8 -> episode 28
    assert c["episode"] == 28


# ----------------------------------------------------------------------------------------
# loading


def test_load_frames_and_tags(runs):
    ds = load([runs], progress=False)
    assert not ds.errors, ds.errors
    assert len(ds.infos) == 4
    train_eps = ds.episodes.filter(pl.col("split") == "train")
    assert train_eps.height == 4 * 40
    # 40 episodes rotated every 15: files 0, 1, 2 with 15, 15, 10 episodes
    one = train_eps.filter(pl.col("run") == "DynArmEnv2-sac-improved-s0")
    assert one.group_by("file_index").len().sort("file_index")["len"].to_list() == [15, 15, 10]
    assert ds.steps.filter(pl.col("split") == "train").height == 4 * 40 * 5
    assert ds.steps.filter(pl.col("split") == "eval").height == 4 * (6 + 7 + 8 + 9)
    assert ds.metrics.height == 4 * 8  # one every 5 episodes
    for col in ("run", "task", "algo", "variant", "seed", "split", "file_index"):
        assert col in ds.steps.columns and ds.steps[col].null_count() == 0
    assert set(ds.episodes["variant"].unique()) == {"improved", "traditional"}
    assert ds.steps.schema["q"] == pl.Array(pl.Float64, 6)
    assert ds.steps.schema["obstacle_pos"] == pl.Array(pl.Float64, (2, 3))
    # the recorded values survive: trial 2 returned 7.0 in 8 steps
    e = ds.episodes.filter((pl.col("split") == "eval") & (pl.col("scenario") == 2))
    assert e["return"].to_list() == [7.0] * 4 and e["length"].to_list() == [8] * 4


def test_find_runs_nested_and_globbed(runs, tmp_path):
    found, errors = find_runs([runs])
    assert len(found) == 4 and not errors
    found, _ = find_runs([str(runs / "**")])  # also matches mcap/ dirs: must not double count
    assert len(found) == 4
    found, errors = find_runs([tmp_path / "nothing"])
    assert not found and "no such run directory" in errors[0]


def test_parquet_cache_rebuilt_when_mcap_changes(tmp_path):
    run = write_run(tmp_path, train_episodes=6, eval_trials=0)
    f = run / "mcap" / "train-00000.mcap"
    fd, _ = read_mcap_file(f)
    assert not fd.from_cache and (run / "mcap" / "train-00000.episodes.parquet").is_file()
    fd, _ = read_mcap_file(f)
    assert fd.from_cache and fd.tables["episodes"].height == 6
    # replace the MCAP by another recording (different returns): the cache must not be used
    other = write_run(tmp_path / "other", train_returns=[100.0, 200.0], eval_trials=0)
    os.replace(other / "mcap" / "train-00000.mcap", f)
    fd, _ = read_mcap_file(f)
    assert not fd.from_cache and fd.tables["episodes"]["return"].to_list() == [100.0, 200.0]


def test_truncated_and_not_mcap_files(tmp_path):
    good = write_run(tmp_path, seed=0, train_episodes=20, eval_trials=0)
    cut = write_run(tmp_path, seed=1, train_episodes=20, eval_trials=0)
    bad = write_run(tmp_path, seed=2, train_episodes=20, eval_trials=2)
    f = cut / "mcap" / "train-00000.mcap"
    f.write_bytes(f.read_bytes()[: f.stat().st_size * 2 // 5])  # a crash part-way through
    (bad / "mcap" / "eval-00000.mcap").write_text("this is a text file, not a recording\n")
    ds = load([tmp_path], progress=False)
    # the broken eval file is an error naming it; its run's training data still loads
    assert len(ds.errors) == 1 and str(bad / "mcap" / "eval-00000.mcap") in ds.errors[0]
    assert "not an MCAP file" in ds.errors[0]
    # the truncated file: a warning naming it and what was recovered
    (w,) = [w for w in ds.warnings if "truncated" in w]
    assert str(f) in w and "recovered" in w
    n_cut = ds.episodes.filter(pl.col("run") == cut.name).height
    assert 0 < n_cut < 20, n_cut
    assert f"recovered {n_cut} episodes" in w
    # only whole episodes: every recovered episode has all its 5 steps
    st = ds.steps.filter(pl.col("run") == cut.name)
    assert st.height == 5 * n_cut
    assert ds.episodes.filter(pl.col("run") == good.name).height == 20
    assert ds.episodes.filter(pl.col("run") == bad.name).height == 20


def test_truncated_file_cached_and_reported_again(tmp_path):
    run = write_run(tmp_path, train_episodes=10, eval_trials=0)
    f = run / "mcap" / "train-00000.mcap"
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    _, w1 = read_mcap_file(f)
    fd, w2 = read_mcap_file(f)
    assert fd.from_cache and fd.truncated and w1 == w2 and "truncated" in w2[0]


# ----------------------------------------------------------------------------------------
# per-run statistics from the synthetic evaluation


def test_run_stats_hand_computed(runs):
    ds = load([runs], progress=False)
    per_run, _ = run_stats(ds)
    r = per_run.filter(pl.col("run") == "DynArmEnv2-sac-improved-s0").row(0, named=True)
    assert r["n_trials"] == 4
    # outcomes: success, collision, success, timeout
    assert r["success_pct"] == 50.0 and r["collision_pct"] == 25.0 and r["timeout_pct"] == 25.0
    # Wilson 2/4: centre 0.5, half width z·sqrt(1/16 + z²/64)/(1 + z²/4) = 0.349963
    assert r["success_ci_lo"] == pytest.approx(15.0037, abs=1e-3)
    assert r["success_ci_hi"] == pytest.approx(84.9963, abs=1e-3)
    # returns 5, 6, 7, 8: mean 6.5, population variance (2.25 + .25 + .25 + 2.25)/4 = 1.25
    assert r["return_mean"] == pytest.approx(6.5) and r["return_var"] == pytest.approx(1.25)
    # lengths 6..9: mean 7.5, variance 1.25; successful trials 6 and 8: mean 7
    assert r["steps_mean"] == pytest.approx(7.5) and r["steps_var"] == pytest.approx(1.25)
    assert r["steps_success_mean"] == pytest.approx(7.0) and r["steps_success_var"] == pytest.approx(1.0)
    # successful trials' returns 5 and 7 (success, collision, success, timeout): mean 6, variance 1
    assert r["return_success_mean"] == pytest.approx(6.0) and r["return_success_var"] == pytest.approx(1.0)
    # ee moves 0.01 m per step from FK(q0): path = 0.01 · length, mean (6+7+8+9)/4 · 0.01
    assert r["path_length_m"] == pytest.approx(0.075)
    # q = q0 + c t³ with c = 0.5: jerk = 6c = 3 rad/s³ on every joint, squared 9
    assert r["jerk_ms"] == pytest.approx(9.0, rel=1e-6)
    # d_obs minima per trial: 0.05, 0.07, 0.09, 0.11 -> smallest 0.05, mean 0.08
    assert r["clearance_min_m"] == pytest.approx(0.05)
    assert r["clearance_mean_min_m"] == pytest.approx(0.08)
    assert r["train_episodes"] == 40 and r["eval_task"] == "DynArmEnv2"


def test_aggregate_and_improvement_hand_computed():
    per_run = pl.DataFrame({
        "task": ["T"] * 7, "algo": ["sac"] * 7,
        "variant": ["improved"] * 4 + ["traditional"] * 3,
        "success_pct": [1.0, 2.0, 3.0, 10.0, 50.0, 65.0, 90.0],
        "steps_mean": [10.0, 20.0, 30.0, 40.0, 15.0, 25.0, 45.0],
    })
    agg = aggregate(per_run, reps=500, metrics=["success_pct"])
    r = agg.filter(pl.col("variant") == "improved").row(0, named=True)
    # mean of 1, 2, 3, 10 = 4; IQM = mean of 2, 3 = 2.5; CI inside the data's range
    assert r["n"] == 4 and r["mean"] == pytest.approx(4.0) and r["iqm"] == pytest.approx(2.5)
    assert 1.0 <= r["ci_lo"] < 4.0 < r["ci_hi"] <= 10.0
    poi = improvement(per_run, reps=200, metrics=["success_pct", "steps_mean"])
    # success (higher better): every improved value is below every traditional one: 0
    assert poi.filter(pl.col("metric") == "success_pct")["p_improvement"][0] == pytest.approx(0.0)
    # steps (lower better): improved [10,20,30,40] below traditional [15,25,45] in
    # 10<15,25,45 (3) + 20<25,45 (2) + 30<45 (1) + 40<45 (1) = 7 of 12 pairs
    assert poi.filter(pl.col("metric") == "steps_mean")["p_improvement"][0] == pytest.approx(7 / 12)


def test_table3_success_ci_iqm_and_seeds_are_the_aggregates():
    from dynarm.tools.tables import TABLE3_COLUMNS, TABLE3_SUCCESS_COLUMNS, table3_markdown, table3_paper_markdown
    from dynarm.tools.tables import table3_beside_paper as table3

    n = 5
    per_run = pl.DataFrame({
        "task": ["DynArmEnv2"] * n, "eval_task": ["DynArmEnv2"] * n, "algo": ["sac"] * n, "variant": ["improved"] * n,
        "seed": [4, 0, 3, 1, 2], "n_trials": [500] * n, "success_pct": [90.0, 10.0, 80.0, 20.0, 70.0],
        **{c: [1.0] * n for c, _, _ in TABLE3_COLUMNS + TABLE3_SUCCESS_COLUMNS if c != "success_pct"},
        "convergence_episode": [100.0] * n, "conv_window": [100] * n,
    })
    params = ConvergenceParams()
    agg = aggregate(per_run, reps=500, metrics=["success_pct"])
    r = table3(per_run, params, agg).row(0, named=True)
    a = agg.row(0, named=True)
    assert (r["success_ci_lo"], r["success_ci_hi"], r["success_iqm"]) == (a["ci_lo"], a["ci_hi"], a["iqm"])
    # IQM of 10, 20, 70, 80, 90 trims one value each end (scipy.stats.trim_mean, 25 %): mean of 20, 70, 80
    assert r["success_iqm"] == pytest.approx(170 / 3) and r["success_pct"] == pytest.approx(54.0)
    assert r["success_per_seed"] == "10.0 / 20.0 / 70.0 / 80.0 / 90.0"  # seed order 0..4
    md = table3_markdown(table3(per_run, params, agg), params)
    assert f"[{a['ci_lo']:.1f}, {a['ci_hi']:.1f}]" in md and "56.67" in md
    short = table3_paper_markdown(table3(per_run, params, agg))
    row = [c.strip() for c in next(ln for ln in short.splitlines() if "Improved SAC" in ln).split("|")[1:-1]]
    assert row[3:7] == [f"54.0 [{a['ci_lo']:.1f}, {a['ci_hi']:.1f}]", "56.7", "10.0 / 20.0 / 70.0 / 80.0 / 90.0", "86.65"]
    assert row[7] == "1.00 / 1.00 (11.70)" and row[-1] == "100 (6000)"
    # a row trained elsewhere is not the paper's setting
    assert "Improved SAC" not in table3_paper_markdown(table3(per_run.with_columns(task=pl.lit("DynArmEnv1")), params))
    # without the aggregate, or with one seed, no interval is claimed
    assert table3(per_run, params)["success_ci_lo"][0] is None
    one = per_run.head(1)
    assert "| –               |" in table3_markdown(table3(one, params, aggregate(one, reps=50)), params)


# ----------------------------------------------------------------------------------------
# the analysis command: tables and figures


def test_analyze_writes_tables_and_figures(runs, tmp_path, capsys):
    out = tmp_path / "results"
    rc = analyze.main([str(runs), "--out", str(out), "--reps", "200", "-q"])
    assert rc == 0
    for name in ("table3", "runs", "aggregate", "improvement"):
        assert (out / f"{name}.md").stat().st_size > 0 and (out / f"{name}.csv").stat().st_size > 0
    t3 = (out / "table3.md").read_text()
    assert "86.65" in t3 and "75.25" in t3  # the paper's numbers beside ours
    assert "Convergence episode:" in t3 and "moving average over 100 episodes" in t3
    assert "Convergence episode:" in (out / "aggregate.md").read_text()
    csv = pl.read_csv(out / "table3.csv")
    imp = csv.filter(pl.col("variant") == "improved").row(0, named=True)
    assert imp["success_pct"] == 50.0 and imp["paper_success_pct"] == 86.65 and imp["n_seeds"] == 2
    assert imp["return_var"] == pytest.approx(1.25) and imp["paper_return_var"] == pytest.approx(4.1266)
    import matplotlib.image

    for fig in ("fig7_returns_DynArmEnv2", "success_rate_DynArmEnv2", "rate_beta_DynArmEnv2",
                "fig9_paths_DynArmEnv2_scenario0"):
        img = matplotlib.image.imread(out / f"{fig}.png")
        assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 300
        assert img[..., :3].std() > 0.01  # not a blank canvas


def test_scene_task_config_of_each_split_and_its_fallbacks():
    """The task config a split was recorded in: training the run's own task; evaluation the file's
    eval_task_config, else the run's eval.task_config, else (a run from before it) the evaluation
    task's YAML as it is now, else the run's own task."""
    from dynarm.config import load_task_config
    from dynarm.scene_msgs import scene_task_config

    env1, env2 = load_task_config("DynArmEnv1"), load_task_config("DynArmEnv2")
    recorded = {**env2, "obstacles": {**env2["obstacles"], "radius": 0.5}}  # unlike any YAML
    in_file = {**env2, "obstacles": {**env2["obstacles"], "radius": 0.25}}
    run = {"task": env1, "eval": {"task": "DynArmEnv2", "task_config": recorded}}
    assert scene_task_config(run, "train") is env1
    assert scene_task_config(run, "eval") is recorded
    assert scene_task_config({**run, "eval_task_config": in_file}, "eval") is in_file  # an eval file's own
    assert scene_task_config({**run, "eval_task_config": in_file}, "train") is env1
    old = {"task": env1, "eval": {"task": "DynArmEnv2"}}  # before eval.task_config was recorded
    assert scene_task_config(old, "eval") == env2 and scene_task_config(old, "train") is env1
    assert scene_task_config({"task": env1, "eval": {"task": "DynArmEnv1"}}, "eval") is env1  # its own task
    assert scene_task_config({"task": env1, "eval": {"task": "DynArmEnv9"}}, "eval") is env1  # no such task now
    assert scene_task_config({"task": env1}, "eval") is env1
    assert scene_task_config({}, "eval") == {} == scene_task_config({"task": "DynArmEnv1"}, "train")


def test_analyze_no_runs_one_line_error(tmp_path, capsys):
    rc = analyze.main([str(tmp_path / "empty"), "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("error:")  # bad input


def test_analyze_goes_on_past_bad_files(tmp_path, capsys):
    write_run(tmp_path, seed=0, train_episodes=10, eval_specs=EVAL_SPECS)
    bad = write_run(tmp_path, seed=1, train_episodes=10, eval_specs=EVAL_SPECS)
    (bad / "mcap" / "train-00000.mcap").write_bytes(b"\x89MCAP0\r\n garbage")
    rc = analyze.main([str(tmp_path), "--out", str(tmp_path / "r"), "--reps", "50", "-q"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    assert str(bad / "mcap" / "train-00000.mcap") in err
    runs_csv = pl.read_csv(tmp_path / "r" / "runs.csv")
    assert runs_csv.height == 2 and runs_csv["n_trials"].to_list() == [4, 4]


# ----------------------------------------------------------------------------------------
# docs/data.md


def test_data_doc_lists_every_field():
    text = datadoc.DOC.read_text()
    for title, fields in (("dynarm.Step", STEP_FIELDS), ("dynarm.Episode", EPISODE_FIELDS),
                          ("dynarm.TrainMetrics", METRICS_FIELDS)):
        section = text.split(f"## {title}", 1)[1].split("\n## ", 1)[0]
        for name, (_, _, unit, _) in fields.items():
            (row,) = [ln for ln in section.splitlines() if ln.startswith(f"| `{name}` |")]
            assert (f"| {unit} |" if unit else "| – |") in row, row
    for topic in ("/train/step", "/train/episode", "/train/metrics", "/eval/step", "/eval/episode"):
        assert f"`{topic}`" in text
    assert datadoc.main(["--check"]) == 0  # and it is what the generator writes now
