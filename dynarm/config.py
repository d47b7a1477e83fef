"""The typed schema of every dynarm config — a task, an algorithm's hyper-parameters, the
training and the run — with each parameter's default, type, range and allowed values, the one
check that turns a bad value into a one-line :class:`ConfigError`, and :func:`migrate`, which
reads a run config written by an older dynarm as today's.

Where the values live: the defaults below are the base task (the paper's scene; DynArmEnv1),
the algorithms' hyper-parameters and the run's settings. ``tasks/<name>.yaml`` holds what a
task changes (DynArmEnv2: moving cylinders, a longer training budget) and is where users edit
a task's parameters; ``dynarm/conf/train.yaml`` picks the task, the reading and the algorithm.
A new parameter is a field here (and, if old runs lacked it, a line of the newest migration).

Why pydantic checks these dataclasses rather than OmegaConf: OmegaConf checks only a value's
type, when it is assigned — no ranges, no allowed strings (it refuses ``Literal``), no rule
across fields (``__post_init__`` runs only in ``OmegaConf.to_object``) — and it turns the
strings "true" and "5" into a bool and an int, where a task parameter must have its own type.
Pydantic checks strict types, ranges (``annotated_types``), allowed values and cross-field
rules in one pass over the nested dataclasses, and names each error's key path, from which
:func:`_message` writes the one line. To OmegaConf the dataclasses stay structured configs
(``OmegaConf.structured`` takes each: it reads ``float``, ``int``, ``str``, lists and ignores
the constraints); :func:`register` gives Hydra the task and run-setting nodes built from them,
untyped, so that a bad command-line value reaches this check (one line naming the key, exit
status 2) rather than failing inside OmegaConf's merge with a multi-line message.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Annotated, Any, get_type_hints

import yaml
from annotated_types import Ge, Gt, Le, Len
from pydantic import AllowInfNan, BeforeValidator, ConfigDict, Strict, TypeAdapter, ValidationError, model_validator
from pydantic.dataclasses import dataclass
from pydantic_core import PydanticCustomError, core_schema

from dynarm.errors import ConfigError
from dynarm.readings import READINGS
from dynarm.variants import VARIANTS

# The task configs: inside the installed package (a wheel), else the repository's tasks/
# folder (a checkout or an editable install), where they are meant to be edited.
_PACKAGED = Path(__file__).resolve().parent / "task_configs"
TASKS_DIR = _PACKAGED if _PACKAGED.is_dir() else Path(__file__).resolve().parent.parent / "tasks"

# The version of the run-config layout that new runs write (``config_version``); :func:`migrate`
# brings an older one to it.
CONFIG_VERSION = 6


def available_tasks() -> list[str]:
    return sorted(p.stem for p in TASKS_DIR.glob("*.yaml"))


# ---------------------------------------------------------------------------- value types
class OneOf:
    """Annotation: the value is one of ``options`` (or of what calling it returns), and of
    that option's type (True is not 1)."""

    def __init__(self, options: Sequence | Callable[[], Sequence]):
        self.options = options

    def __get_pydantic_core_schema__(self, source, handler):
        return core_schema.no_info_plain_validator_function(self.check)

    def check(self, value):
        options = list(self.options() if callable(self.options) else self.options)
        if any(type(value) is type(o) and value == o for o in options):
            return value
        words = [_yaml_word(o) for o in options]
        raise PydanticCustomError("choice", "must be one of {options}",
                                  {"options": f"{', '.join(words[:-1])} or {words[-1]}" if len(words) > 1 else words[0]})


def _yaml_word(v) -> str:
    return {True: "true", False: "false", None: "null"}.get(v, str(v)) if isinstance(v, (bool, type(None))) else str(v)


def _text_to_number(v):
    # YAML 1.1 (PyYAML) reads 3e-4, without a dot, as a string: hyper-parameters accept it
    if isinstance(v, str):
        try:
            return float(v)
        except ValueError:
            return v
    return v


Number = Annotated[float, Strict(), AllowInfNan(False)]  # an int is taken (as a float), a bool or string is not
Integer = Annotated[int, Strict()]
Flag = Annotated[bool, Strict()]
Text = Annotated[str, Strict()]
Positive = Annotated[Number, Gt(0.0)]
NonNegative = Annotated[Number, Ge(0.0)]
Fraction = Annotated[Number, Ge(0.0), Le(1.0)]
PositiveInt = Annotated[Integer, Gt(0)]
Count = Annotated[Integer, Ge(0)]
Rate = Annotated[Number, BeforeValidator(_text_to_number)]  # a hyper-parameter: "3e-4" reads as 3e-4


def Choice(*options) -> Any:
    """A string parameter that is one of ``options``."""
    return Annotated[str, OneOf(options)]


def Vector(n: int, item=Number) -> Any:
    """A list of exactly ``n`` values of type ``item`` (a tuple is taken, as a list)."""
    return Annotated[list[item], Len(n, n)]


def _rule(key: str, value, what: str) -> PydanticCustomError:
    """A rule across fields broken: reported as ``key=value what``."""
    return PydanticCustomError("rule", "{what}", {"key": key, "value": value, "what": what})


EXECUTION = {"execution": True}  # field metadata: an evaluation keeps the run's own value (see execution_switches)
SCHEMA = ConfigDict(extra="forbid")


def _default(value):
    return dataclasses.field(default_factory=lambda: copy.deepcopy(value))


# ---------------------------------------------------------------------------- the task
# Lengths in m, angles in rad, time in s.
@dataclass(config=SCHEMA)
class Reward:
    delta: Positive = 0.1  # δ: R_target amplification radius and guidance slow-down radius
    rho: NonNegative = 2.0  # ρ: R_avoid exponent
    # paper: R_avoid = -1/(1+d_obs)^ρ everywhere | bounded: rescaled to 0 at d_b, 0 beyond
    avoid: Choice("paper", "bounded") = "paper"
    eta: Positive = 0.05  # η: success radius
    d_b: Number = 0.2  # d_b: beta's mid-point distance
    k_o: NonNegative = 5.0  # k_o: beta's steepness
    success_bonus: Number = 30.0
    collision_penalty: Number = -15.0
    detour: NonNegative = 0.0  # weight of R_detour (not the paper's), paid after the blend; 0: not paid
    # weight of R_step, -1 each step (not the paper's), paid after the blend; 0: not paid. With
    # avoid: bounded it keeps the pressure to finish that the paper's never-zero R_avoid gives,
    # without paying for distance from the cylinders
    step_cost: NonNegative = 0.0
    # weight of R_action, -mean(a^2) of the policy's action (not the paper's), paid after the blend;
    # 0: not paid. Under the residual guide it is the price of a correction, the field's velocity free
    action_cost: NonNegative = 0.0


@dataclass(config=SCHEMA)
class IK:  # qdot_inv: damped least squares toward the target
    gain: Positive = 3.0  # 1/s: Cartesian velocity = gain * position error ...
    v_max: Positive = 1.0  # ... bounded to v_max (m/s)
    damping: NonNegative = 0.05  # λ of (J J^T + λ² I)
    w_max: Positive = 1.0  # rad/s bound on the orientation term (ik_orientation=hold)


@dataclass(config=SCHEMA)
class Table:
    top_z: Number = 0.15  # the arm may not pass through it: a collision
    thickness: Positive = 0.05
    x: Vector(2) = _default([-0.7, 1.7])
    y: Vector(2) = _default([-1.3, 0.9])
    # square opening around the base axis for the pedestal (contains the 0.3 m clearance)
    hole_half_width: Positive = 0.3


@dataclass(config=SCHEMA)
class Obstacles:
    radius: Positive = 0.075  # diameter 0.15
    height: Positive = 0.3
    centres: Annotated[list[Vector(3)], Len(2, 2)] = _default([[0.90, -0.40, 0.30], [1.05, -0.30, 0.30]])
    train_speed_max: NonNegative = 0.15  # training: velocity resampled every control step, speed U[0, this]
    # training: each obstacle stays within ± this (x, y) of its initial centre, reflecting at the walls
    box_half_width: NonNegative = 0.15
    # training: nominal (at the centres above) | between (anywhere near the path to the target)
    train_placement: Choice("nominal", "between") = "nominal"
    between_at: Vector(2, Fraction) = _default([0.2, 0.8])  # between: fraction along the straight start-tip -> target path ...
    between_offset: NonNegative = 0.25  # ... and up to this far (m) to either side of it
    between_fraction: Fraction = 1.0  # between: the share of episodes placed so (the rest: nominal)


@dataclass(config=SCHEMA)
class Target:
    nominal: Vector(3) = _default([0.10, -0.35, 0.30])
    train_half_range: Vector(3) = _default([0.05, 0.05, 0.0])  # training: uniform around nominal, per axis
    # nominal (the line above) | wide: uniform in wide_box instead, clear of the cylinders
    train_region: Choice("nominal", "wide") = "nominal"
    # [low, high] corners (m) of the wide training targets
    wide_box: Annotated[list[Vector(3)], Len(2, 2)] = _default([[0.10, -0.75, 0.25], [1.10, 0.00, 0.50]])
    # wide targets this far (m) from a cylinder's surface (and its training box, if moving)
    wide_clearance: NonNegative = 0.05

    @model_validator(mode="after")
    def _box(self):
        if not all(a < b for a, b in zip(*self.wide_box)):
            raise _rule("wide_box", self.wide_box, "must be [low, high] with low < high per axis")
        return self


@dataclass(config=SCHEMA)
class Start:
    # Torch tip at (1.10, -0.52, 0.30), beyond the obstacles from the target (the straight path to the
    # nominal target passes 0.085 m from obstacle 0's centre); found by
    # `python -m dynarm.tools.find_start --tip 1.10 -0.52 0.30`: 0.028 m clear of the obstacles, 0.022 m of
    # the table, 0.2 rad from the nearest joint limit (joint 6 turns the torch about its own axis: set to 0).
    q: Vector(6) = _default([-0.338, 0.871, -0.454, -1.369, 1.273, 0.0])
    train_half_range: NonNegative = 0.05  # training: uniform per-joint perturbation ...
    # ... redrawn (up to 16 times, then the nominal q) until the arm is this far from obstacles and table
    min_clearance: NonNegative = 0.01


@dataclass(config=SCHEMA)
class Scenarios:  # fixed seeded scenarios: scenario_seed + index -> the same scenario everywhere
    scenario_seed: Integer = 20250416
    start_half_range: NonNegative = 0.05  # per joint
    target_half_range: Vector(3) = _default([0.05, 0.05, 0.0])
    obstacle_offset: NonNegative = 0.05  # initial centre: nominal ± this in x and y
    speed: Vector(2) = _default([0.03, 0.15])  # constant speed U[lo, hi] m/s along a uniform direction (0 in DynArmEnv1)

    @model_validator(mode="after")
    def _speed(self):
        if not 0 <= self.speed[0] <= self.speed[1]:
            raise _rule("speed", self.speed, "must be [lo, hi] with 0 <= lo <= hi")
        return self


@dataclass(config=SCHEMA)
class TaskConfig:
    """Every task parameter, at the base task's value (DynArmEnv1: two static cylinders)."""

    name: Annotated[str, OneOf(available_tasks)]  # tasks/<name>.yaml
    dynamic_obstacles: Flag = False  # true in DynArmEnv2
    # Control: the policy's action a in [-1,1]^6 scales to joint velocities a * a_max.
    dt: Positive = 0.05  # control period (s); physics runs at sim_freq
    sim_freq: PositiveInt = 100
    a_max: Positive = 1.0  # rad/s per joint
    max_episode_steps: PositiveInt = 100  # truncation (counts as failure)
    train_episodes: PositiveInt = 5000  # the paper's training budget; the trainer's default `episodes`
    # Switches: the four variants are combinations of the first two.
    guidance: Flag = dataclasses.field(default=True, metadata=EXECUTION)  # IK-guided execution (paper eqs. 15-17)
    adaptive_reward: Flag = dataclasses.field(default=True, metadata=EXECUTION)  # beta-blended reward (eqs. 13-14)
    # what guided execution blends the action with: ik (the paper) | field (the potential field) |
    # residual (the field kept at test time, the action added)
    guide: Choice("ik", "field", "residual") = dataclasses.field(default="ik", metadata=EXECUTION)
    # residual guide: the share of a_max the policy's correction may add to the field's velocity (1: all
    # of it); below 1 the field keeps the larger say in where the arm goes
    residual_scale: Annotated[Number, Gt(0), Le(1)] = dataclasses.field(default=1.0, metadata=EXECUTION)
    # residual guide: within this clearance (m) of the cylinders the correction's share rises linearly from
    # residual_scale (at it) to residual_scale_near (at contact), so that a small bound far from them (short
    # paths) need not leave the arm too slow for a fast cylinder near it; 0: residual_scale everywhere
    residual_near: NonNegative = dataclasses.field(default=0.0, metadata=EXECUTION)
    residual_scale_near: Annotated[Number, Gt(0), Le(1)] = dataclasses.field(default=1.0, metadata=EXECUTION)
    # paper (12 numbers) | extended (+ obstacles rel. to the tip, + their velocities)
    observation: Choice("paper", "extended") = dataclasses.field(default="paper", metadata=EXECUTION)
    done_outside_blend: Flag = dataclasses.field(default=False, metadata=EXECUTION)  # true: R_done added outside the beta blend
    ee_only: Flag = dataclasses.field(default=False, metadata=EXECUTION)  # true: d_obs from the torch tip only, not the whole arm
    # none (3x6 position DLS) | hold (6x6, hold the start orientation)
    ik_orientation: Choice("none", "hold") = dataclasses.field(default="none", metadata=EXECUTION)
    reward: Reward = dataclasses.field(default_factory=Reward)
    ik: IK = dataclasses.field(default_factory=IK)
    table: Table = dataclasses.field(default_factory=Table)
    obstacles: Obstacles = dataclasses.field(default_factory=Obstacles)
    target: Target = dataclasses.field(default_factory=Target)
    start: Start = dataclasses.field(default_factory=Start)
    eval: Scenarios = dataclasses.field(default_factory=Scenarios)
    collision_margin: Number = 0.001  # a PhysX contact with separation below this counts as collision

    @model_validator(mode="after")
    def _whole_physics_steps(self):
        steps = self.sim_freq * self.dt
        if abs(steps - round(steps)) > 1e-9:
            raise _rule("dt", self.dt, f"must be a whole number of physics steps at sim_freq={self.sim_freq}")
        return self


def execution_switches() -> tuple[str, ...]:
    """How the agent acts and what it observes: an evaluation keeps these task keys from the
    run's own task, and takes everything else (scene, scenarios) from the evaluation task."""
    return tuple(f.name for f in dataclasses.fields(TaskConfig) if f.metadata.get("execution"))


# ---------------------------------------------------------------------------- the algorithms
Widths = Annotated[tuple[PositiveInt, ...], Len(1)]  # MLP hidden widths (a list is taken)
LearningRate = Annotated[Rate, Ge(0.0)]
Discount = Annotated[Rate, Ge(0.0), Le(1.0)]
Polyak = Annotated[Rate, Gt(0.0), Le(1.0)]


@dataclass(config=SCHEMA)
class OffPolicyConfig:
    """The hyper-parameters SAC and DDPG share."""

    hidden: Widths = (256, 256)
    actor_lr: LearningRate = 3e-4
    critic_lr: LearningRate = 3e-4
    gamma: Discount = 0.99
    tau: Polyak = 0.005
    batch_size: PositiveInt = 256
    policy_frequency: PositiveInt = 1
    critic_layer_norm: Flag = False


@dataclass(config=SCHEMA)
class SACConfig(OffPolicyConfig):
    """SAC's hyper-parameters; what each does: ``dynarm/algos/sac.py``."""

    alpha_lr: LearningRate = 3e-4
    init_alpha: Annotated[Rate, Gt(0.0)] = 1.0
    autotune: Flag = True
    target_entropy: Rate | None = None  # None -> -act_dim


@dataclass(config=SCHEMA)
class DDPGConfig(OffPolicyConfig):
    """DDPG's hyper-parameters; what each does: ``dynarm/algos/ddpg.py``."""

    exploration_noise: Annotated[Rate, Ge(0.0)] = 0.1
    twin_critics: Flag = True


ALGO_CONFIGS = {"sac": SACConfig, "ddpg": DDPGConfig}


# ---------------------------------------------------------------------------- the run
@dataclass(config=SCHEMA)
class Training:
    buffer_size: Annotated[Integer, Ge(1)] = 1_000_000
    learning_starts: Count = 5000  # env steps of uniform random actions before the first update
    updates_per_step: Annotated[Number, Ge(0.0), Le(64.0)] = 1.0  # gradient updates per env step (fractions accumulate)
    checkpoint_every: Annotated[Integer, Ge(1)] = 100  # episodes between checkpoints; the train MCAP file rotates there too
    metrics_every: Annotated[Integer, Ge(1)] = 10  # episodes between /train/metrics records


@dataclass(config=SCHEMA)
class Evaluation:
    trials: Count = 500  # the same 500 seeded scenarios for every policy
    # evaluation scenarios come from this task's config, saved with the run as eval.task_config
    task: Annotated[str, OneOf(available_tasks)] = "DynArmEnv2"
    rate: Fraction = 1.0  # 1 = policy alone (as at the end of training); <1 keeps some IK term
    at_end: Flag = True  # evaluate when training finishes


# Compiling the step math costs tens of seconds (the first time on a machine; seconds once its
# kernels are cached) and saves about 0.7 ms of a 2.3 ms step (python -m dynarm.bench env):
# at about 47 steps an episode that is repaid within some 1,000 episodes.
COMPILE_FROM_EPISODES = 1000
# An evaluation has no training step between env steps, so the compile wait is repaid sooner: with the
# kernels cached (a few seconds) within some 150 episodes. Below this it runs eagerly; the run's 500 trials
# and the suite's sets compile as the run did.
EVAL_COMPILE_FROM_EPISODES = 200


@dataclass(config=SCHEMA)
class RunSettings:
    """A run's own settings: every key of its config but ``task``, ``algo``, ``eval.task_config``
    and ``config_version``. ``episodes`` has no default here: conf/train.yaml sets it to the
    task's ``train_episodes``."""

    episodes: PositiveInt  # training episodes
    variant: Annotated[str, OneOf(tuple(VARIANTS))] = "improved"
    reading: Annotated[str, OneOf(READINGS)] = "paper"  # dynarm/conf/reading/<name>.yaml
    seed: Count = 0
    num_envs: PositiveInt = 1  # >1 needs sim_backend=physx_cuda
    sim_backend: Choice("physx_cpu", "physx_cuda") = "physx_cpu"
    device: Choice("auto", "cpu", "cuda") = "auto"  # where networks live: auto (cuda with physx_cuda)
    torch_threads: PositiveInt = 1  # CPU threads for torch; 1 is fastest for one env's small tensors
    # true: continue the interrupted run in run_dir exactly; auto: also start it if absent, skip it
    # if finished (sweeps continued across sessions)
    resume: Annotated[bool | str, OneOf((True, False, "auto"))] = False
    progress: Flag = True  # progress bar
    # fuse the env's per-step math with torch.compile (eager if it cannot compile); auto: only in
    # runs of COMPILE_FROM_EPISODES episodes or more, where the faster steps repay the compile wait
    compile: Annotated[bool | str, OneOf((True, False, "auto"))] = "auto"
    record: Flag = True  # false: write no MCAP (only for measuring what recording costs; nothing to analyse)
    # runs go to <out_dir>/<task>[-<reading>]-<algo>-<variant>-s<seed>[-<hash of the other overrides>]
    out_dir: Text = "datasets"
    run_dir: Text | None = None  # or an explicit directory
    train: Training = dataclasses.field(default_factory=Training)
    eval: Evaluation = dataclasses.field(default_factory=Evaluation)

    @model_validator(mode="after")
    def _one_cpu_env(self):
        if self.sim_backend == "physx_cpu" and self.num_envs != 1:
            raise _rule("num_envs", self.num_envs, "needs sim_backend=physx_cuda: physx_cpu runs one env per process")
        return self


# ---------------------------------------------------------------------------- checking
@dataclasses.dataclass(frozen=True)
class _Scope:
    """What is checked, for the messages: ``<prefix><noun> <key>=<value> must be ...``."""

    noun: str  # "task parameter", "sac hyper-parameter", "" (a run setting)
    top: str  # the name of the whole: "task", "sac", "the config"
    prefix: str = ""  # "eval.task_config: "
    complete: bool = True  # every key must be given (False: a missing one takes its default)
    floats: bool = False  # a number given as an int is shown as the float the checked config holds


@functools.cache
def _adapter(cls: type) -> TypeAdapter:
    return TypeAdapter(cls)


def _validate(cls: type, values: dict, scope: _Scope):
    """``values`` as a checked ``cls``; ConfigError with the first problem, one line."""
    try:
        checked = _adapter(cls).validate_python(values)
    except ValidationError as e:
        raise ConfigError(_message(cls, e.errors()[0], scope)) from None
    if scope.complete and (absent := _absent(cls, values)):
        raise ConfigError(f"{scope.prefix.rstrip(': ') or scope.top} lacks {absent}")
    return checked


def _absent(cls: type, values: dict, loc: tuple[str, ...] = ()) -> str | None:
    """The first key of ``cls`` (nested) that ``values`` lacks; pydantic would take its default."""
    hints = get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name not in values:
            return ".".join((*loc, f.name))
        if dataclasses.is_dataclass(hints[f.name]) and (k := _absent(hints[f.name], values[f.name], (*loc, f.name))):
            return k
    return None


def _message(cls: type, err: dict, scope: _Scope) -> str:
    """One line for one pydantic error of checking ``cls``."""
    loc = list(err["loc"])
    kind, value, ctx = err["type"], err.get("input"), err.get("ctx", {})
    if kind == "rule":
        loc, value = [*loc, ctx["key"]], ctx["value"]
    key = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in loc).lstrip(".")
    noun = f"{scope.prefix}{scope.noun} " if scope.noun else scope.prefix
    if kind in ("unexpected_keyword_argument", "extra_forbidden"):
        known = sorted(f.name for f in dataclasses.fields(_class_at(cls, loc[:-1])))
        return scope.prefix + _unknown(scope, key, [str(p) for p in loc[:-1]], str(loc[-1]), known)
    if kind in ("dataclass_type", "dataclass_exact_type", "model_type", "dict_type"):
        return f"{noun}{key!r} is a group; set its fields, e.g. {key}.{dataclasses.fields(_class_at(cls, loc))[0].name}"
    bound = next((ctx[b] for b in ("gt", "ge", "lt", "le") if b in ctx), None)
    if scope.floats and isinstance(bound, float) and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    what = {
        "bool_type": "must be true or false",
        "int_type": "must be an integer",
        "float_type": "must be a number",
        "finite_number": "must be finite",
        "string_type": "must be a string",
        "greater_than": f"out of range: must be > {bound}",
        "greater_than_equal": f"out of range: must be >= {bound}",
        "less_than": f"out of range: must be < {bound}",
        "less_than_equal": f"out of range: must be <= {bound}",
    }.get(kind)
    if kind in ("list_type", "tuple_type", "too_short", "too_long"):
        like = _default_at(cls, loc)
        like = list(like) if isinstance(like, tuple) else like
        n = len(like) if isinstance(like, list) else None
        if kind == "too_short" and ctx["min_length"] != n:  # a list of any length from min_length
            n = f"at least {ctx['min_length']}"
        what = f"must be a list of {n}" + (f" like {like!r}" if like is not None else "") if n else "must be a list"
    if what is None:  # choices, rules (their message is the whole phrase) and anything else
        what = err["msg"]
    return f"{noun}{key}={value!r} {what}"


def _unknown(scope: _Scope, key: str, parent: Sequence[str], leaf: str, known: Sequence[str]) -> str:
    """``key`` names no parameter: ``leaf`` is not one of ``known``, the fields of ``parent``."""
    return f"unknown {scope.noun} {key!r} (no {leaf!r} in {'.'.join(parent) or scope.top}; known: {', '.join(known)})"


def _class_at(cls: type, loc: Sequence) -> type:
    """The dataclass at key path ``loc`` below ``cls``."""
    for part in loc:
        cls = get_type_hints(cls)[part]  # (without its Annotated constraints)
    return cls


def _default_at(cls: type, loc: Sequence):
    """The default of the field at ``loc`` (list indices followed into the default), or None."""
    node: Any = None
    for part in loc:
        if isinstance(part, int):
            if not isinstance(node, (list, tuple)) or part >= len(node):
                return None
            node = node[part]
            continue
        if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
            return None
        f = next((f for f in dataclasses.fields(cls) if f.name == part), None)
        if f is None:
            return None
        node = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        cls = type(node) if dataclasses.is_dataclass(node) else None
    return None if node is dataclasses.MISSING or dataclasses.is_dataclass(node) else node


def check_task(cfg: dict, where: str = "task") -> dict:
    """A whole task config (nested), checked: its types, shapes, ranges and rules, every key
    present and no other; returned as a plain dict with numbers as floats. ConfigError if bad."""
    if not isinstance(cfg, dict) or not isinstance(cfg.get("name"), str):
        raise ConfigError(f"{where} must be a task config (a mapping with a name)")
    scope = _Scope("task parameter", "task", prefix="" if where == "task" else f"{where}: ", floats=True)
    return dataclasses.asdict(_validate(TaskConfig, cfg, scope))


_SETTINGS = _Scope("", "the config")


def check_settings(c: dict) -> None:
    """The run's own settings (:class:`RunSettings`: everything but ``task``, ``algo``,
    ``eval.task_config``); ConfigError if one is bad. Values are checked, not changed."""
    keys = {f.name for f in dataclasses.fields(RunSettings)}
    settings = {k: v for k, v in c.items() if k in keys}
    if isinstance(settings.get("eval"), dict):
        settings["eval"] = {k: v for k, v in settings["eval"].items() if k != "task_config"}
    _validate(RunSettings, settings, _SETTINGS)


def check_setting(key: str, value) -> None:
    """One run setting (a dotted key of :class:`RunSettings`) on its own; ConfigError if bad."""
    *parents, leaf = key.split(".")
    try:
        TypeAdapter(get_type_hints(_class_at(RunSettings, parents), include_extras=True)[leaf]).validate_python(value)
    except ValidationError as e:
        err = e.errors()[0]
        raise ConfigError(_message(RunSettings, {**err, "loc": (*key.split("."), *err["loc"])}, _SETTINGS)) from None


def algo_hyperparameters(name: str, hp: dict):
    """The checked hyper-parameters of algorithm ``name`` (its dataclass, defaults filled in)."""
    if name not in ALGO_CONFIGS:
        raise ConfigError(f"unknown algo {name!r}; available: {', '.join(ALGO_CONFIGS)}")
    cls = ALGO_CONFIGS[name]
    known = sorted(f.name for f in dataclasses.fields(cls))
    for key in hp:  # before the values: a typo must not be reported as another key's problem
        if key not in known:
            raise ConfigError(f"unknown {name} hyper-parameter {key!r}; known: {', '.join(known)}")
    return _validate(cls, dict(hp), _Scope(f"{name} hyper-parameter", name, complete=False))


# ---------------------------------------------------------------------------- tasks
def load_task_config(name: str, overrides: dict[str, Any] | None = None) -> dict:
    """The validated config of task ``name``: the base task, then ``tasks/<name>.yaml``, then
    ``overrides`` (nested or dotted keys)."""
    path = TASKS_DIR / f"{name}.yaml"
    if not path.is_file():
        raise ConfigError(f"unknown task {name!r}; available: {', '.join(available_tasks())}")
    try:
        own = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: not readable YAML ({' '.join(str(e).split())[:200]})") from None
    if not isinstance(own, dict) or own.get("name") != name:
        raise ConfigError(f"{path} must be a mapping that sets name: {name}")
    base = dataclasses.asdict(TaskConfig(name=name))
    try:
        cfg = apply_overrides(base, own)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None
    return apply_overrides(cfg, overrides or {})


def apply_overrides(defaults: dict, overrides: dict[str, Any]) -> dict:
    """``defaults`` (a whole task config) with ``overrides`` (nested or dotted keys) set, checked."""
    cfg = copy.deepcopy(defaults)
    for key, value in flatten_keys(overrides).items():
        if key == "name":
            if value != cfg["name"]:
                raise ConfigError(f"task name {value!r} does not match config {cfg['name']!r}")
            continue
        parent, leaf = _lookup(cfg, key)
        if isinstance(parent[leaf], dict):
            raise ConfigError(f"task parameter {key!r} is a group; set its fields, e.g. {key}.{next(iter(parent[leaf]))}")
        parent[leaf] = copy.deepcopy(value)
    return check_task(cfg)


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
            known = sorted(node) if isinstance(node, dict) else []
            raise ConfigError(_unknown(_Scope("task parameter", "task"), dotted, parts[:i], part, known))
        if i < len(parts) - 1:
            node = node[part]
    return node, parts[-1]


# ---------------------------------------------------------------------------- defaults, Hydra
def _defaults_of(cls: type) -> dict:
    """The fields of ``cls`` that have a default, as a plain nested dict."""
    out = {}
    for f in dataclasses.fields(cls):
        if f.default_factory is not dataclasses.MISSING:
            v = f.default_factory()
            out[f.name] = dataclasses.asdict(v) if dataclasses.is_dataclass(v) else v
        elif f.default is not dataclasses.MISSING:
            out[f.name] = list(f.default) if isinstance(f.default, tuple) else f.default
    return out


def defaults(task: str | None = None, algo: str = "sac") -> dict:
    """The run config at every default (what a run given no other setting is trained with):
    the run settings, ``algo``'s hyper-parameters, and ``task`` (None: the base task, whose
    ``name`` is DynArmEnv1's) with the default variant's switches."""
    run = _defaults_of(RunSettings)
    task_cfg = load_task_config(task) if task else dataclasses.asdict(TaskConfig(name="DynArmEnv1"))
    run["episodes"] = task_cfg["train_episodes"]
    return {"config_version": CONFIG_VERSION, **run, "task": task_cfg,
            "algo": {"name": algo, **_defaults_of(ALGO_CONFIGS[algo])}}


def default(key: str):
    """The default of a run config's dotted ``key``: the base task's for ``task.*``, the
    algorithms' for ``algo.*`` (that of every algorithm that has the key: they must agree),
    the run's own otherwise. ConfigError for a key with no default."""
    parts = key.split(".")
    if parts[0] == "algo":
        found = {repr(v): v for v in (_get(defaults(algo=a), parts) for a in ALGO_CONFIGS) if v is not _NONE}
        if len(found) != 1:
            raise ConfigError(f"{key} has {'no default' if not found else 'another default in each algorithm'}")
        return next(iter(found.values()))
    v = _get(defaults(), parts)
    if v is _NONE:
        raise ConfigError(f"{key} has no default")
    return v


_NONE = object()


def _get(c: dict, parts: Sequence[str]):
    for part in parts:
        if not isinstance(c, dict) or part not in c:
            return _NONE
        c = c[part]
    return c


def register() -> None:
    """Give Hydra the run settings' defaults (config ``dynarm_run``, first in conf/train.yaml's
    defaults list) and every task (group ``task``), built from this schema. Plain nodes: the
    values are checked by :func:`check_settings` and :func:`check_task`, in one line each."""
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    cs.store(name="dynarm_run", node=_defaults_of(RunSettings))
    for name in available_tasks():
        cs.store(group="task", name=name, node=load_task_config(name))


# ---------------------------------------------------------------------------- older run configs
def _fill(node, dotted: str, value) -> None:
    """Set ``dotted`` below ``node`` to ``value`` if it is missing and its parents are there."""
    *parents, leaf = dotted.split(".")
    for part in parents:
        if not isinstance(node, dict) or not isinstance(node.get(part), dict):
            return
        node = node[part]
    if isinstance(node, dict):
        node.setdefault(leaf, copy.deepcopy(value))


def _fill_task(c: dict, dotted: str, value) -> None:
    """A task key added: in the run's task and in its evaluation's task config."""
    _fill(c, f"task.{dotted}", value)
    _fill(c, f"eval.task_config.{dotted}", value)


def _fill_algo(c: dict, algos: Sequence[str], key: str, value) -> None:
    """A hyper-parameter added to the algorithms ``algos``."""
    if isinstance(c.get("algo"), dict) and c["algo"].get("name") in algos:
        _fill(c, f"algo.{key}", value)


def _to_version_1(c: dict) -> None:
    """Version 0 (no ``config_version``): the keys added before runs recorded a version, at the
    values the runs written without them had."""
    for key, value in {"reading": "paper", "compile": False, "record": True}.items():
        _fill(c, key, value)  # the paper reading, eager step math (torch.compile came later), recording on
    for key, value in {
        "guide": "ik",
        "reward.avoid": "paper",
        "target.train_region": "nominal",
        "target.wide_box": [[0.10, -0.75, 0.25], [1.10, 0.00, 0.50]],
        "target.wide_clearance": 0.05,
        "obstacles.train_placement": "nominal",
        "obstacles.between_at": [0.2, 0.8],
        "obstacles.between_offset": 0.25,
        "obstacles.between_fraction": 1.0,
    }.items():
        _fill_task(c, key, value)
    _fill_algo(c, ("sac", "ddpg"), "critic_layer_norm", False)
    _fill_algo(c, ("ddpg",), "twin_critics", False)  # one critic, before clipped double Q


def _to_version_2(c: dict) -> None:
    """Version 1: no detour term paid."""
    _fill_task(c, "reward.detour", 0.0)


def _to_version_3(c: dict) -> None:
    """Version 2: no step cost paid."""
    _fill_task(c, "reward.step_cost", 0.0)


def _to_version_4(c: dict) -> None:
    """Version 3: a residual correction of the whole a_max."""
    _fill_task(c, "residual_scale", 1.0)


def _to_version_5(c: dict) -> None:
    """Version 4: the residual correction's share the same everywhere."""
    _fill_task(c, "residual_near", 0.0)
    _fill_task(c, "residual_scale_near", 1.0)


def _to_version_6(c: dict) -> None:
    """Version 5: no action cost paid."""
    _fill_task(c, "reward.action_cost", 0.0)


# MIGRATIONS[v] brings a run config of version v to v + 1, in place. A parameter added to the
# schema that older runs lack gets a new step here (and CONFIG_VERSION goes up by one).
MIGRATIONS: tuple[Callable[[dict], None], ...] = (_to_version_1, _to_version_2, _to_version_3, _to_version_4,
                                                  _to_version_5, _to_version_6)
assert len(MIGRATIONS) == CONFIG_VERSION


def migrate(c: dict) -> dict:
    """A run config (``config.yaml`` as some dynarm wrote it; parts may be missing) as this
    version writes one: a copy, each step of :data:`MIGRATIONS` from its ``config_version`` (0
    when absent) applied. Nothing is checked but the version: see :func:`check_settings`."""
    c = copy.deepcopy(c) if isinstance(c, dict) else {}
    version = c.get("config_version", 0)
    if type(version) is not int or not 0 <= version <= CONFIG_VERSION:
        raise ConfigError(f"config_version={version!r} is not one this dynarm reads (0 to {CONFIG_VERSION}); "
                          "a newer dynarm wrote it")
    for step in MIGRATIONS[version:]:
        step(c)
    return {"config_version": CONFIG_VERSION, **{k: v for k, v in c.items() if k != "config_version"}}
