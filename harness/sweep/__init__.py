"""Parameter sweeps of the paper's scenarios on Dask: ``flexarm sweep SPEC.toml --out DIR``.

One module per concern, each readable alone:

- :mod:`~harness.sweep.spec`: the TOML spec, parsed, checked and sampled into runs before
  anything runs (:func:`load_spec`, :func:`parse_spec`, :class:`SpecError`, :func:`run_key`);
- :mod:`~harness.sweep.store`: the sweep's folder, ``runs.csv`` (one row per run:
  :data:`METRICS`, :data:`EXTRA_COLUMNS`) with ``sweep.json`` and ``spec.toml``, and resuming;
- :mod:`~harness.sweep.runner`: one run in a guarded child process per worker thread, so that a
  run that crashes or hangs is recorded as ``failed`` or ``timeout`` and the sweep goes on;
- :mod:`~harness.sweep.engine`: the Dask client, the scheduling of the runs and the progress line
  (:func:`run_sweep`);
- :mod:`~harness.sweep.figures`: the heat maps and the stability map, from ``runs.csv``.

The names below are the sweep's API (the CLI, ``flexarm compare``, the tests and the benchmarks
use them).
"""
from harness.sweep.engine import Progress, _start_client, run_sweep, systems_of
from harness.sweep.figures import (METRIC_LABELS, STABILITY, axis_label, heat_map, heat_map_figure,
                                   short_number, stability_category, stability_map, sweep_figures)
from harness.sweep.runner import (FAULT_ENV, GuardedRunner, _shutdown_worker_runners, execute_run, row_from_summary,
                                  run_on_worker, runner_main, warm_up_worker)
from harness.sweep.spec import (DEFAULT_TIMEOUT, MAX_RUNS, OPTIONS, SpecError, SweepSpec, check_run, count_runs,
                                estimate_run_s, load_spec, parse_spec, run_key, scenario_arguments)
from harness.sweep.store import (EXTRA_COLUMNS, METRICS, RUN_FILES, STATUSES, _cell, _check_out, columns, read_runs,
                                 run_files_complete)

__all__ = ["DEFAULT_TIMEOUT", "EXTRA_COLUMNS", "FAULT_ENV", "GuardedRunner", "MAX_RUNS", "METRICS", "METRIC_LABELS",
           "OPTIONS", "Progress", "RUN_FILES", "STABILITY", "STATUSES", "SpecError", "SweepSpec", "axis_label",
           "check_run", "columns", "count_runs", "estimate_run_s", "execute_run", "heat_map", "heat_map_figure",
           "load_spec", "parse_spec", "read_runs", "row_from_summary", "run_files_complete", "run_key",
           "run_on_worker", "run_sweep", "runner_main", "scenario_arguments", "short_number", "stability_category",
           "stability_map", "sweep_figures", "systems_of", "warm_up_worker", "_cell", "_check_out",
           "_shutdown_worker_runners", "_start_client"]
