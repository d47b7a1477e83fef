"""Finds run directories and reads what each one is: its config, task, algorithm, variant, seed,
setting and recorded files.

A run directory has ``config.yaml`` or ``mcap/``; a directory that is not itself a run stands
for every run below it (:func:`find_runs`). A run's config is its ``config.yaml``
(``dynarm.rundir.read_config``: the keys added since older runs were recorded filled in) or,
where that is missing or broken, the config its MCAP files carry.
"""

from __future__ import annotations

import functools
import glob
import os
from dataclasses import dataclass, field
from pathlib import Path
from collections.abc import Iterable

import polars as pl

from dynarm.recording import SPLITS, read_mcap_config
from dynarm.rundir import RunDirError
from dynarm.rundir import read_config as read_run_config
from dynarm.variants import variant_of

from .exported import is_export
from .settings import config_value, setting_of

# The columns every loaded table starts with: which run, split and file a row comes from.
RUN_COLUMNS = ("run", "task", "algo", "variant", "setting", "seed", "split", "file_index")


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
    exported: bool = False  # an exported run (CSVs, see dynarm.tools.exported), not a dataset
    # what it was trained with (setting_of); load() sets it among all the runs it loads
    setting: str | None = None
    refused: str | None = None  # why training would refuse its config.yaml (:func:`config_problem`)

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

    def tag(self, df: pl.DataFrame, split: str, index: int) -> pl.DataFrame:
        """``df`` (a table of this run's ``split``, from file ``index``; -1: none) with the
        :data:`RUN_COLUMNS` in front."""
        tags = [
            pl.lit(self.name, pl.String).alias("run"),
            pl.lit(self.task, pl.String).alias("task"),
            pl.lit(self.algo, pl.String).alias("algo"),
            pl.lit(self.variant, pl.String).alias("variant"),
            pl.lit(self.setting, pl.String).alias("setting"),
            pl.lit(self.seed, pl.Int64).alias("seed"),
            pl.lit(split, pl.String).alias("split"),
            pl.lit(index, pl.Int64).alias("file_index"),
        ]
        return df.select(*tags, pl.all())


def _variant(cfg: dict) -> str | None:
    v = config_value(cfg, "variant")
    if isinstance(v, dict):  # a hydra config group: variant: {name: improved, ...}
        v = v.get("name")
    if v is not None:
        return str(v)
    # Fall back to the two switches wherever the config keeps them.
    for where in ("", "task.", "algo."):
        g, a = config_value(cfg, where + "guidance"), config_value(cfg, where + "adaptive_reward")
        if g is not None and a is not None:
            return variant_of(g, a)
    return None


def _is_run_dir(p: Path) -> bool:
    return (p / "config.yaml").is_file() or (p / "mcap").is_dir()  # an export has config.yaml too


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


@functools.cache
def _defaults(task: str, algo: str) -> dict:
    """dynarm.config.defaults, once per pair (a task's YAML checked anew costs ~0.1 s); only read."""
    from dynarm.config import defaults

    return defaults(task, algo)


def config_problem(c: dict) -> str | None:
    """Why training would refuse the run config ``c`` (a value of the wrong type or out of
    range), or None. The keys ``c`` lacks are taken at their defaults: a run recorded before
    a key existed (or a small synthetic one) is checked on the keys it has."""
    from dynarm.algos import algo_config
    from dynarm.config import ConfigError, check_settings, check_task

    def over(base: dict, top: dict) -> dict:
        return {**base, **{k: over(base[k], v) if isinstance(v, dict) and isinstance(base.get(k), dict) else v
                           for k, v in top.items()}}

    try:
        full = over(_defaults(c["task"]["name"], c["algo"]["name"]), c)  # names read_config checked
        check_settings(full)
        check_task(full["task"], "task")
        algo_config(full["algo"]["name"], {k: v for k, v in full["algo"].items() if k != "name"})
    except ConfigError as e:
        return str(e)
    return None


def read_run_info(path: Path) -> tuple[RunInfo, list[str]]:
    """Config and file list of one run directory. Returns (info, warnings)."""
    path = Path(path)
    warns: list[str] = []
    files = {s: sorted((path / "mcap").glob(f"{s}-*.mcap")) for s in SPLITS}
    cfg: dict | None = None
    refused = None
    if (path / "config.yaml").is_file():
        try:
            cfg = read_run_config(path)
            refused = config_problem(cfg)
        except RunDirError:  # load() reports it as an error; the config stored in the MCAP stands in
            cfg = None
    if cfg is None:
        for f in files["train"] + files["eval"]:
            try:
                cfg = read_mcap_config(f)
                break
            except Exception:
                continue
    if cfg is None:
        warns.append(f"{path}: no config.yaml and no config in its MCAP files; task/algo/variant/seed unknown")
        cfg = {}
    seed = config_value(cfg, "seed")
    episodes = config_value(cfg, "episodes")
    dt = config_value(cfg, "task.dt")
    info = RunInfo(
        name=path.name,
        path=path,
        config=cfg,
        task=config_value(cfg, "task.name"),
        algo=config_value(cfg, "algo.name"),
        variant=_variant(cfg),
        seed=int(seed) if seed is not None else None,
        episodes=int(episodes) if episodes is not None and not refused else None,
        dt=float(dt) if dt is not None and not refused else None,
        eval_task=config_value(cfg, "eval.task") or config_value(cfg, "task.name"),
        files=files,
        exported=is_export(path),
        setting=setting_of(cfg),
        refused=refused,
    )
    return info, warns
