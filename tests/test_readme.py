"""The README's Python examples run as written (from the repository root) and print what the
README says they print."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
BLOCKS = re.findall(r"```python\n(.*?)```", README, re.S)
# What the README says a block printed: "(It printed `...`.)" right after the block.
SAYS = [m.group(1) if m else None
        for m in (re.match(r"\s*\(It printed `([^`]+)`\.\)", README[README.index(f"```python\n{b}```") + len(b) + 13:])
                  for b in BLOCKS)]


def test_the_readme_has_its_examples():
    assert len(BLOCKS) >= 2


@pytest.mark.parametrize("i", range(len(BLOCKS)))
def test_readme_example_runs(i):
    p = subprocess.run([sys.executable, "-c", BLOCKS[i]], cwd=ROOT, capture_output=True, text=True, timeout=600,
                       env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert p.returncode == 0, p.stderr[-2000:]
    if "load_policy" in BLOCKS[i]:
        assert SAYS[i] is not None, "the README says what the shipped-policy example printed"
    if SAYS[i] is not None:
        assert p.stdout.strip().splitlines()[-1] == SAYS[i], p.stdout


# ------------------------------------------------------------------ the numbers the README quotes
def _tables(text: str) -> list[tuple[str, list[list[str]]]]:
    """Each Markdown table of ``text`` with the last backticked ``docs/...md`` path written
    before it (the file it quotes) and its body rows as lists of cells."""
    out, source, rows = [], None, []
    for line in text.splitlines():
        s = line.strip()
        if s.startswith("|"):
            cells = [c.strip() for c in s.strip("|").split("|")]
            if not all(set(c) <= set("-: ") for c in cells):
                rows.append(cells)
            continue
        if rows:
            out.append((source, rows[1:]))  # rows[0]: the header
            rows = []
        found = re.findall(r"`(docs/[^`]+\.md)`", s)
        if found:
            source = found[-1]
    if rows:
        out.append((source, rows[1:]))
    return out


def _is_subsequence(part: list[str], whole: list[str]) -> bool:
    it = iter(whole)
    return all(any(p == w for w in it) for p in part)


FINDINGS = README[README.index("## What we found"):README.index("## Build on it")]


def test_the_findings_quote_their_tables():
    assert len(_tables(FINDINGS)) >= 2


@pytest.mark.parametrize("k", range(len(_tables(FINDINGS))))
def test_every_number_of_a_findings_table_is_in_the_file_it_names(k):
    """Each row's cells but its label appear, in order, in one row of the named committed file."""
    source, rows = _tables(FINDINGS)[k]
    assert source is not None, "a findings table names the committed file it quotes"
    theirs = [cells for _, body in _tables((ROOT / source).read_text()) for cells in body]
    for row in rows:
        assert any(_is_subsequence(row[1:], cells) for cells in theirs), f"{row} is not in {source}"


def test_the_main_job_quotes_the_shipped_policy_as_committed():
    """The success the README quotes for the shipped policy on the main job's 20 scenes is that of
    the first 20 of its 500 committed evaluation trials (the same scenes, the same policy)."""
    import polars as pl

    m = re.search(r"The shipped policy (\S+) .* on the same (\d+) scenes: ([\d.]+) % success", README)
    assert m, "the README quotes the main job's shipped-policy line"
    run, n, pct = ROOT / m.group(1), int(m.group(2)), float(m.group(3))
    trials = pl.read_csv(run / "eval_trials.csv").sort("episode").head(n)
    assert f"{100 * trials['success'].mean():.1f}" == f"{pct:.1f}"


def test_the_main_job_command_is_a_valid_training_config():
    """The README's first command composes to a run config (Hydra's ``--cfg job``: nothing runs)."""
    cmd = re.search(r"&& (python -m dynarm\.train [^\n`]+)", README).group(1).split()
    p = subprocess.run([sys.executable, *cmd[1:], "--cfg", "job"], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert "episodes: 150" in p.stdout
