"""The Linux binary of the FMI 3.0 twins: pythonfmu3's export library with the statuses FMI 3.0 needs.

pythonfmu3 (0.3.4) ships its C++ export library prebuilt. Its ``fmi3EnterInitializationMode``
drops ``startTime``, and its setters answer fmi3OK whatever the slave did: a slave can only log
a refusal, or raise, which is fmi3Fatal and frees the Python instance. :func:`fmi3_library`
rebuilds that library from the sources pythonfmu3 installs (``pythonfmu3/pythonfmu-export``),
with these changes (:data:`EDITS`), and :func:`install_fmi3_binary` puts it in an FMU behind the
FMI 3.0 guard (``native/fmi3_guard.c``, see below):

* ``fmi3EnterInitializationMode`` calls the slave's ``setup_experiment(startTime)`` first;
* ``setup_experiment``, ``enter_initialization_mode``, ``exit_initialization_mode``, the setters
  (``fmi3SetFloat64``, ...) and ``fmi3SetFMUState``: a Python method that returns ``False``
  makes the call answer fmi3Error (the slave logged why, and changed nothing);
* the getters answer fmi3Error when the slave returns ``None`` or a number of values other
  than ``nValues`` (pythonfmu3 reads past the end of the list);
* ``fmi3SetString`` passes its ``nValues`` strings (pythonfmu3 makes a list of ``nvr`` items and
  leaves the rest empty when they differ), and answers fmi3Error for a NULL string or one that is
  not UTF-8 (pythonfmu3 hands Python a list with an empty item, which ends the host process);
* the functions pythonfmu3 does not implement (``fmi3GetFloat32``, ``fmi3GetClock``, ...) answer
  fmi3Error, and ``fmi3InstantiateScheduledExecution`` NULL (pythonfmu3 throws a C++ exception out
  of them, which ends the host process);
* an instantiation that fails (a resource folder without the slave, a slave module that does not
  import) answers NULL: pythonfmu3 keeps the interpreter's lock when it gives up there (the next
  Python call of a Python host waits for ever) or goes on with the module it could not import, and
  may release a reference it never took;
* every slave instance gets the attribute ``binary_reports_errors = True``, so the slave knows
  that a ``None`` from a getter is an fmi3Error here (with pythonfmu3's own binary it would not be).

The FMU's binary is the guard, which a host loads; it carries the library beside it as
``binaries/<platform>/pythonfmu3-export.so``, loads Python in a host without it, and forwards a
call to the library only once the FMI 3.0 state machine allows it and its instance and FMU state
handles have been checked (a call out of order, or with a freed or garbage handle, answers
fmi3Error instead of reaching the library; see ``native/fmi3_guard.c``). Without a C compiler for
the guard, the library itself is the binary and the build says so (:class:`Fmi3BinaryWarning`).

The library is compiled with a C++ compiler (``FLEXARM_CXX``, else ``c++``, ``g++`` or ``clang++``
on the PATH, else ``zig c++`` from the ``ziglang`` package) once per source, compiler and Python,
and cached beside the FMI 2.0 guard (:func:`harness.engine.native.cache_dir`). Without a compiler, or
for sources these edits do not fit (another pythonfmu3), the FMU keeps pythonfmu3's own binary
and the build says so (:class:`Fmi3BinaryWarning`).
"""
from __future__ import annotations

import hashlib
import os
import platform
import re
import subprocess
import sysconfig
import tempfile
import warnings
import zipfile
from pathlib import Path

#: The FMI 3.0 platform folder of this machine (None: pythonfmu3's binary is kept).
FMI3_PLATFORM = {("Linux", "x86_64"): "x86_64-linux", ("Linux", "aarch64"): "aarch64-linux"}.get(
    (platform.system(), platform.machine()))

_REFUSE = ('        if ({obj} == Py_False) {{\n'
           '            Py_DECREF({obj});\n'
           '            clearLogBuffer();\n'
           '            PyGILState_Release(gilState);\n'
           '            throw std::runtime_error("{what} refused (the message before says why)");\n'
           '        }}\n')
_WRONG_COUNT = ('        if (refs == Py_None || !PyList_Check(refs) || PyList_Size(refs) != static_cast<Py_ssize_t>(nValues)) {{\n'
                '            Py_DECREF(refs);\n'
                '            clearLogBuffer();\n'
                '            PyGILState_Release(gilState);\n'
                '            throw std::runtime_error("{what}: no values read (the variables do not hold nValues values, '
                'or the message before says why)");\n'
                '        }}\n')
_CALL_SITE = r'(handle_py_exception\("\[{name}\] PyObject_CallMethod", gilState\);\n\s*\}}\n)'

#: ``(file, pattern, replacement, expected number of matches)``: regular expressions on the sources.
EDITS = [
    ("cppfmu/fmi_functions.cpp",
     r"fmi3Status fmi3EnterInitializationMode\(fmi3Instance c, fmi3Boolean, fmi3Float64, fmi3Float64, "
     r"fmi3Boolean, fmi3Float64\)\n\{\n(\s*const auto component = reinterpret_cast<Component\*>\(c\);\n\s*try \{\n)"
     r"(\s*)(component->slave->EnterInitializationMode\(\);)",
     r"fmi3Status fmi3EnterInitializationMode(fmi3Instance c, fmi3Boolean toleranceDefined, fmi3Float64 tolerance, "
     r"fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)\n{\n\1"
     r"\2component->slave->SetupExperiment(toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime);\n\2\3", 1),
    ("cppfmu/fmi_functions.cpp", r'#define NOT_IMPLEMENTED throw std::logic_error\([^\n]*\)\n',
     '#define NOT_IMPLEMENTED return fmi3Error\n', 1),
    ("cppfmu/fmi_functions.cpp", r'(\{\n)\s*throw std::logic_error\("Unsupported FMU instance type requested[^\n]*\n',
     r'\1    return nullptr;  // only co-simulation is supported\n', 1),
    ("pythonfmu/PySlaveInstance.cpp", r'( *)PyList_SetItem\(refs, i, Py_BuildValue\("s", values\[i\]\)\);\n',
     lambda m: m.group(1).join(["", "PyObject* s = values[i] == nullptr ? nullptr\n",
                                "    : PyUnicode_DecodeUTF8(values[i], static_cast<Py_ssize_t>(std::strlen(values[i])), \"strict\");\n",
                                "if (s == nullptr) {\n",
                                "    PyErr_Clear();\n",
                                "    Py_DECREF(vrs);\n",
                                "    Py_DECREF(refs);\n",
                                "    PyGILState_Release(gilState);\n",
                                "    throw std::runtime_error(\"setString: a value is NULL or not UTF-8 (nothing was set)\");\n",
                                "}\n",
                                "PyList_SetItem(refs, i, s);\n"]), 1),
    ("pythonfmu/PySlaveInstance.cpp", r"#include <fstream>\n", "#include <cstring>\n#include <fstream>\n", 1),
    ("pythonfmu/PySlaveInstance.hpp", r"PyObject\* pClass_;", "PyObject* pClass_{};", 1),
    ("pythonfmu/PySlaveInstance.cpp", r' *PyErr_Print\(\);\n( *handle_py_exception\("\[ctor\] PyImport_ImportModule")',
     r"\1", 1),
    ("pythonfmu/PySlaveInstance.cpp", r'(cleanPyObject\(\);\n)(\s*)(throw cppfmu::FatalError\("Unable to find class)',
     r"\1\2PyGILState_Release(gilState);\n\2\3", 1),
    ("pythonfmu/PySlaveInstance.cpp",
     r'(    pMessages_ = PyObject_CallMethod\(pInstance_, "_get_log_queue", nullptr\);\n)',
     r'\1    if (PyObject_SetAttrString(pInstance_, "binary_reports_errors", Py_True) != 0) {\n'
     r'        PyErr_Clear();\n    }\n', 1),
    ("pythonfmu/PySlaveInstance.cpp", r"(PyObject\* vrs = PyList_New\(nvr\);\n\s*)PyObject\* refs = PyList_New\(nvr\);",
     r"\1PyObject* refs = PyList_New(nValues);", 1),
]
for _name in ("setupExperiment", "enterInitializationMode", "exitInitializationMode", "setFloat64", "setInt32",
              "setInt64", "setUInt64", "setBoolean", "setString", "_set_fmu_state"):
    EDITS.append(("pythonfmu/PySlaveInstance.cpp", _CALL_SITE.format(name=_name),
                  lambda m, n=_name: m.group(1) + _REFUSE.format(obj="f", what=n), 1))
for _name in ("getFloat64", "getInt32", "getInt64", "getUInt64", "getBoolean", "getString"):
    EDITS.append(("pythonfmu/PySlaveInstance.cpp", _CALL_SITE.format(name=_name),
                  lambda m, n=_name: m.group(1) + _WRONG_COUNT.format(what=n), 1))
SOURCES = ("cppfmu/cppfmu_cs.cpp", "cppfmu/fmi_functions.cpp", "pythonfmu/PySlaveInstance.cpp")


class Fmi3BinaryWarning(UserWarning):
    """An FMI 3.0 FMU was built with pythonfmu3's own binary (see the module's description)."""


def export_sources() -> Path:
    """The ``src`` folder of the installed pythonfmu3's export library."""
    import pythonfmu3

    return Path(pythonfmu3.__file__).resolve().parent / "pythonfmu-export" / "src"


def patched_sources(src: Path | None = None) -> dict:
    """``{relative path: text}`` of the export library's files with :data:`EDITS` applied.

    Raises ``RuntimeError`` if an edit does not match as often as expected (other sources)."""
    src = Path(src or export_sources())
    texts = {}
    for path in sorted(src.rglob("*")):
        if path.is_file() and path.suffix in (".cpp", ".hpp", ".h"):
            texts[path.relative_to(src).as_posix()] = path.read_text()
    missing = sorted({name for name, *_ in EDITS} - set(texts) | set(SOURCES) - set(texts))
    if missing:
        raise RuntimeError(f"pythonfmu3's export library sources are not installed in {src} ({', '.join(missing)})")
    for name, pattern, repl, count in EDITS:
        text, n = re.subn(pattern, repl, texts[name])
        if n != count:
            raise RuntimeError(f"pythonfmu3's {name} is not the one flexarm knows ({pattern[:60]!r}... matched {n} "
                               f"times, not {count})")
        texts[name] = text
    return texts


def cxx_compiler() -> list[str]:
    """The C++ compiler command (``harness.engine.native.find_compiler``): ``FLEXARM_CXX``, else
    ``c++``, ``g++`` or ``clang++`` on the PATH, else ``zig c++`` (last: it takes about 65 s here
    for this library, the system's about 6 s); ``CompilerNotFound`` if there is none."""
    from harness.engine.native import find_compiler

    return find_compiler("FLEXARM_CXX", "c++", ("c++", "g++", "clang++"), False,
                         "no C++ compiler: put c++ on the PATH, install the ziglang package, or set FLEXARM_CXX")


def fmi3_library() -> Path:
    """pythonfmu3's export library with :data:`EDITS`, compiled on first use and then cached.

    Raises ``harness.engine.native.CompilerNotFound`` (no C++ compiler) or ``RuntimeError`` (another
    platform, sources the edits do not fit, or the compiler failed)."""
    from harness.engine.native import cache_dir

    if FMI3_PLATFORM is None:
        raise RuntimeError(f"flexarm's FMI 3.0 binary is built for Linux only, not {platform.system()} "
                           f"{platform.machine()}")
    texts = patched_sources()
    cxx = cxx_compiler()
    include = sysconfig.get_paths()["include"]
    digest = hashlib.sha256()
    for name in sorted(texts):
        digest.update(name.encode() + b"\0" + texts[name].encode())
    digest.update(" ".join(cxx[-3:] if "ziglang" in cxx else cxx).encode() + include.encode())
    out = cache_dir() / f"pythonfmu3-export-{digest.hexdigest()[:16]}.so"
    if out.is_file():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
        for name, text in texts.items():
            (Path(tmp) / name).parent.mkdir(parents=True, exist_ok=True)
            (Path(tmp) / name).write_text(text)
        cmd = cxx + ["-std=c++17", "-O2", "-fPIC", "-shared", "-w", "-DPy_LIMITED_API", f"-I{tmp}", f"-I{include}"] + \
            [str(Path(tmp) / s) for s in SOURCES] + ["-o", str(Path(tmp) / out.name), "-lpthread"]
        res = subprocess.run(cmd, capture_output=True, text=True)
        if res.returncode != 0:
            raise RuntimeError(f"compiling pythonfmu3's export library failed ({' '.join(cmd)}):\n{res.stderr[-4000:]}")
        os.replace(Path(tmp) / out.name, out)  # atomic: parallel builds see a whole file or none
    return out


#: The name of the library behind the guard, in the FMU's binaries folder (the guard opens it).
INNER_LIBRARY = "pythonfmu3-export.so"


def install_fmi3_binary(fmu: Path, extra: dict | None = None) -> bool:
    """Make :func:`fmi3_library`, behind the FMI 3.0 guard, the binary of the pythonfmu3 FMU ``fmu``
    (rewritten in place), and add the files ``extra`` (``{name in the FMU: text}``; the build puts
    the guard's ``resources/flexarm_runtime.txt`` there).

    Returns False, with a :class:`Fmi3BinaryWarning`, when the library cannot be built: the FMU then
    keeps pythonfmu3's binary (and gets no ``extra`` files). Without a C compiler for the guard
    (also a warning), the library alone is the binary."""
    from harness.engine import native
    from harness.engine.native import CompilerNotFound

    try:
        library = fmi3_library()
    except (CompilerNotFound, RuntimeError) as exc:
        warnings.warn(f"{fmu.name}: built with pythonfmu3's own binary ({exc}): fmi3EnterInitializationMode "
                      "ignores startTime, and a refused value is only logged (the call answers fmi3OK)",
                      Fmi3BinaryWarning, stacklevel=3)
        return False
    try:
        guard = native.guard_library(3)
    except (CompilerNotFound, RuntimeError) as exc:
        warnings.warn(f"{fmu.name}: built without the FMI 3.0 guard ({exc}): a call with a freed or garbage "
                      "instance or FMU state handle ends the host process", Fmi3BinaryWarning, stacklevel=3)
        guard = None
    from fmpy import read_model_description

    ident = read_model_description(str(fmu), validate=False).coSimulation.modelIdentifier
    binary = f"binaries/{FMI3_PLATFORM}/{ident}.so"
    tmp = fmu.with_name(fmu.name + ".tmp")
    with zipfile.ZipFile(fmu) as src:
        if binary not in src.namelist():
            return False
        with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as dst:
            for info in src.infolist():
                if info.filename != binary and info.filename not in (extra or {}):
                    dst.writestr(info, src.read(info))
            for name, text in (extra or {}).items():
                dst.writestr(name, text)
            if guard is None:
                dst.write(library, binary)
            else:
                dst.write(guard, binary)
                dst.write(library, f"binaries/{FMI3_PLATFORM}/{INNER_LIBRARY}")
    os.replace(tmp, fmu)
    return True
