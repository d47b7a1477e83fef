"""Task configs: load ``tasks/<name>.yaml``, apply overrides, validate.

The YAML files are the single source of every task parameter. Validation is driven by
the defaults themselves (an override must have the default's type and shape) plus the
few choices and ranges below, so a new parameter needs no schema edit.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import yaml

# The task configs: inside the installed package (a wheel), else the repository's tasks/
# folder (a checkout or an editable install), where they are meant to be edited.
_PACKAGED = Path(__file__).resolve().parent / "task_configs"
TASKS_DIR = _PACKAGED if _PACKAGED.is_dir() else Path(__file__).resolve().parent.parent / "tasks"

CHOICES = {
    "observation": ("paper", "extended"),
    "ik_orientation": ("none", "hold"),
    "guide": ("ik", "field", "residual"),
    "reward.avoid": ("paper", "bounded"),
    "target.train_region": ("nominal", "wide"),
    "obstacles.train_placement": ("nominal", "between"),
}
# key -> (low, high, low_inclusive); None = unbounded
RANGES = {
    "dt": (0.0, None, False),
    "sim_freq": (0, None, False),
    "a_max": (0.0, None, False),
    "max_episode_steps": (0, None, False),
    "reward.delta": (0.0, None, False),
    "reward.rho": (0.0, None, True),
    "reward.eta": (0.0, None, False),
    "reward.k_o": (0.0, None, True),
    "ik.gain": (0.0, None, False),
    "ik.v_max": (0.0, None, False),
    "ik.damping": (0.0, None, True),
    "ik.w_max": (0.0, None, False),
    "obstacles.radius": (0.0, None, False),
    "obstacles.height": (0.0, None, False),
    "obstacles.train_speed_max": (0.0, None, True),
    "obstacles.box_half_width": (0.0, None, True),
    "start.train_half_range": (0.0, None, True),
    "target.wide_clearance": (0.0, None, True),
    "obstacles.between_at": (0.0, 1.0, True),
    "obstacles.between_offset": (0.0, None, True),
    "obstacles.between_fraction": (0.0, 1.0, True),
    "start.min_clearance": (0.0, None, True),
    "eval.start_half_range": (0.0, None, True),
    "eval.obstacle_offset": (0.0, None, True),
    "table.hole_half_width": (0.0, None, False),
    "table.thickness": (0.0, None, False),
}


# Task parameters added after runs were first recorded, with the value that reproduces
# those older runs: a run config without them is read as having them (fill_later_keys).
LATER_KEYS = {
    "guide": "ik",
    "reward.avoid": "paper",
    "target.train_region": "nominal",
    "target.wide_box": [[0.10, -0.75, 0.25], [1.10, 0.00, 0.50]],
    "target.wide_clearance": 0.05,
    "obstacles.train_placement": "nominal",
    "obstacles.between_at": [0.2, 0.8],
    "obstacles.between_offset": 0.25,
    "obstacles.between_fraction": 1.0,
}


class ConfigError(ValueError):
    """A bad task name or parameter; the message is one line meant for the user."""


def available_tasks() -> list[str]:
    return sorted(p.stem for p in TASKS_DIR.glob("*.yaml"))


def load_task_config(name: str, overrides: dict[str, Any] | None = None) -> dict:
    """The validated config of task ``name`` with ``overrides`` (nested or dotted keys)."""
    path = TASKS_DIR / f"{name}.yaml"
    if not path.is_file():
        raise ConfigError(f"unknown task {name!r}; available: {', '.join(available_tasks())}")
    cfg = yaml.safe_load(path.read_text())
    return apply_overrides(cfg, overrides or {})


def apply_overrides(defaults: dict, overrides: dict[str, Any]) -> dict:
    cfg = copy.deepcopy(defaults)
    for key, value in flatten_keys(overrides).items():
        if key == "name":
            if value != cfg["name"]:
                raise ConfigError(f"task name {value!r} does not match config {cfg['name']!r}")
            continue
        parent, leaf = _lookup(cfg, key)
        parent[leaf] = _check(key, parent[leaf], value)
    validate(cfg)
    return cfg


def fill_later_keys(cfg: dict) -> dict:
    """``cfg`` (a task config from a run) with every missing key of :data:`LATER_KEYS` set, in place."""
    for dotted, value in LATER_KEYS.items():
        node = cfg
        *parents, leaf = dotted.split(".")
        for part in parents:
            if not isinstance(node.get(part), dict):
                break
            node = node[part]
        else:
            node.setdefault(leaf, copy.deepcopy(value))
    return cfg


def validate(cfg: dict) -> None:
    """Choices and ranges on a whole config (also run on configs read back from runs)."""
    flat = flatten_keys(cfg)
    for key, allowed in CHOICES.items():
        if flat[key] not in allowed:
            raise ConfigError(f"task parameter {key}={flat[key]!r} must be one of {', '.join(allowed)}")
    for key, (lo, hi, inclusive) in RANGES.items():
        values = flat[key] if isinstance(flat[key], list) else [flat[key]]
        for v in values:
            if lo is not None and (v < lo or (v == lo and not inclusive)):
                raise ConfigError(f"task parameter {key}={flat[key]!r} out of range: must be {'>=' if inclusive else '>'} {lo}")
            if hi is not None and v > hi:
                raise ConfigError(f"task parameter {key}={flat[key]!r} out of range: must be <= {hi}")
    box_lo, box_hi = flat["target.wide_box"]
    if not all(a < b for a, b in zip(box_lo, box_hi)):
        raise ConfigError(f"task parameter target.wide_box={flat['target.wide_box']!r} must be [low, high] with low < high per axis")
    lo, hi = flat["eval.speed"]
    if not 0 <= lo <= hi:
        raise ConfigError(f"task parameter eval.speed={flat['eval.speed']!r} must be [lo, hi] with 0 <= lo <= hi")
    if flat["sim_freq"] * flat["dt"] % 1 > 1e-9 and abs(flat["sim_freq"] * flat["dt"] % 1 - 1) > 1e-9:
        raise ConfigError(f"dt={flat['dt']} must be a whole number of physics steps at sim_freq={flat['sim_freq']}")


def flatten_keys(d: dict, prefix: str = "") -> dict[str, Any]:
    """A nested config as ``{"a.b.c": leaf}``."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten_keys(v, key + "."))
        else:
            out[key] = v
    return out


def _lookup(cfg: dict, dotted: str) -> tuple[dict, str]:
    node = cfg
    parts = dotted.split(".")
    for i, part in enumerate(parts):
        if not isinstance(node, dict) or part not in node:
            known = ", ".join(sorted(node)) if isinstance(node, dict) else ""
            where = ".".join(parts[:i]) or "task"
            raise ConfigError(f"unknown task parameter {dotted!r} (no {part!r} in {where}; known: {known})")
        if i < len(parts) - 1:
            node = node[part]
    return node, parts[-1]


def _check(key: str, default: Any, value: Any) -> Any:
    """Coerce ``value`` to the type and shape of ``default`` or raise ConfigError."""
    if isinstance(default, dict):
        raise ConfigError(f"task parameter {key!r} is a group; set its fields, e.g. {key}.{next(iter(default))}")
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"task parameter {key}={value!r} must be true or false")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"task parameter {key}={value!r} must be an integer")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"task parameter {key}={value!r} must be a number")
        if not math.isfinite(value):
            raise ConfigError(f"task parameter {key}={value!r} must be finite")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ConfigError(f"task parameter {key}={value!r} must be a string")
        return value
    if isinstance(default, list):
        if not isinstance(value, (list, tuple)) or len(value) != len(default):
            raise ConfigError(f"task parameter {key}={value!r} must be a list of {len(default)} like {default!r}")
        return [_check(f"{key}[{i}]", d, v) for i, (d, v) in enumerate(zip(default, value))]
    raise ConfigError(f"task parameter {key!r} cannot be overridden")
