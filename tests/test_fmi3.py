"""The FMI 3.0 twins: the same trajectories as the FMI 2.0 FMUs, valid model descriptions,
FMU states that round-trip bit for bit, bad input refused without harming the host."""
from __future__ import annotations

import subprocess
import sys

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
        fmu.initialize()
        fmu.set({"tau[1]": float("nan")})
        with pytest.raises(FMUError) as err:
            fmu.do_step(1e-3)
        assert err.value.status == "discard" and any("tau" in m for m in err.value.log)
        fmu.set({"tau[1]": 0.0})
        fmu.do_step(1e-3)  # the instance still works
        fmu.set({"L[1]": 2.0})  # a fixed parameter after initialization: refused, logged
        assert fmu.new_errors and "fixed parameter" in fmu.new_errors[-1]
        assert fmu.get(["L[1]"])[0] == 0.5
    with _instance(systems, 3, tmp_path, "controller") as fmu, pytest.raises(FMUError, match="refused"):
        fmu.initialize({"L": [-1.0, 0.5]})
