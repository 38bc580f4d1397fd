"""The comparator laws (JointPD, ComputedTorque, CompositeControl, input shaping), each against
something independent: a symbolic derivation of the rigid arm, closed-form error dynamics and
second-order responses, the closed-form residual vibration of a shaped step, and the flexible
model's own equations for the composite law's slow manifold."""
import math

import numpy as np
import pytest
import sympy as sp

from fmu_src.closed_loop import ClosedLoopSimulator
from fmu_src.joint_control import CompositeControl, ComputedTorque, JointPD, JointReference, rigid_joint_state, \
    saturate
from fmu_src.model import ArmModel
from fmu_src.parameters import ArmParameters, ParameterError
from fmu_src.plant import PlantSimulator
from fmu_src.rigid import RigidArmModel
from fmu_src.shaping import ZV, ZVD, closed_loop_modes, mode_shaper, shaper
from fmu_src.trajectory import HOLD, LOOP, STRAIGHT, Trajectory

PARAMS = dict(L=[0.5, 0.4], m_link=[0.39, 0.3], m_hub=[1.0, 0.7], J_hub=[0.1, 0.05], m_payload=0.13,
              J_payload=0.006, gravity=9.81)


# ------------------------------------------------------------- rigid model
def symbolic_rigid_arm(p: ArmParameters):
    """``M(theta)`` and ``n(theta, dtheta)`` of the rigid two-link arm with two bars per link (masses
    m/4, m/2, m/4 at the bar ends), hubs and payload, from its Lagrangian by sympy."""
    t = sp.Symbol("t")
    th = [sp.Function(f"th{i}")(t) for i in (1, 2)]
    a1, a2 = th[0], th[0] + th[1]
    L1, L2 = (sp.nsimplify(float(x)) for x in p.L)
    e = lambda a: sp.Matrix([sp.cos(a), sp.sin(a)])  # noqa: E731
    m1, m2 = (sp.nsimplify(float(x)) for x in p.m_link)
    pts = [(m1 / 2, L1 / 2 * e(a1)), (m1 / 4 + sp.nsimplify(float(p.m_hub[1])), L1 * e(a1)),
           (m2 / 4, L1 * e(a1)), (m2 / 2, L1 * e(a1) + L2 / 2 * e(a2)),
           (m2 / 4 + sp.nsimplify(float(p.m_payload)), L1 * e(a1) + L2 * e(a2))]
    g = sp.nsimplify(float(p.gravity))
    T = sum(m * (r.diff(t).T * r.diff(t))[0] for m, r in pts) / 2
    T += (sp.nsimplify(float(p.J_hub[0])) * a1.diff(t) ** 2
          + (sp.nsimplify(float(p.J_hub[1])) + sp.nsimplify(float(p.J_payload))) * a2.diff(t) ** 2) / 2
    V = sum(m * g * r[1] for m, r in pts)
    Lag = T - V
    eqs = [sp.expand(Lag.diff(x.diff(t)).diff(t) - Lag.diff(x)) for x in th]
    q, dq, ddq = sp.symbols("q1 q2"), sp.symbols("dq1 dq2"), sp.symbols("ddq1 ddq2")
    subs = {}
    for i in range(2):
        subs[th[i].diff(t, 2)] = ddq[i]
    for i in range(2):
        subs[th[i].diff(t)] = dq[i]
    for i in range(2):
        subs[th[i]] = q[i]
    eqs = [e_.subs(subs) for e_ in eqs]
    M = sp.Matrix([[e_.diff(d) for d in ddq] for e_ in eqs])
    n = sp.Matrix([e_.subs({ddq[0]: 0, ddq[1]: 0}) for e_ in eqs])
    return sp.lambdify([q, dq], M, "numpy"), sp.lambdify([q, dq], n, "numpy")


def test_rigid_model_matches_a_symbolic_derivation():
    p = ArmParameters(n_links=2, n_segments=2, **PARAMS)
    Ms, ns = symbolic_rigid_arm(p)
    r = RigidArmModel(p)
    rng = np.random.default_rng(7)
    for _ in range(5):
        th, dth = rng.uniform(-2, 2, 2), rng.uniform(-3, 3, 2)
        np.testing.assert_allclose(r.mass_matrix(th), np.array(Ms(th, dth), float), rtol=1e-12, atol=1e-13)
        np.testing.assert_allclose(r.bias_forces(th, dth), np.array(ns(th, dth), float).ravel(), rtol=1e-12,
                                   atol=1e-12)


def test_rigid_model_is_the_flexible_model_with_its_springs_locked():
    p = ArmParameters(n_links=3, n_segments=5, **{k: (v + [0.3] if isinstance(v, list) else v)
                                                  for k, v in PARAMS.items()})
    m, r = ArmModel(p), RigidArmModel(p)
    th, dth = np.array([0.3, -1.1, 0.6]), np.array([0.7, -0.4, 1.9])
    q, dq = m.coordinates_from(th, np.zeros((3, 5))), m.coordinates_from(dth, np.zeros((3, 5)))
    np.testing.assert_allclose(r.mass_matrix(th), m.mass_matrix(q)[:3, :3], rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(r.bias_forces(th, dth), (m.velocity_terms(q, dq) - m.gravity_forces(q))[:3],
                               rtol=1e-12, atol=1e-13)


# ------------------------------------------------------------- closed loops
def _run(params, law, theta0, t_out, rtol=1e-8):
    plant = PlantSimulator(params)
    plant.reset(theta0=theta0)
    P, _ = ClosedLoopSimulator(plant, law, measured=True, rtol=rtol, atol=rtol * 1e-2).simulate(t_out)
    return P


def test_computed_torque_tracks_the_path_with_its_closed_form_error_dynamics():
    """A nearly rigid arm (EI x 1e4, one bar per link), started off the path: the joint error obeys
    ``e'' + Kd e' + Kp e = 0`` (critically damped here: ``e0 (1 + w t) exp(-w t)``)."""
    p = ArmParameters(n_links=2, n_segments=1, EI=6.6667e4, k_f=0.0)
    traj = Trajectory(STRAIGHT, p.L, T_task=1.0, elbow=-1)
    w = 20.0
    law = ComputedTorque(p, traj, Kp=w * w, Kd=2 * w)
    e0 = np.array([-0.01, 0.02])
    t = np.linspace(0.0, 0.3, 31)
    P = _run(p, law, traj.start_joint_angles() - e0, t)
    ref = np.array([rigid_joint_state(traj, tt)[0] for tt in t])
    expected = e0[None, :] * (1 + w * t[:, None]) * np.exp(-w * t[:, None])
    err = np.abs(ref - P["theta"] - expected).max()
    assert err < 2e-5, f"joint error off the closed form by {err:.3g} rad (initial error 0.02 rad)"


def test_pd_on_one_rigid_link_is_the_closed_form_second_order_response():
    """One link, one bar, EI x 1e4, friction off, holding theta_hold from rest at 0: ``J th'' + Kd th' +
    Kp th = Kp th_hold`` with ``J = J_hub + J_payload + (m_link / 2 + m_payload) L^2`` (half the link's
    mass at its tip)."""
    p = ArmParameters(n_links=1, n_segments=1, EI=6.6667e4, k_f=0.0, c=0.15)
    J = p.J_hub[0] + p.J_payload + (p.m_link[0] / 2 + p.m_payload) * p.L[0] ** 2
    Kp, Kd, target = 30.0, 1.5, 0.2
    law = JointPD(p, Trajectory(HOLD, p.L, theta_hold=[target]), Kp=Kp, Kd=Kd)
    t = np.linspace(0.0, 0.6, 31)
    P = _run(p, law, [0.0], t, rtol=1e-7)
    wn, zeta = math.sqrt(Kp / J), Kd / (2 * math.sqrt(Kp * J))
    wd = wn * math.sqrt(1 - zeta ** 2)
    closed = target * (1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta ** 2)
                                                      * np.sin(wd * t)))
    err = np.abs(P["theta"][:, 0] - closed).max()
    assert err < 2e-4 * target, f"PD response off the closed form by {err:.3g} rad"


# ------------------------------------------------------------- input shaping
def _step_response(t, omega, zeta, A, t_k):
    """Exact response of ``x'' + 2 zeta omega x' + omega^2 x = omega^2 r`` to ``r = sum A_k H(t - t_k)``."""
    wd = omega * math.sqrt(1 - zeta ** 2)
    x = np.zeros_like(t)
    for a, tk in zip(A, t_k):
        s = np.clip(t - tk, 0.0, None)
        x += a * np.where(t >= tk, 1 - np.exp(-zeta * omega * s) * (np.cos(wd * s) + zeta * omega / wd
                                                                    * np.sin(wd * s)), 0.0)
    return x


@pytest.mark.parametrize("kind", [ZV, ZVD])
def test_shaped_step_leaves_no_residual_vibration(kind):
    omega, zeta = 2 * math.pi * 1.7, 0.04
    A, t_k = shaper(kind, omega, zeta)
    assert abs(A.sum() - 1) < 1e-15
    t = np.linspace(t_k[-1], t_k[-1] + 5.0, 4001)
    shaped = np.abs(_step_response(t, omega, zeta, A, t_k) - 1).max()
    plain = np.abs(_step_response(t, omega, zeta, [1.0], [0.0]) - 1).max()
    assert shaped < 1e-6 * plain, f"residual {shaped:.3g} against {plain:.3g} unshaped"


def test_zvd_is_robust_to_a_frequency_error_and_zv_less_so():
    """ZVD's zero derivative with respect to the frequency: at 10 % frequency error it leaves far less
    residual vibration than ZV."""
    omega, zeta = 10.0, 0.02
    t = np.linspace(3.0, 8.0, 4001)
    res = {}
    for kind in (ZV, ZVD):
        A, t_k = shaper(kind, omega, zeta)
        res[kind] = np.abs(_step_response(t, 1.1 * omega, zeta, A, t_k) - 1).max()
    assert res[ZVD] < 0.25 * res[ZV]


def test_joint_reference_is_the_convolution_with_the_shaper():
    p = ArmParameters()
    traj = Trajectory(LOOP, p.L, T_task=2.0, elbow=-1)
    A, t_k = mode_shaper(ZVD, [9.0, 30.0], [0.05, 0.02])
    assert A.size == 9 and abs(A.sum() - 1) < 1e-14
    ref = JointReference(traj, (A, t_k))
    for t in (0.1, 0.9, 2.05):
        want = sum(a * rigid_joint_state(traj, t - tk)[1] for a, tk in zip(A, t_k))
        np.testing.assert_allclose(ref.at(t)[1], want, rtol=1e-13, atol=1e-15)
    assert ref.end_time == pytest.approx(2.0 + t_k[-1])


def test_modes_match_the_verification_linearization():
    """The shaper's modes (joints under PD) against the python-control linear model of the plant with
    the same PD closed around it."""
    import control

    from harness.verification.linear import linearize

    p = ArmParameters(k_f=0.0)
    theta0 = np.array([0.2, -0.5])
    Kp, Kd = np.array([60.0, 20.0]), np.array([3.0, 1.0])
    omega, zeta = closed_loop_modes(ArmModel(p), theta0, Kp, Kd, count=3)
    A, B, C, D = linearize(p, theta0)
    nq = 2 + 8
    A = A[:2 * nq, :2 * nq]  # friction state dropped (k_f = 0)
    sys = control.ss(A, B[:2 * nq, :2], np.eye(2 * nq), 0)
    K = np.zeros((2, 2 * nq))
    K[:, :2], K[:, nq:nq + 2] = np.diag(Kp), np.diag(Kd)
    lam = np.linalg.eigvals(sys.A - sys.B @ K)
    lam = lam[lam.imag > 1e-6]
    lam = lam[np.argsort(np.abs(lam))][:3]
    np.testing.assert_allclose(omega, np.abs(lam), rtol=1e-9)
    np.testing.assert_allclose(zeta, -lam.real / np.abs(lam), rtol=1e-8)


# ------------------------------------------------------------- composite
def _state(rng, n=2, N=4):
    return (rng.uniform(-1, 1, n), rng.uniform(-2, 2, n), rng.uniform(-0.05, 0.05, (n, N)),
            rng.uniform(-0.5, 0.5, (n, N)))


def test_composite_without_fast_gains_is_computed_torque():
    p = ArmParameters(gravity=9.81)
    traj = Trajectory(STRAIGHT, p.L, T_task=2.0, elbow=-1)
    ct = ComputedTorque(p, traj, 100.0, 20.0)
    comp = CompositeControl(p, traj, 100.0, 20.0, fast_gain=0.0)
    rng = np.random.default_rng(3)
    for t in (0.0, 0.7, 1.6):
        s = _state(rng)
        np.testing.assert_array_equal(comp.actions(*s, t).tau, ct.actions(*s, t).tau)
    assert np.any(CompositeControl(p, traj, 100.0, 20.0).actions(*s, 0.7).tau != ct.actions(*s, 0.7).tau)


def test_slow_manifold_spring_torques_stop_the_spring_accelerations():
    """With the springs carrying ``z_s`` in place of ``b sin(phi)`` (and no spring damping), the flexible
    model's own equations under ``tau_s`` give ``d^2 phi/dt^2 = 0``."""
    p = ArmParameters(gravity=9.81, c=0.0)
    law = CompositeControl(p, Trajectory(STRAIGHT, p.L, T_task=2.0, elbow=-1), 100.0, 20.0)
    m = ArmModel(p)
    th, dth, ph, dph = _state(np.random.default_rng(5))
    tau_s = np.array([1.3, -0.4])
    z_s = law.slow_manifold(th, dth, ph, dph, tau_s)
    q, dq = m.coordinates_from(th, ph), m.coordinates_from(dth, dph)
    Q = m.input_forces(q, tau=tau_s) - m.D.T @ z_s + m.gravity_forces(q)
    ddphi = m.D @ m.accelerations(q, dq, Q)
    assert np.abs(ddphi).max() < 1e-9 * np.abs(m.D @ m.accelerations(q, dq, m.input_forces(q, tau=tau_s))).max()


def _closed_loop_matrix(p, law, theta0, h=1e-6):
    """The closed loop linearized at rest at ``theta0``: the plant's closed-form linearization with
    the law's torque differentiated numerically in ``[theta, Phi, dtheta, dPhi]``."""
    from harness.verification.linear import linearize

    A, B, _, _ = linearize(p, theta0)
    m = ArmModel(p)
    nq = m.n_q
    x0 = np.concatenate([m.coordinates_from(theta0, np.zeros((2, p.n_segments))), np.zeros(nq)])

    def tau(x):
        q, dq = x[:nq], x[nq:]
        return law.actions(q[:2], dq[:2], m.spring_angles(q), m.spring_angles(dq), 0.0).tau

    Kx = np.column_stack([(tau(x0 + h * e) - tau(x0 - h * e)) / (2 * h) for e in np.eye(2 * nq)])
    Acl = A[:2 * nq, :2 * nq] + B[:2 * nq, :2] @ Kx
    return Acl


def test_composite_fast_stabilizer_damps_the_vibration():
    """Linearized at a pose, with the slow loop well below the flexible modes (the separation of time
    scales the law rests on): the fast part at least doubles the decay rate of the least damped
    flexible mode (every mode above half the arm's first flexible frequency with free joints) and
    keeps every mode stable."""
    p = ArmParameters(k_f=0.0)
    theta0 = np.array([0.3, -0.8])
    traj = Trajectory(HOLD, p.L, theta_hold=theta0)
    w_free = closed_loop_modes(ArmModel(p), theta0, [0.0, 0.0], [0.0, 0.0], count=1)[0][0]
    rates = {}
    for g in (0.0, 1.0):
        lam = np.linalg.eigvals(_closed_loop_matrix(p, CompositeControl(p, traj, 1.0, 2.0, fast_gain=g), theta0))
        assert lam.real.max() < 0, f"fast_gain {g}: unstable mode {lam[np.argmax(lam.real)]}"
        flexible = lam[(lam.imag > 1e-6) & (np.abs(lam) > 0.5 * w_free)]
        rates[g] = -flexible.real.max()
    assert rates[1.0] > 2.0 * rates[0.0], rates


def test_composite_fast_feedback_is_the_lqr_gain_of_the_linearized_fast_subsystem():
    """At rest on the held pose (no slow motion, gravity off, so ``z_s = 0``) the fast part of the law,
    differentiated in the spring angles and rates, is ``-K [phi; dphi]`` with ``K`` python-control's LQR
    gain of the spring rows of the verification's closed-form linearization (the joints free), state
    weight ``diag(B, Mt_phi,phi)``, input weight ``eps^2``."""
    import control

    from harness.verification.linear import linearize

    p = ArmParameters(k_f=0.0)
    n, N = 2, p.n_segments
    m_ = n * N
    theta0 = np.array([0.3, -0.8])
    law = CompositeControl(p, Trajectory(HOLD, p.L, theta_hold=theta0), 1.0, 2.0, fast_gain=1.0)
    A, B, _, _ = linearize(p, theta0)
    nq = n + m_
    S = np.zeros((m_, m_))  # Phi = S phi within each link
    for i in range(n):
        S[i * N:(i + 1) * N, i * N:(i + 1) * N] = np.tril(np.ones((N, N)))
    Si = np.linalg.inv(S)
    Af = np.block([[np.zeros((m_, m_)), np.eye(m_)],
                   [Si @ A[nq + n:2 * nq, n:nq] @ S, Si @ A[nq + n:2 * nq, nq + n:2 * nq] @ S]])
    Bf = np.vstack([np.zeros((m_, n)), Si @ B[nq + n:2 * nq, :n]])
    model = ArmModel(p)
    P = np.zeros((nq, nq))
    P[:n, :n] = np.eye(n)
    P[n:, n:] = S
    Mt = P.T @ model.mass_matrix(model.coordinates_from(theta0, np.zeros((n, N)))) @ P
    b = p.spring_stiffness().ravel()
    eps = 1.0 / math.sqrt(b.min())
    K, _, _ = control.lqr(Af, Bf, np.block([[np.diag(b), np.zeros((m_, m_))], [np.zeros((m_, m_)), Mt[n:, n:]]]),
                          eps ** 2 * np.eye(n))

    def tau(x):
        return law.actions(theta0, np.zeros(n), x[:m_].reshape(n, N), x[m_:].reshape(n, N), 0.0).tau

    h = 1e-7
    Kx = np.column_stack([(tau(h * e) - tau(-h * e)) / (2 * h) for e in np.eye(2 * m_)])
    np.testing.assert_allclose(-Kx, K, rtol=1e-5, atol=1e-6 * np.abs(K).max())


# ------------------------------------------------------------- limits and input
def test_actuator_limit_clips_each_joint_and_zero_is_no_limit():
    tau = saturate(np.array([5.0, -7.0, 3.0]), np.array([2.0, 4.0, 0.0]))
    np.testing.assert_array_equal(tau, [2.0, -4.0, 3.0])
    p = ArmParameters()
    law = JointPD(p, Trajectory(HOLD, p.L, theta_hold=[1.0, 0.0]), Kp=100.0, Kd=0.0, tau_max=[3.0, 0.0])
    assert law.actions(np.zeros(2), np.zeros(2), np.zeros((2, 4)), np.zeros((2, 4)), 0.0).tau[0] == 3.0


@pytest.mark.parametrize("kw,name", [({"Kp": -1.0}, "Kp[1]"), ({"Kd": math.nan}, "Kd[1]"),
                                     ({"tau_max": -2.0}, "tau_max[1]"), ({"shaping": 3}, "shaping")])
def test_bad_parameters_are_refused_by_name(kw, name):
    p = ArmParameters()
    args = {"Kp": 10.0, "Kd": 1.0, **kw}
    with pytest.raises(ParameterError) as exc:
        JointPD(p, Trajectory(HOLD, p.L), **args)
    assert exc.value.name == name


def test_energy_law_needs_its_moments_along_the_links():
    """Linearized at a pose, the energy-based law is stable with its lumped moments on every spring,
    and unstable through the joint torques alone (the tips fed back at the joints: non-collocated)."""
    from fmu_src.controller import EnergyController
    from harness.verification.linear import linearize

    p = ArmParameters(k_f=0.0)
    m = ArmModel(p)
    nq, th0 = m.n_q, np.array([0.3, -0.8])
    A, B, _, _ = linearize(p, th0)
    law = EnergyController(m, 5e3, 20.0, Trajectory(HOLD, p.L, theta_hold=th0), compiled=False)
    x0 = np.concatenate([m.coordinates_from(th0, np.zeros((2, 4))), np.zeros(nq)])
    growth = {}
    for moments in (1.0, 0.0):
        def u(x):
            a = law.actions(x[:2], x[nq:nq + 2], m.spring_angles(x[:nq]), m.spring_angles(x[nq:]), 0.0)
            return np.concatenate([a.tau, moments * a.M.ravel()])
        Kx = np.column_stack([(u(x0 + 1e-7 * e) - u(x0 - 1e-7 * e)) / 2e-7 for e in np.eye(2 * nq)])
        growth[moments] = np.linalg.eigvals(A[:2 * nq, :2 * nq] + B[:2 * nq] @ Kx).real.max()
    assert growth[1.0] < 0 < growth[0.0], growth
