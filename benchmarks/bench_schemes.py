"""Coupling schemes at large communication steps, against the monolithic reference, same run.

For each scheme (plain Jacobi and Gauss-Seidel on the torque system, and both on
the interface system, where the virtual springs are handed across and integrated
by the plant) and each step (1e-4, 1e-3, 1e-2 s): whether the run completes,
max |phi_11| against the reference, the largest tip distance, the energy the
coupling created relative to the energy that crossed the interface, the minimum
of the passivity observer, and the wall time (with the reference's in the same
run, and the real-time factor).

    python benchmarks/bench_schemes.py [--scenario straight] [--steps 1e-4,1e-3,1e-2]
"""
from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from harness.build import build_system
from harness.coupling_study import scheme_errors
from harness.engine.master import CoSimulationError, cosimulate
from harness.scenarios import SCHEMES, energy_monitor, make_scenario, reference_run


def run_scheme(sc, scheme, h, build_dir):
    kind, base = SCHEMES[scheme]
    params = sc.fmu_parameters()
    ssp = build_system(2, sc.n_segments, sc.discretization, build_dir, reuse=True,
                       plant_parameters=params["plant"], controller_parameters=params["controller"],
                       stop_time=sc.stop_time, kind=kind)["ssp"]
    t0 = time.perf_counter()
    try:
        r = cosimulate(ssp, sc.stop_time, h, coupling=base, output_interval=max(h, 1e-3) if h <= 1e-3 else h,
                       monitor=energy_monitor(Kc=sc.Kc))
        status = "ok"
    except CoSimulationError as exc:
        r, status = exc.result, f"unstable at {exc.time:.3g} s"
    return r, status, time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", default="straight")
    ap.add_argument("--steps", default="1e-4,1e-3,1e-2")
    ap.add_argument("--schemes", default=",".join(SCHEMES))
    args = ap.parse_args(argv)
    sc = make_scenario(args.scenario)
    t0 = time.perf_counter()
    ref = reference_run(sc, output_interval=1e-3)
    wall_ref = time.perf_counter() - t0
    phi_ref = math.degrees(float(np.max(np.abs(ref["plant.phi[1,1]"]))))
    print(f"{args.scenario} scenario, {sc.stop_time:g} s; monolithic reference {wall_ref:.2f} s wall, "
          f"max |phi_11| {phi_ref:.6f} deg")
    print("| scheme | step (s) | status | max \\|phi_11\\| error | max tip distance (m) | coupling energy / crossed "
          "| min passivity observer (J) | wall (s) | wall s per simulated s |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    with tempfile.TemporaryDirectory() as tmp:
        for scheme in args.schemes.split(","):
            for h in (float(x) for x in args.steps.split(",")):
                r, status, wall = run_scheme(sc, scheme, h, Path(tmp))
                e = scheme_errors(r, ref)
                simulated = float(r["time"][-1])
                print(f"| {scheme} | {h:g} | {status} | {e['phi11_error']:+.2e}{'' if status == 'ok' else ' (partial)'} | "
                      f"{e['tip_distance_m']:.2e} | {e['coupling_energy_over_crossed']:.2e} | "
                      f"{e['min_observer_J']:.3g} | {wall:.1f} | "
                      f"{wall / simulated if simulated > 0 else float('inf'):.2f} |", flush=True)


if __name__ == "__main__":
    main()
