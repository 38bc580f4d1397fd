"""The native part of the FMUs: a C compiler from the project's own install, and the FMI guards.

Every flexarm FMU's Linux binary is a guard compiled here. FMI 2.0: ``native/fmi2_guard.c``, in
front of pythonfmu's export library, loads Python by itself, enforces the FMI 2.0 state machine
and checks every argument (see the top of that file). FMI 3.0: ``native/fmi3_guard.c``, in front
of pythonfmu3's export library (:mod:`harness.engine.fmi3_binary`), loads Python by itself too,
enforces the FMI 3.0 co-simulation state machine and checks every instance and FMU state handle
before the call reaches that library. Both compile with ``native/fmi_runtime.c``, what they
share (loading Python in a host without it, the runtime file), with the FMI standard's headers
(``native/fmi-standard/``, vendored unmodified). The compiler is, in this order:

1. ``FLEXARM_CC`` (a command, e.g. ``gcc`` or ``zig cc``), if set;
2. ``zig cc`` from the ``ziglang`` package (a dependency of flexarm), targeting glibc 2.17 so
   the binary also loads on older Linux distributions than the one it was built on;
3. ``cc``, ``gcc`` or ``clang`` on the ``PATH``.

A guard is compiled once per source and compiler and cached under
``$XDG_CACHE_HOME/flexarm/native`` (``~/.cache/flexarm/native``).
"""
from __future__ import annotations

import hashlib
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent / "native"
#: The FMI standard's own headers, vendored as published (see the README there); ``HERE`` holds our C.
STANDARD = HERE / "fmi-standard"
GUARD_SOURCE = HERE / "fmi2_guard.c"
#: What both guards are compiled with (Python for a host without it, the runtime file).
RUNTIME_SOURCE = HERE / "fmi_runtime.c"
HEADERS = (STANDARD / "fmi2Functions.h", STANDARD / "fmi2FunctionTypes.h", STANDARD / "fmi2TypesPlatform.h",
           HERE / "fmi_runtime.h")
#: ``{FMI major version: (sources, the files they include)}``
GUARDS = {2: ((GUARD_SOURCE, RUNTIME_SOURCE), HEADERS),
          3: ((HERE / "fmi3_guard.c", RUNTIME_SOURCE), (STANDARD / "fmi3Functions.h", STANDARD / "fmi3FunctionTypes.h",
                                                       STANDARD / "fmi3PlatformTypes.h", HERE / "fmi3_guard_forward.h",
                                                       HERE / "fmi_runtime.h"))}
#: The FMI platform folder the guard is built for (None: no guard on this platform).
FMI_PLATFORM = {("Linux", "x86_64"): "linux64", ("Linux", "aarch64"): "aarch64-linux"}.get(
    (platform.system(), platform.machine()))


class CompilerNotFound(RuntimeError):
    """No C compiler: neither ``FLEXARM_CC``, nor the ``ziglang`` package, nor ``cc`` on the PATH."""


def _zig_target() -> str | None:
    arch = {"x86_64": "x86_64", "aarch64": "aarch64"}.get(platform.machine())
    return None if arch is None else f"{arch}-linux-gnu.2.17"


def find_compiler(env: str, zig_tool: str, names, zig_first: bool, missing: str) -> list[str]:
    """A compiler command (a list, to which arguments are appended): the command in the
    environment variable ``env`` if set, else ``zig <zig_tool>`` from the ``ziglang`` package
    (targeting glibc 2.17) or the first of ``names`` on the PATH, in that order if
    ``zig_first``, else the other way round.

    Raises
    ------
    CompilerNotFound
        With the message ``missing``.
    """
    cmd = os.environ.get(env)
    if cmd:
        return shlex.split(cmd)

    def zig():
        try:
            import ziglang  # noqa: F401 - the package's presence is what matters
        except ImportError:
            return None
        target = _zig_target()
        return None if target is None else [sys.executable, "-m", "ziglang", zig_tool, "-target", target]

    def on_path():
        path = next((p for p in map(shutil.which, names) if p), None)
        return None if path is None else [path]

    for found in ((zig, on_path) if zig_first else (on_path, zig)):
        command = found()
        if command is not None:
            return command
    raise CompilerNotFound(missing)


def c_compiler() -> list[str]:
    """The C compiler command (:func:`find_compiler`): ``FLEXARM_CC``, else zig's (its glibc
    target makes a guard that loads on older systems), else ``cc``, ``gcc`` or ``clang``."""
    return find_compiler("FLEXARM_CC", "cc", ("cc", "gcc", "clang"), True,
                         "no C compiler: install the ziglang package (pip install ziglang), "
                         "put cc on the PATH, or set FLEXARM_CC")


def cache_dir() -> Path:
    """Where the compiled guard is kept (created on demand)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "flexarm" / "native"


def compile_c(sources, output, extra=(), compiler=None, shared=False) -> Path:
    """Compile C ``sources`` (paths) into ``output`` (a program, or a shared library).

    Raises ``RuntimeError`` with the compiler's messages if it fails.
    """
    cc = list(compiler or c_compiler())
    flags = ["-std=c11", "-O2", "-Wall", f"-I{HERE}", f"-I{STANDARD}"]
    if shared:
        # nodelete: a host that unloads the FMU (fmpy does at every fmi2FreeInstance) and loads it
        # again finds the guard's registries and the loaded model as it left them
        flags += ["-shared", "-fPIC", "-fvisibility=hidden", "-Wl,-Bsymbolic", "-Wl,-z,nodelete"]
    cmd = cc + flags + [str(s) for s in sources] + ["-o", str(output)] + list(extra) + ["-ldl", "-lpthread", "-lm"]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"compiling {', '.join(Path(s).name for s in sources)} failed "
                           f"({' '.join(cmd)}):\n{res.stderr[-4000:]}")
    return Path(output)


def guard_library(fmi_version: int = 2) -> Path:
    """The compiled FMI guard (of FMI ``fmi_version``) for this platform (compiled on first use, then cached).

    Raises
    ------
    CompilerNotFound
        No C compiler (see :func:`c_compiler`).
    RuntimeError
        This platform has no guard, or compiling failed.
    """
    if FMI_PLATFORM is None:
        raise RuntimeError(f"the FMI guard is built for Linux only, not {platform.system()} {platform.machine()}")
    sources, headers = GUARDS[fmi_version]
    cc = c_compiler()
    digest = hashlib.sha256()
    for path in list(sources) + list(headers):
        digest.update(path.read_bytes())
    digest.update(" ".join(cc[-3:] if "ziglang" in cc else cc).encode())
    out = cache_dir() / f"{sources[0].stem}-{digest.hexdigest()[:16]}.so"
    if out.is_file():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out.parent) as tmp:
        extra = [] if "ziglang" in cc else ["-Wno-format-truncation"] if "gcc" in Path(cc[0]).name or \
            Path(cc[0]).name == "cc" else []
        built = compile_c(sources, Path(tmp) / out.name, extra=extra, compiler=cc, shared=True)
        os.replace(built, out)  # atomic: builds in parallel processes see a whole file or none
    return out
