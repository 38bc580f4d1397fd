"""The controller's virtual spring-damper law in one compiled pass, O(n_q): the equations of
:meth:`fmu_src.controller.EnergyController.generalized_forces` (the tests hold them equal to
round-off), which the controller FMU evaluates every step."""
from __future__ import annotations

import numpy as np

from .chain import absolute_angles, q_forces, tip_state
from .runtime import njit


@njit(cache=True, error_model="numpy")
def control_forces(md, theta, dtheta, phi, dphi, x_des, v_des, Kc, Cc, Q, M, f):
    """The virtual spring-damper law (``EnergyController.generalized_forces``) in one pass, O(n_q).

    From the measured joint and spring angles and rates (``theta``, ``dtheta`` (n_links,);
    ``phi``, ``dphi`` (n_links * n_segments,), rad, rad/s) and the desired tips ``x_des``,
    ``v_des`` (n_links, 2) m, m/s: fills the generalized forces ``Q`` (n_q,) N m, the lumped
    moments ``M`` (n_links * n_segments,) N m and the tip forces ``f`` (n_links, 2) N, and
    returns ``(U_c, P_plant, P_ref, P_cdamp)`` (J, W, W, W)."""
    n, N, bar_length, tip_last = md[0], md[1], md[8], md[9]
    nq = n + n * N
    qdq = np.empty(2 * nq)  # [q, dq], q = [theta, Phi], Phi_ij = sum_{k<=j} phi_ik (coordinates_from)
    for i in range(n):
        qdq[i] = theta[i]
        qdq[nq + i] = dtheta[i]
        a = 0.0
        da = 0.0
        for j in range(N):
            a += phi[i * N + j]
            da += dphi[i * N + j]
            qdq[n + i * N + j] = a
            qdq[nq + n + i * N + j] = da
    z = np.empty(nq)
    dz = np.empty(nq)
    absolute_angles(md, qdq, z, dz)
    c = np.cos(z[n:])
    s = np.sin(z[n:])
    dbeta = dz[n:]
    U_c = 0.0
    P_plant = 0.0
    P_ref = 0.0
    P_cdamp = 0.0
    for i in range(n):
        px, py, vx, vy = tip_state(i, c, s, dbeta, bar_length, tip_last)
        ex = px - x_des[i, 0]
        ey = py - x_des[i, 1]
        rx = vx - v_des[i, 0]
        ry = vy - v_des[i, 1]
        f[i, 0] = -Kc[i] * ex - Cc[i] * rx
        f[i, 1] = -Kc[i] * ey - Cc[i] * ry
        U_c += 0.5 * Kc[i] * (ex * ex + ey * ey)
        P_plant += f[i, 0] * vx + f[i, 1] * vy
        P_ref += f[i, 0] * v_des[i, 0] + f[i, 1] * v_des[i, 1]
        P_cdamp += Cc[i] * (rx * rx + ry * ry)
    # bar m of link i feels the forces on every tip outboard of it; Q = T^T Qz
    Qz = np.zeros(nq)
    Fx = 0.0
    Fy = 0.0
    for i in range(n - 1, -1, -1):
        Fx += f[i, 0]
        Fy += f[i, 1]
        for m in range(i * N, (i + 1) * N):
            Qz[n + m] = bar_length[m] * (c[m] * Fy - s[m] * Fx)
    q_forces(md, Qz, Q)
    for i in range(n):  # M_ij = sum_{k>=j} Q_Phi_ik
        acc_ = 0.0
        for j in range(N - 1, -1, -1):
            acc_ += Q[n + i * N + j]
            M[i * N + j] = acc_
    return U_c, P_plant, P_ref, P_cdamp
