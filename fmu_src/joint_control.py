"""Joint-space and model-based control laws, the comparators of the energy-based law.

Every law here has the energy-based controller's interface (:meth:`actions` from the measured
joint and spring angles and rates and the time, returning :class:`ControlActions`) and acts
through the joint torques only (``M`` = 0). What each uses:

* :class:`JointPD` -- sensors: joint angles and rates. Model: the link lengths (rigid inverse
  kinematics of the desired path). ``tau = Kp (theta_r - theta) + Kd (dtheta_r - dtheta)``.
* :class:`ComputedTorque` -- sensors: joint angles and rates. Model: the rigid arm
  (:class:`fmu_src.rigid.RigidArmModel`: link masses, hubs, payload, lengths).
  ``tau = M_r(theta) (ddtheta_r + Kd de + Kp e) + n_r(theta, dtheta)``, ``e = theta_r - theta``.
* :class:`CompositeControl` -- sensors: joint and spring angles and rates. Model: the flexible
  arm (:class:`fmu_src.model.ArmModel`, with the springs' stiffness and damping). The
  singular-perturbation composite law of Siciliano and Book (1988):
  ``tau = tau_s + K_1 (z_s - z) - K_2 eps dz/dt``, with ``tau_s`` the computed torque above
  (the slow subsystem is the rigid arm), ``z = b o sin(phi)`` the spring torques,
  ``z_s`` the spring torques on the slow manifold, and ``K_1``, ``K_2`` a fast stabilizer.

The reference ``theta_r`` is the rigid inverse kinematics of the desired tip path
(:class:`fmu_src.trajectory.Trajectory`), optionally filtered by a ZV or ZVD shaper
(:mod:`fmu_src.shaping`). Every law saturates its torques at ``tau_max`` (0: no limit).
"""
from __future__ import annotations

import math

import numpy as np
from scipy.linalg import solve_continuous_are

from . import shaping as _shaping
from .controller import ControlActions
from .model import ArmModel
from .parameters import ArmParameters, ParameterError
from .rigid import RigidArmModel
from .trajectory import Trajectory


def rigid_joint_state(traj: Trajectory, t: float):
    """Joint angles (rad), rates (rad/s) and accelerations (rad/s^2), each (n_links,), of the rigid
    arm whose tips follow ``traj`` at ``t`` (s): its inverse kinematics, analytic."""
    return traj.joint_state(t)


class JointReference:
    """The joint reference of a joint-space law: rigid inverse kinematics of ``traj``, convolved
    with the shaper ``(A, t_k)`` (``None``: unshaped). Before the move it holds the start pose;
    a shaped move ends ``t_k[-1]`` after ``T_task``."""

    def __init__(self, traj: Trajectory, shaper=None):
        self.trajectory = traj
        self.A, self.t_k = (np.ones(1), np.zeros(1)) if shaper is None else (np.asarray(shaper[0], float),
                                                                          np.asarray(shaper[1], float))

    @property
    def end_time(self) -> float:
        """When the reference comes to rest (s)."""
        return float(self.trajectory.T_task + self.t_k[-1])

    def at(self, t: float):
        """``(theta_r, dtheta_r, ddtheta_r)`` at ``t`` (s), each (n_links,)."""
        if self.A.size == 1:
            return rigid_joint_state(self.trajectory, t)
        out = [0.0, 0.0, 0.0]
        for Ak, tk in zip(self.A, self.t_k):
            for j, x in enumerate(rigid_joint_state(self.trajectory, t - tk)):
                out[j] = out[j] + Ak * x
        return tuple(out)


def check_gain(name: str, value, n: int, strict: bool = False) -> np.ndarray:
    """``value`` broadcast to (n,), each finite and >= 0 (> 0 with ``strict``), or ParameterError."""
    a = np.broadcast_to(np.asarray(value, float), (n,)).copy()
    for i, v in enumerate(a):
        if not math.isfinite(v) or v < 0 or (strict and v == 0):
            raise ParameterError(f"{name}[{i + 1}]", float(v), "must be > 0 and finite" if strict else
                                 "must be >= 0 and finite")
    return a


def saturate(tau, tau_max) -> np.ndarray:
    """``tau`` clipped to ``[-tau_max, tau_max]`` joint by joint; ``tau_max[i] = 0`` is no limit."""
    lim = np.where(tau_max > 0.0, tau_max, np.inf)
    return np.clip(tau, -lim, lim)


class JointSpaceLaw:
    """What the joint-space laws share: the shaped reference, the limit, the actions record.

    Parameters
    ----------
    params : ArmParameters
        The controller's nominal model of the arm (lengths for every law; masses, inertias and,
        for the composite law, spring stiffness and damping for the model-based ones).
    trajectory : Trajectory
        Desired tip motions.
    Kp, Kd : array_like, shape (n_links,)
        Joint gains (units per law).
    tau_max : array_like, shape (n_links,)
        Actuator limit (N m); 0 is no limit.
    shaping : {0, 1, 2}
        Reference shaper: none, ZV, ZVD, on the ``shaping_modes`` lowest modes of the closed
        loop linearized at the start pose (:func:`fmu_src.shaping.closed_loop_modes`, with this
        law's joint stiffness and damping there).
    """

    name = "joint-space law"

    def __init__(self, params: ArmParameters, trajectory: Trajectory, Kp, Kd, tau_max=0.0, shaping: int = 0,
                 shaping_modes: int = 1):
        n = params.n_links
        if trajectory.L.shape != (n,) or not np.allclose(trajectory.L, params.L, rtol=1e-12):
            raise ParameterError("L", tuple(trajectory.L), "trajectory and arm link lengths differ")
        self.params = params
        self.trajectory = trajectory
        self.Kp = check_gain("Kp", Kp, n)
        self.Kd = check_gain("Kd", Kd, n)
        self.tau_max = check_gain("tau_max", tau_max, n)
        if shaping not in _shaping.SHAPINGS:
            raise ParameterError("shaping", shaping, "must be 0 (none), 1 (ZV) or 2 (ZVD)")
        if isinstance(shaping_modes, bool) or int(shaping_modes) != shaping_modes or shaping_modes < 1:
            raise ParameterError("shaping_modes", shaping_modes, "must be an integer >= 1")
        self.shaping, self.shaping_modes = int(shaping), int(shaping_modes)
        self.modes = (np.zeros(0), np.zeros(0))
        shaper = None
        if self.shaping != _shaping.NONE:
            Kj, Cj = self.joint_impedance(trajectory.start_joint_angles())
            self.modes = _shaping.closed_loop_modes(ArmModel(params), trajectory.start_joint_angles(), Kj, Cj,
                                                    count=self.shaping_modes)
            if self.modes[0].size < self.shaping_modes:
                raise ParameterError("shaping_modes", self.shaping_modes,
                                     f"the closed loop has only {self.modes[0].size} vibration modes to shape")
            shaper = _shaping.mode_shaper(self.shaping, *self.modes)
        self.reference = JointReference(trajectory, shaper)
        # no virtual springs: what the energy-based law's interface outputs report for this law
        self.Kc = self.Cc = np.zeros(n)

    def joint_impedance(self, theta):
        """The servo's joint stiffness (N m/rad) and damping (N m s/rad) matrices at ``theta``."""
        return np.diag(self.Kp), np.diag(self.Kd)

    def torque(self, theta, dtheta, phi, dphi, ref) -> np.ndarray:  # pragma: no cover - overridden
        raise NotImplementedError

    def actions(self, theta, dtheta, phi, dphi, t, desired=None) -> ControlActions:
        """The law at time ``t`` (s) from the measured angles and rates (shapes as
        :meth:`fmu_src.controller.EnergyController.actions`); ``desired`` the trajectory's
        ``(x_des, v_des)`` at ``t`` if the caller has them (the outputs report the task's desired
        tips, not the shaped reference)."""
        n, N = self.params.n_links, self.params.n_segments
        theta = np.asarray(theta, float).reshape(n)
        dtheta = np.asarray(dtheta, float).reshape(n)
        x_des, v_des = self.trajectory.desired(t) if desired is None else desired
        ref = self.reference.at(t)
        tau = saturate(self.torque(theta, dtheta, np.asarray(phi, float).reshape(n, N),
                                   np.asarray(dphi, float).reshape(n, N), ref), self.tau_max)
        self.last_reference = ref
        U_c, P_ref, P_cdamp = self.ledger(theta, dtheta, ref, tau)
        return ControlActions(tau=tau, M=np.zeros((n, N)), force=np.zeros((n, 2)), x_des=x_des, v_des=v_des,
                              U_c=U_c, P_plant=float(tau @ dtheta), P_ref=P_ref, P_cdamp=P_cdamp)

    def ledger(self, theta, dtheta, ref, tau):
        """``(U_c J, P_ref W, P_cdamp W)`` of the law's storage, so that ``dU_c/dt + P_cdamp = P_ref -
        P_plant``; a law without a storage function reports zeros (and no passivity verdict)."""
        return 0.0, 0.0, 0.0

    #: Whether :meth:`ledger` is a storage function (the passivity observer then applies).
    has_storage = False


class JointPD(JointSpaceLaw):
    """Collocated PD on the joint angles: ``tau = Kp e + Kd de`` (``Kp`` N m/rad, ``Kd`` N m s/rad)."""

    name = "JointPD"
    has_storage = True

    def torque(self, theta, dtheta, phi, dphi, ref):
        return self.Kp * (ref[0] - theta) + self.Kd * (ref[1] - dtheta)

    def ledger(self, theta, dtheta, ref, tau):
        """Virtual joint springs ``U_c = 1/2 sum Kp e^2``, the reference's power ``tau . dtheta_r`` and the
        dissipated rest ``(tau - Kp e) . de`` (``Kd de^2`` below the actuator limit)."""
        e, de = ref[0] - theta, ref[1] - dtheta
        return 0.5 * float(self.Kp @ (e * e)), float(tau @ ref[1]), float((tau - self.Kp * e) @ de)


class ComputedTorque(JointSpaceLaw):
    """Rigid-body computed torque: ``tau = M_r (ddtheta_r + Kd de + Kp e) + n_r`` (``Kp`` 1/s^2,
    ``Kd`` 1/s): on the rigid nominal arm the error obeys ``dde + Kd de + Kp e = 0``."""

    name = "ComputedTorque"

    def __init__(self, params, trajectory, Kp, Kd, tau_max=0.0, shaping=0, shaping_modes=1):
        self.rigid = RigidArmModel(params)
        super().__init__(params, trajectory, Kp, Kd, tau_max, shaping, shaping_modes)

    def joint_impedance(self, theta):
        Mr = self.rigid.mass_matrix(theta)
        return Mr @ np.diag(self.Kp), Mr @ np.diag(self.Kd)

    def slow_torque(self, theta, dtheta, ref):
        """The computed torque on the rigid nominal model (N m), before saturation."""
        a = ref[2] + self.Kd * (ref[1] - dtheta) + self.Kp * (ref[0] - theta)
        return self.rigid.inverse_dynamics(theta, dtheta, a)

    def torque(self, theta, dtheta, phi, dphi, ref):
        return self.slow_torque(theta, dtheta, ref)


class CompositeControl(ComputedTorque):
    """Singular-perturbation composite control (Siciliano and Book): computed torque on the rigid
    model (slow) plus a stabilizer of the spring torques (fast).

    ``tau = tau_s + fast_gain (K_1 (z_s - z) - K_2 eps dz/dt)`` with, from the nominal flexible
    model in joint and spring coordinates ``x = [theta, phi]`` (mass matrix ``Mt``, velocity and
    gravity terms ``nt``):

    * ``z = b o sin(phi)``, ``dz/dt = b o cos(phi) o dphi`` (N m, N m/s): the spring torques;
    * ``z_s = -Mt_phi,theta Mt_theta,theta^-1 (tau_s - nt_theta) - nt_phi``: the spring torques
      that carry the links when the arm moves as the slow (rigid) subsystem under ``tau_s``
      (``d^2 phi/dt^2 = 0`` in the equations of motion);
    * ``eps = 1/sqrt(k_m)``, ``k_m`` the smallest spring stiffness (N m/rad): Siciliano and Book's
      perturbation parameter;
    * ``K_1 = K_phi B^-1``, ``K_2 = K_dphi B^-1 / eps`` from the LQR gain ``[K_phi, K_dphi]`` of the
      fast subsystem ``d^2 phi/dt^2 = -H_22 (B phi + C dphi) + H_21 tau_f`` (``H = Mt^-1``,
      ``B = diag b``, ``C`` the spring damping), linearized at the start pose at rest, with
      the state weight its vibration energy ``diag(B, Mt_phi,phi)`` and input weight ``eps^2``.

    ``fast_gain = 0`` leaves the computed torque.
    """

    name = "CompositeControl"

    def __init__(self, params, trajectory, Kp, Kd, fast_gain=1.0, tau_max=0.0, shaping=0, shaping_modes=1):
        if not (math.isfinite(fast_gain) and fast_gain >= 0):
            raise ParameterError("fast_gain", fast_gain, "must be >= 0 and finite")
        self.fast_gain = float(fast_gain)
        self.flex = ArmModel(params)
        n, N = params.n_links, params.n_segments
        # [theta, phi] -> q = [theta, Phi], Phi_ij = sum_{k<=j} phi_ik
        P = np.zeros((self.flex.n_q, self.flex.n_q))
        P[:n, :n] = np.eye(n)
        for i in range(n):
            P[n + i * N:n + (i + 1) * N, n + i * N:n + (i + 1) * N] = np.tril(np.ones((N, N)))
        self._P = P
        self.b = params.spring_stiffness().ravel()
        self.c_spring = params.spring_damping().ravel()
        self.eps = 1.0 / math.sqrt(float(self.b.min()))
        super().__init__(params, trajectory, Kp, Kd, tau_max, shaping, shaping_modes)
        self.K1, self.K2 = self._fast_gains(trajectory.start_joint_angles())

    def _split_mass(self, q):
        n = self.params.n_links
        Mt = self._P.T @ self.flex.mass_matrix(q) @ self._P
        return Mt, n

    def _fast_gains(self, theta0):
        """``K_1``, ``K_2`` (each (n_links, n_springs)) of the LQR fast stabilizer at ``theta0``."""
        n, N = self.params.n_links, self.params.n_segments
        q0 = self.flex.coordinates_from(theta0, np.zeros((n, N)))
        Mt, _ = self._split_mass(q0)
        H = np.linalg.inv(Mt)
        H21, H22 = H[n:, :n], H[n:, n:]
        B, C = np.diag(self.b), np.diag(self.c_spring)
        m = n * N
        A = np.block([[np.zeros((m, m)), np.eye(m)], [-H22 @ B, -H22 @ C]])
        Bu = np.vstack([np.zeros((m, n)), H21])
        Q = np.block([[B, np.zeros((m, m))], [np.zeros((m, m)), Mt[n:, n:]]])
        R = self.eps ** 2 * np.eye(n)
        X = solve_continuous_are(A, Bu, Q, R)
        K = np.linalg.solve(R, Bu.T @ X)
        return K[:, :m] / self.b, K[:, m:] / self.b / self.eps

    def slow_manifold(self, theta, dtheta, phi, dphi, tau_s):
        """``z_s`` (N m), shape (n_springs,): the spring torques of the slow motion under ``tau_s``."""
        n = self.params.n_links
        m = self.flex
        q = m.coordinates_from(theta, phi)
        dq = m.coordinates_from(dtheta, dphi)
        # only the joint columns of the mass matrix are needed: O(n_q^2), not the whole product
        # (P's joint columns are the identity on theta)
        cols = self._P.T @ (m.T.T @ (m.mass_matrix_z(m.T @ q) @ m.T[:, :n]))
        nt = self._P.T @ (m.velocity_terms(q, dq) - m.gravity_forces(q))
        acc = np.linalg.solve(cols[:n], tau_s - nt[:n])
        return -cols[n:] @ acc - nt[n:]

    def torque(self, theta, dtheta, phi, dphi, ref):
        tau_s = self.slow_torque(theta, dtheta, ref)
        if self.fast_gain == 0.0:
            return tau_s
        ph, dph = phi.ravel(), dphi.ravel()
        z = self.b * np.sin(ph)
        dz = self.b * np.cos(ph) * dph
        z_s = self.slow_manifold(theta, dtheta, phi, dphi, tau_s)
        return tau_s + self.fast_gain * (self.K1 @ (z_s - z) - self.eps * (self.K2 @ dz))


#: The laws by model name.
LAWS = {"JointPD": JointPD, "ComputedTorque": ComputedTorque, "CompositeControl": CompositeControl}
