"""The choices and defaults the command line shows in ``--help``, without importing the model.

Importing the model library (numba, scipy), the FMI engine (fmpy, pythonfmu) or Dask takes
seconds; ``flexarm --help`` and a command's ``--help`` need only these names and numbers. The
modules that own them are :mod:`fmu_src.parameters` (``DISCRETIZATIONS``), :mod:`fmu_src.plant`
(``METHODS``), :mod:`harness.scenarios` (``SCENARIOS``, ``SCHEMES``, ``DEFAULT_STEP``,
``DEFAULT_OUTPUT_INTERVAL``), :mod:`harness.engine.master` (``COUPLINGS``), :mod:`harness.controllers`
(``CONTROLLERS``) and :mod:`harness.compare` (``COMPARE_*``);
``tests/test_cli_help.py`` keeps the copies here equal to them.
"""

DISCRETIZATIONS = ("paper", "second-order")
METHODS = ("auto", "DOPRI5", "RADAU5", "BDF5", "LSODA", "Radau", "BDF", "DOP853", "RK45")
#: Each scenario's defaults: trajectory task time and end of the run (s), Kc (N/m), Cc (N s/m).
SCENARIOS = {"straight": {"T_task": 2.0, "stop_time": 2.0, "Kc": 4e5, "Cc": 0.0},
             "loop": {"T_task": 4.0, "stop_time": 4.0, "Kc": 4e5, "Cc": 1e3},
             "rest": {"T_task": 1.0, "stop_time": 2.5, "Kc": 4e5, "Cc": 1e3}}
SCHEMES = ("gauss-seidel", "jacobi", "interface-gauss-seidel", "interface-jacobi")
COUPLINGS = ("jacobi", "gauss-seidel")
DEFAULT_STEP = 5e-5
DEFAULT_OUTPUT_INTERVAL = 1e-3
#: The largest sweep run without ``--max-runs`` (runs).
MAX_SWEEP_RUNS = 10_000
#: The controllers by their command-line names (the keys of harness.controllers.CONTROLLERS).
CONTROLLERS = ("energy", "pd", "pd-zv", "pd-zvd", "computed-torque", "computed-torque-zv", "computed-torque-zvd",
               "composite", "composite-zv", "composite-zvd", "energy-joints")
#: ``flexarm compare``'s defaults: the laws compared, the tuning runs per law, the communication step (s).
COMPARE_CONTROLLERS = ("energy", "pd", "pd-zvd", "computed-torque", "composite")
COMPARE_BUDGET = 12
COMPARE_STEP = 1e-3
COMPARE_TOLERANCE = 1e-6
