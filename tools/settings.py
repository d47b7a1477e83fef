"""Names what a run was trained with — its setting — so that statistics, tables and figures pool
runs only within one.

:func:`setting_of` is the run's reading and the options it changed (e.g. ``paper``,
``reachable``, ``paper, between, extended obs``); runs of one label trained otherwise in any
other way get the label plus `` #<6 hex>`` (:func:`settings_of`, :func:`setting_hash`), so they
are never pooled. A config is a run's as ``dynarm.rundir.read_config`` reads it (or as an MCAP
file stores it: the keys added since older runs were recorded are filled in the same way).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterable

from dynarm.config import default as schema_default
from dynarm.config import flatten_keys, migrate
from dynarm.readings import READINGS, task_overrides


def config_value(cfg: dict, dotted: str):
    """The value at a dotted key (``task.obstacles.radius``) of a config; None where absent."""
    cur = cfg
    for k in dotted.split("."):
        if not isinstance(cur, dict) or k not in cur:
            return None
        cur = cur[k]
    return cur

# The options a setting's label names, in this order: (config key, its default — the schema's,
# dynarm.config.default —, the label's words for another value). A run at every default is
# labelled by its reading alone; an option its reading sets (reachable: wide targets) is named
# only when it differs from that.
_LABELS: tuple[tuple[str, Callable[[object], str]], ...] = (
    ("task.guide", lambda v: f"{v} guide"),  # "field guide", "residual guide"
    ("task.residual_scale", lambda v: f"residual ×{v:g}"),  # "residual ×0.3": the correction up to 0.3 a_max
    ("task.residual_near", lambda v: f"rising within {v:g} m"),  # "rising within 0.15 m": ... more near the cylinders
    ("task.residual_scale_near", lambda v: f"×{v:g} at contact"),  # "×0.8 at contact" (default ×1)
    ("task.obstacles.train_placement", str),  # "between"
    ("task.obstacles.between_fraction", lambda v: f"in {v:.0%} of episodes"),  # "between, in 50% of episodes"
    ("task.target.train_region", lambda v: f"{v} targets"),  # "wide targets"
    ("task.start.train_half_range", lambda v: f"starts ±{v:g} rad"),  # "starts ±0.25 rad"
    ("task.observation", lambda v: f"{v} obs"),  # "extended obs"
    ("task.done_outside_blend", lambda v: "R_done unblended"),  # R_done added after the beta blend
    ("task.reward.avoid", lambda v: f"{v} R_avoid"),  # "bounded R_avoid": 0 beyond d_b
    ("task.reward.detour", lambda v: f"R_detour ×{v:g}"),  # "R_detour ×5": the path term paid at weight 5
    ("task.reward.step_cost", lambda v: f"step cost {v:g}"),  # "step cost 0.3": R_step paid at weight 0.3
    ("task.reward.action_cost", lambda v: f"action cost {v:g}"),  # "action cost 1": R_action paid at weight 1
    ("algo.critic_layer_norm", lambda v: "critic LN"),
    # DDPG's clipped double Q, its default (SAC has no such key: never named)
    ("algo.twin_critics", lambda v: "twin critics" if v else "no twin critics"),
    ("algo.critic_lr", lambda v: f"critic lr {v:g}"),  # "critic lr 0.0001"
    ("train.updates_per_step", lambda v: f"ups {v:g}"),  # "ups 0.5"
)
SETTING_OPTIONS: tuple[tuple[str, object, Callable[[object], str]], ...] = tuple(
    (key, schema_default(key), say) for key, say in _LABELS)
# Left out of the setting's hash: what does not change what a run learns, and what the
# variant itself sets (improved and traditional runs of one setting share it).
NOT_SETTING = (
    "config_version",  # how the config file is laid out, not what was trained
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
LABELLED = ("reading", "episodes", *(k for k, _, _ in SETTING_OPTIONS), "eval.task_config.observation",
            "eval.task_config.guide", "eval.task_config.residual_scale", "eval.task_config.residual_near",
            "eval.task_config.residual_scale_near", "eval.task_config.reward.detour",
            "eval.task_config.reward.step_cost", "eval.task_config.reward.action_cost")


def _filled(c: dict) -> dict:
    """A copy of a run config with the keys added after older runs were recorded set to the
    values those runs had, as ``dynarm.rundir.read_config`` does (a config taken from an
    MCAP file gets the same setting as its config.yaml)."""
    return migrate(c) if isinstance(c, dict) else {}  # (a copy)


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
        if over and all(config_value(c, f"task.{k}") == v for k, v in flatten_keys(over).items()):
            return other
    return reading


def _label(c: dict) -> str:
    c = _filled(c)
    reading = _reading(c)
    words = [reading]
    implied = {"task": task_overrides(reading)} if reading in READINGS else {}
    for key, default, say in SETTING_OPTIONS:
        v, by_reading = config_value(c, key), config_value(implied, key)
        if v is not None and v != (default if by_reading is None else by_reading):
            words.append(say(v))
    episodes, budget = c.get("episodes"), config_value(c, "task.train_episodes")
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
    return (config_value(c, "task.name"), config_value(c, "algo.name"))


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
