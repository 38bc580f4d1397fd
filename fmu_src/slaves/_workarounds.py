"""Work-arounds of two memory errors of the tools a flexarm FMU runs in: pythonfmu 0.7.0's
loader over-releasing the slave module's globals, and scipy's ``_uarray`` freed twice when a
host finalizes the embedded interpreter. Both keep a reference that is never released."""
from __future__ import annotations

import ctypes
import sys


#: References that keep the slave modules' globals alive (see :func:`keep_module_dict`).
_MODULE_DICT_REFS: list = []


def keep_module_dict(module_globals: dict) -> None:
    """Work around a reference-count bug of pythonfmu 0.7.0's loader.

    At every ``fmi2Instantiate`` the loader (``findClass`` in its
    ``PySlaveInstance.cpp``) takes the slave module's ``__dict__`` with
    ``PyModule_GetDict`` (a borrowed reference), executes the module's source
    again in it, and then releases it with ``Py_DECREF``: one reference too many
    per instance. The dict is freed while the module still uses it, and the
    next instantiation in the process reads freed memory (measured here: "module
    has no attribute 'FlexibleArm'", segfaults, and "corrupted double-linked
    list" at exit). The generated slave module calls this at top level, which
    runs once at import and once more inside each re-execution, i.e. before each
    of the loader's extra releases, so the count never reaches zero.
    """
    _MODULE_DICT_REFS.append(module_globals)


_UARRAY_PINNED: list = []


def pin_scipy_uarray_error() -> None:
    """Work around a use-after-free of scipy's ``_uarray`` at interpreter finalization.

    A non-Python host that loads a pythonfmu FMU finalizes the embedded interpreter
    at exit (pythonfmu's ``PyState`` worker calls ``Py_FinalizeEx``). There, the
    final garbage collection frees ``scipy._lib._uarray._uarray`` (imported with
    ``scipy.integrate``), whose module free function releases its exception type
    ``BackendNotImplementedError`` while that type is still among the garbage being
    cleared (valgrind: "Invalid read ... free'd by globals_free"; measured: SIGSEGV
    "Garbage-collecting" at exit of the native C host in 3 to 10 runs in 100, with and
    without the numba kernels). A
    reference that is never released keeps the type alive through finalization, so
    the collector does not free it at all (it is leaked at exit instead). Idempotent.
    """
    if _UARRAY_PINNED:
        return
    module = sys.modules.get("scipy._lib._uarray._uarray")
    error = getattr(module, "BackendNotImplementedError", None)
    if error is not None:
        ctypes.pythonapi.Py_IncRef(ctypes.py_object(error))
        _UARRAY_PINNED.append(True)
