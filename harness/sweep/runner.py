"""One sweep run, guarded: a child process of its own per Dask worker thread.

On a worker every run goes to a guarded child process (:class:`GuardedRunner`), which builds and
extracts each system once (:class:`harness.scenarios.PreparedSystems`) and runs
:func:`harness.scenarios.run_scenario` (:func:`execute_run`), exactly as ``flexarm simulate``
does; a run that kills that process (a crash in an FMU) is recorded as ``failed``, one that
outlasts its timeout as ``timeout``, and the next run gets a new process. The Dask tasks are
:func:`warm_up_worker` and :func:`run_on_worker`; the child and its worker talk through pipes,
one pickled message at a time (:func:`_send`, :func:`_receive`).

Test hook: the environment variable ``FLEXARM_SWEEP_FAULT``, JSON such as
``{"abort": {"Kc": 3e5}, "hang": {"Kc": 5e5}}``, makes the child process of every run whose
settings contain those values call :func:`os.abort` (a real crash) or hang.
"""
from __future__ import annotations

import json
import math
import os
import pickle
import select
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from harness.sweep.spec import _canonical, _one_line, scenario_arguments

FAULT_ENV = "FLEXARM_SWEEP_FAULT"


def _fault(settings: dict) -> None:
    """The test hook of :data:`FAULT_ENV` (see the module)."""
    spec = os.environ.get(FAULT_ENV)
    if not spec:
        return
    for action, match in json.loads(spec).items():
        if all(_canonical(settings.get(k)) == _canonical(v) for k, v in match.items()):
            if action == "abort":
                os.abort()
            if action == "hang":
                while True:
                    time.sleep(60)


def row_from_summary(summary: dict) -> dict:
    """The metric columns of ``runs.csv`` from a run's ``summary.json`` content (a value that is
    not finite is left out: an empty cell, never ``nan``)."""
    row = {"max_abs_phi_11_deg": summary["max_abs_phi_deg"]["phi[1,1]"],
           "max_tip_error_m": max(summary["max_tip_error_m"].values()),
           "peak_joint_torque_Nm": max(summary["peak_joint_torque_Nm"].values()),
           "coupling_energy_J": summary["coupling_energy_J"], "passivity_min_J": summary["passivity_min_J"],
           "run_time_s": summary["run_time_s"], "passive": summary["passive"], "end_time_s": summary["stop_time"]}
    return {k: v for k, v in row.items() if isinstance(v, bool) or (v is not None and math.isfinite(v))}


def _finite_part(result):
    """The rows of a results array before the first one with a value that is not finite (the
    row on which a diverging run was stopped)."""
    import numpy as np

    values = result.view((float, len(result.dtype.names))) if len(result) else np.empty((0, 1))
    bad = np.flatnonzero(~np.all(np.isfinite(values), axis=1))
    return result[:bad[0]] if bad.size else result


def execute_run(scenario: str, settings: dict, systems, work_dir, keep: bool = False) -> dict:
    """Run one sweep run with :func:`harness.scenarios.run_scenario` (no figures) in this process.

    Returns ``{"row": {status, message, metrics...}, "files": {name: bytes}}``; ``files`` holds
    ``results.csv`` and ``summary.json`` when ``keep``. A run the energy monitor stops is
    ``unstable``, any other error ``failed``; either way the metrics of what was recorded are kept.
    """
    from harness.engine.master import CoSimulationError, CoSimulationUnstable
    from harness.scenarios import make_scenario, run_scenario, summarize

    _fault(settings)
    kw = scenario_arguments(settings)
    run_dir = Path(tempfile.mkdtemp(prefix="run_", dir=work_dir))
    t0 = time.perf_counter()
    row = {}
    try:
        summary = run_scenario(scenario, run_dir, figures=False, systems=systems, **kw)
        row.update(row_from_summary(summary), status="ok", message="")
    except CoSimulationError as exc:
        row.update(status="unstable" if isinstance(exc, CoSimulationUnstable) else "failed", message=_one_line(exc))
        result = None if exc.result is None else _finite_part(exc.result)
        path = run_dir / "summary.json"
        failure = json.loads(path.read_text()) if path.is_file() else {}  # run_scenario's record of it
        row["run_time_s"] = failure.get("run_time_s", time.perf_counter() - t0)
        if result is not None and len(result):
            opts = {k: v for k, v in kw.items() if k not in ("step", "coupling", "output_interval")}
            summary = {**summarize(result, make_scenario(scenario, **opts), row["run_time_s"]), **failure}
            row.update(row_from_summary(summary))
            path.write_text(json.dumps({**summary, "status": row["status"]}, indent=2))
    except Exception as exc:  # a run must not take the sweep down; say what happened
        row.update(status="failed", message=_one_line(f"{type(exc).__name__}: {exc}"),
                   run_time_s=time.perf_counter() - t0)
    files = {}
    if keep:
        for name in ("results.csv", "summary.json"):
            if (run_dir / name).is_file():
                files[name] = (run_dir / name).read_bytes()
    shutil.rmtree(run_dir, ignore_errors=True)
    return {"row": row, "files": files}


def _send(fd: int, obj) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    data = struct.pack("<Q", len(data)) + data
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]


def _receive(fd: int, deadline: float | None = None):
    """One message from ``fd``; ``TimeoutError`` past ``deadline`` (``time.monotonic``), ``EOFError``
    if the other end closed."""
    def read(n):
        chunks, got = [], 0
        while got < n:
            if deadline is not None:
                left = deadline - time.monotonic()
                if left <= 0 or not select.select([fd], [], [], left)[0]:
                    raise TimeoutError
            chunk = os.read(fd, n - got)
            if not chunk:
                raise EOFError
            chunks.append(chunk)
            got += len(chunk)
        return b"".join(chunks)
    (n,) = struct.unpack("<Q", read(8))
    return pickle.loads(read(n))


def runner_main() -> None:
    """The guarded process: reads runs from stdin, answers on the stdout it was started with
    (its own prints go to stderr), until stdin closes. ``sys.argv[1]`` is its work folder."""
    if sys.platform.startswith("linux"):  # killed with the worker thread that started it, however it ends
        import ctypes
        try:
            ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if len(sys.argv) > 2 and os.getppid() != int(sys.argv[2]):
        return  # that thread is gone already
    reply = os.dup(1)
    os.dup2(2, 1)  # whatever an FMU or a library prints goes to the log, not into the answers
    work = Path(sys.argv[1])
    work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    from harness.scenarios import PreparedSystems  # noqa: F401  (the imports a run needs, before "ready")
    systems = PreparedSystems(work / "systems")
    try:
        _send(reply, {"ready": True, "import_s": time.perf_counter() - t0, "pid": os.getpid()})
        while True:
            request = _receive(0)
            prepared = dict(systems.prepare_s)
            if "prepare" in request:  # build and extract ahead of the runs
                for key in request["prepare"]:  # (n_segments, discretization, kind[, controller])
                    systems.get(*key)
                out = {}
            else:
                out = execute_run(request["scenario"], request["settings"], systems, work, request.get("keep", False))
            out["prepare_s"] = sum(v for k, v in systems.prepare_s.items() if k not in prepared)
            _send(reply, out)
    except (EOFError, BrokenPipeError):
        # the worker is gone without stopping this process (it kills it otherwise): nobody else
        # will remove the runner's folder
        shutil.rmtree(work.parent, ignore_errors=True)


class GuardedRunner:
    """Runs sweep runs one at a time in a child process of its own, restarted when it dies.

    The child (:func:`runner_main`) keeps its FMUs built and extracted between runs. A run
    that kills it is ``failed`` (with the signal and the child's last output), one that does not
    answer within its timeout is ``timeout`` (the child is killed); the next run starts a new
    child. ``work`` is this runner's folder (removed by :meth:`close`).
    """

    PREFIX = "flexarm_sweep_runner_"

    def __init__(self):
        self._remove_stale()
        self.work = Path(tempfile.mkdtemp(prefix=f"{self.PREFIX}{os.getpid()}_"))
        self.proc = None
        self.lock = threading.Lock()
        self.started = 0
        self.start_s = 0.0

    @classmethod
    def _remove_stale(cls) -> None:
        """Remove the folders of runners whose worker process is gone (killed before it could)."""
        for d in Path(tempfile.gettempdir()).glob(f"{cls.PREFIX}*_*"):
            try:
                pid = int(d.name[len(cls.PREFIX):].split("_")[0])
                os.kill(pid, 0)
            except ValueError:
                continue
            except ProcessLookupError:
                shutil.rmtree(d, ignore_errors=True)
            except PermissionError:  # another user's process: alive
                continue

    def _start(self) -> None:
        root = str(Path(__file__).resolve().parents[2])  # the harness this worker runs
        env = dict(os.environ)
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self.started += 1
        self.work.mkdir(parents=True, exist_ok=True)
        self.log_path = self.work / f"runner_{self.started}.log"
        t0 = time.perf_counter()
        with open(self.log_path, "wb") as log:
            self.proc = subprocess.Popen([sys.executable, "-c", "from harness.sweep.runner import runner_main; runner_main()",
                                          str(self.work / f"child_{self.started}"), str(os.getpid())],
                                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=log, env=env,
                                         start_new_session=True)
        try:
            _receive(self.proc.stdout.fileno(), time.monotonic() + 300)
        except (EOFError, TimeoutError, pickle.UnpicklingError):
            why = self._stop()
            raise RuntimeError(f"the run process did not start ({why}){self._log_tail()}") from None
        self.start_s = time.perf_counter() - t0

    def _log_tail(self, n: int = 3) -> str:
        try:
            lines = [ln for ln in self.log_path.read_text(errors="replace").splitlines() if ln.strip()]
        except OSError:
            return ""
        return ("; its last output: " + " | ".join(lines[-n:])) if lines else ""

    def _stop(self) -> str:
        """Kill the child (and anything it started); say how it ended."""
        proc, self.proc = self.proc, None
        if proc is None:
            return "not running"
        if proc.poll() is None:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        rc = proc.wait()
        for f in (proc.stdin, proc.stdout):
            try:
                f.close()
            except OSError:
                pass
        if rc < 0:
            try:
                return f"killed by signal {signal.Signals(-rc).name}"
            except ValueError:
                return f"killed by signal {-rc}"
        return f"exit code {rc}"

    def run(self, scenario: str, settings: dict, timeout: float, keep: bool = False) -> dict:
        """One run, guarded: ``{"row", "files", "prepare_s", "start_s"}``."""
        with self.lock:
            return self._run(scenario, settings, timeout, keep)

    def warm_up(self, systems, timeout: float = 300.0) -> dict:
        """Start the child if needed and have it build and extract ``systems`` (a list of
        ``(n_segments, discretization, kind)``): ``{"start_s", "prepare_s"}``. A failure here is
        only reported; the runs then start the child themselves."""
        with self.lock:
            start_s = 0.0
            try:
                if self.proc is None or self.proc.poll() is not None:
                    self._stop()
                    self._start()
                    start_s = self.start_s
                _send(self.proc.stdin.fileno(), {"prepare": list(systems)})
                out = _receive(self.proc.stdout.fileno(), time.monotonic() + timeout)
            except (RuntimeError, TimeoutError, EOFError, BrokenPipeError, pickle.UnpicklingError) as exc:
                self._stop()
                return {"start_s": start_s, "prepare_s": 0.0, "error": _one_line(exc) or type(exc).__name__}
            return {"start_s": start_s, "prepare_s": out.get("prepare_s", 0.0)}

    def _run(self, scenario, settings, timeout, keep):
        start_s = 0.0
        if self.proc is None or self.proc.poll() is not None:
            self._stop()
            try:
                self._start()
            except RuntimeError as exc:
                return {"row": {"status": "failed", "message": _one_line(exc)}, "files": {}, "start_s": 0.0}
            start_s = self.start_s
        t0 = time.perf_counter()
        try:
            _send(self.proc.stdin.fileno(), {"scenario": scenario, "settings": settings, "keep": keep})
            out = _receive(self.proc.stdout.fileno(), time.monotonic() + timeout)
        except TimeoutError:
            self._stop()
            out = {"row": {"status": "timeout", "message": f"no result after {timeout:g} s: the run's process "
                                                            "was stopped", "run_time_s": time.perf_counter() - t0},
                   "files": {}}
        except (EOFError, BrokenPipeError, pickle.UnpicklingError):
            why = self._stop()
            out = {"row": {"status": "failed", "message": _one_line(f"the run's process died ({why})"
                                                                     f"{self._log_tail()}"),
                           "run_time_s": time.perf_counter() - t0}, "files": {}}
        out["start_s"] = start_s
        return out

    def close(self, wait: bool = True) -> bool:
        """Stop the child and remove the folder (the runner can still run again); with
        ``wait=False`` only if no run is under way. Returns whether it was closed."""
        if not self.lock.acquire(blocking=wait):
            return False
        try:
            self._stop()
            shutil.rmtree(self.work, ignore_errors=True)
            return True
        finally:
            self.lock.release()


_LOCAL = threading.local()
_ALL_RUNNERS: list = []


def _close_runners() -> None:
    for r in _ALL_RUNNERS:
        r.close()


def _runner() -> GuardedRunner:
    """This worker thread's runner (made on first use)."""
    import atexit

    runner = getattr(_LOCAL, "runner", None)
    if runner is None:
        runner = _LOCAL.runner = GuardedRunner()
        if not _ALL_RUNNERS:
            atexit.register(_close_runners)
        _ALL_RUNNERS.append(runner)
    return runner


def warm_up_worker(systems) -> dict:
    """The Dask task sent to each worker before the runs: start its run process and build and
    extract ``systems`` there (:meth:`GuardedRunner.warm_up`), all workers at once."""
    out = _runner().warm_up(systems)
    out["worker"] = f"{os.uname().nodename}:{os.getpid()}"
    return out


def run_on_worker(scenario: str, settings: dict, timeout: float, keep: bool = False) -> dict:
    """The Dask task: one run through this worker thread's :class:`GuardedRunner`.

    Returns ``{"row", "files", "prepare_s", "start_s", "task_s", "worker"}``: the row's
    status, message and metrics, the kept files, the time (s) spent building and extracting
    FMUs and starting the run process for this run, the task's wall time, and the worker."""
    t0 = time.perf_counter()
    out = _runner().run(scenario, settings, timeout, keep)
    out["task_s"] = time.perf_counter() - t0
    out["worker"] = f"{os.uname().nodename}:{os.getpid()}"
    return out


def _shutdown_worker_runners() -> int:
    """Close this worker's idle run processes (sent to every worker when a sweep ends; a run of
    another sweep on the same cluster goes on). Returns how many were closed."""
    return sum(r.close(wait=False) for r in _ALL_RUNNERS)

