"""``dynarm-replay RUN_DIR [--episode K] [--split eval|train]`` — one recorded episode as a Rerun
recording (``.rrd``); ``dynarm-replay FILE.mcap [--episode K]`` — every episode of one MCAP file.

Everything comes from the MCAP the run wrote (docs/data.md); no policy or simulator is run.
The scene and its entities (docs/rerun.md) are those of :mod:`dynarm.tools.rerun_scene`, which
:mod:`dynarm.tools.rerun_loader` (whole MCAP files in the viewer) and :mod:`dynarm.tools.watch`
(a policy, live) draw too.

Output: ``<run>/replay/<split>-episode<K>.rrd`` (``<run>/replay/<file stem>.rrd`` for an MCAP
file; beside it outside a run) unless ``--out``; open it with
``rerun FILE``. ``--spawn`` also opens a native viewer on it; ``--serve`` serves a web viewer
(for a headless machine: forward the port, open ``http://localhost:PORT``; Ctrl-C stops).
Errors are one line and exit status 1 (2 for a broken run directory, as in every entry point).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import polars as pl
import rerun as rr
import torch

from dynarm import cli
from dynarm.rundir import check_files
from dynarm.scene_msgs import scene_task_config
from .load import load
from .rerun_loader import dynarm_files, log_files, run_name
from .rerun_scene import Scene, blueprint

APP_ID = "dynarm_replay"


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
# the recording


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
        n = Scene(rec, scene_task_config(info.config, split), single=True).log_table(s, summary, title)
        rec.flush()
        rec.disconnect()  # closes the file sink: the footer is written
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, out)  # never leave a half-written .rrd under the final name
    return out, n


def write_mcap_rrd(path: Path, out: Path | None = None, *, episode: int | None = None) -> tuple[Path, int]:
    """Write the ``.rrd`` of every episode (or episode ``episode``) of one dynarm MCAP file, one
    after another as :mod:`dynarm.tools.rerun_loader` streams them; returns (path, episodes).
    Default output: ``<run>/replay/<file stem>[-episodeK].rrd`` for a file in a run's
    ``mcap/``, else beside the file."""
    path = Path(path)
    if not dynarm_files(path):
        raise ReplayError(f"{path}: not an MCAP file written by dynarm (rerun opens other MCAP files itself: rerun FILE)")
    stem = path.stem + (f"-episode{episode}" if episode is not None else "")
    if out is None:
        out = path.parent.parent / "replay" / f"{stem}.rrd" if path.parent.name == "mcap" else path.with_name(f"{stem}.rrd")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(APP_ID, recording_id=f"{run_name(path)}-{stem}")
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    rec.save(tmp, default_blueprint=blueprint())
    try:
        n = log_files(rec, [path], episode=episode)
        rec.flush()
        rec.disconnect()
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if n == 0:
        tmp.unlink(missing_ok=True)
        raise ReplayError(f"{path}: no episode {episode}" if episode is not None else f"{path}: no episodes recorded")
    os.replace(tmp, out)
    return out, n


def _rerun_exe() -> str:
    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    if not Path(exe).exists():
        raise ReplayError("the rerun viewer executable was not found (pip install rerun-sdk)")
    return exe


def _interrupted_serving() -> int:
    return 0  # Ctrl-C is how a --serve session ends


@cli.entry_point(bad_input=(ReplayError,))
def main(argv: list[str] | None = None) -> int:
    torch.set_num_threads(1)
    ap = cli.OneLineParser(prog="python -m dynarm.tools.replay", description=__doc__.split("\n\n")[0])
    ap.add_argument("run", type=Path, help="run directory, or one of its MCAP files (then: all its episodes)")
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
    if args.run.is_file():
        path, n = write_mcap_rrd(args.run, args.out, episode=args.episode)
        print(f"wrote {path} ({n} episode{'s' if n != 1 else ''}); open it with: rerun {path}")
    else:
        if args.run.is_dir():
            check_files(args.run)  # a broken config.yaml or checkpoint: one line, exit status 2
        path, n = write_rrd(args.run, args.out, episode=args.episode, split=args.split, env=args.env,
                            progress=not args.quiet)
        print(f"wrote {path} ({n} steps); open it with: rerun {path}")
    if args.spawn:
        subprocess.Popen([_rerun_exe(), str(path)], start_new_session=True)
    elif args.serve:
        print(f"serving a web viewer on port {args.port}: open the URL rerun prints below (Ctrl-C stops)", flush=True)
        try:
            subprocess.run([_rerun_exe(), "--serve-web", "--web-viewer-port", str(args.port), str(path)], check=True)
        except KeyboardInterrupt:
            return _interrupted_serving()
    return 0


if __name__ == "__main__":
    sys.exit(main())
