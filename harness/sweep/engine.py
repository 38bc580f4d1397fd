"""A sweep on Dask: :func:`run_sweep` starts (or joins) a cluster, sends the runs, and appends one
row per run to ``runs.csv`` as runs finish.

The runs go to a Dask cluster (a local one of worker processes, one thread each, by default,
:func:`_start_client`); every worker first starts its guarded run process and builds and extracts
the FMUs the runs need (:func:`harness.sweep.runner.warm_up_worker`, all workers at once), then
takes runs (:func:`harness.sweep.runner.run_on_worker`). A second call with the same spec and
folder runs only what is missing (:func:`harness.sweep.store._check_out`). :class:`Progress` is the
line on stderr; at the end :func:`harness.sweep.figures.sweep_figures` draws the figures.
"""
from __future__ import annotations

import csv
import io
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path

from harness.sweep.figures import sweep_figures
from harness.sweep.runner import GuardedRunner, _shutdown_worker_runners, run_on_worker, warm_up_worker
from harness.sweep.spec import SpecError, SweepSpec, _one_line
from harness.sweep.store import EXTRA_COLUMNS, METRICS, STATUSES, _cell, _check_out, columns

class Progress:
    """One line on stderr: runs done, failed, unstable, rate and time left."""

    def __init__(self, total: int, done: int, enabled: bool):
        self.total, self.done0, self.enabled = total, done, enabled
        self.done, self.failed, self.unstable = done, 0, 0
        self.t0 = time.perf_counter()

    def update(self, status: str | None = None) -> None:
        if status is not None:
            self.done += 1
            self.failed += status in ("failed", "timeout")
            self.unstable += status == "unstable"
        if not self.enabled:
            return
        elapsed = time.perf_counter() - self.t0
        new = self.done - self.done0
        rate = new / elapsed if elapsed > 0 and new else 0.0
        left = (self.total - self.done) / rate if rate > 0 else float("nan")
        width = 24
        filled = int(width * self.done / self.total) if self.total else width
        eta = f"{int(left) // 60}:{int(left) % 60:02d}" if math.isfinite(left) else "-:--"
        print(f"\r  [{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} runs, {self.failed} failed or timed out, "
              f"{self.unstable} unstable, {rate:.2f} runs/s, {eta} left ", end="", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.enabled:
            print(file=sys.stderr, flush=True)


def _start_client(scheduler: str | None, workers: int | None):
    import logging

    import dask
    from dask.distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise SpecError(f"--scheduler {scheduler}: cannot connect ({_one_line(exc, 200)})") from None
    # the worker processes start with SIGINT ignored: Ctrl-C at a terminal reaches the whole
    # process group, and it is this process that stops the sweep (and then the cluster)
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        # the runs happen in the workers' child processes: profiling the workers' own threads
        # (every 10 ms by default) would only take CPU from them
        # silence_logs CRITICAL: when a sweep stops (Ctrl-C, SIGTERM) the scheduler closes before its
        # workers, whose next heartbeat then logs a traceback at ERROR level; what a run did is in
        # runs.csv, and a worker that dies reaches the sweep as the failed future of its run
        with dask.config.set({"distributed.worker.profile.enabled": False}):
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                                   silence_logs=logging.CRITICAL)
    finally:
        if main:
            signal.signal(signal.SIGINT, old)
    return Client(cluster), cluster


def run_sweep(spec: SweepSpec, out_dir, *, scheduler: str | None = None, workers: int | None = None,
              keep_runs: bool = False, progress: bool = True, figures: bool = True) -> dict:
    """Run the sweep ``spec`` on Dask, recording each run in ``out_dir/runs.csv`` as it finishes.

    Parameters
    ----------
    spec : SweepSpec
        From :func:`harness.sweep.spec.load_spec` or :func:`~harness.sweep.spec.parse_spec`.
    out_dir : str or Path
        Folder of ``runs.csv`` (one row per run, :func:`harness.sweep.store.columns`), ``sweep.json`` and
        ``spec.toml`` (what it holds), the figures, and with ``keep_runs`` ``runs/<run>/``
        (each run's ``results.csv`` and ``summary.json``). Runs already in ``runs.csv`` (any
        status) are not run again.
    scheduler : str, optional
        Address of a running Dask scheduler (``tcp://host:8786``); by default a local cluster
        of ``workers`` worker processes, one thread each.
    workers : int, optional
        Local worker processes (default: the machine's cores).
    keep_runs : bool
        Keep each run's ``results.csv`` and ``summary.json``.
    progress : bool
        A progress line on stderr.
    figures : bool
        Draw :func:`harness.sweep.figures.sweep_figures` at the end.

    Returns
    -------
    dict
        ``{"total", "done_before", "ran", "counts" (per status), "start_s" (cluster start),
        "warm_up_s" and "warm_up" (every worker starting its run process and building and
        extracting the FMUs; per worker: start_s, prepare_s, worker), "wall_s" (from the first
        run submitted to the last row written), "tasks" (per run: key, status, run_time_s,
        task_s, prepare_s, start_s, worker), "figures"}``.
    """
    from harness.files import FolderLock

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with FolderLock(out, "flexarm sweep"):  # one sweep at a time writes into out
        return _sweep_locked(spec, out, scheduler, workers, keep_runs, progress, figures)


def _sweep_locked(spec, out, scheduler, workers, keep_runs, progress, figures) -> dict:
    old_rows, done = _check_out(spec, out, keep_runs)
    todo = [r for r in spec.runs if spec.key(r) not in done]
    # the same run twice in a spec (a sampled value equal to another) is run once
    todo = list({spec.key(r): r for r in todo}.values())
    header = columns(spec)
    stats = {"total": len({spec.key(r) for r in spec.runs}), "done_before": len(done), "ran": 0,
             "counts": {s: 0 for s in STATUSES}, "wall_s": 0.0, "start_s": 0.0, "warm_up_s": 0.0, "warm_up": [],
             "tasks": [], "figures": []}
    for r in old_rows:
        if r.get("run") in {spec.key(x) for x in spec.runs} and r.get("status") in stats["counts"]:
            stats["counts"][r["status"]] += 1
    if progress:
        print(f"sweep: {stats['total']} runs, {len(done)} recorded already, {len(todo)} to run", file=sys.stderr)
    if todo:
        _run_all(spec, out, header, todo, stats, scheduler, workers, keep_runs, progress)
    if figures:
        stats["figures"] = [str(p) for p in sweep_figures(spec, out)]
    return stats


def systems_of(spec: SweepSpec, runs) -> list:
    """The ``(n_segments, discretization, kind)`` of the systems that ``runs`` need."""
    from harness.scenarios import SCHEMES

    out = []
    for run in runs:
        st = spec.settings(run)
        key = (int(st.get("segments", 4)), st.get("discretization", "paper"),
               SCHEMES[st.get("coupling", "gauss-seidel")][0])
        if st.get("controller", "energy") != "energy":
            key += (st["controller"],)
        if key not in out:
            out.append(key)
    return out


def _run_all(spec, out, header, todo, stats, scheduler, workers, keep_runs, progress):
    from dask.distributed import as_completed

    t0 = time.perf_counter()
    client, cluster = _start_client(scheduler, workers)
    stats["start_s"] = time.perf_counter() - t0
    bar = Progress(stats["total"], stats["done_before"], progress)
    futures = {}
    try:
        tag = os.urandom(4).hex()
        # every worker starts its run process and builds and extracts the FMUs, all at once
        if not client.scheduler_info()["workers"]:
            try:
                client.wait_for_workers(1, timeout=120)
            except TimeoutError:
                raise SpecError(f"--scheduler {scheduler}: no worker joined within 120 s") from None
        t_warm = time.perf_counter()
        warm = [client.submit(warm_up_worker, systems_of(spec, todo), workers=[addr], allow_other_workers=False,
                              key=f"flexarm-warm-up-{i}-{tag}", pure=False)
                for i, addr in enumerate(client.scheduler_info()["workers"])]
        stats["warm_up"] = client.gather(warm)
        stats["warm_up_s"] = time.perf_counter() - t_warm
        for run in todo:
            key = spec.key(run)
            f = client.submit(run_on_worker, spec.scenario, spec.settings(run), spec.timeout, keep_runs,
                              key=f"flexarm-run-{key}-{tag}", pure=False)
            futures[f] = (key, run)
        t1 = time.perf_counter()
        bar.update()
        from harness.files import write_atomic

        written = set()
        if not (out / "runs.csv").exists():
            first = io.StringIO()
            csv.writer(first).writerow(header)
            write_atomic(out / "runs.csv", first.getvalue())
        with open(out / "runs.csv", "a", newline="") as fh:
            for f in as_completed(futures):
                key, run = futures.pop(f)
                try:
                    res = f.result()
                except Exception as exc:  # the task itself was lost (a worker died under it)
                    res = {"row": {"status": "failed", "message": _one_line(f"{type(exc).__name__}: {exc}")},
                           "files": {}}
                row = {**res["row"], "worker": res.get("worker")}
                if key in written:  # never twice in runs.csv
                    continue
                if keep_runs and res.get("files"):
                    # the run's files first, each whole (temporary name, then renamed): a run has
                    # its row only once its files are complete
                    d = out / "runs" / key
                    d.mkdir(parents=True, exist_ok=True)
                    for name, data in res["files"].items():
                        write_atomic(d / name, data)
                line = io.StringIO()
                csv.writer(line).writerow([_cell(v) for v in [key, *(run[n] for n in spec.varied),
                                                              row.get("status"), row.get("message", ""),
                                                              *(row.get(m) for m in METRICS),
                                                              *(row.get(m) for m in EXTRA_COLUMNS)]])
                try:
                    fh.write(line.getvalue())
                    fh.flush()
                    os.fsync(fh.fileno())
                except OSError as exc:
                    raise OSError(exc.errno, exc.strerror, str(out / "runs.csv")) from None
                written.add(key)
                stats["ran"] += 1
                stats["counts"][row["status"]] += 1
                stats["tasks"].append({"key": key, "status": row["status"], "run_time_s": row.get("run_time_s"),
                                       **{k: res.get(k) for k in ("task_s", "prepare_s", "start_s", "worker")}})
                bar.update(row["status"])
        stats["wall_s"] = time.perf_counter() - t1
    finally:
        bar.close()
        for f in futures:
            f.cancel()
        try:
            client.run(_shutdown_worker_runners)
        except Exception:  # the cluster may be gone already (Ctrl-C); its workers' run processes
            pass           # end by themselves when their worker does
        client.close()
        if cluster is not None:
            cluster.close()
            # a worker stopped mid-run (Ctrl-C, SIGTERM) could not remove its runner's folder
            GuardedRunner._remove_stale()

