"""libcosim's ECCO on the torque system, straight scenario: its rows for the coupling-scheme table.

ECCO (energy-conservation-based co-simulation, libcosim's ``ecco_algorithm`` through libcosimpy)
exchanges like Jacobi and sets every macro step from the power residual of the power bonds, here
``tau[i]`` with ``dtheta[i]`` and ``M[i,j]`` with ``dphi[i,j]`` (plant side: the input times the
speed it acts on; controller side: the output times the speed it read). Each run is measured like
the project's schemes (``flexarm verify``'s scheme table, :func:`harness.coupling_study.scheme_errors`)
against the monolithic reference: the relative error of max |phi_11|, the largest tip distance,
the passivity observer, the wall time, the macro steps taken and the largest step taken.
ECCO's time points are its own: the results are interpolated linearly onto the reference's 1e-3 s
grid (from the end of ECCO's first step) before they are compared.

    python benchmarks/bench_ecco.py [--tolerances 1e-3 1e-4] [--stop-time 2] [--out ecco.json]

Takes about a minute per simulated 2 s at tolerance 1e-4 here, 6-7 minutes at 1e-6.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from harness.build import build_system  # noqa: E402
from harness.coupling_study import scheme_errors  # noqa: E402
from harness.engine.libcosim_engine import cosimulate_ecco  # noqa: E402
from harness.engine.master import CoSimulationError  # noqa: E402
from harness.scenarios import energy_monitor, make_scenario  # noqa: E402
from harness.verify_jobs import run_reference  # noqa: E402


def torque_bonds(n_links: int = 2, n_segments: int = 4) -> list:
    """The power bonds of the torque system: each joint torque with its joint speed, each lumped
    moment with its spring's rate, on both sides."""
    names = [(f"tau[{i}]", f"dtheta[{i}]") for i in range(1, n_links + 1)]
    names += [(f"M[{i},{j}]", f"dphi[{i},{j}]") for i in range(1, n_links + 1) for j in range(1, n_segments + 1)]
    return [(("plant", u, y), ("controller", u, y)) for u, y in names]


def on_grid(result, grid):
    """``result`` (on ECCO's time points) interpolated linearly onto the times ``grid``."""
    out = np.empty(grid.size, dtype=result.dtype)
    for name in result.dtype.names:
        out[name] = np.interp(grid, result["time"], result[name])
    return out


def ecco_row(ssp, reference, stop_time, tolerance, Kc, **params) -> dict:
    """One ECCO run at ``tolerance`` (J) measured against ``reference`` (recorded every 1e-3 s)."""
    stats: dict = {}
    t0 = time.perf_counter()
    try:
        r = cosimulate_ecco(ssp, stop_time, torque_bonds(), tolerance=tolerance, monitor=energy_monitor(Kc=Kc),
                            stats=stats, **params)
        status = "ok"
    except CoSimulationError as exc:
        r, status = exc.result, str(exc)
    wall = time.perf_counter() - t0
    t_ref = reference["time"]
    grid = t_ref[(t_ref >= r["time"][0]) & (t_ref <= min(r["time"][-1], stop_time) + 1e-12)]
    e = scheme_errors(on_grid(r, grid), reference)
    po = e["passivity"]
    return {"scheme": "libcosim ECCO", "tolerance_J": tolerance, "status": status[:120],
            "passive": bool(status == "ok" and po.passed), "min_passivity_observer_J": e["min_observer_J"],
            "min_observer_over_dissipated": po.value,
            "phi11_error": e["phi11_error"], "tip_distance_m": e["tip_distance_m"],
            "coupling_energy_over_crossed": e["coupling_energy_over_crossed"], "wall_s": wall,
            "steps": stats.get("steps", 0), "min_step_s": stats.get("min_step_s"),
            "largest_step_s": stats.get("max_step_s"), "mean_step_s": float(r["time"][-1]) / max(1, stats.get("steps", 1)),
            "simulated_s": float(r["time"][-1]), **{k: v for k, v in params.items()}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tolerances", type=float, nargs="+", default=[1e-3, 1e-4])
    ap.add_argument("--stop-time", type=float, default=2.0)
    ap.add_argument("--max-step", type=float, default=1e-2)
    ap.add_argument("--out", default=None, help="write the rows as JSON here")
    args = ap.parse_args(argv)
    sc = make_scenario("straight")
    params = sc.fmu_parameters()
    with tempfile.TemporaryDirectory(prefix="bench_ecco_") as tmp:
        ssp = build_system(2, 4, "paper", tmp, plant_parameters=params["plant"],
                           controller_parameters=params["controller"], stop_time=args.stop_time)["ssp"]
        ref = run_reference("straight", args.stop_time)
        print(f"monolithic reference: {ref['wall_s']:.1f} s", flush=True)
        rows = []
        for tol in args.tolerances:
            row = ecco_row(ssp, ref["result"], args.stop_time, tol, sc.Kc, max_step=args.max_step)
            rows.append(row)
            print(f"ECCO tol {tol:g} J: {row['status'][:60]}; passive {row['passive']} (min observer "
                  f"{row['min_passivity_observer_J']:.3g} J); max |phi_11| error {row['phi11_error']:+.2e}, "
                  f"tip {row['tip_distance_m']:.2e} m; {row['steps']} steps (largest {row['largest_step_s']:.3g} s, "
                  f"smallest {row['min_step_s']:.3g} s, mean {row['mean_step_s']:.3g} s); wall {row['wall_s']:.1f} s",
                  flush=True)
    if args.out:
        Path(args.out).write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
