"""The lines a training run ends with: its files, the next commands and, for a short run, a shipped
policy evaluated on the same scenes, which must reproduce its committed per-trial results."""

from __future__ import annotations

import io
import re
from pathlib import Path

import polars as pl

from dynarm import next_steps, rundir

SHIPPED = next_steps.MATRIX / "DynArmEnv2-varied-sac-improved-s0"


def _config(**over) -> dict:
    c = rundir.load_config(SHIPPED)
    c["task"] = {**c["task"], "observation": "paper"}
    return {**c, "run_dir": "/tmp/some-run", **over}


def test_a_short_run_is_told_so_and_shown_the_shipped_policy_on_its_scenes():
    out = io.StringIO()
    next_steps.report(_config(episodes=150), dict(episodes=150, env_steps=5000, updates=4000),
                      dict(trials=3, success_pct=0.0), out=out)
    text = out.getvalue()
    assert "150 episodes are far too few" in text and "10,000" in text
    m = re.search(r"on the same 3 scenes: ([\d.]+) % success \(this run: 0.0 %\)", text)
    assert m, text
    committed = pl.read_csv(SHIPPED / "eval_trials.csv").sort("episode").head(3)
    assert float(m.group(1)) == round(100 * committed["success"].mean(), 1)
    for line in ("/tmp/some-run/", "python -m dynarm.evaluate /tmp/some-run --suite", "resume=true",
                 "# the full run, 10,000 episodes"):
        assert line in text


def test_a_short_run_that_learned_is_not_told_it_cannot():
    out = io.StringIO()
    next_steps.report(_config(episodes=3000), dict(episodes=3000, env_steps=1, updates=1),
                      dict(trials=3, success_pct=100.0), out=out)
    text = out.getvalue()
    assert "far too few" not in text and "3000 episodes are fewer than the paper's budget: the paper trains 10,000" in text


def test_a_full_run_is_not_told_it_is_short():
    out = io.StringIO()
    next_steps.report(_config(episodes=10000), dict(episodes=10000, env_steps=1, updates=1),
                      dict(trials=500, success_pct=90.0), out=out)
    text = out.getvalue()
    assert "too few" not in text and "shipped" not in text and "the full run" not in text
    assert "python -m dynarm.evaluate" in text  # the next steps are still there


def test_no_shipped_policy_for_an_observation_the_matrix_lacks_a_seed_zero_of():
    c = _config(episodes=10)
    c["task"] = {**c["task"], "observation": "extended"}
    assert next_steps.shipped_run(c) is None
    assert next_steps.shipped_run(_config(episodes=10)) == SHIPPED
    assert Path(SHIPPED, "policy.pt").is_file()
