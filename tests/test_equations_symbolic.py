"""The equations of motion against an independent symbolic Lagrange derivation.

The derivation below is written from the contract's kinematics directly
(positions of every mass point from the joint and bar angles, rotor and payload
angles), not from the library's N-pendulum form or its coordinate map: sympy
forms the kinetic energy, the mass matrix is its Hessian in the velocities and
the velocity terms are the Christoffel sums of that mass matrix.
"""
import numpy as np
import pytest
import sympy as sp

from fmu_src import ArmModel, ArmParameters

N_LINKS, N_SEG = 2, 2


def symbolic_arm(discretization):
    n, N = N_LINKS, N_SEG
    th = sp.symbols(f"theta1:{n + 1}")
    Ph = [sp.symbols(f"Phi{i + 1}_1:{N + 1}") for i in range(n)]
    q = list(th) + [x for row in Ph for x in row]
    qd = sp.symbols(f"qd0:{len(q)}")
    L = sp.symbols(f"L1:{n + 1}", positive=True)
    mlink = sp.symbols(f"ml1:{n + 1}", positive=True)
    mhub = sp.symbols(f"mh1:{n + 1}", positive=True)
    Jhub = sp.symbols(f"Jh1:{n + 1}", positive=True)
    b = sp.symbols(f"b1:{n + 1}", positive=True)
    mp, Jp, g = sp.symbols("mp Jp g")
    e = lambda a: sp.Matrix([sp.cos(a), sp.sin(a)])

    points = []  # (mass, position)
    rot = []  # (inertia, angle)
    r = sp.Matrix([0, 0])
    alpha = th[0]
    springs = []  # (stiffness, angle)
    for i in range(n):
        eta = L[i] / N
        rot.append((Jhub[i], alpha))
        points.append((mhub[i] + mlink[i] / (2 * N), r))
        p = r
        for j in range(N):
            p = p + eta * e(alpha + Ph[i][j])
            w = 1 if j < N - 1 else sp.Rational(1, 2)
            points.append((mlink[i] / N * w, p))
            prev = Ph[i][j - 1] if j > 0 else 0
            kb = b[i] * (2 if (discretization == "second-order" and j == 0) else 1)
            springs.append((kb, Ph[i][j] - prev))
        last = alpha + Ph[i][N - 1]
        if discretization == "paper":
            psi = last  # tip frame rigid with the last bar (paper eq. 4)
        else:
            # tip frame: last bar plus w times the last spring, w = sqrt(3/2) - 1 (exact under a tip moment)
            psi = last + (sp.sqrt(sp.Rational(3, 2)) - 1) * (Ph[i][N - 1] - Ph[i][N - 2])
        r = p
        if i + 1 < n:
            alpha = psi + th[i + 1]
    points.append((mp, r))
    rot.append((Jp, psi))

    qv = sp.Matrix(q)
    qdv = sp.Matrix(qd)
    K = 0
    for m, pos in points:
        v = pos.jacobian(qv) * qdv
        K += m * (v.T * v)[0] / 2
    for J, ang in rot:
        w = (sp.Matrix([ang]).jacobian(qv) * qdv)[0]
        K += J * w ** 2 / 2
    U = sum(kb * (1 - sp.cos(a)) for kb, a in springs)
    V = g * sum(m * pos[1] for m, pos in points)
    M = sp.hessian(K, qd)
    nq = len(q)
    h = sp.zeros(nq, 1)
    for i in range(nq):
        h[i] = sum((sp.diff(M[i, j], q[k]) - sp.diff(M[j, k], q[i]) / 2) * qd[j] * qd[k]
                   for j in range(nq) for k in range(nq))
    Qel = -sp.Matrix([U]).jacobian(qv).T
    Qg = -sp.Matrix([V]).jacobian(qv).T
    flat = list(q) + list(qd) + list(L) + list(mlink) + list(mhub) + list(Jhub) + list(b) + [mp, Jp, g]
    return {k: sp.lambdify(flat, expr, "numpy") for k, expr in
            (("M", M), ("h", h), ("Qel", Qel), ("Qg", Qg), ("K", K))}


@pytest.fixture(scope="module", params=["paper", "second-order"])
def case(request):
    return request.param, symbolic_arm(request.param)


def test_mass_matrix_velocity_terms_elastic_and_gravity_forces(case):
    disc, f = case
    rng = np.random.default_rng(7)
    for trial in range(5):
        # Random, asymmetric parameters so that no term can hide behind a symmetry.
        p = ArmParameters(n_links=N_LINKS, n_segments=N_SEG, discretization=disc,
                          L=rng.uniform(0.3, 0.8, 2), EI=rng.uniform(2, 10, 2),
                          m_link=rng.uniform(0.2, 0.6, 2), m_hub=rng.uniform(0.5, 2, 2),
                          J_hub=rng.uniform(0.05, 0.2, 2), m_payload=rng.uniform(0.05, 0.3),
                          J_payload=rng.uniform(0.001, 0.01), gravity=9.81)
        model = ArmModel(p)
        q = rng.uniform(-1.5, 1.5, model.n_q)
        dq = rng.uniform(-3, 3, model.n_q)
        b = p.EI / p.eta
        args = (list(q) + list(dq) + list(p.L) + list(p.m_link) + list(p.m_hub) + list(p.J_hub)
                + list(b) + [p.m_payload, p.J_payload, p.gravity])
        M_ref = np.array(f["M"](*args), float)
        h_ref = np.array(f["h"](*args), float).ravel()
        Qel_ref = np.array(f["Qel"](*args), float).ravel()
        Qg_ref = np.array(f["Qg"](*args), float).ravel()

        def rel(a, ref):
            return np.max(np.abs(a - ref)) / np.max(np.abs(ref))

        assert rel(model.mass_matrix(q), M_ref) < 1e-10
        assert rel(model.velocity_terms(q, dq), h_ref) < 1e-10
        assert rel(model.elastic_forces(q), Qel_ref) < 1e-10
        assert rel(model.gravity_forces(q), Qg_ref) < 1e-10
        assert abs(model.kinetic_energy(q, dq) - float(f["K"](*args))) < 1e-10 * float(f["K"](*args))


def test_accelerations_solve_the_symbolic_equations(case):
    disc, f = case
    rng = np.random.default_rng(3)
    # per-link values that differ (link 1 the paper's), so that one link's value read for the other shows
    p = ArmParameters(n_links=N_LINKS, n_segments=N_SEG, discretization=disc, gravity=9.81, EI=[6.6667, 3.0],
                      m_link=[0.3924, 0.25], m_hub=[1.0, 0.6], J_hub=[0.1, 0.04], c=[0.15, 0.05])
    model = ArmModel(p)
    q = rng.uniform(-1, 1, model.n_q)
    dq = rng.uniform(-2, 2, model.n_q)
    Q = rng.normal(size=model.n_q)
    b = p.EI / p.eta
    args = (list(q) + list(dq) + list(p.L) + list(p.m_link) + list(p.m_hub) + list(p.J_hub)
            + list(b) + [p.m_payload, p.J_payload, p.gravity])
    M_ref = np.array(f["M"](*args), float)
    h_ref = np.array(f["h"](*args), float).ravel()
    ddq = model.accelerations(q, dq, Q)
    np.testing.assert_allclose(M_ref @ ddq + h_ref, Q, rtol=0, atol=1e-10 * np.max(np.abs(Q)))
