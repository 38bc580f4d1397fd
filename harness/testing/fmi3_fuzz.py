"""Fuzzing an FMU's FMI 3.0 co-simulation interface: random call sequences, each in its own process.

The FMI 3.0 counterpart of :mod:`harness.testing.fmi_fuzz` (whose child processes, outcomes and
:class:`~harness.testing.fmi_fuzz.Zygote` it reuses): :func:`sequence` draws, from a seed, raw fmi3
calls on one FMU, made by :func:`_child` with ``ctypes`` as a C host would make them. Every
function of a co-simulation run comes in random order (after a well-formed start most of the
time), with value references of the wrong type or none, a number of values other than the
variables hold (``nValues``), NaN / inf / huge / tiny values, start times and steps, steps that
end at infinity or where they start, integer extremes, text that is not UTF-8 or is hostile
(format directives, control characters, 100 kB) as instance names, instantiation tokens,
resource paths, log categories and String values, a NULL instance name, FMU states of other instances and of another FMU, and
damaged serialized states. What is checked is the
host's safety: no crash, no hang, no Real that is not finite after fmi3OK, the host's
environment unchanged; any status is acceptable.

Calls that only a guard in front of the binary survives are left out unless ``misuse=True`` (the
FMI 3.0 guard, ``harness/engine/native/fmi3_guard.c``): an instance used after fmi3FreeInstance, a handle that is no
instance, an FMU state freed twice, the model-exchange functions on a co-simulation instance.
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

from harness.testing.fmi_fuzz import (BAD_UTF8, MAX_STEPS, OUTCOMES, REALS, START_TIMES, STEPS, STRINGS,  # noqa: F401
                                     Zygote, _classify, as_bytes, damaged_blob, extracted, host_snapshot, text_value)

INTEGERS = [0, 1, 2, 3, -1, 10, 200, 2000, 20000, 2 ** 31 - 1, -2 ** 31, 2 ** 31 - 2, -2 ** 31 + 1]
#: Value counts relative to what the variables hold: mostly right, sometimes one off or none.
COUNT_DELTAS = [0] * 8 + [-1, 1, 5, "zero"]


def _variables(fmu_dir: Path) -> list:
    """``[(vr, type, causality, variability, name, number of values)]`` from the model description."""
    from fmpy import read_model_description

    from harness.engine.fmu_instance import element_names

    md = read_model_description(str(Path(fmu_dir) / "modelDescription.xml"), validate=False)
    return [(v.valueReference, v.type, v.causality or "local", v.variability or "continuous", v.name,
             len(element_names(v))) for v in md.modelVariables]


def sequence(seed: int, variables: list, n_ops: int = 60, misuse: bool = False) -> list:
    """A random call sequence (a list of JSON-ready ops) for an FMU with ``variables``."""
    rng = random.Random(seed)
    by_type = {t: [v for v in variables if v[1] == t] for t in ("Float64", "Int32", "Boolean", "String")}
    settable = {t: [v for v in vs if v[2] in ("parameter", "input")] for t, vs in by_type.items()}
    n_vars = len(variables)
    ops: list = []

    def refs(kind, settable_only):
        pool = settable[kind] if settable_only and settable[kind] else by_type[kind]
        n = rng.choice([0, 1, 1, 1, 2, 3]) if rng.random() < 0.9 else rng.randint(10, 30)
        out = []
        for _ in range(n):
            r = rng.random()
            if r < 0.85 and pool:
                out.append(rng.choice(pool))
            elif r < 0.95:
                out.append(rng.choice(variables))  # maybe another type
            else:
                out.append((rng.choice([n_vars, n_vars + 7, 2 ** 31, 2 ** 32 - 1]), None, None, None, None, 1))
        return out

    def count(chosen):
        n = sum(v[5] for v in chosen)
        d = rng.choice(COUNT_DELTAS)
        return 0 if d == "zero" else max(0, n + d)

    def real():
        return rng.uniform(-0.1, 0.1) if rng.random() < 0.75 else rng.choice(REALS)

    instance = lambda: 0 if rng.random() < 0.85 else rng.choice([1, 2])  # noqa: E731 - which instance slot
    if rng.random() < 0.7:  # a well-formed start, so that stepping is reached
        ops += [["instantiate", 0, "good"], ["enter", 0, None, rng.choice([0.0] * 6 + [0.5] + START_TIMES[4:9]), None]]
        s = [v for v in settable["String"] if v[4] == "integrator"]
        if s and rng.random() < 0.6:
            ops.append(["set_string", 0, [s[0][0]], [rng.choice(STRINGS[:7])], 1])
        m = [v for v in settable["Int32"] if v[4] == "max_steps"]
        if m and rng.random() < 0.6:
            ops.append(["set_int32", 0, [m[0][0]], [rng.choice(MAX_STEPS)], 1])
        ops.append(["exit", 0])
    kinds = ["instantiate", "free", "enter", "exit", "terminate", "reset", "set_float64", "get_float64",
             "set_int32", "get_int32", "set_string", "get_string", "set_boolean", "get_boolean", "do_step",
             "get_state", "set_state", "free_state", "serialize", "deserialize", "debug_logging", "unsupported",
             "get_outputs", "no_name", "bad_utf8"]
    weights = [3, 1, 2, 2, 1, 1, 8, 6, 2, 1, 2, 1, 1, 1, 12, 3, 3, 2, 2, 3, 1, 1, 4, 1, 1]
    if misuse:
        kinds += ["use_after_free", "garbage_handle", "state_twice", "model_exchange"]
        weights += [1, 1, 1, 1]
    while len(ops) < n_ops:
        k = instance()
        op = rng.choices(kinds, weights=weights)[0]
        if op == "instantiate":
            variant = rng.choice(["good"] * 6 + ["bad_token", "bad_path", "empty_path", "name", "token", "path"])
            # name, token, path: that argument hostile or not UTF-8
            text = text_value(rng, "i") if variant in ("name", "token", "path") else None
            ops.append(["instantiate", k, variant] + ([text] if text is not None else []))
        elif op == "enter":
            ops.append(["enter", k, rng.choice([None, None, 1e-6, -1.0, float("nan")]),
                        rng.choice([0.0, 0.0, 0.5, 1e300] + START_TIMES[5:]),
                        rng.choice([None, None, 10.0, -1.0, float("nan")])])
        elif op in ("set_float64", "get_float64"):
            chosen = refs("Float64", op.startswith("set") and rng.random() < 0.9)
            if op == "set_float64" and rng.random() < 0.7:  # mostly inputs, which may be set at every step
                inputs = [v for v in settable["Float64"] if v[2] == "input"]
                chosen = [rng.choice(inputs) for _ in chosen] if inputs else chosen
            n = count(chosen)
            ops.append([op, k, [v[0] for v in chosen], [real() for _ in range(n)] if op.startswith("set") else None, n])
        elif op in ("set_int32", "get_int32", "set_boolean", "get_boolean"):
            chosen = refs("Int32" if "int" in op else "Boolean", op.startswith("set"))
            n = count(chosen)
            vals = [rng.choice(INTEGERS) if "int" in op else rng.choice([0, 1]) for _ in range(n)]
            ops.append([op, k, [v[0] for v in chosen], vals if op.startswith("set") else None, n])
        elif op in ("set_string", "get_string"):
            chosen = refs("String", op.startswith("set"))
            n = count(chosen)
            ops.append([op, k, [v[0] for v in chosen], [rng.choice(STRINGS) if rng.random() < 0.7
                                                        else text_value(rng, "DOPRI5") for _ in range(n)], n])
        elif op == "do_step":
            ops.append(["do_step", k, rng.choice(["now"] * 12 + ["+1", "-1", "nan", "inf", "max"]),
                        1e-3 if rng.random() < 0.5 else rng.choice(STEPS)])
        elif op in ("get_state", "serialize", "free_state"):
            ops.append([op, k, rng.randint(0, 3)])
        elif op == "set_state":
            ops.append(["set_state", k, rng.randint(0, 3), rng.choice(["own", "own", "other_fmu"])])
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
        elif op == "bad_utf8":
            s = [v for v in settable["String"]]
            ops.append(["bad_utf8", k, [s[0][0]] if s else [], rng.choice(BAD_UTF8).hex()])
        else:
            ops.append([op, k])
    return ops


# ------------------------------------------------------------------ the child
def _child(fmu_dir: str, other_dir: str, ops: list) -> dict:
    """Run ``ops`` on the FMU extracted in ``fmu_dir`` with raw ctypes calls; the report."""
    import ctypes
    import math
    from ctypes import (CFUNCTYPE, POINTER, byref, c_bool, c_char_p, c_double, c_int, c_int32, c_size_t, c_uint32,
                        c_void_p)
    from xml.etree import ElementTree

    LOGGER = CFUNCTYPE(None, c_void_p, c_int, c_char_p, c_char_p)
    host_before = host_snapshot()

    def load(d):
        root = ElementTree.parse(os.path.join(d, "modelDescription.xml")).getroot()
        ident = root.find("CoSimulation").get("modelIdentifier")
        variables = [(int(v.get("valueReference")), v.tag, v.get("causality", "local")) for v in root.find("ModelVariables")]
        arch = {"x86_64": "x86_64", "aarch64": "aarch64"}[os.uname().machine]
        lib = ctypes.CDLL(os.path.join(d, "binaries", f"{arch}-linux", ident + ".so"))
        P, S, B, D, U = c_void_p, c_size_t, c_bool, c_double, POINTER(c_uint32)
        sig = {
            "fmi3InstantiateCoSimulation": (P, [c_char_p, c_char_p, c_char_p, B, B, B, B, P, S, P, LOGGER, P]),
            "fmi3InstantiateModelExchange": (P, [c_char_p, c_char_p, c_char_p, B, B, P, LOGGER]),
            "fmi3FreeInstance": (None, [P]),
            "fmi3EnterInitializationMode": (c_int, [P, B, D, D, B, D]), "fmi3ExitInitializationMode": (c_int, [P]),
            "fmi3Terminate": (c_int, [P]), "fmi3Reset": (c_int, [P]),
            "fmi3GetFloat64": (c_int, [P, U, S, P, S]), "fmi3SetFloat64": (c_int, [P, U, S, P, S]),
            "fmi3GetInt32": (c_int, [P, U, S, P, S]), "fmi3SetInt32": (c_int, [P, U, S, P, S]),
            "fmi3GetBoolean": (c_int, [P, U, S, P, S]), "fmi3SetBoolean": (c_int, [P, U, S, P, S]),
            "fmi3GetString": (c_int, [P, U, S, P, S]), "fmi3SetString": (c_int, [P, U, S, P, S]),
            "fmi3GetFloat32": (c_int, [P, U, S, P, S]),
            "fmi3DoStep": (c_int, [P, D, D, B, POINTER(c_bool), POINTER(c_bool), POINTER(c_bool), POINTER(c_double)]),
            "fmi3GetFMUState": (c_int, [P, POINTER(c_void_p)]), "fmi3SetFMUState": (c_int, [P, P]),
            "fmi3FreeFMUState": (c_int, [P, POINTER(c_void_p)]),
            "fmi3SerializedFMUStateSize": (c_int, [P, P, POINTER(c_size_t)]),
            "fmi3SerializeFMUState": (c_int, [P, P, P, S]),
            "fmi3DeserializeFMUState": (c_int, [P, P, S, POINTER(c_void_p)]),
            "fmi3SetDebugLogging": (c_int, [P, B, S, P]),
            "fmi3GetDirectionalDerivative": (c_int, [P, U, S, U, S, P, S, P, S]),
            "fmi3EnterEventMode": (c_int, [P]), "fmi3SetTime": (c_int, [P, D]),
            "fmi3UpdateDiscreteStates": (c_int, [P] + [POINTER(c_bool)] * 5 + [POINTER(c_double)]),
        }
        fns = {}
        for name, (res, args) in sig.items():
            f = getattr(lib, name)
            f.restype, f.argtypes = res, args
            fns[name] = f
        return root.get("instantiationToken"), variables, fns

    token, variables, F = load(fmu_dir)
    needs_other = any(o[0] in ("set_state", "deserialize") and "other_fmu" in o for o in ops)
    other_token, _, G = load(other_dir) if needs_other else (None, None, None)
    outputs = [vr for vr, kind, causality in variables if causality == "output" and kind == "Float64"]
    sizes = {}
    for v in ElementTree.parse(os.path.join(fmu_dir, "modelDescription.xml")).getroot().find("ModelVariables"):
        n = 1
        for dim in v.findall("Dimension"):
            n *= int(dim.get("start"))
        sizes[int(v.get("valueReference"))] = n
    n_outputs = sum(sizes[vr] for vr in outputs)
    log_count = [0]
    logger = LOGGER(lambda env, status, cat, msg: log_count.__setitem__(0, log_count[0] + 1))
    path = os.path.join(fmu_dir, "resources").encode()
    inst: dict = {}     # slot -> handle
    freed: list = []    # handles freed (misuse: used again)
    times: dict = {}    # slot -> the time the host believes
    states: dict = {}   # (slot, index) -> state handle
    blobs: dict = {}    # index -> serialized bytes
    other = {"inst": None, "state": None, "blob": None}
    report = {"calls": 0, "statuses": {}, "nan": None}

    def count(name, s):
        report["calls"] += 1
        key = f"{name}:{s}"
        report["statuses"][key] = report["statuses"].get(key, 0) + 1
        return s

    def arr(ctype, values, n=0):
        values = list(values) + [0] * max(0, n - len(values))  # a host's buffer holds at least nValues
        return (ctype * max(1, len(values)))(*values)

    def check_finite(call, values, status):
        if status <= 1 and not all(math.isfinite(x) for x in values):
            report["nan"] = f"{call} returned status {status} with {values[:8]}"

    def instantiate(fns, tok, where, name=b"i"):
        return fns["fmi3InstantiateCoSimulation"](name, tok, where, False, True, False, False, None, 0, None,
                                                  logger, None)

    if needs_other:  # the other FMU: an instance and a state of it, to hand to this one
        oh = instantiate(G, other_token.encode(), os.path.join(other_dir, "resources").encode(), b"other")
        if oh:
            G["fmi3EnterInitializationMode"](oh, False, 0.0, 0.0, False, 0.0)
            G["fmi3ExitInitializationMode"](oh)
            st = c_void_p()
            if G["fmi3GetFMUState"](oh, byref(st)) == 0:
                other["state"] = st
                size = c_size_t()
                if G["fmi3SerializedFMUStateSize"](oh, st, byref(size)) == 0:
                    buf = ctypes.create_string_buffer(size.value)
                    if G["fmi3SerializeFMUState"](oh, st, buf, size) == 0:
                        other["blob"] = buf.raw
            other["inst"] = oh

    flags = [c_bool() for _ in range(5)]
    for op in ops:
        name, k = op[0], op[1] if len(op) > 1 else 0
        h = inst.get(k)
        if name == "instantiate":
            if h is not None:
                continue
            variant, text = op[2], as_bytes(op[3]) if len(op) > 3 else None
            where = {"bad_path": b"/nonexistent/resources", "empty_path": b"",
                     "path": path + text if variant == "path" else None}.get(variant) or path
            if variant == "empty_path":
                where = b""
            tok = b"{bad}" if variant == "bad_token" else token.encode() + text if variant == "token" \
                else token.encode()
            new = instantiate(F, tok, where, text if variant == "name" else f"i{k}".encode())
            count(name, 0 if new else 3)
            if new:
                inst[k], times[k] = new, 0.0
        elif name == "no_name":
            new = instantiate(F, token.encode(), path, None)
            count(name, 0 if new else 3)
            if new and k not in inst:
                inst[k], times[k] = new, 0.0
        elif name == "garbage_handle":
            bad = c_void_p(op[1])
            count(name, F["fmi3DoStep"](bad, 0.0, 1e-3, True, *[byref(f) for f in flags[:3]], byref(c_double())))
            count(name, F["fmi3Terminate"](bad))
        elif name == "use_after_free":
            if freed:
                count(name, F["fmi3DoStep"](freed[-1], 0.0, 1e-3, True, *[byref(f) for f in flags[:3]],
                                            byref(c_double())))
                F["fmi3FreeInstance"](freed[-1])
        elif h is None:
            continue
        elif name == "free":
            F["fmi3FreeInstance"](h)
            count(name, 0)
            freed.append(h)
            del inst[k]
            for key in [key for key in states if key[0] == k]:
                del states[key]
        elif name == "enter":
            tol, start, stop = op[2], op[3], op[4]
            s = count(name, F["fmi3EnterInitializationMode"](h, tol is not None, tol or 0.0, start, stop is not None,
                                                              0.0 if stop is None else stop))
            if s == 0:
                times[k] = start
        elif name in ("exit", "terminate", "reset"):
            fn = {"exit": "fmi3ExitInitializationMode", "terminate": "fmi3Terminate", "reset": "fmi3Reset"}[name]
            s = count(name, F[fn](h))
            if name == "reset" and s == 0:
                times[k] = 0.0
        elif name == "unsupported":
            vr = arr(c_uint32, [outputs[0]])
            out = arr(c_double, [0.0])
            count(name, F["fmi3GetDirectionalDerivative"](h, vr, 1, vr, 1, out, 1, out, 1))
            count(name, F["fmi3GetFloat32"](h, vr, 0, out, 0))
        elif name == "model_exchange":
            count(name, F["fmi3EnterEventMode"](h))
            count(name, F["fmi3SetTime"](h, 0.25))
        elif name in ("set_float64", "get_float64", "get_outputs"):
            vrs, n = (outputs, n_outputs) if name == "get_outputs" else (op[2], op[4])
            vr = arr(c_uint32, vrs)
            if name == "set_float64":
                count(name, F["fmi3SetFloat64"](h, vr, len(vrs), arr(c_double, op[3], n), n))
            else:
                vals = arr(c_double, [], n)
                s = count(name, F["fmi3GetFloat64"](h, vr, len(vrs), vals, n))
                check_finite(f"fmi3GetFloat64{vrs[:5]} nValues {n}", list(vals)[:n], s)
        elif name in ("set_int32", "get_int32", "set_boolean", "get_boolean"):
            vrs, n = op[2], op[4]
            ctype = c_int32 if "int" in name else c_bool
            vals = arr(ctype, op[3] if name.startswith("set") else [], n)
            fn = {"set_int32": "fmi3SetInt32", "get_int32": "fmi3GetInt32", "set_boolean": "fmi3SetBoolean",
                  "get_boolean": "fmi3GetBoolean"}[name]
            count(name, F[fn](h, arr(c_uint32, vrs), len(vrs), vals, n))
        elif name in ("set_string", "bad_utf8"):
            vrs = op[2]
            raw = [as_bytes(v) for v in op[3]] if name == "set_string" else [bytes.fromhex(op[3])] * len(vrs)
            n = op[4] if name == "set_string" else len(vrs)
            vals = (c_char_p * max(1, n))(*(raw + [b""] * (n - len(raw)))[:max(1, n)])
            count(name, F["fmi3SetString"](h, arr(c_uint32, vrs), len(vrs), vals, n))
        elif name == "get_string":
            vrs, n = op[2], op[4]
            vals = (c_char_p * max(1, n))()
            s = count(name, F["fmi3GetString"](h, arr(c_uint32, vrs), len(vrs), vals, n))
            if s <= 1:
                for i in range(n):
                    _ = vals[i]  # readable
        elif name == "do_step":
            t_host = times.get(k, 0.0)
            t = {"now": t_host, "+1": t_host + 1.0, "-1": t_host - 1.0, "nan": float("nan"),
                 "inf": float("inf"), "max": 1.7976931348623157e308}[op[2]]
            last = c_double()
            s = count(name, F["fmi3DoStep"](h, t, op[3], True, *[byref(f) for f in flags[:3]], byref(last)))
            if s == 0:
                times[k] = t + op[3]
                check_finite("fmi3DoStep's lastSuccessfulTime", [last.value], s)
                vals = arr(c_double, [], n_outputs)
                s2 = count("get_outputs", F["fmi3GetFloat64"](h, arr(c_uint32, outputs), len(outputs), vals,
                                                              n_outputs))
                check_finite("fmi3GetFloat64(outputs) after fmi3DoStep", list(vals), s2)
        elif name == "get_state":
            key = (k, op[2])
            st = states.get(key, c_void_p())
            s = count(name, F["fmi3GetFMUState"](h, byref(st)))
            if s == 0:
                states[key] = st
        elif name == "set_state":
            st = states.get((k, op[2])) if op[3] == "own" else other["state"]
            if st is not None:
                s = count(name, F["fmi3SetFMUState"](h, st))
                if s == 0 and op[3] == "own":
                    times[k] = None  # the time of the state: read it (the independent variable)
                    t = arr(c_double, [0.0])
                    tvr = [vr for vr, kind, causality in variables if causality == "independent"]
                    if tvr and F["fmi3GetFloat64"](h, arr(c_uint32, tvr), 1, t, 1) == 0:
                        times[k] = t[0]
                    if times[k] is None:
                        times[k] = 0.0
        elif name == "free_state":
            st = states.pop((k, op[2]), None)
            if st is not None:
                stale = st.value
                count(name, F["fmi3FreeFMUState"](h, byref(st)))
                if "state_twice" in (o[0] for o in ops):  # misuse: freed twice
                    count(name, F["fmi3FreeFMUState"](h, byref(c_void_p(stale))))
        elif name == "state_twice":
            pass  # (marks the sequence: free_state frees twice)
        elif name == "serialize" or (name == "deserialize" and not blobs and op[3] in ("valid", "truncated",
                                                                                       "flipped")):
            key = (k, op[2])
            st = states.get(key)
            if st is None:  # take one first
                st = c_void_p()
                if count("get_state", F["fmi3GetFMUState"](h, byref(st))) != 0:
                    continue
                states[key] = st
            size = c_size_t()
            s = count("serialize", F["fmi3SerializedFMUStateSize"](h, st, byref(size)))
            if s == 0 and size.value < (1 << 28):
                buf = ctypes.create_string_buffer(size.value + 16)
                s = count("serialize", F["fmi3SerializeFMUState"](h, st, buf, size.value))
                if s == 0:
                    blobs[op[2]] = buf.raw[:size.value]
        if name == "deserialize":
            data = damaged_blob(op[3], op[4], blobs, op[2], other["blob"])
            st = c_void_p()
            s = count(name, F["fmi3DeserializeFMUState"](h, data, len(data), byref(st)))
            if s == 0:
                old = states.pop((k, op[2]), None)
                if old is not None:
                    F["fmi3FreeFMUState"](h, byref(old))
                states[(k, op[2])] = st
        elif name == "debug_logging":
            cats = (c_char_p * max(1, len(op[3])))(*[as_bytes(c) for c in op[3]])
            count(name, F["fmi3SetDebugLogging"](h, bool(op[2]), len(op[3]), cats))
    for k, h in list(inst.items()):
        F["fmi3Terminate"](h)
        F["fmi3FreeInstance"](h)
    if other["inst"]:
        G["fmi3FreeInstance"](other["inst"])
    if host_snapshot() != host_before:
        report["poisoned"] = "environment or signal handlers changed"
    report["log_lines"] = log_count[0]
    return report


class Zygote3(Zygote):
    """:class:`harness.testing.fmi_fuzz.Zygote` running this module's child (``python -m harness.testing.fmi3_fuzz --zygote``)."""

    def _start(self):
        self.proc = subprocess.Popen([sys.executable, "-m", "harness.testing.fmi3_fuzz", "--zygote"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True, cwd=str(Path(__file__).resolve().parents[2]))


def campaign(fmus: dict, seeds, workers: int = 2, n_ops: int = 60, timeout: float = 120.0, misuse: bool = False,
             progress=None, on_result=None) -> dict:
    """Fuzz each FMU of ``fmus`` (``{name: (extracted folder, another FMU's extracted folder)}``)
    with every seed, as :func:`harness.testing.fmi_fuzz.campaign`. Returns ``{"counts": {fmu: {outcome: n}},
    "failures": [...], "calls": n, "seconds": wall time}``; ``on_result(fmu, seed, outcome)`` is called
    after each sequence."""
    import threading

    variables = {name: _variables(Path(d)) for name, (d, _) in fmus.items()}
    # seed by seed, every FMU in turn: a campaign stopped early has tried each FMU as often
    jobs = [(name, seed, d, other, sequence(seed, variables[name], n_ops, misuse))
            for seed in seeds for name, (d, other) in fmus.items()]
    counts = {name: {o: 0 for o in OUTCOMES} for name in fmus}
    failures, calls = [], 0
    t0 = time.perf_counter()
    local, zygotes = threading.local(), []

    def one(job):
        name, seed, d, other, ops = job
        if not hasattr(local, "zygote"):
            local.zygote = Zygote3()
            zygotes.append(local.zygote)
        return name, seed, ops, local.zygote.run(d, other, ops, timeout)

    with ThreadPoolExecutor(max_workers=workers) as pool:
        for k, (name, seed, ops, r) in enumerate(pool.map(one, jobs)):
            counts[name][r["outcome"]] += 1
            calls += r["calls"] or 0
            if r["outcome"] != "ok":
                failures.append({"fmu": name, "seed": seed, "ops": ops, **r})
            if on_result:
                on_result(name, seed, r)
            if progress:
                progress(k + 1, len(jobs))
    for z in zygotes:
        z.close()
    return {"counts": counts, "failures": failures, "calls": calls, "seconds": time.perf_counter() - t0}


def _zygote_main() -> None:
    import harness.testing.fmi_fuzz as fmi2_fuzz

    try:  # what every pythonfmu3 FMU imports, once, before the forks (the FMUs' own modules
        import pythonfmu3  # noqa: F401  # are theirs: the engine knows no model library)
    except ImportError:
        pass
    fmi2_fuzz._child = _child  # the FMI 2.0 zygote's loop, running this module's child
    fmi2_fuzz._zygote_main()


if __name__ == "__main__":
    if sys.argv[1:] == ["--zygote"]:
        _zygote_main()
    else:  # the child: ops on stdin, the report as the last line of stdout
        print(json.dumps(_child(sys.argv[1], sys.argv[2], json.loads(sys.stdin.read()))), flush=True)
