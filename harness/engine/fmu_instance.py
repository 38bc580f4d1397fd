"""One FMI 2.0 or 3.0 co-simulation instance on fmpy's ``FMU2Slave`` / ``FMU3Slave``, addressed by name.

Knows nothing about arms. An FMI 3.0 array variable is addressed as a whole
(``phi``, all its values in row-major order) or element by element as in FMI 2.0
(``phi[1,2]``, 1-based), so a system and its results read the same in both
versions. It keeps what the FMU logged, turns every non-OK
status into :class:`FMUError` (naming the instance, the call, the time and the
log), and never calls an instance again after fmi2Fatal (pythonfmu frees the
Python object on fatal, so a further call can crash the host).
"""
from __future__ import annotations

import ctypes
import math
import shutil
from pathlib import Path

import numpy as np
from fmpy import platform, platform_tuple, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, defaultCallbacks, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.fmi3 import FMU3Slave

# A pythonfmu FMU carries its own copy of pythonfmu (or pythonfmu3) and puts it on sys.path when
# it is instantiated in a Python host; whichever copy is imported first is the one the process
# keeps. Imported here first, the installed packages stay the process's: an FMU's copy has no
# binaries, and a build in the same process (flexarm build, a verification worker) would make
# FMUs without them.
import pythonfmu.builder  # noqa: E402,F401

try:
    import pythonfmu3.builder  # noqa: E402,F401
except ImportError:  # pragma: no cover - FMI 3.0 builds need it, running FMUs does not
    pass

from .package import LIMITS, PackageError, describe_fmu, describe_model, extract, library_path, parse_xml

_STATUS = {0: "ok", 1: "warning", 2: "discard", 3: "error", 4: "fatal", 5: "pending"}


#: The Real types of both versions.
REAL_TYPES = ("Real", "Float64")


def element_names(variable) -> list[tuple[str, int]]:
    """``[(name, flat index)]`` of a model variable: itself (index 0) if it is a scalar, else every
    element of an FMI 3.0 array with fixed dimensions (``phi[1,1]``, ``phi[1,2]``, ... row-major)."""
    dims = getattr(variable, "dimensions", None) or []
    if not dims:
        return [(variable.name, 0)]
    shape = tuple(int(d.start) if d.start is not None else int(d.variable.start) for d in dims)
    if math.prod(shape) > LIMITS.array_elements:  # Python integers: no overflow
        raise PackageError(f"variable {variable.name!r}: an array of {' x '.join(map(str, shape))} elements, "
                           f"more than the limit of {LIMITS.array_elements}")
    return [(f"{variable.name}[{','.join(str(k + 1) for k in idx)}]", flat)
            for flat, idx in enumerate(np.ndindex(*shape))]


def scalar_start_values(md) -> dict:
    """``{scalar or element name: (variable, start text)}`` of the variables with a start value
    (an FMI 3.0 array's start holds all its values, separated by spaces)."""
    out = {}
    for v in md.modelVariables:
        if v.start is None:
            continue
        elements = element_names(v)
        starts = str(v.start).split() if len(elements) > 1 else [v.start]
        if len(starts) == 1 and len(elements) > 1:
            starts = starts * len(elements)
        for (name, _), start in zip(elements, starts):
            out[name] = (v, start)
    return out


def _for_this_platform(name: str) -> bool:
    """Whether an FMU archive member is needed here: all but other platforms' binaries (FMI 2.0 names
    the platform ``linux64``, FMI 3.0 ``x86_64-linux``)."""
    return (not name.startswith("binaries/") or name.startswith(f"binaries/{platform}/")
            or name.startswith(f"binaries/{platform_tuple}/"))


def _first_line(exc) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


class FMUError(RuntimeError):
    """An FMU call that did not return fmi2OK.

    Attributes: ``instance``, ``call``, ``time`` (s), ``status`` (name), ``log`` (list of str).
    """

    def __init__(self, instance, call, time, status, log):
        self.instance, self.call, self.time, self.status, self.log = instance, call, time, status, log
        where = f" at t = {time:.9g} s" if time is not None else ""
        tail = ("; FMU log: " + " | ".join(log[-5:])) if log else ""
        super().__init__(f"{instance}: {call}{where} returned {status}{tail}")


class FMUInstance:
    """An instantiated co-simulation FMU.

    Parameters
    ----------
    path : str or Path
        The ``.fmu`` file.
    name : str
        Instance name (used in messages and logs).
    unzip_dir : str or Path, optional
        Where to extract; a fresh temporary folder (removed by :meth:`close`) if omitted. A
        folder that already holds the extracted FMU (its ``modelDescription.xml``) is used as
        it is: instances that share it share the FMU's loaded binary (and its FMU states).
    """

    def __init__(self, path, name: str = "fmu", unzip_dir=None, label: str | None = None):
        self.path = Path(path)
        self.name = name
        self.label = label or self.path.name
        self._own_dir = unzip_dir is None
        if unzip_dir is not None and (Path(unzip_dir) / "modelDescription.xml").is_file():
            self.unzip_dir = str(unzip_dir)
            description = describe_model(parse_xml(Path(self.unzip_dir) / "modelDescription.xml",
                                                   f"{self.label}: modelDescription.xml"), self.label)
        else:
            # an FMU from anyone: its members, model description and binary checked before anything
            # is extracted (harness.engine.package); this platform's binaries only, the others are never loaded
            description = describe_fmu(self.path, label=self.label)
            self.unzip_dir = str(extract(self.path, unzip_dir, include=_for_this_platform, label=self.label))
        # the library loaded below: named by the checked identifier only, and inside the FMU's folder
        library_path(self.unzip_dir, description)
        self.md = read_model_description(str(Path(self.unzip_dir) / "modelDescription.xml"))
        if self.md.coSimulation is None or self.md.coSimulation.modelIdentifier != description.model_identifier:
            raise PackageError(f"{self.label}: modelDescription.xml: the co-simulation modelIdentifier does not "
                               "read the same twice")
        self.fmi_version = 3 if str(self.md.fmiVersion).startswith("3") else 2
        self._p = "fmi3" if self.fmi_version == 3 else "fmi2"  # prefix of the call names in messages
        # every variable by name, and (FMI 3.0) every array element by its FMI 2.0-style name
        self.variables = {v.name: v for v in self.md.modelVariables}
        self._element = {}  # name -> (value reference, flat index or None for the whole variable, size)
        for v in self.md.modelVariables:
            elements = element_names(v)
            self._element[v.name] = (v.valueReference, None if len(elements) > 1 else 0, len(elements))
            if len(elements) > 1:
                for el, flat in elements:
                    self.variables[el] = v
                    self._element[el] = (v.valueReference, flat, len(elements))
        self.vr = {n: e[0] for n, e in self._element.items()}
        self.log: list[str] = []
        self.time: float | None = None
        self._dead = False
        self.new_errors: list[str] = []
        ident = description.model_identifier
        self.slave = None
        kind = FMU3Slave if self.fmi_version == 3 else FMU2Slave
        try:
            self.slave = kind(guid=self.md.guid, unzipDirectory=self.unzip_dir, modelIdentifier=ident,
                              instanceName=name)
        except (OSError, AttributeError) as exc:  # the loader's refusal, or a function the library lacks
            self._remove_files()
            raise PackageError(f"{self.label}: its binary cannot be loaded here ({_first_line(exc)})") from None
        try:
            self._instantiate()
        except FMUError as exc:
            self._dead = True
            self._remove_files()
            raise PackageError(f"{self.label}: cannot be instantiated: {exc}") from None

    def _instantiate(self) -> None:
        if self.fmi_version == 3:
            self._call("fmi3InstantiateCoSimulation",
                       lambda: self.slave.instantiate(loggingOn=True, logMessage=self._logger3), check_log=False)
            return
        # fmpy's default logger prints; keep the messages instead (the ctypes
        # objects are kept on self so they outlive the instance).
        self._log_cb = fmi2CallbackLoggerTYPE(self._logger)
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = self._log_cb
        self._callbacks.allocateMemory = defaultCallbacks.allocateMemory
        self._callbacks.freeMemory = defaultCallbacks.freeMemory
        self._call("fmi2Instantiate",
                   lambda: self.slave.instantiate(loggingOn=True, callbacks=self._callbacks),
                   check_log=False)

    def _remove_files(self) -> None:
        if self._own_dir:
            shutil.rmtree(self.unzip_dir, ignore_errors=True)

    def real_outputs(self) -> list[str]:
        """The names of the Real outputs, FMI 3.0 arrays element by element (``phi[1,1]``, ...)."""
        return [el for v in self.md.modelVariables if v.causality == "output" and v.type in REAL_TYPES
                for el, _ in element_names(v)]

    # -------------------------------------------------------------- logging
    def _logger(self, env, instance, status, category, message):
        text = message.decode("utf-8", "replace") if message else ""
        self.log.append(f"[{_STATUS.get(status, status)}] {text}")

    def _logger3(self, env, status, category, message):
        self._logger(env, None, status, category, message)

    def _call(self, what, fn, check_log=True):
        if self._dead:
            raise FMUError(self.name, what, self.time, "refused (instance is dead after fmi2Fatal)", self.log)
        n_log = len(self.log)
        try:
            return fn()
        except Exception as exc:  # fmpy raises FMICallException, or Exception on instantiate
            if not isinstance(exc, FMICallException):
                raise FMUError(self.name, what, self.time, f"failure ({exc})", self.log) from None
            status = _STATUS.get(exc.status, str(exc.status))
            if exc.status >= 4:
                self._dead = True
            raise FMUError(self.name, what, self.time, status, self.log) from None
        finally:
            if check_log:
                self.new_errors = [m for m in self.log[n_log:] if m.startswith("[error]")]

    # ----------------------------------------------------------- life cycle
    def initialize(self, start_values: dict | None = None, start_time: float = 0.0,
                   stop_time: float | None = None) -> None:
        """setupExperiment, start values, enter and exit initialization mode.

        Raises :class:`FMUError` if any call fails or the FMU logged an error
        (pythonfmu slaves log refused parameters with status error).
        """
        self.enter_initialization(start_values, start_time, stop_time)
        self.exit_initialization()

    def enter_initialization(self, start_values: dict | None = None, start_time: float = 0.0,
                             stop_time: float | None = None) -> None:
        """setupExperiment, enter initialization mode, set the start values."""
        self.time = start_time
        if self.fmi_version == 3:
            self._call("fmi3EnterInitializationMode",
                       lambda: self.slave.enterInitializationMode(startTime=start_time, stopTime=stop_time))
        else:
            self._call("fmi2SetupExperiment",
                       lambda: self.slave.setupExperiment(startTime=start_time, stopTime=stop_time))
            self._call("fmi2EnterInitializationMode", self.slave.enterInitializationMode)
        if start_values:
            self.set(start_values, call=f"{self._p}Set (start values)")

    def exit_initialization(self) -> None:
        """Exit initialization mode; :class:`FMUError` if the FMU logged an error doing it."""
        self._call(f"{self._p}ExitInitializationMode", self.slave.exitInitializationMode)
        if self.new_errors:
            raise FMUError(self.name, f"{self._p}ExitInitializationMode", self.time, "error (logged)", self.log)

    def _real_plan(self, names):
        """``(value references, number of values, index of each name's value among them or None
        when they are all of them in order)`` for Real ``names`` (FMI 3.0)."""
        vrs, offset, index = [], {}, []
        total = 0
        for name in names:
            if name not in self._element:
                raise KeyError(f"{self.name}: no variable {name!r}")
            vr, flat, size = self._element[name]
            if vr not in offset:
                offset[vr] = total
                vrs.append(vr)
                total += size
            index.extend(range(offset[vr], offset[vr] + size) if flat is None else [offset[vr] + flat])
        index = np.array(index, dtype=np.intp)
        return vrs, total, (None if np.array_equal(index, np.arange(total)) else index)

    def real_reader(self, names):
        """A fast ``fmi2GetReal`` (``fmi3GetFloat64``) of fixed ``names``: a callable returning a new float array."""
        if self.fmi_version == 3:
            vrs, total, index = self._real_plan(names)
            vr = (ctypes.c_uint * len(vrs))(*vrs)
            buf = (ctypes.c_double * total)()
            view = np.ctypeslib.as_array(buf) if total else np.zeros(0)

            def read3():
                self._call("fmi3GetFloat64", lambda: self.slave.fmi3GetFloat64(self.slave.component, vr, len(vrs),
                                                                               buf, total), check_log=False)
                return view.copy() if index is None else view[index]
            return read3
        n = len(names)
        vr = (ctypes.c_uint * n)(*[self.vr[k] for k in names])
        buf = (ctypes.c_double * n)()
        view = np.ctypeslib.as_array(buf)

        def read():
            self._call("fmi2GetReal", lambda: self.slave.fmi2GetReal(self.slave.component, vr, n, buf),
                       check_log=False)
            return view.copy()
        return read

    def real_writer(self, names):
        """A fast ``fmi2SetReal`` (``fmi3SetFloat64``) of fixed ``names``: a callable taking an array of values.
        (FMI 3.0 sets an array as a whole: writing some of its elements reads the others first.)"""
        if self.fmi_version == 3:
            vrs, total, index = self._real_plan(names)
            vr = (ctypes.c_uint * len(vrs))(*vrs)
            buf = (ctypes.c_double * total)()
            view = np.ctypeslib.as_array(buf) if total else np.zeros(0)

            def write3(values):
                if index is None:
                    view[:] = values
                else:
                    self._call("fmi3GetFloat64", lambda: self.slave.fmi3GetFloat64(
                        self.slave.component, vr, len(vrs), buf, total), check_log=False)
                    view[index] = values
                self._call("fmi3SetFloat64", lambda: self.slave.fmi3SetFloat64(self.slave.component, vr, len(vrs),
                                                                               buf, total), check_log=False)
            return write3
        n = len(names)
        vr = (ctypes.c_uint * n)(*[self.vr[k] for k in names])
        buf = (ctypes.c_double * n)()
        view = np.ctypeslib.as_array(buf)

        def write(values):
            view[:] = values
            self._call("fmi2SetReal", lambda: self.slave.fmi2SetReal(self.slave.component, vr, n, buf),
                       check_log=False)
        return write

    def set(self, values: dict, call: str | None = None) -> None:
        """Set variables by name (Real, Integer, Boolean or String; an FMI 3.0 array by name with
        a sequence of all its values, or element by element)."""
        call = call or f"{self._p}Set"
        groups: dict[str, tuple[list, list]] = {}
        if self.fmi_version == 3:
            reals = {}
            for name, val in values.items():
                if name not in self.variables:
                    raise KeyError(f"{self.name}: no variable {name!r}")
                v = self.variables[name]
                if v.type in REAL_TYPES:
                    reals[name] = val
                    continue
                fn = {"Int32": self.slave.setInt32, "Int64": self.slave.setInt64, "Boolean": self.slave.setBoolean,
                      "String": self.slave.setString, "Enumeration": self.slave.setInt64}[v.type]
                if v.type == "String":
                    val = val.decode() if isinstance(val, bytes) else str(val)
                self._call(call, lambda fn=fn, vr=v.valueReference, val=val: fn([vr], [val]))
            if reals:
                for name, val in reals.items():
                    size = 1 if self._element[name][1] is not None else self._element[name][2]
                    if np.size(val) != size:
                        raise ValueError(f"{self.name}: {name} takes {size} value(s), not {np.size(val)}")
                flat = np.concatenate([np.ravel(np.asarray(x, float)) for x in reals.values()])
                n_log = len(self.log)
                self.real_writer(list(reals))(flat)
                self.new_errors = [m for m in self.log[n_log:] if m.startswith("[error]")]
            return
        for name, val in values.items():
            if name not in self.variables:
                raise KeyError(f"{self.name}: no variable {name!r}")
            t = self.variables[name].type
            groups.setdefault(t, ([], []))
            groups[t][0].append(self.vr[name])
            groups[t][1].append(val)
        for t, (vrs, vals) in groups.items():
            fn = {"Real": self.slave.setReal, "Integer": self.slave.setInteger,
                  "Boolean": self.slave.setBoolean, "String": self.slave.setString}[t]
            if t == "String":
                vals = [v.decode() if isinstance(v, bytes) else str(v) for v in vals]
            self._call(call, lambda fn=fn, vrs=vrs, vals=vals: fn(vrs, vals))

    def get(self, names) -> np.ndarray:
        """Real values of ``names`` (a list), as an array (an FMI 3.0 array name gives all its values)."""
        if self.fmi_version == 3:
            return self.real_reader(list(names))()
        vrs = [self.vr[n] for n in names]
        return np.array(self._call("fmi2GetReal", lambda: self.slave.getReal(vrs)), float)

    def do_step(self, h: float) -> None:
        """fmi2DoStep from the current time over ``h``; raises :class:`FMUError` unless OK."""
        t = self.time
        self._call(f"{self._p}DoStep", lambda: self.slave.doStep(currentCommunicationPoint=t,
                                                                 communicationStepSize=h))
        self.time = t + h

    # ------------------------------------------------------------ FMU state
    def get_state(self):
        """fmi2GetFMUstate: an opaque handle to the FMU's complete state (time included)."""
        return (self._call(f"{self._p}GetFMUstate", self.slave.getFMUState), self.time)

    def set_state(self, state) -> None:
        """fmi2SetFMUstate: go back (or forward) to a state from :meth:`get_state`."""
        handle, t = state
        self._call(f"{self._p}SetFMUstate", lambda: self.slave.setFMUState(handle))
        self.time = t

    def serialize_state(self, state) -> bytes:
        """fmi2SerializeFMUstate: the state as bytes (with its time, 8 bytes in front)."""
        import struct
        handle, t = state
        return struct.pack("<d", t) + bytes(self._call(f"{self._p}SerializeFMUstate",
                                                       lambda: self.slave.serializeFMUState(handle)))

    def deserialize_state(self, data: bytes):
        """fmi2DeSerializeFMUstate: a state handle from :meth:`serialize_state`'s bytes."""
        import struct
        t = struct.unpack("<d", data[:8])[0]
        if self.fmi_version == 3:
            return (self._call("fmi3DeserializeFMUState", lambda: self.slave.deserializeFMUState(data[8:])), t)
        return (self._call("fmi2DeSerializeFMUstate", lambda: self.slave.deSerializeFMUstate(data[8:])), t)

    def close(self) -> None:
        """Terminate and free the instance (skipped after fmi2Fatal), remove the extracted files."""
        if not self._dead and self.slave is not None:
            try:
                self.slave.terminate()
            except FMICallException:
                pass
            self.slave.freeInstance()
        self.slave = None
        self._remove_files()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
