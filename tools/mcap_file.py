"""One MCAP recording (``dynarm.recording``) as polars frames: decoded in one go, cached as
parquet beside it, and read as far as a crashed file goes.

* Tables: ``steps``, ``episodes`` and (training files only) ``metrics``, one row per message,
  with dtypes derived from the fields of ``dynarm.records`` (:func:`polars_schema`; vectors as
  ``pl.Array`` columns).
* Decoding: the JSON payloads of a topic are joined and parsed by ``pl.read_ndjson`` in one
  go with that explicit schema (stable dtypes; about 10x faster than building from dicts).
* Cache: each MCAP gets ``<stem>.steps.parquet``, ``<stem>.episodes.parquet`` and
  ``<stem>.metrics.parquet`` beside it. Each parquet carries the MCAP's size and mtime (ns)
  in its key-value metadata; a mismatch (the file grew, was replaced or touched) rebuilds
  all three. Writes go to a temporary name and are renamed, so a killed loader never leaves
  a half-written cache; an unwritable directory just means no cache (a warning).
* Damage: every file is read with ``mcap.stream_reader.StreamReader``, which reads a
  crashed (truncated) file as far as it goes; such a file yields a warning naming it and
  what was recovered. A file that is not MCAP is a :class:`LoadError` naming it.
"""

from __future__ import annotations

import hashlib
import json
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from collections.abc import Sequence

import polars as pl
from mcap.exceptions import InvalidMagic
from mcap.records import Channel, Footer, Message
from mcap.stream_reader import StreamReader

from dynarm.recording import EPISODE_FIELDS, METRICS_FIELDS, METRICS_TOPIC, STEP_FIELDS, episode_topic, step_topic

TABLES = ("steps", "episodes", "metrics")
# The recorded fields of each table: name -> (kind, shape, unit, description), from dynarm.records.
TABLE_FIELDS = {"steps": STEP_FIELDS, "episodes": EPISODE_FIELDS, "metrics": METRICS_FIELDS}
# Bump when the decoding changes; the field tables' hash is part of the key too, so a
# schema change in dynarm.recording rebuilds every cache without anyone remembering to bump.
CACHE_VERSION = "2"
_CACHE_KEY = "dynarm_cache"


class LoadError(Exception):
    """A file or run that cannot be read (message names it)."""


class TruncatedMCAPWarning(UserWarning):
    """A crashed (or still being written) MCAP file was read only as far as it goes."""


def polars_schema(table: str, *, arrays: bool = True) -> dict[str, pl.DataType]:
    """Polars dtypes of a table's recorded fields (vectors as Array, or List for parsing)."""
    out: dict[str, pl.DataType] = {}
    for name, (typ, shape, _, _) in TABLE_FIELDS[table].items():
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
