"""``python -m dynarm.tools.replay RUN_DIR [--episode K] [--split eval|train]`` — one recorded episode
as a Rerun recording (``.rrd``).

Everything comes from the MCAP the run wrote (docs/data.md); no policy or simulator is run:

* ``world/arm/links`` — the arm's collision capsules (:data:`dynarm.arm.CAPSULES`, the same
  shapes as the generated URDF's collision geometry), posed by forward kinematics of the
  logged ``q_next`` (the configuration *after* each step, like every other logged position);
  ``world/arm/joints`` the DH frame origins; ``world/arm/start`` the start configuration
  (``q`` of step 0, static, thin lines);
* ``world/obstacles`` — the two cylinders at ``obstacle_pos`` (radius and height from the
  task config), ``world/obstacle_paths`` their centres' paths so far;
* ``world/target`` — the target point; ``world/ee`` the end effector, ``world/ee_path`` its
  path so far (from FK of the start configuration through every ``ee_pos``);
* ``world/table`` — the table top around its hole (static);
* ``plots/reward/{R_target,R_avoid,R_done,R_energy,R_t,reward}``,
  ``plots/weights/{beta,rate}``, ``plots/distance/{d_tar,d_obs}`` — the logged scalars;
* ``episode`` — a text summary (outcome, length, return) (static).

Time: one time point per logged step on two timelines, ``step`` (sequence = the logged
``step``) and ``sim_time`` (duration, s = the logged ``sim_time``, the end of the step).
The default blueprint puts the 3-D view beside the three plots.

Output: ``<run>/replay/<split>-episode<K>.rrd`` unless ``--out``; open it with
``rerun FILE``. ``--spawn`` also opens a native viewer on it; ``--serve`` serves a web viewer
(for a headless machine: forward the port, open ``http://localhost:PORT``; Ctrl-C stops).
Errors are one line and exit status 1 (2 for a broken run directory, as in every entry point).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import polars as pl
import rerun as rr
import rerun.blueprint as rrb
import torch

from dynarm.arm import (
    CAPSULE_RADII,
    SHOULDER_RADIUS,
    capsule_segments,
    ee_position,
    forward_kinematics,
)
from dynarm.rundir import RunDirError, check_files
from dynarm.task.geometry import table_slabs
from .load import load, scene_config

APP_ID = "dynarm_replay"
REWARD_TERMS = ("R_target", "R_avoid", "R_done", "R_energy", "R_t", "reward")
WEIGHTS = ("beta", "rate")
DISTANCES = ("d_tar", "d_obs")
SCALAR_ENTITIES = (
    [f"plots/reward/{n}" for n in REWARD_TERMS]
    + [f"plots/weights/{n}" for n in WEIGHTS]
    + [f"plots/distance/{n}" for n in DISTANCES]
)
# Entities with one value per time point (tests check these).
TIMED_ENTITIES = ("world/arm/links", "world/arm/joints", "world/obstacles", "world/obstacle_paths",
                  "world/target", "world/ee", "world/ee_path", *SCALAR_ENTITIES)
STATIC_ENTITIES = ("world/arm/start", "world/table", "episode")

ARM_COLOR = (200, 200, 210)
OBSTACLE_COLORS = ((230, 60, 60), (240, 120, 180))
EE_COLOR = (40, 120, 230)
TARGET_COLOR = (255, 30, 30)
TABLE_COLOR = (150, 120, 90, 90)


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (and exit status 1), like every other error."""

    def error(self, message: str):
        print(f"error: {message} (see --help)", file=sys.stderr)
        raise SystemExit(1)


class ReplayError(Exception):
    """A problem the user can fix (no such episode, no data); printed as one line."""


# ----------------------------------------------------------------------------------------
# choosing the episode


def select_episode(steps: pl.DataFrame, episodes: pl.DataFrame, episode: int | None, env: int | None,
                   split: str, run: Path) -> tuple[pl.DataFrame, dict | None]:
    """Steps of one episode (sorted) and its summary. Default: eval -> the first trial,
    train -> the last recorded episode (the most trained policy)."""
    if steps.height == 0:
        raise ReplayError(f"{run}: no {split} steps recorded")
    keys = steps.select("file_index", "env", "episode").unique().sort("episode", "env", "file_index")
    if env is not None:
        keys = keys.filter(pl.col("env") == env)
    if episode is None:
        episode = int(keys["episode"].min() if split == "eval" else keys["episode"].max())
    k = keys.filter(pl.col("episode") == episode)
    if k.height == 0:
        ids = keys["episode"]
        raise ReplayError(f"{run}: no {split} episode {episode}"
                          + (f" for env {env}" if env is not None else "")
                          + (f" (recorded: {ids.min()}..{ids.max()}, {ids.n_unique()} episodes)" if ids.len() else ""))
    # Train episode ids are global and eval ids are trial indices, so (episode) is unique
    # unless the evaluation was recorded twice: then the latest file, as tools.stats does.
    key = k.sort("file_index").row(-1, named=True)
    sel = (pl.col("file_index") == key["file_index"]) & (pl.col("env") == key["env"]) & (pl.col("episode") == episode)
    s = steps.filter(sel).sort("step")
    summ = episodes.filter(sel) if episodes.height else episodes
    return s, (summ.row(0, named=True) if summ.height else None)


# ----------------------------------------------------------------------------------------
# geometry


def z_to(d: np.ndarray) -> np.ndarray:
    """Quaternions (x, y, z, w) turning +z onto the unit vectors ``d`` (..., 3)."""
    d = d / np.linalg.norm(d, axis=-1, keepdims=True).clip(1e-12)
    z = np.zeros_like(d)
    z[..., 2] = 1.0
    axis = np.cross(z, d)
    w = 1.0 + d[..., 2]
    q = np.concatenate([axis, w[..., None]], axis=-1)
    flip = w < 1e-9  # d = -z: any half turn about a horizontal axis
    q[flip] = (1.0, 0.0, 0.0, 0.0)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def arm_poses(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, 6) joints -> capsule segments (T, C, 2, 3) and DH frame origins (T, 7, 3)."""
    frames = forward_kinematics(torch.as_tensor(np.array(q, dtype=np.float64)))
    return capsule_segments(frames).numpy(), frames[:, :, :3, 3].numpy()


def table_boxes(table: dict) -> tuple[np.ndarray, np.ndarray] | None:
    """Centres and half sizes of the table top's slabs (:func:`dynarm.task.geometry.table_slabs`,
    as the simulator builds them, so the arm's base is visibly standing in its opening);
    None if the recorded config lacks the table."""
    try:
        slabs = table_slabs({"hole_half_width": 0.0, **table})
    except (KeyError, TypeError, ValueError):
        return None
    return np.array([c for c, _ in slabs]), np.array([h for _, h in slabs])


# ----------------------------------------------------------------------------------------
# the recording


def blueprint() -> rrb.Blueprint:
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="arm, obstacles, target", origin="world"),
            rrb.Vertical(
                rrb.TimeSeriesView(name="reward terms", origin="plots/reward"),
                rrb.TimeSeriesView(name="β and rate", origin="plots/weights"),
                rrb.TimeSeriesView(name="distances (m)", origin="plots/distance"),
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(state="expanded"),
        collapse_panels=False,
    )


def _col(s: pl.DataFrame, name: str) -> np.ndarray:
    # Arrays come back as object arrays of rows from some polars versions: stack them.
    return np.asarray(np.stack(s[name].to_numpy()) if s[name].dtype.is_nested() else s[name].to_numpy(), float)


def log_episode(rec: rr.RecordingStream, s: pl.DataFrame, summary: dict | None, scene: dict, title: str) -> int:
    """Log one episode's steps to ``rec``; returns the number of time points."""
    T = s.height
    q, qn = _col(s, "q"), _col(s, "q_next")
    ee, tgt, obs = _col(s, "ee_pos"), _col(s, "target_pos"), _col(s, "obstacle_pos")
    step = s["step"].to_numpy().astype(np.int64)
    sim_time = np.nan_to_num(s["sim_time"].cast(pl.Float64).to_numpy(), nan=0.0)
    segs, origins = arm_poses(qn)
    _, start_origins = arm_poses(q[:1])
    ee0 = ee_position(forward_kinematics(torch.as_tensor(q[:1].copy()))).numpy()[0]
    ee_path = np.vstack([ee0, ee])
    radii = CAPSULE_RADII.numpy().astype(np.float32)
    lengths = np.linalg.norm(segs[:, :, 1] - segs[:, :, 0], axis=-1)
    quats = z_to(segs[:, :, 1] - segs[:, :, 0])
    ob = scene.get("obstacles") or {}
    ob_r, ob_h = float(ob.get("radius", 0.075)), float(ob.get("height", 0.3))

    # -- static context
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log("world/arm/start", rr.LineStrips3D([start_origins[0]], colors=[(120, 120, 120)], radii=0.004),
            static=True)
    tb = table_boxes(scene.get("table") or {})
    if tb is not None:
        rec.log("world/table", rr.Boxes3D(centers=tb[0], half_sizes=tb[1], colors=[TABLE_COLOR],
                                          fill_mode="solid"), static=True)
    lines = [f"# {title}", ""]
    if summary:
        outcome = "success" if summary.get("success") else "collision" if summary.get("collision") else \
            "timeout" if summary.get("timeout") else "unfinished"
        lines += [f"* outcome: **{outcome}**", f"* length: {summary.get('length')} steps",
                  f"* return: {summary.get('return'):.4g}" if summary.get("return") is not None else "* return: –",
                  f"* scenario: {summary.get('scenario')}", f"* smallest d_obs: {summary.get('d_obs_min')} m"]
    rec.log("episode", rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN), static=True)

    # -- one time point per step (positions are after the step, like the log)
    for i in range(T):
        rec.set_time("step", sequence=int(step[i]))
        rec.set_time("sim_time", duration=float(sim_time[i]))
        rec.log("world/arm/links", rr.Capsules3D(lengths=lengths[i], radii=radii, translations=segs[i, :, 0],
                                                 quaternions=quats[i], colors=[ARM_COLOR]))
        rec.log("world/arm/joints", rr.Points3D(np.vstack([origins[i]]), radii=np.r_[SHOULDER_RADIUS,
                                                np.full(origins.shape[1] - 1, 0.012)], colors=[(90, 90, 100)]))
        rec.log("world/obstacles", rr.Cylinders3D(lengths=[ob_h] * obs.shape[1], radii=[ob_r] * obs.shape[1],
                                                  centers=obs[i], colors=OBSTACLE_COLORS[: obs.shape[1]],
                                                  labels=[f"obstacle {k + 1}" for k in range(obs.shape[1])]))
        rec.log("world/obstacle_paths", rr.LineStrips3D([obs[: i + 1, k] for k in range(obs.shape[1])],
                                                        colors=OBSTACLE_COLORS[: obs.shape[1]], radii=0.003))
        rec.log("world/target", rr.Points3D([tgt[i]], radii=0.02, colors=[TARGET_COLOR], labels=["target"]))
        rec.log("world/ee", rr.Points3D([ee[i]], radii=0.015, colors=[EE_COLOR]))
        rec.log("world/ee_path", rr.LineStrips3D([ee_path[: i + 2]], colors=[EE_COLOR], radii=0.004))

    # -- scalar series, columnar (one call per series)
    times = [rr.TimeColumn("step", sequence=step), rr.TimeColumn("sim_time", duration=sim_time)]
    for ent in SCALAR_ENTITIES:
        name = ent.rsplit("/", 1)[1]
        v = s[name].cast(pl.Float64).to_numpy()  # null (non-finite) -> NaN: a gap in the plot
        rec.send_columns(ent, indexes=times, columns=rr.Scalars.columns(scalars=v))
    return T


def write_rrd(run: Path, out: Path | None = None, *, episode: int | None = None, split: str = "eval",
              env: int | None = None, progress: bool = True) -> tuple[Path, int]:
    """Write the ``.rrd`` of one episode of a run; returns (path, number of time points)."""
    run = Path(run)
    if not run.is_dir():
        raise ReplayError(f"{run}: no such run directory")
    ds = load([str(run)], tables={split: ["steps", "episodes"]}, progress=progress)
    if ds.errors and ds.steps.height == 0:
        raise ReplayError(ds.errors[0])
    for w in ds.warnings:
        print(f"warning: {w}", file=sys.stderr)
    if not ds.infos:
        raise ReplayError(f"{run}: not a run directory (no config.yaml or mcap/)")
    info = next(iter(ds.infos.values()))
    s, summary = select_episode(ds.steps, ds.episodes, episode, env, split, run)
    k = int(s["episode"][0])
    out = Path(out) if out else run / "replay" / f"{split}-episode{k}.rrd"
    out.parent.mkdir(parents=True, exist_ok=True)
    title = f"{info.name}: {split} episode {k} (env {int(s['env'][0])})"
    rec = rr.RecordingStream(APP_ID, recording_id=f"{info.name}-{split}-{k}")
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    rec.save(tmp, default_blueprint=blueprint())
    try:
        n = log_episode(rec, s, summary, scene_config(info, split), title)
        rec.flush()
        rec.disconnect()  # closes the file sink: the footer is written
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, out)  # never leave a half-written .rrd under the final name
    return out, n


def _rerun_exe() -> str:
    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    if not Path(exe).exists():
        raise ReplayError("the rerun viewer executable was not found (pip install rerun-sdk)")
    return exe


def main(argv: list[str] | None = None) -> int:
    torch.set_num_threads(1)
    ap = OneLineParser(prog="python -m dynarm.tools.replay", description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path, help="run directory")
    ap.add_argument("--episode", type=int, default=None,
                    help="episode id (train) or trial index (eval); default: eval -> first, train -> last")
    ap.add_argument("--split", choices=("eval", "train"), default="eval")
    ap.add_argument("--env", type=int, default=None, help="vectorised env index (train runs with num_envs > 1)")
    ap.add_argument("--out", type=Path, default=None, help="output .rrd (default: RUN/replay/SPLIT-episodeK.rrd)")
    view = ap.add_mutually_exclusive_group()
    view.add_argument("--spawn", action="store_true", help="open a native Rerun viewer on the file")
    view.add_argument("--serve", action="store_true", help="serve a web viewer on the file (headless machines)")
    ap.add_argument("--port", type=int, default=9090, help="web viewer port for --serve (default 9090)")
    ap.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    try:
        if args.run.is_dir():
            check_files(args.run)  # a broken config.yaml or checkpoint: exit status 2, as everywhere
        path, n = write_rrd(args.run, args.out, episode=args.episode, split=args.split, env=args.env,
                            progress=not args.quiet)
        print(f"wrote {path} ({n} steps); open it with: rerun {path}")
        if args.spawn:
            subprocess.Popen([_rerun_exe(), str(path)], start_new_session=True)
        elif args.serve:
            print(f"serving a web viewer on port {args.port}: open the URL rerun prints below (Ctrl-C stops)", flush=True)
            subprocess.run([_rerun_exe(), "--serve-web", "--web-viewer-port", str(args.port), str(path)], check=True)
    except KeyboardInterrupt:
        return 0 if args.serve else 1
    except RunDirError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except ReplayError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    except Exception as e:  # one line, not a traceback
        if os.environ.get("DYNARM_DEBUG"):
            raise
        print(f"error: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
