"""The FMUs as guests in a host: the FMI 2.0 state machine, bounded work, refused arguments and
states, memory per instance, and a clean process exit (harness/engine/native/fmi2_guard.c)."""
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from harness.engine.fmu_instance import FMUError, FMUInstance

BENCH = Path(__file__).resolve().parent.parent / "benchmarks"


def _expect_error(fn, *texts, status="error"):
    with pytest.raises(FMUError) as err:
        fn()
    assert err.value.status == status, err.value
    for text in texts:
        assert text in str(err.value), err.value
    return err.value


def test_calls_in_the_wrong_state_are_refused(plant_2x4):
    with FMUInstance(plant_2x4, "sm") as fmu:
        fmu.time = 0.0
        _expect_error(lambda: fmu.do_step(1e-3), "fmi2DoStep is not allowed in instantiated")
        _expect_error(lambda: fmu.get(["theta[1]"]), "fmi2GetReal is not allowed in instantiated")
        fmu.initialize({"phi0[1,1]": 0.02})
        _expect_error(lambda: fmu._call("fmi2EnterInitializationMode", fmu.slave.enterInitializationMode),
                      "fmi2EnterInitializationMode is not allowed in step mode")
        fmu.do_step(1e-3)
        # a fixed parameter after initialization: refused, and the value stays
        _expect_error(lambda: fmu.set({"EI[1]": -1.0}), "EI[1] is a fixed parameter")
        assert fmu.get(["EI[1]"])[0] == pytest.approx(6.6667)
        _expect_error(lambda: fmu.set({"integrator": "RADAU5"}), "integrator is a fixed parameter")
        _expect_error(lambda: fmu.set({"theta[1]": 0.3}), "theta[1] is an output: it cannot be set")
        fmu._call("fmi2Terminate", fmu.slave.terminate)
        _expect_error(lambda: fmu.do_step(1e-3), "fmi2DoStep is not allowed in terminated")
        assert np.isfinite(fmu.get(["theta[1]"])[0])  # reading after terminate is allowed
        fmu._call("fmi2Reset", fmu.slave.reset)
        _expect_error(lambda: fmu.do_step(1e-3), "not allowed in instantiated")  # re-initialize first
        fmu.time = 0.0
        fmu.initialize({"phi0[1,1]": 0.01})
        fmu.do_step(1e-3)  # after the reset the instance is a new one


def test_a_step_below_double_precision_only_advances_time(plant_2x4):
    """A host's last step to its stop time, shorter than the time's round-off (OMSimulator ends
    100 steps of 1e-4 s with one of 5.2e-18 s at t = 0.01 s): accepted, the state unchanged."""
    with FMUInstance(plant_2x4, "tiny") as fmu:
        fmu.initialize({"dtheta0[1]": 0.5})
        fmu.do_step(1e-3)
        before = fmu.get(["theta[1]", "phi[1,1]", "E_kin"])
        fmu.do_step(1e-18)
        np.testing.assert_array_equal(fmu.get(["theta[1]", "phi[1,1]", "E_kin"]), before)
        fmu.do_step(1e-3)  # the next step starts from there
        assert fmu.get(["theta[1]"])[0] > before[0]


@pytest.mark.parametrize("t, h, text", [
    (0.0, float("nan"), "communicationStepSize = nan must be > 0 and finite"),
    (0.0, 0.0, "must be > 0 and finite"),
    (0.0, -1e-3, "must be > 0 and finite"),
    (float("nan"), 1e-3, "currentCommunicationPoint = nan is not finite"),
    (0.5, 1e-3, "is not the FMU's time"),
])
def test_bad_steps_are_refused_at_once_and_change_nothing(plant_2x4, t, h, text):
    with FMUInstance(plant_2x4, "steps") as fmu:
        fmu.initialize({"phi0[1,1]": 0.02})
        before = fmu.get(["phi[1,1]", "E_kin"])
        t0 = time.perf_counter()
        fmu.time = t
        _expect_error(lambda: fmu.do_step(h), text)
        assert time.perf_counter() - t0 < 1.0
        np.testing.assert_array_equal(fmu.get(["phi[1,1]", "E_kin"]), before)
        fmu.time = 0.0
        fmu.do_step(1e-3)  # the refused call changed nothing: the instance steps on


@pytest.mark.parametrize("integrator", ["LSODA", "DOPRI5", "RADAU5"])
def test_a_step_that_needs_too_much_work_is_discarded_in_bounded_time(plant_2x4, integrator):
    with FMUInstance(plant_2x4, "huge") as fmu:
        fmu.initialize({"phi0[1,1]": 0.02, "integrator": integrator, "max_steps": 300})
        before = fmu.get(["phi[1,1]", "E_kin"])
        t0 = time.perf_counter()
        _expect_error(lambda: fmu.do_step(1e6), "max_steps = 300", status="discard")
        assert time.perf_counter() - t0 < 10.0
        np.testing.assert_array_equal(fmu.get(["phi[1,1]", "E_kin"]), before)
        fmu.do_step(1e-3)  # the discarded step left the state as it was


def test_the_default_step_budget_bounds_a_huge_step(plant_2x4):
    with FMUInstance(plant_2x4, "default budget") as fmu:
        fmu.initialize({"phi0[1,1]": 0.02, "integrator": "DOPRI5"})
        t0 = time.perf_counter()
        _expect_error(lambda: fmu.do_step(1e6), "max_steps = 20000", status="discard")
        assert time.perf_counter() - t0 < 30.0


def test_the_controller_refuses_nonfinite_steps(system_2x4):
    with FMUInstance(system_2x4["controller"], "ctrl") as fmu:
        fmu.initialize({"trajectory": 0})
        before = fmu.get(["W_ref", "U_c", "tau[1]"])
        for h in (float("nan"), float("inf")):
            _expect_error(lambda: fmu.do_step(h), "must be > 0 and finite")
        np.testing.assert_array_equal(fmu.get(["W_ref", "U_c", "tau[1]"]), before)


def test_fmu_states_of_another_fmu_or_damaged_are_refused(system_2x4, fmu_dir, tmp_path):
    from harness.build import build_plant

    other = build_plant(1, 3, "paper", fmu_dir)
    with FMUInstance(system_2x4["plant"], "a", unzip_dir=tmp_path / "plant") as a, FMUInstance(other, "b") as b, \
            FMUInstance(system_2x4["plant"], "c", unzip_dir=tmp_path / "plant") as c:  # the same binary as a
        for f in (a, b, c):
            f.initialize({})
        a.do_step(1e-3)
        state, foreign = a.get_state(), b.get_state()
        blob, foreign_blob = a.serialize_state(state), b.serialize_state(foreign)
        _expect_error(lambda: a.set_state(foreign), "unknown FMU state")           # another FMU's handle
        _expect_error(lambda: a.deserialize_state(foreign_blob), "another FMU")    # another FMU's bytes
        for damaged in (blob[:-5], blob[:20], b"garbage" * 9, blob[:60] + bytes([blob[60] ^ 4]) + blob[61:]):
            _expect_error(lambda: a.deserialize_state(damaged), "fmi2DeSerializeFMUstate")
        c.set_state(state)  # a state of another instance of the same FMU is fine
        assert c.time == pytest.approx(1e-3)
        c.do_step(1e-3)


def test_the_slave_refuses_a_state_of_another_topology_and_changes_nothing():
    """Behind the guard's checks, the Python slave checks every part of a state before it
    restores any (what an FMU without the guard relies on)."""
    from fmu_src.slaves.flexible_arm import FlexibleArmSlave

    class Arm2x4(FlexibleArmSlave):
        N_LINKS, N_SEGMENTS = 2, 4

    class Arm2x8(FlexibleArmSlave):
        N_LINKS, N_SEGMENTS = 2, 8

    a, b = Arm2x4(instance_name="a"), Arm2x8(instance_name="b")
    before = a._get_fmu_state()
    a._set_fmu_state(b._get_fmu_state())
    assert "another topology" in a.log_queue[-1].msg or "not this FMU's" in a.log_queue[-1].msg
    assert a._get_fmu_state() == before
    a._set_fmu_state(a._fmu_state_from_bytes(b"\xff not json"))
    assert "not readable" in a.log_queue[-1].msg and a._get_fmu_state() == before


def test_handles_freed_twice_or_unknown_do_not_crash(plant_2x4):
    script = f"""
import ctypes
from fmpy import read_model_description, extract
from fmpy.fmi2 import FMU2Slave
md = read_model_description({str(plant_2x4)!r})
s = FMU2Slave(guid=md.guid, unzipDirectory=extract({str(plant_2x4)!r}), modelIdentifier="FlexibleArm", instanceName="x")
s.instantiate()
c = s.component
lib = s.dll
lib.fmi2FreeInstance.argtypes = [ctypes.c_void_p]
lib.fmi2DoStep.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int]
lib.fmi2FreeInstance(c)
lib.fmi2FreeInstance(c)                                   # freed twice
print(lib.fmi2DoStep(c, 0.0, 1e-3, 1))                     # a freed handle
print(lib.fmi2DoStep(ctypes.c_void_p(0xDEADBEEF), 0.0, 1e-3, 1))  # garbage
print(lib.fmi2DoStep(None, 0.0, 1e-3, 1))                  # NULL
"""
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["3", "3", "3"]


def test_memory_per_instance_stays_below_a_kilobyte(system_2x4):
    """Instantiate, initialize, step, free, many times in one process (fmpy's FMU2Slave, which
    also unloads the library each time): the resident set stops growing. pythonfmu alone grew by
    about 4 kB per instance, and scipy 1.17's LSODA by 10 kB per step."""
    sys.path.insert(0, str(BENCH))
    try:
        from instance_memory import cycles, growth_per_instance
    finally:
        sys.path.pop(0)
    # The measure sees a leak of 4 kB per instance behind a warm-up step of 3 MiB ...
    leaky = [(k, 470000 + (3000 if k >= 100 else 0) + 4 * k, 0.0) for k in range(0, 801, 100)]
    assert growth_per_instance(leaky) > 4000
    # ... and a warm-up step alone is not a leak.
    assert growth_per_instance([(k, 470000 + (3000 if k >= 300 else 0), 0.0) for k in range(0, 801, 100)]) == 0
    for fmu in (system_2x4["plant"], system_2x4["controller"]):
        curve = cycles(fmu, 800, 100, report=None)
        assert growth_per_instance(curve) < 1024, curve


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
def test_no_invalid_memory_access_at_process_exit():
    """The exit-time abort ('corrupted double-linked list') came from pythonfmu resetting a static
    shared_ptr after its destructor had freed it; under valgrind the access is seen every time,
    not only when it corrupts the heap. The guard leaves that pointer empty."""
    res = subprocess.run([sys.executable, str(BENCH / "exit_stress.py"), "--valgrind"], capture_output=True,
                         text=True, timeout=600)
    assert res.returncode == 0 and "0 at exit" in res.stdout, res.stdout + res.stderr


def test_a_plain_fmpy_script_exits_cleanly_with_each_integrator():
    res = subprocess.run([sys.executable, str(BENCH / "exit_stress.py"), "--processes", "3"],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout + res.stderr
    assert res.stdout.count("exit codes {0: 3}") == 3, res.stdout


def test_a_host_without_python_and_a_wrong_flexarm_python_gets_a_clear_error(plant_2x4, tmp_path):
    import zipfile

    from fmpy import read_model_description

    from harness.engine.native import compile_c

    exe = compile_c([Path(__file__).parent / "native_host" / "fmi2_host.c"], tmp_path / "host")
    with zipfile.ZipFile(plant_2x4) as z:
        z.extractall(tmp_path / "fmu")
    md = read_model_description(str(plant_2x4))
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "PYTHONPATH", "PYTHONHOME")}
    args = [str(exe), str(tmp_path / "fmu" / "binaries" / "linux64" / "FlexibleArm.so"), md.guid,
            (tmp_path / "fmu" / "resources").as_uri(), "2", "1e-3"]
    res = subprocess.run(args, capture_output=True, text=True, timeout=120,
                         env=dict(env, FLEXARM_PYTHON="/nonexistent/bin/python3"))
    assert res.returncode == 1 and "FLEXARM_PYTHON=/nonexistent/bin/python3" in res.stderr, res.stderr
    res = subprocess.run(args, capture_output=True, text=True, timeout=120, env=dict(env, FLEXARM_PYTHON=sys.executable))
    assert res.returncode == 0 and len(res.stdout.split()) == 3, res.stderr


def test_a_build_without_binaries_is_refused(tmp_path):
    """What pythonfmu makes when the process imported an FMU's embedded copy of it (which has no
    binaries): refused with a message, the file removed, instead of an FMU no host can load."""
    import zipfile

    from harness.fmu_binaries import _check_binaries

    fmu = tmp_path / "NoBinaries.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        z.writestr("modelDescription.xml", "<fmiModelDescription/>")
        z.writestr("resources/slavemodule.txt", "NoBinaries")
    with pytest.raises(RuntimeError, match="made no binaries"):
        _check_binaries(fmu)
    assert not fmu.exists()
    with zipfile.ZipFile(fmu, "w") as z:  # with a binary it passes
        z.writestr("modelDescription.xml", "<fmiModelDescription/>")
        z.writestr("binaries/linux64/NoBinaries.so", b"\x7fELF")
    _check_binaries(fmu)
    assert fmu.exists()
