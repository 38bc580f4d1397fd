"""The coupling: the paper's two scenarios through the FMUs (ledgers, the passivity observer, the
energy the coupling creates, the distance to the monolithic reference, max |phi_11| against the
paper; section 2 of ``flexarm verify``), the coupling energy against the communication step and
its observed order (section 3), and every coupling scheme against the monolithic reference with
its largest passive and accurate step (section 7)."""
from __future__ import annotations

import math

import numpy as np

from harness.plotting import figure_png
from harness.verification import checks as ck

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
#: What the checks expect, from the measured values (a regression of the kind each guards moves it):
#: the largest step at which each interface scheme is passive and accurate (s), within a factor 2;
#: the largest tip distance to the monolithic reference (m), a small multiple of the measured one
#: (quick runs are 0.3 s long, full runs the whole scenario).
EXPECTED_ACCURATE_STEP = {"interface-gauss-seidel": 5e-2, "interface-jacobi": 2e-2}
TIP_LIMIT = {True: {"straight": 3e-7, "loop": 2e-9}, False: {"straight": 1.5e-5, "loop": 2.5e-8}}
#: The paper's scenarios over their whole task for the check against the paper's figures, also in quick
#: runs: the interface scheme (Gauss-Seidel) at 1e-3 s, whose max |phi_11| is within 1e-6 of the
#: monolithic reference (section 7) and which runs a 2 s task in about a second.
PAPER_RUN = ("interface-gauss-seidel", 1e-3)

def scenarios(futures, S, checks, step):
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
    out["figure"] = figure_png(fig)
    return out


def coupling_energy(futures, S, checks):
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
    table["figure"] = figure_png(fig)
    return table


def schemes(futures, S, checks):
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
