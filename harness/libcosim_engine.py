"""Run an SSP system in libcosim (DNV's Open Simulation Platform engine, ``libcosimpy``), unchanged.

An independent co-simulation engine for the same ``.ssp`` the project's master
runs: libcosim reads the ``SystemStructure.ssd``, the FMUs and the parameter
sets itself and steps them with its fixed-step algorithm (a Jacobi scheme).
It gets the package as :mod:`harness.package` checked and extracted it into a
private folder, never the archive itself (libcosim would extract that as it is).
Results are recorded with a last-value observer under the same column names as
:func:`harness.master.cosimulate` (``time``, ``<component>.<variable>``), so the
two compare column by column, and pass the same checks as they come: non-finite
values and the ``monitor`` stop the run as :class:`CoSimulationUnstable`, Ctrl-C
as :class:`CoSimulationInterrupted`. Knows nothing about arms.
"""
from __future__ import annotations

import math
import shutil
import sys

from .master import CoSimulationError, CoSimulationInterrupted, Recorder, _grid_count, interruptible
from .package import private_folder
from .ssp import read_ssp


def cosimulate_libcosim(ssp, stop_time: float, step: float, output_interval: float | None = None,
                        csv_path=None, progress=False, monitor=None):
    """Co-simulate ``ssp`` in libcosim from t = 0 to ``stop_time`` with a fixed step (s).

    ``monitor(t, row)`` is called at every recorded point as in :func:`harness.master.cosimulate`.
    Returns a structured array (``time`` and every Real output of every component).
    Raises :class:`CoSimulationError` (with the results so far) if libcosim stops, the run
    diverges or is interrupted; :class:`harness.package.PackageError` if the package is refused.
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
                row = [done * step]
                for idx, refs in readers:
                    row += obs.last_real_values(idx, refs)
                rec.add(done * step, row)
                if interrupted["set"]:
                    raise rec.failure(CoSimulationInterrupted, f"interrupted at t = {done * step:.9g} s", done * step)
                if progress and done % max(1, n_steps // 20) < k:
                    print(f"\r  libcosim t = {done * step:.4f} / {stop_time:g} s", end="", file=sys.stderr, flush=True)
        if progress:
            print(file=sys.stderr)
        return rec.result()
    finally:
        if rec is not None:
            rec.close()
        shutil.rmtree(folder, ignore_errors=True)
