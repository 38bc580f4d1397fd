"""The closed loop (arm + energy controller) integrated as one ODE, no FMI.

This is the monolithic reference the co-simulation is measured against: the
control law is evaluated continuously inside the arm's right-hand side instead
of being held over a communication step. The state is the plant's state
(:mod:`fmu_src.plant`) extended by the controller's two work integrals::

    y = [q, dq, tau_f, W_in, W_damp, W_fric, W_ref, W_cdamp]

so the system ledger ``E + U_c - (E + U_c)(0) = W_ref - W_damp - W_fric - W_cdamp``
closes to the integrator's tolerance.
"""
from __future__ import annotations

import numpy as np
from scipy import integrate as _scipy_integrate

from .controller import EnergyController
from .plant import IntegrationError, PlantInputs, PlantSimulator

#: Controller quantities recorded alongside the plant outputs.
CONTROLLER_OUTPUTS = ("tau", "M", "x_des", "y_des", "U_c", "P_plant", "P_ref", "P_cdamp",
                      "W_ref", "W_cdamp", "vx_des", "vy_des", "ax_des", "ay_des", "t_des", "K_if", "C_if")


class ClosedLoopSimulator:
    """Arm and controller as one ODE.

    Parameters
    ----------
    plant : PlantSimulator
        The arm; its initial state is set with :meth:`PlantSimulator.reset` first.
    controller : EnergyController
    rtol, atol : float
        Tolerances of the integrator (the loop is stiff: the virtual springs).
    method : str
        A stiff ``solve_ivp`` method (``Radau``, ``LSODA``, ``BDF``).
    measured : bool
        Evaluate the law as the controller FMU does, from the measured joint and spring
        angles (compiled where numba is), rather than in the plant's coordinates.
    max_steps : int
        Integrator steps :meth:`simulate` may take before it gives up (a diverging loop
        otherwise crawls; it also stops once a spring angle passes 90 degrees).
    """

    def __init__(self, plant: PlantSimulator, controller: EnergyController,
                 rtol: float = 1e-9, atol: float = 1e-11, method: str = "LSODA", measured: bool = False,
                 max_steps: int = 2_000_000):
        self.plant, self.controller = plant, controller
        self.rtol, self.atol, self.method = rtol, atol, method
        self.measured = bool(measured)
        self.max_steps = int(max_steps)
        self.n_plant = plant.y.size

    def _actions(self, q, dq, t):
        """The law as the controller FMU evaluates it (``measured``: from the joint and spring
        angles and rates, :meth:`EnergyController.actions`, compiled where numba is), or in the
        plant's coordinates (:meth:`EnergyController.generalized_forces`)."""
        ctrl, m = self.controller, self.plant.model
        if self.measured:
            n = m.n_links
            return ctrl.actions(q[:n], dq[:n], m.spring_angles(q), m.spring_angles(dq), t)
        return ctrl.generalized_forces(q, dq, t)[1]

    def rhs(self, t, y):
        pl = self.plant
        q, dq = y[pl._sl_q], y[pl._sl_dq]
        acts = self._actions(q, dq, t)
        inputs = PlantInputs(acts.tau, acts.M)
        out = np.empty_like(y)
        out[:self.n_plant] = pl.rhs(t, y[:self.n_plant], inputs)
        out[self.n_plant] = acts.P_ref
        out[self.n_plant + 1] = acts.P_cdamp
        return out

    def _integrate(self, y0, t0, t_out):
        """``solve_ivp``'s own loop (its ``t_eval`` handling, the same results), stepped here so that
        a run that diverges stops: after ``max_steps`` steps, or once a spring angle passes 90
        degrees (a folded bar chain: the loop is unstable), with :class:`IntegrationError`."""
        pl = self.plant
        solver = getattr(_scipy_integrate, self.method)(self.rhs, t0, y0, t_out[-1], rtol=self.rtol, atol=self.atol)
        ts, ys, t_eval_i, steps = [], [], 0, 0
        nq = pl.n_q
        while solver.status == "running":
            if steps >= self.max_steps:
                raise IntegrationError(f"closed-loop integration stopped at t = {solver.t:.9g} s: more than "
                                       f"max_steps = {self.max_steps} steps")
            message = solver.step()
            steps += 1
            if solver.status == "failed":
                raise IntegrationError(f"closed-loop integration failed at t = {solver.t:.9g} s: {message}")
            phi = pl.model.spring_angles(solver.y[:nq])
            if not np.all(np.isfinite(solver.y)) or np.max(np.abs(phi)) > 0.5 * np.pi:
                raise IntegrationError(f"closed-loop integration diverged at t = {solver.t:.9g} s: a spring angle "
                                       "passed 90 degrees (the loop is unstable)")
            t_eval_i_new = np.searchsorted(t_out, solver.t, side="right")
            step_points = t_out[t_eval_i:t_eval_i_new]
            if step_points.size > 0:
                ts.append(step_points)
                ys.append(solver.dense_output()(step_points))
                t_eval_i = t_eval_i_new
        return np.hstack(ts), np.hstack(ys)

    def simulate(self, t_out):
        """Integrate from the plant's current time through the times ``t_out`` (s, increasing).

        Returns
        -------
        plant : dict of ndarray
            Every plant output (:meth:`PlantSimulator.outputs`), stacked over ``t_out``.
        controller : dict of ndarray
            :data:`CONTROLLER_OUTPUTS`, stacked over ``t_out``.
        """
        pl, ctrl = self.plant, self.controller
        t_out = np.asarray(t_out, float)
        y0 = np.concatenate([pl.y, [0.0, 0.0]])
        times, states = self._integrate(y0, pl.t, t_out)
        plant_rows, ctrl_rows = [], []
        for k, t in enumerate(times):
            y = states[:, k]
            pl.y, pl.t = y[:self.n_plant].copy(), float(t)
            plant_rows.append(pl.outputs())
            acts = self._actions(pl.q, pl.dq, t)
            acc = ctrl.trajectory.desired_acceleration(t)
            ctrl_rows.append({"tau": acts.tau, "M": acts.M, "x_des": acts.x_des[:, 0],
                              "y_des": acts.x_des[:, 1], "U_c": acts.U_c, "P_plant": acts.P_plant,
                              "P_ref": acts.P_ref, "P_cdamp": acts.P_cdamp,
                              "W_ref": y[self.n_plant], "W_cdamp": y[self.n_plant + 1],
                              "vx_des": acts.v_des[:, 0], "vy_des": acts.v_des[:, 1],
                              "ax_des": acc[:, 0], "ay_des": acc[:, 1], "t_des": float(t),
                              "K_if": ctrl.Kc, "C_if": ctrl.Cc})
        stack = lambda rows: {k: np.array([r[k] for r in rows]) for k in rows[0]}  # noqa: E731
        return stack(plant_rows), stack(ctrl_rows)
