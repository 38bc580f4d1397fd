"""The FMI 3.0 twins: the same trajectories as the FMI 2.0 FMUs, valid model descriptions,
FMU states that round-trip bit for bit, bad input refused without harming the host."""
from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from harness.build import build_system
from harness.engine.fmu_instance import FMUError, FMUInstance
from harness.engine.master import cosimulate

pytest.importorskip("pythonfmu3")


@pytest.fixture(scope="module")
def systems(tmp_path_factory):
    out = tmp_path_factory.mktemp("fmi3")
    return {v: build_system(2, 4, "paper", out, fmi_version=v) for v in (2, 3)}, out


def _instance(systems, version, tmp_path, name="plant"):
    paths, _ = systems
    return FMUInstance(paths[version][name], name=f"{name}{version}", unzip_dir=tmp_path / f"{name}{version}")


@pytest.mark.parametrize("which", ["plant", "controller"])
def test_fmpy_validate_finds_no_problem(systems, which):
    paths, _ = systems
    run = subprocess.run([sys.executable, "-c", "import sys; from fmpy.cli import main; sys.exit(main())",
                          "validate", str(paths[3][which])], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "No problems found" in run.stdout


def test_arrays_are_fmi3_array_variables(systems, tmp_path):
    with _instance(systems, 3, tmp_path) as fmu:
        assert fmu.md.fmiVersion == "3.0"
        phi = fmu.md.modelVariables[[v.name for v in fmu.md.modelVariables].index("phi")]
        assert [int(d.start) for d in phi.dimensions] == [2, 4]
        assert "phi[2,3]" in fmu.variables and "time" in fmu.variables


def _plant_run(fmu, steps=20, h=1e-3):
    outputs = fmu.real_outputs()
    fmu.initialize({"theta0[1]": 0.2, "phi0[1,1]": 0.01, "integrator": "DOPRI5"}, start_time=0.0)
    rows = [fmu.get(outputs)]
    for k in range(steps):
        fmu.set({"tau[1]": 0.5 * np.sin(30 * k * h), "tau[2]": -0.2, "M[2,3]": 0.01, "F_tip_y": 0.1})
        fmu.do_step(h)
        rows.append(fmu.get(outputs))
    return outputs, np.array(rows)


def test_plant_alone_same_trajectory_in_both_versions(systems, tmp_path):
    with _instance(systems, 2, tmp_path) as f2, _instance(systems, 3, tmp_path) as f3:
        names2, r2 = _plant_run(f2)
        names3, r3 = _plant_run(f3)
    assert names2 == names3
    assert np.max(np.abs(r2 - r3)) <= 1e-12
    assert np.max(np.abs(r2[-1] - r2[0])) > 1e-6  # something moved


def test_closed_loop_same_trajectory_in_both_versions(systems, tmp_path):
    paths, _ = systems
    params = {"controller": {"trajectory": 1}, "plant": {"theta0[1]": 0.1}}
    r = {v: cosimulate(paths[v]["ssp"], stop_time=0.01, step=1e-4, coupling=c, parameters=params,
                       work_dir=tmp_path / f"{v}{c}")
         for v in (2, 3) for c in ("jacobi",)}
    a, b = r[2], r[3]
    assert a.dtype.names == b.dtype.names and len(a) == len(b) == 101
    assert max(float(np.max(np.abs(a[n] - b[n]))) for n in a.dtype.names) <= 1e-12
    assert np.max(np.abs(a["controller.tau[1]"])) > 0


def test_a_plant_started_at_half_a_second_runs_as_in_fmi2(systems, tmp_path):
    """startTime = 0.5 s through fmpy's simulate_fmu: the FMI 3.0 plant starts there and follows the
    FMI 2.0 plant's trajectory to 1e-12; its time reads 0.5 s as soon as fmi3EnterInitializationMode
    has said so, and a first step from another time is refused in both versions."""
    from fmpy import read_model_description, simulate_fmu

    from harness.engine.fmu_instance import element_names

    paths, _ = systems
    start = {"theta0[1]": 0.2, "dtheta0[2]": -0.5, "phi0[1,1]": 0.01, "tau[1]": 0.3, "M[2,3]": 0.01, "F_tip_y": 0.1}
    start3 = {"theta0": [0.2, 0.0], "dtheta0": [0.0, -0.5], "phi0": [0.01] + [0.0] * 7, "tau": [0.3, 0.0],
              "M": [0.0] * 6 + [0.01, 0.0], "F_tip_y": 0.1}
    run = {v: simulate_fmu(str(paths[v]["plant"]), start_time=0.5, stop_time=0.52, output_interval=1e-3,
                           start_values={**(start if v == 2 else start3), "integrator": "DOPRI5"})
           for v in (2, 3)}
    r2, r3 = run[2], run[3]
    cols3 = {el: r3[v.name].reshape(len(r3), -1)[:, flat]
             for v in read_model_description(str(paths[3]["plant"])).modelVariables if v.causality == "output"
             for el, flat in element_names(v)}
    assert sorted(cols3) == sorted(n for n in r2.dtype.names if n != "time") and len(r2) == len(r3) == 21
    np.testing.assert_allclose(r3["time"], r2["time"], rtol=0, atol=1e-12)
    assert r2["time"][0] == 0.5
    worst = max(float(np.max(np.abs(r2[n] - cols3[n]))) for n in cols3)
    assert worst <= 1e-12, worst
    assert abs(r2["W_in"][-1]) > 1e-6 and np.ptp(r2["phi[1,1]"]) > 1e-4  # inputs did work, the arm moved
    for v in (2, 3):
        with _instance(systems, v, tmp_path) as fmu:
            fmu.enter_initialization({"theta0[1]": 0.2}, start_time=0.5)
            if v == 3:
                assert fmu.get(["time"])[0] == 0.5
            fmu.exit_initialization()
            if v == 3:
                assert fmu.get(["time"])[0] == 0.5
            fmu.time = 0.0
            with pytest.raises(FMUError):
                fmu.do_step(1e-3)


def test_a_wrong_number_of_values_is_fmi3_error_and_sets_nothing(systems, tmp_path):
    """fmi3SetFloat64 of the 2 x 4 arrays with nValues other than 8 answers fmi3Error and leaves the
    values as they were (an input, ``M``, and an output, ``phi``, which cannot be set at all); so does
    fmi3GetFloat64 asked for 9 values of ``phi``. The instance goes on."""
    from fmpy.fmi1 import FMICallException

    with _instance(systems, 3, tmp_path) as fmu:
        fmu.initialize({"phi0[1,1]": 0.01})
        s, vr = fmu.slave, fmu.vr
        M = [0.01 * k for k in range(8)]
        s.setFloat64([vr["M"]], M)  # the right number: fmi3OK
        phi = s.getFloat64([vr["phi"]], nValues=8)
        calls = {
            "M, 7 values": lambda: s.setFloat64([vr["M"]], [1.0] * 7),
            "M, 9 values": lambda: s.setFloat64([vr["M"]], [1.0] * 9),
            "M and tau, 9 values": lambda: s.setFloat64([vr["M"], vr["tau"]], [1.0] * 9),
            "phi, 7 values": lambda: s.setFloat64([vr["phi"]], [1.0] * 7),
            "phi, 9 values": lambda: s.setFloat64([vr["phi"]], [1.0] * 9),
            "phi, 8 values": lambda: s.setFloat64([vr["phi"]], [1.0] * 8),
            "get phi, 9 values": lambda: s.getFloat64([vr["phi"]], nValues=9),
        }
        status = {}
        for case, call in calls.items():
            try:
                call()
                status[case] = "ok"
            except FMICallException as exc:
                status[case] = exc.status
        assert status == {case: 3 for case in calls}  # 3 = fmi3Error
        assert s.getFloat64([vr["M"]], nValues=8) == M and s.getFloat64([vr["phi"]], nValues=8) == phi
        assert any("7 values for 8" in m for m in fmu.log) and any("phi is an output" in m for m in fmu.log)
        fmu.do_step(1e-3)
        assert fmu.get(["M[1,2]"])[0] == 0.01


def test_a_step_whose_derivatives_are_not_finite_is_refused_at_once(systems, tmp_path):
    """A finite but huge input (M[1,1] = -1e308, found by the FMI 3.0 fuzzer) makes the state
    derivatives NaN; scipy's RK45 and DOP853 then chose a step of NaN and retried it for ever
    (both versions hung in one doStep). Now the step is discarded at once and the state kept.
    In a child process, so that a hang fails the test instead of stopping the suite."""
    paths, _ = systems
    script = textwrap.dedent(f"""
        import time
        import fmu_src.slaves._fmi2, fmu_src.slaves._fmi3  # (the FMUs share the first fmu_src imported)
        from harness.engine.fmu_instance import FMUError, FMUInstance
        for v, path in ((2, {str(paths[2]["plant"])!r}), (3, {str(paths[3]["plant"])!r})):
            for method in ("RK45", "DOP853"):
                with FMUInstance(path, name=f"p{{v}}") as fmu:
                    fmu.initialize({{"theta0[2]": -0.07, "integrator": method}})
                    fmu.set({{"M[1,1]": -1e308}})
                    t0 = time.perf_counter()
                    try:
                        fmu.do_step(1e-3)
                        print(v, method, "ok")
                    except FMUError as exc:
                        print(v, method, exc.status, round(time.perf_counter() - t0, 3),
                              any("not finite at its start" in m for m in exc.log), fmu.get(["theta[2]"])[0])
    """)
    run = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                         cwd=str(Path(__file__).resolve().parents[1]))
    assert run.returncode == 0, run.stderr[-2000:]
    lines = [ln.split() for ln in run.stdout.splitlines()]
    assert [ln[:3] for ln in lines] == [[v, m, "discard"] for v in ("2", "3") for m in ("RK45", "DOP853")], lines
    assert all(float(ln[3]) < 1.0 and ln[4] == "True" and float(ln[5]) == -0.07 for ln in lines), lines


def test_without_a_cxx_compiler_the_build_keeps_pythonfmu3s_binary_and_says_so(tmp_path, monkeypatch, own_build_cache):
    """The fallback: pythonfmu3's own binary (with a warning), which still runs the plant, starting
    where the first step does since it drops startTime."""
    import warnings
    import zipfile

    import pythonfmu3

    from harness.build import build_plant
    from harness.engine.fmi3_binary import Fmi3BinaryWarning

    monkeypatch.setenv("FLEXARM_CXX", "/bin/false")  # compiling fails
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fmu = build_plant(1, 2, "paper", tmp_path, fmi_version=3)
    assert any(issubclass(w.category, Fmi3BinaryWarning) and "startTime" in str(w.message) for w in caught)
    own = Path(pythonfmu3.__file__).parent / "resources" / "binaries" / "x86_64-linux" / "libpythonfmu-export.so"
    with zipfile.ZipFile(fmu) as z:
        assert z.read("binaries/x86_64-linux/FlexibleArm.so") == own.read_bytes()
    with FMUInstance(fmu, name="bare", unzip_dir=tmp_path / "bare") as f:
        f.initialize({"phi0[1,1]": 0.01}, start_time=0.5)
        f.do_step(1e-3)
        assert f.get(["time"])[0] == pytest.approx(0.501)


def test_fmu_state_round_trips_bit_for_bit(systems, tmp_path):
    with _instance(systems, 3, tmp_path) as fmu:
        outputs = fmu.real_outputs()
        fmu.initialize({"theta0[1]": 0.2, "integrator": "BDF5"})
        fmu.set({"tau": [0.3, -0.1]})
        for _ in range(5):
            fmu.do_step(1e-3)
        state = fmu.get_state()
        data = fmu.serialize_state(state)

        def continue_run():
            rows = []
            for _ in range(5):
                fmu.do_step(1e-3)
                rows.append(fmu.get(outputs))
            return np.array(rows)

        first = continue_run()
        fmu.set_state(state)
        again = continue_run()
        fmu.set_state(fmu.deserialize_state(data))
        from_bytes = continue_run()
        assert fmu.serialize_state(fmu.deserialize_state(data)) == data
    assert first.tobytes() == again.tobytes() == from_bytes.tobytes()


def test_bad_input_is_refused_and_the_host_goes_on(systems, tmp_path):
    with _instance(systems, 3, tmp_path) as fmu:
        fmu.initialize({"phi0[1,1]": 0.05, "max_steps": 200})
        with pytest.raises(FMUError) as err:  # as fmi2SetReal through the FMI guard: fmi3Error, nothing set
            fmu.set({"tau[1]": float("nan")})
        assert err.value.status == "error" and any("tau: nan is not finite" in m for m in err.value.log)
        assert fmu.get(["tau[1]"])[0] == 0.0
        with pytest.raises(FMUError) as err:  # a step the plant cannot take: fmi3Discard, the state kept
            fmu.do_step(10.0)
        assert err.value.status == "discard" and any("max_steps" in m for m in err.value.log)
        fmu.do_step(1e-3)  # the instance still works
        with pytest.raises(FMUError) as err:  # a fixed parameter after initialization: fmi3Error, nothing set
            fmu.set({"L[1]": 2.0})
        assert err.value.status == "error" and any("fixed parameter" in m for m in err.value.log)
        assert fmu.get(["L[1]"])[0] == 0.5
    with _instance(systems, 3, tmp_path, "controller") as fmu, pytest.raises(FMUError, match="refused"):
        fmu.initialize({"L": [-1.0, 0.5]})


def test_the_interface_torques_in_both_versions_and_through_an_fmu_state(systems, tmp_path):
    """``tau_if`` and ``M_if`` (what the interface springs applied, averaged over the last step)
    are the plant library's in both versions, and an FMU state brings back those of its step."""
    from fmu_src.model import ArmModel
    from fmu_src.parameters import ArmParameters
    from fmu_src.plant import InterfaceSprings, PlantInputs, PlantSimulator

    p = ArmParameters(n_links=2, n_segments=4)
    theta0 = [0.3, -0.5]
    tips = ArmModel(p).tip_positions(ArmModel(p).coordinates_from(theta0, np.zeros((2, 4))))
    K, C = np.array([4e5, 4e5]), np.array([1e3, 5e2])
    a0, v0 = tips + [[0.001, 0.0], [0.0, -0.002]], np.array([[0.1, 0.0], [0.0, 0.05]])
    inputs = {f"{k}[{i + 1}]": float(v) for i in range(2)
              for k, v in (("K_if", K[i]), ("C_if", C[i]), ("x_if", a0[i, 0]), ("y_if", a0[i, 1]),
                           ("vx_if", v0[i, 0]), ("vy_if", v0[i, 1]))}
    sim = PlantSimulator(p, method="DOPRI5")
    sim.reset(theta0=theta0)
    itf = InterfaceSprings(K, C, 0.0, a0, v0, np.zeros((2, 2)))
    expected = []
    for _ in range(3):
        sim.advance(1e-3, PlantInputs(np.zeros(2), np.zeros((2, 4)), interface=itf))
        expected.append(np.concatenate([t.ravel() for t in sim.interface_torques()]))
    names = [f"tau_if[{i}]" for i in (1, 2)] + [f"M_if[{i},{j}]" for i in (1, 2) for j in range(1, 5)]
    for version in (2, 3):
        with _instance(systems, version, tmp_path) as fmu:
            fmu.initialize({"theta0[1]": theta0[0], "theta0[2]": theta0[1], "integrator": "DOPRI5"}, start_time=0.0)
            assert not fmu.get(names).any()  # before the first step
            got = []
            for k in range(3):
                fmu.set(inputs)
                fmu.do_step(1e-3)
                got.append(fmu.get(names))
                if k == 1:
                    state = fmu.get_state()
            np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-9)
            assert np.abs(got[-1]).max() > 0.1
            fmu.set_state(state)
            np.testing.assert_array_equal(fmu.get(names), got[1])
