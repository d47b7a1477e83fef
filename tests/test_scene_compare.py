"""tools.scene_compare: the scene-by-scene listing against the potential field (committed suite results), the
declared pick, and one scene re-run with both controllers, checked against the suite's record (slow part: two
ManiSkill envs, one crossing scene each)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_replay import read_rrd

from dynarm import cli
from dynarm.config import ConfigError
from dynarm.evaluate import BASELINES_DIR, load_baselines
from dynarm.head_to_head import compare_trials, split_scenes
from dynarm.tools import rerun_scene, scene_compare

torch.set_num_threads(1)

ROOT = Path(__file__).resolve().parents[1]
RUN = ROOT / "results/runs/matrix/DynArmEnv2-varied-sac-improved-s0-d3b3b40f"
BASELINES = ROOT / BASELINES_DIR
needs_run = pytest.mark.skipif(not (RUN / "policy.pt").is_file(), reason=f"{RUN} not present")


def test_split_scenes_by_outcome_letters():
    assert split_scenes("sctsct", "cssstc") == ([3], [0], [1, 2])  # 4, 5: neither
    with pytest.raises(ValueError, match="not the same scenes"):
        split_scenes("ss", "sss")


def _result(policy: str, field: str) -> tuple[dict, dict]:
    return ({"run": "r", "set": {"name": "x"}, "per_trial": {"outcome": policy}},
            {"controllers": {"potential_field": {"per_trial": {"outcome": field}}}})


def test_compare_set_counts_indices_failures_and_margin():
    c = scene_compare.compare_set(*_result("ssctts", "ctssss"))
    assert c["only_policy"] == [0, 1] and c["only_field"] == [2, 3, 4]
    assert c["field_failed"] == {"collision": 1, "timeout": 1}
    assert c["policy_failed"] == {"collision": 1, "timeout": 2}
    assert c["policy_pct"] == pytest.approx(100 * 3 / 6) and c["field_pct"] == pytest.approx(100 * 4 / 6)
    assert c["margin_points"] == pytest.approx(-100 / 6)


def test_pick_is_the_first_scene_the_field_fails_by_collision():
    assert scene_compare.pick_scene(*_result("ctsss", "sstcs")) == 3  # 2: the field stalled, not collided
    with pytest.raises(ConfigError, match="no scene"):
        scene_compare.pick_scene(*_result("sst", "tst"))


@needs_run
def test_listing_of_the_committed_run_matches_its_suite_summary():
    compared, notes = scene_compare.compare_runs([RUN], load_baselines(BASELINES))
    sets = compared[RUN.name]
    assert notes == [] and set(sets) == {"paper", "crossing", "fast", "scattered", "wide"}
    # the counts of <run>/suite/summary.md's table (dynarm.head_to_head), now with their indices
    assert (len(sets["crossing"]["only_policy"]), len(sets["crossing"]["only_field"])) == (117, 25)
    assert sets["crossing"]["field_failed"] == {"collision": 117, "timeout": 0}
    assert sets["crossing"]["policy_failed"] == {"collision": 17, "timeout": 8}
    assert sets["crossing"]["margin_points"] == pytest.approx(93.2 - 74.8)
    base = load_baselines(BASELINES)
    for name, c in sets.items():
        r = json.loads((RUN / "suite" / f"{name}.json").read_text())
        h = compare_trials(r["per_trial"], base[name]["controllers"]["potential_field"]["per_trial"])
        assert (len(c["only_policy"]), len(c["only_field"])) == (h["only_policy"], h["only_baseline"]), name
    md = scene_compare.listing_markdown(compared, notes)
    assert "| 117 | 117 collisions | 25 | 17 collisions, 8 timeouts |" in md
    assert "- crossing, only the policy: 0, " in md


def test_check_reproduced_refuses_a_scene_that_differs():
    recorded = {"outcome": "sc", "steps": [41, 11], "return": [5.617, -2.0], "path_length": [2.009, 0.3],
                "clearance": [0.046, 0.0]}
    same = {"outcome": "s", "steps": [41], "return": [5.6175], "path_length": [2.009], "clearance": [0.046]}
    scene_compare.check_reproduced(recorded, same, 0, "policy")
    for key, v in (("outcome", "c"), ("steps", [40]), ("path_length", [2.02])):
        with pytest.raises(cli.Failure, match=f"gives {key}"):
            scene_compare.check_reproduced(recorded, {**same, key: v}, 0, "policy")


@pytest.fixture(scope="module")
def shown(tmp_path_factory):
    pytest.importorskip("mani_skill")
    if not (RUN / "policy.pt").is_file():
        pytest.skip(f"{RUN} not present")
    out = tmp_path_factory.mktemp("scenes")
    assert scene_compare.main([str(RUN), "--set", "crossing", "--out", str(out)]) == 0
    return out


@needs_run
def test_the_declared_scene_is_rerun_as_the_suite_recorded_it(shown):
    # scene 0 of crossing: the first the policy solves (41 steps) and the field fails by collision (11 steps)
    assert sorted(p.name for p in shown.iterdir()) == ["crossing-scene0.png", "crossing-scene0.rrd", "scenes.md"]
    assert (shown / "crossing-scene0.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "| 117 | 117 collisions |" in (shown / "scenes.md").read_text()
    _, rows, _, chunks = read_rrd(shown / "crossing-scene0.rrd")
    assert rows["world/ee"] == 41 + 11  # the policy's episode, then the field's
    assert rows["world/arm/start"] == 2
    texts = [r["TextDocument:text"][0] for c in chunks["episode"] for r in c.to_record_batch().to_pylist()]
    assert any(t.startswith("# crossing scene 0, policy: success, 41 steps") and "**success**" in t for t in texts)
    assert any(t.startswith("# crossing scene 0, potential field: collision, 11 steps") and "**collision**" in t
               for t in texts)
    assert set(rerun_scene.TIMED_ENTITIES) <= set(rows)


@needs_run
def test_out_with_files_is_refused_without_force(shown, capsys):
    before = {p.name: p.read_bytes() for p in shown.iterdir()}
    assert scene_compare.main([str(RUN), "--out", str(shown)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "--force" in err[0]
    assert {p.name: p.read_bytes() for p in shown.iterdir()} == before


def test_bad_input_is_one_line_and_status_2(tmp_path, capsys):
    for argv, words in (([str(tmp_path / "missing")], "no such run directory"),
                        ([str(tmp_path)], "no suite results"),
                        ([str(tmp_path), "--set", "nope"], "unknown scenario set 'nope'"),
                        ([str(tmp_path), "--baselines-dir", str(tmp_path / "none")], "no such baselines directory")):
        assert scene_compare.main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error:") and words in err[0], (argv, err)
    assert not list(tmp_path.iterdir())


@needs_run
def test_a_scene_that_does_not_reproduce_writes_nothing(tmp_path, capsys, monkeypatch):
    def differs(run_dir, set_name, k):  # the field's re-run one step longer than the suite recorded
        trial = lambda outcome, steps, ret, path, clear: {"outcome": outcome, "steps": [steps], "return": [ret],  # noqa: E731
                                                          "path_length": [path], "clearance": [clear]}
        return {"policy": ([], {}, trial("s", 41, 5.617, 2.009, 0.046)),
                "potential_field": ([], {}, trial("c", 12, -25.432, 0.314, 0.0))}

    monkeypatch.setattr(scene_compare, "rerun_scene", differs)
    out = tmp_path / "out"
    assert scene_compare.main([str(RUN), "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "potential field gives steps 12, the suite recorded 11" in err[0]
    assert not out.exists()
