"""Time a fresh FMU's first steps in a new process, as a host sees them.

    python benchmarks/first_step.py FMU [--integrator NAME] [--steps 1]

Loads ``FMU`` with fmpy (extracting it to a new folder), instantiates, initializes and
times the first ``fmi2DoStep`` (1e-3 s). The plant's numba kernels are compiled by
``flexarm build`` into the cache the FMU loads from; without that cache the first step
compiles them (about 20 s on this machine). Prints one line; ``--json`` prints a dict.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time


def first_step(fmu: str, integrator: str | None = None, steps: int = 1) -> dict:
    """``{"load_s", "first_step_s", "steps_s"}``: load + instantiate + initialize, the first
    ``fmi2DoStep`` of 1e-3 s, and all ``steps`` steps (s)."""
    t0 = time.perf_counter()
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(fmu)
    folder = extract(fmu)
    try:
        s = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName="first")
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        if integrator is not None:
            vr = {v.name: v.valueReference for v in md.modelVariables}
            s.setString([vr["integrator"]], [integrator])
        s.enterInitializationMode()
        s.exitInitializationMode()
        t1 = time.perf_counter()
        s.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3)
        t2 = time.perf_counter()
        for k in range(1, steps):
            s.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
        t3 = time.perf_counter()
        s.terminate()
        s.freeInstance()
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return {"load_s": t1 - t0, "first_step_s": t2 - t1, "steps_s": t3 - t1}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("fmu")
    ap.add_argument("--integrator")
    ap.add_argument("--steps", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    r = first_step(args.fmu, args.integrator, args.steps)
    if args.json:
        print(json.dumps(r))
    else:
        print(f"{args.fmu}: load, instantiate, initialize {r['load_s']:.2f} s; first fmi2DoStep "
              f"{r['first_step_s']:.3f} s; {args.steps} steps {r['steps_s']:.3f} s")


if __name__ == "__main__":
    sys.exit(main())
