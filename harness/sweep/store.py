"""A sweep's folder: ``runs.csv`` (one row per run, keyed by :func:`harness.sweep.spec.run_key`),
``sweep.json`` and ``spec.toml`` (which sweep the folder holds), and with ``--keep-runs``
``runs/<run>/`` (each run's ``results.csv`` and ``summary.json``).

:func:`read_runs` reads ``runs.csv`` and leaves out a last row cut short; :func:`_check_out`
takes a folder over for a spec (refusing one of another sweep) and says which runs are recorded
already, so that a second sweep into the same folder runs only what is missing. One sweep at a
time writes into a folder (:class:`harness.files.FolderLock`, taken by
:func:`harness.sweep.engine.run_sweep`).
"""
from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

from harness.sweep.spec import SpecError, SweepSpec, _canonical, _one_line

#: The metrics of each run in ``runs.csv``, from the run's summary (:func:`harness.scenarios.summarize`).
METRICS = ("max_abs_phi_11_deg", "max_tip_error_m", "peak_joint_torque_Nm", "coupling_energy_J", "passivity_min_J",
           "run_time_s")
#: More columns: whether the passivity observer stayed >= 0 (``check_cosim_passivity``), the
#: last time recorded (s; below ``stop_time`` for a run that was stopped), and the Dask worker
#: that ran it (``host:pid``).
EXTRA_COLUMNS = ("passive", "end_time_s", "worker")
STATUSES = ("ok", "unstable", "failed", "timeout")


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

