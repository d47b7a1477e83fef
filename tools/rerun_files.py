"""Which paths can hold dynarm recordings, judged from names and 8 bytes only (no heavy imports):
what Rerun's importer front door and the loader behind it share."""

from __future__ import annotations

from pathlib import Path

INCOMPATIBLE = 66  # rerun.EXTERNAL_IMPORTER_INCOMPATIBLE_EXIT_CODE (a test checks they agree)
MAGIC = b"\x89MCAP0\r\n"


def eval_folder(run: Path) -> Path:
    """Where a run directory (or its ``mcap/`` folder) keeps its ``eval-*.mcap`` files."""
    return run / "mcap" if (run / "mcap").is_dir() else run


def may_be_a_recording(path: Path) -> bool:
    """Whether ``path`` could hold dynarm episodes, judged from names and 8 bytes only."""
    if path.is_file():
        if path.suffix != ".mcap":
            return False
        try:
            with open(path, "rb") as f:
                return f.read(len(MAGIC)) == MAGIC
        except OSError:
            return False
    if path.is_dir():
        return any(eval_folder(path).glob("eval-*.mcap"))
    return False
