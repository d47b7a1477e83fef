"""Exported runs (tools.export) analysed without their MCAP: the statistics, curves and path
figure of an export equal those of its dataset; old and damaged exports are reported, not fatal.
Runs are small synthetic datasets (tests/synthetic.py) with a stand-in trained agent.
"""

from __future__ import annotations

import math
import shutil
import sys
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import torch
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
import synthetic
from synthetic import EpisodeSpec, write_run

from dynarm.recording import RunRecorder
from dynarm.tools import analyze, export
from dynarm.tools.figures import path_figures
from dynarm.scene_msgs import scene_task_config
from dynarm.tools.load import load
from dynarm.tools.runs import RUN_COLUMNS, find_runs
from dynarm.tools.stats import run_stats

torch.set_num_threads(1)

DT = 0.05
TABLES = {"train": ["episodes", "metrics"], "eval": ["episodes", "steps"]}
# train_episodes.csv / train_metrics.csv keep 5 decimals (as before eval_trials.csv existed):
# a value read back is within 5e-6 of the recorded one, and so are means of such values.
TRAIN_TOL = 5e-6
TRAINING_FLOATS = ("final_return", "conv_band")  # run_stats columns computed from training returns
PATH_TOL = 0.5 * 10 ** -export.PATH_DECIMALS


def _eval_specs(seed: int) -> list[EpisodeSpec]:
    """Twelve trials with irregular floats: more scenarios than eval_paths.csv keeps, one too
    short for a jerk (NaN) and one without distances (clearance NaN)."""
    rng = np.random.default_rng(seed)
    specs = []
    for s in range(12):
        n = 2 if s == 4 else int(rng.integers(5, 12))
        d_obs = [math.nan] * n if s == 7 else list(rng.uniform(0.02, 0.4, n))
        specs.append(EpisodeSpec(length=n, ret=float(rng.normal(5, 3)), success=s % 3 == 0, collision=s % 3 == 1,
                                 scenario=s, jerk=list(rng.uniform(-2, 2, 6)), d_obs=d_obs,
                                 q0=synthetic.Q0 + rng.uniform(-0.2, 0.2, 6)))
    return specs


def _dataset(root: Path, variant: str, seed: int) -> Path:
    run = write_run(root, variant=variant, seed=seed, train_episodes=40, rotate_every=15, dt=DT,
                    train_returns=synthetic.learning_curve(40, seed=seed, noise=0.7), eval_specs=_eval_specs(seed))
    # Scenarios 0-2 evaluated again, in a later file: its trials are the ones that count.
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    with RunRecorder(run / "mcap", "eval", cfg, start_index=1, scene=False) as rec:
        for s in range(3):
            spec = EpisodeSpec(length=6 + s, ret=1.5 + s / 3, success=s == 1, scenario=s, jerk=0.3 * (s + 1))
            rec.write_episode(*synthetic.episode(s, spec, DT))
    (run / "checkpoints").mkdir()
    torch.save({"actor": {"w": torch.arange(4.0)}}, run / "checkpoints" / "final_agent.pt")  # a trained agent
    synthetic.finish_eval(run, trials=len(_eval_specs(seed)))
    return run


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> tuple[Path, Path]:
    """(datasets root, exports root) of an improved and a traditional run."""
    root = tmp_path_factory.mktemp("export")
    data, exported = root / "datasets", root / "results" / "group"
    for variant in ("improved", "traditional"):
        assert export.main([str(_dataset(data, variant, 0)), "--out", str(exported), "--commit", "abc1234"]) == 0
    return data, exported


def _load(*paths):
    return load([str(p) for p in paths], tables=TABLES, progress=False)


def _assert_frames_close(a: pl.DataFrame, b: pl.DataFrame, tol: float):
    assert a.columns == b.columns and a.height == b.height
    for c in a.columns:
        if a[c].dtype.is_float():
            x, y = a[c].to_numpy(), b[c].to_numpy()
            assert np.array_equal(np.isnan(x), np.isnan(y)), c
            np.testing.assert_allclose(y, x, rtol=0, atol=tol, equal_nan=True, err_msg=c)
        else:
            assert a[c].to_list() == b[c].to_list(), c


def test_export_writes_trials_and_paths(runs):
    _, exported = runs
    dest = exported / "DynArmEnv2-sac-improved-s0"
    trials = pl.read_csv(dest / "eval_trials.csv")
    assert trials.columns == list(export.TRIAL_COLUMNS) and trials.height == 12
    assert trials["scenario"].to_list() == list(range(12))
    assert trials["file_index"].to_list() == [1, 1, 1] + [0] * 9  # the latest file's trials
    paths = pl.read_csv(dest / "eval_paths.csv")
    assert sorted(paths["scenario"].unique().to_list()) == list(range(export.PATH_SCENARIOS))
    assert {"q_0", "q_5", "ee_pos_2", "obstacle_pos_0_0", "obstacle_pos_1_2", "target_pos_0"} <= set(paths.columns)
    assert "q_next_0" not in paths.columns and "d_obs" not in paths.columns  # only what the figure draws
    found, errors = find_runs([exported.parent])
    assert not errors and sorted(p.name for p in found) == ["DynArmEnv2-sac-improved-s0",
                                                              "DynArmEnv2-sac-traditional-s0"]


def test_statistics_of_an_export_equal_those_of_its_dataset(runs):
    data, exported = runs
    a, b = _load(data), _load(exported)
    assert not a.errors and not b.errors and not b.warnings
    assert all(i.exported for i in b.infos.values()) and not any(i.exported for i in a.infos.values())
    # the same frames, columns and dtypes (the export's eval episodes carry three more)
    for t in ("episodes", "metrics", "steps"):
        fa, fb = getattr(a, t), getattr(b, t)
        assert {c: fa.schema[c] for c in fa.columns} == {c: fb.schema[c] for c in fa.columns}, t
        assert fb.columns[:len(RUN_COLUMNS)] == list(RUN_COLUMNS)
    sa, notes = run_stats(a)
    sb, notes_b = run_stats(b)
    assert notes and not notes_b  # the dataset's evaluation was recorded twice; the export holds one
    assert sa.columns == sb.columns and sa.height == sb.height == 2 and sa["n_trials"].to_list() == [12, 12]
    for c in sa.columns:
        if sa[c].dtype.is_float():
            tol = TRAIN_TOL if c in TRAINING_FLOATS else 1e-9
            np.testing.assert_allclose(sb[c].to_numpy(), sa[c].to_numpy(), rtol=tol, atol=tol, err_msg=c)
        else:
            assert sa[c].to_list() == sb[c].to_list(), c
    assert sa["jerk_ms"].is_not_null().all() and sa["clearance_min_m"].is_not_null().all()


def test_training_curves_of_an_export_equal_those_of_its_dataset(runs):
    data, exported = runs
    a, b = _load(data), _load(exported)
    key = ["run", "episode"]
    ta = a.episodes.filter(pl.col("split") == "train").sort(key).select(export.EPISODE_COLUMNS)
    tb = b.episodes.filter(pl.col("split") == "train").sort(key).select(export.EPISODE_COLUMNS)
    _assert_frames_close(ta, tb, TRAIN_TOL)
    cols = [c for c in a.metrics.columns if c not in RUN_COLUMNS]
    _assert_frames_close(a.metrics.sort(key).select(cols), b.metrics.sort(key).select(cols), TRAIN_TOL)


def test_path_figure_from_an_export(runs, tmp_path):
    import matplotlib.image

    data, exported = runs
    a, b = _load(data), _load(exported)
    # the export's steps are the dataset's latest-file steps of scenarios 0-9, to its decimals
    keep = a.episodes.filter(pl.col("split") == "eval").sort("file_index").unique(["run", "scenario"], keep="last")
    sa = a.steps.join(keep.select("run", "file_index", "env", "episode"), on=["run", "file_index", "env", "episode"],
                      how="semi").filter(pl.col("scenario") < export.PATH_SCENARIOS)
    key = ["run", "scenario", "step"]
    cols = [*key, "file_index", "env", "episode", "q", "ee_pos", "obstacle_pos", "target_pos"]
    fa, fb = sa.sort(key).select(cols), b.steps.sort(key).select(cols)
    assert fa.select(key).equals(fb.select(key))
    for c in ("q", "ee_pos", "obstacle_pos", "target_pos"):
        np.testing.assert_allclose(fb[c].to_numpy(), fa[c].to_numpy(), rtol=0, atol=PATH_TOL, err_msg=c)
    radius = {n: scene_task_config(i.config, "eval")["obstacles"]["radius"] for n, i in b.infos.items()}
    ev = b.episodes.filter(pl.col("split") == "eval")
    written = path_figures(b.steps.filter(pl.col("split") == "eval"), ev, tmp_path, None, radius)
    assert [p.name for p in written] == ["fig9_paths_DynArmEnv2_scenario0.png"]
    img = matplotlib.image.imread(written[0])
    assert img.shape[0] > 200 and img[..., :3].std() > 0.01


def test_an_export_without_eval_trials_gives_training_statistics_and_a_warning(runs, tmp_path):
    data, exported = runs
    old = tmp_path / "old" / "DynArmEnv2-sac-improved-s0"
    shutil.copytree(exported / old.name, old)
    (old / "eval_trials.csv").unlink()
    (old / "eval_paths.csv").unlink()
    ds = _load(old)
    assert not ds.errors and len(ds.warnings) == 1
    w = ds.warnings[0]
    assert str(old / "eval_trials.csv") in w and "python -m dynarm.tools.export" in w and "--force" in w
    assert ds.steps.height == 0 and ds.episodes.filter(pl.col("split") == "eval").height == 0
    stats, _ = run_stats(ds)
    s = stats.row(0, named=True)
    full, _ = run_stats(_load(data / old.name))
    assert s["n_trials"] == 0 and s["success_pct"] is None and s["train_episodes"] == 40
    assert s["convergence_episode"] == full["convergence_episode"][0]
    assert s["final_return"] == pytest.approx(full["final_return"][0], abs=TRAIN_TOL)


@pytest.mark.parametrize("damage", ["cut mid-line", "bad value"])
def test_a_damaged_eval_trials_csv_is_an_error_naming_it(runs, tmp_path, damage):
    _, exported = runs
    root = tmp_path / "exports"
    shutil.copytree(exported, root)
    bad = root / "DynArmEnv2-sac-improved-s0" / "eval_trials.csv"
    text = bad.read_text()
    if damage == "cut mid-line":
        bad.write_text(text[: len(text) // 2 + 7])
    else:
        bad.write_text(text.replace(",false,", ",maybe,", 1))
    ds = _load(root)
    assert len(ds.errors) == 1 and str(bad) in ds.errors[0] and "\n" not in ds.errors[0]
    stats, _ = run_stats(ds)
    by_run = {r["run"]: r for r in stats.iter_rows(named=True)}
    assert by_run["DynArmEnv2-sac-traditional-s0"]["n_trials"] == 12  # the other run loads
    assert by_run["DynArmEnv2-sac-improved-s0"]["n_trials"] == 0  # its training still does
    assert by_run["DynArmEnv2-sac-improved-s0"]["train_episodes"] == 40


def test_analyze_a_directory_of_exports(runs, tmp_path, capsys):
    data, exported = runs
    rc = analyze.main([str(exported.parent), "--out", str(tmp_path / "exp"), "--reps", "200", "-q"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "no MCAP" not in err
    for name in ("table3.md", "table3.csv", "table3_paper.md", "runs.csv", "aggregate.csv", "improvement.csv", "load_report.txt",
                 "fig7_returns_DynArmEnv2.png", "success_rate_DynArmEnv2.png", "rate_beta_DynArmEnv2.png",
                 "fig9_paths_DynArmEnv2_scenario0.png"):
        assert (tmp_path / "exp" / name).is_file(), name
    assert analyze.main([str(data), "--out", str(tmp_path / "ds"), "--reps", "200", "-q"]) == 0
    # and a mix: one dataset, one export
    mixed = [str(data / "DynArmEnv2-sac-improved-s0"), str(exported / "DynArmEnv2-sac-traditional-s0")]
    assert analyze.main([*mixed, "--out", str(tmp_path / "mix"), "--reps", "200", "-q"]) == 0
    assert (tmp_path / "mix" / "fig9_paths_DynArmEnv2_scenario0.png").is_file()
    a, b, m = (pl.read_csv(tmp_path / d / "runs.csv") for d in ("ds", "exp", "mix"))
    _assert_frames_close(a, b, 1e-5)  # runs.csv: six decimals
    _assert_frames_close(a, m, 1e-5)


def test_a_re_export_keeps_the_suite_results(runs, tmp_path):
    data, _ = runs
    out = tmp_path / "group"
    run = data / "DynArmEnv2-sac-improved-s0"
    assert export.main([str(run), "--out", str(out), "--commit", "abc1234"]) == 0
    (out / run.name / "suite").mkdir()
    (out / run.name / "suite" / "paper.json").write_text('{"set": "paper"}')
    assert export.main([str(run), "--out", str(out), "--commit", "abc1234"]) == 2  # refused without --force
    assert export.main([str(run), "--out", str(out), "--commit", "abc1234", "--force"]) == 0
    assert (out / run.name / "suite" / "paper.json").read_text() == '{"set": "paper"}'
    assert (out / run.name / "eval_trials.csv").is_file()


def test_export_takes_the_commit_a_run_recorded_and_skips_what_is_done(runs, tmp_path, capsys):
    data, _ = runs
    src = data / "DynArmEnv2-sac-traditional-s0"
    run = tmp_path / "data" / src.name
    shutil.copytree(src, run)
    out = tmp_path / "group"
    assert export.main([str(run), "--out", str(out)]) == 2  # no commit.txt: asks for --commit
    assert "pass --commit" in capsys.readouterr().err and not (out / run.name).exists()
    (run / "commit.txt").write_text("0123abc-dirty\n")
    assert export.main([str(run), "--out", str(out)]) == 2  # started on uncommitted changes: asks too
    (run / "commit.txt").write_text("0123abcdef\n")
    (run / "resumed.txt").write_text("episode 4000: 4567abcdef\n")  # resumed on another commit: shipped too
    assert export.main([str(run), "--out", str(out)]) == 0
    assert (out / run.name / "commit.txt").read_text() == "0123abcdef\n"
    assert (out / run.name / "resumed.txt").read_text() == "episode 4000: 4567abcdef\n"
    unfinished = tmp_path / "data" / "DynArmEnv2-sac-improved-s9"
    unfinished.mkdir()
    assert export.main([str(run), str(unfinished), "--out", str(out), "--skip-existing"]) == 0
    said = capsys.readouterr().out
    assert "exported already" in said and "not finished" in said


def test_export_refuses_a_run_whose_evaluation_was_cut_short(runs, tmp_path, capsys):
    """Eval MCAP without eval/results.json: the trials recorded before an interrupt are no result to ship."""
    data, _ = runs
    run = tmp_path / "data" / "DynArmEnv2-sac-improved-s0"
    shutil.copytree(data / run.name, run)
    (run / "eval" / "results.json").unlink()
    files = lambda: {p: p.read_bytes() for p in run.rglob("*") if p.is_file()}  # noqa: E731
    before, out = files(), tmp_path / "group"
    assert export.main([str(run), "--out", str(out), "--commit", "abc1234"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "did not finish" in lines[0] and f"python -m dynarm.evaluate {run} --force" in lines[0]
    assert files() == before and not out.exists()
