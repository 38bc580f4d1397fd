"""The FMI 3.0 guard (harness/engine/native/fmi3_guard.c): freed, foreign and garbage instance and FMU
state handles answer fmi3Error (fmi3FreeInstance of one is ignored) instead of ending the host."""
import json
import subprocess
import sys
import textwrap
import warnings
import zipfile

import pytest

from harness.build import build_plant
from harness.testing.fmi3_fuzz import campaign

pytest.importorskip("pythonfmu3")

SEQUENCES_PER_FMU = 25  # 50 in all; the campaign of docs/interop.md ran 500 per FMU


def test_the_forwarding_functions_are_generated_from_the_header():
    import importlib.util

    from harness.engine.native import HERE

    spec = importlib.util.spec_from_file_location("gen_fmi3_forward", HERE / "gen_fmi3_forward.py")
    gen_fmi3_forward = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen_fmi3_forward)
    assert gen_fmi3_forward.OUTPUT.read_text() == gen_fmi3_forward.generate(), \
        "run python harness/engine/native/gen_fmi3_forward.py"


def test_the_binary_is_the_guard_with_pythonfmu3s_library_and_the_runtime_file(fmi3_fuzz_targets):
    d = fmi3_fuzz_targets["plant"][0]
    binaries = d / "binaries" / "x86_64-linux"
    assert sorted(p.name for p in binaries.iterdir()) == ["FlexibleArm.so", "pythonfmu3-export.so"]
    assert b"pythonfmu3-export.so" in (binaries / "FlexibleArm.so").read_bytes()
    # what the guard needs to load Python in a host without it, and the token it checks
    from xml.etree import ElementTree

    token = ElementTree.parse(d / "modelDescription.xml").getroot().get("instantiationToken")
    runtime = (d / "resources" / "flexarm_runtime.txt").read_text().splitlines()
    assert f"guid\t{token}" in runtime and "python\tlibpython\t" in "\n".join(runtime), runtime


def test_misuse_fuzz_neither_crashes_nor_hangs(fmi3_fuzz_targets):
    result = campaign(fmi3_fuzz_targets, range(SEQUENCES_PER_FMU), workers=2, timeout=120, misuse=True)
    print(f"\n{result['counts']}, {result['calls']} calls in {result['seconds']:.0f} s")
    bad = [f"{f['fmu']} seed {f['seed']}: {f['outcome']} ({f['detail'][:300]})" for f in result["failures"]]
    assert not bad, "\n".join(bad)
    for name in fmi3_fuzz_targets:
        assert result["counts"][name]["ok"] == SEQUENCES_PER_FMU
    assert result["calls"] > 2 * SEQUENCES_PER_FMU * 25


# What the ctypes hosts below share: the FMU's binary loaded, the signatures of the calls they make
_HOST_PREAMBLE = textwrap.dedent(r"""
    import ctypes, json, sys
    from ctypes import CFUNCTYPE, POINTER, byref, c_bool, c_char_p, c_double, c_int, c_size_t, c_void_p
    from xml.etree import ElementTree
    d = sys.argv[1]
    root = ElementTree.parse(d + "/modelDescription.xml").getroot()
    lib = ctypes.CDLL(d + "/binaries/x86_64-linux/" + root.find("CoSimulation").get("modelIdentifier") + ".so")
    LOGGER = CFUNCTYPE(None, c_void_p, c_int, c_char_p, c_char_p)
    logger = LOGGER(lambda *a: None)
    P = c_void_p
    lib.fmi3InstantiateCoSimulation.restype = P
    lib.fmi3InstantiateCoSimulation.argtypes = [c_char_p, c_char_p, c_char_p, c_bool, c_bool, c_bool, c_bool, P,
                                                c_size_t, P, LOGGER, P]
    lib.fmi3GetVersion.restype = c_char_p
    for f in ("fmi3FreeInstance", "fmi3Terminate", "fmi3ExitInitializationMode", "fmi3EnterEventMode"):
        getattr(lib, f).argtypes = [P]
    lib.fmi3EnterInitializationMode.argtypes = [P, c_bool, c_double, c_double, c_bool, c_double]
    lib.fmi3DoStep.argtypes = [P, c_double, c_double, c_bool, P, P, P, P]
    lib.fmi3GetFMUState.argtypes = lib.fmi3FreeFMUState.argtypes = [P, POINTER(c_void_p)]
    lib.fmi3SetFMUState.argtypes = [P, P]
    lib.fmi3SerializedFMUStateSize.argtypes = [P, P, POINTER(c_size_t)]
    lib.fmi3SetTime.argtypes = [P, c_double]
""")

_HOST = _HOST_PREAMBLE + textwrap.dedent(r"""
    out = {"version": lib.fmi3GetVersion().decode()}
    h = lib.fmi3InstantiateCoSimulation(b"i", root.get("instantiationToken").encode(), (d + "/resources").encode(),
                                        False, False, False, False, None, 0, None, logger, None)
    out["enter"] = lib.fmi3EnterInitializationMode(h, False, 0.0, 0.0, False, 0.0)
    out["exit"] = lib.fmi3ExitInitializationMode(h)
    flags, last = (c_bool * 3)(), c_double()
    step = lambda inst: lib.fmi3DoStep(inst, 0.0, 1e-3, True, byref(flags, 0), byref(flags, 1), byref(flags, 2),
                                       byref(last))
    out["step"] = step(h)
    out["set_time"] = lib.fmi3SetTime(h, 0.25)  # model exchange only
    st = c_void_p()
    out["get_state"] = lib.fmi3GetFMUState(h, byref(st))
    again = c_void_p(st.value)
    out["get_state_again"] = lib.fmi3GetFMUState(h, byref(again))  # replaces (frees) the state given
    out["set_replaced"] = lib.fmi3SetFMUState(h, st)
    out["set_state"] = lib.fmi3SetFMUState(h, again)
    stale = again.value
    out["free_state"] = lib.fmi3FreeFMUState(h, byref(again))
    out["freed_is_null"] = again.value is None
    out["free_null_state"] = lib.fmi3FreeFMUState(h, byref(again))
    out["free_state_twice"] = lib.fmi3FreeFMUState(h, byref(c_void_p(stale)))
    out["set_freed_state"] = lib.fmi3SetFMUState(h, stale)
    out["size_of_garbage_state"] = lib.fmi3SerializedFMUStateSize(h, 0xDEADBEEF, byref(c_size_t()))
    out["set_garbage_state"] = lib.fmi3SetFMUState(h, 8)
    garbage = [1, 8, 0xDEADBEEF, 2 ** 40]
    out["garbage_step"] = [step(g) for g in garbage]
    out["garbage_terminate"] = [lib.fmi3Terminate(g) for g in garbage] + [lib.fmi3Terminate(None)]
    for g in garbage:
        lib.fmi3FreeInstance(g)  # ignored
    out["terminate"] = lib.fmi3Terminate(h)
    lib.fmi3FreeInstance(h)
    out["freed_step"] = step(h)
    out["freed_terminate"] = lib.fmi3Terminate(h)
    out["freed_state"] = lib.fmi3GetFMUState(h, byref(c_void_p()))
    lib.fmi3FreeInstance(h)  # twice: ignored
    print(json.dumps(out))
""")


def test_freed_and_garbage_handles_answer_fmi3error(fmi3_fuzz_targets):
    run = subprocess.run([sys.executable, "-c", _HOST, str(fmi3_fuzz_targets["plant"][0])], capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == 0, f"the host ended with {run.returncode}: {run.stderr[-2000:]}"
    out = json.loads(run.stdout.strip().splitlines()[-1])
    error = 3
    assert out["version"] == "3.0"
    assert [out[k] for k in ("enter", "exit", "step", "get_state", "get_state_again", "set_state", "free_state",
                             "free_null_state", "terminate")] == [0] * 9, out
    assert out["freed_is_null"]
    assert [out[k] for k in ("set_time", "set_replaced", "free_state_twice", "set_freed_state", "size_of_garbage_state",
                             "set_garbage_state", "freed_step", "freed_terminate", "freed_state")] == [error] * 9, out
    assert out["garbage_step"] == [error] * 4 and out["garbage_terminate"] == [error] * 5, out


def test_without_a_c_compiler_the_library_alone_is_the_binary_and_the_build_says_so(tmp_path, monkeypatch):
    from harness.engine.fmi3_binary import Fmi3BinaryWarning

    monkeypatch.setenv("FLEXARM_CC", "/bin/false")  # compiling the guard fails
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fmu = build_plant(1, 2, "paper", tmp_path, fmi_version=3)
    assert any(issubclass(w.category, Fmi3BinaryWarning) and "guard" in str(w.message) for w in caught)
    with zipfile.ZipFile(fmu) as z:
        names = z.namelist()
        assert "binaries/x86_64-linux/FlexibleArm.so" in names
        assert "binaries/x86_64-linux/pythonfmu3-export.so" not in names


_STATE_HOST = textwrap.dedent(r"""
    import ctypes, json, sys
    from ctypes import CFUNCTYPE, POINTER, byref, c_bool, c_char_p, c_double, c_int, c_size_t, c_uint32, c_void_p
    from xml.etree import ElementTree
    d = sys.argv[1]
    root = ElementTree.parse(d + "/modelDescription.xml").getroot()
    vr = {v.get("name"): int(v.get("valueReference")) for v in root.find("ModelVariables")}
    token = root.get("instantiationToken").encode()
    lib = ctypes.CDLL(d + "/binaries/x86_64-linux/" + root.find("CoSimulation").get("modelIdentifier") + ".so")
    LOGGER = CFUNCTYPE(None, c_void_p, c_int, c_char_p, c_char_p)
    log = []
    logger = LOGGER(lambda env, status, category, message: log.append(message.decode()))
    P, B, D, S, U = c_void_p, c_bool, c_double, c_size_t, POINTER(c_uint32)
    sig = {"fmi3InstantiateCoSimulation": (P, [c_char_p, c_char_p, c_char_p, B, B, B, B, P, S, P, LOGGER, P]),
           "fmi3InstantiateModelExchange": (P, [c_char_p, c_char_p, c_char_p, B, B, P, LOGGER]),
           "fmi3FreeInstance": (None, [P]), "fmi3EnterInitializationMode": (c_int, [P, B, D, D, B, D]),
           "fmi3ExitInitializationMode": (c_int, [P]), "fmi3Terminate": (c_int, [P]), "fmi3Reset": (c_int, [P]),
           "fmi3GetFloat64": (c_int, [P, U, S, P, S]), "fmi3SetFloat64": (c_int, [P, U, S, P, S]),
           "fmi3GetFloat32": (c_int, [P, U, S, P, S]),
           "fmi3DoStep": (c_int, [P, D, D, B, P, P, P, P]),
           "fmi3GetFMUState": (c_int, [P, POINTER(c_void_p)]), "fmi3SetFMUState": (c_int, [P, P]),
           "fmi3FreeFMUState": (c_int, [P, POINTER(c_void_p)]),
           "fmi3SerializedFMUStateSize": (c_int, [P, P, POINTER(c_size_t)]),
           "fmi3SerializeFMUState": (c_int, [P, P, P, S]), "fmi3DeserializeFMUState": (c_int, [P, P, S, POINTER(c_void_p)]),
           "fmi3SetDebugLogging": (c_int, [P, B, S, P]), "fmi3EnterEventMode": (c_int, [P]),
           "fmi3EnterConfigurationMode": (c_int, [P]), "fmi3SetTime": (c_int, [P, D]),
           "fmi3UpdateDiscreteStates": (c_int, [P] + [P] * 6), "fmi3GetClock": (c_int, [P, U, S, P])}
    F = {}
    for name, (res, args) in sig.items():
        F[name] = getattr(lib, name)
        F[name].restype, F[name].argtypes = res, args
    out = []  # (label, status, messages logged by the call)

    def call(label, name, *args):
        n = len(log)
        s = F[name](*args)
        out.append((label, s, log[n:]))
        return s

    def instantiate(label, event_mode=False):
        n = len(log)
        h = F["fmi3InstantiateCoSimulation"](b"sm", token, (d + "/resources").encode(), False, True, event_mode,
                                             False, None, 0, None, logger, None)
        out.append((label, 0 if h else 3, log[n:]))
        return h

    flags = (c_bool * 3)()
    last = c_double()
    step = lambda label, t, h=1e-3, inst=None: call(label, "fmi3DoStep", inst or i, t, h, True, byref(flags, 0),
                                                    byref(flags, 1), byref(flags, 2), byref(last))
    t_vr = (c_uint32 * 1)(vr["time"])
    tau_vr = (c_uint32 * 1)(vr["tau"])
    one, two = (c_double * 1)(), (c_double * 2)(0.3, -0.1)
    get_time = lambda label: call(label, "fmi3GetFloat64", i, t_vr, 1, one, 1)
    set_tau = lambda label: call(label, "fmi3SetFloat64", i, tau_vr, 1, two, 2)

    instantiate("event mode used", event_mode=True)
    n = len(log)
    me = F["fmi3InstantiateModelExchange"](b"me", token, (d + "/resources").encode(), False, True, None, logger)
    out.append(("model exchange", 0 if me else 3, log[n:]))
    i = instantiate("instantiate")
    step("instantiated: step", 0.0)
    get_time("instantiated: get")
    call("instantiated: exit", "fmi3ExitInitializationMode", i)
    call("instantiated: terminate", "fmi3Terminate", i)
    set_tau("instantiated: set")
    a = c_void_p()
    call("instantiated: get state", "fmi3GetFMUState", i, byref(a))
    call("instantiated: enter with NaN start", "fmi3EnterInitializationMode", i, False, 0.0, float("nan"), False, 0.0)
    call("enter", "fmi3EnterInitializationMode", i, False, 0.0, 0.0, False, 0.0)
    call("init: enter again", "fmi3EnterInitializationMode", i, False, 0.0, 0.0, False, 0.0)
    get_time("init: get")
    step("init: step", 0.0)
    call("exit", "fmi3ExitInitializationMode", i)
    call("step: exit again", "fmi3ExitInitializationMode", i)
    step("step: NaN time", float("nan"))
    step("step: zero step", 0.0, 0.0)
    step("step 1", 0.0)
    step("step 2", 1e-3)
    b = c_void_p()
    call("step: get state", "fmi3GetFMUState", i, byref(b))
    size = c_size_t()
    call("step: state size", "fmi3SerializedFMUStateSize", i, b, byref(size))
    blob = ctypes.create_string_buffer(size.value)
    call("step: serialize", "fmi3SerializeFMUState", i, b, blob, size)
    for name, args in (("fmi3EnterEventMode", ()), ("fmi3EnterConfigurationMode", ()), ("fmi3SetTime", (0.5,)),
                       ("fmi3GetFloat32", (t_vr, 1, one, 1)), ("fmi3UpdateDiscreteStates", (None,) * 6),
                       ("fmi3GetClock", (t_vr, 1, one))):
        call("unsupported " + name, name, i, *args)
    call("debug logging, NULL categories", "fmi3SetDebugLogging", i, True, 2, None)
    call("terminate", "fmi3Terminate", i)
    step("terminated: step", 2e-3)
    set_tau("terminated: set")
    get_time("terminated: get")
    call("terminated: terminate again", "fmi3Terminate", i)
    call("terminated: enter", "fmi3EnterInitializationMode", i, False, 0.0, 0.0, False, 0.0)
    call("terminated: set state taken in step mode", "fmi3SetFMUState", i, b)
    step("step from the state's time", 2e-3)
    call("set state taken when instantiated", "fmi3SetFMUState", i, a)
    step("instantiated again: step", 0.0)
    call("reset", "fmi3Reset", i)
    step("reset: step", 0.0)
    get_time("reset: get")
    raw = bytearray(blob.raw)
    raw[-3] ^= 1
    c = c_void_p()
    call("deserialize damaged", "fmi3DeserializeFMUState", i, bytes(raw), len(raw), byref(c))
    call("deserialize truncated", "fmi3DeserializeFMUState", i, blob.raw[:-1], size.value - 1, byref(c))
    call("deserialize", "fmi3DeserializeFMUState", i, blob.raw, size.value, byref(c))
    call("reset: set deserialized state", "fmi3SetFMUState", i, c)
    step("step after the deserialized state", 2e-3)
    get_time("time")
    out.append(("time value", one[0], []))
    F["fmi3FreeInstance"](i)
    print(json.dumps({"calls": out, "log": log}))
""")


def test_calls_out_of_order_are_refused_before_pythonfmu3(fmi3_fuzz_targets):
    """The FMI 3.0 co-simulation state machine in the guard: calls in a state FMI 3.0 does not allow
    them in answer fmi3Error with the guard's log line (the slave never sees them); fmi3Reset goes
    back to Instantiated; fmi3SetFMUState (also of a deserialized state) puts the instance in the
    state the FMU state was taken in; event mode, clocks, configuration and model exchange are refused."""
    run = subprocess.run([sys.executable, "-c", _STATE_HOST, str(fmi3_fuzz_targets["plant"][0])], capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == 0, f"the host ended with {run.returncode}: {run.stderr[-2000:]}"
    result = json.loads(run.stdout.strip().splitlines()[-1])
    calls = {label: (status, messages) for label, status, messages in result["calls"]}
    ok, error = 0, 3
    expected = {
        "event mode used": (error, "eventModeUsed must be fmi3False"),
        "model exchange": (error, "supports co-simulation only"),
        "instantiate": (ok, None),
        "instantiated: step": (error, "fmi3DoStep is not allowed in instantiated"),
        "instantiated: get": (error, "fmi3GetFloat64 is not allowed in instantiated"),
        "instantiated: exit": (error, "fmi3ExitInitializationMode is not allowed in instantiated"),
        "instantiated: terminate": (error, "fmi3Terminate is not allowed in instantiated"),
        "instantiated: set": (ok, None),
        "instantiated: get state": (ok, None),
        "instantiated: enter with NaN start": (error, "startTime = nan is not finite"),
        "enter": (ok, None),
        "init: enter again": (error, "fmi3EnterInitializationMode is not allowed in initialization mode"),
        "init: get": (ok, None),
        "init: step": (error, "fmi3DoStep is not allowed in initialization mode"),
        "exit": (ok, None),
        "step: exit again": (error, "fmi3ExitInitializationMode is not allowed in step mode"),
        "step: NaN time": (error, "currentCommunicationPoint = nan is not finite"),
        "step: zero step": (error, "communicationStepSize = 0 must be > 0"),
        "step 1": (ok, None), "step 2": (ok, None), "step: get state": (ok, None), "step: state size": (ok, None),
        "step: serialize": (ok, None),
        "unsupported fmi3EnterEventMode": (error, "fmi3EnterEventMode is not supported: this FMU has no event mode"),
        "unsupported fmi3EnterConfigurationMode": (error, "no structural parameters"),
        "unsupported fmi3SetTime": (error, "a model-exchange function"),
        "unsupported fmi3GetFloat32": (error, "no Float32 variables"),
        "unsupported fmi3UpdateDiscreteStates": (error, "no event mode"),
        "unsupported fmi3GetClock": (error, "no clocks"),
        "debug logging, NULL categories": (error, "categories is NULL"),
        "terminate": (ok, None),
        "terminated: step": (error, "fmi3DoStep is not allowed in terminated"),
        "terminated: set": (error, "fmi3SetFloat64 is not allowed in terminated"),
        "terminated: get": (ok, None),
        "terminated: terminate again": (error, "fmi3Terminate is not allowed in terminated"),
        "terminated: enter": (error, "fmi3EnterInitializationMode is not allowed in terminated"),
        "terminated: set state taken in step mode": (ok, None),
        "step from the state's time": (ok, None),
        "set state taken when instantiated": (ok, None),
        "instantiated again: step": (error, "fmi3DoStep is not allowed in instantiated"),
        "reset": (ok, None),
        "reset: step": (error, "fmi3DoStep is not allowed in instantiated"),
        "reset: get": (error, "fmi3GetFloat64 is not allowed in instantiated"),
        "deserialize damaged": (error, "damaged"),
        "deserialize truncated": (error, "damaged"),
        "deserialize": (ok, None),
        "reset: set deserialized state": (ok, None),
        "step after the deserialized state": (ok, None),
        "time": (ok, None),
    }
    for label, (status, text) in expected.items():
        got, messages = calls[label]
        assert got == status, (label, got, messages)
        if text is not None:
            assert any(text in m for m in messages), (label, messages)
    assert calls["time value"][0] == pytest.approx(3e-3)  # the step after the deserialized state (t = 2 ms) ran
    assert not any("doStep refused" in m for m in result["log"]), result["log"]  # the slave never saw a refused step


_REUSE_HOST = _HOST_PREAMBLE + textwrap.dedent(r"""
    flags, last = (c_bool * 3)(), c_double()
    step = lambda inst, t: lib.fmi3DoStep(inst, t, 1e-3, True, byref(flags, 0), byref(flags, 1), byref(flags, 2),
                                          byref(last))
    new = lambda: lib.fmi3InstantiateCoSimulation(b"i", root.get("instantiationToken").encode(),
                                                  (d + "/resources").encode(), False, False, False, False, None, 0,
                                                  None, logger, None)
    out = {"instances": [], "states": [], "stale_steps": [], "stale_states": []}
    for k in range(4):  # a new instance after each free: its handle must never be a freed one's
        a = new()
        lib.fmi3EnterInitializationMode(a, False, 0.0, 0.0, False, 0.0)
        lib.fmi3ExitInitializationMode(a)
        s1 = c_void_p()
        lib.fmi3GetFMUState(a, byref(s1))
        stale_state = s1.value
        lib.fmi3FreeFMUState(a, byref(s1))
        s2 = c_void_p()
        lib.fmi3GetFMUState(a, byref(s2))
        out["states"].append([stale_state, s2.value])
        out["stale_states"].append(lib.fmi3SetFMUState(a, stale_state))  # the freed state, not s2
        lib.fmi3FreeInstance(a)
        b = new()
        out["instances"].append([a, b])
        out["stale_steps"].append(step(a, 0.0))  # the freed instance, not b (which is not initialized)
        lib.fmi3FreeInstance(a)                   # ignored: b lives on
        lib.fmi3EnterInitializationMode(b, False, 0.0, 0.0, False, 0.0)
        lib.fmi3ExitInitializationMode(b)
        out.setdefault("new_steps", []).append(step(b, 0.0))
        lib.fmi3FreeInstance(b)
    print(json.dumps(out))
""")


def test_a_freed_handle_never_reaches_a_newer_instance_or_state(fmi3_fuzz_targets):
    """Instance and FMU state handles are the guard's and never repeat in a process: a freed
    instance's handle answers fmi3Error (fmi3FreeInstance of it is ignored) even when pythonfmu3
    reuses the memory for the next instance, and a freed FMU state's handle is refused even when
    the next state takes its place."""
    run = subprocess.run([sys.executable, "-c", _REUSE_HOST, str(fmi3_fuzz_targets["plant"][0])], capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == 0, f"the host ended with {run.returncode}: {run.stderr[-2000:]}"
    out = json.loads(run.stdout.strip().splitlines()[-1])
    assert all(a != b for a, b in out["instances"]) and all(s != t for s, t in out["states"]), out
    assert len({h for pair in out["instances"] for h in pair}) == 8, out  # no handle twice
    assert out["stale_steps"] == [3] * 4 and out["stale_states"] == [3] * 4, out
    assert out["new_steps"] == [0] * 4, out  # freeing the stale handle did not free the new instance
