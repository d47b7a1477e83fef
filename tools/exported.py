"""The files of an exported run (``dynarm.tools.export`` writes them) and reading one back into
the frame a recording gives.

An exported run is a directory with ``config.yaml`` and ``train_episodes.csv`` but no ``mcap/``
(``results/runs/<group>/<run>``). Its CSVs hold training episodes (``train_episodes.csv``; the
fields it leaves out come back null) and metrics, evaluation episodes (``eval_trials.csv``,
with the per-trial ``path_length``, ``jerk_ms`` and ``clearance`` of
``dynarm.tools.stats.episode_metrics``) and the evaluation steps of the first scenarios
(``eval_paths.csv``, vectors flattened to ``q_0``.. ``obstacle_pos_1_2``). No training steps.
A CSV that is cut short or malformed is a :class:`~dynarm.tools.mcap_file.LoadError` naming it.
"""

from __future__ import annotations

import io
import itertools
from pathlib import Path
from collections.abc import Sequence

import numpy as np
import polars as pl

from .mcap_file import TABLE_FIELDS, LoadError, polars_schema

# An exported run's CSV for each (split, table).
EXPORT_FILES = {
    ("train", "episodes"): "train_episodes.csv",
    ("train", "metrics"): "train_metrics.csv",
    ("eval", "episodes"): "eval_trials.csv",
    ("eval", "steps"): "eval_paths.csv",
}
# Per-trial metrics (dynarm.tools.stats.episode_metrics) an export's evaluation episodes carry.
TRIAL_METRICS = ("path_length", "jerk_ms", "clearance")
# Columns an export's CSV may hold beyond the recorded fields.
_EXPORT_EXTRA = {"file_index": pl.Int64, **{c: pl.Float64 for c in TRIAL_METRICS}}


def is_export(p: Path) -> bool:
    """An exported run: config.yaml and train_episodes.csv, no recordings."""
    p = Path(p)
    return (p / "config.yaml").is_file() and (p / EXPORT_FILES["train", "episodes"]).is_file() and not (p / "mcap").is_dir()


EXPORT_REQUIRED = {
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
    for name, (typ, shape, _, _) in TABLE_FIELDS[table].items():
        for c in _element_names(name, shape) if typ == "vec" else [name]:
            out[c] = name
    return out


def flatten(df: pl.DataFrame, table: str) -> pl.DataFrame:
    """A table's frame with each vector column as one Float64 column per element (CSV has no arrays)."""
    exprs = []
    for c in df.columns:
        spec = TABLE_FIELDS[table].get(c)
        if spec is None or spec[0] != "vec":
            exprs.append(pl.col(c))
            continue
        for col, idx in zip(_element_names(c, spec[1]), itertools.product(*map(range, spec[1]))):
            e = pl.col(c)
            for i in idx:
                e = e.arr.get(i)
            exprs.append(e.alias(col))
    return df.select(exprs)


def first_line(e: BaseException) -> str:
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
        raise LoadError(f"{path}: not a readable CSV ({type(e).__name__}: {first_line(e)})") from None
    cols: list[pl.Series] = []
    for name, dt in schema.items():
        spec = TABLE_FIELDS[table][name]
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
