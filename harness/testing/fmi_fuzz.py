"""Fuzzing an FMU's FMI 2.0 interface: random call sequences, each in its own process.

:func:`sequence` draws, from a seed, a sequence of raw FMI calls on one FMU: every fmi2
function in random order (with a well-formed start most of the time, so that stepping is
reached), invalid value references and types, NULL arrays, NaN / inf / huge / tiny values and
steps, steps that end at infinity or where they start, integer extremes, text that is not UTF-8
or is hostile (format directives, control characters, 100 kB) as instance names, GUIDs, resource
locations, log categories and String values, FMU states of other instances and of another FMU,
freed and garbage handles, damaged serialized states. :func:`run_sequence` runs one in a child process
(``python -m harness.testing.fmi_fuzz``, raw ``ctypes`` calls on the FMU's binary, as a C host would
make them) with a timeout, and classifies the outcome:

* ``ok``: the child ran every call and exited normally;
* ``crash``: the child died (a signal, or a non-zero exit without its report);
  the children are forks of a process that has imported numpy, scipy and numba
  already (:class:`Zygote`), each a process of its own;
* ``hang``: it did not finish within the timeout;
* ``nan``: a call returned fmi2OK (or fmi2Warning) with a non-finite Real value (an output, or
  the last successful time after a step);
* ``poisoned``: the FMU changed the host's environment variables or signal handlers.

:func:`campaign` runs many seeds in parallel and counts the outcomes. What is checked is the
host's safety, not the FMU's answers: any status is acceptable, a crash, a hang, a NaN after an
OK status or a changed host is not. Knows nothing about arms beyond which variables exist.
"""
from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

OUTCOMES = ("ok", "crash", "hang", "nan", "poisoned")

REALS = [0.0, 1e-3, 0.05, -0.3, 1.0, 5.0, 1e3, 4e5, 1e308, -1e308, 1e-308, 5e-324,
         float("nan"), float("inf"), float("-inf")]
STEPS = [1e-3, 1e-3, 1e-3, 1e-4, 5e-5, 1e-2, 0.1, 1.0, 1e6, 1e-300, 1e-13, 0.0, -1e-3,
         float("nan"), float("inf"), 1e308, 1.7976931348623157e308, 5e-324]
#: Start times: mostly 0, sometimes where a step of any size ends at infinity or where it began.
START_TIMES = [0.0, 0.0, 0.0, 0.0, 1.0, -5.0, 1e20, 1e308, -1.7976931348623157e308, float("nan"), float("inf")]
INTEGERS = [0, 1, 2, 3, -1, 10, 1000, 2 ** 31 - 1, -2 ** 31, 2 ** 31 - 2, -2 ** 31 + 1]
#: Values of max_steps in a well-formed start: mostly what a host would set, sometimes the extremes.
MAX_STEPS = [200, 2000, 20000, 200, 2000, 20000, 2 ** 31 - 1, 0, -1, -2 ** 31]
#: Hostile text that is UTF-8: format directives (a host's logger that formats them reads
#: arguments that are not there), control characters, a long text.
HOSTILE = ["%s%s%s%n%n", "%99999999d", "line\nbreak\r\x1b[2J", "\u202e\ufeff\U0001f600", "x" * 100_000]
STRINGS = ["DOPRI5", "RADAU5", "LSODA", "Radau", "BDF", "DOP853", "RK45", "Euler", "", "x" * 70000] + HOSTILE[:4]
#: Not UTF-8: Latin-1, bytes that never start a character, a truncated sequence, a surrogate, an
#: overlong form, above U+10FFFF, a lone continuation byte.
BAD_UTF8 = [b"F\xf6rderband", b"\xff\xfe", b"RADAU\xc3", b"\xed\xa0\x80", b"\xc0\xaf", b"\xf4\x90\x80\x80",
            b"\x80abc"]


def text_value(rng, good) -> str:
    """A text argument as the ops carry it: ``good`` (mostly), hostile UTF-8, or bytes that are
    not UTF-8 (written ``<hex>:hex``; :func:`as_bytes` makes the bytes)."""
    r = rng.random()
    if r < 0.7:
        return good
    if r < 0.85:
        return rng.choice(HOSTILE)
    return rng.choice(BAD_UTF8).hex() + ":hex"


def as_bytes(value: str) -> bytes:
    """The bytes of a text argument of an op (see :func:`text_value`)."""
    return bytes.fromhex(value[:-4]) if value.endswith(":hex") else value.encode()

def _variables(fmu_dir: Path) -> list:
    """``[(vr, type, causality, variability, name)]`` from the FMU's model description."""
    from fmpy import read_model_description

    md = read_model_description(str(fmu_dir / "modelDescription.xml"), validate=False)
    kinds = {"Real": "R", "Integer": "I", "Enumeration": "I", "Boolean": "B", "String": "S"}
    return [(v.valueReference, kinds[v.type], v.causality or "local", v.variability or "continuous", v.name)
            for v in md.modelVariables]


def sequence(seed: int, variables: list, n_ops: int = 60) -> list:
    """A random call sequence (a list of JSON-ready ops) for an FMU with ``variables``."""
    rng = random.Random(seed)
    by_type = {t: [v for v in variables if v[1] == t] for t in "RIBS"}
    settable = {t: [v for v in by_type[t] if v[2] in ("parameter", "input")] for t in "RIBS"}
    n_vars = len(variables)
    ops: list = []

    def refs(kind, settable_only):
        pool = settable[kind] if settable_only and settable[kind] else by_type[kind]
        n = rng.choice([0, 1, 1, 2, 3, 5]) if rng.random() < 0.9 else rng.randint(20, 60)
        out = []
        for _ in range(n):
            r = rng.random()
            if r < 0.8 and pool:
                out.append(rng.choice(pool)[0])
            elif r < 0.9:
                out.append(rng.choice(variables)[0])  # maybe another type
            else:
                out.append(rng.choice([n_vars, n_vars + 1, 2 ** 31, 2 ** 32 - 1]))
        return out

    def real_value(vr):
        if rng.random() < 0.75:  # mostly values a host would send, so that the run goes on
            return rng.uniform(-0.1, 0.1)
        return rng.choice(REALS)

    instance = lambda: 0 if rng.random() < 0.85 else rng.choice([1, 2])  # noqa: E731 - which instance slot
    if rng.random() < 0.7:  # a well-formed start, so that stepping is reached
        ops += [["instantiate", 0, "good"], ["setup", 0, rng.choice([0.0] * 6 + START_TIMES[4:9]), None]]
        if rng.random() < 0.6:
            s = [v for v in settable["S"] if v[4] == "integrator"]
            if s:
                ops.append(["set_string", 0, [s[0][0]], [rng.choice(STRINGS[:7])]])
        if rng.random() < 0.6:
            m = [v for v in settable["I"] if v[4] == "max_steps"]
            if m:
                ops.append(["set_integer", 0, [m[0][0]], [rng.choice(MAX_STEPS)]])
        ops += [["enter", 0], ["exit", 0]]
    while len(ops) < n_ops:
        k = instance()
        op = rng.choices(
            ["instantiate", "free", "setup", "enter", "exit", "terminate", "reset", "set_real", "get_real",
             "set_integer", "get_integer", "set_string", "get_string", "set_boolean", "get_boolean",
             "do_step", "get_state", "set_state", "free_state", "serialize", "deserialize", "debug_logging",
             "status", "unsupported", "garbage_handle", "get_outputs"],
            weights=[3, 2, 2, 2, 2, 1, 1, 8, 6, 2, 1, 2, 1, 1, 1, 12, 3, 3, 2, 2, 3, 1, 1, 1, 1, 4])[0]
        if op == "instantiate":
            variant = rng.choice(["good"] * 6 + ["bad_guid", "bad_uri", "me_type", "no_name", "no_callbacks",
                                                 "name", "guid", "uri", "percent_uri"])
            # name, guid, uri: that argument hostile or not UTF-8 (percent_uri: percent-encoded Latin-1)
            text = text_value(rng, "i") if variant in ("name", "guid", "uri") else None
            ops.append(["instantiate", k, variant] + ([text] if text is not None else []))
        elif op == "setup":
            ops.append(["setup", k, rng.choice(START_TIMES), rng.choice([None, None, 10.0, -1.0, float("nan")])])
        elif op == "set_real":
            vrs = refs("R", rng.random() < 0.9)
            if rng.random() < 0.7:  # mostly inputs, which may be set at every step
                inputs = [v[0] for v in settable["R"] if v[2] == "input"]
                vrs = [rng.choice(inputs) for _ in vrs] if inputs else vrs
            ops.append(["set_real", k, vrs, [real_value(vr) for vr in vrs]])
        elif op == "get_real":
            ops.append(["get_real", k, refs("R", False)])
        elif op == "set_integer":
            vrs = refs("I", True)
            ops.append(["set_integer", k, vrs, [rng.choice(INTEGERS) for _ in vrs]])
        elif op == "get_integer":
            ops.append(["get_integer", k, refs("I", False)])
        elif op == "set_string":
            vrs = refs("S", True)
            vals = [rng.choice(STRINGS) if rng.random() < 0.7 else text_value(rng, "DOPRI5") for _ in vrs]
            ops.append(["set_string", k, vrs, vals])
        elif op == "get_string":
            ops.append(["get_string", k, refs("S", False)])
        elif op == "set_boolean":
            vrs = refs("B", True) or [rng.choice(variables)[0]]
            ops.append(["set_boolean", k, vrs, [rng.choice([0, 1, 7]) for _ in vrs]])
        elif op == "get_boolean":
            ops.append(["get_boolean", k, refs("B", False) or [rng.choice(variables)[0]]])
        elif op == "do_step":
            ops.append(["do_step", k, rng.choice(["now"] * 12 + ["+1", "-1", "nan", "inf", "max"]),
                        1e-3 if rng.random() < 0.5 else rng.choice(STEPS)])
        elif op in ("get_state", "serialize"):
            ops.append([op, k, rng.randint(0, 3)])
        elif op == "set_state":
            ops.append(["set_state", k, rng.randint(0, 3), rng.choice(["own", "own", "other_fmu", "garbage"])])
        elif op == "free_state":
            ops.append(["free_state", k, rng.randint(0, 3)])
        elif op == "deserialize":
            ops.append(["deserialize", k, rng.randint(0, 3),
                        rng.choice(["valid", "valid", "truncated", "flipped", "other_fmu", "garbage", "empty"]),
                        rng.randint(0, 2 ** 31)])
        elif op == "debug_logging":
            ops.append(["debug_logging", k, rng.choice([0, 1]),
                        rng.choice([[], ["logAll"], ["logStatusError"], [text_value(rng, "logAll")],
                                    ["logAll", text_value(rng, "logStatusError")]])])
        elif op == "garbage_handle":
            ops.append(["garbage_handle", rng.choice([1, 8, 0xDEADBEEF, 2 ** 40])])
        else:
            ops.append([op, k])
    return ops


def damaged_blob(variant: str, seed: int, blobs: dict, key, other_blob) -> bytes:
    """The serialized state a ``deserialize`` op hands over: the one saved under ``key`` (else
    any saved one), truncated or with a bit flipped (drawn from ``seed``), another FMU's, random
    bytes, or nothing."""
    rnd = random.Random(seed)
    data = blobs.get(key) or next(iter(blobs.values()), None) or b""
    if variant == "truncated" and data:
        data = data[:rnd.randint(0, len(data) - 1)]
    elif variant == "flipped" and data:
        i = rnd.randrange(len(data))
        data = data[:i] + bytes([data[i] ^ (1 << rnd.randrange(8))]) + data[i + 1:]
    elif variant == "other_fmu":
        data = other_blob or b""
    elif variant == "garbage":
        data = bytes(rnd.getrandbits(8) for _ in range(rnd.choice([1, 16, 100, 5000])))
    elif variant == "empty":
        data = b""
    return data


def host_snapshot():
    """What an FMU must leave as it found it: the environment and the handlers of the signals a
    host relies on (compare two snapshots)."""
    import signal

    return dict(os.environ), [signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGSEGV,
                                                             signal.SIGFPE)]


# ------------------------------------------------------------------ the child
def _child(fmu_dir: str, other_dir: str, ops: list) -> dict:
    """Run ``ops`` on the FMU extracted in ``fmu_dir`` with raw ctypes calls; the report."""
    import ctypes
    import math
    from ctypes import POINTER, byref, c_char_p, c_double, c_int, c_size_t, c_uint, c_void_p

    from ctypes import CFUNCTYPE, Structure
    from types import SimpleNamespace
    from xml.etree import ElementTree

    # the FMI 2.0 callback types, as fmpy.fmi2 has them (not imported: the child starts faster)
    fmi2CallbackLoggerTYPE = CFUNCTYPE(None, c_void_p, c_char_p, c_int, c_char_p, c_char_p)
    fmi2CallbackAllocateMemoryTYPE = CFUNCTYPE(c_void_p, c_size_t, c_size_t)
    fmi2CallbackFreeMemoryTYPE = CFUNCTYPE(None, c_void_p)
    fmi2StepFinishedTYPE = CFUNCTYPE(None, c_void_p, c_int)

    class fmi2CallbackFunctions(Structure):
        _fields_ = [("logger", fmi2CallbackLoggerTYPE), ("allocateMemory", fmi2CallbackAllocateMemoryTYPE),
                    ("freeMemory", fmi2CallbackFreeMemoryTYPE), ("stepFinished", fmi2StepFinishedTYPE),
                    ("componentEnvironment", c_void_p)]

    def read_model_description(path, validate=False):
        root = ElementTree.parse(path).getroot()
        variables = []
        for sv in root.find("ModelVariables"):
            kind = next(iter(sv)).tag
            variables.append(SimpleNamespace(valueReference=int(sv.get("valueReference")), type=kind,
                                             causality=sv.get("causality", "local")))
        ident = root.find("CoSimulation").get("modelIdentifier")
        return SimpleNamespace(guid=root.get("guid"), modelVariables=variables,
                               coSimulation=SimpleNamespace(modelIdentifier=ident))

    host_before = host_snapshot()

    def load(d):
        md = read_model_description(os.path.join(d, "modelDescription.xml"), validate=False)
        lib = ctypes.CDLL(os.path.join(d, "binaries", "linux64", md.coSimulation.modelIdentifier + ".so"))
        P = c_void_p
        sig = {
            "fmi2Instantiate": (P, [c_char_p, c_int, c_char_p, c_char_p, POINTER(fmi2CallbackFunctions), c_int, c_int]),
            "fmi2FreeInstance": (None, [P]),
            "fmi2SetupExperiment": (c_int, [P, c_int, c_double, c_double, c_int, c_double]),
            "fmi2EnterInitializationMode": (c_int, [P]), "fmi2ExitInitializationMode": (c_int, [P]),
            "fmi2Terminate": (c_int, [P]), "fmi2Reset": (c_int, [P]),
            "fmi2GetReal": (c_int, [P, P, c_size_t, P]), "fmi2SetReal": (c_int, [P, P, c_size_t, P]),
            "fmi2GetInteger": (c_int, [P, P, c_size_t, P]), "fmi2SetInteger": (c_int, [P, P, c_size_t, P]),
            "fmi2GetBoolean": (c_int, [P, P, c_size_t, P]), "fmi2SetBoolean": (c_int, [P, P, c_size_t, P]),
            "fmi2GetString": (c_int, [P, P, c_size_t, P]), "fmi2SetString": (c_int, [P, P, c_size_t, P]),
            "fmi2DoStep": (c_int, [P, c_double, c_double, c_int]),
            "fmi2GetFMUstate": (c_int, [P, POINTER(c_void_p)]), "fmi2SetFMUstate": (c_int, [P, P]),
            "fmi2FreeFMUstate": (c_int, [P, POINTER(c_void_p)]),
            "fmi2SerializedFMUstateSize": (c_int, [P, P, POINTER(c_size_t)]),
            "fmi2SerializeFMUstate": (c_int, [P, P, P, c_size_t]),
            "fmi2DeSerializeFMUstate": (c_int, [P, P, c_size_t, POINTER(c_void_p)]),
            "fmi2SetDebugLogging": (c_int, [P, c_int, c_size_t, P]),
            "fmi2GetRealStatus": (c_int, [P, c_int, POINTER(c_double)]),
            "fmi2GetBooleanStatus": (c_int, [P, c_int, POINTER(c_int)]),
            "fmi2GetStatus": (c_int, [P, c_int, POINTER(c_int)]),
            "fmi2GetDirectionalDerivative": (c_int, [P, P, c_size_t, P, c_size_t, P, P]),
            "fmi2CancelStep": (c_int, [P]),
        }
        fns = {}
        for name, (res, args) in sig.items():
            f = getattr(lib, name)
            f.restype, f.argtypes = res, args
            fns[name] = f
        return md, fns

    md, F = load(fmu_dir)
    needs_other = any(o[0] in ("set_state", "deserialize") and "other_fmu" in o for o in ops)
    other_md, G = load(other_dir) if needs_other else (None, None)
    kinds = {v.valueReference: v.type for v in md.modelVariables}
    outputs = [v.valueReference for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
    log_count = [0]
    logger = fmi2CallbackLoggerTYPE(lambda env, name, status, cat, msg: log_count.__setitem__(0, log_count[0] + 1))
    cb = fmi2CallbackFunctions(logger, fmi2CallbackAllocateMemoryTYPE(lambda n, s: None),
                               fmi2CallbackFreeMemoryTYPE(lambda p: None), fmi2StepFinishedTYPE(), None)
    uri = Path(fmu_dir, "resources").as_uri().encode()
    inst: dict = {}     # slot -> handle
    times: dict = {}    # slot -> the time the host believes
    states: dict = {}   # slot -> state handle
    blobs: dict = {}    # slot -> serialized bytes
    other = {"inst": None, "state": None, "blob": None}
    report = {"calls": 0, "statuses": {}, "nan": None}

    def count(name, s):
        report["calls"] += 1
        key = f"{name}:{s}"
        report["statuses"][key] = report["statuses"].get(key, 0) + 1
        return s

    def arr(ctype, values):
        return (ctype * max(1, len(values)))(*values)

    def check_finite(call, values, status):
        if status <= 1 and not all(math.isfinite(x) for x in values):
            report["nan"] = f"{call} returned status {status} with {values}"

    # the other FMU: an instance and a state of it, to hand to this one
    oh = needs_other and G["fmi2Instantiate"](b"other", 1, other_md.guid.encode(), Path(other_dir, "resources").as_uri().encode(),
                              byref(cb), 0, 0)
    if oh:
        G["fmi2SetupExperiment"](oh, 0, 0.0, 0.0, 0, 0.0)
        G["fmi2EnterInitializationMode"](oh)
        G["fmi2ExitInitializationMode"](oh)
        st = c_void_p()
        if G["fmi2GetFMUstate"](oh, byref(st)) == 0:
            other["state"] = st
            size = c_size_t()
            if G["fmi2SerializedFMUstateSize"](oh, st, byref(size)) == 0:
                buf = ctypes.create_string_buffer(size.value)
                if G["fmi2SerializeFMUstate"](oh, st, buf, size) == 0:
                    other["blob"] = buf.raw
        other["inst"] = oh

    for op in ops:
        name, k = op[0], op[1] if len(op) > 1 else 0
        h = inst.get(k)
        if name == "instantiate":
            if h is not None:
                continue
            variant, text = op[2], as_bytes(op[3]) if len(op) > 3 else None
            guid = b"{bad}" if variant == "bad_guid" else md.guid.encode() + text if variant == "guid" \
                else md.guid.encode()
            loc = {"bad_uri": b"file:///nonexistent/resources", "uri": uri + text if variant == "uri" else None,
                   "percent_uri": uri + b"%F6"}.get(variant) or uri
            name_ = None if variant == "no_name" else text if variant == "name" else f"i{k}".encode()
            new = F["fmi2Instantiate"](name_, 0 if variant == "me_type" else 1, guid, loc,
                                       None if variant == "no_callbacks" else byref(cb), 0, 0)
            count(name, 0 if new else 3)
            if new:
                inst[k], times[k] = new, 0.0
        elif name == "garbage_handle":
            bad = c_void_p(op[1])
            count("garbage_handle", F["fmi2DoStep"](bad, 0.0, 1e-3, 1))
            count("garbage_handle", F["fmi2Terminate"](bad))
            F["fmi2FreeInstance"](bad)
        elif h is None:
            continue
        elif name == "free":
            F["fmi2FreeInstance"](h)
            count(name, 0)
            del inst[k]
            states.pop(k, None)
            if op[-1] != "again":
                F["fmi2FreeInstance"](h)  # freed twice: must be ignored
        elif name == "setup":
            start, stop = op[2], op[3]
            s = count(name, F["fmi2SetupExperiment"](h, 0, 0.0, start, int(stop is not None),
                                                     0.0 if stop is None else stop))
            if s == 0:
                times[k] = start
        elif name in ("enter", "exit", "terminate", "reset", "unsupported"):
            fn = {"enter": "fmi2EnterInitializationMode", "exit": "fmi2ExitInitializationMode",
                  "terminate": "fmi2Terminate", "reset": "fmi2Reset", "unsupported": "fmi2CancelStep"}[name]
            s = count(name, F[fn](h))
            if name == "reset" and s == 0:
                times[k] = 0.0
            if name == "unsupported":
                vr = arr(c_uint, [outputs[0]])
                out = arr(c_double, [0.0])
                count(name, F["fmi2GetDirectionalDerivative"](h, vr, 1, vr, 1, out, out))
        elif name in ("set_real", "get_real", "get_outputs"):
            vrs = outputs if name == "get_outputs" else op[2]
            vr = arr(c_uint, vrs)
            if name == "set_real":
                vals = arr(c_double, op[3])
                count(name, F["fmi2SetReal"](h, vr, len(vrs), vals))
            else:
                vals = arr(c_double, [0.0] * len(vrs))
                s = count(name, F["fmi2GetReal"](h, vr, len(vrs), vals))
                check_finite(f"fmi2GetReal{vrs[:5]}", list(vals)[:len(vrs)], s)
        elif name in ("set_integer", "get_integer", "set_boolean", "get_boolean"):
            vrs = op[2]
            vr = arr(c_uint, vrs)
            vals = arr(c_int, op[3] if name.startswith("set") else [0] * len(vrs))
            fn = {"set_integer": "fmi2SetInteger", "get_integer": "fmi2GetInteger",
                  "set_boolean": "fmi2SetBoolean", "get_boolean": "fmi2GetBoolean"}[name]
            count(name, F[fn](h, vr, len(vrs), vals))
        elif name == "set_string":
            vrs = op[2]
            vals = arr(c_char_p, [as_bytes(v) for v in op[3]])
            count(name, F["fmi2SetString"](h, arr(c_uint, vrs), len(vrs), vals))
        elif name == "get_string":
            vrs = op[2]
            vals = arr(c_char_p, [None] * len(vrs))
            s = count(name, F["fmi2GetString"](h, arr(c_uint, vrs), len(vrs), vals))
            if s <= 1:
                for i in range(len(vrs)):
                    _ = vals[i]  # readable
        elif name == "do_step":
            t_host = times.get(k, 0.0)
            t = {"now": t_host, "+1": t_host + 1.0, "-1": t_host - 1.0, "nan": float("nan"),
                 "inf": float("inf"), "max": 1.7976931348623157e308}[op[2]]
            s = count(name, F["fmi2DoStep"](h, t, op[3], 1))
            if s == 0:
                times[k] = t + op[3]
                last = c_double()
                s2 = count("status", F["fmi2GetRealStatus"](h, 2, byref(last)))  # fmi2LastSuccessfulTime
                check_finite("fmi2GetRealStatus(fmi2LastSuccessfulTime) after fmi2DoStep", [last.value], s2)
                vals = arr(c_double, [0.0] * len(outputs))
                s2 = count("get_outputs", F["fmi2GetReal"](h, arr(c_uint, outputs), len(outputs), vals))
                check_finite("fmi2GetReal(outputs) after fmi2DoStep", list(vals), s2)
        elif name == "get_state":
            st = states.get(op[2], c_void_p())
            s = count(name, F["fmi2GetFMUstate"](h, byref(st)))
            if s == 0:
                states[op[2]] = st
        elif name == "set_state":
            which = op[3]
            st = (states.get(op[2]) if which == "own" else other["state"] if which == "other_fmu"
                  else c_void_p(0x1234560 + op[2]))
            if st is not None:
                s = count(name, F["fmi2SetFMUstate"](h, st))
                if s == 0 and which == "own":
                    times[k] = None  # the time of the state: unknown here, read the status
                    t = c_double()
                    if F["fmi2GetRealStatus"](h, 2, byref(t)) == 0:
                        times[k] = t.value
                    if times[k] is None:
                        times[k] = 0.0
        elif name == "free_state":
            st = states.pop(op[2], None)
            if st is not None:
                stale = st.value
                count(name, F["fmi2FreeFMUstate"](h, byref(st)))
                count(name, F["fmi2FreeFMUstate"](h, byref(c_void_p(stale))))  # freed twice
        elif name == "serialize" or (name == "deserialize" and not blobs and op[3] in ("valid", "truncated",
                                                                                       "flipped")):
            st = states.get(op[2])
            if st is None:  # take one first
                st = c_void_p()
                if count("get_state", F["fmi2GetFMUstate"](h, byref(st))) != 0:
                    continue
                states[op[2]] = st
            size = c_size_t()
            s = count("serialize", F["fmi2SerializedFMUstateSize"](h, st, byref(size)))
            if s == 0 and size.value < (1 << 28):
                buf = ctypes.create_string_buffer(size.value + 16)
                s = count("serialize", F["fmi2SerializeFMUstate"](h, st, buf, size.value))
                count("serialize", F["fmi2SerializeFMUstate"](h, st, buf, size.value + 16))  # the wrong size
                if s == 0:
                    blobs[op[2]] = buf.raw[:size.value]
        if name == "deserialize":
            data = damaged_blob(op[3], op[4], blobs, op[2], other["blob"])
            st = c_void_p()
            s = count(name, F["fmi2DeSerializeFMUstate"](h, data, len(data), byref(st)))
            if s == 0:
                old = states.pop(op[2], None)
                if old is not None:
                    F["fmi2FreeFMUstate"](h, byref(old))
                states[op[2]] = st
        elif name == "debug_logging":
            cats = arr(c_char_p, [as_bytes(c) for c in op[3]])
            count(name, F["fmi2SetDebugLogging"](h, op[2], len(op[3]), cats))
        elif name == "status":
            t = c_double()
            b = c_int()
            count(name, F["fmi2GetRealStatus"](h, 2, byref(t)))
            count(name, F["fmi2GetBooleanStatus"](h, 3, byref(b)))
            count(name, F["fmi2GetStatus"](h, 0, byref(b)))
    for k, h in list(inst.items()):
        F["fmi2Terminate"](h)
        F["fmi2FreeInstance"](h)
    if other["inst"]:
        G["fmi2FreeInstance"](other["inst"])
    if host_snapshot() != host_before:
        report["poisoned"] = "environment or signal handlers changed"
    report["log_lines"] = log_count[0]
    return report


def _classify(returncode, report_line, stderr, seconds, timed_out, timeout) -> dict:
    if timed_out:
        return {"outcome": "hang", "detail": f"no answer within {timeout:g} s", "calls": None,
                "seconds": seconds, "statuses": {}}
    if returncode != 0 or not report_line:
        return {"outcome": "crash", "detail": f"exit code {returncode}: {stderr[-600:]}", "calls": None,
                "seconds": seconds, "statuses": {}}
    report = json.loads(report_line)
    outcome = "nan" if report.get("nan") else "poisoned" if report.get("poisoned") else "ok"
    return {"outcome": outcome, "detail": report.get("nan") or report.get("poisoned") or "",
            "calls": report["calls"], "seconds": seconds, "statuses": report["statuses"]}


def run_sequence(fmu_dir, other_dir, ops: list, timeout: float = 120.0, zygote=None) -> dict:
    """Run ``ops`` in a child process; ``{"outcome", "detail", "calls", "seconds", "statuses"}``.

    The child is a new interpreter, or, with a :class:`Zygote`, a fork of one that has already
    imported numpy, scipy and numba (a process of its own as well, started in much less time)."""
    if zygote is not None:
        return zygote.run(fmu_dir, other_dir, ops, timeout)
    t0 = time.perf_counter()
    args = [sys.executable, "-m", "harness.testing.fmi_fuzz", str(fmu_dir), str(other_dir)]
    try:
        res = subprocess.run(args, input=json.dumps(ops), capture_output=True, text=True, timeout=timeout,
                             cwd=str(Path(__file__).resolve().parents[2]))
    except subprocess.TimeoutExpired:
        return _classify(None, None, "", time.perf_counter() - t0, True, timeout)
    line = next((ln for ln in reversed(res.stdout.splitlines()) if ln.startswith("{")), None)
    return _classify(res.returncode, line, res.stderr, time.perf_counter() - t0, False, timeout)


class Zygote:
    """A process that imports what every FMU imports once, then forks one child per sequence
    (``python -m harness.testing.fmi_fuzz --zygote``: jobs on stdin, outcomes on stdout, a line each)."""

    def __init__(self):
        self.proc = None

    def _start(self):
        self.proc = subprocess.Popen([sys.executable, "-m", "harness.testing.fmi_fuzz", "--zygote"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True, cwd=str(Path(__file__).resolve().parents[2]))

    def run(self, fmu_dir, other_dir, ops, timeout) -> dict:
        if self.proc is None or self.proc.poll() is not None:
            self._start()
        t0 = time.perf_counter()
        self.proc.stdin.write(json.dumps({"fmu_dir": str(fmu_dir), "other_dir": str(other_dir), "ops": ops,
                                          "timeout": timeout}) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:  # the zygote itself died: say so, and start a new one next time
            self.proc = None
            return _classify(-1, None, "the zygote process died", time.perf_counter() - t0, False, timeout)
        r = json.loads(line)
        return _classify(r["returncode"], r["report"], r["stderr"], time.perf_counter() - t0, r["timed_out"],
                         timeout)

    def close(self):
        if self.proc is not None and self.proc.poll() is None:
            self.proc.stdin.close()
            self.proc.wait(timeout=30)


def _zygote_main() -> None:
    import select
    import signal
    import tempfile

    import numpy  # noqa: F401 - what every flexarm FMU imports, once, before the forks
    import scipy.integrate  # noqa: F401
    try:
        import numba  # noqa: F401
    except ImportError:
        pass
    out = sys.stdout
    for line in sys.stdin:
        job = json.loads(line)
        r, w = os.pipe()
        err = tempfile.TemporaryFile()
        pid = os.fork()
        if pid == 0:  # the child: its own process, its stdout away from the protocol
            code = 0
            try:
                os.close(r)
                devnull = os.open(os.devnull, os.O_WRONLY)
                os.dup2(devnull, 1)
                os.dup2(err.fileno(), 2)
                data = json.dumps(_child(job["fmu_dir"], job["other_dir"], job["ops"])).encode()
                while data:
                    data = data[os.write(w, data):]
            except BaseException:  # noqa: BLE001 - a harness error: a non-zero exit, with its traceback
                import traceback
                traceback.print_exc()
                code = 3
            finally:
                os._exit(code)
        os.close(w)
        deadline = time.monotonic() + job["timeout"]
        chunks, timed_out = [], False
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                timed_out = True
                break
            ready, _, _ = select.select([r], [], [], min(left, 1.0))
            if ready:
                chunk = os.read(r, 65536)
                if not chunk:
                    break
                chunks.append(chunk)
        if timed_out:
            os.kill(pid, signal.SIGKILL)
        _, status = os.waitpid(pid, 0)
        os.close(r)
        code = -os.WTERMSIG(status) if os.WIFSIGNALED(status) else os.WEXITSTATUS(status)
        err.seek(0)
        stderr = err.read()[-2000:].decode("utf-8", "replace")
        err.close()
        report = b"".join(chunks).decode("utf-8", "replace") or None
        out.write(json.dumps({"returncode": None if timed_out else code, "report": report, "stderr": stderr,
                              "timed_out": timed_out}) + "\n")
        out.flush()


def campaign(fmus: dict, seeds, workers: int = 2, n_ops: int = 60, timeout: float = 120.0, progress=None,
             on_result=None) -> dict:
    """Fuzz each FMU of ``fmus`` (``{name: (extracted folder, another FMU's extracted folder)}``)
    with every seed. Returns ``{"counts": {fmu: {outcome: n}}, "failures": [...], "calls": n,
    "seconds": wall time}``; ``on_result(fmu, seed, outcome)`` is called after each sequence."""
    variables = {name: _variables(Path(d)) for name, (d, _) in fmus.items()}
    # seed by seed, every FMU in turn: a campaign stopped early has tried each FMU as often
    jobs = [(name, seed, d, other, sequence(seed, variables[name], n_ops))
            for seed in seeds for name, (d, other) in fmus.items()]
    counts = {name: {o: 0 for o in OUTCOMES} for name in fmus}
    failures, calls = [], 0
    t0 = time.perf_counter()

    import threading

    local = threading.local()
    zygotes = []

    def one(job):
        name, seed, d, other, ops = job
        if not hasattr(local, "zygote"):
            local.zygote = Zygote()
            zygotes.append(local.zygote)
        return name, seed, run_sequence(d, other, ops, timeout, zygote=local.zygote)

    with ThreadPoolExecutor(max_workers=workers) as pool:
        for k, (name, seed, r) in enumerate(pool.map(one, jobs)):
            counts[name][r["outcome"]] += 1
            calls += r["calls"] or 0
            if r["outcome"] != "ok":
                failures.append({"fmu": name, "seed": seed, **r})
            if on_result:
                on_result(name, seed, r)
            if progress:
                progress(k + 1, len(jobs))
    for z in zygotes:
        z.close()
    return {"counts": counts, "failures": failures, "calls": calls, "seconds": time.perf_counter() - t0}


def extracted(fmu, folder) -> Path:
    """``fmu`` extracted into ``folder`` (its ``modelDescription.xml`` at the top)."""
    import zipfile

    folder = Path(folder)
    with zipfile.ZipFile(fmu) as z:
        z.extractall(folder)
    return folder


if __name__ == "__main__":
    if sys.argv[1:] == ["--zygote"]:
        _zygote_main()
    else:  # the child: ops on stdin, the report as the last line of stdout
        _ops = json.loads(sys.stdin.read())
        _report = _child(sys.argv[1], sys.argv[2], _ops)
        print(json.dumps(_report), flush=True)
