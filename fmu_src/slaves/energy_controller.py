"""FMU slave ``EnergyController``: the control law of :mod:`fmu_src.controller` behind FMI co-simulation.

The controller has no dynamics of its own: its outputs are a function of its
inputs (the measured joint and spring angles and rates) and of time. A step
``doStep(t, h)`` evaluates the law at ``t + h`` with the inputs the master set
before the step, so

* with Gauss-Seidel coupling (plant first) the torques for the next step use
  the plant's state at ``t + h``: no delay;
* with Jacobi coupling they use the state at ``t``: one step of delay.

After initialization the outputs are the law at the start time with the
inputs set during initialization. The work integrals ``W_ref`` and ``W_cdamp``
are integrated with the trapezoidal rule over the communication points (the
controller sees nothing in between); the monolithic reference integrates them
exactly.

The topology (``N_LINKS``, ``N_SEGMENTS``, ``DISCRETIZATION``) is structural and
must match the plant's; each built FMU subclasses this in its own module.
"""
from __future__ import annotations

import numpy as np

from ..controller import EnergyController
from ..joint_control import check_gain, saturate
from ..model import ArmModel
from ..parameters import LINK_PARAMETERS, ArmParameters, ParameterError
from ._fmi import DefaultExperiment, ModelSlave
from ..trajectory import TRAJECTORIES, Trajectory

#: Outputs: name -> (unit, description, per).
CONTROLLER_OUTPUTS = {
    "tau": ("N.m", "joint torque -dU/dtheta_i - dD/d(dtheta_i) of the law at its sample, to the plant's tau "
                   "(with the interface outputs connected instead, the plant's tau_if is what acts)", "link"),
    "M": ("N.m", "lumped moment -dU/dphi_ij - dD/d(dphi_ij) of the law at its sample, to the plant's M "
                 "(with the interface outputs connected instead, the plant's M_if is what acts)", "spring"),
    "x_des": ("m", "desired X0 coordinate of the tip of link i", "link"),
    "y_des": ("m", "desired Y0 coordinate of the tip of link i", "link"),
    "U_c": ("J", "virtual potential U of eq. 13", "scalar"),
    "P_plant": ("W", "power the control action delivers to the arm, sum f_i . dp_i", "scalar"),
    "P_ref": ("W", "power the moving reference injects, sum f_i . dx_des_i", "scalar"),
    "P_cdamp": ("W", "power dissipated by the control damper, sum Cc_i |dp_i - dx_des_i|^2", "scalar"),
    "W_ref": ("J", "work injected by the moving reference since the start (trapezoidal rule)", "scalar"),
    "W_cdamp": ("J", "energy dissipated by the control damper since the start (trapezoidal rule)",
                "scalar"),
    # The interface form of the same law (connect these instead of tau and M): the virtual
    # springs' stiffness and damping and their anchors' state, for the plant to integrate.
    "vx_des": ("m/s", "desired X0 velocity of the tip of link i", "link"),
    "vy_des": ("m/s", "desired Y0 velocity of the tip of link i", "link"),
    "ax_des": ("m/s2", "desired X0 acceleration of the tip of link i", "link"),
    "ay_des": ("m/s2", "desired Y0 acceleration of the tip of link i", "link"),
    "t_des": ("s", "time of the desired state above", "scalar"),
    "K_if": ("N/m", "interface stiffness = Kc[i]", "link"),
    "C_if": ("N.s/m", "interface damping = Cc[i]", "link"),
}


class ControllerModel(ModelSlave):
    """What every controller slave shares (the energy-based law and the comparators of
    :mod:`fmu_src.slaves.joint_controllers`): its state is the time of its last evaluation, its
    inputs are checked finite before the law runs, its outputs are written only when the law
    succeeded, and the powers it reports are integrated over each step (trapezoid)."""

    #: The model's name, in messages.
    LAW = "controller"

    def model_time(self) -> float:
        return float(self.time)

    def model_state(self):
        return {"time": self.time}

    def check_model_state(self, state) -> None:
        if not (isinstance(state, dict) and set(state) == {"time"} and isinstance(state["time"], (int, float))
                and np.isfinite(state["time"])):
            raise ValueError(f"the FMU state is not a state of {self.LAW}")

    def restore_model_state(self, state) -> None:
        self.time = float(state["time"])

    def _check_inputs(self) -> None:
        """ValueError naming the first input element that is not finite."""
        v = self.value
        for name in ("theta", "dtheta", "phi", "dphi"):
            a = v(name)
            if np.isfinite(a).all():  # the common case, cheap
                continue
            bad = np.argwhere(~np.isfinite(a))
            idx = ",".join(str(int(k) + 1) for k in bad[0])
            raise ValueError(f"input {name}[{idx}] = {float(a[tuple(bad[0])])!r} is not finite")

    def _write_outputs(self, acts, acc, t: float, tau, M, K_if, C_if) -> None:
        """The outputs every controller has, from the law's actions at ``t``."""
        v = self.value
        v("tau")[...] = tau
        v("M")[...] = M
        v("x_des")[...] = acts.x_des[:, 0]
        v("y_des")[...] = acts.x_des[:, 1]
        v("U_c")[...] = acts.U_c
        v("P_plant")[...] = acts.P_plant
        v("P_ref")[...] = acts.P_ref
        v("P_cdamp")[...] = acts.P_cdamp
        v("vx_des")[...] = acts.v_des[:, 0]
        v("vy_des")[...] = acts.v_des[:, 1]
        v("ax_des")[...] = acc[:, 0]
        v("ay_des")[...] = acc[:, 1]
        v("t_des")[...] = t
        v("K_if")[...] = K_if
        v("C_if")[...] = C_if

    def step(self, current_time: float, step_size: float) -> None:
        v = self.value
        P_ref0, P_cd0 = float(v("P_ref")[()]), float(v("P_cdamp")[()])
        acts = self._evaluate(current_time + step_size)  # raises before writing: a refused step changes nothing
        v("W_ref")[...] += 0.5 * step_size * (P_ref0 + acts.P_ref)
        v("W_cdamp")[...] += 0.5 * step_size * (P_cd0 + acts.P_cdamp)
        self.time = current_time + step_size


class EnergyControllerModel(ControllerModel):
    """Energy-based trajectory tracking and vibration control (paper eqs. 13-19)."""

    N_LINKS = 2
    N_SEGMENTS = 4
    DISCRETIZATION = "paper"
    LAW = "EnergyController"

    description = ("Energy-based controller: virtual springs (Kc) and dampers (Cc) between each link "
                   "tip and its desired trajectory, fed back as joint torques and lumped moments")
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=1e-3)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.modelName = "EnergyController"
        n, N = self.N_LINKS, self.N_SEGMENTS
        link, spring = (n,), (n, N)
        L_default, L_unit, _, _ = LINK_PARAMETERS["L"]
        self.declare("L", "parameter", L_default, L_unit, "link length (must match the plant)", link)
        self.declare("Kc", "parameter", 4e5, "N/m", "virtual spring stiffness at the tip of link i", link)
        self.declare("Cc", "parameter", 0.0, "N.s/m", "virtual damper at the tip of link i", link)
        self.declare("tau_max", "parameter", 0.0, "N.m", "actuator limit of joint i (0: no limit)", link)
        self.declare_integer("moments", 1, "1: lumped moments M on every spring (the paper's law); 0: the joint "
                                           "torques alone (M = 0), the actuators of a joint-space law")
        self.declare_integer("trajectory", 0, "0 hold theta_hold, 1 straight line (eq. 18), "
                                              "2 closed loop (eq. 19)")
        self.declare("T_task", "parameter", 2.0, "s", "task time T_s of the motion law (eq. 17)")
        self.declare_integer("elbow", -1, "inverse-kinematics branch of the paths: +1 theta_2 >= 0, "
                                          "-1 theta_2 <= 0")
        self.declare("theta_hold", "parameter", 0.0, "rad",
                     "rigid joint angles of the pose held by trajectory 0", link)
        self.declare("theta", "input", 0.0, "rad", "measured joint angle", link)
        self.declare("dtheta", "input", 0.0, "rad/s", "measured joint speed", link)
        self.declare("phi", "input", 0.0, "rad", "measured spring angle", spring)
        self.declare("dphi", "input", 0.0, "rad/s", "measured spring angle rate", spring)
        shapes = {"link": link, "spring": spring, "scalar": ()}
        for name, (unit, desc, per) in CONTROLLER_OUTPUTS.items():
            self.declare(name, "output", 0.0, unit, desc, shapes[per])
        self.law = None
        self.time = 0.0
        try:
            self.initialize()
        except Exception as exc:  # noqa: BLE001
            self.fail(f"instantiation failed: {exc}")

    # ------------------------------------------------------------------ model
    def initialize(self) -> None:
        v = self.value
        n = self.N_LINKS
        params = ArmParameters(n_links=n, n_segments=self.N_SEGMENTS,
                               discretization=self.DISCRETIZATION, L=v("L").copy())
        if self.trajectory not in TRAJECTORIES:
            raise ParameterError("trajectory", self.trajectory, "must be 0 (hold), 1 (straight) or 2 (loop)")
        traj = Trajectory(int(self.trajectory), params.L, T_task=float(v("T_task")[()]),
                          elbow=int(self.elbow), theta_hold=v("theta_hold").copy())
        self.law = EnergyController(ArmModel(params), v("Kc").copy(), v("Cc").copy(), traj)
        self.tau_max = check_gain("tau_max", v("tau_max"), n)
        if self.moments not in (0, 1):
            raise ParameterError("moments", self.moments, "must be 1 (moments on every spring) or 0 (joint torques only)")
        self.time = self.start_time
        self.failed_message = None
        self._evaluate(self.time)
        self.value("W_ref")[...] = 0.0
        self.value("W_cdamp")[...] = 0.0

    def _evaluate(self, t: float):
        """The law at ``t`` from the current inputs; outputs are written only if it succeeds."""
        v = self.value
        self._check_inputs()
        x_des, v_des, acc = self.law.trajectory.desired_state(t)
        acts = self.law.actions(v("theta"), v("dtheta"), v("phi"), v("dphi"), t, desired=(x_des, v_des))
        if not (np.all(np.isfinite(acts.tau)) and np.all(np.isfinite(acts.M))):
            raise ArithmeticError("control law produced a non-finite action")
        tau = saturate(acts.tau, self.tau_max)
        # the torque the actuator did not deliver, booked with the damper so that the ledger
        # dU_c/dt + P_cdamp = P_ref - P_plant still closes
        cut = float((acts.tau - tau) @ v("dtheta"))
        M = acts.M
        if not self.moments:  # no actuators along the links: their power is booked the same way
            cut += float(np.sum(M * v("dphi")))
            M = np.zeros_like(M)
        acts.P_plant -= cut
        acts.P_cdamp += cut
        self._write_outputs(acts, acc, t, tau, M, self.law.Kc, self.law.Cc)
        return acts


def __getattr__(name):
    # The FMI 2.0 slave class (pythonfmu), made on first use: an FMI 3.0 FMU imports this module
    # without pythonfmu. Built FMUs name their adapter themselves (harness/build.py).
    if name == "EnergyControllerSlave":
        from ._fmi2 import fmi2_slave
        return fmi2_slave(EnergyControllerModel)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
