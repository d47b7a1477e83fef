"""Hand values for the statistics module's data-frame functions (per-run rows, aggregates, the
probability of improvement) on small in-memory frames: no recorded dataset, no simulator."""

from __future__ import annotations

import math
import warnings
import zlib
from types import SimpleNamespace

import numpy as np
import polars as pl
from polars.testing import assert_frame_equal
import pytest
import torch

from dynarm.arm import ee_position, forward_kinematics
from dynarm.tools import stats

EPISODE_SCHEMA = {"run": pl.String, "split": pl.String, "scenario": pl.Int64, "file_index": pl.Int64, "env": pl.Int64,
                  "episode": pl.Int64, "success": pl.Boolean, "collision": pl.Boolean, "timeout": pl.Boolean,
                  "return": pl.Float64, "length": pl.Int64, "wall_time": pl.Float64, "path_length": pl.Float64,
                  "jerk_ms": pl.Float64, "clearance": pl.Float64}
STEP_SCHEMA = {"run": pl.String, "split": pl.String, "file_index": pl.Int64, "env": pl.Int64, "episode": pl.Int64,
               "step": pl.Int64, "q": pl.Array(pl.Float64, 6), "q_next": pl.Array(pl.Float64, 6),
               "ee_pos": pl.Array(pl.Float64, 3), "d_obs": pl.Float64}
NAN = float("nan")


def _rng(seed, *key) -> np.random.Generator:
    # the documented key of a (group, metric) generator: the seed and the CRC-32 of the key joined by "|"
    return np.random.default_rng([seed, zlib.crc32("|".join(map(str, key)).encode())])


def _same(a, b) -> bool:
    """Equal values, NaN equal to NaN (and to nothing else)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return type(a) is type(b) and a == b if isinstance(a, (bool, str)) or a is None or b is None else a == pytest.approx(b)


def _rows_equal(got: pl.DataFrame, want: list[dict]) -> None:
    rows = got.rows(named=True)
    assert len(rows) == len(want), rows
    for r, w in zip(rows, want):
        assert list(r) == list(w) and all(_same(r[k], w[k]) for k in w), (r, w)


def _fk(q) -> np.ndarray:
    return ee_position(forward_kinematics(torch.tensor([q], dtype=torch.float64))).numpy()[0]


def _steps(run, split, file_index, env, episode, xs, ee_rel, d_obs) -> list[dict]:
    """One episode's step rows: joint positions x_0..x_T (q[k] = x_k, q_next[k] = x_{k+1}), the
    end effector at FK(x_0) + the running sum of ``ee_rel`` (so the path is the sum of their lengths)."""
    p = _fk(xs[0])
    rows = []
    for k, (d, o) in enumerate(zip(ee_rel, d_obs)):
        p = p + np.asarray(d, float)
        rows.append({"run": run, "split": split, "file_index": file_index, "env": env, "episode": episode, "step": k,
                     "q": list(map(float, xs[k])), "q_next": list(map(float, xs[k + 1])), "ee_pos": p.tolist(),
                     "d_obs": o})
    return rows


def _joints(j0, rest=(0.2, 0.3, 0.1, 0.0, 0.0)) -> list[list[float]]:
    return [[v, *rest] for v in j0]


# ------------------------------------------------------------------ small pieces


def test_with_setting_adds_a_null_string_column_only_where_there_is_none():
    bare = pl.DataFrame({"task": ["T", "S"]})
    got = stats.with_setting(bare)
    assert got.schema == {"task": pl.String, "setting": pl.String} and got["setting"].to_list() == [None, None]
    has = pl.DataFrame({"task": ["T"], "setting": ["paper"]})
    assert stats.with_setting(has)["setting"].to_list() == ["paper"]


def test_rng_for_is_seeded_by_the_seed_and_the_joined_key():
    draw = stats._rng_for(3, "T", None, "sac", "m").random(4)
    # the key: the parts' str() joined by "|"
    want = np.random.default_rng([3, zlib.crc32(b"T|None|sac|m")]).random(4)
    assert draw.tolist() == want.tolist()
    assert stats._rng_for(4, "T", None, "sac", "m").random() != want[0]


def test_describe_states_the_convergence_rule_and_a_shrunk_window():
    p = stats.ConvergenceParams(window=100, band=0.1, min_windows=5)
    text = ("Convergence episode: training returns smoothed by a trailing moving average over 100 episodes; "
            "final level = the smoothed curve's last value (mean return of the last window); "
            "band = ±0.1 × (max − min of the smoothed curve); the convergence episode is "
            "the first episode from which the smoothed curve stays inside final level ± band until the "
            "end of training. Not converged (blank) if the curve settles only inside the last window "
            "(that episode later than the start of the last window). "
            "Runs shorter than 5 windows use window = episodes // 5.")
    assert p.describe() == text and p.describe(100) == text
    assert p.describe(20) == text.replace("100 episodes;", "100 episodes (shrunk to 20 for short runs);")
    assert stats.ConvergenceParams(band=0.25).describe().count("±0.25 ×") == 1


# ------------------------------------------------------------------ per-episode metrics


def test_episode_metrics_hand_values():
    steps = pl.DataFrame(
        # an episode of 4 steps (jerk at 2 points), given out of order; one of 2 steps (no jerk)
        _steps("a", "eval", 1, 0, 0, _joints([0, 0, 0, 1, 3]), [(0.3, 0, 0), (0, 0.4, 0), (0, 0, 0), (0, 0, 1.2)],
               [0.5, NAN, 0.2, 0.3])[::-1]
        + _steps("a", "eval", 1, 1, 0, _joints([0.5, 0.1, 0.2], (-0.3, 0.2, 0.0, 0.1, 0.0)), [(0, 0, 0.5), (0.1, 0, 0)],
                 [NAN, 0.4])
        # run b (no dt: 0.05 s), 3 steps: the shortest with a jerk; no finite clearance
        + _steps("b", "eval", 0, 0, 2, _joints([0, 0, 0, 1e-3]), [(0, 0.2, 0)] * 3, [NAN] * 3),
        schema=STEP_SCHEMA)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no mean of an empty jerk, no minimum of no finite clearance
        em = stats.episode_metrics(steps, {"a": 0.1, "b": None})
    assert em.columns == [*stats.EPISODE_KEYS, "path_length", "jerk_ms", "clearance"]
    assert em.select(stats.EPISODE_KEYS).rows() == [("a", "eval", 1, 0, 0), ("a", "eval", 1, 1, 0), ("b", "eval", 0, 0, 2)]
    assert em["path_length"].to_list() == pytest.approx([1.9, 0.6, 0.6])
    # third differences of joint 0: 1, 0 at dt 0.1 -> (1e3)² / (2 points * 6 joints); b: 1e-3 / 0.05³ = 8
    jerk = em["jerk_ms"].to_list()
    assert jerk[0] == pytest.approx(1e6 / 12) and math.isnan(jerk[1]) and jerk[2] == pytest.approx(64 / 6)
    clearance = em["clearance"].to_list()
    assert clearance[:2] == [0.2, 0.4] and math.isnan(clearance[2])


def test_episode_metrics_of_no_steps_is_an_empty_frame_with_the_keys_types():
    empty = pl.DataFrame(schema=STEP_SCHEMA)
    em = stats.episode_metrics(empty, {})
    assert em.height == 0
    assert em.schema == {"run": pl.String, "split": pl.String, "file_index": pl.Int64, "env": pl.Int64,
                         "episode": pl.Int64, "path_length": pl.Float64, "jerk_ms": pl.Float64, "clearance": pl.Float64}
    bare = stats.episode_metrics(pl.DataFrame(schema={"run": pl.String}), {})
    assert bare.schema == {"run": pl.String, "split": pl.Int64, "file_index": pl.Int64, "env": pl.Int64,
                           "episode": pl.Int64, "path_length": pl.Float64, "jerk_ms": pl.Float64,
                           "clearance": pl.Float64}


def _episode(run, split, scenario, file_index, env, episode, outcome, ret, length, wall_time=None, metrics=(None,) * 3):
    return {"run": run, "split": split, "scenario": scenario, "file_index": file_index, "env": env, "episode": episode,
            "success": outcome == "success", "collision": outcome == "collision", "timeout": outcome == "timeout",
            "return": ret, "length": length, "wall_time": wall_time,
            **dict(zip(("path_length", "jerk_ms", "clearance"), metrics))}


def test_eval_episodes_keeps_the_latest_file_of_a_scenario_with_one_note_per_run():
    eps = pl.DataFrame([
        _episode("z", "eval", 0, 1, 0, 0, "success", 1.0, 1),
        _episode("z", "eval", 0, 0, 0, 0, "timeout", 2.0, 2),
        _episode("z", "eval", 1, 0, 0, 1, "timeout", 3.0, 3),
        _episode("z", "eval", 1, 2, 0, 1, "collision", 4.0, 4),
        _episode("y", "eval", 5, 3, 0, 0, "success", 5.0, 5),
        _episode("y", "eval", 5, 1, 0, 0, "success", 6.0, 6),
        _episode("x", "eval", 0, 0, 0, 0, "success", 7.0, 7),
        _episode("x", "train", 0, 0, 0, 0, "success", 8.0, 8),
    ], schema=EPISODE_SCHEMA)
    ev, notes = stats.eval_episodes(eps)
    assert notes == [f"{r}: evaluation scenarios recorded more than once; using the latest file's trials" for r in "yz"]
    assert sorted(ev.select("run", "scenario", "file_index", "return").rows()) == [
        ("x", 0, 0, 7.0), ("y", 5, 3, 5.0), ("z", 0, 1, 1.0), ("z", 1, 2, 4.0)]
    once, none = stats.eval_episodes(eps.filter(pl.col("run") == "x"))
    assert none == [] and once.select("split", "return").rows() == [("eval", 7.0)]
    empty, none = stats.eval_episodes(eps.filter(pl.col("split") == "test"))
    assert empty.height == 0 and none == []


def test_training_curve_is_the_runs_train_split_by_episode():
    eps = pl.DataFrame([
        _episode("a", "train", None, 0, 0, 2, "success", 2.0, 1),
        _episode("a", "eval", 0, 0, 0, 1, "success", 9.0, 1),
        _episode("b", "train", None, 0, 0, 1, "success", 8.0, 1),
        _episode("a", "train", None, 0, 0, 0, "success", 0.0, 1),
        _episode("a", "train", None, 0, 0, 1, "success", 1.0, 1),
    ], schema=EPISODE_SCHEMA)
    assert stats.training_curve(eps, "a").select("episode", "return").rows() == [(0, 0.0), (1, 1.0), (2, 2.0)]


# ------------------------------------------------------------------ per-run rows


def _info(task, seed, dt, setting="paper"):
    return SimpleNamespace(task=task, setting=setting, algo="sac", variant="improved", seed=seed, eval_task="E" + task,
                           dt=dt)


def _dataset() -> SimpleNamespace:
    """Run a: a dataset's run (metrics from its steps), scenario 0 evaluated twice (file 1 wins), 10 training
    episodes; run b: an exported run (its trials carry their metrics), 5 training episodes without a clock;
    run c: nothing recorded."""
    returns_a = [0, 0, 0, 0, 10, 10, 10, 10, 10, 10]  # smoothed (window 2): 0 0 0 0 5 10 ... -> converged at 5
    success_a = [False] * 7 + [True, False, True]
    train_a = [_episode("a", "train", None, 0, 0, k, "success" if success_a[k] else "timeout", float(returns_a[k]),
                        k + 1, 360.0 * k) for k in (3, 9, 0, 5, 1, 8, 2, 7, 4, 6)]
    eps = [
        _episode("a", "eval", 0, 1, 0, 0, "success", 3.0, 4),
        _episode("a", "eval", 0, 0, 0, 0, "timeout", 50.0, 40),  # the earlier file's trial: not used
        _episode("a", "eval", 1, 1, 1, 0, "collision", -1.0, 2),
        *train_a,
        _episode("b", "eval", 0, 0, 0, 0, "success", 2.0, 5, metrics=(2.0, NAN, 0.1)),
        _episode("b", "eval", 1, 0, 0, 1, "success", 4.0, 7),  # no steps recorded
        _episode("b", "eval", 2, 0, 0, 2, "timeout", 0.0, 9, metrics=(1.0, 4.0, NAN)),
        _episode("b", "eval", 3, 0, 0, 3, "collision", -2.0, 3, metrics=(3.0, 2.0, 0.3)),
        *[_episode("b", "train", None, 0, 0, 10 + k, "success", float(k + 1), 2) for k in range(5)],
    ]
    steps = (
        _steps("a", "eval", 1, 0, 0, _joints([0, 0, 0, 1, 3]), [(0.3, 0, 0), (0, 0.4, 0), (0, 0, 0), (0, 0, 1.2)],
               [0.5, NAN, 0.2, 0.3])
        + _steps("a", "eval", 1, 1, 0, _joints([0.5, 0.1, 0.2], (-0.3, 0.2, 0.0, 0.1, 0.0)), [(0, 0, 0.5), (0.1, 0, 0)],
                 [NAN, 0.4])
        # the earlier file's trial, a training episode and the exported run's few steps: none counted
        + _steps("a", "eval", 0, 0, 0, _joints([0, 1, 0]), [(9, 0, 0), (0, 9, 0)], [0.01, 0.01])
        + _steps("a", "train", 1, 0, 0, _joints([0, 1, 0]), [(9, 0, 0), (0, 9, 0)], [0.01, 0.01])
        + _steps("b", "eval", 0, 0, 0, _joints([0, 1, 0]), [(9, 0, 0), (0, 9, 0)], [0.01, 0.01])
    )
    infos = {"a": _info("T", 1, 0.1), "b": _info("T", 0, 0.05), "c": _info("T", None, None)}
    return SimpleNamespace(episodes=pl.DataFrame(eps, schema=EPISODE_SCHEMA), steps=pl.DataFrame(steps, schema=STEP_SCHEMA),
                           infos=infos)


WILSON_1_OF_2 = (9.453120573423075, 90.54687942657694)  # Wilson 95 %, by hand: (p + z²/2n ± z√(p(1-p)/n + z²/4n²)) / (1 + z²/n)
WILSON_2_OF_4 = (15.003898915214947, 84.99610108478505)
RUN_COLUMNS = ["run", "task", "setting", "algo", "variant", "seed", "eval_task", "n_trials", "success_pct", "success_ci_lo",
               "success_ci_hi", "return_mean", "return_var", "steps_mean", "steps_var", "return_success_mean",
               "return_success_var", "steps_success_mean", "steps_success_var", "collision_pct", "timeout_pct",
               "path_length_m", "jerk_ms", "clearance_min_m", "clearance_mean_min_m", "train_episodes",
               "convergence_episode", "final_return", "conv_window", "conv_band_frac", "conv_band",
               "train_success_pct_final", "train_env_steps", "train_hours"]


def _row(**values) -> dict:
    return {c: values.get(c) for c in RUN_COLUMNS}


def test_run_stats_hand_values():
    # (a band other than the default's 0.1: the parameters are the ones passed)
    df, notes = stats.run_stats(_dataset(), stats.ConvergenceParams(window=2, band=0.2, min_windows=5))
    assert notes == ["a: evaluation scenarios recorded more than once; using the latest file's trials"]
    assert df.columns == RUN_COLUMNS
    assert df.schema["seed"] == pl.Int64 and df.schema["convergence_episode"] == pl.Int64
    assert df.schema["train_hours"] == pl.Float64 and df.schema["setting"] == pl.String
    common = {"task": "T", "setting": "paper", "algo": "sac", "variant": "improved", "eval_task": "ET"}
    _rows_equal(df, [
        # b: 4 trials, returns 2 4 0 -2, lengths 5 7 9 3; the carried metrics of the 3 trials that have them
        _row(run="b", seed=0, n_trials=4, success_pct=50.0, success_ci_lo=WILSON_2_OF_4[0],
             success_ci_hi=WILSON_2_OF_4[1], return_mean=1.0, return_var=5.0, steps_mean=6.0, steps_var=5.0,
             return_success_mean=3.0, return_success_var=1.0, steps_success_mean=6.0, steps_success_var=1.0,
             collision_pct=25.0, timeout_pct=25.0, path_length_m=2.0, jerk_ms=3.0, clearance_min_m=0.1,
             clearance_mean_min_m=0.2,
             # training: window 1 (5 episodes // 5), returns 1..5, band 0.2 * 4: inside from the last one
             train_episodes=5, convergence_episode=14, final_return=5.0, conv_window=1, conv_band_frac=0.2,
             conv_band=0.8, train_success_pct_final=100.0, train_env_steps=10, train_hours=None, **common),
        # a: the kept trials (return 3, length 4, success; -1, 2, collision); paths 1.9 and 0.6
        _row(run="a", seed=1, n_trials=2, success_pct=50.0, success_ci_lo=WILSON_1_OF_2[0],
             success_ci_hi=WILSON_1_OF_2[1], return_mean=1.0, return_var=4.0, steps_mean=3.0, steps_var=1.0,
             return_success_mean=3.0, return_success_var=0.0, steps_success_mean=4.0, steps_success_var=0.0,
             collision_pct=50.0, timeout_pct=0.0, path_length_m=1.25, jerk_ms=1e6 / 12, clearance_min_m=0.2,
             clearance_mean_min_m=0.3,
             # converged at episode 5 at level 10, band 0.2 * 10; the last window's successes 1 of 2; 1 + ... + 10 steps;
             # the clock's last reading 3240 s
             train_episodes=10, convergence_episode=5, final_return=10.0, conv_window=2, conv_band_frac=0.2,
             conv_band=2.0, train_success_pct_final=50.0, train_env_steps=55, train_hours=0.9, **common),
        _row(run="c", seed=None, n_trials=0, train_episodes=0, **common),  # no seed: last
    ])


def test_run_stats_without_recorded_metrics_or_steps():
    ds = _dataset()
    bare = SimpleNamespace(episodes=ds.episodes.drop("path_length", "jerk_ms", "clearance").filter(pl.col("run") == "b"),
                           steps=ds.steps.clear(), infos={"b": ds.infos["b"]})
    df, notes = stats.run_stats(bare, stats.ConvergenceParams(window=2, band=0.1, min_windows=5))
    r = df.row(0, named=True)
    assert notes == [] and r["n_trials"] == 4 and r["success_pct"] == 50.0
    assert [r[c] for c in ("path_length_m", "jerk_ms", "clearance_min_m", "clearance_mean_min_m")] == [None] * 4
    # a dataset's run whose evaluation has no steps: no metrics either
    only_a = SimpleNamespace(episodes=ds.episodes.filter(pl.col("run") == "a"),
                             steps=ds.steps.filter(pl.col("split") == "train"), infos={"a": ds.infos["a"]})
    r = stats.run_stats(only_a)[0].row(0, named=True)
    assert r["n_trials"] == 2 and r["path_length_m"] is None and r["clearance_min_m"] is None
    # the default convergence parameters: window 100 shrunk to 10 // 5 = 2, band 0.1
    assert (r["conv_window"], r["conv_band_frac"], r["convergence_episode"]) == (2, 0.1, 5)
    # some clock readings missing: the latest of the others
    clocked = ds.episodes.with_columns(
        pl.when((pl.col("run") == "b") & (pl.col("episode") == 12)).then(7200.0).otherwise(pl.col("wall_time"))
        .alias("wall_time"))
    b = stats.run_stats(SimpleNamespace(episodes=clocked, steps=ds.steps, infos={"b": ds.infos["b"]}))[0]
    assert b["train_hours"].to_list() == [2.0]
    none, _ = stats.run_stats(SimpleNamespace(episodes=ds.episodes.clear(), steps=ds.steps.clear(), infos={}))
    assert none.height == 0 and none.columns == RUN_COLUMNS and none.schema["n_trials"] == pl.Int64


# ------------------------------------------------------------------ across runs


def test_aggregate_hand_values():
    per_run = pl.DataFrame({
        "task": ["T", "S", "T", "T", "S", "T", "T"],
        "algo": ["sac"] * 7,
        "variant": ["improved", "improved", "traditional", "improved", "improved", "improved", "improved"],
        "success_pct": [10, 50, 5, 40, 60, 20, 90],
        "return_mean": [1.0, None, None, None, NAN, NAN, 3.0],
    })
    # a metric missing from the frame, or without a value in a group, is skipped, not the rest
    agg = stats.aggregate(per_run, reps=40, seed=3, metrics=["absent", "return_mean", "success_pct"])

    def ci(x, *key):
        return stats.stratified_bootstrap_ci(np.asarray(x, float), "mean", reps=40, rng=_rng(3, *key))[1:]

    want = []
    for task, variant, metric, x, mean, iqm in [
        ("T", "improved", "return_mean", [1.0, 3.0], 2.0, 2.0),
        ("T", "improved", "success_pct", [10, 40, 20, 90], 40.0, 30.0),  # IQM: the middle two, 20 and 40
        ("S", "improved", "success_pct", [50, 60], 55.0, 55.0),
        ("T", "traditional", "success_pct", [5], 5.0, 5.0),  # one run: no interval; no return at all: no row
    ]:
        lo, hi = ci(x, task, None, "sac", variant, metric)
        want.append({"task": task, "setting": None, "algo": "sac", "variant": variant, "metric": metric, "n": len(x),
                     "mean": mean, "ci_lo": lo, "ci_hi": hi, "iqm": iqm})
    _rows_equal(agg, want)
    assert not math.isnan(want[1]["ci_lo"]) and want[1]["ci_lo"] < want[1]["ci_hi"] and math.isnan(want[3]["ci_lo"])
    assert agg.schema == {"task": pl.String, "setting": pl.String, "algo": pl.String, "variant": pl.String,
                          "metric": pl.String, "n": pl.Int64, "mean": pl.Float64, "ci_lo": pl.Float64,
                          "ci_hi": pl.Float64, "iqm": pl.Float64}
    # defaults: every metric of AGG_METRICS present, 2000 resamples, seed 0 (enough distinct runs that
    # 2001 resamples or seed 1 move the interval)
    default = stats.aggregate(per_run.with_columns(setting=pl.lit("paper")))
    assert default["metric"].to_list() == ["success_pct", "return_mean", "success_pct", "success_pct"]
    assert default["setting"].to_list() == ["paper"] * 4
    x = [0.805, 0.808, 0.515, 0.286, 0.054, 0.383, 0.408, 0.045, 0.049, 0.999, 0.652]
    many = pl.DataFrame({"task": "T", "setting": "paper", "algo": "sac", "variant": "improved", "success_pct": x})
    want = stats.stratified_bootstrap_ci(np.array(x), "mean", reps=2000,
                                         rng=_rng(0, "T", "paper", "sac", "improved", "success_pct"))
    assert stats.aggregate(many).select("mean", "ci_lo", "ci_hi").row(0) == want
    for other in ({"reps": 2001}, {"seed": 1}):
        assert stats.aggregate(many, **other).select("mean", "ci_lo", "ci_hi").row(0) != want
    empty = stats.aggregate(per_run, metrics=["absent"])
    assert empty.height == 0 and empty.schema == agg.schema


def test_improvement_hand_values():
    rows = [  # (task, setting, algo, variant, success_pct, steps_mean)
        ("T1", "paper", "ddpg", "improved", 10.0, None), ("T1", "paper", "ddpg", "traditional", 20.0, 8.0),
        ("T1", "paper", "td3", "improved", 1.0, None), ("T1", "paper", "td3", "traditional", 1.0, None),
        ("T1", "custom", "sac", "improved", 7.0, 3.0), ("T1", "custom", "sac", "traditional", 3.0, 3.0),
        ("T2", "paper", "sac", "improved", 80.0, 30.0), ("T2", "paper", "sac", "traditional", 70.0, 40.0),
        ("T2", "paper", "sac", "traditional", NAN, None), ("T2", "paper", "sac", "random", 0.0, 0.0),
        ("T1", "paper", "sac", "improved", 90.0, 20.0), ("T1", "paper", "sac", "improved", 30.0, 10.0),
        ("T1", "paper", "sac", "traditional", 50.0, 15.0), ("T1", "paper", "sac", "traditional", None, 25.0),
        (None, "paper", "sac", "improved", 100.0, 100.0),
        ("T1", "reachable", "sac", "improved", 1.0, 5.0), ("T1", "reachable", "sac", "traditional", 2.0, 5.0),
        ("T1", None, "a2c", "improved", 5.0, 1.0), ("T1", None, "a2c", "traditional", 4.0, 2.0),
    ]
    per_run = pl.DataFrame(rows, schema=["task", "setting", "algo", "variant", "success_pct", "steps_mean"], orient="row")
    # a metric missing from the frame is skipped, not the rest
    got = stats.improvement(per_run, reps=30, seed=3, metrics=("absent", "success_pct", "steps_mean"))
    by = {(r[0], r[1], r[2], r[3]): [] for r in rows}
    for r in rows:
        by[r[:4]].append(r[4:])

    def scores(task, setting, algo, variant, m):
        sign = 1.0 if m == "success_pct" else -1.0  # fewer steps is better
        v = [s[0 if m == "success_pct" else 1] for s in by.get((task, setting, algo, variant), [])]
        return np.array([sign * x for x in v if x is not None and not math.isnan(x)])

    want = []
    # (algo, setting, metric, tasks, P per task by hand, P over the tasks)
    for algo, setting, m, tasks, ps, p_all in [
        ("sac", "paper", "success_pct", ["T1", "T2"], [0.5, 1.0], 0.75),  # 90 > 50, 30 < 50; 80 > 70
        ("sac", "paper", "steps_mean", ["T1", "T2"], [0.75, 1.0], 0.875),  # 20 < 25, 10 < 15 and 25; 30 < 40
        ("sac", "reachable", "success_pct", ["T1"], [0.0], None),
        ("sac", "reachable", "steps_mean", ["T1"], [0.5], None),  # a tie
        ("sac", "custom", "success_pct", ["T1"], [1.0], None),
        ("sac", "custom", "steps_mean", ["T1"], [0.5], None),
        ("ddpg", "paper", "success_pct", ["T1"], [0.0], None),  # no improved steps: no steps row
        ("a2c", None, "success_pct", ["T1"], [1.0], None),
        ("a2c", None, "steps_mean", ["T1"], [1.0], None),
        ("td3", "paper", "success_pct", ["T1"], [0.5], None),
    ]:
        xs, ys = [], []
        for task, p in zip(tasks, ps):
            x, y = scores(task, setting, algo, "improved", m), scores(task, setting, algo, "traditional", m)
            _, lo, hi = stats.probability_of_improvement([x], [y], reps=30, rng=_rng(3, task, setting, algo, m, "poi"))
            want.append({"task": task, "setting": setting, "algo": algo, "metric": m, "n_better": x.size,
                         "n_worse": y.size, "p_improvement": p, "ci_lo": lo, "ci_hi": hi})
            xs.append(x)
            ys.append(y)
        if p_all is not None:
            _, lo, hi = stats.probability_of_improvement(xs, ys, reps=30, rng=_rng(3, "all", setting, algo, m, "poi"))
            want.append({"task": "all (T1, T2)", "setting": setting, "algo": algo, "metric": m,
                         "n_better": sum(map(len, xs)), "n_worse": sum(map(len, ys)), "p_improvement": p_all,
                         "ci_lo": lo, "ci_hi": hi})
    _rows_equal(got, want)
    assert [w["n_better"] for w in want[:6]] == [2, 1, 3, 2, 1, 3] and [w["n_worse"] for w in want[:6]] == [1, 1, 2, 2, 1, 3]
    assert not math.isnan(want[2]["ci_lo"]) and not math.isnan(want[5]["ci_lo"])
    assert got.schema == {"task": pl.String, "setting": pl.String, "algo": pl.String, "metric": pl.String,
                          "n_better": pl.Int64, "n_worse": pl.Int64, "p_improvement": pl.Float64, "ci_lo": pl.Float64,
                          "ci_hi": pl.Float64}
    # the defaults: improved against traditional, 2000 resamples, seed 0, POI_METRICS (enough distinct runs
    # that 2001 resamples or seed 1 move the interval)
    x = [0.805, 0.808, 0.515, 0.286, 0.054, 0.383, 0.408, 0.974, 0.898, 0.844, 0.392, 0.493, 0.677,
         0.045, 0.049, 0.999, 0.652, 0.235, 0.435, 0.061, 0.556, 0.271, 0.88, 0.064, 0.679, 0.87]
    many = pl.DataFrame({"task": ["T"] * 13 + ["U"] * 13, "setting": "paper", "algo": "sac",
                         "variant": ["improved"] * 7 + ["traditional"] * 12 + ["improved"] * 7,
                         **{m: x for m in ("success_pct", "return_mean", "steps_mean", "convergence_episode")}})
    explicit = stats.improvement(many, better="improved", worse="traditional", reps=2000, seed=0,
                                 metrics=("success_pct", "return_mean", "steps_mean", "convergence_episode"))
    assert_frame_equal(stats.improvement(many), explicit)
    assert explicit["metric"].to_list() == [m for m in ("success_pct", "return_mean", "steps_mean",
                                                        "convergence_episode") for _ in range(3)]
    for other in ({"reps": 2001}, {"seed": 1}):
        assert stats.improvement(many, **other).select("ci_lo", "ci_hi").rows() != explicit.select("ci_lo", "ci_hi").rows()
    # each task's interval and the one over the tasks from their own generators, at the resamples asked for
    pairs = {"T": (x[:7], x[7:13]), "U": (x[19:], x[13:19])}  # (improved, traditional) runs
    want_many = []
    for task, (better, worse) in pairs.items():
        p, lo, hi = stats.probability_of_improvement([better], [worse], reps=300,
                                                     rng=_rng(3, task, "paper", "sac", "success_pct", "poi"))
        want_many.append({"task": task, "setting": "paper", "algo": "sac", "metric": "success_pct", "n_better": 7,
                          "n_worse": 6, "p_improvement": p, "ci_lo": lo, "ci_hi": hi})
    p, lo, hi = stats.probability_of_improvement([b for b, _ in pairs.values()], [w for _, w in pairs.values()],
                                                 reps=300, rng=_rng(3, "all", "paper", "sac", "success_pct", "poi"))
    want_many.append({"task": "all (T, U)", "setting": "paper", "algo": "sac", "metric": "success_pct",
                      "n_better": 14, "n_worse": 12, "p_improvement": p, "ci_lo": lo, "ci_hi": hi})
    _rows_equal(stats.improvement(many, reps=300, seed=3, metrics=("success_pct",)), want_many)
    # a metric not in AGG_METRICS: higher is better
    score = pl.DataFrame({"task": "T", "setting": "paper", "algo": "sac", "variant": ["improved", "traditional"],
                          "score": [2.0, 1.0]})
    assert stats.improvement(score, metrics=("score",))["p_improvement"].to_list() == [1.0]
    # the other way round: traditional beats improved with 1 - P
    swapped = stats.improvement(per_run, better="traditional", worse="improved", reps=30, seed=3,
                                metrics=("success_pct",))
    assert swapped["p_improvement"].to_list()[:3] == [0.5, 0.0, 0.25]
    # no setting column: the runs of one (null) setting, paired; no pair at all: an empty frame of the schema
    bare = stats.improvement(per_run.filter(pl.col("algo") == "a2c").drop("setting"), reps=30, metrics=("success_pct",))
    assert bare.select("setting", "p_improvement").rows() == [(None, 1.0)]
    assert bare.schema == got.schema  # a null setting still typed as a string
    empty = stats.improvement(per_run.filter(pl.col("variant") == "random"))
    assert empty.height == 0 and empty.schema == got.schema
