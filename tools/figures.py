"""Figures (PNG, matplotlib Agg) from loaded runs.

* ``fig7_returns_<task>.png`` — training return per episode of the variants, one panel per
  training setting and algorithm (paper Figure 7): each run's return smoothed like the convergence statistic, the
  mean over seeds and its 95 % bootstrap band; one seed: no band, "n=1" in the legend.
* ``success_rate_<task>.png`` — training success rate (%, same smoothing).
* ``rate_beta_<task>.png`` — guidance rate and adaptive-reward β (episode mean) over training.
* ``fig9_paths_<task>_scenario<k>.png`` — end-effector and obstacle-centre paths of one
  evaluation scenario in the x–y plane, one panel per algorithm × variant (paper Figure 9).

Runs of different training settings (``dynarm.tools.settings.setting_of``) are never pooled: the
curve figures have one panel per (setting, algorithm), named in its title, with a line per
variant (colour by variant, legend "Improved (n=3)") and one y scale per quantity across
panels; the path figure has one row of panels per (setting, algorithm).
"""

from __future__ import annotations

import textwrap
from pathlib import Path
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")  # headless: no display on the machines that run this
import matplotlib.pyplot as plt
import numpy as np
import polars as pl
import torch
from matplotlib.patches import Circle

from dynarm.arm import ee_position, forward_kinematics
from .settings import setting_order
from .stats import ConvergenceParams, effective_window, smooth, with_setting
from .tables import ALGO_LABEL, VARIANT_LABEL, VARIANT_ORDER, policy_label

VARIANT_COLOR = {"traditional": "tab:red", "guidance_only": "tab:orange", "reward_only": "tab:green",
                 "improved": "tab:blue"}
OBSTACLE_RADIUS = 0.075  # m (diameter 0.15 m); used only when a run's config lacks it
GRID_POINTS = 300  # curves are drawn (and bootstrapped) on at most this many episodes
BAND_REPS = 1000

plt.rcParams.update({"figure.dpi": 110, "axes.grid": True, "grid.alpha": 0.3, "font.size": 10})


def _variants(df: pl.DataFrame) -> list[str]:
    present = set(df["variant"].drop_nulls().unique().to_list())
    return [v for v in VARIANT_ORDER if v in present] + sorted(present - set(VARIANT_ORDER))


def _settings(df: pl.DataFrame) -> list[str | None]:
    """The settings present (plain ``paper`` first, as the tables)."""
    return sorted(df["setting"].unique().to_list(), key=setting_order)


def _algos(df: pl.DataFrame) -> list[str]:
    present = set(df["algo"].drop_nulls().unique().to_list())
    return [a for a in ("sac", "ddpg") if a in present] + sorted(present - {"sac", "ddpg"})


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in str(name))


def common_window(train: pl.DataFrame, params: ConvergenceParams) -> int:
    """One smoothing window for every curve of a figure, so curves stay comparable: the
    convergence window, shrunk for the shortest run as the convergence statistic does."""
    n = train.group_by("run").len()["len"].to_list()
    return min((effective_window(int(k), params) for k in n), default=params.window)


def group_curve(train: pl.DataFrame, column: str, window: int, *, scale: float = 1.0,
                smoothed: bool = True, rng: np.random.Generator | None = None):
    """Mean over runs of each run's smoothed ``column`` on a common episode grid.

    Returns (x, mean, lo, hi, n_runs); lo/hi are None with one run.
    """
    per_run = []
    for _, g in train.group_by("run", maintain_order=True):
        g = g.sort("episode")
        x = g["episode"].to_numpy().astype(float)
        y = g[column].cast(pl.Float64).to_numpy() * scale
        if x.size == 0:
            continue
        per_run.append((x, smooth(y, window) if smoothed else y))
    if not per_run:
        return None
    lo_x = min(x[0] for x, _ in per_run)
    hi_x = max(x[-1] for x, _ in per_run)
    grid = np.unique(np.round(np.linspace(lo_x, hi_x, GRID_POINTS)))
    # NaN outside a run's own range: runs of different lengths average where they exist.
    Y = np.vstack([np.interp(grid, x, y, left=np.nan, right=np.nan) for x, y in per_run])
    with np.errstate(all="ignore"), _quiet():
        mean = np.nanmean(Y, axis=0)
        if len(per_run) < 2:
            return grid, mean, None, None, 1
        rng = rng if rng is not None else np.random.default_rng(0)
        idx = rng.integers(0, len(per_run), size=(BAND_REPS, len(per_run)))
        boot = np.nanmean(Y[idx], axis=1)  # (reps, grid)
        lo, hi = np.nanpercentile(boot, [2.5, 97.5], axis=0)
    return grid, mean, lo, hi, len(per_run)


class _quiet:
    """Silence numpy's 'mean of empty slice' where a grid point has no run."""

    def __enter__(self):
        import warnings

        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("ignore", category=RuntimeWarning)

    def __exit__(self, *a):
        self._w.__exit__(*a)


def _curve_panels(train: pl.DataFrame) -> tuple[list[tuple[str | None, str, int, int]], int, int]:
    """The panels of a curves figure, one per (setting, algorithm) present, as
    (setting, algo, grid row, grid column), and the grid's size. Several algorithms: a row
    per setting, a column per algorithm (a setting's SAC and DDPG side by side); one
    algorithm: the settings wrapped into up to three columns."""
    settings, algos = _settings(train), _algos(train)
    present = [(s, a) for s in settings for a in _algos(train.filter(pl.col("setting").eq_missing(s)))]
    if len(algos) > 1:
        panels = [(s, a, settings.index(s), algos.index(a)) for s, a in present]
        return panels, len(settings), len(algos)
    ncols = min(3, len(present))
    return [(s, a, *divmod(k, ncols)) for k, (s, a) in enumerate(present)], -(-len(present) // ncols), ncols


def _curves_figure(train: pl.DataFrame, task: str, rows: Sequence[tuple[str, str, float, bool]], title: str,
                   params: ConvergenceParams, path: Path) -> Path:
    train = with_setting(train)
    window = common_window(train, params)
    panels, grid_rows, grid_cols = _curve_panels(train)
    # each panel is len(rows) axes stacked (one per quantity), so the figure has
    # grid_rows * len(rows) rows of axes; runs of different settings are never averaged
    # constrained layout leaves room for the figure title above the panels' own titles
    fig, axes = plt.subplots(grid_rows * len(rows), grid_cols, figsize=(5.6 * grid_cols, 3.4 * grid_rows * len(rows)),
                             squeeze=False, layout="constrained")
    used = set()
    for setting, algo, r, c in panels:
        b = train.filter(pl.col("setting").eq_missing(setting) & (pl.col("algo") == algo))
        for i, (column, ylabel, scale, smoothed) in enumerate(rows):
            ax = axes[r * len(rows) + i][c]
            used.add((r * len(rows) + i, c))
            for v in _variants(b):
                curve = group_curve(b.filter(pl.col("variant") == v), column, window, scale=scale, smoothed=smoothed)
                if curve is None:
                    continue
                x, m, lo, hi, n = curve
                color = VARIANT_COLOR.get(v)
                ax.plot(x, m, color=color, lw=1.6, label=f"{VARIANT_LABEL.get(v, v)} (n={n})")
                if lo is not None:
                    ax.fill_between(x, lo, hi, color=color, alpha=0.2, lw=0)
            ax.set_ylabel(ylabel)
            if i == 0:
                where = f" ({setting})" if setting else ""
                ax.set_title(textwrap.fill(f"{task}{where} — {ALGO_LABEL.get(algo, algo)}", width=60), fontsize=9)
            ax.set_xlabel("training episode")
            ax.legend(loc="best", fontsize=8)
    for i in range(len(rows)):  # one y scale per quantity, so panels compare at a glance
        quantity = [axes[r][c] for r, c in used if r % len(rows) == i]
        lims = [ax.get_ylim() for ax in quantity]
        for ax in quantity:
            ax.set_ylim(min(lo for lo, _ in lims), max(hi for _, hi in lims))
    for r in range(grid_rows * len(rows)):
        for c in range(grid_cols):
            if (r, c) not in used:
                axes[r][c].set_visible(False)
    # wrapped to the figure's width, so a one-panel figure does not cut its title off
    fig.suptitle(textwrap.fill(title, width=int(12 * fig.get_figwidth())), fontsize=9)
    fig.savefig(path)
    plt.close(fig)
    return path


def _smoothing_note(train: pl.DataFrame, params: ConvergenceParams) -> str:
    return (f"trailing mean over {common_window(train, params)} episodes; line: mean over seeds; "
            f"band: 95 % bootstrap CI of that mean (none\u00a0for\u00a0n=1)")  # no-break spaces: the wrap keeps it whole


# The files the figures go to, per task (and scenario); ``task="*", k="*"`` gives their globs.
FIGURE_FILES = {"returns": "fig7_returns_{task}.png", "success": "success_rate_{task}.png",
                "rate_beta": "rate_beta_{task}.png", "paths": "fig9_paths_{task}_scenario{k}.png"}


def training_figures(episodes: pl.DataFrame, out: Path, params: ConvergenceParams = ConvergenceParams()) -> list[Path]:
    """Figure 7 (returns), success rate, and rate/β over training, one file each per task."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    train = episodes.filter(pl.col("split") == "train")
    written = []
    for (task,), t in train.group_by(["task"], maintain_order=True):
        task = task or "unknown_task"
        note = _smoothing_note(t, params)
        written.append(_curves_figure(t, task, [("return", "episode return (sum of rewards)", 1.0, True)],
                                      f"Training return (Figure 7); {note}", params,
                                      out / FIGURE_FILES["returns"].format(task=_safe(task))))
        written.append(_curves_figure(t, task, [("success", "success rate (%)", 100.0, True)],
                                      f"Training success rate; {note}", params,
                                      out / FIGURE_FILES["success"].format(task=_safe(task))))
        written.append(_curves_figure(t, task, [("rate", "guidance rate (0 = IK only, 1 = policy only)", 1.0, False),
                                                ("beta_mean", "β, episode mean (1 = task reward only)", 1.0, True)],
                                      f"Exploration-guidance rate (per episode, unsmoothed) and adaptive-reward β "
                                      f"over training; β: {note}",
                                      params, out / FIGURE_FILES["rate_beta"].format(task=_safe(task))))
    return written


def pick_scenario(eval_steps: pl.DataFrame) -> int | None:
    """The smallest scenario every policy (task/setting/algo/variant) of a task has recorded."""
    if eval_steps.height == 0:
        return None
    per = with_setting(eval_steps).group_by("task", "setting", "algo", "variant").agg(pl.col("scenario").unique())
    common = None
    for s in per["scenario"].to_list():
        common = set(s) if common is None else common & set(s)
    pool = common if common else set(eval_steps["scenario"].unique().to_list())
    return int(min(pool)) if pool else None


def path_figures(eval_steps: pl.DataFrame, eval_episodes: pl.DataFrame, out: Path,
                 scenario: int | None = None, radius_by_run: dict[str, float] | None = None,
                 eval_task_by_run: dict[str, str] | None = None) -> list[Path]:
    """Figure 9: x–y paths of one evaluation scenario, per task; panels (setting, algo) × variant
    (one row per algorithm and training setting: settings are never mixed in one panel).

    Each panel shows the lowest-seed run of that policy which recorded the scenario.
    ``radius_by_run``: obstacle radius (m) of each run's evaluation scene;
    ``eval_task_by_run``: the task each run was evaluated on (named in the title).
    """
    eval_task_by_run = eval_task_by_run or {}
    radius_by_run = radius_by_run or {}
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for (task,), t in with_setting(eval_steps).group_by(["task"], maintain_order=True):
        k = scenario if scenario is not None else pick_scenario(t)
        if k is None:
            continue
        t = t.filter(pl.col("scenario") == k)
        if t.height == 0:
            continue
        settings, variants = _settings(t), _variants(t)
        panel_rows = [(s, a) for s in settings for a in _algos(t.filter(pl.col("setting").eq_missing(s)))]
        fig, axes = plt.subplots(len(panel_rows), len(variants),
                                 figsize=(max(7.0, 4.2 * len(variants)), 4.0 * len(panel_rows) + 1.0), squeeze=False)
        for i, (setting, algo) in enumerate(panel_rows):
            for j, v in enumerate(variants):
                ax = axes[i][j]
                p = t.filter(pl.col("setting").eq_missing(setting) & (pl.col("algo") == algo) & (pl.col("variant") == v))
                if p.height == 0:
                    ax.set_visible(False)
                    continue
                seed = p["seed"].min()
                p = p.filter(pl.col("seed").eq_missing(seed))
                # if evaluated twice, the latest file (as in the statistics)
                p = p.filter(pl.col("file_index") == p["file_index"].max()).sort("step")
                _draw_paths(ax, p, radius_by_run.get(p["run"][0]) or OBSTACLE_RADIUS)
                ep = eval_episodes.filter((pl.col("run") == p["run"][0]) & (pl.col("scenario") == k)
                                          & (pl.col("file_index") == p["file_index"][0]))
                outcome = ""
                if ep.height:
                    e = ep.row(0, named=True)
                    outcome = ("success" if e["success"] else "collision" if e["collision"] else "timeout") + \
                        f", {e['length']} steps"
                where = f" ({setting})" if len(settings) > 1 and setting else ""
                ax.set_title(f"{policy_label(algo, v)}{where}, seed {seed}\n{outcome}", fontsize=9)
                ax.set_xlabel("x (m)")
                ax.set_ylabel("y (m)")
                ax.set_aspect("equal", adjustable="datalim")
        handles, labels = axes.flat[0].get_legend_handles_labels()
        for ax in axes.flat:
            if ax.get_visible():
                handles, labels = ax.get_legend_handles_labels()
                break
        # columns so the legend fits the figure's width (a one-panel figure is narrow)
        ncol = max(2, min(len(labels), 2 * len(variants)))
        rows = -(-len(labels) // ncol)
        fig.legend(handles, labels, loc="lower center", ncol=ncol, fontsize=8)
        ev = sorted({eval_task_by_run.get(r) or "?" for r in t["run"].unique().to_list()})
        trained = f"{task} ({settings[0]})" if len(settings) == 1 and settings[0] else task
        title = (f"Trained on {trained}, evaluated on {'/'.join(ev)}: scenario {k}, paths in the x–y plane "
                 f"(Figure 9); obstacle outline dashed at the start, solid at the end")
        fig.suptitle(textwrap.fill(title, width=int(12 * fig.get_figwidth())), fontsize=9)
        # room for the legend and the title in inches (as a one-row figure has), however many rows
        h = fig.get_figheight()
        fig.tight_layout(rect=(0, (0.175 * rows + 0.1) / h, 1, 1 - 0.35 / h))
        path = out / FIGURE_FILES["paths"].format(task=_safe(task), k=k)
        fig.savefig(path)
        plt.close(fig)
        written.append(path)
    return written


def _draw_paths(ax, p: pl.DataFrame, radius: float) -> None:
    draw_paths(ax, np.array(p["q"].to_numpy()[0]), p["ee_pos"].to_numpy(), p["obstacle_pos"].to_numpy(),
               p["target_pos"].to_numpy()[-1], radius)


def draw_paths(ax, q0: np.ndarray, ee_pos: np.ndarray, obstacle_pos: np.ndarray, target: np.ndarray,
               radius: float) -> None:
    """One episode's Figure 9 panel in the x–y plane: the end effector's path from the start
    configuration ``q0`` (6,) through every step's ``ee_pos`` (T, 3), the two cylinders' centres
    ``obstacle_pos`` (T, 2, 3) with their outlines at the start and the end, the ``target`` (3,)."""
    start = ee_position(forward_kinematics(torch.as_tensor(np.array([q0]), dtype=torch.float64))).numpy()[0]
    ee = np.vstack([start, ee_pos])
    obs = obstacle_pos
    for o, color, name in [(0, "tab:red", "obstacle 1 centre"), (1, "hotpink", "obstacle 2 centre")]:
        # dashed circle: the obstacle's outline at the start, solid: at the end
        ax.plot(obs[:, o, 0], obs[:, o, 1], color=color, lw=1.5, label=name)
        ax.add_patch(Circle(obs[0, o, :2], radius, fill=False, ls="--", color=color, lw=0.8))
        ax.add_patch(Circle(obs[-1, o, :2], radius, fill=False, color=color, lw=1.0))
    ax.plot(ee[:, 0], ee[:, 1], color="tab:blue", lw=1.8, label="end effector")
    ax.plot(*ee[0, :2], "o", color="tab:blue", ms=7, label="start")
    ax.plot(*ee[-1, :2], "x", color="tab:blue", ms=7, mew=2, label="end")
    ax.plot(*target[:2], "*", color="red", ms=13, label="target")
