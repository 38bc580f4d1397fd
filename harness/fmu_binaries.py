"""What a built FMU gets after pythonfmu or pythonfmu3 made it: the FMI guard in front of the
builder's library, the runtime file the guard reads, only this platform's binaries, and the
model description's capability flags set right.

:func:`install_guard` makes the guard of :mod:`harness.engine.native` the FMU's Linux binary,
with pythonfmu's export library beside it as ``pythonfmu-export.so``, and writes
``resources/flexarm_runtime.txt`` (:func:`runtime_description`): the Python environment the FMU
was built from (:func:`python_environment`), which the guard loads in a host that has no Python of
its own, and (FMI 2.0) the model description's variables. Without a C compiler the FMU keeps
pythonfmu's binary, and the build says so (:class:`GuardMissingWarning`).
:func:`keep_only_platform` drops the binaries built without the guard,
:func:`set_model_description_flags` corrects ``needsExecutionTool``, and :func:`_check_binaries`
refuses an FMU the builder made without any binary. Every change rewrites the archive under a
temporary name, then renames it.
"""
from __future__ import annotations

import os
import site
import sys
import sysconfig
import tempfile
import warnings
import zipfile
from pathlib import Path

import pythonfmu.builder  # the installed package, before any FMU's embedded copy (see harness.engine.fmu_instance)


class GuardMissingWarning(UserWarning):
    """An FMU was built with pythonfmu's own binary: no FMI guard, and a native host needs
    ``LD_PRELOAD`` of libpython (see docs/interop.md)."""


#: The Python the FMUs were built from, for a host without Python (read by the guard).
def python_environment() -> dict:
    """``{"executable", "libpython", "home", "site"}`` of this interpreter; ``libpython`` is ""
    for a Python without a shared library."""
    libdir, soname = sysconfig.get_config_var("LIBDIR") or "", sysconfig.get_config_var("INSTSONAME") or ""
    lib = Path(libdir) / soname if libdir and soname else None
    sites = list(site.getsitepackages())
    user = site.getusersitepackages() if site.ENABLE_USER_SITE else None
    if user and os.path.isdir(user):
        sites.append(user)
    return {"executable": sys.executable,
            "libpython": str(lib) if lib is not None and lib.is_file() and sysconfig.get_config_var("Py_ENABLE_SHARED")
            else "",
            "home": sys.base_prefix, "site": [d for d in sites if os.path.isdir(d)]}


def runtime_description(model_description_xml: bytes) -> str:
    """``resources/flexarm_runtime.txt`` for a model description: GUID (FMI 3.0: the
    instantiation token), the build's Python, and (FMI 2.0, whose guard checks every argument)
    every variable (value reference, type, causality, variability, name), tab-separated."""
    from fmpy import read_model_description

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "modelDescription.xml"
        path.write_bytes(model_description_xml)
        md = read_model_description(str(path), validate=False)
    env = python_environment()
    lines = ["flexarm-runtime\t1", f"guid\t{md.guid}", f"python\texecutable\t{env['executable']}",
             f"python\tlibpython\t{env['libpython']}", f"python\thome\t{env['home']}"]
    lines += [f"python\tsite\t{d}" for d in env["site"]]
    if not str(md.fmiVersion).startswith("2"):
        return "\n".join(lines) + "\n"
    for v in md.modelVariables:
        kind = {"Real": "R", "Integer": "I", "Enumeration": "I", "Boolean": "B", "String": "S"}[v.type]
        lines.append(f"var\t{v.valueReference}\t{kind}\t{v.causality or 'local'}\t"
                     f"{v.variability or 'continuous'}\t{v.name}")
    return "\n".join(lines) + "\n"


def install_guard(fmu: Path) -> bool:
    """Make the FMI guard the Linux binary of the pythonfmu FMU ``fmu`` (rewritten in place).

    Returns False, with a :class:`GuardMissingWarning`, when there is no C compiler (or no
    guard for this platform): the FMU then keeps pythonfmu's binary."""
    from harness.engine import native

    try:
        guard = native.guard_library()
    except (native.CompilerNotFound, RuntimeError) as exc:
        warnings.warn(f"{fmu.name}: built with pythonfmu's own binary, without the FMI guard ({exc}); "
                      "a host without Python then needs LD_PRELOAD of libpython", GuardMissingWarning, stacklevel=3)
        return False
    plat = native.FMI_PLATFORM
    tmp = fmu.with_name(fmu.name + ".tmp")
    with zipfile.ZipFile(fmu) as src:
        md_xml = src.read("modelDescription.xml")
        from fmpy import read_model_description

        ident = read_model_description(str(fmu), validate=False).coSimulation.modelIdentifier
        binary = f"binaries/{plat}/{ident}.so"
        names = src.namelist()
        if binary not in names:  # pythonfmu has no binary for this platform: nothing to guard
            return False
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as dst:
            for info in src.infolist():
                data = src.read(info)
                if info.filename == binary:
                    dst.writestr(f"binaries/{plat}/pythonfmu-export.so", data)
                else:
                    dst.writestr(info, data)
            dst.write(guard, binary)
            dst.writestr("resources/flexarm_runtime.txt", runtime_description(md_xml))
    os.replace(tmp, fmu)
    return True


def keep_only_platform(fmu: Path, platform: str) -> list:
    """Remove from ``fmu`` (in place) the binaries of every platform but ``platform``, and return
    their names. The builders also pack their own Windows library (``binaries/win64``,
    ``binaries/x86_64-windows``), built without the guard and so without its guarantees
    (docs/interop.md): an FMU without it says plainly that it does not run there."""
    with zipfile.ZipFile(fmu) as src:
        drop = [n for n in src.namelist() if n.startswith("binaries/") and not n.startswith(f"binaries/{platform}/")]
        if not drop:
            return []
        tmp = fmu.with_name(fmu.name + ".tmp")
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as dst:
            for info in src.infolist():
                if info.filename not in drop:
                    dst.writestr(info, src.read(info))
    os.replace(tmp, fmu)
    return drop


#: Capability flags the builders get wrong for these FMUs: pythonfmu and pythonfmu3 declare
#: ``needsExecutionTool="true"``, which the standard means for an FMU that is only a front to
#: another tool that must run beside it. These FMUs carry their model (``resources/fmu_src``) and
#: load their Python runtime themselves, as any FMU loads the libraries it links; hosts that
#: cannot serve an execution tool (PyFMI) refuse an FMU that claims to need one.
MODEL_DESCRIPTION_FLAGS = {"needsExecutionTool": "false"}


def set_model_description_flags(fmu: Path, flags=None) -> None:
    """Rewrite the ``CoSimulation`` attributes ``flags`` (default :data:`MODEL_DESCRIPTION_FLAGS`)
    in the model description of ``fmu`` (FMI 2.0 or 3.0), in place; everything else is kept
    byte for byte."""
    import re

    flags = MODEL_DESCRIPTION_FLAGS if flags is None else flags
    with zipfile.ZipFile(fmu) as src:
        xml = src.read("modelDescription.xml").decode("utf-8")
        match = re.search(r"<CoSimulation\b[^>]*>", xml)
        if match is None:
            raise RuntimeError(f"{fmu.name}: its model description has no CoSimulation element")
        tag = match.group(0)
        for key, value in flags.items():
            attr = f'{key}="{value}"'
            tag, n = re.subn(rf'\b{key}="[^"]*"', attr, tag)
            if n == 0:
                tag = tag.replace("<CoSimulation", f"<CoSimulation {attr}", 1)
        xml = xml[:match.start()] + tag + xml[match.end():]
        tmp = fmu.with_name(fmu.name + ".tmp")
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as dst:
            for info in src.infolist():
                dst.writestr(info, xml.encode("utf-8") if info.filename == "modelDescription.xml" else src.read(info))
    os.replace(tmp, fmu)


def _check_binaries(fmu: Path, builder=pythonfmu.builder) -> None:
    """Refuse an FMU built without a binary (what pythonfmu and pythonfmu3 do when the process
    imported an FMU's embedded copy of them instead of the installed package; ``builder`` is the
    builder module that made it)."""
    with zipfile.ZipFile(fmu) as z:
        if not any(n.startswith("binaries/") and n.endswith((".so", ".dll", ".dylib")) for n in z.namelist()):
            fmu.unlink()
            raise RuntimeError(f"{fmu.name}: {builder.__name__.split('.')[0]} made no binaries (its builder runs "
                               f"from {Path(builder.__file__).parent}, not the installed package)")
