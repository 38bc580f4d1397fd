"""Rigid-body dynamics of the arm: the nominal model of the model-based controllers.

The links are rigid, with the plant's mass distribution (each link's mass lumped at its bar
ends, half at both ends, as :class:`fmu_src.model.ArmModel` lumps it; ``n_segments`` bars per
link), the hubs (mass ``m_hub[i]`` at joint ``i``, rotor inertia ``J_hub[i]`` turning with link
``i``) and the payload (mass ``m_payload`` and inertia ``J_payload`` at the tip of the last link).
It is the flexible arm with every spring locked, written on its own from the rigid arm's
Lagrangian, so that it can be checked against the flexible model and a symbolic derivation.

In absolute link angles ``a = S theta`` (``a_i = theta_1 + .. + theta_i``, ``S`` lower
triangular ones) every mass point sits at ``sum_k l_bk (cos a_k, sin a_k)`` with constant
``l_bk`` (``L_k`` for the links inboard, the point's distance along its own link for
``k = i``), so the kinetic energy is ``1/2 da^T (G o cos(a_k - a_j) + diag J) da`` with
``G = sum_b m_b l_b l_b^T`` and the equations are::

    M_a(a) dda + h_a = Q_a,   h_a[k] = sum_j G_kj sin(a_k - a_j) da_j^2 + g w_k cos a_k

``w_k = sum_b m_b l_bk`` (the first mass moment carried by link ``k``); in joint angles
``M_r = S^T M_a S``, ``n_r = S^T h_a`` and ``tau = M_r(theta) ddtheta + n_r(theta, dtheta)``.
Cost per evaluation: O(n_links^2).
"""
from __future__ import annotations

import numpy as np

from .parameters import ArmParameters


class RigidArmModel:
    """The rigid arm of :class:`ArmParameters` (the springs' data ``EI``, ``c`` unused).

    Shapes: ``theta``, ``dtheta``, ``ddtheta`` (n_links,) rad, rad/s, rad/s^2; torques (n_links,) N m.
    """

    def __init__(self, params: ArmParameters):
        self.params = p = params
        n, N = p.n_links, p.n_segments
        self.n_links = n
        # Every mass point: (link, distance along it, mass).
        points = []
        for i in range(n):
            eta = p.L[i] / N
            for k in range(N + 1):
                w = 0.5 if k in (0, N) else 1.0
                points.append((i, k * eta, p.m_link[i] / N * w))
            points.append((i, 0.0, p.m_hub[i]))
        points.append((n - 1, p.L[n - 1], p.m_payload))
        G = np.zeros((n, n))
        w = np.zeros(n)
        for i, d, m in points:
            arm = np.zeros(n)
            arm[:i] = p.L[:i]
            arm[i] = d
            G += m * np.outer(arm, arm)
            w += m * arm
        self.G = G
        self.first_moment = w
        self.J_rot = np.asarray(p.J_hub, float).copy()
        self.J_rot[n - 1] += p.J_payload
        self.S = np.tril(np.ones((n, n)))
        self.gravity = float(p.gravity)

    def mass_matrix(self, theta) -> np.ndarray:
        """``M_r(theta)`` (kg m^2), shape (n_links, n_links)."""
        a = self.S @ np.asarray(theta, float)
        Ma = self.G * np.cos(a[:, None] - a[None, :]) + np.diag(self.J_rot)
        return self.S.T @ Ma @ self.S

    def bias_forces(self, theta, dtheta) -> np.ndarray:
        """``n_r(theta, dtheta)``: centrifugal, Coriolis and gravity torques (N m), shape (n_links,)."""
        a = self.S @ np.asarray(theta, float)
        da = self.S @ np.asarray(dtheta, float)
        ha = (self.G * np.sin(a[:, None] - a[None, :])) @ (da * da)
        if self.gravity != 0.0:
            ha = ha + self.gravity * self.first_moment * np.cos(a)
        return self.S.T @ ha

    def inverse_dynamics(self, theta, dtheta, ddtheta) -> np.ndarray:
        """Joint torques (N m) that give the rigid arm the accelerations ``ddtheta``, shape (n_links,)."""
        return self.mass_matrix(theta) @ np.asarray(ddtheta, float) + self.bias_forces(theta, dtheta)

    def forward_dynamics(self, theta, dtheta, tau) -> np.ndarray:
        """Joint accelerations (rad/s^2) under the torques ``tau``, shape (n_links,)."""
        return np.linalg.solve(self.mass_matrix(theta), np.asarray(tau, float) - self.bias_forces(theta, dtheta))
