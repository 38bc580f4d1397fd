"""Plant cost against the segment count (2 links): one right-hand side, and 1 s of free vibration.

Prints, for n_segments = 4 .. 256 per link, the cost of one right-hand-side
evaluation (library) and the wall time per simulated second of free vibration
through the FMU (fmpy FMU2Slave, communication step 1e-3 s, the FMU's
default integrator auto unless --integrator), with the growth exponents fitted over the table. Where 1 s would
take longer than --budget seconds of wall time, the run stops there and the
figure is the measured wall time divided by the simulated time reached (marked
"*"). Ratios are against n_segments = 4 in the same run.

    python benchmarks/bench_plant.py [--budget 60] [--max-segments 256] [--integrator BDF5]
"""
from __future__ import annotations

import argparse
import tempfile
import time

import numpy as np

from fmu_src import ArmParameters, PlantSimulator
from harness.build import build_plant
from harness.engine.fmu_instance import FMUInstance


def rhs_cost(N, repeats=None):
    sim = PlantSimulator(ArmParameters(n_segments=N))
    sim.reset(phi0=np.full((2, N), 0.2 / N))
    y = sim.y
    repeats = repeats or max(20, int(20000 / N ** 1.5))
    sim.rhs(0.0, y)
    t0 = time.perf_counter()
    for _ in range(repeats):
        sim.rhs(0.0, y)
    return (time.perf_counter() - t0) / repeats


def free_vibration(N, out_dir, budget, h=1e-3, T=1.0, integrator="LSODA"):
    path = build_plant(2, N, "paper", out_dir)
    start = {f"phi0[1,{j}]": 0.2 / N for j in range(1, N + 1)}  # smooth initial bend, 0.2 rad in total
    start["integrator"] = integrator
    with FMUInstance(path, f"bench{N}") as fmu:
        fmu.initialize(start)
        t0 = time.perf_counter()
        t = 0.0
        while t < T - 1e-12:
            fmu.do_step(h)
            t += h
            if time.perf_counter() - t0 > budget:
                break
        wall = time.perf_counter() - t0
    return wall / t, t


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--budget", type=float, default=60.0, help="wall seconds per FMU run (default 60)")
    ap.add_argument("--max-segments", type=int, default=256)
    ap.add_argument("--integrator", default="auto", help="the plant FMU's integrator (default: its default, auto)")
    args = ap.parse_args(argv)
    Ns = [N for N in (4, 8, 16, 32, 64, 128, 256) if N <= args.max_segments]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        print(f"{'N/link':>7} {'n_q':>5} {'rhs [ms]':>10} {'x N=4':>7} {'wall/sim s':>11} {'x N=4':>8} {'sim [s]':>8}",
              flush=True)
        over_budget = False
        for N in Ns:
            c = rhs_cost(N)
            if over_budget:
                # One communication step alone can outlast the budget here (seen: 231 s for
                # one 1e-3 s step at N = 128), so the FMU run is skipped, not guessed.
                rows.append((N, c, float("nan"), 0.0))
                print(f"{N:7d} {2 + 2 * N:5d} {c * 1e3:10.3f} {c / rows[0][1]:7.1f} {'skipped':>11} "
                      f"{'':>8} {'':>8}", flush=True)
                continue
            w, reached = free_vibration(N, tmp, args.budget, integrator=args.integrator)
            over_budget = reached < 1.0 - 1e-9
            rows.append((N, c, w, reached))
            mark = "*" if over_budget else " "
            print(f"{N:7d} {2 + 2 * N:5d} {c * 1e3:10.3f} {c / rows[0][1]:7.1f} {w:10.2f}{mark} "
                  f"{w / rows[0][2]:8.1f} {reached:8.3f}", flush=True)
    for label, col in (("rhs", 1), ("free vibration", 2)):
        ok = [r for r in rows if np.isfinite(r[col])]
        N = np.array([r[0] for r in ok], float)
        y = np.array([r[col] for r in ok])
        k = np.polyfit(np.log(N), np.log(y), 1)[0]
        k_tail = np.polyfit(np.log(N[-3:]), np.log(y[-3:]), 1)[0] if len(N) >= 3 else float("nan")
        print(f"fitted growth exponent, {label}: N^{k:.2f} overall, N^{k_tail:.2f} over the last three")


if __name__ == "__main__":
    main()
