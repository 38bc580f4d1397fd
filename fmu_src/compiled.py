"""The plant's right-hand side, its DOPRI5 and RADAU5 step integrators, its ledger terms
and the controller's law, compiled with numba.

Why: a communication step of the interface system (issue 6) is integrated with
hundreds of right-hand sides (about 340 per 1e-2 s at tolerance 1e-8: the chain's
highest modes set the step, and while a joint slides so does its friction state,
eq. 12, which relaxes at ``k_f |dtheta| / tau_L``, up to 3e4 1/s), and in numpy each
one costs tens of microseconds of call overhead for a 10 x 10 system. Here the
same equations are plain loops, compiled once (``cache=True`` keeps the machine
code in ``__pycache__``), and a whole communication step is one call.

These are the equations of :meth:`fmu_src.model.ArmModel.forward_dynamics`,
:func:`fmu_src.friction.friction_terms` and :meth:`fmu_src.plant.PlantSimulator.rhs`,
term for term, and the step-size control of ``PlantSimulator._dopri5``; the tests
hold them equal to round-off. Without numba (``AVAILABLE`` false) or with
``FLEXARM_COMPILED=0`` in the environment the plant uses the numpy path.

The model is passed as the tuple made by :func:`model_data`, the held inputs as
the tuple made by :func:`input_data`; the state layout is the plant's
(``y = [q, dq, tau_f, W_in, W_damp, W_fric, W_if_ref, W_if_damp]``).
"""
from __future__ import annotations

import hashlib
import math
import os

import numpy as np


def _no_jit(*args, **kwargs):
    """Stands in for ``numba.njit``: the functions stay plain Python (and unused)."""
    return (lambda f: f) if not args or not callable(args[0]) else args[0]


def cache_dir() -> str:
    """Where the machine code of this module's kernels is kept: a folder named by the hash
    of this file's content, under ``$NUMBA_CACHE_DIR`` if set, else the user's cache
    (``$XDG_CACHE_HOME`` or ``~/.cache``) ``/flexarm/numba``.

    numba keys its cache on the source file's path, and an FMU carries its own copy of
    ``fmu_src`` that every host extracts to a new folder: each instantiation in a tool
    that had not imported flexarm itself compiled the kernels again (measured: 1.4 s at
    instantiation and 3.4 s at the first step for the plant, 1.7 s for the controller).
    Keyed by content, every identical copy shares one cache."""
    with open(__file__, "rb") as fh:
        digest = hashlib.sha256(fh.read()).hexdigest()[:20]
    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "flexarm", "numba")
    return os.path.join(base, digest)


def _use_content_addressed_cache(numba_caching) -> bool:
    """Put :func:`cache_dir` first among numba's cache locators, for this file's functions
    only. It uses numba's locator interface (``numba.core.caching``), which is not public:
    if it is not there, or the folder is not writable, numba keeps its own locators."""
    impl = getattr(numba_caching, "CacheImpl", None) or getattr(numba_caching, "_CacheImpl", None)
    base = getattr(numba_caching, "_CacheLocator", None)
    mixin = getattr(numba_caching, "_SourceFileBackedLocatorMixin", None)
    path = cache_dir()
    if impl is None or base is None or mixin is None or not os.path.isabs(path):
        return False  # (a relative path: no home folder; numba's own locators know what to do)
    this_file = os.path.abspath(__file__)

    class ContentAddressedLocator(mixin, base):
        def __init__(self, py_func, py_file):
            self._py_file = py_file
            self._lineno = py_func.__code__.co_firstlineno

        def get_cache_path(self):
            return path

        @classmethod
        def from_function(cls, py_func, py_file):
            if os.path.abspath(py_file) != this_file:
                return None
            return super().from_function(py_func, py_file)  # None if the folder is not writable

    impl._locator_classes.insert(0, ContentAddressedLocator)
    return True


# numba is a dependency, but the model must still run where it cannot be imported;
# with FLEXARM_COMPILED=0 it is not even imported.
AVAILABLE = os.environ.get("FLEXARM_COMPILED", "1") != "0"
njit = _no_jit
if AVAILABLE:
    try:
        import numba
        njit = numba.njit
    except ImportError:  # pragma: no cover - exercised only without numba
        AVAILABLE = False
if AVAILABLE:
    try:
        from numba.core import caching as _numba_caching
        _use_content_addressed_cache(_numba_caching)
    except Exception:  # noqa: BLE001 - numba's own cache locations still work
        pass

#: Status codes of :func:`dopri5_advance` and :func:`radau5_advance`; ``WORK_LIMIT``: the
#: step budget (``max_steps``, accepted and rejected steps) ran out before the end.
OK, STEP_UNDERFLOW, NOT_POSITIVE_DEFINITE, NOT_FINITE, WORK_LIMIT = 0, 1, 2, 3, 4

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


def model_data(model, params):
    """Constants of one :class:`~fmu_src.model.ArmModel` as the kernels take them (a tuple)."""
    f = lambda a: np.ascontiguousarray(np.asarray(a, float))  # noqa: E731
    return (int(model.n_links), int(model.n_segments), f(model.T), f(model.T_inv), f(model._DTz),
            f(model._Ez), f(model._DPhi), f(model.spring_b), f(model.spring_c), f(model.G),
            f(model._Mz_const), f(model._lS), f(model.bar_length),
            np.ascontiguousarray(model.tip_point - 1, dtype=np.int64), float(params.gravity),
            f(params.tau_S), f(params.tau_C), f(params.v_s), f(params.k_f))


def input_data(inputs, n_links):
    """Held :class:`~fmu_src.plant.PlantInputs` as the kernels take them (a tuple)."""
    f = lambda a: np.ascontiguousarray(np.asarray(a, float))  # noqa: E731
    itf = inputs.interface
    z2 = np.zeros((n_links, 2))
    if itf is not None and itf.active():
        on, K, C, t0, a0, v0, acc = True, f(itf.K), f(itf.C), float(itf.t0), f(itf.a0), f(itf.v0), f(itf.acc)
        if itf.offset is not None and itf.h_offset > 0.0:
            off, t_off, h_off = f(itf.offset), float(itf.t_offset), float(itf.h_offset)
        else:
            off, t_off, h_off = z2, 0.0, 0.0
    else:
        z = np.zeros(n_links)
        on, K, C, t0, a0, v0, acc, off, t_off, h_off = False, z, z, 0.0, z2, z2, z2, z2, 0.0, 0.0
    return (f(inputs.tau), f(np.ravel(inputs.M)), f(inputs.F_tip), on, K, C, t0, a0, v0, acc, off, t_off, h_off)


@njit(cache=True, error_model="numpy")
def _cholesky_solve(A, b):
    """Solve ``A x = b`` in place for a symmetric positive definite ``A`` given by its lower
    triangle (lower Cholesky, overwriting it, with the reciprocals of the pivots on the
    diagonal: multiplications instead of divisions); ``b`` becomes ``x``. Returns False if
    ``A`` is not positive definite."""
    n = A.shape[0]
    for j in range(n):
        d = A[j, j]
        for k in range(j):
            d -= A[j, k] * A[j, k]
        if not d > 0.0:  # also catches NaN
            return False
        inv = 1.0 / math.sqrt(d)
        A[j, j] = inv
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s * inv
    for i in range(n):  # L z = b
        s = b[i]
        for k in range(i):
            s -= A[i, k] * b[k]
        b[i] = s * A[i, i]
    for i in range(n - 1, -1, -1):  # L^T x = z
        s = b[i]
        for k in range(i + 1, n):
            s -= A[k, i] * b[k]
        b[i] = s * A[i, i]
    return True


#: Entries of the ``stats`` counters (int64, length 5) the integrators accumulate into.
STATS = ("rhs", "steps", "rejected", "jacobians", "factorizations")


@njit(cache=True, error_model="numpy")
def workspace(md, stats):
    """Scratch arrays of :func:`rhs` (allocated once per integration, not per call), and the
    counters ``stats`` (see :data:`STATS`)."""
    n = md[0]
    nq = md[2].shape[0]
    B = nq - n
    return (np.empty(nq), np.empty(nq), np.empty(B), np.empty(B), np.empty(B), np.empty(B), np.empty(B),
            np.empty(n), np.empty(nq), np.empty((nq, nq)), np.empty(n), np.empty(n), stats)


@njit(cache=True, error_model="numpy")
def _absolute_angles(T, y, z, dz):
    """``z = T q`` and ``dz = T dq`` (rad, rad/s) from the state ``y = [q, dq, ...]``."""
    nq = T.shape[0]
    for r in range(nq):
        s1 = 0.0
        s2 = 0.0
        for k in range(nq):
            s1 += T[r, k] * y[k]
            s2 += T[r, k] * y[nq + k]
        z[r] = s1
        dz[r] = s2


@njit(cache=True, error_model="numpy")
def _tip_state(i, c, s, dbeta, bar_length, tip_last):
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
def rhs(t, y, out, md, u):
    """``out = dy/dt`` at ``(t, y)`` with held inputs ``u``; False if the mass matrix is not
    positive definite. Same equations as ``PlantSimulator.rhs``."""
    return _rhs(t, y, out, md, u, workspace(md, np.zeros(5, np.int64)))


@njit(cache=True, error_model="numpy")
def _rhs(t, y, out, md, u, ws):
    (n, N, T, T_inv, DTz, Ez, DPhi, spring_b, spring_c, G, Mz_const, lS, bar_length, tip_last,
     gravity, tau_S, tau_C, v_s, k_f) = md
    tau, Mflat, F_tip, itf_on, K, C, t0, a0, v0, acc, off, t_off, h_off = u
    z, dz, c, s, phi, dphi, moment, joint, b, Mz, fx, fy, stats = ws
    stats[0] += 1
    nq = T.shape[0]
    B = nq - n
    iw = 2 * nq + n
    _absolute_angles(T, y, z, dz)
    for m in range(B):
        c[m] = math.cos(z[n + m])
        s[m] = math.sin(z[n + m])
    dbeta = dz[n:]
    # spring angles and rates, phi = D_Phi Phi
    for r in range(B):
        s1 = 0.0
        s2 = 0.0
        for k in range(B):
            s1 += DPhi[r, k] * y[n + k]
            s2 += DPhi[r, k] * y[nq + n + k]
        phi[r] = s1
        dphi[r] = s2
    P_in = 0.0
    P_damp = 0.0
    for r in range(B):
        cd = spring_c[r] * dphi[r]
        moment[r] = Mflat[r] - spring_b[r] * math.sin(phi[r]) - cd
        P_in += Mflat[r] * dphi[r]
        P_damp += cd * dphi[r]
    for i in range(n):
        joint[i] = tau[i] - y[2 * nq + i]  # friction acts as -tau_f, not counted as input work
        P_in += tau[i] * y[nq + i]
    for r in range(nq):
        s1 = 0.0
        for k in range(B):
            s1 += DTz[r, k] * moment[k]
        for k in range(n):
            s1 += Ez[r, k] * joint[k]
        b[r] = s1
    if gravity != 0.0:
        for m in range(B):
            b[n + m] -= gravity * lS[m] * c[m]
    if F_tip[0] != 0.0 or F_tip[1] != 0.0:
        for m in range(B):  # every bar is inboard of the last tip
            fz = bar_length[m] * (c[m] * F_tip[1] - s[m] * F_tip[0])
            b[n + m] += fz
            P_in += fz * dbeta[m]
    # interface springs: dead forces on every link tip, counted as input work
    P_ref = 0.0
    P_ifd = 0.0
    if itf_on:
        d = t - t0
        fade = 1.0 - (t - t_off) / h_off if h_off > 0.0 else 0.0  # InterfaceSprings.offset
        dfade = -1.0 / h_off if h_off > 0.0 else 0.0
        for i in range(n):
            px, py, vx, vy = _tip_state(i, c, s, dbeta, bar_length, tip_last)
            ax = a0[i, 0] + v0[i, 0] * d + 0.5 * acc[i, 0] * d * d + off[i, 0] * fade
            ay = a0[i, 1] + v0[i, 1] * d + 0.5 * acc[i, 1] * d * d + off[i, 1] * fade
            dax = v0[i, 0] + acc[i, 0] * d + off[i, 0] * dfade
            day = v0[i, 1] + acc[i, 1] * d + off[i, 1] * dfade
            rx = vx - dax
            ry = vy - day
            fx[i] = -K[i] * (px - ax) - C[i] * rx
            fy[i] = -K[i] * (py - ay) - C[i] * ry
            P_ref += fx[i] * dax + fy[i] * day
            P_ifd += C[i] * (rx * rx + ry * ry)
        # bar m of link i feels the forces on every tip outboard of it
        Fx = 0.0
        Fy = 0.0
        for i in range(n - 1, -1, -1):
            Fx += fx[i]
            Fy += fy[i]
            for m in range(i * N, (i + 1) * N):
                fz = bar_length[m] * (c[m] * Fy - s[m] * Fx)
                b[n + m] += fz
                P_in += fz * dbeta[m]
    # mass matrix in absolute angles (lower triangle: all the Cholesky solve reads) and the
    # velocity terms, with cos(b_m - b_k) symmetric and sin(b_m - b_k) antisymmetric
    for r in range(nq):
        for k in range(r + 1):
            Mz[r, k] = Mz_const[r, k]
    for m in range(B):
        Mz[n + m, n + m] += G[m, m]
        for k in range(m):
            cosd = c[m] * c[k] + s[m] * s[k]
            gsind = G[m, k] * (s[m] * c[k] - c[m] * s[k])
            Mz[n + m, n + k] += G[m, k] * cosd
            b[n + m] -= gsind * dbeta[k] * dbeta[k]
            b[n + k] += gsind * dbeta[m] * dbeta[m]
    if not _cholesky_solve(Mz, b):
        return False
    for r in range(nq):
        out[r] = y[nq + r]
        s1 = 0.0
        for k in range(nq):
            s1 += T_inv[r, k] * b[k]
        out[nq + r] = s1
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
    return True


@njit(cache=True, error_model="numpy")
def dopri5_advance(t, h, y0, dt, rtol, atol, md, u, stats, max_steps):
    """Integrate from ``t`` over ``h`` (s) with the carried step proposal ``dt`` (0: none),
    taking at most ``max_steps`` steps (accepted and rejected).

    Returns ``(status, y, dt_next, t_reached)``: on failure ``y`` is the input state
    and ``t_reached`` where the integration stopped. Step-size control as
    ``PlantSimulator._dopri5``. Counts are added to ``stats`` (:data:`STATS`).
    """
    ny = y0.size
    k = np.zeros((7, ny))
    t_end = t + h
    y = y0.copy()
    ytmp = np.empty(ny)
    ws = workspace(md, stats)
    if not (dt > 0.0) or dt > h:
        dt = h
    if not _rhs(t, y, k[0], md, u, ws):
        return NOT_POSITIVE_DEFINITE, y0.copy(), dt, t
    n_reject = 0
    n_taken = 0
    eps = 1e-12 * max(1.0, abs(t_end))
    while t < t_end:
        if n_taken >= max_steps:
            return WORK_LIMIT, y0.copy(), dt, t
        n_taken += 1
        last = t + dt >= t_end - eps
        step = t_end - t if last else dt
        for st in range(1, 7):
            for j in range(ny):
                acc_ = 0.0
                for r in range(st):
                    acc_ += DP_A[st, r] * k[r, j]
                ytmp[j] = y[j] + step * acc_
            if not _rhs(t + DP_C[st] * step, ytmp, k[st], md, u, ws):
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


# ---------------------------------------------------------------------------------------
# RADAU5: the 3-stage Radau IIA collocation method of order 5 (Hairer and Wanner, Solving
# ODEs II, sec. IV.8), L-stable, so its step is set by accuracy alone, not by the stiff
# friction states or the interface springs. Simplified Newton with a finite-difference
# Jacobian that is carried from one communication step to the next and refreshed only when
# Newton converges slowly; the step-size control is Gustafsson's predictive controller. The
# constants and the control follow scipy.integrate.Radau (an independent implementation the
# tests compare with).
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
_NEWTON_MAXITER = 6
_EPS = float(np.finfo(float).eps)


@njit(cache=True, error_model="numpy")
def _lu_factor(A, piv):
    """In-place LU with partial pivoting (real or complex ``A``); False if singular."""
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
def _reduced_matrix(J, nq, n_dyn, m, A):
    """Fill ``A`` (nq + n_links square) with the Newton matrix ``m I - J`` reduced by its
    kinematic rows. The state is ``[q, dq, tau_f]`` and ``dq/dt = dq`` exactly, so the rows
    of ``q`` are ``m x_q - x_v = b_q``: eliminating ``x_v = m x_q - b_q`` leaves

        [m^2 I - m J_vv - J_vq    -J_vt  ] [x_q]   [b_v + (m I - J_vv) b_q]
        [-(J_tq + m J_tv)      m I - J_tt] [x_t] = [b_t - J_tv b_q        ]

    a system of ``nq + n_links`` unknowns instead of ``2 nq + n_links`` (about a tenth of the
    factorization's work), and one that uses the kinematic rows exactly (Hairer and
    Wanner's treatment of second-order systems in RADAU5). ``m`` is real or complex,
    as ``A``."""
    n = n_dyn - 2 * nq
    for i in range(nq):
        r = nq + i
        for j in range(nq):
            A[i, j] = -m * J[r, nq + j] - J[r, j]
        A[i, i] += m * m
        for k in range(n):
            A[i, nq + k] = -J[r, 2 * nq + k]
    for k in range(n):
        r = 2 * nq + k
        for j in range(nq):
            A[nq + k, j] = -(J[r, j] + m * J[r, nq + j])
        for l in range(n):
            A[nq + k, nq + l] = -J[r, 2 * nq + l]
        A[nq + k, nq + k] += m


@njit(cache=True, error_model="numpy")
def _block_solve(LU, piv, J, nq, n_dyn, m, b):
    """Solve ``(m I - J) x = b`` in place, with ``LU`` the factors of
    :func:`_reduced_matrix`'s ``A``. The ledger columns of ``J`` are zero, so the system is
    block lower triangular: the dynamic states first, then the work integrals by
    substitution."""
    # the reduced right-hand side, in place of [b_v, b_t] (b_q is still needed after)
    for i in range(nq):
        r = nq + i
        acc_ = b[r] + m * b[i]
        for j in range(nq):
            acc_ -= J[r, nq + j] * b[j]
        b[r] = acc_
    for k in range(n_dyn - 2 * nq):
        r = 2 * nq + k
        acc_ = b[r]
        for j in range(nq):
            acc_ -= J[r, nq + j] * b[j]
        b[r] = acc_
    _lu_solve(LU, piv, b[nq:n_dyn])  # -> [x_q, x_t]
    for i in range(nq):
        x_q = b[nq + i]
        b[nq + i] = m * x_q - b[i]
        b[i] = x_q
    for w in range(n_dyn, b.size):
        acc_ = b[w]
        for j in range(n_dyn):
            acc_ += J[w, j] * b[j]
        b[w] = acc_ / m


@njit(cache=True, error_model="numpy")
def _jacobian(t, y, f, J, n_dyn, md, u, ws, ytmp, ftmp):
    """Forward-difference ``J = df/dy`` (the ledger columns are exactly zero: nothing depends
    on the work integrals). Hairer's increment ``sqrt(eps max(1e-5, |y_j|))``."""
    ny = y.size
    ws[12][3] += 1
    J[:, :] = 0.0
    for j in range(n_dyn):
        d = math.sqrt(_EPS * max(1e-5, abs(y[j])))
        for i in range(ny):
            ytmp[i] = y[i]
        ytmp[j] += d
        if not _rhs(t, ytmp, ftmp, md, u, ws):
            return False
        for i in range(ny):
            J[i, j] = (ftmp[i] - f[i]) / d
    return True


@njit(cache=True, error_model="numpy")
def _collocation(t, y, hs, Z, scale, tol, LUr, pr, LUc, pc, J, n_dyn, md, u, ws, F, W, ytmp, fr, fc):
    """Simplified Newton on the collocation system from the guess in ``Z`` (3, ny), which
    holds the solution on return. Returns ``(converged, iterations, rate)`` (rate < 0: none)."""
    ny = y.size
    nq = md[2].shape[0]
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
            if not _rhs(t + _RC[i] * hs, ytmp, F[i], md, u, ws):
                return False, k + 1, rate
        for j in range(ny):
            if not math.isfinite(F[0, j] + F[1, j] + F[2, j]):
                return False, k + 1, rate
            fr[j] = _RTI[0, 0] * F[0, j] + _RTI[0, 1] * F[1, j] + _RTI[0, 2] * F[2, j] - m_real * W[0, j]
            fc[j] = (_RTI_COMPLEX[0] * F[0, j] + _RTI_COMPLEX[1] * F[1, j] + _RTI_COMPLEX[2] * F[2, j]
                     - m_complex * (W[1, j] + 1j * W[2, j]))
        _block_solve(LUr, pr, J, nq, n_dyn, m_real, fr)
        _block_solve(LUc, pc, J, nq, n_dyn, m_complex, fc)
        s2 = 0.0
        for j in range(ny):
            a = fr[j] / scale[j]
            b = fc[j].real / scale[j]
            c = fc[j].imag / scale[j]
            s2 += a * a + b * b + c * c
        dw = math.sqrt(s2 / (3 * ny))
        if dw_old >= 0.0:
            rate = dw / dw_old
        if rate >= 0.0 and (rate >= 1.0 or rate ** (_NEWTON_MAXITER - k) / (1.0 - rate) * dw > tol):
            break
        for j in range(ny):
            W[0, j] += fr[j]
            W[1, j] += fc[j].real
            W[2, j] += fc[j].imag
        for i in range(3):
            for j in range(ny):
                Z[i, j] = _RT[i, 0] * W[0, j] + _RT[i, 1] * W[1, j] + _RT[i, 2] * W[2, j]
        if dw == 0.0 or (rate >= 0.0 and rate / (1.0 - rate) * dw < tol):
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
def radau5_advance(t, h, y0, dt, rtol, atol, md, u, J, jac_state, stats, max_steps):
    """Integrate from ``t`` over ``h`` (s) with RADAU5; ``dt`` the carried step proposal
    (0: none), at most ``max_steps`` steps (accepted and rejected). ``J`` (ny, ny) is the
    carried Jacobian, valid if ``jac_state[0] == 1``; both are updated in place. Returns
    ``(status, y, dt_next, t_reached)`` as :func:`dopri5_advance`.
    """
    n = md[0]
    nq = md[2].shape[0]
    n_dyn = 2 * nq + n
    ny = y0.size
    ws = workspace(md, stats)
    t_end = t + h
    eps_t = 1e-12 * max(1.0, abs(t_end))
    y = y0.copy()
    f = np.empty(ny)
    ytmp = np.empty(ny)
    ftmp = np.empty(ny)
    if not _rhs(t, y, f, md, u, ws):
        return NOT_POSITIVE_DEFINITE, y0.copy(), dt, t
    if not (dt > 0.0) or dt > h:
        dt = h
    current_jac = False
    if jac_state[0] != 1:
        if not _jacobian(t, y, f, J, n_dyn, md, u, ws, ytmp, ftmp):
            return NOT_POSITIVE_DEFINITE, y0.copy(), dt, t
        jac_state[0] = 1
        current_jac = True
    n_red = nq + n  # the Newton systems reduced by the kinematic rows (_reduced_matrix)
    LUr = np.empty((n_red, n_red))
    LUc = np.empty((n_red, n_red), dtype=np.complex128)
    pr = np.empty(n_red, dtype=np.int64)
    pc = np.empty(n_red, dtype=np.int64)
    lu_h = -1.0  # the step the factors were made for (< 0: none)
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
        accepted = False
        rejected = False
        n_fail = 0
        while not accepted:
            if dt < 1e-14 * max(1.0, abs(t)) or n_fail > 60:
                return STEP_UNDERFLOW, y0.copy(), dt, t
            if n_taken >= max_steps:
                return WORK_LIMIT, y0.copy(), dt, t
            n_taken += 1
            t_new = t + dt
            if t_new >= t_end - eps_t:
                t_new = t_end
            hs = t_new - t
            if have_sol:  # the last step's collocation polynomial, extrapolated
                for i in range(3):
                    x = (t + hs * _RC[i] - t_old) / h_prev
                    for j in range(ny):
                        Z[i, j] = y_old[j] + Q[j, 0] * x + Q[j, 1] * x * x + Q[j, 2] * x * x * x - y[j]
            else:
                Z[:, :] = 0.0
            for j in range(ny):
                scale[j] = atol + abs(y[j]) * rtol
            converged = False
            while True:
                if lu_h != hs:
                    _reduced_matrix(J, nq, n_dyn, _MU_REAL / hs, LUr)
                    _reduced_matrix(J, nq, n_dyn, _MU_COMPLEX / hs, LUc)
                    stats[4] += 1
                    if not (_lu_factor(LUr, pr) and _lu_factor(LUc, pc)):
                        lu_h = -1.0
                        break
                    lu_h = hs
                converged, n_iter, rate = _collocation(t, y, hs, Z, scale, newton_tol, LUr, pr, LUc, pc,
                                                       J, n_dyn, md, u, ws, F, W, ytmp, fr, fc)
                if converged or current_jac:
                    break
                if not _jacobian(t, y, f, J, n_dyn, md, u, ws, ytmp, ftmp):
                    break
                current_jac = True
                lu_h = -1.0
                Z[:, :] = 0.0
            if not converged:
                dt = 0.5 * hs
                n_fail += 1
                continue
            # error estimate (3rd-order embedded formula, filtered through the real factor)
            for j in range(ny):
                ze = (Z[0, j] * _RE[0] + Z[1, j] * _RE[1] + Z[2, j] * _RE[2]) / hs
                fr[j] = f[j] + ze
                ftmp[j] = ze
            _block_solve(LUr, pr, J, nq, n_dyn, _MU_REAL / hs, fr)
            err = _radau_error_norm(fr, y, Z, rtol, atol)
            safety = 0.9 * (2 * _NEWTON_MAXITER + 1) / (2 * _NEWTON_MAXITER + n_iter)
            if rejected and err > 1.0:
                for j in range(ny):
                    ytmp[j] = y[j] + fr[j]
                if _rhs(t, ytmp, F[0], md, u, ws):
                    for j in range(ny):
                        fr[j] = F[0, j] + ftmp[j]
                    _block_solve(LUr, pr, J, nq, n_dyn, _MU_REAL / hs, fr)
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
        recompute_jac = n_iter > 2 and rate > 1e-3
        factor = min(10.0, safety * _predict_factor(hs, h_old, err, err_old))
        if not recompute_jac and factor < 1.2:
            factor = 1.0
        else:
            lu_h = -1.0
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
        if not _rhs(t, y, f, md, u, ws):
            return NOT_POSITIVE_DEFINITE, y0.copy(), dt, t
        if recompute_jac:
            if not _jacobian(t, y, f, J, n_dyn, md, u, ws, ytmp, ftmp):
                return NOT_POSITIVE_DEFINITE, y0.copy(), dt, t
            current_jac = True
        else:
            current_jac = False
        h_old = hs
        err_old = err
        # a last step shortened to land on t_end says little about the step size
        if not last or factor < 1.0 or hs >= dt:
            dt = hs * factor
    for j in range(ny):
        if not math.isfinite(y[j]):
            return NOT_FINITE, y0.copy(), dt, t
    return OK, y, dt, t


@njit(cache=True, error_model="numpy")
def control_forces(md, theta, dtheta, phi, dphi, x_des, v_des, Kc, Cc, Q, M, f):
    """The virtual spring-damper law (``EnergyController.generalized_forces``) in one pass.

    From the measured joint and spring angles and rates (``theta``, ``dtheta`` (n_links,);
    ``phi``, ``dphi`` (n_links * n_segments,), rad, rad/s) and the desired tips ``x_des``,
    ``v_des`` (n_links, 2) m, m/s: fills the generalized forces ``Q`` (n_q,) N m, the lumped
    moments ``M`` (n_links * n_segments,) N m and the tip forces ``f`` (n_links, 2) N, and
    returns ``(U_c, P_plant, P_ref, P_cdamp)`` (J, W, W, W)."""
    n, N, T, bar_length, tip_last = md[0], md[1], md[2], md[12], md[13]
    nq = T.shape[0]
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
    _absolute_angles(T, qdq, z, dz)
    c = np.cos(z[n:])
    s = np.sin(z[n:])
    dbeta = dz[n:]
    U_c = 0.0
    P_plant = 0.0
    P_ref = 0.0
    P_cdamp = 0.0
    for i in range(n):
        px, py, vx, vy = _tip_state(i, c, s, dbeta, bar_length, tip_last)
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
    for k in range(nq):
        acc_ = 0.0
        for r in range(nq):
            acc_ += T[r, k] * Qz[r]
        Q[k] = acc_
    for i in range(n):  # M_ij = sum_{k>=j} Q_Phi_ik
        acc_ = 0.0
        for j in range(N - 1, -1, -1):
            acc_ += Q[n + i * N + j]
            M[i * N + j] = acc_
    return U_c, P_plant, P_ref, P_cdamp


@njit(cache=True, error_model="numpy")
def ledger_terms(y, md, tips):
    """``(E_kin, E_el, E_grav)`` (J) at the state ``y``, and the link tips (m) into ``tips``
    (n_links, 2): ``ArmModel.kinetic_energy``, ``elastic_energy``, ``gravity_energy`` and
    ``tip_positions`` in one pass."""
    (n, N, T, T_inv, DTz, Ez, DPhi, spring_b, spring_c, G, Mz_const, lS, bar_length, tip_last,
     gravity, tau_S, tau_C, v_s, k_f) = md
    nq = T.shape[0]
    B = nq - n
    z = np.empty(nq)
    dz = np.empty(nq)
    _absolute_angles(T, y, z, dz)
    c = np.cos(z[n:])
    s = np.sin(z[n:])
    E_kin = 0.0
    for r in range(nq):
        for k in range(nq):
            E_kin += dz[r] * Mz_const[r, k] * dz[k]
    for m in range(B):
        for k in range(B):
            E_kin += dz[n + m] * G[m, k] * (c[m] * c[k] + s[m] * s[k]) * dz[n + k]
    E_el = 0.0
    for r in range(B):
        phi = 0.0
        for k in range(B):
            phi += DPhi[r, k] * y[n + k]
        E_el += spring_b[r] * (1.0 - math.cos(phi))
    E_grav = 0.0
    if gravity != 0.0:
        for m in range(B):
            E_grav += gravity * lS[m] * s[m]
    px = 0.0
    py = 0.0
    i = 0
    for m in range(B):
        px += bar_length[m] * c[m]
        py += bar_length[m] * s[m]
        if i < n and m == tip_last[i]:
            tips[i, 0] = px
            tips[i, 1] = py
            i += 1
    return 0.5 * E_kin, E_el, E_grav
