"""The ``flexarm`` command line: a thin layer over the harness API.

Exit codes: 0 success, 1 checks failed (``verify``), 2 bad input or a refused package,
3 simulation failed or unstable, 130 interrupted (Ctrl-C; partial results kept). Bad input is
reported as one line, ``flexarm: error: ...``, never as a Python traceback.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import warnings
from pathlib import Path

from fmu_src.parameters import DISCRETIZATIONS, ParameterError
from fmu_src.plant import METHODS


class UsageError(ValueError):
    """Bad input from the command line (a path, a value); the message is one line."""


def _output_folder(path: str, option: str = "--out") -> Path:
    """``path`` as a folder this user can write (created if needed), or :class:`UsageError`."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{option} {path}: is a file, not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=p, prefix=".flexarm_write_test_"):
            pass
    except OSError as exc:
        raise UsageError(f"{option} {path}: cannot write there ({exc.strerror or exc})") from None
    return p


def _cmd_build(args) -> int:
    from harness.build import build_system

    out = _output_folder(args.out)
    if args.controller != "energy":  # a law without virtual springs: the torque system only
        paths = build_system(args.links, args.segments, args.discretization, out, fmi_version=args.fmi_version,
                             controller=args.controller)
        for p in paths.values():
            print(p)
        return 0
    paths = build_system(args.links, args.segments, args.discretization, out, fmi_version=args.fmi_version)
    # The interface system reuses the same two FMUs, connected by their interface variables.
    paths["ssp_interface"] = build_system(args.links, args.segments, args.discretization, out,
                                          reuse=True, kind="interface", fmi_version=args.fmi_version)["ssp"]
    for p in paths.values():
        print(p)
    return 0


def _cmd_verify(args) -> int:
    from harness.verify import run_verification

    summary = run_verification(out_dir=_output_folder(args.out), quick=args.quick, progress=not args.quiet)
    return 0 if summary["passed"] else 1


def _parse_set(items):
    out = {}
    for item in items or []:
        if "=" not in item:
            raise ParameterError("--set", item, "must be NAME=VALUE")
        k, v = item.split("=", 1)
        try:
            val = float(v) if "," not in v else [float(x) for x in v.split(",")]
        except ValueError:
            raise ParameterError(k, v, "must be a number or a comma-separated list of numbers") from None
        out[k.strip()] = val
    return out


def _failed(exc) -> int:
    """Report a co-simulation that stopped (one line, where its results are kept); its exit code."""
    from harness.engine.master import CoSimulationInterrupted

    kept = ""
    if exc.csv_path is not None and exc.result is not None and len(exc.result):
        kept = f"; results up to t = {float(exc.result['time'][-1]):.9g} s kept in {exc.csv_path}"
    if isinstance(exc, CoSimulationInterrupted):
        print(f"flexarm: {exc}{kept}", file=sys.stderr)
        return 130
    print(f"flexarm: simulation failed: {exc}{kept}", file=sys.stderr)
    return 3


def _cmd_simulate(args) -> int:
    from harness.engine.master import CoSimulationError
    from harness.scenarios import run_scenario

    overrides = _parse_set(args.set)
    for name in ("Kc", "Cc", "T_task", "stop_time", "elbow", "discretization", "integrator", "controller"):
        value = getattr(args, name)
        if value is not None:
            overrides[name] = value
    out = _output_folder(args.out)
    try:
        summary = run_scenario(args.scenario, out, step=args.step, coupling=args.coupling,
                               output_interval=args.output_interval, engine=args.engine,
                               progress=not args.quiet, n_segments=args.segments, **overrides)
    except CoSimulationError as exc:
        return _failed(exc)
    phi = summary["max_abs_phi_deg"]
    print(f"{args.scenario}: max |phi_11| = {phi['phi[1,1]']:.4f} deg, max tip error "
          f"{max(summary['max_tip_error_m'].values()):.3g} m, run time {summary['run_time_s']:.1f} s; "
          f"results in {args.out}")
    return 0


def _number(text, option: str, positive: bool = True):
    """``text`` (a command-line value) as a finite float (> 0 if ``positive``), or :class:`UsageError`."""
    if text is None:
        return None
    try:
        value = float(text)
    except ValueError:
        raise UsageError(f"{option} {text}: not a number") from None
    if not math.isfinite(value) or (positive and value <= 0):
        raise UsageError(f"{option} {text}: must be {'> 0 and ' if positive else ''}finite")
    return value


def _cmd_cosim(args) -> int:
    from harness.cosim import run_system
    from harness.engine.master import CoSimulationError

    stop_time = _number(args.stop_time, "--stop-time")
    step = _number(args.step, "--step")
    interval = _number(args.output_interval, "--output-interval")
    out = _output_folder(args.out)
    try:
        summary = run_system(args.ssp, out, stop_time, step, coupling=args.coupling, settings=args.set,
                             output_interval=interval, progress=not args.quiet)
    except CoSimulationError as exc:
        return _failed(exc)
    print(f"{summary['system']}: {len(summary['components'])} components, {summary['steps']} steps of "
          f"{step:g} s to t = {summary['stop_time']:g} s ({args.coupling}), run time "
          f"{summary['run_time_s']:.1f} s; results in {out / 'results.csv'}")
    return 0


def _cmd_sweep(args) -> int:
    from harness.sweep import load_spec, run_sweep

    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers {args.workers}: must be >= 1")
    if args.workers is not None and args.scheduler:
        raise UsageError("--workers is for the local cluster; with --scheduler the cluster's workers run the sweep")
    spec = load_spec(args.spec)  # the whole spec is checked before anything runs
    out = _output_folder(args.out)
    try:
        stats = run_sweep(spec, out, scheduler=args.scheduler, workers=args.workers or os.cpu_count() or 1,
                          keep_runs=args.keep_runs, progress=not args.quiet)
    except KeyboardInterrupt:
        print(f"flexarm: interrupted; the runs that finished are in {out / 'runs.csv'} (the same command "
              "resumes)", file=sys.stderr)
        return 130
    c = stats["counts"]
    print(f"sweep: ran {stats['ran']} of {stats['total']} runs ({stats['done_before']} recorded before); "
          f"{c['ok']} ok, {c['unstable']} unstable, {c['failed']} failed, {c['timeout']} timeout; "
          f"results in {out / 'runs.csv'}")
    return 0


def make_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="flexarm", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    b = sub.add_parser("build", help="build the two FMUs of one topology and the system .ssp files "
                                      "(torque and interface coupling)")
    b.add_argument("--links", type=int, default=2, help="number of links (default 2)")
    b.add_argument("--segments", type=int, default=4, help="bars per link (default 4)")
    b.add_argument("--discretization", choices=DISCRETIZATIONS, default="paper")
    b.add_argument("--fmi-version", type=int, choices=(2, 3), default=2,
                   help="FMI version of the FMUs (default 2); 3 writes the FMI 3.0 twins, named *_fmi3.fmu "
                        "and *_fmi3.ssp, which run on flexarm's master and fmpy")
    b.add_argument("--out", default=".", help="output folder (default .)")
    from harness.controllers import CONTROLLERS

    b.add_argument("--controller", choices=tuple(CONTROLLERS), default="energy",
                   help="the controller FMU (default energy, the paper's law; the others build their torque "
                        "system only, see docs/controllers.md)")
    b.set_defaults(func=_cmd_build)

    from harness.scenarios import DEFAULT_OUTPUT_INTERVAL, DEFAULT_STEP, SCENARIOS, SCHEMES

    s = sub.add_parser("simulate", help="run one of the paper's closed-loop scenarios",
                       description="Run a Section 4 scenario: straight (eq. 18, 2 s, Kc 4e5 N/m) or "
                                   "loop (eq. 19, 4 s, Kc 4e5 N/m, Cc 1e3 N s/m). Every plant parameter "
                                   "can be changed with --set NAME=VALUE (e.g. --set EI=10 or "
                                   "--set m_payload=0.2; per-link values as --set EI=6,8).")
    s.add_argument("scenario", choices=sorted(SCENARIOS))
    s.add_argument("--segments", type=int, default=4, help="bars per link (default 4, the paper's)")
    s.add_argument("--discretization", choices=DISCRETIZATIONS, default=None)
    s.add_argument("--step", type=float, default=DEFAULT_STEP,
                   help=f"communication step in s (default {DEFAULT_STEP:g})")
    s.add_argument("--coupling", choices=tuple(SCHEMES), default="gauss-seidel",
                   help="jacobi / gauss-seidel: torques held over each step; interface-jacobi / "
                        "interface-gauss-seidel: the virtual springs handed across, integrated by the plant "
                        "(accurate and passive at 1e-3 s and beyond)")
    s.add_argument("--engine", choices=("fmpy", "libcosim", "reference"), default="fmpy",
                   help="fmpy: the FMUs on the project's master; libcosim: the same .ssp in DNV's "
                        "libcosim (Jacobi); reference: the monolithic ODE")
    s.add_argument("--output-interval", type=float, default=None,
                   help=f"recording interval in s (default: the step's smallest multiple that is at "
                        f"least {DEFAULT_OUTPUT_INTERVAL:g} s)")
    s.add_argument("--Kc", type=float, default=None, help="virtual stiffness, N/m")
    s.add_argument("--Cc", type=float, default=None, help="virtual damping, N s/m")
    s.add_argument("--T-task", dest="T_task", type=float, default=None, help="task time, s")
    s.add_argument("--stop-time", type=float, default=None, help="end of the run, s")
    s.add_argument("--elbow", type=int, choices=(1, -1), default=None,
                   help="inverse-kinematics branch (default -1: theta_2 <= 0)")
    s.add_argument("--integrator", choices=METHODS, default=None,
                   help="the plant FMU's step integrator (default auto: DOPRI5 or BDF5 from the chain's "
                        "stiffness and the tolerance)")
    s.add_argument("--controller", choices=tuple(CONTROLLERS), default=None,
                   help="the control law (default energy; pd, computed-torque, composite and their shaped "
                        "variants need --coupling gauss-seidel or jacobi)")
    s.add_argument("--set", action="append", metavar="NAME=VALUE", help="plant parameter override")
    s.add_argument("--out", default="results", help="output folder (default ./results)")
    s.add_argument("--quiet", action="store_true", help="no progress display")
    s.set_defaults(func=_cmd_simulate)

    w = sub.add_parser("sweep", help="run a parameter sweep of a scenario on Dask (a local cluster by default)",
                       description="Run every run of SPEC.toml (scenario, [fixed], [grid] lists, [sample] ranges) "
                                   "on Dask and write DIR/runs.csv, one row per run, as runs finish; the same "
                                   "command again resumes. See docs/sweep.md.")
    w.add_argument("spec", metavar="SPEC.toml", help="the sweep (TOML)")
    w.add_argument("--out", required=True, metavar="DIR", help="output folder (runs.csv, figures)")
    w.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="a running Dask scheduler, e.g. tcp://10.0.0.5:8786 (default: a local cluster)")
    w.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes of the local cluster (default: the cores)")
    w.add_argument("--keep-runs", action="store_true", help="keep each run's results.csv and summary.json "
                                                            "in DIR/runs/<run>/")
    w.add_argument("--quiet", action="store_true", help="no progress display")
    w.set_defaults(func=_cmd_sweep)

    from harness.engine.master import COUPLINGS

    c = sub.add_parser("cosim", help="co-simulate any SSP 1.0 system of co-simulation FMUs on the project's master",
                       description="Run SYSTEM.ssp (any SSP 1.0 system of FMI co-simulation FMUs) with a fixed "
                                   "communication step and write DIR/results.csv (time, then every Real output "
                                   "as ELEMENT.VARIABLE) and DIR/summary.json.")
    c.add_argument("ssp", metavar="SYSTEM.ssp", help="the system (SSP 1.0)")
    c.add_argument("--stop-time", metavar="T", default=None,
                   help="end of the run in s (default: the system's default experiment)")
    c.add_argument("--step", metavar="H", required=True, help="communication step in s")
    c.add_argument("--coupling", choices=COUPLINGS, default="gauss-seidel",
                   help="jacobi: every element steps with the inputs of t; gauss-seidel (default): the "
                        "elements step one after the other in the order of the system's elements")
    c.add_argument("--set", action="append", metavar="ELEMENT.NAME=VALUE",
                   help="a parameter or input start value of one element (repeatable)")
    c.add_argument("--output-interval", metavar="DT", default=None,
                   help="recording interval in s, a whole multiple of the step (default: the step)")
    c.add_argument("--out", required=True, metavar="DIR", help="output folder (results.csv, summary.json)")
    c.add_argument("--quiet", action="store_true", help="no progress display")
    c.set_defaults(func=_cmd_cosim)

    from harness.cli_compare import add_compare_parser

    add_compare_parser(sub)

    v = sub.add_parser("verify", help="run the verification checks and write the report")
    v.add_argument("--out", default="verification", help="output folder (default ./verification)")
    v.add_argument("--quick", action="store_true", help="shorter runs (what the test suite uses)")
    v.add_argument("--quiet", action="store_true", help="no progress display")
    v.set_defaults(func=_cmd_verify)
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"flexarm: warning: {message}", file=sys.stderr)


def main(argv=None) -> int:
    from harness.engine.package import PackageError

    args = make_parser().parse_args(argv)
    old_show = warnings.showwarning
    warnings.showwarning = _show_warning  # warnings for users, in one line
    try:
        return args.func(args)
    except (ParameterError, PackageError, UsageError, ValueError) as exc:
        print(f"flexarm: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("flexarm: interrupted", file=sys.stderr)
        return 130
    except MemoryError:
        print("flexarm: error: out of memory (a smaller topology or a shorter run?)", file=sys.stderr)
        return 2
    except OSError as exc:
        where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
        print(f"flexarm: error:{where}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    finally:
        warnings.showwarning = old_show


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
