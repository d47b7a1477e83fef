"""The config schema (dynarm.config): the tasks as the base task with their overrides, the
defaults the analysis labels read, one-line errors, Hydra's nodes, and migrate(): every
committed run config reads as it did with the tables of later keys it replaces."""

from __future__ import annotations

import copy
import dataclasses
import json
from pathlib import Path

import pytest
import yaml
from hydra import compose, initialize_config_module
from omegaconf import OmegaConf

from dynarm import config, rundir
from dynarm.config import ConfigError, load_task_config, migrate
from fixtures import FIXTURE_RUNS

RUNS = Path(__file__).resolve().parent.parent / "results" / "runs"
COMMITTED = sorted(RUNS.rglob("config.yaml"))

# ---------------------------------------------------------------------------- how runs were read before
# The tables of later keys dynarm read old runs with before config_version (frozen here: the
# reading migrate() must reproduce).
OLD_LATER_SETTINGS = {"reading": "paper", "compile": False, "record": True}
OLD_LATER_ALGO_KEYS = {"critic_layer_norm": (False, ("sac", "ddpg")), "twin_critics": (False, ("ddpg",))}
OLD_LATER_KEYS = {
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


def old_reading(c: dict) -> dict:
    c = copy.deepcopy(c)
    for key, value in OLD_LATER_SETTINGS.items():
        c.setdefault(key, value)
    ev = c.get("eval")
    for task in (c.get("task"), ev.get("task_config") if isinstance(ev, dict) else None):
        if isinstance(task, dict):
            for dotted, value in OLD_LATER_KEYS.items():
                node = task
                *parents, leaf = dotted.split(".")
                for part in parents:
                    if not isinstance(node.get(part), dict):
                        break
                    node = node[part]
                else:
                    node.setdefault(leaf, copy.deepcopy(value))
    if isinstance(c.get("algo"), dict):
        for key, (value, algos) in OLD_LATER_ALGO_KEYS.items():
            if c["algo"].get("name") in algos:
                c["algo"].setdefault(key, value)
    return c


def as_json(c) -> str:  # types and all: 1 and 1.0 differ
    return json.dumps(c, sort_keys=True)


def test_there_are_committed_runs_of_every_age():
    ages = {tuple(k in yaml.safe_load(p.read_text()) for k in ("reading", "compile")) for p in COMMITTED}
    assert len(COMMITTED) >= 70 and ages == {(False, False), (False, True), (True, True)}


@pytest.mark.parametrize("path", COMMITTED, ids=lambda p: str(p.parent.relative_to(RUNS)))
def test_a_committed_run_reads_as_before_and_checks_whole(path):
    raw = yaml.safe_load(path.read_text())
    if "config_version" in raw:  # written by a dynarm that records its layout: the later steps go on from it
        assert 1 <= raw["config_version"] <= config.CONFIG_VERSION
        if raw["config_version"] == config.CONFIG_VERSION:
            assert migrate(raw) == raw
    else:  # written before config versions: version 0, and version 1 is the reading of the tables
        assert as_json(migrate(raw)) == as_json(migrate({**old_reading(raw), "config_version": 1}))
    assert migrate(raw)["config_version"] == config.CONFIG_VERSION
    assert migrate(migrate(raw)) == migrate(raw)  # a migrated config is today's: nothing more to do
    assert raw == yaml.safe_load(path.read_text())  # the config read is left as it was
    c = rundir.load_config(path.parent)  # read, migrated and checked whole
    assert c == migrate(raw)
    assert rundir.read_config(path.parent, filled=False) == raw


def test_migrate_steps_from_the_version_a_run_wrote():
    task = load_task_config("DynArmEnv1")
    old = copy.deepcopy(task)
    del old["guide"], old["obstacles"]["between_fraction"]
    assert migrate({"task": old, "algo": {"name": "ddpg"}}) == {
        "config_version": config.CONFIG_VERSION, "task": task, "algo": {"name": "ddpg", "critic_layer_norm": False, "twin_critics": False},
        "reading": "paper", "compile": False, "record": True}
    # a config of this version is taken as it is: what it lacks, it lacks (the check says so)
    now = config.CONFIG_VERSION
    assert migrate({"config_version": now, "task": old}) == {"config_version": now, "task": old}
    with pytest.raises(ConfigError, match="task lacks guide"):
        config.check_task(old)
    assert migrate({}) == migrate(None) == {"config_version": now, "reading": "paper", "compile": False, "record": True}
    for bad in (now + 1, -1, "1", 1.0):
        with pytest.raises(ConfigError, match=f"config_version={bad!r} is not one this dynarm reads"):
            migrate({"config_version": bad})


def test_a_run_of_a_newer_layout_is_a_one_line_error(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    c = yaml.safe_load(COMMITTED[0].read_text())
    (run / "config.yaml").write_text(yaml.safe_dump({**c, "config_version": 99}))
    with pytest.raises(rundir.RunDirError, match=r"config.yaml: config_version=99 is not one this dynarm reads"):
        rundir.read_config(run)


# ---------------------------------------------------------------------------- the tasks
def test_the_tasks_are_the_base_task_and_its_overrides():
    base = dataclasses.asdict(config.TaskConfig(name="DynArmEnv1"))
    env1, env2 = load_task_config("DynArmEnv1"), load_task_config("DynArmEnv2")
    assert env1 == base
    flat1, flat2 = config.flatten_keys(env1), config.flatten_keys(env2)
    assert flat1.keys() == flat2.keys()
    assert {k for k in flat1 if flat1[k] != flat2[k]} == {"name", "dynamic_obstacles", "train_episodes"}
    assert env2["dynamic_obstacles"] is True and env2["train_episodes"] == 10000
    # every value, type and key as the first paper run recorded them (its task and its
    # evaluation's: tasks/*.yaml then), and its migration the keys added since
    run = migrate(yaml.safe_load((FIXTURE_RUNS / "DynArmEnv1-sac-improved-s0" / "config.yaml").read_text()))
    assert (as_json(run["task"]), as_json(run["eval"]["task_config"])) == (as_json(env1), as_json(env2))


def test_overrides_nested_or_dotted_coerce_as_the_schema_says():
    a = load_task_config("DynArmEnv2", {"reward.delta": 1, "target": {"nominal": (0, 1, 2)}, "sim_freq": 200})
    assert a["reward"]["delta"] == 1.0 and type(a["reward"]["delta"]) is float
    assert a["target"]["nominal"] == [0.0, 1.0, 2.0] and all(type(v) is float for v in a["target"]["nominal"])
    assert a["sim_freq"] == 200 and type(a["sim_freq"]) is int
    assert config.apply_overrides(a, {"reward": {"delta": 0.2}}) == {**a, "reward": {**a["reward"], "delta": 0.2}}


def test_a_bad_task_file_names_the_file(tmp_path, monkeypatch):
    (tmp_path / "DynArmEnv1.yaml").write_text("name: DynArmEnv1\nreward: {delta: fast}\n")
    (tmp_path / "DynArmEnv2.yaml").write_text("name: DynArmEnv1\n")
    monkeypatch.setattr(config, "TASKS_DIR", tmp_path)
    with pytest.raises(ConfigError, match=r"DynArmEnv1.yaml: task parameter reward.delta='fast' must be a number$"):
        load_task_config("DynArmEnv1")
    with pytest.raises(ConfigError, match=r"DynArmEnv2.yaml must be a mapping that sets name: DynArmEnv2$"):
        load_task_config("DynArmEnv2")


def test_execution_switches_are_marked_in_the_schema():
    assert config.execution_switches() == ("guidance", "adaptive_reward", "guide", "residual_scale", "residual_near",
                                           "residual_scale_near", "observation", "done_outside_blend", "ee_only",
                                           "ik_orientation")


# ---------------------------------------------------------------------------- one line per bad value
TASK_ERRORS = [
    ({"dt": "fast"}, "task parameter dt='fast' must be a number"),
    ({"reward.delta": -1}, "task parameter reward.delta=-1.0 out of range: must be > 0.0"),
    ({"obstacles.between_at": [0.2, 1.5]}, "task parameter obstacles.between_at[1]=1.5 out of range: must be <= 1.0"),
    ({"observation": "pixels"}, "task parameter observation='pixels' must be one of paper or extended"),
    ({"guide": "magic"}, "task parameter guide='magic' must be one of ik, field or residual"),
    ({"sim_freq": 100.0}, "task parameter sim_freq=100.0 must be an integer"),
    ({"guidance": "yes"}, "task parameter guidance='yes' must be true or false"),
    ({"dt": float("inf")}, "task parameter dt=inf must be finite"),
    ({"start.q": [0, 0, 0]}, "task parameter start.q=[0, 0, 0] must be a list of 6 like "
                             "[-0.338, 0.871, -0.454, -1.369, 1.273, 0.0]"),
    ({"target.nominal": [0, "a", 0]}, "task parameter target.nominal[1]='a' must be a number"),
    ({"target.wide_box": [[1, 0, 0], [0, 1, 1]]}, "task parameter target.wide_box=[[1.0, 0.0, 0.0], [0.0, 1.0, 1.0]] "
                                                  "must be [low, high] with low < high per axis"),
    ({"eval.speed": [0.2, 0.1]}, "task parameter eval.speed=[0.2, 0.1] must be [lo, hi] with 0 <= lo <= hi"),
    ({"dt": 0.033}, "task parameter dt=0.033 must be a whole number of physics steps at sim_freq=100"),
    ({"reward": 5}, "task parameter 'reward' is a group; set its fields, e.g. reward.delta"),
    ({"reward.nope": 1}, "unknown task parameter 'reward.nope' (no 'nope' in reward; known: action_cost, avoid, "
                         "collision_penalty, d_b, delta, detour, eta, k_o, rho, step_cost, success_bonus)"),
    ({"name": "DynArmEnv1"}, "task name 'DynArmEnv1' does not match config 'DynArmEnv2'"),
]


@pytest.mark.parametrize("override, message", TASK_ERRORS)
def test_a_bad_task_parameter_is_one_line(override, message):
    with pytest.raises(ConfigError) as e:
        load_task_config("DynArmEnv2", override)
    assert str(e.value) == message


def test_a_saved_task_config_is_checked_whole():
    task = load_task_config("DynArmEnv2")
    del task["reward"]["eta"]
    with pytest.raises(ConfigError, match=r"^eval.task_config lacks reward.eta$"):
        config.check_task(task, "eval.task_config")
    task = {**load_task_config("DynArmEnv2"), "obs_mode": "paper"}
    with pytest.raises(ConfigError, match=r"^eval.task_config: unknown task parameter 'obs_mode' \(no 'obs_mode' in task"):
        config.check_task(task, "eval.task_config")


@pytest.mark.parametrize("name, hp, message", [
    ("sac", {"gamma": 2}, "sac hyper-parameter gamma=2 out of range: must be <= 1.0"),
    ("sac", {"hidden": []}, "sac hyper-parameter hidden=[] must be a list of at least 1 like [256, 256]"),
    ("sac", {"critic_layer_norm": "false"}, "sac hyper-parameter critic_layer_norm='false' must be true or false"),
    ("sac", {"actor_lr": "abc"}, "sac hyper-parameter actor_lr='abc' must be a number"),
    ("ddpg", {"exploration_noise": -1}, "ddpg hyper-parameter exploration_noise=-1 out of range: must be >= 0.0"),
    ("ddpg", {"init_alpha": 0.2}, "unknown ddpg hyper-parameter 'init_alpha'; known: actor_lr, batch_size, "
                                  "critic_layer_norm, critic_lr, exploration_noise, gamma, hidden, policy_frequency, "
                                  "tau, twin_critics"),
    ("td3", {}, "unknown algo 'td3'; available: sac, ddpg"),
])
def test_a_bad_hyper_parameter_is_one_line(name, hp, message):
    with pytest.raises(ConfigError) as e:
        config.algo_hyperparameters(name, hp)
    assert str(e.value) == message


def test_hyper_parameters_take_yaml_spellings_and_defaults():
    hp = config.algo_hyperparameters("sac", {"hidden": [64, 32], "actor_lr": "1e-3", "target_entropy": -3})
    assert hp == config.SACConfig(hidden=(64, 32), actor_lr=1e-3, target_entropy=-3.0)
    assert hp.critic_lr == 3e-4 and type(hp.target_entropy) is float


@pytest.mark.parametrize("key, value, message", [
    ("seed", -1, "seed=-1 out of range: must be >= 0"),
    ("resume", "maybe", "resume='maybe' must be one of true, false or auto"),
    ("resume", 1, "resume=1 must be one of true, false or auto"),
    ("variant", "best", "variant='best' must be one of improved, traditional, guidance_only or reward_only"),
    ("train.updates_per_step", 65, "train.updates_per_step=65 out of range: must be <= 64.0"),
    ("eval.task", "Foo", "eval.task='Foo' must be one of DynArmEnv1 or DynArmEnv2"),
    ("num_envs", 4, "num_envs=4 needs sim_backend=physx_cuda: physx_cpu runs one env per process"),
])
def test_a_bad_run_setting_is_one_line(key, value, message):
    c = config.defaults()
    *parents, leaf = key.split(".")
    node = c
    for part in parents:
        node = node[part]
    node[leaf] = value
    with pytest.raises(ConfigError) as e:
        config.check_settings(c)
    assert str(e.value) == message
    del node[leaf]
    with pytest.raises(ConfigError, match=f"^the config lacks {key}$"):
        config.check_settings(c)


def test_a_run_setting_is_checked_as_given_not_changed():
    c = config.defaults()
    c["train"]["updates_per_step"] = 1  # an int stays an int: the config identity of a run given `=1`
    before = copy.deepcopy(c)
    config.check_settings(c)
    assert as_json(c) == as_json(before)


# ---------------------------------------------------------------------------- defaults and Hydra
def test_defaults_come_from_the_schema():
    assert config.default("task.start.train_half_range") == 0.05
    assert config.default("task.obstacles.between_fraction") == 1.0
    assert config.default("algo.critic_lr") == 3e-4
    assert config.default("algo.twin_critics") is True  # DDPG's: SAC has no such key
    assert config.default("train.updates_per_step") == 1.0
    assert config.default("reading") == "paper"
    for key in ("task.nope", "algo.nope", "nope"):
        with pytest.raises(ConfigError, match=f"{key} has no default"):
            config.default(key)


@pytest.mark.parametrize("cls", [config.TaskConfig, config.SACConfig, config.DDPGConfig, config.RunSettings])
def test_every_schema_class_is_a_structured_config(cls):
    node = OmegaConf.structured(cls)
    plain = config._defaults_of(cls)
    assert {k: v for k, v in OmegaConf.to_container(node).items() if v != "???"} == plain
    assert set(node) == {f.name for f in dataclasses.fields(cls)}


def test_compile_auto_compiles_the_step_math_of_long_runs_only():
    from dynarm.train import resolve_config

    n = config.COMPILE_FROM_EPISODES
    with initialize_config_module("dynarm.conf", version_base=None):
        runs = [resolve_config(compose("train", overrides=o)) for o in (
            [f"episodes={n - 1}"], [f"episodes={n}"], ["episodes=30", "compile=true"], ["compile=false"])]
    assert [c["compile"] for c in runs] == [False, True, True, False]


def test_compile_auto_goes_on_as_a_run_began(tmp_path):
    """A short run begun compiled (before compile=auto, or with compile=true) resumes compiled."""
    from dynarm import rundir
    from dynarm.train import resolve_config

    with initialize_config_module("dynarm.conf", version_base=None):
        began = resolve_config(compose("train", overrides=["episodes=30", "compile=true", f"run_dir={tmp_path / 'r'}"]))
        Path(began["run_dir"]).mkdir()
        rundir.write_config(Path(began["run_dir"]), began)
        again = resolve_config(compose("train", overrides=["episodes=30", f"run_dir={tmp_path / 'r'}", "resume=true"]))
        fresh = resolve_config(compose("train", overrides=["episodes=30", f"run_dir={tmp_path / 'other'}"]))
    assert (again["compile"], fresh["compile"]) == (True, False)


def test_hydra_composes_the_schema_defaults():
    from dynarm.train import resolve_config

    with initialize_config_module("dynarm.conf", version_base=None):
        c = resolve_config(compose("train"))
        ddpg = resolve_config(compose("train", overrides=["algo=ddpg", "task=DynArmEnv1"]))
    want = config.defaults("DynArmEnv2")
    assert c.pop("run_dir").endswith("DynArmEnv2-sac-improved-s0") and want.pop("run_dir") is None
    assert c.pop("device") == "cpu" and want.pop("device") == "auto"
    assert c.pop("compile") is True and want.pop("compile") == "auto"  # 10,000 episodes: compiled
    c["eval"].pop("task_config")
    assert c == want
    assert ddpg["algo"] == config.defaults(algo="ddpg")["algo"] and ddpg["episodes"] == 5000
