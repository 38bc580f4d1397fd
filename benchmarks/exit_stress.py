"""Fresh processes that load the plant FMU in plain fmpy and exit: do any of them abort?

    python benchmarks/exit_stress.py [--processes 50] [--integrators RADAU5 DOPRI5 LSODA] [--load]
    python benchmarks/exit_stress.py --valgrind

Each process runs the script a new user would write (fmpy's FMU2Slave: instantiate, setup,
initialize, 50 steps of 1e-3 s, terminate, freeInstance, then the interpreter exits) on a freshly
built FlexibleArm_2x4. ``--load`` keeps the other core busy (numpy matrix products) meanwhile.
Prints the exit codes per integrator; exit code 1 if any process failed.

``--valgrind`` runs one such process under valgrind (numba switched off, so that it takes a
minute, not ten) and reports the invalid memory accesses after the script's last line: the root
cause of the exit-time abort ("corrupted double-linked list") was one, in pythonfmu's
``finalizePythonInterpreter``; ``--bare`` runs the same on an FMU built with pythonfmu's own binary.
"""
import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

SCRIPT = r'''
import sys
from fmpy import read_model_description, extract
from fmpy.fmi2 import FMU2Slave
fmu, integrator, steps = sys.argv[1], sys.argv[2], int(sys.argv[3])
md = read_model_description(fmu)
vr = {v.name: v.valueReference for v in md.modelVariables}
s = FMU2Slave(guid=md.guid, unzipDirectory=extract(fmu), modelIdentifier=md.coSimulation.modelIdentifier,
              instanceName="plant")
s.instantiate()
s.setupExperiment(startTime=0.0)
s.enterInitializationMode()
if integrator != "default":
    s.setString([vr["integrator"]], [integrator])
s.setReal([vr["phi0[1,1]"]], [0.05])
s.exitInitializationMode()
for k in range(steps):
    s.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
print(s.getReal([vr["theta[1]"]])[0])
s.terminate()
s.freeInstance()
'''


def build(folder, bare=False):
    from harness.build import build_plant

    env_cc = os.environ.get("FLEXARM_CC")
    if bare:
        os.environ["FLEXARM_CC"] = "/bin/false"  # no compiler: pythonfmu's own binary
    try:
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return build_plant(2, 4, "paper", folder)
    finally:
        if bare:
            if env_cc is None:
                os.environ.pop("FLEXARM_CC", None)
            else:
                os.environ["FLEXARM_CC"] = env_cc


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--processes", type=int, default=50)
    ap.add_argument("--integrators", nargs="+", default=["RADAU5", "DOPRI5", "LSODA"])
    ap.add_argument("--load", action="store_true", help="keep the other core busy")
    ap.add_argument("--valgrind", action="store_true")
    ap.add_argument("--bare", action="store_true", help="pythonfmu's own binary instead of the FMI guard")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="flexarm_exit_") as tmp:
        fmu = build(Path(tmp), args.bare)
        script = Path(tmp) / "plain_fmpy.py"
        script.write_text(SCRIPT)
        if args.valgrind:
            env = dict(os.environ, PYTHONMALLOC="malloc", FLEXARM_COMPILED="0")
            log = Path(tmp) / "valgrind.txt"
            t0 = time.perf_counter()
            res = subprocess.run(["valgrind", f"--log-file={log}", "--num-callers=20", sys.executable, str(script),
                                  str(fmu), "LSODA", "5"], capture_output=True, text=True, env=env)
            text = log.read_text()
            # accesses of freed memory at exit, where the abort happened (the dynamic loader's own
            # strncmp reports are a known valgrind false positive and left out)
            errors = [b for b in re.split(r"\n==\d+== \n", text) if "Invalid" in b and "is_dst" not in b]
            at_exit = [b for b in errors if "_dl_fini" in b or "__run_exit_handlers" in b]
            print(f"{'bare pythonfmu binary' if args.bare else 'FMI guard'}: exit code {res.returncode}, "
                  f"{len(errors)} invalid accesses, {len(at_exit)} at exit ({time.perf_counter() - t0:.0f} s)")
            for b in at_exit[:3]:
                print("\n".join(b.splitlines()[:8]))
            return 1 if at_exit else 0
        load = None
        if args.load:
            load = subprocess.Popen([sys.executable, "-c", "import numpy as np\nwhile True:\n"
                                     "    a = np.random.rand(300, 300); a @ a"])
        failed = 0
        try:
            for integrator in args.integrators:
                codes = Counter()
                t0 = time.perf_counter()
                for _ in range(args.processes):
                    r = subprocess.run([sys.executable, str(script), str(fmu), integrator, "50"], capture_output=True,
                                       text=True, timeout=300)
                    codes[r.returncode] += 1
                    if r.returncode != 0:
                        failed += 1
                        print(f"  {integrator}: exit code {r.returncode}: {r.stderr.strip()[-200:]}")
                print(f"{integrator}: {args.processes} processes{' (other core loaded)' if load else ''}: "
                      f"exit codes {dict(codes)}, {time.perf_counter() - t0:.0f} s")
        finally:
            if load is not None:
                load.kill()
        return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
