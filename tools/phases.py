"""Print a run's training curve in phases: per window of episodes, the success, collision
and timeout rates, mean length and return, the SAC temperature, the critics' mean Q and TD
loss, and the closest approach to an obstacle — the numbers behind "it learned the crash, then escaped it".

    python -m dynarm.tools.phases RUN... [--window 250] [--at 0,500,1000,...]
    python -m dynarm.tools.phases RUN... --dips [--trail 150]
    python -m dynarm.tools.phases datasets/<run>... --by-scene [--window 250]
    python -m dynarm.tools.phases datasets/<run>... --actions [--window 250]

``--by-scene`` (datasets only: needs the recorded steps): the same windows split by where the
episode's cylinders started — at the task's nominal centres (the paper's scene) or placed
elsewhere (``obstacles.train_placement=between``).

``--actions`` (datasets only): per window, what the actor did at each training step — the
mean size of its action |a| (the norm over the six joints, actions in [-1, 1]), the mean
executed joint speed |qdot| (rad/s), and the median cosine between the action and the IK
velocity qdot_inv (1: the actor points where IK would; a collapse that stalls short of the
target shows as small actions turned away from it).

``--dips``: one line per run instead: the first episode its trailing training success
reaches 90 %, the lowest it falls to after that (a collapse shows here), its last value, and
the largest fall from an earlier peak wherever it happens (from → to, and the episode it
bottoms out, counting peaks from episode 500 on, after the guided runs' hand-off from the
guidance to the actor: a collapse before the run first reaches 90 % shows only here).

RUN: a dataset (``datasets/<run>``) or an exported run (``results/runs/<group>/<run>``).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import polars as pl

from dynarm import cli

from .load import load
from .mcap_file import LoadError


def phases(episodes: pl.DataFrame, metrics: pl.DataFrame, starts: list[int], window: int) -> pl.DataFrame:
    """One row per window [start, start + window) of training episodes."""
    rows = []
    for lo in starts:
        e = episodes.filter(pl.col("episode").is_between(lo, lo + window, closed="left"))
        if e.height == 0:
            continue
        m = metrics.filter(pl.col("episode").is_between(lo, lo + window, closed="left"))
        alpha, q, loss = (_metric(m, k) for k in ("alpha", "q_mean", "critic_loss"))
        rows.append({
            "episodes": f"{lo}–{lo + window - 1}",
            "success %": 100.0 * e["success"].mean(),
            "collision %": 100.0 * e["collision"].mean(),
            "timeout %": 100.0 * e["timeout"].mean(),
            "length": e["length"].mean(),
            "return": e["return"].mean(),
            "alpha": alpha.mean() if alpha.len() else None,  # SAC's temperature (none for DDPG)
            "Q mean": q.mean() if q.len() else None,  # the critics' mean estimate on the sampled batches
            "critic loss": loss.mean() if loss.len() else None,  # the critics' TD loss on those batches
            "d_obs min": e["d_obs_min"].mean(),
        })
    return pl.DataFrame(rows)


def _metric(metrics: pl.DataFrame, name: str) -> pl.Series:
    """A metrics column without its nulls (empty where the algorithm has no such metric)."""
    return metrics[name].drop_nulls() if name in metrics.columns else pl.Series([], dtype=pl.Float64)


def scene_kind(steps: pl.DataFrame, centres) -> pl.DataFrame:
    """(episode, scene): "nominal" where the episode's first step has the cylinders at
    ``centres`` (2 x 3, to 1e-4 m), else "placed"."""
    first = steps.sort("episode", "step").group_by("episode", maintain_order=True).first()
    pos = first["obstacle_pos"].to_numpy()  # (E, 2, 3)
    at = np.abs(pos - np.asarray(centres, dtype=float)[None]).max(axis=(1, 2)) <= 1e-4
    return pl.DataFrame({"episode": first["episode"], "scene": np.where(at, "nominal", "placed")})


def actions(steps: pl.DataFrame, starts: list[int], window: int) -> pl.DataFrame:
    """One row per window of training episodes: mean |a|, mean |qdot| and the median cosine
    of a and qdot_inv over the window's steps (steps where either is zero are left out of the
    cosine)."""
    rows = []
    for lo in starts:
        s = steps.filter(pl.col("episode").is_between(lo, lo + window, closed="left"))
        if s.height == 0:
            continue
        a, qdot, ik = (np.asarray(s[k].to_list(), dtype=float) for k in ("action", "qdot", "qdot_inv"))
        na, nik = np.linalg.norm(a, axis=1), np.linalg.norm(ik, axis=1)
        ok = (na > 0) & (nik > 0)
        cos = (a[ok] * ik[ok]).sum(1) / (na[ok] * nik[ok])
        rows.append({"episodes": f"{lo}–{lo + window - 1}", "steps": s.height, "|a|": na.mean(),
                     "|qdot| rad/s": np.linalg.norm(qdot, axis=1).mean(),
                     "cos(a, qdot_inv)": float(np.median(cos)) if cos.size else None})
    return pl.DataFrame(rows)


def dips(episodes: pl.DataFrame, trail: int, reach: float = 0.9, fall_after: int = 500) -> dict:
    """First episode the trailing-``trail`` success mean reaches ``reach``, the lowest it falls
    to afterwards, and its final value (fractions; None where never reached); and the largest
    fall from an earlier peak ("from", "to", "at": the peak, the bottom and the bottom's
    episode), which also catches a collapse before ``reach`` is reached. Only peaks from
    episode ``fall_after`` on count: the guided runs' first few hundred episodes succeed
    under the guidance and fall when the actor takes over, a hand-off rather than a collapse."""
    s = episodes.sort("episode")["success"].cast(pl.Float64).rolling_mean(trail)
    ep = episodes.sort("episode")["episode"]
    hit = (s >= reach).arg_true()
    first = int(hit[0]) if hit.len() else None
    v = s.fill_null(np.nan).to_numpy().copy()
    v[ep.to_numpy() < fall_after] = np.nan
    peak = np.fmax.accumulate(v)  # the highest trailing mean so far (NaN before fall_after and the first full window)
    fall = np.nan_to_num(peak - v, nan=-1.0)
    bottom = int(np.argmax(fall))
    d = {"first": None if first is None else int(ep[first]), "worst after": None if first is None else s[first:].min(),
         "final": s[-1], "fall": None, "from": None, "to": None, "at": None}
    if not np.isnan(v[bottom]):  # else no full window from fall_after on
        d.update({"fall": float(fall[bottom]), "from": float(peak[bottom]), "to": float(v[bottom]), "at": int(ep[bottom])})
    return d


@cli.entry_point(bad_input=(LoadError,))
def main(argv: list[str] | None = None) -> int:
    ap = cli.OneLineParser(prog="python -m dynarm.tools.phases", description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--window", type=int, default=250, help="episodes per row (default 250)")
    ap.add_argument("--at", default=None, help="comma-separated first episodes of the rows (default: every window)")
    ap.add_argument("--by-scene", action="store_true",
                    help="split the windows by where the cylinders started (datasets only)")
    ap.add_argument("--actions", action="store_true",
                    help="per window: action size, executed speed, alignment with IK (datasets only)")
    ap.add_argument("--dips", action="store_true", help="one line per run: first >= 90 %% success, worst dip after, final, largest fall")
    ap.add_argument("--trail", type=int, default=150, help="--dips: trailing window, episodes (default 150)")
    a = ap.parse_args(argv)
    if a.window < 1 or a.trail < 1:
        raise cli.BadInput("--window and --trail must be >= 1")
    try:
        starts = None if a.at is None else [int(x) for x in a.at.split(",")]
    except ValueError:
        raise cli.BadInput(f"--at must be comma-separated integers, got {a.at!r}") from None
    tables = ["episodes", "metrics"] + (["steps"] if a.by_scene or a.actions else [])
    ds = load([str(r) for r in a.runs], tables={"train": tables}, progress=False)
    for e in ds.errors:
        cli.print_error(e)
    if not ds.infos:
        return cli.BAD_INPUT
    with pl.Config(tbl_rows=-1, tbl_cols=-1, float_precision=2, tbl_hide_dataframe_shape=True,
                   tbl_hide_column_data_types=True, tbl_formatting="MARKDOWN", fmt_str_lengths=120,
                   tbl_width_chars=250):
        if a.dips:
            rows = []
            for name in sorted(ds.infos):
                ep = ds.episodes.filter((pl.col("run") == name) & (pl.col("split") == "train"))
                if ep.height >= a.trail:
                    d = dips(ep, a.trail)
                    rows.append({"run": name, "setting": ds.infos[name].setting,
                                 "first >= 90 % at": d["first"],
                                 "worst after %": None if d["worst after"] is None else 100 * d["worst after"],
                                 "final %": 100 * d["final"],
                                 "largest fall %": None if d["fall"] is None else f"{100 * d['from']:.1f} → {100 * d['to']:.1f}",
                                 "fall at": d["at"]})
            print(pl.DataFrame(rows))
            return 2 if ds.errors else 0
        failed = False  # a run this mode cannot show: said on stderr, and a non-zero exit
        for name in sorted(ds.infos):
            ep = ds.episodes.filter((pl.col("run") == name) & (pl.col("split") == "train")).sort("episode")
            me = ds.metrics.filter(pl.col("run") == name).sort("episode")
            if ep.height == 0:
                print(f"error: {name}: no training episodes", file=sys.stderr)
                failed = True
                continue
            at = starts if starts is not None else list(range(0, int(ep["episode"].max()) + 1, a.window))
            if not (a.by_scene or a.actions):
                print(f"\n{name} ({ds.infos[name].setting})\n")
                print(phases(ep, me, at, a.window))
                continue
            st = ds.steps.filter((pl.col("run") == name) & (pl.col("split") == "train"))
            if st.height == 0:
                print(f"error: {name}: --by-scene and --actions need the recorded training steps (a dataset, "
                      "not an export)", file=sys.stderr)
                failed = True
                continue
            if a.actions:
                print(f"\n{name} ({ds.infos[name].setting}): actions\n")
                print(phases(ep, me, at, a.window).join(actions(st, at, a.window), on="episodes", how="left"))
                continue
            kinds = ep.join(scene_kind(st, ds.infos[name].config["task"]["obstacles"]["centres"]), on="episode")
            for kind in ("nominal", "placed"):
                k = kinds.filter(pl.col("scene") == kind)
                print(f"\n{name} ({ds.infos[name].setting}): cylinders {kind} — {k.height} episodes\n")
                print(phases(k, me, at, a.window))
    return 2 if ds.errors or failed else 0


if __name__ == "__main__":
    sys.exit(main())
