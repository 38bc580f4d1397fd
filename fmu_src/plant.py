"""Time integration of the plant with its energy ledger, inputs held over a step.

:class:`PlantSimulator` owns the state of one arm and advances it over a
communication step with the inputs held constant (zero-order hold), which is
what a co-simulation slave does. The state vector is::

    y = [q (n_q), dq (n_q), tau_f (n_links), W_in, W_damp, W_fric, W_if_ref, W_if_damp,
         I_if (n_links * n_segments)]

The three work terms are integrated *with* the state, under the same error
control, so the ledger ``E(t) - E(0) = W_in - W_damp - W_fric`` (with
``E = E_kin + E_el + E_fric + E_grav``) closes to the integrator's tolerance.
With :class:`InterfaceSprings` their force on the arm is part of ``W_in``, and
their own ledger is ``U_if(t) - U_if(0) = W_if_ref - W_if_damp - W_if_arm``
(``W_if_arm`` the part of ``W_in`` they did). ``I_if`` is the impulse (N m s) of the
interface springs' generalized forces on the bars' absolute angles, integrated with the
state: its change over a communication step, divided by the step, gives the joint torques
``tau_if`` and lumped moments ``M_if`` the springs applied on average over that step
(:meth:`PlantSimulator.interface_torques`), whose integral over the step is exact up to the
integrator's tolerance (a sample at the step's end would not be: the springs are stiff).
"""
from __future__ import annotations

import ctypes
import math
import sys
import time
import warnings

import numpy as np
from scipy import integrate as _scipy_integrate

from . import kernels as _kernels
from .friction import friction_terms
from .inputs import InterfaceSprings, PlantInputs
from .method_choice import AUTO_DENSE_LIMIT, AUTO_EXPLICIT_RTOL, AUTO_EXPLICIT_STEP, AUTO_FRICTION_STEP, \
    choose_method, highest_rate
from .model import ArmModel
from .parameters import ArmParameters
from .plant_ledger import PlantLedger

__all__ = ["AUTO_DENSE_LIMIT", "AUTO_EXPLICIT_RTOL", "AUTO_EXPLICIT_STEP", "AUTO_FRICTION_STEP", "COMPILED_ONLY",
           "DEFAULT_MAX_STEPS", "DEFAULT_MAX_STEP_WALL_TIME", "IntegrationError", "InterfaceSprings",
           "MAX_STEPS_LIMIT", "METHODS", "MIN_RELATIVE_STEP", "PlantInputs", "PlantSimulator", "StepTimeout",
           "choose_method", "highest_rate", "memory_estimate"]

#: Integration methods offered. ``DOPRI5``, ``BDF5`` and ``RADAU5`` are the project's
#: own, compiled (:mod:`fmu_src.kernels`), and carry their state (step size; BDF5 also
#: its history) from one communication step to the next: no restart cost.
#: ``DOPRI5``, explicit Dormand-Prince 5(4): at tolerances of 1e-7 and tighter its step
#: is set by accuracy (the chain's highest modes), looser than that by stability (the
#: sliding joints' friction states relax at up to ``k_f |dtheta| / tau_L``, about 3e4
#: 1/s in the paper's scenarios); the chain's own rates grow like ``N^2``.
#: ``BDF5``, variable-order BDF (orders 1-5, scipy's BDF formulas), and ``RADAU5``,
#: implicit Radau IIA of order 5, L-stable: steps set by accuracy, with the Newton
#: matrix factored in O(N) by the chain's recursion; the methods for many segments.
#: ``auto`` (the default) picks DOPRI5 or BDF5 from the chain's stiffness, the tolerance and,
#: with the friction on, the communication step when the first step is taken (:func:`choose_method`).
#: The others are scipy.integrate.solve_ivp methods, restarted at every step:
#: LSODA switches between non-stiff Adams and stiff BDF by itself; Radau and BDF
#: are implicit.
METHODS = ("auto", "DOPRI5", "RADAU5", "BDF5", "LSODA", "Radau", "BDF", "DOP853", "RK45")
#: The methods that exist only compiled (numba).
COMPILED_ONLY = ("RADAU5", "BDF5")

#: The work one :meth:`PlantSimulator.advance` may do: integrator steps (accepted and
#: rejected). A step that needs more is refused with the state unchanged, so a host that asks
#: for a huge communication step gets an answer in bounded time.
DEFAULT_MAX_STEPS = 20_000
#: The largest ``max_steps`` accepted: ten million steps, minutes of computing for one
#: :meth:`PlantSimulator.advance` of a short chain (about 15 us per DOPRI5 step at 2 x 4
#: bars), hours for a long one; more is no budget but a hang.
MAX_STEPS_LIMIT = 10_000_000
#: The wall-clock time (s) one :meth:`PlantSimulator.advance` may take by default: a step
#: still running then is refused with the state unchanged, whatever ``max_steps`` allows.
DEFAULT_MAX_STEP_WALL_TIME = 60.0
#: The smallest step :meth:`PlantSimulator.advance` takes, relative to ``max(1 s, |t|)``: below
#: it the step is not resolved in double precision (and scipy's LSODA does not return).
MIN_RELATIVE_STEP = 1e-12

# Dormand-Prince 5(4) tableau: the one the compiled twin uses (fmu_src.kernels.dopri5).
_DP_C, _DP_A, _DP_B, _DP_E = _kernels.DP_C, _kernels.DP_A, _kernels.DP_B, _kernels.DP_E


class IntegrationError(ArithmeticError):
    """The plant could not be advanced; the state is left as it was before the step."""


class StepTimeout(IntegrationError):
    """A step took longer than its wall-clock budget (``max_step_wall_time``); the state is
    left as it was before the step."""


def memory_estimate(n_links: int, n_segments: int) -> int:
    """About how many bytes one :class:`PlantSimulator` of this topology allocates: its dense
    arrays (the coordinate maps and mass-matrix constants of :class:`ArmModel`, the carried
    Jacobian, RADAU5's real and complex Newton matrices). For the size checks of a build."""
    nq = n_links * (n_segments + 1)
    ny = 2 * nq + n_links + 5
    n_red = nq + n_links
    return 8 * (8 * nq * nq + ny * ny + 3 * n_red * n_red)


class _LsodaWorkArrays:
    """Works around a reference leak of scipy 1.17's LSODA (1.16 does not have it).

    Each call of its C wrapper (one per :meth:`scipy.integrate.LSODA.step`) takes a reference
    to the solver's work arrays ``rwork`` and ``iwork`` that it never gives back, so every
    solver's arrays stay in memory for good: about 10 kB per communication step of the 2x4
    plant with ``integrator`` = ``LSODA`` (measured with tracemalloc). The references are
    counted before the first step and released after the last, and only when the count grew
    by exactly one per step, the signature of that leak (a scipy without it grows by none).
    """

    def __init__(self, arrays):
        self.arrays = arrays
        self.base = self._counts()

    def _counts(self) -> list:
        return [sys.getrefcount(a) for a in self.arrays]  # the same expression before and after

    @classmethod
    def of(cls, solver):
        integrator = getattr(getattr(solver, "_lsoda_solver", None), "_integrator", None)
        arrays = [getattr(integrator, k, None) for k in ("rwork", "iwork")]
        return cls(arrays) if all(isinstance(a, np.ndarray) for a in arrays) else None

    def release(self, n_calls: int) -> None:
        for k, now in enumerate(self._counts()):
            if n_calls > 0 and now - self.base[k] == n_calls:
                obj = ctypes.py_object(self.arrays[k])
                for _ in range(n_calls):
                    ctypes.pythonapi.Py_DecRef(obj)


class PlantSimulator(PlantLedger):
    """One arm, its state and its energy ledger (the ledger and the outputs:
    :class:`~fmu_src.plant_ledger.PlantLedger`).

    Parameters
    ----------
    params : ArmParameters
    rtol, atol : float
        Relative and absolute tolerances of the step integrator.
    method : str
        One of :data:`METHODS`; ``auto`` (default) is resolved at the first step after
        :meth:`reset` (:func:`choose_method`, with the interface springs of that step).
    compiled : bool, optional
        Integrate ``DOPRI5`` and evaluate the ledger with the numba kernels of
        :mod:`fmu_src.kernels` (default: whenever they are available), or with the
        numpy twins (``False``; ``RADAU5`` then refuses). Both give the same result
        to round-off.
    max_steps : int, optional
        Integrator steps (accepted and rejected) one :meth:`advance` may take
        (:data:`DEFAULT_MAX_STEPS`, at most :data:`MAX_STEPS_LIMIT`); more raise
        :class:`IntegrationError`.
    max_step_wall_time : float, optional
        Wall-clock seconds one :meth:`advance` may take (:data:`DEFAULT_MAX_STEP_WALL_TIME`);
        a step still running then raises :class:`StepTimeout` (the compiled integrators read
        the clock every 8 steps, so it stops within 8 steps of the deadline, and start it
        when they start, so a first call's compilation or cache load does not count).

    Attributes
    ----------
    t : float
        Current time (s).
    y : ndarray
        Current state (see module docstring).
    """

    def __init__(self, params: ArmParameters, rtol: float = 1e-8, atol: float = 1e-10,
                 method: str = "auto", compiled: bool | None = None, max_steps: int = DEFAULT_MAX_STEPS,
                 max_step_wall_time: float = DEFAULT_MAX_STEP_WALL_TIME):
        if method not in METHODS:
            raise ValueError(f"invalid parameter method = {method!r}: must be one of {', '.join(METHODS)}")
        for name, v in (("rtol", rtol), ("atol", atol)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"invalid parameter {name} = {v!r}: must be > 0 and finite")
        if isinstance(max_steps, bool) or not isinstance(max_steps, (int, float, np.integer, np.floating)) or \
                not math.isfinite(max_steps) or int(max_steps) != max_steps or not 1 <= max_steps <= MAX_STEPS_LIMIT:
            raise ValueError(f"invalid parameter max_steps = {max_steps!r}: must be an integer from 1 to "
                             f"{MAX_STEPS_LIMIT} (one step's work; a larger one is no bound but a hang)")
        if isinstance(max_step_wall_time, bool) or not isinstance(max_step_wall_time, (int, float, np.number)) or \
                not (math.isfinite(max_step_wall_time) and max_step_wall_time > 0):
            raise ValueError(f"invalid parameter max_step_wall_time = {max_step_wall_time!r}: must be > 0 s and finite")
        self.max_steps = int(max_steps)
        self.max_step_wall_time = float(max_step_wall_time)
        self._deadline = math.inf
        self.params = params
        self.model = ArmModel(params)
        self.rtol, self.atol = float(rtol), float(atol)
        #: The method asked for; :attr:`method` is the one integrating (``None`` until ``auto``
        #: has chosen).
        self.requested_method = method
        self.method = None if method == "auto" else method
        n = params.n_links
        nq = self.model.n_q
        self.n_q = nq
        self._sl_q = slice(0, nq)
        self._sl_dq = slice(nq, 2 * nq)
        self._sl_tf = slice(2 * nq, 2 * nq + n)
        self._i_w = 2 * nq + n
        self._sl_imp = slice(self._i_w + 5, self._i_w + 5 + n * params.n_segments)
        self.inputs = PlantInputs.zeros(n, params.n_segments)
        self._first_step = None
        self.compiled = _kernels.AVAILABLE if compiled is None else bool(compiled)
        if self.compiled and not _kernels.AVAILABLE:
            raise ValueError("invalid parameter compiled = True: numba is not available")
        if method in COMPILED_ONLY and not self.compiled:
            raise ValueError(f"invalid parameter method = {method!r}: it is compiled with numba, which is "
                             "not available (or FLEXARM_COMPILED=0); use DOPRI5, Radau or BDF")
        self._md = _kernels.model_data(self.model, params) if self.compiled else None
        #: BDF5's history (the backward differences of the solution), carried from one step to
        #: the next; its first entry is 0 while there is none.
        self._history = np.zeros(_kernels.bdf_carry_size(self._sl_imp.stop))
        #: Work counters of the compiled integrators, :data:`fmu_src.kernels.STATS` (int64).
        self.stats = np.zeros(len(_kernels.STATS), np.int64)
        self._u_data = self._u_data_of = None
        #: The interface springs (with their anchor path) of the last step, or None.
        self.anchor_path: InterfaceSprings | None = None
        self.reset()

    # ----------------------------------------------------------------- state
    def reset(self, theta0=None, dtheta0=None, phi0=None, dphi0=None, t0: float = 0.0) -> None:
        """Set the initial state from joint and spring angles and rates; zero the ledger."""
        p, m = self.params, self.model
        n, N = p.n_links, p.n_segments
        theta0 = np.zeros(n) if theta0 is None else np.asarray(theta0, float)
        dtheta0 = np.zeros(n) if dtheta0 is None else np.asarray(dtheta0, float)
        phi0 = np.zeros((n, N)) if phi0 is None else np.asarray(phi0, float)
        dphi0 = np.zeros((n, N)) if dphi0 is None else np.asarray(dphi0, float)
        y = np.zeros(self._sl_imp.stop)
        y[self._sl_q] = m.coordinates_from(theta0, phi0)
        y[self._sl_dq] = m.coordinates_from(dtheta0, dphi0)
        if not np.all(np.isfinite(y)):
            raise ValueError("initial state is not finite")
        self.t = float(t0)
        self.y = y
        self.anchor_path = None
        #: The average over the last step of the interface springs' generalized forces on the bars'
        #: absolute angles (N m, (n_links * n_segments,)); zero before the first step.
        self.interface_average = np.zeros(n * N)
        self.E0 = self.stored_energy()
        self._first_step = None
        if hasattr(self, "_history"):
            self._history[0] = 0.0
        if self.requested_method == "auto":
            self.method = None

    @property
    def q(self):
        return self.y[self._sl_q]

    @property
    def dq(self):
        return self.y[self._sl_dq]

    @property
    def tau_f(self):
        return self.y[self._sl_tf]

    # ------------------------------------------------------------------- rhs
    def rhs(self, t, y, inputs: PlantInputs | None = None):
        """Time derivative of the state with the given (held) inputs."""
        p = self.params
        u = self.inputs if inputs is None else inputs
        q, dq, tau_f = y[self._sl_q], y[self._sl_dq], y[self._sl_tf]
        f = None
        out = np.empty_like(y)
        if u.interface is not None and u.interface.active():
            pos, vel = self.model.tip_states(q, dq)
            a, da = u.interface.anchor(t)
            rel = vel - da
            f = -u.interface.K[:, None] * (pos - a) - u.interface.C[:, None] * rel
            out[self._i_w + 3] = float(np.sum(f * da))                               # W_if_ref
            out[self._i_w + 4] = float(np.sum(u.interface.C[:, None] * rel * rel))  # W_if_damp
            beta = (self.model.T @ q)[p.n_links:]
            out[self._sl_imp] = self.model._tip_forces_on_bars(np.cos(beta), np.sin(beta), f)  # I_if
        else:
            out[self._i_w + 3] = out[self._i_w + 4] = 0.0
            out[self._sl_imp] = 0.0
        ddq, P_in, P_damp = self.model.forward_dynamics(q, dq, u.tau, u.M, u.F_tip, -tau_f, f)
        dtau_f, P_fric = friction_terms(tau_f, dq[:p.n_links], p.tau_S, p.tau_C, p.v_s, p.k_f)
        out[self._sl_q] = dq
        out[self._sl_dq] = ddq
        out[self._sl_tf] = dtau_f
        out[self._i_w] = P_in
        out[self._i_w + 1] = P_damp
        out[self._i_w + 2] = P_fric
        return out

    def _dopri5(self, h: float, u: PlantInputs):
        """Integrate over ``h`` with the carried step size; return the new state and step proposal.

        The numpy twin of :func:`fmu_src.kernels.dopri5_advance` (same control)."""
        t, t_end, y = self.t, self.t + h, self.y
        dt = min(self._first_step or h, h)
        k = np.empty((7, y.size))
        k[0] = self.rhs(t, y, u)  # inputs changed since the last step: no FSAL reuse here
        n_reject = n_taken = 0
        while t < t_end:
            if n_taken >= self.max_steps:
                raise IntegrationError(self._work_limit_message(h, t))
            if time.monotonic() > self._deadline:
                raise StepTimeout(self._time_limit_message(h, t))
            n_taken += 1
            last = t + dt >= t_end - 1e-12 * max(1.0, abs(t_end))
            step = t_end - t if last else dt
            for s in range(1, 7):
                k[s] = self.rhs(t + _DP_C[s] * step, y + step * (_DP_A[s, :s] @ k[:s]), u)
            y_new = y + step * (_DP_B @ k)
            scale = self.atol + self.rtol * np.maximum(np.abs(y), np.abs(y_new))
            with np.errstate(over="ignore", invalid="ignore"):  # an overflow is a rejected step
                err = np.sqrt(np.mean((step * (_DP_E @ k) / scale) ** 2))
            if not np.isfinite(err):
                err = np.inf
            if err <= 1.0:
                t = t_end if last else t + step
                y = y_new
                k[0] = k[6]  # first-same-as-last within the step
                factor = 5.0 if err == 0.0 else min(5.0, max(0.2, 0.9 * err ** -0.2))
                # a last step shortened to land on t_end says little about the step size
                if not last or factor < 1.0 or step >= dt:
                    dt = step * factor
            else:
                n_reject += 1
                if n_reject > 100 or step < 1e-14 * max(1.0, abs(t)):
                    raise IntegrationError(f"DOPRI5 step size underflow at t = {t:.9g} s")
                dt = step * (max(0.1, 0.9 * err ** -0.2) if np.isfinite(err) else 0.1)
        return y, dt

    def advance(self, h: float, inputs: PlantInputs | None = None) -> None:
        """Advance by ``h`` seconds with ``inputs`` held.

        Raises
        ------
        ValueError
            ``h`` not positive and finite, or an input not finite.
        IntegrationError
            The integrator failed or produced a non-finite state, or needed more than
            ``max_steps`` steps; the state is unchanged, so the caller keeps everything up
            to the failure.
        StepTimeout
            The step took more than ``max_step_wall_time`` seconds; the state is unchanged.
        """
        if not (np.isfinite(h) and h > 0):
            raise ValueError(f"step size h = {h!r} must be > 0 and finite")
        if h < MIN_RELATIVE_STEP * max(1.0, abs(self.t)):
            raise ValueError(f"step size h = {h!r} s is below the smallest step, "
                             f"{MIN_RELATIVE_STEP * max(1.0, abs(self.t)):g} s at t = {self.t:.9g} s")
        previous = self.anchor_path
        if previous is None and self.inputs.interface is not None and self.inputs.interface.active():
            previous = self.inputs.interface  # first step: from where the held inputs put the anchors
        if inputs is not None:
            inputs.check_finite()
            self.inputs = inputs
        u = self.inputs
        itf = u.interface if u.interface is not None and u.interface.active() else None
        if itf is not None and previous is not None:
            u = PlantInputs(u.tau, u.M, u.F_tip, itf.continued_from(previous, self.t, h))
        impulse = self.y[self._sl_imp].copy()
        self._deadline = time.monotonic() + self.max_step_wall_time
        try:
            self._integrate(h, u)
        finally:
            self._deadline = math.inf
        self.anchor_path = u.interface if itf is not None else None
        self.interface_average = (self.y[self._sl_imp] - impulse) / h

    def _integrate(self, h: float, u: PlantInputs) -> None:
        if self.method is None:
            itf = u.interface
            self.method = choose_method(self.model, self.q, self.compiled,
                                        None if itf is None else itf.K, None if itf is None else itf.C,
                                        rtol=self.rtol, step=h)
        if self.method in ("DOPRI5", "RADAU5", "BDF5") and self.compiled:
            if u is not self._u_data_of:
                self._u_data = _kernels.input_data(u, self.params.n_links)
                self._u_data_of = u
            if self.method == "BDF5":
                status, y_new, t_stop = _kernels.bdf5_advance(
                    self.t, float(h), self.y, self._history, self.rtol, self.atol, self._md, self._u_data,
                    self.stats, self.max_steps, self.max_step_wall_time)
                dt = float(self._history[2]) if status == _kernels.OK else self._first_step
            elif self.method == "DOPRI5":
                status, y_new, dt, t_stop = _kernels.dopri5_advance(
                    self.t, float(h), self.y, self._first_step or 0.0, self.rtol, self.atol, self._md, self._u_data,
                    self.stats, self.max_steps, self.max_step_wall_time)
            else:
                status, y_new, dt, t_stop = _kernels.radau5_advance(
                    self.t, float(h), self.y, self._first_step or 0.0, self.rtol, self.atol, self._md, self._u_data,
                    self.stats, self.max_steps, self.max_step_wall_time)
            if status == _kernels.WORK_LIMIT:
                raise IntegrationError(self._work_limit_message(h, t_stop))
            if status == _kernels.TIME_LIMIT:
                raise StepTimeout(self._time_limit_message(h, t_stop))
            if status != _kernels.OK:
                why = {_kernels.STEP_UNDERFLOW: f"{self.method} step size underflow at t = {t_stop:.9g} s",
                       _kernels.NOT_POSITIVE_DEFINITE: f"mass matrix not positive definite at t = {t_stop:.9g} s",
                       _kernels.NOT_FINITE: "non-finite state"}[status]
                raise IntegrationError(f"integration from t = {self.t:.9g} s over h = {h:g} s failed: {why}")
            self.y, self.t, self._first_step = y_new, self.t + h, dt
            return
        if self.method == "DOPRI5":
            try:
                y_new, dt = self._dopri5(h, u)
            except (np.linalg.LinAlgError, FloatingPointError) as exc:
                raise IntegrationError(f"integration from t = {self.t:.9g} s over h = {h:g} s failed: {exc}") from exc
            if not np.all(np.isfinite(y_new)):
                raise IntegrationError(f"integration from t = {self.t:.9g} s over h = {h:g} s failed: "
                                       "non-finite state")
            self.y, self.t, self._first_step = y_new, self.t + h, dt
            return
        first = self._first_step if self._first_step is not None and self._first_step < h else None
        if first is None and not np.all(np.isfinite(self.rhs(self.t, self.y, u))):
            # scipy's solvers then choose a step size of NaN, and RK45 or DOP853 retry it for ever
            raise IntegrationError(f"integration from t = {self.t:.9g} s over h = {h:g} s failed: the state "
                                   "derivatives are not finite at its start (inputs too large?)")
        # scipy's solver stepped by hand (as solve_ivp does), so that the steps can be counted
        message, t_prev, solver, leak, n_taken = None, None, None, None, 0
        try:
            solver = getattr(_scipy_integrate, self.method)(lambda t, y: self.rhs(t, y, u), self.t, self.y,
                                                            self.t + h, rtol=self.rtol, atol=self.atol,
                                                            first_step=first)
            leak = _LsodaWorkArrays.of(solver)
            with warnings.catch_warnings():  # a failing step says so in its message: no prints to the host
                warnings.simplefilter("ignore", RuntimeWarning)
                while solver.status == "running":
                    if n_taken >= self.max_steps:
                        raise IntegrationError(self._work_limit_message(h, solver.t))
                    if time.monotonic() > self._deadline:
                        raise StepTimeout(self._time_limit_message(h, solver.t))
                    t_prev = solver.t
                    n_taken += 1
                    message = solver.step()
        except (np.linalg.LinAlgError, FloatingPointError, ValueError) as exc:
            raise IntegrationError(f"integration from t = {self.t:.9g} s over h = {h:g} s failed: {exc}") from exc
        finally:
            if leak is not None:
                leak.release(n_taken)
        y_new = solver.y
        if solver.status == "failed" or not np.all(np.isfinite(y_new)):
            raise IntegrationError(f"integration from t = {self.t:.9g} s over h = {h:g} s failed: "
                                   f"{message if solver.status == 'failed' else 'non-finite state'}")
        if t_prev is not None:
            self._first_step = float(solver.t - t_prev)
        self.y = y_new
        self.t = self.t + h

    def _time_limit_message(self, h: float, t_reached: float) -> str:
        return (f"integration from t = {self.t:.9g} s over h = {h:g} s stopped at t = {t_reached:.9g} s: "
                f"it took more than max_step_wall_time = {self.max_step_wall_time:g} s of computing (a smaller "
                f"communication step, or a larger max_step_wall_time)")

    def _work_limit_message(self, h: float, t_reached: float) -> str:
        return (f"integration from t = {self.t:.9g} s over h = {h:g} s stopped at t = {t_reached:.9g} s: "
                f"it needs more than max_steps = {self.max_steps} {self.method} steps (a smaller "
                f"communication step, or a larger max_steps)")
