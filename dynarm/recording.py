"""Every run is a dataset: the MCAP writer the trainer and the evaluator use.

One :class:`RunRecorder` per split (``train`` or ``eval``) writes
``<mcap_dir>/<split>-<index:05d>.mcap``; :meth:`RunRecorder.rotate` starts the next index
(the trainer rotates at checkpoints, so a file is never longer than one checkpoint period).

File format (the fields are those of ``dynarm.records``; ``docs/data.md`` lists each one and its unit,
``docs/foxglove.md`` what Foxglove and the ``mcap`` CLI show of a file):

* zstd-compressed chunks, JSON messages, one jsonschema per message type, registered as
  ``dynarm.Step`` (topic ``/{split}/step``), ``dynarm.Episode`` (``/{split}/episode``) and
  ``dynarm.TrainMetrics`` (``/train/metrics``). The stock ``mcap`` reader decodes
  everything with ``json.loads``; nothing dynarm-specific is needed to read a file.
* ``foxglove.SceneUpdate`` (topic ``/{split}/scene``, unless ``scene=False``): one message per
  step, the arm, cylinders, target, table and tip path after the step in Foxglove's own
  schema (``dynarm.scene_msgs``), so Foxglove's 3-D panel plays an episode back as it is.
* MCAP metadata ``config`` = ``{"json": <the run's resolved config as JSON>}`` and
  ``run`` = ``{"split", "file_index", "format_version"}`` in every file, so one file on its
  own says what produced it.
* Time. ``log_time`` is simulated time on a timeline of episodes laid end to end in the
  order they are written: episode k starts at ``start_k`` (0 for the first, then the end
  of the one before plus :data:`EPISODE_GAP_NS`), a step and its scene are at
  ``start_k + sim_time`` (so steps are ``dt`` apart and Foxglove plays them at the recorded
  speed), the episode summary at its last step's time, a metrics record at the end of the
  last episode written before it. The timeline goes on across :meth:`rotate`, and a
  recorder opened with ``start_index > 0`` goes on after the previous file's last log time,
  so the files of a split never overlap; the same run gives the same log times.
  ``publish_time`` is the wall clock, ``time.time_ns()`` when the message was handed to the
  writer (strictly increasing within a recorder, also across :meth:`rotate`): steps of an
  episode are written together when it ends, so it is a write time, not when a step happened.
  (Format 1 had wall clock in both; log times are no longer unique across topics: a step,
  its scene and the episode's summary share one.)
* Crash safety: :meth:`write_episode` writes the episode's steps and its summary and then
  closes the chunk (``Writer.flush()``) and flushes the file, so a ``kill -9`` loses only
  episodes not yet passed to it. Training metrics are batched until the next episode (or
  :meth:`rotate` / :meth:`close`). A crashed file has no summary/footer; ``dynarm.tools.mcap_file``
  recovers it with ``mcap.stream_reader.StreamReader``. No fsync: this protects against a
  killed process, not against losing power. SIGINT and SIGTERM wait until a write, a rotation
  or a close is done (``dynarm.cli.signals_deferred``), so an interrupted run's file is closed whole.
  A write the machine refuses (a full disk, a file-size limit) leaves the file as a crashed one
  (closed without its footer: writing one would fail the same way) and the recorder closed.
* Non-finite floats (NaN, ±inf) are written as JSON ``null`` (JSON has no NaN).
"""

from __future__ import annotations

import json
import math
import time
import warnings
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader
from mcap.records import Message, Metadata
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from dynarm.cli import signals_deferred
from dynarm.records import EPISODE_FIELDS, METRICS_FIELDS, STEP_FIELDS

__all__ = [
    "SPLITS",
    "STEP_FIELDS",
    "EPISODE_FIELDS",
    "METRICS_FIELDS",
    "SCHEMA_NAMES",
    "FORMAT_VERSION",
    "RunRecorder",
    "read_mcap_config",
    "step_topic",
    "episode_topic",
    "scene_topic",
    "METRICS_TOPIC",
    "SCENE_SCHEMA_NAME",
    "EPISODE_GAP_NS",
    "json_schema",
]

FORMAT_VERSION = "2"
SPLITS = ("train", "eval")
METRICS_TOPIC = "/train/metrics"
SCENE_SCHEMA_NAME = "foxglove.SceneUpdate"
# Pause between two episodes on the log-time timeline: Foxglove shows the last frame of an
# episode for a second before the next one starts, and episodes can never overlap.
EPISODE_GAP_NS = 1_000_000_000


def step_topic(split: str) -> str:
    return f"/{split}/step"


def episode_topic(split: str) -> str:
    return f"/{split}/episode"


def scene_topic(split: str) -> str:
    return f"/{split}/scene"


SCHEMA_NAMES = {"step": "dynarm.Step", "episode": "dynarm.Episode", "metrics": "dynarm.TrainMetrics"}
_FIELDS = {"step": STEP_FIELDS, "episode": EPISODE_FIELDS, "metrics": METRICS_FIELDS}
_TITLES = {
    "step": "One control step of one episode",
    "episode": "Summary of one finished episode",
    "metrics": "Training metrics at one logging point",
}


def json_schema(kind: str) -> dict:
    """The jsonschema (draft 2020-12) registered for message kind step|episode|metrics."""
    fields = _FIELDS[kind]
    props: dict[str, Any] = {}
    for name, (typ, shape, unit, desc) in fields.items():
        d = desc + (f" [{unit}]" if unit else "")
        # Floats may be null: non-finite values, and metrics that do not apply (DDPG alpha).
        if typ == "vec":
            inner: dict[str, Any] = {"type": ["number", "null"]}
            for n in reversed(shape):
                inner = {"type": "array", "items": inner, "minItems": n, "maxItems": n}
            props[name] = {**inner, "description": d}
        else:
            t = {"int": "integer", "float": ["number", "null"], "bool": "boolean"}[typ]
            props[name] = {"type": t, "description": d}
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": SCHEMA_NAMES[kind],
        "description": _TITLES[kind],
        "type": "object",
        "properties": props,
        "required": list(fields),
    }


def _jsonable(x: Any) -> Any:
    # json.dumps fallback for numpy / torch values the trainer may hand over.
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if hasattr(x, "detach") and hasattr(x, "tolist"):  # torch.Tensor, without importing torch
        return x.detach().cpu().tolist()
    raise TypeError(f"cannot encode {type(x).__name__} as JSON")


def _finite(x: Any) -> Any:
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    return x


def _normalise(msg: dict, kind: str, where: str) -> dict:
    """Check a message against its field table and coerce values to plain JSON types."""
    fields = _FIELDS[kind]
    missing = [k for k in fields if k not in msg]
    if missing:
        raise ValueError(f"{where}: missing field(s) {', '.join(missing)} ({SCHEMA_NAMES[kind]})")
    out = dict(msg)  # unknown extra fields are kept, encoded as they are
    for name, (typ, shape, _, _) in fields.items():
        v = msg[name]
        if v is None:
            if typ in ("float", "vec"):
                continue
            raise ValueError(f"{where}: field {name!r} is null ({typ} expected)")
        try:
            if typ == "vec":
                a = np.asarray(_jsonable(v) if hasattr(v, "detach") else v, dtype=np.float64)
                if a.shape != shape:
                    raise ValueError(f"shape {a.shape}, expected {shape}")
                out[name] = a.tolist()
            elif typ == "float":
                out[name] = float(v)
            elif typ == "int":
                if isinstance(v, float) and not v.is_integer():
                    raise ValueError(f"{v!r} is not an integer")
                out[name] = int(v)
            else:
                out[name] = bool(v)
        except (TypeError, ValueError) as e:
            raise ValueError(f"{where}: field {name!r}: {e}") from None
    return out


def _encode(msg: dict) -> bytes:
    try:
        s = json.dumps(msg, default=_jsonable, allow_nan=False, separators=(",", ":"))
    except ValueError:  # a NaN/inf somewhere: rare, so only then pay for the walk
        s = json.dumps(_finite(msg), default=_jsonable, allow_nan=False, separators=(",", ":"))
    return s.encode()


class RunRecorder:
    """Writes one split of a run to ``mcap_dir/{split}-{index:05d}.mcap`` (see module doc).

    ``scene=False`` leaves out the ``/{split}/scene`` topic (everything else is unchanged).
    """

    def __init__(self, mcap_dir: Path, split: str, config: dict, start_index: int = 0, *, scene: bool = True):
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        if int(start_index) < 0:
            raise ValueError(f"start_index must be >= 0, got {start_index}")
        self.mcap_dir = Path(mcap_dir)
        self.split = split
        try:
            self._config_json = json.dumps(config, default=_jsonable, sort_keys=True)
        except TypeError as e:
            raise ValueError(f"config is not JSON-serialisable: {e}") from None
        self._index = int(start_index)
        self._last_ns = 0
        self._pending_metrics = False
        self._closed = False
        self.episodes_written = 0  # by this recorder, over all its files
        self._scene = None
        if scene:
            # Imported here: only a recorder that draws needs the arm's kinematics; readers of
            # the topic names (dynarm.tools.mcap_file, dynarm.tools.datadoc) do not.
            from dynarm import scene_msgs

            self._scene = scene_msgs.SceneBuilder(scene_msgs.scene_task_config(config, split))
            self._scene_schema = json.dumps(scene_msgs.scene_update_schema()).encode()
        self.mcap_dir.mkdir(parents=True, exist_ok=True)
        # The log-time timeline (module doc): end of the last episode written (None: none
        # yet) and the last metrics time, so metrics times strictly increase too.
        self._t_end: int | None = self._previous_end(self._index)
        self._t_metrics = -1
        self._open(self._index)

    # -- file handling -------------------------------------------------------------------
    def path_for(self, index: int) -> Path:
        return self.mcap_dir / f"{self.split}-{index:05d}.mcap"

    @property
    def path(self) -> Path:
        """The file being written now."""
        return self.path_for(self._index)

    @property
    def file_index(self) -> int:
        return self._index

    def _open(self, index: int) -> None:
        path = self.path_for(index)
        try:
            # "x": never overwrite a dataset already written.
            self._file = open(path, "xb")
        except FileExistsError:
            raise FileExistsError(
                f"{path} already exists; refusing to overwrite recorded data "
                f"(resume with start_index past the last file, or write to a new run directory)"
            ) from None
        w = Writer(self._file, compression=CompressionType.ZSTD)
        w.start(profile="", library="dynarm.recording")
        w.add_metadata("config", {"json": self._config_json})
        w.add_metadata("run", {"split": self.split, "file_index": str(index), "format_version": FORMAT_VERSION})
        ids = {}
        for kind in ("step", "episode") + (("metrics",) if self.split == "train" else ()):
            ids[kind] = w.register_schema(
                SCHEMA_NAMES[kind], "jsonschema", json.dumps(json_schema(kind)).encode()
            )
        self._ch_step = w.register_channel(step_topic(self.split), "json", ids["step"])
        self._ch_episode = w.register_channel(episode_topic(self.split), "json", ids["episode"])
        self._ch_metrics = w.register_channel(METRICS_TOPIC, "json", ids["metrics"]) if "metrics" in ids else None
        # Registered after the dynarm topics, so their schema and channel ids do not depend on the switch.
        self._ch_scene = None
        if self._scene is not None:
            sid = w.register_schema(SCENE_SCHEMA_NAME, "jsonschema", self._scene_schema)
            self._ch_scene = w.register_channel(scene_topic(self.split), "json", sid)
        self._writer = w
        self._file.flush()  # header + metadata on disk at once: a crashed file still says what it is

    def _finish(self) -> None:
        self._writer.finish()
        self._file.flush()
        self._file.close()
        self._pending_metrics = False

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"RunRecorder for {self.mcap_dir} ({self.split}) is closed")

    @contextmanager
    def _writing(self):
        """A write that signals do not cut in two; a write the machine refuses (OSError) closes
        the file as it stands (no footer: writing it would fail the same way) and the recorder."""
        with signals_deferred():
            try:
                yield
            except OSError as e:
                self._closed = True
                try:
                    self._file.close()
                except OSError:
                    pass  # what the buffer still held cannot be written either
                raise OSError(e.errno, e.strerror, str(self.path)) from None

    def _now(self) -> int:
        t = time.time_ns()
        self._last_ns = t if t > self._last_ns else self._last_ns + 1
        return self._last_ns

    def _add(self, channel: int, data: bytes, log_time: int) -> None:
        self._writer.add_message(channel_id=channel, log_time=log_time, publish_time=self._now(), data=data)

    def _previous_end(self, index: int) -> int | None:
        """Last log time in the file before ``index`` of this split (a resumed run goes on after it)."""
        prev = self.path_for(index - 1)
        if index == 0 or not prev.is_file():
            return None
        try:
            with open(prev, "rb") as f:
                stats = make_reader(f).get_summary().statistics
                return int(stats.message_end_time) if stats.message_count else None
        except Exception:
            pass
        end = None  # a crashed file (no summary): read it as far as it goes
        try:
            with open(prev, "rb") as f:
                for rec in StreamReader(f).records:
                    if isinstance(rec, Message):
                        end = rec.log_time if end is None else max(end, rec.log_time)
        except Exception:
            pass
        return end

    def _episode_times(self, steps: list[dict]) -> list[int]:
        """Log times of an episode's steps: its start on the timeline plus each step's sim_time."""
        start = 0 if self._t_end is None else self._t_end + EPISODE_GAP_NS
        out: list[int] = []
        for s in steps:
            st = s.get("sim_time")
            t = start + round(st * 1e9) if isinstance(st, float) and math.isfinite(st) else start
            out.append(max(t, out[-1] + 1) if out else max(t, start))  # strictly increasing, even if sim_time is not
        return out

    def _scene_payloads(self, steps: list[dict], times: list[int], ep) -> list[bytes]:
        if self._scene is None:
            return []
        try:
            return self._scene.episode(steps, times)
        except Exception as e:  # the data matters more than its picture: record the episode without it
            warnings.warn(f"{self.path}: episode {ep} recorded without its scene ({type(e).__name__}: {e})",
                          RuntimeWarning, stacklevel=3)
            return []

    # -- public API ----------------------------------------------------------------------
    def write_episode(self, steps: list[dict], summary: dict) -> None:
        """Write one finished episode's steps, then its summary; then flush to disk."""
        self._check_open()
        # Validate everything before writing anything, so a bad episode leaves no partial trace.
        ep = summary.get("episode", "?") if isinstance(summary, dict) else "?"
        norm = [_normalise(s, "step", f"episode {ep} step {i}") for i, s in enumerate(steps)]
        payloads = [_encode(s) for s in norm]
        summary_payload = _encode(_normalise(summary, "episode", f"episode {ep} summary"))
        times = self._episode_times(norm)
        t_last = times[-1] if times else (0 if self._t_end is None else self._t_end + EPISODE_GAP_NS)
        scenes = self._scene_payloads(norm, times, ep)
        with self._writing():
            for i, p in enumerate(payloads):
                self._add(self._ch_step, p, times[i])
                if scenes:
                    self._add(self._ch_scene, scenes[i], times[i])
            self._add(self._ch_episode, summary_payload, t_last)
            self._t_end = t_last
            self._writer.flush()  # closes the chunk and flushes the file object
            self._pending_metrics = False
            self.episodes_written += 1

    def write_metrics(self, metrics: dict) -> None:
        """Write one training-metrics record (train split only); on disk at the next episode."""
        self._check_open()
        if self._ch_metrics is None:
            raise ValueError(f"training metrics go to the train split, this recorder writes {self.split!r}")
        payload = _encode(_normalise(metrics, "metrics", "metrics"))
        self._t_metrics = max(self._t_end or 0, self._t_metrics + 1)
        with self._writing():
            self._add(self._ch_metrics, payload, self._t_metrics)
            self._pending_metrics = True

    def flush(self) -> None:
        """Put everything written so far on disk (closes the current chunk)."""
        self._check_open()
        with self._writing():
            self._writer.flush()
            self._pending_metrics = False

    def rotate(self) -> int:
        """Finish the current file and open the next index; returns the new index."""
        self._check_open()
        with self._writing():
            self._finish()
            self._index += 1
            self._open(self._index)
        return self._index

    def close(self) -> None:
        """Finish the current file (valid even if empty). Safe to call twice."""
        if self._closed:
            return
        with self._writing():
            self._finish()
        self._closed = True

    def __enter__(self) -> RunRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_mcap_config(mcap_path: Path | str) -> dict:
    """The run config stored in an MCAP file's ``config`` metadata (works on crashed files)."""
    path = Path(mcap_path)
    with open(path, "rb") as f:
        try:
            for m in make_reader(f).iter_metadata():
                if m.name == "config":
                    return json.loads(m.metadata["json"])
        except Exception:
            # No footer/summary (a crashed file): the metadata record sits right after the
            # header, so a sequential read finds it at once.
            f.seek(0)
            try:
                for rec in StreamReader(f).records:
                    if isinstance(rec, Metadata) and rec.name == "config":
                        return json.loads(rec.metadata["json"])
            except Exception as e:
                raise ValueError(f"{path}: cannot read MCAP metadata ({type(e).__name__}: {e})") from None
    raise KeyError(f"{path}: no 'config' metadata in this MCAP file")


class NullRecorder:
    """A RunRecorder that writes nothing (``record=false``: benchmarks of what recording costs)."""

    def __init__(self, start_index: int = 0):
        self._index = int(start_index)

    def write_episode(self, steps, summary) -> None:
        pass

    def write_metrics(self, metrics) -> None:
        pass

    def rotate(self) -> int:
        self._index += 1
        return self._index

    def close(self) -> None:
        pass
