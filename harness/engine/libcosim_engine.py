"""Run an SSP system in libcosim (DNV's Open Simulation Platform engine, ``libcosimpy``), unchanged.

An independent co-simulation engine for the same ``.ssp`` the project's master
runs: libcosim reads the ``SystemStructure.ssd``, the FMUs and the parameter
sets itself and steps them with its fixed-step algorithm (a Jacobi scheme).
It gets the package as :mod:`harness.engine.package` checked and extracted it into a
private folder, never the archive itself (libcosim would extract that as it is).
Results are recorded with a last-value observer under the same column names as
:func:`harness.engine.master.cosimulate` (``time``, ``<component>.<variable>``), so the
two compare column by column, and pass the same checks as they come: non-finite
values and the ``monitor`` stop the run as :class:`CoSimulationUnstable`, Ctrl-C
as :class:`CoSimulationInterrupted`. Knows nothing about arms.
"""
from __future__ import annotations

import math
import shutil
import sys

from .master import CoSimulationError, Recorder, _grid_count, interruptible, stop_if_interrupted
from .package import private_folder
from .ssp import read_ssp


def _record_observed(rec, obs, readers, t: float) -> None:
    """Record the observer's last values of ``readers`` at ``t`` (s)."""
    row = [t]
    for idx, refs in readers:
        row += obs.last_real_values(idx, refs)
    rec.add(t, row)


def cosimulate_libcosim(ssp, stop_time: float, step: float, output_interval: float | None = None,
                        csv_path=None, progress=False, monitor=None):
    """Co-simulate ``ssp`` in libcosim from t = 0 to ``stop_time`` with a fixed step (s).

    ``monitor(t, row)`` is called at every recorded point as in :func:`harness.engine.master.cosimulate`.
    Returns a structured array (``time`` and every Real output of every component).
    Raises :class:`CoSimulationError` (with the results so far) if libcosim stops, the run
    diverges or is interrupted; :class:`harness.engine.package.PackageError` if the package is refused.
    """
    try:
        from libcosimpy.CosimEnums import CosimVariableCausality, CosimVariableType
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
        from libcosimpy.CosimObserver import CosimObserver
    except ImportError as exc:  # pragma: no cover - the dependency is declared
        raise RuntimeError("the libcosim engine needs libcosimpy (pip install libcosimpy)") from exc

    if not (math.isfinite(step) and step > 0):
        raise ValueError(f"invalid step = {step!r}: must be > 0 and finite")
    n_steps = _grid_count(stop_time, step, "stop_time")
    every = 1 if output_interval is None else _grid_count(output_interval, step, "output_interval")
    log_output_level(CosimLogLevel.ERROR)
    step_ns = int(round(step * 1e9))
    if abs(step_ns * 1e-9 - step) > 1e-12 * step:
        raise ValueError(f"step = {step!r} s is not a whole number of nanoseconds (libcosim's time unit)")
    folder = private_folder("flexarm_libcosim_")
    rec = None
    try:
        read_ssp(ssp, folder)
        ex = CosimExecution.from_ssp_file(str(folder), step_size=step_ns)
        obs = CosimObserver.create_last_value()
        ex.add_observer(obs)
        readers, columns = [], ["time"]
        for info in ex.slave_infos():
            name = info.name.decode()
            idx = ex.slave_index_from_instance_name(name)
            outs = [v for v in ex.slave_variables(idx)
                    if v.causality == CosimVariableCausality.OUTPUT.value and v.type == CosimVariableType.REAL.value]
            readers.append((idx, [v.reference for v in outs]))
            columns += [f"{name}.{v.name.decode()}" for v in outs]
        rec = Recorder(columns, csv_path, monitor, f"libcosim, step {step:g} s")
        with interruptible() as interrupted:
            done = 0
            # libcosim initializes inside its first step, so its observer has nothing at t = 0:
            # the first row is the first output point.
            while done < n_steps:
                k = min(every, n_steps - done)
                if not ex.step(k):
                    raise rec.failure(CoSimulationError, f"libcosim stopped at t = {done * step:.9g} s",
                                      done * step)
                done += k
                _record_observed(rec, obs, readers, done * step)
                stop_if_interrupted(rec, interrupted, done * step)
                if progress and done % max(1, n_steps // 20) < k:
                    print(f"\r  libcosim t = {done * step:.4f} / {stop_time:g} s", end="", file=sys.stderr, flush=True)
        if progress:
            print(file=sys.stderr)
        return rec.result()
    finally:
        if rec is not None:
            rec.close()
        shutil.rmtree(folder, ignore_errors=True)


def cosimulate_ecco(ssp, stop_time: float, power_bonds, step: float = 1e-4, min_step: float = 1e-6,
                    max_step: float = 1e-2, tolerance: float = 1e-4, rel_tolerance: float | None = None,
                    min_change_rate: float = 0.2, max_change_rate: float = 1.5, safety_factor: float = 0.8,
                    p_gain: float = 0.2, i_gain: float = 0.15, csv_path=None, progress=False, monitor=None,
                    stats: dict | None = None):
    """Co-simulate ``ssp`` in libcosim with its ECCO algorithm (energy-conservation-based step control).

    ECCO (Sadjina and Pedersen 2020, libcosim's ``ecco_algorithm``) steps every component from the
    same inputs (a Jacobi exchange) and, after each macro step, sets the next step from the power
    residual of each power bond, ``|u_a y_a - u_b y_b|`` (the power one side receives against the
    power the other side gives), with a PI controller; a step is never repeated.

    Parameters
    ----------
    ssp : str or Path
        The system (checked and extracted by :mod:`harness.engine.package`); its parameter values and
        connections are given to libcosim one by one.
    stop_time : float
        End of the run (s); the last macro step may pass it.
    power_bonds : list of tuple
        ``((element_a, variable, variable), (element_b, variable, variable))``: the two variables
        of each side whose product is the power through the bond (an input and an output each,
        for example a torque and the speed it acts on).
    step, min_step, max_step : float
        First, smallest and largest macro step (s).
    tolerance, rel_tolerance : float
        Absolute (J) and relative tolerance on the energy residual of a step (``rel_tolerance``
        defaults to ``tolerance``).
    min_change_rate, max_change_rate, safety_factor, p_gain, i_gain : float
        The step controller's bounds on the ratio of consecutive steps and its gains. (libcosimpy's
        own defaults, 0.01 and 0.2, bound the ratio below 1: every step would be smaller than the
        last; these defaults are those of libcosim's tests.)
    csv_path, progress, monitor
        As :func:`cosimulate_libcosim`; a row is recorded after every macro step.
    stats : dict, optional
        Filled with ``steps`` (macro steps taken), ``min_step_s``, ``max_step_s`` and ``wall_s``.

    Returns
    -------
    ndarray
        Structured array (``time`` and every Real output of every component), one row per macro step
        and the initial row, on ECCO's own time points.
    """
    import time as _time

    from libcosimpy.CosimAlgorithm import CosimAlgorithm, EccoParams
    from libcosimpy.CosimEnums import CosimVariableCausality, CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.ERROR)
    folder = private_folder("flexarm_ecco_")
    rec = None
    wall0 = _time.perf_counter()
    try:
        system = read_ssp(ssp, folder)
        params = EccoParams(safety_factor=safety_factor, step_size=step, min_step_size=min_step,
                            max_step_size=max_step, min_change_rate=min_change_rate,
                            max_change_rate=max_change_rate, abs_tolerance=tolerance,
                            rel_tolerance=tolerance if rel_tolerance is None else rel_tolerance,
                            p_gain=p_gain, i_gain=i_gain)
        algo = CosimAlgorithm.create_ecco_algorithm(params)
        ex = CosimExecution.from_algorithm(algo)
        slaves = [CosimLocalSlave(str(path), name) for name, path in system.components.items()]
        index, refs, columns, readers = {}, {}, ["time"], []
        for name, slave in zip(system.components, slaves):
            index[name] = ex.add_local_slave(slave)
            if index[name] < 0:
                raise CoSimulationError(f"libcosim could not load {name} ({system.components[name].name})")
            variables = ex.slave_variables(index[name])
            refs[name] = {v.name.decode(): (v.reference, v.type) for v in variables}
            outs = [v for v in variables
                    if v.causality == CosimVariableCausality.OUTPUT.value and v.type == CosimVariableType.REAL.value]
            readers.append((index[name], [v.reference for v in outs]))
            columns += [f"{name}.{v.name.decode()}" for v in outs]
        setters = {CosimVariableType.REAL.value: ex.real_initial_value,
                   CosimVariableType.INTEGER.value: ex.integer_initial_value,
                   CosimVariableType.BOOLEAN.value: ex.boolean_initial_value,
                   CosimVariableType.STRING.value: ex.string_initial_value}
        for name, values in system.parameters.items():
            for var, value in values.items():
                ref, vtype = refs[name][var]
                if not setters[vtype](index[name], ref, value):
                    raise CoSimulationError(f"libcosim refused the start value {name}.{var} = {value!r}")
        for c in system.connections:
            if ex.connect_real_variables(index[c.start_element], refs[c.start_element][c.start_connector][0],
                                         index[c.end_element], refs[c.end_element][c.end_connector][0]) != 0:
                raise CoSimulationError(f"libcosim refused the connection {c.start_element}.{c.start_connector} "
                                        f"-> {c.end_element}.{c.end_connector}")
        for (ea, a1, a2), (eb, b1, b2) in power_bonds:
            if algo.add_power_bond(index[ea], refs[ea][a1][0], refs[ea][a2][0],
                                   index[eb], refs[eb][b1][0], refs[eb][b2][0]) != 0:
                raise CoSimulationError(f"libcosim refused the power bond {ea}.{a1}*{ea}.{a2} = {eb}.{b1}*{eb}.{b2}")
        obs = CosimObserver.create_last_value()
        ex.add_observer(obs)
        # libcosim initializes inside the first step: the first row is the end of the first macro step
        rec = Recorder(columns, csv_path, monitor, "libcosim ECCO")
        steps, h_min, h_max, t_prev = 0, math.inf, 0.0, 0.0
        with interruptible() as interrupted:
            while t_prev < stop_time - 1e-12:
                if not ex.step(1):
                    raise rec.failure(CoSimulationError, f"libcosim ECCO stopped at t = {t_prev:.9g} s", t_prev)
                t = ex.status().current_time * 1e-9
                steps += 1
                h_min, h_max = min(h_min, t - t_prev), max(h_max, t - t_prev)
                t_prev = t
                _record_observed(rec, obs, readers, t)
                if stats is not None:
                    stats.update(steps=steps, min_step_s=h_min, max_step_s=h_max, wall_s=_time.perf_counter() - wall0)
                stop_if_interrupted(rec, interrupted, t)
                if progress and steps % 1000 == 0:
                    print(f"\r  libcosim ECCO t = {t:.4f} / {stop_time:g} s, {steps} steps", end="",
                          file=sys.stderr, flush=True)
        if progress:
            print(file=sys.stderr)
        return rec.result()
    finally:
        if rec is not None:
            rec.close()
        shutil.rmtree(folder, ignore_errors=True)
