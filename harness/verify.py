"""``flexarm verify``: every verification check on the paper's defaults, and the report.

Sections (each check is a function in :mod:`harness.verification.checks` over a result, so
users can run it on their own runs):

1. plant FMU energy: conservation in free vibration, the ledger and the sign of the
   dissipation under random and chirp inputs;
2. the paper's two scenarios through the FMUs (Gauss-Seidel, default step):
   the plant ledger, the system ledger, the coupling's energy, agreement with
   the monolithic reference, whose own system ledger must close (all self-consistency), and
   max |phi_11| over the whole task against the paper's figures;
3. coupling energy against the communication step, Jacobi and Gauss-Seidel
   (first 0.4 s of the straight scenario, every step recorded), observed order;
4. passivity: the controller with a frozen reference, the co-simulated system
   (Hannaford-Ryu observer; largest passive step, both couplings), the
   linearized plant's collocated transfer matrix (python-control, positive real) and its
   poles against MuJoCo's linearized chain (per-link parameters that differ); the controller
   FMU against the paper's law written from its equations
   (:mod:`harness.verification.controller_reference`);
5. convergence to exact references as n_segments grows: elastica (5 loads),
   buckling, frequencies with and without a tip body, both discretizations;
   the stored references themselves;
6. statics and dynamics through the plant FMU itself: settling under a tip load onto the
   bar chain's own equilibrium and against the exact elastica, free vibration at the
   chain's first frequency and its spectrum;
7. the coupling schemes against the monolithic reference, their largest passive and
   accurate steps;
8. dissipation through the plant FMU against references written without the model
   (:mod:`harness.verification.dissipation`: Rayleigh damping of one bar and of each mode of a chain,
   the Stribeck curve, breakaway, presliding), and the same chain in another engine,
   MuJoCo (:mod:`harness.verification.mujoco_chain`).

The long co-simulations run in two worker processes. Writes ``DIR/summary.json``
(contract format with ``relation`` and ``kind`` on every check, plus ``"studies"``), ``DIR/report.html`` (self-contained) and
the figures as PNG files.
"""
from __future__ import annotations

import json
import math
import multiprocessing
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from harness.verification import checks as ck
from harness import verify_jobs as jobs
from harness.build import build_plant, build_system
from harness.verification.plant_run import chirp_inputs, piecewise_random_inputs, run_plant
from harness.report import (CLOSED_LOOP_QUANTITIES, _dynamics_figure, _elastica_figure, _html, _jsonable,
                            _plant_energy_figure, _png, counts_axis)

PAPER_PHI11 = {"straight": 1.2, "loop": 0.8}  # deg, the paper's Section 4 ("at most", Figs. 3 and 7)
#: The limit on max |phi_11| against the paper's (relative). The paper prints one figure per scenario
#: and leaves open which inverse-kinematics branch gives the desired elbow point: with the default
#: branch the model is at -20 % (straight) and +9 % (loop) of the paper's values, with the other at
#: +30 % and +23 % (docs/model.md), everything else being the paper's data. Without the branch the
#: paper's value cannot be held tighter than half the straight case's spread between the branches,
#: +-25 %; the loop's +9 % would allow less, but the same unknown is in it, so the same limit. What
#: the check guards against is a model off by a factor (a wrong unit, gain or time scale of the task),
#: which moves max |phi_11| by far more; the controller itself is held to 1e-7 by its own check.
PAPER_PHI11_LIMIT = 0.25
#: Communication steps (s) of the scheme table (straight scenario; the loop at 1e-3 s), and
#: the larger ones at which the interface schemes are also run to find their largest passive step.
SCHEME_STEPS = (1e-4, 1e-3, 1e-2)
INTERFACE_SCAN_STEPS = (2e-2, 5e-2, 1e-1)
KC = 4e5  # N/m, the paper's virtual stiffness: energies of the virtual springs at the plant's state
#: The linearized plant's poles against MuJoCo's (relative): the plant's Jacobian is taken by central
#: differences with a relative step of 1e-6, whose round-off (~1e-16 / 1e-6 of the right-hand side)
#: and truncation (~1e-12) put its poles within ~1e-10 of the exact ones (measured 4e-11); 1e-7 is
#: well above that and far below what a wrong mass, stiffness or damping of any link does.
LINEAR_POLE_LIMIT = 1e-7
#: What the checks expect, from the measured values (a regression of the kind each guards moves it):
#: the largest passive step of each plain exchange, pose held (s), and the largest step at which
#: each interface scheme is passive and accurate (s), each within a factor 2; the largest tip
#: distance to the monolithic reference (m), a small multiple of the measured one (quick runs are
#: 0.3 s long, full runs the whole scenario).
EXPECTED_PASSIVE_STEP = {"gauss-seidel": 2e-5, "jacobi": 5e-6}
EXPECTED_ACCURATE_STEP = {"interface-gauss-seidel": 5e-2, "interface-jacobi": 2e-2}
TIP_LIMIT = {True: {"straight": 3e-7, "loop": 2e-9}, False: {"straight": 1.5e-5, "loop": 2.5e-8}}
#: The paper's scenarios over their whole task for the check against the paper's figures, also in quick
#: runs: the interface scheme (Gauss-Seidel) at 1e-3 s, whose max |phi_11| is within 1e-6 of the
#: monolithic reference (section 7) and which runs a 2 s task in about a second.
PAPER_RUN = ("interface-gauss-seidel", 1e-3)


class _Progress:
    def __init__(self, enabled: bool, total: int):
        self.enabled, self.total, self.k, self.t0 = enabled, total, 0, time.perf_counter()

    def __call__(self, what: str):
        self.k += 1
        if self.enabled:
            print(f"[{self.k}/{self.total}] {what} ... ({time.perf_counter() - self.t0:.0f} s)",
                  file=sys.stderr, flush=True)


#: The closed loop as the segments grow (the straight scenario, interface scheme at 1e-3 s).
CLOSED_LOOP_SEGMENTS = (4, 8, 16, 32, 64)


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
    for coupling, steps in (("gauss-seidel", S["gs_steps"]), ("jacobi", S["j_steps"])):
        for h in steps:
            futures[("energy", coupling, h)] = pool.submit(jobs.run_cosim, str(ssps["straight"]), S["T_energy"],
                                                           h, coupling, None, h)
    for coupling, steps in (("gauss-seidel", S["po_gs"]), ("jacobi", S["po_j"])):
        futures[("po", coupling)] = pool.submit(jobs.passivity_scan, str(ssps["straight"]), coupling,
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
        plant_runs = section("plant FMU energy", _plant_energy, plant_fmu, S, checks)
        if plant_runs is not None:
            figures["plant_energy"] = _plant_energy_figure(plant_runs)

        # ---- 5. convergence (library) and the references
        say("convergence to the elastica, buckling, frequencies")
        conv = section("convergence to the elastica", _convergence, S["Ns"], checks)
        if conv is not None:
            studies["convergence"] = conv["table"]
            figures.update(conv["figures"])

        # ---- 4c. linearized plant
        say("linearized plant: positive realness, modes; controller passivity")
        study("linear_plant", "linearized plant", _linear_plant, checks,
              figure="figure", figure_name="positive_real")
        section("controller passivity", _controller_passivity, checks, quick)
        section("controller FMU against the paper's law", _controller_reference, fmu_dir, checks)

        # ---- 6. through the plant FMU
        say("statics and free vibration through the plant FMU")
        study("plant_fmu_static_dynamic", "statics and free vibration through the plant FMU", _through_fmu,
              one_link, S, checks, figure="figure", figure_name="fmu_spectrum")

        # ---- 8. dissipation against closed forms, and an independent engine
        say("dissipation against closed forms; the same chain in MuJoCo")
        study("dissipation", "dissipation against closed forms", _dissipation, fmu_dir, checks,
              figure="figure", figure_name="dissipation")
        study("independent_engine", "independent engine (MuJoCo)", _independent_engine, fmu_dir, checks, quick,
              figure="figure", figure_name="independent_engine")

        # ---- 2. scenarios
        say("the paper's scenarios through the FMUs (Gauss-Seidel) and the monolithic reference")
        study("scenarios", "the paper's scenarios", _scenarios, futures, S, checks, DEFAULT_STEP,
              figure="figure", figure_name="scenarios")

        # ---- 3. coupling energy against the step
        say("coupling energy against the communication step")
        study("coupling_energy", "coupling energy against the step", _coupling_energy, futures, S, checks,
              figure="figure", figure_name="coupling_energy")

        # ---- 7. coupling schemes at large communication steps
        say("coupling schemes at 1e-4 to 1e-1 s against the monolithic reference")
        study("schemes", "coupling schemes at large steps", _schemes, futures, S, checks)

        # ---- 9. the closed loop as the segments grow
        if S["cl_Ns"]:
            say("the closed loop as the segments grow (straight, N = "
                + ", ".join(str(N) for N in S["cl_Ns"]) + ")")
            study("closed_loop_convergence", "closed loop as the segments grow", _closed_loop_convergence,
                  futures, S, checks, figure="figure", figure_name="closed_loop_convergence")

        # ---- 4b. passivity observer scans
        say("passivity observer: largest passive communication step")
        study("passivity_observer", "passivity observer scan", _passivity_scan, futures, checks,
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


# ====================================================================== sections
def _plant_energy(fmu, S, checks):
    runs = {}
    start = {f"phi0[{i},{j}]": 0.04 * (-1) ** j for i in (1, 2) for j in range(1, 5)}
    start.update({"c[1]": 0.0, "c[2]": 0.0, "k_f[1]": 0.0, "k_f[2]": 0.0, "dtheta0[1]": 0.5,
                  "tolerance": 1e-10, "integrator": "DOP853"})
    runs["free"] = run_plant(fmu, start, S["T_free"], 1e-3)
    checks.append(ck.check_energy_conservation(runs["free"], 1e-7, name="plant FMU: energy conservation"))
    sv = {"phi0[1,1]": 0.02, "tolerance": 1e-9, "gravity": 9.81}
    runs["random"] = run_plant(fmu, sv, S["T_forced"], 1e-3, piecewise_random_inputs(2, 4, seed=11))
    checks.append(ck.check_energy_balance(runs["random"], 1e-6, name="plant FMU: energy balance (random inputs)"))
    checks.append(ck.check_dissipation_sign(runs["random"], name="plant FMU: dissipated energy never decreases "
                                                                 "(random inputs)"))
    runs["chirp"] = run_plant(fmu, {"tolerance": 1e-9}, S["T_forced"], 1e-3, chirp_inputs(2, duration=S["T_forced"]))
    checks.append(ck.check_energy_balance(runs["chirp"], 1e-6, name="plant FMU: energy balance (chirp)"))
    checks.append(ck.check_dissipation_sign(runs["chirp"], name="plant FMU: dissipated energy never decreases (chirp)"))
    return runs


def _convergence(Ns, checks):
    from harness.verification.convergence import buckling_study, elastica_study, frequency_study
    from harness.verification.elastica import PUBLISHED, reference_tables

    table, figs = {}, {}
    studies = {}
    for disc, min_order in (("paper", 0.9), ("second-order", 1.9)):
        el = elastica_study(disc, Ns)
        bk = buckling_study(disc, Ns)
        fr = frequency_study(disc, tuple(N for N in Ns if N >= 4))
        ft = frequency_study(disc, tuple(N for N in Ns if N >= 4), tip_mass=0.1, tip_inertia=0.005)
        studies[disc] = (el, bk, fr, ft)
        for q in ("deflection", "rotation", "shortening"):
            orders = [float(ck.observed_orders(el["n_segments"], e)[-1]) for e in el[q]]
            worst = int(np.argmin(orders))
            checks.append(ck.Check(f"{disc}: elastica tip {q}, order (P L^2/EI = 0.5..10)",
                                   bool(min(orders) >= min_order), min(orders), min_order, "order (error ~ N^-p)",
                                   "finest-pair orders " + ", ".join(f"{o:.3f}" for o in orders)
                                   + f" for P L^2/EI = {', '.join(f'{a:g}' for a in el['alphas'])}; "
                                   f"worst at {el['alphas'][worst]:g}; error at N = {Ns[-1]}: "
                                   f"{el[q][worst, -1]:.3g}", ">=", "independent"))
            table[f"{disc} elastica {q}"] = {"orders": orders, "errors_finest": el[q][:, -1].tolist()}
        checks.append(ck.check_order(bk["n_segments"], bk["error"], min_order,
                                     name=f"{disc}: buckling load against Euler's, order", last=1))
        table[f"{disc} buckling"] = {"load_N": bk["load"].tolist(), "euler_N": bk["exact"]}
        for label, st in (("bare link", fr), ("tip mass 0.1 kg + inertia 0.005 kg m^2", ft)):
            orders = [float(ck.observed_orders(st["n_segments"], e)[-1]) for e in st["error"]]
            checks.append(ck.Check(f"{disc}: first three frequencies, {label}, order",
                                   bool(min(orders) >= min_order), min(orders), min_order, "order (error ~ N^-p)",
                                   "finest-pair orders " + ", ".join(f"{o:.3f}" for o in orders)
                                   + "; exact " + ", ".join(f"{w:.4g}" for w in st["exact"]) + " rad/s", ">=",
                                   "independent"))
            table[f"{disc} frequencies {label}"] = {"orders": orders, "exact_rad_s": st["exact"].tolist()}
    # The stored references against a fresh computation, the BVP and print.
    stored = json.loads((Path(__file__).parents[1] / "reference_data" / "elastica_references.json").read_text())
    fresh = reference_tables()
    diff = max(abs(a[k] - b[k]) for a, b in zip(stored["cantilever_tip_load"]["rows"], fresh["cantilever_tip_load"]["rows"])
               for k in ("deflection", "shortening", "rotation"))
    bvp = max(r["bvp_max_difference"] for r in fresh["cantilever_tip_load"]["rows"])
    pub = max(abs(r[k] - r["published"][k]) for r in fresh["cantilever_tip_load"]["rows"] if "published" in r
              for k in ("deflection", "shortening"))
    worst = max(diff, bvp, pub - 5e-6 if pub > 5e-6 else 0.0)
    # no model is involved: this checks the stored reference data (and the two ways of computing
    # the elastica), so it cannot catch a model error; the model is checked against them above
    checks.append(ck.Check("reference data (no model): stored elastica = computed, elliptic = BVP, = Mattiasson "
                           "(5 digits)", bool(diff < 1e-12 and bvp < 1e-9 and pub <= 5e-6), worst, 1e-9,
                           "relative to L", f"stored vs computed {diff:.2g}; elliptic vs BVP {bvp:.2g}; vs published "
                           f"{pub:.2g} (P L^2/EI = {', '.join(f'{a:g}' for a in PUBLISHED)})", "<=", "data"))
    figs["convergence_elastica"] = _elastica_figure(studies)
    figs["convergence_dynamics"] = _dynamics_figure(studies)
    return {"table": table, "figures": figs}


def _linear_plant(checks):
    from fmu_src.parameters import ArmParameters
    from harness.verification.linear import collocated_system, frequency_response, modes

    p = ArmParameters(n_links=2, n_segments=4)
    theta0 = [0.4, -0.9]
    # from the plant's own (compiled) right-hand side: positive real only if what is integrated is passive
    sys_ = collocated_system(p, theta0=theta0, from_code=True)
    w = np.logspace(-1, 5, 4000)
    G = frequency_response(sys_, w)
    # positive realness and stable poles hold for any collocated model with M > 0, K >= 0, C >= 0:
    # they check the structure of what is integrated, not its values (consistency)
    checks.append(ck.check_positive_real(w, G, name="linearized plant (the FMU's right-hand side): collocated "
                                                    "transfer matrix positive real (structure)"))
    poles = sys_.poles()
    checks.append(ck.Check("linearized plant: no unstable pole (structure)", bool(np.max(poles.real) <= 1e-9),
                           float(np.max(poles.real)), 1e-9, "1/s",
                           f"{len(poles)} poles; zero poles are the friction states' lossless direction", "<=",
                           "consistency"))
    _linear_against_mujoco(theta0, checks)
    with np.errstate(invalid="ignore", divide="ignore"):
        md = modes(sys_, 8)
    H = G + np.conj(np.transpose(G, (0, 2, 1)))
    lam = np.linalg.eigvalsh(H)[:, 0]
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
    axes[0].loglog(w, np.abs(G[:, 0, 0]), label="|G_11| (tau_1 -> dtheta_1)")
    axes[0].loglog(w, np.abs(G[:, 2, 2]), label="|G| (M_11 -> dphi_11)")
    axes[0].set(xlabel="omega [rad/s]", title="collocated frequency response", ylabel="rad/(N m s)")
    axes[0].legend(fontsize=8)
    axes[1].semilogx(w, lam / np.max(np.abs(G)))
    axes[1].axhline(0, color="k", lw=0.6)
    axes[1].set(xlabel="omega [rad/s]", title="smallest eigenvalue of G + G^H (scaled)")
    fig.tight_layout()
    return {"configuration_theta": theta0, "modes_Hz_damping": [[f, z] for f, z in md], "figure": _png(fig)}


def _linear_against_mujoco(theta0, checks):
    """The poles of the plant's own right-hand side, linearized, against those of MuJoCo's chain
    (mass matrix from MuJoCo, springs and dampers on its hinges), per-link parameters that differ."""
    name = ("linearized plant (the FMU's right-hand side, 2x4, per-link c, EI, m_link, m_hub, J_hub) against "
            "MuJoCo's linearized chain: every pole")
    try:
        from harness.verification import mujoco_chain as mc
        import mujoco  # noqa: F401
    except ImportError:
        checks.append(ck.Check(name, False, float("nan"), LINEAR_POLE_LIMIT, "relative to |pole|",
                               "the mujoco package is not installed: pip install 'flexarm[test]'", "<=", "independent"))
        return
    from fmu_src.parameters import ArmParameters
    from harness.verification.linear import linearize_code

    p = ArmParameters(n_links=2, n_segments=4, k_f=0.0, **{k: list(v) for k, v in mc.PER_LINK.items()})
    A = linearize_code(p, theta0=theta0)[0]
    ours, theirs = np.linalg.eigvals(A), mc.linear_poles(2, 4, theta0, **mc.PER_LINK)
    # the oscillatory poles (2 per spring); the rest are zero (free joints, and the friction states)
    osc = [np.sort_complex(x[np.abs(x.imag) > 1e-6 * np.max(np.abs(x))]) for x in (ours, theirs)]
    if osc[0].size != osc[1].size:
        checks.append(ck.Check(name, False, float("inf"), LINEAR_POLE_LIMIT, "relative to |pole|",
                               f"{osc[0].size} oscillatory poles against MuJoCo's {osc[1].size}", "<=", "independent"))
        return
    err = float(np.max(np.abs(osc[0] - osc[1]) / np.abs(osc[1])))
    checks.append(ck.Check(name, bool(err <= LINEAR_POLE_LIMIT), err, LINEAR_POLE_LIMIT, "relative to |pole|",
                           f"{osc[1].size} oscillatory poles, |lambda| {np.min(np.abs(osc[1])):.5g} to "
                           f"{np.max(np.abs(osc[1])):.5g} 1/s, at theta = {tuple(theta0)}; per link "
                           + ", ".join(f"{k} = {v}" for k, v in mc.PER_LINK.items())
                           + " (limit: central differences of the right-hand side, relative step 1e-6)",
                           "<=", "independent"))


def _controller_reference(fmu_dir, checks):
    """The controller FMU against the paper's law written from its equations
    (:mod:`harness.verification.controller_reference`), both discretizations, the two gain settings."""
    from harness.build import build_controller
    from harness.verification import controller_reference as cr

    rows = []
    for disc in ("paper", "second-order"):
        fmu = build_controller(2, 4, disc, fmu_dir)
        for Kc, Cc in cr.GAINS:
            r = cr.fmu_against_law(fmu, disc, Kc=Kc, Cc=Cc)
            rows.append((disc, Kc, Cc, r))
    for key, limit, unit, what in (("desired_error_m", cr.DESIRED_LIMIT, "m", "desired points (eqs. 17-18, rigid IK)"),
                                   ("potential_error", cr.POTENTIAL_LIMIT, "relative to U", "virtual potential U (eq. 13)"),
                                   ("action_error", cr.FORCE_LIMIT, "relative to the largest action",
                                    "joint torques and lumped moments (eqs. 14-15)")):
        worst = max(r[key] for *_, r in rows)
        checks.append(ck.Check(f"controller FMU against the paper's law written from its equations: {what}",
                               bool(worst <= limit), worst, limit, unit,
                               "; ".join(f"{d}, Kc = {K}, Cc = {C}: {r[key]:.2e}" for d, K, C, r in rows)
                               + f" (straight task, T_task = 2 s, {len(rows[0][3]['times_s'])} steps to "
                               f"t = {rows[0][3]['times_s'][-1]:.2g} s)", "<=", "independent"))


def _controller_passivity(checks, quick):
    from fmu_src.closed_loop import ClosedLoopSimulator
    from fmu_src.controller import EnergyController
    from fmu_src.parameters import ArmParameters
    from fmu_src.plant import PlantSimulator
    from fmu_src.trajectory import Trajectory
    from harness.scenarios import _record
    from fmu_src.slaves.energy_controller import CONTROLLER_OUTPUTS
    from fmu_src.slaves.flexible_arm import PLANT_OUTPUTS

    p = ArmParameters(n_links=2, n_segments=4)
    for Cc in (0.0, 1e3):
        plant = PlantSimulator(p, rtol=1e-10, atol=1e-12)
        plant.reset(theta0=[0.3, -0.5], phi0=np.full((2, 4), 2e-3))
        ctrl = EnergyController(plant.model, 4e5, Cc, Trajectory(0, p.L, theta_hold=[0.3, -0.5]))
        t = np.linspace(0, 0.05 if quick else 0.2, 201)
        # the law as the controller FMU evaluates it (compiled), from the measured angles
        P, C = ClosedLoopSimulator(plant, ctrl, rtol=1e-10, atol=1e-12, measured=True).simulate(t)
        cols = {"time": t, **_record("plant", PLANT_OUTPUTS, P, 2, 4), **_record("controller", CONTROLLER_OUTPUTS, C, 2, 4)}
        r = np.rec.fromarrays(list(cols.values()), names=list(cols)).view(np.ndarray)
        checks.append(ck.check_controller_passivity(
            r, name=f"controller (compiled law): passive with a frozen reference, Kc = 4e5 N/m, Cc = {Cc:g} N s/m"))


def _through_fmu(fmu, S, checks):
    """One link, 8 bars, hub held (J_hub = 1e9 kg m^2, no friction), against references written
    without the model library: the bar chain's own statics and modes
    (:func:`harness.verification.elastica.hencky_chain_tip_load`,
    :func:`harness.verification.dissipation.chain_matrices`) and the exact elastica."""
    from harness.verification import dissipation as ds
    from harness.verification.elastica import beam_frequencies, elastica_tip, hencky_chain_tip_load

    EI, L, N, m_link = 6.6667, 0.5, 8, 0.3924
    held = {"J_hub[1]": 1e9, "k_f[1]": 0.0, "m_payload": 0.0, "J_payload": 0.0}
    # Static: a dead tip load P L^2/EI = 1, settled by Rayleigh damping c = 0.5 N m s. From rest, the
    # remainder of the transient after T_settle is at most exp(-min(zeta omega_n) T_settle) of the
    # deflection (the chain's slowest-decaying mode, linearized); twice that plus the integrator's
    # tolerance (1e-9 relative, 1e-6 allowed for the sum over the run) is the limit.
    P, c_settle, T_settle = 1.0 * EI / L ** 2, 0.5, 4.0
    r = run_plant(fmu, {**held, "c[1]": c_settle, "tolerance": 1e-9}, T_settle, 1e-2, lambda t: {"F_tip_y": -P})
    chain = hencky_chain_tip_load(N, L, EI, P)
    fmu_defl = -float(r["y_tip[1]"][-1])
    rel = abs(fmu_defl - chain["deflection"]) / chain["deflection"]
    decay = min(m["zeta"] * m["omega_n"] for m in ds.chain_modes(*ds.chain_matrices(N, L, EI, m_link, c_settle)[:3]))
    settle_limit = 2.0 * math.exp(-decay * T_settle) + 1e-6
    exact = elastica_tip(1.0)["deflection"] * L
    checks.append(ck.Check("plant FMU (1x8): settles under a tip load onto the bar chain's own equilibrium "
                           "(its N statics equations, solved without the model)", bool(rel <= settle_limit), rel,
                           settle_limit, "relative to the deflection",
                           f"FMU {fmu_defl:.6g} m, bar chain {chain['deflection']:.6g} m after {T_settle:g} s "
                           f"(P L^2/EI = 1; slowest decay {decay:.3g} 1/s: limit 2 exp(-{decay:.3g} x {T_settle:g}) + "
                           "1e-6)", "<=", "independent"))
    # The discretization's known error: the paper's chain is (1 + 1/N)(1 + 1/(2N)) times as soft as the
    # beam in the linear limit (0.195 at N = 8); geometric stiffening at P L^2/EI = 1 only lowers it.
    err = fmu_defl / exact - 1.0
    known = chain["linear_factor"] - 1.0
    checks.append(ck.Check("plant FMU (1x8): tip deflection against the exact elastica, error between 0 and the "
                           "bar chain's linear-theory error (1 + 1/N)(1 + 1/2N) - 1", bool(0.0 < err <= known), err,
                           known, "relative to the elastica", f"FMU {fmu_defl:.6g} m, exact elastica {exact:.6g} m "
                           f"(P L^2/EI = 1, N = {N}): {err:+.4f}, linear theory {known:+.4f}", "<=", "independent"))
    # Dynamic: free vibration from the bar chain's first mode shape (small), no damping; the chain's
    # modes from its lumped masses and springs (dissipation.chain_matrices, without the model).
    from scipy.linalg import eigh
    from scipy.optimize import curve_fit

    Mq, Kq, _, Dq = ds.chain_matrices(N, L, EI, m_link, 0.0)
    w2, vecs = eigh(Kq, Mq)
    lib_w = np.sqrt(w2[:3])
    phi_mode = Dq @ vecs[:, 0]
    phi_mode *= 1e-3 / np.max(np.abs(phi_mode))
    start = {**held, "c[1]": 0.0, "tolerance": 1e-10, "integrator": "DOP853"}
    start.update({f"phi0[1,{j + 1}]": float(phi_mode[j]) for j in range(N)})
    T = S["T_fmu_free"]
    r = run_plant(fmu, start, T, 1e-3)
    y = r["y_tip[1]"] - np.mean(r["y_tip[1]"])
    t = r["time"]
    spec = np.abs(np.fft.rfft(y * np.hanning(y.size), n=16 * y.size))
    freqs = np.fft.rfftfreq(16 * y.size, d=t[1] - t[0]) * 2 * np.pi
    w_peak = freqs[int(np.argmax(spec[1:])) + 1]
    # Refine the peak by a least-squares sinusoid (the response is one mode).
    (w_fit, *_), _ = curve_fit(lambda t, w, a, b, c: a * np.cos(w * t) + b * np.sin(w * t) + c, t, y,
                               p0=[w_peak, y[0], 0.0, 0.0])
    rel_w = abs(w_fit / lib_w[0] - 1)
    eb = beam_frequencies(EI, L, m_link)[0]
    # The limit: the spring's sin(phi) against the linear modes at 1e-3 rad shifts the frequency by
    # ~ phi^2 / 16 ~ 1e-7, and a fit of a clean sinusoid over T >= 0.3 s (> 1.7 periods) resolves
    # its frequency far better than 1e-6; 1e-5 is above both.
    checks.append(ck.Check("plant FMU (1x8): free vibration at the bar chain's first frequency (its lumped "
                           "masses and springs, without the model)", bool(rel_w <= 1e-5), rel_w, 1e-5,
                           "relative to the frequency",
                           f"fitted {w_fit:.8g} rad/s (spectrum peak {w_peak:.4g}) over {T:g} s; bar chain "
                           f"{lib_w[0]:.8g} rad/s; Euler-Bernoulli {eb:.5g} rad/s", "<=", "independent"))
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.semilogy(freqs, spec / spec.max())
    for wk in lib_w:
        ax.axvline(wk, color="k", ls=":", lw=0.8)
    ax.set(xlim=(0, 1.2 * lib_w[-1]), xlabel="omega [rad/s]", ylabel="|Y| (normalized)",
           title="plant FMU 1x8: tip spectrum (dotted: bar-chain modes)")
    fig.tight_layout()
    return {"static_deflection_m": {"fmu": fmu_defl, "bar_chain": chain["deflection"], "elastica": exact},
            "first_frequency_rad_s": {"fmu_fit": float(w_fit), "fmu_peak": float(w_peak), "bar_chain": float(lib_w[0]),
                                      "euler_bernoulli": float(eb)}, "figure": _png(fig)}


def _dissipation(fmu_dir, checks):
    from harness.verification import dissipation as ds

    one = build_plant(1, 1, "paper", fmu_dir)
    bar = ds.fmu_one_bar_decay(one)
    worst = max(abs(bar["omega_d_error"]), abs(bar["zeta_error"]))
    cf, fit = bar["closed_form"], bar["fit"]
    checks.append(ck.Check("plant FMU (1x1): Rayleigh damping, a bar's free decay against the damped oscillator "
                           "(frequency and damping ratio)", bool(worst <= 1e-6), worst, 1e-6, "relative",
                           f"closed form omega_d {cf['omega_d']:.8g} rad/s, zeta {cf['zeta']:.8g}, log decrement "
                           f"{cf['log_decrement']:.8g}; FMU {fit['omega_d']:.8g} rad/s, {fit['zeta']:.8g}, "
                           f"{bar['log_decrement_fmu']:.8g}", "<=", "independent"))
    modes = {}
    for disc in ("paper", "second-order"):
        fmu = build_plant(1, 4, disc, fmu_dir)
        modes[disc] = ds.fmu_chain_mode_decay(fmu, 4, disc, modes=(0, 1, 2, 3))
        worst = max(max(abs(m["omega_d_error"]), abs(m["zeta_error"])) for m in modes[disc])
        checks.append(ck.Check(f"plant FMU (1x4, {disc}): Rayleigh damping, each mode's frequency and damping ratio "
                               "against the linearized chain", bool(worst <= 1e-6), worst, 1e-6, "relative",
                               "; ".join(f"mode {m['mode']}: {m['closed_form']['omega_d']:.5g} rad/s, zeta "
                                         f"{m['closed_form']['zeta']:.4g} (errors {m['omega_d_error']:+.1e}, "
                                         f"{m['zeta_error']:+.1e})" for m in modes[disc]), "<=", "independent"))
    steady = ds.fmu_steady_friction(one)
    worst = max(abs(r["relative_error"]) for r in steady)
    checks.append(ck.Check("plant FMU (1x1): friction at constant speed, the Stribeck curve of eq. 12 "
                           "(v/v_s = +-0.1, 0.5, 1, 2, 5)", bool(worst <= 1e-6), worst, 1e-6, "relative",
                           ", ".join(f"{r['v_over_vs']:+g}: {r['tau_f']:.6f} N m" for r in steady), "<=",
                           "independent"))
    ramp = ds.fmu_friction_against_scalar_ode(one, "ramp")
    pre = ds.fmu_friction_against_scalar_ode(one, "presliding")
    for label, r in (("a torque ramp through breakaway", ramp), ("the presliding loop of a small sine torque", pre)):
        worst = max(r["relative_difference"].values())
        checks.append(ck.Check(f"plant FMU (1x1): the rotor under {label} against the scalar ODE of eq. 12",
                               bool(worst <= 1e-6), worst, 1e-6, "relative to the signal's range",
                               "largest differences relative to each signal's range: "
                               + ", ".join(f"{k} {v:.2e}" for k, v in r["relative_difference"].items()), "<=",
                               "independent"))
    checks.append(ck.Check("plant FMU (1x1): breakaway at tau_S (peak friction torque of the ramp)",
                           bool(-1e-2 <= ramp["peak_error"] <= 0), ramp["peak_error"], -1e-2, "relative to tau_S",
                           f"peak {ramp['peak_friction']:.6f} N m at an applied {ramp['breakaway_torque']:.5f} N m; "
                           "tau_S = 0.2 N m (ramp 0.1 N m/s)", ">=", "independent"))
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for disc, marker in (("paper", "o"), ("second-order", "s")):
        w = [m["closed_form"]["omega_d"] for m in modes[disc]]
        axes[0].plot(w, [m["closed_form"]["zeta"] for m in modes[disc]], "-", color="0.6")
        axes[0].plot(w, [m["fit"]["zeta"] for m in modes[disc]], marker, mfc="none", label=f"FMU, {disc}")
    axes[0].set(xscale="log", yscale="log", xlabel="omega_d [rad/s]", ylabel="damping ratio",
                title="Rayleigh damping: modes of a 1x4 link (line: closed form)")
    axes[0].legend(fontsize=8)
    v = np.linspace(-0.6, 0.6, 400)
    axes[1].plot(v, ds.stribeck_limit(v, 0.2, 0.1, 0.1), color="0.6", label="closed form")
    axes[1].plot([r["v_over_vs"] * 0.1 for r in steady], [r["tau_f"] for r in steady], "o", mfc="none", label="FMU")
    axes[1].set(xlabel="joint speed [rad/s]", ylabel="friction torque [N m]", title="steady friction (Stribeck)")
    axes[1].legend(fontsize=8)
    theta, _, tf = pre["ode"]
    axes[2].plot(theta, tf, color="0.6", lw=3, label="scalar ODE")
    axes[2].plot(pre["fmu"]["theta[1]"], pre["fmu"]["tau_f[1]"], "--", label="FMU")
    axes[2].set(xlabel="theta [rad]", ylabel="friction torque [N m]", title="presliding loop")
    axes[2].legend(fontsize=8)
    fig.tight_layout()
    return {"one_bar": {"closed_form": cf, "fit": fit}, "modes": modes, "steady_friction": steady,
            "ramp": {k: ramp[k] for k in ("relative_difference", "peak_friction", "breakaway_torque", "peak_error")},
            "presliding": {"relative_difference": pre["relative_difference"]}, "figure": _png(fig)}


def _independent_engine(fmu_dir, checks, quick):
    name = ("independent engine: MuJoCo's multibody model of the same chain against the plant FMU "
            "(linear springs, no friction), largest difference relative to the amplitude")
    try:
        from harness.verification import mujoco_chain as mc
        import mujoco  # noqa: F401
    except ImportError:
        checks.append(ck.Check(name, False, float("nan"), 1e-4, "relative to the amplitude",
                               "the mujoco package is not installed: pip install 'flexarm[test]'", "<=", "independent"))
        return {}
    # "per-link": the damped free vibration and the inputs with c, EI, m_link, m_hub, J_hub different
    # on each link (mc.PER_LINK), so that a parameter of one link read for the other shows
    cases = [(2, 4, "paper", 0.005, "inputs"), (1, 4, "second-order", 0.0, "damped"), (2, 4, "paper", 0.005, "gravity"),
             (2, 4, "paper", 0.005, "per-link")]
    if not quick:
        cases = [(n, N, d, J, c) for (n, N, d, J) in ((1, 4, "paper", 0.005), (2, 4, "paper", 0.005),
                                                     (2, 8, "paper", 0.005), (1, 4, "second-order", 0.0))
                 for c in ("free", "damped", "inputs")] + [(2, 4, "paper", 0.005, "gravity"),
                                                           (2, 4, "paper", 0.005, "per-link")]
    rows, keep = [], None
    for n, N, disc, Jp, case in cases:
        fmu = build_plant(n, N, disc, fmu_dir)
        phi0 = 6e-4 * np.sin(np.arange(1, n * N + 1)).reshape(n, N) if case in ("free", "damped", "per-link") else None
        per_link = mc.PER_LINK if case == "per-link" else {}

        def u(t, n=n, N=N):
            return {"tau": 0.02 * np.sin(2 * np.pi * np.arange(1, n + 1) * t),
                    "M": 1e-3 * np.cos(5 * t + np.arange(n * N)).reshape(n, N),
                    "F_tip": np.array([0.005 * np.sin(7 * t), 0.01 * np.cos(3 * t)])}
        r = mc.compare_with_fmu(fmu, n, N, disc, stop_time=1.0, phi0=phi0, J_payload=Jp,
                                inputs=u if case in ("inputs", "per-link") else None,
                                theta0=[0.3, -0.4] if case == "gravity" else None,
                                gravity=0.5 if case == "gravity" else 0.0,
                                **{"c": 0.0 if case == "free" else 0.15, **per_link})
        worst = max(r[k] for k in ("theta_error", "phi_error", "dtheta_error", "dphi_error"))
        rows.append({"topology": f"{n}x{N} {disc}", "case": case, "largest_relative_difference": worst,
                     "phi_amplitude_rad": r["phi_amplitude"], "mujoco_warnings": r["warnings"]})
        if (n, N, disc, case) == (2, 4, "paper", "inputs"):
            keep = r
    worst = max(x["largest_relative_difference"] for x in rows)
    warned = [x for x in rows if x["mujoco_warnings"]]
    checks.append(ck.Check(name, bool(worst <= 1e-4 and not warned), worst, 1e-4, "relative to the amplitude",
                           "; ".join(f"{x['topology']} {x['case']}: {x['largest_relative_difference']:.1e}" for x in rows)
                           + (f"; MuJoCo warned: {warned}" if warned else "") + " (1 s, |phi| <= 1e-3 rad; gravity "
                           "0.5 m/s^2 from theta = (0.3, -0.4); per-link: " + ", ".join(f"{k} = {v}" for k, v in
                                                                                    mc.PER_LINK.items()) + ")",
                           "<=", "independent"))
    out = {"rows": rows}
    if keep is not None:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
        t = keep["fmu"]["time"]
        axes[0].plot(t, keep["mujoco"]["phi"][:, 0, 0], color="0.6", lw=3, label="MuJoCo")
        axes[0].plot(t, keep["fmu"]["phi[1,1]"], "--", label="plant FMU")
        axes[0].set(xlabel="t [s]", ylabel="phi_11 [rad]", title="2x4, torques, moments and a tip force")
        axes[0].legend(fontsize=8)
        axes[1].plot(t, keep["fmu"]["phi[1,1]"] - keep["mujoco"]["phi"][:, 0, 0])
        axes[1].set(xlabel="t [s]", ylabel="rad", title="difference (plant FMU - MuJoCo)")
        fig.tight_layout()
        out["figure"] = _png(fig)
    return out


def _scenarios(futures, S, checks, step):
    from harness.coupling_study import tip_difference

    out = {}
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
    for ax, name in zip(axes, ("straight", "loop")):
        run = futures[("scenario", name)].result()
        ref = futures[("reference", name)].result()["result"]
        r = run["result"]
        ok = run["status"] == "ok"
        checks.append(ck.Check(f"{name}: co-simulation through the FMUs completes (Gauss-Seidel, h = {step:g} s)",
                               ok, float(r["time"][-1]), S["T_scen"][name], "s", run["status"], ">=",
                               "consistency"))
        checks.append(ck.check_energy_balance(r, 1e-6, prefix="plant.", name=f"{name}: plant FMU ledger in the closed loop"))
        checks.append(ck.check_system_balance(ref, 1e-6, name=f"{name}: monolithic reference, its own system energy "
                                                             "balance (self-consistency)"))
        checks.append(ck.check_cosim_passivity(r, Kc=KC, name=f"{name}: passivity observer of the co-simulated system"))
        created = ck.coupling_energy(r, KC)
        thru = ck.interface_throughput(r)
        rel = float(abs(created[-1]) / thru) if thru > 0 else float("inf")
        checks.append(ck.Check(f"{name}: energy created by the coupling, relative to the interface throughput",
                               bool(rel <= 1e-2), rel, 1e-2, "relative to the interface throughput",
                               f"{created[-1]:.3g} J of {thru:.4g} J crossed (max |.| {np.max(np.abs(created)):.3g} J)",
                               "within", "consistency"))
        diff = tip_difference(r, ref)
        limit = TIP_LIMIT[S["T_scen"]["straight"] < 2.0][name]
        # the monolithic reference shares the law and the trajectory with the FMUs: this measures the
        # coupling's error only (consistency); the limit is a regression bound, about 3 times the
        # distance measured when the coupling was last changed, not a physical limit
        checks.append(ck.Check(f"{name}: co-simulation against the same-code monolithic reference, max tip distance "
                               "(coupling error; regression bound)",
                               bool(diff <= limit), diff, limit, "m", f"{r.size} points every 1e-3 s over "
                               f"{S['T_scen'][name]:g} s (limit: about 3 times the measured distance)", "<=",
                               "consistency"))
        phi = math.degrees(float(np.max(np.abs(r["plant.phi[1,1]"]))))
        phi_ref = math.degrees(float(np.max(np.abs(ref["plant.phi[1,1]"]))))
        out[name] = {"max_phi11_deg": phi, "reference_max_phi11_deg": phi_ref, "paper_max_phi11_deg": PAPER_PHI11[name],
                     "coupling_energy_J": float(created[-1]), "interface_throughput_J": thru, "tip_difference_m": diff,
                     "wall_s": run["wall_s"], "reference_wall_s": futures[("reference", name)].result()["wall_s"]}
        paper_run = futures[("paper", name)].result()
        pr = paper_run["result"]
        phi_full = math.degrees(float(np.max(np.abs(pr["plant.phi[1,1]"]))))
        dev = phi_full / PAPER_PHI11[name] - 1
        complete = paper_run["status"] == "ok"
        out[name]["paper_run_max_phi11_deg"] = phi_full
        checks.append(ck.Check(f"{name}: max |phi_11| over the whole task against the paper's ({PAPER_PHI11[name]} deg)",
                               bool(complete and abs(dev) <= PAPER_PHI11_LIMIT), dev, PAPER_PHI11_LIMIT,
                               "relative to the paper's value",
                               f"{phi_full:.4f} deg over {pr['time'][-1]:g} s ({PAPER_RUN[0]}, h = {PAPER_RUN[1]:g} s, "
                               f"{paper_run['status'][:80]}); the limit: the paper leaves the inverse-kinematics branch "
                               "open, the other branch is at +30 % (straight) / +23 % (loop)", "within", "independent"))
        ax.plot(r["time"], created, label="coupling energy W_in - W_ctrl")
        ax.plot(r["time"], ck.passivity_observer(r, KC), label="passivity observer")
        ax.set(title=f"{name}: system ledger (Gauss-Seidel, h = {step:g} s)", xlabel="t [s]", ylabel="J")
        ax.legend(fontsize=8)
    fig.tight_layout()
    out["figure"] = _png(fig)
    return out


def _coupling_energy(futures, S, checks):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    table = {}
    for coupling, steps, color in (("gauss-seidel", S["gs_steps"], "tab:blue"), ("jacobi", S["j_steps"], "tab:red")):
        totals, rows = [], []
        for h in steps:
            run = futures[("energy", coupling, h)].result()
            r = run["result"]
            e = ck.coupling_energy(r)  # the controller's own account: consistent for a moving reference
            per_step = np.diff(e)
            rows.append({"step": h, "status": run["status"], "total_J": float(e[-1]),
                         "max_per_step_J": float(np.max(np.abs(per_step))) if per_step.size else 0.0,
                         "mean_per_step_J": float(np.mean(per_step)) if per_step.size else 0.0,
                         "throughput_J": ck.interface_throughput(r)})
            totals.append(abs(e[-1]) if run["status"] == "ok" else np.nan)
            axes[0].plot(r["time"], e, color=color, alpha=0.4 + 0.6 * (h == steps[-1]),
                         label=f"{coupling}, h = {h:g} s")
        totals = np.array(totals)
        good = np.isfinite(totals) & (totals > 0)
        hs = np.array(steps)[good]
        orders = ck.observed_orders(1.0 / hs, totals[good]) if good.sum() >= 2 else np.array([np.nan])
        axes[1].loglog(hs, totals[good], "o-", color=color, label=coupling)
        value = float(np.min(orders)) if np.all(np.isfinite(orders)) else float("nan")
        checks.append(ck.Check(f"coupling energy ({coupling}) shrinks with the step, observed order",
                               bool(np.isfinite(value) and value >= 0.8), value, 0.8, "order (energy ~ h^p)",
                               "total " + ", ".join(f"{t:.3g} J" for t in totals) + " at h = "
                               + ", ".join(f"{h:g}" for h in steps) + f" s (first {S['T_energy']:g} s of straight)",
                               ">=", "consistency"))
        table[coupling] = {"runs": rows, "orders": orders.tolist()}
    axes[0].set(title="energy created by the coupling (straight scenario)", xlabel="t [s]", ylabel="J")
    axes[0].legend(fontsize=7)
    axes[1].set(title="|coupling energy| at the end against h", xlabel="h [s]", ylabel="J")
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    table["figure"] = _png(fig)
    return table


def _schemes(futures, S, checks):
    """Every scheme against the monolithic reference, its largest passive step,
    and the interface schemes against the accuracy criteria at 1e-3 s on both scenarios."""
    from harness.coupling_study import scheme_errors
    from harness.scenarios import SCHEMES

    rows = []
    for (kind, name, scheme, h), fut in sorted(((k, f) for k, f in futures.items() if k[0] == "scheme"),
                                               key=lambda kf: (kf[0][1], list(SCHEMES).index(kf[0][2]), kf[0][3])):
        run = fut.result()
        r = run["result"]
        ok = run["status"] == "ok"
        e = scheme_errors(r, futures[("reference", name)].result()["result"])
        phi_err, tip, rel, crossed, po = (e["phi11_error"], e["tip_distance_m"], e["coupling_energy_over_crossed"],
                                          e["crossed_J"], e["passivity"])
        rows.append({"scenario": name, "scheme": scheme, "step_s": h, "status": run["status"],
                     "passive": bool(ok and po.passed), "phi11_error": phi_err, "tip_distance_m": tip,
                     "coupling_energy_over_crossed": rel, "min_passivity_observer_J": e["min_observer_J"],
                     "min_observer_over_dissipated": po.value, "wall_s": run["wall_s"],
                     "stepping_wall_s": run["stepping_wall_s"], "simulated_s": float(r["time"][-1])})
        if scheme.startswith("interface") and h == 1e-3:
            good = ok and po.passed and abs(phi_err) <= 0.01 and tip <= 1e-4 and rel <= 1e-4
            checks.append(ck.Check(
                f"{name}: {scheme} at h = 1e-3 s: passive, |phi_11| within 1 %, tip within 0.1 mm, "
                f"coupling energy below 1e-4 of what crossed", bool(good), max(abs(phi_err) / 0.01, tip / 1e-4, rel / 1e-4),
                1.0, "largest ratio to its limit", f"{run['status']}; phi_11 error {phi_err:+.2e}, tip {tip:.2e} m, "
                f"coupling energy {rel:.2e} of {crossed:.4g} J, min observer {e['min_observer_J']:.3g} J, "
                f"wall {run['wall_s']:.1f} s", "<=", "consistency"))
    largest = {}
    for scheme, (kind, coupling) in SCHEMES.items():
        if kind == "torque":  # from the held-pose observer scan (section 4b): the plain exchange's limit
            scan = futures[("po", coupling)].result()
            passive = [r["step"] for r in scan if r["passive"]]
            largest[scheme] = {"largest_passive_step_s": max(passive) if passive else 0.0,
                               "from": "passivity observer, pose held (section 4b)"}
        else:
            # passive alone cannot fail here (the observer comes from the plant's own ledger): what is
            # checked is the largest step at which the scheme is both passive and within the
            # accuracy (max |phi_11| within 1 %, tip within 0.1 mm), and that the scan is monotone
            mine = sorted((r for r in rows if r["scheme"] == scheme and r["scenario"] == "straight"),
                          key=lambda r: r["step_s"])
            good = [r["passive"] and abs(r["phi11_error"]) <= 0.01 and r["tip_distance_m"] <= 1e-4 for r in mine]
            best = max((r["step_s"] for r, g in zip(mine, good) if g), default=0.0)
            monotone = all(g == (r["step_s"] <= best) for r, g in zip(mine, good))
            extends = not good[-1]  # the scan reaches a step where the scheme must fail
            expected = EXPECTED_ACCURATE_STEP[scheme]
            scan = "; ".join(f"{r['step_s']:g} s: {'passive' if r['passive'] else 'NOT passive'}, phi_11 "
                             f"{r['phi11_error']:+.1e}, tip {r['tip_distance_m']:.1e} m" for r in mine)
            largest[scheme] = {"largest_passive_step_s": max((r["step_s"] for r in mine if r["passive"]), default=0.0),
                               "largest_accurate_step_s": best, "from": "straight scenario: " + scan}
            # the window around the expected step is a regression bound (measured), the failure at one
            # step over the whole run is the physics (see the scan's steps above)
            checks.append(ck.Check(
                f"{scheme}: largest step passive and accurate (|phi_11| within 1 %, tip within 0.1 mm), "
                f"within a factor 2 of {expected:g} s (regression bound), scan monotone, inaccurate at one step over "
                "the whole run", bool(monotone and extends and expected / 2 <= best <= 2 * expected),
                best, expected, "s", scan, "within", "consistency"))
    return {"rows": rows, "largest_passive_step": largest}


def _closed_loop_convergence(futures, S, checks):
    """The straight scenario with N bars per link, both discretizations: each quantity's observed
    order and its distance from the limit extrapolated from the second-order chain (Richardson,
    N = 16, 32, 64); the paper's discretization is reported against that limit."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    Ns = S["cl_Ns"]
    runs = {(disc, N): futures[("closed-loop", disc, N)].result() for disc in ("second-order", "paper") for N in Ns}
    failed = [f"{d} N = {N}: {r['status']}" for (d, N), r in runs.items() if r["status"] != "ok"]
    checks.append(ck.Check("closed loop as the segments grow: every run completes (straight, interface-gauss-seidel, 1e-3 s)",
                           not failed, float(len(failed)), 0.0, "runs failed", "; ".join(failed) or
                           f"{len(runs)} runs; wall " + ", ".join(f"{runs[('second-order', N)]['wall_s']:.1f}"
                                                                  for N in Ns) + " s (second-order)", "<=",
                           "consistency"))
    table = {"n_segments": list(Ns), "quantities": {}}
    fig, axes = plt.subplots(1, len(CLOSED_LOOP_QUANTITIES), figsize=(4.2 * len(CLOSED_LOOP_QUANTITIES), 3.4))
    for ax, (key, (label, unit)) in zip(axes, CLOSED_LOOP_QUANTITIES.items()):
        entry = {}
        for disc in ("second-order", "paper"):
            values = [runs[(disc, N)][key] for N in Ns]
            r = ck.richardson(Ns, values)
            entry[disc] = {"values": values, "orders": r["orders"].tolist(), "limit": r["limit"]}
        limit = entry["second-order"]["limit"]
        order = float(entry["second-order"]["orders"][-1])
        paper = entry["paper"]["values"]
        # The check is on the second-order chain; the paper's discretization is reported against
        # its limit (its values need not be in their asymptotic range yet).
        checks.append(ck.Check(
            f"closed loop, second-order: {label}, observed order (N = {Ns[-3]}, {Ns[-2]}, {Ns[-1]})",
            bool(order >= 1.5), order, 1.5, "order (error ~ N^-p)",
            "orders " + ", ".join(f"{o:.2f}" for o in entry["second-order"]["orders"]) + "; values "
            + ", ".join(f"{v:.6g}" for v in entry["second-order"]["values"]) + f" {unit}; limit {limit:.6g} {unit}; "
            f"paper's discretization at N = {Ns[0]}: {paper[0] / limit - 1:+.2%} from the limit, at N = {Ns[-1]}: "
            f"{paper[-1] / limit - 1:+.2%}", ">=", "consistency"))
        for disc, style in (("second-order", "o-"), ("paper", "s--")):
            err = np.abs(np.asarray(entry[disc]["values"]) - limit) / abs(limit)
            ax.loglog(Ns, np.maximum(err, 1e-16), style, label=disc)
            entry[disc]["relative_error_to_limit"] = err.tolist()
        ax.set_xlabel("bars per link N")
        counts_axis(ax, Ns)
        ax.set_title(label, fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        table["quantities"][key] = entry
    axes[0].set_ylabel("|value - limit| / |limit|")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    table["figure"] = _png(fig)
    return table


def _passivity_scan(futures, checks):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    out = {}
    gs_largest = float("nan")
    for ax, coupling in zip(axes, ("gauss-seidel", "jacobi")):
        rows = futures[("po", coupling)].result()
        passive = [r["step"] for r in rows if r["passive"]]
        largest = max(passive) if passive else float("nan")
        not_passive = [r["step"] for r in rows if not r["passive"] and (not passive or r["step"] > largest)]
        detail = ("; ".join(f"h = {r['step']:g} s: min {r['min_observer_J']:.3g} J"
                            + ("" if r["status"] == "ok" else " (unstable)") for r in rows))
        found = (f"passive up to {largest:g} s, not at {min(not_passive):g} s; " if passive and not_passive
                 else "passive at every step scanned; " if passive
                 else f"not passive at any step down to {min(r['step'] for r in rows):g} s; ")
        # the largest passive step within a factor 2 of the measured one, passive below it and not
        # above it (a monotone scan); Jacobi's extra step of delay must not beat Gauss-Seidel
        expected = EXPECTED_PASSIVE_STEP[coupling]
        value = largest if passive else 0.0
        monotone = all(r["passive"] == (passive and r["step"] <= largest) for r in rows)
        # the scan reaches 4 times the expected step: the scheme must stop being passive inside it
        ok = bool(passive) and bool(not_passive) and monotone and expected / 2 <= value <= 2 * expected
        if coupling == "gauss-seidel":
            gs_largest = largest
        else:
            ok = ok and math.isfinite(gs_largest) and value <= gs_largest
        checks.append(ck.Check(f"co-simulation passivity observer ({coupling}): largest passive step within a "
                               f"factor 2 of {expected:g} s (regression bound), not passive above it within the scan, "
                               "scan monotone" + (", not above Gauss-Seidel's" if coupling == "jacobi" else ""),
                               ok, value, expected, "s", found + detail, "within", "consistency"))
        out[coupling] = {"largest_passive_step_s": largest,
                         "rows": [{k: v for k, v in r.items() if k != "observer"} for r in rows]}
        for r in rows:
            ax.plot(r["observer"][:, 0], r["observer"][:, 1], label=f"h = {r['step']:g} s")
        ax.axhline(0, color="k", lw=0.6)
        ax.set(title=f"passivity observer, {coupling} (pose held, Kc = 4e5 N/m)", xlabel="t [s]", ylabel="J")
        ax.legend(fontsize=7)
    fig.tight_layout()
    out["figure"] = _png(fig)
    return out
