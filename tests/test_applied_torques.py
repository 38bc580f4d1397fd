"""The torques that acted on the arm, in every coupling scheme.

In an interface system the plant integrates the virtual springs itself; what they applied is
the plant's ``tau_if`` / ``M_if`` (their impulse over the step divided by the step), while the
controller's ``tau`` / ``M`` are its law evaluated against the plant's state at its sample,
connected to nothing. Here the first is held to the springs' generalized forces sampled finely
inside a step, and the peak torques of the paper's scenarios with the interface scheme to a
torque-coupled run at 5e-5 s.
"""
import shutil

import numpy as np
import pytest

from fmu_src import kernels
from fmu_src.controller import EnergyController
from fmu_src.parameters import ArmParameters
from fmu_src.plant import InterfaceSprings, PlantInputs, PlantSimulator
from harness.scenarios import make_scenario, run_scenario
from harness.verification import checks as ck


def _springs(sim):
    """Stiff interface springs (the paper's Kc, with damping) pulling both tips off their rest
    positions along moving anchors."""
    tips = sim.model.tip_positions(sim.q)
    return InterfaceSprings(np.array([4e5, 4e5]), np.array([1e3, 5e2]), 0.0,
                            tips + [[0.001, 0.0], [0.0, -0.002]], np.array([[0.1, 0.0], [0.0, 0.05]]),
                            np.array([[0.0, -1.0], [2.0, 0.0]]))


def _sampled_law(sim, itf):
    """The springs' joint torques and lumped moments at the plant's current state, as the
    controller maps its law: ``Q = sum_i J_i^T f_i``, ``tau = Q_theta``,
    ``M_ij = sum_{k>=j} Q_Phi_ik`` (``ArmModel.tip_force_generalized``)."""
    m = sim.model
    p, v = m.tip_states(sim.q, sim.dq)
    a, da = itf.anchor(sim.t)
    f = -itf.K[:, None] * (p - a) - itf.C[:, None] * (v - da)
    Q = m.tip_force_generalized(sim.q, f)
    n, N = m.n_links, m.n_segments
    return Q[:n], np.cumsum(Q[n:].reshape(n, N)[:, ::-1], axis=1)[:, ::-1]


@pytest.mark.parametrize("method, use_compiled", [("DOPRI5", True), ("DOPRI5", False), ("BDF5", True),
                                                  ("LSODA", False)])
def test_tau_if_is_the_step_average_of_the_springs_torques(method, use_compiled):
    if use_compiled and not kernels.AVAILABLE:
        pytest.skip("numba is not available")
    p = ArmParameters(n_links=2, n_segments=4)
    h, n_fine = 1e-3, 500
    coarse, fine = (PlantSimulator(p, method=method if k == 0 else "DOPRI5", compiled=use_compiled if k == 0 else None)
                    for k in range(2))
    for sim in (coarse, fine):
        sim.reset(theta0=[0.3, -0.5])
    itf = _springs(coarse)
    inputs = lambda: PlantInputs(np.zeros(2), np.zeros((2, 4)), interface=itf)  # noqa: E731
    coarse.advance(h, inputs())
    tau_if, M_if = coarse.interface_torques()
    # the same step in n_fine pieces, the springs' torques sampled at every piece's end (trapezoidal rule)
    samples = [_sampled_law(fine, itf)]
    for _ in range(n_fine):
        fine.advance(h / n_fine, inputs())
        samples.append(_sampled_law(fine, itf))
    w = np.full(n_fine + 1, 1.0 / n_fine)
    w[[0, -1]] *= 0.5
    tau_avg = sum(wk * s[0] for wk, s in zip(w, samples))
    M_avg = sum(wk * s[1] for wk, s in zip(w, samples))
    scale = np.abs(tau_avg).max()
    assert scale > 0.1  # the springs do pull
    np.testing.assert_allclose(tau_if, tau_avg, rtol=0, atol=1e-5 * scale)
    np.testing.assert_allclose(M_if, M_avg, rtol=0, atol=1e-5 * scale)
    # and not a sample: the torque at the step's end differs by far more
    assert np.abs(samples[-1][0] - tau_if).max() > 1e-3 * scale


def test_tau_if_is_zero_without_interface_springs_and_before_the_first_step():
    sim = PlantSimulator(ArmParameters(n_links=2, n_segments=4))
    sim.reset(theta0=[0.3, -0.5])
    out = sim.outputs()
    assert not out["tau_if"].any() and not out["M_if"].any() and out["M_if"].shape == (2, 4)
    sim.advance(1e-3, PlantInputs(np.array([0.5, -0.2]), np.full((2, 4), 0.01)))
    tau_if, M_if = sim.interface_torques()
    assert not tau_if.any() and not M_if.any()


# ------------------------------------------------------------------ the paper's scenarios
#: Each scenario's fine and interface runs stop here (s): after the peaks of both joint torques.
#: Measured on the whole runs (`flexarm simulate NAME --coupling gauss-seidel --step 5e-5`):
#: straight peaks at 1.335 s (tau_1) and 1.359 s (tau_2) of 2 s, loop at 0.721 s and 2.088 s of 4 s.
UNTIL = {"straight": 1.45, "loop": 2.2}
FINE_STEP = 5e-5


def torque_coupled_peaks(name: str, h: float, stop: float) -> np.ndarray:
    """Peak ``|tau_i|`` (N m) of the scenario with torques exchanged every ``h`` s (Gauss-Seidel,
    the plant first: the law at ``t + h`` from the plant's state at ``t + h``, held over the next
    step), from the model library itself: the plant and the controller of the FMUs, no FMI."""
    sc = make_scenario(name)
    p = sc.arm_parameters()
    traj = sc.trajectory_model(p)
    plant = PlantSimulator(p, rtol=sc.tolerance, atol=sc.tolerance * 1e-2)
    plant.reset(theta0=traj.start_joint_angles())
    ctrl = EnergyController(plant.model, sc.Kc, sc.Cc, traj)
    m, n = plant.model, p.n_links

    def law(t):
        return ctrl.actions(plant.q[:n], plant.dq[:n], m.spring_angles(plant.q), m.spring_angles(plant.dq), t)

    acts = law(0.0)
    peak = np.abs(acts.tau)
    for k in range(int(round(stop / h))):
        plant.advance(h, PlantInputs(acts.tau, acts.M))
        acts = law((k + 1) * h)
        peak = np.maximum(peak, np.abs(acts.tau))
    return peak


@pytest.fixture(scope="module")
def fmus(system_2x4, tmp_path_factory):
    """A folder of its own with the session's FMUs (the scenario systems are written beside them)."""
    d = tmp_path_factory.mktemp("torque_fmus")
    for key in ("plant", "controller"):
        shutil.copy(system_2x4[key], d)
    return d


@pytest.mark.slow  # 18 to 20 s each here: the fine run is 29,000 (straight) and 44,000 (loop) steps of 5e-5 s
@pytest.mark.parametrize("name", ["straight", "loop"])
def test_the_interface_schemes_peak_torques_are_the_fine_torque_coupled_runs(name, fmus, tmp_path):
    fine = torque_coupled_peaks(name, FINE_STEP, UNTIL[name])
    for step in (1e-3, 1e-2):
        out = tmp_path / f"{step:g}"
        summary = run_scenario(name, out, step=step, coupling="interface-gauss-seidel", build_dir=fmus,
                               figures=False, stop_time=UNTIL[name])
        got = np.array([summary["peak_joint_torque_Nm"][f"tau[{i}]"] for i in (1, 2)])
        np.testing.assert_allclose(got, fine, rtol=0.05, err_msg=f"{name} at {step:g} s against {FINE_STEP:g} s")
        # the controller's outputs of the same run (its law against the plant's state at its sample,
        # with the stiff Kc; applied to nothing) are no such torque
        from harness.engine.master import read_results
        r = read_results(out / "results.csv")
        law = np.array([np.abs(r[f"controller.tau[{i}]"]).max() for i in (1, 2)])
        assert np.all(np.abs(law / fine - 1) > 0.05), (name, step, law, fine)
        assert ck.uses_interface_springs(r)
