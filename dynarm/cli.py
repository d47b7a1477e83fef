"""The command line every dynarm entry point shares: a parser whose usage errors are one line, and
a runner that turns bad input into one ``error:`` line and exit status 2.

    @cli.entry_point(bad_input=(LoadError,))
    def main(argv: list[str] | None = None) -> int:
        args = cli.OneLineParser(prog="dynarm-x", description=...).parse_args(argv)
        ...

Exit status (:data:`OK`, :data:`FAILED`, :data:`BAD_INPUT`, :data:`INTERRUPTED`): 0 done; 2 an
input the user can fix — a usage error, a bad config (:class:`dynarm.config.ConfigError`, a broken
run directory among them), a path that does not exist, or a damaged file the caller names among
``bad_input``; 1 anything else (a bug); 130 interrupted (Ctrl-C). Every error is one ``error:`` line
on stderr; ``--debug`` (every :class:`OneLineParser` has it) or ``DYNARM_DEBUG=1`` prints the
traceback above it.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
import traceback
from collections.abc import Callable, Sequence

OK = 0
FAILED = 1
BAD_INPUT = 2
INTERRUPTED = 130  # 128 + SIGINT, as a shell reports a process that Ctrl-C ended

DEBUG_FLAG = "--debug"
DEBUG_ENV = "DYNARM_DEBUG"


class BadInput(Exception):
    """An input the user can fix that no more specific error names (a value the options allow but
    the data do not, nothing to work on); its message is the one line printed."""


def print_error(message: str) -> None:
    """``error: <message>`` on stderr, on one line."""
    print(f"error: {' '.join(str(message).split())}", file=sys.stderr)


def debug_requested(argv: Sequence[str] | None = None) -> bool:
    """Whether tracebacks are wanted: ``--debug`` among the arguments (``sys.argv`` when None) or
    ``DYNARM_DEBUG`` set to anything but empty or 0. Read from the raw arguments, so that it also
    holds for an error raised before or while they are parsed."""
    args = sys.argv[1:] if argv is None else argv
    return os.environ.get(DEBUG_ENV, "") not in ("", "0") or DEBUG_FLAG in args


class OneLineParser(argparse.ArgumentParser):
    """``argparse.ArgumentParser`` whose usage errors are one ``error:`` line and exit status 2,
    with a ``--debug`` switch (subcommands' parsers are of this class too)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.add_argument(DEBUG_FLAG, action="store_true", help="on an error, show its traceback")

    def error(self, message: str):
        print_error(f"{message} (see --help)")
        raise SystemExit(BAD_INPUT)


def bad_input_types() -> tuple[type[BaseException], ...]:
    """What every entry point reports as bad input: :class:`BadInput`, a bad config (RunDirError
    is one) and a path that does not exist (a run directory named wrong)."""
    from dynarm.config import ConfigError  # (here: the parser alone needs nothing of dynarm)

    return (BadInput, ConfigError, FileNotFoundError, NotADirectoryError)


def describe(e: BaseException) -> str:
    """One line for an exception: an OS error as ``<path>: <reason>``, anything else its message."""
    if isinstance(e, OSError) and e.filename is not None and e.strerror:
        return f"{e.filename}: {e.strerror}"
    return " ".join(str(e).split()) or type(e).__name__


def interrupted() -> int:
    """What a Ctrl-C (KeyboardInterrupt) ends with unless an entry point says otherwise."""
    print_error("interrupted")
    return INTERRUPTED


def run(main: Callable[[], int | None], argv: Sequence[str] | None = None, *,
        bad_input: tuple[type[BaseException], ...] = (), on_interrupt: Callable[[], int] = interrupted) -> int:
    """``main()``'s exit status, every failure as one ``error:`` line: :data:`BAD_INPUT` for an
    exception of :func:`bad_input_types` or ``bad_input``, :data:`FAILED` for any other,
    ``on_interrupt()`` for a KeyboardInterrupt; a ``SystemExit`` (a usage error, ``--help``) gives
    its status. ``argv`` (``sys.argv[1:]`` when None) is only read for ``--debug``."""
    debug = debug_requested(argv)
    try:
        status = main()
    except SystemExit as e:
        if e.code is None or isinstance(e.code, int):
            return e.code or OK
        raise  # SystemExit("message"): Python prints it and exits 1, as the raiser meant
    except KeyboardInterrupt:
        if debug:
            traceback.print_exc()
        return on_interrupt()
    except (*bad_input_types(), *bad_input) as e:
        if debug:
            traceback.print_exc()
        print_error(describe(e))
        return BAD_INPUT
    except Exception as e:
        if debug:
            traceback.print_exc()
            print_error(f"{type(e).__name__}: {describe(e)}")
        else:
            print_error(f"{type(e).__name__}: {describe(e)} ({DEBUG_FLAG} shows where)")
        return FAILED
    return OK if status is None else int(status)


def entry_point(*, bad_input: tuple[type[BaseException], ...] = (),
                on_interrupt: Callable[[], int] = interrupted) -> Callable:
    """A decorator making ``main(argv=None)`` an entry point: called, it :func:`run`\ s the body
    with these ``bad_input`` and ``on_interrupt`` and returns the exit status."""

    def decorate(body: Callable[[Sequence[str] | None], int | None]) -> Callable[[Sequence[str] | None], int]:
        @functools.wraps(body)
        def main(argv: Sequence[str] | None = None) -> int:
            return run(lambda: body(argv), argv, bad_input=bad_input, on_interrupt=on_interrupt)

        return main

    return decorate
