"""``flexarm verify``: every verification check on the paper's defaults, and the report.

Sections, each a function of :mod:`harness.verify_sections` (one module per family of checks, the
limits beside the checks; each check is a function in :mod:`harness.verification.checks` over a
result, so users can run it on their own runs):

1. plant FMU energy: conservation in free vibration, the ledger and the sign of the
   dissipation under random and chirp inputs (``energy``);
2. the paper's two scenarios through the FMUs (Gauss-Seidel, default step):
   the plant ledger, the system ledger, the coupling's energy, agreement with
   the monolithic reference, whose own system ledger must close (all self-consistency), and
   max |phi_11| over the whole task against the paper's figures (``coupling``);
3. coupling energy against the communication step, Jacobi and Gauss-Seidel
   (first 0.4 s of the straight scenario, every step recorded), observed order (``coupling``);
4. passivity: the controller with a frozen reference, the co-simulated system
   (Hannaford-Ryu observer; largest passive step, both couplings), the
   linearized plant's collocated transfer matrix (python-control, positive real) and its
   poles against MuJoCo's linearized chain (per-link parameters that differ) (``passivity``); the
   controller FMU against the paper's law written from its equations
   (:mod:`harness.verification.controller_reference`) (``references``);
5. convergence to exact references as n_segments grows: elastica (5 loads),
   buckling, frequencies with and without a tip body, both discretizations;
   the stored references themselves (``convergence``);
6. statics and dynamics through the plant FMU itself: settling under a tip load onto the
   bar chain's own equilibrium and against the exact elastica, free vibration at the
   chain's first frequency and its spectrum (``references``);
7. the coupling schemes against the monolithic reference, their largest passive and
   accurate steps (``coupling``);
8. dissipation through the plant FMU against references written without the model
   (:mod:`harness.verification.dissipation`: Rayleigh damping of one bar and of each mode of a chain,
   the Stribeck curve, breakaway, presliding), and the same chain in another engine,
   MuJoCo (:mod:`harness.verification.mujoco_chain`) (``references``);
9. in full runs, the closed loop as the segments grow (``convergence``).

The long co-simulations run in two worker processes. Writes ``DIR/summary.json``
(contract format with ``relation`` and ``kind`` on every check, plus ``"studies"``), ``DIR/report.html`` (self-contained) and
the figures as PNG files.
"""
from __future__ import annotations

import json
import multiprocessing
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from harness import verify_jobs as jobs
from harness.build import build_plant, build_system
from harness.report import _html, _jsonable
from harness.verification import checks as ck
from harness.verify_sections import convergence, coupling, energy, passivity, references
from harness.verify_sections.convergence import CLOSED_LOOP_SEGMENTS
from harness.verify_sections.coupling import INTERFACE_SCAN_STEPS, PAPER_RUN, SCHEME_STEPS


class _Progress:
    def __init__(self, enabled: bool, total: int):
        self.enabled, self.total, self.k, self.t0 = enabled, total, 0, time.perf_counter()

    def __call__(self, what: str):
        self.k += 1
        if self.enabled:
            print(f"[{self.k}/{self.total}] {what} ... ({time.perf_counter() - self.t0:.0f} s)",
                  file=sys.stderr, flush=True)



def _settings(quick: bool) -> dict:
    if quick:
        return dict(T_free=0.3, T_forced=0.5, T_scen={"straight": 0.3, "loop": 0.3}, T_energy=0.15,
                    gs_steps=(5e-5, 2.5e-5), j_steps=(2.5e-5, 1.25e-5), T_po=0.0048,
                    po_gs=(8e-5, 4e-5, 2e-5, 1e-5), po_j=(2e-5, 1e-5, 5e-6, 2.5e-6), Ns=(2, 4, 8, 16, 32, 64),
                    T_fmu_free=0.3,
                    cl_Ns=None)
    return dict(T_free=1.0, T_forced=2.0, T_scen={"straight": 2.0, "loop": 4.0}, T_energy=0.4,
                gs_steps=(5e-5, 2.5e-5, 1.25e-5), j_steps=(2.5e-5, 1.25e-5, 6.25e-6), T_po=0.03,
                po_gs=(8e-5, 4e-5, 2e-5, 1e-5, 5e-6), po_j=(2e-5, 1e-5, 5e-6, 2.5e-6, 1.25e-6),
                Ns=(2, 4, 8, 16, 32, 64, 128), T_fmu_free=1.0, cl_Ns=CLOSED_LOOP_SEGMENTS)


def run_section(checks: list, title: str, fn, *args):
    """``fn(*args)``; if it raises, a failed check ``"<title>: ran to completion"`` (with the error) is
    appended to ``checks`` and None returned, so that a model which diverges fails a check instead of
    ending the verification without a report."""
    try:
        return fn(*args)
    except KeyboardInterrupt:
        raise
    except Exception as exc:
        checks.append(ck.Check(name=f"{title}: ran to completion", passed=False, value=float("nan"),
                               limit=float("nan"), unit="",
                               detail=f"{type(exc).__name__}: {exc}", relation="<=",
                               kind="consistency"))
        return None


def run_verification(out_dir="verification", quick: bool = False, progress: bool = True,
                     workers: int = 2) -> dict:
    """Run every check, write the report, return the summary (``{"passed", "checks", "studies"}``)."""
    from harness.scenarios import DEFAULT_STEP, make_scenario

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    S = _settings(quick)
    say = _Progress(progress, 12 if S["cl_Ns"] else 11)
    checks, figures, studies = [], {}, {}

    say("building the FMUs (2x4 system, 1x8 plant)")
    fmu_dir = out / "fmus"
    plant_fmu = build_plant(2, 4, "paper", fmu_dir)
    one_link = build_plant(1, 8, "paper", fmu_dir)
    ssps = {}
    for name in ("straight", "loop"):
        params = make_scenario(name).fmu_parameters()
        ssps[name] = build_system(2, 4, "paper", fmu_dir / name, reuse=False,
                                  plant_parameters=params["plant"], controller_parameters=params["controller"],
                                  stop_time=S["T_scen"][name])["ssp"]

    # ---- the long runs go to worker processes (spawned: no FMU state is inherited)
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
    futures = {}
    for name in ("straight", "loop"):
        futures[("scenario", name)] = pool.submit(jobs.run_cosim, str(ssps[name]), S["T_scen"][name],
                                                  DEFAULT_STEP, "gauss-seidel", None, 1e-3)
        futures[("reference", name)] = pool.submit(jobs.run_reference, name, S["T_scen"][name])
    for exchange, steps in (("gauss-seidel", S["gs_steps"]), ("jacobi", S["j_steps"])):
        for h in steps:
            futures[("energy", exchange, h)] = pool.submit(jobs.run_cosim, str(ssps["straight"]), S["T_energy"],
                                                           h, exchange, None, h)
    for exchange, steps in (("gauss-seidel", S["po_gs"]), ("jacobi", S["po_j"])):
        futures[("po", exchange)] = pool.submit(jobs.passivity_scan, str(ssps["straight"]), exchange,
                                                steps, S["T_po"])
    from harness.scenarios import SCHEMES
    for name in ("straight", "loop"):
        futures[("paper", name)] = pool.submit(jobs.run_scheme, name, PAPER_RUN[0], PAPER_RUN[1],
                                               make_scenario(name).stop_time, str(fmu_dir / f"paper_{name}"))
    for name in ("straight", "loop"):
        for scheme in SCHEMES:
            steps = SCHEME_STEPS if name == "straight" else (1e-3,)
            if name == "straight" and scheme.startswith("interface"):
                # and one step over the whole run, where every scheme must be inaccurate: the anchors
                # then keep the start's desired acceleration, which eq. 17 makes zero, so the arm
                # stays where the reference moves away
                steps = steps + INTERFACE_SCAN_STEPS + (S["T_scen"][name],)
            for h in steps:
                futures[("scheme", name, scheme, h)] = pool.submit(
                    jobs.run_scheme, name, scheme, h, S["T_scen"][name], str(fmu_dir / f"{name}_{scheme}_{h:g}"))

    if S["cl_Ns"]:
        for disc in ("second-order", "paper"):
            for N in S["cl_Ns"]:
                futures[("closed-loop", disc, N)] = pool.submit(
                    jobs.closed_loop_quantities, "straight", N, disc, S["T_scen"]["straight"], 1e-3, 1e-8,
                    str(out / "closed_loop" / f"{disc}_{N}"))

    def section(title, fn, *args):
        return run_section(checks, title, fn, *args)

    def study(key, title, fn, *args, figure=None, figure_name=None):
        """A section whose result is a study of the report (and may carry a figure)."""
        result = section(title, fn, *args)
        if result is not None:
            if figure is not None and figure in result:
                figures[figure_name] = result.pop(figure)
            studies[key] = result

    try:
        # ---- 1. plant FMU energy (in this process, while the workers run)
        say("plant FMU: free vibration, random inputs, chirp")
        plant_runs = section("plant FMU energy", energy.plant_energy, plant_fmu, S, checks)
        if plant_runs is not None:
            figures["plant_energy"] = energy.plant_energy_figure(plant_runs)

        # ---- 5. convergence (library) and the references
        say("convergence to the elastica, buckling, frequencies")
        conv = section("convergence to the elastica", convergence.convergence_to_references, S["Ns"], checks)
        if conv is not None:
            studies["convergence"] = conv["table"]
            figures.update(conv["figures"])

        # ---- 4c. linearized plant
        say("linearized plant: positive realness, modes; controller passivity")
        study("linear_plant", "linearized plant", passivity.linear_plant, checks,
              figure="figure", figure_name="positive_real")
        section("controller passivity", passivity.controller_passivity, checks, quick)
        section("controller FMU against the paper's law", references.controller_against_law, fmu_dir, checks)

        # ---- 6. through the plant FMU
        say("statics and free vibration through the plant FMU")
        study("plant_fmu_static_dynamic", "statics and free vibration through the plant FMU", references.through_plant_fmu,
              one_link, S, checks, figure="figure", figure_name="fmu_spectrum")

        # ---- 8. dissipation against closed forms, and an independent engine
        say("dissipation against closed forms; the same chain in MuJoCo")
        study("dissipation", "dissipation against closed forms", references.dissipation, fmu_dir, checks,
              figure="figure", figure_name="dissipation")
        study("independent_engine", "independent engine (MuJoCo)", references.independent_engine, fmu_dir, checks, quick,
              figure="figure", figure_name="independent_engine")

        # ---- 2. scenarios
        say("the paper's scenarios through the FMUs (Gauss-Seidel) and the monolithic reference")
        study("scenarios", "the paper's scenarios", coupling.scenarios, futures, S, checks, DEFAULT_STEP,
              figure="figure", figure_name="scenarios")

        # ---- 3. coupling energy against the step
        say("coupling energy against the communication step")
        study("coupling_energy", "coupling energy against the step", coupling.coupling_energy, futures, S, checks,
              figure="figure", figure_name="coupling_energy")

        # ---- 7. coupling schemes at large communication steps
        say("coupling schemes at 1e-4 to 1e-1 s against the monolithic reference")
        study("schemes", "coupling schemes at large steps", coupling.schemes, futures, S, checks)

        # ---- 9. the closed loop as the segments grow
        if S["cl_Ns"]:
            say("the closed loop as the segments grow (straight, N = "
                + ", ".join(str(N) for N in S["cl_Ns"]) + ")")
            study("closed_loop_convergence", "closed loop as the segments grow", convergence.closed_loop_convergence,
                  futures, S, checks, figure="figure", figure_name="closed_loop_convergence")

        # ---- 4b. passivity observer scans
        say("passivity observer: largest passive communication step")
        study("passivity_observer", "passivity observer scan", passivity.passivity_scan, futures, checks,
              figure="figure", figure_name="passivity_observer")
    finally:
        pool.shutdown(wait=True, cancel_futures=True)

    say("writing the report")
    for name, png in figures.items():
        (out / f"{name}.png").write_bytes(png)
    summary = {"passed": not any(c.failed for c in checks), "checks": [c.to_dict() for c in checks],
               "studies": _jsonable(studies)}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    (out / "report.html").write_text(_html(summary, figures, quick))
    if progress:
        n_fail = sum(c.failed for c in checks)
        n_na = sum(not c.applicable for c in checks)
        print(f"{len(checks) - n_fail - n_na}/{len(checks)} checks passed"
              + (f", {n_na} not applicable" if n_na else "") + f"; report: {out / 'report.html'}", file=sys.stderr)
    return summary
