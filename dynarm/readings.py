"""The readings of the task: named sets of task parameters, the same for every variant.

Each is a Hydra config of the ``reading`` group (``dynarm/conf/reading/<name>.yaml``: the
run key ``reading`` and the task parameters it sets), chosen with ``reading=<name>`` on
the trainer's command line; :func:`task_overrides` gives the same parameters to
``make_env`` or ``gym.make``. What each reading means and why: docs/reading.md and
docs/experiments/traditional.md.
"""

from __future__ import annotations

import copy
import functools
from pathlib import Path

import yaml

from dynarm.errors import ConfigError

READINGS_DIR = Path(__file__).resolve().parent / "conf" / "reading"
READINGS = tuple(sorted(p.stem for p in READINGS_DIR.glob("*.yaml")))


@functools.cache
def _read(name: str) -> dict:
    # read once per process: setting labels ask for every reading of every run they name
    return yaml.safe_load((READINGS_DIR / f"{name}.yaml").read_text()).get("task", {})


def task_overrides(name: str) -> dict:
    """The task parameters reading ``name`` sets (nested, as ``apply_overrides`` takes them)."""
    if name not in READINGS:
        raise ConfigError(f"unknown reading {name!r}; available: {', '.join(READINGS)}")
    return copy.deepcopy(_read(name))  # a copy: callers may change it
