"""tools.watch: a shipped policy rolled out live, its recording read back (slow part: one
ManiSkill env, two short trials of the crossing set)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from fixtures import FIXTURE_RUNS
from test_replay import link_poses, read_rrd

from dynarm.tools import rerun_scene, watch

rr = pytest.importorskip("rerun")
torch.set_num_threads(1)

RUN = FIXTURE_RUNS / "DynArmEnv1-sac-improved-s0"
needs_run = pytest.mark.skipif(not (RUN / "policy.pt").is_file(), reason=f"{RUN} not present")


@pytest.fixture(scope="module")
def watched(tmp_path_factory) -> tuple[Path, list[dict]]:
    pytest.importorskip("mani_skill")
    if not (RUN / "policy.pt").is_file():
        pytest.skip(f"{RUN} not present")
    out = tmp_path_factory.mktemp("watch") / "w.rrd"
    rec = rr.RecordingStream(watch.APP_ID)
    rec.save(out, default_blueprint=rerun_scene.blueprint())
    summaries = watch.watch(RUN, rec, set_name="crossing", trials=2, progress=False)
    rec.flush()
    rec.disconnect()
    return out, summaries


@needs_run
def test_watch_records_every_step_of_every_trial(watched):
    path, summaries = watched
    assert [s["episode"] for s in summaries] == [0, 1]
    n = sum(s["length"] for s in summaries)
    _, rows, timelines, chunks = read_rrd(path)
    for ent in rerun_scene.TIMED_ENTITIES:  # the replay's entities, one row per step
        assert rows[ent] == n, (ent, rows[ent], n)
        assert {"step", "sim_time"} <= timelines[ent], ent
    steps = sorted(r["step"] for c in chunks[rerun_scene.JOINT_ENTITIES[0]] for r in c.to_record_batch().to_pylist())
    assert steps == list(range(n))  # trials one after another
    assert rows["episode"] == 4  # each trial: "running" at its start, its summary at its end
    assert rows["world/arm/start"] == 2


@needs_run
def test_watch_arm_matches_the_simulated_end_effector(watched):
    # The torch tip of the URDF posed by the logged joints is where the simulator put the end effector.
    path, _ = watched
    _, _, _, chunks = read_rrd(path)
    tip = link_poses(chunks)["tcp"][:, :3, 3]
    ee = np.array([r["Points3D:positions"][0] for c in chunks["world/ee"] for r in
                   sorted(c.to_record_batch().to_pylist(), key=lambda r: r["step"])])
    assert np.allclose(tip, ee, atol=1e-4)


def test_bad_input_is_one_line_and_status_2(tmp_path, capsys):
    assert watch.main([str(tmp_path / "missing"), "--save", str(tmp_path / "x.rrd")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "missing" in err[0]
    assert not (tmp_path / "x.rrd").exists()
    assert watch.main([str(tmp_path)]) == 2  # no output chosen: a usage error
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


@needs_run
def test_unknown_set_is_status_2_before_any_env(tmp_path, capsys, monkeypatch):
    import dynarm.task

    monkeypatch.setattr(dynarm.task, "make_env", lambda *a, **k: pytest.fail("env built for a bad set"))
    assert watch.main([str(RUN), "--set", "nope", "--save", str(tmp_path / "x.rrd")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown scenario set 'nope'" in err[0]
    assert not list(tmp_path.iterdir())  # no half-written recording left behind
