"""Read recorded runs (MCAP, see ``dynarm.recording``) and exported runs (CSV, see
``tools.export``) into polars frames.

``load(["datasets"])`` -> :class:`Dataset` with frames ``steps``, ``episodes`` and
``metrics`` (one row per message) and ``runs`` (one row per run), each data row tagged with
``run, task, algo, variant, setting, seed, split, file_index`` from the run's config.

* Setting: :func:`setting_of` names what a run was trained with (its reading and the
  options it changed, e.g. ``paper``, ``reachable``, ``paper, between, extended obs``);
  the statistics, tables and figures pool runs only within one setting. Runs of one
  label trained otherwise in any other way get the label plus `` #<6 hex>``
  (:func:`settings_of`), so they are never pooled.

* Decoding: the JSON payloads of a topic are joined and parsed by ``pl.read_ndjson`` in one
  go with an explicit schema derived from ``dynarm.recording`` (stable dtypes; about 10x
  faster than building from dicts). Vector fields become ``pl.Array`` columns.
* Cache: each MCAP gets ``<stem>.steps.parquet``, ``<stem>.episodes.parquet`` and
  ``<stem>.metrics.parquet`` beside it. Each parquet carries the MCAP's size and mtime (ns)
  in its key-value metadata; a mismatch (the file grew, was replaced or touched) rebuilds
  all three. Writes go to a temporary name and are renamed, so a killed loader never leaves
  a half-written cache; an unwritable directory just means no cache (a warning).
* Damage: every file is read with ``mcap.stream_reader.StreamReader``, which reads a
  crashed (truncated) file as far as it goes; such a file yields a warning naming it and
  what was recovered. A file that is not MCAP, or a run directory without recordings, is an
  error naming it. Problems are collected in ``Dataset.errors`` / ``Dataset.warnings`` and
  never stop the other runs from loading.
* Exported runs: a directory with ``config.yaml`` and ``train_episodes.csv`` but no ``mcap/``
  (``results/runs/<group>/<run>``). Its CSVs give the same frames, same dtypes and tags:
  training episodes (``train_episodes.csv``; the fields it leaves out are null) and metrics,
  evaluation episodes (``eval_trials.csv``, with the per-trial ``path_length``, ``jerk_ms``
  and ``clearance`` of ``tools.stats.episode_metrics``) and the evaluation steps of the first
  scenarios (``eval_paths.csv``, vectors flattened to ``q_0``.. ``obstacle_pos_1_2``). No
  training steps. A CSV that is cut short or malformed is an error naming it; an export from
  before ``eval_trials.csv`` gives its training frames and a warning.
"""

from __future__ import annotations

import copy
import glob
import hashlib
import io
import itertools
import json
import os
import struct
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Callable, Iterable, Sequence

import numpy as np
import polars as pl
from mcap.exceptions import InvalidMagic
from mcap.records import Channel, Footer, Message
from mcap.stream_reader import StreamReader
from tqdm import tqdm

from dynarm.recording import (
    EPISODE_FIELDS,
    METRICS_FIELDS,
    METRICS_TOPIC,
    SPLITS,
    STEP_FIELDS,
    episode_topic,
    read_config,
    step_topic,
)
from dynarm.config import flatten_keys
from dynarm.readings import READINGS, task_overrides
from dynarm.rundir import RunDirError, fill_later_settings, problems
from dynarm.rundir import read_config as read_run_config
from dynarm.variants import variant_of

__all__ = [
    "TABLES",
    "RUN_COLUMNS",
    "Dataset",
    "RunInfo",
    "LoadError",
    "TruncatedMCAPWarning",
    "find_runs",
    "read_run_info",
    "read_mcap_file",
    "load",
    "load_run",
    "polars_schema",
    "scene_config",
    "EXPORT_FILES",
    "TRIAL_METRICS",
    "is_export",
    "flat_columns",
    "flatten",
    "read_export_csv",
    "setting_of",
    "settings_of",
    "setting_hash",
    "setting_order",
    "SETTING_OPTIONS",
]

TABLES = ("steps", "episodes", "metrics")
RUN_COLUMNS = ("run", "task", "algo", "variant", "setting", "seed", "split", "file_index")
# Bump when the decoding changes; the field tables' hash is part of the key too, so a
# schema change in dynarm.recording rebuilds every cache without anyone remembering to bump.
CACHE_VERSION = "2"
_CACHE_KEY = "dynarm_cache"
_FIELDS = {"steps": STEP_FIELDS, "episodes": EPISODE_FIELDS, "metrics": METRICS_FIELDS}
# An exported run's CSV for each (split, table) (tools.export writes them).
EXPORT_FILES = {
    ("train", "episodes"): "train_episodes.csv",
    ("train", "metrics"): "train_metrics.csv",
    ("eval", "episodes"): "eval_trials.csv",
    ("eval", "steps"): "eval_paths.csv",
}
# Per-trial metrics (tools.stats.episode_metrics) an export's evaluation episodes carry.
TRIAL_METRICS = ("path_length", "jerk_ms", "clearance")
# Columns an export's CSV may hold beyond the recorded fields.
_EXPORT_EXTRA = {"file_index": pl.Int64, **{c: pl.Float64 for c in TRIAL_METRICS}}


class LoadError(Exception):
    """A file or run that cannot be read (message names it)."""


class TruncatedMCAPWarning(UserWarning):
    """A crashed (or still being written) MCAP file was read only as far as it goes."""


def polars_schema(table: str, *, arrays: bool = True) -> dict[str, pl.DataType]:
    """Polars dtypes of a table's recorded fields (vectors as Array, or List for parsing)."""
    out: dict[str, pl.DataType] = {}
    for name, (typ, shape, _, _) in _FIELDS[table].items():
        if typ == "vec":
            if arrays:
                out[name] = pl.Array(pl.Float64, shape)
            else:
                dt: pl.DataType = pl.Float64
                for _ in shape:
                    dt = pl.List(dt)
                out[name] = dt
        else:
            out[name] = {"int": pl.Int64, "float": pl.Float64, "bool": pl.Boolean}[typ]
    return out


# ----------------------------------------------------------------------------------------
# a run's training setting

# The options a setting's label names, in this order: (config key, its default, the label's
# words for another value). A run at every default is labelled by its reading alone; an
# option its reading sets (reachable: wide targets) is named only when it differs from that.
SETTING_OPTIONS: tuple[tuple[str, object, Callable[[object], str]], ...] = (
    ("task.obstacles.train_placement", "nominal", str),  # "between"
    ("task.obstacles.between_fraction", 1.0, lambda v: f"in {v:.0%} of episodes"),  # "between, in 50% of episodes"
    ("task.target.train_region", "nominal", lambda v: f"{v} targets"),  # "wide targets"
    ("task.start.train_half_range", 0.05, lambda v: f"starts ±{v:g} rad"),  # "starts ±0.25 rad"
    ("task.observation", "paper", lambda v: f"{v} obs"),  # "extended obs"
    ("task.done_outside_blend", False, lambda v: "R_done unblended"),  # R_done added after the beta blend
    ("task.reward.avoid", "paper", lambda v: f"{v} R_avoid"),  # "bounded R_avoid": 0 beyond d_b
    ("algo.critic_layer_norm", False, lambda v: "critic LN"),
    # DDPG's clipped double Q, its default (SAC has no such key: never named)
    ("algo.twin_critics", True, lambda v: "twin critics" if v else "no twin critics"),
    ("algo.critic_lr", 3e-4, lambda v: f"critic lr {v:g}"),  # "critic lr 0.0001"
    ("train.updates_per_step", 1.0, lambda v: f"ups {v:g}"),  # "ups 0.5"
)
# Left out of the setting's hash: what does not change what a run learns, and what the
# variant itself sets (improved and traditional runs of one setting share it).
NOT_SETTING = (
    "seed", "run_dir", "out_dir", "resume", "progress", "record", "device", "torch_threads",
    # Compiled and eager step math agree to float32 rounding, not bit for bit
    # (dynarm/task/kernels.py): the same training, so runs of either pool.
    "compile",
    # Bookkeeping: when a checkpoint is saved (restored exactly) and metrics are written;
    # how many evaluation trials, and whether right after training (not what was trained).
    "train.checkpoint_every", "train.metrics_every", "eval.trials", "eval.at_end",
    # the variant's own switches (eval.task_config carries the run's execution switches)
    "variant", "task.guidance", "task.adaptive_reward",
    "eval.task_config.guidance", "eval.task_config.adaptive_reward",
)
# Named by the label instead (eval.task_config.observation mirrors task.observation).
LABELLED = ("reading", "episodes", *(k for k, _, _ in SETTING_OPTIONS), "eval.task_config.observation")


def _filled(c: dict) -> dict:
    """A copy of a run config with the keys added after older runs were recorded set to the
    values those runs had, as ``dynarm.rundir.read_config`` does (a config taken from an
    MCAP file gets the same setting as its config.yaml)."""
    return fill_later_settings(copy.deepcopy(c) if isinstance(c, dict) else {})


def _drop(c: dict, dotted: str) -> None:
    *parents, leaf = dotted.split(".")
    node = c
    for part in parents:
        node = node.get(part) if isinstance(node, dict) else None
    if isinstance(node, dict):
        node.pop(leaf, None)


def _reading(c: dict) -> str:
    """The run's reading; a paper-reading run that was given every task parameter of another
    reading by hand is labelled by that reading (trained alike, it pools with its runs)."""
    reading = str(c.get("reading", "paper"))
    if reading != "paper":
        return reading
    for other in READINGS:
        over = task_overrides(other)
        if over and all(_get(c, f"task.{k}") == v for k, v in flatten_keys(over).items()):
            return other
    return reading


def _label(c: dict) -> str:
    c = _filled(c)
    reading = _reading(c)
    words = [reading]
    implied = {"task": task_overrides(reading)} if reading in READINGS else {}
    for key, default, say in SETTING_OPTIONS:
        v, by_reading = _get(c, key), _get(implied, key)
        if v is not None and v != (default if by_reading is None else by_reading):
            words.append(say(v))
    episodes, budget = c.get("episodes"), _get(c, "task.train_episodes")
    if episodes is not None and budget is not None and episodes != budget:
        words.append(f"{episodes} ep")
    return ", ".join(words)


def setting_hash(c: dict, *, labelled: bool = False) -> str:
    """Six hex digits of what a run was trained with: its whole config but :data:`NOT_SETTING`
    (seed, paths, execution details, the variant's switches) and, unless ``labelled``, the
    keys its label names (:data:`LABELLED`). ``labelled=True`` hashes those too: one value for
    every run trained alike, whatever its variant or seed."""
    core = _filled(c)
    for key in NOT_SETTING + (() if labelled else LABELLED):
        _drop(core, key)
    return hashlib.sha256(json.dumps(core, sort_keys=True, default=str).encode()).hexdigest()[:6]


def _family(c: dict) -> tuple:
    # runs of another task or algorithm differ in their configs anyway: they never share a setting
    return (_get(c, "task.name"), _get(c, "algo.name"))


def setting_of(c: dict, among: Iterable[dict] = ()) -> str:
    """The training setting of a run config (as ``dynarm.rundir.read_config`` reads it): its
    reading (``c["reading"]``, paper when absent), then each of :data:`SETTING_OPTIONS` that
    differs from its default, then ``"<n> ep"`` when ``episodes`` is not the task's
    ``train_episodes``; joined with ", " (``paper``, ``reachable``, ``paper, between,
    extended obs``, ``paper, ups 0.5``). When a config of ``among`` (runs of the same task and
    algorithm) has the same label but another :func:`setting_hash` — trained otherwise in a
    way the label does not name, e.g. ``algo.actor_lr`` — the label ends in `` #<hash>``, so
    the two are never pooled. Improved and traditional runs of one setting share it."""
    label = _label(c)
    mine, family = setting_hash(c), _family(c)
    if any(_family(o) == family and _label(o) == label and setting_hash(o) != mine for o in among):
        label += f" #{mine}"
    return label


def settings_of(configs: dict[str, dict]) -> dict[str, str]:
    """:func:`setting_of` of each config (name -> config) among all of them."""
    labels = {name: _label(c) for name, c in configs.items()}
    hashes = {name: setting_hash(c) for name, c in configs.items()}
    seen: dict[tuple, set[str]] = {}
    for name, c in configs.items():
        seen.setdefault((*_family(c), labels[name]), set()).add(hashes[name])
    return {name: labels[name] + (f" #{hashes[name]}" if len(seen[(*_family(c), labels[name])]) > 1 else "")
            for name, c in configs.items()}


def setting_order(label: str | None) -> tuple:
    """Sort key of a setting: by reading (paper first, in READINGS order), then the plain
    reading before those changing options, then alphabetically; no setting last."""
    if label is None:
        return (len(READINGS) + 1, 0, "")
    reading = label.split(",", 1)[0].split(" #", 1)[0]
    rank = READINGS.index(reading) if reading in READINGS else len(READINGS)
    return (rank, label.count(","), label)


# ----------------------------------------------------------------------------------------
# runs and their configs


@dataclass
class RunInfo:
    name: str
    path: Path
    config: dict
    task: str | None
    algo: str | None
    variant: str | None
    seed: int | None
    episodes: int | None
    dt: float | None
    eval_task: str | None = None  # the task the evaluation split ran on (config eval.task)
    files: dict[str, list[Path]] = field(default_factory=dict)
    exported: bool = False  # an exported run (CSVs, see tools.export), not a dataset
    # what it was trained with (setting_of); load() sets it among all the runs it loads
    setting: str | None = None

    def row(self) -> dict:
        return {
            "run": self.name,
            "task": self.task,
            "algo": self.algo,
            "variant": self.variant,
            "setting": self.setting,
            "seed": self.seed,
            "eval_task": self.eval_task,
            "episodes_planned": self.episodes,
            "dt": self.dt,
            "path": str(self.path),
            "n_train_files": len(self.files.get("train", [])),
            "n_eval_files": len(self.files.get("eval", [])),
            "exported": self.exported,
        }


def _get(cfg: dict, dotted: str):
    cur = cfg
    for k in dotted.split("."):
        if not isinstance(cur, dict) or k not in cur:
            return None
        cur = cur[k]
    return cur


def _variant(cfg: dict) -> str | None:
    v = _get(cfg, "variant")
    if isinstance(v, dict):  # a hydra config group: variant: {name: improved, ...}
        v = v.get("name")
    if v is not None:
        return str(v)
    # Fall back to the two switches wherever the config keeps them.
    for where in ("", "task.", "algo."):
        g, a = _get(cfg, where + "guidance"), _get(cfg, where + "adaptive_reward")
        if g is not None and a is not None:
            return variant_of(g, a)
    return None


def _is_run_dir(p: Path) -> bool:
    return (p / "config.yaml").is_file() or (p / "mcap").is_dir()  # an export has config.yaml too


def is_export(p: Path) -> bool:
    """An exported run (tools.export): config.yaml and train_episodes.csv, no recordings."""
    p = Path(p)
    return (p / "config.yaml").is_file() and (p / "train_episodes.csv").is_file() and not (p / "mcap").is_dir()


def _run_dirs_under(root: Path) -> list[Path]:
    """Run directories at any depth under ``root`` (not descending into a run)."""
    out = []
    for dirpath, dirnames, _ in os.walk(root):
        d = Path(dirpath)
        if d != root and _is_run_dir(d):
            out.append(d)
            dirnames[:] = []  # a run's own subdirectories (mcap/, checkpoints/) are not runs
        else:
            dirnames[:] = sorted(n for n in dirnames if not n.startswith("."))
    return sorted(out)


def find_runs(patterns: Iterable[str | Path]) -> tuple[list[Path], list[str]]:
    """Run directories named by paths or globs. A directory that is not itself a run
    (e.g. ``datasets``) stands for every run directory below it, at any depth (a run is a
    directory with ``config.yaml`` or ``mcap/``). Returns (runs, errors)."""
    runs: list[Path] = []
    errors: list[str] = []
    for pat in patterns:
        pat = str(pat)
        magic = glob.has_magic(pat)
        matches = sorted(glob.glob(pat, recursive=True)) if magic else ([pat] if os.path.exists(pat) else [])
        if not matches:
            errors.append(f"{pat}: no such run directory")
            continue
        found = False
        for m in matches:
            p = Path(m)
            if not p.is_dir():
                if not magic:
                    errors.append(f"{p}: not a directory")
                continue
            if _is_run_dir(p):
                runs.append(p)
                found = True
            elif not magic or not any(_is_run_dir(a) for a in p.parents):
                # ("datasets/**" also matches a run's mcap/ and checkpoints/: skip those)
                kids = _run_dirs_under(p)
                runs.extend(kids)
                found = found or bool(kids)
        if not found:
            errors.append(f"{pat}: no run directories (a run has config.yaml or mcap/)")
    seen, out = set(), []
    for r in runs:
        k = r.resolve()
        if k not in seen:
            seen.add(k)
            out.append(r)
    return out, errors


def read_run_info(path: Path) -> tuple[RunInfo, list[str]]:
    """Config and file list of one run directory. Returns (info, warnings)."""
    path = Path(path)
    warns: list[str] = []
    files = {s: sorted((path / "mcap").glob(f"{s}-*.mcap")) for s in SPLITS}
    cfg: dict | None = None
    if (path / "config.yaml").is_file():
        try:
            cfg = read_run_config(path)
        except RunDirError:  # load() reports it as an error; the config stored in the MCAP stands in
            cfg = None
    if cfg is None:
        for f in files["train"] + files["eval"]:
            try:
                cfg = read_config(f)
                break
            except Exception:
                continue
    if cfg is None:
        warns.append(f"{path}: no config.yaml and no config in its MCAP files; task/algo/variant/seed unknown")
        cfg = {}
    seed = _get(cfg, "seed")
    episodes = _get(cfg, "episodes")
    dt = _get(cfg, "task.dt")
    info = RunInfo(
        name=path.name,
        path=path,
        config=cfg,
        task=_get(cfg, "task.name"),
        algo=_get(cfg, "algo.name"),
        variant=_variant(cfg),
        seed=int(seed) if seed is not None else None,
        episodes=int(episodes) if episodes is not None else None,
        dt=float(dt) if dt is not None else None,
        eval_task=_get(cfg, "eval.task") or _get(cfg, "task.name"),
        files=files,
        exported=is_export(path),
        setting=setting_of(cfg),
    )
    return info, warns


# ----------------------------------------------------------------------------------------
# one MCAP file


@dataclass
class FileData:
    path: Path
    tables: dict[str, pl.DataFrame]
    truncated: bool
    note: str  # what was recovered, for a truncated file
    from_cache: bool = False


_SCHEMA_HASH = hashlib.sha1(
    json.dumps([STEP_FIELDS, EPISODE_FIELDS, METRICS_FIELDS], sort_keys=True).encode()
).hexdigest()[:12]


def _fingerprint(path: Path) -> dict:
    st = path.stat()
    return {"size": st.st_size, "mtime_ns": st.st_mtime_ns, "version": CACHE_VERSION, "schema": _SCHEMA_HASH}


def cache_path(mcap_path: Path, table: str) -> Path:
    mcap_path = Path(mcap_path)
    return mcap_path.with_name(f"{mcap_path.stem}.{table}.parquet")


def _parse(payloads: list[bytes], table: str, path: Path) -> pl.DataFrame:
    if not payloads:
        return pl.DataFrame(schema=polars_schema(table))
    try:
        df = pl.read_ndjson(b"\n".join(payloads), schema=polars_schema(table, arrays=False))
        return df.with_columns(
            pl.col(n).cast(dt) for n, dt in polars_schema(table).items() if isinstance(dt, pl.Array)
        )
    except Exception as e:
        raise LoadError(f"{path}: cannot decode {table} messages ({type(e).__name__}: {e})") from None


def tables_for(split: str) -> tuple[str, ...]:
    return TABLES if split == "train" else ("steps", "episodes")


def decode_mcap(path: Path) -> FileData:
    """Decode one MCAP file (whole or truncated) into step/episode/metrics frames."""
    path = Path(path)
    size = path.stat().st_size
    if size == 0:
        raise LoadError(f"{path}: empty file (0 bytes), not an MCAP recording")
    split = path.name.split("-", 1)[0]
    topics = {step_topic(split): "steps", episode_topic(split): "episodes", METRICS_TOPIC: "metrics"}
    payloads: dict[str, list[bytes]] = {t: [] for t in TABLES}
    channels: dict[int, str] = {}
    footer = False
    good_bytes = 0
    cut: Exception | None = None
    with open(path, "rb") as f:
        reader = StreamReader(f, validate_crcs=True)
        it = reader.records
        try:
            for rec in it:
                if isinstance(rec, Channel):
                    channels[rec.id] = rec.topic
                elif isinstance(rec, Footer):
                    footer = True
                elif isinstance(rec, Message):
                    t = topics.get(channels.get(rec.channel_id, ""))
                    if t is not None:
                        payloads[t].append(rec.data)
                good_bytes = f.tell()
        except InvalidMagic:
            raise LoadError(f"{path}: not an MCAP file (bad magic bytes)") from None
        except (Exception, struct.error) as e:  # cut mid-record: keep what came before
            if good_bytes == 0:
                raise LoadError(f"{path}: not a readable MCAP file ({type(e).__name__}: {e})") from None
            cut = e
    size = max(size, path.stat().st_size)  # a file still being written grew while it was read
    truncated = not footer
    # Only train files carry metrics; an eval file gets no (empty) metrics table.
    tables = {t: _parse(payloads[t], t, path) for t in tables_for(split)}
    note = ""
    if truncated:
        eps, st = tables["episodes"], tables["steps"]
        # A chunk is all-or-nothing, but an episode larger than one chunk could leave
        # orphan steps: keep only steps whose episode summary made it.
        dropped = 0
        if st.height:
            keep = st.join(eps.select("env", "episode").unique(), on=["env", "episode"], how="semi")
            dropped = st.height - keep.height
            tables["steps"] = keep
        last = f", last episode id {eps['episode'].max()}" if eps.height else ""
        n_metrics = tables["metrics"].height if "metrics" in tables else 0
        why = f" ({type(cut).__name__})" if cut is not None else ""
        note = (
            f"{path}: truncated MCAP (no footer{why}; a crashed or still running writer): "
            f"recovered {eps.height} episodes, {tables['steps'].height} steps, "
            f"{n_metrics} metrics from the first {good_bytes} of {size} bytes{last}"
            + (f"; dropped {dropped} steps of an incomplete episode" if dropped else "")
        )
    return FileData(path, tables, truncated, note)


def _read_cache(path: Path, tables: Sequence[str]) -> FileData | None:
    try:
        fp = _fingerprint(path)
        out: dict[str, pl.DataFrame] = {}
        meta_seen = None
        for t in tables:
            cp = cache_path(path, t)
            if not cp.is_file():
                return None
            meta = json.loads(pl.read_parquet_metadata(cp).get(_CACHE_KEY, "null") or "null")
            if not meta or any(meta.get(k) != v for k, v in fp.items()):
                return None
            meta_seen = meta
            out[t] = pl.read_parquet(cp)
        if meta_seen is None:
            return None
        return FileData(path, out, bool(meta_seen.get("truncated")), meta_seen.get("note", ""), from_cache=True)
    except Exception:
        return None  # any problem with a cache file: rebuild it from the MCAP


def _write_cache(fd: FileData, fp: dict) -> str | None:
    meta = json.dumps({**fp, "truncated": fd.truncated, "note": fd.note})
    for t, df in fd.tables.items():
        cp = cache_path(fd.path, t)
        tmp = cp.with_name(f".{cp.name}.tmp-{os.getpid()}")
        try:
            df.write_parquet(tmp, metadata={_CACHE_KEY: meta})
            os.replace(tmp, cp)
        except OSError as e:
            try:
                tmp.unlink(missing_ok=True)
            except OSError:
                pass
            return f"{fd.path}: cannot write parquet cache ({e}); continuing without it"
    return None


def read_mcap_file(path: Path, tables: Sequence[str] = TABLES, *, use_cache: bool = True) -> tuple[FileData, list[str]]:
    """One MCAP file's frames, via the parquet cache when it is current. Returns (data, warnings).

    Raises LoadError for a file that is not MCAP.
    """
    path = Path(path)
    warns: list[str] = []
    tables = [t for t in tables if t in tables_for(path.name.split("-", 1)[0])]
    if use_cache:
        fd = _read_cache(path, tables)
        if fd is not None:
            if fd.truncated and fd.note:
                warns.append(fd.note)
            return fd, warns
    fp = _fingerprint(path)
    fd = decode_mcap(path)
    if fd.truncated:
        warns.append(fd.note)
    if use_cache and _fingerprint(path) == fp:  # don't cache a file that changed while we read it
        w = _write_cache(fd, fp)
        if w:
            warns.append(w)
    fd.tables = {t: fd.tables[t] for t in tables}
    return fd, warns


# ----------------------------------------------------------------------------------------
# exported runs (CSV)

# The fields each exported CSV must hold (the rest may be left out: they come back null).
_EXPORT_REQUIRED = {
    ("train", "episodes"): ("episode", "return", "length", "success"),
    ("train", "metrics"): ("episode",),
    ("eval", "episodes"): ("scenario", "env", "episode", "return", "length", "success", "collision", "timeout"),
    ("eval", "steps"): ("scenario", "env", "episode", "step", "q", "ee_pos", "obstacle_pos", "target_pos"),
}


def _element_names(name: str, shape: tuple[int, ...]) -> list[str]:
    return [f"{name}_" + "_".join(map(str, idx)) for idx in itertools.product(*map(range, shape))]


def flat_columns(table: str) -> dict[str, str]:
    """CSV column -> field of a table: a vector field ``v`` of shape (2, 3) is the columns
    ``v_0_0, v_0_1, .., v_1_2`` (row-major); a scalar keeps its name."""
    out = {}
    for name, (typ, shape, _, _) in _FIELDS[table].items():
        for c in _element_names(name, shape) if typ == "vec" else [name]:
            out[c] = name
    return out


def flatten(df: pl.DataFrame, table: str) -> pl.DataFrame:
    """A table's frame with each vector column as one Float64 column per element (CSV has no arrays)."""
    exprs = []
    for c in df.columns:
        spec = _FIELDS[table].get(c)
        if spec is None or spec[0] != "vec":
            exprs.append(pl.col(c))
            continue
        for col, idx in zip(_element_names(c, spec[1]), itertools.product(*map(range, spec[1]))):
            e = pl.col(c)
            for i in idx:
                e = e.arr.get(i)
            exprs.append(e.alias(col))
    return df.select(exprs)


def _first_line(e: BaseException) -> str:
    return (str(e).strip().splitlines() or [""])[0]


def read_export_csv(path: Path, table: str, required: Sequence[str] = ()) -> pl.DataFrame:
    """One CSV of an exported run as a ``table`` frame: every field with the dtype the MCAP
    path gives (vectors as Array; fields the file leaves out are null), then any extra
    columns (``file_index``, the per-trial metrics). LoadError naming the file when it is cut
    short, malformed, or lacks one of the ``required`` fields."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise LoadError(f"{path}: cannot read ({e.strerror or e})") from None
    if not raw:
        raise LoadError(f"{path}: empty file (0 bytes), not an exported CSV")
    # polars would read a line cut short as nulls: check every line is whole first
    if not raw.endswith(b"\n"):
        raise LoadError(f"{path}: truncated (its last line is incomplete)")
    lines = raw.split(b"\n")[:-1]
    header = lines[0].decode(errors="replace").split(",")
    for i, line in enumerate(lines[1:], start=2):
        if line.count(b",") != len(header) - 1:
            raise LoadError(f"{path}: line {i} has {line.count(b',') + 1} fields, its header {len(header)} "
                            f"(a damaged file)")
    flat, schema = flat_columns(table), polars_schema(table)
    # a field's name where its elements belong, or a duplicate: not ours, left out
    header_ok = [c for c in header if c in flat or c not in schema]
    dtypes = {c: (pl.Float64 if flat[c] != c else schema[c]) if c in flat else _EXPORT_EXTRA[c]
              for c in header_ok if c in flat or c in _EXPORT_EXTRA}
    try:
        df = pl.read_csv(io.BytesIO(raw), columns=header_ok, schema_overrides=dtypes, infer_schema_length=None)
    except Exception as e:
        raise LoadError(f"{path}: not a readable CSV ({type(e).__name__}: {_first_line(e)})") from None
    cols: list[pl.Series] = []
    for name, dt in schema.items():
        spec = _FIELDS[table][name]
        names = _element_names(name, spec[1]) if spec[0] == "vec" else [name]
        have = [c for c in names if c in df.columns]
        if have and len(have) < len(names):
            raise LoadError(f"{path}: {name} has {len(have)} of its {len(names)} columns ({names[0]}..{names[-1]})")
        if not have:
            if name in required:
                raise LoadError(f"{path}: no {name} column{'s' if len(names) > 1 else ''}")
            cols.append(pl.Series(name, [None] * df.height, dtype=dt))
        elif spec[0] == "vec":
            arr = df.select(names).to_numpy().astype(np.float64).reshape(df.height, *spec[1])
            cols.append(pl.Series(name, arr, dtype=dt))
        else:
            s = df[name]
            if name in required and spec[0] in ("int", "bool") and s.null_count():
                raise LoadError(f"{path}: line {int(s.is_null().arg_true()[0]) + 2}: no {name} value")
            cols.append(s)
    extra = [df[c] for c in df.columns if c not in flat]
    return pl.DataFrame(cols + extra)


def _read_export(info: RunInfo, per_split: dict[str, list[str]]) -> tuple[list[tuple[str, pl.DataFrame]], list[str], list[str]]:
    """The frames of an exported run's CSVs, tagged. Returns ([(table, frame)], errors, warnings)."""
    frames, errors, warns = [], [], []
    trials = info.path / EXPORT_FILES["eval", "episodes"]
    for split, wanted in per_split.items():
        for table in wanted:
            name = EXPORT_FILES.get((split, table))
            if name is None:  # training steps are not exported
                continue
            path = info.path / name
            if not path.is_file():
                if path == trials:
                    warns.append(f"{path}: missing (an export from before it was written): training statistics "
                                 f"only; python -m dynarm.tools.export <dataset run> --force re-creates it")
                elif split == "train" or trials.is_file():  # (no trials: warned above)
                    warns.append(f"{path}: missing; python -m dynarm.tools.export <dataset run> --force re-creates it")
                continue
            try:
                df = read_export_csv(path, table, _EXPORT_REQUIRED[split, table])
            except LoadError as e:
                errors.append(str(e))
                continue
            except Exception as e:  # unexpected: still name the file, still go on
                errors.append(f"{path}: {type(e).__name__}: {_first_line(e)}")
                continue
            # The evaluation CSVs keep the recording's file index ("latest file wins" stays
            # readable); training rows have none (-1).
            index = df["file_index"] if "file_index" in df.columns else None
            tagged = _tag(df.drop("file_index", strict=False), info, split, -1)
            if index is not None:
                tagged = tagged.with_columns(index.alias("file_index"))
            frames.append((table, tagged))
    return frames, errors, warns


# ----------------------------------------------------------------------------------------
# many runs


@dataclass
class Dataset:
    runs: pl.DataFrame
    steps: pl.DataFrame
    episodes: pl.DataFrame
    metrics: pl.DataFrame
    infos: dict[str, RunInfo]
    errors: list[str]
    warnings: list[str]

    def report(self) -> str:
        """Errors and warnings as lines for printing (empty when all went well)."""
        return "\n".join([f"error: {e}" for e in self.errors] + [f"warning: {w}" for w in self.warnings])


def _tag(df: pl.DataFrame, info: RunInfo, split: str, index: int) -> pl.DataFrame:
    tags = [
        pl.lit(info.name, pl.String).alias("run"),
        pl.lit(info.task, pl.String).alias("task"),
        pl.lit(info.algo, pl.String).alias("algo"),
        pl.lit(info.variant, pl.String).alias("variant"),
        pl.lit(info.setting, pl.String).alias("setting"),
        pl.lit(info.seed, pl.Int64).alias("seed"),
        pl.lit(split, pl.String).alias("split"),
        pl.lit(index, pl.Int64).alias("file_index"),
    ]
    return df.select(*tags, pl.all())


def _empty(table: str) -> pl.DataFrame:
    schema = {c: (pl.Int64 if c in ("seed", "file_index") else pl.String) for c in RUN_COLUMNS}
    return pl.DataFrame(schema={**schema, **polars_schema(table)})


def load(
    patterns: Iterable[str | Path] | str | Path = ("datasets",),
    *,
    splits: Sequence[str] = SPLITS,
    tables: Sequence[str] | dict[str, Sequence[str]] = TABLES,
    use_cache: bool = True,
    progress: bool = True,
) -> Dataset:
    """Load runs named by directories or globs. Never raises for bad data: see ``errors``.

    ``tables`` names the frames to fill, for every split in ``splits``; or a dict
    split -> tables (e.g. ``{"train": ["episodes", "metrics"], "eval": TABLES}`` to skip the
    large training steps).
    """
    if isinstance(patterns, (str, Path)):
        patterns = [patterns]
    per_split = {s: list(tables[s]) for s in tables} if isinstance(tables, dict) else {s: list(tables) for s in splits}
    splits = list(per_split)
    bad = [t for ts in per_split.values() for t in ts if t not in TABLES] + [s for s in splits if s not in SPLITS]
    if bad:
        raise ValueError(f"unknown table/split {bad}; tables are {TABLES}, splits {SPLITS}")
    run_dirs, errors = find_runs(patterns)
    warns: list[str] = []
    infos: dict[str, RunInfo] = {}
    for d in run_dirs:
        info, w = read_run_info(d)
        warns.extend(w)
        if info.name in infos:  # same directory name under two parents
            info.name = f"{d.parent.name}/{d.name}"
        infos[info.name] = info
        errors.extend(problems(d))  # a broken config.yaml or checkpoint (the data may still load)
        if not info.exported and not any(info.files.values()):
            errors.append(f"{d}: no MCAP recordings in {d / 'mcap'} (nor an exported run's train_episodes.csv)")
    # a label shared by runs trained otherwise gets a hash (runs of either are never pooled)
    for name, setting in settings_of({name: info.config for name, info in infos.items()}).items():
        infos[name].setting = setting

    jobs = [(info, s, f) for info in infos.values() for s in splits for f in info.files.get(s, [])]
    parts: dict[str, list[pl.DataFrame]] = {t: [] for t in TABLES}
    for info in infos.values():
        if info.exported:
            frames_, e, w = _read_export(info, per_split)
            errors.extend(e)
            warns.extend(w)
            for t, df in frames_:
                parts[t].append(df)
    for info, split, f in tqdm(jobs, desc="loading runs", unit="file", disable=None if progress else True):
        want = [t for t in per_split[split] if t in tables_for(split)]
        if not want:
            continue
        try:
            fd, w = read_mcap_file(f, want, use_cache=use_cache)
        except LoadError as e:
            errors.append(str(e))
            continue
        except Exception as e:  # unexpected: still name the file, still go on
            errors.append(f"{f}: {type(e).__name__}: {e}")
            continue
        warns.extend(w)
        if fd.truncated:
            warnings.warn(fd.note, TruncatedMCAPWarning, stacklevel=2)
        try:
            index = int(f.stem.split("-", 1)[1])
        except (IndexError, ValueError):
            index = -1
        for t in want:
            parts[t].append(_tag(fd.tables[t], info, split, index))

    frames = {}
    for t in TABLES:
        frames[t] = pl.concat(parts[t], how="diagonal_relaxed") if parts.get(t) else _empty(t)
    runs = pl.DataFrame([i.row() for i in infos.values()]) if infos else pl.DataFrame(
        schema={"run": pl.String, "task": pl.String, "algo": pl.String, "variant": pl.String, "setting": pl.String,
                "seed": pl.Int64}
    )
    return Dataset(runs, frames["steps"], frames["episodes"], frames["metrics"], infos, errors, warns)


def load_run(path: str | Path, **kw) -> Dataset:
    """One run directory (convenience for tools.replay and notebooks)."""
    return load([str(path)], **kw)


def scene_config(info: RunInfo, split: str) -> dict:
    """The task config whose geometry (obstacles, table) a split of a run was recorded in.

    Training ran in the run's own ``task``; evaluation in ``eval.task_config``, recorded with
    the run. A run from before that key existed stands for ``tasks/<eval.task>.yaml`` as it
    is now; if that is missing too, the run's task stands in.
    """
    own = info.config.get("task") if isinstance(info.config.get("task"), dict) else {}
    recorded = _get(info.config, "eval.task_config")
    if split == "eval" and isinstance(recorded, dict):
        return recorded
    if split != "eval" or not info.eval_task or info.eval_task == own.get("name"):
        return own
    try:
        from dynarm.config import load_task_config

        return load_task_config(info.eval_task)
    except Exception:
        return own
