"""The controller FMU, the SSP and the master: against the monolithic reference, failures, the CLI."""
import csv
import json

import numpy as np
import pytest
from fmpy.validation import validate_fmu

from fmu_src.closed_loop import ClosedLoopSimulator
from fmu_src.controller import EnergyController
from fmu_src.parameters import ArmParameters
from fmu_src.plant import PlantSimulator
from fmu_src.trajectory import Trajectory
from harness.build import build_controller, system_connections
from harness.engine.master import CoSimulationError, CoSimulationUnstable, cosimulate, read_results
from harness.scenarios import energy_monitor, make_scenario, reference_run
from harness.engine.ssp import read_ssp

HOLD = [0.2, -0.3]
PHI0 = 0.01


def _hold_parameters():
    plant = {"integrator": "DOPRI5", "theta0[1]": HOLD[0], "theta0[2]": HOLD[1]}
    plant.update({f"phi0[{i},{j}]": PHI0 for i in (1, 2) for j in range(1, 5)})
    ctrl = {"trajectory": 0, "theta_hold[1]": HOLD[0], "theta_hold[2]": HOLD[1]}
    return {"plant": plant, "controller": ctrl}


def _hold_reference(t_out):
    p = ArmParameters(n_links=2, n_segments=4)
    plant = PlantSimulator(p)
    plant.reset(theta0=HOLD, phi0=np.full((2, 4), PHI0))
    ctrl = EnergyController(plant.model, 4e5, 0.0, Trajectory(0, p.L, theta_hold=HOLD))
    P, _ = ClosedLoopSimulator(plant, ctrl, rtol=1e-10, atol=1e-12).simulate(t_out)
    return P


def test_controller_fmu_is_valid(system_2x4, fmu_dir):
    assert validate_fmu(str(system_2x4["controller"])) == []
    one_link = build_controller(1, 6, "paper", fmu_dir)
    assert validate_fmu(str(one_link)) == []


def test_ssp_lists_both_fmus_and_every_connection(system_2x4, tmp_path):
    system = read_ssp(system_2x4["ssp"], tmp_path)
    assert list(system.components) == ["plant", "controller"]
    assert all(p.exists() for p in system.components.values())
    expected = {(c.start_element, c.start_connector, c.end_element, c.end_connector)
                for c in system_connections(2, 4)}
    got = {(c.start_element, c.start_connector, c.end_element, c.end_connector) for c in system.connections}
    assert got == expected and len(got) == 2 * (2 + 8) + (2 + 8)
    # Every parameter is in the package, with its type.
    plant, ctrl = system.parameters["plant"], system.parameters["controller"]
    # a String parameter at its default stays out of the system (OMSimulator binds no String)
    assert plant["EI[2]"] == pytest.approx(6.6667) and "integrator" not in plant
    assert ctrl["trajectory"] == 0 and isinstance(ctrl["trajectory"], int) and ctrl["Kc[1]"] == 4e5
    assert plant["L[1]"] == ctrl["L[1]"] and plant["L[2]"] == ctrl["L[2]"]


def test_cosimulation_converges_to_the_monolithic_reference(system_2x4):
    """Holding a pose from a deflected start: the coupling error falls about linearly with h."""
    T = 0.03
    t_out = np.linspace(0, T, 31)
    ref = _hold_reference(t_out)
    errors = {}
    for coupling in ("gauss-seidel", "jacobi"):
        for h in (2e-5, 1e-5):
            r = cosimulate(system_2x4["ssp"], T, h, coupling=coupling, parameters=_hold_parameters(),
                           output_interval=1e-3)
            np.testing.assert_allclose(r["time"], t_out, atol=1e-12)
            err = max(np.abs(r[f"plant.{xy}_tip[{i}]"] - ref[f"{xy}_tip"][:, i - 1]).max()
                      for i in (1, 2) for xy in "xy")
            errors[coupling, h] = err
    for coupling in ("gauss-seidel", "jacobi"):
        ratio = errors[coupling, 2e-5] / errors[coupling, 1e-5]
        assert 1.6 < ratio < 2.5, (coupling, errors)  # first order
    assert errors["gauss-seidel", 1e-5] < errors["jacobi", 1e-5]
    # The virtual springs ring at ~2000 rad/s here: the error is a phase error, a fraction of the swing.
    swing = max(np.ptp(ref[f"{xy}_tip"][:, i]) for i in (0, 1) for xy in "xy")
    assert errors["gauss-seidel", 1e-5] < 0.3 * swing, (errors, swing)


def test_unstable_cosimulation_is_detected_and_keeps_its_results(system_2x4, tmp_path):
    sc = make_scenario("straight")
    params = sc.fmu_parameters()
    out = tmp_path / "results.csv"
    with pytest.raises(CoSimulationUnstable) as info:
        cosimulate(system_2x4["ssp"], 2.0, 5e-4, coupling="jacobi", parameters=params,
                   output_interval=1e-3, csv_path=out, monitor=energy_monitor(Kc=4e5))
    exc = info.value
    assert "unstable" in str(exc) and "step 0.0005" in str(exc)
    assert 0 < exc.time < 2.0 and exc.result.size >= 2
    on_disk = read_results(out)
    assert on_disk.size == exc.result.size
    np.testing.assert_array_equal(on_disk["plant.phi[1,1]"], exc.result["plant.phi[1,1]"])


FAILING_SLAVE = """
from pythonfmu import Fmi2Causality, Fmi2Slave, Real
from pythonfmu.enums import Fmi2Status


class FailAtHalf(Fmi2Slave):
    \"\"\"Integrates its input; refuses every step that starts at or after t = 0.5 s.\"\"\"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.u = 1.0
        self.x = 0.0
        self.register_variable(Real("u", causality=Fmi2Causality.input))
        self.register_variable(Real("x", causality=Fmi2Causality.output))

    def do_step(self, t, h):
        if t >= 0.5 - 1e-12:
            self.log(f"test failure at t = {t}", Fmi2Status.error)
            return False
        self.x += h * self.u
        return True
"""


def test_fmu_failure_stops_cleanly_and_says_where(system_2x4, tmp_path):
    """A doStep that fails mid-run: the master keeps everything up to it, on disk too."""
    from pythonfmu.builder import FmuBuilder
    from harness.engine.ssp import Connection, SystemDescription, write_ssp

    src = tmp_path / "FailAtHalf.py"
    src.write_text(FAILING_SLAVE)
    fmu = FmuBuilder.build_FMU(src, dest=tmp_path)
    ssp = write_ssp(SystemDescription("fail", {"plant": system_2x4["plant"], "bad": fmu},
                                      connections=[Connection("plant", "theta[1]", "bad", "u")]),
                    tmp_path / "fail.ssp")
    out = tmp_path / "results.csv"
    with pytest.raises(CoSimulationError) as info:
        cosimulate(ssp, 1.0, 0.01, coupling="jacobi", csv_path=out,
                   parameters={"plant": {"dtheta0[1]": 1.0, "k_f[1]": 0.0}})
    exc = info.value
    assert not isinstance(exc, CoSimulationUnstable)
    assert exc.component == "bad" and exc.call == "fmi2DoStep"
    assert exc.time == pytest.approx(0.5)
    assert "bad: fmi2DoStep at t = 0.5 s returned discard" in str(exc) and "test failure" in str(exc)
    r = exc.result
    assert r.size == 51 and r["time"][-1] == pytest.approx(0.5)      # every point up to the failure
    assert r["bad.x"][-1] > 0.1 and np.all(np.isfinite(r["plant.theta[1]"]))
    on_disk = read_results(out)
    assert on_disk.size == 51
    np.testing.assert_array_equal(on_disk["bad.x"], r["bad.x"])


def test_initialization_failure_names_the_fmu_and_the_parameter(system_2x4):
    params = {"controller": {"T_task": -1.0}}
    with pytest.raises(CoSimulationError) as info:
        cosimulate(system_2x4["ssp"], 0.01, 1e-4, parameters=params)
    assert info.value.component == "controller"
    assert "T_task = -1.0" in str(info.value)


def test_simulate_cli_writes_results_summary_and_figures(tmp_path):
    from harness.cli import main

    out = tmp_path / "run"
    assert main(["simulate", "straight", "--stop-time", "0.01", "--out", str(out), "--quiet"]) == 0
    with open(out / "results.csv", newline="") as fh:
        header = next(csv.reader(fh))
    assert header[0] == "time" and "plant.phi[1,1]" in header and "controller.tau[2]" in header
    assert "controller.M[2,4]" in header and "plant.W_fric" in header
    summary = json.loads((out / "summary.json").read_text())
    assert summary["failed"] is False and summary["step"] == 5e-5
    assert set(summary["max_abs_phi_deg"]) == {f"phi[{i},{j}]" for i in (1, 2) for j in range(1, 5)}
    for key in ("max_tip_error_m", "rms_tip_error_m", "peak_joint_torque_Nm", "peak_lumped_moment_Nm",
                "friction_work_J", "run_time_s"):
        assert key in summary
    for fig in ("arm_poses", "joint_angles", "spring_angles", "joint_torques", "lumped_moments", "friction"):
        assert (out / f"{fig}.png").stat().st_size > 1000
    # Bad input is refused with the parameter's name, and nothing is run.
    assert main(["simulate", "loop", "--Kc", "-1", "--out", str(tmp_path / "bad"), "--quiet"]) == 2


def test_controller_fmu_refuses_nan_inputs_and_keeps_working(system_2x4):
    from harness.engine.fmu_instance import FMUError, FMUInstance

    outs = ["tau[1]", "tau[2]", "M[1,1]", "U_c", "W_ref"]
    with FMUInstance(system_2x4["controller"], "controller") as fmu:
        fmu.initialize({"trajectory": 0, "theta_hold[1]": 0.1})
        fmu.set({"theta[1]": 0.05})
        fmu.do_step(1e-3)
        before = fmu.get(outs)
        assert before[0] > 0 and before[3] > 0  # pulled back towards the held pose
        # A NaN input is refused by fmi2SetReal, naming it, and nothing is set ...
        with pytest.raises(FMUError) as info:
            fmu.set({"dphi[2,3]": float("nan"), "theta[1]": 0.07})
        assert info.value.status == "error" and "dphi[2,3] = nan is not finite" in str(info.value)
        np.testing.assert_array_equal(fmu.get(outs), before)
        # ... so the instance steps on with the inputs it had.
        fmu.do_step(1e-3)
        after = fmu.get(outs)
        assert np.all(np.isfinite(after)) and after[0] == pytest.approx(before[0], rel=1e-6)


@pytest.mark.parametrize("coupling", ["gauss-seidel", "jacobi"])
def test_interface_system_is_accurate_and_passive_at_large_steps(system_2x4, fmu_dir, coupling):
    """The virtual springs handed across and integrated by the plant: 1e-3 s steps, ringing at ~2000 rad/s."""
    from harness.verification import checks as ck
    from harness.build import build_system

    ssp = build_system(2, 4, "paper", fmu_dir / "interface", reuse=False, kind="interface")["ssp"]
    T = 0.03
    t_out = np.linspace(0, T, 31)
    ref = _hold_reference(t_out)
    r = cosimulate(ssp, T, 1e-3, coupling=coupling, parameters=_hold_parameters(), output_interval=1e-3)
    assert ck.uses_interface_springs(r)
    swing = max(np.ptp(ref[f"{xy}_tip"][:, i]) for i in (0, 1) for xy in "xy")
    err = max(np.abs(r[f"plant.{xy}_tip[{i}]"] - ref[f"{xy}_tip"][:, i - 1]).max() for i in (1, 2) for xy in "xy")
    assert err < 1e-4 * swing, (err, swing)
    # Passive: the observer (anchor work minus the change of stored energy) never below round-off.
    assert ck.check_cosim_passivity(r).passed
    # The anchors are fixed here (no energy crosses the interface); what the ledger leaves is the
    # plant integrator's error on the 242 J the bent arm and the springs started with.
    created = ck.coupling_energy(r)
    stored0 = r["plant.U_if"][0] + r["plant.E_el"][0]
    assert stored0 > 100 and np.max(np.abs(created)) < 1e-7 * stored0


def test_build_cli_writes_both_fmus_and_both_systems(tmp_path, capsys):
    from harness.cli import main

    assert main(["build", "--links", "2", "--segments", "3", "--out", str(tmp_path)]) == 0
    names = {p.name for p in tmp_path.iterdir()}
    assert {"FlexibleArm_2x3.fmu", "EnergyController_2x3.fmu", "FlexibleArmSystem_2x3.ssp",
            "FlexibleArmSystem_2x3_interface.ssp"} <= names
    torque = read_ssp(tmp_path / "FlexibleArmSystem_2x3.ssp", tmp_path / "a")
    interface = read_ssp(tmp_path / "FlexibleArmSystem_2x3_interface.ssp", tmp_path / "b")
    assert list(torque.components) == ["plant", "controller"] and list(interface.components) == ["controller", "plant"]
    assert {c.end_connector for c in interface.connections if c.end_element == "plant"} == {
        f"{v}[{i}]" for v in ("K_if", "C_if", "x_if", "y_if", "vx_if", "vy_if", "ax_if", "ay_if") for i in (1, 2)} | {"t_if"}


def test_interface_anchor_path_joins_in_position_and_velocity():
    """Each step's anchor path starts where the previous one was, at the velocity it had, and ends
    on the controller's sample: no jump and no kink at any communication point."""
    from fmu_src.plant import InterfaceSprings

    sc = make_scenario("straight")
    traj = sc.trajectory_model(sc.arm_parameters())
    h, prev, worst_x, worst_v, worst_end = 1e-2, None, 0.0, 0.0, 0.0
    for t in np.arange(0.0, 1.0, h):
        x, v, a = traj.desired_state(t + h)  # Gauss-Seidel: the controller has stepped to t + h
        path = InterfaceSprings(np.full(2, sc.Kc), np.zeros(2), t + h, x, v, a)
        if prev is not None:
            path = path.continued_from(prev, t, h)
            (xa, va), (xb, vb) = prev.anchor(t), path.anchor(t)
            worst_x, worst_v = max(worst_x, np.abs(xb - xa).max()), max(worst_v, np.abs(vb - va).max())
        xe, ve = path.anchor(t + h)
        worst_end = max(worst_end, np.abs(xe - x).max(), np.abs(ve - v).max())
        prev = path
    # a path joined in position only turns by up to 1e-3 m/s at every step here
    assert worst_x < 1e-14 and worst_v < 1e-12 and worst_end < 1e-12, (worst_x, worst_v, worst_end)


def test_interface_system_at_1e_2_s_matches_the_continuous_law_on_16_bars(tmp_path):
    """The straight task on the second-order 16-bar chain, interface springs at 1e-2 s steps,
    against the monolithic closed loop (the law evaluated continuously): the root spring's
    angle within 1 % of its largest value, the tips within 0.1 mm. Anchor paths that only
    join in position shake the chain's fast modes at every step: -4.8 % here."""
    from harness.build import build_system

    T = 1.3  # past the root spring's largest angle (t = 1.28 s)
    sc = make_scenario("straight", n_segments=16, discretization="second-order", stop_time=T)
    ref = reference_run(sc, stop_time=T, output_interval=1e-2, rtol=1e-7, atol=1e-9)
    params = sc.fmu_parameters()
    ssp = build_system(2, 16, "second-order", tmp_path, plant_parameters=params["plant"],
                       controller_parameters=params["controller"], stop_time=T, kind="interface")["ssp"]
    r = cosimulate(ssp, T, 1e-2, coupling="gauss-seidel", output_interval=1e-2)
    assert len(r) == len(ref)
    phi_ref = ref["plant.phi[1,1]"]
    dphi = np.abs(r["plant.phi[1,1]"] - phi_ref).max() / np.abs(phi_ref).max()
    dtip = max(np.abs(r[f"plant.{xy}_tip[{i}]"] - ref[f"plant.{xy}_tip[{i}]"]).max() for xy in "xy" for i in (1, 2))
    assert dphi < 1e-2 and dtip < 1e-4, (dphi, dtip)


def test_scheme_errors_measure_the_run_not_its_output_grid():
    """A run exact at its (coarse) output times has no error: the largest |phi_11| it shows is
    compared with the reference's at the same times, not with a peak between two samples."""
    from harness.coupling_study import scheme_errors

    sc = make_scenario("straight", stop_time=1.4)
    ref = reference_run(sc, stop_time=1.4, output_interval=1e-3, rtol=1e-7, atol=1e-9)
    coarse = ref[::50]  # every 0.05 s
    peak_between = float(np.max(np.abs(coarse["plant.phi[1,1]"])) / np.max(np.abs(ref["plant.phi[1,1]"])) - 1)
    assert peak_between < -1e-3  # the grid misses the peak by more than 0.1 %
    e = scheme_errors(coarse, ref, grid_step=1e-3)
    assert e["phi11_error"] == 0.0 and e["tip_distance_m"] == 0.0, e
