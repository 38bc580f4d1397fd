"""The straight scenario end to end: through the FMUs and through the monolithic reference, same run.

Prints the wall time of the paper's straight scenario (2 s) co-simulated
through the two FMUs (fmpy master, Gauss-Seidel, default step; ``--repeat``
runs, the first of which also loads the compiled kernels; the heap is
collected before each), end to end: the FMUs extracted and instantiated, the
run, and the energy checks (passivity observer, coupling energy). Also the
same task integrated as one ODE (the monolithic reference), their ratio, the
real-time factor, and the cost of one macro step (last run) split into

* plant integration: time inside ``PlantSimulator.advance`` (the library call
  the plant FMU's doStep makes);
* controller: time inside ``EnergyController.actions`` and ``Trajectory.desired_state``
  (the controller FMU's law and its desired tips);
* FMI overhead: what the FMUs' doStep calls cost beyond those two, plus the
  getReal/setReal exchange of the connections, plus recording.

    python benchmarks/bench_cosim.py [--step 5e-5] [--stop-time 2.0] [--coupling gauss-seidel]
    python benchmarks/bench_cosim.py --coupling interface-gauss-seidel --step 1e-3
    python benchmarks/bench_cosim.py --coupling interface-gauss-seidel --step 1e-2 --integrator BDF5 --tolerance 1e-5 --accuracy

``--accuracy`` also runs the same system (same coupling and step) with the plant at RADAU5,
tolerance 1e-11, and prints how far the timed run is from it: the largest tip distance (m) and
the relative difference of the largest ``|phi_11|``: what a looser plant tolerance costs.
"""
from __future__ import annotations

import argparse
import gc
import tempfile
import time

import numpy as np

from fmu_src.kernels import STATS
from harness.verification import checks as ck
from harness.build import build_system
from harness.engine.master import cosimulate
from harness.scenarios import DEFAULT_STEP, SCHEMES, energy_monitor, make_scenario, reference_run


class _Timer:
    """Wraps a method of the model library to accumulate its wall time.

    The FMUs run in this process and import the model library they carry under the name
    ``harness.build.embedded_package()`` gives it; :func:`embedded_library` imports the host's
    identical sources under that name first, so that the FMUs use those very modules and
    wrapping their classes times exactly what happens inside the FMUs' doStep calls.
    """

    def __init__(self, cls, name):
        self.cls, self.name, self.orig = cls, name, getattr(cls, name)
        self.total, self.calls, self.last = 0.0, 0, None
        timer = self

        def wrapped(*args, **kwargs):
            timer.last = args[0]  # the instance (its counters are read after the run)
            a = time.perf_counter()
            try:
                return timer.orig(*args, **kwargs)
            finally:
                timer.total += time.perf_counter() - a
                timer.calls += 1
        setattr(cls, name, wrapped)

    def restore(self):
        setattr(self.cls, self.name, self.orig)


def embedded_library():
    """The modules ``plant``, ``controller`` and ``trajectory`` of the model library under the
    name the FMUs built from this ``fmu_src`` import it by (its sources' hash,
    :func:`harness.build.embedded_package`), imported from the host's sources if no FMU has
    imported them yet: the FMUs then find them in ``sys.modules`` and run them."""
    import importlib
    import importlib.util
    import sys

    from harness.build import FMU_SRC, embedded_package

    name = embedded_package()
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, FMU_SRC / "__init__.py",
                                                      submodule_search_locations=[str(FMU_SRC)])
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return tuple(importlib.import_module(f"{name}.{m}") for m in ("plant", "controller", "trajectory"))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--step", type=float, default=DEFAULT_STEP)
    ap.add_argument("--stop-time", type=float, default=2.0)
    ap.add_argument("--coupling", default="gauss-seidel")
    ap.add_argument("--integrator", default=None,
                    help="the plant FMU's step integrator (default: the scenario's, auto)")
    ap.add_argument("--tolerance", type=float, default=None,
                    help="the plant FMU's relative tolerance (default: the FMU's, 1e-8)")
    ap.add_argument("--accuracy", action="store_true",
                    help="also measure the distance from the same run with the plant at RADAU5, tolerance 1e-11")
    ap.add_argument("--repeat", type=int, default=2,
                    help="co-simulation runs (the first in a process also loads the compiled kernels)")
    args = ap.parse_args(argv)
    sc = make_scenario("straight", stop_time=args.stop_time)
    n_steps = int(round(args.stop_time / args.step))

    t0 = time.perf_counter()
    reference_run(sc, stop_time=args.stop_time)
    wall_ref = time.perf_counter() - t0

    with tempfile.TemporaryDirectory() as tmp:
        params = sc.fmu_parameters()
        if args.integrator is not None:
            params["plant"]["integrator"] = args.integrator
        if args.tolerance is not None:
            params["plant"]["tolerance"] = args.tolerance
        kind, base = SCHEMES[args.coupling]
        ssp = build_system(2, sc.n_segments, sc.discretization, tmp, plant_parameters=params["plant"],
                           controller_parameters=params["controller"], stop_time=sc.stop_time, kind=kind)["ssp"]
        plant, controller, trajectory = embedded_library()
        walls = []
        for _ in range(max(1, args.repeat)):
            timings = {}
            t_plant = _Timer(plant.PlantSimulator, "advance")
            t_ctrl = _Timer(controller.EnergyController, "actions")
            t_traj = _Timer(trajectory.Trajectory, "desired_state")
            try:
                # Each run starts from a collected heap, as a fresh process would: otherwise the
                # garbage of earlier runs triggers a full collection (about 40 ms here, with
                # numba loaded) inside whichever run happens to cross the threshold.
                gc.collect()
                t0 = time.perf_counter()
                result = cosimulate(ssp, args.stop_time, args.step, coupling=base,
                                    output_interval=max(1e-3, args.step), monitor=energy_monitor(Kc=sc.Kc),
                                    timings=timings)
                # the energy checks of the run: passivity observer and coupling energy
                checks = [ck.check_cosim_passivity(result), ck.check_system_balance(result, limit=1e-4)]
                walls.append(time.perf_counter() - t0)
            finally:
                t_plant.restore()
                t_ctrl.restore()
                t_traj.restore()
        wall_fmu = walls[-1]
        if args.accuracy:
            tight = {**params["plant"], "integrator": "RADAU5", "tolerance": 1e-11}
            ref_ssp = build_system(2, sc.n_segments, sc.discretization, f"{tmp}/tight", plant_parameters=tight,
                                   controller_parameters=params["controller"], stop_time=sc.stop_time,
                                   kind=kind)["ssp"]
            tight_result = cosimulate(ref_ssp, args.stop_time, args.step, coupling=base,
                                      output_interval=max(1e-3, args.step))
    if t_plant.calls < n_steps:
        raise SystemExit("the FMUs did not run the model library this process imported under their "
                         "package's name, so the split cannot be measured")
    plant_step, ctrl_step = t_plant.total / n_steps, (t_ctrl.total + t_traj.total) / n_steps
    per_step = wall_fmu / n_steps
    fmu_plant = timings["doStep plant"] / n_steps
    fmu_ctrl = timings["doStep controller"] / n_steps
    exchange = timings["exchange"] / n_steps
    record = timings["record"] / n_steps
    fmi_overhead = (fmu_plant - plant_step) + (fmu_ctrl - ctrl_step) + exchange + record

    print(f"straight scenario, {args.stop_time:g} s, {args.coupling}, step {args.step:g} s ({n_steps} macro steps)")
    for k, w in enumerate(walls):
        speed = (f"{args.stop_time / w:.1f} times faster than real time" if w < args.stop_time
                 else f"{w / args.stop_time:.1f} times slower than real time")
        print(f"  run {k + 1}: FMUs, master, energy checks : {w:8.3f} s wall  ({speed})"
              f"{'  (loads the compiled kernels)' if k == 0 and len(walls) > 1 else ''}")
    for c in checks:
        print(f"  {c.name}: {'pass' if c.passed else 'FAIL'} ({c.value:.3g} {c.unit}, limit {c.limit:.3g})")
    if args.accuracy:
        tip = max(float(np.max(np.hypot(result[f"plant.x_tip[{i}]"] - tight_result[f"plant.x_tip[{i}]"],
                                        result[f"plant.y_tip[{i}]"] - tight_result[f"plant.y_tip[{i}]"])))
                  for i in (1, 2))
        phi, phi_tight = (float(np.max(np.abs(r["plant.phi[1,1]"]))) for r in (result, tight_result))
        print(f"  from the plant at RADAU5 1e-11 (same coupling and step): tips {tip:.2e} m, "
              f"max |phi_11| {(phi - phi_tight) / phi_tight:+.2e}")
    print(f"  co-simulation through the FMUs : {wall_fmu:8.3f} s wall  ({wall_fmu / args.stop_time:.3f} x real time)")
    print(f"  monolithic reference (LSODA)   : {wall_ref:8.2f} s wall  ({wall_ref / args.stop_time:.2f} x real time)")
    print(f"  ratio FMUs / reference         : {wall_fmu / wall_ref:8.2f}")
    print(f"  per macro step                 : {1e6 * per_step:8.1f} us")
    sim = t_plant.last
    work = ", ".join(f"{v / n_steps:.1f} {k}" for k, v in zip(STATS, sim.stats) if v)
    print(f"    plant integration            : {1e6 * plant_step:8.1f} us ({sim.method}, per macro step: {work})")
    print(f"    controller law, trajectory   : {1e6 * ctrl_step:8.1f} us")
    print(f"    FMI overhead                 : {1e6 * fmi_overhead:8.1f} us "
          f"(doStep plant {1e6 * (fmu_plant - plant_step):.1f}, doStep controller "
          f"{1e6 * (fmu_ctrl - ctrl_step):.1f}, exchange {1e6 * exchange:.1f}, recording {1e6 * record:.1f})")
    print(f"    master loop, rest            : {1e6 * (per_step - fmu_plant - fmu_ctrl - exchange - record):8.1f} us")


if __name__ == "__main__":
    main()
