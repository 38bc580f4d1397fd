"""The thin, shared FMI glue of the flexarm slaves (pythonfmu, FMI 2.0 co-simulation).

What it adds to :class:`pythonfmu.Fmi2Slave`:

* array variables (``L[1]``, ``phi[2,3]``) registered from numpy arrays, with
  units and descriptions;
* ``UnitDefinitions`` and a correct ``ModelStructure/InitialUnknowns`` in the
  model description, so ``fmpy validate`` reports no problem;
* a guard around every call into the model. pythonfmu turns any Python
  exception into fmi2Fatal and then frees the Python instance, so the host's
  next call on it can crash the process (see ``shared/docs/fmi-notes.md``).
  Here no exception ever leaves the slave: errors are logged with status
  fmi2Error, the instance is marked failed, and ``do_step`` returns ``False``
  (fmi2Discard) with the state left as it was before the step.

pythonfmu 0.7.0 ignores the return value of ``exit_initialization_mode``, so
an invalid parameter cannot be reported as fmi2Error from that call itself: it
is logged (status fmi2Error, naming the parameter and its value) when
initialization ends, and every later ``doStep`` returns fmi2Discard, repeating
the message. Outputs stay finite throughout.
"""
from __future__ import annotations

import ctypes
import sys
import traceback
from xml.etree.ElementTree import Element, SubElement

import numpy as np
from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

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
    without the numba kernels, before and after this project's issue 6 changes). A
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


class ModelSlave(Fmi2Slave):
    """Base of the flexarm slaves: array variables, units, guarded calls."""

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

    # ---------------------------------------------------------- declaration
    def declare(self, name: str, causality: str, start, unit: str = "1", description: str = "",
                shape: tuple = ()) -> np.ndarray:
        """Register array (or scalar, ``shape=()``) Real variable ``name``.

        ``causality`` is ``"parameter"``, ``"input"`` or ``"output"``. Returns the
        backing array; writes from the host land in it, reads come from it.
        """
        arr = np.array(np.broadcast_to(np.asarray(start, float), shape), dtype=float)
        self._arrays[name] = arr
        caus = {"parameter": Fmi2Causality.parameter, "input": Fmi2Causality.input,
                "output": Fmi2Causality.output}[causality]
        var = {"parameter": Fmi2Variability.fixed, "input": Fmi2Variability.continuous,
               "output": Fmi2Variability.continuous}[causality]
        for flat, (fmi_name, idx) in enumerate(index_names(name, shape)):
            desc = description if not idx else f"{description}, {fmi_name}"
            getter = self._output_getter(name, idx) if causality == "output" else self._getter(name, idx)
            v = Real(fmi_name, causality=caus, variability=var, description=desc,
                     getter=getter, setter=self._setter(name, idx))
            self.register_variable(v)
            self._slots[v.value_reference] = (name, flat, causality == "output")
            self._units[fmi_name] = unit
        self._buffer = None
        self._plans.clear()
        return arr

    def declare_string(self, name: str, start: str, description: str = "") -> None:
        """Register a fixed String parameter stored in attribute ``name``."""
        setattr(self, name, start)
        self._scalar_attributes.append(name)
        self.register_variable(String(name, causality=Fmi2Causality.parameter,
                                      variability=Fmi2Variability.fixed, description=description,
                                      getter=lambda: getattr(self, name),
                                      setter=self._attribute_setter(name, str)))

    def declare_integer(self, name: str, start: int, description: str = "") -> None:
        """Register a fixed Integer parameter stored in attribute ``name``."""
        setattr(self, name, int(start))
        self._scalar_attributes.append(name)
        self.register_variable(Integer(name, causality=Fmi2Causality.parameter,
                                       variability=Fmi2Variability.fixed, description=description,
                                       getter=lambda: getattr(self, name),
                                       setter=self._attribute_setter(name, int)))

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
        """``(buffer indices, output groups or None)`` of a list of value references, or
        None if one of them is not a declared Real (pythonfmu's own loop handles that)."""
        key = tuple(vrs)
        plan = self._plans.get(key)
        if plan is None:
            if self._buffer is None:
                self._consolidate()
            if not all(vr in self._slots for vr in key):
                return None
            idx = np.array([self._start[self._slots[vr][0]] + self._slots[vr][1] for vr in key], dtype=np.intp)
            outputs = [self._slots[vr][0] for vr in key if self._slots[vr][2]]
            groups = frozenset(self.output_group.get(name) for name in outputs) if outputs else None
            plan = self._plans[key] = (idx, groups)
        return plan

    def get_real(self, vrs):
        plan = self._plan(vrs)
        if plan is None:
            return super().get_real(vrs)
        idx, groups = plan
        if groups is not None:
            self._bring_outputs_up_to_date(groups)
        return self._buffer[idx].tolist()

    def set_real(self, vrs, values):
        plan = self._plan(vrs)
        if plan is None:
            return super().set_real(vrs, values)
        try:
            self._buffer[plan[0]] = values
        except (TypeError, ValueError):  # as the per-variable setters: store, refuse later
            for vr, value in zip(vrs, values):
                self.vars[vr].setter(value)
        if self._initializing:
            self._dirty = True

    def _attribute_setter(self, name, kind):
        def set_value(v):
            try:
                setattr(self, name, kind(v))
            except (TypeError, ValueError):
                setattr(self, name, v)  # refused, by name, when initialization ends
            if self._initializing:
                self._dirty = True
        return set_value

    def _getter(self, name, idx):
        arrays = self._arrays
        return lambda: float(arrays[name][idx])

    def _output_getter(self, name, idx):
        arrays = self._arrays

        def get_value():
            self._bring_outputs_up_to_date((self.output_group.get(name),))
            return float(arrays[name][idx])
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
                    self.log(f"computing the outputs failed: {exc!r}", Fmi2Status.error)

    def mark_outputs_stale(self) -> None:
        """The model's state changed: every output group must be recomputed when read."""
        self._stale = set(self.output_group.values()) | {None}

    def refresh_outputs(self, group) -> None:
        """Recompute the outputs of ``group`` from the model's state (called lazily)."""

    def _setter(self, name, idx):
        arrays = self._arrays

        def set_value(v):
            # Only store: validation happens when initialization ends, so a
            # setter never raises into pythonfmu (which would be fmi2Fatal).
            try:
                arrays[name][idx] = float(v)
            except (TypeError, ValueError):
                arrays[name][idx] = np.nan
            if self._initializing:
                self._dirty = True
        return set_value

    def value(self, name: str) -> np.ndarray:
        """The backing array of a declared variable."""
        return self._arrays[name]

    # ------------------------------------------------------------ guarding
    def fail(self, message: str) -> None:
        """Log ``message`` with status fmi2Error and mark the instance failed."""
        self.failed_message = message
        self.log(message, Fmi2Status.error)

    def exit_initialization_mode(self):
        self._dirty = False
        try:
            self.initialize()
        except Exception as exc:  # noqa: BLE001 - nothing may escape into pythonfmu
            self.fail(f"initialization refused: {exc}")
        self._initializing = False

    def do_step(self, current_time: float, step_size: float) -> bool:
        if self.failed_message is not None:
            self.log(f"doStep refused at t = {current_time:.9g} s: {self.failed_message}",
                     Fmi2Status.error)
            return False
        try:
            self.step(current_time, step_size)
            return True
        except (ValueError, ArithmeticError) as exc:  # bad input, integration failure
            self.log(f"doStep at t = {current_time:.9g} s, h = {step_size:g} s failed: {exc}",
                     Fmi2Status.error)
            return False
        except Exception as exc:  # noqa: BLE001 - a bug: say where
            self.log(f"doStep at t = {current_time:.9g} s, h = {step_size:g} s failed: {exc!r}\n"
                     f"{traceback.format_exc()}", Fmi2Status.error)
            return False

    def initialize(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def step(self, current_time: float, step_size: float) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    # ---------------------------------------------------------------- state
    def _get_fmu_state(self):
        """Everything a rollback needs: every variable's value, the String and
        Integer parameters, and the model's internal state (:meth:`model_state`).
        Plain lists and floats, so pythonfmu's JSON serialization is exact."""
        return {
            "arrays": {k: v.tolist() for k, v in self._arrays.items()},
            "attributes": {k: getattr(self, k) for k in self._scalar_attributes},
            "failed_message": self.failed_message,
            "model": self.model_state(),
        }

    def _set_fmu_state(self, state):
        for k, v in state["arrays"].items():
            self._arrays[k][...] = np.asarray(v, float).reshape(self._arrays[k].shape)
        for k, v in state["attributes"].items():
            setattr(self, k, v)
        self.failed_message = state["failed_message"]
        self.restore_model_state(state["model"])

    def model_state(self):
        """The model's internal state as JSON-ready values (subclasses)."""
        return None

    def restore_model_state(self, state) -> None:
        """Inverse of :meth:`model_state` (subclasses)."""

    # ------------------------------------------------------------------ XML
    def to_xml(self, model_options=None):
        root = super().to_xml(model_options or {})
        cs = root.find("CoSimulation")
        cs.set("canGetAndSetFMUstate", "true")
        cs.set("canSerializeFMUstate", "true")
        used = sorted(set(self._units.values()))
        ud = Element("UnitDefinitions")
        for u in used:
            ue = SubElement(ud, "Unit", name=u)
            SubElement(ue, "BaseUnit", {k: str(v) for k, v in UNITS[u].items()})
        root.insert(list(root).index(root.find("CoSimulation")) + 1, ud)
        for sv in root.find("ModelVariables"):
            unit = self._units.get(sv.get("name"))
            real = sv.find("Real")
            if unit is not None and real is not None and unit != "1":
                real.set("unit", unit)
        # Outputs are "calculated" (they depend on parameters and the initial
        # state), so FMI 2.0 requires them in InitialUnknowns.
        structure = root.find("ModelStructure")
        outputs = structure.find("Outputs")
        if outputs is not None:
            iu = SubElement(structure, "InitialUnknowns")
            for unknown in outputs:
                SubElement(iu, "Unknown", index=unknown.get("index"))
        return root
