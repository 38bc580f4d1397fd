"""BDF5: the variable-order (1 to 5), quasi-constant step numerical differentiation formulas
of Shampine and Reichelt (the MATLAB ODE suite's ode15s; scipy.integrate.BDF, whose control
this follows and which the tests compare with).

One implicit stage per step, so a step costs about two right-hand sides and two real solves
with the structured Newton matrix (:mod:`fmu_src.kernels.newton`; RADAU5 needs about seven
and complex solves): the cheapest way through a chain whose stiffness grows like N^2. Its
history (the backward differences of the solution) is carried from one communication step to
the next, in ``carry``: a multistep method that restarted at every communication point would
spend its steps climbing back to order 5.
"""
from __future__ import annotations

import math

import numpy as np

from .dynamics import rhs_ws, workspace
from .newton import newton_factor, newton_solve, newton_workspace, structured_jacobian
from .runtime import NOT_FINITE, NOT_POSITIVE_DEFINITE, OK, STEP_UNDERFLOW, TIME_LIMIT, WORK_LIMIT, monotonic, \
    njit, past_deadline

_EPS = float(np.finfo(float).eps)
_BDF_MAX_ORDER = 5
_BDF_NEWTON_MAXITER = 4
_BDF_KAPPA = np.array([0.0, -0.1850, -1 / 9, -0.0823, -0.0415, 0.0])
_BDF_GAMMA = np.concatenate((np.zeros(1), np.cumsum(1.0 / np.arange(1, _BDF_MAX_ORDER + 1))))
_BDF_ALPHA = (1.0 - _BDF_KAPPA) * _BDF_GAMMA
_BDF_ERROR_CONST = _BDF_KAPPA * _BDF_GAMMA + 1.0 / np.arange(1, _BDF_MAX_ORDER + 2)
#: Layout of the carried history: ``[valid, order, h_next (s), h_D (s), n_equal_steps]``, then
#: the differences ``D`` (MAX_ORDER + 3, ny) at spacing ``h_D``.
BDF_HEADER = 5


def bdf_carry_size(ny: int) -> int:
    """Length of the float64 array that carries BDF5's history for a state of ``ny`` values."""
    return BDF_HEADER + (_BDF_MAX_ORDER + 3) * ny


def bdf_carry_problem(carry, ny: int):
    """What is wrong with a BDF5 history ``carry`` for a state of ``ny`` values (a message), or
    None if it can be continued: the layout of :func:`bdf_carry_size`, finite, an order 1..5,
    positive step sizes, a whole count of equal steps."""
    carry = np.asarray(carry, dtype=float)
    if carry.shape != (bdf_carry_size(ny),):
        return f"has {carry.size} values, a history for this plant has {bdf_carry_size(ny)}"
    if not np.all(np.isfinite(carry)):
        return "holds a value that is not finite"
    if carry[0] == 0.0:
        return None
    order, h_next, h_D, n_equal = carry[1:BDF_HEADER]
    if carry[0] != 1.0 or order not in range(1, _BDF_MAX_ORDER + 1) or not (h_next > 0 and h_D > 0) \
            or n_equal != int(n_equal) or n_equal < 0:
        return "has a damaged header (order, step sizes)"
    return None


@njit(cache=True, error_model="numpy")
def _bdf_change_D(D, order, factor, R, U, RU, tmp):
    """Rescale the differences ``D`` to the step ``factor`` times the current one
    (scipy.integrate._ivp.bdf.change_D, in place)."""
    k = order + 1
    for which in range(2):
        M = R if which == 0 else U
        f = factor if which == 0 else 1.0
        for j in range(k):
            M[0, j] = 1.0
        for i in range(1, k):
            M[i, 0] = 0.0
            for j in range(1, k):
                M[i, j] = M[i - 1, j] * (i - 1 - f * j) / i
    for i in range(k):
        for j in range(k):
            s = 0.0
            for l in range(k):
                s += R[i, l] * U[l, j]
            RU[i, j] = s
    ny = D.shape[1]
    for c in range(ny):
        for j in range(k):
            s = 0.0
            for i in range(k):
                s += RU[i, j] * D[i, c]
            tmp[j] = s
        for j in range(k):
            D[j, c] = tmp[j]


@njit(cache=True, error_model="numpy")
def _rms(v, scale):
    s2 = 0.0
    for j in range(v.size):
        x = v[j] / scale[j]
        s2 += x * x
    return math.sqrt(s2 / v.size)


@njit(cache=True, error_model="numpy")
def bdf5_advance(t, h, y0, carry, rtol, atol, md, u, stats, max_steps, wall_time):
    """Integrate from ``t`` over ``h`` (s) with BDF5, at most ``max_steps`` steps (accepted and
    rejected) and for at most ``wall_time`` seconds (as ``dopri5_advance``), continuing the
    history in ``carry`` (:func:`bdf_carry_size`; its first entry 0: none, start at order 1)
    if it belongs to ``y0``. On success ``carry`` holds the history at
    ``t + h``; on failure it is unchanged. Returns ``(status, y, t_reached)``; on failure ``y``
    is the input state. Steps are made to land on ``t + h``: the inputs change there.
    """
    deadline = monotonic() + wall_time if wall_time < math.inf else math.inf
    ny = y0.size
    K = _BDF_MAX_ORDER + 3
    ws = workspace(md, stats)
    jd, Fr, Fc = newton_workspace(md)
    D = np.empty((K, ny))
    valid = carry[0] == 1.0
    if valid:
        for i in range(K):
            for j in range(ny):
                D[i, j] = carry[BDF_HEADER + i * ny + j]
        for j in range(ny):  # the history must end in this very state
            if D[0, j] != y0[j]:
                valid = False
                break
    f = np.empty(ny)
    if not valid and not rhs_ws(t, y0, f, md, u, ws):  # (a history needs no derivative here)
        return NOT_POSITIVE_DEFINITE, y0.copy(), t
    scale = np.empty(ny)
    for j in range(ny):
        scale[j] = atol + rtol * abs(y0[j])
    if valid:
        order = int(carry[1])
        h_next = carry[2]
        h_D = carry[3]
        n_equal = int(carry[4])
    else:
        # Hairer's initial step (scipy's select_initial_step, order 1)
        d0 = _rms(y0, scale)
        d1 = _rms(f, scale)
        h0 = 1e-6 if d0 < 1e-5 or d1 < 1e-5 else 0.01 * d0 / d1
        h0 = min(h0, h)
        y1 = y0 + h0 * f
        f1 = np.empty(ny)
        if not rhs_ws(t + h0, y1, f1, md, u, ws):
            return NOT_POSITIVE_DEFINITE, y0.copy(), t
        for j in range(ny):
            f1[j] -= f[j]
        d2 = _rms(f1, scale) / h0
        if d1 <= 1e-15 and d2 <= 1e-15:
            h1 = max(1e-6, h0 * 1e-3)
        else:
            h1 = (0.01 / max(d1, d2)) ** 0.5
        # Hairer's estimate is made for explicit methods: on a finely divided chain released from
        # a large bend its second derivative is that of the stiffest modes (|lambda|^2 f), which
        # an L-stable order-1 step does not need to follow, and the estimate falls below the
        # smallest step (1e-18 s at 2 x 256 bars released from 0.02 rad per spring). The error
        # test, not this guess, then sets the step: it starts no shorter than 1e-6 of the interval.
        h_next = max(min(100 * h0, h1), 1e-6 * h)
        order = 1
        n_equal = 0
        h_D = h_next
        D[:, :] = 0.0
        for j in range(ny):
            D[0, j] = y0[j]
            D[1, j] = f[j] * h_D
    R = np.empty((K, K))
    Uc = np.empty((K, K))
    RU = np.empty((K, K))
    tmpk = np.empty(K)
    y_pred = np.empty(ny)
    y_new = np.empty(ny)
    psi = np.empty(ny)
    d = np.empty(ny)
    b = np.empty(ny)
    newton_tol = max(10 * _EPS / rtol, min(0.03, rtol ** 0.5))
    t_end = t + h
    eps_t = 1e-12 * max(1.0, abs(t_end))
    lu_c = -1.0  # the c = h / alpha[order] the factors were made for (< 0: none)
    lu_step = 0
    crate = -1.0  # the last contraction rate of Newton with these factors (< 0: none measured)
    n_taken = 0
    while t < t_end - eps_t:
        # land on t_end in equal steps no longer than h_next
        r = t_end - t
        n_sub = math.ceil(r / h_next * (1.0 - 1e-12))
        hs = r / max(1, n_sub)
        accepted = False
        while not accepted:
            # too short to be resolved next to t; near t = 0 the initial layer of the fastest,
            # overdamped modes of a finely divided chain needs steps below 1e-14 s at tight
            # tolerances (2 x 256 bars released from a large bend, tolerance 1e-10), so the floor
            # is relative to t, with an absolute one far below
            if hs < 1e-14 * abs(t) or hs < 1e-20:
                return STEP_UNDERFLOW, y0.copy(), t
            if n_taken >= max_steps:
                return WORK_LIMIT, y0.copy(), t
            if past_deadline(deadline, n_taken):
                return TIME_LIMIT, y0.copy(), t
            n_taken += 1
            # landing on t_end in equal steps computes the same step again, r / n_sub, to within
            # rounding: rescaling the history by a factor of 1 + 1e-16 changes nothing, and skipping
            # it saved 3 to 19 % of the plant FMU's CPU time on bench_scale's release cases (2 x 16
            # and 2 x 64 bars); the history then stays at the spacing it was made for, within 1e-12
            # of the step taken
            if abs(hs - h_D) > 1e-12 * h_D:
                _bdf_change_D(D, order, hs / h_D, R, Uc, RU, tmpk)
                h_D = hs
            t_new = t_end if n_sub <= 1 else t + hs
            for j in range(ny):
                acc_ = 0.0
                for i in range(order + 1):
                    acc_ += D[i, j]
                y_pred[j] = acc_
                s = 0.0
                for i in range(1, order + 1):
                    s += D[i, j] * _BDF_GAMMA[i]
                psi[j] = s / _BDF_ALPHA[order]
                scale[j] = atol + rtol * abs(acc_)
            c = hs / _BDF_ALPHA[order]
            m = 1.0 / c
            converged = False
            n_iter = 0
            fresh = False
            for attempt in range(2):
                # the factors are kept while c stays within 30 % of theirs and for at most 20 steps
                # (CVODE's rules): Newton then converges a little slower, to the same solution
                if lu_c < 0.0 or abs(c / lu_c - 1.0) > 0.3 or n_taken - lu_step > 20 or attempt == 1:
                    # the structured Jacobian is about one right-hand side: made afresh with every factorization
                    structured_jacobian(y_pred, md, u, jd)
                    stats[3] += 1
                    stats[4] += 1
                    fresh = True
                    if not newton_factor(md, jd, m, Fr):
                        lu_c = -1.0
                        break
                    lu_c = c
                    lu_step = n_taken
                m_lu = 1.0 / lu_c
                # simplified Newton on y = y_pred + d, d = c f(t_new, y) - psi (scipy's solve_bdf_system)
                for j in range(ny):
                    y_new[j] = y_pred[j]
                    d[j] = 0.0
                dy_old = -1.0
                converged = False
                for k in range(_BDF_NEWTON_MAXITER):
                    n_iter = k + 1
                    if not rhs_ws(t_new, y_new, b, md, u, ws):
                        break
                    finite = True
                    for j in range(ny):
                        # (I - c J) dy = c f - psi - d, as (m I - J) dy = m (c f - psi - d), m = 1 / c of the factors
                        b[j] = m_lu * (c * b[j] - psi[j] - d[j])
                        if not math.isfinite(b[j]):
                            finite = False
                    if not finite:
                        break
                    newton_solve(md, jd, m_lu, Fr, b)
                    dy = _rms(b, scale)
                    if not math.isfinite(dy):
                        break
                    rate = dy / dy_old if dy_old > 0.0 else -1.0
                    if rate >= 0.0:
                        crate = rate
                    tiny = dy <= 1e-3 * newton_tol  # converged whatever the rate (see fmu_src.kernels.radau5)
                    if not tiny and rate >= 0.0 and (
                            rate >= 1.0 or rate ** (_BDF_NEWTON_MAXITER - k) / (1.0 - rate) * dy > newton_tol):
                        break
                    for j in range(ny):
                        y_new[j] += b[j]
                        d[j] += b[j]
                    # the first correction is judged by the contraction Newton showed on the steps
                    # before (CVODE's rule): from a close predictor, one right-hand side per step
                    # instead of two; a rate that was not below 1 says nothing, and a second
                    # iteration decides
                    first = (k == 0 and 0.0 <= crate < 1.0
                             and crate / (1.0 - crate) * dy < newton_tol)
                    if tiny or first or (rate >= 0.0 and rate / (1.0 - rate) * dy < newton_tol):
                        converged = True
                        break
                    dy_old = dy
                stats[5] += n_iter
                if not converged:
                    stats[6] += 1
                if converged or fresh:
                    break
            if not converged:
                stats[2] += 1
                h_next = 0.5 * hs
                n_equal = 0
                lu_c = -1.0
                r = t_end - t
                n_sub = math.ceil(r / h_next * (1.0 - 1e-12))
                hs = r / max(1, n_sub)
                continue
            safety = 0.9 * (2 * _BDF_NEWTON_MAXITER + 1) / (2 * _BDF_NEWTON_MAXITER + n_iter)
            for j in range(ny):
                scale[j] = atol + rtol * abs(y_new[j])
                b[j] = _BDF_ERROR_CONST[order] * d[j]
            err = _rms(b, scale)
            if not math.isfinite(err):
                err = math.inf
            if err > 1.0:
                stats[2] += 1
                factor = max(0.2, safety * err ** (-1.0 / (order + 1)))
                h_next = hs * factor
                n_equal = 0
                r = t_end - t
                n_sub = math.ceil(r / h_next * (1.0 - 1e-12))
                hs = r / max(1, n_sub)
            else:
                accepted = True
        stats[1] += 1
        n_equal += 1
        t = t_new
        # the differences of the new interpolating polynomial (scipy: D^{j+1} y_n = D^j y_n - D^j y_n-1)
        for j in range(ny):
            D[order + 2, j] = d[j] - D[order + 1, j]
            D[order + 1, j] = d[j]
        for i in range(order, -1, -1):
            for j in range(ny):
                D[i, j] += D[i + 1, j]
        if n_equal < order + 1:
            continue
        # order and step for what follows, from the error estimates of orders order -1, +0, +1
        e_m = math.inf
        e_p = math.inf
        if order > 1:
            for j in range(ny):
                b[j] = _BDF_ERROR_CONST[order - 1] * D[order, j]
            e_m = _rms(b, scale)
        if order < _BDF_MAX_ORDER:
            for j in range(ny):
                b[j] = _BDF_ERROR_CONST[order + 1] * D[order + 2, j]
            e_p = _rms(b, scale)
        best = -1.0
        delta = 0
        for k, e in ((-1, e_m), (0, err), (1, e_p)):
            fk = math.inf if e == 0.0 else (0.0 if e == math.inf else e ** (-1.0 / (order + 1 + k)))
            if fk > best:
                best = fk
                delta = k
        order += delta
        h_next = hs * min(10.0, safety * best)
        n_equal = 0
    for j in range(ny):
        if not math.isfinite(D[0, j]):
            return NOT_FINITE, y0.copy(), t
    carry[0] = 1.0
    carry[1] = order
    carry[2] = h_next
    carry[3] = h_D
    carry[4] = n_equal
    for i in range(K):
        for j in range(ny):
            carry[BDF_HEADER + i * ny + j] = D[i, j]
    return OK, D[0].copy(), t
