"""Statistics of recorded runs: per-run evaluation metrics, convergence, and
aggregates across seeds with rliable's methods.

Runs pool only within one training setting: aggregates are per (task, setting, algorithm,
variant) (:data:`GROUP`) and the probability of improvement compares improved with
traditional runs of the same task, setting and algorithm. A run's setting
(``dynarm.tools.settings.setting_of``) is its reading, then each option it changed from the default
(``task.obstacles.train_placement``, ``task.observation``, ``algo.critic_layer_norm``,
``train.updates_per_step``, ``episodes`` against the task's ``train_episodes``), joined with
", " — e.g. ``paper``, ``reachable``, ``paper, between, extended obs``, ``paper, ups 0.5``.
Runs whose label is the same but that were trained otherwise in any other way (a hash of
the config without seed, paths, execution details and the variant's own switches) get
the label plus `` #<6 hex>``, so they are never pooled either.

rliable (Agarwal et al. 2021) is not a dependency: it pulls pandas, seaborn and arch for
three short computations, which are written here with numpy/scipy, tested against hand
computed values and cross-checked against rliable itself (``tests/test_stats_rliable.py``,
rliable as a test dependency):

* :func:`stratified_bootstrap_ci` — percentile bootstrap where runs are resampled with
  replacement *within each task* (stratum), as ``rliable.library.get_interval_estimates``
  (its default ``method='percentile'``);
* :func:`iqm` — interquartile mean, ``scipy.stats.trim_mean(x, 0.25)`` over all runs and
  tasks, as ``rliable.metrics.aggregate_iqm``;
* :func:`probability_of_improvement` — P(X > Y) per task as the Mann–Whitney U statistic
  divided by m·n (ties count 1/2), averaged over tasks, with a CI from resampling the runs of
  X and of Y independently within each task, as ``rliable.metrics.probability_of_improvement``.

Per-episode definitions (used by :func:`episode_metrics`):

* path length (m): the end effector's polyline ``FK(q[0]) -> ee_pos[0] -> ... -> ee_pos[T-1]``
  (``ee_pos`` is logged after each step; the start point is the forward kinematics of the
  configuration before step 0);
* smoothness = mean squared joint jerk (rad²/s⁶): joint positions ``x_0 = q[0]``,
  ``x_{k+1} = q_next[k]`` (k = 0..T-1) sampled every ``dt = task.dt``; jerk by the forward
  third difference ``j_k = (x_{k+3} - 3 x_{k+2} + 3 x_{k+1} - x_k) / dt³`` for k = 0..T-3,
  squared and averaged over joints and k. Episodes shorter than 3 steps have no jerk (null);
* clearance: the minimum ``d_obs`` over the episode's steps (m).

Per-run evaluation columns (:func:`run_stats`): success / collision / timeout rates (%) over
the run's evaluation trials, with a Wilson 95 % score interval on the success rate; average
reward = mean episode return; reward and step variances are population variances (ddof=0);
average steps over all trials, successful or not — ``dynarm.trial_stats.table3``, the function
``dynarm.evaluate`` writes ``eval/results.json`` with, so the two agree to the bit. Path length,
jerk and clearance come from the trials' steps; an exported run (``dynarm.tools.export``) records
only a few scenarios' steps, so its trials carry these per-trial values, which are used as
they are.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass
from collections.abc import Callable, Sequence

import numpy as np
import polars as pl
import scipy.stats
import torch

from dynarm.arm import ee_position, forward_kinematics
from dynarm.trial_stats import table3
from .exported import TRIAL_METRICS
from .settings import setting_order

GROUP = ("task", "setting", "algo", "variant")
# run_stats' Table 3 columns, <what>[_success]_<stat>, and dynarm.trial_stats.table3's key of each.
TABLE3_KEYS = (("return", "mean", "avg_reward"), ("return", "var", "reward_var"), ("steps", "mean", "avg_steps"),
               ("steps", "var", "step_var"))


def with_setting(per_run: pl.DataFrame) -> pl.DataFrame:
    """``per_run`` with a ``setting`` column (null where a hand-built frame has none)."""
    return per_run if "setting" in per_run.columns else per_run.with_columns(pl.lit(None, pl.String).alias("setting"))

# ----------------------------------------------------------------------------------------
# small statistics


def iqm(scores) -> float:
    """Interquartile mean of all values (rliable.metrics.aggregate_iqm)."""
    x = np.asarray(scores, dtype=float).ravel()
    x = x[np.isfinite(x)]
    return float(scipy.stats.trim_mean(x, proportiontocut=0.25)) if x.size else math.nan


def _mean_last2(x: np.ndarray) -> np.ndarray:
    return x.mean(axis=(-2, -1))


def _iqm_last2(x: np.ndarray) -> np.ndarray:
    flat = x.reshape(*x.shape[:-2], -1)
    return scipy.stats.trim_mean(flat, proportiontocut=0.25, axis=-1)


AGGREGATES: dict[str, Callable[[np.ndarray], np.ndarray]] = {"mean": _mean_last2, "iqm": _iqm_last2}


def stratified_bootstrap_ci(
    scores,
    statistic: str | Callable[[np.ndarray], np.ndarray] = "mean",
    *,
    reps: int = 2000,
    confidence: float = 0.95,
    rng: np.random.Generator | None = None,
) -> tuple[float, float, float]:
    """(point, lo, hi): percentile bootstrap CI of an aggregate over a (runs, tasks) matrix.

    ``scores`` is (n_runs,) or (n_runs, n_tasks); each replicate resamples the runs with
    replacement independently within every task column. ``statistic`` reduces the last two
    axes ("mean", "iqm" or a callable doing the same). With one run the interval is
    undefined and (point, nan, nan) is returned.
    """
    x = np.asarray(scores, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    stat = AGGREGATES[statistic] if isinstance(statistic, str) else statistic
    point = float(stat(x))
    n, k = x.shape
    if n < 2:
        return point, math.nan, math.nan
    rng = rng if rng is not None else np.random.default_rng(0)
    idx = rng.integers(0, n, size=(reps, n, k))
    samples = stat(np.take_along_axis(np.broadcast_to(x, (reps, n, k)), idx, axis=1))
    a = (1 - confidence) / 2
    lo, hi = np.percentile(samples, [100 * a, 100 * (1 - a)])
    return point, float(lo), float(hi)


def _p_greater(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) + P(X = Y)/2 over the last axis of x (.., m) and y (.., n)."""
    gt = (x[..., :, None] > y[..., None, :]).mean(axis=(-2, -1))
    eq = (x[..., :, None] == y[..., None, :]).mean(axis=(-2, -1))
    return gt + 0.5 * eq


def probability_of_improvement(
    x_by_task: Sequence[Sequence[float]],
    y_by_task: Sequence[Sequence[float]],
    *,
    reps: int = 2000,
    confidence: float = 0.95,
    rng: np.random.Generator | None = None,
) -> tuple[float, float, float]:
    """(point, lo, hi): average over tasks of P(X > Y) (Mann–Whitney U / (m n)).

    ``x_by_task[i]`` / ``y_by_task[i]`` are the per-run scores of algorithms X and Y on task
    i. The CI resamples X's runs and Y's runs independently within each task. For a metric
    where lower is better, pass negated scores.
    """
    xs = [np.asarray(v, float) for v in x_by_task]
    ys = [np.asarray(v, float) for v in y_by_task]
    if len(xs) != len(ys) or not xs or any(len(a) == 0 for a in xs + ys):
        return math.nan, math.nan, math.nan
    point = float(np.mean([_p_greater(a, b) for a, b in zip(xs, ys)]))
    if all(len(a) < 2 and len(b) < 2 for a, b in zip(xs, ys)):
        return point, math.nan, math.nan
    rng = rng if rng is not None else np.random.default_rng(0)
    per_task = []
    for a, b in zip(xs, ys):
        ra = a[rng.integers(0, len(a), size=(reps, len(a)))]
        rb = b[rng.integers(0, len(b), size=(reps, len(b)))]
        per_task.append(_p_greater(ra, rb))
    samples = np.mean(per_task, axis=0)
    al = (1 - confidence) / 2
    lo, hi = np.percentile(samples, [100 * al, 100 * (1 - al)])
    return point, float(lo), float(hi)


def _rng_for(seed: int, *key) -> np.random.Generator:
    # One generator per (group, metric): a CI does not change when other groups are added.
    return np.random.default_rng([seed, zlib.crc32("|".join(map(str, key)).encode())])


# ----------------------------------------------------------------------------------------
# convergence


@dataclass(frozen=True)
class ConvergenceParams:
    """Convergence episode, see :func:`convergence_episode`."""

    window: int = 100  # episodes in the trailing moving average
    band: float = 0.1  # tolerance as a fraction of the smoothed curve's range (max - min)
    min_windows: int = 5  # shrink the window to n // min_windows for short runs

    def describe(self, window_used: int | None = None) -> str:
        w = f"{self.window} episodes" + (f" (shrunk to {window_used} for short runs)" if window_used and window_used != self.window else "")
        return (
            f"Convergence episode: training returns smoothed by a trailing moving average over {w}; "
            f"final level = the smoothed curve's last value (mean return of the last window); "
            f"band = ±{self.band:g} × (max − min of the smoothed curve); the convergence episode is "
            f"the first episode from which the smoothed curve stays inside final level ± band until the "
            f"end of training. Not converged (blank) if the curve settles only inside the last window "
            f"(that episode later than the start of the last window). "
            f"Runs shorter than {self.min_windows} windows use window = episodes // {self.min_windows}."
        )


def smooth(values, window: int) -> np.ndarray:
    """Trailing moving average; the first ``window - 1`` points average what exists so far."""
    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return x
    w = max(1, int(window))
    c = np.cumsum(np.insert(x, 0, 0.0))
    i = np.arange(1, x.size + 1)
    lo = np.maximum(0, i - w)
    return (c[i] - c[lo]) / (i - lo)


def effective_window(n: int, params: ConvergenceParams) -> int:
    return max(1, min(params.window, n // params.min_windows if n >= params.min_windows else 1))


def convergence_episode(episodes, returns, params: ConvergenceParams = ConvergenceParams()) -> dict:
    """Convergence of one training curve. ``episodes`` are the episode ids (x), sorted.

    Returns {"episode": id or None, "final_level", "band", "window"}.
    """
    ep = np.asarray(episodes)
    r = np.asarray(returns, dtype=float)
    n = r.size
    if n == 0:
        return {"episode": None, "final_level": math.nan, "band": math.nan, "window": 0}
    w = effective_window(n, params)
    s = smooth(r, w)
    final = float(s[-1])
    tol = params.band * float(s.max() - s.min())
    outside = np.nonzero(np.abs(s - final) > tol + 1e-12)[0]
    first = 0 if outside.size == 0 else int(outside[-1]) + 1
    converged = first <= n - w  # settling only inside the final window is no evidence
    return {"episode": int(ep[first]) if converged else None, "final_level": final, "band": tol, "window": w}


# ----------------------------------------------------------------------------------------
# per-episode and per-run evaluation metrics


EPISODE_KEYS = ("run", "split", "file_index", "env", "episode")


def episode_metrics(steps: pl.DataFrame, dt_by_run: dict[str, float]) -> pl.DataFrame:
    """Path length, mean squared jerk and clearance per recorded episode (see module doc)."""
    cols = list(TRIAL_METRICS)
    if steps.height == 0:
        return pl.DataFrame(schema={**{k: steps.schema.get(k, pl.Int64) for k in EPISODE_KEYS},
                                    **{c: pl.Float64 for c in cols}})
    s = steps.sort([*EPISODE_KEYS, "step"])
    keys = s.select(EPISODE_KEYS)
    # group boundaries: rows where any key changes
    change = np.ones(s.height, dtype=bool)
    kn = [keys[c].to_numpy() for c in EPISODE_KEYS]
    change[1:] = np.any([a[1:] != a[:-1] for a in kn], axis=0)
    starts = np.nonzero(change)[0]
    ends = np.append(starts[1:], s.height)
    q = s["q"].to_numpy()
    qn = s["q_next"].to_numpy()
    ee = s["ee_pos"].to_numpy()
    d_obs = s["d_obs"].to_numpy().astype(float)
    runs = s["run"].to_numpy()
    p_start = ee_position(forward_kinematics(torch.as_tensor(np.array(q[starts]), dtype=torch.float64))).numpy()
    out = {c: np.full(len(starts), np.nan) for c in cols}
    for g, (a, b) in enumerate(zip(starts, ends)):
        pts = np.vstack([p_start[g], ee[a:b]])
        out["path_length"][g] = np.linalg.norm(np.diff(pts, axis=0), axis=1).sum()
        x = np.vstack([q[a], qn[a:b]])  # positions x_0..x_T
        if x.shape[0] >= 4:
            dt = dt_by_run.get(runs[a]) or 0.05
            j = np.diff(x, n=3, axis=0) / dt**3
            out["jerk_ms"][g] = float(np.mean(j**2))
        dd = d_obs[a:b]
        out["clearance"][g] = np.nanmin(dd) if np.isfinite(dd).any() else np.nan
    return keys[starts].with_columns(pl.Series(c, v) for c, v in out.items())


def eval_episodes(episodes: pl.DataFrame) -> tuple[pl.DataFrame, list[str]]:
    """Evaluation summaries, one per (run, scenario): when a run's evaluation was recorded
    more than once, the latest file wins (with a note)."""
    ev = episodes.filter(pl.col("split") == "eval")
    notes = []
    if ev.height:
        dup = ev.group_by("run", "scenario").len().filter(pl.col("len") > 1)
        if dup.height:
            for run in dup["run"].unique().sort():
                notes.append(f"{run}: evaluation scenarios recorded more than once; using the latest file's trials")
            ev = ev.sort("file_index").unique(["run", "scenario"], keep="last", maintain_order=True)
    return ev, notes


def training_curve(episodes: pl.DataFrame, run: str) -> pl.DataFrame:
    return episodes.filter((pl.col("split") == "train") & (pl.col("run") == run)).sort("episode")


def run_stats(ds, params: ConvergenceParams = ConvergenceParams()) -> tuple[pl.DataFrame, list[str]]:
    """One row per run: Table 3 columns and the extra metrics, from the run's
    evaluation split and training curve. ``ds`` is a dynarm.tools.load.Dataset."""
    ev, notes = eval_episodes(ds.episodes)
    dt_by_run = {name: info.dt for name, info in ds.infos.items()}
    # An exported run's trials carry their metrics (its steps cover only a few scenarios);
    # a dataset's are computed from its steps.
    carried = set()
    if all(c in ev.columns for c in TRIAL_METRICS):
        carried = set(ev.filter(pl.any_horizontal(pl.col(c).is_not_null() for c in TRIAL_METRICS))["run"].to_list())
    ev_steps = ds.steps.filter((pl.col("split") == "eval") & ~pl.col("run").is_in(list(carried)))
    em = episode_metrics(ev_steps, dt_by_run) if ds.steps.height else None
    rows = []
    for name, info in ds.infos.items():
        e = ev.filter(pl.col("run") == name)
        n = e.height
        row: dict = {"run": name, "task": info.task, "setting": info.setting, "algo": info.algo,
                     "variant": info.variant, "seed": info.seed, "eval_task": info.eval_task, "n_trials": n}
        if n:
            # The Table 3 columns and outcome rates as dynarm.evaluate writes them to
            # eval/results.json (one definition: population variances, the same over successes).
            t3 = table3(e.select("success", "collision", "timeout", "return", "length").iter_rows(named=True))
            row.update(
                success_pct=t3["success_pct"],
                success_ci_lo=t3["success_ci"][0],
                success_ci_hi=t3["success_ci"][1],
                collision_pct=t3["collision_pct"],
                timeout_pct=t3["timeout_pct"],
                **{f"{col}{part}_{stat}": t3[f"{key}{part}"] for col, stat, key in TABLE3_KEYS
                   for part in ("", "_success")},
            )
            m = None
            if name in carried:
                # the trials that had steps (as the semi-join below), in episode_metrics' order
                m = e.filter(pl.col("path_length").is_not_null()).sort(EPISODE_KEYS)
            elif em is not None:
                # the same trials as the summaries kept above
                m = em.join(e.select("run", "file_index", "env", "episode"), on=["run", "file_index", "env", "episode"],
                            how="semi")
            if m is not None and m.height:
                row.update(
                    path_length_m=m["path_length"].mean(),
                    jerk_ms=m["jerk_ms"].drop_nans().mean(),
                    clearance_min_m=m["clearance"].drop_nans().min(),
                    clearance_mean_min_m=m["clearance"].drop_nans().mean(),
                )
        tc = training_curve(ds.episodes, name)
        row["train_episodes"] = tc.height
        if tc.height:
            c = convergence_episode(tc["episode"].to_numpy(), tc["return"].to_numpy(), params)
            row.update(
                convergence_episode=c["episode"],
                final_return=c["final_level"],
                conv_window=c["window"],
                conv_band_frac=params.band,
                conv_band=c["band"],
                train_success_pct_final=100.0 * float(tc["success"].tail(c["window"]).mean()),
                # compute: env steps taken and the trainer's wall clock (which resume carries on)
                train_env_steps=int(tc["length"].sum()),
                train_hours=float(tc["wall_time"].max()) / 3600.0 if tc["wall_time"].null_count() < tc.height else None,
            )
        rows.append(row)
    schema = {
        "run": pl.String, "task": pl.String, "setting": pl.String, "algo": pl.String, "variant": pl.String,
        "seed": pl.Int64, "eval_task": pl.String, "n_trials": pl.Int64, "success_pct": pl.Float64, "success_ci_lo": pl.Float64, "success_ci_hi": pl.Float64,
        "return_mean": pl.Float64, "return_var": pl.Float64, "steps_mean": pl.Float64, "steps_var": pl.Float64,
        "return_success_mean": pl.Float64, "return_success_var": pl.Float64, "steps_success_mean": pl.Float64,
        "steps_success_var": pl.Float64, "collision_pct": pl.Float64, "timeout_pct": pl.Float64,
        "path_length_m": pl.Float64, "jerk_ms": pl.Float64, "clearance_min_m": pl.Float64,
        "clearance_mean_min_m": pl.Float64, "train_episodes": pl.Int64, "convergence_episode": pl.Int64,
        "final_return": pl.Float64, "conv_window": pl.Int64, "conv_band_frac": pl.Float64, "conv_band": pl.Float64,
        "train_success_pct_final": pl.Float64, "train_env_steps": pl.Int64, "train_hours": pl.Float64,
    }
    df = pl.DataFrame(rows, schema=schema) if rows else pl.DataFrame(schema=schema)
    return df.sort(["task", "setting", "algo", "variant", "seed"], nulls_last=True), notes


# Metrics aggregated across seeds; True = higher is better (for probability of improvement).
AGG_METRICS: dict[str, bool] = {
    "success_pct": True,
    "return_mean": True,
    "return_var": False,
    "steps_mean": False,
    "steps_var": False,
    "collision_pct": False,
    "timeout_pct": False,
    "path_length_m": False,
    "jerk_ms": False,
    "clearance_min_m": True,
    "convergence_episode": False,
}
POI_METRICS = ("success_pct", "return_mean", "steps_mean", "convergence_episode")


def aggregate(per_run: pl.DataFrame, *, reps: int = 2000, seed: int = 0,
              metrics: Sequence[str] = tuple(AGG_METRICS)) -> pl.DataFrame:
    """Across seeds of each task/setting/algo/variant (:data:`GROUP`): n, mean, 95 % bootstrap
    CI of the mean, IQM.

    Runs missing a metric (no evaluation; not converged) are left out of that metric's n.
    """
    rows = []
    for (task, setting, algo, variant), g in with_setting(per_run).group_by(GROUP, maintain_order=True):
        for m in metrics:
            if m not in g.columns:
                continue
            x = g[m].cast(pl.Float64).drop_nulls().drop_nans().to_numpy()
            if x.size == 0:
                continue
            point, lo, hi = stratified_bootstrap_ci(x, "mean", reps=reps,
                                                    rng=_rng_for(seed, task, setting, algo, variant, m))
            rows.append({"task": task, "setting": setting, "algo": algo, "variant": variant, "metric": m,
                         "n": int(x.size), "mean": point, "ci_lo": lo, "ci_hi": hi, "iqm": iqm(x)})
    schema = {"task": pl.String, "setting": pl.String, "algo": pl.String, "variant": pl.String, "metric": pl.String,
              "n": pl.Int64,
              "mean": pl.Float64, "ci_lo": pl.Float64, "ci_hi": pl.Float64, "iqm": pl.Float64}
    return pl.DataFrame(rows, schema=schema) if rows else pl.DataFrame(schema=schema)


def improvement(per_run: pl.DataFrame, *, better: str = "improved", worse: str = "traditional",
                reps: int = 2000, seed: int = 0, metrics: Sequence[str] = POI_METRICS) -> pl.DataFrame:
    """Probability that ``better`` beats ``worse`` (per task/setting/algo, and per setting and
    algo over all tasks as strata), on each metric; for lower-is-better metrics "beats" means
    lower. Runs are paired only within one setting: never a run of one setting against one of
    another."""
    rows = []
    per_run = with_setting(per_run)
    present = set(per_run["algo"].drop_nulls().to_list())
    algos = [a for a in ("sac", "ddpg") if a in present] + sorted(present - {"sac", "ddpg"})
    for algo in algos:
        a = per_run.filter(pl.col("algo") == algo)
        for setting in sorted(a["setting"].unique().to_list(), key=setting_order):
            b = a.filter(pl.col("setting").eq_missing(setting))
            tasks = b["task"].drop_nulls().unique().sort().to_list()
            for m in metrics:
                if m not in b.columns:
                    continue
                sign = 1.0 if AGG_METRICS.get(m, True) else -1.0
                xs, ys, used = [], [], []
                for task in tasks:
                    def scores(v):
                        s = b.filter((pl.col("task") == task) & (pl.col("variant") == v))[m]
                        return sign * s.cast(pl.Float64).drop_nulls().drop_nans().to_numpy()
                    x, y = scores(better), scores(worse)
                    if x.size and y.size:
                        p, lo, hi = probability_of_improvement([x], [y], reps=reps,
                                                               rng=_rng_for(seed, task, setting, algo, m, "poi"))
                        rows.append({"task": task, "setting": setting, "algo": algo, "metric": m, "n_better": x.size,
                                     "n_worse": y.size, "p_improvement": p, "ci_lo": lo, "ci_hi": hi})
                        xs.append(x)
                        ys.append(y)
                        used.append(task)
                if len(used) > 1:
                    p, lo, hi = probability_of_improvement(xs, ys, reps=reps,
                                                           rng=_rng_for(seed, "all", setting, algo, m, "poi"))
                    rows.append({"task": "all (" + ", ".join(used) + ")", "setting": setting, "algo": algo, "metric": m,
                                 "n_better": sum(map(len, xs)), "n_worse": sum(map(len, ys)),
                                 "p_improvement": p, "ci_lo": lo, "ci_hi": hi})
    schema = {"task": pl.String, "setting": pl.String, "algo": pl.String, "metric": pl.String, "n_better": pl.Int64,
              "n_worse": pl.Int64, "p_improvement": pl.Float64, "ci_lo": pl.Float64, "ci_hi": pl.Float64}
    return pl.DataFrame(rows, schema=schema) if rows else pl.DataFrame(schema=schema)
