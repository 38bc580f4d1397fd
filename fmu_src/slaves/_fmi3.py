"""The FMI 3.0 adapter of the flexarm slaves (pythonfmu3's ``Fmi3Slave``).

The same slave classes as the FMI 2.0 FMUs (:mod:`fmu_src.slaves._fmi2`), bound
to pythonfmu3 (0.3.4). What differs from FMI 2.0:

* an array of the model is one FMI 3.0 array variable: ``phi`` with dimensions
  ``n_links x n_segments`` (row-major, ``phi[i,j]`` at ``(i-1)*n_segments + j-1``),
  ``L`` with dimension ``n_links``; scalars stay scalars;
* Integer parameters are ``Int32``; the independent variable ``time`` is declared
  (fmpy requires it);
* pythonfmu3 0.3.4 does not pass ``startTime`` of ``fmi3EnterInitializationMode``
  to Python: the first ``fmi3DoStep`` after initialization says where the run
  starts, and a start other than the assumed one re-initializes the model there.
"""
from __future__ import annotations

import functools
import math

from pythonfmu3 import Fmi3Causality, Fmi3Slave, Fmi3Variability, Float64, Int32, String
from pythonfmu3.unit import Unit
from pythonfmu3.variables import Dimension

from fmu_src.slaves._fmi import UNITS, Status, _never_raises, _none, _values

_CAUSALITY = {"parameter": Fmi3Causality.parameter, "input": Fmi3Causality.input,
              "output": Fmi3Causality.output}
_VARIABILITY = {"parameter": Fmi3Variability.fixed, "input": Fmi3Variability.continuous,
                "output": Fmi3Variability.continuous}


class Fmi3Adapter(Fmi3Slave):
    """pythonfmu3 binding of a :class:`~fmu_src.slaves._fmi.ModelSlave` (listed after it in the bases)."""

    #: pythonfmu3 0.3.4 does not pass fmi3EnterInitializationMode's startTime on: the first step says it
    START_TIME_FROM_FIRST_STEP = True

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        # pythonfmu3 sets these on the instance (None): the model's class attributes come back
        cls = type(self)
        for key in ("author", "license", "description", "default_experiment"):
            setattr(self, key, getattr(cls, key, None))
        self.register_variable(Float64("time", causality=Fmi3Causality.independent,
                                       variability=Fmi3Variability.continuous,
                                       description="simulation time", unit="s",
                                       getter=lambda: self.model_time(), setter=self._refuse_time))
        self.register_units([Unit("s", s=1)])

    def _refuse_time(self, value):
        self.log("time is the independent variable: it cannot be set (nothing was set)", Status.error)

    def _register_real(self, name, causality, unit, description, shape):
        import numpy as np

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

    def _register_attribute(self, name, kind, description):
        cls = Int32 if kind is int else String
        self.register_variable(cls(name, causality=Fmi3Causality.parameter, variability=Fmi3Variability.fixed,
                                   description=description, getter=lambda: getattr(self, name),
                                   setter=self._attribute_setter(name, kind)))

    _super_get_real = Fmi3Slave.get_float64
    _super_set_real = Fmi3Slave.set_float64
    get_float64 = _never_raises(_values(math.nan))(functools.wraps(Fmi3Slave.get_float64)(
        lambda self, vrs: self._get_reals(vrs)))
    set_float64 = _never_raises(_none)(functools.wraps(Fmi3Slave.set_float64)(
        lambda self, vrs, values: self._set_reals(vrs, values)))
    get_int32 = _never_raises(_values(0))(Fmi3Slave.get_int32)
    get_boolean = _never_raises(_values(False))(Fmi3Slave.get_boolean)
    get_string = _never_raises(_values(""))(Fmi3Slave.get_string)
    set_int32 = _never_raises(_none)(Fmi3Slave.set_int32)
    set_boolean = _never_raises(_none)(Fmi3Slave.set_boolean)
    set_string = _never_raises(_none)(Fmi3Slave.set_string)

    def to_xml(self, model_options=None):
        root = super().to_xml(model_options or {})
        cs = root.find("CoSimulation")
        # pythonfmu3 0.3.4 writes canHandleVariableCommunicationStepSize from another option's value
        for key in ("canGetAndSetFMUState", "canSerializeFMUState", "canHandleVariableCommunicationStepSize"):
            cs.set(key, "true")
        return root


@functools.lru_cache(maxsize=None)
def fmi3_slave(model: type) -> type:
    """The FMI 3.0 slave class of a slave model class (for tests; built FMUs spell it out)."""
    name = model.__name__.removesuffix("Model") + "Slave3"
    return type(name, (model, Fmi3Adapter), {"__module__": model.__module__, "__qualname__": name,
                                              "__doc__": model.__doc__})
