"""The arm as a serial chain, in O(n_q): its kinematics (absolute angles from the plant's
coordinates, the chain's joint angles, the bodies' far-end offsets, the link tips) and the
articulated-body recursion (planar) that factors its inertia, with what the implicit
integrators add to it, and solves with it.

The chain is the one of :func:`fmu_src.kernels.data.model_data`: ``n_q`` bodies in the order
``hub_1, bar_11 .. bar_1N, hub_2, ...``, each on a hinge relative to the one before.
"""
from __future__ import annotations

import math

from .runtime import njit


@njit(cache=True, error_model="numpy")
def absolute_angles(md, y, z, dz):
    """``z = [alpha (n), beta (n N)]`` and ``dz`` (rad, rad/s) from the state ``y = [q, dq, ...]``:
    ``beta_ij = alpha_i + Phi_ij``, ``alpha_i+1 = beta_iN + w_i phi_iN + theta_i+1``."""
    n, N, w = md[0], md[1], md[2]
    nq = n + n * N
    psi = 0.0
    dpsi = 0.0
    for i in range(n):
        a = psi + y[i]
        da = dpsi + y[nq + i]
        z[i] = a
        dz[i] = da
        for j in range(N):
            r = n + i * N + j
            z[r] = a + y[r]
            dz[r] = da + y[nq + r]
        last = n + i * N + N - 1
        prev = last - 1 if N >= 2 else i
        psi = z[last] + w[i] * (z[last] - z[prev])
        dpsi = dz[last] + w[i] * (dz[last] - dz[prev])


@njit(cache=True, error_model="numpy")
def q_forces(md, Qz, Q):
    """``Q = T^T Qz``: generalized forces on ``q = [theta, Phi]`` from forces on the absolute angles
    ``z`` (the adjoint of :func:`absolute_angles`, O(n_q)). ``Qz`` is overwritten."""
    n, N, w = md[0], md[1], md[2]
    for i in range(n - 1, -1, -1):
        if i + 1 < n:
            g = Qz[i + 1]  # alpha_i+1 = (1 + w) beta_iN - w prev + theta_i+1
            Q[i + 1] = g
            last = n + i * N + N - 1
            prev = last - 1 if N >= 2 else i
            Qz[last] += (1.0 + w[i]) * g
            Qz[prev] -= w[i] * g
        acc_ = Qz[i]
        for j in range(N):
            r = n + i * N + j
            Q[r] = Qz[r]
            acc_ += Qz[r]
        Qz[i] = acc_
    Q[0] = Qz[0]


@njit(cache=True, error_model="numpy")
def tip_state(i, c, s, dbeta, bar_length, tip_last):
    """``(x, y, vx, vy)`` (m, m/s) of the tip of link ``i`` from the bars' ``cos``, ``sin`` and
    angular rates (``ArmModel.tip_states``)."""
    px = 0.0
    py = 0.0
    vx = 0.0
    vy = 0.0
    for m in range(tip_last[i] + 1):
        lc = bar_length[m] * c[m]
        ls = bar_length[m] * s[m]
        px += lc
        py += ls
        vx -= ls * dbeta[m]
        vy += lc * dbeta[m]
    return px, py, vx, vy


@njit(cache=True, error_model="numpy")
def joint_angles(md, y, gam, dgam):
    """The chain's joint angles and rates (see :func:`model_data`) from ``y = [q, dq, ...]``."""
    n, N, w = md[0], md[1], md[2]
    nq = n + n * N
    for i in range(n):
        h = i * (N + 1)
        for j in range(N):
            r = n + i * N + j
            gam[h + 1 + j] = y[r] - (y[r - 1] if j > 0 else 0.0)
            dgam[h + 1 + j] = y[nq + r] - (y[nq + r - 1] if j > 0 else 0.0)
        gam[h] = y[i] + (w[i - 1] * gam[h - 1] if i > 0 else 0.0)
        dgam[h] = y[nq + i] + (w[i - 1] * dgam[h - 1] if i > 0 else 0.0)


@njit(cache=True, error_model="numpy")
def chain_geometry(md, gam, dvec):
    """Each body's far-end offset ``dvec`` (n_q, 2) m from the joint angles ``gam``."""
    n, N, length = md[0], md[1], md[5]
    A = 0.0
    for k in range(n + n * N):
        A += gam[k]
        if length[k] != 0.0:
            dvec[k, 0] = length[k] * math.cos(A)
            dvec[k, 1] = length[k] * math.sin(A)
        else:
            dvec[k, 0] = 0.0
            dvec[k, 1] = 0.0


@njit(cache=True, error_model="numpy")
def articulated(md, dvec, mscale, tip_add, joint_add, IA, Ia, U, D):
    """The backward pass of the articulated-body algorithm over the chain (planar), with the
    bodies' far-end offsets ``dvec`` (:func:`chain_geometry`): the articulated inertia ``IA``
    of every body about its joint (3 x 3 symmetric, stored as ``[00, 01, 02, 11, 12, 22]``),
    what its parent sees of it, ``Ia = IA - U U^T / D``, and ``U = IA s``,
    ``D = s^T IA s + joint_add`` (``s`` the hinge). Inertias are scaled by ``mscale``;
    ``tip_add[i]`` is added to the point coefficient at the tip of link ``i`` and ``joint_add``
    to each joint's ``D`` (the Newton matrices of the implicit integrator: ``m^2 M + m C + K``);
    real or complex. O(n_q)."""
    n, N, mass, rot = md[0], md[1], md[3], md[4]
    nb = n + n * N
    for k in range(nb - 1, -1, -1):
        rx = dvec[k, 0]
        ry = dvec[k, 1]
        px = -ry
        py = rx
        m = mscale * mass[k]
        if (k + 1) % (N + 1) == 0 and k > 0:  # the last bar of link (k + 1) / (N + 1) - 1
            m = m + tip_add[(k + 1) // (N + 1) - 1]
        i00 = m * (rx * rx + ry * ry) + mscale * rot[k]
        i01 = m * px
        i02 = m * py
        i11 = m
        i12 = 0.0 * m
        i22 = m
        if k + 1 < nb:
            c = k + 1
            a00, a01, a02, a11, a12, a22 = Ia[c, 0], Ia[c, 1], Ia[c, 2], Ia[c, 3], Ia[c, 4], Ia[c, 5]
            b0 = a00 + a01 * px + a02 * py
            b1 = a01 + a11 * px + a12 * py
            b2 = a02 + a12 * px + a22 * py
            i00 += b0 + px * b1 + py * b2
            i01 += b1
            i02 += b2
            i11 += a11
            i12 += a12
            i22 += a22
        IA[k, 0], IA[k, 1], IA[k, 2], IA[k, 3], IA[k, 4], IA[k, 5] = i00, i01, i02, i11, i12, i22
        U[k, 0], U[k, 1], U[k, 2] = i00, i01, i02
        d = i00 + joint_add[k]
        D[k] = d
        inv = 1.0 / d
        u0 = i00 * inv
        u1 = i01 * inv
        u2 = i02 * inv
        Ia[k, 0] = i00 - i00 * u0
        Ia[k, 1] = i01 - i00 * u1
        Ia[k, 2] = i02 - i00 * u2
        Ia[k, 3] = i11 - i01 * u1
        Ia[k, 4] = i12 - i01 * u2
        Ia[k, 5] = i22 - i02 * u2


@njit(cache=True, error_model="numpy")
def articulated_solve(md, Om, Q, ext, gravity, Ia, dvec, U, D, pA, cvec, out):
    """The bias and forward passes of the articulated-body algorithm after
    :func:`articulated`: joint accelerations ``out`` for joint forces ``Q``, the bodies'
    angular velocities ``Om`` (their velocity terms), point forces ``ext`` (n_q, 2) on each body's
    far end and gravity along -Y0 on the point masses (both zero for a plain linear solve)."""
    n, N, mass = md[0], md[1], md[3]
    nb = n + n * N
    for k in range(nb - 1, -1, -1):
        rx = dvec[k, 0]
        ry = dvec[k, 1]
        px = -ry
        py = rx
        m = mass[k]
        fx = ext[k, 0]
        fy = ext[k, 1] - m * gravity
        w2 = Om[k] * Om[k]
        p0 = -(rx * fy - ry * fx)
        p1 = -m * w2 * rx - fx
        p2 = -m * w2 * ry - fy
        if k + 1 < nb:
            c = k + 1
            c1 = -w2 * rx  # the child's joint point accelerates inward with the body's rotation
            c2 = -w2 * ry
            cvec[c, 0] = 0.0 * c1
            cvec[c, 1] = c1
            cvec[c, 2] = c2
            g = (Q[c] - pA[c, 0]) / D[c]
            q0 = Ia[c, 1] * c1 + Ia[c, 2] * c2 + pA[c, 0] + U[c, 0] * g
            q1 = Ia[c, 3] * c1 + Ia[c, 4] * c2 + pA[c, 1] + U[c, 1] * g
            q2 = Ia[c, 4] * c1 + Ia[c, 5] * c2 + pA[c, 2] + U[c, 2] * g
            p0 += q0 + px * q1 + py * q2
            p1 += q1
            p2 += q2
        pA[k, 0] = p0
        pA[k, 1] = p1
        pA[k, 2] = p2
    a0 = 0.0 * Q[0]
    a1 = a0
    a2 = a0
    for k in range(nb):
        if k > 0:
            px = -dvec[k - 1, 1]
            py = dvec[k - 1, 0]
            a1 = a1 + px * a0 + cvec[k, 1]
            a2 = a2 + py * a0 + cvec[k, 2]
        else:
            a0 = 0.0 * a0
            a1 = a0
            a2 = a0
        g = (Q[k] - U[k, 0] * a0 - U[k, 1] * a1 - U[k, 2] * a2 - pA[k, 0]) / D[k]
        out[k] = g
        a0 = a0 + g

