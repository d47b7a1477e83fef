"""tools.replay: the .rrd written for a synthetic run, read back with rerun's own reader."""

from __future__ import annotations

import subprocess
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from synthetic import EpisodeSpec, write_run

from dynarm.tools import replay

rr_chunk = pytest.importorskip("rerun.chunk")
torch.set_num_threads(1)

DT = 0.05


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    specs = [EpisodeSpec(length=6, ret=5.0, success=True, scenario=0, jerk=0.2),
             EpisodeSpec(length=7, ret=-3.0, collision=True, scenario=1, jerk=0.2)]
    return write_run(tmp_path_factory.mktemp("replay"), train_episodes=5, train_length=4, eval_specs=specs)


@pytest.fixture(scope="module")
def rrd(run) -> Path:
    path, n = replay.write_rrd(run, episode=1, split="eval", progress=False)
    assert n == 7
    return path


def _read(path: Path):
    """entity -> (rows, timelines, chunks) of the first recording in the file."""
    reader = rr_chunk.RrdReader(path)
    rows: dict[str, int] = defaultdict(int)
    timelines: dict[str, set] = defaultdict(set)
    chunks = defaultdict(list)
    for c in reader.stream().to_chunks():
        key = c.entity_path.lstrip("/") + (" (static)" if c.is_static else "")
        rows[key] += c.num_rows
        timelines[key] |= set(c.timeline_names)
        chunks[key].append(c)
    return reader, rows, timelines, chunks


def test_rrd_default_path_and_blueprint(run, rrd):
    assert rrd == run / "replay" / "eval-episode1.rrd"
    reader = rr_chunk.RrdReader(rrd)
    assert len(reader.recordings()) == 1
    assert len(reader.blueprints()) == 1  # the 3-D view beside the plots


def test_rrd_entities_and_time_points(rrd):
    _, rows, timelines, _ = _read(rrd)
    # every per-step entity: one row per logged step (7) on both timelines
    for ent in ("world/arm/links", "world/arm/joints", "world/obstacles", "world/obstacle_paths", "world/target",
                "world/ee", "world/ee_path",
                *[f"plots/reward/{n}" for n in ("R_target", "R_avoid", "R_done", "R_energy", "R_t", "reward")],
                "plots/weights/beta", "plots/weights/rate", "plots/distance/d_tar", "plots/distance/d_obs"):
        assert rows[ent] == 7, (ent, rows[ent])
        assert {"step", "sim_time"} <= timelines[ent], ent
    for ent in ("world/table", "world/arm/start", "episode"):
        assert rows[f"{ent} (static)"] == 1, ent


def test_rrd_time_values_and_scalars(rrd):
    _, _, _, chunks = _read(rrd)
    rb = chunks["plots/distance/d_obs"][0].to_record_batch()
    assert rb.column("step").to_pylist() == list(range(7))
    # sim_time = (k + 1) · dt after step k, stored as a duration
    secs = [t.total_seconds() if hasattr(t, "total_seconds") else t / 1e9 for t in rb.column("sim_time").to_pylist()]
    assert np.allclose(secs, [(k + 1) * DT for k in range(7)])
    # the synthetic d_obs is 0.3 + 0.01 k; R_done is -15 at the last (collision) step only
    vals = np.concatenate([np.asarray(v, float).ravel() for v in rb.column("Scalars:scalars").to_pylist()])
    assert np.allclose(vals, 0.3 + 0.01 * np.arange(7))
    rb = chunks["plots/reward/R_done"][0].to_record_batch()
    vals = np.concatenate([np.asarray(v, float).ravel() for v in rb.column("Scalars:scalars").to_pylist()])
    assert np.allclose(vals, [0, 0, 0, 0, 0, 0, -15.0])


def test_rrd_arm_capsules_have_the_link_lengths(rrd):
    _, _, _, chunks = _read(rrd)
    rb = chunks["world/arm/links"][0].to_record_batch()
    lengths = np.asarray(rb.column("Capsules3D:lengths").to_pylist()[0], float)
    # the DH table's non-zero legs: d2 = 0.1265, a2 = 0.726, d3 = 0.096, d4 = 0.6305,
    # d5 = 0.091, and the torch d6 = 0.122 shortened by its 0.02 m radius to 0.102
    assert np.allclose(sorted(lengths), sorted([0.1265, 0.726, 0.096, 0.6305, 0.091, 0.102]), atol=1e-6)
    ob = chunks["world/obstacles"][0].to_record_batch()
    assert np.allclose(ob.column("Cylinders3D:radii").to_pylist()[0], [0.075, 0.075])


def test_rrd_verifies_with_rerun_cli(rrd):
    exe = Path(sys.executable).with_name("rerun")
    if not exe.exists():
        pytest.skip("rerun CLI not installed beside python")
    r = subprocess.run([str(exe), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr


def test_quaternion_turns_z_onto_direction():
    d = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 0.0, -2.0], [1.0, 1.0, 1.0]])
    q = replay.z_to(d)
    x, y, z, w = q.T
    # third column of the rotation matrix of (x, y, z, w) = R @ e_z
    rz = np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=-1)
    assert np.allclose(rz, d / np.linalg.norm(d, axis=1, keepdims=True))


def test_default_episode_and_errors(run, tmp_path, capsys):
    path, n = replay.write_rrd(run, tmp_path / "t.rrd", split="train", progress=False)
    assert n == 4  # the last training episode, 4 steps
    assert replay.main([str(run), "--episode", "99", "-q"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no eval episode 99" in err[0] and "0..1" in err[0]
    assert replay.main([str(tmp_path / "missing"), "-q"]) == 1
    assert "no such run directory" in capsys.readouterr().err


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
