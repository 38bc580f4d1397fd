"""The controller FMU against the paper's law written here from scratch: kinematics from the
contract, the motion law (eq. 17), the straight path (eq. 18) and the rigid two-link inverse
kinematics for the desired points, the virtual potential (eq. 13) and Rayleigh function (eq. 15),
and their gradients by central differences. Nothing of fmu_src is used for the reference."""
import math

import numpy as np
import pytest

from harness.build import build_controller
from harness.engine.fmu_instance import FMUInstance

W = math.sqrt(1.5) - 1.0  # the second-order tip-frame weight (contract)


def tips(theta, phi, L, disc):
    """Tip of each link (n, 2) from the joint angles and spring angles (contract kinematics)."""
    n, N = phi.shape
    out, base, frame = [], np.zeros(2), 0.0
    for i in range(n):
        eta = L[i] / N
        alpha = frame + theta[i]
        Phi = np.cumsum(phi[i])          # bar angles relative to link frame i
        beta = alpha + Phi
        p = base + eta * np.array([np.sum(np.cos(beta)), np.sum(np.sin(beta))])
        out.append(p)
        base = p
        if disc == "paper" or N == 1:
            frame = beta[-1] if disc == "paper" else 2 * beta[0] - alpha
        else:
            frame = beta[-1] + W * (beta[-1] - beta[-2])
    return np.array(out)


def desired(t, L, T_task, elbow=-1):
    """Eq. 17 timing, eq. 18 straight path, the elbow point of the rigid arm reaching it."""
    L1, L2 = L
    x = min(max(t / T_task, 0.0), 1.0)
    s = 126 * x**5 - 420 * x**6 + 540 * x**7 - 315 * x**8 + 70 * x**9
    A = math.sqrt(L1 ** 2 + (L1 + L2) ** 2)
    a = math.atan(L1 / (L1 + L2))
    u = A * s
    end = np.array([L1 + L2 - u * math.cos(a), u * math.sin(a)])
    c2 = (end @ end - L1 ** 2 - L2 ** 2) / (2 * L1 * L2)
    th2 = elbow * math.acos(min(1.0, max(-1.0, c2)))
    th1 = math.atan2(end[1], end[0]) - math.atan2(L2 * math.sin(th2), L1 + L2 * math.cos(th2))
    return np.array([L1 * np.array([math.cos(th1), math.sin(th1)]), end])


def law(theta, dtheta, phi, dphi, t, L, Kc, Cc, T_task, disc, h=1e-7, dt=1e-6):
    """``U`` (eq. 13), and the joint torques and lumped moments ``-dU/dq - dD/d(dq)`` (eq. 15)."""
    n, N = phi.shape
    q = np.concatenate([theta, phi.ravel()])
    dq = np.concatenate([dtheta, dphi.ravel()])

    def tip_of(q):
        return tips(q[:n], q[n:].reshape(n, N), L, disc)

    def U(q):
        e = tip_of(q) - desired(t, L, T_task)
        return 0.5 * float(np.sum(Kc * np.sum(e * e, axis=1)))

    v_des = (desired(t + dt, L, T_task) - desired(t - dt, L, T_task)) / (2 * dt)

    def D(dq):  # tip velocities: the derivative of the tips along dq
        v = (tip_of(q + h * dq) - tip_of(q - h * dq)) / (2 * h) - v_des
        return 0.5 * float(np.sum(Cc * np.sum(v * v, axis=1)))

    grad = np.zeros(q.size)
    for k in range(q.size):
        e = np.zeros(q.size)
        e[k] = 1e-6
        grad[k] = -(U(q + e) - U(q - e)) / 2e-6 - (D(dq + e) - D(dq - e)) / 2e-6
    return U(q), grad[:n], grad[n:].reshape(n, N)


@pytest.mark.parametrize("disc", ["paper", "second-order"])
def test_the_controller_fmu_computes_the_papers_law(fmu_dir, disc):
    n, N = 2, 4
    fmu = build_controller(n, N, disc, fmu_dir)
    L, Kc, Cc, T_task = np.array([0.5, 0.5]), np.array([4e5, 3e5]), np.array([60.0, 25.0]), 2.0
    rng = np.random.default_rng(3)
    params = {"trajectory": 1, "T_task": T_task, "elbow": -1}
    params.update({f"Kc[{i + 1}]": Kc[i] for i in range(n)})
    params.update({f"Cc[{i + 1}]": Cc[i] for i in range(n)})
    names = [f"theta[{i + 1}]" for i in range(n)] + [f"dtheta[{i + 1}]" for i in range(n)]
    names += [f"phi[{i + 1},{j + 1}]" for i in range(n) for j in range(N)]
    names += [f"dphi[{i + 1},{j + 1}]" for i in range(n) for j in range(N)]
    outs = ["U_c", "tau[1]", "tau[2]"] + [f"M[{i + 1},{j + 1}]" for i in range(n) for j in range(N)]
    outs += ["x_des[1]", "y_des[1]", "x_des[2]", "y_des[2]"]
    with FMUInstance(fmu, "ctrl") as c:
        c.initialize(params)
        t, h = 0.0, 0.05
        for k in range(12):  # the law at t + h, from the inputs set before the step
            theta = np.array([0.6, -1.1]) * (k / 12) + rng.normal(scale=0.05, size=n)
            dtheta = rng.normal(scale=0.3, size=n)
            phi, dphi = rng.normal(scale=5e-3, size=(n, N)), rng.normal(scale=0.05, size=(n, N))
            c.set(dict(zip(names, np.concatenate([theta, dtheta, phi.ravel(), dphi.ravel()]))))
            c.do_step(h)
            t += h
            got = dict(zip(outs, c.get(outs)))
            U, tau, M = law(theta, dtheta, phi, dphi, t, L, Kc, Cc, T_task, disc)
            xd = desired(t, L, T_task)
            np.testing.assert_allclose([got["x_des[1]"], got["y_des[1]"], got["x_des[2]"], got["y_des[2]"]],
                                       xd.ravel(), rtol=0, atol=1e-12)
            assert got["U_c"] == pytest.approx(U, rel=1e-9, abs=1e-12)
            scale = max(np.max(np.abs(tau)), np.max(np.abs(M)))
            np.testing.assert_allclose([got["tau[1]"], got["tau[2]"]], tau, rtol=0, atol=1e-5 * scale)
            np.testing.assert_allclose([got[f"M[{i + 1},{j + 1}]"] for i in range(n) for j in range(N)], M.ravel(),
                                       rtol=0, atol=1e-5 * scale)
