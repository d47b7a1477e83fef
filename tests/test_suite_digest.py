"""The suite's digest stands for exactly what a set's scenarios depend on: it changes with
every parameter of a set and every part of the scene the generator reads, and with nothing else."""

from __future__ import annotations

import copy
import dataclasses

import pytest

from dynarm.config import load_task_config
from dynarm.task import suite

CFG = load_task_config("DynArmEnv2")
SETS = suite.set_names()


def _leaves(d, prefix=()):
    """(path, value) of every number, string and list element in a nested dict/list."""
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _leaves(v, prefix + (k,))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield from _leaves(v, prefix + (i,))
    else:
        yield prefix, d


def _set_leaf(d, path, value):
    for p in path[:-1]:
        d = d[p]
    d[path[-1]] = value


def _changed(value):
    if isinstance(value, bool):
        return not value
    if isinstance(value, (int, float)):
        return value + 1 if value == 0 else value * 1.25
    return value + "x"


@pytest.mark.parametrize("name", SETS)
def test_digest_changes_with_every_parameter_of_a_set(name):
    s = suite.get_set(name, CFG)
    leaves = [(path, v) for path, v in _leaves(s.params) if path[0] != "about"]
    assert len(leaves) >= 8  # a set has at least seed, kind, start and the ranges it draws from
    for path, v in leaves:
        params = copy.deepcopy(s.params)
        if path[0] == "start":  # a start's name: another known start
            new = next(k for k in s.starts if k != v)
        elif path[0] == "kind":
            new = next(k for k in suite.KINDS if k != v)
        else:
            new = _changed(v)
        _set_leaf(params, path, new)
        assert dataclasses.replace(s, params=params).digest != s.digest, f"{name}: {'.'.join(map(str, path))}"


@pytest.mark.parametrize("name", SETS)
def test_digest_changes_with_the_scene_the_generator_reads(name):
    s = suite.get_set(name, CFG)
    used = suite._start_names(s.params)
    for start in used:
        starts = copy.deepcopy(s.starts)
        starts[start][1] += 0.01
        assert dataclasses.replace(s, starts=starts).digest != s.digest, start
    assert dataclasses.replace(s, nominal_target=[0.11, -0.35, 0.30]).digest != s.digest
    assert dataclasses.replace(s, version=s.version + 1).digest != s.digest
    for key in ("obstacles.radius", "obstacles.height", "obstacles.centres", "table.top_z", "table.hole_half_width",
                "start.min_clearance", "max_episode_steps", "dt"):
        cfg = copy.deepcopy(CFG)
        *parents, leaf = key.split(".")
        node = cfg
        for p in parents:
            node = node[p]
        node[leaf] = [[x + 0.01 for x in c] for c in node[leaf]] if key == "obstacles.centres" else _changed(node[leaf])
        assert dataclasses.replace(s, cfg=cfg).digest != s.digest, key


@pytest.mark.parametrize("name", SETS)
def test_digest_ignores_what_the_scenarios_do_not_depend_on(name):
    s = suite.get_set(name, CFG)
    params = copy.deepcopy(s.params)
    params["about"] = "reworded"
    assert dataclasses.replace(s, params=params).digest == s.digest
    unused = {k: v for k, v in s.starts.items() if k not in suite._start_names(s.params)}
    starts = copy.deepcopy(s.starts)
    for k in unused:
        starts[k][0] += 0.1
    starts["elsewhere"] = [0.0] * 6
    assert dataclasses.replace(s, starts=starts).digest == s.digest
    # training-only and reward parameters of the task do not make a scene
    cfg = copy.deepcopy(CFG)
    cfg["obstacles"]["train_speed_max"] = 0.3
    cfg["reward"]["eta"] = 0.02
    cfg["target"]["train_half_range"] = [0.1, 0.1, 0.0]
    cfg["guidance"] = not cfg["guidance"]
    assert dataclasses.replace(s, cfg=cfg).digest == s.digest


def test_digest_is_a_function_of_content_not_identity():
    a, b = suite.get_set("crossing", CFG), suite.get_set("crossing", copy.deepcopy(CFG))
    assert a.digest == b.digest and len(a.digest) == 12 and int(a.digest, 16) >= 0
    assert len({suite.get_set(n, CFG).digest for n in SETS}) == len(SETS)
