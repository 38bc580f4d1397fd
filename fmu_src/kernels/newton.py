"""The implicit integrators' Newton matrix, structured, in O(n_q).

What makes the plant stiff is linear in the joint coordinates gamma (the springs' tangent
stiffness b cos(phi), their Rayleigh damping c, the interface springs at the tips, the
friction states), so the Newton matrix of the second-order system is
S(m) = m^2 M + m C + K (+ the friction states, eliminated), which the articulated-body
recursion (:mod:`fmu_src.kernels.chain`) factors in O(n_q) for real and complex m, as
MuJoCo's implicit joint damping does; the friction states and the second-order payload's
inertia enter as low-rank updates (Woodbury). The velocity terms and the configuration
dependence of M are left out (they are not stiff): Newton converges linearly, to the same
solution. The tests hold the structured solve equal to the dense system.

Used by :mod:`fmu_src.kernels.radau5` and :mod:`fmu_src.kernels.bdf5`:
:func:`newton_workspace` once per call, :func:`structured_jacobian` at a state,
:func:`newton_factor` for a shift ``m``, then :func:`newton_solve` for each right-hand side.
"""
from __future__ import annotations

import math

import numpy as np

from .chain import articulated, chain_geometry, joint_angles
from .runtime import njit


@njit(cache=True, error_model="numpy")
def _lu_factor(A, piv):
    """In-place LU with partial pivoting (real or complex ``A``, small); False if singular."""
    n = A.shape[0]
    for k in range(n):
        p = k
        amax = abs(A[k, k])
        for i in range(k + 1, n):
            if abs(A[i, k]) > amax:
                amax = abs(A[i, k])
                p = i
        piv[k] = p
        if not (amax > 0.0) or amax == math.inf:
            return False
        if p != k:
            for j in range(n):
                tmp = A[k, j]
                A[k, j] = A[p, j]
                A[p, j] = tmp
        inv = 1.0 / A[k, k]
        for i in range(k + 1, n):
            l = A[i, k] * inv
            A[i, k] = l
            if l != 0.0:
                for j in range(k + 1, n):
                    A[i, j] -= l * A[k, j]
    return True


@njit(cache=True, error_model="numpy")
def _lu_solve(LU, piv, b):
    """Solve in place with the factors of :func:`_lu_factor`."""
    n = LU.shape[0]
    for k in range(n):
        p = piv[k]
        if p != k:
            tmp = b[k]
            b[k] = b[p]
            b[p] = tmp
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= LU[i, k] * b[k]
        b[i] = s
    for i in range(n - 1, -1, -1):
        s = b[i]
        for k in range(i + 1, n):
            s -= LU[i, k] * b[k]
        b[i] = s / LU[i, i]


@njit(cache=True, error_model="numpy")
def _to_joint(md, xq, xg):
    """``xg = G xq``: a displacement (or rate, or acceleration) of ``q = [theta, Phi]`` in the
    chain's joint coordinates (:func:`model_data`); real or complex. O(n_q)."""
    n, N, w = md[0], md[1], md[2]
    for i in range(n):
        h = i * (N + 1)
        for j in range(N):
            r = n + i * N + j
            xg[h + 1 + j] = xq[r] - (xq[r - 1] if j > 0 else 0.0 * xq[r])
        xg[h] = xq[i] + (w[i - 1] * xg[h - 1] if i > 0 else 0.0 * xq[i])


@njit(cache=True, error_model="numpy")
def _from_joint(md, xg, xq):
    """``xq = G^-1 xg``, the inverse of :func:`_to_joint`."""
    n, N, w = md[0], md[1], md[2]
    for i in range(n):
        h = i * (N + 1)
        acc_ = 0.0 * xg[h]
        for j in range(N):
            acc_ += xg[h + 1 + j]
            xq[n + i * N + j] = acc_
        xq[i] = xg[h] - (w[i - 1] * xg[h - 1] if i > 0 else 0.0 * xg[h])


@njit(cache=True, error_model="numpy")
def _point_forces(md, dvec, x, pcoef, rcoef, acc, out):
    """``out = sum_k pcoef_k J_k^T J_k x + rcoef_k j_k^T j_k x``: the joint forces of point
    coefficients ``pcoef`` (kg, or N s/m, N/m) at the bodies' far ends and rotational ones
    ``rcoef`` for joint accelerations ``x`` at rest (a recursive Newton-Euler pass, O(n_q)):
    with the masses and inertias it is ``M x``. ``acc`` (n_q, 3) is scratch. Real or complex."""
    n, N = md[0], md[1]
    nb = n + n * N
    A = 0.0 * x[0]
    ax = A
    ay = A
    for k in range(nb):
        A = A + x[k]
        ax = ax - A * dvec[k, 1]
        ay = ay + A * dvec[k, 0]
        acc[k, 0] = A
        acc[k, 1] = ax
        acc[k, 2] = ay
    Fx = 0.0 * A
    Fy = Fx
    Nm = Fx
    for k in range(nb - 1, -1, -1):
        Fx = Fx + pcoef[k] * acc[k, 1]
        Fy = Fy + pcoef[k] * acc[k, 2]
        Nm = Nm + rcoef[k] * acc[k, 0] + dvec[k, 0] * Fy - dvec[k, 1] * Fx
        out[k] = Nm  # the moment about joint k of everything outboard of it


@njit(cache=True, error_model="numpy")
def _aba_linear(md, Ia, dvec, U, D, pA, b, out):
    """``out = S^-1 b`` with the factors of :func:`articulated` (the articulated-body
    recursion at rest, no external forces). ``pA`` (n_q, 3) is scratch. Real or complex."""
    n, N = md[0], md[1]
    nb = n + n * N
    p0 = 0.0 * b[0]
    p1 = p0
    p2 = p0
    for k in range(nb - 1, -1, -1):
        px = -dvec[k, 1]
        py = dvec[k, 0]
        q0 = 0.0 * p0
        q1 = q0
        q2 = q0
        if k + 1 < nb:
            c = k + 1
            g = (b[c] - pA[c, 0]) / D[c]
            q0 = pA[c, 0] + U[c, 0] * g
            q1 = pA[c, 1] + U[c, 1] * g
            q2 = pA[c, 2] + U[c, 2] * g
        pA[k, 0] = q0 + px * q1 + py * q2
        pA[k, 1] = q1
        pA[k, 2] = q2
    a0 = 0.0 * p0
    a1 = a0
    a2 = a0
    for k in range(nb):
        if k > 0:
            a1 = a1 - dvec[k - 1, 1] * a0
            a2 = a2 + dvec[k - 1, 0] * a0
        g = (b[k] - U[k, 0] * a0 - U[k, 1] * a1 - U[k, 2] * a2 - pA[k, 0]) / D[k]
        out[k] = g
        a0 = a0 + g


@njit(cache=True, error_model="numpy")
def newton_workspace(md):
    """The structured Jacobian's data (real) and the arrays of the real and the complex
    factorization (see :func:`newton_factor`)."""
    n, N, payload_sm = md[0], md[1], md[15]
    w = md[2]
    nb = n + n * N
    r = n + (1 if payload_sm != 0.0 else 0)
    # the low-rank terms of S: the friction states (one per hub, on theta_i = g_i^T gamma)
    # and the second-order payload's inertia (on psi_n = a^T gamma)
    Uw = np.zeros((r, nb))
    for i in range(n):
        h = i * (N + 1)
        Uw[i, h] = 1.0
        if i > 0:
            Uw[i, h - 1] = -w[i - 1]
    if r > n:
        for k in range(nb):
            Uw[n, k] = 1.0
        Uw[n, nb - 1] += w[n - 1]
    jd = (np.empty(nb), np.empty(nb), np.empty(nb), np.empty(nb), np.empty(n), np.empty(n), np.empty(nb),
          np.empty(n), np.empty(n), Uw, np.empty((nb, 2)), np.empty(nb), np.zeros(nb))
    real = (np.empty((nb, 6)), np.empty((nb, 6)), np.empty((nb, 3)), np.empty(nb), np.empty((nb, 3)),
            np.empty((nb, 2)), np.empty((r, nb)), np.empty((r, r)), np.empty(r, np.int64), np.empty(r),
            np.empty(n), np.empty(nb), np.empty(nb), np.empty(nb), np.empty(nb), np.empty(nb), np.empty((nb, 3)),
            np.empty(r))
    cx = np.complex128
    cplx = (np.empty((nb, 6), cx), np.empty((nb, 6), cx), np.empty((nb, 3), cx), np.empty(nb, cx),
            np.empty((nb, 3), cx), np.empty((nb, 2)), np.empty((r, nb), cx), np.empty((r, r), cx),
            np.empty(r, np.int64), np.empty(r, cx), np.empty(n, cx), np.empty(nb, cx), np.empty(nb, cx),
            np.empty(nb, cx), np.empty(nb, cx), np.empty(nb, cx), np.empty((nb, 3), cx), np.empty(r, cx))
    return jd, real, cplx


@njit(cache=True, error_model="numpy")
def structured_jacobian(y, md, u, jd):
    """The stiff part of the Jacobian at the state ``y`` into ``jd``: the joint angles, the
    springs' tangent stiffness ``b cos(phi)`` and damping ``c`` (diagonal in the joint
    coordinates), the interface springs' stiffness and damping at the tips, and the partial
    derivatives of the friction states' rates (eq. 12) by the joint rate and by themselves."""
    (n, N, w, mass, rot, length, spring_b, spring_c, bar_length, tip_last, gravity, tau_S, tau_C, v_s, k_f,
     payload_sm, lS) = md
    gam, dgam, Kd, Cd, tK, tC, tipc, Fv, Ft = jd[0], jd[1], jd[2], jd[3], jd[4], jd[5], jd[6], jd[7], jd[8]
    on, K, C = u[3], u[4], u[5]
    nq = n + n * N
    joint_angles(md, y, gam, dgam)
    chain_geometry(md, gam, jd[10])
    for k in range(nq):
        Kd[k] = 0.0
        Cd[k] = 0.0
        tipc[k] = 0.0
    for i in range(n):
        h = i * (N + 1)
        for j in range(N):
            r = i * N + j
            Kd[h + 1 + j] = spring_b[r] * math.cos(gam[h + 1 + j])
            Cd[h + 1 + j] = spring_c[r]
        tK[i] = K[i] if on else 0.0
        tC[i] = C[i] if on else 0.0
        tipc[h + N] = tC[i]
        v = y[nq + i]
        tf = y[2 * nq + i]
        kf = k_f[i]
        e = math.exp(-(v / v_s[i]) ** 2)
        tau_L = tau_C[i] + (tau_S[i] - tau_C[i]) * e
        if kf > 0.0 and tau_L > 0.0:
            dtau_L = (tau_S[i] - tau_C[i]) * e * (-2.0 * v / (v_s[i] * v_s[i]))
            sgn = 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)
            Ft[i] = -kf * abs(v) / tau_L
            Fv[i] = kf * (1.0 - sgn * tf / tau_L + abs(v) * tf * dtau_L / (tau_L * tau_L))
        else:
            Ft[i] = 0.0
            Fv[i] = kf


@njit(cache=True, error_model="numpy")
def newton_factor(md, jd, m, F):
    """Factor ``S(m) = m^2 M + m C + K + sum_j s_j u_j u_j^T`` for a real or complex ``m``
    (1/s): the articulated-body recursion for the part shaped like the chain, then the
    capacitance matrix of the low-rank terms (the friction states eliminated,
    ``s_i = m F_v,i / (m - F_tau,i)``; the second-order payload, ``m^2 J_payload``). False if
    the matrix is singular."""
    n, N, payload_sm = md[0], md[1], md[15]
    nb = n + n * N
    gam, Kd, Cd, tK, tC, Fv, Ft, Uw = jd[0], jd[2], jd[3], jd[4], jd[5], jd[7], jd[8], jd[9]
    IA, Ia, U, D, pA, dvec, Zw, Cap, piv, sw, tip_add, joint_add, tmp = (
        F[0], F[1], F[2], F[3], F[4], F[5], F[6], F[7], F[8], F[9], F[10], F[11], F[12])
    for k in range(nb):
        joint_add[k] = m * Cd[k] + Kd[k]
    for i in range(n):
        tip_add[i] = m * tC[i] + tK[i]
    dvec[:, :] = jd[10]
    articulated(md, dvec, m * m, tip_add, joint_add, IA, Ia, U, D)
    for k in range(nb):
        d = D[k]
        if not (abs(d) > 0.0) or not math.isfinite(abs(d)):
            return False
    r = Uw.shape[0]
    for i in range(n):
        sw[i] = m * Fv[i] / (m - Ft[i])
    if r > n:
        sw[n] = m * m * payload_sm
    for a in range(r):
        for k in range(nb):
            tmp[k] = Uw[a, k]
        _aba_linear(md, Ia, dvec, U, D, pA, tmp, Zw[a])
    for a in range(r):
        for b in range(r):
            s = 0.0 * sw[a]
            for k in range(nb):
                s += Uw[a, k] * Zw[b, k]
            Cap[a, b] = sw[a] * s + (1.0 if a == b else 0.0)
    return _lu_factor(Cap, piv)


@njit(cache=True, error_model="numpy")
def newton_solve(md, jd, m, F, b):
    """Solve ``(m I - J) x = b`` in place (``b`` real or complex, of the state's size) with
    the structured Jacobian ``J`` of :func:`structured_jacobian` and the factors of
    :func:`newton_factor` for the same ``m``.

    The state is ``[q, v, tau_f, W]`` with ``dq/dt = v`` exactly; eliminating
    ``x_v = m x_q - b_q`` and the friction states leaves, in the joint coordinates,
    ``S(m) x = M G (b_v + m b_q) + C G b_q - sum_i g_i (b_tau,i - F_v,i b_theta,i) / (m - F_tau,i)``
    (``G`` the map to joint coordinates, ``g_i`` that of ``theta_i``). Nothing depends on the
    work integrals ``W``; their rows are taken as ``x_W = b_W / m``."""
    n, N, w, mass, rot, payload_sm = md[0], md[1], md[2], md[3], md[4], md[15]
    nq = n + n * N
    Kd, Cd, tipc, Fv, Ft, Uw = jd[2], jd[3], jd[6], jd[7], jd[8], jd[9]
    zr = jd[12]
    U, D, pA, dvec, Zw, Cap, piv, sw = F[2], F[3], F[4], F[5], F[6], F[7], F[8], F[9]
    t1, g1, g2, rhs_, x, acc, c = F[11], F[12], F[13], F[14], F[15], F[16], F[17]
    Ia = F[1]
    for r in range(nq):
        t1[r] = b[nq + r] + m * b[r]
    _to_joint(md, t1, g1)
    _to_joint(md, b[:nq], g2)
    _point_forces(md, dvec, g1, mass, rot, acc, rhs_)
    if payload_sm != 0.0:  # J_p a a^T (psi_n = a^T gamma)
        s = 0.0 * g1[0]
        for k in range(nq):
            s += g1[k]
        s += w[n - 1] * g1[nq - 1]
        s *= payload_sm
        for k in range(nq):
            rhs_[k] += s
        rhs_[nq - 1] += w[n - 1] * s
    _point_forces(md, dvec, g2, tipc, zr, acc, t1)
    for k in range(nq):
        rhs_[k] += t1[k] + Cd[k] * g2[k]
    for i in range(n):
        coef = (b[2 * nq + i] - Fv[i] * b[i]) / (m - Ft[i])
        h = i * (N + 1)
        rhs_[h] -= coef
        if i > 0:
            rhs_[h - 1] += w[i - 1] * coef
    # S^-1 by the recursion, then the low-rank terms (Woodbury)
    _aba_linear(md, Ia, dvec, U, D, pA, rhs_, x)
    r = Uw.shape[0]
    if r > 0:
        for a in range(r):
            s = 0.0 * x[0]
            for k in range(nq):
                s += Uw[a, k] * x[k]
            c[a] = sw[a] * s
        _lu_solve(Cap, piv, c)
        for a in range(r):
            for k in range(nq):
                x[k] -= c[a] * Zw[a, k]
    _from_joint(md, x, t1)  # t1 = x_q
    for i in range(n):
        b[2 * nq + i] = (b[2 * nq + i] + Fv[i] * (m * t1[i] - b[i])) / (m - Ft[i])
    for r in range(nq):
        b[nq + r] = m * t1[r] - b[r]
        b[r] = t1[r]
    for k in range(2 * nq + n, b.size):
        b[k] = b[k] / m
