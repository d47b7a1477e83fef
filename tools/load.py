"""Loads recorded runs (MCAP, see ``dynarm.recording``) and exported runs (CSV, see
``dynarm.tools.export``) into one :class:`Dataset` of polars frames.

``load(["datasets"])`` -> :class:`Dataset` with frames ``steps``, ``episodes`` and
``metrics`` (one row per message) and ``runs`` (one row per run), each data row tagged with
``run, task, algo, variant, setting, seed, split, file_index`` from the run's config
(:data:`~dynarm.tools.runs.RUN_COLUMNS`). The parts: finding runs and reading their configs
(:mod:`dynarm.tools.runs`), a run's training setting (:mod:`dynarm.tools.settings`), one MCAP
file through its parquet cache (:mod:`dynarm.tools.mcap_file`), an exported run's CSVs
(:mod:`dynarm.tools.exported`: the same frames, same dtypes and tags; no training steps).
Problems are collected in ``Dataset.errors`` / ``Dataset.warnings`` and never stop the other
runs from loading: a file that is not MCAP, a CSV cut short, or a run directory without
recordings is an error naming it; a crashed (truncated) MCAP file a warning saying what was
recovered; an export from before ``eval_trials.csv`` gives its training frames and a warning.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from collections.abc import Callable, Iterable, Sequence
from typing import TypeVar

import polars as pl
from tqdm import tqdm

from dynarm.config import ALGO_CONFIGS, available_tasks
from dynarm.recording import SPLITS
from dynarm.rundir import problems

from .exported import EXPORT_FILES, EXPORT_REQUIRED, first_line, read_export_csv
from .mcap_file import TABLES, LoadError, TruncatedMCAPWarning, polars_schema, read_mcap_file, tables_for
from .runs import RUN_COLUMNS, RunInfo, find_runs, read_run_info
from .settings import settings_of

T = TypeVar("T")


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
        if info.algo not in ALGO_CONFIGS or info.task not in available_tasks() or info.refused:
            # a config training would refuse: left out, as every entry point refuses it
            errors.extend(problems(d) or [f"{d / 'config.yaml'}: left out: {info.refused}" if info.refused else
                                          f"{d}: left out: task {info.task!r}, algorithm {info.algo!r} unknown"])
            continue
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
        got = _read_noting(errors, f, lambda: read_mcap_file(f, want, use_cache=use_cache))
        if got is None:
            continue
        fd, w = got
        warns.extend(w)
        if fd.truncated:
            warnings.warn(fd.note, TruncatedMCAPWarning, stacklevel=2)
        try:
            index = int(f.stem.split("-", 1)[1])
        except (IndexError, ValueError):
            index = -1
        for t in want:
            parts[t].append(info.tag(fd.tables[t], split, index))

    frames = {}
    for t in TABLES:
        frames[t] = pl.concat(parts[t], how="diagonal_relaxed") if parts.get(t) else _empty(t)
    runs = pl.DataFrame([i.row() for i in infos.values()]) if infos else pl.DataFrame(
        schema={"run": pl.String, "task": pl.String, "algo": pl.String, "variant": pl.String, "setting": pl.String,
                "seed": pl.Int64}
    )
    return Dataset(runs, frames["steps"], frames["episodes"], frames["metrics"], infos, errors, warns)


def _read_noting(errors: list[str], path: Path, read: Callable[[], T]) -> T | None:
    """``read()``, or None with its error added to ``errors``: a LoadError's own line, anything
    else (unexpected) named by the file, so that the other files still load."""
    try:
        return read()
    except LoadError as e:
        errors.append(str(e))
    except Exception as e:
        errors.append(f"{path}: {type(e).__name__}: {first_line(e)}")
    return None


def load_run(path: str | Path, **kw) -> Dataset:
    """One run directory (convenience for dynarm.tools.replay and notebooks)."""
    return load([str(path)], **kw)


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
            df = _read_noting(errors, path, lambda: read_export_csv(path, table, EXPORT_REQUIRED[split, table]))
            if df is None:
                continue
            # The evaluation CSVs keep the recording's file index ("latest file wins" stays
            # readable); training rows have none (-1).
            index = df["file_index"] if "file_index" in df.columns else None
            tagged = info.tag(df.drop("file_index", strict=False), split, -1)
            if index is not None:
                tagged = tagged.with_columns(index.alias("file_index"))
            frames.append((table, tagged))
    return frames, errors, warns
