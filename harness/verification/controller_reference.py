"""The paper's control law written from its equations, without the model library, and the
controller FMU against it.

Nothing of ``fmu_src`` is used: the tip kinematics come from the contract (bar angles, the
tip frame of each discretization), the desired points from the motion law (eq. 17), the
straight path (eq. 18) and the rigid two-link inverse kinematics, the virtual potential from
eq. 13 and the Rayleigh function from eq. 15, and the generalized actions ``-dU/dq - dD/d(dq)``
by central differences of those two scalars. So a wrong gain, a wrong timing of the motion law
or a wrong kinematic map in the controller shows up as a difference even when the controller's
own energy books balance.
"""
from __future__ import annotations

import math

import numpy as np

#: The second-order tip-frame weight (contract).
W = math.sqrt(1.5) - 1.0

#: Limits of the comparison. The desired points: the same closed-form path evaluated two ways,
#: round-off only (|x| <= 1 m: 1e-12 m is a thousand times the double precision of 1 m). The
#: potential: U from the same tips, round-off of a sum of squares (1e-9 relative). The actions:
#: complex-step gradients, exact to round-off, and the desired velocity by a five-point difference
#: (about 1e-12 m/s). The correct FMU is at 2e-13 (springs dominate) and 4e-9 (dampers dominate:
#: the controller's own desired velocity, from the path's analytic derivative through the
#: inverse kinematics, differs by ~1e-9 m/s); 1e-7 of the largest action is above that and
#: 1e-5 of the 1 % gain error the comparison must see.
DESIRED_LIMIT = 1e-12
POTENTIAL_LIMIT = 1e-9
FORCE_LIMIT = 1e-7
#: The two gain settings of the comparison (Kc N/m, Cc N s/m, per link, different per link so a
#: gain read from the other link shows): the paper's stiffness, where the virtual springs dominate
#: the actions, and a soft spring, where the dampers do (a damper gain error is then of the order
#: of itself in the actions instead of 1e-3 of it).
GAINS = (((4e5, 3e5), (60.0, 25.0)), ((2.0, 1.0), (60.0, 25.0)))


def tips(theta, phi, L, disc):
    """Tip of each link (m), shape (n, 2), from the joint angles ``theta`` (n,) and the spring
    angles ``phi`` (n, N) (rad), link lengths ``L`` (n,) (m), discretization ``disc``."""
    n, N = phi.shape
    out, base, frame = [], np.zeros(2), 0.0
    for i in range(n):
        eta = L[i] / N
        alpha = frame + theta[i]
        beta = alpha + np.cumsum(phi[i])          # absolute bar angles
        p = base + eta * np.array([np.sum(np.cos(beta)), np.sum(np.sin(beta))])
        out.append(p)
        base = p
        if disc == "paper" or N == 1:
            frame = beta[-1] if disc == "paper" else 2 * beta[0] - alpha
        else:
            frame = beta[-1] + W * (beta[-1] - beta[-2])
    return np.array(out)


def motion_law(t, T_task):
    """Eq. 17: ``s(t/T_task)``, the 9th-degree polynomial from 0 to 1 (dimensionless)."""
    x = min(max(t / T_task, 0.0), 1.0)
    return 126 * x ** 5 - 420 * x ** 6 + 540 * x ** 7 - 315 * x ** 8 + 70 * x ** 9


def desired(t, L, T_task, elbow=-1):
    """Desired tip points (m), shape (2, 2), of the straight task at ``t`` (s): eq. 17 timing,
    eq. 18 path of the end effector, the elbow point of the rigid arm reaching it."""
    L1, L2 = L
    s = motion_law(t, T_task)
    A = math.sqrt(L1 ** 2 + (L1 + L2) ** 2)
    a = math.atan(L1 / (L1 + L2))
    u = A * s
    end = np.array([L1 + L2 - u * math.cos(a), u * math.sin(a)])
    c2 = (end @ end - L1 ** 2 - L2 ** 2) / (2 * L1 * L2)
    th2 = elbow * math.acos(min(1.0, max(-1.0, c2)))
    th1 = math.atan2(end[1], end[0]) - math.atan2(L2 * math.sin(th2), L1 + L2 * math.cos(th2))
    return np.array([L1 * np.array([math.cos(th1), math.sin(th1)]), end])


def law(theta, dtheta, phi, dphi, t, L, Kc, Cc, T_task, disc, dt=1e-3):
    """``U`` (eq. 13, J), the joint torques (n,) and the lumped moments (n, N) (N m),
    ``-dU/dq - dD/d(dq)`` (eq. 15) at ``t`` (s) for the straight task.

    Derivatives of the kinematics by complex steps (``Im f(q + i h e) / h``, exact to round-off
    for the analytic tip map), so the reference carries no truncation error: ``dU/dq`` directly,
    the tip velocities as the tips' derivative along ``dq``, and ``dD/d(dq)`` by central
    differences of the quadratic ``D`` (exact for any step). The desired velocity by the five-point
    central difference of the desired points in time (step ``dt``: truncation ~ dt^4/30 times the
    fifth time derivative, round-off ~ 1e-16 m / dt: both about 1e-12 m/s at 1e-3 s)."""
    n, N = phi.shape
    q = np.concatenate([theta, phi.ravel()]).astype(float)
    dq = np.concatenate([dtheta, dphi.ravel()]).astype(float)
    cs = 1e-30  # complex step

    def tip_of(q):
        return tips(q[:n], q[n:].reshape(n, N), L, disc)

    x_des = desired(t, L, T_task)
    v_des = (8 * (desired(t + dt, L, T_task) - desired(t - dt, L, T_task))
             - (desired(t + 2 * dt, L, T_task) - desired(t - 2 * dt, L, T_task))) / (12 * dt)

    def U(q):
        e = tip_of(q) - x_des
        return 0.5 * np.sum(Kc * np.sum(e * e, axis=1))

    def D(dq):
        v = np.imag(tip_of(q + 1j * cs * dq)) / cs - v_des
        return 0.5 * float(np.sum(Cc * np.sum(v * v, axis=1)))

    grad = np.zeros(q.size)
    step = 1e-2 * max(1.0, float(np.max(np.abs(dq))))
    for k in range(q.size):
        e = np.zeros(q.size)
        e[k] = 1.0
        grad[k] = -np.imag(U(q + 1j * cs * e)) / cs - (D(dq + step * e) - D(dq - step * e)) / (2 * step)
    return float(np.real(U(q))), grad[:n], grad[n:].reshape(n, N)


def fmu_against_law(fmu, disc, L=(0.5, 0.5), Kc=(4e5, 3e5), Cc=(60.0, 25.0), T_task=2.0, steps=12, h=0.05,
                    seed=3) -> dict:
    """The controller FMU (2 links, 4 bars, straight task) fed random states along the task, each
    step's outputs against :func:`law` and :func:`desired` at the step's end.

    Per-link gains differ so that a gain of one link read for the other shows. Returns
    ``{"desired_error_m"`` (largest |x_des - reference|), ``"potential_error"`` (largest
    |U_c - U| / U), ``"action_error"`` (largest |tau, M - reference| over the largest |tau, M|
    of that step), ``"times_s"``}``."""
    from harness.engine.fmu_instance import FMUInstance

    n, N = 2, 4
    L, Kc, Cc = (np.asarray(x, float) for x in (L, Kc, Cc))
    rng = np.random.default_rng(seed)
    params = {"trajectory": 1, "T_task": T_task, "elbow": -1}
    params.update({f"Kc[{i + 1}]": Kc[i] for i in range(n)})
    params.update({f"Cc[{i + 1}]": Cc[i] for i in range(n)})
    names = [f"theta[{i + 1}]" for i in range(n)] + [f"dtheta[{i + 1}]" for i in range(n)]
    names += [f"phi[{i + 1},{j + 1}]" for i in range(n) for j in range(N)]
    names += [f"dphi[{i + 1},{j + 1}]" for i in range(n) for j in range(N)]
    outs = ["U_c", "tau[1]", "tau[2]"] + [f"M[{i + 1},{j + 1}]" for i in range(n) for j in range(N)]
    outs += ["x_des[1]", "y_des[1]", "x_des[2]", "y_des[2]"]
    worst = {"desired_error_m": 0.0, "potential_error": 0.0, "action_error": 0.0, "times_s": []}
    with FMUInstance(fmu, "ctrl") as c:
        c.initialize(params)
        t = 0.0
        for k in range(steps):  # the law at t + h, from the inputs set before the step
            theta = np.array([0.6, -1.1]) * (k / steps) + rng.normal(scale=0.05, size=n)
            dtheta = rng.normal(scale=0.3, size=n)
            phi, dphi = rng.normal(scale=5e-3, size=(n, N)), rng.normal(scale=0.05, size=(n, N))
            c.set(dict(zip(names, np.concatenate([theta, dtheta, phi.ravel(), dphi.ravel()]))))
            c.do_step(h)
            t += h
            got = dict(zip(outs, c.get(outs)))
            U, tau, M = law(theta, dtheta, phi, dphi, t, L, Kc, Cc, T_task, disc)
            xd = desired(t, L, T_task)
            worst["times_s"].append(t)
            worst["desired_error_m"] = max(worst["desired_error_m"], float(np.max(np.abs(
                np.array([got["x_des[1]"], got["y_des[1]"], got["x_des[2]"], got["y_des[2]"]]) - xd.ravel()))))
            worst["potential_error"] = max(worst["potential_error"], abs(got["U_c"] - U) / max(abs(U), 1e-300))
            scale = max(np.max(np.abs(tau)), np.max(np.abs(M)))
            err = max(np.max(np.abs(np.array([got["tau[1]"], got["tau[2]"]]) - tau)),
                      np.max(np.abs(np.array([got[f"M[{i + 1},{j + 1}]"] for i in range(n) for j in range(N)])
                                    - M.ravel())))
            worst["action_error"] = max(worst["action_error"], float(err / scale))
    return worst
