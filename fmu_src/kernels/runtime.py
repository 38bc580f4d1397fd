"""What every kernel runs on: numba where it can be imported, the cache of their machine
code (keyed by the kernels' source, not their path), a clock the kernels can read, and the
status codes and work counters the integrators report in.

Without numba (``AVAILABLE`` false) or with ``FLEXARM_COMPILED=0`` in the environment,
``njit`` leaves the functions plain Python, and the plant and the controller use their
numpy twins instead.
"""
from __future__ import annotations

import hashlib
import math
import os

import numpy as np

_HERE = os.path.dirname(os.path.abspath(__file__))


def _no_jit(*args, **kwargs):
    """Stands in for ``numba.njit``: the functions stay plain Python (and unused)."""
    return (lambda f: f) if not args or not callable(args[0]) else args[0]


def cache_dir() -> str:
    """Where the machine code of the kernels is kept: a folder named by the hash of the
    source of every module of this package (their names and contents), under
    ``$NUMBA_CACHE_DIR`` if set, else the user's cache (``$XDG_CACHE_HOME`` or ``~/.cache``)
    ``/flexarm/numba``.

    numba keys its cache on the source file's path, and an FMU carries its own copy of
    ``fmu_src`` that every host extracts to a new folder: each instantiation in a tool
    that had not imported flexarm itself compiled the kernels again (measured: 1.4 s at
    instantiation and 3.4 s at the first step for the plant, 1.7 s for the controller).
    Keyed by content, every identical copy shares one cache. The whole package is hashed,
    not each file: numba checks a cached function against its own file only, and a kernel
    has the machine code of the kernels it calls, from other files of the package, built in."""
    digest = hashlib.sha256()
    for name in sorted(f for f in os.listdir(_HERE) if f.endswith(".py")):
        with open(os.path.join(_HERE, name), "rb") as fh:
            digest.update(name.encode() + b"\0" + fh.read() + b"\0")
    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "flexarm", "numba")
    return os.path.join(base, digest.hexdigest()[:20])


def _use_content_addressed_cache(numba_caching) -> bool:
    """Put :func:`cache_dir` first among numba's cache locators, for this package's functions
    only. It uses numba's locator interface (``numba.core.caching``), which is not public:
    if it is not there, or the folder is not writable, numba keeps its own locators."""
    impl = getattr(numba_caching, "CacheImpl", None) or getattr(numba_caching, "_CacheImpl", None)
    base = getattr(numba_caching, "_CacheLocator", None)
    mixin = getattr(numba_caching, "_SourceFileBackedLocatorMixin", None)
    path = cache_dir()
    if impl is None or base is None or mixin is None or not os.path.isabs(path):
        return False  # (a relative path: no home folder; numba's own locators know what to do)

    class ContentAddressedLocator(mixin, base):
        def __init__(self, py_func, py_file):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno

        def get_cache_path(self):
            return path

        @classmethod
        def from_function(cls, py_func, py_file):
            if os.path.dirname(os.path.abspath(py_file)) != _HERE:
                return None
            return super().from_function(py_func, py_file)  # None if the folder is not writable

    impl._locator_classes.insert(0, ContentAddressedLocator)
    return True


# numba is a dependency, but the model must still run where it cannot be imported;
# with FLEXARM_COMPILED=0 it is not even imported.
AVAILABLE = os.environ.get("FLEXARM_COMPILED", "1") != "0"
njit = _no_jit
if AVAILABLE:
    try:
        import numba
        njit = numba.njit
    except ImportError:  # pragma: no cover - exercised only without numba
        AVAILABLE = False
if AVAILABLE:
    try:
        from numba.core import caching as _numba_caching
        _use_content_addressed_cache(_numba_caching)
    except Exception:  # noqa: BLE001 - numba's own cache locations still work
        pass

#: Status codes of the integrators (``dopri5_advance``, ``radau5_advance``, ``bdf5_advance``);
#: ``WORK_LIMIT``: the step budget (``max_steps``, accepted and rejected steps) ran out before
#: the end; ``TIME_LIMIT``: the wall-clock deadline passed before the end.
OK, STEP_UNDERFLOW, NOT_POSITIVE_DEFINITE, NOT_FINITE, WORK_LIMIT, TIME_LIMIT = 0, 1, 2, 3, 4, 5

#: Entries of the ``stats`` counters (int64) the integrators accumulate into: right-hand sides,
#: accepted and rejected steps, Jacobians, factorizations of the Newton matrix, Newton
#: iterations (of the implicit methods) and Newton solves that did not converge.
STATS = ("rhs", "steps", "rejected", "jacobians", "factorizations", "newton_iterations", "newton_failures")

if AVAILABLE:
    # The wall clock inside the kernels: libc's clock_gettime, which every process has, named
    # (not an address), so that the kernels stay cacheable. CLOCK_MONOTONIC is the clock of
    # Python's time.monotonic(), in which the deadlines are given.
    _clock_gettime = numba.types.ExternalFunction(
        "clock_gettime", numba.types.int32(numba.types.int32, numba.types.voidptr))
    _CLOCK_MONOTONIC = 1

    @njit(cache=True)
    def monotonic():
        """``time.monotonic()`` (s), callable from the kernels."""
        ts = np.zeros(2, np.int64)
        _clock_gettime(_CLOCK_MONOTONIC, ts.ctypes)
        return ts[0] + ts[1] * 1e-9
else:
    def monotonic():
        import time
        return time.monotonic()


@njit(cache=True)
def past_deadline(deadline, n_taken):
    """Whether the wall-clock ``deadline`` (``time.monotonic()`` seconds; inf: none) has passed,
    looked at every 8th step (a clock read costs about what a right-hand side of a short chain does)."""
    return (n_taken & 7) == 0 and deadline < math.inf and monotonic() > deadline
