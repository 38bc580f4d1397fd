"""The paper's Section 4 scenarios: closed-loop runs through the FMUs or the monolithic reference.

``straight``: eq. 18 in ``T_task`` = 2 s, ``Kc`` = 4e5 N/m, no control damping.
``loop``: eq. 19 in 4 s, ``Kc`` = 4e5 N/m, ``Cc`` = 1e3 N s/m.
Both start at rest on the trajectory's first point (rigid inverse kinematics,
undeformed links), with every plant parameter at the paper's Section 4 value.

:func:`run_scenario` builds (or reuses) the FMUs, writes the scenario's SSP,
co-simulates it with :func:`harness.engine.master.cosimulate` and writes
``results.csv``, ``summary.json`` and the figures. :func:`reference_run` is the
same closed loop integrated as one ODE (:mod:`fmu_src.closed_loop`), recorded
under the same column names, so the two compare column by column.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from fmu_src.closed_loop import ClosedLoopSimulator
from fmu_src.controller import EnergyController
from fmu_src.parameters import LINK_PARAMETERS, SCALAR_PARAMETERS, ArmParameters, ParameterError
from fmu_src.plant import METHODS, PlantSimulator
from fmu_src.slaves._fmi import index_names
from fmu_src.slaves.energy_controller import CONTROLLER_OUTPUTS
from fmu_src.slaves.flexible_arm import PLANT_OUTPUTS
from fmu_src.trajectory import LOOP, STRAIGHT, Trajectory

#: Communication step (s) of the scenarios unless overridden: see the step study in docs/coupling.md
#: (max |phi_11| changes by far less than 0.5 % when it is halved).
DEFAULT_STEP = 5e-5
#: Recording interval (s) of results.csv, when the step is at most that (see :func:`output_interval_for`).
DEFAULT_OUTPUT_INTERVAL = 1e-3


def output_interval_for(step: float) -> float:
    """The recording interval that goes with a communication step (s): the smallest whole
    multiple of ``step`` that is at least :data:`DEFAULT_OUTPUT_INTERVAL` (``step`` itself for
    steps of 1e-3 s and more)."""
    if not (math.isfinite(step) and step > 0):
        raise ParameterError("step", step, "must be > 0 and finite")
    return max(1, math.ceil(DEFAULT_OUTPUT_INTERVAL / step - 1e-9)) * step


@dataclass
class Scenario:
    """One closed-loop experiment.

    ``trajectory`` is the controller's kind (1 straight, 2 loop); ``Kc``, ``Cc``
    per link tip (N/m, N s/m); ``T_task`` and ``stop_time`` in s; ``elbow`` the
    inverse-kinematics branch; ``plant`` overrides of :class:`ArmParameters`.
    """

    name: str
    trajectory: int
    T_task: float
    stop_time: float
    Kc: float = 4e5
    Cc: float = 0.0
    elbow: int = -1
    n_segments: int = 4
    discretization: str = "paper"
    #: The plant FMU's step integrator (``fmu_src.plant.METHODS``); ``auto`` picks DOPRI5 or
    #: BDF5 from the chain's stiffness (with the interface springs if the coupling hands them
    #: across), the tolerance and, with the friction on, the communication step.
    integrator: str = "auto"
    #: The plant FMU's relative tolerance (absolute = tolerance / 100).
    tolerance: float = 1e-8
    plant: dict = field(default_factory=dict)
    #: The controller (a name of :mod:`harness.controllers`), its FMU parameters beyond the
    #: scenario's (gains, ``tau_max[i]``, ...), and where its nominal model differs from
    #: ``plant`` (the model-based laws are given the plant's parameters unless told otherwise).
    controller: str = "energy"
    gains: dict = field(default_factory=dict)
    nominal: dict = field(default_factory=dict)
    #: How a run is judged unstable (:data:`MONITORS`): ``coupling``, the energy-based law's system
    #: by the energy its coupling creates (:func:`energy_monitor`) and the other laws by divergence;
    #: ``divergence``, every law by divergence alone (:func:`harness.controllers.law_monitor`), as
    #: ``flexarm compare`` judges all laws alike.
    monitor: str = "coupling"

    def arm_parameters(self) -> ArmParameters:
        return ArmParameters(n_links=2, n_segments=self.n_segments,
                             discretization=self.discretization, **self.plant)

    def trajectory_model(self, params: ArmParameters | None = None) -> Trajectory:
        params = params or self.arm_parameters()
        return Trajectory(self.trajectory, params.L, T_task=self.T_task, elbow=self.elbow)

    def fmu_parameters(self):
        """``{"plant": {...}, "controller": {...}}`` FMI start values of this scenario."""
        p = self.arm_parameters()
        theta0 = self.trajectory_model(p).start_joint_angles()
        plant = {"integrator": self.integrator, "tolerance": float(self.tolerance)}
        for name in LINK_PARAMETERS:
            plant.update({v: float(getattr(p, name)[i]) for i, (v, _) in enumerate(index_names(name, (2,)))})
        for name in SCALAR_PARAMETERS:
            plant[name] = float(getattr(p, name))
        plant.update({f"theta0[{i + 1}]": float(theta0[i]) for i in range(2)})
        ctrl = {"trajectory": int(self.trajectory), "T_task": float(self.T_task), "elbow": int(self.elbow)}
        from harness.controllers import controller_parameters

        for i in range(2):
            ctrl[f"L[{i + 1}]"] = float(p.L[i])
        ctrl.update(controller_parameters(self.controller, p.replace(**self.nominal), self.Kc, self.Cc, self.gains))
        return {"plant": plant, "controller": ctrl}


#: The stability monitors a run can be judged by (:attr:`Scenario.monitor`).
MONITORS = ("coupling", "divergence")

SCENARIOS = {
    "straight": Scenario("straight", STRAIGHT, T_task=2.0, stop_time=2.0, Kc=4e5, Cc=0.0),
    "loop": Scenario("loop", LOOP, T_task=4.0, stop_time=4.0, Kc=4e5, Cc=1e3),
    # a point-to-point move: the straight path's end points in 1 s, then 1.5 s at rest
    "rest": Scenario("rest", STRAIGHT, T_task=1.0, stop_time=2.5, Kc=4e5, Cc=1e3),
}


def make_scenario(name: str, **overrides) -> Scenario:
    """The named scenario with fields replaced; unknown keys are plant parameters."""
    if name not in SCENARIOS:
        raise ParameterError("scenario", name, f"must be one of {', '.join(SCENARIOS)}")
    base = SCENARIOS[name]
    fields = {k: v for k, v in overrides.items() if k in Scenario.__dataclass_fields__ and v is not None}
    plant = dict(base.plant)
    for k, v in overrides.items():
        if k not in Scenario.__dataclass_fields__ and v is not None:
            if k not in LINK_PARAMETERS and k not in SCALAR_PARAMETERS:
                raise ParameterError(k, v, "is not a scenario field or plant parameter")
            plant[k] = v
    sc = replace(base, plant=plant, **fields)
    from harness.build import check_topology

    check_topology(2, sc.n_segments, sc.discretization)  # before anything of that size is made
    sc.arm_parameters()  # validate now, naming the parameter
    sc.trajectory_model()
    if sc.controller != "energy" or sc.gains or sc.nominal:
        from harness.controllers import controller_parameters

        controller_parameters(sc.controller, sc.arm_parameters().replace(**sc.nominal), sc.Kc, sc.Cc, sc.gains)
    if sc.integrator not in METHODS:
        raise ParameterError("integrator", sc.integrator, f"must be one of {', '.join(METHODS)}")
    if sc.monitor not in MONITORS:
        raise ParameterError("monitor", sc.monitor, f"must be one of {', '.join(MONITORS)}")
    for k in ("Kc", "Cc", "T_task", "stop_time", "tolerance"):
        v = getattr(sc, k)
        if not math.isfinite(v) or v < 0 or (v == 0 and k != "Cc"):
            raise ParameterError(k, v, "must be > 0 and finite" if k != "Cc" else "must be >= 0 and finite")
    if sc.tolerance >= 1:
        raise ParameterError("tolerance", sc.tolerance, "must be in (0, 1)")
    return sc


def check_settings(name: str, step: float = DEFAULT_STEP, coupling: str = "gauss-seidel",
                   output_interval: float | None = None, engine: str = "fmpy", **overrides) -> Scenario:
    """Check every setting of a run of scenario ``name`` as :func:`run_scenario` takes them, before
    anything is built or written: the scenario's fields (:func:`make_scenario`), the coupling and
    engine, the step (s) against the run and the output interval (s) against the step. Returns the
    scenario; :class:`fmu_src.parameters.ParameterError` or ``ValueError`` (one line) otherwise."""
    from harness.engine.master import _grid_count

    if coupling not in SCHEMES:
        raise ParameterError("coupling", coupling, f"must be one of {', '.join(SCHEMES)}")
    if engine not in ("fmpy", "libcosim", "reference"):
        raise ParameterError("engine", engine, "must be fmpy, libcosim or reference")
    sc = make_scenario(name, **overrides)
    interval = output_interval_for(step) if output_interval is None else output_interval  # checks the step
    if not (isinstance(interval, (int, float)) and math.isfinite(interval) and interval > 0):
        raise ParameterError("output_interval", interval, "must be > 0 and finite")
    _grid_count(sc.stop_time, step, "stop_time")
    _grid_count(interval, step, "output_interval")
    return sc


# ------------------------------------------------------------------ columns
def _record(prefix, table, values, n, N):
    shapes = {"link": (n,), "spring": (n, N), "scalar": ()}
    out = {}
    for name, spec in table.items():
        arr = np.asarray(values[name])
        for v, idx in index_names(name, shapes[spec[-1]]):
            out[f"{prefix}.{v}"] = arr[(slice(None),) + idx]
    return out


def reference_run(scenario: Scenario, output_interval: float = DEFAULT_OUTPUT_INTERVAL,
                  rtol: float = 1e-9, atol: float = 1e-11, stop_time: float | None = None):
    """The monolithic reference of ``scenario``: a structured array with the co-simulation's columns."""
    p = scenario.arm_parameters()
    traj = scenario.trajectory_model(p)
    plant = PlantSimulator(p)
    plant.reset(theta0=traj.start_joint_angles())
    ctrl = EnergyController(plant.model, scenario.Kc, scenario.Cc, traj)
    t_end = scenario.stop_time if stop_time is None else stop_time
    n_out = int(round(t_end / output_interval))
    t_out = np.linspace(0.0, n_out * output_interval, n_out + 1)
    P, C = ClosedLoopSimulator(plant, ctrl, rtol=rtol, atol=atol).simulate(t_out)
    cols = {"time": t_out}
    cols.update(_record("plant", PLANT_OUTPUTS, P, 2, p.n_segments))
    cols.update(_record("controller", CONTROLLER_OUTPUTS, C, 2, p.n_segments))
    return np.rec.fromarrays(list(cols.values()), names=list(cols)).view(np.ndarray)


# ------------------------------------------------------------------ monitor
#: Coupling schemes of the scenarios: the master's Jacobi and Gauss-Seidel on the torque
#: system, and the same on the interface system (virtual springs integrated by the plant).
SCHEMES = {"gauss-seidel": ("torque", "gauss-seidel"), "jacobi": ("torque", "jacobi"),
           "interface-gauss-seidel": ("interface", "gauss-seidel"), "interface-jacobi": ("interface", "jacobi")}


def energy_monitor(threshold: float = 0.2, floor: float = 0.01, Kc=None):
    """A :func:`cosimulate` monitor that stops a run whose coupling creates energy.

    The system ledger ``(E + U_c) - (E + U_c)(0) - (W_ref - W_damp - W_fric - W_cdamp)``
    is the energy the coupling created (:func:`harness.verification.checks.coupling_energy`). A
    stable run keeps it a small fraction of the energy that flowed; an unstable one
    grows exponentially. The run is stopped when it exceeds ``threshold`` times the
    energy that flowed (reference work, dissipation, and what crossed the interface,
    the total variation of the plant's ``W_in`` between recorded points) plus
    ``floor`` J, or when a spring angle passes 90 degrees (a folded bar chain).
    With ``Kc`` (N/m) the virtual springs' energy is taken at the plant's recorded
    state (see :func:`harness.verification.checks.virtual_potential`); without it, the
    controller's ``U_c`` output, which with Jacobi coupling lags by a step.
    """
    state = {"crossed": 0.0}
    Kc2 = None if Kc is None else 0.5 * np.broadcast_to(np.asarray(Kc, float), (2,))

    def monitor(t, row):
        if row.get("plant.U_if", 0.0) != 0.0 or row.get("plant.W_if_ref", 0.0) != 0.0:
            return _interface_monitor(state, row, threshold, floor)
        if Kc2 is None:
            U = row["controller.U_c"]
        else:
            U = sum(Kc2[i - 1] * ((row[f"plant.x_tip[{i}]"] - row[f"controller.x_des[{i}]"]) ** 2
                                  + (row[f"plant.y_tip[{i}]"] - row[f"controller.y_des[{i}]"]) ** 2) for i in (1, 2))
        E = row["plant.E_kin"] + row["plant.E_el"] + row["plant.E_fric"] + row["plant.E_grav"] + U
        if "E0" not in state:
            state["E0"], state["W_in"] = E, row["plant.W_in"]
        state["crossed"] += abs(row["plant.W_in"] - state["W_in"])
        state["W_in"] = row["plant.W_in"]
        flows = (row["controller.W_ref"], row["plant.W_damp"], row["plant.W_fric"], row["controller.W_cdamp"])
        created = E - state["E0"] - (flows[0] - flows[1] - flows[2] - flows[3])
        limit = threshold * (abs(flows[0]) + flows[1] + flows[2] + flows[3] + state["crossed"]) + floor
        if created > limit:
            return (f"the coupling created {created:.4g} J of energy (limit {limit:.4g} J): "
                    "the communication step is too large for the virtual springs")
        worst = max(abs(v) for k, v in row.items() if k.startswith("plant.phi["))
        if worst > 0.5 * math.pi:
            return f"a spring angle reached {math.degrees(worst):.1f} deg"
        return None
    return monitor


def _interface_monitor(state, row, threshold, floor):
    """The same criterion for an interface system, on the plant's own ledger."""
    E = row["plant.E_kin"] + row["plant.E_el"] + row["plant.E_fric"] + row["plant.E_grav"] + row["plant.U_if"]
    if "E0_if" not in state:
        state["E0_if"] = E
    flows = (row["plant.W_if_ref"], row["plant.W_damp"], row["plant.W_fric"], row["plant.W_if_damp"])
    created = E - state["E0_if"] - (flows[0] - flows[1] - flows[2] - flows[3])
    limit = threshold * (abs(flows[0]) + flows[1] + flows[2] + flows[3]) + floor
    if created > limit:
        return f"the coupling created {created:.4g} J of energy (limit {limit:.4g} J)"
    return None


# ------------------------------------------------------------------ summary
def summarize(result, scenario: Scenario, run_time: float, extra: dict | None = None) -> dict:
    """The scenario's ``summary.json`` from a results array (co-simulation or reference)."""
    N = scenario.n_segments
    r = result
    s = {"scenario": scenario.name, "n_links": 2, "n_segments": N, "discretization": scenario.discretization,
         "Kc": scenario.Kc, "Cc": scenario.Cc, "T_task": scenario.T_task, "elbow": scenario.elbow,
         "stop_time": float(r["time"][-1]), "run_time_s": run_time}
    s["max_abs_phi_deg"] = {f"phi[{i},{j}]": float(np.degrees(np.abs(r[f"plant.phi[{i},{j}]"]).max()))
                            for i in (1, 2) for j in range(1, N + 1)}
    for i in (1, 2):
        e = np.hypot(r[f"plant.x_tip[{i}]"] - r[f"controller.x_des[{i}]"],
                     r[f"plant.y_tip[{i}]"] - r[f"controller.y_des[{i}]"])
        s.setdefault("max_tip_error_m", {})[f"link {i}"] = float(e.max())
        s.setdefault("rms_tip_error_m", {})[f"link {i}"] = float(np.sqrt(np.mean(e ** 2)))
    from harness.verification import checks as ck
    # the torques that acted on the arm: the controller's in a torque system, the plant's interface
    # springs' (tau_if, M_if) in an interface system (ck.applied_torque)
    s["peak_joint_torque_Nm"] = {f"tau[{i}]": float(np.abs(ck.applied_torque(r, f"tau[{i}]")).max()) for i in (1, 2)}
    s["peak_lumped_moment_Nm"] = {f"M[{i},{j}]": float(np.abs(ck.applied_torque(r, f"M[{i},{j}]")).max())
                                  for i in (1, 2) for j in range(1, N + 1)}
    s["friction_work_J"] = float(r["plant.W_fric"][-1])
    created = ck.coupling_energy(r)
    s["coupling_energy_J"] = float(created[-1])
    s["max_abs_coupling_energy_J"] = float(np.abs(created).max())
    # the passivity observer of the co-simulated system (the controller's own account, as for a
    # moving reference): its minimum (J) and the verdict of harness.verification.checks.check_cosim_passivity
    s["passivity_min_J"] = float(np.min(ck.passivity_observer(r)))
    from harness.controllers import controller_spec

    # a law without a storage function (computed torque, composite) has no passivity verdict
    if controller_spec(scenario.controller).storage:
        s["passive"] = bool(ck.check_cosim_passivity(r).passed)
    else:  # without a storage function the ledger above is the arm's energy balance, not the coupling's
        s.update(passive=None, coupling_energy_J=None, max_abs_coupling_energy_J=None, passivity_min_J=None)
    if extra:
        s.update(extra)
    return s


class PreparedSystems:
    """The closed-loop systems of one process, built and extracted once and reused run after run.

    For each topology and coupling kind (``torque``, ``interface``), the first :meth:`get`
    builds both FMUs and the system with the FMUs' default parameters into ``folder`` and
    extracts it there; later runs pass their parameters as start values
    (:func:`harness.engine.master.cosimulate` ``parameters``) and instantiate the extracted FMUs again.
    The values set are the same, in the same order, as through a system built with them, so
    the results are the same. ``folder`` must belong to this process alone.
    """

    def __init__(self, folder):
        self.folder = Path(folder)
        self._systems: dict = {}
        #: wall time (s) spent building and extracting, per (topology tag, kind)
        self.prepare_s: dict = {}

    def get(self, n_segments: int, discretization: str, kind: str, controller: str = "energy"):
        """``(system, work_dir, paths)``: the read system, the folder its FMUs are extracted
        into, and the built files (:func:`harness.build.build_system`)."""
        from harness.build import build_system, topology_tag
        from harness.controllers import controller_spec
        from harness.engine.ssp import read_ssp

        model = controller_spec(controller).model
        key = (topology_tag(2, n_segments, discretization), kind) + (() if model == "EnergyController" else (model,))
        if key not in self._systems:
            t0 = time.perf_counter()
            paths = build_system(2, n_segments, discretization, self.folder / "fmus", reuse=True, kind=kind,
                                 controller=controller_spec(controller).base)
            root = self.folder / "_".join((key[0], kind) + key[2:])
            system = read_ssp(paths["ssp"], root / "ssp")
            self._systems[key] = (system, root / "instances", paths)
            self.prepare_s[key] = time.perf_counter() - t0
        return self._systems[key]


def run_scenario(name: str, out_dir, step: float = DEFAULT_STEP, coupling: str = "gauss-seidel",
                 output_interval: float | None = None, engine: str = "fmpy",
                 build_dir=None, progress=False, figures: bool = True,
                 systems: PreparedSystems | None = None, **overrides) -> dict:
    """Run a paper scenario and write ``results.csv``, ``summary.json`` and the figures into ``out_dir``.

    ``engine`` is ``"fmpy"`` (the project's master on the FMUs), ``"libcosim"``
    (the same ``.ssp`` in DNV's libcosim, Jacobi coupling) or ``"reference"`` (the
    monolithic ODE, no FMI); both co-simulation engines stop an unstable run with the
    same monitor, chosen by the scenario's ``monitor`` (:attr:`Scenario.monitor`: the energy-based
    law's coupling energy, :func:`energy_monitor`, or divergence alone). ``output_interval`` (s) defaults to
    :func:`output_interval_for` the step. ``systems`` (engine ``"fmpy"``): take the FMUs and
    the system from this :class:`PreparedSystems` instead of building them into ``build_dir``
    (many runs in one process). ``overrides`` go to :func:`make_scenario`.
    Returns the summary. Raises :class:`harness.engine.master.CoSimulationError` (with the
    results kept on disk) when the run fails, goes unstable or is interrupted;
    ``summary.json`` then records the failure.
    """
    from harness.build import build_system, topology_tag
    from harness.engine.master import CoSimulationError, CoSimulationInterrupted, cosimulate

    from harness.files import write_json

    sc = check_settings(name, step=step, coupling=coupling, output_interval=output_interval, engine=engine,
                        **overrides)  # everything, before anything is built or written
    if output_interval is None:
        output_interval = output_interval_for(step)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    csv_path = out_dir / "results.csv"
    t0 = time.perf_counter()
    extra = {"engine": engine}
    if engine == "reference" and sc.controller == "energy":
        result = reference_run(sc, output_interval=output_interval)
        _write_csv(result, csv_path)
    elif engine == "reference" and sc.controller != "energy":
        raise ParameterError("engine", engine, f"the monolithic reference runs the energy-based law only, not "
                             f"{sc.controller}")
    elif engine in ("fmpy", "libcosim"):
        build_dir = Path(build_dir) if build_dir is not None else out_dir / "fmus"
        params = sc.fmu_parameters()
        if coupling not in SCHEMES:
            raise ParameterError("coupling", coupling, f"must be one of {', '.join(SCHEMES)}")
        kind, base = SCHEMES[coupling]
        from harness.controllers import check_coupling, law_monitor

        check_coupling(sc.controller, coupling)
        if systems is not None and engine == "fmpy":
            system, work_dir, paths = systems.get(sc.n_segments, sc.discretization, kind, sc.controller)
            ssp, start_values = system, params
        else:
            paths = build_system(2, sc.n_segments, sc.discretization, build_dir, reuse=True,
                                 plant_parameters=params["plant"], controller_parameters=params["controller"],
                                 stop_time=sc.stop_time, kind=kind, controller=sc.controller)
            ssp, start_values, work_dir = paths["ssp"], None, None
        if engine == "libcosim":
            base = "jacobi"  # libcosim's fixed-step algorithm
            coupling = "jacobi" if kind == "torque" else "interface-jacobi"
        from harness.controllers import controller_spec

        # the energy monitor reads the law's ledger with a damper that only dissipates; the energy-based
        # law through the joints alone books the moments it does not apply there, with either sign
        monitor = (energy_monitor(Kc=sc.Kc) if controller_spec(sc.controller).interface and sc.monitor == "coupling"
                   else law_monitor())
        extra.update({"controller": sc.controller, "step": step, "coupling": coupling, "ssp": str(paths["ssp"]),
                      "tag": topology_tag(2, sc.n_segments, sc.discretization)})
        try:
            if engine == "libcosim":
                from harness.engine.libcosim_engine import cosimulate_libcosim
                result = cosimulate_libcosim(paths["ssp"], sc.stop_time, step, output_interval=output_interval,
                                             csv_path=csv_path, progress=progress, monitor=monitor)
            else:
                result = cosimulate(ssp, sc.stop_time, step, coupling=base, parameters=start_values,
                                    output_interval=output_interval, csv_path=csv_path,
                                    progress=progress, monitor=monitor, work_dir=work_dir)
        except CoSimulationError as exc:
            interrupted = isinstance(exc, CoSimulationInterrupted)
            summary = {"scenario": sc.name, "failed": True, "interrupted": interrupted,
                       "error": str(exc), "failed_at_s": exc.time, "results": str(csv_path),
                       "run_time_s": time.perf_counter() - t0, **extra}
            if interrupted:
                summary["signal"] = _signal_name(exc.signal)
            write_json(out_dir / "summary.json", summary)
            raise
    else:
        raise ParameterError("engine", engine, "must be fmpy, libcosim or reference")
    summary = summarize(result, sc, time.perf_counter() - t0, extra)
    summary["failed"] = False
    write_json(out_dir / "summary.json", summary)
    if figures:
        from harness.figures import scenario_figures
        summary["figures"] = [str(p) for p in scenario_figures(result, sc, out_dir)]
        write_json(out_dir / "summary.json", summary)
    return summary


def _signal_name(signum) -> str | None:
    """``SIGINT``, ``SIGTERM``, ... of a signal number (None for None)."""
    import signal

    return None if signum is None else signal.Signals(signum).name


def _write_csv(result, path):
    import csv
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(result.dtype.names)
        for row in result:
            w.writerow([repr(float(x)) for x in row])
