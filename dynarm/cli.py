"""The command line every dynarm entry point shares: a parser whose usage errors are one line, and
a runner that turns bad input into one ``error:`` line and exit status 2.

    @cli.entry_point(bad_input=(LoadError,))
    def main(argv: list[str] | None = None) -> int:
        args = cli.OneLineParser(prog="dynarm-x", description=...).parse_args(argv)
        ...

Exit status (:data:`OK`, :data:`FAILED`, :data:`BAD_INPUT`, :data:`INTERRUPTED`): 0 done; 2 an
input the user can fix — a usage error, a bad config (:class:`dynarm.config.ConfigError`, a broken
run directory among them), a path that does not exist, or a damaged file the caller names among
``bad_input``; 1 a :class:`Failure` (a full disk, a file-size limit) or anything else (a bug); 130
interrupted (Ctrl-C), 143 terminated (SIGTERM, which :func:`run` turns into :class:`Terminated`, a
KeyboardInterrupt, so that both end the same way). Every error is one ``error:`` line on stderr;
``--debug`` (every :class:`OneLineParser` has it) or ``DYNARM_DEBUG=1`` prints the traceback above it.
Work that must not be cut in two (writing a file) runs under :func:`signals_deferred`.
"""

from __future__ import annotations

import argparse
import functools
import errno
import os
import signal
import sys
import threading
import traceback
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

from dynarm import startup

OK = 0
FAILED = 1
BAD_INPUT = 2
INTERRUPTED = 130  # 128 + SIGINT, as a shell reports a process that Ctrl-C ended
TERMINATED = 143  # 128 + SIGTERM

DEBUG_FLAG = "--debug"
DEBUG_ENV = "DYNARM_DEBUG"


class BadInput(Exception):
    """An input the user can fix that no more specific error names (a value the options allow but
    the data do not, nothing to work on); its message is the one line printed."""


class Failure(Exception):
    """A failure that is neither bad input nor a bug (the disk is full, a file-size limit was hit):
    its message is the one line printed, with what was kept and how to go on; exit status 1."""


# The errors of a write that the machine, not dynarm, refused: reported as a Failure.
WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EFBIG, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EIO})


def write_failed(e: BaseException) -> bool:
    """Whether ``e`` is a write the machine refused (:data:`WRITE_ERRNOS`)."""
    return isinstance(e, OSError) and e.errno in WRITE_ERRNOS


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the process is (as SIGINT raises KeyboardInterrupt), so that the
    files being written are closed and the exit status is :data:`TERMINATED`."""


class Interrupted(KeyboardInterrupt):
    """Interrupted work that has closed its files: its message, the one line printed, is
    ``where`` it stopped, then what is kept and how to go on (``then``); ``status`` the exit
    status (:func:`interrupt_status`)."""

    def __init__(self, where: str, then: str, status: int):
        super().__init__(f"{where}; {then}")
        self.where, self.then, self.status = where, then, status


def interrupt_status(e: KeyboardInterrupt) -> int:
    """The exit status an interruption ends with: :data:`TERMINATED` for SIGTERM, else :data:`INTERRUPTED`."""
    if isinstance(e, Interrupted):
        return e.status
    return TERMINATED if isinstance(e, Terminated) else INTERRUPTED


def _raise_terminated(signum, frame):
    raise Terminated()


_deferring = 0  # depth of signals_deferred blocks


@contextmanager
def signals_deferred() -> Iterator[None]:
    """SIGINT and SIGTERM arriving in the block take effect when it ends, so that a file is
    written whole (the signal is raised again, to whatever handler was in place before)."""
    global _deferring
    if _deferring or threading.current_thread() is not threading.main_thread():
        yield  # (signal handlers can only be set in the main thread; an outer block defers already)
        return
    caught: list[int] = []
    previous = {s: signal.signal(s, lambda signum, frame: caught.append(signum)) for s in (signal.SIGINT, signal.SIGTERM)}
    _deferring += 1
    try:
        yield
    finally:
        _deferring -= 1
        for s, handler in previous.items():
            signal.signal(s, handler)
    for s in dict.fromkeys(caught):
        signal.raise_signal(s)


@contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """SIGTERM raises :class:`Terminated` in the block (the main thread's; elsewhere nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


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
    """What a Ctrl-C (KeyboardInterrupt) ends with unless an entry point says otherwise (SIGTERM:
    :data:`TERMINATED` instead of the :data:`INTERRUPTED` returned)."""
    print_error("interrupted")
    return INTERRUPTED


def run(main: Callable[[], int | None], argv: Sequence[str] | None = None, *,
        bad_input: tuple[type[BaseException], ...] = (), on_interrupt: Callable[[], int] = interrupted) -> int:
    """``main()``'s exit status, every failure as one ``error:`` line: :data:`BAD_INPUT` for an
    exception of :func:`bad_input_types` or ``bad_input``, :data:`FAILED` for a :class:`Failure`,
    a write the machine refused (:func:`write_failed`) or any other; for a KeyboardInterrupt (or
    SIGTERM, raised as :class:`Terminated` while ``main`` runs) an :class:`Interrupted`'s own line
    and status, else ``on_interrupt()``; a ``SystemExit`` (a usage error, ``--help``) gives its
    status. ``argv`` (``sys.argv[1:]`` when None) is only read for ``--debug``."""
    startup.resume()  # the collector, off while the command's modules were imported (dynarm/startup.py)
    debug = debug_requested(argv)
    try:
        with sigterm_interrupts():
            status = main()
    except SystemExit as e:
        if e.code is None or isinstance(e.code, int):
            return e.code or OK
        raise  # SystemExit("message"): Python prints it and exits 1, as the raiser meant
    except KeyboardInterrupt as e:
        if debug:
            traceback.print_exc()
        if isinstance(e, Interrupted):
            print_error(str(e))
            return e.status
        status = on_interrupt()
        return TERMINATED if isinstance(e, Terminated) and status == INTERRUPTED else status
    except (*bad_input_types(), *bad_input) as e:
        if debug:
            traceback.print_exc()
        print_error(describe(e))
        return BAD_INPUT
    except Exception as e:
        if isinstance(e, Failure) or write_failed(e):
            if debug:
                traceback.print_exc()
            print_error(describe(e))
            return FAILED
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
