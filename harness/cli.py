"""flexarm: co-simulation of planar multilink highly flexible manipulators, checked.

flexarm builds FMI co-simulation FMUs of a flexible arm (a Hencky bar-chain plant) and its
energy-based controller, runs the paper's closed-loop scenarios and any SSP 1.0 system on its
co-simulation master or in libcosim, sweeps parameters on Dask, and verifies the results
against independent references.

Exit codes: 0 success, 1 checks failed (verify), 2 bad input or a refused package,
3 simulation failed or unstable, 4 a file could not be written (the disk is full, or another
write error), 130 interrupted (Ctrl-C), 143 terminated (SIGTERM); partial results are kept when
a run is interrupted or terminated. Bad input is reported as one line, "flexarm: error: ...",
before anything is written, never as a Python traceback.
"""
from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import warnings
from pathlib import Path

# Only the standard library and harness.choices here: `flexarm --help` must not wait for the
# model library (numba, scipy), the FMI engine or Dask; each command imports what it uses.
from harness.choices import (COUPLINGS, DEFAULT_OUTPUT_INTERVAL, DEFAULT_STEP, DISCRETIZATIONS, MAX_SWEEP_RUNS,
                             CONTROLLERS, METHODS, SCENARIOS, SCHEMES)
from harness.engine.signals import Terminated, terminate_as_exception
from harness.files import describe_write_failure, output_folder, write_failure

#: Exit codes (see the module).
EXIT_BAD_INPUT, EXIT_FAILED, EXIT_WRITE, EXIT_INTERRUPTED, EXIT_TERMINATED = 2, 3, 4, 130, 143


class UsageError(ValueError):
    """Bad input from the command line (a path, a value); the message is one line."""


def _output_folder(path: str, option: str = "--out"):
    """``path`` as a folder this user can write (created if needed): call it once the input is checked."""
    return output_folder(path, option)


def _cmd_build(args) -> int:
    from harness.build import build_system, check_topology

    check_topology(args.links, args.segments, args.discretization)  # before --out is made
    if args.container and args.fmi_version != 2:
        raise UsageError("--container: the closed-loop FMU is built from the FMI 2.0 FMUs (leave out --fmi-version 3)")
    step = _number(args.container_step, "--container-step") if args.container else None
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
    if args.container:
        from harness.container import ContainerError

        try:
            paths["container"] = _build_container(args, paths, out, step)
        except ContainerError as exc:
            print(f"flexarm: error: {exc}", file=sys.stderr)
            return 2
    for p in paths.values():
        print(p)
    return 0


def _build_container(args, paths, out, step) -> Path:
    """``FlexibleArmClosedLoop_<tag>.fmu`` of the FMI 2.0 FMUs just built (``--container``)."""
    from harness.build import topology_tag
    from harness.container import build_container, container_name

    tag = topology_tag(args.links, args.segments, args.discretization)
    return build_container(paths["plant"], paths["controller"], args.links, args.segments, out / container_name(tag),
                           args.coupling, step)


def _cmd_verify(args) -> int:
    from harness.verify import run_verification

    summary = run_verification(out_dir=_output_folder(args.out), quick=args.quick, progress=not args.quiet)
    return 0 if summary["passed"] else 1


def _parse_set(items):
    from fmu_src.parameters import ParameterError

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
        return EXIT_TERMINATED if exc.signal == signal.SIGTERM else EXIT_INTERRUPTED
    print(f"flexarm: simulation failed: {exc}{kept}", file=sys.stderr)
    return EXIT_FAILED


def _cmd_simulate(args) -> int:
    from harness.engine.master import CoSimulationError
    from harness.scenarios import check_settings, run_scenario

    overrides = _parse_set(args.set)
    for name in ("Kc", "Cc", "T_task", "stop_time", "elbow", "discretization", "integrator", "tolerance",
                 "controller"):
        value = getattr(args, name)
        if value is not None:
            overrides[name] = value
    # every setting checked (the step against the run, the output interval against the step)
    # before --out is made and before any FMU is built
    check_settings(args.scenario, step=args.step, coupling=args.coupling, output_interval=args.output_interval,
                   engine=args.engine, n_segments=args.segments, **overrides)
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
    out = args.out  # made by run_system once the package and the settings are checked
    try:
        summary = run_system(args.ssp, out, stop_time, step, coupling=args.coupling, settings=args.set,
                             output_interval=interval, progress=not args.quiet, make_out=_output_folder)
    except CoSimulationError as exc:
        return _failed(exc)
    print(f"{summary['system']}: {len(summary['components'])} components, {summary['steps']} steps of "
          f"{step:g} s to t = {summary['stop_time']:g} s ({args.coupling}), run time "
          f"{summary['run_time_s']:.1f} s; results in {os.path.join(out, 'results.csv')}")
    return 0


def _cmd_sweep(args) -> int:
    from harness.sweep import load_spec, run_sweep

    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers {args.workers}: must be >= 1")
    if args.workers is not None and args.scheduler:
        raise UsageError("--workers is for the local cluster; with --scheduler the cluster's workers run the sweep")
    if args.max_runs < 1:
        raise UsageError(f"--max-runs {args.max_runs}: must be >= 1")
    workers = args.workers or os.cpu_count() or 1
    # the whole spec is checked (its number of runs first) before anything runs or is written
    spec = load_spec(args.spec, max_runs=args.max_runs, workers=workers)
    out = _output_folder(args.out)
    try:
        stats = run_sweep(spec, out, scheduler=args.scheduler, workers=workers,
                          keep_runs=args.keep_runs, progress=not args.quiet)
    except KeyboardInterrupt as exc:
        what = "terminated" if isinstance(exc, Terminated) else "interrupted"
        print(f"flexarm: {what}; the runs that finished are in {out / 'runs.csv'} (the same command "
              "resumes)", file=sys.stderr)
        return EXIT_TERMINATED if isinstance(exc, Terminated) else EXIT_INTERRUPTED
    c = stats["counts"]
    print(f"sweep: ran {stats['ran']} of {stats['total']} runs ({stats['done_before']} recorded before); "
          f"{c['ok']} ok, {c['unstable']} unstable, {c['failed']} failed, {c['timeout']} timeout; "
          f"results in {out / 'runs.csv'}")
    return 0


def _scenario_defaults(name: str) -> str:
    """``loop: 4e5, straight: 4e5``: a scenario field's default in each scenario."""
    def short(v):
        return f"{v:g}" if abs(v) < 1e4 else f"{v:.3g}".replace("e+0", "e").replace("e+", "e")
    return ", ".join(f"{s}: {short(SCENARIOS[s][name])}" for s in sorted(SCENARIOS))


def make_parser() -> argparse.ArgumentParser:
    doc = __doc__.split("\n\n")
    parser = argparse.ArgumentParser(prog="flexarm", description="\n\n".join(doc[:2]), epilog=doc[2],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                title="commands (flexarm COMMAND --help for each one's options)")

    b = sub.add_parser("build", help="build the plant and controller FMUs of one topology and its SSP systems",
                       description="Build the plant FMU (FlexibleArm_<links>x<segments>.fmu), the controller FMU "
                                   "(EnergyController_...) and the SSP 1.0 systems that connect them by joint "
                                   "torques (FlexibleArmSystem_....ssp) and by interface springs "
                                   "(..._interface.ssp), into --out.")
    b.add_argument("--links", type=int, default=2, metavar="N", help="number of links (default: 2)")
    b.add_argument("--segments", type=int, default=4, metavar="N",
                   help="rigid bars per link, each joined to the next by a spring (default: 4, the paper's)")
    b.add_argument("--discretization", choices=DISCRETIZATIONS, default="paper",
                   help="how the beam becomes a bar chain: paper (every spring EI/eta, the tip frame rigid with "
                        "the last bar: the paper's model, first order in 1/segments) or second-order (root "
                        "spring 2 EI/eta, the tip frame turning with the extrapolated slope) (default: paper)")
    b.add_argument("--fmi-version", type=int, choices=(2, 3), default=2,
                   help="FMI version of the FMUs (default: 2); 3 writes the FMI 3.0 twins, named *_fmi3.fmu "
                        "(arrays as FMI 3.0 array variables), and the systems *_fmi3.ssp, which hold twins "
                        "with one variable per array element (*_fmi3_scalar.fmu) that SSP hosts can bind")
    b.add_argument("--out", default=".", metavar="DIR", help="output folder (default: the current folder)")
    b.add_argument("--container", action="store_true",
                   help="also write the closed loop as one co-simulation FMU, FlexibleArmClosedLoop_<tag>.fmu "
                        "(both FMUs inside, stepped by fmu-manipulation-toolbox's container; its variables are "
                        "plant.<name> and controller.<name>; default: not written)")
    b.add_argument("--coupling", default="interface-gauss-seidel", choices=SCHEMES,
                   help="--container: how the container couples the FMUs, as flexarm simulate --coupling "
                        "(default: interface-gauss-seidel)")
    b.add_argument("--container-step", default="1e-3", metavar="H",
                   help="--container: its internal communication step in s (default: 1e-3; a host's step must be "
                        "a whole multiple; the torque schemes need a few microseconds, docs/coupling.md)")
    b.add_argument("--controller", choices=CONTROLLERS, default="energy",
                   help="the controller FMU (default: energy, the paper's law; the others build their torque "
                        "system only, see docs/controllers.md)")
    b.set_defaults(func=_cmd_build)

    s = sub.add_parser("simulate", help="run one of the paper's closed-loop scenarios and write results and figures",
                       description="Run a Section 4 scenario: straight (eq. 18, 2 s, Kc 4e5 N/m) or "
                                   "loop (eq. 19, 4 s, Kc 4e5 N/m, Cc 1e3 N s/m), and write results.csv, "
                                   "summary.json and the figures into --out. Every plant parameter "
                                   "can be changed with --set NAME=VALUE (e.g. --set EI=10 or "
                                   "--set m_payload=0.2; per-link values as --set EI=6,8).")
    s.add_argument("scenario", choices=sorted(SCENARIOS), help="straight: a straight line (eq. 18); loop: a closed "
                                                               "loop (eq. 19); rest: the straight line in 1 s, "
                                                               "then at rest (a rest-to-rest move)")
    s.add_argument("--segments", type=int, default=4, metavar="N",
                   help="rigid bars per link (default: 4, the paper's)")
    s.add_argument("--discretization", choices=DISCRETIZATIONS, default=None,
                   help="spring stiffness of the bar chain, as for build (default: paper)")
    s.add_argument("--step", type=float, default=DEFAULT_STEP, metavar="H",
                   help=f"communication step in s; must divide the run (default: {DEFAULT_STEP:g} s)")
    s.add_argument("--coupling", choices=SCHEMES, default="gauss-seidel",
                   help="jacobi / gauss-seidel: torques held over each step; interface-jacobi / "
                        "interface-gauss-seidel: the virtual springs handed across, integrated by the plant "
                        "(accurate and passive at 1e-3 s and beyond) (default: gauss-seidel)")
    s.add_argument("--engine", choices=("fmpy", "libcosim", "reference"), default="fmpy",
                   help="fmpy: the FMUs on the project's master; libcosim: the same .ssp in DNV's "
                        "libcosim (Jacobi); reference: the monolithic ODE, no FMI (default: fmpy)")
    s.add_argument("--output-interval", type=float, default=None, metavar="DT",
                   help=f"recording interval of results.csv in s, a whole multiple of the step (default: the "
                        f"step's smallest multiple that is at least {DEFAULT_OUTPUT_INTERVAL:g} s)")
    s.add_argument("--Kc", type=float, default=None, metavar="N/m",
                   help=f"virtual spring stiffness at each link tip in N/m (default: {_scenario_defaults('Kc')})")
    s.add_argument("--Cc", type=float, default=None, metavar="Ns/m",
                   help=f"virtual damping at each link tip in N s/m (default: {_scenario_defaults('Cc')})")
    s.add_argument("--T-task", dest="T_task", type=float, default=None, metavar="T",
                   help=f"time the trajectory takes in s (default: {_scenario_defaults('T_task')})")
    s.add_argument("--stop-time", type=float, default=None, metavar="T",
                   help=f"end of the run in s (default: {_scenario_defaults('stop_time')})")
    s.add_argument("--elbow", type=int, choices=(1, -1), default=None,
                   help="inverse-kinematics branch of the desired joint positions (default: -1, theta_2 <= 0)")
    s.add_argument("--integrator", choices=METHODS, default=None,
                   help="the plant FMU's step integrator (default: auto, DOPRI5 or BDF5 from the chain's "
                        "stiffness, the tolerance and, with the friction on, the communication step)")
    s.add_argument("--tolerance", type=float, default=None,
                   help="the plant FMU's relative integration tolerance, in (0, 1) (default: 1e-8; absolute = "
                        "tolerance / 100)")
    s.add_argument("--controller", choices=CONTROLLERS, default=None,
                   help="the control law (default: energy; pd, computed-torque, composite and their shaped "
                        "variants need --coupling gauss-seidel or jacobi; docs/controllers.md)")
    s.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="a plant parameter in SI units, e.g. EI=10 (N m^2) or m_payload=0.2 (kg); per link "
                        "EI=6,8 (repeatable; default: the paper's Section 4 values)")
    s.add_argument("--out", default="results", metavar="DIR", help="output folder (default: ./results)")
    s.add_argument("--quiet", action="store_true", help="no progress display (default: progress on stderr)")
    s.set_defaults(func=_cmd_simulate)

    w = sub.add_parser("sweep", help="run a parameter sweep of a scenario on Dask (a local cluster by default)",
                       description="Run every run of SPEC.toml (scenario, [fixed], [grid] lists, [sample] ranges) "
                                   "on Dask and write DIR/runs.csv, one row per run, as runs finish; the same "
                                   "command again resumes. See docs/sweep.md.")
    w.add_argument("spec", metavar="SPEC.toml", help="the sweep (TOML)")
    w.add_argument("--out", required=True, metavar="DIR",
                   help="output folder (runs.csv, figures); one sweep at a time writes into it")
    w.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="a running Dask scheduler, e.g. tcp://10.0.0.5:8786 (default: a local cluster)")
    w.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes of the local cluster (default: the number of cores)")
    w.add_argument("--keep-runs", action="store_true", help="keep each run's results.csv and summary.json "
                                                            "in DIR/runs/<run>/ (default: only runs.csv)")
    w.add_argument("--max-runs", type=int, default=MAX_SWEEP_RUNS, metavar="N",
                   help=f"refuse a spec of more runs than this, before anything runs (default: {MAX_SWEEP_RUNS})")
    w.add_argument("--quiet", action="store_true", help="no progress display (default: progress on stderr)")
    w.set_defaults(func=_cmd_sweep)

    c = sub.add_parser("cosim", help="co-simulate any SSP 1.0 system of co-simulation FMUs on the project's master",
                       description="Run SYSTEM.ssp (any SSP 1.0 system of FMI co-simulation FMUs) with a fixed "
                                   "communication step and write DIR/results.csv (time, then every Real output "
                                   "as ELEMENT.VARIABLE) and DIR/summary.json.")
    c.add_argument("ssp", metavar="SYSTEM.ssp", help="the system (SSP 1.0)")
    c.add_argument("--stop-time", metavar="T", default=None,
                   help="end of the run in s (default: the system's default experiment)")
    c.add_argument("--step", metavar="H", required=True, help="communication step in s; must divide the run "
                                                               "(required)")
    c.add_argument("--coupling", choices=COUPLINGS, default="gauss-seidel",
                   help="jacobi: every element steps with the inputs of t; gauss-seidel: the "
                        "elements step one after the other in the order of the system's elements "
                        "(default: gauss-seidel)")
    c.add_argument("--set", action="append", metavar="ELEMENT.NAME=VALUE",
                   help="a parameter or input start value of one element, in the variable's unit "
                        "(repeatable; default: the system's own values)")
    c.add_argument("--output-interval", metavar="DT", default=None,
                   help="recording interval in s, a whole multiple of the step (default: the step)")
    c.add_argument("--out", required=True, metavar="DIR", help="output folder (results.csv, summary.json)")
    c.add_argument("--quiet", action="store_true", help="no progress display (default: progress on stderr)")
    c.set_defaults(func=_cmd_cosim)

    from harness.cli_compare import add_compare_parser

    add_compare_parser(sub)

    v = sub.add_parser("verify", help="run the verification checks and write the report",
                       description="Run every verification check (references, energy ledgers, passivity, "
                                   "other engines) and write report.html and summary.json into --out; exit "
                                   "code 1 if a check fails.")
    v.add_argument("--out", default="verification", metavar="DIR", help="output folder (default: ./verification)")
    v.add_argument("--quick", action="store_true", help="shorter runs, as the test suite uses (default: full runs)")
    v.add_argument("--quiet", action="store_true", help="no progress display (default: progress on stderr)")
    v.set_defaults(func=_cmd_verify)
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"flexarm: warning: {message}", file=sys.stderr)


def _stacks_on_sigusr1() -> None:
    """``kill -USR1 PID`` prints the stack of every thread of a running command to stderr (where a
    run that does not end is waiting); only where it changes nothing else: the main thread, and
    SIGUSR1 not taken by the caller."""
    import faulthandler
    import threading

    usr1 = getattr(signal, "SIGUSR1", None)
    if usr1 is None or threading.current_thread() is not threading.main_thread():
        return
    if signal.getsignal(usr1) in (signal.SIG_DFL, None):
        try:
            faulthandler.register(usr1, all_threads=True)
        except (ValueError, OSError, RuntimeError, AttributeError):  # no usable stderr (a GUI host's embedding)
            pass


def main(argv=None) -> int:
    args = make_parser().parse_args(argv)
    _stacks_on_sigusr1()
    old_show = warnings.showwarning
    warnings.showwarning = _show_warning  # warnings for users, in one line
    try:
        with terminate_as_exception():
            return args.func(args)
    except KeyboardInterrupt as exc:
        terminated = isinstance(exc, Terminated)
        print(f"flexarm: {'terminated' if terminated else 'interrupted'}", file=sys.stderr)
        return EXIT_TERMINATED if terminated else EXIT_INTERRUPTED
    except MemoryError:
        print("flexarm: error: out of memory (a smaller topology or a shorter run?)", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        if write_failure(exc):  # the disk, not the input
            print(f"flexarm: error: {describe_write_failure(exc)}", file=sys.stderr)
            return EXIT_WRITE
        where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
        print(f"flexarm: error:{where}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except ValueError as exc:  # ParameterError, PackageError, SpecError, UsageError, OutputError, ...
        print(f"flexarm: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    finally:
        warnings.showwarning = old_show


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
