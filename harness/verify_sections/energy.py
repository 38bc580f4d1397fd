"""The plant FMU's energy: conservation in free vibration, the energy ledger closing and the
dissipated energy never decreasing under random and chirp inputs (section 1 of ``flexarm verify``).
The limits are the integrator's: a tolerance of 1e-10 (conservation) or 1e-9 (balance) relative,
summed over the run."""
from __future__ import annotations

from harness.plotting import figure_png
from harness.verification import checks as ck
from harness.verification.plant_run import chirp_inputs, piecewise_random_inputs, run_plant

def plant_energy(fmu, S, checks):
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


def plant_energy_figure(results):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.6))
    r = results["free"]
    E = ck.stored_energy(r)
    axes[0].plot(r["time"], (E - E[0]) / E[0])
    axes[0].set(title="free vibration: relative energy drift", xlabel="t (s)", ylabel="(E - E0)/E0 (relative)")
    for key in ("random", "chirp"):
        axes[1].plot(results[key]["time"], ck.ledger_residual(results[key]), label=key)
    axes[1].set(title="ledger residual E - E0 - (W_in - W_damp - W_fric)", xlabel="t (s)", ylabel="residual (J)")
    axes[1].legend()
    fig.tight_layout()
    return figure_png(fig)
