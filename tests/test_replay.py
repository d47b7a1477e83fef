"""tools.replay and tools.rerun_loader: the .rrd written for a synthetic run, read back with rerun's own reader.

The arm is checked where it matters: composing the logged URDF transforms (static joint
origins from Rerun's URDF support, the per-step joint transforms) must give the DH frames
of forward kinematics of the logged q_next, and every capsule the viewer draws must sit on
the capsule segments the simulator collides with.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parent))
from synthetic import EpisodeSpec, config, episode, write_run

from dynarm import arm, urdf
from dynarm.tools import replay, rerun_loader, rerun_scene
from dynarm.scene_primitives import PALETTE
from dynarm.tools.load import load_run

rr_chunk = pytest.importorskip("rerun.chunk")
rr = pytest.importorskip("rerun")
torch.set_num_threads(1)

DT = 0.05
LENGTHS = (6, 7)  # the two synthetic eval episodes
RERUN = Path(sys.executable).with_name("rerun")


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    specs = [EpisodeSpec(length=LENGTHS[0], ret=5.0, success=True, scenario=0, jerk=0.2),
             EpisodeSpec(length=LENGTHS[1], ret=-3.0, collision=True, scenario=1, jerk=0.2)]
    return write_run(tmp_path_factory.mktemp("replay"), train_episodes=5, train_length=4, eval_specs=specs)


@pytest.fixture(scope="module")
def q_next(run) -> dict[int, np.ndarray]:
    """Logged q_next of each eval episode, (T, 6)."""
    s = load_run(run, tables={"eval": ["steps"]}, progress=False).steps.sort("episode", "step")
    return {k: np.stack(s.filter(s["episode"] == k)["q_next"].to_numpy()).astype(float) for k in (0, 1)}


@pytest.fixture(scope="module")
def rrd(run) -> Path:
    path, n = replay.write_rrd(run, episode=1, split="eval", progress=False)
    assert n == LENGTHS[1]
    return path


@pytest.fixture(scope="module")
def loader_rrd(run, tmp_path_factory) -> Path:
    """What the importer streams for the run's eval MCAP file, as Rerun would run it."""
    out = tmp_path_factory.mktemp("loader") / "stream.rrd"
    with open(out, "wb") as f:
        r = subprocess.run([sys.executable, "-m", "dynarm.tools.rerun_loader", str(run / "mcap" / "eval-00000.mcap"),
                            "--application-id", "app", "--recording-id", "rid-1"],
                           stdout=f, stderr=subprocess.PIPE, text=True, timeout=120,
                           env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert r.returncode == 0, r.stderr
    return out


# ----------------------------------------------------------------------------------------
# reading a recording back


def read_rrd(path: Path, store=None):
    """entity -> (rows, timelines, chunks) of the recording in the file ("... (static)" keys);
    ``store``: which one, where the file holds several."""
    reader = rr_chunk.RrdReader(path)
    rows: dict[str, int] = defaultdict(int)
    timelines: dict[str, set] = defaultdict(set)
    chunks = defaultdict(list)
    for c in (reader.stream(store=store) if store is not None else reader.stream()).to_chunks():
        key = c.entity_path.lstrip("/") + (" (static)" if c.is_static else "")
        rows[key] += c.num_rows
        timelines[key] |= set(c.timeline_names)
        chunks[key].append(c)
    return reader, rows, timelines, chunks


def _records(chunks, key) -> list[dict]:
    out = []
    for c in chunks[key]:
        out += c.to_record_batch().to_pylist()
    return out


def _T(translation, quaternion) -> np.ndarray:
    T = np.eye(4)
    if quaternion is not None:
        T[:3, :3] = Rotation.from_quat(np.asarray(quaternion, float).reshape(4)).as_matrix()  # x, y, z, w
    if translation is not None:
        T[:3, 3] = np.asarray(translation, float).reshape(3)
    return T


def _one(row: dict, name: str):
    v = row.get(f"Transform3D:{name}")
    return v[0] if v is not None else None


def link_poses(chunks) -> dict[str, np.ndarray]:
    """World pose (T, 4, 4) of every URDF link, composed from what the recording holds."""
    (base,) = _records(chunks, f"{rerun_scene.BASE_ENTITY} (static)")
    assert (_one(base, "parent_frame"), _one(base, "child_frame")) == ("tf#/world", "base_link")
    static = {_one(r, "child_frame"): (_one(r, "parent_frame"), _T(_one(r, "translation"), _one(r, "quaternion")))
              for r in _records(chunks, "tf_static (static)")}
    poses = {"base_link": _T(_one(base, "translation"), _one(base, "quaternion"))[None]}
    for ent, child in zip(rerun_scene.JOINT_ENTITIES, urdf.LINK_NAMES[1:7]):
        rows = sorted(_records(chunks, ent), key=lambda r: r["step"])
        assert {_one(r, "child_frame") for r in rows} == {child}
        parent = _one(rows[0], "parent_frame")
        assert parent == static[child][0]  # the joint the URDF has
        poses[child] = poses[parent] @ np.stack([_T(_one(r, "translation"), _one(r, "quaternion")) for r in rows])
    parent, T = static["tcp"]
    poses["tcp"] = poses[parent] @ T
    return poses


def capsule_ends(chunks, poses) -> dict[str, np.ndarray]:
    """Entity -> world end points (T, 2, 3) of every capsule the viewer draws."""
    out = {}
    for key in chunks:
        if not key.startswith(rerun_scene.ROBOT_ENTITY) or not key.endswith("(static)"):
            continue
        rows = _records(chunks, key)
        caps = [r for r in rows if r.get("Capsules3D:lengths")]
        if not caps:
            continue
        cap = max(caps, key=lambda r: r["rerun.controls.RowId"])  # the latest static write is what is shown
        (frame,) = [r["CoordinateFrame:frame"][0] for r in rows if r.get("CoordinateFrame:frame")]
        (pose,) = [r for r in rows if r.get("InstancePoses3D:translations")]
        inst = _T(pose["InstancePoses3D:translations"][0], pose["InstancePoses3D:quaternions"][0])
        L = cap["Capsules3D:lengths"][0]
        t = np.asarray(cap["Capsules3D:translations"][0], float) if cap.get("Capsules3D:translations") else np.zeros(3)
        local = np.array([[*t, 1.0], [*(t + [0, 0, L]), 1.0]])  # Rerun: from (0,0,0) to (0,0,length)
        out[key.removesuffix(" (static)")] = np.einsum("tij,kj->tki", poses[frame] @ inst, local)[..., :3]
    return out


def check_arm(chunks, q: np.ndarray) -> None:
    """The recorded arm is the simulated model posed at ``q`` (T, 6)."""
    frames = arm.forward_kinematics(torch.as_tensor(q)).numpy()
    poses = link_poses(chunks)
    for i in range(1, 7):  # link i turns about the z axis of DH frame i-1, at its origin
        assert np.allclose(poses[f"link{i}"][:, :3, 3], frames[:, i - 1, :3, 3], atol=2e-5), i
        assert np.allclose(poses[f"link{i}"][:, :3, 2], frames[:, i - 1, :3, 2], atol=2e-5), i
    assert np.allclose(poses["tcp"], frames[:, 6], atol=2e-5)  # DH frame 6: the torch tip
    segs = arm.capsule_segments(torch.as_tensor(frames)).numpy()  # (T, C, 2, 3), arm.CAPSULES order
    drawn = capsule_ends(chunks, poses)
    for i in range(1, 7):
        mine = [k for k, c in enumerate(arm.CAPSULES) if c.link == i]
        for kind, n in (("visual_geometries", "visual"), ("collision_geometries/capsule", "collision")):
            for j, k in enumerate(mine):
                ent = f"{rerun_scene.ROBOT_ENTITY}/{kind}/link{i}/{n}_{j}"
                # a capsule is the same whichever end is its first
                assert np.allclose(drawn[ent], segs[:, k], atol=2e-5) or \
                    np.allclose(drawn[ent][:, ::-1], segs[:, k], atol=2e-5), ent
    assert len(drawn) == 2 * len(arm.CAPSULES)


def _seconds(values) -> list[float]:
    return [t.total_seconds() if hasattr(t, "total_seconds") else t / 1e9 for t in values]


# ----------------------------------------------------------------------------------------
# the replay of one episode


def test_rrd_default_path_and_blueprint(run, rrd):
    assert rrd == run / "replay" / "eval-episode1.rrd"
    reader = rr_chunk.RrdReader(rrd)
    assert len(reader.recordings()) == 1
    assert len(reader.blueprints()) == 1  # the 3-D view beside the plots


def test_rrd_entities_and_time_points(rrd):
    _, rows, timelines, _ = read_rrd(rrd)
    # every per-step entity: one row per logged step (7) on both timelines
    for ent in rerun_scene.TIMED_ENTITIES:
        assert rows[ent] == 7, (ent, rows[ent])
        assert {"step", "sim_time"} <= timelines[ent], ent
    for ent in (*rerun_scene.STATIC_ENTITIES, *rerun_scene.EPISODE_ENTITIES):
        assert rows[f"{ent} (static)"] == 1, ent
    # the URDF's links, one entity per geometry, all static
    for link in urdf.LINK_NAMES[:7]:
        assert rows[f"{rerun_scene.ROBOT_ENTITY}/visual_geometries/{link}/visual_0 (static)"] > 0, link
    assert not any(k.startswith("world/arm/links") for k in rows)  # no hand-placed capsules any more


def test_rrd_arm_is_the_urdf_posed_by_fk_of_q_next(rrd, q_next):
    _, _, _, chunks = read_rrd(rrd)
    check_arm(chunks, q_next[1])


def test_rrd_time_values_and_scalars(rrd):
    _, _, _, chunks = read_rrd(rrd)
    rb = chunks["plots/distance/d_obs"][0].to_record_batch()
    assert rb.column("step").to_pylist() == list(range(7))
    # sim_time = (k + 1) · dt after step k, stored as a duration
    assert np.allclose(_seconds(rb.column("sim_time").to_pylist()), [(k + 1) * DT for k in range(7)])
    # the synthetic d_obs is 0.3 + 0.01 k; R_done is -15 at the last (collision) step only
    vals = np.concatenate([np.asarray(v, float).ravel() for v in rb.column("Scalars:scalars").to_pylist()])
    assert np.allclose(vals, 0.3 + 0.01 * np.arange(7))
    rb = chunks["plots/reward/R_done"][0].to_record_batch()
    vals = np.concatenate([np.asarray(v, float).ravel() for v in rb.column("Scalars:scalars").to_pylist()])
    assert np.allclose(vals, [0, 0, 0, 0, 0, 0, -15.0])
    ob = chunks["world/obstacles"][0].to_record_batch()
    assert np.allclose(ob.column("Cylinders3D:radii").to_pylist()[0], [0.075, 0.075])


def _packed(c) -> int:
    return int.from_bytes(bytes(c), "big")  # how Rerun stores a colour: 0xRRGGBBAA


def test_rrd_draws_the_one_palette(rrd):
    _, _, _, chunks = read_rrd(rrd)

    def first(ent: str, column: str):
        return chunks[ent][0].to_record_batch().column(column).to_pylist()[0]

    assert first("world/obstacles", "Cylinders3D:colors") == [_packed(c) for c in PALETTE.obstacles]
    assert first("world/obstacle_paths", "LineStrips3D:colors") == [_packed(c) for c in PALETTE.obstacles]
    assert first("world/target", "Points3D:colors") == [_packed(PALETTE.target)]
    assert first("world/target_zone", "Ellipsoids3D:colors") == [_packed(PALETTE.target_zone)]
    assert np.allclose(first("world/target_zone", "Ellipsoids3D:half_sizes"), [[0.05] * 3])  # reward.eta
    assert first("world/ee", "Points3D:colors") == [_packed(PALETTE.tip)]
    assert first("world/ee_path", "LineStrips3D:colors") == [_packed(PALETTE.tip)]
    assert first("world/table (static)", "Boxes3D:colors") == [_packed(PALETTE.table)]
    assert first("world/arm/start (static)", "LineStrips3D:colors") == [_packed(PALETTE.start_pose)]
    shown = {}  # the arm's colours as shown: the latest static write of each geometry entity
    for k in (k for k in chunks if k.startswith(rerun_scene.ROBOT_ENTITY)):
        for kind in ("Capsules3D", "Ellipsoids3D", "Cylinders3D"):
            rows = [r for r in _records(chunks, k) if r.get(f"{kind}:colors")]
            if rows:
                shown[k, kind] = max(rows, key=lambda r: r["rerun.controls.RowId"])[f"{kind}:colors"]
    kinds = [kind for _, kind in shown]
    assert kinds.count("Capsules3D") == 2 * len(arm.CAPSULES) and kinds.count("Ellipsoids3D") == 2  # + the shoulder
    assert set(map(tuple, shown.values())) == {(_packed(PALETTE.arm),)}


def test_live_scene_leaves_out_what_is_not_finite(tmp_path):
    """The live path (dynarm-watch) draws a step's record; a null or NaN value empties its entity."""
    steps, summary = episode(0, EpisodeSpec(length=3, ret=1.0), DT)
    steps[1]["obstacle_pos"] = None
    steps[2]["target_pos"] = [float("nan")] * 3
    out = tmp_path / "live.rrd"
    rec = rr.RecordingStream("t")
    rec.save(out)
    scene = rerun_scene.Scene(rec, config()["task"])
    scene.begin(steps[0]["q"], "live")
    for r in steps:
        scene.step(r)
    scene.end(summary)
    rec.flush()
    rec.disconnect()
    _, rows, _, chunks = read_rrd(out)
    for ent in rerun_scene.TIMED_ENTITIES:
        assert rows[ent] == 3, ent
    n = {ent: [len(r[col] or []) for r in sorted(_records(chunks, ent), key=lambda r: r["step"])]
         for ent, col in (("world/obstacles", "Cylinders3D:centers"), ("world/target", "Points3D:positions"),
                          ("world/ee", "Points3D:positions"))}
    assert n == {"world/obstacles": [2, 0, 2], "world/target": [1, 1, 0], "world/ee": [1, 1, 1]}


def test_rrd_verifies_with_rerun_cli(rrd):
    if not RERUN.exists():
        pytest.skip("rerun CLI not installed beside python")
    r = subprocess.run([str(RERUN), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr


def test_default_episode_and_errors(run, tmp_path, capsys):
    path, n = replay.write_rrd(run, tmp_path / "t.rrd", split="train", progress=False)
    assert n == 4  # the last training episode, 4 steps
    assert replay.main([str(run), "--episode", "99", "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no eval episode 99" in err[0] and "0..1" in err[0]
    assert replay.main([str(tmp_path / "missing"), "-q"]) == 2
    assert "no such run directory" in capsys.readouterr().err
    other = tmp_path / "other.mcap"
    _write_foreign_mcap(other)
    assert replay.main([str(other)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not an MCAP file written by dynarm" in err[0]


def test_spawn_and_serve_flags_call_the_viewer(run, tmp_path, monkeypatch):
    # The viewer cannot run here: check the command each flag hands to the rerun executable.
    calls = []
    monkeypatch.setattr(replay, "_rerun_exe", lambda: "rerun")
    monkeypatch.setattr(replay.subprocess, "Popen", lambda cmd, **kw: calls.append(("spawn", cmd)))
    monkeypatch.setattr(replay.subprocess, "run", lambda cmd, **kw: calls.append(("serve", cmd)))
    out = tmp_path / "s.rrd"
    assert replay.main([str(run), "--out", str(out), "--spawn", "-q"]) == 0
    assert replay.main([str(run), "--out", str(out), "--serve", "--port", "9123", "-q"]) == 0
    assert calls == [("spawn", ["rerun", str(out)]),
                     ("serve", ["rerun", "--serve-web", "--web-viewer-port", "9123", str(out)])]


# ----------------------------------------------------------------------------------------
# whole MCAP files: dynarm-replay FILE.mcap and the Rerun importer


def check_two_episodes(path: Path, q_next) -> None:
    """Both eval episodes, one after the other on continuous timelines, the arm right throughout."""
    _, rows, timelines, chunks = read_rrd(path)
    n = sum(LENGTHS)
    for ent in rerun_scene.TIMED_ENTITIES:
        assert rows[ent] == n, (ent, rows[ent])
        assert {"step", "sim_time"} <= timelines[ent], ent
    for ent in rerun_scene.EPISODE_ENTITIES:  # set at each episode's start
        assert rows[ent] == 2, ent
    steps = sorted(r["step"] for c in chunks["plots/distance/d_obs"] for r in c.to_record_batch().to_pylist())
    assert steps == list(range(n))
    secs = sorted(_seconds([r["sim_time"] for c in chunks["plots/distance/d_obs"]
                            for r in c.to_record_batch().to_pylist()]))
    expect = [(k + 1) * DT for k in range(LENGTHS[0])] + [LENGTHS[0] * DT + (k + 1) * DT for k in range(LENGTHS[1])]
    assert np.allclose(secs, expect)
    check_arm(chunks, np.vstack([q_next[0], q_next[1]]))


def test_replay_of_an_mcap_file_holds_every_episode(run, q_next):
    path, n = replay.write_mcap_rrd(run / "mcap" / "eval-00000.mcap")
    assert (path, n) == (run / "replay" / "eval-00000.rrd", 2)
    check_two_episodes(path, q_next)


def test_loader_streams_every_episode_of_a_file(loader_rrd, q_next):
    reader = rr_chunk.RrdReader(loader_rrd)
    (entry,) = reader.recordings()
    assert entry.recording_id == "rid-1" and entry.application_id == "app"  # as Rerun recommends
    check_two_episodes(loader_rrd, q_next)


def _write_foreign_mcap(path: Path) -> None:
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="someone-else")
        sid = w.register_schema("foo.Bar", "jsonschema", b"{}")
        cid = w.register_channel("/eval/step", "json", sid)
        w.add_message(cid, log_time=1, publish_time=1, data=b"{}")
        w.finish()


def test_loader_declines_what_is_not_dynarm(run, tmp_path):
    other = tmp_path / "other.mcap"
    _write_foreign_mcap(other)
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    (tmp_path / "empty_dir").mkdir()
    for path in (other, text, tmp_path / "empty_dir", tmp_path / "missing.mcap", run / "config.yaml"):
        assert not rerun_loader.dynarm_files(path), path
    assert rerun_loader.dynarm_files(run) == [run / "mcap" / "eval-00000.mcap"]
    assert rerun_loader.dynarm_files(run / "mcap" / "train-00000.mcap") == [run / "mcap" / "train-00000.mcap"]
    r = subprocess.run([sys.executable, "-m", "dynarm.tools.rerun_loader", str(other), "--recording-id", "x"],
                       capture_output=True, timeout=60)
    assert r.returncode == rerun_loader.INCOMPATIBLE == 66 and r.stdout == b""  # Rerun's own importer takes over


def test_rerun_viewer_runs_the_importer_on_a_run_directory(run, tmp_path, q_next):
    """``rerun <run>`` end to end: the viewer finds ``rerun-importer-dynarm`` on PATH (here a
    wrapper: the console script is only there once the package is installed) and saves what
    came in; a foreign MCAP file still opens with Rerun's own importer."""
    if not RERUN.exists():
        pytest.skip("rerun CLI not installed beside python")
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    exe = bin_dir / "rerun-importer-dynarm"
    exe.write_text(f"#!/bin/sh\nexec {sys.executable} -m dynarm.tools.rerun_importer \"$@\"\n")
    exe.chmod(0o755)
    env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}", "OMP_NUM_THREADS": "1"}
    out = tmp_path / "viewer.rrd"
    # --save also starts a gRPC server: on a free local port, not the default one others may hold
    viewer = [str(RERUN), "--port", "auto", "--bind", "127.0.0.1"]
    r = subprocess.run([*viewer, "--save", str(out), str(run)], capture_output=True, text=True, timeout=180,
                       env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    # Rerun also opens the run's replay/*.rrd (their own recordings): take the folder's.
    (store,) = [e for e in rr_chunk.RrdReader(out).recordings() if e.application_id == run.name]
    _, rows, _, chunks = read_rrd(out, store)
    assert rows[rerun_scene.JOINT_ENTITIES[0]] == sum(LENGTHS)
    assert any(k.startswith("eval/step") for k in rows)  # Rerun's own view of the MCAP, same recording
    check_arm(chunks, np.vstack([q_next[0], q_next[1]]))
    other = tmp_path / "other.mcap"
    _write_foreign_mcap(other)
    out2 = tmp_path / "other.rrd"
    r = subprocess.run([*viewer, "--save", str(out2), str(other)], capture_output=True, text=True, timeout=120,
                       env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    _, rows, _, _ = read_rrd(out2)
    assert rows and not any(k.startswith("world") for k in rows)


# ----------------------------------------------------------------------------------------
# the modules' edges


def _tools_imports(module) -> set[str]:
    """The dynarm.tools modules a module's source imports, at its top or inside a function."""
    import ast

    out = set()
    for node in ast.walk(ast.parse(Path(module.__file__).read_text())):
        if isinstance(node, ast.ImportFrom):
            name = (node.module or "") if node.level == 0 else f"dynarm.tools.{node.module or ''}"
            out |= {name} if node.module else {f"dynarm.tools.{a.name}" for a in node.names}
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
    return {n.removeprefix("dynarm.tools.") for n in out if n.startswith("dynarm.tools.")}


def test_replay_loader_and_scene_import_one_way():
    """replay -> rerun_loader -> rerun_scene (and replay -> rerun_scene), never back, not even
    through other modules."""
    assert not _tools_imports(rerun_scene) & {"replay", "rerun_loader", "watch"}
    assert "replay" not in _tools_imports(rerun_loader)
    code = ("import sys, dynarm.tools.rerun_scene; assert not {'dynarm.tools.replay', 'dynarm.tools.rerun_loader'} "
            "& set(sys.modules); import dynarm.tools.rerun_loader; assert 'dynarm.tools.replay' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_the_importer_declines_other_files_before_the_heavy_imports(run, tmp_path):
    """``rerun <run>`` runs the importer for every file of the run: for a checkpoint, a config or
    JSON it must answer 66 without loading polars, Rerun, mcap or torch (seconds each time)."""
    from dynarm.tools import rerun_importer

    assert rerun_importer.INCOMPATIBLE == getattr(rr, "EXTERNAL_IMPORTER_INCOMPATIBLE_EXIT_CODE", 66)  # Rerun's own
    others = [tmp_path / "latest.pt", tmp_path / "results.json", run / "config.yaml", tmp_path / "fake.mcap",
              tmp_path / "empty"]
    others[0].write_bytes(b"PK\x03\x04")
    others[1].write_text("{}")
    others[3].write_bytes(b"not an mcap")
    others[4].mkdir()
    code = ("import sys; from dynarm.tools import rerun_importer as r; "
            "codes = [r.main([p, '--application-id', 'x']) for p in sys.argv[1:]]; "
            "print(codes, sorted(m for m in ('polars', 'rerun', 'mcap', 'torch') if m in sys.modules))")
    p = subprocess.run([sys.executable, "-c", code, *map(str, others)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and p.stderr == "", p.stderr
    assert p.stdout.strip() == f"{[66] * len(others)} []"
    # a run directory goes on to the loader
    assert rerun_importer.may_be_a_recording(run) and rerun_importer.may_be_a_recording(next((run / "mcap").glob("eval-*.mcap")))
