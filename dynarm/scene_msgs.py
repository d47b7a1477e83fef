"""Draws recorded steps for Foxglove: one ``foxglove.SceneUpdate`` (JSON) per control step.

Each message is the whole scene after that step, in the one frame ``world`` (= DH frame 0,
z up, metres), so any single message (what Foxglove shows after a seek) is complete and no
transform tree is needed. What is drawn, where and in which colour is the model of
:mod:`dynarm.scene_primitives` (the Rerun replay draws the same one); here it becomes entities:

* ``arm/link1`` … ``arm/link6`` — the arm posed by forward kinematics of ``q_next``: link 1
  is the shoulder sphere, every other link its collision capsules
  (:data:`dynarm.arm.CAPSULES`) drawn as a cylinder plus a sphere at each end (where two
  capsules meet, only the larger sphere), so the 3-D view shows the same shapes PhysX collides (a line with thickness would be a flat,
  camera-facing ribbon of one width per primitive, and would not show the rounded ends);
* ``obstacle/0``, ``obstacle/1`` — the two upright cylinders at ``obstacle_pos``
  (radius and height from the task config);
* ``target`` — a small solid sphere at ``target_pos`` inside a translucent one of radius
  ``reward.eta`` (the success distance);
* ``table`` — the table top's slabs as cubes (:func:`dynarm.task.geometry.table_slabs`);
* ``ee_path`` — the tip's path so far: FK of step 0's ``q``, then every ``ee_pos`` up to
  this step, as a line strip.

An entity whose logged value is null or non-finite (a diverged simulation) is left out of
that message rather than drawn at a made-up place. The jsonschema registered with the
messages is Foxglove's own ``foxglove.SceneUpdate`` schema (the structure of
``schemas/jsonschema/SceneUpdate.json`` in foxglove/foxglove-sdk, descriptions left out;
tests/data holds that file and tests/test_mcap_visual.py compares the two).
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import torch

from dynarm.arm import CAPSULES, SHOULDER_RADIUS, capsule_segments, forward_kinematics
from dynarm.scene_primitives import PALETTE, PATH_THICKNESS, TARGET_RADIUS, EpisodeScene, SceneGeometry, unit_rgba

SCHEMA_NAME = "foxglove.SceneUpdate"
FRAME = "world"
LINKS = tuple(range(1, 7))
ENTITY_IDS = (*(f"arm/link{i}" for i in LINKS), "obstacle/0", "obstacle/1", "target", "table", "ee_path")
_DECIMALS = 6  # µm / 1e-6: far below anything drawn, and half the JSON of full float repr


# ----------------------------------------------------------------------------------------
# the schema


def _obj(title: str | None, props: dict[str, Any]) -> dict:
    out: dict[str, Any] = {"title": title} if title else {}
    out.update(type="object", properties=props, required=list(props))
    return out


def _arr(items: dict) -> dict:
    return {"type": "array", "items": items}


def _num() -> dict:
    return {"type": "number"}


def _time(title: str) -> dict:
    sec = {"type": "integer", "minimum": 0} if title == "time" else {"type": "integer"}
    return {"type": "object", "title": title,
            "properties": {"sec": sec, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}}


def _enum(title: str, names: tuple[str, ...]) -> dict:
    return {"title": title, "oneOf": [{"title": n, "const": i} for i, n in enumerate(names)]}


def scene_update_schema() -> dict:
    """Foxglove's ``foxglove.SceneUpdate`` jsonschema (structure only; every field required).

    Typed by hand rather than taken from the ``foxglove-sdk`` package: its typed messages
    encode protobuf only (``SceneUpdate.get_schema().encoding == "protobuf"``), so with them the
    topic would no longer be JSON that the stock ``mcap`` reader hands to ``json.loads``, the
    package is a 19 MB native wheel, and building ~70 message objects a step costs more than the
    string templates below. Without descriptions it is 11 KB per file instead of 50 KB.
    """
    vec3 = _obj("foxglove.Vector3", {k: _num() for k in "xyz"})
    quat = _obj("foxglove.Quaternion", {k: _num() for k in "xyzw"})
    pose = _obj("foxglove.Pose", {"position": vec3, "orientation": quat})
    color = _obj("foxglove.Color", {k: _num() for k in "rgba"})
    point = _obj("foxglove.Point3", {k: _num() for k in "xyz"})
    indices = _arr({"type": "integer", "minimum": 0})
    prim = {
        "arrows": ("foxglove.ArrowPrimitive", {"pose": pose, "shaft_length": _num(), "shaft_diameter": _num(),
                                               "head_length": _num(), "head_diameter": _num(), "color": color}),
        "cubes": ("foxglove.CubePrimitive", {"pose": pose, "size": vec3, "color": color}),
        "spheres": ("foxglove.SpherePrimitive", {"pose": pose, "size": vec3, "color": color}),
        "cylinders": ("foxglove.CylinderPrimitive", {"pose": pose, "size": vec3, "bottom_scale": _num(),
                                                     "top_scale": _num(), "color": color}),
        "lines": ("foxglove.LinePrimitive", {
            "type": _enum("foxglove.LineType", ("LINE_STRIP", "LINE_LOOP", "LINE_LIST")), "pose": pose,
            "thickness": _num(), "scale_invariant": {"type": "boolean"}, "points": _arr(point), "color": color,
            "colors": _arr(color), "indices": indices}),
        "triangles": ("foxglove.TriangleListPrimitive", {"pose": pose, "points": _arr(point), "color": color,
                                                         "colors": _arr(color), "indices": indices}),
        "texts": ("foxglove.TextPrimitive", {"pose": pose, "billboard": {"type": "boolean"}, "font_size": _num(),
                                             "scale_invariant": {"type": "boolean"}, "color": color,
                                             "text": {"type": "string"}}),
        "models": ("foxglove.ModelPrimitive", {"pose": pose, "scale": vec3, "color": color,
                                               "override_color": {"type": "boolean"}, "url": {"type": "string"},
                                               "media_type": {"type": "string"},
                                               "data": {"type": "string", "contentEncoding": "base64"}}),
    }
    entity = _obj("foxglove.SceneEntity", {
        "timestamp": _time("time"), "frame_id": {"type": "string"}, "id": {"type": "string"},
        "lifetime": _time("duration"), "frame_locked": {"type": "boolean"},
        "metadata": _arr(_obj("foxglove.KeyValuePair", {"key": {"type": "string"}, "value": {"type": "string"}})),
        **{k: _arr(_obj(t, p)) for k, (t, p) in prim.items()},
    })
    deletion = _obj("foxglove.SceneEntityDeletion", {
        "timestamp": _time("time"), "type": _enum("foxglove.SceneEntityDeletionType", ("MATCHING_ID", "ALL")),
        "id": {"type": "string"}})
    return {"title": SCHEMA_NAME, "description": "An update to the entities displayed in a 3D scene",
            **_obj(None, {"deletions": _arr(deletion), "entities": _arr(entity)})}


# ----------------------------------------------------------------------------------------
# the messages


def _capsule_ends() -> tuple[tuple[int, ...], ...]:
    """Per capsule, the ends (0, 1) that get a sphere. The capsules form one chain, so most
    ends coincide with a neighbour's (or the shoulder sphere): there only the largest sphere
    is drawn, the smaller one lies inside it. Which ends coincide is fixed by the DH table,
    so one pose (two, to rule out a coincidence of that pose) decides it."""
    q = torch.tensor([[0.0] * 6, [0.3, -0.4, 0.5, 0.7, -0.6, 0.2]], dtype=torch.float64)
    seg = capsule_segments(forward_kinematics(q)).numpy()
    radii = [c.radius for c in CAPSULES]
    balls = [(np.zeros((2, 3)), SHOULDER_RADIUS, None)]  # (positions in both poses, radius, (capsule, end))
    balls += [(seg[:, c, e], radii[c], (c, e)) for c in range(len(CAPSULES)) for e in (0, 1)]
    keep: list[list[int]] = [[] for _ in CAPSULES]
    for k, (p, r, ce) in enumerate(balls):
        if ce is None:
            continue
        same = [(r2, -k2) for k2, (p2, r2, _) in enumerate(balls) if np.abs(p2 - p).max() < 1e-9]
        if max(same) == (r, -k):  # the largest sphere there (the first of equals)
            keep[ce[0]].append(ce[1])
    return tuple(tuple(k) for k in keep)


_CAPS_ENDS = _capsule_ends()


def scene_task_config(config: dict, split: str) -> dict:
    """The task config whose geometry (obstacles, table) a split of a run was recorded in, from
    the run's config (``config.yaml``, or the one an MCAP file carries).

    Training ran in the run's own ``task``. Evaluation: the ``eval_task_config`` an evaluation
    file carries, else the run's ``eval.task_config``; a run from before that key existed stands
    for ``tasks/<eval.task>.yaml`` as it is now, and the run's own task where there is no such
    task (or ``eval.task`` is the run's task). {} for a config without a task.
    """
    own = config.get("task") if isinstance(config.get("task"), dict) else {}
    if split != "eval":
        return own
    ev = config.get("eval") if isinstance(config.get("eval"), dict) else {}
    for recorded in (config.get("eval_task_config"), ev.get("task_config")):
        if isinstance(recorded, dict):
            return recorded
    name = ev.get("task")
    if not name or name == own.get("name"):
        return own
    from dynarm.config import ConfigError, load_task_config

    try:
        return load_task_config(name)
    except (ConfigError, OSError):  # a task that no longer exists
        return own


def z_to(d: np.ndarray) -> np.ndarray:
    """Quaternions (x, y, z, w) turning +z onto the directions ``d`` (..., 3)."""
    d = d / np.linalg.norm(d, axis=-1, keepdims=True).clip(1e-12)
    w = 1.0 + d[..., 2]
    q = np.stack([-d[..., 1], d[..., 0], np.zeros_like(w), w], axis=-1)  # axis = z x d
    q[w < 1e-9] = (1.0, 0.0, 0.0, 0.0)  # d = -z: a half turn about x
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _js(x) -> str:
    return json.dumps(x, separators=(",", ":"))


def _rgba(c) -> str:
    return _js({k: round(v, 3) for k, v in zip("rgba", unit_rgba(c))})


def _size(x: float, y: float, z: float) -> str:
    return _js({"x": x, "y": y, "z": z})


def _r(a: np.ndarray) -> list:
    return np.round(a, _DECIMALS).tolist()


# The messages are put together from string templates: the scene is mostly constant (colours,
# sizes, empty primitive lists), and building and json-encoding ~300 numbers of nested dicts a
# step cost ~5x more. The tests validate every message against the schema.
_POSE = '{"position":{"x":%r,"y":%r,"z":%r},"orientation":{"x":%r,"y":%r,"z":%r,"w":%r}}'
_AT = '{"position":{"x":%r,"y":%r,"z":%r},"orientation":{"x":0.0,"y":0.0,"z":0.0,"w":1.0}}'
_ENTITY = ('{"timestamp":%s,"frame_id":"' + FRAME + '","id":"%s","lifetime":{"sec":0,"nsec":0},"frame_locked":false,'
           '"metadata":[],"arrows":[],"cubes":[%s],"spheres":[%s],"cylinders":[%s],"lines":[%s],'
           '"triangles":[],"texts":[],"models":[]}')
_POINT = '{"x":%r,"y":%r,"z":%r}'


def _ball(p, size: str, color: str) -> str:
    return '{"pose":' + _AT % tuple(p) + ',"size":' + size + ',"color":' + color + "}"


def _cylinder(pose: str, size: str, color: str) -> str:
    return '{"pose":' + pose + ',"size":' + size + ',"bottom_scale":1.0,"top_scale":1.0,"color":' + color + "}"


class SceneBuilder:
    """Builds the ``foxglove.SceneUpdate`` payloads (JSON bytes) of episodes in one task geometry."""

    def __init__(self, task_config: dict):
        geo = SceneGeometry.of(task_config)
        self.geometry = geo
        color = _rgba(PALETTE.table)
        self.table = ",".join('{"pose":' + _AT % tuple(c) + ',"size":' + _size(*(2 * v for v in h)) + ',"color":'
                              + color + "}" for c, h in geo.table_slabs)
        self._arm = _rgba(PALETTE.arm)
        self._shoulder = _ball((0.0, 0.0, 0.0), _size(*[2 * SHOULDER_RADIUS] * 3), self._arm)
        self._cap_size = [(2 * c.radius, _size(*[2 * c.radius] * 3)) for c in CAPSULES]
        d = 2 * geo.obstacle_radius
        self._obstacle_size = _size(d, d, geo.obstacle_height)
        self._obstacle_colors = [_rgba(c) for c in PALETTE.obstacles]
        self._target = [(_size(*[2 * TARGET_RADIUS] * 3), _rgba(PALETTE.target))]
        if geo.target_zone_radius:
            self._target.append((_size(*[2 * geo.target_zone_radius] * 3), _rgba(PALETTE.target_zone)))
        self._path = ('{"type":0,"pose":' + _AT % (0.0, 0.0, 0.0) + f',"thickness":{PATH_THICKNESS!r},'
                      '"scale_invariant":false,"points":[%s],"color":' + _rgba(PALETTE.tip)
                      + ',"colors":[],"indices":[]}')

    def episode(self, steps: list[dict], times_ns: list[int]) -> list[bytes]:
        """One SceneUpdate (JSON) per step: the scene after the step, stamped ``times_ns``."""
        if not steps:
            return []
        ep = EpisodeScene.from_records(steps)
        seg = ep.capsules  # (T, C, 2, 3)
        axis = seg[:, :, 1] - seg[:, :, 0]
        centre = _r((seg[:, :, 0] + seg[:, :, 1]) / 2)
        length = _r(np.linalg.norm(axis, axis=-1))
        quat = _r(z_to(axis))
        ends = _r(seg)
        obs_r, tgt_r = _r(ep.obstacles), _r(ep.target)
        # The path so far at step i is a prefix of the whole path: format its points once.
        path = [_POINT % tuple(p) for p in _r(ep.path)]
        out = []
        for i in range(len(ep)):
            t = int(times_ns[i])
            sec, nsec = divmod(t, 1_000_000_000)
            stamp = f"{{\"sec\":{sec},\"nsec\":{nsec}}}"
            ents = []
            if ep.arm_ok[i]:
                links: dict[int, tuple[list[str], list[str]]] = {1: ([self._shoulder], [])}
                for c, cap in enumerate(CAPSULES):
                    d, ball = self._cap_size[c]
                    spheres, cylinders = links.setdefault(cap.link, ([], []))
                    cylinders.append(_cylinder(_POSE % (*centre[i][c], *quat[i][c]), _size(d, d, length[i][c]),
                                               self._arm))
                    spheres += [_ball(ends[i][c][e], ball, self._arm) for e in _CAPS_ENDS[c]]
                ents += [_ENTITY % (stamp, f"arm/link{k}", "", ",".join(links[k][0]), ",".join(links[k][1]), "")
                         for k in LINKS if k in links]
            if ep.obstacles_ok[i]:
                ents += [_ENTITY % (stamp, f"obstacle/{k}", "", "", _cylinder(_AT % tuple(obs_r[i][k]),
                         self._obstacle_size, self._obstacle_colors[k]), "") for k in range(2)]
            if ep.target_ok[i]:
                ents.append(_ENTITY % (stamp, "target", "", ",".join(_ball(tgt_r[i], sz, col) for sz, col in self._target),
                                       "", ""))
            if self.table:
                ents.append(_ENTITY % (stamp, "table", self.table, "", "", ""))
            ents.append(_ENTITY % (stamp, "ee_path", "", "", "", self._path % ",".join(path[: ep.path_count[i]])))
            out.append(('{"deletions":[],"entities":[' + ",".join(ents) + "]}").encode())
        return out
