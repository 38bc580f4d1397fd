"""No Python exception leaves a callback of a flexarm FMU: the status codes, and the wrappers
that log what a callback raised (status error) and return a fallback instead.

pythonfmu turns an exception into fmi2Fatal and frees the Python instance, after which a
further call on it can crash the host; a Ctrl-C of a Python host that lands in the FMU's code
goes back to the host after the call did nothing.
"""
from __future__ import annotations

import _thread
import functools
from enum import IntEnum


class Status(IntEnum):
    """The status codes, the same numbers in FMI 2.0 and 3.0 (pythonfmu's and pythonfmu3's logs
    take these: they read the number and the name)."""
    ok = 0
    warning = 1
    discard = 2
    error = 3
    fatal = 4



def _never_raises(fallback):
    """A pythonfmu callback that logs what it raises (status fmi2Error) and returns
    ``fallback(self, *args)`` instead: an exception would be fmi2Fatal."""
    def wrap(method):
        @functools.wraps(method)
        def call(self, *args):
            try:
                return method(self, *args)
            except KeyboardInterrupt:
                # A Python host's Ctrl-C landed in this FMU's code: the call does nothing (a step
                # leaves the state as it was), and the interruption goes back to the host.
                _thread.interrupt_main()
                try:
                    self.log(f"{method.__name__} interrupted (Ctrl-C): nothing was done", Status.error)
                except Exception:  # noqa: BLE001
                    pass
                return fallback(self, *args)
            except Exception as exc:  # noqa: BLE001 - nothing may escape into pythonfmu
                try:
                    self.log(f"{method.__name__} failed: {exc}", Status.error)
                except Exception:  # noqa: BLE001
                    pass
                return fallback(self, *args)
        return call
    return wrap


def _none(self, *args):
    return None


def _reported(method):
    """A callback whose return value says whether it logged an error, in the adapter's terms:
    ``self._report(self._error_mark())`` (FMI 2.0: None, as pythonfmu ignores it; FMI 3.0: False
    after an error, which flexarm's build of pythonfmu3's binary answers with fmi3Error)."""
    @functools.wraps(method)
    def call(self, *args):
        mark = self._error_mark()
        method(self, *args)
        return self._report(mark)
    return call


def _values(kind):
    return lambda self, vrs, *rest: [kind] * len(vrs)
