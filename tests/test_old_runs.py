"""Runs recorded before the typed schema (config version 0) still load, evaluate to the numbers
they were committed with, and resume their training."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import polars as pl
import pytest
import torch

from dynarm import rundir
from dynarm.config import CONFIG_VERSION, migrate

ROOT = Path(__file__).resolve().parents[1]
EXPORT = ROOT / "results" / "runs" / "matrix" / "DynArmEnv2-varied-sac-improved-s0-d3b3b40f"
# A short DynArmEnv1 run made with the code of 213f26d (before the schema and the guide option),
# interrupted after its checkpoint at episode 8 of 12 (133 updates by the end).
OLD = Path(__file__).resolve().parent / "data" / "run-before-schema"
OLD_RUN = "DynArmEnv1-sac-improved-s0-1eadeb76"
OLD_ARGS = ["task=DynArmEnv1", "episodes=12", "train.learning_starts=40", "algo.batch_size=32",
            "train.checkpoint_every=4", "eval.at_end=false", "progress=false", "compile=false"]


def test_an_old_export_evaluates_to_its_committed_numbers(tmp_path):
    from dynarm.evaluate import evaluate_run

    run = tmp_path / EXPORT.name
    shutil.copytree(EXPORT, run, ignore=shutil.ignore_patterns("suite", "eval"))
    assert "config_version" not in rundir.read_config(run, filled=False)
    results = evaluate_run(run, trials=5, progress=False)
    committed = pl.read_csv(EXPORT / "eval_trials.csv").sort("episode").head(5)
    assert results["trials"] == 5
    assert results["success_pct"] == 100.0 * committed["success"].mean()
    assert results["avg_steps"] == committed["length"].mean()
    # the CSV keeps each return as the float32 the recorder summed; results.json sums them in float64
    assert results["avg_reward"] == pytest.approx(committed["return"].mean(), rel=1e-6)


def test_an_old_run_config_migrates_to_the_current_version():
    c = rundir.read_config(OLD / OLD_RUN)
    assert c["config_version"] == CONFIG_VERSION and c["task"]["guide"] == "ik"
    assert migrate(c) == c


def test_an_old_run_resumes_and_ends_where_the_old_code_ended(tmp_path):
    shutil.copytree(OLD, tmp_path / "runs")
    out = tmp_path / "runs"
    proc = subprocess.run([sys.executable, "-m", "dynarm.train", *OLD_ARGS, f"out_dir={out}", "resume=true"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "trained 12 episodes" in proc.stdout
    state = torch.load(out / OLD_RUN / "checkpoints" / "final_agent.pt", weights_only=False)
    want = json.loads((OLD / "final_agent_213f26d.json").read_text())["tensors"]

    def flat(d, p=""):
        for k, v in (d.items() if isinstance(d, dict) else enumerate(d)):
            if isinstance(v, (dict, list, tuple)):
                yield from flat(v, f"{p}{k}.")
            elif torch.is_tensor(v) and v.is_floating_point():
                yield f"{p}{k}", v

    got = {k: [float(v.double().sum()), float(v.double().abs().sum())] for k, v in flat(state)}
    assert got.keys() == want.keys()
    for k in want:  # the old code's own result, to float rounding of the update (RESUME_REL)
        assert got[k] == pytest.approx(want[k], rel=RESUME_REL, abs=2e-5), k


# How far the resumed training may drift from the old code's: the old code took its gradients by
# a hand-written backward, today's by autograd, which rounds differently. Measured over the 8
# updates after the resume: at most 4.6e-6 relative (Adam's first moment), 3.8e-6 absolute.
# (Before autograd, with the same gradient code, the resumed run was bit for bit the old one.)
RESUME_REL = 2e-5
