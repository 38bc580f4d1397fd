"""DOPRI5: the explicit Dormand-Prince 5(4) pair with the step-size control of the numpy
twin ``PlantSimulator._dopri5`` (:mod:`fmu_src.plant`), a whole communication step in one
call. The tests hold the two to the same steps."""
from __future__ import annotations

import math

import numpy as np

from .dynamics import rhs_ws, workspace
from .runtime import NOT_FINITE, NOT_POSITIVE_DEFINITE, OK, STEP_UNDERFLOW, TIME_LIMIT, WORK_LIMIT, monotonic, \
    njit, past_deadline

# Dormand-Prince 5(4) (Hairer, Norsett, Wanner, Solving ODEs I, table 5.2), shared with the
# numpy twin in fmu_src.plant: nodes DP_C, stages DP_A (row s: the weights of stages < s),
# 5th-order weights DP_B (= DP_A[6], first same as last), error weights DP_E.
DP_C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0, 1.0])
DP_A = np.zeros((7, 7))
for _s, _row in enumerate([[], [1 / 5], [3 / 40, 9 / 40], [44 / 45, -56 / 15, 32 / 9],
                           [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729],
                           [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656],
                           [35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84]]):
    DP_A[_s, :len(_row)] = _row
DP_B = DP_A[6].copy()
DP_E = DP_B - np.array([5179 / 57600, 0.0, 7571 / 16695, 393 / 640, -92097 / 339200, 187 / 2100, 1 / 40])


@njit(cache=True, error_model="numpy")
def dopri5_advance(t, h, y0, dt, rtol, atol, md, u, stats, max_steps, wall_time):
    """Integrate from ``t`` over ``h`` (s) with the carried step proposal ``dt`` (0: none),
    taking at most ``max_steps`` steps (accepted and rejected), and stopping (``TIME_LIMIT``)
    once it has computed for ``wall_time`` seconds (``inf``: never; the clock starts here, so a
    first call's compilation or cache load does not count).

    Returns ``(status, y, dt_next, t_reached)``: on failure ``y`` is the input state
    and ``t_reached`` where the integration stopped. Step-size control as
    ``PlantSimulator._dopri5``. Counts are added to ``stats`` (:data:`STATS`).
    """
    deadline = monotonic() + wall_time if wall_time < math.inf else math.inf
    ny = y0.size
    k = np.zeros((7, ny))
    t_end = t + h
    y = y0.copy()
    ytmp = np.empty(ny)
    ws = workspace(md, stats)
    if not (dt > 0.0) or dt > h:
        dt = h
    if not rhs_ws(t, y, k[0], md, u, ws):
        return NOT_POSITIVE_DEFINITE, y0.copy(), dt, t
    n_reject = 0
    n_taken = 0
    eps = 1e-12 * max(1.0, abs(t_end))
    while t < t_end:
        if n_taken >= max_steps:
            return WORK_LIMIT, y0.copy(), dt, t
        if past_deadline(deadline, n_taken):
            return TIME_LIMIT, y0.copy(), dt, t
        n_taken += 1
        last = t + dt >= t_end - eps
        step = t_end - t if last else dt
        for st in range(1, 7):
            for j in range(ny):
                acc_ = 0.0
                for r in range(st):
                    acc_ += DP_A[st, r] * k[r, j]
                ytmp[j] = y[j] + step * acc_
            if not rhs_ws(t + DP_C[st] * step, ytmp, k[st], md, u, ws):
                return NOT_POSITIVE_DEFINITE, y0.copy(), dt, t
        # ytmp is now the 5th-order solution (stage 7 is evaluated at it: FSAL)
        err2 = 0.0
        for j in range(ny):
            e = 0.0
            for r in range(7):
                e += DP_E[r] * k[r, j]
            sc = atol + rtol * max(abs(y[j]), abs(ytmp[j]))
            x = step * e / sc
            err2 += x * x
        err = math.sqrt(err2 / ny)
        if not math.isfinite(err):
            err = math.inf
        if err <= 1.0:
            stats[1] += 1
            n_reject = 0
            t = t_end if last else t + step
            for j in range(ny):
                y[j] = ytmp[j]
                k[0, j] = k[6, j]
            factor = 5.0 if err == 0.0 else min(5.0, max(0.2, 0.9 * err ** -0.2))
            # a last step shortened to land on t_end says little about the step size
            if not last or factor < 1.0 or step >= dt:
                dt = step * factor
        else:
            stats[2] += 1
            n_reject += 1  # in a row
            if n_reject > 100 or step < 1e-14 * max(1.0, abs(t)):
                return STEP_UNDERFLOW, y0.copy(), dt, t
            dt = step * (max(0.1, 0.9 * err ** -0.2) if math.isfinite(err) else 0.1)
    for j in range(ny):
        if not math.isfinite(y[j]):
            return NOT_FINITE, y0.copy(), dt, t
    return OK, y, dt, t
