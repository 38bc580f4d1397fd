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
from harness.engine.fmi3_fuzz import campaign

pytest.importorskip("pythonfmu3")

SEQUENCES_PER_FMU = 50  # 100 in all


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


_HOST = textwrap.dedent(r"""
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
