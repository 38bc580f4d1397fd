"""Run any SSP 1.0 system on the project's master: what ``flexarm cosim`` does (knows nothing about arms).

:func:`run_system` reads an ``.ssp`` through :func:`harness.engine.ssp.read_ssp` (so the package is
checked by :mod:`harness.engine.package` like every other one), applies ``ELEMENT.NAME=VALUE`` settings
checked against the components' model descriptions (:func:`parse_settings`), co-simulates with
:func:`harness.engine.master.cosimulate` (the same :class:`harness.engine.fmu_instance.FMUInstance` path as
every run of the project) and writes ``results.csv`` (``time``, then every Real output as
``<component>.<variable>``) and ``summary.json`` into the output folder.
"""
from __future__ import annotations

import math
import signal
import shutil
import time
from pathlib import Path

from fmpy import read_model_description

from .engine.fmu_instance import element_names
from .engine.master import CoSimulationError, CoSimulationInterrupted, cosimulate
from .engine.package import INT_RANGES, private_folder
from .engine.ssp import read_ssp

#: Causalities whose value may be set before a run (FMI 2.0 and 3.0 alike).
SETTABLE = ("parameter", "input", "structuralParameter")


class SettingError(ValueError):
    """A ``--set ELEMENT.NAME=VALUE`` that names no settable variable, or a value of the wrong kind."""


def _convert(item: str, var, text: str):
    """``text`` as a value of ``var``'s type (FMI 2.0 ``Real``/``Integer``/... or FMI 3.0 ``Float64``/``Int32``/...)."""
    t = var.type
    out_of_range = None
    try:
        if t in ("Real",) or t.startswith("Float"):
            value = float(text)
            if not math.isfinite(value):
                raise ValueError
            return value
        if t in ("Integer", "Enumeration") or t.startswith(("Int", "UInt")):
            value = int(text, 0)
            low, high = INT_RANGES.get(t, INT_RANGES["Int64"] if t == "Enumeration" else INT_RANGES["Integer"])
            if low <= value <= high:
                return value
            out_of_range = (value, low, high)
        if t == "Boolean":
            return {"true": True, "1": True, "false": False, "0": False}[text.strip().lower()]
    except (KeyError, ValueError):
        kind = "a finite number" if t == "Real" or t.startswith("Float") else (
            "true or false" if t == "Boolean" else "an integer")
        raise SettingError(f"--set {item}: {text!r} is not {kind} ({var.name} is {t})") from None
    if out_of_range is not None:  # an integer the variable's type cannot hold (ctypes would wrap it)
        value, low, high = out_of_range
        raise SettingError(f"--set {item}: {value} is out of the range of {t} ({low} to {high})")
    if t == "String":
        return text
    raise SettingError(f"--set {item}: variables of type {t} cannot be set")


def parse_settings(items, components: dict) -> dict:
    """``ELEMENT.NAME=VALUE`` strings as ``{element: {variable: value}}``.

    Parameters
    ----------
    items : iterable of str
        The settings; ``ELEMENT`` is a component of the system (the longest one that matches,
        since names may hold dots), ``NAME`` one of its variables with causality parameter or
        input (an element of an FMI 3.0 array by its FMI 2.0 name, ``Kc[1]``), ``VALUE`` of that
        variable's type (``true``/``false`` for a Boolean).
    components : dict
        Component name -> its ``.fmu`` (as :attr:`harness.engine.ssp.SystemDescription.components`).

    Returns
    -------
    dict

    Raises
    ------
    SettingError
        One line naming the setting: no ``=``, an unknown element or variable, a variable that
        cannot be set (an output, a constant), a whole FMI 3.0 array, a value that is not of the
        variable's type.
    """
    out: dict = {}
    variables: dict = {}
    for item in items or []:
        name, sep, text = item.partition("=")
        if not sep:
            raise SettingError(f"--set {item}: must be ELEMENT.NAME=VALUE")
        name = name.strip()
        element = max((c for c in components if name.startswith(c + ".")), key=len, default=None)
        if element is None:
            raise SettingError(f"--set {item}: no element {name.split('.')[0]!r} in the system "
                               f"(elements: {', '.join(components)})")
        if element not in variables:
            md = read_model_description(str(components[element]))
            # FMI 3.0 array elements by their FMI 2.0 names (phi[1,2]), as in the system and the results
            variables[element] = {el: v for v in md.modelVariables for el, _ in element_names(v)}
            variables[element].update({v.name: v for v in md.modelVariables})
        vname = name[len(element) + 1:]
        var = variables[element].get(vname)
        if var is None:
            raise SettingError(f"--set {item}: element {element!r} has no variable {vname!r}")
        elements = element_names(var)
        if vname == var.name and len(elements) > 1:
            raise SettingError(f"--set {item}: {element}.{vname} is an array of {len(elements)} values: "
                               f"set its elements ({elements[0][0]}, ...)")
        if var.causality not in SETTABLE or var.variability == "constant":
            raise SettingError(f"--set {item}: {element}.{vname} is {var.variability} {var.causality}, "
                               "not a parameter or input that can be set")
        out.setdefault(element, {})[vname] = _convert(item, var, text.strip())
    return out


def run_system(ssp, out_dir, stop_time: float | None, step: float, coupling: str = "gauss-seidel",
               settings=(), output_interval: float | None = None, progress=False, make_out=None) -> dict:
    """Co-simulate the SSP 1.0 system ``ssp`` and write ``results.csv`` and ``summary.json``.

    Parameters
    ----------
    ssp : str or Path
        The ``.ssp`` (checked by :mod:`harness.engine.package` before anything of it is used).
    out_dir : str or Path
        Output folder (created if needed).
    stop_time : float or None
        End of the run (s); None takes the system's default experiment.
    step : float
        Communication step (s).
    coupling : {"jacobi", "gauss-seidel"}
        Gauss-Seidel steps the components in the order of the SSP's ``ssd:Elements``.
    settings : iterable of str
        ``ELEMENT.NAME=VALUE`` (:func:`parse_settings`), applied over the SSP's parameter values.
    output_interval : float, optional
        Recording interval (s), a whole multiple of ``step``; default ``step``.
    progress : bool or callable
        As :func:`harness.engine.master.cosimulate`.
    make_out : callable, optional
        ``make_out(out_dir)`` makes the output folder (and may refuse it), once the package and
        every setting are checked; by default the folder is created.

    Returns
    -------
    dict
        The summary (also in ``summary.json``): the system, its components, the run's settings,
        ``rows``, ``run_time_s``, ``final`` (every column's last value) and ``failed``.

    Raises
    ------
    harness.engine.package.PackageError
        The package is refused.
    SettingError, ValueError
        Bad settings or numbers (nothing is run).
    harness.engine.master.CoSimulationError
        The run failed or was interrupted; ``results.csv`` holds the rows up to then and
        ``summary.json`` records the failure.
    """
    out_dir = Path(out_dir)
    work = private_folder("flexarm_cosim_")
    t0 = time.perf_counter()
    try:
        system = read_ssp(ssp, work / "ssp")
        parameters = parse_settings(settings, system.components)
        if stop_time is None:
            if system.stop_time is None:
                raise ValueError(f"{Path(ssp).name} has no default stop time: give --stop-time")
            stop_time = system.stop_time
        _check_grid(system, stop_time, step, output_interval, coupling)
        summary = {"ssp": str(ssp), "system": system.name, "components": {
                       c: {"fmu": Path(p).name, **_describe(p)} for c, p in system.components.items()},
                   "connections": len(system.connections), "start_time": system.start_time,
                   "stop_time": stop_time, "step": step, "coupling": coupling,
                   "output_interval": output_interval if output_interval is not None else step,
                   "settings": parameters}
        if make_out is not None:
            out_dir = Path(make_out(out_dir))
        else:
            out_dir.mkdir(parents=True, exist_ok=True)
        csv_path = out_dir / "results.csv"
        timings: dict = {}
        try:
            result = cosimulate(system, stop_time, step, coupling=coupling, parameters=parameters,
                                output_interval=output_interval, csv_path=csv_path, progress=progress,
                                work_dir=work / "instances", timings=timings)
        except CoSimulationError as exc:
            rows = 0 if exc.result is None else len(exc.result)
            if isinstance(exc, CoSimulationInterrupted) and exc.signal is not None:
                summary["signal"] = signal.Signals(exc.signal).name
            summary.update(failed=True, interrupted=isinstance(exc, CoSimulationInterrupted), error=str(exc),
                           failed_at_s=exc.time, rows=rows, steps=timings.get("steps", 0),
                           results=str(csv_path) if exc.csv_path is not None else None,
                           run_time_s=time.perf_counter() - t0)
            _write_summary(out_dir, summary)
            raise
        summary.update(failed=False, rows=len(result), steps=timings.get("steps", 0),
                       run_time_s=time.perf_counter() - t0, results=str(csv_path),
                       final={k: float(result[k][-1]) for k in result.dtype.names})
        _write_summary(out_dir, summary)
        return summary
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _check_grid(system, stop_time: float, step: float, output_interval, coupling: str) -> None:
    """The run's numbers, as :func:`harness.engine.master.cosimulate` will check them (before
    anything is written): a step that divides the run, an output interval that the step divides."""
    from .engine.master import COUPLINGS, _grid_count

    if coupling not in COUPLINGS:
        raise ValueError(f"invalid coupling = {coupling!r}: must be one of {', '.join(COUPLINGS)}")
    if not (isinstance(step, (int, float)) and math.isfinite(step) and step > 0):
        raise ValueError(f"invalid step = {step!r}: must be > 0 and finite")
    t0 = float(system.start_time or 0.0)
    if not (math.isfinite(stop_time) and stop_time > t0):
        raise ValueError(f"invalid stop_time = {stop_time!r}: must be finite and > start time {t0:g} s")
    _grid_count(stop_time - t0, step, "stop_time - start time")
    if output_interval is not None:
        _grid_count(output_interval, step, "output_interval")


def _describe(fmu) -> dict:
    md = read_model_description(str(fmu))
    return {"model": md.modelName, "fmi_version": md.fmiVersion, "generation_tool": md.generationTool}


def _write_summary(out_dir: Path, summary: dict) -> None:
    from .files import write_json

    write_json(out_dir / "summary.json", summary)
