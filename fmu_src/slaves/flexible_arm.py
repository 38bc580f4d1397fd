"""FMU slave ``FlexibleArm``: the plant of :mod:`fmu_src.plant` behind FMI co-simulation.

The topology (``N_LINKS``, ``N_SEGMENTS``, ``DISCRETIZATION``) is structural: it
fixes the variable list, so each built FMU subclasses this with its own values
in a uniquely named module (``FlexibleArm_2x4.py``; see ``harness/build.py``).
"""
from __future__ import annotations

import numpy as np

from ..kernels import bdf_carry_problem
from ..parameters import LINK_PARAMETERS, SCALAR_PARAMETERS, ArmParameters
from ..plant import (DEFAULT_MAX_STEP_WALL_TIME, DEFAULT_MAX_STEPS, MAX_STEPS_LIMIT, METHODS,
                           InterfaceSprings, PlantInputs, PlantSimulator)
from ._fmi import DefaultExperiment, ModelSlave

#: Outputs: name -> (unit, description, per) with per "link", "spring" or "scalar".
PLANT_OUTPUTS = {
    "theta": ("rad", "joint angle theta_i", "link"),
    "dtheta": ("rad/s", "joint speed", "link"),
    "phi": ("rad", "spring angle phi_ij", "spring"),
    "dphi": ("rad/s", "spring angle rate", "spring"),
    "x_tip": ("m", "X0 coordinate of the tip of link i", "link"),
    "y_tip": ("m", "Y0 coordinate of the tip of link i", "link"),
    "tau_f": ("N.m", "friction torque of joint i (acts as -tau_f on theta_i)", "link"),
    "E_kin": ("J", "kinetic energy", "scalar"),
    "E_el": ("J", "elastic energy of the springs", "scalar"),
    "E_fric": ("J", "energy stored in the friction states, tau_f^2/(2 k_f)", "scalar"),
    "E_grav": ("J", "gravitational potential energy", "scalar"),
    "W_in": ("J", "work done by all inputs since t = 0", "scalar"),
    "W_damp": ("J", "energy dissipated by Rayleigh damping since t = 0", "scalar"),
    "W_fric": ("J", "energy dissipated by joint friction since t = 0", "scalar"),
    "U_if": ("J", "energy in the interface springs K_if (0 unless they are used)", "scalar"),
    "W_if_ref": ("J", "work done by the moving interface anchors since t = 0", "scalar"),
    "W_if_damp": ("J", "energy dissipated by the interface dampers C_if since t = 0", "scalar"),
    # last, so that the value references of the outputs above stay what they were
    "tau_if": ("N.m", "joint torque the interface springs applied on theta_i, averaged over the last "
                      "communication step (impulse / step; 0 without interface springs)", "link"),
    "M_if": ("N.m", "lumped moment the interface springs applied on phi_ij, averaged over the last "
                    "communication step (impulse / step; 0 without interface springs)", "spring"),
}

#: Interface inputs: a spring-damper (K_if, C_if) between each link tip and an anchor whose
#: state (position, velocity, acceleration) at time t_if crosses the interface; the plant
#: integrates it inside its step (see fmu_src.plant.InterfaceSprings).
INTERFACE_INPUTS = {
    "K_if": ("N/m", "interface spring stiffness at the tip of link i"),
    "C_if": ("N.s/m", "interface damper at the tip of link i"),
    "x_if": ("m", "interface anchor X0 position at t_if, link i"),
    "y_if": ("m", "interface anchor Y0 position at t_if, link i"),
    "vx_if": ("m/s", "interface anchor X0 velocity at t_if, link i"),
    "vy_if": ("m/s", "interface anchor Y0 velocity at t_if, link i"),
    "ax_if": ("m/s2", "interface anchor X0 acceleration, link i"),
    "ay_if": ("m/s2", "interface anchor Y0 acceleration, link i"),
}


#: Outputs read from the state vector alone (a cheap refresh group).
_STATE_OUTPUTS = ("theta", "dtheta", "phi", "dphi", "tau_f")


def _pairs(x, y) -> np.ndarray:
    """``(n, 2)`` array of the columns ``x``, ``y`` (each (n,))."""
    out = np.empty((x.size, 2))
    out[:, 0] = x
    out[:, 1] = y
    return out


class FlexibleArmModel(ModelSlave):
    """Planar arm of Hencky bar-chain links (Giorgio and Del Vescovo), exact nonlinear dynamics."""

    N_LINKS = 2
    N_SEGMENTS = 4
    DISCRETIZATION = "paper"

    description = ("Planar multilink highly flexible arm: Hencky bar-chain links, hubs, payload, "
                   "Rayleigh damping, dynamic joint friction; exact nonlinear Lagrangian dynamics")
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=1e-3)
    #: Outputs whose start values follow from the parameters alone, not from the inputs: what
    #: a controller reads, so a host initializing a closed loop finds no algebraic loop.
    START_OUTPUTS_FROM_PARAMETERS = _STATE_OUTPUTS + ("x_tip", "y_tip")
    #: Outputs an input set at a communication point can change before the next step: until
    #: the first step the interface springs' energy is taken with the anchors as set.
    FEEDTHROUGH_OUTPUTS = ("U_if",)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.modelName = "FlexibleArm"
        n, N = self.N_LINKS, self.N_SEGMENTS
        link, spring = (n,), (n, N)
        for name, (default, unit, desc, _rule) in LINK_PARAMETERS.items():
            self.declare(name, "parameter", default, unit, desc, link)
        for name, (default, unit, desc, _rule) in SCALAR_PARAMETERS.items():
            self.declare(name, "parameter", default, unit, desc)
        self.declare("theta0", "parameter", 0.0, "rad", "initial joint angle", link)
        self.declare("dtheta0", "parameter", 0.0, "rad/s", "initial joint speed", link)
        self.declare("phi0", "parameter", 0.0, "rad", "initial spring angle", spring)
        self.declare("dphi0", "parameter", 0.0, "rad/s", "initial spring angle rate", spring)
        self.declare("tolerance", "parameter", 1e-8, "1",
                     "relative tolerance of the step integrator (absolute = tolerance/100)")
        self.declare_string("integrator", "auto",
                            f"step integrator, one of {', '.join(METHODS)} (auto: DOPRI5 or BDF5, by the chain's "
                            "stiffness, the tolerance and, with the friction on, the communication step; see "
                            "fmu_src.plant.METHODS)")
        self.declare_integer("max_steps", DEFAULT_MAX_STEPS,
                             f"most integrator steps (accepted and rejected) in one doStep, 1 to {MAX_STEPS_LIMIT}; "
                             "a step that needs more is discarded (fmi2Discard / fmi3Discard) with the state "
                             "unchanged")
        self.declare("max_step_wall_time", "parameter", DEFAULT_MAX_STEP_WALL_TIME, "s",
                     "most wall-clock time one doStep may compute, > 0 and finite; a step still running then is "
                     "discarded (fmi2Discard / fmi3Discard) with the state unchanged")
        self.declare("tau", "input", 0.0, "N.m", "joint torque, works on theta_i", link)
        self.declare("M", "input", 0.0, "N.m", "lumped moment, works on phi_ij", spring)
        self.declare("F_tip_x", "input", 0.0, "N", "dead tip force on the last link, X0 component")
        self.declare("F_tip_y", "input", 0.0, "N", "dead tip force on the last link, Y0 component")
        for name, (unit, desc) in INTERFACE_INPUTS.items():
            self.declare(name, "input", 0.0, unit, desc, link)
        self.declare("t_if", "input", 0.0, "s", "time at which the interface anchor state is given")
        shapes = {"link": link, "spring": spring, "scalar": ()}
        for name, (unit, desc, per) in PLANT_OUTPUTS.items():
            self.declare(name, "output", 0.0, unit, desc, shapes[per])
        self.output_group = {name: "state" for name in _STATE_OUTPUTS}
        self.plant = None
        try:
            self.initialize()  # outputs are meaningful before initialization too
        except Exception as exc:  # noqa: BLE001
            self.fail(f"instantiation failed: {exc}")

    # ------------------------------------------------------------------ model
    def parameters(self) -> ArmParameters:
        """The :class:`ArmParameters` of the current parameter values (validated)."""
        v = self.value
        kwargs = {name: v(name).copy() for name in LINK_PARAMETERS}
        kwargs.update({name: float(v(name)) for name in SCALAR_PARAMETERS})
        return ArmParameters(n_links=self.N_LINKS, n_segments=self.N_SEGMENTS,
                             discretization=self.DISCRETIZATION, **kwargs)

    def initialize(self) -> None:
        params = self.parameters()
        v = self.value
        for name in ("theta0", "dtheta0", "phi0", "dphi0"):
            bad = np.argwhere(~np.isfinite(v(name)))
            if bad.size:
                idx = ",".join(str(int(k) + 1) for k in bad[0])
                raise ValueError(f"invalid parameter {name}[{idx}] = {float(v(name)[tuple(bad[0])])!r}: must be finite")
        rtol = float(v("tolerance"))
        if not (np.isfinite(rtol) and 0 < rtol < 1):
            raise ValueError(f"invalid parameter tolerance = {rtol!r}: must be in (0, 1)")
        if self.integrator not in METHODS:
            raise ValueError(f"invalid parameter integrator = {self.integrator!r}: "
                             f"must be one of {', '.join(METHODS)}")
        self.plant = PlantSimulator(params, rtol=rtol, atol=rtol * 1e-2, method=self.integrator,
                                    max_steps=self.max_steps,
                                    max_step_wall_time=float(v("max_step_wall_time")[()]))
        self.plant.reset(v("theta0"), v("dtheta0"), v("phi0"), v("dphi0"), t0=self.start_time)
        self.failed_message = None
        self._publish()

    def _interface_set(self) -> bool:
        """Whether the inputs hold interface springs (a ``K_if`` or ``C_if`` not zero)."""
        return bool(self.value("K_if").any() or self.value("C_if").any())

    def _inputs(self) -> PlantInputs:
        v = self.value
        itf = None
        K, C = v("K_if"), v("C_if")
        if self._interface_set():
            itf = InterfaceSprings(K.copy(), C.copy(), float(v("t_if")[()]), _pairs(v("x_if"), v("y_if")),
                                   _pairs(v("vx_if"), v("vy_if")), _pairs(v("ax_if"), v("ay_if")))
        return PlantInputs(v("tau").copy(), v("M").copy(),
                           np.array([float(v("F_tip_x")), float(v("F_tip_y"))]), itf)

    def step(self, current_time: float, step_size: float) -> None:
        if abs(current_time - self.plant.t) > 1e-9 * max(1.0, abs(current_time)):
            raise ValueError(f"currentCommunicationPoint {current_time!r} does not match the "
                             f"plant time {self.plant.t!r} (rollback needs FMU state)")
        self.plant.t = current_time
        self.plant.advance(step_size, self._inputs())
        self._publish()

    def model_time(self) -> float:
        return self.start_time if self.plant is None else float(self.plant.t)

    def model_state(self):
        p = self.plant
        if p is None:
            return None
        return {"t": p.t, "y": p.y.tolist(), "E0": p.E0, "first_step": p._first_step,
                "interface_average": p.interface_average.tolist(),
                "anchor_path": None if p.anchor_path is None else p.anchor_path.to_dict(),
                "history": p._history.tolist() if p._history[0] == 1.0 else None, "method": p.method}

    def check_model_state(self, state) -> None:
        if state is None:
            return
        p = self.plant
        ny = 0 if p is None else p.y.size
        if not isinstance(state, dict) or set(state) != {"t", "y", "E0", "first_step", "interface_average", "anchor_path",
                                                    "history", "method"}:
            raise ValueError("the FMU state is not a FlexibleArm plant state")
        y = np.asarray(state["y"], dtype=float)
        if y.shape != (ny,) or not np.all(np.isfinite(y)):
            raise ValueError(f"the FMU state's plant state has {y.size} values, this plant's {ny} (another topology)")
        for key in ("t", "E0"):
            if not (isinstance(state[key], (int, float)) and np.isfinite(state[key])):
                raise ValueError(f"the FMU state's {key} is damaged")
        avg = np.asarray(state["interface_average"], dtype=float)
        if avg.shape != (self.N_LINKS * self.N_SEGMENTS,) or not np.all(np.isfinite(avg)):
            raise ValueError("the FMU state's interface torques are damaged or another topology's")
        dt = state["first_step"]
        if not (dt is None or (isinstance(dt, (int, float)) and np.isfinite(dt) and dt > 0)):
            raise ValueError("the FMU state's step size is damaged")
        if state["method"] is not None and (state["method"] not in METHODS or state["method"] == "auto"):
            raise ValueError(f"the FMU state's integrator {state['method']!r} is not this FMU's")
        if state["history"] is not None:
            problem = bdf_carry_problem(state["history"], ny)
            if problem is not None:
                raise ValueError(f"the FMU state's integrator history {problem}")
        if state["anchor_path"] is not None:
            path = InterfaceSprings.from_dict(state["anchor_path"])
            n = self.N_LINKS
            shapes = {"K": (n,), "C": (n,), "a0": (n, 2), "v0": (n, 2), "acc": (n, 2), "offset": (n, 2),
                      "voffset": (n, 2)}
            if any(getattr(path, k) is not None and np.shape(getattr(path, k)) != s for k, s in shapes.items()):
                raise ValueError("the FMU state's interface anchors are another topology's")
            path.check_finite()
            for k in ("offset", "voffset"):
                if getattr(path, k) is not None and not np.all(np.isfinite(getattr(path, k))):
                    raise ValueError("the FMU state's interface anchor offsets are not finite")

    def restore_model_state(self, state) -> None:
        if state is None or self.plant is None:
            return
        p = self.plant
        p.t, p.y, p.E0, p._first_step = state["t"], np.array(state["y"], float), state["E0"], state["first_step"]
        p.interface_average = np.array(state["interface_average"], float)
        path = state.get("anchor_path")
        p.anchor_path = None if path is None else InterfaceSprings.from_dict(path)
        if p.requested_method == "auto":
            p.method = state["method"]
        history = state.get("history")
        if history is None:
            p._history[0] = 0.0
        else:
            p._history[...] = np.array(history, float)
        p.inputs = self._inputs()
        self._publish()

    def _publish(self) -> None:
        self.mark_outputs_stale()

    def refresh_outputs(self, group) -> None:
        if group == "state":  # what a controller reads every step: no energies, no tips
            plant, m, n = self.plant, self.plant.model, self.N_LINKS
            q, dq = plant.q, plant.dq
            self.value("theta")[...] = q[:n]
            self.value("dtheta")[...] = dq[:n]
            self.value("phi")[...] = m.spring_angles(q)
            self.value("dphi")[...] = m.spring_angles(dq)
            self.value("tau_f")[...] = plant.tau_f
            return
        # Before the first step the interface springs' energy is taken with the anchors as set
        # now (if they are valid: a refused step leaves the last good inputs in place, and the
        # outputs stay finite); after it, with the anchor path the last step ended on, which
        # the inputs set since do not change (PlantSimulator.interface_energy).
        # (The inputs are read again only where they can hold interface springs: without them
        # the springs' energy is 0 whatever the other inputs, and reading them every time the
        # outputs are asked for was a third of their cost.)
        if self.plant.anchor_path is None and (self.plant.inputs.interface is not None or self._interface_set()):
            inputs = self._inputs()
            try:
                inputs.check_finite()
                self.plant.inputs = inputs
            except ValueError:
                pass
        # the non-state outputs only: the tips and the ledger (PlantSimulator.outputs has them all)
        tips, ledger = self.plant.tips_and_ledger()
        v = self.value
        v("x_tip")[...] = tips[:, 0]
        v("y_tip")[...] = tips[:, 1]
        for name, value in ledger.items():
            v(name)[...] = value
        v("tau_if")[...], v("M_if")[...] = self.plant.interface_torques()


def __getattr__(name):
    # The FMI 2.0 slave class (pythonfmu), made on first use: an FMI 3.0 FMU imports this module
    # without pythonfmu. Built FMUs name their adapter themselves (harness/build.py).
    if name == "FlexibleArmSlave":
        from ._fmi2 import fmi2_slave
        return fmi2_slave(FlexibleArmModel)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
