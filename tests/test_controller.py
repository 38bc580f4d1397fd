"""The energy-based control law (eqs. 13-16): gradients, the torque/moment map, passivity, the ledger."""
import numpy as np
import pytest

from fmu_src.closed_loop import ClosedLoopSimulator
from fmu_src.controller import EnergyController
from fmu_src.model import ArmModel
from fmu_src.parameters import ArmParameters, ParameterError
from fmu_src.plant import PlantSimulator
from fmu_src.trajectory import Trajectory


def _setup(discretization="paper", kind=1, Kc=4e5, Cc=1e3, N=4):
    p = ArmParameters(n_links=2, n_segments=N, discretization=discretization)
    m = ArmModel(p)
    ctrl = EnergyController(m, [Kc, 0.7 * Kc], [Cc, 0.5 * Cc], Trajectory(kind, p.L, T_task=2.0, elbow=-1))
    return p, m, ctrl


@pytest.mark.parametrize("discretization", ["paper", "second-order"])
def test_actions_are_minus_the_gradients_of_U_and_D(discretization):
    _, m, ctrl = _setup(discretization)
    rng = np.random.default_rng(7)
    t = 0.8
    for _ in range(5):
        q = rng.normal(scale=0.3, size=m.n_q)
        dq = rng.normal(size=m.n_q)
        Q, _ = ctrl.generalized_forces(q, dq, t)
        gU = np.zeros(m.n_q)
        gD = np.zeros(m.n_q)
        for k in range(m.n_q):
            e = np.zeros(m.n_q)
            e[k] = 1e-6
            gU[k] = (ctrl.potential(q + e, t) - ctrl.potential(q - e, t)) / 2e-6
            gD[k] = (ctrl.dissipation(q, dq + e, t) - ctrl.dissipation(q, dq - e, t)) / 2e-6
        np.testing.assert_allclose(Q, -gU - gD, rtol=1e-6, atol=1e-6 * np.abs(Q).max())


def test_torques_and_moments_do_the_same_work_as_the_generalized_forces():
    p, m, ctrl = _setup()
    rng = np.random.default_rng(1)
    q, dq = rng.normal(scale=0.2, size=m.n_q), rng.normal(size=m.n_q)
    theta, phi = q[:2], m.spring_angles(q)
    dtheta, dphi = dq[:2], m.spring_angles(dq)
    acts = ctrl.actions(theta, dtheta, phi, dphi, 0.5)
    Q, _ = ctrl.generalized_forces(q, dq, 0.5)
    # What the plant makes of (tau, M) is exactly Q, and the power matches.
    np.testing.assert_allclose(m.input_forces(q, acts.tau, acts.M), Q, rtol=1e-12, atol=1e-9)
    power = acts.tau @ dtheta + np.sum(acts.M * dphi)
    assert power == pytest.approx(acts.P_plant, rel=1e-10)
    # Power bookkeeping of the virtual elements: P_plant = P_ref - dU/dt - P_cdamp.
    h = 1e-7
    dU = (ctrl.potential(q + h * dq, 0.5 + h) - ctrl.potential(q - h * dq, 0.5 - h)) / (2 * h)
    assert acts.P_plant == pytest.approx(acts.P_ref - dU - acts.P_cdamp, rel=1e-6, abs=1e-6)


@pytest.mark.parametrize("measured", [False, True])
@pytest.mark.parametrize("Cc", [0.0, 200.0])
def test_frozen_reference_is_passive_with_storage_U(Cc, measured):
    """Hold a pose from a deflected start: the arm never gets more than U(0) - U(t). ``measured``:
    the law as the controller FMU evaluates it (compiled, from the measured angles)."""
    p = ArmParameters(n_links=2, n_segments=4)
    plant = PlantSimulator(p, rtol=1e-10, atol=1e-12)
    plant.reset(theta0=[0.3, -0.5], phi0=np.full((2, 4), 0.01))
    ctrl = EnergyController(plant.model, 2e4, Cc, Trajectory(0, p.L, theta_hold=[0.3, -0.5]))
    P, C = ClosedLoopSimulator(plant, ctrl, rtol=1e-10, atol=1e-12, measured=measured).simulate(
        np.linspace(0, 0.3, 301))
    assert C["U_c"][0] > 1e-3 and np.all(C["W_ref"] == 0)
    delivered = P["W_in"]                       # work done on the arm by the controller
    released = C["U_c"][0] - C["U_c"]           # what the virtual spring gave up
    margin = released - delivered
    tol = 1e-6 * C["U_c"][0]                    # integration error allowance
    assert np.all(margin >= -tol), (margin.min(), tol)
    np.testing.assert_allclose(margin, C["W_cdamp"], atol=tol)
    if Cc > 0:
        assert margin[-1] > 1e-4


def test_closed_loop_system_ledger_closes():
    p = ArmParameters(n_links=2, n_segments=4)
    tr = Trajectory(2, p.L, T_task=4.0, elbow=-1)
    plant = PlantSimulator(p)
    plant.reset(theta0=tr.start_joint_angles())
    ctrl = EnergyController(plant.model, 4e5, 1e3, tr)
    P, C = ClosedLoopSimulator(plant, ctrl).simulate(np.linspace(0, 0.4, 41))
    E = P["E_kin"] + P["E_el"] + P["E_fric"] + P["E_grav"] + C["U_c"]
    residual = E - E[0] - (C["W_ref"] - P["W_damp"] - P["W_fric"] - C["W_cdamp"])
    throughput = np.abs(C["W_ref"]).max() + P["W_damp"][-1] + P["W_fric"][-1] + C["W_cdamp"][-1]
    assert throughput > 1e-3
    assert np.abs(residual).max() < 1e-6 * throughput


@pytest.mark.parametrize("name, kwargs", [("Kc[2]", dict(Kc=[1.0, 0.0])), ("Cc[1]", dict(Cc=[-1.0, 0.0])),
                                          ("Kc[1]", dict(Kc=[np.nan, 1.0]))])
def test_invalid_gains_are_refused_by_name(name, kwargs):
    p = ArmParameters(n_links=2, n_segments=4)
    args = dict(Kc=[1.0, 1.0], Cc=[0.0, 0.0])
    args.update(kwargs)
    with pytest.raises(ParameterError) as info:
        EnergyController(ArmModel(p), args["Kc"], args["Cc"], Trajectory(1, p.L))
    assert info.value.name == name
