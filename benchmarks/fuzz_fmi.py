"""Fuzz both FMUs with random FMI call sequences, each in its own process, and print the counts.

    python benchmarks/fuzz_fmi.py [--sequences 2000] [--first-seed 0] [--ops 60] [--workers 2]
                                  [--fmi-version 3 [--misuse]] [--log runs.jsonl]

Half the sequences go to the plant (FlexibleArm_2x4), half to the controller
(EnergyController_2x4); a FlexibleArm_1x3 supplies FMU states of another FMU. Outcomes: ok, crash,
hang (no answer within --timeout s), nan (a non-finite Real with fmi2OK), poisoned (the host's
environment or signal handlers changed). Exit code 1 if any sequence was not ok.

``--fmi-version 3`` fuzzes the FMI 3.0 twins instead (harness.testing.fmi3_fuzz); ``--misuse`` adds the
calls only the guard in front of their binary survives (freed and garbage handles, FMU states
freed twice, model-exchange functions): build them without a C compiler (``FLEXARM_CC=/bin/false``)
to see what they do to a host without it.
"""
import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from harness.build import build_controller, build_plant  # noqa: E402
from harness.testing import fmi3_fuzz, fmi_fuzz  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequences", type=int, default=2000)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--ops", type=int, default=60, help="calls per sequence (default 60)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--timeout", type=float, default=120.0)
    ap.add_argument("--fmi-version", type=int, choices=(2, 3), default=2)
    ap.add_argument("--misuse", action="store_true", help="FMI 3.0: also calls with freed or garbage handles")
    ap.add_argument("--log", type=Path, help="append one JSON line per sequence (FMU, seed, outcome, calls, "
                    "detail) to this file, as the sequences end (the counts so far survive a run that is stopped)")
    args = ap.parse_args()
    v = args.fmi_version
    fuzz = fmi3_fuzz if v == 3 else fmi_fuzz
    extracted = fuzz.extracted
    with tempfile.TemporaryDirectory(prefix="flexarm_fuzz_") as tmp:
        tmp = Path(tmp)
        other = extracted(build_plant(1, 3, "paper", tmp, fmi_version=v), tmp / "other")
        targets = {"plant": (extracted(build_plant(2, 4, "paper", tmp, fmi_version=v), tmp / "plant"), other),
                   "controller": (extracted(build_controller(2, 4, "paper", tmp, fmi_version=v), tmp / "controller"),
                                  other)}
        per = args.sequences // 2
        seeds = range(args.first_seed, args.first_seed + per)
        t0 = time.perf_counter()

        def progress(done, total):
            if done % 50 == 0 or done == total:
                print(f"\r  {done}/{total} sequences, {time.perf_counter() - t0:.0f} s", end="", file=sys.stderr,
                      flush=True)

        extra = {"misuse": args.misuse} if v == 3 else {}
        log = open(args.log, "a") if args.log else None

        def on_result(name, seed, r):
            if log:
                log.write(json.dumps({"fmi": v, "fmu": name, "seed": seed, "outcome": r["outcome"], "calls": r["calls"],
                                      "seconds": round(r["seconds"], 2), "detail": r["detail"][:400]}) + "\n")
                log.flush()

        r = fuzz.campaign(targets, seeds, workers=args.workers, n_ops=args.ops, timeout=args.timeout,
                          progress=progress, on_result=on_result, **extra)
        if log:
            log.close()
    print(file=sys.stderr)
    print(f"FMI {v}.0{' with misuse' if args.misuse else ''}: seeds {seeds.start}..{seeds.stop - 1} on each FMU, "
          f"{args.ops} calls per sequence, "
          f"{r['calls']} calls, {r['seconds']:.0f} s")
    for name, counts in r["counts"].items():
        print(f"{name:>10}: " + ", ".join(f"{k} {v}" for k, v in counts.items()))
    for f in r["failures"][:20]:
        print(f"  {f['fmu']} seed {f['seed']}: {f['outcome']}: {f['detail'][:400]}")
    return 1 if r["failures"] else 0


if __name__ == "__main__":
    sys.exit(main())
