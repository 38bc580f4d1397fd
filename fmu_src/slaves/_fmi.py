"""The shared FMI glue of the flexarm slaves, independent of the FMI version.

:class:`ModelSlave` is everything a flexarm slave needs from FMI that does not
depend on the FMI version; the slave classes (:mod:`.flexible_arm`,
:mod:`.energy_controller`) build on it, and one adapter per version binds it to
a tool: :class:`fmu_src.slaves._fmi2.Fmi2Adapter` (pythonfmu, FMI 2.0) and
:class:`fmu_src.slaves._fmi3.Fmi3Adapter` (pythonfmu3, FMI 3.0). A built FMU's
class is ``class FlexibleArm(FlexibleArmModel, Fmi2Adapter)`` (or the FMI 3.0
twin), so both versions run the same slave code. Nothing here imports pythonfmu
or pythonfmu3. What it adds:

* array variables registered from numpy arrays, with units and descriptions
  (FMI 2.0: one scalar per element, ``L[1]``, ``phi[2,3]``; FMI 3.0: one array
  variable ``phi`` of dimensions ``n_links x n_segments``), and one buffer that
  serves every get/set of Reals with a numpy gather or scatter;
* no Python exception ever leaves a callback. pythonfmu turns one into
  fmi2Fatal and frees the Python instance, after which a further call on it can
  crash the host. Here every callback that pythonfmu calls catches what it
  raises and logs it with status fmi2Error; a step that fails returns ``False``
  (fmi2Discard) with the state left as it was before the step;
* the FMI phases the slave can check itself: ``doStep`` only after
  initialization and before ``terminate``, finite and positive steps that end at a
  finite time after their start, fixed
  parameters only before initialization ends, FMU states checked before any of
  them is restored (another topology's, or damaged ones, are refused).

The FMU's binary (``harness/engine/native/fmi2_guard.c``, in front of pythonfmu's)
turns a Python-side error logged during a call into that call's fmi2Error, and
enforces the whole FMI 2.0 state machine and the value references before a call
reaches Python. The checks here keep an FMU built without it (pythonfmu's own
binary, when no C compiler was found) from crashing: there, errors are only
logged, since pythonfmu 0.7.0 ignores the return value of most callbacks.
"""
from __future__ import annotations

import _thread
import ctypes
import functools
import json
import math
import sys
import traceback
from enum import IntEnum

import numpy as np


class Status(IntEnum):
    """The status codes, the same numbers in FMI 2.0 and 3.0 (pythonfmu's and pythonfmu3's logs
    take these: they read the number and the name)."""
    ok = 0
    warning = 1
    discard = 2
    error = 3
    fatal = 4


class DefaultExperiment:
    """A model's default experiment (the attributes pythonfmu and pythonfmu3 read)."""

    def __init__(self, start_time=None, stop_time=None, step_size=None, tolerance=None):
        self.start_time, self.stop_time, self.step_size, self.tolerance = start_time, stop_time, step_size, tolerance

#: SI units used by the slaves, as exponents of the FMI base units.
UNITS = {
    "1": {},
    "s": {"s": 1},
    "m": {"m": 1},
    "kg": {"kg": 1},
    "rad": {"rad": 1},
    "rad/s": {"rad": 1, "s": -1},
    "m/s": {"m": 1, "s": -1},
    "m/s2": {"m": 1, "s": -2},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "N.m2": {"kg": 1, "m": 3, "s": -2},
    "N.m.s": {"kg": 1, "m": 2, "s": -1},
    "N.m/rad": {"kg": 1, "m": 2, "s": -2, "rad": -1},
    "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "1/s": {"s": -1},
    "1/s2": {"s": -2},
    "N/m": {"kg": 1, "s": -2},
    "N.s/m": {"kg": 1, "s": -1},
    "kg.m2": {"kg": 1, "m": 2},
    "J": {"kg": 1, "m": 2, "s": -2},
    "W": {"kg": 1, "m": 2, "s": -3},
}


def index_names(name: str, shape: tuple) -> list[tuple[str, tuple]]:
    """FMI names and array indices of an array variable: ``L[1]``, ``phi[2,3]`` (1-based)."""
    if shape == ():
        return [(name, ())]
    out = []
    for idx in np.ndindex(*shape):
        out.append((f"{name}[{','.join(str(k + 1) for k in idx)}]", idx))
    return out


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


def _as_float(v) -> float:
    """``float(v)``, NaN for what is not a number (refused when initialization ends)."""
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


#: The phases of an instance the slave keeps track of (the FMI 2.0 states it needs).
PHASES = ("instantiated", "initialization", "step", "terminated")
#: Smallest communication step, relative to max(1 s, |t|) (as fmu_src.plant.MIN_RELATIVE_STEP).
MIN_RELATIVE_STEP = 1e-12


class ModelSlave:
    """Base of the flexarm slaves: array variables, units, guarded calls (no FMI version).

    The adapter that follows it in a slave's bases provides ``register_variable``, ``vars``,
    ``log`` (pythonfmu's or pythonfmu3's) and these (not defined here, so that the adapter's
    come first):

    * ``_register_real(name, causality, unit, description, shape)``: register the FMI
      variable(s) of the Real array ``name`` (backing array ``self._arrays[name]``) and return
      ``[(value reference, flat indices into the array)]``;
    * ``_register_attribute(name, kind, description)``: register the fixed Integer (``kind``
      int) or String parameter stored in attribute ``name``;
    * ``_super_get_real`` / ``_super_set_real``: the tool's own per-variable get and set of Reals;
    * ``_error_mark()`` and ``_report(mark)``: what a phase callback returns (:func:`_reported`).
    """

    author = "flexarm"
    license = "MIT"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        pin_scipy_uarray_error()
        self._units: dict[str, str] = {}
        self._arrays: dict[str, np.ndarray] = {}
        self.failed_message: str | None = None
        # Outputs are computed lazily: a step only marks them stale, and the
        # first read after it refreshes the read output's group (a master that
        # exchanges a few variables per step does not pay for the rest).
        # ``output_group`` maps a declared (array) output name to its group;
        # ungrouped outputs are group None. ``refresh_outputs(group)`` recomputes one group.
        self._stale: set = set()
        self.output_group: dict = {}
        self._scalar_attributes: list = []  # Integer and String parameters (attributes)
        # Until initialization ends, outputs follow the parameters and inputs set so far:
        # a setter marks the model dirty and the next output read re-initializes it. So a
        # master that exchanges values in initialization mode (libcosim does) reads outputs
        # consistent with what it set.
        self._initializing = True
        self._dirty = False
        # Fast getReal/setReal: every declared Real lives in one buffer (see _consolidate),
        # so a call is one numpy gather or scatter instead of a Python getter per variable.
        self._slots: dict = {}  # value reference -> (array name, flat index, is output)
        self._buffer = None
        self._plans: dict = {}
        self._fixed: set = set()  # names of the fixed parameters (arrays and attributes)
        self.phase = "instantiated"
        self.start_time = 0.0
        self._start_time_given = False  # by setup_experiment (an FMI 3.0 binary may not call it)
        self._awaiting_first_step = False

    # ---------------------------------------------------------- declaration
    def declare(self, name: str, causality: str, start, unit: str = "1", description: str = "",
                shape: tuple = ()) -> np.ndarray:
        """Register array (or scalar, ``shape=()``) Real variable ``name``.

        ``causality`` is ``"parameter"``, ``"input"`` or ``"output"``. Returns the
        backing array; writes from the host land in it, reads come from it.
        """
        arr = np.array(np.broadcast_to(np.asarray(start, float), shape), dtype=float)
        self._arrays[name] = arr
        if causality == "parameter":
            self._fixed.add(name)
        for vr, flat in self._register_real(name, causality, unit, description, shape):
            self._slots[vr] = (name, flat, causality == "output")
        self._buffer = None
        self._plans.clear()
        return arr

    def declare_string(self, name: str, start: str, description: str = "") -> None:
        """Register a fixed String parameter stored in attribute ``name``."""
        setattr(self, name, start)
        self._scalar_attributes.append(name)
        self._fixed.add(name)
        self._register_attribute(name, str, description)

    def declare_integer(self, name: str, start: int, description: str = "") -> None:
        """Register a fixed Integer parameter stored in attribute ``name``."""
        setattr(self, name, int(start))
        self._scalar_attributes.append(name)
        self._fixed.add(name)
        self._register_attribute(name, int, description)

    # ------------------------------------------------------ fast exchange
    def _consolidate(self) -> None:
        """Move every declared array into one buffer; the arrays become views of it
        (every use goes through ``self._arrays``, so nothing keeps the old ones)."""
        sizes = {name: a.size for name, a in self._arrays.items()}
        buf = np.empty(sum(sizes.values()))
        offset, start = 0, {}
        for name, a in self._arrays.items():
            start[name] = offset
            buf[offset:offset + a.size] = a.ravel()
            self._arrays[name] = buf[offset:offset + a.size].reshape(a.shape)
            offset += a.size
        self._buffer, self._start = buf, start
        self._plans.clear()

    def _plan(self, vrs):
        """``(buffer indices, output groups or None, first fixed parameter or None, first output
        or None)`` of a list of value references, or None if one of them is not a declared Real
        (pythonfmu's own loop handles that)."""
        key = tuple(vrs)
        plan = self._plans.get(key)
        if plan is None:
            if self._buffer is None:
                self._consolidate()
            if not all(vr in self._slots for vr in key):
                return None
            idx = np.concatenate([self._start[self._slots[vr][0]] + np.atleast_1d(self._slots[vr][1])
                                  for vr in key]).astype(np.intp) if key else np.zeros(0, np.intp)
            outputs = [self._slots[vr][0] for vr in key if self._slots[vr][2]]
            groups = frozenset(self.output_group.get(name) for name in outputs) if outputs else None
            fixed = next((self.vars[vr].name for vr in key if self._slots[vr][0] in self._fixed), None)
            output = next((self.vars[vr].name for vr in key if self._slots[vr][2]), None)
            plan = self._plans[key] = (idx, groups, fixed, output)
        return plan

    def _get_reals(self, vrs):
        """The values of Real value references ``vrs`` (all elements of an array variable)."""
        plan = self._plan(vrs)
        if plan is None:
            return self._super_get_real(vrs)
        idx, groups = plan[:2]
        if groups is not None:
            self._bring_outputs_up_to_date(groups)
        return self._buffer[idx].tolist()

    def _set_reals(self, vrs, values):
        """Set Real value references ``vrs`` (``values``: all elements of an array variable)."""
        plan = self._plan(vrs)
        if plan is None:
            return self._super_set_real(vrs, values)
        if plan[3] is not None:  # (the FMI 2.0 guard refuses this before it reaches Python)
            return self.log(f"{plan[3]} is an output: it cannot be set (nothing was set)", Status.error)
        if plan[2] is not None and not self._initializing:
            return self._refuse_fixed(plan[2])
        try:
            self._buffer[plan[0]] = values
        except (TypeError, ValueError):  # as the per-variable setters: store, refuse later
            bad = np.array([_as_float(v) for v in values]) if len(values) == plan[0].size else None
            if bad is None:
                raise ValueError(f"{len(values)} values for {plan[0].size} Reals (nothing was set)") from None
            self._buffer[plan[0]] = bad
        if self._initializing:
            self._dirty = True

    def _refuse_fixed(self, name: str) -> None:
        self.log(f"{name} is a fixed parameter: it can be set only until initialization mode ends "
                 "(nothing was set)", Status.error)

    def _attribute_setter(self, name, kind):
        def set_value(v):
            if not self._initializing:
                return self._refuse_fixed(name)
            try:
                setattr(self, name, kind(v))
            except (TypeError, ValueError):
                setattr(self, name, v)  # refused, by name, when initialization ends
            self._dirty = True
        return set_value

    def _getter(self, name, idx):
        """Getter of element ``idx`` of array ``name``, or (``idx`` None) of all of it as a list."""
        arrays = self._arrays
        if idx is None:
            return lambda: arrays[name].ravel().tolist()
        return lambda: float(arrays[name][idx])

    def _output_getter(self, name, idx):
        get = self._getter(name, idx)

        def get_value():
            self._bring_outputs_up_to_date((self.output_group.get(name),))
            return get()
        return get_value

    def _bring_outputs_up_to_date(self, groups) -> None:
        """Before outputs of ``groups`` are read: re-initialize if a setter changed the model
        while initializing, and recompute the stale groups among them. Never raises (a
        getter must not raise into pythonfmu)."""
        if self._dirty:
            self._dirty = False
            try:
                self.initialize()
            except Exception:  # noqa: BLE001 - reported when initialization ends
                pass
        if self._stale:
            for group in [g for g in groups if g in self._stale]:
                self._stale.discard(group)
                try:
                    self.refresh_outputs(group)
                except Exception as exc:  # noqa: BLE001
                    self.log(f"computing the outputs failed: {exc!r}", Status.error)

    def mark_outputs_stale(self) -> None:
        """The model's state changed: every output group must be recomputed when read."""
        self._stale = set(self.output_group.values()) | {None}

    def refresh_outputs(self, group) -> None:
        """Recompute the outputs of ``group`` from the model's state (called lazily)."""

    def _setter(self, name, idx):
        """Setter of element ``idx`` of array ``name``, or (``idx`` None) of all of it from a list."""
        arrays = self._arrays

        def set_value(v):
            # Only store: validation happens when initialization ends, so a
            # setter never raises into pythonfmu (which would be fmi2Fatal).
            if name in self._fixed and not self._initializing:
                return self._refuse_fixed(name)
            if idx is None:
                values = np.array([_as_float(x) for x in v]) if len(v) == arrays[name].size else None
                if values is None:
                    return self.log(f"{name}: {len(v)} values for {arrays[name].size} elements (nothing was set)",
                                    Status.error)
                arrays[name][...] = values.reshape(arrays[name].shape)
            else:
                arrays[name][idx] = _as_float(v)
            if self._initializing:
                self._dirty = True
        return set_value

    def model_time(self) -> float:
        """The model's time (s): the end of the last step, or the start time (subclasses)."""
        return self.start_time

    def value(self, name: str) -> np.ndarray:
        """The backing array of a declared variable."""
        return self._arrays[name]

    # ------------------------------------------------------------ guarding
    def fail(self, message: str) -> None:
        """Log ``message`` with status fmi2Error and mark the instance failed."""
        self.failed_message = message
        self.log(message, Status.error)

    @_reported
    @_never_raises(_none)
    def setup_experiment(self, start_time: float, stop_time=None, tolerance=None):
        if not math.isfinite(start_time):
            raise ValueError(f"startTime = {start_time!r} is not finite")
        self.start_time = float(start_time)
        self._start_time_given = True
        if self._initializing:
            self._dirty = True

    @_reported
    @_never_raises(_none)
    def enter_initialization_mode(self):
        self.phase = "initialization"

    @_reported
    @_never_raises(_none)
    def exit_initialization_mode(self):
        self._dirty = False
        try:
            self.initialize()
        except Exception as exc:  # noqa: BLE001 - nothing may escape into pythonfmu
            self.fail(f"initialization refused: {exc}")
        self._initializing = False
        self.phase = "step"
        self._awaiting_first_step = True

    @_never_raises(_none)
    def terminate(self):
        self.phase = "terminated"

    @_never_raises(lambda self, *args: False)
    def do_step(self, current_time: float, step_size: float) -> bool:
        if self.phase != "step":
            why = ("terminated" if self.phase == "terminated"
                   else "not initialized (initialization mode must be exited first)")
            self.log(f"doStep refused: the instance is {why}", Status.error)
            return False
        if self.failed_message is not None:
            self.log(f"doStep refused at t = {current_time:.9g} s: {self.failed_message}",
                     Status.error)
            return False
        t, h = current_time, step_size
        if self._awaiting_first_step:
            self._awaiting_first_step = False
            if (getattr(self, "START_TIME_FROM_FIRST_STEP", False) and not self._start_time_given
                    and math.isfinite(t) and t != self.start_time):
                # the adapter's tool did not tell the start time: the model starts where the first step does
                self.start_time = float(t)
                try:
                    self.initialize()
                except Exception as exc:  # noqa: BLE001
                    self.fail(f"initialization at the start time t = {t!r} s refused: {exc}")
                    return self.do_step(current_time, step_size)
        if not (math.isfinite(t) and math.isfinite(h) and h > 0):
            self.log(f"doStep refused: currentCommunicationPoint = {t!r} s and communicationStepSize = {h!r} s "
                     "must be finite, with the step > 0", Status.error)
            return False
        if not (math.isfinite(t + h) and t + h > t):  # 1e308 + 1e308: the step would end at inf
            self.log(f"doStep refused: the step's end, currentCommunicationPoint + communicationStepSize = "
                     f"{t!r} + {h!r} s, is not a finite time after its start", Status.error)
            return False
        if h < MIN_RELATIVE_STEP * max(1.0, abs(t)):
            # A step too short for double precision to resolve at this time (a host's last step
            # to a stop time its sum of steps missed by round-off, 5e-18 s at t = 0.01 s): the
            # state moves by less than its round-off, so it stays as it is and only time goes on.
            return True
        try:
            self.step(current_time, step_size)
            return True
        except (ValueError, ArithmeticError) as exc:  # bad input, integration failure
            self.log(f"doStep at t = {current_time:.9g} s, h = {step_size:g} s failed: {exc}",
                     Status.error)
            return False
        except Exception as exc:  # noqa: BLE001 - a bug: say where
            self.log(f"doStep at t = {current_time:.9g} s, h = {step_size:g} s failed: {exc!r}\n"
                     f"{traceback.format_exc()}", Status.error)
            return False

    def initialize(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def step(self, current_time: float, step_size: float) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    # ---------------------------------------------------------------- state
    @_never_raises(lambda self: {"invalid": "the state could not be taken"})
    def _get_fmu_state(self):
        """Everything a rollback needs: every variable's value, the String and
        Integer parameters, the phase, and the model's internal state (:meth:`model_state`).
        Plain lists and floats, so pythonfmu's JSON serialization is exact."""
        return {
            "arrays": {k: v.tolist() for k, v in self._arrays.items()},
            "attributes": {k: getattr(self, k) for k in self._scalar_attributes},
            "failed_message": self.failed_message,
            "phase": self.phase,
            "start_time": self.start_time,
            "model": self.model_state(),
        }

    @_reported
    @_never_raises(_none)
    def _set_fmu_state(self, state):
        """Restore a state of :meth:`_get_fmu_state`, after checking all of it: a state of
        another topology or model, or a damaged one, is refused and changes nothing."""
        arrays = self._checked_state(state)
        for k, v in arrays.items():
            self._arrays[k][...] = v
        for k, v in state["attributes"].items():
            setattr(self, k, v)
        self.failed_message = state["failed_message"]
        self.phase = state["phase"]
        self.start_time = float(state["start_time"])
        self._initializing = self.phase in ("instantiated", "initialization")
        self._dirty = False
        self._awaiting_first_step = False
        self.restore_model_state(state["model"])

    def _checked_state(self, state) -> dict:
        """The arrays of ``state`` (reshaped); ``ValueError`` saying what does not fit this FMU."""
        if not isinstance(state, dict) or "invalid" in state:
            raise ValueError(f"not an FMU state of this FMU: {state.get('invalid') if isinstance(state, dict) else type(state).__name__}")
        keys = {"arrays", "attributes", "failed_message", "phase", "start_time", "model"}
        if set(state) != keys:
            raise ValueError(f"not an FMU state of this FMU (its keys are {sorted(state)})")
        if not isinstance(state["arrays"], dict) or set(state["arrays"]) != set(self._arrays):
            raise ValueError("the FMU state's variables are not this FMU's")
        arrays = {}
        for k, v in state["arrays"].items():
            a = np.asarray(v, dtype=float)
            if a.shape != self._arrays[k].shape:
                raise ValueError(f"the FMU state's {k} has shape {a.shape}, this FMU's {self._arrays[k].shape} "
                                 "(another topology)")
            arrays[k] = a
        attrs = state["attributes"]
        if not isinstance(attrs, dict) or set(attrs) != set(self._scalar_attributes) or not all(
                type(attrs[k]) is type(getattr(self, k)) for k in attrs):
            raise ValueError("the FMU state's Integer and String parameters are not this FMU's")
        if state["phase"] not in PHASES or not (state["failed_message"] is None or isinstance(state["failed_message"], str)):
            raise ValueError("the FMU state's phase is damaged")
        if not (isinstance(state["start_time"], (int, float)) and math.isfinite(state["start_time"])):
            raise ValueError("the FMU state's start time is damaged")
        self.check_model_state(state["model"])
        return arrays

    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        try:
            return json.dumps(state).encode("utf-8")
        except Exception as exc:  # noqa: BLE001 - a staticmethod cannot log: the state says why
            return json.dumps({"invalid": f"the state could not be serialized: {exc}"}).encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(data: bytes):
        try:
            return json.loads(data.decode("utf-8"))
        except Exception as exc:  # noqa: BLE001 - refused when the state is set
            return {"invalid": f"the serialized state is not readable: {exc}"}

    def model_state(self):
        """The model's internal state as JSON-ready values (subclasses)."""
        return None

    def check_model_state(self, state) -> None:
        """Raise ``ValueError`` if ``state`` is not a :meth:`model_state` of this model (subclasses)."""

    def restore_model_state(self, state) -> None:
        """Inverse of :meth:`model_state` (subclasses)."""
