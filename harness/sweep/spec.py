"""The sweep spec: a TOML file (read with :mod:`tomllib`) parsed, checked and sampled into runs.

A spec::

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
:class:`SpecError` line naming the table, the key and the value. A run's identity is
:func:`run_key`, a hash of its scenario and settings (the ``run`` column of ``runs.csv``).
"""
from __future__ import annotations

import hashlib
import itertools
import json
import math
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
#: The most runs a spec may have unless the caller allows more (``flexarm sweep --max-runs``).
MAX_RUNS = MAX_SWEEP_RUNS
#: Wall time of one communication step of a run, for the estimate given with a refused count (s):
#: 116 to 131 ms for the 200 steps of the 2 x 4 straight task at 1e-2 s (docs/sweep.md,
#: benchmarks/bench_sweep.py), and about 25 s for its 40,000 steps at 5e-5 s (docs/cli.md).
SECONDS_PER_STEP = 6e-4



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


def _one_line(text: str, limit: int = 400) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[:limit - 3] + "..."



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


