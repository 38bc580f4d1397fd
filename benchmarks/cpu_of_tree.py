"""Run a command and report its wall time and the CPU time of its whole process tree.

``python benchmarks/cpu_of_tree.py -- CMD ...`` samples every descendant's CPU time (user + system)
with psutil every ``--every`` seconds and adds the last sample of each process (by pid and start
time), so that processes a tree does not wait for (Dask workers, their run processes) are counted
too; a process that lives less than one interval is missed, which the count of processes seen
lets one judge. Prints one JSON line: wall_s, cpu_s, processes, load average before and after.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import psutil


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--every", type=float, default=1.0, help="sampling interval, s (default 1)")
    ap.add_argument("--out", default=None, help="also write the JSON line to this file")
    ap.add_argument("cmd", nargs=argparse.REMAINDER)
    a = ap.parse_args(argv)
    cmd = a.cmd[1:] if a.cmd[:1] == ["--"] else a.cmd
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd)
    root = psutil.Process(proc.pid)
    seen: dict = {}

    def sample():
        try:
            procs = [root] + root.children(recursive=True)
        except psutil.NoSuchProcess:
            return
        for p in procs:
            try:
                c = p.cpu_times()
                seen[(p.pid, p.create_time())] = c.user + c.system  # own time only: no double count of waited children
            except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
                pass

    loads = []
    while proc.poll() is None:
        sample()
        loads.append(os.getloadavg()[0])
        time.sleep(a.every)
    wall = time.perf_counter() - t0
    res = {"cmd": cmd, "returncode": proc.returncode, "wall_s": round(wall, 1), "cpu_s": round(sum(seen.values()), 1),
           "processes": len(seen), "load_before": load0, "load_after": os.getloadavg(),
           "load_mean_1min": round(sum(loads) / max(len(loads), 1), 2)}
    line = json.dumps(res)
    print(line, flush=True)
    if a.out:
        with open(a.out, "a") as fh:
            fh.write(line + "\n")
    return proc.returncode


if __name__ == "__main__":
    sys.exit(main())
