"""What a host may hand the four FMUs (plant and controller, FMI 2.0 and 3.0) without harm: text
that is not UTF-8 (refused with a log line, or, for the instance name, used escaped), steps that
end at no finite time (refused before they run). Each host runs in a process of its own: what
these guard against ends the process (harness/engine/native/fmi2_guard.c, fmi3_guard.c)."""
import json
import subprocess
import sys
import textwrap

import pytest

from harness.testing.fmi_fuzz import extracted

pytest.importorskip("pythonfmu3")

#: A ctypes host (``python -c HOST <fmi version> <extracted FMU>``): the calls of each case, their
#: statuses and log lines (bytes written with backslashreplace), as JSON on the last line.
HOST = textwrap.dedent(r'''
    import ctypes, json, os, sys
    from ctypes import CFUNCTYPE, POINTER, Structure, byref, c_bool, c_char_p, c_double, c_int, c_size_t, c_uint, c_void_p
    from pathlib import Path
    from xml.etree import ElementTree

    version, d = int(sys.argv[1]), Path(sys.argv[2])
    root = ElementTree.parse(d / "modelDescription.xml").getroot()
    ident = root.find("CoSimulation").get("modelIdentifier")
    token = (root.get("guid") or root.get("instantiationToken")).encode()
    plat = "linux64" if version == 2 else os.uname().machine + "-linux"
    lib = ctypes.CDLL(str(d / "binaries" / plat / (ident + ".so")))
    variables = {v.get("name"): int(v.get("valueReference")) for v in root.find("ModelVariables")}
    log = []
    out = {}
    text = lambda b: b.decode("utf-8", "backslashreplace") if b is not None else None

    if version == 2:
        LOGGER = CFUNCTYPE(None, c_void_p, c_char_p, c_int, c_char_p, c_char_p)
        class Callbacks(Structure):
            _fields_ = [("logger", LOGGER), ("allocateMemory", c_void_p), ("freeMemory", c_void_p),
                        ("stepFinished", c_void_p), ("componentEnvironment", c_void_p)]
        logger = LOGGER(lambda env, name, status, cat, msg: log.append([text(name), status, text(msg)]))
        cb = Callbacks(logger, None, None, None, None)
        lib.fmi2Instantiate.restype = c_void_p
        lib.fmi2Instantiate.argtypes = [c_char_p, c_int, c_char_p, c_char_p, c_void_p, c_int, c_int]
        for f in ("fmi2SetupExperiment", "fmi2EnterInitializationMode", "fmi2ExitInitializationMode", "fmi2DoStep",
                  "fmi2SetString", "fmi2SetDebugLogging", "fmi2GetRealStatus", "fmi2GetReal", "fmi2Terminate"):
            getattr(lib, f).restype = c_int
        lib.fmi2SetupExperiment.argtypes = [c_void_p, c_int, c_double, c_double, c_int, c_double]
        lib.fmi2DoStep.argtypes = [c_void_p, c_double, c_double, c_int]
        lib.fmi2FreeInstance.argtypes = [c_void_p]
        for f in ("fmi2EnterInitializationMode", "fmi2ExitInitializationMode", "fmi2Terminate"):
            getattr(lib, f).argtypes = [c_void_p]
        uri = (d / "resources").as_uri().encode()

        def instantiate(name, guid=token, where=uri):
            return lib.fmi2Instantiate(name, 1, guid, where, byref(cb), 0, 0)

        def start(h, t0=0.0):
            return [lib.fmi2SetupExperiment(h, 0, 0.0, t0, 0, 0.0), lib.fmi2EnterInitializationMode(h),
                    lib.fmi2ExitInitializationMode(h)]

        def step(h, t, dt):
            return lib.fmi2DoStep(h, t, dt, 1)

        def last_time(h):
            v = c_double(float("nan"))
            s = lib.fmi2GetRealStatus(c_void_p(h), 2, byref(v))
            return [s, v.value]

        def set_string(h, vr, value):
            return lib.fmi2SetString(c_void_p(h), (c_uint * 1)(vr), 1, (c_char_p * 1)(value))

        def categories(h, cats):
            return lib.fmi2SetDebugLogging(c_void_p(h), 1, len(cats), (c_char_p * len(cats))(*cats))

        free = lambda h: lib.fmi2FreeInstance(h)
    else:
        LOGGER = CFUNCTYPE(None, c_void_p, c_int, c_char_p, c_char_p)
        logger = LOGGER(lambda env, status, cat, msg: log.append([None, status, text(msg)]))
        lib.fmi3InstantiateCoSimulation.restype = c_void_p
        lib.fmi3InstantiateCoSimulation.argtypes = [c_char_p, c_char_p, c_char_p, c_bool, c_bool, c_bool, c_bool,
                                                     c_void_p, c_size_t, c_void_p, LOGGER, c_void_p]
        lib.fmi3EnterInitializationMode.argtypes = [c_void_p, c_bool, c_double, c_double, c_bool, c_double]
        lib.fmi3ExitInitializationMode.argtypes = [c_void_p]
        lib.fmi3DoStep.argtypes = [c_void_p, c_double, c_double, c_bool] + [POINTER(c_bool)] * 3 + [POINTER(c_double)]
        lib.fmi3SetString.argtypes = [c_void_p, POINTER(c_uint), c_size_t, POINTER(c_char_p), c_size_t]
        lib.fmi3SetDebugLogging.argtypes = [c_void_p, c_bool, c_size_t, POINTER(c_char_p)]
        lib.fmi3FreeInstance.argtypes = [c_void_p]
        where_ = str(d / "resources").encode()
        times = {}

        def instantiate(name, guid=token, where=where_):
            return lib.fmi3InstantiateCoSimulation(name, guid, where, False, True, False, False, None, 0, None,
                                                   logger, None)

        def start(h, t0=0.0):
            return [lib.fmi3EnterInitializationMode(c_void_p(h), False, 0.0, t0, False, 0.0),
                    lib.fmi3ExitInitializationMode(c_void_p(h))]

        def step(h, t, dt):
            flags = [c_bool() for _ in range(3)]
            last = c_double(float("nan"))
            s = lib.fmi3DoStep(c_void_p(h), t, dt, True, *[byref(f) for f in flags], byref(last))
            times[h] = last.value
            return s

        def last_time(h):
            return [0, times.get(h)]

        def set_string(h, vr, value):
            return lib.fmi3SetString(c_void_p(h), (c_uint * 1)(vr), 1, (c_char_p * 1)(value), 1)

        def categories(h, cats):
            return lib.fmi3SetDebugLogging(c_void_p(h), True, len(cats), (c_char_p * len(cats))(*cats))

        free = lambda h: lib.fmi3FreeInstance(c_void_p(h))

    def case(label, fn):
        del log[:]
        got = fn()
        out[label] = {"result": got, "log": [m for m in log]}

    def named(name):
        h = instantiate(name)
        if not h:
            return None
        r = {"start": start(h), "step": step(h, 0.0, 1e-3)}
        free(h)
        return r

    case("Latin-1 name", lambda: named(b"F\xf6rderband"))
    case("UTF-8 name", lambda: named("F\u00f6rderband".encode()))
    case("truncated name", lambda: named(b"arm\xc3"))
    case("Latin-1 token", lambda: bool(instantiate(b"a", guid=token + b"\xf6")))
    bad_where = ((d / "resources").as_uri().encode() + b"\xf6") if version == 2 else str(d / "resources").encode() + b"\xf6"
    case("Latin-1 resource location", lambda: bool(instantiate(b"a", where=bad_where)))
    if version == 2:
        case("percent-encoded Latin-1 location", lambda: bool(instantiate(b"a", where=uri + b"%F6")))
    h = instantiate(b"strings")
    string_vr = variables.get("integrator", variables.get("trajectory_file"))
    strings = [b"RADAU\xc3", b"\xed\xa0\x80", b"\xc0\xaf", b"\xf4\x90\x80\x80", b"\xff\xfe"]
    case("categories", lambda: [categories(h, [b"logAll", c]) for c in strings])
    if string_vr is not None:
        case("String values", lambda: [set_string(h, string_vr, s) for s in strings])
    case("still usable", lambda: {"start": start(h), "step": step(h, 0.0, 1e-3)})
    free(h)

    def infinite_end(t0, t, dt, then=None):
        h = instantiate(b"far")
        r = {"start": start(h, t0), "step": step(h, t, dt), "last": last_time(h)}
        if then:  # a step that works: the refused one changed nothing
            r["then"] = step(h, t0, then)
        free(h)
        return r

    case("step to inf", lambda: infinite_end(1e308, 1e308, 1e308))
    case("step of no length", lambda: infinite_end(1e5, 1e5, 1e-12, then=1e-3))  # 1e5 + 1e-12 == 1e5
    print(json.dumps(out))
''')


@pytest.fixture(scope="module")
def four_fmus(system_2x4, fmi3_fuzz_targets, tmp_path_factory):
    """``{(fmi version, "plant" / "controller"): extracted folder}``."""
    root = tmp_path_factory.mktemp("host_safety")
    out = {(2, name): extracted(system_2x4[name], root / name) for name in ("plant", "controller")}
    out.update({(3, name): fmi3_fuzz_targets[name][0] for name in ("plant", "controller")})
    return out


_RUNS: dict = {}


def _host(version, folder) -> dict:
    """What :data:`HOST` reports for the FMU in ``folder`` (run once per FMU, a few seconds)."""
    if folder not in _RUNS:
        run = subprocess.run([sys.executable, "-c", HOST, str(version), str(folder)], capture_output=True,
                             text=True, timeout=300)
        assert run.returncode == 0, f"the host ended with {run.returncode}: {run.stderr[-3000:]}"
        _RUNS[folder] = json.loads(run.stdout.strip().splitlines()[-1])
    return _RUNS[folder]


def _logged(case, *texts):
    lines = " | ".join(m for _, _, m in case["log"])
    for t in texts:
        assert t in lines, lines


@pytest.mark.parametrize("version, model", [(2, "plant"), (2, "controller"), (3, "plant"), (3, "controller")])
def test_text_that_is_not_utf8_is_refused_or_used_escaped(four_fmus, version, model):
    r = _host(version, four_fmus[(version, model)])
    step_ok = {"start": [0, 0, 0] if version == 2 else [0, 0], "step": 0}
    # the instance name may be any bytes: used, and logged, escaped
    for label, escaped in (("Latin-1 name", "F\\xf6rderband"), ("truncated name", "arm\\xc3")):
        assert r[label]["result"] == step_ok, r[label]
        _logged(r[label], f"instanceName is not UTF-8 text; this instance is '{escaped}'")
        if version == 2:  # FMI 2.0's logger gets the instance name: the escaped one, which is text
            assert {name for name, _, _ in r[label]["log"]} == {escaped}, r[label]["log"]
    assert r["UTF-8 name"]["result"] == step_ok and not r["UTF-8 name"]["log"], r["UTF-8 name"]
    # the GUID / token and the resource location: refused, quoted escaped
    assert r["Latin-1 token"]["result"] is False
    _logged(r["Latin-1 token"], "is not UTF-8 text", "\\xf6")
    assert r["Latin-1 resource location"]["result"] is False
    _logged(r["Latin-1 resource location"], "is not UTF-8 text", "resources\\xf6")
    if version == 2:
        assert r["percent-encoded Latin-1 location"]["result"] is False
        _logged(r["percent-encoded Latin-1 location"], "is not a local folder (whose path is UTF-8 text)")
    # log categories and String values: refused (fmiXError), the instance unchanged and usable
    assert r["categories"]["result"] == [3] * 5, r["categories"]
    _logged(r["categories"], "is not UTF-8" if version == 2 else "a category is not UTF-8 text")
    if "String values" in r:
        assert r["String values"]["result"] == [3] * 5, r["String values"]
        _logged(r["String values"], "not UTF-8")
    assert r["still usable"]["result"] == step_ok, r["still usable"]


@pytest.mark.parametrize("version, model", [(2, "plant"), (2, "controller"), (3, "plant"), (3, "controller")])
def test_a_step_that_ends_at_no_finite_time_after_its_start_is_refused(four_fmus, version, model):
    r = _host(version, four_fmus[(version, model)])
    far = r["step to inf"]["result"]
    assert far["step"] == 3, far  # fmiXError: refused before it ran
    _logged(r["step to inf"], "is not a finite time after its start")
    if version == 2:
        assert far["last"] == [0, 1e308], far  # LastSuccessfulTime: still the start
    else:
        assert far["last"][1] != float("inf"), far
    none = r["step of no length"]["result"]
    assert none["step"] == 3 and none["then"] == 0, none


def _plant(four_fmus, version):
    from harness.engine.fmu_instance import FMUInstance

    d = four_fmus[(version, "plant")]
    return FMUInstance(d, name=f"plant{version}", unzip_dir=d)


@pytest.mark.parametrize("version", [2, 3])
def test_max_steps_and_the_step_wall_time_are_bounded(four_fmus, version):
    from harness.engine.fmu_instance import FMUError

    for values, texts in (({"max_steps": 2 ** 31 - 1}, ("max_steps = 2147483647", "from 1 to 10000000")),
                          ({"max_steps": 0}, ("max_steps = 0",)),
                          ({"max_step_wall_time": 0.0}, ("max_step_wall_time = 0.0", "must be > 0 s"))):
        with _plant(four_fmus, version) as fmu:
            with pytest.raises(FMUError) as err:
                fmu.initialize(values)
            assert err.value.status == "error", err.value
            for text in texts:
                assert text in str(err.value), err.value


@pytest.mark.parametrize("version, integrator", [(2, "DOPRI5"), (2, "RADAU5"), (2, "LSODA"), (3, "BDF5")])
def test_a_step_that_computes_too_long_is_discarded_with_the_state_kept(four_fmus, version, integrator):
    """max_steps at its bound (ten million) does not stop a step of 1e6 s: max_step_wall_time
    does, in compiled loops (DOPRI5, RADAU5, BDF5: numba kernels) as in scipy's (LSODA)."""
    import time

    import numpy as np

    from harness.engine.fmu_instance import FMUError

    with _plant(four_fmus, version) as fmu:
        fmu.initialize({"phi0[1,1]": 0.02, "integrator": integrator, "max_steps": 10_000_000,
                        "max_step_wall_time": 0.5})
        fmu.do_step(1e-3)  # (the kernels are loaded: the budget measures computing only)
        names = ["phi[1,1]", "dphi[2,3]", "E_kin", "W_in"]
        before = fmu.get(names)
        t0 = time.perf_counter()
        with pytest.raises(FMUError) as err:
            fmu.do_step(1e6)
        took = time.perf_counter() - t0
        assert err.value.status == "discard", err.value
        assert "max_step_wall_time = 0.5 s" in str(err.value), err.value
        assert took < 0.5 + 5.0, took  # the budget, and a loaded machine's slack
        np.testing.assert_array_equal(fmu.get(names), before)
        fmu.do_step(1e-3)  # the discarded step left the state as it was


#: A Python host (``python -c ONE_PROCESS <fmu> ...``): each FMU through fmpy's simulate_fmu, which
#: extracts it to a temporary folder and deletes that folder afterwards, in one process.
ONE_PROCESS = textwrap.dedent('''
    import json, sys
    import fmpy
    out = []
    for path in sys.argv[1:]:
        try:
            r = fmpy.simulate_fmu(path, stop_time=0.005, step_size=1e-3, output_interval=1e-3, output=["E_kin"],
                                  start_values={"phi0[1,1]": 0.02} if "fmi3" not in path else {"phi0": [0.02] + [0.0] * 7})
            out.append(["ok", float(r["E_kin"][-1])])
        except Exception as exc:
            out.append(["failed", f"{type(exc).__name__}: {exc}"])
    print(json.dumps(out))
''')


def _one_process(script, *args, env=None):
    run = subprocess.run([sys.executable, "-c", script, *map(str, args)], capture_output=True, text=True,
                         timeout=600, env=env)
    assert run.returncode == 0, f"the host ended with {run.returncode}: {run.stderr[-3000:]}"
    return json.loads(run.stdout.strip().splitlines()[-1]), run.stdout + run.stderr


@pytest.mark.parametrize("order", [(2, 3), (3, 2)])
def test_the_fmi2_and_fmi3_twins_run_one_after_the_other_in_one_process(system_2x4, system_2x4_fmi3, order):
    """The first FMU's model code was imported from its folder, which fmpy deleted; the second
    found no fmu_src.slaves._fmi3 there (ModuleNotFoundError, fmi3InstantiateCoSimulation failed)."""
    fmus = {2: system_2x4["plant"], 3: system_2x4_fmi3["plant"]}
    results, text = _one_process(ONE_PROCESS, *(fmus[v] for v in order))
    assert [r[0] for r in results] == ["ok", "ok"], text[-3000:]
    assert results[0][1] == pytest.approx(results[1][1], rel=1e-9, abs=1e-15) and results[0][1] > 0, results


#: A host (``python -c OWN_CODE <fmu> ...``) that initializes each FMU in one process and reads W_in.
OWN_CODE = textwrap.dedent('''
    import json, sys
    from harness.engine.fmu_instance import FMUInstance
    out = []
    for k, path in enumerate(sys.argv[1:]):
        with FMUInstance(path, name=f"p{k}") as fmu:
            fmu.initialize({})
            out.append(fmu.get(["W_in"])[0])
    print(json.dumps(out))
''')


def test_each_fmu_runs_the_model_code_it_carries(plant_2x4, tmp_path):
    """Two plants built from different model code (the second adds 12345 J to its output W_in,
    as another flexarm version might differ) each run their own, whichever is instantiated first."""
    import os
    import shutil
    from pathlib import Path

    import fmu_src

    src = tmp_path / "src"
    shutil.copytree(Path(fmu_src.__file__).parent, src / "fmu_src", ignore=shutil.ignore_patterns("__pycache__"))
    slave = src / "fmu_src" / "slaves" / "flexible_arm.py"
    text = slave.read_text()
    anchor = "        for name, value in ledger.items():\n            v(name)[...] = value\n"
    assert anchor in text
    slave.write_text(text.replace(anchor, anchor + '        v("W_in")[...] += 12345.0  # the marker\n'))
    root = Path(__file__).resolve().parent.parent
    # numba off: the marked copy is another package, whose kernels would compile afresh (a minute
    # and more); which model code runs is the same question with the numpy kernels
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(src), str(root)]), "FLEXARM_COMPILED": "0"}
    build = subprocess.run([sys.executable, "-c", "import sys; from harness.build import build_plant; "
                            "import fmu_src; assert fmu_src.__file__.startswith(sys.argv[2]), fmu_src.__file__; "
                            "build_plant(2, 4, 'paper', sys.argv[1])", str(tmp_path / "marked"), str(src)],
                           capture_output=True, text=True, timeout=600, env=env, cwd=str(tmp_path))
    assert build.returncode == 0, build.stderr[-3000:]
    marked = tmp_path / "marked" / "FlexibleArm_2x4.fmu"
    env = {**os.environ, "PYTHONPATH": str(root), "FLEXARM_COMPILED": "0"}
    for order, expected in (((plant_2x4, marked), [0.0, 12345.0]), ((marked, plant_2x4), [12345.0, 0.0])):
        got, text = _one_process(OWN_CODE, *order, env=env)
        assert got == expected, (order, got, text[-2000:])
