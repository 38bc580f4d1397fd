"""The long runs of ``flexarm verify``, as plain functions a worker process can run.

Each takes paths and numbers and returns numpy arrays and floats (picklable),
so :mod:`harness.verify` can spread them over the machine's cores.
"""
from __future__ import annotations

import time

import numpy as np

from harness.verification import checks as ck
from harness.engine.master import CoSimulationError, cosimulate

#: The pose-holding experiment of the passivity search: the paper's gains holding
#: the stretched arm, released from a small bend of link 1 (1e-3 rad per spring,
#: U_c(0) = 2.4 J). A run the energy monitor stops counts as not passive.
HOLD_START = {f"phi0[1,{j}]": 1e-3 for j in range(1, 5)}
#: The paper's virtual stiffness (N/m): the observer takes U_c at the plant's state.
KC = 4e5


def run_cosim(ssp, stop_time, step, coupling, parameters=None, output_interval=None, monitor=True, Kc=4e5):
    """One co-simulation; returns ``{"result", "status", "wall_s", "stepping_wall_s", "steps", "step",
    "coupling"}`` (result up to a failure; ``wall_s`` the whole call, ``stepping_wall_s`` the
    co-simulation steps alone, ``steps`` how many were taken)."""
    from harness.scenarios import energy_monitor

    t0 = time.perf_counter()
    timings = {}
    try:
        r = cosimulate(ssp, stop_time, step, coupling=coupling, parameters=parameters,
                       output_interval=output_interval, monitor=energy_monitor(Kc=Kc) if monitor else None,
                       timings=timings)
        status = "ok"
    except CoSimulationError as exc:
        r, status = exc.result, str(exc)
    # the steps alone (doStep, exchange, recording): wall_s also counts extracting, loading and
    # initializing the FMUs, which in a short run is most of it
    stepping = sum(v for k, v in timings.items() if k != "steps")
    return {"result": r, "status": status, "wall_s": time.perf_counter() - t0, "stepping_wall_s": stepping,
            "steps": int(timings.get("steps", 0)), "step": step, "coupling": coupling}


def run_reference(name, stop_time):
    """The monolithic reference of a paper scenario up to ``stop_time``."""
    from harness.scenarios import make_scenario, reference_run

    t0 = time.perf_counter()
    r = reference_run(make_scenario(name), stop_time=stop_time)
    return {"result": r, "wall_s": time.perf_counter() - t0}


def passivity_scan(ssp, coupling, steps, stop_time):
    """The interface passivity observer for each step (largest first).

    Returns rows ``{"step", "min_observer_J", "throughput_J", "passive", "status"}``.
    """
    rows = []
    for h in steps:
        run = run_cosim(ssp, stop_time, h, coupling,
                        parameters={"plant": {"integrator": "DOPRI5", "tolerance": 1e-10, **HOLD_START},
                                    "controller": {"trajectory": 0}},
                        output_interval=h, monitor=True)
        r = run["result"]
        check = ck.check_cosim_passivity(r, Kc=KC)
        rows.append({"step": h, "min_observer_J": check.value, "throughput_J": ck.interface_throughput(r),
                     "created_J": float(ck.coupling_energy(r, KC)[-1]),
                     "passive": bool(check.passed and run["status"] == "ok"), "status": run["status"],
                     "observer": np.column_stack([r["time"], ck.passivity_observer(r, KC)])[::max(1, r.size // 400)]})
    return rows


def run_scheme(name, scheme, step, stop_time, build_dir):
    """A paper scenario with one coupling scheme (:data:`harness.scenarios.SCHEMES`)."""
    from harness.build import build_system
    from harness.scenarios import SCHEMES, make_scenario

    sc = make_scenario(name)
    kind, base = SCHEMES[scheme]
    params = sc.fmu_parameters()
    ssp = build_system(2, 4, "paper", build_dir, reuse=False, plant_parameters=params["plant"],
                       controller_parameters=params["controller"], stop_time=stop_time, kind=kind)["ssp"]
    out = run_cosim(str(ssp), stop_time, step, base, None, max(step, 1e-3), True, sc.Kc)
    out["scheme"] = scheme
    return out


def closed_loop_quantities(name, n_segments, discretization, stop_time, step, tolerance, out_dir,
                           beam_damping=True):
    """One paper scenario through the FMUs with the interface scheme (Gauss-Seidel) at ``step``
    (s) and plant ``tolerance``, ``n_segments`` bars per link: the quantities that have a
    continuum limit, as the largest over the run.

    Returns ``{"N", "discretization", "tip_deflection_m"`` (link 1's tip from where a rigid
    link at the hub's angle would put it), ``"root_moment_Nm"`` (the moment in link 1's root
    spring, ``b_11 sin phi_11``), ``"tip_error_m"`` (link 2's tip from its desired position),
    ``"max_abs_phi_11_deg"``, ``"wall_s"``, ``"status"}``.

    ``beam_damping``: the Rayleigh damping per spring is the paper's (for its 4 bars) times
    ``N / 4``, the bar chain of one Kelvin-Voigt beam (a spring stands for a bar of length
    ``l = L / N``: ``b = EI / l`` and ``c = eta I / l``); with the paper's ``c`` on every
    spring whatever N, the beam's damping grows with N and there is no continuum limit."""
    from pathlib import Path

    from fmu_src.model import ArmModel
    from harness.engine.master import read_results
    from harness.scenarios import make_scenario, run_scenario

    t0 = time.perf_counter()
    out = Path(out_dir)
    extra = {}
    if beam_damping:
        extra["c"] = list(make_scenario(name).arm_parameters().c * n_segments / 4.0)
    try:
        run_scenario(name, out, step=step, coupling="interface-gauss-seidel", n_segments=n_segments,
                     discretization=discretization, stop_time=stop_time, tolerance=tolerance,
                     output_interval=max(step, 1e-3), figures=False, **extra)
        status = "ok"
    except CoSimulationError as exc:
        status = str(exc)
    r = read_results(out / "results.csv")
    sc = make_scenario(name, n_segments=n_segments, discretization=discretization, **extra)
    p = sc.arm_parameters()
    b11 = float(ArmModel(p).spring_b[0])
    th = r["plant.theta[1]"]
    rigid = np.column_stack([p.L[0] * np.cos(th), p.L[0] * np.sin(th)])
    tip1 = np.column_stack([r["plant.x_tip[1]"], r["plant.y_tip[1]"]])
    tip2 = np.column_stack([r["plant.x_tip[2]"], r["plant.y_tip[2]"]])
    des2 = np.column_stack([r["controller.x_des[2]"], r["controller.y_des[2]"]])
    return {"N": int(n_segments), "discretization": discretization, "status": status,
            "tip_deflection_m": float(np.max(np.linalg.norm(tip1 - rigid, axis=1))),
            "root_moment_Nm": float(np.max(np.abs(b11 * np.sin(r["plant.phi[1,1]"])))),
            "tip_error_m": float(np.max(np.linalg.norm(tip2 - des2, axis=1))),
            "max_abs_phi_11_deg": float(np.degrees(np.max(np.abs(r["plant.phi[1,1]"])))),
            "wall_s": time.perf_counter() - t0, "stop_time": float(r["time"][-1])}
