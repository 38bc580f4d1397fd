"""Start-up time of the command line: ``flexarm --help`` and ``flexarm simulate --help``.

Each command runs ``--repeat`` times in a fresh process; the script prints the median and the
fastest wall time of each, next to a bare ``python -c pass`` (the interpreter's own start, which
no change to flexarm can remove) so that a loaded machine is seen as such, and the total of
``python -X importtime`` for each command (the time spent importing modules, and the slowest
top-level imports). The goal: ``flexarm --help`` under 1 s on a quiet machine.

    python benchmarks/startup.py [--repeat 7] [--json startup.json]
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

COMMANDS = {
    "python -c pass": [sys.executable, "-c", "pass"],
    "flexarm --help": [sys.executable, "-m", "harness.cli", "--help"],
    "flexarm simulate --help": [sys.executable, "-m", "harness.cli", "simulate", "--help"],
    "flexarm sweep --help": [sys.executable, "-m", "harness.cli", "sweep", "--help"],
}


def wall_times(cmd, repeat: int) -> list[float]:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        out.append(time.perf_counter() - t0)
    return out


def import_time(cmd) -> dict:
    """``{"total_s", "slowest"}``: the sum of the top-level imports' cumulative times under
    ``-X importtime`` and the five slowest of them (s)."""
    r = subprocess.run([cmd[0], "-X", "importtime", *cmd[1:]], capture_output=True, text=True, check=True)
    top = []
    for line in r.stderr.splitlines():
        if not line.startswith("import time:") or "|" not in line:
            continue
        _, cumulative, name = line.split("|")
        try:
            us = int(cumulative.strip())
        except ValueError:  # the header line
            continue
        if not name.startswith("  "):  # top level: the name follows "| " directly
            top.append((us * 1e-6, name.strip()))
    top.sort(reverse=True)
    return {"total_s": sum(t for t, _ in top), "slowest": [[n, round(t, 4)] for t, n in top[:5]]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=7, help="fresh processes per command (default: 7)")
    ap.add_argument("--json", default=None, help="also write the numbers to this file")
    args = ap.parse_args(argv)
    env_note = f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f}"
    results = {}
    for name, cmd in COMMANDS.items():
        times = wall_times(cmd, args.repeat)
        results[name] = {"median_s": statistics.median(times), "min_s": min(times), **import_time(cmd)}
    base = results["python -c pass"]["median_s"]
    print(f"start-up, {args.repeat} fresh processes each ({env_note}):")
    for name, r in results.items():
        print(f"  {name:26s} median {r['median_s']:.3f} s, fastest {r['min_s']:.3f} s, "
              f"{r['median_s'] / base:4.1f} x python -c pass; imports {r['total_s']:.3f} s "
              f"(slowest: {', '.join(f'{n} {t:.3f}' for n, t in r['slowest'][:3])})")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"machine": env_note, "repeat": args.repeat, "results": results}, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
