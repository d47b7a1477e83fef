"""Keeps Python's cyclic garbage collector out of a command's start-up.

Importing torch and ManiSkill makes some 350,000 objects that live as long as the process, and a full
collection walks all of them: a short ``python -m dynarm.train`` ran seven before its first env step (five as
the imports grew the heap, one in ManiSkill's first scene build, which calls ``gc.collect()``) and two after
(``env.close()`` collects too, and the interpreter at exit), about 1.3 s beside two training processes. So in a
``python -m dynarm.<command>`` process only:

- importing the package turns the collector off (:func:`defer`, from ``dynarm/__init__.py``);
- :func:`dynarm.cli.run`, which runs every command, freezes what the module imports made (``gc.freeze``:
  later collections skip it) and turns it back on (:func:`resume`);
- :func:`dynarm.task.make_env` loads ManiSkill inside :func:`imports`: no collection while it loads, what it
  loaded frozen after, once per process.

Frozen objects are still freed when their last reference goes; only cycles among them would wait for the
process to end, and module-level objects form none that end. Any other process (a notebook, pytest, another
package's ``-m``) is left as it is.
"""

from __future__ import annotations

import gc
import sys
from collections.abc import Iterator
from contextlib import contextmanager

_command = False  # this process is `python -m dynarm.<command>`
_deferred = False  # defer() turned the collector off and resume() has not turned it on yet
_loaded = False  # imports() has run


def is_dynarm_command(orig_argv: list[str], argv: list[str]) -> bool:
    """Whether Python is starting ``python [options] -m dynarm.<module>``: while it looks the module up (and
    imports its package), ``sys.argv[0]`` is ``"-m"``; ``sys.orig_argv`` names the module after the first ``-m``."""
    if argv[:1] != ["-m"] or "-m" not in orig_argv[1:]:
        return False
    rest = orig_argv[orig_argv.index("-m", 1) + 1:]
    return bool(rest) and rest[0].startswith("dynarm.")


def defer() -> None:
    """Turn the collector off if this process is a dynarm command starting (else nothing)."""
    global _command, _deferred
    _command = is_dynarm_command(getattr(sys, "orig_argv", []), sys.argv)
    if _command and gc.isenabled():
        gc.disable()
        _deferred = True


def resume() -> None:
    """Freeze everything alive and turn the collector back on, if :func:`defer` turned it off."""
    global _deferred
    if _deferred:
        gc.freeze()
        gc.enable()
        _deferred = False


@contextmanager
def imports() -> Iterator[None]:
    """In a dynarm command, the first time: no collection inside, and what was imported frozen after."""
    global _loaded
    if not _command or _loaded or not gc.isenabled():
        yield
        return
    _loaded = True
    gc.disable()
    try:
        yield
    finally:
        gc.freeze()
        gc.enable()
