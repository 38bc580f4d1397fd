"""RADAU5: the 3-stage Radau IIA collocation method of order 5 (Hairer and Wanner, Solving
ODEs II, sec. IV.8), L-stable, so its step is set by accuracy alone, not by the stiff
springs and damping of short bars, the friction states or the interface springs.

Simplified Newton with the structured Newton matrix (:mod:`fmu_src.kernels.newton`), so
Newton converges linearly, and the error control is what it always is. The constants and
the step-size control (Gustafsson's predictive controller) follow scipy.integrate.Radau (an
independent implementation the tests compare with).
"""
from __future__ import annotations

import math

import numpy as np

from .dynamics import rhs_ws, workspace
from .newton import newton_factor, newton_solve, newton_workspace, structured_jacobian
from .runtime import NOT_FINITE, NOT_POSITIVE_DEFINITE, OK, STEP_UNDERFLOW, TIME_LIMIT, WORK_LIMIT, monotonic, \
    njit, past_deadline

_S6 = 6 ** 0.5
_RC = np.array([(4 - _S6) / 10, (4 + _S6) / 10, 1.0])
_RE = np.array([-13 - 7 * _S6, -13 + 7 * _S6, -1.0]) / 3
_MU_REAL = 3 + 3 ** (2 / 3) - 3 ** (1 / 3)
_MU_COMPLEX = (3 + 0.5 * (3 ** (1 / 3) - 3 ** (2 / 3))) - 0.5j * (3 ** (5 / 6) + 3 ** (7 / 6))
_RT = np.array([[0.09443876248897524, -0.14125529502095421, 0.03002919410514742],
                [0.25021312296533332, 0.20412935229379994, -0.38294211275726192],
                [1.0, 1.0, 0.0]])
_RTI = np.array([[4.17871859155190428, 0.32768282076106237, 0.52337644549944951],
                 [-4.17871859155190428, -0.32768282076106237, 0.47662355450055044],
                 [0.50287263494578682, -2.57192694985560522, 0.59603920482822492]])
_RTI_COMPLEX = _RTI[1] + 1j * _RTI[2]
_RP = np.array([[13 / 3 + 7 * _S6 / 3, -23 / 3 - 22 * _S6 / 3, 10 / 3 + 5 * _S6],
                [13 / 3 - 7 * _S6 / 3, -23 / 3 + 22 * _S6 / 3, 10 / 3 - 5 * _S6],
                [1 / 3, -8 / 3, 10 / 3]])
_NEWTON_MAXITER = 7
_EPS = float(np.finfo(float).eps)


@njit(cache=True, error_model="numpy")
def _collocation(t, y, hs, Z, scale, tol, jd, Fr, Fc, md, u, ws, F, W, ytmp, fr, fc):
    """Simplified Newton on the collocation system from the guess in ``Z`` (3, ny), which
    holds the solution on return. Returns ``(converged, iterations, rate)`` (rate < 0: none)."""
    ny = y.size
    m_real = _MU_REAL / hs
    m_complex = _MU_COMPLEX / hs
    for i in range(3):
        for j in range(ny):
            W[i, j] = _RTI[i, 0] * Z[0, j] + _RTI[i, 1] * Z[1, j] + _RTI[i, 2] * Z[2, j]
    dw_old = -1.0
    rate = -1.0
    converged = False
    k = 0
    while k < _NEWTON_MAXITER:
        for i in range(3):
            for j in range(ny):
                ytmp[j] = y[j] + Z[i, j]
            if not rhs_ws(t + _RC[i] * hs, ytmp, F[i], md, u, ws):
                return False, k + 1, rate
        for j in range(ny):
            if not math.isfinite(F[0, j] + F[1, j] + F[2, j]):
                return False, k + 1, rate
            fr[j] = _RTI[0, 0] * F[0, j] + _RTI[0, 1] * F[1, j] + _RTI[0, 2] * F[2, j] - m_real * W[0, j]
            fc[j] = (_RTI_COMPLEX[0] * F[0, j] + _RTI_COMPLEX[1] * F[1, j] + _RTI_COMPLEX[2] * F[2, j]
                     - m_complex * (W[1, j] + 1j * W[2, j]))
        newton_solve(md, jd, m_real, Fr, fr)
        newton_solve(md, jd, m_complex, Fc, fc)
        s2 = 0.0
        for j in range(ny):
            a = fr[j] / scale[j]
            b = fc[j].real / scale[j]
            c = fc[j].imag / scale[j]
            s2 += a * a + b * b + c * c
        dw = math.sqrt(s2 / (3 * ny))
        if not math.isfinite(dw):
            return False, k + 1, rate
        if dw_old >= 0.0:
            rate = dw / dw_old
        # a correction a thousand times below the tolerance is converged whatever the rate (near
        # round-off the rate is noise, and would reject every step once the step is tiny)
        tiny = dw <= 1e-3 * tol
        if not tiny and rate >= 0.0 and (rate >= 1.0 or rate ** (_NEWTON_MAXITER - k) / (1.0 - rate) * dw > tol):
            break
        for j in range(ny):
            W[0, j] += fr[j]
            W[1, j] += fc[j].real
            W[2, j] += fc[j].imag
        for i in range(3):
            for j in range(ny):
                Z[i, j] = _RT[i, 0] * W[0, j] + _RT[i, 1] * W[1, j] + _RT[i, 2] * W[2, j]
        if tiny or (rate >= 0.0 and rate / (1.0 - rate) * dw < tol):
            converged = True
            break
        dw_old = dw
        k += 1
    return converged, min(k + 1, _NEWTON_MAXITER), rate


@njit(cache=True, error_model="numpy")
def _predict_factor(h, h_old, err, err_old):
    if err_old < 0.0 or h_old < 0.0 or err == 0.0:
        multiplier = 1.0
    else:
        multiplier = h / h_old * (err_old / err) ** 0.25
    if err == 0.0:
        return math.inf
    return min(1.0, multiplier) * err ** -0.25


@njit(cache=True, error_model="numpy")
def _radau_error_norm(e, y, Z, rtol, atol):
    """RMS of the error estimate ``e`` scaled by ``atol + rtol max(|y|, |y_new|)``."""
    s2 = 0.0
    for j in range(y.size):
        sc = atol + max(abs(y[j]), abs(y[j] + Z[2, j])) * rtol
        s2 += (e[j] / sc) ** 2
    return math.sqrt(s2 / y.size)


@njit(cache=True, error_model="numpy")
def radau5_advance(t, h, y0, dt, rtol, atol, md, u, stats, max_steps, wall_time):
    """Integrate from ``t`` over ``h`` (s) with RADAU5; ``dt`` the carried step proposal
    (0: none), at most ``max_steps`` steps (accepted and rejected), for at most ``wall_time``
    seconds (as :func:`dopri5_advance`). The structured Jacobian
    is made afresh at the start of every step (it costs about one right-hand side), so
    nothing but the step proposal is carried between calls. Returns
    ``(status, y, dt_next, t_reached)`` as :func:`dopri5_advance`.
    """
    deadline = monotonic() + wall_time if wall_time < math.inf else math.inf
    ny = y0.size
    ws = workspace(md, stats)
    jd, Fr, Fc = newton_workspace(md)
    t_end = t + h
    eps_t = 1e-12 * max(1.0, abs(t_end))
    y = y0.copy()
    f = np.empty(ny)
    ytmp = np.empty(ny)
    ftmp = np.empty(ny)
    if not rhs_ws(t, y, f, md, u, ws):
        return NOT_POSITIVE_DEFINITE, y0.copy(), dt, t
    if not (dt > 0.0) or dt > h:
        dt = h
    Z = np.zeros((3, ny))
    F = np.empty((3, ny))
    W = np.empty((3, ny))
    fr = np.empty(ny)
    fc = np.empty(ny, dtype=np.complex128)
    scale = np.empty(ny)
    Q = np.zeros((ny, 3))  # collocation polynomial of the last step (predictor)
    y_old = np.empty(ny)
    have_sol = False
    t_old = t
    h_prev = 1.0
    h_old = -1.0
    err_old = -1.0
    newton_tol = max(10 * _EPS / rtol, min(0.03, rtol ** 0.5))
    n_iter = 0
    rate = -1.0
    err = 0.0
    safety = 0.9
    n_taken = 0
    while t < t_end:
        structured_jacobian(y, md, u, jd)
        stats[3] += 1
        lu_h = -1.0  # the step the factors were made for (< 0: none)
        accepted = False
        rejected = False
        n_fail = 0
        while not accepted:
            if dt < 1e-14 * max(1.0, abs(t)) or n_fail > 60:
                return STEP_UNDERFLOW, y0.copy(), dt, t
            if n_taken >= max_steps:
                return WORK_LIMIT, y0.copy(), dt, t
            if past_deadline(deadline, n_taken):
                return TIME_LIMIT, y0.copy(), dt, t
            n_taken += 1
            # land on t_end in equal steps no longer than dt (no sliver of a last step: at a
            # tiny step the Newton corrections drown in round-off)
            n_sub = math.ceil((t_end - t) / dt * (1.0 - 1e-12))
            if n_sub <= 1:
                t_new = t_end
            else:
                t_new = t + (t_end - t) / n_sub
            hs = t_new - t
            if have_sol:  # the last step's collocation polynomial, extrapolated
                for i in range(3):
                    x = (t + hs * _RC[i] - t_old) / h_prev
                    for j in range(ny):
                        Z[i, j] = y_old[j] + Q[j, 0] * x + Q[j, 1] * x * x + Q[j, 2] * x * x * x - y[j]
            else:  # first step of the call: the explicit Euler line through the stages
                for i in range(3):
                    for j in range(ny):
                        Z[i, j] = _RC[i] * hs * f[j]
            for j in range(ny):
                scale[j] = atol + abs(y[j]) * rtol
            converged = False
            if lu_h != hs:
                stats[4] += 1
                if newton_factor(md, jd, _MU_REAL / hs, Fr) and newton_factor(md, jd, _MU_COMPLEX / hs, Fc):
                    lu_h = hs
                else:
                    lu_h = -1.0
            if lu_h == hs:
                converged, n_iter, rate = _collocation(t, y, hs, Z, scale, newton_tol, jd, Fr, Fc, md, u, ws,
                                                       F, W, ytmp, fr, fc)
                stats[5] += n_iter
                if not converged:
                    stats[6] += 1
            if not converged:
                dt = 0.5 * hs
                n_fail += 1
                stats[2] += 1
                continue
            # error estimate (3rd-order embedded formula, filtered through the real factor)
            for j in range(ny):
                ze = (Z[0, j] * _RE[0] + Z[1, j] * _RE[1] + Z[2, j] * _RE[2]) / hs
                fr[j] = f[j] + ze
                ftmp[j] = ze
            newton_solve(md, jd, _MU_REAL / hs, Fr, fr)
            err = _radau_error_norm(fr, y, Z, rtol, atol)
            safety = 0.9 * (2 * _NEWTON_MAXITER + 1) / (2 * _NEWTON_MAXITER + n_iter)
            if rejected and err > 1.0:
                for j in range(ny):
                    ytmp[j] = y[j] + fr[j]
                if rhs_ws(t, ytmp, F[0], md, u, ws):
                    for j in range(ny):
                        fr[j] = F[0, j] + ftmp[j]
                    newton_solve(md, jd, _MU_REAL / hs, Fr, fr)
                    err = _radau_error_norm(fr, y, Z, rtol, atol)
            if not math.isfinite(err):
                err = math.inf
            if err > 1.0:
                factor = _predict_factor(hs, h_old, err, err_old)
                dt = hs * max(0.2, safety * factor)
                rejected = True
                n_fail += 1
                stats[2] += 1
            else:
                accepted = True
                stats[1] += 1
        factor = min(10.0, safety * _predict_factor(hs, h_old, err, err_old))
        # the collocation polynomial of this step, for the next step's predictor
        for j in range(ny):
            y_old[j] = y[j]
            for c in range(3):
                Q[j, c] = Z[0, j] * _RP[0, c] + Z[1, j] * _RP[1, c] + Z[2, j] * _RP[2, c]
            y[j] = y[j] + Z[2, j]
        have_sol = True
        t_old = t
        h_prev = hs
        last = t_new == t_end
        t = t_new
        if not rhs_ws(t, y, f, md, u, ws):
            return NOT_POSITIVE_DEFINITE, y0.copy(), dt, t
        h_old = hs
        err_old = err
        # a last step shortened to land on t_end says little about the step size
        if not last or factor < 1.0 or hs >= dt:
            dt = hs * factor
    for j in range(ny):
        if not math.isfinite(y[j]):
            return NOT_FINITE, y0.copy(), dt, t
    return OK, y, dt, t
