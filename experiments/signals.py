"""SIGTERM (and SIGHUP) as an exception, so that an interrupted run cleans up after itself.

Python's default for SIGTERM is to die at once, skipping every ``finally``: a temporary file
being written would stay behind.  Inside :func:`terminate_cleanly` the signal raises
:class:`Terminated` instead, which unwinds the stack like Ctrl-C does; the CLI reports it as
one line and exits with 128 + the signal number, the shell convention.
"""

from __future__ import annotations

import contextlib
import signal
import threading


class Terminated(BaseException):
    """The process was asked to stop (SIGTERM/SIGHUP); not an error of the run itself."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def _raise(signum, _frame):
    raise Terminated(signum)


@contextlib.contextmanager
def terminate_cleanly():
    """Turn SIGTERM and SIGHUP into :class:`Terminated` for the duration (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    sigs = [s for s in (signal.SIGTERM, getattr(signal, "SIGHUP", None)) if s is not None]
    old = {s: signal.signal(s, _raise) for s in sigs}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
