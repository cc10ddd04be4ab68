"""Ctrl-C and SIGTERM for the command line, from the first line of aobake.cli to the exit.

While modules load, a signal is only recorded (`defer`) and raised once they have (`raise_pending`):
an exception raised inside an import either prints a traceback or is swallowed, since trimesh's
optional imports catch BaseException (a Ctrl-C 1.0-1.5 s after start was lost and the bake ran
to its end). During a command, SIGINT raises KeyboardInterrupt and SIGTERM Terminated, so that
the same clean-up runs; modules known to swallow them are loaded first, deferred (`preload`).
Only the standard library here: this module loads before everything else.
"""

from __future__ import annotations

import importlib
import signal
import threading

PENDING: list[int] = []  # signals received while deferred, oldest first


class Terminated(KeyboardInterrupt):
    """SIGTERM (what `timeout`, batch systems and process managers send), raised like Ctrl-C so
    that the same clean-up runs: temporaries removed, queued work cancelled."""


def _record(signum, frame) -> None:
    PENDING.append(signum)


def _raise(signum, frame) -> None:
    raise Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()


def install(handler) -> dict | None:
    """`handler` for SIGINT and SIGTERM in the main thread (elsewhere signals cannot be set); a
    SIGINT ignored by the parent (a background job, nohup) stays ignored. Returns the handlers
    it replaced (None off the main thread), for `restore`."""
    if threading.current_thread() is not threading.main_thread():
        return None
    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        if sig == signal.SIGINT and signal.getsignal(sig) is signal.SIG_IGN:
            continue
        previous[sig] = signal.signal(sig, handler)
    return previous


def restore(previous: dict | None) -> None:
    for sig, handler in (previous or {}).items():
        signal.signal(sig, handler if handler is not None else signal.SIG_DFL)


def defer() -> dict | None:
    """Record SIGINT and SIGTERM instead of acting on them (while modules load)."""
    return install(_record)


def honour() -> dict | None:
    """SIGINT raises KeyboardInterrupt, SIGTERM Terminated (during a command)."""
    return install(_raise)


def raise_pending() -> None:
    """Raise the first signal recorded while deferred, if any (and forget them all)."""
    if PENDING:
        first = PENDING[0]
        PENDING.clear()
        _raise(first, None)


def preload(modules) -> None:
    """Import `modules` (those that swallow a KeyboardInterrupt raised in their import) with the
    signals deferred, then raise one that came meanwhile. A module that is missing is skipped:
    the code that needs it reports that."""
    previous = defer()
    try:
        for name in modules:
            try:
                importlib.import_module(name)
            except ImportError:
                pass
    finally:
        restore(previous)
    raise_pending()
