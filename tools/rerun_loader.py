"""``rerun-importer-dynarm PATH`` — Rerun's external importer for dynarm recordings, so that
``rerun <run>`` shows the run's evaluation episodes in the scene of :mod:`dynarm.tools.rerun_scene`.

The viewer runs every executable named ``rerun-importer-*`` on ``$PATH`` for each path it
opens, with the path and a few recommended settings (``--application-id``,
``--recording-id``, ...); an importer writes a Rerun stream to stdout, or exits with
``rerun.EXTERNAL_IMPORTER_INCOMPATIBLE_EXIT_CODE`` (66) to decline. Rerun (0.41) skips
external importers for file types it reads itself, ``.mcap`` among them, so the viewer
calls this one for a *directory* (``rerun <run>``); for one file there is
``dynarm-replay FILE.mcap --spawn`` (:mod:`dynarm.tools.replay`), which uses the same code.
This importer takes

* an MCAP file written by :mod:`dynarm.recording` (any split): every episode in it;
* a run directory, or its ``mcap/`` folder: every episode of the run's evaluation
  (``eval-*.mcap``);

and declines (exit 66) everything else, so Rerun's own importers handle it as before.
Episodes follow one another on the ``step`` and ``sim_time`` timelines. The data goes to the
recording id Rerun recommends: the same recording as what Rerun's directory importer makes
of the folder's files (the MCAP messages raw, the parquet caches), beside this scene.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from pathlib import Path

import polars as pl
import rerun as rr
from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Header, Metadata, Message, Schema
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from dynarm import startup
from dynarm.recording import SCHEMA_NAMES
from dynarm.scene_msgs import scene_task_config
from .mcap_file import polars_schema
from .runs import RunInfo
from .rerun_files import INCOMPATIBLE, MAGIC, eval_folder
from .rerun_scene import Scene, blueprint

APP_ID = "dynarm"
TOPIC = re.compile(r"^/(?P<split>[a-z]+)/(?P<kind>step|episode)$")
KINDS = {SCHEMA_NAMES["step"]: "steps", SCHEMA_NAMES["episode"]: "episodes"}
SCAN_RECORDS = 10_000  # how far to look for a dynarm schema in a file without summary


class LoaderError(Exception):
    """A dynarm recording that cannot be shown (one line on stderr)."""


# ----------------------------------------------------------------------------------------
# is it ours?


def is_dynarm_mcap(path: Path) -> bool:
    """Whether ``path`` is an MCAP file written by dynarm: its header names the dynarm
    writer, or its schemas are dynarm's (read from the summary, or the first records of a
    file that has none, e.g. still being written)."""
    try:
        with open(path, "rb") as f:
            if f.read(len(MAGIC)) != MAGIC:
                return False
            f.seek(0)
            records = StreamReader(f).records
            first = next(records, None)
            if isinstance(first, Header) and first.library.startswith("dynarm"):
                return True
            try:
                f.seek(0)
                summary = make_reader(f).get_summary()
            except Exception:  # no summary (truncated, or written without one)
                summary = None
            if summary is not None:
                return any(s.name in KINDS for s in summary.schemas.values())
            f.seek(0)
            for i, rec in enumerate(StreamReader(f).records):
                if isinstance(rec, Schema) and rec.name in KINDS:
                    return True
                if i >= SCAN_RECORDS:
                    break
    except (OSError, McapError, ValueError, EOFError):
        return False
    except Exception:  # a cut or garbled file of someone else's: not ours to judge
        return False
    return False


def dynarm_files(path: Path) -> list[Path]:
    """The dynarm MCAP files behind ``path``: the file itself, or a run directory's (or its
    ``mcap/`` folder's) evaluation files; [] if it is none of these."""
    path = Path(path)
    if path.is_file():
        return [path] if is_dynarm_mcap(path) else []
    if path.is_dir():
        return [p for p in sorted(eval_folder(path).glob("eval-*.mcap")) if is_dynarm_mcap(p)]
    return []


# ----------------------------------------------------------------------------------------
# reading


def read_recording(path: Path) -> tuple[dict, dict[str, dict[str, pl.DataFrame]], str]:
    """(run config, {split: {"steps", "episodes"}}, note) of one dynarm MCAP file. A file cut
    short (crashed or still running writer) gives the episodes before the cut, and a note."""
    config: dict = {}
    channels: dict[int, tuple[str, str]] = {}
    schemas: dict[int, str] = {}
    payloads: dict[tuple[str, str], list[bytes]] = {}
    footer, cut = False, None
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, validate_crcs=True).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Channel):
                    m = TOPIC.match(rec.topic)
                    kind = KINDS.get(schemas.get(rec.schema_id, ""))
                    if m and kind:
                        channels[rec.id] = (m["split"], kind)
                elif isinstance(rec, Message):
                    key = channels.get(rec.channel_id)
                    if key:
                        payloads.setdefault(key, []).append(rec.data)
                elif isinstance(rec, Metadata) and rec.name == "config":
                    try:
                        config = json.loads(rec.metadata.get("json", "{}"))
                    except json.JSONDecodeError:
                        config = {}
                elif isinstance(rec, Footer):
                    footer = True
        except Exception as e:  # cut mid-record: keep what came before
            cut = e
    splits: dict[str, dict[str, pl.DataFrame]] = {}
    for split in sorted({s for s, _ in payloads} | {s for s, _ in channels.values()}):
        tables = {}
        for kind in ("steps", "episodes"):
            rows = payloads.get((split, kind), [])
            try:
                df = pl.read_ndjson(b"\n".join(rows), schema=polars_schema(kind, arrays=False)) if rows else \
                    pl.DataFrame(schema=polars_schema(kind, arrays=False))
            except Exception as e:
                raise LoaderError(f"{path}: cannot decode {split} {kind} ({type(e).__name__}: {e})") from None
            # Fixed-shape arrays (q, obstacle_pos, ...) as polars arrays, as dynarm.tools.mcap_file has them.
            tables[kind] = df.with_columns(pl.col(n).cast(dt) for n, dt in polars_schema(kind).items()
                                           if isinstance(dt, pl.Array))
        if not footer:  # steps of an episode whose summary did not make it: leave them out
            tables["steps"] = tables["steps"].join(tables["episodes"].select("env", "episode").unique(),
                                                   on=["env", "episode"], how="semi")
        splits[split] = tables
    note = "" if footer else f"{path}: no footer ({type(cut).__name__ if cut else 'cut short'}); showing the episodes before the cut"
    return config, splits, note


def _scene(config: dict, split: str, path: Path) -> dict:
    """The task config the split was recorded in (obstacle size, table), as the replay reads it."""
    task = config.get("task") if isinstance(config.get("task"), dict) else {}
    ev = config.get("eval") if isinstance(config.get("eval"), dict) else {}
    info = RunInfo(name=path.stem, path=path, config=config, task=task.get("name"), algo=None, variant=None,
                   seed=None, episodes=None, dt=None, eval_task=ev.get("task") or task.get("name"))
    return scene_task_config(info.config, split)


def run_name(path: Path) -> str:
    return path.parent.parent.name if path.parent.name == "mcap" else path.stem


def log_files(rec: rr.RecordingStream, files: list[Path], episode: int | None = None) -> int:
    """Every episode of ``files`` (or only those with id ``episode``), one after another;
    returns the number of episodes logged."""
    scene = None
    for path in files:
        config, splits, note = read_recording(path)
        if note:
            print(f"warning: {note}", file=sys.stderr)
        for split, t in splits.items():
            steps, episodes = t["steps"], t["episodes"]
            if steps.height == 0:
                continue
            if scene is None:
                scene = Scene(rec, _scene(config, split, path))
            if episode is not None:
                steps = steps.filter(pl.col("episode") == episode)
            for (env, k), s in steps.sort("episode", "env", "step").group_by(["env", "episode"], maintain_order=True):
                summ = episodes.filter((pl.col("env") == env) & (pl.col("episode") == k))
                title = f"{run_name(path)}: {split} episode {k} (env {env})"
                scene.log_table(s, summ.row(0, named=True) if summ.height else None, title)
    return 0 if scene is None else scene.episodes


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="rerun-importer-dynarm", description=__doc__.split("\n\n")[0])
    ap.add_argument("path", type=Path)
    ap.add_argument("--application-id", default=None)
    ap.add_argument("--recording-id", default=None)
    # The rest of what Rerun passes (--opened-*, --entity-path-prefix, --static, --time_*) does
    # not apply: the episodes bring their own timelines.
    args, _ = ap.parse_known_args(argv)
    files = dynarm_files(args.path)
    if not files:
        return INCOMPATIBLE
    import torch

    torch.set_num_threads(1)
    try:
        rec = rr.RecordingStream(args.application_id or APP_ID, recording_id=args.recording_id)
        rec.stdout(default_blueprint=blueprint())
        n = log_files(rec, files)
        rec.flush()
        rec.disconnect()
    except LoaderError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    except Exception as e:  # one line, not a traceback
        if os.environ.get("DYNARM_DEBUG"):
            raise
        print(f"error: {args.path}: {type(e).__name__}: {e}", file=sys.stderr)
        return 1
    if n == 0:
        print(f"warning: {args.path}: no episodes recorded", file=sys.stderr)
    return 0


if __name__ == "__main__":
    startup.resume()  # not run by dynarm.cli.run: turn the collector back on here (dynarm/startup.py)
    sys.exit(main())
