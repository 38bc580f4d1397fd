"""Passivity: the linearized plant's collocated transfer matrix positive real and its poles stable
(section 4c of ``flexarm verify``), the controller's law passive with a frozen reference, and the
co-simulated system's passivity observer (Hannaford-Ryu) as the communication step grows, for
both plain exchanges (section 4b)."""
from __future__ import annotations

import math

import numpy as np

from harness.plotting import figure_png
from harness.verification import checks as ck
from harness.verify_sections.references import linear_against_mujoco

#: What the observer scan expects, from the measured values (a regression of the kind it guards
#: moves it): the largest passive step of each plain exchange, pose held (s), within a factor 2.
EXPECTED_PASSIVE_STEP = {"gauss-seidel": 2e-5, "jacobi": 5e-6}

def linear_plant(checks):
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
    linear_against_mujoco(theta0, checks)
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
    return {"configuration_theta": theta0, "modes_Hz_damping": [[f, z] for f, z in md], "figure": figure_png(fig)}


def controller_passivity(checks, quick):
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


def passivity_scan(futures, checks):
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
    out["figure"] = figure_png(fig)
    return out
