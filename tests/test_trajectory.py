"""Trajectory planning (paper eqs. 17-19, rigid inverse kinematics) against closed forms and sympy."""
import math

import numpy as np
import pytest
import sympy as sp

from fmu_src.parameters import ParameterError
from fmu_src.trajectory import (Trajectory, loop_path, motion_law, rigid_joint_points, straight_path,
                                two_link_ik)

L1 = L2 = 0.5


def test_motion_law_has_null_derivatives_up_to_the_jerk_derivative_at_both_ends():
    x = sp.symbols("x")
    s = 126 * x**5 - 420 * x**6 + 540 * x**7 - 315 * x**8 + 70 * x**9  # eq. 17 as printed
    assert s.subs(x, 0) == 0 and s.subs(x, 1) == 1
    for k in range(1, 5):
        d = sp.diff(s, x, k)
        assert d.subs(x, 0) == 0 and d.subs(x, 1) == 0, k
    # The implementation (scalar fast path and array path) against the symbolic law.
    T, u0, A = 2.0, 0.3, 1.7
    ds = sp.lambdify(x, sp.diff(s, x))
    for t in np.linspace(-0.5, 2.5, 31):
        xc = min(max(t / T, 0.0), 1.0)
        u, du = motion_law(t, T, u0, A)
        ua, dua = motion_law(np.array([t]), T, u0, A)
        assert u == pytest.approx(u0 + A * float(s.subs(x, xc)), abs=1e-13)
        assert du == pytest.approx(A * ds(xc) / T if 0 < t < T else 0.0, abs=1e-12)
        assert ua[0] == pytest.approx(u, abs=1e-13) and dua[0] == pytest.approx(du, abs=1e-12)


def test_straight_path_runs_from_the_stretched_arm_to_the_Y0_axis():
    tr = Trajectory(1, [L1, L2], T_task=2.0)
    p0, v0, _ = tr.end_effector(0.0)
    p1, v1, _ = tr.end_effector(2.0)
    assert np.allclose(p0, [L1 + L2, 0.0], atol=1e-15) and np.allclose(p1, [0.0, L1], atol=1e-14)
    assert np.all(v0 == 0) and np.all(v1 == 0)
    np.testing.assert_allclose(tr.start_joint_angles(), [0.0, 0.0], atol=1e-15)
    # The reach deficit is the exact (L1+L2)^2 - |p|^2, computed without cancellation.
    for u in (1e-12, 1e-6, 0.3):
        p, _, d = straight_path(u, L1, L2)
        exact = float(sp.Rational(1) - sum((sp.nsimplify(c)) ** 2 for c in p)) if u > 1e-6 else None
        if exact is not None:
            assert d == pytest.approx(exact, rel=1e-9)
        assert d > 0


def test_loop_path_equals_eq19_and_its_exact_derivative():
    u = sp.symbols("u")
    x19 = (sp.cos(u) + sp.sqrt(3 + 2 * sp.sin(u) - sp.sin(u) ** 2)) / 8
    y19 = (1 + sp.sin(u)) / 4 + sp.Rational(1, 10)
    fx, fy = sp.lambdify(u, x19, "mpmath"), sp.lambdify(u, y19, "mpmath")
    dfx, dfy = sp.lambdify(u, sp.diff(x19, u), "mpmath"), sp.lambdify(u, sp.diff(y19, u), "mpmath")
    import mpmath
    mpmath.mp.dps = 40
    for uu in np.linspace(1.5 * np.pi + 0.01, 3.5 * np.pi - 0.01, 23):
        p, dp, _ = loop_path(uu, L1, L2)
        um = mpmath.mpf(uu)
        assert p[0] == pytest.approx(float(fx(um)), abs=1e-14)
        assert p[1] == pytest.approx(float(fy(um)), abs=1e-14)
        assert dp[0] == pytest.approx(float(dfx(um)), abs=1e-12)
        assert dp[1] == pytest.approx(float(dfy(um)), abs=1e-12)
    # Start and end on the Y0 axis at (0, L1/5); finite derivative at the start.
    p, dp, _ = loop_path(1.5 * np.pi, L1, L2)
    assert np.allclose(p, [0.0, L1 / 5], atol=1e-16) and np.all(np.isfinite(dp))
    p, _, _ = loop_path(3.5 * np.pi, L1, L2)
    assert np.allclose(p, [0.0, L1 / 5], atol=1e-15)


@pytest.mark.parametrize("elbow", [1, -1])
def test_inverse_kinematics_round_trip_and_velocities(elbow):
    rng = np.random.default_rng(3)
    for _ in range(50):
        theta = np.array([rng.uniform(-np.pi, np.pi), elbow * rng.uniform(0.05, 3.0)])
        p = rigid_joint_points(theta, [L1, L2])[-1]
        v = rng.normal(size=2)
        q, dq = two_link_ik(p, v, L1, L2, elbow=elbow)
        np.testing.assert_allclose(rigid_joint_points(q, [L1, L2])[-1], p, atol=1e-13)
        assert np.sign(q[1]) == elbow
        a1, a12 = q[0], q[0] + q[1]
        J = np.array([[-L1 * np.sin(a1) - L2 * np.sin(a12), -L2 * np.sin(a12)],
                      [L1 * np.cos(a1) + L2 * np.cos(a12), L2 * np.cos(a12)]])
        np.testing.assert_allclose(J @ dq, v, atol=1e-10)
    with pytest.raises(ValueError, match="out of reach"):
        two_link_ik([1.2, 0.0], [0, 0], L1, L2)


@pytest.mark.parametrize("kind", [1, 2])
def test_desired_velocities_and_accelerations_are_the_derivatives(kind):
    """Central differences of the desired points give the velocities, of the velocities the
    accelerations."""
    T = 2.0 if kind == 1 else 4.0
    tr = Trajectory(kind, [L1, L2], T_task=T, elbow=-1)
    h = 1e-6
    for t in np.linspace(0.05 * T, 0.95 * T, 9):
        x, v = tr.desired(t)
        (xp, vp), (xm, vm) = tr.desired(t + h), tr.desired(t - h)
        np.testing.assert_allclose(v, (xp - xm) / (2 * h), atol=1e-7)
        a = tr.desired_acceleration(t)
        np.testing.assert_allclose(a, (vp - vm) / (2 * h), atol=2e-6 * max(1.0, np.abs(a).max()))
        # The intermediate joint sits on a rigid link 1, link 2 reaches the end effector.
        assert np.linalg.norm(x[0]) == pytest.approx(L1, abs=1e-13)
        assert np.linalg.norm(x[1] - x[0]) == pytest.approx(L2, abs=1e-13)
    assert np.all(np.isfinite(tr.desired(0.0)[1])) and np.all(tr.desired(0.0)[1] == 0)
    assert np.all(tr.desired_acceleration(0.0) == 0) and np.all(tr.desired_acceleration(T) == 0)


def test_loop_starts_on_its_first_point():
    tr = Trajectory(2, [L1, L2], T_task=4.0, elbow=-1)
    tip = rigid_joint_points(tr.start_joint_angles(), [L1, L2])[-1]
    np.testing.assert_allclose(tip, [0.0, L1 / 5], atol=1e-14)


@pytest.mark.parametrize("kwargs, name", [
    (dict(kind=3, L=[0.5, 0.5]), "trajectory"),
    (dict(kind=1, L=[0.5, 0.5, 0.5]), "trajectory"),
    (dict(kind=1, L=[0.5, 0.5], T_task=-1.0), "T_task"),
    (dict(kind=1, L=[0.5, 0.5], elbow=0), "elbow"),
    (dict(kind=2, L=[0.2, 0.05]), "L"),
    (dict(kind=1, L=[0.3, 0.7]), "L"),
    (dict(kind=0, L=[0.5, 0.5], theta_hold=[0.0, math.nan]), "theta_hold"),
])
def test_invalid_trajectories_are_refused_by_name(kwargs, name):
    with pytest.raises(ParameterError) as info:
        Trajectory(**kwargs)
    assert info.value.name == name
