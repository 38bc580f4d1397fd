"""The plant through its FMU: energy conservation, energy balance, compliance, bad input."""
import csv
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from fmpy.validation import validate_fmu

from harness.build import build_plant
from harness.engine.fmu_instance import FMUError, FMUInstance
from harness.verification.plant_run import piecewise_random_inputs, run_plant

LEDGER = ["E_kin", "E_el", "E_fric", "E_grav", "W_in", "W_damp", "W_fric"]


def test_energy_conserved_without_damping_friction_or_input(plant_2x4):
    start = {f"phi0[{i},{j}]": 0.04 * (-1) ** j for i in (1, 2) for j in range(1, 5)}
    start.update({"c[1]": 0.0, "c[2]": 0.0, "k_f[1]": 0.0, "k_f[2]": 0.0,
                  "dtheta0[1]": 0.5, "tolerance": 1e-10, "integrator": "DOP853"})
    r = run_plant(plant_2x4, start, stop_time=1.0, step=1e-3)
    assert np.ptp(r["E_el"]) > 0.01 * r["E_el"][0]  # it vibrated
    assert np.all(r["W_damp"] == 0) and np.all(r["W_fric"] == 0) and np.all(r["W_in"] == 0)
    E = sum(r[k] for k in LEDGER[:4])
    drift = np.max(np.abs(E - E[0])) / E[0]
    assert drift <= 1e-7, drift


def test_energy_balance_with_damping_friction_and_random_inputs(plant_2x4):
    r = run_plant(plant_2x4, {"phi0[1,1]": 0.02, "tolerance": 1e-9, "gravity": 9.81},
                  stop_time=2.0, step=1e-3, inputs=piecewise_random_inputs(2, 4, hold=0.05, seed=11))
    assert r["W_damp"][-1] > 0 and r["W_fric"][-1] > 0 and np.ptp(r["W_in"]) > 0
    E = sum(r[k] for k in LEDGER[:4])
    residual = E - E[0] - (r["W_in"] - r["W_damp"] - r["W_fric"])
    throughput = np.max(np.abs(r["W_in"])) + r["W_damp"][-1] + r["W_fric"][-1]
    assert np.max(np.abs(residual)) <= 1e-6 * throughput, (np.max(np.abs(residual)), throughput)


@pytest.mark.parametrize("topology", [(2, 4, "paper"), (1, 16, "paper"), (2, 8, "second-order")])
def test_fmpy_validate_reports_no_problem(fmu_dir, topology):
    path = build_plant(*topology, out_dir=fmu_dir)
    assert path.name == {(2, 4, "paper"): "FlexibleArm_2x4.fmu", (1, 16, "paper"): "FlexibleArm_1x16.fmu",
                         (2, 8, "second-order"): "FlexibleArm_2x8_second_order.fmu"}[topology]
    assert validate_fmu(str(path)) == []


def test_fmpy_simulate_standalone(plant_2x4, tmp_path):
    out = tmp_path / "free.csv"
    cmd = [sys.executable, "-m", "fmpy.cli", "simulate", str(plant_2x4), "--start-values",
           "phi0[1,1]", "0.05", "--stop-time", "0.05", "--output-file", str(out)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    # fmpy.util.read_csv splits the header at every comma, so it cannot read
    # names like "phi[1,1]"; the csv module honours the quotes.
    with open(out, newline="") as fh:
        rows = list(csv.reader(fh))
    header, data = rows[0], np.array(rows[1:], float)
    assert data[-1, header.index("time")] == pytest.approx(0.05)
    theta = data[:, header.index("theta[1]")]
    assert np.all(np.isfinite(data)) and abs(theta[-1]) > 0


@pytest.mark.parametrize("name,value,expect", [
    ("EI[2]", -1.0, "EI[2] = -1.0"),
    ("L[1]", 0.0, "L[1] = 0.0"),
    ("m_link[2]", float("nan"), "m_link[2] = nan"),
    ("m_hub[1]", -0.5, "m_hub[1] = -0.5"),
    ("J_hub[2]", 0.0, "J_hub[2] = 0.0"),  # rotor 2 would have no inertia
    ("J_payload", -1e-3, "J_payload = -0.001"),
    ("c[1]", -0.1, "c[1] = -0.1"),
    ("k_f[2]", float("inf"), "k_f[2] = inf"),
    ("tau_C[1]", 0.5, "tau_C[1] = 0.5"),  # above tau_S
    ("phi0[2,3]", float("nan"), "phi0[2,3] = nan"),
    ("tolerance", 0.0, "tolerance = 0.0"),
])
def test_invalid_parameter_is_refused_naming_it(plant_2x4, name, value, expect):
    """A non-finite value is refused by fmi2SetReal itself; an out-of-range one when
    initialization ends. Either call returns fmi2Error naming the parameter and its value,
    the instance then refuses to step (it is in the error state), and its outputs stay finite."""
    with FMUInstance(plant_2x4, "bad") as fmu:
        with pytest.raises(FMUError) as err:
            fmu.initialize({name: value})
        assert err.value.status == "error"
        assert err.value.call == ("fmi2Set (start values)" if not np.isfinite(value) else "fmi2ExitInitializationMode")
        assert any(expect in m and m.startswith("[error]") for m in fmu.log), fmu.log
        if np.isfinite(value):
            with pytest.raises(FMUError) as err:
                fmu.do_step(1e-3)
            assert err.value.status == "error" and "error state" in fmu.log[-1] and expect in fmu.log[-1]
            assert np.all(np.isfinite(fmu.get(["theta[1]", "x_tip[2]", "E_kin"])))


def test_invalid_integrator_string_is_refused(plant_2x4):
    with FMUInstance(plant_2x4, "bad") as fmu:
        with pytest.raises(FMUError):
            fmu.initialize({"integrator": "Euler"})
        assert any("integrator = 'Euler'" in m for m in fmu.log)


@pytest.mark.parametrize("name", ["tau[2]", "M[1,3]", "F_tip_y"])
def test_nonfinite_input_is_refused_and_the_instance_keeps_working(plant_2x4, name):
    with FMUInstance(plant_2x4, "nan") as fmu:
        fmu.initialize({"phi0[1,1]": 0.03})
        fmu.do_step(1e-3)
        before = fmu.get(["theta[1]", "phi[1,1]", "E_kin", name])
        with pytest.raises(FMUError) as err:
            fmu.set({name: float("nan")})
        assert err.value.status == "error" and f"{name} = nan is not finite (nothing was set)" in fmu.log[-1]
        after = fmu.get(["theta[1]", "phi[1,1]", "E_kin", name])
        assert np.array_equal(before, after) and np.all(np.isfinite(after))
        fmu.do_step(1e-3)  # the instance still works, with the input it had
        assert fmu.time == pytest.approx(2e-3) and np.all(np.isfinite(fmu.get(["theta[1]"])))


def test_the_library_discards_a_step_with_a_nonfinite_input_and_keeps_the_state():
    """Behind the FMU's checks, the slave itself refuses a non-finite input at the step (what an
    FMU built without the guard relies on): discarded, state unchanged."""
    from fmu_src.slaves.flexible_arm import FlexibleArmSlave

    slave = FlexibleArmSlave(instance_name="lib")
    vr = {v.name: v.value_reference for v in slave.vars.values()}
    slave.enter_initialization_mode()
    slave.set_real([vr["phi0[1,1]"]], [0.03])
    slave.exit_initialization_mode()
    assert slave.do_step(0.0, 1e-3)
    before = slave.get_real([vr["theta[1]"], vr["phi[1,1]"]])
    slave.set_real([vr["tau[2]"]], [float("nan")])
    assert slave.do_step(1e-3, 1e-3) is False
    assert "tau[2] = nan is not finite" in slave.log_queue[-1].msg
    assert slave.get_real([vr["theta[1]"], vr["phi[1,1]"]]) == before
    slave.set_real([vr["tau[2]"]], [0.0])
    assert slave.do_step(1e-3, 1e-3)


def test_bad_calls_never_crash_the_host(plant_2x4):
    """Many instances, bad parameters, bad inputs, in one fresh process: it must exit cleanly."""
    script = textwrap.dedent(f"""
        from harness.engine.fmu_instance import FMUInstance, FMUError
        for k in range(6):
            with FMUInstance({str(plant_2x4)!r}, f"i{{k}}") as f:
                try:
                    f.initialize({{"EI[1]": -1.0}} if k % 2 else {{}})
                    f.set({{"tau[1]": float("nan")}})
                    f.do_step(1e-3)
                except FMUError:
                    pass
                try:
                    f.do_step(1e-3)
                except FMUError:
                    pass
        print("done")
    """)
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0 and "done" in res.stdout, (res.returncode, res.stderr[-2000:])


def test_batched_get_and_set_real_equal_one_variable_at_a_time(plant_2x4):
    """getReal/setReal of many variables in one call (one gather from the slave's buffer)
    give what the same calls one variable at a time give, parameters, inputs and outputs
    mixed, duplicates and order included; a setReal while initializing is seen by the
    outputs read next."""
    with FMUInstance(plant_2x4, "batch") as fmu:
        fmu.enter_initialization({"phi0[1,2]": 0.02})
        assert fmu.get(["phi[1,2]"])[0] == pytest.approx(0.02)
        fmu.set({"phi0[1,2]": 0.03, "theta0[2]": 0.4})
        assert fmu.get(["phi[1,2]", "theta[2]"]) == pytest.approx([0.03, 0.4])
        fmu.exit_initialization()
        fmu.set({"tau[1]": 0.5, "M[2,3]": -0.1, "tau[2]": 0.2})
        fmu.do_step(1e-3)
        names = ["E_kin", "tau[2]", "theta[1]", "EI[2]", "phi[2,3]", "x_tip[2]", "theta[1]", "W_in", "M[2,3]"]
        batched = fmu.get(names)
        single = np.array([fmu.get([n])[0] for n in names])
        np.testing.assert_array_equal(batched, single)
        assert batched[1] == 0.2 and batched[3] == pytest.approx(6.6667) and batched[8] == -0.1
        assert batched[0] > 0 and batched[7] > 0


def test_every_output_equals_the_librarys_after_interface_steps(plant_2x4):
    """Each contract output of the FMU, after steps with the interface springs and torques,
    is what the model library's PlantSimulator (run alongside with the same inputs) reports."""
    from fmu_src.parameters import ArmParameters
    from fmu_src.plant import InterfaceSprings, PlantInputs, PlantSimulator

    lib = PlantSimulator(ArmParameters(n_links=2, n_segments=4), rtol=1e-8, atol=1e-10, method="DOPRI5")
    lib.reset(theta0=[0.3, -0.2])
    rng = np.random.default_rng(5)
    with FMUInstance(plant_2x4, "outputs") as fmu:
        fmu.initialize({"theta0[1]": 0.3, "theta0[2]": -0.2, "integrator": "DOPRI5"})
        outputs = [v.name for v in fmu.md.modelVariables if v.causality == "output"]
        t = 0.0
        for k in range(4):
            tau, M = rng.normal(size=2), rng.normal(scale=0.1, size=(2, 4))
            now = lib.outputs()
            a0 = np.c_[now["x_tip"], now["y_tip"]] + rng.normal(scale=1e-3, size=(2, 2))  # anchors near the tips
            itf = InterfaceSprings(np.array([4e5, 3e5]), np.array([10.0, 0.0]), t, a0,
                                   rng.normal(scale=0.1, size=(2, 2)), rng.normal(size=(2, 2)))
            values = {f"tau[{i + 1}]": tau[i] for i in range(2)}
            values.update({f"M[{i + 1},{j + 1}]": M[i, j] for i in range(2) for j in range(4)})
            for i in range(2):
                values.update({f"K_if[{i + 1}]": itf.K[i], f"C_if[{i + 1}]": itf.C[i],
                               f"x_if[{i + 1}]": a0[i, 0], f"y_if[{i + 1}]": a0[i, 1],
                               f"vx_if[{i + 1}]": itf.v0[i, 0], f"vy_if[{i + 1}]": itf.v0[i, 1],
                               f"ax_if[{i + 1}]": itf.acc[i, 0], f"ay_if[{i + 1}]": itf.acc[i, 1]})
            values["t_if"] = t
            fmu.set(values)
            fmu.do_step(1e-3)
            lib.advance(1e-3, PlantInputs(tau, M, np.zeros(2), itf))
            t += 1e-3
            got = dict(zip(outputs, fmu.get(outputs)))
            for name, value in lib.outputs().items():
                for idx in np.ndindex(np.shape(value)):
                    key = name + ("" if not idx else "[" + ",".join(str(i + 1) for i in idx) + "]")
                    assert got.pop(key) == pytest.approx(float(np.asarray(value)[idx]), rel=1e-9, abs=1e-12), key
            assert not got, f"outputs the library does not report: {sorted(got)}"
