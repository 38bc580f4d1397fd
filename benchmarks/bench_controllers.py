"""Cost of one control step of each law, the paper's argument measured: the energy-based law needs
the tip kinematics only; computed torque solves the rigid model, the composite law the flexible one.

For each topology (2 x 4, 2 x 16, 2 x 64 by default) and law, the time of one evaluation of
the law from the measured joint and spring angles and rates (``actions``, what the controller FMU's
doStep runs, desired tips included), the least over ``--repeat`` interleaved rounds of ``--calls`` calls at
random states along the straight path, and its ratio to the energy-based law's in the same run
(timings on a loaded machine compare as ratios). ``--clock cpu`` (the default) times the thread's
CPU time, which a loaded machine inflates far less than the wall time (the time spent waiting for a
core is not counted); ``--clock wall`` the wall time.

    python benchmarks/bench_controllers.py [--segments 4 16 64] [--calls 200] [--repeat 5] [--clock cpu|wall]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from fmu_src.controller import EnergyController
from fmu_src.joint_control import CompositeControl, ComputedTorque, JointPD
from fmu_src.model import ArmModel
from fmu_src.parameters import ArmParameters
from fmu_src.trajectory import STRAIGHT, Trajectory


def laws(p):
    traj = Trajectory(STRAIGHT, p.L, T_task=2.0, elbow=-1)
    return {"energy": EnergyController(ArmModel(p), 4e5, 1e3, traj),
            # the same law in numpy, as the comparators are written: the cost of the law, not of numba
            "energy (numpy)": EnergyController(ArmModel(p), 4e5, 1e3, traj, compiled=False),
            "pd": JointPD(p, traj, [20.0, 8.0], [6.0, 2.0]),
            "pd-zvd": JointPD(p, traj, [20.0, 8.0], [6.0, 2.0], shaping=2),
            "computed-torque": ComputedTorque(p, traj, 25.0, 10.0),
            "composite": CompositeControl(p, traj, 25.0, 10.0)}


def time_laws(built, states, calls, repeat, clock=time.perf_counter):
    """Seconds per call of each law: the least over ``repeat`` rounds, the laws interleaved in every
    round (on a loaded machine the least is the least disturbed, and every law sees the same load)."""
    for law in built.values():
        for s in states[:3]:
            law.actions(*s)  # compiled kernels loaded, caches warm
    best = {name: np.inf for name in built}
    for _ in range(repeat):
        for name, law in built.items():
            t0 = clock()
            for k in range(calls):
                law.actions(*states[k % len(states)])
            best[name] = min(best[name], (clock() - t0) / calls)
    return best


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--segments", type=int, nargs="+", default=[4, 16, 64])
    ap.add_argument("--calls", type=int, default=200)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--clock", choices=("cpu", "wall"), default="cpu",
                    help="thread CPU time (default) or wall time per call")
    a = ap.parse_args(argv)
    clock = time.thread_time if a.clock == "cpu" else time.perf_counter
    rng = np.random.default_rng(0)
    print(f"{'arm':>6} {'law':>16} {'us/step':>10} {'x energy':>9}   ({a.clock} time)")
    for N in a.segments:
        p = ArmParameters(n_links=2, n_segments=N)
        states = [(np.array([0.3, -0.6]) + rng.normal(scale=0.05, size=2), rng.normal(scale=0.3, size=2),
                   rng.normal(scale=2e-3, size=(2, N)), rng.normal(scale=0.05, size=(2, N)), float(t))
                  for t in rng.uniform(0.0, 2.0, 50)]
        t0 = time.perf_counter()
        built = laws(p)
        setup = time.perf_counter() - t0
        times = time_laws(built, states, a.calls, a.repeat, clock)
        for name, t in times.items():
            print(f"{f'2x{N}':>6} {name:>16} {t * 1e6:10.1f} {t / times['energy']:9.2f}")
        print(f"{'':>6} (setting the laws up took {setup:.2f} s: the composite law's LQR and the "
              "shaper's eigenproblem)")


if __name__ == "__main__":
    main()
