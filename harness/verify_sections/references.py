"""The FMUs against references written without the model: the linearized plant's poles against
MuJoCo's chain, the controller FMU against the paper's law from its equations, statics and free
vibration of the plant FMU against the bar chain's own equations and the exact elastica (section
6 of ``flexarm verify``), dissipation against closed forms and the same chain in MuJoCo (section
8). Each limit is the integrator's or the reference's own error, given beside the check."""
from __future__ import annotations

import math

import numpy as np

from harness.build import build_plant
from harness.plotting import figure_png
from harness.verification import checks as ck
from harness.verification.plant_run import run_plant

#: The linearized plant's poles against MuJoCo's (relative): the plant's Jacobian is taken by central
#: differences with a relative step of 1e-6, whose round-off (~1e-16 / 1e-6 of the right-hand side)
#: and truncation (~1e-12) put its poles within ~1e-10 of the exact ones (measured 4e-11); 1e-7 is
#: well above that and far below what a wrong mass, stiffness or damping of any link does.
LINEAR_POLE_LIMIT = 1e-7

def linear_against_mujoco(theta0, checks):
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


def controller_against_law(fmu_dir, checks):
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


def through_plant_fmu(fmu, S, checks):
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
                                      "euler_bernoulli": float(eb)}, "figure": figure_png(fig)}


def dissipation(fmu_dir, checks):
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
            "presliding": {"relative_difference": pre["relative_difference"]}, "figure": figure_png(fig)}


def independent_engine(fmu_dir, checks, quick):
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
        out["figure"] = figure_png(fig)
    return out
