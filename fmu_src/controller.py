"""The energy-based control law (paper eqs. 13-16).

A virtual spring (stiffness ``Kc[i]``, eq. 13) and damper (``Cc[i]``, eq. 15)
join the tip of each link ``i`` to its desired point ``x_des_i(t)``. With
``e_i = p_i(q) - x_des_i`` and ``v_i = dp_i/dt - dx_des_i/dt`` the force on
tip ``i`` is ``f_i = -Kc[i] e_i - Cc[i] v_i``, and the generalized actions are
``Q = -dU/dq - dD/d(dq) = sum_i J_i(q)^T f_i`` with the exact tip Jacobians.
They are fed back as joint torques ``tau_i = Q_theta_i`` and as lumped moments
on every spring, ``M`` such that ``M . dphi = Q_Phi . dPhi``; since
``Phi_ij = sum_{k<=j} phi_ik``, ``M_ij = sum_{k>=j} Q_Phi_ik``.

Energy bookkeeping of the virtual elements (what the checks need)::

    dU/dt + P_cdamp = P_ref - P_plant
    P_plant = sum f_i . dp_i       power delivered to the arm
    P_ref   = sum f_i . dx_des_i   power the moving reference injects
    P_cdamp = sum Cc[i] |v_i|^2    power dissipated by the control damper

With a frozen reference ``P_ref = 0`` and the control action is passive with
storage ``U``: the arm never receives more than ``U(0) - U(t)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kernels as _kernels
from .model import ArmModel
from .parameters import ParameterError
from .trajectory import Trajectory


@dataclass
class ControlActions:
    """One evaluation of the control law.

    ``tau`` (n_links,) N m; ``M`` (n_links, n_segments) N m; ``force``
    (n_links, 2) N on each tip; ``x_des``, ``v_des`` (n_links, 2) m, m/s;
    ``U_c`` J; ``P_plant``, ``P_ref``, ``P_cdamp`` W.
    """

    tau: np.ndarray
    M: np.ndarray
    force: np.ndarray
    x_des: np.ndarray
    v_des: np.ndarray
    U_c: float
    P_plant: float
    P_ref: float
    P_cdamp: float


class EnergyController:
    """Virtual spring-damper control of every link tip.

    Parameters
    ----------
    model : ArmModel
        Kinematics of the controlled arm (only lengths and topology are used).
    Kc, Cc : array_like, shape (n_links,)
        Virtual stiffness (N/m, > 0) and damping (N s/m, >= 0) per link tip.
    trajectory : Trajectory
        Desired tip motions.
    compiled : bool, optional
        Evaluate :meth:`actions` with the numba kernel
        :func:`fmu_src.kernels.control_forces` (default: whenever it is available) or
        with numpy (``False``); both give the same result to round-off.
    """

    def __init__(self, model: ArmModel, Kc, Cc, trajectory: Trajectory, compiled: bool | None = None):
        n = model.n_links
        self.model = model
        self.Kc = self._check("Kc", Kc, n, strict=True)
        self.Cc = self._check("Cc", Cc, n, strict=False)
        if trajectory.L.shape != (n,) or not np.allclose(trajectory.L, model.params.L, rtol=1e-12):
            raise ParameterError("L", tuple(trajectory.L), "trajectory and arm link lengths differ")
        self.trajectory = trajectory
        self.compiled = _kernels.AVAILABLE if compiled is None else bool(compiled)
        if self.compiled and not _kernels.AVAILABLE:
            raise ValueError("invalid parameter compiled = True: numba is not available")
        self._md = _kernels.model_data(model, model.params) if self.compiled else None

    @staticmethod
    def _check(name, value, n, strict):
        a = np.broadcast_to(np.asarray(value, float), (n,)).copy()
        for i, v in enumerate(a):
            if not np.isfinite(v) or v < 0 or (strict and v == 0):
                rule = "> 0" if strict else ">= 0"
                raise ParameterError(f"{name}[{i + 1}]", float(v), f"must be {rule} and finite")
        return a

    # ------------------------------------------------------------- energies
    def potential(self, q, t) -> float:
        """Virtual potential ``U`` of eq. 13 (J) at coordinates ``q`` (n_q,) and time ``t`` (s)."""
        x_des, _ = self.trajectory.desired(t)
        e = self.model.tip_positions(q) - x_des
        return 0.5 * float(self.Kc @ np.sum(e * e, axis=1))

    def dissipation(self, q, dq, t) -> float:
        """Rayleigh function ``D`` of eq. 15 (W)."""
        _, v_des = self.trajectory.desired(t)
        v = self.model.tip_velocities(q, dq) - v_des
        return 0.5 * float(self.Cc @ np.sum(v * v, axis=1))

    # --------------------------------------------------------------- actions
    def generalized_forces(self, q, dq, t, desired=None):
        """``-dU/dq - dD/d(dq)`` (N m), shape (n_q,), and the :class:`ControlActions`.

        ``desired``: the trajectory's ``(x_des, v_des)`` at ``t`` if the caller has them."""
        m = self.model
        n, N = m.n_links, m.n_segments
        x_des, v_des = self.trajectory.desired(t) if desired is None else desired
        p, dp = m.tip_states(q, dq)
        e, v = p - x_des, dp - v_des
        f = -self.Kc[:, None] * e - self.Cc[:, None] * v
        Q = m.tip_force_generalized(q, f)
        Q_Phi = Q[n:].reshape(n, N)
        M = np.cumsum(Q_Phi[:, ::-1], axis=1)[:, ::-1]
        acts = ControlActions(
            tau=Q[:n].copy(), M=M, force=f, x_des=x_des, v_des=v_des,
            U_c=0.5 * float(self.Kc @ np.sum(e * e, axis=1)),
            P_plant=float(np.sum(f * dp)), P_ref=float(np.sum(f * v_des)),
            P_cdamp=float(self.Cc @ np.sum(v * v, axis=1)))
        return Q, acts

    def actions(self, theta, dtheta, phi, dphi, t, desired=None) -> ControlActions:
        """The control law from the measured joint and spring angles and rates.

        Shapes: ``theta``, ``dtheta`` (n_links,) rad, rad/s; ``phi``, ``dphi``
        (n_links, n_segments) rad, rad/s; ``t`` s. ``desired``: the trajectory's
        ``(x_des, v_des)`` at ``t`` (each (n_links, 2)) if the caller has them.
        """
        m = self.model
        if self._md is None:
            q = m.coordinates_from(theta, phi)
            dq = m.coordinates_from(dtheta, dphi)
            return self.generalized_forces(q, dq, t, desired)[1]
        # the same law in one compiled pass (the controller FMU evaluates it every step)
        n, N = m.n_links, m.n_segments
        x_des, v_des = self.trajectory.desired(t) if desired is None else desired
        Q, M, f = np.empty(m.n_q), np.empty(n * N), np.empty((n, 2))
        U_c, P_plant, P_ref, P_cdamp = _kernels.control_forces(
            self._md, _flat(theta), _flat(dtheta), _flat(phi), _flat(dphi), x_des, v_des,
            self.Kc, self.Cc, Q, M, f)
        return ControlActions(tau=Q[:n].copy(), M=M.reshape(n, N), force=f, x_des=x_des, v_des=v_des,
                              U_c=U_c, P_plant=P_plant, P_ref=P_ref, P_cdamp=P_cdamp)


def _flat(a) -> np.ndarray:
    """``a`` as a contiguous float64 vector (a view when it already is one)."""
    return np.ascontiguousarray(a, dtype=float).reshape(-1)
