"""FMU slaves ``JointPD``, ``ComputedTorque``, ``CompositeControl``: the laws of
:mod:`fmu_src.joint_control` behind the energy-based controller's interface.

Inputs, outputs and trajectory parameters are those of ``EnergyController``
(:mod:`fmu_src.slaves.energy_controller`): ``theta[i]``, ``dtheta[i]``, ``phi[i,j]``,
``dphi[i,j]`` in; ``tau[i]``, ``M[i,j]`` (zero: these laws act through the joints only),
``x_des[i]``, ``y_des[i]`` (the task's desired tips) and the ledger out, plus ``theta_ref[i]``,
the (shaped) joint reference. ``K_if`` and ``C_if`` are 0: there are no virtual springs to hand
across, so these FMUs belong in a torque system (Gauss-Seidel or Jacobi), not an interface one.
A step evaluates the law at ``t + h`` from the inputs set before it, as the energy-based
controller does.

Parameters: the gains ``Kp[i]``, ``Kd[i]`` (JointPD: N m/rad, N m s/rad; the model-based laws:
1/s^2, 1/s), the actuator limit ``tau_max[i]`` (N m, 0 = none), ``shaping`` (0 none, 1 ZV, 2 ZVD)
and ``shaping_modes``; the model-based laws also take their nominal model (``m_link[i]``,
``m_hub[i]``, ``J_hub[i]``, ``m_payload``, ``J_payload``, ``gravity``; the composite law also
``EI[i]``, ``c[i]`` and ``fast_gain``), which may differ from the plant's.
"""
from __future__ import annotations

import numpy as np

from .. import joint_control as _laws
from ..parameters import LINK_PARAMETERS, SCALAR_PARAMETERS, ArmParameters, ParameterError
from ._fmi import DefaultExperiment
from .energy_controller import CONTROLLER_OUTPUTS, ControllerModel
from ..trajectory import TRAJECTORIES, Trajectory

#: The nominal-model parameters each law reads (the rest of ArmParameters keeps its default).
NOMINAL = {"JointPD": (), "ComputedTorque": ("m_link", "m_hub", "J_hub", "m_payload", "J_payload", "gravity"),
           "CompositeControl": ("m_link", "m_hub", "J_hub", "m_payload", "J_payload", "gravity", "EI", "c")}
#: Default gains (Kp, Kd) of each law, per joint.
DEFAULT_GAINS = {"JointPD": ((20.0, 8.0), (6.0, 2.0)), "ComputedTorque": ((25.0, 25.0), (10.0, 10.0)),
                 "CompositeControl": ((25.0, 25.0), (10.0, 10.0))}
_UNITS = {"JointPD": ("N.m/rad", "N.m.s/rad"), "ComputedTorque": ("1/s2", "1/s"),
          "CompositeControl": ("1/s2", "1/s")}


class JointLawModel(ControllerModel):
    """What the three slaves share; ``LAW`` names the law of :data:`fmu_src.joint_control.LAWS`."""

    N_LINKS = 2
    N_SEGMENTS = 4
    DISCRETIZATION = "paper"
    LAW = "JointPD"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=1e-3)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.modelName = self.LAW
        n, N = self.N_LINKS, self.N_SEGMENTS
        link, spring = (n,), (n, N)
        L_default, L_unit, _, _ = LINK_PARAMETERS["L"]
        self.declare("L", "parameter", L_default, L_unit, "link length (must match the plant)", link)
        (kp, kd), (up, ud) = np.array(DEFAULT_GAINS[self.LAW]), _UNITS[self.LAW]
        self.declare("Kp", "parameter", kp[:n] if n <= kp.size else kp[-1], up, "proportional joint gain", link)
        self.declare("Kd", "parameter", kd[:n] if n <= kd.size else kd[-1], ud, "derivative joint gain", link)
        self.declare("tau_max", "parameter", 0.0, "N.m", "actuator limit of joint i (0: no limit)", link)
        self.declare_integer("shaping", 0, "reference shaper: 0 none, 1 ZV, 2 ZVD (Singer and Seering)")
        self.declare_integer("shaping_modes", 1, "modes the shaper cancels (lowest of the closed loop at the start)")
        for name in NOMINAL[self.LAW]:
            if name in LINK_PARAMETERS:
                d, unit, desc, _ = LINK_PARAMETERS[name]
                self.declare(name, "parameter", d, unit, "nominal model: " + desc, link)
            else:
                d, unit, desc, _ = SCALAR_PARAMETERS[name]
                self.declare(name, "parameter", d, unit, "nominal model: " + desc)
        if self.LAW == "CompositeControl":
            self.declare("fast_gain", "parameter", 1.0, "1", "scale of the fast stabilizer K_1, K_2 (0: computed torque)")
        self.declare_integer("trajectory", 0, "0 hold theta_hold, 1 straight line (eq. 18), 2 closed loop (eq. 19)")
        self.declare("T_task", "parameter", 2.0, "s", "task time T_s of the motion law (eq. 17)")
        self.declare_integer("elbow", -1, "inverse-kinematics branch of the paths: +1 theta_2 >= 0, -1 theta_2 <= 0")
        self.declare("theta_hold", "parameter", 0.0, "rad", "rigid joint angles of the pose held by trajectory 0", link)
        self.declare("theta", "input", 0.0, "rad", "measured joint angle", link)
        self.declare("dtheta", "input", 0.0, "rad/s", "measured joint speed", link)
        self.declare("phi", "input", 0.0, "rad", "measured spring angle", spring)
        self.declare("dphi", "input", 0.0, "rad/s", "measured spring angle rate", spring)
        shapes = {"link": link, "spring": spring, "scalar": ()}
        for name, (unit, desc, per) in CONTROLLER_OUTPUTS.items():
            self.declare(name, "output", 0.0, unit, desc, shapes[per])
        self.declare("theta_ref", "output", 0.0, "rad", "joint reference (rigid inverse kinematics, shaped)", link)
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
        nominal = {name: v(name).copy() if name in LINK_PARAMETERS else float(v(name)[()])
                   for name in NOMINAL[self.LAW]}
        params = ArmParameters(n_links=n, n_segments=self.N_SEGMENTS, discretization=self.DISCRETIZATION,
                               L=v("L").copy(), **nominal)
        if self.trajectory not in TRAJECTORIES:
            raise ParameterError("trajectory", self.trajectory, "must be 0 (hold), 1 (straight) or 2 (loop)")
        traj = Trajectory(int(self.trajectory), params.L, T_task=float(v("T_task")[()]),
                          elbow=int(self.elbow), theta_hold=v("theta_hold").copy())
        kw = dict(tau_max=v("tau_max").copy(), shaping=int(self.shaping), shaping_modes=int(self.shaping_modes))
        if self.LAW == "CompositeControl":
            kw["fast_gain"] = float(v("fast_gain")[()])
        self.law = _laws.LAWS[self.LAW](params, traj, v("Kp").copy(), v("Kd").copy(), **kw)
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
        if not np.all(np.isfinite(acts.tau)):
            raise ArithmeticError("control law produced a non-finite torque")
        self._write_outputs(acts, acc, t, acts.tau, 0.0, 0.0, 0.0)
        v("theta_ref")[...] = self.law.last_reference[0]
        return acts


class JointPDModel(JointLawModel):
    """Collocated PD on the joints, reference from the rigid inverse kinematics of the path.
    Sensors: joint angles and rates. Model: link lengths."""

    LAW = "JointPD"
    description = "Joint PD controller: tau = Kp e + Kd de on the rigid inverse kinematics of the desired path"


class ComputedTorqueModel(JointLawModel):
    """Computed torque on the rigid arm plus PD. Sensors: joint angles and rates. Model: the rigid arm."""

    LAW = "ComputedTorque"
    description = ("Computed-torque controller: tau = M_r (dd theta_r + Kd de + Kp e) + n_r on the rigid "
                   "nominal arm")


class CompositeControlModel(JointLawModel):
    """Singular-perturbation composite control. Sensors: joint and spring angles and rates.
    Model: the flexible arm."""

    LAW = "CompositeControl"
    description = ("Composite controller (Siciliano and Book): computed torque on the rigid model plus a fast "
                   "stabilizer of the spring torques")


def __getattr__(name):
    # The FMI 2.0 slave classes, made on first use (an FMI 3.0 FMU imports this module without pythonfmu).
    for model in ("JointPD", "ComputedTorque", "CompositeControl"):
        if name == model + "Slave":
            from ._fmi2 import fmi2_slave
            return fmi2_slave(globals()[model + "Model"])
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
