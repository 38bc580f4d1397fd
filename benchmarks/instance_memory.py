"""Resident memory over many instantiate / initialize / step / free cycles of one FMU in one process.

    python benchmarks/instance_memory.py [--cycles 10000] [--every 500] [--fmu plant|controller]

Each cycle is what a host does for one simulation (fmpy's FMU2Slave: instantiate, setup,
initialize, one doStep of 1e-3 s, terminate, freeInstance). Prints the resident set (VmRSS) every
``--every`` cycles and the growth per instance after the first ``--every`` (warm-up: imports,
compiled kernels, caches).
"""
import argparse
import gc
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def rss_kib() -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError("no VmRSS in /proc/self/status")


def cycles(fmu, n: int, every: int, report=print) -> list:
    """Run ``n`` cycles on ``fmu``; returns ``[(cycle, VmRSS in KiB, seconds)]`` every ``every``."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(fmu))
    folder = extract(str(fmu))
    curve = []
    t0 = time.perf_counter()
    for k in range(n + 1):
        s = FMU2Slave(guid=md.guid, unzipDirectory=folder, modelIdentifier=md.coSimulation.modelIdentifier,
                      instanceName=f"i{k}")
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        s.doStep(currentCommunicationPoint=0.0, communicationStepSize=1e-3)
        s.terminate()
        s.freeInstance()
        if k % every == 0:
            gc.collect()
            curve.append((k, rss_kib(), time.perf_counter() - t0))
            if report:
                report(f"{k:>7} cycles: VmRSS {curve[-1][1]} KiB, {curve[-1][2]:.1f} s")
    return curve


def growth_per_instance(curve) -> float:
    """Bytes per instance over the second half of ``curve``.

    The first instances warm up allocators and caches (a step of up to a few MiB, seen anywhere in
    the first few hundred cycles); a leak grows in every window, so the later half measures it."""
    (k0, r0, _), (k1, r1, _) = curve[len(curve) // 2], curve[-1]
    return (r1 - r0) * 1024.0 / (k1 - k0)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=10000)
    ap.add_argument("--every", type=int, default=500)
    ap.add_argument("--fmu", choices=("plant", "controller"), default="plant")
    args = ap.parse_args()
    from harness.build import build_controller, build_plant

    with tempfile.TemporaryDirectory(prefix="flexarm_mem_") as tmp:
        fmu = (build_plant if args.fmu == "plant" else build_controller)(2, 4, "paper", tmp)
        curve = cycles(fmu, args.cycles, args.every)
    print(f"growth over the second half of the run: {growth_per_instance(curve):.0f} bytes per instance")


if __name__ == "__main__":
    main()
