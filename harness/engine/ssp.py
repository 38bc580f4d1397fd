"""SSP 1.0 system packages: write and read ``.ssp`` files (knows nothing about arms).

Reading goes through :mod:`harness.engine.package`: a package from anyone is checked before anything of
it is extracted.

An ``.ssp`` is a zip with ``SystemStructure.ssd`` at its root and the FMUs in
``resources/``. The ssd written here lists one ``ssd:Component`` per FMU with
its connectors, the parameter values as an inline ``ssv:ParameterSet`` in
``ssd:ParameterBindings``, and the ``ssd:Connections``. Component order is
meaningful to :mod:`harness.engine.master`: it is the order of initialization and of
Gauss-Seidel stepping.
"""
from __future__ import annotations

import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree import ElementTree as ET

from fmpy import read_model_description

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    # OMSimulator's vendor annotation (SSP allows any in ssc:Annotation): without it OMSimulator
    # finds no system to run in an .ssp
    "oms": "https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd",
}
#: The communication step an .ssp proposes to a fixed-step host (s) when the system names none:
#: OMSimulator's own default.
DEFAULT_STEP = 1e-3
for _p, _u in NS.items():
    ET.register_namespace(_p, _u)

_TYPES = {"Real": "Real", "Integer": "Integer", "Boolean": "Boolean", "String": "String",
          "Enumeration": "Integer", "Float64": "Real", "Float32": "Real", "Int32": "Integer", "Int64": "Integer"}


def _q(prefix, tag):
    return f"{{{NS[prefix]}}}{tag}"


@dataclass
class Connection:
    """``start_element.start_connector -> end_element.end_connector``."""

    start_element: str
    start_connector: str
    end_element: str
    end_connector: str


@dataclass
class SystemDescription:
    """A system of FMUs.

    Attributes
    ----------
    name : str
    components : dict
        Component name -> path of its FMU (inside an extracted ``.ssp``, or anywhere).
    parameters : dict
        Component name -> {variable name: value}.
    connections : list of Connection
    start_time, stop_time, step_size : float or None
        The default experiment (s).
    package : str or None
        The file name of the ``.ssp`` it was read from.
    """

    name: str
    components: dict
    parameters: dict = field(default_factory=dict)
    connections: list = field(default_factory=list)
    start_time: float | None = 0.0
    stop_time: float | None = None
    step_size: float | None = None
    #: The file name of the package it was read from (None for a system made in Python).
    package: str | None = None


def write_ssp(system: SystemDescription, path) -> Path:
    """Write ``system`` as an SSP 1.0 file at ``path``; the FMUs go into ``resources/``."""
    from .fmu_instance import element_names

    path = Path(path)
    root = ET.Element(_q("ssd", "SystemStructureDescription"), {"version": "1.0", "name": system.name})
    sysel = ET.SubElement(root, _q("ssd", "System"), {"name": system.name})
    elements = ET.SubElement(sysel, _q("ssd", "Elements"))
    for cname, fmu in system.components.items():
        md = read_model_description(str(fmu))
        comp = ET.SubElement(elements, _q("ssd", "Component"),
                             {"name": cname, "source": f"resources/{Path(fmu).name}",
                              "type": "application/x-fmu-sharedlibrary"})
        conns = ET.SubElement(comp, _q("ssd", "Connectors"))
        # SSP 1.0 has no arrays: an FMI 3.0 array is one connector per element (phi[1,2]), as in FMI 2.0.
        # No String connectors: nothing connects them, and OMSimulator cannot import one.
        for v in md.modelVariables:
            if v.causality in ("input", "output", "parameter") and v.type != "String":
                for name, _ in element_names(v):
                    c = ET.SubElement(conns, _q("ssd", "Connector"), {"name": name, "kind": v.causality})
                    ET.SubElement(c, _q("ssc", _TYPES.get(v.type, "Real")))
        params = system.parameters.get(cname, {})
        # A String parameter at its FMU's start value is left out (the FMU has it anyway): hosts
        # that take no String binding (OMSimulator) then run the system as it is.
        strings = {v.name: v.start for v in md.modelVariables if v.type == "String"}
        params = {k: val for k, val in params.items() if not (k in strings and str(val) == strings[k])}
        if params:
            types = {name: v.type for v in md.modelVariables for name, _ in element_names(v)}
            bindings = ET.SubElement(comp, _q("ssd", "ParameterBindings"))
            binding = ET.SubElement(bindings, _q("ssd", "ParameterBinding"))
            values = ET.SubElement(binding, _q("ssd", "ParameterValues"))
            pset = ET.SubElement(values, _q("ssv", "ParameterSet"), {"version": "1.0", "name": cname})
            plist = ET.SubElement(pset, _q("ssv", "Parameters"))
            for pname, value in params.items():
                if pname not in types:
                    raise KeyError(f"component {cname!r} ({Path(fmu).name}) has no variable {pname!r}")
                t = _TYPES.get(types[pname], "Real")
                pe = ET.SubElement(plist, _q("ssv", "Parameter"), {"name": pname})
                text = repr(float(value)) if t == "Real" else (
                    str(int(value)) if t == "Integer" else
                    ("true" if value else "false") if t == "Boolean" else str(value))
                ET.SubElement(pe, _q("ssv", t), {"value": text})
    cs = ET.SubElement(sysel, _q("ssd", "Connections"))
    for c in system.connections:
        ET.SubElement(cs, _q("ssd", "Connection"), {
            "startElement": c.start_element, "startConnector": c.start_connector,
            "endElement": c.end_element, "endConnector": c.end_connector})
    _oms_annotation(sysel, system.step_size)
    if system.stop_time is not None:
        attrs = {"startTime": repr(float(system.start_time or 0.0)), "stopTime": repr(float(system.stop_time))}
        ET.SubElement(root, _q("ssd", "DefaultExperiment"), attrs)
    ET.indent(root)
    xml = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("SystemStructure.ssd", xml)
        for fmu in dict.fromkeys(system.components.values()):
            # stored, not deflated: every run unpacks the SSP, and inflating the FMUs cost more
            # time there than the smaller file saves
            z.write(fmu, f"resources/{Path(fmu).name}", compress_type=zipfile.ZIP_STORED)
    return path


def _oms_annotation(system_element, step_size) -> None:
    """OMSimulator's ``org.openmodelica`` annotation on ``system_element``: run it as a
    weakly coupled system with OMSimulator's fixed-step master at ``step_size`` s."""
    annotations = ET.SubElement(system_element, _q("ssd", "Annotations"))
    annotation = ET.SubElement(annotations, _q("ssc", "Annotation"), {"type": "org.openmodelica"})
    info = ET.SubElement(ET.SubElement(annotation, _q("oms", "Annotations")), _q("oms", "SimulationInformation"))
    ET.SubElement(info, _q("oms", "FixedStepMaster"),
                  {"description": "oms-ma", "stepSize": repr(float(step_size or DEFAULT_STEP))})


def _value(pe):
    """``(SSV type, value text)`` of an ``ssv:Parameter``."""
    for t in ("Real", "Integer", "Boolean", "String", "Enumeration", "Binary"):
        el = pe.find(f"ssv:{t}", NS)
        if el is not None:
            return t, el.get("value")
    raise ValueError("has no value element (ssv:Real, ssv:Integer, ssv:Boolean or ssv:String)")


#: The FMI types an SSV value type may be bound to.
_BINDABLE = {"Real": ("Real", "Float64", "Float32"),
             "Integer": ("Integer", "Enumeration", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32",
                         "Int64", "UInt64"),
             "Boolean": ("Boolean",), "String": ("String",)}
#: Causalities a parameter binding may set (FMI 2.0 and 3.0).
SETTABLE = ("parameter", "input", "structuralParameter")


def bound_value(var, ssv_type: str, text, fmi_version: int = 2):
    """The value of ``text`` (an SSV value of ``ssv_type``) for the variable ``var``
    (:class:`harness.engine.package.Variable`); ``ValueError`` (one line, why) if it does not fit:
    another type, not a settable parameter or input, not finite, out of the type's range or out
    of the variable's declared ``min``/``max``."""
    from .package import INT_RANGES

    if ssv_type not in _BINDABLE:
        raise ValueError(f"ssv:{ssv_type} values are not supported")
    if var.type not in _BINDABLE[ssv_type]:
        raise ValueError(f"an ssv:{ssv_type} value bound to a variable of type {var.type}")
    if var.causality not in SETTABLE or var.variability == "constant":
        raise ValueError(f"is {var.variability} {var.causality}, not a parameter or input that can be set")
    if text is None:
        raise ValueError(f"ssv:{ssv_type} has no value")
    if ssv_type == "Boolean":
        if text.strip() not in ("true", "false", "1", "0"):
            raise ValueError(f"{text!r} is not a Boolean (true or false)")
        return text.strip() in ("true", "1")
    if ssv_type == "String":
        return text
    if ssv_type == "Real":
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"{text!r} is not a number") from None
        if not math.isfinite(value):
            raise ValueError(f"{text!r} is not finite")
    else:
        try:
            value = int(text.strip(), 10)
        except ValueError:
            raise ValueError(f"{text!r} is not an integer") from None
        kind = var.type if var.type != "Enumeration" else ("Int64" if fmi_version == 3 else "Integer")
        low, high = INT_RANGES[kind]
        if not low <= value <= high:
            raise ValueError(f"{value} is out of the range of {var.type} ({low} to {high})")
    if var.minimum is not None and value < var.minimum:
        raise ValueError(f"{text} is below the variable's min = {var.minimum:g}")
    if var.maximum is not None and value > var.maximum:
        raise ValueError(f"{text} is above the variable's max = {var.maximum:g}")
    return value


def _binding_parameters(label, cname, binding, folder, description):
    """``{name: value}`` of one ``ssd:ParameterBinding`` of component ``cname``: its inline
    ``ssd:ParameterValues`` or the ``.ssv`` file its ``source`` names inside the package."""
    from .package import PackageError, parse_xml, resolve_reference

    what = f"a parameter binding of component {cname!r}"
    if binding.get("prefix"):
        raise PackageError(f"{label}: {what}: prefix {binding.get('prefix')!r} is not supported")
    if binding.find("ssd:ParameterMapping", NS) is not None:
        raise PackageError(f"{label}: {what}: parameter mappings are not supported")
    source = binding.get("source")
    if source is not None:
        if binding.get("sourceBase", "SSD") != "SSD":
            raise PackageError(f"{label}: {what}: sourceBase {binding.get('sourceBase')!r} is not supported")
        path = resolve_reference(label, what, source, folder)
        pset = parse_xml(path, f"{label}: member {source!r}")
        if pset.tag != f"{{{NS['ssv']}}}ParameterSet":
            raise PackageError(f"{label}: {what}: source {source!r} is not an ssv:ParameterSet")
        found = pset.findall("ssv:Parameters/ssv:Parameter", NS)
    else:
        found = binding.findall("ssd:ParameterValues/ssv:ParameterSet/ssv:Parameters/ssv:Parameter", NS)
    params = {}
    for pe in found:
        pname = pe.get("name")
        var = description.variables.get(pname)
        if var is None:
            raise PackageError(f"{label}: component {cname!r} has no variable {pname!r} (a parameter binding)")
        try:
            params[pname] = bound_value(var, *_value(pe), fmi_version=description.fmi_version)
        except ValueError as exc:
            raise PackageError(f"{label}: component {cname!r}: parameter {pname!r}: {exc}") from None
    return params


def _check_sources(label, root, folder) -> None:
    """Every ``source`` attribute of the system (components, parameter bindings and mappings,
    signal dictionaries, anything else) names a file inside the package."""
    from .package import PackageError, resolve_reference

    for el in root.iter():
        tag = el.tag.rpartition("}")[2]
        for attr, value in el.attrib.items():
            if attr.rpartition("}")[2] != "source":
                continue
            what = f"{tag} {el.get('name')!r}" if el.get("name") else tag
            if el.get("sourceBase", "SSD") != "SSD":
                raise PackageError(f"{label}: {what}: sourceBase {el.get('sourceBase')!r} is not supported")
            resolve_reference(label, what, value, folder)


def read_ssp(path, extract_to=None) -> SystemDescription:
    """Read an ``.ssp`` received from anyone: checked and extracted into ``extract_to`` (a new
    private folder if None) by :mod:`harness.engine.package`; component paths point into it.

    Raises :class:`harness.engine.package.PackageError` (one line, naming the member or rule) for a
    package that is refused: unsafe members, XML with a DTD or entities, no ``SystemStructure.ssd``,
    a ``source`` (of a component, a parameter binding, a signal dictionary, ...) that is not a
    file inside the package, an FMU that is refused (:func:`harness.engine.package.describe_fmu`),
    a parameter value that does not fit its variable (:func:`bound_value`), a connection to a
    component or variable that does not exist, into something other than an input, between
    variables of different types, or into an input that another connection drives already."""
    from .package import PackageError, describe_fmu, check_xml_members, extract, parse_xml, resolve_source

    path = Path(path)
    label = path.name
    folder = extract(path, extract_to, label=label)
    ssd = folder / "SystemStructure.ssd"
    if not ssd.is_file():
        raise PackageError(f"{label}: has no SystemStructure.ssd at its root (not an SSP package)")
    check_xml_members(folder, label)
    root = parse_xml(ssd, f"{label}: SystemStructure.ssd")
    sysel = root.find("ssd:System", NS)
    elements = None if sysel is None else sysel.find("ssd:Elements", NS)
    if elements is None:
        raise PackageError(f"{label}: SystemStructure.ssd has no ssd:System with ssd:Elements")
    _check_sources(label, root, folder)
    components, parameters, variables = {}, {}, {}
    for comp in elements.findall("ssd:Component", NS):
        cname = comp.get("name")
        if not cname or cname in components:
            raise PackageError(f"{label}: a component has no name, or its name {cname!r} appears twice")
        fmu = resolve_source(label, cname, comp.get("source"), folder)
        description = describe_fmu(fmu, label=f"{label}: {fmu.relative_to(folder.resolve()).as_posix()}")
        variables[cname] = description.variables
        components[cname] = fmu
        params = {}
        for binding in comp.findall("ssd:ParameterBindings/ssd:ParameterBinding", NS):
            params.update(_binding_parameters(label, cname, binding, folder, description))
        parameters[cname] = params
    if not components:
        raise PackageError(f"{label}: SystemStructure.ssd has no components")
    connections, driven = [], {}
    for c in sysel.findall("ssd:Connections/ssd:Connection", NS):
        con = Connection(c.get("startElement"), c.get("startConnector"), c.get("endElement"), c.get("endConnector"))
        text = f"connection {con.start_element}.{con.start_connector} -> {con.end_element}.{con.end_connector}"
        for el, var in ((con.start_element, con.start_connector), (con.end_element, con.end_connector)):
            if el not in components:
                raise PackageError(f"{label}: {text}: no component {el!r}")
            if var not in variables[el]:
                raise PackageError(f"{label}: {text}: component {el!r} has no variable {var!r}")
        start, end = variables[con.start_element][con.start_connector], variables[con.end_element][con.end_connector]
        if end.causality != "input":
            raise PackageError(f"{label}: {text}: {con.end_element}.{con.end_connector} is {end.causality}, "
                               "not an input")
        if _kind(start.type) != _kind(end.type):
            raise PackageError(f"{label}: {text}: joins a {start.type} to a {end.type}")
        key = (con.end_element, con.end_connector)
        if key in driven:
            raise PackageError(f"{label}: {text}: {con.end_element}.{con.end_connector} is driven twice "
                               f"(also by {driven[key]})")
        driven[key] = f"{con.start_element}.{con.start_connector}"
        connections.append(con)
    de = root.find("ssd:DefaultExperiment", NS)
    try:
        start = float(de.get("startTime", 0.0)) if de is not None else 0.0
        stop = float(de.get("stopTime")) if de is not None and de.get("stopTime") else None
    except ValueError as exc:
        raise PackageError(f"{label}: ssd:DefaultExperiment: {exc}") from None
    if not math.isfinite(start) or (stop is not None and not math.isfinite(stop)):
        raise PackageError(f"{label}: ssd:DefaultExperiment: startTime and stopTime must be finite")
    return SystemDescription(root.get("name"), components, parameters, connections, start, stop,
                             package=label)


def _kind(fmi_type: str) -> str:
    """The kind of value an FMI type holds (Real, Integer, Boolean, String, ...)."""
    return next((k for k, types in _BINDABLE.items() if fmi_type in types), fmi_type)
