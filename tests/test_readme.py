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
