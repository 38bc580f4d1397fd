"""Kinematics, energies and exact nonlinear equations of motion of the bar-chain arm.

Coordinates (the contract's reading of the paper's Section 2)
-------------------------------------------------------------
Generalized coordinates ``q``, shape ``(n_q,) = (n_links + n_links*n_segments,)``::

    q = [theta_1 .. theta_n,  Phi_11 .. Phi_1N,  ...,  Phi_n1 .. Phi_nN]

``theta_i`` is the joint angle (rotor ``i`` relative to the stator, which is rigid
with the tip frame of link ``i-1``, or to X0 for ``i = 1``); ``Phi_ij`` is the
angle of bar ``j`` of link ``i`` relative to link frame ``i`` (the rotor frame).

Absolute angles ``z = T q`` (``T`` constant and invertible)::

    z = [alpha_1 .. alpha_n,  beta_11 .. beta_nN]
    alpha_1 = theta_1,   beta_ij = alpha_i + Phi_ij,   alpha_{i+1} = psi_i + theta_{i+1}

``alpha_i`` is the rotor (link-frame) angle, paper eq. 6; ``beta_ij`` the
absolute angle of bar ``j``; ``psi_i`` the angle of the tip frame of link ``i``
(stator of joint ``i+1``, or the payload for ``i = n``):

* ``paper``: ``psi_i = beta_iN``, the tip frame is rigid with the last bar
  (paper eq. 4 and ``alpha_p = alpha_n + Phi_nN``).
* ``second-order``: a bar angle is the beam slope at the bar's *middle*, half a
  bar short of the tip. A rigid body at the tip (payload inertia, the next
  joint's stator and its reaction torque) must turn with the slope *at* the tip:
  ``psi_i = beta_iN + w (beta_iN - beta_i,N-1)`` (``N >= 2``), or from the clamp
  slope ``alpha_i`` and bar 1 for ``N = 1``: ``psi_i = 2 beta_i1 - alpha_i``.
  With the root spring ``2 EI/eta`` (see :meth:`ArmParameters.spring_stiffness`)
  the chain's compliance is the trapezoidal rule of the beam's, except for the
  last half bar, which ``w`` stands for. Under a tip *force* the moment vanishes
  at the tip and any ``w`` is second order. Under a tip *moment* ``tau`` the
  last spring carries ``(1 + w) tau`` (the tip frame's torque acts on the last
  two bars with weights ``1 + w`` and ``-w``), and the tip frame turns by
  ``tau eta / EI (N - 1/2 + 2 w + w^2)``, which is the beam's ``tau L / EI``
  exactly when ``w^2 + 2 w = 1/2``: ``w = sqrt(3/2) - 1`` (:data:`TIP_EXTRAPOLATION`).
  (Linear slope extrapolation, ``w = 1/2``, is only first order once the tip
  carries rotary inertia or the next link: measured order 1.0 for the second
  and third frequencies with the paper's payload inertia.)

In these angles the point masses form an N-pendulum: with ``P_0`` the fixed
first joint and ``P_k = sum_{m<k} l_m (cos beta_m, sin beta_m)``, the kinetic
energy is ``1/2 sum_k mu_k |dP_k|^2 + 1/2 sum_i J_hub_i dalpha_i^2
+ 1/2 J_payload dpsi_n^2``, so the mass matrix in ``z`` is
``M_z = G * cos(beta_m - beta_m') (+ constant rotor and payload terms)`` with
``G_mm' = l_m l_m' S_max(m,m')`` (``S_m`` = mass outboard of bar ``m``), and the
velocity terms are ``h_m = sum_m' G_mm' sin(beta_m - beta_m') dbeta_m'^2``.
Everything in ``q`` follows from ``M_q = T^T M_z T`` and ``h_q = T^T h_z``.
Cost: O(N^2) to form, O(N^3) to solve (dense Cholesky).
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.linalg.lapack import dposv

from .parameters import ArmParameters


#: Weight ``w`` of the tip frame ``psi = beta_N + w (beta_N - beta_N-1)`` of the
#: second-order discretization (N >= 2): ``sqrt(3/2) - 1``, the value for which a
#: moment applied at the tip rotates the tip frame exactly as much as it rotates the
#: beam's end (see the module docstring).
TIP_EXTRAPOLATION = float(np.sqrt(1.5) - 1.0)


class ArmModel:
    """The bar-chain arm of :class:`ArmParameters`: kinematics, energies, forces.

    Every method is a pure function of its arguments (no hidden state).
    Shapes: ``q``, ``dq`` are ``(n_q,)``; ``tau`` ``(n_links,)``;
    ``M`` ``(n_links, n_segments)``; ``F_tip`` ``(2,)``. Forces returned are
    generalized forces on ``q`` (N m, since every coordinate is an angle).
    """

    def __init__(self, params: ArmParameters):
        self.params = p = params
        n, N = p.n_links, p.n_segments
        self.n_links, self.n_segments = n, N
        self.n_bars = B = n * N
        self.n_q = n + B
        # Bar lengths (m), shape (B,)
        self.bar_length = np.repeat(p.eta, N)
        # Lumped point masses mu_k at points P_0..P_B (kg): link masses by the
        # trapezoidal rule (half at both ends), hubs at the joints, payload at the tip.
        mu = np.zeros(B + 1)
        for i in range(n):
            w = np.ones(N + 1)
            w[0] = w[-1] = 0.5
            mu[i * N:(i + 1) * N + 1] += p.m_link[i] / N * w
            mu[i * N] += p.m_hub[i]
        mu[B] += p.m_payload
        self.point_mass = mu
        # Mass outboard of bar m (points m+1..B), shape (B,)
        self.outboard_mass = np.cumsum(mu[::-1])[::-1][1:]
        idx = np.arange(B)
        self.G = (np.outer(self.bar_length, self.bar_length)
                  * self.outboard_mass[np.maximum.outer(idx, idx)])
        self._lS = self.bar_length * self.outboard_mass
        self._build_coordinate_map()
        # Spring map phi = D q (phi_i1 = Phi_i1, phi_ij = Phi_ij - Phi_i,j-1)
        D = np.zeros((B, self.n_q))
        for i in range(n):
            for j in range(N):
                r = i * N + j
                D[r, n + r] = 1.0
                if j > 0:
                    D[r, n + r - 1] = -1.0
        self.D = D
        self.spring_b = p.spring_stiffness().ravel()
        self.spring_c = p.spring_damping().ravel()
        # Constant part of M_z: rotor inertias and payload inertia on psi_n.
        nz = self.n_q
        Mc = np.zeros((nz, nz))
        Mc[np.arange(n), np.arange(n)] = p.J_hub
        w = self.tip_frame_rows[n - 1]
        Mc += p.J_payload * np.outer(w, w)
        self._Mz_const = Mc
        self.tip_point = (np.arange(n) + 1) * N  # index of the tip point of link i
        # For forward_dynamics: generalized forces mapped to absolute angles once.
        self._TinvT = np.ascontiguousarray(self.T_inv.T)
        self._DTz = self._TinvT @ self.D.T           # (n_q, B): spring moments -> z
        self._Ez = np.ascontiguousarray(self._TinvT[:, :n])  # joint torques -> z
        self._DPhi = np.ascontiguousarray(self.D[:, n:])     # phi = D_Phi Phi

    # ------------------------------------------------------------ coordinates
    def _build_coordinate_map(self):
        p = self.params
        n, N = self.n_links, self.n_segments
        nz = self.n_q
        T = np.zeros((nz, self.n_q))
        W = np.zeros((n, nz))  # psi_i = W[i] @ z
        for i in range(n):
            a, b0 = i, n + i * N  # z indices of alpha_i and beta_i1
            if p.discretization == "paper":
                W[i, b0 + N - 1] = 1.0
            elif N >= 2:
                W[i, b0 + N - 1] = 1.0 + TIP_EXTRAPOLATION
                W[i, b0 + N - 2] = -TIP_EXTRAPOLATION
            else:
                W[i, b0] = 2.0
                W[i, a] = -1.0
        T[0, 0] = 1.0
        for i in range(n):
            b0 = n + i * N
            for j in range(N):
                T[b0 + j] = T[i]
                T[b0 + j, b0 + j] += 1.0
            if i + 1 < n:
                T[i + 1] = W[i] @ T
                T[i + 1, i + 1] += 1.0
        self.T = T
        self.T_inv = np.linalg.inv(T)
        self.tip_frame_rows = W

    def absolute_angles(self, q):
        """``z = [alpha (n_links), beta (n_bars)]`` (rad), shape (n_q,)."""
        return self.T @ q

    def tip_frame_angles(self, q):
        """Angle ``psi_i`` of the tip frame of each link (rad), shape (n_links,)."""
        return self.tip_frame_rows @ (self.T @ q)

    def spring_angles(self, q):
        """Spring angles ``phi_ij`` (rad), shape (n_links, n_segments)."""
        return (self.D @ q).reshape(self.n_links, self.n_segments)

    def coordinates_from(self, theta, phi):
        """``q`` from joint angles ``theta`` (n_links,) and spring angles ``phi`` (n_links, n_segments)."""
        theta = np.asarray(theta, float).reshape(self.n_links)
        phi = np.asarray(phi, float).reshape(self.n_links, self.n_segments)
        return np.concatenate([theta, np.cumsum(phi, axis=1).ravel()])

    # ------------------------------------------------------------- kinematics
    def point_positions(self, q):
        """Positions of the mass points ``P_0 .. P_B`` (m), shape (n_bars + 1, 2)."""
        beta = (self.T @ q)[self.n_links:]
        steps = self.bar_length[:, None] * np.column_stack([np.cos(beta), np.sin(beta)])
        return np.vstack([np.zeros((1, 2)), np.cumsum(steps, axis=0)])

    def tip_positions(self, q):
        """Tip of each link in the global frame (m), shape (n_links, 2)."""
        return self.point_positions(q)[self.tip_point]

    def tip_jacobians(self, q):
        """``d x_tip_i / d q``, shape (n_links, 2, n_q) (m/rad)."""
        n = self.n_links
        beta = (self.T @ q)[n:]
        l = self.bar_length
        cols = np.stack([-l * np.sin(beta), l * np.cos(beta)])  # (2, B)
        Jz = np.zeros((n, 2, self.n_q))
        for i, k in enumerate(self.tip_point):
            Jz[i, :, n:n + k] = cols[:, :k]
        return Jz @ self.T

    def tip_velocities(self, q, dq):
        """Velocity of each link tip (m/s), shape (n_links, 2)."""
        return self.tip_jacobians(q) @ dq

    # ------------------------------------------------------------ mass matrix
    def _pendulum_terms(self, beta):
        c, s = np.cos(beta), np.sin(beta)
        cos_d = np.outer(c, c) + np.outer(s, s)  # cos(beta_m - beta_m')
        sin_d = np.outer(s, c) - np.outer(c, s)  # sin(beta_m - beta_m')
        return self.G * cos_d, self.G * sin_d

    def mass_matrix_z(self, z):
        """Mass matrix in absolute angles, shape (n_q, n_q) (kg m^2)."""
        n = self.n_links
        Mb, _ = self._pendulum_terms(z[n:])
        Mz = self._Mz_const.copy()
        Mz[n:, n:] += Mb
        return Mz

    def mass_matrix(self, q):
        """Mass matrix ``M(q)`` of the Lagrangian (paper eq. 8), shape (n_q, n_q) (kg m^2)."""
        return self.T.T @ self.mass_matrix_z(self.T @ q) @ self.T

    def velocity_terms(self, q, dq):
        """Centrifugal and Coriolis terms ``h(q, dq)``, so that ``M ddq + h = Q`` (N m), shape (n_q,)."""
        n = self.n_links
        z, dz = self.T @ q, self.T @ dq
        _, Gs = self._pendulum_terms(z[n:])
        hz = np.zeros(self.n_q)
        hz[n:] = Gs @ dz[n:] ** 2
        return self.T.T @ hz

    def stiffness_matrix(self, q):
        """``d^2 U/dq^2`` of the spring energy at ``q``: ``D^T diag(b cos phi) D``, shape (n_q, n_q) (N m/rad)."""
        return self.D.T @ ((self.spring_b * np.cos(self.D @ q))[:, None] * self.D)

    def damping_matrix(self):
        """The Rayleigh damping in generalized coordinates, ``D^T diag(c) D``, shape (n_q, n_q) (N m s/rad)."""
        return self.D.T @ (self.spring_c[:, None] * self.D)

    # ----------------------------------------------------------------- forces
    def elastic_forces(self, q):
        """``-dU/dq`` of the spring energy ``sum b (1 - cos phi)`` (eq. 9), shape (n_q,)."""
        return -self.D.T @ (self.spring_b * np.sin(self.D @ q))

    def damping_forces(self, dq):
        """``-dD/d(dq)`` of the Rayleigh function ``sum c dphi^2 / 2`` (eq. 11), shape (n_q,)."""
        return -self.D.T @ (self.spring_c * (self.D @ dq))

    def gravity_forces(self, q):
        """Generalized gravity forces (gravity along -Y0), shape (n_q,)."""
        g = self.params.gravity
        if g == 0.0:
            return np.zeros(self.n_q)
        beta = (self.T @ q)[self.n_links:]
        Qz = np.zeros(self.n_q)
        Qz[self.n_links:] = -g * self._lS * np.cos(beta)
        return self.T.T @ Qz

    def input_forces(self, q, tau=None, M=None, F_tip=None):
        """Generalized forces of the inputs, shape (n_q,).

        ``tau`` (N m, (n_links,)) works on ``theta_i``; ``M`` (N m,
        (n_links, n_segments)) works on ``phi_ij``; ``F_tip`` (N, (2,)) is a dead
        force in the global frame at the tip of the last link.
        """
        Q = np.zeros(self.n_q)
        if tau is not None:
            Q[:self.n_links] += tau
        if M is not None:
            Q += self.D.T @ np.ravel(M)
        if F_tip is not None and (F_tip[0] != 0.0 or F_tip[1] != 0.0):
            Q += self.tip_jacobians(q)[-1].T @ np.asarray(F_tip, float)
        return Q

    def input_power(self, q, dq, tau=None, M=None, F_tip=None):
        """Power of the inputs (W): ``tau . dtheta + M . dphi + F_tip . v_tip``."""
        return float(self.input_forces(q, tau, M, F_tip) @ dq)

    def damping_power(self, dq):
        """Power dissipated by Rayleigh damping (W), ``sum c dphi^2 >= 0``."""
        dphi = self.D @ dq
        return float(self.spring_c @ dphi ** 2)

    # --------------------------------------------------------------- energies
    def kinetic_energy(self, q, dq):
        """Kinetic energy (J), paper eq. 8."""
        dz = self.T @ dq
        return 0.5 * float(dz @ (self.mass_matrix_z(self.T @ q) @ dz))

    def elastic_energy(self, q):
        """Spring energy ``sum b (1 - cos phi)`` (J), paper eq. 9."""
        return float(self.spring_b @ (1.0 - np.cos(self.D @ q)))

    def gravity_energy(self, q):
        """Gravitational potential ``g sum mu_k y_k`` (J), zero on the X0 axis."""
        g = self.params.gravity
        if g == 0.0:
            return 0.0
        beta = (self.T @ q)[self.n_links:]
        return float(g * self._lS @ np.sin(beta))

    # -------------------------------------------------------------- dynamics
    def _tip_forces_on_bars(self, c, s, tip_forces):
        """Generalized forces on the bar angles (N m), shape (n_bars,), of dead forces on every
        link tip (n_links, 2): bar m feels the sum of the forces on every tip outboard of it."""
        Fc = np.repeat(np.cumsum(np.asarray(tip_forces, float)[::-1], axis=0)[::-1], self.n_segments, axis=0)
        return self.bar_length * (c * Fc[:, 1] - s * Fc[:, 0])

    def tip_force_generalized(self, q, tip_forces):
        """``sum_i J_i^T f_i``: generalized forces on ``q`` (N m), shape (n_q,), of dead forces
        ``tip_forces`` (n_links, 2) N on every link tip."""
        beta = (self.T @ q)[self.n_links:]
        Qz = np.zeros(self.n_q)
        Qz[self.n_links:] = self._tip_forces_on_bars(np.cos(beta), np.sin(beta), tip_forces)
        return self.T.T @ Qz

    def tip_states(self, q, dq):
        """Positions (m) and velocities (m/s) of every link tip, each shape (n_links, 2)."""
        n = self.n_links
        z, dz = self.T @ q, self.T @ dq
        beta, dbeta = z[n:], dz[n:]
        lc, ls = self.bar_length * np.cos(beta), self.bar_length * np.sin(beta)
        last = self.tip_point - 1
        p = np.column_stack([np.cumsum(lc)[last], np.cumsum(ls)[last]])
        v = np.column_stack([np.cumsum(-ls * dbeta)[last], np.cumsum(lc * dbeta)[last]])
        return p, v

    def forward_dynamics(self, q, dq, tau, M, F_tip=None, tau_joint_extra=None, tip_forces=None):
        """Accelerations and input/damping powers in one pass (the integrator's hot path).

        Equal to ``accelerations(q, dq, input_forces(q, tau, M, F_tip) +
        elastic_forces(q) + damping_forces(dq) + gravity_forces(q) + [extra, 0])``
        with ``input_power`` and ``damping_power``, formed without the
        intermediate ``q``-space vectors. ``tau_joint_extra`` (n_links,) N m is
        an additional joint torque that is *not* counted as input work (the
        friction torque ``-tau_f``). ``tip_forces`` (n_links, 2) N are dead forces
        on every link tip in the global frame, counted as input work.

        Returns
        -------
        ddq : ndarray (n_q,)
            rad/s^2.
        P_in : float
            Power of ``tau``, ``M`` and ``F_tip`` (W).
        P_damp : float
            Power dissipated by Rayleigh damping (W).
        """
        n = self.n_links
        z = self.T @ q
        dz = self.T @ dq
        beta, dbeta = z[n:], dz[n:]
        c, s = np.cos(beta), np.sin(beta)
        Phi, dPhi = q[n:], dq[n:]
        phi = self._DPhi @ Phi
        dphi = self._DPhi @ dPhi
        Mflat = np.ravel(M)
        cdphi = self.spring_c * dphi
        moment = Mflat - self.spring_b * np.sin(phi) - cdphi
        joint = np.asarray(tau, float) if tau_joint_extra is None else tau + tau_joint_extra
        rhs = self._DTz @ moment + self._Ez @ joint
        P_in = float(np.dot(tau, dq[:n]) + np.dot(Mflat, dphi))
        g = self.params.gravity
        if g != 0.0:
            rhs[n:] -= g * self._lS * c
        if F_tip is not None and (F_tip[0] != 0.0 or F_tip[1] != 0.0):
            k = self.tip_point[-1]
            l = self.bar_length[:k]
            fz = l * (c[:k] * F_tip[1] - s[:k] * F_tip[0])  # J_z^T F on the bars inboard of the tip
            rhs[n:n + k] += fz
            P_in += float(fz @ dbeta[:k])
        if tip_forces is not None:
            fz = self._tip_forces_on_bars(c, s, tip_forces)
            rhs[n:] += fz
            P_in += float(fz @ dbeta)
        # exp(i b_m) exp(-i b_m') = cos(b_m - b_m') + i sin(b_m - b_m'): one outer product.
        e = c + 1j * s
        W = np.outer(e, e.conj())
        Mz = self._Mz_const.copy()
        Mz[n:, n:] += self.G * W.real
        rhs[n:] -= (self.G * W.imag) @ (dbeta * dbeta)
        _, ddz, info = dposv(Mz, rhs)  # M_z is symmetric positive definite: Cholesky
        if info != 0:
            raise np.linalg.LinAlgError(f"mass matrix not positive definite (LAPACK dposv info {info})")
        return self.T_inv @ ddz, P_in, float(cdphi @ dphi)

    def accelerations(self, q, dq, Q):
        """Solve ``M(q) ddq = Q - h(q, dq)`` for ``ddq`` (rad/s^2), shape (n_q,).

        Solved in absolute angles: ``M_z ddz = T^-T Q - h_z``, ``ddq = T^-1 ddz``.
        """
        n = self.n_links
        z, dz = self.T @ q, self.T @ dq
        Gc, Gs = self._pendulum_terms(z[n:])
        Mz = self._Mz_const.copy()
        Mz[n:, n:] += Gc
        rhs = self.T_inv.T @ Q
        rhs[n:] -= Gs @ dz[n:] ** 2
        if self.n_q <= 48:
            ddz = np.linalg.solve(Mz, rhs)
        else:
            ddz = cho_solve(cho_factor(Mz, check_finite=False), rhs, check_finite=False)
        return self.T_inv @ ddz
