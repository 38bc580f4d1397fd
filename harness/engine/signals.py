"""SIGTERM handled like Ctrl-C: what a batch scheduler, ``timeout`` or a container stop sends.

Python ends a process on SIGTERM at once: no ``finally`` runs, so temporary folders stay behind
and nothing says the results are partial. :func:`terminate_as_exception` (for a command's whole
run) turns SIGTERM into :class:`Terminated`, a ``KeyboardInterrupt``, so that every clean-up that
Ctrl-C gets runs for it too; inside a co-simulation step loop,
:func:`harness.engine.master.interruptible` takes over and stops the run after the current step
(the FMUs are never interrupted inside a call). Knows nothing about arms.
"""
from __future__ import annotations

import contextlib
import signal
import threading


class Terminated(KeyboardInterrupt):
    """The process got SIGTERM (exit code 143 = 128 + 15)."""


def _raise_terminated(signum, frame):
    raise Terminated("terminated (SIGTERM)")


@contextlib.contextmanager
def terminate_as_exception():
    """While it lasts, SIGTERM raises :class:`Terminated` in the main thread (elsewhere: nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)
