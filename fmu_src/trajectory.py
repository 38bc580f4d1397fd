"""Desired trajectories of the link tips (paper Section 3.1, eqs. 17-19).

The end effector follows a geometric path ``p(u)`` with the motion law
``u(t)`` of eq. 17 (a 9th-degree polynomial whose velocity, acceleration, jerk
and jerk derivative vanish at both ends). The desired points of the
intermediate joints come from the rigid-link inverse kinematics (the paper:
"assuming a rigid motion for the corresponding links"), so the paths need a
two-link arm; holding a pose works for any number of links.

Kinds (the controller FMU's Integer parameter ``trajectory``):

* ``0`` hold: every tip held where the rigid arm with joint angles
  ``theta_hold`` puts it;
* ``1`` straight line, eq. 18: from the stretched arm on X0 to ``(0, L1)``;
* ``2`` closed loop, eq. 19: from ``(0, L1/5)`` around and back.

Everything is analytic: positions and velocities are exact, no finite
differences. The closed path is evaluated in a form without the catastrophic
cancellation of eq. 19 near its start (``shared/docs/fmi-notes.md``):
``1 + sin u = 2 sin^2 w`` with ``w = (u - 3 pi/2)/2``, so
``sqrt(3 + 2 sin u - sin^2 u) = sqrt(2 (3 - sin u)) sin w`` (``sin w >= 0`` on
the path). The inverse kinematics near the stretched start of the straight
path uses the exactly computed reach deficit ``(L1 + L2)^2 - |p|^2``.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from .parameters import ParameterError

HOLD, STRAIGHT, LOOP = 0, 1, 2
TRAJECTORIES = {HOLD: "hold", STRAIGHT: "straight", LOOP: "loop"}

# Motion law (eq. 17): s(x) = sum c_k x^k, x = t/T_s in [0, 1].
_S = np.polynomial.Polynomial([0, 0, 0, 0, 0, 126, -420, 540, -315, 70])
_DS = _S.deriv()


def _motion_law_scalar(t: float, T_task: float, u0: float, amplitude: float):
    # Horner in floats: the controller evaluates this at every step.
    if t <= 0.0:
        return u0, 0.0
    if t >= T_task:
        return u0 + amplitude, 0.0
    x = t / T_task
    x4 = x * x * x * x
    s = x4 * x * (126.0 + x * (-420.0 + x * (540.0 + x * (-315.0 + x * 70.0))))
    ds = x4 * (630.0 + x * (-2520.0 + x * (3780.0 + x * (-2520.0 + x * 630.0))))
    return u0 + amplitude * s, amplitude * ds / T_task


def motion_law_acceleration(t: float, T_task: float, amplitude: float = 1.0) -> float:
    """``d^2u/dt^2`` of eq. 17 (per s^2), zero outside ``(0, T_task)``."""
    if t <= 0.0 or t >= T_task:
        return 0.0
    x = t / T_task
    d2s = x ** 3 * (2520.0 + x * (-12600.0 + x * (22680.0 + x * (-17640.0 + x * 5040.0))))
    return amplitude * d2s / T_task ** 2


def motion_law(t, T_task: float, u0: float = 0.0, amplitude: float = 1.0):
    """Path parameter of eq. 17 and its rate.

    Parameters
    ----------
    t : float or ndarray
        Time (s). Before 0 the law holds ``u0``, after ``T_task`` it holds ``u0 + amplitude``.
    T_task : float
        Task time ``T_s`` (s), > 0.
    u0, amplitude : float
        Start value and amplitude ``A_des`` of ``u`` (units of the path parameter).

    Returns
    -------
    u, du : float or ndarray
        ``u(t)`` and ``du/dt`` (per second).
    """
    if np.ndim(t) == 0:
        return _motion_law_scalar(float(t), T_task, u0, amplitude)
    x = np.clip(np.asarray(t, float) / T_task, 0.0, 1.0)
    inside = (np.asarray(t, float) > 0.0) & (np.asarray(t, float) < T_task)
    u = u0 + amplitude * _S(x)
    du = np.where(inside, amplitude * _DS(x) / T_task, 0.0)
    return u, du


def straight_path(u, L1: float, L2: float):
    """Eq. 18: point ``(x, y)`` (m), its derivative ``d/du`` and the reach deficit.

    Returns ``p`` (2,), ``dp_du`` (2,), ``deficit = (L1 + L2)^2 - |p|^2`` (m^2),
    the last computed without cancellation at the stretched start.
    """
    alpha = math.atan2(L1, L1 + L2)
    ca, sa = math.cos(alpha), math.sin(alpha)
    p = np.array([L1 + L2 - u * ca, u * sa])
    dp = np.array([-ca, sa])
    deficit = 2.0 * (L1 + L2) * u * ca - u * u
    return p, dp, deficit


def straight_path_curvature(u, L1: float, L2: float) -> np.ndarray:
    """``d^2p/du^2`` of eq. 18: zero (a straight line)."""
    return np.zeros(2)


def straight_amplitude(L1: float, L2: float) -> float:
    """``A_des = sqrt(L1^2 + (L1 + L2)^2)`` (m): the length of the straight path."""
    return float(np.hypot(L1, L1 + L2))


def loop_path(u, L1: float, L2: float):
    """Eq. 19 in a cancellation-free form: ``p`` (2,), ``dp_du`` (2,), reach deficit (m^2)."""
    w = 0.5 * (u - 1.5 * math.pi)
    su, cu = math.sin(u), math.cos(u)
    sw, cw = math.sin(w), math.cos(w)
    root = math.sqrt(2.0 * (3.0 - su))  # > 0 for every u
    x, y = (cu + root * sw) / 8.0, 0.5 * sw * sw + L1 / 5.0
    p = np.array([x, y])
    dp = np.array([(-su - cu / root * sw + 0.5 * root * cw) / 8.0, 0.25 * cu])
    deficit = (L1 + L2) ** 2 - (x * x + y * y)
    return p, dp, deficit


def loop_path_curvature(u, L1: float, L2: float) -> np.ndarray:
    """``d^2p/du^2`` of eq. 19 in the same cancellation-free form (m)."""
    w = 0.5 * (u - 1.5 * math.pi)
    su, cu = math.sin(u), math.cos(u)
    sw, cw = math.sin(w), math.cos(w)
    root = math.sqrt(2.0 * (3.0 - su))
    d2x = (-cu + su * sw / root - cu * cw / root - cu * cu * sw / root ** 3 - 0.25 * root * sw) / 8.0
    return np.array([d2x, -0.25 * su])


def two_link_ik(p, dp, L1: float, L2: float, elbow: int = 1, deficit=None):
    """Rigid two-link inverse kinematics with velocities.

    Parameters
    ----------
    p, dp : ndarray, shape (2,)
        Desired end-effector position (m) and velocity (m/s).
    L1, L2 : float
        Link lengths (m).
    elbow : {1, -1}
        Branch: ``+1`` gives ``theta_2 >= 0`` (elbow turned clockwise of the
        line to the tip, counter-clockwise relative joint angle), ``-1`` the mirror.
    deficit : float, optional
        ``(L1 + L2)^2 - |p|^2`` (m^2), if the caller knows it more accurately.

    Returns
    -------
    theta : ndarray (2,)
        Rigid joint angles (rad).
    dtheta : ndarray (2,)
        Their rates (rad/s); zero at a stretched or folded pose with zero velocity.

    Raises
    ------
    ValueError
        The point is out of reach, or the velocity is impossible at a singular pose.
    """
    px, py = float(p[0]), float(p[1])
    vx, vy = float(dp[0]), float(dp[1])
    if deficit is None:
        deficit = (L1 + L2) ** 2 - (px * px + py * py)
    # Scalar math throughout: the controller calls this at every step.
    one_minus_c = deficit / (2.0 * L1 * L2)
    one_plus_c = 2.0 - one_minus_c
    tol = 1e-12
    if one_minus_c < -tol or one_plus_c < -tol:
        raise ValueError(f"point ({px:.6g}, {py:.6g}) m is out of reach of links {L1:g} m, {L2:g} m")
    s2 = elbow * math.sqrt(max(one_minus_c, 0.0) * max(one_plus_c, 0.0))
    c2 = 1.0 - one_minus_c
    q2 = math.atan2(s2, c2)
    q1 = math.atan2(py, px) - math.atan2(L2 * s2, L1 + L2 * c2)
    c1, s1 = math.cos(q1), math.sin(q1)
    c12, s12 = math.cos(q1 + q2), math.sin(q1 + q2)
    det = L1 * L2 * s2
    if det == 0.0:
        if vx != 0.0 or vy != 0.0:
            raise ValueError("desired velocity is not reachable at a singular (stretched or folded) pose")
        dq = np.zeros(2)
    else:
        dq = np.array([L2 * (c12 * vx + s12 * vy),
                       -(L1 * c1 + L2 * c12) * vx - (L1 * s1 + L2 * s12) * vy]) / det
    return np.array([q1, q2]), dq


def rigid_joint_points(theta, L):
    """Tip of each link of a rigid arm with joint angles ``theta`` (rad), shape (n, 2) (m)."""
    a = np.cumsum(np.asarray(theta, float))
    steps = np.asarray(L, float)[:, None] * np.column_stack([np.cos(a), np.sin(a)])
    return np.cumsum(steps, axis=0)


@functools.lru_cache(maxsize=64)
def _path_in_reach(kind: int, L1: float, L2: float, u0: float, amplitude: float) -> bool:
    """Whether the path stays inside the reachable annulus of the two links (checked at 721
    points). Cached: a controller FMU builds its trajectory at instantiation and again at
    every initialization, and the check is the costliest part of it."""
    path = straight_path if kind == STRAIGHT else loop_path
    for u in np.linspace(u0, u0 + amplitude, 721):
        p, _, d = path(u, L1, L2)
        if d < -1e-12 or (L1 - L2) ** 2 > p @ p + 1e-12:
            return False
    return True


@dataclass
class Trajectory:
    """Desired positions and velocities of every link tip.

    Parameters
    ----------
    kind : int
        ``0`` hold, ``1`` straight (eq. 18), ``2`` closed loop (eq. 19).
    L : ndarray, shape (n_links,)
        Link lengths (m).
    T_task : float
        Task time ``T_s`` of eq. 17 (s).
    elbow : {1, -1}
        Inverse-kinematics branch of the paths (see :func:`two_link_ik`).
    theta_hold : ndarray, shape (n_links,)
        Rigid joint angles (rad) of the pose held by kind 0.
    """

    kind: int
    L: np.ndarray
    T_task: float = 2.0
    elbow: int = 1
    theta_hold: np.ndarray = field(default=None)

    def __post_init__(self):
        self.L = np.atleast_1d(np.asarray(self.L, float))
        n = self.L.size
        if self.kind not in TRAJECTORIES:
            raise ParameterError("trajectory", self.kind, "must be 0 (hold), 1 (straight) or 2 (loop)")
        if self.kind != HOLD and n != 2:
            raise ParameterError("trajectory", self.kind,
                                 f"the paths of eqs. 18-19 need 2 links, not {n}; use 0 (hold)")
        if not (np.isfinite(self.T_task) and self.T_task > 0):
            raise ParameterError("T_task", self.T_task, "must be > 0 and finite")
        if self.elbow not in (1, -1):
            raise ParameterError("elbow", self.elbow, "must be 1 or -1")
        th = np.zeros(n) if self.theta_hold is None else np.asarray(self.theta_hold, float)
        if th.shape != (n,) or not np.all(np.isfinite(th)):
            raise ParameterError("theta_hold", self.theta_hold, f"must be {n} finite angles")
        self.theta_hold = th
        self._hold_points = rigid_joint_points(th, self.L)
        self._L1, self._L2 = float(self.L[0]), float(self.L[-1])
        if self.kind == STRAIGHT:
            self.u0, self.amplitude = 0.0, straight_amplitude(*self.L)
        elif self.kind == LOOP:
            self.u0, self.amplitude = 1.5 * np.pi, 2.0 * np.pi
        if self.kind != HOLD and not _path_in_reach(self.kind, self._L1, self._L2, self.u0, self.amplitude):
            raise ParameterError("L", tuple(float(x) for x in self.L),
                                 f"the {TRAJECTORIES[self.kind]} path leaves the reach of the links")

    def end_effector(self, t):
        """Desired end-effector point (m) and velocity (m/s) at ``t`` (s), plus the reach deficit."""
        u, du = motion_law(t, self.T_task, self.u0, self.amplitude)
        path = straight_path if self.kind == STRAIGHT else loop_path
        p, dp_du, deficit = path(u, self._L1, self._L2)
        return p, dp_du * du, deficit

    def desired_acceleration(self, t):
        """Desired tip accelerations (m/s^2), shape (n_links, 2), analytic.

        End effector: ``p'' = dp/du u'' + d^2p/du^2 u'^2``; intermediate joint
        from the rigid inverse kinematics, ``ddtheta = J^-1 (p'' - dJ/dt dtheta)``.
        """
        return self.desired_state(t)[2]

    def desired_state(self, t):
        """Desired positions (m), velocities (m/s) and accelerations (m/s^2) of every link
        tip at ``t`` (s), each shape (n_links, 2): :meth:`desired` and
        :meth:`desired_acceleration` in one pass (the controller FMU needs all three at
        every step)."""
        if self.kind == HOLD:
            return self._hold_points.copy(), np.zeros_like(self._hold_points), np.zeros_like(self._hold_points)
        p, v, acc, q, dq, ddq = self._path_and_joints(t)
        L1 = self._L1
        c1, s1 = math.cos(q[0]), math.sin(q[0])
        w1 = dq[0]
        x, vd = self._tips(p, v, q, dq)
        a = np.array([[-L1 * s1 * ddq[0] - L1 * c1 * w1 ** 2, L1 * c1 * ddq[0] - L1 * s1 * w1 ** 2], acc])
        return x, vd, a

    def joint_state(self, t):
        """Joint angles (rad), rates (rad/s) and accelerations (rad/s^2), each (n_links,), of the
        rigid arm whose tips follow the path at ``t`` (s): its inverse kinematics, analytic."""
        if self.kind == HOLD:
            n = self.L.size
            return self.theta_hold.copy(), np.zeros(n), np.zeros(n)
        return self._path_and_joints(t)[3:]

    def _path_and_joints(self, t):
        """End-effector position, velocity, acceleration on the path at ``t``, and the rigid
        inverse kinematics' joint angles, rates and accelerations (``ddtheta = J^-1 (p'' - dJ/dt
        dtheta)``)."""
        u, du = motion_law(t, self.T_task, self.u0, self.amplitude)
        ddu = motion_law_acceleration(t, self.T_task, self.amplitude)
        path, curv = (straight_path, straight_path_curvature) if self.kind == STRAIGHT else (loop_path, loop_path_curvature)
        L1, L2 = self._L1, self._L2
        p, dp_du, deficit = path(u, L1, L2)
        v = dp_du * du
        acc = dp_du * ddu + curv(u, L1, L2) * du * du
        q, dq = two_link_ik(p, v, L1, L2, elbow=self.elbow, deficit=deficit)
        c1, s1 = math.cos(q[0]), math.sin(q[0])
        c12, s12 = math.cos(q[0] + q[1]), math.sin(q[0] + q[1])
        w1, w12 = dq[0], dq[0] + dq[1]
        Jdq = np.array([-L1 * c1 * w1 ** 2 - L2 * c12 * w12 ** 2, -L1 * s1 * w1 ** 2 - L2 * s12 * w12 ** 2])
        _, ddq = two_link_ik(p, acc - Jdq, L1, L2, elbow=self.elbow, deficit=deficit)
        return p, v, acc, q, dq, ddq

    def desired(self, t):
        """Desired tip of every link at time ``t`` (s).

        Returns
        -------
        x_des : ndarray, shape (n_links, 2)
            Positions (m), global frame.
        v_des : ndarray, shape (n_links, 2)
            Velocities (m/s).
        """
        if self.kind == HOLD:
            return self._hold_points.copy(), np.zeros_like(self._hold_points)
        p, v, deficit = self.end_effector(t)
        q, dq = two_link_ik(p, v, self._L1, self._L2, elbow=self.elbow, deficit=deficit)
        return self._tips(p, v, q, dq)

    def _tips(self, p, v, q, dq):
        """Elbow and end-effector positions and velocities, each (2, 2), from the end effector
        ``p``, ``v`` and the rigid joint angles ``q`` and rates ``dq`` that reach it."""
        L1 = self._L1
        c1, s1 = math.cos(q[0]), math.sin(q[0])
        x = np.array([[L1 * c1, L1 * s1], [p[0], p[1]]])
        vd = np.array([[-L1 * s1 * dq[0], L1 * c1 * dq[0]], [v[0], v[1]]])
        return x, vd

    def start_joint_angles(self):
        """Rigid joint angles (rad), shape (n_links,), that put the arm on the first point."""
        if self.kind == HOLD:
            return self.theta_hold.copy()
        p, v, deficit = self.end_effector(0.0)
        return two_link_ik(p, v, *self.L, elbow=self.elbow, deficit=deficit)[0]
