"""The FMI 2.0 adapter of the flexarm slaves (pythonfmu's ``Fmi2Slave``).

What it adds to :class:`fmu_src.slaves._fmi.ModelSlave`: one scalar Real per
array element (``L[1]``, ``phi[2,3]``), ``UnitDefinitions``, the FMU-state
capability flags, and a correct ``ModelStructure/InitialUnknowns`` in the model
description (so ``fmpy validate`` reports no problem).
"""
from __future__ import annotations

import functools
import math
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String

from ._guard import _never_raises, _none, _values
from ._variables import UNITS, index_names

_CAUSALITY = {"parameter": Fmi2Causality.parameter, "input": Fmi2Causality.input,
              "output": Fmi2Causality.output}
_VARIABILITY = {"parameter": Fmi2Variability.fixed, "input": Fmi2Variability.continuous,
                "output": Fmi2Variability.continuous}


class Fmi2Adapter(Fmi2Slave):
    """pythonfmu binding of a :class:`~fmu_src.slaves._fmi.ModelSlave` (listed after it in the bases)."""

    def _register_real(self, name, causality, unit, description, shape):
        out = []
        for flat, (fmi_name, idx) in enumerate(index_names(name, shape)):
            desc = description if not idx else f"{description}, {fmi_name}"
            getter = self._output_getter(name, idx) if causality == "output" else self._getter(name, idx)
            v = Real(fmi_name, causality=_CAUSALITY[causality], variability=_VARIABILITY[causality],
                     description=desc, getter=getter, setter=self._setter(name, idx))
            self.register_variable(v)
            self._units[fmi_name] = unit
            out.append((v.value_reference, flat))
        return out

    def _register_attribute(self, name, kind, description):
        cls = Integer if kind is int else String
        self.register_variable(cls(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                                   description=description, getter=lambda: getattr(self, name),
                                   setter=self._attribute_setter(name, kind)))

    def _error_mark(self):
        return None

    def _report(self, mark):
        return None  # pythonfmu 0.7.0 ignores what these callbacks return; the FMI guard reads the log

    _super_get_real = Fmi2Slave.get_real
    _super_set_real = Fmi2Slave.set_real
    get_real = _never_raises(_values(math.nan))(functools.wraps(Fmi2Slave.get_real)(
        lambda self, vrs: self._get_reals(vrs)))
    set_real = _never_raises(_none)(functools.wraps(Fmi2Slave.set_real)(
        lambda self, vrs, values: self._set_reals(vrs, values)))
    get_integer = _never_raises(_values(0))(Fmi2Slave.get_integer)
    get_boolean = _never_raises(_values(False))(Fmi2Slave.get_boolean)
    get_string = _never_raises(_values(""))(Fmi2Slave.get_string)
    set_integer = _never_raises(_none)(Fmi2Slave.set_integer)
    set_boolean = _never_raises(_none)(Fmi2Slave.set_boolean)
    set_string = _never_raises(_none)(Fmi2Slave.set_string)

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
            variables = list(root.find("ModelVariables"))
            parameters = " ".join(str(k) for k, sv in enumerate(variables, 1) if sv.get("causality") == "parameter")
            from_parameters = set(getattr(self, "START_OUTPUTS_FROM_PARAMETERS", ()))
            feedthrough = set(getattr(self, "FEEDTHROUGH_OUTPUTS", ()))
            iu = SubElement(structure, "InitialUnknowns")
            for unknown in outputs:
                name = variables[int(unknown.get("index")) - 1].get("name").split("[")[0]
                # A step's outputs follow from the state it ends in: an input set at a
                # communication point changes no output before the next step (no direct
                # feedthrough), so a host finds no algebraic loop in a closed loop of these FMUs.
                if name not in feedthrough:
                    unknown.set("dependencies", "")
                attrs = {"index": unknown.get("index")}
                if name in from_parameters:  # its start value follows from the parameters alone
                    attrs["dependencies"] = parameters
                SubElement(iu, "Unknown", attrs)
        return root


@functools.lru_cache(maxsize=None)
def fmi2_slave(model: type) -> type:
    """The FMI 2.0 slave class of a slave model class (``FlexibleArmModel`` -> ``FlexibleArmSlave``)."""
    name = model.__name__.removesuffix("Model") + "Slave"
    return type(name, (model, Fmi2Adapter), {"__module__": model.__module__, "__qualname__": name,
                                              "__doc__": model.__doc__})
