"""The Foxglove scene topic (``/{split}/scene``) and the log-time timeline, read back with the stock
``mcap`` reader only."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from mcap.reader import make_reader

import synthetic as S
from dynarm.arm import CAPSULES, SHOULDER_RADIUS, capsule_segments, ee_position, forward_kinematics
from dynarm.recording import EPISODE_GAP_NS, RunRecorder, scene_topic
from dynarm.scene_msgs import ENTITY_IDS, SCHEMA_NAME, SceneBuilder, scene_update_schema
from dynarm.scene_primitives import PALETTE, EpisodeScene

torch.set_num_threads(1)
DT = 0.05
DT_NS = 50_000_000
# Eval trials of different lengths; the eval geometry differs from training's to show which one is drawn.
EVAL_SPECS = [S.EpisodeSpec(length=n, ret=1.0, jerk=0.5 * (k + 1), scenario=k) for k, n in enumerate((6, 9, 4))]
EVAL_RADIUS = 0.09


def config() -> dict:
    cfg = S.config()
    ev = json.loads(json.dumps(cfg["task"]))
    ev["obstacles"]["radius"] = EVAL_RADIUS
    return {**cfg, "eval_task_config": ev}


def write(d: Path, split: str = "eval", *, scene: bool = True, rotate_after: int | None = None) -> RunRecorder:
    rec = RunRecorder(d, split, config(), scene=scene)
    if split == "eval":
        for spec in EVAL_SPECS:
            rec.write_episode(*S.episode(spec.scenario, spec, DT))
    else:
        for i in range(4):
            rec.write_episode(*S.episode(i, S.EpisodeSpec(length=5, ret=1.0, jerk=0.3, env=i % 2), DT))
            rec.write_metrics({"episode": i + 1, "env_steps": 5 * (i + 1), "updates": i, "critic_loss": 1.0,
                               "actor_loss": 0.0, "alpha": 0.2, "alpha_loss": 0.0, "q_mean": 0.0, "entropy": 1.0,
                               "updates_per_s": 1.0, "env_steps_per_s": 1.0, "wall_time": 0.1 * i})
            if rotate_after is not None and i + 1 == rotate_after:
                rec.rotate()
    rec.close()
    return rec


def read(path: Path, log_time_order: bool = False) -> list[tuple]:
    """(schema, channel, message) of a file, in file order unless asked otherwise."""
    with open(path, "rb") as f:
        return list(make_reader(f).iter_messages(log_time_order=log_time_order))


def on(msgs, topic: str) -> list:
    return [m for m in msgs if m[1].topic == topic]


@pytest.fixture(scope="module")
def eval_file(tmp_path_factory) -> Path:
    return write(tmp_path_factory.mktemp("scene")).path


# -- a small validator for the keywords Foxglove's schema uses (jsonschema is not a dependency)


def _check(v, s: dict, where: str = "$") -> None:
    if "oneOf" in s:
        assert sum(v == o["const"] for o in s["oneOf"]) == 1, f"{where}: {v!r} not one of the enum"
        return
    t = s.get("type")
    ok = {"object": isinstance(v, dict), "array": isinstance(v, list), "string": isinstance(v, str),
          "boolean": isinstance(v, bool), "integer": isinstance(v, int) and not isinstance(v, bool),
          "number": isinstance(v, (int, float)) and not isinstance(v, bool)}[t]
    assert ok, f"{where}: {v!r} is not {t}"
    if t == "number":
        assert math.isfinite(v), f"{where}: {v!r}"
    if "minimum" in s:
        assert v >= s["minimum"], where
    if "maximum" in s:
        assert v <= s["maximum"], where
    if t == "object":
        missing = [k for k in s.get("required", []) if k not in v]
        assert not missing, f"{where}: missing {missing}"
        for k, sub in s.get("properties", {}).items():
            if k in v:
                _check(v[k], sub, f"{where}.{k}")
    if t == "array":
        for i, x in enumerate(v):
            _check(x, s["items"], f"{where}[{i}]")


def validate(msg: dict, schema: dict) -> None:
    _check(msg, schema)
    try:
        import jsonschema
    except ImportError:
        return
    jsonschema.validate(msg, schema)


# -- the topic and its schema


def test_scene_topic_schema_and_messages_validate(eval_file):
    msgs = read(eval_file)
    scenes = on(msgs, scene_topic("eval"))
    assert len(scenes) == sum(s.length for s in EVAL_SPECS) == len(on(msgs, "/eval/step"))
    schema, channel, _ = scenes[0]
    assert schema.name == SCHEMA_NAME == "foxglove.SceneUpdate" and schema.encoding == "jsonschema"
    assert channel.message_encoding == "json"
    parsed = json.loads(schema.data)
    assert parsed == scene_update_schema() and parsed["type"] == "object"
    for _, _, m in scenes:
        validate(json.loads(m.data), parsed)


# foxglove-sdk's schemas/jsonschema/SceneUpdate.json, as published (commit ca8a1ce, last changed 9ed45b1).
OFFICIAL_SCHEMA = Path(__file__).resolve().parent / "data" / "foxglove_SceneUpdate.json"


def _structure(s, where: str = "$") -> dict:
    """path -> value of every leaf of a jsonschema but its prose (descriptions, comments)."""
    out = {}
    items = s.items() if isinstance(s, dict) else enumerate(s) if isinstance(s, list) else None
    if items is None:
        return {where: s}
    for k, v in items:
        if k not in ("description", "$comment"):
            out.update(_structure(v, f"{where}.{k}"))
    out[where + " (keys)" if isinstance(s, dict) else where + " (length)"] = (
        sorted(k for k in s if k not in ("description", "$comment")) if isinstance(s, dict) else len(s))
    return out


def test_registered_schema_is_foxglove_official(eval_file):
    """Field by field: every property, type, title, required list, enum and bound of the schema in
    the file is the official one's, and nothing is missing or extra."""
    schema, _, _ = on(read(eval_file), scene_topic("eval"))[0]
    ours, official = _structure(json.loads(schema.data)), _structure(json.loads(OFFICIAL_SCHEMA.read_text()))
    both = sorted(ours.keys() | official.keys())
    differ = [(k, ours.get(k, "<missing>"), official.get(k, "<missing>")) for k in both]
    differ = [d for d in differ if d[1] != d[2]]
    assert not differ, differ[:10]
    assert len(official) > 500  # the whole schema was compared, not an empty file


def test_schema_is_foxglove_scene_update():
    # The structure of foxglove-sdk's schemas/jsonschema/SceneUpdate.json (spot checks of what Foxglove reads).
    s = scene_update_schema()
    ent = s["properties"]["entities"]["items"]
    assert s["required"] == ["deletions", "entities"] and ent["title"] == "foxglove.SceneEntity"
    assert ent["required"] == ["timestamp", "frame_id", "id", "lifetime", "frame_locked", "metadata", "arrows", "cubes",
                               "spheres", "cylinders", "lines", "triangles", "texts", "models"]
    cyl = ent["properties"]["cylinders"]["items"]
    assert cyl["title"] == "foxglove.CylinderPrimitive"
    assert cyl["required"] == ["pose", "size", "bottom_scale", "top_scale", "color"]
    line = ent["properties"]["lines"]["items"]["properties"]
    assert [o["title"] for o in line["type"]["oneOf"]] == ["LINE_STRIP", "LINE_LOOP", "LINE_LIST"]
    assert ent["properties"]["timestamp"]["properties"]["nsec"]["maximum"] == 999_999_999


# -- what is drawn


def test_entities_of_every_message(eval_file):
    scenes = on(read(eval_file), scene_topic("eval"))
    k = 0
    for spec in EVAL_SPECS:
        for step in range(spec.length):
            msg = json.loads(scenes[k][2].data)
            k += 1
            ents = {e["id"]: e for e in msg["entities"]}
            assert tuple(ents) == ENTITY_IDS and msg["deletions"] == []
            assert all(e["frame_id"] == "world" for e in ents.values())
            arm = [ents[f"arm/link{i}"] for i in range(1, 7)]
            assert sum(len(e["cylinders"]) for e in arm) == len(CAPSULES)  # one per capsule
            assert [len(ents[f"arm/link{i}"]["cylinders"]) for i in range(1, 7)] == [0, 2, 1, 1, 1, 1]
            assert arm[0]["spheres"][0]["size"]["x"] == pytest.approx(2 * SHOULDER_RADIUS)
            assert all(len(ents[f"obstacle/{j}"]["cylinders"]) == 1 for j in (0, 1))
            assert ents["obstacle/0"]["cylinders"][0]["size"]["x"] == pytest.approx(2 * EVAL_RADIUS)  # eval geometry
            assert len(ents["target"]["spheres"]) == 2  # the point and the eta zone
            assert len(ents["table"]["cubes"]) == 4  # four slabs around the base's opening
            (line,) = ents["ee_path"]["lines"]
            assert line["type"] == 0 and len(line["points"]) == step + 2  # FK(q_0), then ee_pos of steps 0..step


def test_colours_are_the_one_palette(eval_file):
    ents = {e["id"]: e for e in json.loads(on(read(eval_file), scene_topic("eval"))[0][2].data)["entities"]}

    def col(c: dict) -> tuple:
        return c["r"], c["g"], c["b"], c["a"]

    def unit(c) -> tuple:
        return tuple(round(v / 255, 3) for v in c)

    assert {col(p["color"]) for i in range(1, 7) for kind in ("spheres", "cylinders")
            for p in ents[f"arm/link{i}"][kind]} == {unit(PALETTE.arm)}
    assert [col(ents[f"obstacle/{k}"]["cylinders"][0]["color"]) for k in (0, 1)] == [unit(c) for c in PALETTE.obstacles]
    assert [col(b["color"]) for b in ents["target"]["spheres"]] == [unit(PALETTE.target), unit(PALETTE.target_zone)]
    assert {col(c["color"]) for c in ents["table"]["cubes"]} == {unit(PALETTE.table)}
    assert col(ents["ee_path"]["lines"][0]["color"]) == unit(PALETTE.tip)


def test_episode_scene_leaves_out_what_is_not_finite():
    steps, _ = S.episode(0, S.EpisodeSpec(length=4, ret=1.0), DT)
    steps[1]["ee_pos"] = None
    steps[2]["target_pos"] = [float("nan")] * 3
    steps[3]["q_next"] = None
    ep = EpisodeScene.from_records(steps)
    assert len(ep) == 4 and ep.arm_ok.tolist() == [True, True, True, False]
    assert ep.target_ok.tolist() == [True, True, False, True] and ep.obstacles_ok.all()
    assert ep.ee_ok.tolist() == [True, False, True, True]
    assert ep.path_count.tolist() == [2, 2, 3, 4]  # FK of q_0, then the finite ee_pos
    np.testing.assert_allclose(ep.path_until(3)[1:], [steps[k]["ee_pos"] for k in (0, 2, 3)])
    start = ee_position(forward_kinematics(torch.tensor([steps[0]["q"]], dtype=torch.float64)))[0].numpy()
    np.testing.assert_allclose(ep.path[0], start)
    seg = capsule_segments(forward_kinematics(torch.tensor([steps[0]["q_next"]], dtype=torch.float64))).numpy()
    np.testing.assert_allclose(ep.capsules[0], seg[0])
    assert EpisodeScene.from_records(steps, q0=[np.nan] * 6).path_count.tolist() == [1, 1, 2, 3]


def _rotate_z(q: dict) -> np.ndarray:
    """Where the unit quaternion q turns +z."""
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    return np.array([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)])


def _xyz(p: dict) -> np.ndarray:
    return np.array([p["x"], p["y"], p["z"]])


def test_poses_match_the_logged_state(eval_file):
    msgs = read(eval_file)
    steps = [json.loads(m.data) for _, _, m in on(msgs, "/eval/step")]
    scenes = [json.loads(m.data) for _, _, m in on(msgs, scene_topic("eval"))]
    q_next = torch.tensor([s["q_next"] for s in steps], dtype=torch.float64)
    seg = capsule_segments(forward_kinematics(q_next)).numpy()
    for i, (s, msg) in enumerate(zip(steps, scenes)):
        ents = {e["id"]: e for e in msg["entities"]}
        c = 0
        for link in range(2, 7):
            for cyl in ents[f"arm/link{link}"]["cylinders"]:
                p0, p1 = seg[i, c]
                assert CAPSULES[c].link == link
                np.testing.assert_allclose(_xyz(cyl["pose"]["position"]), (p0 + p1) / 2, atol=2e-6)
                np.testing.assert_allclose(_rotate_z(cyl["pose"]["orientation"]), (p1 - p0) / np.linalg.norm(p1 - p0),
                                           atol=1e-5)
                assert cyl["size"]["z"] == pytest.approx(np.linalg.norm(p1 - p0), abs=2e-6)
                assert cyl["size"]["x"] == cyl["size"]["y"] == pytest.approx(2 * CAPSULES[c].radius)
                c += 1
        # every capsule end lies in some sphere of at least its radius (the capsules are whole)
        balls = [(_xyz(b["pose"]["position"]), b["size"]["x"] / 2) for e in ents.values() if e["id"].startswith("arm")
                 for b in e["spheres"]]
        for c, cap in enumerate(CAPSULES):
            for p in seg[i, c]:
                assert any(np.linalg.norm(b - p) < 1e-5 and r >= cap.radius - 1e-9 for b, r in balls), (i, c)
        for j in (0, 1):
            np.testing.assert_allclose(_xyz(ents[f"obstacle/{j}"]["cylinders"][0]["pose"]["position"]),
                                       s["obstacle_pos"][j], atol=1e-6)
        np.testing.assert_allclose(_xyz(ents["target"]["spheres"][0]["pose"]["position"]), s["target_pos"], atol=1e-6)
        pts = ents["ee_path"]["lines"][0]["points"]
        np.testing.assert_allclose(_xyz(pts[-1]), s["ee_pos"], atol=1e-6)
        if s["step"] == 0:
            start = ee_position(forward_kinematics(torch.tensor([s["q"]], dtype=torch.float64)))[0].numpy()
            np.testing.assert_allclose(_xyz(pts[0]), start, atol=1e-6)


# -- time


def test_log_times_are_a_timeline_of_episodes(eval_file):
    msgs = read(eval_file)
    steps, scenes, eps = on(msgs, "/eval/step"), on(msgs, scene_topic("eval")), on(msgs, "/eval/episode")
    assert [m.log_time for *_, m in steps] == [m.log_time for *_, m in scenes]
    prev_end = None
    k = 0
    for spec, (_, _, ep) in zip(EVAL_SPECS, eps):
        t = [m.log_time for *_, m in steps[k: k + spec.length]]
        k += spec.length
        start = 0 if prev_end is None else prev_end + EPISODE_GAP_NS
        assert t[0] == start + DT_NS  # step 0 ends at sim_time = dt
        assert np.diff(t).tolist() == [DT_NS] * (spec.length - 1)
        assert ep.log_time == t[-1]
        assert prev_end is None or t[0] > prev_end  # episodes do not overlap
        prev_end = t[-1]
    for (_, _, m), (_, _, s) in zip(scenes, steps):
        stamp = json.loads(m.data)["entities"][0]["timestamp"]
        assert stamp["sec"] * 1_000_000_000 + stamp["nsec"] == s.log_time
    # log-time order is file order (ties broken by position), as readers sorting by log time see it
    ordered = read(eval_file, log_time_order=True)
    assert [(c.topic, m.data) for _, c, m in ordered] == [(c.topic, m.data) for _, c, m in msgs]


def test_same_run_same_log_times_and_scenes(tmp_path):
    a, b = write(tmp_path / "a").path, write(tmp_path / "b").path
    assert [(c.topic, m.log_time, m.data) for _, c, m in read(a)] == [(c.topic, m.log_time, m.data) for _, c, m in read(b)]


def test_wall_clock_is_the_publish_time(tmp_path):
    t0 = time.time_ns()
    path = write(tmp_path).path
    t1 = time.time_ns()
    pub = [m.publish_time for *_, m in read(path)]
    assert all(t0 <= p <= t1 for p in pub) and all(b > a for a, b in zip(pub, pub[1:]))


def test_train_timeline_metrics_rotation_and_resume(tmp_path):
    rec = write(tmp_path, "train", rotate_after=2)
    files = sorted(tmp_path.glob("train-*.mcap"))
    assert [f.name for f in files] == ["train-00000.mcap", "train-00001.mcap"]
    msgs = [m for f in files for m in read(f)]
    last_end = -1
    for _, c, m in msgs:
        if c.topic == "/train/metrics":
            assert m.log_time == last_end  # at the end of the episode written before it
        elif c.topic == "/train/episode":
            last_end = m.log_time
    times = [m.log_time for _, c, m in msgs if c.topic == "/train/step"]
    assert all(b > a for a, b in zip(times, times[1:]))  # also across the rotation
    # a recorder resumed at the next index goes on after the last file
    res = RunRecorder(tmp_path, "train", config(), start_index=rec.file_index + 1)
    res.write_episode(*S.episode(9, S.EpisodeSpec(length=3, ret=1.0), DT))
    res.close()
    first = on(read(res.path), "/train/step")[0][2].log_time
    assert first == max(m.log_time for *_, m in read(files[-1])) + EPISODE_GAP_NS + DT_NS


# -- the dynarm topics are what they were


def test_dynarm_topics_unchanged_by_the_scene(tmp_path):
    for split in ("eval", "train"):
        with_scene = write(tmp_path / split / "on", split).path
        without = write(tmp_path / split / "off", split, scene=False).path
        a = [(c.id, c.topic, s.name, s.data, m.log_time, m.data) for s, c, m in read(with_scene)
             if c.topic != scene_topic(split)]
        b = [(c.id, c.topic, s.name, s.data, m.log_time, m.data) for s, c, m in read(without)]
        assert a == b and len(b) > 0
        assert not on(read(without), scene_topic(split))


def test_loader_ignores_the_scene(eval_file):
    from dynarm.tools.load import read_mcap_file

    fd, warns = read_mcap_file(eval_file, ["steps", "episodes"], use_cache=False)
    assert not warns and fd.tables["steps"].height == sum(s.length for s in EVAL_SPECS)
    assert fd.tables["episodes"].height == len(EVAL_SPECS)


# -- robustness


def test_non_finite_state_leaves_the_entity_out(tmp_path):
    steps, summary = S.episode(0, S.EpisodeSpec(length=3, ret=1.0), DT)
    steps[1]["q_next"] = np.full(6, np.nan)
    steps[2]["obstacle_pos"] = None
    rec = RunRecorder(tmp_path, "eval", config())
    rec.write_episode(steps, summary)
    rec.close()
    msgs = read(rec.path)
    scenes = on(msgs, scene_topic("eval"))
    schema = json.loads(scenes[0][0].data)
    ids = []
    for _, _, m in scenes:
        msg = json.loads(m.data)
        validate(msg, schema)
        ids.append([e["id"] for e in msg["entities"]])
    assert ids[0] == list(ENTITY_IDS)
    assert not any(i.startswith("arm/") for i in ids[1]) and "obstacle/0" in ids[1]
    assert "obstacle/0" not in ids[2] and "arm/link2" in ids[2]
    assert len(on(msgs, "/eval/step")) == 3


def test_a_failing_scene_does_not_lose_the_episode(tmp_path, monkeypatch):
    def boom(self, steps, times):
        raise RuntimeError("no picture")

    monkeypatch.setattr(SceneBuilder, "episode", boom)
    rec = RunRecorder(tmp_path, "eval", config())
    with pytest.warns(RuntimeWarning, match="without its scene"):
        rec.write_episode(*S.episode(0, S.EpisodeSpec(length=3, ret=1.0), DT))
    rec.close()
    msgs = read(rec.path)
    assert len(on(msgs, "/eval/step")) == 3 and not on(msgs, scene_topic("eval"))
