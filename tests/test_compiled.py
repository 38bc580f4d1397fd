"""The compiled kernels (fmu_src.kernels) against the numpy model, and RADAU5 against scipy.

The numba right-hand side must be the numpy one term for term; the compiled DOPRI5 must
take the numpy twin's steps; RADAU5 and BDF5, our own implicit integrators, are checked against an
independent one (scipy's DOP853 at a tight tolerance) and for its energy ledger. Also the
anchor continuation of the interface springs: a re-sampled anchor path creates no energy.
"""
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fmu_src import kernels
from fmu_src.kernels import newton
from fmu_src.parameters import ArmParameters
from fmu_src.plant import InterfaceSprings, IntegrationError, PlantInputs, PlantSimulator

pytestmark = pytest.mark.skipif(not kernels.AVAILABLE, reason="numba not available")


def _random_inputs(rng, n, N, with_offset):
    itf = InterfaceSprings(rng.uniform(1e3, 4e5, n), rng.uniform(0.0, 1e3, n), 0.37, rng.normal(size=(n, 2)),
                           rng.normal(size=(n, 2)), rng.normal(size=(n, 2)))
    if with_offset:
        itf = itf.continued_from(InterfaceSprings(itf.K, itf.C, 0.3, rng.normal(size=(n, 2)), itf.v0, itf.acc),
                                 0.35, 0.01)
    return PlantInputs(rng.normal(size=n), rng.normal(size=(n, N)), rng.normal(size=2), itf)


@pytest.mark.parametrize("n, N, disc, gravity", [(2, 4, "paper", 0.0), (2, 4, "second-order", 9.81),
                                                 (3, 5, "second-order", 9.81), (1, 1, "paper", 0.0)])
def test_compiled_rhs_equals_the_numpy_rhs(n, N, disc, gravity):
    p = ArmParameters(n_links=n, n_segments=N, discretization=disc, gravity=gravity,
                      k_f=[1000.0] * (n - 1) + [0.0])  # one joint without friction
    sim = PlantSimulator(p, method="DOPRI5", compiled=True)
    rng = np.random.default_rng(10 * n + N)
    for k in range(6):
        y = rng.normal(scale=0.4, size=sim.y.size)
        u = _random_inputs(rng, n, N, with_offset=k % 2 == 1) if k % 3 else PlantInputs.zeros(n, N)
        expected = sim.rhs(0.355, y, u)
        out = np.empty_like(y)
        assert kernels.rhs(0.355, y, out, sim._md, kernels.input_data(u, n))
        np.testing.assert_allclose(out, expected, rtol=1e-11, atol=1e-11 * np.max(np.abs(expected)))


def test_compiled_rhs_reports_a_singular_mass_matrix():
    sim = PlantSimulator(ArmParameters(n_links=2, n_segments=4), method="DOPRI5", compiled=True)
    y = sim.y.copy()
    y[3] = np.nan
    assert not kernels.rhs(0.0, y, np.empty_like(y), sim._md, kernels.input_data(sim.inputs, 2))


def _swing(method, h, steps, rtol, compiled_=True, interface=False, continued=True):
    """A free swing under held inputs, or (``interface``) pulled by interface springs whose
    anchors are re-sampled every step and whose other inputs are zero."""
    p = ArmParameters(n_links=2, n_segments=4)
    sim = PlantSimulator(p, rtol=rtol, atol=rtol * 1e-2, method=method, compiled=compiled_)
    sim.reset(theta0=[0.3, -0.6], phi0=np.full((2, 4), 0.03), dtheta0=[1.5, -2.0])
    tips0 = sim.model.tip_states(sim.q, sim.dq)[0]
    w = np.array([3.0, -5.0])

    def sample(t1):  # anchors on circles through the tips, sampled with no acceleration term
        pos = tips0 + 0.05 * np.column_stack([np.cos(w * t1) - 1, np.sin(w * t1)])
        vel = 0.05 * w[:, None] * np.column_stack([-np.sin(w * t1), np.cos(w * t1)])
        return InterfaceSprings(np.array([4e4, 2e4]), np.array([20.0, 0.0]), t1, pos, vel, np.zeros((2, 2)))

    if interface:  # held before the first step, as an FMU's initialization leaves them (U_if(0) = 0)
        sim.inputs = PlantInputs(np.zeros(2), np.zeros((2, 4)), np.zeros(2), sample(0.0))
    for k in range(steps):
        if interface:  # sampled at the step's end, as a Gauss-Seidel master hands them over
            itf = sample(sim.t + h)
            if not continued:  # what a plant without the continuation would integrate
                sim.anchor_path = None
                sim.inputs = PlantInputs.zeros(2, 4)
            u = PlantInputs(np.zeros(2), np.zeros((2, 4)), np.zeros(2), itf)
        else:
            u = PlantInputs(np.array([0.3, -0.1]), np.full((2, 4), 0.05), np.array([0.2, -0.4]))
        sim.advance(h, u)
    return sim


def _interface_ledger(sim):
    """``E + U_if - (E + U_if)(0) - (W_if_ref - W_damp - W_fric - W_if_damp)`` (J); U_if(0) = 0."""
    led = sim.energy_ledger()
    return (sim.stored_energy(led) - sim.E0 + led["U_if"]
            - (led["W_if_ref"] - led["W_damp"] - led["W_fric"] - led["W_if_damp"])), led


def test_compiled_dopri5_takes_the_numpy_twins_steps():
    # Same control, the same equations up to the order of the arithmetic (the articulated-body
    # recursion against the dense solve): where accuracy sets the steps, the same steps.
    a = _swing("DOPRI5", 1e-2, 20, 1e-8, compiled_=True)
    b = _swing("DOPRI5", 1e-2, 20, 1e-8, compiled_=False)
    np.testing.assert_allclose(a.y, b.y, rtol=1e-10, atol=1e-12)
    assert a._first_step == pytest.approx(b._first_step, rel=1e-6)
    # With the stiff interface springs the steps sit at DOPRI5's stability limit, where the
    # accept/reject sequence amplifies round-off: the states still agree far below the tolerance.
    a = _swing("DOPRI5", 1e-2, 20, 1e-8, compiled_=True, interface=True)
    b = _swing("DOPRI5", 1e-2, 20, 1e-8, compiled_=False, interface=True)
    np.testing.assert_allclose(a.y, b.y, rtol=1e-7, atol=1e-10)


@pytest.mark.parametrize("method", ["RADAU5", "BDF5"])
@pytest.mark.parametrize("h", [1e-3, 2e-2])
def test_implicit_methods_match_dop853_and_keep_the_ledger(h, method):
    T = 0.2
    sim = _swing(method, h, int(round(T / h)), 1e-9)
    ref = PlantSimulator(ArmParameters(n_links=2, n_segments=4))
    ref.reset(theta0=[0.3, -0.6], phi0=np.full((2, 4), 0.03), dtheta0=[1.5, -2.0])
    u = PlantInputs(np.array([0.3, -0.1]), np.full((2, 4), 0.05), np.array([0.2, -0.4]))
    sol = solve_ivp(lambda t, y: ref.rhs(t, y, u), (0.0, T), ref.y, method="DOP853", rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(sim.y, sol.y[:, -1], atol=2e-7)
    assert abs(sim.ledger_residual()) < 1e-7 * abs(sim.energy_ledger()["W_in"])
    assert sim.stats[kernels.STATS.index("jacobians")] >= 1


def test_implicit_methods_are_not_bound_by_stiffness():
    """With 16 bars per link the highest spring mode is far beyond the motion: the explicit
    method needs steps set by stability, the implicit ones step over it."""
    p = ArmParameters(n_links=2, n_segments=16)
    steps = {}
    for method in ("DOPRI5", "RADAU5", "BDF5"):
        sim = PlantSimulator(p, rtol=1e-6, atol=1e-8, method=method)
        sim.reset(theta0=[0.3, -0.6], dtheta0=[1.0, -1.0])
        for _ in range(10):
            sim.advance(1e-2, PlantInputs(np.array([0.3, -0.1]), np.zeros((2, 16))))
        steps[method] = int(sim.stats[kernels.STATS.index("steps")])
    assert steps["RADAU5"] * 5 < steps["DOPRI5"], steps
    assert steps["BDF5"] * 5 < steps["DOPRI5"], steps


@pytest.mark.parametrize("rtol", [1e-5, 1e-8])
def test_radau5_starts_each_communication_step_without_a_train_of_rejections(rtol):
    """The straight task's tips pulled along their desired path by the interface springs,
    1e-2 s communication steps. RADAU5 has no collocation polynomial of its own at the start of
    a call to predict the Newton iterates from; started from zero corrections it rejected 3 to
    3.6 steps per communication step here (152 and 181 in 50), from the explicit Euler line
    through its stages 0.4 and 0.9."""
    from fmu_src.trajectory import STRAIGHT, Trajectory

    p = ArmParameters()
    traj = Trajectory(STRAIGHT, p.L, T_task=2.0)
    sim = PlantSimulator(p, rtol=rtol, atol=rtol * 1e-2, method="RADAU5")

    def springs(t1):
        x, v, a = traj.desired_state(t1)
        return PlantInputs(np.zeros(2), np.zeros((2, 4)), np.zeros(2),
                           InterfaceSprings(np.full(2, 4e5), np.zeros(2), t1, x, v, a))

    sim.inputs = springs(0.0)
    n_steps = 50
    for k in range(n_steps):
        sim.advance(1e-2, springs((k + 1) * 1e-2))
    stats = dict(zip(kernels.STATS, sim.stats.tolist()))
    assert stats["rejected"] < 1.5 * n_steps, stats
    assert stats["steps"] > 5 * n_steps, stats  # the steps are set by the motion, not the communication


@pytest.mark.parametrize("method", ["RADAU5", "BDF5"])
def test_implicit_failure_leaves_the_state_unchanged(method):
    sim = PlantSimulator(ArmParameters(n_links=2, n_segments=4), method=method)
    sim.reset(dtheta0=[1.0, 0.0])
    sim.advance(1e-3)
    y, t, history = sim.y.copy(), sim.t, sim._history.copy()
    sim.rtol = sim.atol = 1e-300  # impossible accuracy: the step size underflows
    with pytest.raises(IntegrationError, match=method):
        sim.advance(1e-3, PlantInputs(np.array([1.0, 0.0]), np.zeros((2, 4))))
    np.testing.assert_array_equal(sim.y, y)
    np.testing.assert_array_equal(sim._history, history)
    assert sim.t == t


@pytest.mark.parametrize("method", ["DOPRI5", "RADAU5", "BDF5"])
def test_resampled_anchors_create_no_energy(method):
    """Each step's anchor sample is off the previous step's path (circles sampled with no
    acceleration term): continued from where the last step left it, the springs' ledger
    closes to the integrator's tolerance; restarted from the raw sample, it does not."""
    h = 1e-2
    sim = _swing(method, h, 20, 1e-10, interface=True)
    residual, led = _interface_ledger(sim)
    assert led["W_if_ref"] != 0.0 and led["W_if_damp"] > 0.0
    scale = abs(led["W_if_ref"]) + led["W_if_damp"]
    # The one-step methods close the books to their tolerance (measured at 1e-10: DOPRI5 2.2e-10,
    # RADAU5 1.7e-13 of the throughput); BDF5's history spans the input changes at every step,
    # and its ledger closes to about 80 times its tolerance (8.1e-9 at 1e-10, 3.3e-7 at 1e-8).
    assert abs(residual) < (2e-8 if method == "BDF5" else 1e-9) * scale
    jumped, _ = _interface_ledger(_swing(method, h, 20, 1e-10, interface=True, continued=False))
    assert abs(jumped) > 1e3 * max(abs(residual), 1e-14 * scale)
    # the path is continuous: a new sample continued from it starts where it ends
    path = sim.anchor_path
    nxt = InterfaceSprings(path.K, path.C, sim.t + h, path.a0 + 0.01, path.v0, path.acc)
    np.testing.assert_allclose(nxt.continued_from(path, sim.t, h).anchor(sim.t)[0], path.anchor(sim.t)[0],
                               atol=1e-15)


@pytest.mark.parametrize("n, N, disc", [(2, 4, "paper"), (3, 5, "second-order"), (1, 1, "paper")])
def test_compiled_ledger_terms_equal_the_models(n, N, disc):
    p = ArmParameters(n_links=n, n_segments=N, discretization=disc, gravity=9.81)
    sim = PlantSimulator(p, method="DOPRI5", compiled=True)
    m = sim.model
    rng = np.random.default_rng(n + 7 * N)
    for _ in range(4):
        y = rng.normal(scale=0.5, size=sim.y.size)
        q, dq = y[:m.n_q], y[m.n_q:2 * m.n_q]
        tips = np.empty((n, 2))
        E_kin, E_el, E_grav = kernels.ledger_terms(y, sim._md, tips)
        assert E_kin == pytest.approx(m.kinetic_energy(q, dq), rel=1e-12)
        assert E_el == pytest.approx(m.elastic_energy(q), rel=1e-12)
        assert E_grav == pytest.approx(m.gravity_energy(q), rel=1e-12, abs=1e-12)
        np.testing.assert_allclose(tips, m.tip_positions(q), rtol=1e-13, atol=1e-13)


@pytest.mark.parametrize("n, N, disc", [(2, 4, "paper"), (2, 7, "second-order"), (1, 3, "paper")])
def test_compiled_control_law_equals_the_numpy_law(n, N, disc):
    from fmu_src.controller import EnergyController
    from fmu_src.model import ArmModel
    from fmu_src.trajectory import Trajectory

    p = ArmParameters(n_links=n, n_segments=N, discretization=disc)
    kind = 1 if n == 2 else 0  # the paths of eqs. 18-19 need two links; one link holds a pose
    traj = Trajectory(kind, p.L, T_task=2.0, elbow=-1)
    Kc, Cc = [4e5, 2.5e5][:n], [1e3, 30.0][:n]
    fast = EnergyController(ArmModel(p), Kc, Cc, traj, compiled=True)
    slow = EnergyController(ArmModel(p), Kc, Cc, traj, compiled=False)
    rng = np.random.default_rng(3 * n + N)
    for t in (0.0, 0.41, 1.3):
        theta, dtheta = rng.normal(scale=0.5, size=n), rng.normal(size=n)
        phi, dphi = rng.normal(scale=0.05, size=(n, N)), rng.normal(scale=0.5, size=(n, N))
        a, b = fast.actions(theta, dtheta, phi, dphi, t), slow.actions(theta, dtheta, phi, dphi, t)
        for name in ("tau", "M", "force", "x_des", "v_des"):
            ref = np.asarray(getattr(b, name))
            np.testing.assert_allclose(getattr(a, name), ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
        for name in ("U_c", "P_plant", "P_ref", "P_cdamp"):
            assert getattr(a, name) == pytest.approx(getattr(b, name), rel=1e-11, abs=1e-9)
        # and the generalized forces are minus the gradients of U and D (central differences)
        m = fast.model
        q = m.coordinates_from(theta, phi)
        steps = 1e-7 * np.eye(m.n_q)
        grad = np.array([(fast.potential(q + e, t) - fast.potential(q - e, t)
                          + fast.dissipation(q, e, t) - fast.dissipation(q, -e, t)) / 2e-7 for e in steps])
        still = fast.actions(theta, 0 * dtheta, phi, 0 * dphi, t)  # at rest: dD/d(dq) from v_des alone
        Q_phi = np.diff(-np.c_[still.M, np.zeros(n)], axis=1).ravel()  # M_ij = sum_{k>=j} Q_Phi_ik
        np.testing.assert_allclose(np.r_[still.tau, Q_phi], -grad, rtol=1e-5, atol=1e-6 * np.abs(grad).max())


def test_identical_copies_of_the_kernels_share_one_cache(tmp_path):
    """An FMU carries its own copy of fmu_src, extracted to a new folder by every host: the
    kernels' machine code is cached by the package's content, so a second copy loads what
    the first compiled instead of compiling again (numba alone keys on the file's path).
    A copy that differs in any module of the package compiles afresh, even where the function
    asked for sits in a file that did not change: its machine code has that of the kernels it
    calls, from other files, built in (numba checks a cached function against its own file only)."""
    import os
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    script = (
        "import sys; import numpy as np\n"
        "from fmu_src import kernels\n"
        "assert kernels.__file__.startswith(sys.argv[1]), kernels.__file__\n"
        "from fmu_src.parameters import ArmParameters\n"
        "from fmu_src.model import ArmModel\n"
        "p = ArmParameters(n_links=2, n_segments=3)\n"
        "md = kernels.model_data(ArmModel(p), p)\n"
        "kernels.ledger_terms(np.zeros(2 * 8 + 2 + 5), md, np.empty((2, 2)))\n"
        "s = kernels.ledger_terms.stats\n"
        "print(len(s.cache_hits), len(s.cache_misses))\n")
    env = {"PATH": "/usr/bin:/bin", "NUMBA_CACHE_DIR": str(tmp_path / "cache"),
           "PYTHONPATH": ""}
    counts = []
    for copy in ("first", "second", "edited"):
        root = tmp_path / copy
        shutil.copytree(Path(kernels.__file__).parent.parent, root / "fmu_src",
                        ignore=shutil.ignore_patterns("__pycache__"))
        if copy == "edited":  # ledger.py as it was; chain.py, whose functions it calls, not
            with open(root / "fmu_src" / "kernels" / "chain.py", "a") as fh:
                fh.write("# edited\n")
        # -S: no site hooks, so the project's own install cannot shadow the copy; the packages
        # come from this interpreter's path (system, virtual-environment or user site)
        packages = [p for p in sys.path if p and os.path.isdir(p) and not os.path.isdir(os.path.join(p, "fmu_src"))]
        env["PYTHONPATH"] = os.pathsep.join([str(root)] + packages)
        out = subprocess.run([sys.executable, "-S", "-c", script, str(root)], env=env, cwd=root,
                             capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stderr
        counts.append(tuple(int(x) for x in out.stdout.split()))
    assert counts == [(0, 1), (1, 0), (0, 1)], counts  # (cache hits, compilations) per copy


@pytest.mark.parametrize("m", [3.7e3, 2.9e3 - 1.6e3j])
@pytest.mark.parametrize("n, N, disc", [(1, 1, "second-order"), (2, 4, "paper"), (3, 3, "second-order")])
def test_structured_newton_solve_equals_the_dense_system(m, n, N, disc):
    """RADAU5 solves ``(m I - J) x = b`` by the articulated-body recursion, with ``J`` the stiff
    part of the Jacobian: here ``J`` is assembled densely from the numpy model (its mass matrix,
    the springs' tangent stiffness and damping through ``D``, the interface springs through
    the tip Jacobians, the friction partials by central differences of the rhs) and solved
    with numpy."""
    p = ArmParameters(n_links=n, n_segments=N, discretization=disc, gravity=9.81, J_payload=0.02)
    sim = PlantSimulator(p, method="RADAU5")
    model, md, nq, ny = sim.model, sim._md, sim.model.n_q, sim.y.size
    rng = np.random.default_rng(n * 10 + N)
    y = np.zeros(ny)
    y[:nq], y[nq:2 * nq] = rng.normal(0, 0.3, nq), rng.normal(0, 1.0, nq)
    y[2 * nq:2 * nq + n] = rng.normal(0, 0.3, n) * p.tau_C
    K_if, C_if = rng.uniform(1e3, 1e4, n), rng.uniform(1.0, 10.0, n)
    u = PlantInputs.zeros(n, N)
    u.interface = InterfaceSprings(K_if, C_if, 0.0, np.zeros((n, 2)), np.zeros((n, 2)), np.zeros((n, 2)))
    ud = kernels.input_data(u, n)
    q, D, Jt = y[:nq], model.D, model.tip_jacobians(y[:nq])
    K = D.T @ np.diag(model.spring_b * np.cos(D @ q)) @ D + sum(K_if[i] * Jt[i].T @ Jt[i] for i in range(n))
    C = D.T @ np.diag(model.spring_c) @ D + sum(C_if[i] * Jt[i].T @ Jt[i] for i in range(n))
    Fv, Ft = np.zeros(n), np.zeros(n)
    for i in range(n):
        for j, part in ((nq + i, Fv), (2 * nq + i, Ft)):
            d = 1e-7 * max(1.0, abs(y[j]))
            yp, yn, fp, fn = y.copy(), y.copy(), np.empty(ny), np.empty(ny)
            yp[j] += d
            yn[j] -= d
            assert kernels.rhs(0.0, yp, fp, md, ud) and kernels.rhs(0.0, yn, fn, md, ud)
            part[i] = (fp[2 * nq + i] - fn[2 * nq + i]) / (2 * d)
    E = np.eye(nq)[:, :n]
    Minv = np.linalg.inv(model.mass_matrix(q))
    J = np.zeros((ny, ny))
    J[:nq, nq:2 * nq] = np.eye(nq)
    J[nq:2 * nq, :nq], J[nq:2 * nq, nq:2 * nq], J[nq:2 * nq, 2 * nq:2 * nq + n] = -Minv @ K, -Minv @ C, -Minv @ E
    J[2 * nq:2 * nq + n, nq:2 * nq], J[2 * nq:2 * nq + n, 2 * nq:2 * nq + n] = (E * Fv).T, np.diag(Ft)
    jd, F_real, F_complex = newton.newton_workspace(md)
    newton.structured_jacobian(y, md, ud, jd)
    F = F_complex if isinstance(m, complex) else F_real
    assert newton.newton_factor(md, jd, m, F)
    dtype = complex if isinstance(m, complex) else float
    b = rng.normal(size=ny).astype(dtype)
    expected = np.linalg.solve(m * np.eye(ny) - J, b)
    x = b.copy()
    newton.newton_solve(md, jd, m, F, x)
    np.testing.assert_allclose(x, expected, rtol=1e-9, atol=1e-10 * np.abs(expected).max())


@pytest.mark.parametrize("method", ["RADAU5", "BDF5"])
def test_implicit_methods_match_dop853_on_three_links_with_gravity(method):
    p = ArmParameters(n_links=3, n_segments=5, discretization="second-order", gravity=9.81,
                      k_f=[1000.0, 1000.0, 0.0])  # the last joint without friction
    sim = PlantSimulator(p, rtol=1e-9, atol=1e-11, method=method)
    sim.reset(theta0=[0.4, -0.5, 0.3], phi0=np.full((3, 5), 0.02), dtheta0=[1.0, -1.5, 0.5])
    ref = PlantSimulator(p)
    ref.reset(theta0=[0.4, -0.5, 0.3], phi0=np.full((3, 5), 0.02), dtheta0=[1.0, -1.5, 0.5])
    u = PlantInputs(np.array([0.3, -0.1, 0.05]), np.full((3, 5), 0.02), np.zeros(2))
    for _ in range(10):
        sim.advance(1e-2, u)
    sol = solve_ivp(lambda t, y: ref.rhs(t, y, u), (0.0, 0.1), ref.y, method="DOP853", rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(sim.y, sol.y[:, -1], atol=2e-7)
    assert abs(sim.ledger_residual()) < 1e-7 * (abs(sim.energy_ledger()["W_in"]) + sim.energy_ledger()["W_damp"])


def test_compiled_rhs_is_smooth_at_the_tolerance_scale_on_a_finely_divided_chain():
    """The accelerations of a 64-bar chain, its hubs turning, along a direction of the size of
    a 1e-9 tolerance: what a quadratic does not explain is round-off, and it must stay far below
    what an implicit method's Newton iteration resolves (its steps are scaled by 1e-11 + 1e-9 |y|).
    Spring angles taken from the bars' absolute angles (sin(beta_j - beta_j-1)) put a median of
    7e-6 rad/s^2 of noise here (1.3e-7 from the angles themselves); in a closed loop that noise
    stalled BDF5 and RADAU5 at 1e-9 (tens of thousands of steps, or a step size underflow, in a
    1e-3 s step that scipy's BDF took in 27)."""
    p = ArmParameters(n_links=2, n_segments=64, discretization="second-order")
    sim = PlantSimulator(p, method="BDF5", compiled=True)
    nq, ny = sim.model.n_q, sim.y.size
    rng = np.random.default_rng(64)
    y = np.zeros(ny)
    y[:nq] = rng.normal(0.0, 1e-4, nq)  # spring angles of 1e-4 rad
    y[0], y[p.n_segments + 1] = 1.9, 2.6  # hub angles far from 0: absolute bar angles of radians
    y[nq:2 * nq] = rng.normal(0.0, 0.05, nq)
    y[nq], y[nq + p.n_segments + 1] = 1.93, -2.89
    u = kernels.input_data(PlantInputs.zeros(2, p.n_segments), 2)
    d = rng.normal(size=ny) * (1e-11 + 1e-9 * np.abs(y))
    s = np.linspace(-1.0, 1.0, 41)
    out = np.empty(ny)
    G = []
    for sk in s:
        assert kernels.rhs(0.0, y + sk * d, out, sim._md, u)
        G.append(out[nq:2 * nq].copy())
    G = np.array(G)
    fit = np.polynomial.polynomial.polyfit(s, G, 2)
    noise = np.abs(G - np.polynomial.polynomial.polyval(s, fit).T).max(axis=0)
    assert np.median(noise) < 1e-6, np.median(noise)
