"""``rerun-importer-dynarm``'s front door: it declines a path that cannot be a dynarm recording at
once and silently, before :mod:`dynarm.tools.rerun_loader` pays for its imports (polars, Rerun,
torch: seconds), so that ``rerun <run>`` does not wait on it for every other file of the run.

Rerun runs the importer for each file of a folder it opens (``.pt``, ``.json``, ``.yaml``...)
and for the folder itself; only an ``.mcap`` file, or a folder with ``eval-*.mcap`` files (or an
``mcap/`` folder holding them), goes on to the loader, which then checks the files' contents.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dynarm import startup

from .rerun_files import INCOMPATIBLE, may_be_a_recording


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    ap = argparse.ArgumentParser(prog="rerun-importer-dynarm", add_help=False)
    ap.add_argument("path", type=Path, nargs="?")
    args, _ = ap.parse_known_args(argv)
    if args.path is None or not may_be_a_recording(args.path):
        return INCOMPATIBLE
    from dynarm.tools import rerun_loader

    return rerun_loader.main(argv)


if __name__ == "__main__":
    startup.resume()  # not run by dynarm.cli.run: turn the collector back on here (dynarm/startup.py)
    sys.exit(main())
