"""Parameter sweeps of the paper's scenarios on Dask: ``flexarm sweep SPEC.toml --out DIR``.

A sweep is a TOML file (read with :mod:`tomllib`)::

    scenario = "straight"            # or "loop"
    timeout = 600                    # s per run (optional, default 600)

    [fixed]                          # any `flexarm simulate` option (``_`` for ``-``) or plant parameter
    coupling = "interface-gauss-seidel"
    step = 1e-2                      # s
    m_payload = 0.2                  # kg

    [grid]                           # lists: every combination (full factorial)
    Kc = [1e5, 4e5]                  # N/m
    Cc = [0.0, 1e3]                  # N s/m

    [sample]                         # ranges: n points of a Latin hypercube (scipy.stats.qmc), seeded
    n = 8
    seed = 1
    EI = [5.0, 8.0]                  # [low, high], or {min = 5.0, max = 8.0, log = true}

The runs are every combination of the ``[grid]`` lists, each with every ``[sample]`` point.
:func:`load_spec` checks all of it, and every run's settings with the checks of ``flexarm
simulate`` (:func:`harness.scenarios.make_scenario`), before anything runs: a bad spec is one
:class:`SpecError` line naming the table, the key and the value.

:func:`run_sweep` sends the runs to a Dask cluster (a local one of worker processes, one thread
each, by default) and appends one row per run to ``DIR/runs.csv`` as runs finish (:data:`METRICS`,
:data:`EXTRA_COLUMNS`); a second call with the same spec and ``DIR`` runs only what is missing.
On a worker every run goes to a guarded child process (:class:`GuardedRunner`), which builds and
extracts each system once (:class:`harness.scenarios.PreparedSystems`) and runs
:func:`harness.scenarios.run_scenario`, exactly as ``flexarm simulate`` does; a run that kills
that process (a crash in an FMU) is recorded as ``failed``, one that outlasts ``timeout`` as
``timeout``, and the next run gets a new process. Then :func:`sweep_figures` draws heat maps of
the metrics and, when ``step`` and ``Kc`` vary, the stability map.

Test hook: the environment variable ``FLEXARM_SWEEP_FAULT``, JSON such as
``{"abort": {"Kc": 3e5}, "hang": {"Kc": 5e5}}``, makes the child process of every run whose
settings contain those values call :func:`os.abort` (a real crash) or hang.
"""
from __future__ import annotations

import csv
import hashlib
import io
import itertools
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
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from fmu_src.parameters import DISCRETIZATIONS, LINK_PARAMETERS, SCALAR_PARAMETERS, ParameterError
from harness.choices import MAX_SWEEP_RUNS


class SpecError(ValueError):
    """A sweep spec that cannot be run; the message is one line naming the key and the value."""


#: The `flexarm simulate` options a spec may set, with their kind: a number, an integer, or one
#: of a few strings. Plant parameters (:data:`fmu_src.parameters.LINK_PARAMETERS`,
#: ``SCALAR_PARAMETERS``) are numbers, per-link ones also a list with a value per link.
OPTIONS = {"coupling": "choice", "step": "number", "stop_time": "number", "output_interval": "number",
           "segments": "integer", "discretization": "choice", "Kc": "number", "Cc": "number",
           "T_task": "number", "elbow": "integer", "integrator": "choice", "tolerance": "number",
           "controller": "choice"}
#: Top-level keys of a spec.
TOP_KEYS = ("scenario", "timeout", "fixed", "grid", "sample")
#: Default time limit of one run (s).
DEFAULT_TIMEOUT = 600.0
#: The metrics of each run in ``runs.csv``, from the run's summary (:func:`harness.scenarios.summarize`).
METRICS = ("max_abs_phi_11_deg", "max_tip_error_m", "peak_joint_torque_Nm", "coupling_energy_J", "passivity_min_J",
           "run_time_s")
#: More columns: whether the passivity observer stayed >= 0 (``check_cosim_passivity``), the
#: last time recorded (s; below ``stop_time`` for a run that was stopped), and the Dask worker
#: that ran it (``host:pid``).
EXTRA_COLUMNS = ("passive", "end_time_s", "worker")
STATUSES = ("ok", "unstable", "failed", "timeout")
FAULT_ENV = "FLEXARM_SWEEP_FAULT"
#: The most runs a spec may have unless the caller allows more (``flexarm sweep --max-runs``).
MAX_RUNS = MAX_SWEEP_RUNS
#: Wall time of one communication step of a run, for the estimate given with a refused count (s):
#: 116 to 131 ms for the 200 steps of the 2 x 4 straight task at 1e-2 s (docs/sweep.md,
#: benchmarks/bench_sweep.py), and about 25 s for its 40,000 steps at 5e-5 s (docs/cli.md).
SECONDS_PER_STEP = 6e-4


# ------------------------------------------------------------------ the spec
@dataclass
class SweepSpec:
    """A checked sweep.

    Attributes
    ----------
    scenario : str
        ``straight`` or ``loop``.
    fixed : dict
        Settings common to every run (option or plant parameter name -> value).
    varied : list of str
        The names that vary, in the spec's order (``[grid]`` first, then ``[sample]``).
    runs : list of dict
        Each run's varied values (name -> value).
    timeout : float
        Time limit of one run (s).
    """

    scenario: str
    fixed: dict
    varied: list
    runs: list
    timeout: float = DEFAULT_TIMEOUT
    source: str = field(default="", repr=False)

    def settings(self, run: dict) -> dict:
        """All settings of one run: ``fixed`` and the run's varied values."""
        return {**self.fixed, **run}

    def key(self, run: dict) -> str:
        """The run's identity (12 hex digits): a hash of the scenario and all its settings."""
        return run_key(self.scenario, self.settings(run))


def _canonical(value):
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    return value


def run_key(scenario: str, settings: dict) -> str:
    """12 hex digits identifying a run: the same settings give the same key (``4e5`` = ``400000``)."""
    text = json.dumps({"scenario": scenario, **{k: _canonical(v) for k, v in settings.items()}}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _fmt(value) -> str:
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    if isinstance(value, str):
        return repr(value)
    return f"{value:g}" if isinstance(value, float) else str(value)


def _check_value(table: str, name: str, value) -> None:
    """The type of one setting: numbers for numbers, strings for choices (the range is checked
    by :func:`check_run`)."""
    kind = OPTIONS.get(name, "plant")
    where = f"[{table}] {name} = {_fmt(value)}"
    if kind == "choice":
        if not isinstance(value, str):
            raise SpecError(f"{where}: must be a string")
    elif kind == "integer":
        if not (_is_number(value) and float(value).is_integer()):
            raise SpecError(f"{where}: must be an integer")
    elif kind == "number" or name in SCALAR_PARAMETERS:
        if not _is_number(value):
            raise SpecError(f"{where}: must be a number")
    elif not (_is_number(value) or (isinstance(value, list) and value and all(_is_number(v) for v in value))):
        raise SpecError(f"{where}: must be a number or a list of numbers (one per link)")


def _check_name(table: str, name: str) -> None:
    if name not in OPTIONS and name not in LINK_PARAMETERS and name not in SCALAR_PARAMETERS:
        raise SpecError(f"[{table}] unknown key {name!r}: not a flexarm simulate option "
                        f"({', '.join(OPTIONS)}) or plant parameter ({', '.join([*LINK_PARAMETERS, *SCALAR_PARAMETERS])})")


def scenario_arguments(settings: dict) -> dict:
    """The keyword arguments of :func:`harness.scenarios.run_scenario` for a run's settings."""
    kw = {}
    for name, value in settings.items():
        if name == "segments":
            kw["n_segments"] = int(value)
        elif name == "elbow":
            kw["elbow"] = int(value)
        elif isinstance(value, list):
            kw[name] = [float(v) for v in value]
        elif _is_number(value):
            kw[name] = float(value)
        else:
            kw[name] = value
    return kw


def check_run(scenario: str, settings: dict) -> None:
    """Refuse a run's settings that ``flexarm simulate`` would refuse, before anything runs:
    :class:`fmu_src.parameters.ParameterError` (or ``ValueError``) naming the parameter and value."""
    from harness.engine.master import _grid_count
    from harness.scenarios import DEFAULT_STEP, SCHEMES, make_scenario, output_interval_for

    kw = scenario_arguments(settings)
    step = kw.pop("step", None)
    coupling = kw.pop("coupling", "gauss-seidel")
    interval = kw.pop("output_interval", None)
    if coupling not in SCHEMES:
        raise ParameterError("coupling", coupling, f"must be one of {', '.join(SCHEMES)}")
    if kw.get("discretization", "paper") not in DISCRETIZATIONS:
        raise ParameterError("discretization", kw["discretization"], f"must be one of {', '.join(DISCRETIZATIONS)}")
    if kw.get("elbow", -1) not in (1, -1):
        raise ParameterError("elbow", kw["elbow"], "must be 1 or -1")
    sc = make_scenario(scenario, **kw)
    from harness.controllers import check_coupling

    check_coupling(sc.controller, coupling)
    step = DEFAULT_STEP if step is None else step
    default_interval = output_interval_for(step)  # checks the step
    if interval is not None and not (math.isfinite(interval) and interval > 0):
        raise ParameterError("output_interval", interval, "must be > 0 and finite")
    _grid_count(sc.stop_time, step, "stop_time")
    _grid_count(default_interval if interval is None else interval, step, "output_interval")


def _sample_points(table: dict, scenario: str, fixed: dict, grid_names) -> tuple[list, list]:
    """``(names, points)`` of the ``[sample]`` table: a seeded Latin hypercube of ``n`` points."""
    import numpy as np
    from scipy.stats import qmc

    table = dict(table)
    n = table.pop("n", None)
    seed = table.pop("seed", 0)
    if not (isinstance(n, int) and not isinstance(n, bool) and n >= 1):
        raise SpecError(f"[sample] n = {_fmt(n) if n is not None else '(missing)'}: must be an integer >= 1 "
                        "(the number of points)")
    if not (isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0):
        raise SpecError(f"[sample] seed = {_fmt(seed)}: must be an integer >= 0")
    if not table:
        raise SpecError("[sample] has no ranges: give at least one, e.g. Kc = [1e5, 1e6]")
    names, lows, highs, logs = [], [], [], []
    for name, rng in table.items():
        _check_name("sample", name)
        if name in fixed or name in grid_names:
            raise SpecError(f"[sample] {name}: also in [{'fixed' if name in fixed else 'grid'}]; give it once")
        if OPTIONS.get(name, "number") != "number" and not (name in LINK_PARAMETERS or name in SCALAR_PARAMETERS):
            raise SpecError(f"[sample] {name} = {_fmt(rng)}: only numbers can be sampled; put {name} in [grid]")
        log = False
        if isinstance(rng, dict):
            extra = set(rng) - {"min", "max", "log"}
            if extra or "min" not in rng or "max" not in rng:
                raise SpecError(f"[sample] {name} = {rng}: a range is [low, high] or {{min = ..., max = ..., log = true}}")
            low, high, log = rng["min"], rng["max"], rng.get("log", False)
            if not isinstance(log, bool):
                raise SpecError(f"[sample] {name}.log = {_fmt(log)}: must be true or false")
        elif isinstance(rng, list) and len(rng) == 2:
            low, high = rng
        else:
            raise SpecError(f"[sample] {name} = {_fmt(rng)}: a range is [low, high] or {{min = ..., max = ..., log = true}}")
        if not (_is_number(low) and _is_number(high) and math.isfinite(low) and math.isfinite(high) and low < high):
            raise SpecError(f"[sample] {name} = [{_fmt(low)}, {_fmt(high)}]: must be two finite numbers, low < high")
        if log and low <= 0:
            raise SpecError(f"[sample] {name} = [{_fmt(low)}, {_fmt(high)}]: a log range must be > 0")
        for v in (low, high):
            try:
                check_run(scenario, {**fixed, name: v})
            except (ParameterError, ValueError) as exc:
                raise SpecError(f"[sample] {exc}") from None
        names.append(name)
        lows.append(math.log(low) if log else float(low))
        highs.append(math.log(high) if log else float(high))
        logs.append(log)
    try:
        engine = qmc.LatinHypercube(d=len(names), rng=seed)
    except TypeError:  # scipy < 1.15
        engine = qmc.LatinHypercube(d=len(names), seed=seed)
    u = qmc.scale(engine.random(n), lows, highs)
    points = [{name: float(math.exp(x) if lg else x) for name, x, lg in zip(names, row, logs)} for row in np.atleast_2d(u)]
    return names, points


def parse_spec(text: str, label: str = "spec", max_runs: int = MAX_RUNS, workers: int = 1) -> SweepSpec:
    """Check a sweep spec given as TOML text; :class:`SpecError` (``label: ...``, one line) if it is bad.
    A spec of more than ``max_runs`` runs is refused first, with the count and an estimate of the
    time it would take on ``workers`` workers, before any run is made or checked."""
    try:
        return _parse_spec(text, max_runs, workers)
    except SpecError as exc:
        raise SpecError(f"{label}: {exc}") from None


def count_runs(grid: dict, sample) -> int:
    """The number of runs of a spec's ``[grid]`` and ``[sample]`` tables (before they are checked
    in detail): the product of the grid's list lengths, times the sample's ``n``."""
    count = 1
    for values in grid.values():
        count *= len(values) if isinstance(values, list) else 1
    if sample is not None:
        n = sample.get("n") if isinstance(sample, dict) else None
        count *= n if isinstance(n, int) and not isinstance(n, bool) and n > 0 else 1
    return count


def estimate_run_s(scenario: str, fixed: dict, grid: dict) -> float:
    """A rough wall time of one run (s): :data:`SECONDS_PER_STEP` times its communication steps,
    averaged over the grid's ``step`` and ``stop_time`` values."""
    from harness.scenarios import DEFAULT_STEP, SCENARIOS

    def values(name, default):
        v = grid.get(name, [fixed.get(name, default)])
        return [x for x in (v if isinstance(v, list) else [v]) if _is_number(x) and x > 0] or [default]

    steps = [t / h for h in values("step", DEFAULT_STEP) for t in values("stop_time", SCENARIOS[scenario].stop_time)]
    return SECONDS_PER_STEP * sum(steps) / len(steps)


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 2 * 3600:
        return f"{seconds / 60:.0f} min"
    if seconds < 2 * 86400:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"


def _check_count(scenario, fixed, grid, sample, max_runs: int, workers: int) -> None:
    n = count_runs(grid, sample)
    if n > max_runs:
        total = n * estimate_run_s(scenario, fixed, grid) / max(1, workers)
        raise SpecError(f"{n} runs, more than the limit of {max_runs} (about {_duration(total)} on {workers} "
                        f"worker{'s' if workers != 1 else ''}, at about {1e3 * SECONDS_PER_STEP:.1f} ms per "
                        "communication step); give a smaller [grid] or [sample], or --max-runs")


def _parse_spec(text: str, max_runs: int = MAX_RUNS, workers: int = 1) -> SweepSpec:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"not valid TOML: {exc}") from None
    for k in data:
        if k not in TOP_KEYS:
            raise SpecError(f"unknown key {k!r} (a spec has {', '.join(TOP_KEYS)})")
    from harness.scenarios import SCENARIOS

    scenario = data.get("scenario")
    if scenario not in SCENARIOS:
        raise SpecError(f"scenario = {_fmt(scenario) if scenario is not None else '(missing)'}: "
                        f"must be one of {', '.join(SCENARIOS)}")
    timeout = data.get("timeout", DEFAULT_TIMEOUT)
    if not (_is_number(timeout) and math.isfinite(timeout) and timeout > 0):
        raise SpecError(f"timeout = {_fmt(timeout)}: must be a number of seconds > 0")
    tables = {}
    for t in ("fixed", "grid", "sample"):
        tables[t] = data.get(t, {})
        if not isinstance(tables[t], dict):
            raise SpecError(f"{t} = {_fmt(tables[t])}: must be a table, [{t}]")
    fixed, grid = tables["fixed"], tables["grid"]
    _check_count(scenario, fixed, grid, tables["sample"] if "sample" in data else None, max_runs, workers)
    for name, value in fixed.items():
        _check_name("fixed", name)
        _check_value("fixed", name, value)
    try:
        check_run(scenario, fixed)
    except (ParameterError, ValueError) as exc:
        raise SpecError(f"[fixed] {exc}") from None
    if "grid" in data and not grid:
        raise SpecError("[grid] is empty: give at least one list, e.g. Kc = [1e5, 4e5]")
    if not grid and "sample" not in data:
        raise SpecError("nothing varies: give a [grid] of lists and/or a [sample] of ranges")
    for name, values in grid.items():
        _check_name("grid", name)
        if name in fixed:
            raise SpecError(f"[grid] {name}: also in [fixed]; give it once")
        if not isinstance(values, list):
            raise SpecError(f"[grid] {name} = {_fmt(values)}: must be a list of values, e.g. {name} = [{_fmt(values)}]")
        if not values:
            raise SpecError(f"[grid] {name} = []: an empty list gives no runs")
        if len({json.dumps(_canonical(v)) for v in values}) < len(values):
            raise SpecError(f"[grid] {name} = {_fmt(values)}: a value appears twice")
        for v in values:
            _check_value("grid", name, v)
            try:
                check_run(scenario, {**fixed, name: v})
            except (ParameterError, ValueError) as exc:
                raise SpecError(f"[grid] {exc}") from None
    combos = [dict(zip(grid, c)) for c in itertools.product(*grid.values())] if grid else [{}]
    s_names, points = _sample_points(tables["sample"], scenario, fixed, grid) if "sample" in data else ([], [{}])
    runs = [{**c, **p} for c in combos for p in points]
    spec = SweepSpec(scenario, dict(fixed), list(grid) + s_names, runs, float(timeout), text)
    for run in runs:
        try:
            check_run(scenario, spec.settings(run))
        except (ParameterError, ValueError) as exc:
            what = ", ".join(f"{k} = {_fmt(v)}" for k, v in run.items())
            raise SpecError(f"the run with {what}: {exc}") from None
    return spec


def load_spec(path, max_runs: int = MAX_RUNS, workers: int = 1) -> SweepSpec:
    """Read and check the sweep spec at ``path`` (see the module and :func:`parse_spec`);
    :class:`SpecError` if it is bad."""
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError(f"{path}: cannot be read ({getattr(exc, 'strerror', None) or exc})") from None
    return parse_spec(text, label=path.name, max_runs=max_runs, workers=workers)


# ------------------------------------------------------------------ one run, in the guarded process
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


def _one_line(text: str, limit: int = 400) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[:limit - 3] + "..."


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
        root = str(Path(__file__).resolve().parent.parent)  # the harness this worker runs
        env = dict(os.environ)
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        self.started += 1
        self.work.mkdir(parents=True, exist_ok=True)
        self.log_path = self.work / f"runner_{self.started}.log"
        t0 = time.perf_counter()
        with open(self.log_path, "wb") as log:
            self.proc = subprocess.Popen([sys.executable, "-c", "from harness.sweep import runner_main; runner_main()",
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


# ------------------------------------------------------------------ runs.csv
def columns(spec: SweepSpec) -> list:
    """The header of ``runs.csv``: ``run`` (the key), the varied names, ``status``, ``message``,
    :data:`METRICS`, :data:`EXTRA_COLUMNS`."""
    return ["run", *spec.varied, "status", "message", *METRICS, *EXTRA_COLUMNS]


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else str(value)
    if isinstance(value, (list, tuple)):
        return " ".join(_cell(v) for v in value)
    return str(value)


def read_runs(path) -> tuple[list, list]:
    """``(header, rows)`` of a ``runs.csv``; rows are dicts of strings. A last line cut short (an
    interrupted write) is left out."""
    with open(path, newline="") as fh:
        text = fh.read()
    if text and not text.endswith("\n"):  # a last row cut short (a full disk, a kill mid-write)
        text = text[:text.rfind("\n") + 1]
    lines = list(csv.reader(text.splitlines()))
    if not lines:
        return [], []
    header = lines[0]
    rows = [dict(zip(header, r)) for r in lines[1:] if len(r) == len(header)]
    return header, rows


RUN_FILES = ("results.csv", "summary.json")


def run_files_complete(out: Path, key: str, status: str) -> bool:
    """Whether the files ``--keep-runs`` keeps of run ``key`` (``out/runs/<key>/``) are whole: an
    ``ok`` run has both :data:`RUN_FILES`, none is empty, and summary.json is JSON."""
    d = out / "runs" / key
    for name in RUN_FILES:
        f = d / name
        if not f.is_file():
            if status == "ok":
                return False
            continue
        if f.stat().st_size == 0:
            return False
        if name == "summary.json":
            try:
                json.loads(f.read_text())
            except (OSError, ValueError):
                return False
    return True


def _float(text: str):
    try:
        return float(text)
    except (TypeError, ValueError):
        return None


# ------------------------------------------------------------------ the sweep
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


def _check_out(spec: SweepSpec, out: Path, keep_runs: bool = False) -> tuple[list, set]:
    """The rows already in ``out/runs.csv`` and their keys; refuses a folder of another sweep.

    ``runs.csv`` is rewritten whole (under a temporary name, then renamed) with one row per key
    (the last one written) and without a row cut short; with ``keep_runs``, a run whose files are
    not whole (:func:`run_files_complete`) loses its row, so that it runs again."""
    from harness.files import write_atomic, write_json

    meta = {"scenario": spec.scenario, "fixed": {k: _canonical(v) for k, v in spec.fixed.items()},
            "varied": spec.varied}
    meta_path, runs_path = out / "sweep.json", out / "runs.csv"
    if meta_path.exists():
        try:
            old = json.loads(meta_path.read_text())
        except (OSError, ValueError):
            old = None
        if old != meta:
            raise SpecError(f"--out {out}: holds runs of another sweep (scenario, [fixed] or the varied names "
                            f"differ: {_one_line(json.dumps(old), 200)}); give another --out")
    elif runs_path.exists():
        raise SpecError(f"--out {out}: has a runs.csv but no sweep.json; give another --out")
    rows = []
    if runs_path.exists():
        header, rows = read_runs(runs_path)
        if header and header != columns(spec):
            raise SpecError(f"--out {out}: its runs.csv has other columns; give another --out")
    by_key = {r["run"]: r for r in rows}  # one row per key, the last written
    if keep_runs:
        by_key = {k: r for k, r in by_key.items() if run_files_complete(out, k, r.get("status", ""))}
    rows = list(by_key.values())
    write_json(meta_path, meta)
    write_atomic(out / "spec.toml", spec.source)
    if runs_path.exists():
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(columns(spec))
        for r in rows:
            w.writerow([r.get(c, "") for c in columns(spec)])
        write_atomic(runs_path, buf.getvalue())
    return rows, set(by_key)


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
        with dask.config.set({"distributed.worker.profile.enabled": False}):
            cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                                   silence_logs=logging.ERROR)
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
        From :func:`load_spec` or :func:`parse_spec`.
    out_dir : str or Path
        Folder of ``runs.csv`` (one row per run, :func:`columns`), ``sweep.json`` and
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
        Draw :func:`sweep_figures` at the end.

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


# ------------------------------------------------------------------ figures
def _rows_of(spec: SweepSpec, out: Path) -> list:
    """The rows of ``runs.csv`` that belong to ``spec``, with the varied values of the spec."""
    if not (out / "runs.csv").exists():
        return []
    _, rows = read_runs(out / "runs.csv")
    by_key = {spec.key(r): r for r in spec.runs}
    got = []
    for r in rows:
        if r.get("run") in by_key:
            got.append({**r, **by_key[r["run"]]})
    return got


def _numeric(name, rows) -> bool:
    return all(_is_number(r[name]) for r in rows)


#: What each metric of ``runs.csv`` is, with its unit: the colour bar's label of a heat map.
METRIC_LABELS = {"max_abs_phi_11_deg": "max |phi_11| (deg)", "max_tip_error_m": "max tip error (m)",
                 "coupling_energy_J": "energy created by the coupling (J)",
                 "passivity_min_J": "min passivity observer (J)", "run_time_s": "run time (s)"}
#: Metrics spanning decades: drawn on a logarithmic colour scale.
LOG_METRICS = ("max_tip_error_m", "run_time_s")
#: The units of the `flexarm simulate` options a spec may vary (plant parameters: their own).
OPTION_UNITS = {"step": "s", "stop_time": "s", "output_interval": "s", "Kc": "N/m", "Cc": "N s/m",
                "T_task": "s", "tolerance": "relative", "segments": "bars per link"}
#: Axis names of the options whose contract name says little on a plot.
OPTION_WORDS = {"step": "communication step", "stop_time": "stop time", "output_interval": "output interval",
                "T_task": "task time T_task", "segments": "segments"}


def axis_label(name: str) -> str:
    """A varied name with its unit, for an axis: ``"communication step (s)"``, ``"Kc (N/m)"``."""
    unit = OPTION_UNITS.get(name)
    if unit is None:
        known = {**LINK_PARAMETERS, **SCALAR_PARAMETERS}.get(name)
        unit = known[1].replace(".", " ").replace("m2", "m^2").replace("s2", "s^2") if known else None
    words = OPTION_WORDS.get(name, name)
    if name == "segments":
        return "bars per link"
    return f"{words} ({unit})" if unit else words


def short_number(v) -> str:
    """A number in few characters, to fit a heat map's cell or tick: 3 significant digits and an
    exponent without padding (``"2.13e-5"``, ``"0.001"``, ``"4e+5"`` as ``"4e5"``)."""
    text = f"{v:.3g}"
    if "e" in text:
        mant, exp = text.split("e")
        text = f"{mant}e{int(exp)}"
    return text


def _cells(ax, xs, ys, values, colors=None, labels=None, norm=None, cmap=None):
    """Draw a categorical grid of cells (x values x y values) on ``ax``: ``values[(x, y)]`` a
    category index into ``colors``, or a number coloured by ``cmap`` and ``norm`` (shared by
    every panel of a figure) and written in the cell (NaN: a grey cell, with ``labels[(x, y)]``)."""
    import matplotlib.colors as mcolors
    import numpy as np

    xi = {v: i for i, v in enumerate(xs)}
    yi = {v: i for i, v in enumerate(ys)}
    grid = np.full((len(ys), len(xs)), np.nan)
    for (x, y), v in values.items():
        grid[yi[y], xi[x]] = v
    if colors is not None:
        im = ax.imshow(grid, origin="lower", cmap=mcolors.ListedColormap(colors), vmin=-0.5,
                       vmax=len(colors) - 0.5, aspect="auto")
    else:
        im = ax.imshow(np.ma.masked_invalid(grid), origin="lower", cmap=cmap, norm=norm, aspect="auto")
        size = 8 if len(xs) <= 6 else 7
        for (x, y), v in values.items():
            if np.isfinite(v):
                r, g, b, _ = cmap(norm(v))
                dark = 0.299 * r + 0.587 * g + 0.114 * b < 0.5  # white on dark cells, black on light ones
                ax.text(xi[x], yi[y], short_number(v), ha="center", va="center", fontsize=size,
                        color="white" if dark else "black")
            else:
                ax.text(xi[x], yi[y], (labels or {}).get((x, y), ""), ha="center", va="center", fontsize=size,
                        color="black")
    ax.set_xticks(np.arange(len(xs) + 1) - 0.5, minor=True)
    ax.set_yticks(np.arange(len(ys) + 1) - 0.5, minor=True)
    ax.grid(which="minor", color="white", linewidth=1.5)
    ax.tick_params(which="minor", length=0)
    ax.set_xticks(range(len(xs)), [short_number(v) for v in xs], rotation=45 if len(xs) > 5 else 0)
    ax.set_yticks(range(len(ys)), [short_number(v) for v in ys])
    return im


def _scheme_order(key):
    """Sort key of panels: coupling schemes in the order of :data:`harness.scenarios.SCHEMES`."""
    from harness.scenarios import SCHEMES

    return [(list(SCHEMES).index(json.loads(v)) if o == "coupling" and json.loads(v) in SCHEMES else 99, v)
            for o, v in key]


def _panels(rows, x, y, others):
    """Rows grouped by the values of the other varied names (one panel each)."""
    groups = {}
    for r in rows:
        groups.setdefault(tuple((o, json.dumps(_canonical(r[o]))) for o in others), []).append(r)
    return groups


def _panel_title(key):
    return ", ".join(f"{o} = {json.loads(v) if not isinstance(json.loads(v), float) else format(json.loads(v), 'g')}"
                     for o, v in key) or "all runs"


#: Panels drawn at most per figure (one per value of the varied names other than x and y).
MAX_PANELS = 16


def heat_map_figure(spec: SweepSpec, out_dir, metric: str, x: str, y: str):
    """The figure of :func:`heat_map` (matplotlib), or None if there is nothing to draw.

    Every panel is coloured on one scale, the metric's range over all panels (logarithmic for
    :data:`LOG_METRICS`), with one colour bar for the figure, so that the same colour is the same
    value in every panel."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.colors as mcolors
    import matplotlib.pyplot as plt
    import numpy as np

    out = Path(out_dir)
    rows = _rows_of(spec, out)
    if not rows or not (_numeric(x, rows) and _numeric(y, rows)):
        return None
    others = [n for n in spec.varied if n not in (x, y)]
    groups = _panels(rows, x, y, others)
    if len(groups) > MAX_PANELS:
        return None

    # a run that did not finish has no value here (its metrics are those of the part recorded)
    def value(r):
        v = _float(r[metric])
        return v if r["status"] == "ok" and v is not None and math.isfinite(v) else float("nan")

    finite = np.array([v for v in map(value, rows) if math.isfinite(v)])
    log = metric in LOG_METRICS and finite.size > 0 and finite.min() > 0 and finite.max() > finite.min()
    lo, hi = (finite.min(), finite.max()) if finite.size else (0.0, 1.0)
    if hi == lo:
        lo, hi = lo - 0.5 * (abs(lo) or 1.0), hi + 0.5 * (abs(hi) or 1.0)
    norm = mcolors.LogNorm(vmin=lo, vmax=hi) if log else mcolors.Normalize(vmin=lo, vmax=hi)
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="#d9d9d9")

    ncol = min(len(groups), 4)
    nrow = math.ceil(len(groups) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.4 * ncol + 1.0, 3.2 * nrow + 0.5), squeeze=False,
                             layout="constrained")
    mappable = None
    for ax, key in zip(axes.flat, sorted(groups, key=_scheme_order)):
        rs = groups[key]
        xs, ys = sorted({r[x] for r in rs}), sorted({r[y] for r in rs})
        if len(xs) * len(ys) <= len(rs):
            mappable = _cells(ax, xs, ys, {(r[x], r[y]): value(r) for r in rs},
                              labels={(r[x], r[y]): r["status"] for r in rs}, norm=norm, cmap=cmap)
        else:
            pts = [(r[x], r[y], value(r)) for r in rs if math.isfinite(value(r))]
            mappable = ax.scatter([p[0] for p in pts], [p[1] for p in pts], c=[p[2] for p in pts], s=40,
                                  cmap=cmap, norm=norm)
            for scale, name in ((ax.set_xscale, x), (ax.set_yscale, y)):
                v = [r[name] for r in rs]
                if min(v) > 0 and max(v) / min(v) > 20:
                    scale("log")
        ax.set(xlabel=axis_label(x), ylabel=axis_label(y), title=_panel_title(key))
    for ax in list(axes.flat)[len(groups):]:
        ax.set_visible(False)
    label = METRIC_LABELS.get(metric, metric)
    fig.colorbar(mappable, ax=[a for a in axes.flat[:len(groups)]], label=label, shrink=0.9, pad=0.02)
    fig.suptitle(f"{spec.scenario}: {label}" + (" (grey: run did not finish)" if any(
        not math.isfinite(value(r)) for r in rows) else ""), fontsize=10)
    return fig


def heat_map(spec: SweepSpec, out_dir, metric: str, x: str, y: str):
    """``heat_map_<metric>.png``: ``metric`` over the varied ``x`` and ``y``, one panel per value
    of the other varied names, one colour scale for all panels. A grid is drawn as cells with their
    values written in, sampled points as coloured dots; a run without the metric is left grey.
    Returns the path, or None if there is nothing to draw."""
    import matplotlib.pyplot as plt

    from harness.report import tidy_log_axes

    fig = heat_map_figure(spec, out_dir, metric, x, y)
    if fig is None:
        return None
    tidy_log_axes(fig)
    path = Path(out_dir) / f"heat_map_{metric}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


#: The stability map's categories: name, colour.
STABILITY = (("passive", "#4caf50"), ("stable, not passive", "#ffb300"), ("unstable", "#e53935"),
             ("failed or timeout", "#9e9e9e"))


def stability_category(row: dict) -> int:
    """Index into :data:`STABILITY` of a ``runs.csv`` row."""
    if row["status"] == "unstable":
        return 2
    if row["status"] != "ok":
        return 3
    return 0 if row.get("passive") == "true" else 1


def stability_map(spec: SweepSpec, out_dir):
    """``stability_map.png``: for each coupling scheme, passive / not passive / unstable over the
    communication step x ``Kc`` (needs both among the varied names). Returns the path or None."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    out = Path(out_dir)
    if "step" not in spec.varied or "Kc" not in spec.varied:
        return None
    rows = _rows_of(spec, out)
    if not rows:
        return None
    coupling = lambda r: r.get("coupling", spec.fixed.get("coupling", "gauss-seidel"))  # noqa: E731
    others = [n for n in spec.varied if n not in ("step", "Kc", "coupling")]
    groups = {}
    for r in rows:
        groups.setdefault((coupling(r),) + tuple(json.dumps(_canonical(r[o])) for o in others), []).append(r)
    if len(groups) > MAX_PANELS:
        return None
    from harness.scenarios import SCHEMES

    order = sorted(groups, key=lambda k: (list(SCHEMES).index(k[0]) if k[0] in SCHEMES else 99, k[1:]))
    ncol = min(len(order), 4)
    nrow = math.ceil(len(order) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(3.6 * ncol, 3.3 * nrow + 0.6), squeeze=False)
    for ax, k in zip(axes.flat, order):
        rs = groups[k]
        xs, ys = sorted({r["step"] for r in rs}), sorted({r["Kc"] for r in rs})
        _cells(ax, xs, ys, {(r["step"], r["Kc"]): stability_category(r) for r in rs}, colors=[c for _, c in STABILITY])
        extra = ", ".join(f"{o} = {json.loads(v):g}" for o, v in zip(others, k[1:]))
        ax.set(xlabel=axis_label("step"), ylabel=axis_label("Kc"), title=k[0] + (f"\n{extra}" if extra else ""))
    for ax in list(axes.flat)[len(order):]:
        ax.set_visible(False)
    fig.legend(handles=[Patch(color=c, label=n) for n, c in STABILITY], loc="lower center", ncol=4, fontsize=8)
    fig.suptitle(f"{spec.scenario}: stability of the coupling schemes", fontsize=10)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    path = out / "stability_map.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def sweep_figures(spec: SweepSpec, out_dir) -> list:
    """The figures of a sweep from its ``runs.csv``: heat maps of ``max_abs_phi_11_deg`` and
    ``max_tip_error_m`` over the first two numeric varied names, and :func:`stability_map`."""
    out = Path(out_dir)
    rows = _rows_of(spec, out)
    numeric = [n for n in spec.varied if rows and _numeric(n, rows)]
    paths = []
    if len(numeric) >= 2:
        for metric in ("max_abs_phi_11_deg", "max_tip_error_m"):
            paths.append(heat_map(spec, out, metric, numeric[0], numeric[1]))
    paths.append(stability_map(spec, out))
    return [p for p in paths if p is not None]
