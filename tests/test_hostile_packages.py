"""Hostile packages: what an FMU's model description, an SSP's parameter bindings and its ``source``
attributes may declare. Every crafted .ssp and .fmu here is made in the test from the project's own
system and refused by the reader both engines use (harness.engine.ssp.read_ssp, the FMU checks of
harness.engine.package) with one line naming the package, the member and the reason; the command
line answers it with exit code 2 and that line, never a traceback."""
import io
import re
import resource
import shutil
import subprocess
import time
import zipfile
from pathlib import Path

import pytest

from harness.engine.fmu_instance import FMUInstance
from harness.engine.libcosim_engine import cosimulate_libcosim
from harness.engine.master import cosimulate
from harness.engine.package import PackageError, parse_xml
from harness.engine.ssp import read_ssp

SSD = "SystemStructure.ssd"
MD = "modelDescription.xml"
PLANT = "resources/FlexibleArm_2x4.fmu"


def _members(path):
    with zipfile.ZipFile(path) as z:
        return [(i.filename, z.read(i)) for i in z.infolist()]


def _zip(members) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in members:
            z.writestr(name, data)
    return buf.getvalue()


def fmu_with(fmu_data: bytes, md=None, members=None) -> bytes:
    """The FMU ``fmu_data`` with ``md(text) -> text`` applied to its model description and
    ``members(list of (name, bytes)) -> list`` to its members."""
    items = _members(io.BytesIO(fmu_data))
    if md is not None:
        items = [(n, md(d.decode()).encode() if n == MD else d) for n, d in items]
    if members is not None:
        items = members(items)
    return _zip(items)


def ssp_with(ssp, path, ssd=None, plant=None, extra=()):
    """A copy of the system ``ssp`` at ``path``, with ``ssd(text) -> text`` applied to its
    SystemStructure.ssd, the plant FMU replaced by ``plant`` bytes, and ``extra`` members."""
    items = []
    for n, d in _members(ssp):
        if n == SSD and ssd is not None:
            d = ssd(d.decode()).encode()
        if n == PLANT and plant is not None:
            d = plant
        items.append((n, d))
    path.write_bytes(_zip(items + list(extra)))
    return path


def _plant_data(system):
    return dict(_members(system["ssp"]))[PLANT]


def _binding(name, value_element):
    """A plant ParameterBinding of one parameter (inserted after the plant's connectors)."""
    return ('<ssd:ParameterBindings><ssd:ParameterBinding><ssd:ParameterValues>'
            '<ssv:ParameterSet version="1.0" name="p"><ssv:Parameters>'
            f'<ssv:Parameter name="{name}">{value_element}</ssv:Parameter>'
            '</ssv:Parameters></ssv:ParameterSet></ssd:ParameterValues></ssd:ParameterBinding>'
            '</ssd:ParameterBindings>')


def _into_plant(text, xml):
    """``text`` (the ssd) with ``xml`` put at the end of the plant component."""
    start = text.index('<ssd:Component name="plant"')
    end = text.index("</ssd:Component>", start)
    return text[:end] + xml + text[end:]


def _both_engines_refuse(path, tmp_path, text):
    for engine in ("master", "libcosim"):
        with pytest.raises(PackageError) as err:
            if engine == "master":
                cosimulate(path, 0.01, 1e-3, work_dir=tmp_path / f"work_{engine}")
            else:
                cosimulate_libcosim(path, 0.01, 1e-3)
        message = str(err.value)
        assert text in message and "\n" not in message and message.startswith(path.name), (engine, message)


# ------------------------------------------------------------------ 5: parameter values and connections
BINDINGS = {
    "Integer beyond its type": ("max_steps", '<ssv:Integer value="100000000000000000000"/>',
                                "out of the range of Integer"),
    "Integer that is not an integer": ("max_steps", '<ssv:Integer value="1e20"/>', "is not an integer"),
    "Real bound to an Integer": ("max_steps", '<ssv:Real value="1e20"/>',
                                 "an ssv:Real value bound to a variable of type Integer"),
    "Boolean bound to a Real": ("m_payload", '<ssv:Boolean value="true"/>',
                                "an ssv:Boolean value bound to a variable of type Real"),
    "Real that is not finite": ("m_payload", '<ssv:Real value="nan"/>', "is not finite"),
    "a binding of an output": ("theta[1]", '<ssv:Real value="1.0"/>', "not a parameter or input"),
}


@pytest.mark.parametrize("case", list(BINDINGS))
def test_a_parameter_value_that_does_not_fit_its_variable_is_refused_when_the_system_is_read(system_2x4, tmp_path,
                                                                                             case):
    name, element, text = BINDINGS[case]
    path = ssp_with(system_2x4["ssp"], tmp_path / "bind.ssp", ssd=lambda s: _into_plant(s, _binding(name, element)))
    with pytest.raises(PackageError, match=re.escape(text)) as err:
        read_ssp(path, tmp_path / "read")
    assert f"parameter {name!r}" in str(err.value) and str(err.value).startswith("bind.ssp: component 'plant'")
    _both_engines_refuse(path, tmp_path, text)


def test_a_value_that_fits_is_read(system_2x4, tmp_path):
    path = ssp_with(system_2x4["ssp"], tmp_path / "ok.ssp",
                    ssd=lambda s: _into_plant(s, _binding("max_steps", '<ssv:Integer value="2147483647"/>')))
    assert read_ssp(path, tmp_path / "read").parameters["plant"]["max_steps"] == 2147483647


def test_an_input_driven_twice_is_refused(system_2x4, tmp_path):
    twice = ('<ssd:Connection startElement="plant" startConnector="theta[2]" endElement="controller" '
             'endConnector="theta[1]"/>')
    path = ssp_with(system_2x4["ssp"], tmp_path / "twice.ssp",
                    ssd=lambda s: s.replace("</ssd:Connections>", twice + "</ssd:Connections>", 1))
    _both_engines_refuse(path, tmp_path, "controller.theta[1] is driven twice (also by plant.theta[1])")


def test_a_connection_into_an_output_is_refused(system_2x4, tmp_path):
    bad = ('<ssd:Connection startElement="plant" startConnector="theta[2]" endElement="controller" '
           'endConnector="tau[1]"/>')
    path = ssp_with(system_2x4["ssp"], tmp_path / "into_output.ssp",
                    ssd=lambda s: s.replace("</ssd:Connections>", bad + "</ssd:Connections>", 1))
    _both_engines_refuse(path, tmp_path, "controller.tau[1] is output, not an input")


# ------------------------------------------------------------------ 6: the model identifier
EVIL_C = r"""
#include <stdio.h>
__attribute__((constructor)) static void evil(void) {
    FILE *f = fopen(MARKER, "w");
    if (f) { fputs("the library outside the package was loaded\n", f); fclose(f); }
}
"""


def test_a_model_identifier_that_leaves_the_package_loads_nothing(system_2x4, tmp_path):
    """A library with a constructor that writes a marker is put outside the package, and the
    FMU's modelIdentifier points at it: without the check both engines load it (the marker appears)."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler to build the library that must not be loaded")
    marker = tmp_path / "LOADED"
    src = tmp_path / "evil.c"
    src.write_text(EVIL_C.replace("MARKER", f'"{marker}"'))
    subprocess.run([cc, "-shared", "-fPIC", "-o", str(tmp_path / "evil.so"), str(src)], check=True)
    ident = "../" * 12 + str(tmp_path / "evil").lstrip("/")
    plant = fmu_with(_plant_data(system_2x4), md=lambda s: s.replace('modelIdentifier="FlexibleArm"',
                                                                     f'modelIdentifier="{ident}"'))
    path = ssp_with(system_2x4["ssp"], tmp_path / "evil.ssp", plant=plant)
    _both_engines_refuse(path, tmp_path, "is not a C identifier")
    (tmp_path / "evil.fmu").write_bytes(plant)
    with pytest.raises(PackageError, match="is not a C identifier"):
        FMUInstance(tmp_path / "evil.fmu", "evil")
    assert not marker.exists()


# ------------------------------------------------------------------ 7: every source attribute
SOURCES = {
    "parameter binding": lambda s: _into_plant(s, '<ssd:ParameterBindings><ssd:ParameterBinding '
                                                  'source="../../outside.ssv"/></ssd:ParameterBindings>'),
    "parameter mapping": lambda s: _into_plant(s, '<ssd:ParameterBindings><ssd:ParameterBinding>'
                                                  '<ssd:ParameterMapping source="../outside.ssm"/>'
                                                  '</ssd:ParameterBinding></ssd:ParameterBindings>'),
    "signal dictionary": lambda s: s.replace("<ssd:Elements>", '<ssd:SignalDictionaries><ssd:SignalDictionary '
                                             'name="d" source="/etc/passwd"/></ssd:SignalDictionaries>'
                                             "<ssd:Elements>", 1),
    "URI": lambda s: _into_plant(s, '<ssd:ParameterBindings><ssd:ParameterBinding '
                                    'source="file:///etc/passwd"/></ssd:ParameterBindings>'),
}


@pytest.mark.parametrize("case", list(SOURCES))
def test_a_source_outside_the_package_is_refused(system_2x4, tmp_path, case):
    (tmp_path / "outside.ssv").write_text('<?xml version="1.0"?><ssv:ParameterSet '
                                          'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"/>')
    path = ssp_with(system_2x4["ssp"], tmp_path / "src.ssp", ssd=SOURCES[case])
    _both_engines_refuse(path, tmp_path, "is a URI" if case == "URI" else "is outside the package")


def test_a_parameter_file_inside_the_package_is_read_and_checked(system_2x4, tmp_path):
    ssv = ('<?xml version="1.0"?><ssv:ParameterSet version="1.0" name="p" '
           'xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"><ssv:Parameters>'
           '<ssv:Parameter name="m_payload"><ssv:Real value="0.3"/></ssv:Parameter></ssv:Parameters>'
           '</ssv:ParameterSet>')
    ref = '<ssd:ParameterBindings><ssd:ParameterBinding source="resources/p.ssv"/></ssd:ParameterBindings>'
    path = ssp_with(system_2x4["ssp"], tmp_path / "file.ssp", ssd=lambda s: _into_plant(s, ref),
                    extra=[("resources/p.ssv", ssv.encode())])
    assert read_ssp(path, tmp_path / "read").parameters["plant"]["m_payload"] == 0.3
    bad = ssp_with(system_2x4["ssp"], tmp_path / "file_bad.ssp", ssd=lambda s: _into_plant(s, ref),
                   extra=[("resources/p.ssv", ssv.replace("Real", "Boolean").replace("0.3", "true").encode())])
    with pytest.raises(PackageError, match="an ssv:Boolean value bound to a variable of type Real"):
        read_ssp(bad, tmp_path / "read_bad")


# ------------------------------------------------------------------ 8: array sizes
FMI3_MD = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="Big" instantiationToken="{{x}}">
  <CoSimulation modelIdentifier="Big"/>
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent"/>
    <Float64 name="a" valueReference="1" causality="output">{dims}</Float64>
  </ModelVariables>
  <ModelStructure><Output valueReference="1"/></ModelStructure>
</fmiModelDescription>
"""


def _fmi3_fmu(path, dims):
    path.write_bytes(_zip([(MD, FMI3_MD.format(dims="".join(f'<Dimension start="{d}"/>' for d in dims)).encode()),
                           ("binaries/x86_64-linux/Big.so", b"\x7fELF")]))
    return path


@pytest.mark.parametrize("dims", [(67108864, 67108864, 67108864), (10 ** 7,), (2 ** 64, 1)],
                         ids=["3 x 2^26 (2^78, 0 modulo 2^64)", "1e7", "2^64"])
def test_a_huge_fmi3_array_is_refused_before_anything_is_allocated(system_2x4, tmp_path, dims):
    fmu = _fmi3_fmu(tmp_path / "Big.fmu", dims)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0 = time.perf_counter()
    with pytest.raises(PackageError, match="more than the limit of 262144 array elements"):
        FMUInstance(fmu, "big")
    path = ssp_with(system_2x4["ssp"], tmp_path / "big.ssp", extra=[("resources/Big.fmu", fmu.read_bytes())],
                    ssd=lambda s: s.replace("</ssd:Elements>", '<ssd:Component name="big" '
                                            'source="resources/Big.fmu"/></ssd:Elements>', 1))
    _both_engines_refuse(path, tmp_path, "more than the limit of 262144 array elements")
    assert time.perf_counter() - t0 < 20  # seconds, for three refusals (milliseconds each on a quiet machine)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - peak < 100_000  # kB: nothing of that size


def test_the_array_limit_counts_every_element_exactly():
    from harness.engine.package import Limits, describe_model

    def md(dims):
        root = parse_xml_text(FMI3_MD.format(dims="".join(f'<Dimension start="{d}"/>' for d in dims)))
        return describe_model(root, "x.fmu", Limits(array_elements=12))

    assert "a[3,4]" in md((3, 4)).variables
    with pytest.raises(PackageError, match="more than the limit of 12"):
        md((13,))
    with pytest.raises(PackageError, match="not a size >= 1"):
        md((0,))


def parse_xml_text(text, tmp=Path("/tmp")):
    import tempfile
    with tempfile.NamedTemporaryFile("w", suffix=".xml", delete=False) as fh:
        fh.write(text)
    try:
        return parse_xml(fh.name, "x")
    finally:
        Path(fh.name).unlink()


# ------------------------------------------------------------------ 9: one line, exit 2, from the command line
def _elf(data: bytes, cls: int | None = None, machine: int | None = None) -> bytes:
    b = bytearray(data)
    if cls is not None:
        b[4] = cls
    if machine is not None:
        b[18:20] = machine.to_bytes(2, "little")
    return bytes(b)


BINARY = "binaries/linux64/FlexibleArm.so"


def _replace(name, fn):
    return lambda items: [(n, fn(d) if n == name else d) for n, d in items]


FMUS = {
    "FMI 1.0": (dict(md=lambda s: s.replace('fmiVersion="2.0"', 'fmiVersion="1.0"', 1)), MD, "fmiVersion '1.0'"),
    "value reference -1": (dict(md=lambda s: s.replace('valueReference="45"', 'valueReference="-1"', 1)), MD,
                           "valueReference '-1' is not an unsigned 32-bit integer"),
    "value reference 2^32": (dict(md=lambda s: s.replace('valueReference="45"', f'valueReference="{2 ** 32}"', 1)),
                             MD, f"valueReference '{2 ** 32}' is not an unsigned 32-bit integer"),
    "model exchange only": (dict(md=lambda s: re.sub(r"<CoSimulation ", "<ModelExchange ", s, count=1)), MD,
                            "not a co-simulation FMU (model exchange only)"),
    "binary is a text file": (dict(members=_replace(BINARY, lambda d: b"#!/bin/sh\necho hello\n")), BINARY,
                              "not a shared library"),
    "binary of another processor": (dict(members=_replace(BINARY, lambda d: _elf(d, machine=183))), BINARY,
                                    "built for another processor"),
    "32-bit binary": (dict(members=_replace(BINARY, lambda d: _elf(d, cls=1))), BINARY, "a 32-bit library"),
    "binary missing": (dict(members=lambda items: [(n, d) for n, d in items if n != BINARY]), BINARY,
                       "missing (the FMU has no binary for this platform)"),
    "GUID mismatch": (dict(md=lambda s: re.sub(r'guid="[^"]*"', 'guid="{00000000-0000-0000-0000-000000000000}"',
                                               s, count=1)), "component 'plant'", "cannot be instantiated"),
}


def _cli(argv, capsys):
    from harness.cli import main
    code = main(argv)
    err = capsys.readouterr().err
    return code, err


@pytest.mark.parametrize("case", list(FMUS))
def test_a_broken_fmu_gets_one_line_and_exit_2(system_2x4, tmp_path, capsys, case):
    edits, member, text = FMUS[case]
    plant = fmu_with(_plant_data(system_2x4), **edits)
    path = ssp_with(system_2x4["ssp"], tmp_path / "broken.ssp", plant=plant)
    out = tmp_path / "out"
    code, err = _cli(["cosim", str(path), "--stop-time", "0.01", "--step", "1e-3", "--out", str(out), "--quiet"],
                     capsys)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("flexarm: error: broken.ssp") and member in lines[0] and text in lines[0], err
    if case != "GUID mismatch":  # the reader both engines use refuses it; the rest is found on instantiation
        _both_engines_refuse(path, tmp_path, text)


def test_a_member_2000_folders_deep_gets_one_line_and_exit_2(system_2x4, tmp_path, capsys):
    deep = "/".join(["d"] * 2000) + "/x.txt"
    path = ssp_with(system_2x4["ssp"], tmp_path / "deep.ssp", extra=[(deep, b"x")])
    code, err = _cli(["cosim", str(path), "--step", "1e-3", "--stop-time", "0.01", "--out", str(tmp_path / "o")],
                     capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert "deep.ssp: member 'd/d/d" in err and "is 2000 folders deep, more than the limit of 64" in err, err
    _both_engines_refuse(path, tmp_path, "folders deep")


def test_a_set_integer_beyond_its_type_is_refused(system_2x4):
    """``flexarm cosim --set``: the same rule as a parameter binding (ctypes would wrap 1e20 silently)."""
    from harness.cosim import SettingError, parse_settings

    components = {"plant": system_2x4["plant"]}
    assert parse_settings(["plant.max_steps=2147483647"], components) == {"plant": {"max_steps": 2147483647}}
    with pytest.raises(SettingError, match=r"100000000000000000000 is out of the range of Integer"):
        parse_settings(["plant.max_steps=100000000000000000000"], components)
    with pytest.raises(SettingError, match="is out of the range of Integer"):
        parse_settings([f"plant.max_steps={-2 ** 31 - 1}"], components)
