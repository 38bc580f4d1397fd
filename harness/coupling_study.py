"""Coupling error of the co-simulation against the monolithic reference, as the step shrinks."""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from .engine.master import CoSimulationError, cosimulate
from .scenarios import DEFAULT_OUTPUT_INTERVAL, energy_monitor, make_scenario, reference_run


def tip_difference(result, reference) -> float:
    """Largest distance (m) between the tips of the same link in two results on the same time grid."""
    n = min(result.size, reference.size)
    worst = 0.0
    for i in (1, 2):
        d = np.hypot(result[f"plant.x_tip[{i}]"][:n] - reference[f"plant.x_tip[{i}]"][:n],
                     result[f"plant.y_tip[{i}]"][:n] - reference[f"plant.y_tip[{i}]"][:n])
        worst = max(worst, float(d.max()))
    return worst


def scheme_errors(result, reference, grid_step: float = DEFAULT_OUTPUT_INTERVAL) -> dict:
    """How a co-simulation ``result`` compares with the monolithic ``reference`` (recorded every
    ``grid_step`` s): ``{"phi11_error"`` (relative error of max |phi_11| over the result's output
    times, the reference taken at the same times: at a coarse output a peak missed between two
    samples is the sampling's, not the coupling's), ``"tip_distance_m"``,
    ``"coupling_energy_over_crossed"`` (final coupling energy over the interface throughput),
    ``"crossed_J"``, ``"passivity"`` (the :func:`harness.verification.checks.check_cosim_passivity` verdict,
    whose value is the observer's minimum relative to the energy dissipated so far),
    ``"min_observer_J"`` (the passivity observer's minimum, J; 0 at t = 0)``}``.
    """
    from .verification import checks as ck

    grid = np.clip(np.round(result["time"] / grid_step).astype(int), 0, reference.size - 1)
    phi_ref = float(np.max(np.abs(reference["plant.phi[1,1]"][grid])))
    crossed = ck.interface_throughput(result)
    created = abs(float(ck.coupling_energy(result)[-1]))
    return {"phi11_error": float(np.max(np.abs(result["plant.phi[1,1]"]))) / phi_ref - 1,
            "tip_distance_m": tip_difference(result, reference[grid]),
            "coupling_energy_over_crossed": created / crossed if crossed > 0 else float("inf"),
            "crossed_J": crossed, "passivity": ck.check_cosim_passivity(result),
            "min_observer_J": float(np.min(ck.passivity_observer(result)))}


def coupling_study(scenario: str, steps, couplings=("gauss-seidel", "jacobi"), ssp=None, build_dir=None,
                   stop_time=None, progress=None, **overrides) -> dict:
    """Run ``scenario`` at each step with each coupling and measure it against the reference.

    Returns ``{"reference": {...}, "runs": [{"coupling", "step", "status", "tip_error_m",
    "max_phi11_deg", "phi11_change", "wall_s"}], "orders": {coupling: [observed orders]}}``.
    The observed order between consecutive steps is ``log(e1/e2)/log(h1/h2)``.
    """
    from .build import build_system

    sc = make_scenario(scenario, **overrides)
    T = sc.stop_time if stop_time is None else stop_time
    t0 = time.perf_counter()
    ref = reference_run(sc, output_interval=DEFAULT_OUTPUT_INTERVAL, stop_time=T)
    phi_ref = math.degrees(float(np.abs(ref["plant.phi[1,1]"]).max()))
    out = {"scenario": scenario, "stop_time": T,
           "reference": {"max_phi11_deg": phi_ref, "wall_s": time.perf_counter() - t0}, "runs": []}
    if ssp is None:
        params = sc.fmu_parameters()
        ssp = build_system(2, sc.n_segments, sc.discretization, Path(build_dir or "."), reuse=True,
                           plant_parameters=params["plant"], controller_parameters=params["controller"],
                           stop_time=sc.stop_time)["ssp"]
    for coupling in couplings:
        for h in steps:
            t0 = time.perf_counter()
            try:
                r = cosimulate(ssp, T, h, coupling=coupling, output_interval=DEFAULT_OUTPUT_INTERVAL,
                               monitor=energy_monitor(Kc=sc.Kc))
                status = "ok"
            except CoSimulationError as exc:
                r, status = exc.result, f"failed at t = {exc.time:.4g} s: {exc}"
            row = {"coupling": coupling, "step": h, "status": status, "wall_s": time.perf_counter() - t0}
            if status == "ok":
                phi = math.degrees(float(np.abs(r["plant.phi[1,1]"]).max()))
                row.update(tip_error_m=tip_difference(r, ref), max_phi11_deg=phi,
                           phi11_change=phi / phi_ref - 1.0)
            out["runs"].append(row)
            if progress:
                progress(row)
    out["orders"] = {}
    for coupling in couplings:
        runs = [r for r in out["runs"] if r["coupling"] == coupling and r["status"] == "ok"]
        out["orders"][coupling] = [
            math.log(a["tip_error_m"] / b["tip_error_m"]) / math.log(a["step"] / b["step"])
            for a, b in zip(runs, runs[1:]) if a["tip_error_m"] > 0 and b["tip_error_m"] > 0]
    return out
