"""The plant's right-hand side in O(N), its DOPRI5, BDF5 and RADAU5 step integrators,
its ledger terms and the controller's law, compiled with numba.

Why: a communication step is integrated with hundreds of right-hand sides (about 340 per
1e-2 s at tolerance 1e-8 on the paper's 2 x 4 arm: the chain's highest modes set the
step, and while a joint slides so does its friction state, eq. 12, which relaxes at
``k_f |dtheta| / tau_L``, up to 3e4 1/s), and a chain of many bars is stiff. Here the
equations are plain loops over the chain (the articulated-body recursion: no mass matrix
is formed, each right-hand side costs O(N)), compiled once into the cache of
:func:`cache_dir`, and a whole communication step is one call. The implicit methods'
Newton matrix ``M + h g C + (h g)^2 K`` is factored by the same recursion, with the
friction and the payload's inertia as low-rank updates.

These are the equations of :meth:`fmu_src.model.ArmModel.forward_dynamics`,
:func:`fmu_src.friction.friction_terms` and :meth:`fmu_src.plant.PlantSimulator.rhs`,
and the step-size control of ``PlantSimulator._dopri5``; the tests hold them equal to
round-off (and the structured Newton solve equal to the dense system). Without numba
(``AVAILABLE`` false) or with ``FLEXARM_COMPILED=0`` in the environment the plant uses
the numpy path.

The model is passed as the tuple made by :func:`model_data`, the held inputs as
the tuple made by :func:`input_data`; the state layout is the plant's
(``y = [q, dq, tau_f, W_in, W_damp, W_fric, W_if_ref, W_if_damp, I_if]``).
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

#: Status codes of :func:`dopri5_advance`, :func:`radau5_advance` and :func:`bdf5_advance`;
#: ``WORK_LIMIT``: the step budget (``max_steps``, accepted and rejected steps) ran out before
#: the end; ``TIME_LIMIT``: the wall-clock deadline passed before the end.
OK, STEP_UNDERFLOW, NOT_POSITIVE_DEFINITE, NOT_FINITE, WORK_LIMIT, TIME_LIMIT = 0, 1, 2, 3, 4, 5

if AVAILABLE:
    # The wall clock inside the kernels: libc's clock_gettime, which every process has, named
    # (not an address), so that the kernels stay cacheable. CLOCK_MONOTONIC is the clock of
    # Python's time.monotonic(), in which the deadlines are given.
    _clock_gettime = numba.types.ExternalFunction(
        "clock_gettime", numba.types.int32(numba.types.int32, numba.types.voidptr))
    _CLOCK_MONOTONIC = 1

    @njit(cache=True)
    def monotonic():
        """``time.monotonic()`` (s), callable from the kernels."""
        ts = np.zeros(2, np.int64)
        _clock_gettime(_CLOCK_MONOTONIC, ts.ctypes)
        return ts[0] + ts[1] * 1e-9
else:
    def monotonic():
        import time
        return time.monotonic()


@njit(cache=True)
def _past(deadline, n_taken):
    """Whether the wall-clock ``deadline`` (``time.monotonic()`` seconds; inf: none) has passed,
    looked at every 8th step (a clock read costs about what a right-hand side of a short chain does)."""
    return (n_taken & 7) == 0 and deadline < math.inf and monotonic() > deadline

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


#: Weight of the last spring in the tip frame: ``psi_i = beta_iN + w_i phi_iN``
#: (:data:`fmu_src.model.TIP_EXTRAPOLATION` for second-order links of N >= 2 bars, 1 for one bar,
#: since ``psi = 2 beta_1 - alpha`` there, 0 for the paper's tip frame rigid with the last bar).
def tip_weights(model, params) -> np.ndarray:
    from .model import TIP_EXTRAPOLATION

    n, N = model.n_links, model.n_segments
    if params.discretization == "paper":
        return np.zeros(n)
    return np.full(n, TIP_EXTRAPOLATION if N >= 2 else 1.0)


def model_data(model, params):
    """Constants of one :class:`~fmu_src.model.ArmModel` as the kernels take them (a tuple).

    The kernels see the arm as a serial chain of ``n_q`` bodies in the order
    ``hub_1, bar_11 .. bar_1N, hub_2, ...``, each on a hinge relative to the one before: the
    hub's joint angle ``chi_i = theta_i + w_(i-1) phi_(i-1)N`` (the rotor turns with the tip
    frame of the link before it), a bar's joint angle its spring angle ``phi_ij``. Bars carry
    the point mass at their far end (hubs' and payload's masses included), hubs their rotor
    inertia, the last bar the payload's inertia when the tip frame is rigid with it; with the
    second-order tip frame the payload's inertia is a rank-one term (``payload_sm``). All
    arrays are of length n_q, n_bars or n_links: nothing here grows faster than the chain."""
    f = lambda a: np.ascontiguousarray(np.asarray(a, float))  # noqa: E731
    n, N = model.n_links, model.n_segments
    nb = n + n * N
    w = tip_weights(model, params)
    mass, rot, length = np.zeros(nb), np.zeros(nb), np.zeros(nb)
    mu = model.point_mass
    for i in range(n):
        h = i * (N + 1)
        rot[h] = params.J_hub[i]
        for j in range(N):
            k = h + 1 + j
            length[k] = params.eta[i]
            mass[k] = mu[i * N + j + 1]
    payload_sm = 0.0
    if params.discretization == "paper":
        rot[nb - 1] += params.J_payload
    else:
        payload_sm = float(params.J_payload)
    return (int(n), int(N), f(w), f(mass), f(rot), f(length), f(model.spring_b), f(model.spring_c),
            f(model.bar_length), np.ascontiguousarray(model.tip_point - 1, dtype=np.int64), float(params.gravity),
            f(params.tau_S), f(params.tau_C), f(params.v_s), f(params.k_f), payload_sm, f(model._lS))


def input_data(inputs, n_links):
    """Held :class:`~fmu_src.plant.PlantInputs` as the kernels take them (a tuple)."""
    f = lambda a: np.ascontiguousarray(np.asarray(a, float))  # noqa: E731
    itf = inputs.interface
    z2 = np.zeros((n_links, 2))
    if itf is not None and itf.active():
        on, K, C, t0, a0, v0, acc = True, f(itf.K), f(itf.C), float(itf.t0), f(itf.a0), f(itf.v0), f(itf.acc)
        if itf.offset is not None and itf.h_offset > 0.0:
            off, t_off, h_off = f(itf.offset), float(itf.t_offset), float(itf.h_offset)
            voff = z2 if itf.voffset is None else f(itf.voffset)
        else:
            off, t_off, h_off, voff = z2, 0.0, 0.0, z2
    else:
        z = np.zeros(n_links)
        on, K, C, t0, a0, v0, acc, off, t_off, h_off, voff = False, z, z, 0.0, z2, z2, z2, z2, 0.0, 0.0, z2
    return (f(inputs.tau), f(np.ravel(inputs.M)), f(inputs.F_tip), on, K, C, t0, a0, v0, acc, off, t_off, h_off,
            voff)


#: Entries of the ``stats`` counters (int64) the integrators accumulate into: right-hand sides,
#: accepted and rejected steps, Jacobians, factorizations of the Newton matrix, Newton
#: iterations (of the implicit methods) and Newton solves that did not converge.
STATS = ("rhs", "steps", "rejected", "jacobians", "factorizations", "newton_iterations", "newton_failures")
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
def _absolute_angles(md, y, z, dz):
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
def _q_forces(md, Qz, Q):
    """``Q = T^T Qz``: generalized forces on ``q = [theta, Phi]`` from forces on the absolute angles
    ``z`` (the adjoint of :func:`_absolute_angles`, O(n_q)). ``Qz`` is overwritten."""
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
def _joint_angles(md, y, gam, dgam):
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
def _chain_geometry(md, gam, dvec):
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
def _articulated(md, dvec, mscale, tip_add, joint_add, IA, Ia, U, D):
    """The backward pass of the articulated-body algorithm over the chain (planar), with the
    bodies' far-end offsets ``dvec`` (:func:`_chain_geometry`): the articulated inertia ``IA``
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
def _articulated_solve(md, Om, Q, ext, gravity, Ia, dvec, U, D, pA, cvec, out):
    """The bias and forward passes of the articulated-body algorithm after
    :func:`_articulated`: joint accelerations ``out`` for joint forces ``Q``, the bodies'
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


@njit(cache=True, error_model="numpy")
def rhs(t, y, out, md, u):
    """``out = dy/dt`` at ``(t, y)`` with held inputs ``u``; False if the chain's inertia is not
    positive definite. Same equations as ``PlantSimulator.rhs``."""
    return _rhs(t, y, out, md, u, workspace(md, np.zeros(_N_STATS, np.int64)))


@njit(cache=True, error_model="numpy")
def _rhs(t, y, out, md, u, ws):
    """The plant's equations of motion in O(n_q): the articulated-body algorithm over the chain
    (:func:`model_data`), the second-order payload's inertia by Sherman-Morrison."""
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
    _absolute_angles(md, y, z, dz)
    for m in range(B):
        c[m] = math.cos(z[n + m])
        s[m] = math.sin(z[n + m])
    dbeta = dz[n:]
    _joint_angles(md, y, gam, dgam)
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
            px, py, vx, vy = _tip_state(i, c, s, dbeta, bar_length, tip_last)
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
    _articulated(md, dvec, 1.0, zero_tip, zero_joint, IA, Ia, U, D)
    for k in range(nb):
        if not D[k] > 0.0:  # also NaN: the chain's inertia is not positive definite
            return False
    _articulated_solve(md, Om, Q, ext, gravity, Ia, dvec, U, D, pA, cvec, gdd)
    if payload_sm != 0.0:  # psi_n = (sum of all joint angles) + w phi_nN: J_p a a^T
        for k in range(nb):
            Q[k] = 1.0
            Om[k] = 0.0
            ext[k, 0] = 0.0
            ext[k, 1] = 0.0
        Q[nb - 1] += w[n - 1]
        _articulated_solve(md, Om, Q, ext, 0.0, Ia, dvec, U, D, pA, cvec, ysm)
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
    if not _rhs(t, y, k[0], md, u, ws):
        return NOT_POSITIVE_DEFINITE, y0.copy(), dt, t
    n_reject = 0
    n_taken = 0
    eps = 1e-12 * max(1.0, abs(t_end))
    while t < t_end:
        if n_taken >= max_steps:
            return WORK_LIMIT, y0.copy(), dt, t
        if _past(deadline, n_taken):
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
# springs and damping of short bars, the friction states or the interface springs.
# Simplified Newton with a structured Jacobian: what makes the plant stiff is linear in the
# joint coordinates gamma (the springs' tangent stiffness b cos(phi), their Rayleigh damping c,
# the interface springs at the tips, the friction states), so the Newton matrix of the
# second-order system is S(m) = m^2 M + m C + K (+ the friction states, eliminated), which the
# articulated-body recursion factors in O(n_q) for real and complex m, as MuJoCo's implicit
# joint damping does. The velocity terms and the configuration dependence of M are left out
# of the Newton matrix (they are not stiff), so Newton converges linearly, and the error
# control is what it always is. The constants and the step-size control (Gustafsson's
# predictive controller) follow scipy.integrate.Radau (an independent implementation the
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
_NEWTON_MAXITER = 7
_EPS = float(np.finfo(float).eps)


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
    """``out = S^-1 b`` with the factors of :func:`_articulated` (the articulated-body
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
    factorization (see :func:`_newton_factor`)."""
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
def _structured_jacobian(y, md, u, jd):
    """The stiff part of the Jacobian at the state ``y`` into ``jd``: the joint angles, the
    springs' tangent stiffness ``b cos(phi)`` and damping ``c`` (diagonal in the joint
    coordinates), the interface springs' stiffness and damping at the tips, and the partial
    derivatives of the friction states' rates (eq. 12) by the joint rate and by themselves."""
    (n, N, w, mass, rot, length, spring_b, spring_c, bar_length, tip_last, gravity, tau_S, tau_C, v_s, k_f,
     payload_sm, lS) = md
    gam, dgam, Kd, Cd, tK, tC, tipc, Fv, Ft = jd[0], jd[1], jd[2], jd[3], jd[4], jd[5], jd[6], jd[7], jd[8]
    on, K, C = u[3], u[4], u[5]
    nq = n + n * N
    _joint_angles(md, y, gam, dgam)
    _chain_geometry(md, gam, jd[10])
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
def _newton_factor(md, jd, m, F):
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
    _articulated(md, dvec, m * m, tip_add, joint_add, IA, Ia, U, D)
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
def _newton_solve(md, jd, m, F, b):
    """Solve ``(m I - J) x = b`` in place (``b`` real or complex, of the state's size) with
    the structured Jacobian ``J`` of :func:`_structured_jacobian` and the factors of
    :func:`_newton_factor` for the same ``m``.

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
            if not _rhs(t + _RC[i] * hs, ytmp, F[i], md, u, ws):
                return False, k + 1, rate
        for j in range(ny):
            if not math.isfinite(F[0, j] + F[1, j] + F[2, j]):
                return False, k + 1, rate
            fr[j] = _RTI[0, 0] * F[0, j] + _RTI[0, 1] * F[1, j] + _RTI[0, 2] * F[2, j] - m_real * W[0, j]
            fc[j] = (_RTI_COMPLEX[0] * F[0, j] + _RTI_COMPLEX[1] * F[1, j] + _RTI_COMPLEX[2] * F[2, j]
                     - m_complex * (W[1, j] + 1j * W[2, j]))
        _newton_solve(md, jd, m_real, Fr, fr)
        _newton_solve(md, jd, m_complex, Fc, fc)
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
    if not _rhs(t, y, f, md, u, ws):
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
        _structured_jacobian(y, md, u, jd)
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
            if _past(deadline, n_taken):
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
                if _newton_factor(md, jd, _MU_REAL / hs, Fr) and _newton_factor(md, jd, _MU_COMPLEX / hs, Fc):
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
            _newton_solve(md, jd, _MU_REAL / hs, Fr, fr)
            err = _radau_error_norm(fr, y, Z, rtol, atol)
            safety = 0.9 * (2 * _NEWTON_MAXITER + 1) / (2 * _NEWTON_MAXITER + n_iter)
            if rejected and err > 1.0:
                for j in range(ny):
                    ytmp[j] = y[j] + fr[j]
                if _rhs(t, ytmp, F[0], md, u, ws):
                    for j in range(ny):
                        fr[j] = F[0, j] + ftmp[j]
                    _newton_solve(md, jd, _MU_REAL / hs, Fr, fr)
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
        if not _rhs(t, y, f, md, u, ws):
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


# ---------------------------------------------------------------------------------------
# BDF5: the variable-order (1 to 5), quasi-constant step numerical differentiation formulas
# of Shampine and Reichelt (the MATLAB ODE suite's ode15s; scipy.integrate.BDF, whose
# control this follows and which the tests compare with). One implicit stage per step, so a
# step costs about two right-hand sides and two real solves with the structured Newton
# matrix (RADAU5 needs about seven and complex solves): the cheapest way through a chain
# whose stiffness grows like N^2. Its history (the backward differences of the solution)
# is carried from one communication step to the next, in ``carry``: a multistep method that
# restarted at every communication point would spend its steps climbing back to order 5.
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
    rejected) and for at most ``wall_time`` seconds (as :func:`dopri5_advance`), continuing the history in ``carry`` (:func:`bdf_carry_size`; its first entry 0:
    none, start at order 1) if it belongs to ``y0``. On success ``carry`` holds the history at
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
    if not valid and not _rhs(t, y0, f, md, u, ws):  # (a history needs no derivative here)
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
        if not _rhs(t + h0, y1, f1, md, u, ws):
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
            if _past(deadline, n_taken):
                return TIME_LIMIT, y0.copy(), t
            n_taken += 1
            if hs != h_D:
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
                    _structured_jacobian(y_pred, md, u, jd)
                    stats[3] += 1
                    stats[4] += 1
                    fresh = True
                    if not _newton_factor(md, jd, m, Fr):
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
                    if not _rhs(t_new, y_new, b, md, u, ws):
                        break
                    finite = True
                    for j in range(ny):
                        # (I - c J) dy = c f - psi - d, as (m I - J) dy = m (c f - psi - d), m = 1 / c of the factors
                        b[j] = m_lu * (c * b[j] - psi[j] - d[j])
                        if not math.isfinite(b[j]):
                            finite = False
                    if not finite:
                        break
                    _newton_solve(md, jd, m_lu, Fr, b)
                    dy = _rms(b, scale)
                    if not math.isfinite(dy):
                        break
                    rate = dy / dy_old if dy_old > 0.0 else -1.0
                    if rate >= 0.0:
                        crate = rate
                    tiny = dy <= 1e-3 * newton_tol  # converged whatever the rate (see _collocation)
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
    _absolute_angles(md, qdq, z, dz)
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
    _q_forces(md, Qz, Q)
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
    ``tip_positions`` in one pass, O(n_q): the kinetic energy from the velocities of the
    chain's point masses and the rates of its bodies (:func:`model_data`)."""
    (n, N, w, mass, rot, length, spring_b, spring_c, bar_length, tip_last, gravity, tau_S, tau_C, v_s, k_f,
     payload_sm, lS) = md
    nb = n + n * N
    B = n * N
    gam = np.empty(nb)
    dgam = np.empty(nb)
    _joint_angles(md, y, gam, dgam)
    E_kin = 0.0
    E_el = 0.0
    E_grav = 0.0
    A = 0.0
    Om = 0.0
    vx = 0.0
    vy = 0.0
    for k in range(nb):
        A += gam[k]
        Om += dgam[k]
        ca = math.cos(A)
        sa = math.sin(A)
        lk = length[k]
        vx -= lk * sa * Om
        vy += lk * ca * Om
        E_kin += mass[k] * (vx * vx + vy * vy) + rot[k] * Om * Om
    if payload_sm != 0.0:  # psi_n = beta_nN + w phi_nN
        dpsi = Om + w[n - 1] * dgam[nb - 1]
        E_kin += payload_sm * dpsi * dpsi
    for i in range(n):
        h = i * (N + 1)
        for j in range(N):
            E_el += spring_b[i * N + j] * (1.0 - math.cos(gam[h + 1 + j]))
    z = np.empty(nb)
    dz = np.empty(nb)
    _absolute_angles(md, y, z, dz)
    px = 0.0
    py = 0.0
    i = 0
    for m in range(B):
        c = math.cos(z[n + m])
        s = math.sin(z[n + m])
        if gravity != 0.0:
            E_grav += gravity * lS[m] * s
        px += bar_length[m] * c
        py += bar_length[m] * s
        if i < n and m == tip_last[i]:
            tips[i, 0] = px
            tips[i, 1] = py
            i += 1
    return 0.5 * E_kin, E_el, E_grav
