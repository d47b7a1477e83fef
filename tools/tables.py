"""Result tables (Markdown + CSV) from dynarm.tools.stats frames.

* ``table3_paper``: the rows of ``table3`` in the paper's own setting (trained and
  evaluated on DynArmEnv2), narrow enough to read.
* ``table3`` (:func:`table3_beside_paper`): laid out like the paper's Table 3 (one row per
  policy), our value beside the paper's for every column; ours is the mean over seeds of each
  run's Table 3 columns (``dynarm.trial_stats.table3``), success also with its bootstrap CI,
  IQM and per-seed values (from ``aggregate``).
* ``runs``: every statistic of every run.
* ``aggregate``: across seeds of each task/setting/algo/variant: n, mean, 95 %
  stratified-bootstrap CI, IQM, per metric.
* ``improvement``: probability of improvement of improved over traditional, within one
  task, setting and algorithm.

Runs pool only within one training setting, shown in a "Setting" column of every table and
ordered task, setting (the paper reading at its defaults, ``paper``, first), algorithm,
variant. The label (``dynarm.tools.settings.setting_of``) is the run's reading, then each option it
changed from the default, in this order: ``task.obstacles.train_placement`` (e.g.
``between``), ``task.observation`` (``extended obs``), ``algo.critic_layer_norm``
(``critic LN``), ``algo.twin_critics`` (``no twin critics``), ``train.updates_per_step``
(``ups 0.5``), ``episodes`` when not the task's ``train_episodes`` (``4000 ep``); joined with ", ". Runs of one label trained otherwise in
any other way (a hash of the config without seed, paths, execution details and the
variant's own switches) get the label plus `` #<6 hex>`` and are not pooled either.
"""

from __future__ import annotations

import math
from pathlib import Path

import polars as pl

from .settings import setting_order
from .stats import AGG_METRICS, ConvergenceParams, with_setting

# Paper Table 3 (DynArmEnv2, 500 trials):
# success %, average reward, reward variance, average steps, step variance.
PAPER_TABLE3 = {
    ("sac", "traditional"): (75.25, 10.0673, 8.4654, 28.24, 20.55),
    ("sac", "improved"): (86.65, 11.6967, 4.1266, 21.58, 8.27),
    ("ddpg", "traditional"): (71.33, 9.1696, 11.8709, 30.25, 27.57),
    ("ddpg", "improved"): (80.56, 10.8799, 6.6281, 24.58, 11.90),
}
# Paper §4.2 (text, read off Figure 7): Env1 improved ≈ 3000, traditional ≈ 4000 episodes
# (both algorithms); Env2 improved SAC ≈ 6000, traditional ≈ 7000 (both algorithms).
PAPER_CONVERGENCE = {
    ("DynArmEnv1", "sac", "improved"): 3000,
    ("DynArmEnv1", "ddpg", "improved"): 3000,
    ("DynArmEnv1", "sac", "traditional"): 4000,
    ("DynArmEnv1", "ddpg", "traditional"): 4000,
    ("DynArmEnv2", "sac", "improved"): 6000,
    ("DynArmEnv2", "sac", "traditional"): 7000,
    ("DynArmEnv2", "ddpg", "traditional"): 7000,
}
PAPER_TASK = "DynArmEnv2"  # Table 3 is the paper's Environment 2

TABLE3_COLUMNS = (
    ("success_pct", "Success %", 2),
    ("return_mean", "Avg reward", 4),
    ("return_var", "Reward var", 4),
    ("steps_mean", "Avg steps", 2),
    ("steps_var", "Step var", 2),
)
# The same over the successful trials only (no paper column: the paper does not say which it reports).
TABLE3_SUCCESS_COLUMNS = (
    ("return_success_mean", "Avg reward (succ.)", 4),
    ("return_success_var", "Reward var (succ.)", 4),
    ("steps_success_mean", "Avg steps (succ.)", 2),
    ("steps_success_var", "Step var (succ.)", 2),
)
VARIANT_ORDER = ("traditional", "guidance_only", "reward_only", "improved")
VARIANT_LABEL = {"traditional": "Traditional", "guidance_only": "Guidance-only", "reward_only": "Reward-only",
                 "improved": "Improved"}
ALGO_LABEL = {"sac": "SAC", "ddpg": "DDPG"}
METRIC_LABEL = {
    "success_pct": "success (%)",
    "return_mean": "average reward (episode return)",
    "return_var": "reward variance",
    "steps_mean": "average steps",
    "steps_var": "step variance",
    "collision_pct": "collision rate (%)",
    "timeout_pct": "timeout rate (%)",
    "path_length_m": "end-effector path length (m)",
    "jerk_ms": "mean squared joint jerk (rad²/s⁶)",
    "clearance_min_m": "minimum clearance d_obs (m)",
    "convergence_episode": "convergence episode",
}


SETTING_NOTE = (
    "Setting: what the runs were trained with, and runs are pooled only within one: the reading, then each option "
    "changed from its default or from what the reading sets (where training places the cylinders and in what share "
    "of episodes, training targets, the spread of training starts, observation, field / residual guide = the potential "
    "field's velocity in IK's place / the field kept and the policy's action added to it as a correction, residual ×s "
    "= that correction at most s a_max, rising within r m = its share rising to 1 (or the ×s at contact named) within "
    "r m of the cylinders, R_done unblended = the terminal "
    "reward added after the β blend, bounded R_avoid = R_avoid zero beyond d_b, R_detour ×w, step cost w and action cost w = those terms paid at weight w, critic LN = critic layer norm, "
    "no twin critics = DDPG with one critic (its default has two, with the clipped double-Q target), "
    "critic lr = the critics' Adam rate, ups = updates per env step, episodes when not the task's budget); a label "
    "shared by runs trained otherwise in another way ends in #<hash of that training config>."
)


def policy_label(algo: str | None, variant: str | None) -> str:
    return f"{VARIANT_LABEL.get(variant or '', variant or '?')} {ALGO_LABEL.get(algo or '', algo or '?')}"


def _order(df: pl.DataFrame) -> pl.DataFrame:
    """Sort rows task, setting (plain ``paper`` first, see dynarm.tools.settings.setting_order), algo
    (SAC first), variant (paper order)."""
    if df.height == 0:
        return df
    df = with_setting(df)
    labels = sorted({s for s in df["setting"].to_list() if s is not None}, key=setting_order)
    return (
        df.with_columns(
            pl.col("setting").replace_strict({s: i for i, s in enumerate(labels)}, default=len(labels),
                                             return_dtype=pl.Int64).alias("_s"),
            pl.col("algo").replace_strict({"sac": 0, "ddpg": 1}, default=2, return_dtype=pl.Int64).alias("_a"),
            pl.col("variant").replace_strict({v: i for i, v in enumerate(VARIANT_ORDER)}, default=9,
                                             return_dtype=pl.Int64).alias("_v"),
        )
        .sort(["task", "_s", "_a", "algo", "_v", "variant"], descending=[True, False, False, False, False, False],
              nulls_last=True)
        .drop("_s", "_a", "_v")
    )


def table3_beside_paper(per_run: pl.DataFrame, params: ConvergenceParams, agg: pl.DataFrame | None = None) -> pl.DataFrame:
    """Paper-Table-3 layout, ours (mean over seeds) beside the paper's numbers.

    With ``agg`` (:func:`dynarm.tools.stats.aggregate` of the same runs), success also gets its 95 %
    bootstrap CI and IQM from there — one computation for both tables; left blank where a
    row's mean is not the aggregate's (its runs were evaluated on several tasks)."""
    metrics = [c for c, _, _ in TABLE3_COLUMNS + TABLE3_SUCCESS_COLUMNS] + ["convergence_episode"]
    per_run = per_run.sort("seed", nulls_last=True) if "seed" in per_run.columns else per_run
    g = with_setting(per_run).group_by("task", "eval_task", "setting", "algo", "variant", maintain_order=True).agg(
        pl.len().alias("n_seeds"),
        pl.col("success_pct").filter(pl.col("n_trials") > 0).cast(pl.Float64).alias("success_per_seed"),
        (pl.col("n_trials") > 0).sum().alias("n_evaluated"),
        pl.col("n_trials").filter(pl.col("n_trials") > 0).min().alias("trials_min"),
        pl.col("n_trials").max().alias("trials_max"),
        *[pl.col(m).cast(pl.Float64).mean().alias(m) for m in metrics],
        pl.col("convergence_episode").is_not_null().sum().alias("n_converged"),
        pl.col("conv_window").max().alias("conv_window"),
    )
    rows = []
    for r in _order(g).iter_rows(named=True):
        # The paper's Table 3 is evaluated on Environment 2: its numbers go beside every row
        # evaluated there (the training task is a column of its own, so a policy trained on
        # Env1 and evaluated on Env2 is visibly not the paper's setting).
        paper = PAPER_TABLE3.get((r["algo"], r["variant"])) if r["eval_task"] == PAPER_TASK else None
        row = {"task": r["task"], "setting": r["setting"], "eval_task": r["eval_task"],
               "policy": policy_label(r["algo"], r["variant"]),
               "algo": r["algo"], "variant": r["variant"], "n_seeds": r["n_seeds"], "n_evaluated": r["n_evaluated"],
               "trials_min": r["trials_min"], "trials_max": r["trials_max"]}
        for i, (c, _, _) in enumerate(TABLE3_COLUMNS):
            row[c] = r[c]
            row["paper_" + c] = paper[i] if paper else None
        for c, _, _ in TABLE3_SUCCESS_COLUMNS:
            row[c] = r[c]
        row.update(success_ci_lo=None, success_ci_hi=None, success_iqm=None)
        if agg is not None and agg.height and r["success_pct"] is not None:
            a = agg.filter((pl.col("task") == r["task"]) & pl.col("setting").eq_missing(r["setting"])
                           & (pl.col("algo") == r["algo"]) & (pl.col("variant") == r["variant"])
                           & (pl.col("metric") == "success_pct"))
            if a.height == 1 and math.isclose(a["mean"][0], r["success_pct"], abs_tol=1e-9):
                row.update(success_ci_lo=a["ci_lo"][0], success_ci_hi=a["ci_hi"][0], success_iqm=a["iqm"][0])
        row["success_per_seed"] = " / ".join(f"{x:.1f}" for x in r["success_per_seed"])
        row["convergence_episode"] = r["convergence_episode"]
        row["n_converged"] = r["n_converged"]
        row["paper_convergence_episode"] = PAPER_CONVERGENCE.get((r["task"], r["algo"], r["variant"]))
        row["conv_window"] = r["conv_window"]
        row["conv_band_frac"] = params.band
        rows.append(row)
    schema = {"task": pl.String, "setting": pl.String, "eval_task": pl.String, "policy": pl.String, "algo": pl.String,
              "variant": pl.String, "n_seeds": pl.Int64, "n_evaluated": pl.Int64, "trials_min": pl.Int64,
              "trials_max": pl.Int64}
    for c, _, _ in TABLE3_COLUMNS:
        schema[c] = pl.Float64
        schema["paper_" + c] = pl.Float64
    for c, _, _ in TABLE3_SUCCESS_COLUMNS:
        schema[c] = pl.Float64
    schema.update(success_ci_lo=pl.Float64, success_ci_hi=pl.Float64, success_iqm=pl.Float64,
                  success_per_seed=pl.String)
    schema.update(convergence_episode=pl.Float64, n_converged=pl.Int64, paper_convergence_episode=pl.Int64,
                  conv_window=pl.Int64, conv_band_frac=pl.Float64)
    return pl.DataFrame(rows, schema=schema)


# ----------------------------------------------------------------------------------------
# rendering


def fmt(x, digits: int = 2) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    if isinstance(x, int):
        return str(x)
    return f"{x:.{digits}f}"


def markdown(df: pl.DataFrame) -> str:
    """A frame of strings as a GitHub Markdown table.

    Hand-written (8 lines) rather than polars' MARKDOWN printer: that one elides long
    cells/wide tables and panics above 65535 characters of width.
    """
    cols = df.columns
    cells = [[str(v).replace("|", "\\|") for v in row] for row in df.iter_rows()]
    widths = [max([len(c)] + [len(r[i]) for r in cells]) for i, c in enumerate(cols)]
    line = lambda vals: "| " + " | ".join(v.ljust(w) for v, w in zip(vals, widths)) + " |"  # noqa: E731
    return "\n".join([line(cols), "|" + "|".join("-" * (w + 2) for w in widths) + "|"] + [line(r) for r in cells])


def _success_ci(r: dict) -> str | None:
    """A table3 row's success CI as ``[lo, hi]``; None where it has none (one seed, no aggregate)."""
    lo, hi = r["success_ci_lo"], r["success_ci_hi"]
    return None if lo is None or math.isnan(lo) else f"[{lo:.1f}, {hi:.1f}]"


def _convergence(r: dict) -> str:
    """A table3 row's convergence episode, with how many seeds converged when not all did."""
    conv = r["convergence_episode"]
    return "–" if conv is None else f"{conv:.0f}" + (f" ({r['n_converged']}/{r['n_seeds']} conv.)"
                                                    if r["n_converged"] != r["n_seeds"] else "")


def paper_setting(t3: pl.DataFrame) -> pl.DataFrame:
    """The rows of a :func:`table3_beside_paper` frame in the paper's own setting: trained and evaluated on DynArmEnv2."""
    return t3.filter((pl.col("task") == PAPER_TASK) & (pl.col("eval_task") == PAPER_TASK)) if t3.height else t3


def table3_markdown(t3: pl.DataFrame, params: ConvergenceParams) -> str:
    cols: dict[str, list[str]] = {"Trained on": [], "Setting": [], "Evaluated on": [], "Policy": [], "Seeds": [],
                                  "Trials": []}
    for c, label, _ in TABLE3_COLUMNS:
        cols[label] = []
        if c == "success_pct":
            cols.update({"Success 95 % CI": [], "Success IQM": [], "Success % per seed": []})
        cols[label + " (paper)"] = []
    for _, label, _ in TABLE3_SUCCESS_COLUMNS:
        cols[label] = []
    cols["Convergence ep."] = []
    cols["Convergence ep. (paper)"] = []
    for r in t3.iter_rows(named=True):
        cols["Trained on"].append(r["task"] or "?")
        cols["Setting"].append(r["setting"] or "–")
        cols["Evaluated on"].append(r["eval_task"] or "?")
        cols["Policy"].append(r["policy"])
        cols["Seeds"].append(f"{r['n_evaluated']}/{r['n_seeds']}")
        lo, hi = r["trials_min"], r["trials_max"]
        cols["Trials"].append("–" if not hi else (str(hi) if lo == hi else f"{lo}–{hi}"))
        for c, label, d in TABLE3_COLUMNS:
            cols[label].append(fmt(r[c], d))
            if c == "success_pct":
                cols["Success 95 % CI"].append(_success_ci(r) or "–")
                cols["Success IQM"].append(fmt(r["success_iqm"], 2))
                cols["Success % per seed"].append(r["success_per_seed"] or "–")
            cols[label + " (paper)"].append(fmt(r["paper_" + c], d))
        for c, label, d in TABLE3_SUCCESS_COLUMNS:
            cols[label].append(fmt(r[c], d))
        cols["Convergence ep."].append(_convergence(r))
        cols["Convergence ep. (paper)"].append(fmt(r["paper_convergence_episode"]))
    body = markdown(pl.DataFrame(cols)) if t3.height else "_no runs_"
    windows = sorted({w for w in t3["conv_window"].drop_nulls().to_list()}) if t3.height else []
    return "\n".join([
        "# Table 3 — evaluation results (ours beside the paper's)",
        "",
        body,
        "",
        "Ours: mean over seeds of each run's evaluation (Seeds = evaluated runs / runs; Trials = evaluation "
        "trials per run); success also with the 95 % percentile bootstrap CI of that mean over seeds and the "
        "interquartile mean (as aggregate.md; an interval needs two seeds), and every seed's own value in seed order "
        "(Wilson intervals per run in runs.md). Average reward = mean "
        "episode return; variances are population variances (ddof = 0, as eval/results.json) over a run's "
        "trials; the first four of our columns are over all trials (successful or not), the (succ.) columns over "
        "the successful trials only — the paper's variances fit the latter (docs/suite.md). Paper: Table 3 (policies trained and "
        "evaluated on DynArmEnv2, 500 trials), shown beside every row evaluated on DynArmEnv2; convergence "
        "from the paper's §4.2 (read off its Figure 7) for the training task.",
        "",
        SETTING_NOTE,
        "",
        params.describe(windows[0] if len(windows) == 1 else None)
        + (f" Windows used: {', '.join(map(str, windows))}." if len(windows) > 1 else ""),
        "",
    ])


def table3_paper_markdown(t3: pl.DataFrame) -> str:
    """The paper's own setting only (:func:`paper_setting`) in a table narrow enough to read:
    success with its CI, IQM and seeds; reward and steps over all trials and over successes,
    each beside the paper's; convergence. The same numbers as ``table3``."""
    rows = paper_setting(t3)
    cols: dict[str, list[str]] = {k: [] for k in (
        "Setting", "Policy", "Seeds", "Success % [95 % CI]", "IQM", "per seed", "paper",
        "Avg reward: all / succ. (paper)", "Reward var: all / succ. (paper)", "Avg steps: all / succ. (paper)",
        "Step var: all / succ. (paper)", "Convergence ep. (paper)")}
    for r in rows.iter_rows(named=True):
        ci = _success_ci(r)
        cols["Setting"].append(r["setting"] or "–")
        cols["Policy"].append(r["policy"])
        cols["Seeds"].append(f"{r['n_evaluated']}/{r['n_seeds']}")
        cols["Success % [95 % CI]"].append(fmt(r["success_pct"], 1) + (f" {ci}" if ci else ""))
        cols["IQM"].append(fmt(r["success_iqm"], 1))
        cols["per seed"].append(r["success_per_seed"] or "–")
        cols["paper"].append(fmt(r["paper_success_pct"], 2))
        for label, c, d in (("Avg reward", "return", 2), ("Reward var", "return", 1), ("Avg steps", "steps", 1),
                            ("Step var", "steps", 1)):
            stat = "var" if "var" in label else "mean"
            cols[f"{label}: all / succ. (paper)"].append(
                f"{fmt(r[f'{c}_{stat}'], d)} / {fmt(r[f'{c}_success_{stat}'], d)} ({fmt(r[f'paper_{c}_{stat}'], d)})")
        cols["Convergence ep. (paper)"].append(f"{_convergence(r)} ({fmt(r['paper_convergence_episode'])})")
    body = markdown(pl.DataFrame(cols)) if rows.height else "_no runs trained and evaluated on DynArmEnv2_"
    return "\n".join([
        "# Table 3 in the paper's setting: trained and evaluated on DynArmEnv2",
        "",
        body,
        "",
        "The rows of table3.md trained on DynArmEnv2 (every column there; the definitions are its notes): success "
        "as the mean over seeds with its 95 % bootstrap CI over seeds, its IQM and every seed in seed order; "
        "average reward and steps and their variances over all trials, then over successful trials only, then the "
        "paper's Table 3 in brackets; convergence episode (mean over the seeds that converged), the paper's in brackets.",
        "",
    ])


def _compute_total(per_run: pl.DataFrame) -> str:
    if "train_hours" not in per_run.columns or per_run["train_hours"].drop_nulls().len() == 0:
        return "Compute: no training wall clock recorded."
    hours, steps = per_run["train_hours"].drop_nulls(), per_run["train_env_steps"].drop_nulls()
    return (f"Compute: {per_run.height} runs, {int(steps.sum()):,} training env steps, "
            f"{hours.sum():.1f} h of training wall clock in all.")


def runs_markdown(per_run: pl.DataFrame, params: ConvergenceParams) -> str:
    spec = [
        ("run", "Run", None), ("setting", "Setting", None), ("seed", "Seed", None), ("n_trials", "Trials", None),
        ("success_pct", "Success %", 2), ("success_ci", "Wilson 95 %", None),
        ("return_mean", "Avg reward", 3), ("return_var", "Reward var", 3),
        ("steps_mean", "Avg steps", 2), ("steps_var", "Step var", 2),
        ("collision_pct", "Collision %", 2), ("timeout_pct", "Timeout %", 2),
        ("path_length_m", "Path (m)", 3), ("jerk_ms", "Jerk² (rad²/s⁶)", 1),
        ("clearance_min_m", "Min clearance (m)", 3),
        ("train_episodes", "Train eps", None), ("convergence_episode", "Conv. ep.", None),
        ("final_return", "Final return", 3),
        ("train_env_steps", "Env steps", None), ("train_hours", "Train h", 2),
    ]
    cols: dict[str, list[str]] = {label: [] for _, label, _ in spec}
    for r in _order(per_run).iter_rows(named=True):
        for key, label, d in spec:
            if key == "success_ci":
                v = "–" if r["success_ci_lo"] is None else f"[{r['success_ci_lo']:.1f}, {r['success_ci_hi']:.1f}]"
            else:
                v = r[key]
                v = "–" if v is None else (str(v) if d is None else fmt(v, d))
            cols[label].append(v)
    body = markdown(pl.DataFrame(cols)) if per_run.height else "_no runs_"
    return "\n".join([
        "# Per-run statistics",
        "",
        body,
        "",
        "From each run's evaluation split (one trial per scenario; the latest file wins if evaluated twice). "
        "Path: end-effector polyline from FK(q[0]) through ee_pos of every step, mean over trials. "
        "Jerk²: mean squared joint jerk, forward third difference of [q[0], q_next...] with dt = task.dt, "
        "mean over trials with ≥ 3 steps. Min clearance: smallest d_obs over all trials. Wilson: 95 % score "
        "interval on the success rate. Variances: population (ddof = 0, as eval/results.json). "
        "Env steps: training steps taken; Train h: the trainer's wall clock over the whole run (resumes "
        "included, evaluation not), on whatever machine and beside whatever else ran there.",
        "",
        _compute_total(per_run),
        "",
        SETTING_NOTE,
        "",
        params.describe(),
        "",
    ])


def aggregate_markdown(agg: pl.DataFrame, params: ConvergenceParams, reps: int) -> str:
    metrics = [m for m in METRIC_LABEL if m in set(agg["metric"].to_list())] if agg.height else []
    cols: dict[str, list[str]] = {"Task": [], "Setting": [], "Policy": [], "Metric": [], "n": [],
                                  "Mean [95 % CI]": [], "IQM": []}
    agg = with_setting(agg)
    for key, _ in _order(agg.select("task", "setting", "algo", "variant").unique()).group_by(
            ["task", "setting", "algo", "variant"], maintain_order=True):
        task, setting, algo, variant = key
        g = agg.filter((pl.col("task").eq_missing(task)) & (pl.col("setting").eq_missing(setting))
                       & (pl.col("algo").eq_missing(algo)) & (pl.col("variant").eq_missing(variant)))
        for m in metrics:
            r = g.filter(pl.col("metric") == m)
            if r.height == 0:
                continue
            r = r.row(0, named=True)
            d = 0 if m == "convergence_episode" else (1 if m == "jerk_ms" else 3)
            ci = "" if r["ci_lo"] is None or math.isnan(r["ci_lo"]) else f" [{fmt(r['ci_lo'], d)}, {fmt(r['ci_hi'], d)}]"
            cols["Task"].append(task or "?")
            cols["Setting"].append(setting or "–")
            cols["Policy"].append(policy_label(algo, variant))
            cols["Metric"].append(METRIC_LABEL.get(m, m))
            cols["n"].append(str(r["n"]))
            cols["Mean [95 % CI]"].append(fmt(r["mean"], d) + ci)
            cols["IQM"].append(fmt(r["iqm"], d))
    body = markdown(pl.DataFrame(cols)) if cols["Task"] else "_no runs_"
    return "\n".join([
        "# Across seeds",
        "",
        body,
        "",
        f"n = runs (seeds) with that metric. Mean over seeds with a 95 % percentile bootstrap CI ({reps} "
        "resamples of the seeds, stratified by task, seeded numpy Generator; no CI for n = 1). IQM = "
        "interquartile mean over seeds (scipy trim_mean, 25 % cut each side). rliable's methods, "
        "reimplemented in tools/stats.py.",
        "",
        SETTING_NOTE,
        "",
        params.describe(),
        "",
    ])


def improvement_markdown(poi: pl.DataFrame, params: ConvergenceParams, reps: int) -> str:
    cols: dict[str, list[str]] = {"Task": [], "Setting": [], "Algorithm": [], "Metric": [],
                                  "n (improved / traditional)": [], "P(improved better) [95 % CI]": []}
    for r in with_setting(poi).iter_rows(named=True):
        ci = "" if r["ci_lo"] is None or math.isnan(r["ci_lo"]) else f" [{r['ci_lo']:.2f}, {r['ci_hi']:.2f}]"
        cols["Task"].append(r["task"])
        cols["Setting"].append(r["setting"] or "–")
        cols["Algorithm"].append(ALGO_LABEL.get(r["algo"], r["algo"]))
        lower = not AGG_METRICS.get(r["metric"], True)
        cols["Metric"].append(METRIC_LABEL.get(r["metric"], r["metric"]) + (" (lower is better)" if lower else ""))
        cols["n (improved / traditional)"].append(f"{r['n_better']} / {r['n_worse']}")
        cols["P(improved better) [95 % CI]"].append(f"{r['p_improvement']:.2f}{ci}")
    body = markdown(pl.DataFrame(cols)) if poi.height else ("_no metric has values for both the improved and the "
                                                             "traditional variant (of the same task, setting and "
                                                             "algorithm)_")
    return "\n".join([
        "# Probability of improvement (improved over traditional)",
        "",
        body,
        "",
        "P(X > Y) over per-seed scores = Mann–Whitney U / (m·n), ties counting ½ (for lower-is-better "
        "metrics, P(X < Y)); 'all' rows average over the tasks of one setting. 95 % percentile bootstrap CI "
        f"({reps} resamples, the seeds of each variant resampled independently within each task). Improved runs "
        "are compared only with traditional runs of the same task, setting and algorithm.",
        "",
        SETTING_NOTE,
        "",
        params.describe(),
        "",
    ])


def write_csv(df: pl.DataFrame, path: Path) -> Path:
    df.write_csv(path, float_precision=6)
    return path


TABLE_NAMES = ("table3", "table3_paper", "runs", "aggregate", "improvement")
TABLE_FILES = tuple(f"{name}.{ext}" for name in TABLE_NAMES for ext in ("md", "csv"))  # what write_tables writes


def write_tables(per_run: pl.DataFrame, agg: pl.DataFrame, poi: pl.DataFrame, out: Path,
                 params: ConvergenceParams, reps: int) -> list[Path]:
    """Write table3 / runs / aggregate / improvement as .md and .csv; return the paths."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t3 = table3_beside_paper(per_run, params, agg)
    written = []
    for name, (df, md) in zip(TABLE_NAMES, [
        (t3, table3_markdown(t3, params)),
        (paper_setting(t3), table3_paper_markdown(t3)),
        (_order(per_run), runs_markdown(per_run, params)),
        (_order(agg), aggregate_markdown(agg, params, reps)),
        (poi, improvement_markdown(poi, params, reps)),
    ], strict=True):
        p = out / f"{name}.md"
        p.write_text(md)
        written += [p, write_csv(df, out / f"{name}.csv")]
    return written
