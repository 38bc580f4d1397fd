"""`flexarm sweep` on a local Dask cluster: 64 runs of the 2x4 task, 2 workers against 1.

The task: the straight scenario (2 s) through the interface system at 1e-2 s, the paper's 2 x 4
arm, over a grid of 8 virtual stiffnesses x 8 payloads (64 runs). Each worker count runs the
whole sweep into a fresh folder (:func:`harness.sweep.run_sweep`, no figures) and prints

* the wall time end to end, of the cluster start, of the warm-up (every worker starting its
  run process and building and extracting the FMUs, all at once) and of the runs alone (first
  submission to the last row written), and the speed-up of 2 workers over 1 for the runs and
  end to end;
* where a worker's time went, per run: inside ``run_scenario`` (the run itself, as its
  ``run_time_s``; the first run of each run process includes building and extracting the
  FMUs, printed apart), and the overhead outside it: starting the guarded run process,
  handing the run to that process and back (the rest of the task), and outside any task
  (scheduling: the scheduler's round trips, the client writing rows);
* what building and extracting before every run would cost instead (measured in this process:
  ``run_scenario`` with and without :class:`harness.scenarios.PreparedSystems`).

    python benchmarks/bench_sweep.py [--workers 1 2] [--runs-per-side 8]
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from harness.scenarios import PreparedSystems, run_scenario
from harness.sweep import parse_spec, run_sweep


def spec_text(side: int) -> str:
    kc = ", ".join(f"{1e5 * 2 ** (3 * k / (side - 1)):.6g}" for k in range(side))
    mp = ", ".join(f"{0.05 + 0.45 * k / (side - 1):.6g}" for k in range(side))
    return (f'scenario = "straight"\n[fixed]\ncoupling = "interface-gauss-seidel"\nstep = 1e-2\n'
            f"[grid]\nKc = [{kc}]\nm_payload = [{mp}]\n")


def one_sweep(spec, workers: int) -> dict:
    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
        t0 = time.perf_counter()
        stats = run_sweep(spec, Path(tmp) / "out", workers=workers, progress=False, figures=False)
        stats["end_to_end_s"] = time.perf_counter() - t0
    tasks = stats["tasks"]
    n = len(tasks)
    run = sum(t["run_time_s"] for t in tasks)
    start = sum(t["start_s"] or 0.0 for t in tasks)
    prepare = sum(t["prepare_s"] or 0.0 for t in tasks)
    task = sum(t["task_s"] for t in tasks)
    busy = workers * stats["wall_s"]
    warm = stats["warm_up"]
    stats.update(n=n, per_run_s=run / n, start_per_run_s=start / n, prepare_per_run_s=prepare / n,
                 handoff_per_run_s=(task - run - start) / n, scheduling_per_run_s=(busy - task) / n,
                 overhead_per_run_s=(busy - run) / n, workers_seen=len({t["worker"] for t in tasks}),
                 starts=sum(1 for t in tasks if t["start_s"]),
                 warm_start_s=[w["start_s"] for w in warm], warm_prepare_s=[w["prepare_s"] for w in warm],
                 warm_per_run_s=workers * stats["warm_up_s"] / n)
    bad = {k: v for k, v in stats["counts"].items() if k != "ok" and v}
    if bad:
        raise SystemExit(f"{workers} worker(s): not every run was ok: {bad}")
    return stats


def extraction_cost(repeat: int = 5) -> tuple[float, float]:
    """Median wall time (s) of one run of the task in this process: building and extracting
    every time (as `flexarm simulate` does) and with the systems prepared once."""
    kw = dict(step=1e-2, coupling="interface-gauss-seidel", figures=False)
    with tempfile.TemporaryDirectory(prefix="bench_sweep_x_") as tmp:
        systems = PreparedSystems(Path(tmp) / "prepared")
        run_scenario("straight", Path(tmp) / "w", build_dir=Path(tmp) / "fmus", **kw)  # warm: kernels, FMUs built
        run_scenario("straight", Path(tmp) / "w", systems=systems, **kw)
        each, once = [], []
        for _ in range(repeat):
            t0 = time.perf_counter()
            run_scenario("straight", Path(tmp) / "a", build_dir=Path(tmp) / "fmus", **kw)
            each.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            run_scenario("straight", Path(tmp) / "b", systems=systems, **kw)
            once.append(time.perf_counter() - t0)
    return statistics.median(each), statistics.median(once)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--runs-per-side", type=int, default=8, help="grid side (default 8: 64 runs)")
    args = ap.parse_args(argv)
    spec = parse_spec(spec_text(args.runs_per_side), "bench")
    print(f"{len(spec.runs)} runs of the straight scenario (2 s), interface-gauss-seidel at 1e-2 s, 2 x 4 arm")
    results = {}
    for w in args.workers:
        s = one_sweep(spec, w)
        results[w] = s
        print(f"\n{w} worker(s), {s['workers_seen']} used: {s['end_to_end_s']:.2f} s end to end = cluster start "
              f"{s['start_s']:.2f} s + warm-up {s['warm_up_s']:.2f} s + runs {s['wall_s']:.2f} s (+ the rest: "
              "reading the spec, closing the cluster)")
        print("  warm-up per worker: run process start " + ", ".join(f"{v:.2f} s" for v in s["warm_start_s"])
              + "; FMU build and extraction " + ", ".join(f"{v:.2f} s" for v in s["warm_prepare_s"]))
        print(f"  per run: {1e3 * s['per_run_s']:.1f} ms in run_scenario; overhead outside it "
              f"{1e3 * s['overhead_per_run_s']:.1f} ms = hand-off to the run process and back "
              f"{1e3 * s['handoff_per_run_s']:.1f} + scheduling {1e3 * s['scheduling_per_run_s']:.1f}"
              + (f" + run process restarts {1e3 * s['start_per_run_s']:.1f}" if s["starts"] else "")
              + f"; the warm-up spread over the runs: {1e3 * s['warm_per_run_s']:.1f} ms of worker time each")
    if 1 in results and 2 in results:
        a, b = results[1], results[2]
        print(f"\nspeed-up of 2 workers over 1: {a['wall_s'] / b['wall_s']:.2f} (runs), "
              f"{a['end_to_end_s'] / b['end_to_end_s']:.2f} (end to end, cluster start included); target >= 1.7")
    each, once = extraction_cost()
    print(f"one run in one process, median of 5: {1e3 * each:.0f} ms building and extracting each time "
          f"(as flexarm simulate), {1e3 * once:.0f} ms with the FMUs extracted once: {1e3 * (each - once):.0f} ms "
          "saved per run")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
