"""The FMI 3.0 adapter of the flexarm slaves (pythonfmu3's ``Fmi3Slave``).

The same slave classes as the FMI 2.0 FMUs (:mod:`fmu_src.slaves._fmi2`), bound
to pythonfmu3 (0.3.4). What differs from FMI 2.0:

* an array of the model is one FMI 3.0 array variable: ``phi`` with dimensions
  ``n_links x n_segments`` (row-major, ``phi[i,j]`` at ``(i-1)*n_segments + j-1``),
  ``L`` with dimension ``n_links``; scalars stay scalars;
* Integer parameters are ``Int32``; the independent variable ``time`` is declared
  (fmpy requires it);
* the FMU's binary is pythonfmu3's export library as :mod:`harness.engine.fmi3_binary` builds it:
  ``fmi3EnterInitializationMode`` passes ``startTime`` on (``setup_experiment``), and a
  callback that logged an error answers fmi3Error (a setter, ``setup_experiment``,
  entering and exiting initialization mode and ``fmi3SetFMUState`` return False, a getter
  None); a setter also refuses a number of values other than its variables hold;
* with pythonfmu3's own binary (0.3.4: built where no C++ compiler was found) errors are
  only logged and ``startTime`` does not reach Python: then the first ``fmi3DoStep`` after
  initialization says where the run starts, and a start other than the assumed one
  re-initializes the model there.
"""
from __future__ import annotations

import functools
import math

from pythonfmu3 import Fmi3Causality, Fmi3Slave, Fmi3Variability, Float64, Int32, String
from pythonfmu3.unit import Unit
from pythonfmu3.variables import Dimension

from ._guard import Status, _never_raises, _none, _reported, _values
from ._variables import UNITS


def _reports_values(method):
    """A getter that returns None instead of its values when it logged an error, where the binary
    answers that with fmi3Error (pythonfmu3's own would read past the end)."""
    @functools.wraps(method)
    def call(self, *args):
        mark = self._errors_logged
        values = method(self, *args)
        if self._errors_logged != mark and getattr(self, "binary_reports_errors", False):
            return None
        return values
    return call

_CAUSALITY = {"parameter": Fmi3Causality.parameter, "input": Fmi3Causality.input,
              "output": Fmi3Causality.output}
_VARIABILITY = {"parameter": Fmi3Variability.fixed, "input": Fmi3Variability.continuous,
                "output": Fmi3Variability.continuous}


class Fmi3Adapter(Fmi3Slave):
    """pythonfmu3 binding of a :class:`~fmu_src.slaves._fmi.ModelSlave` (listed after it in the bases)."""

    #: Where fmi3EnterInitializationMode's startTime does not reach Python (pythonfmu3's own binary,
    #: which never calls setup_experiment): the first step says it
    START_TIME_FROM_FIRST_STEP = True
    #: Set on the instance by flexarm's build of the binary (harness.engine.fmi3_binary)
    binary_reports_errors = False
    _errors_logged = 0

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # pythonfmu3 sets these on the instance (None): the model's class attributes come back
        cls = type(self)
        for key in ("author", "license", "description", "default_experiment"):
            setattr(self, key, getattr(cls, key, None))
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous,
                                       description="simulation time", unit="s",
                                       getter=self._time, setter=self._refuse_time))
        self.register_units([Unit("s", s=1)])

    def log(self, msg, status=Status.ok, category=None, debug=False):
        if int(status) >= Status.error:
            self._errors_logged += 1
        super().log(msg, status, category, debug)

    def _error_mark(self):
        return self._errors_logged

    def _report(self, mark):
        return self._errors_logged == mark

    def _check_count(self, vrs, values, sized=True):
        """Refuse (ValueError) a number of values other than the variables ``vrs`` hold."""
        expected = sum(int(self.vars[vr].size(self.vars)) for vr in vrs) if sized else len(vrs)
        if len(values) != expected:
            raise ValueError(f"{len(values)} values for {expected} (nothing was set)")

    def _time(self):
        # until initialization ends the model is set up again from what was set: its start time
        return self.start_time if self._initializing else self.model_time()

    def _refuse_time(self, value):
        self.log("time is the independent variable: it cannot be set (nothing was set)", Status.error)

    #: One Float64 per array element, named as the FMI 2.0 FMUs name them (``phi[1,2]``), instead of
    #: one array variable: the layout of the FMUs inside the FMI 3.0 systems, which an SSP 1.0 host
    #: (no arrays) binds and connects by those names (set by ``flexarm build`` in the slave module).
    SCALAR_ELEMENTS = False

    def _register_real(self, name, causality, unit, description, shape):
        import numpy as np

        if self.SCALAR_ELEMENTS and shape:
            return self._register_real_elements(name, causality, unit, description, shape)
        dims = [Dimension(start=str(n)) for n in shape]
        getter = self._output_getter(name, None if shape else ()) if causality == "output" else \
            self._getter(name, None if shape else ())
        v = Float64(name, causality=_CAUSALITY[causality], variability=_VARIABILITY[causality],
                    description=description, dimensions=dims, unit=None if unit == "1" else unit,
                    getter=getter, setter=self._setter(name, None if shape else ()))
        self.register_variable(v)
        self._units[name] = unit
        if unit != "1" and unit not in self.units:
            self.register_units([Unit(unit, **UNITS[unit])])
        return [(v.value_reference, np.arange(int(np.prod(shape))) if shape else 0)]

    def _register_real_elements(self, name, causality, unit, description, shape):
        from ._variables import index_names

        out = []
        for flat, (fmi_name, idx) in enumerate(index_names(name, shape)):
            getter = self._output_getter(name, idx) if causality == "output" else self._getter(name, idx)
            v = Float64(fmi_name, causality=_CAUSALITY[causality], variability=_VARIABILITY[causality],
                        description=f"{description}, {fmi_name}", unit=None if unit == "1" else unit,
                        getter=getter, setter=self._setter(name, idx))
            self.register_variable(v)
            out.append((v.value_reference, flat))
        self._units[name] = unit
        if unit != "1" and unit not in self.units:
            self.register_units([Unit(unit, **UNITS[unit])])
        return out

    def _register_attribute(self, name, kind, description):
        cls = Int32 if kind is int else String
        self.register_variable(cls(name, causality=Fmi3Causality.parameter, variability=Fmi3Variability.fixed,
                                   description=description, getter=lambda: getattr(self, name),
                                   setter=self._attribute_setter(name, kind)))

    _super_get_real = Fmi3Slave.get_float64

    def _super_set_real(self, vrs, values):
        self._check_count(vrs, values)
        return Fmi3Slave.set_float64(self, vrs, values)

    def _finite_reals(self, vrs):
        values = self._get_reals(vrs)
        if not all(map(math.isfinite, values)):
            self.log(f"getFloat64: a value of {self._names(vrs)} is not finite: {values[:8]}", Status.error)
        return values

    def _set_finite_reals(self, vrs, values):
        # as the FMI 2.0 guard: a value that is not finite is refused by the setter, nothing is set
        if not all(map(math.isfinite, values)):
            bad = next(v for v in values if not math.isfinite(v))
            return self.log(f"setFloat64: {self._names(vrs)}: {bad!r} is not finite (nothing was set)", Status.error)
        return self._set_reals(vrs, values)

    def _names(self, vrs):
        return ", ".join(self.vars[vr].name if vr in self.vars else f"valueReference {vr}" for vr in vrs[:4]) + \
            (", ..." if len(vrs) > 4 else "")

    get_float64 = _reports_values(_never_raises(_values(math.nan))(functools.wraps(Fmi3Slave.get_float64)(
        lambda self, vrs: self._finite_reals(vrs))))
    set_float64 = _reported(_never_raises(_none)(functools.wraps(Fmi3Slave.set_float64)(
        lambda self, vrs, values: self._set_finite_reals(vrs, values))))
    get_int32 = _reports_values(_never_raises(_values(0))(Fmi3Slave.get_int32))
    get_int64 = _reports_values(_never_raises(_values(0))(Fmi3Slave.get_int64))
    get_uint64 = _reports_values(_never_raises(_values(0))(Fmi3Slave.get_uint64))
    get_boolean = _reports_values(_never_raises(_values(False))(Fmi3Slave.get_boolean))
    get_string = _reports_values(_never_raises(_values(""))(Fmi3Slave.get_string))
    set_int32 = _reported(_never_raises(_none)(functools.wraps(Fmi3Slave.set_int32)(
        lambda self, vrs, values: (self._check_count(vrs, values), Fmi3Slave.set_int32(self, vrs, values)))))
    set_int64 = _reported(_never_raises(_none)(functools.wraps(Fmi3Slave.set_int64)(
        lambda self, vrs, values: (self._check_count(vrs, values), Fmi3Slave.set_int64(self, vrs, values)))))
    set_uint64 = _reported(_never_raises(_none)(functools.wraps(Fmi3Slave.set_uint64)(
        lambda self, vrs, values: (self._check_count(vrs, values), Fmi3Slave.set_uint64(self, vrs, values)))))
    set_boolean = _reported(_never_raises(_none)(functools.wraps(Fmi3Slave.set_boolean)(
        lambda self, vrs, values: (self._check_count(vrs, values), Fmi3Slave.set_boolean(self, vrs, values)))))
    set_string = _reported(_never_raises(_none)(functools.wraps(Fmi3Slave.set_string)(
        lambda self, vrs, values: (self._check_count(vrs, values, sized=False),
                                   Fmi3Slave.set_string(self, vrs, values)))))

    def to_xml(self, model_options=None):
        root = super().to_xml(model_options or {})
        cs = root.find("CoSimulation")
        # pythonfmu3 0.3.4 writes canHandleVariableCommunicationStepSize from another option's value
        for key in ("canGetAndSetFMUState", "canSerializeFMUState", "canHandleVariableCommunicationStepSize"):
            cs.set(key, "true")
        # As in FMI 2.0 (fmu_src.slaves._fmi2): no output depends directly on an input, and the
        # measured outputs start from the parameters alone, so a host finds no algebraic loop.
        names = {int(sv.get("valueReference")): sv.get("name").split("[")[0] for sv in root.find("ModelVariables")}
        parameters = " ".join(sv.get("valueReference") for sv in root.find("ModelVariables")
                              if sv.get("causality") == "parameter")
        from_parameters = set(getattr(self, "START_OUTPUTS_FROM_PARAMETERS", ()))
        feedthrough = set(getattr(self, "FEEDTHROUGH_OUTPUTS", ()))
        structure = root.find("ModelStructure")
        for unknown in structure.findall("Output"):
            if names[int(unknown.get("valueReference"))] not in feedthrough:
                unknown.set("dependencies", "")
        for unknown in structure.findall("InitialUnknown"):
            if names[int(unknown.get("valueReference"))] in from_parameters:
                unknown.set("dependencies", parameters)
        return root


@functools.lru_cache(maxsize=None)
def fmi3_slave(model: type) -> type:
    """The FMI 3.0 slave class of a slave model class (for tests; built FMUs spell it out)."""
    name = model.__name__.removesuffix("Model") + "Slave3"
    return type(name, (model, Fmi3Adapter), {"__module__": model.__module__, "__qualname__": name,
                                              "__doc__": model.__doc__})
