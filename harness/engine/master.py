"""A fixed-step co-simulation master for FMI 2.0 and 3.0 CS systems described by an SSP (knows nothing about arms).

:func:`cosimulate` loads a system from an ``.ssp`` (:mod:`harness.engine.ssp`),
instantiates every FMU on fmpy's ``FMU2Slave`` or ``FMU3Slave`` (:class:`harness.engine.fmu_instance.FMUInstance`;
FMI 3.0 array elements are named as FMI 2.0 scalars, ``phi[1,2]``, in connections, parameters and results),
initializes them in the SSP's component order, and steps them with a fixed
communication step ``h``:

* ``jacobi``: every FMU steps from ``t`` with the inputs of ``t``, then every
  connection is propagated;
* ``gauss-seidel``: the FMUs step one after the other in component order, and
  each one's outputs are propagated before the next one steps.

Initialization: each FMU enters initialization mode and gets its parameters;
then, in component order, each one gets the outputs of the FMUs already
initialized on its inputs and exits initialization mode; finally every
connection is propagated once, so all inputs at the start time are consistent.

Results: every output of every FMU, named ``<component>.<variable>``, with
``time`` first, as a numpy structured array and (optionally) streamed into a
CSV file. On a failure :class:`CoSimulationError` carries what was recorded up
to the last good communication point (and the CSV holds it), and its message
says which FMU, which call, at which time and what the FMU logged. Values that
stop being finite, or a ``monitor`` that returns a message, end the run with
:class:`CoSimulationUnstable`.
"""
from __future__ import annotations

import contextlib
import csv
import math
import signal
import sys
import tempfile
import threading
import time as _time
from pathlib import Path

import numpy as np

from .fmu_instance import REAL_TYPES, FMUError, FMUInstance
from .ssp import SystemDescription, read_ssp

COUPLINGS = ("jacobi", "gauss-seidel")


class CoSimulationError(RuntimeError):
    """A co-simulation that stopped before its stop time.

    Attributes
    ----------
    result : ndarray
        Structured array of everything recorded up to the last good point.
    time : float
        Communication point (s) at which the failing step started.
    component, call : str or None
        The FMU and the FMI call that failed (None when the master stopped the run).
    log : list of str
        What that FMU logged.
    csv_path : Path or None
    """

    def __init__(self, message, result=None, time=None, component=None, call=None, log=None,
                 csv_path=None):
        super().__init__(message)
        self.result, self.time, self.component, self.call = result, time, component, call
        self.log, self.csv_path = log or [], csv_path


class CoSimulationUnstable(CoSimulationError):
    """The coupled system diverged (non-finite values, or the monitor's criterion)."""


class CoSimulationInterrupted(CoSimulationError):
    """The user stopped the run (Ctrl-C, SIGINT) or the system did (SIGTERM); what was recorded
    up to then is kept. ``signal`` is the signal's number."""

    def __init__(self, *args, signal=None, **kwargs):
        super().__init__(*args, **kwargs)
        self.signal = signal


@contextlib.contextmanager
def interruptible():
    """While a run lasts, Ctrl-C (SIGINT) and SIGTERM only ask it to stop: ``flag["set"]`` becomes
    the signal's number and the engine stops after the current macro step. The FMUs are never
    interrupted inside a call (a KeyboardInterrupt raised in an FMU's Python is an error there).
    Outside the main thread, signals are not this run's business: the flag stays False."""
    flag = {"set": False}
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return

    def handler(signum, frame):
        flag["set"] = signum

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield flag
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def stop_if_interrupted(rec, interrupted, t: float) -> None:
    """Raise :class:`CoSimulationInterrupted` (with ``rec``'s rows up to ``t`` (s)) if Ctrl-C or
    SIGTERM set the :func:`interruptible` flag ``interrupted`` during the run."""
    if interrupted["set"]:
        signum = interrupted["set"]
        what = "terminated (SIGTERM)" if signum == signal.SIGTERM else "interrupted"
        exc = rec.failure(CoSimulationInterrupted, f"{what} at t = {t:.9g} s", t)
        exc.signal = signum
        raise exc


class Recorder:
    """The rows of a run: kept in memory, streamed into a CSV file, checked as they come.

    ``add(t, row)`` (``row`` the values of ``columns``, ``time`` first) raises
    :class:`CoSimulationUnstable` when a value is not finite or ``monitor(t, row_dict)`` returns a
    reason; ``failure(...)`` makes any :class:`CoSimulationError` with the rows so far. ``what``
    describes the run in messages (``coupling jacobi, step 0.001 s``)."""

    def __init__(self, columns=(), csv_path=None, monitor=None, what: str = ""):
        self.monitor, self.what = monitor, what
        self.rows: list = []
        self.columns, self.csv_path = list(columns), None
        self._fh = self._writer = None
        if csv_path is not None:
            self.open(csv_path)

    def open(self, csv_path) -> None:
        """Stream the rows from now on into the CSV file ``csv_path`` (header first)."""
        self.csv_path = Path(csv_path) if csv_path is not None else None
        if self.csv_path is not None:
            with self._naming_the_file():
                self.csv_path.parent.mkdir(parents=True, exist_ok=True)
                self._fh = open(self.csv_path, "w", newline="")
                self._writer = csv.writer(self._fh)
                self._writer.writerow(self.columns)

    @contextlib.contextmanager
    def _naming_the_file(self):
        """A failed write (a full disk) raised as an ``OSError`` that names the CSV file."""
        try:
            yield
        except OSError as exc:
            if exc.filename is not None:
                raise
            raise OSError(exc.errno, exc.strerror, str(self.csv_path)) from None

    def result(self) -> np.ndarray:
        return rows_to_result(self.rows, self.columns)

    def failure(self, exc_type, message, t, component=None, call=None, log=None):
        if self._fh is not None:
            with self._naming_the_file():
                self._fh.flush()
        return exc_type(message, result=self.result(), time=t, component=component, call=call, log=log,
                        csv_path=self.csv_path)

    def add(self, t, row) -> None:
        self.rows.append(row)
        if self._writer is not None:
            with self._naming_the_file():
                self._writer.writerow([repr(float(x)) for x in row])
                if len(self.rows) % 200 == 0:
                    self._fh.flush()
        if not np.all(np.isfinite(row)):
            bad = self.columns[int(np.argmax(~np.isfinite(np.asarray(row, float))))]
            raise self.failure(CoSimulationUnstable, f"co-simulation diverged: {bad} is not finite at "
                                                     f"t = {t:.9g} s ({self.what})", t)
        if self.monitor is not None:
            values = row.tolist() if isinstance(row, np.ndarray) else list(row)
            reason = self.monitor(t, dict(zip(self.columns, values)))
            if reason:
                raise self.failure(CoSimulationUnstable, f"co-simulation unstable at t = {t:.9g} s "
                                                         f"({self.what}): {reason}", t)

    def close(self) -> None:
        if self._fh is not None:
            fh, self._fh = self._fh, None
            with self._naming_the_file():
                fh.close()


def rows_to_result(rows, columns) -> np.ndarray:
    """Rows of floats (one per time point) as a structured array with fields ``columns``."""
    if not columns:  # a run that stopped before it knew its columns (an FMU that did not instantiate)
        return np.zeros(0, dtype=[("time", "f8")])
    arr = np.array(rows, float).reshape(-1, len(columns))
    return np.rec.fromarrays(arr.T, dtype=[(c, "f8") for c in columns]).view(np.ndarray)


def _grid_count(span: float, h: float, what: str) -> int:
    n = span / h
    k = int(round(n))
    if k < 1 or abs(n - k) > 1e-9 * max(1.0, n):
        raise ValueError(f"{what} = {span:g} s is not a whole number of communication steps of {h:g} s")
    return k


def cosimulate(ssp, stop_time: float, step: float, coupling: str = "gauss-seidel",
               parameters: dict | None = None, output_interval: float | None = None,
               csv_path=None, progress=False, monitor=None, work_dir=None, timings: dict | None = None):
    """Co-simulate the system in ``ssp`` from its start time to ``stop_time``.

    Parameters
    ----------
    ssp : str, Path or harness.engine.ssp.SystemDescription
        SSP 1.0 file, or a system already read (:func:`harness.engine.ssp.read_ssp`), whose FMUs are
        then extracted once into ``work_dir`` and reused by later runs given the same folder.
    stop_time : float
        End time (s).
    step : float
        Communication step ``h`` (s), > 0.
    coupling : {"jacobi", "gauss-seidel"}
    parameters : dict, optional
        ``{component: {variable: value}}``, applied over the SSP's parameter values.
    output_interval : float, optional
        Recording interval (s), a whole multiple of ``step``; default ``step``.
    csv_path : str or Path, optional
        Stream the results into this CSV file (``time`` first, contract names).
    progress : bool or callable, optional
        ``True`` prints progress to stderr; a callable gets ``(t, stop_time)``.
    monitor : callable, optional
        ``monitor(t, row)`` with ``row`` a dict of the recorded values at each
        recording point; a returned string stops the run as unstable with that reason.
    work_dir : str or Path, optional
        Where the SSP and the FMUs are extracted (a temporary folder if omitted). An FMU
        already extracted there (``work_dir/<component>``) is used as it is.
    timings : dict, optional
        If given, filled with wall times (s): ``"doStep <component>"`` per FMU,
        ``"exchange"`` (getReal/setReal of the connections), ``"record"``, and
        ``"steps"`` (the number of macro steps).

    Returns
    -------
    ndarray
        Structured array with field ``time`` and one field per recorded output.
    """
    if coupling not in COUPLINGS:
        raise ValueError(f"invalid coupling = {coupling!r}: must be one of {', '.join(COUPLINGS)}")
    if not (isinstance(step, (int, float)) and math.isfinite(step) and step > 0):
        raise ValueError(f"invalid step = {step!r}: must be > 0 and finite")
    tmp = None
    if work_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="flexarm_master_")
        work_dir = tmp.name
    work_dir = Path(work_dir)
    system = ssp if isinstance(ssp, SystemDescription) else read_ssp(ssp, work_dir / "ssp")
    t0 = float(system.start_time or 0.0)
    if not (math.isfinite(stop_time) and stop_time > t0):
        raise ValueError(f"invalid stop_time = {stop_time!r}: must be finite and > start time {t0:g} s")
    n_steps = _grid_count(stop_time - t0, step, "stop_time - start time")
    every = 1 if output_interval is None else _grid_count(output_interval, step, "output_interval")

    names = list(system.components)
    fmus: dict[str, FMUInstance] = {}
    rec = Recorder(monitor=monitor, what=f"coupling {coupling}, step {step:g} s")
    t = t0
    stop = contextlib.ExitStack()
    interrupted = stop.enter_context(interruptible())
    try:
        try:
            for c in names:
                fmus[c] = FMUInstance(system.components[c], name=c, unzip_dir=work_dir / c,
                                      label=f"{system.package or system.name}: component {c!r} ({Path(system.components[c]).name})")
            # Connections grouped per (source, destination) pair, with fast readers and writers.
            groups = {}
            for con in system.connections:
                for el, var in ((con.start_element, con.start_connector), (con.end_element, con.end_connector)):
                    if el not in fmus or var not in fmus[el].variables:
                        raise ValueError(f"connection {con.start_element}.{con.start_connector} -> "
                                         f"{con.end_element}.{con.end_connector}: no variable {el}.{var}")
                    if fmus[el].variables[var].type not in REAL_TYPES:
                        raise ValueError(f"connection {con.start_element}.{con.start_connector} -> "
                                         f"{con.end_element}.{con.end_connector}: {el}.{var} is "
                                         f"{fmus[el].variables[var].type}; this master connects Real variables")
                groups.setdefault((con.start_element, con.end_element), ([], []))
                groups[(con.start_element, con.end_element)][0].append(con.start_connector)
                groups[(con.start_element, con.end_element)][1].append(con.end_connector)
            links = [(src, dst, fmus[src].real_reader(a), fmus[dst].real_writer(b), [f"{src}.{v}" for v in a])
                     for (src, dst), (a, b) in groups.items()]
            outputs = {c: fmus[c].real_outputs() for c in names}
            readers = {c: fmus[c].real_reader(outputs[c]) for c in names if outputs[c]}
            rec.columns = ["time"] + [f"{c}.{v}" for c in names for v in outputs[c]]

            # ---- initialization
            for c in names:
                values = dict(system.parameters.get(c, {}))
                values.update((parameters or {}).get(c, {}))
                fmus[c].enter_initialization(values, start_time=t0, stop_time=stop_time)
            done = set()
            for c in names:
                for src, dst, read, write, _ in links:
                    if dst == c and src in done:
                        write(read())
                fmus[c].exit_initialization()
                done.add(c)
            for src, dst, read, write, _ in links:
                write(read())
        except FMUError as exc:
            raise rec.failure(CoSimulationError, f"initialization failed: {exc}", t0, exc.instance, exc.call,
                              exc.log) from None

        rec.open(csv_path)  # once initialization succeeded
        stop.callback(rec.close)

        def record(t):
            rec.add(t, np.concatenate([[t]] + [readers[c]() for c in names if c in readers]))

        record(t0)
        wall0 = last_print = _time.perf_counter()
        by_source = {c: [lk for lk in links if lk[0] == c] for c in names}
        clock = _time.perf_counter
        spent = {f"doStep {c}": 0.0 for c in names}
        spent.update(exchange=0.0, record=0.0)
        step_keys = {c: f"doStep {c}" for c in names}
        for k in range(n_steps):
            t = t0 + k * step
            try:
                if coupling == "jacobi":
                    for c in names:
                        fmus[c].time = t
                        a = clock()
                        fmus[c].do_step(step)
                        spent[step_keys[c]] += clock() - a
                    a = clock()
                    values = [(lk, lk[2]()) for lk in links]
                    for lk, v in values:
                        lk[3](v)
                    spent["exchange"] += clock() - a
                else:
                    for c in names:
                        fmus[c].time = t
                        a = clock()
                        fmus[c].do_step(step)
                        b = clock()
                        for lk in by_source[c]:
                            lk[3](lk[2]())
                        spent[step_keys[c]] += b - a
                        spent["exchange"] += clock() - b
            except FMUError as exc:
                raise rec.failure(CoSimulationError, f"co-simulation failed: {exc}", t, exc.instance, exc.call,
                                  exc.log) from None
            if timings is not None:
                timings.update(spent, steps=k + 1)
            if (k + 1) % every == 0 or k + 1 == n_steps:
                a = clock()
                record(t0 + (k + 1) * step)
                spent["record"] += clock() - a
            stop_if_interrupted(rec, interrupted, t0 + (k + 1) * step)
            if progress:
                now = _time.perf_counter()
                if now - last_print > 1.0 or k + 1 == n_steps:
                    last_print = now
                    tn = t0 + (k + 1) * step
                    if callable(progress):
                        progress(tn, stop_time)
                    else:
                        frac = (tn - t0) / (stop_time - t0)
                        print(f"\r  t = {tn:.4f} / {stop_time:g} s  ({100 * frac:5.1f} %), "
                              f"{now - wall0:6.1f} s wall", end="" if k + 1 < n_steps else "\n",
                              file=sys.stderr, flush=True)
        return rec.result()
    finally:
        if progress is True and rec.rows and rec.rows[-1][0] < stop_time - 0.5 * step:
            print(file=sys.stderr)
        stop.close()
        for f in fmus.values():
            f.close()
        if tmp is not None:
            tmp.cleanup()


def read_results(path):
    """Read a results CSV written by :func:`cosimulate` into a structured array.

    (fmpy's ``read_csv`` splits headers at every comma, so it cannot read
    names like ``plant.phi[1,2]``.)
    """
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        data = [[float(x) for x in row] for row in reader if row]
    return rows_to_result(data, header)
