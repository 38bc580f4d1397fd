"""The plant's right-hand side ``dy/dt`` in O(n_q): the equations of
:meth:`fmu_src.model.ArmModel.forward_dynamics`, :func:`fmu_src.friction.friction_terms` and
:meth:`fmu_src.plant.PlantSimulator.rhs` (the tests hold them equal to round-off), as plain
loops over the chain: the articulated-body recursion, no mass matrix formed.

Why: a communication step is integrated with hundreds of right-hand sides (about 340 per
1e-2 s at tolerance 1e-8 on the paper's 2 x 4 arm: the chain's highest modes set the
step, and while a joint slides so does its friction state, eq. 12, which relaxes at
``k_f |dtheta| / tau_L``, up to 3e4 1/s), and a chain of many bars is stiff.
"""
from __future__ import annotations

import math

import numpy as np

from .chain import absolute_angles, articulated, articulated_solve, joint_angles, tip_state
from .runtime import STATS, njit

_N_STATS = len(STATS)


@njit(cache=True, error_model="numpy")
def workspace(md, stats):
    """Scratch arrays of :func:`rhs` (allocated once per integration, not per call), and the
    counters ``stats`` (see :data:`STATS`)."""
    n, N = md[0], md[1]
    nb = n + n * N
    B = n * N
    return (np.empty(nb), np.empty(nb), np.empty(B), np.empty(B), np.empty(nb), np.empty(nb), np.empty(nb),
            np.empty((nb, 2)), np.empty((nb, 6)), np.empty((nb, 6)), np.empty((nb, 3)), np.empty(nb),
            np.empty((nb, 3)), np.empty((nb, 3)), np.empty((nb, 2)), np.empty(nb), np.empty(nb), np.empty(n),
            np.empty(n), np.zeros(n), np.zeros(nb), np.empty(nb), stats)


@njit(cache=True, error_model="numpy")
def rhs(t, y, out, md, u):
    """``out = dy/dt`` at ``(t, y)`` with held inputs ``u``; False if the chain's inertia is not
    positive definite. Same equations as ``PlantSimulator.rhs``."""
    return rhs_ws(t, y, out, md, u, workspace(md, np.zeros(_N_STATS, np.int64)))


@njit(cache=True, error_model="numpy")
def rhs_ws(t, y, out, md, u, ws):
    """:func:`rhs` with the scratch arrays and counters ``ws`` of :func:`workspace` (the
    integrators' form). The plant's equations of motion in O(n_q): the articulated-body
    algorithm over the chain (:func:`fmu_src.kernels.data.model_data`), the second-order
    payload's inertia by Sherman-Morrison."""
    (n, N, w, mass, rot, length, spring_b, spring_c, bar_length, tip_last, gravity, tau_S, tau_C, v_s, k_f,
     payload_sm, lS) = md
    tau, Mflat, F_tip, itf_on, K, C, t0, a0, v0, acc, off, t_off, h_off, voff = u
    (z, dz, c, s, gam, dgam, Q, ext, IA, Ia, U, D, pA, cvec, dvec, gdd, Om, fx, fy, zero_tip, zero_joint, ysm,
     stats) = ws
    stats[0] += 1
    nb = n + n * N
    B = n * N
    nq = nb
    iw = 2 * nq + n
    absolute_angles(md, y, z, dz)
    for m in range(B):
        c[m] = math.cos(z[n + m])
        s[m] = math.sin(z[n + m])
    dbeta = dz[n:]
    joint_angles(md, y, gam, dgam)
    # the bars' far-end offsets from their absolute angles; the springs' sin(phi_ij) from phi_ij
    # itself: from the bars' cos and sin (sin(beta_ij - beta_i,j-1)) it would carry an absolute
    # round-off of about 1e-16, which the stiff springs of a finely divided chain (b about 1e3
    # N m on light bars at 64 per link) amplify into noise of 1e-6 rad/s^2 in the accelerations,
    # enough to stall an implicit method's Newton iteration at tolerances of 1e-9 and below
    P_in = 0.0
    P_damp = 0.0
    for i in range(n):
        h = i * (N + 1)
        dvec[h, 0] = 0.0
        dvec[h, 1] = 0.0
        for j in range(N):
            k = h + 1 + j
            r = i * N + j
            dvec[k, 0] = bar_length[r] * c[r]
            dvec[k, 1] = bar_length[r] * s[r]
            sin_phi = math.sin(gam[k])
            dphi = dgam[k]
            cd = spring_c[r] * dphi
            Q[k] = Mflat[r] - spring_b[r] * sin_phi - cd
            P_in += Mflat[r] * dphi
            P_damp += cd * dphi
    for i in range(n):
        h = i * (N + 1)
        joint = tau[i] - y[2 * nq + i]  # friction acts as -tau_f, not counted as input work
        P_in += tau[i] * y[nq + i]
        Q[h] = joint
        if i > 0:
            Q[h - 1] -= w[i - 1] * joint  # theta_i = chi_i - w phi_(i-1)N
    for k in range(nb):
        ext[k, 0] = 0.0
        ext[k, 1] = 0.0
    if F_tip[0] != 0.0 or F_tip[1] != 0.0:
        ext[nb - 1, 0] += F_tip[0]
        ext[nb - 1, 1] += F_tip[1]
        for m in range(B):  # its power: on every bar, all inboard of the last tip
            P_in += bar_length[m] * (c[m] * F_tip[1] - s[m] * F_tip[0]) * dbeta[m]
    # interface springs: dead forces on every link tip, counted as input work
    P_ref = 0.0
    P_ifd = 0.0
    if itf_on:
        d = t - t0
        # InterfaceSprings.anchor: the offsets blended out by cubic Hermite weights
        fade = dfade = vfade = dvfade = 0.0
        if h_off > 0.0:
            sf = (t - t_off) / h_off
            fade = 1.0 - sf * sf * (3.0 - 2.0 * sf)
            dfade = 6.0 * sf * (sf - 1.0) / h_off
            vfade = h_off * sf * (1.0 - sf) * (1.0 - sf)
            dvfade = (1.0 - sf) * (1.0 - 3.0 * sf)
        for i in range(n):
            px, py, vx, vy = tip_state(i, c, s, dbeta, bar_length, tip_last)
            ax = a0[i, 0] + v0[i, 0] * d + 0.5 * acc[i, 0] * d * d + off[i, 0] * fade + voff[i, 0] * vfade
            ay = a0[i, 1] + v0[i, 1] * d + 0.5 * acc[i, 1] * d * d + off[i, 1] * fade + voff[i, 1] * vfade
            dax = v0[i, 0] + acc[i, 0] * d + off[i, 0] * dfade + voff[i, 0] * dvfade
            day = v0[i, 1] + acc[i, 1] * d + off[i, 1] * dfade + voff[i, 1] * dvfade
            rx = vx - dax
            ry = vy - day
            fx[i] = -K[i] * (px - ax) - C[i] * rx
            fy[i] = -K[i] * (py - ay) - C[i] * ry
            P_ref += fx[i] * dax + fy[i] * day
            P_ifd += C[i] * (rx * rx + ry * ry)
            P_in += fx[i] * vx + fy[i] * vy
            k = i * (N + 1) + N  # the last bar of link i carries its tip
            ext[k, 0] += fx[i]
            ext[k, 1] += fy[i]
    A = 0.0
    for k in range(nb):
        A += dgam[k]
        Om[k] = A
    articulated(md, dvec, 1.0, zero_tip, zero_joint, IA, Ia, U, D)
    for k in range(nb):
        if not D[k] > 0.0:  # also NaN: the chain's inertia is not positive definite
            return False
    articulated_solve(md, Om, Q, ext, gravity, Ia, dvec, U, D, pA, cvec, gdd)
    if payload_sm != 0.0:  # psi_n = (sum of all joint angles) + w phi_nN: J_p a a^T
        for k in range(nb):
            Q[k] = 1.0
            Om[k] = 0.0
            ext[k, 0] = 0.0
            ext[k, 1] = 0.0
        Q[nb - 1] += w[n - 1]
        articulated_solve(md, Om, Q, ext, 0.0, Ia, dvec, U, D, pA, cvec, ysm)
        ax_ = 0.0
        ay_ = 0.0
        for k in range(nb):
            ax_ += gdd[k]
            ay_ += ysm[k]
        ax_ += w[n - 1] * gdd[nb - 1]
        ay_ += w[n - 1] * ysm[nb - 1]
        f = payload_sm * ax_ / (1.0 + payload_sm * ay_)
        for k in range(nb):
            gdd[k] -= f * ysm[k]
    for r in range(nq):
        out[r] = y[nq + r]
    for i in range(n):  # back to q: theta_i = chi_i - w phi_(i-1)N, Phi_ij = sum_k<=j phi_ik
        h = i * (N + 1)
        acc_ = 0.0
        for j in range(N):
            acc_ += gdd[h + 1 + j]
            out[nq + n + i * N + j] = acc_
        out[nq + i] = gdd[h] - (w[i - 1] * gdd[h - 1] if i > 0 else 0.0)
    # joint friction, eq. 12 (fmu_src.friction.friction_terms)
    P_fric = 0.0
    for i in range(n):
        v = y[nq + i]
        tf = y[2 * nq + i]
        kf = k_f[i]
        tau_L = tau_C[i] + (tau_S[i] - tau_C[i]) * math.exp(-(v / v_s[i]) ** 2)
        if kf > 0.0 and tau_L > 0.0:
            ratio = tf / tau_L
            out[2 * nq + i] = kf * (v - abs(v) * ratio)
            P_fric += abs(v) * tf * ratio
        else:
            out[2 * nq + i] = kf * v
    out[iw] = P_in
    out[iw + 1] = P_damp
    out[iw + 2] = P_fric
    out[iw + 3] = P_ref
    out[iw + 4] = P_ifd
    # I_if: the interface springs' generalized forces on the bars' absolute angles, integrated so
    # that the torques they applied over a step are known exactly (bar m of link i feels the
    # forces on every tip outboard of it; ArmModel._tip_forces_on_bars)
    Fx = 0.0
    Fy = 0.0
    for i in range(n - 1, -1, -1):
        if itf_on:
            Fx += fx[i]
            Fy += fy[i]
        for m in range(i * N, (i + 1) * N):
            out[iw + 5 + m] = bar_length[m] * (c[m] * Fy - s[m] * Fx)
    return True
