"""Independent references for the plant's dissipation, and their comparison through the plant FMU.

Written from the contract's model (``shared/docs/contract.md``) and textbook mechanics, not from
``fmu_src`` (nothing here imports it), so that an error in the model's damping or friction, even
one that keeps the energy books balanced, shows up as a difference:

* Rayleigh damping, one bar with its hub held: a damped linear oscillator at small amplitude,
  ``I phi'' + c phi' + b phi = 0`` with ``I = (m_link/2 + m_payload) L^2 + J_payload`` and
  ``b = EI/L``: natural frequency, damping ratio, damped frequency and logarithmic decrement
  (:func:`damped_oscillator`).
* Rayleigh damping, N bars, hub held: the linearized chain of point masses (:func:`chain_matrices`,
  mass matrix from the lumped masses, stiffness and damping from the springs), its complex modes
  (:func:`chain_modes`), each one's frequency and damping ratio.
* Joint friction (paper eq. 12): the Stribeck limit torque at a constant speed
  (:func:`stribeck_limit`), and a rotor under a given torque integrated as its own scalar ODE
  (:func:`rotor_with_friction`, scipy at tight tolerance).

:func:`fit_damped_sinusoid` fits ``A exp(-zeta omega_n t) cos(omega_d t + p)`` to a recorded
signal; the ``fmu_*`` functions run the plant FMU in each situation and return what the closed
form says next to what the FMU did.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp
from scipy.linalg import eig
from scipy.optimize import least_squares

#: The second-order discretization's tip-frame weight (contract reading of the paper, docs/model.md).
TIP_WEIGHT = math.sqrt(1.5) - 1.0
#: A hub this heavy (kg m^2) does not turn: the link's root is clamped to 1e-12 relative.
HELD = 1e12


# ------------------------------------------------------------------ closed forms
def damped_oscillator(I: float, b: float, c: float) -> dict:
    """``I x'' + c x' + b x = 0``: ``omega_n`` (rad/s), ``zeta``, ``omega_d`` (rad/s) and the
    logarithmic decrement ``delta = 2 pi zeta / sqrt(1 - zeta^2)`` (per period of ``omega_d``)."""
    wn = math.sqrt(b / I)
    zeta = c / (2.0 * math.sqrt(b * I))
    wd = wn * math.sqrt(1.0 - zeta * zeta)
    return {"omega_n": wn, "zeta": zeta, "omega_d": wd, "log_decrement": 2 * math.pi * zeta / math.sqrt(1 - zeta ** 2)}


def one_bar_inertia(L: float, m_link: float, m_payload: float, J_payload: float) -> float:
    """Inertia (kg m^2) about the held joint of one bar: half the link mass lumped at the tip with
    the payload (the other half sits on the joint), and the payload's own inertia."""
    return (0.5 * m_link + m_payload) * L * L + J_payload


def chain_matrices(N: int, L: float, EI: float, m_link: float, c: float, m_payload: float = 0.0,
                   J_payload: float = 0.0, discretization: str = "paper"):
    """``(M, K, C, D)`` of one link of N bars with its root clamped, linearized about straight,
    in the bars' absolute angles ``Phi_1..Phi_N`` (rad); ``D`` maps them to the spring angles
    (``phi_1 = Phi_1``, ``phi_j = Phi_j - Phi_j-1``).

    Point ``p`` (end of bar ``p``) moves across the link by ``eta (Phi_1 + ... + Phi_p)``; its mass
    is ``m_link/N`` inside and ``m_link/(2N)`` at the tip, with the payload's mass; the payload's
    inertia turns with the last bar (``paper``) or with the tip frame ``Phi_N + w (Phi_N - Phi_N-1)``
    (``second-order``, ``2 Phi_1`` for one bar). Every spring is ``EI/eta`` except the root's
    ``2 EI/eta`` in ``second-order``; every spring has the damping ``c``, the root's ``2 c`` in
    ``second-order``."""
    eta = L / N
    mass = np.full(N, m_link / N)
    mass[-1] = m_link / (2 * N) + m_payload
    tail = np.cumsum(mass[::-1])[::-1]  # mass at and beyond point p
    idx = np.arange(N)
    M = eta * eta * tail[np.maximum.outer(idx, idx)]
    a = np.zeros(N)
    if discretization == "paper":
        a[-1] = 1.0
    elif N == 1:
        a[0] = 2.0
    else:
        a[-1], a[-2] = 1.0 + TIP_WEIGHT, -TIP_WEIGHT
    M = M + J_payload * np.outer(a, a)
    D = np.eye(N) - np.eye(N, k=-1)
    b = np.full(N, EI / eta)
    if discretization == "second-order":
        b[0] *= 2.0
    cs = np.full(N, c)
    if discretization == "second-order":
        cs[0] *= 2.0
    K = D.T @ np.diag(b) @ D
    C = D.T @ np.diag(cs) @ D
    return M, K, C, D


def chain_modes(M, K, C) -> list:
    """The damped modes of ``M x'' + C x' + K x = 0`` with ``Im(lambda) > 0``, slowest first:
    ``[{"lambda", "omega_n", "zeta", "omega_d", "shape" (complex, (N,))}]``."""
    n = M.shape[0]
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
    lam, vec = eig(A)
    modes = []
    for k in np.argsort(np.abs(lam)):
        if lam[k].imag > 0:
            wn = abs(lam[k])
            modes.append({"lambda": lam[k], "omega_n": wn, "zeta": -lam[k].real / wn, "omega_d": lam[k].imag,
                          "shape": vec[:n, k]})
    return modes


def stribeck_limit(v, tau_S, tau_C, v_s):
    """The friction torque a joint sliding at the constant speed ``v`` (rad/s) settles at (N m):
    eq. 12 at rest in ``tau_f`` gives ``tau_f = tau_L(v) sign(v)``, ``tau_L = tau_C + (tau_S - tau_C) exp(-(v/v_s)^2)``."""
    v = np.asarray(v, float)
    return np.sign(v) * (tau_C + (tau_S - tau_C) * np.exp(-(v / v_s) ** 2))


def rotor_with_friction(J: float, t, torques, k_f, tau_S, tau_C, v_s, rtol=1e-12, atol=1e-15):
    """A rotor of inertia ``J`` (kg m^2) with the friction of eq. 12, from rest, under the torque
    ``torques[k]`` (N m) held over ``[t[k], t[k+1]]``: ``J w' = torque - tau_f``,
    ``tau_f' = k_f w (1 - tau_f / tau_L(w) sign(w))``. Integrated interval by interval (Radau,
    tight tolerances), so that no step straddles a jump of the torque. Returns ``(theta, w, tau_f)``
    at ``t``."""
    def rhs(_t, y, u):
        theta, w, tf = y
        tl = tau_C + (tau_S - tau_C) * math.exp(-(w / v_s) ** 2)
        return [w, (u - tf) / J, k_f * w * (1.0 - tf / tl * np.sign(w))]

    y = np.zeros((len(t), 3))
    for k in range(len(t) - 1):
        sol = solve_ivp(rhs, (float(t[k]), float(t[k + 1])), y[k], method="LSODA", args=(float(torques[k]),),
                        rtol=rtol, atol=atol)
        if not sol.success:
            raise RuntimeError(f"the scalar friction ODE failed at t = {t[k]:g} s: {sol.message}")
        y[k + 1] = sol.y[:, -1]
    return y.T


def fit_damped_sinusoid(t, y, omega_guess: float) -> dict:
    """Least-squares fit of ``A exp(-sigma t) cos(omega_d t + p)`` to ``y(t)``:
    ``{"omega_d", "sigma", "omega_n", "zeta", "amplitude", "rms_residual"}``."""
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    scale = float(np.max(np.abs(y)))
    yn = y / scale
    # a first guess of amplitude and phase from the first sample and the slope
    p0 = [1.0, 0.0, omega_guess, math.atan2(-(yn[1] - yn[0]) / (t[1] - t[0]) / omega_guess, yn[0])]

    def model(p):
        A, s, w, ph = p
        return A * np.exp(-s * t) * np.cos(w * t + ph)

    r = least_squares(lambda p: model(p) - yn, p0, xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=20000,
                      x_scale=[1.0, max(omega_guess * 1e-2, 1e-3), omega_guess, 1.0])
    A, s, w, _ = r.x
    wn = math.hypot(w, s)
    return {"omega_d": abs(w), "sigma": s, "omega_n": wn, "zeta": s / wn, "amplitude": abs(A) * scale,
            "rms_residual": float(np.sqrt(np.mean(r.fun ** 2)))}


# ------------------------------------------------------------------ through the plant FMU
_OFF = {"k_f[1]": 0.0, "gravity": 0.0}


def fmu_one_bar_decay(fmu_1x1, EI=6.6667, c=0.15, L=0.5, m_link=0.3924, m_payload=0.1, J_payload=0.005,
                      amplitude=1e-4, periods=8, per_period=200, tolerance=1e-12) -> dict:
    """Free decay of the one-bar plant FMU (paper discretization) with its hub held, against
    :func:`damped_oscillator`. Returns the closed form, the fit, and their relative differences."""
    from harness.verification.plant_run import run_plant

    ref = damped_oscillator(one_bar_inertia(L, m_link, m_payload, J_payload), EI / L, c)
    period = 2 * math.pi / ref["omega_d"]
    step = period / per_period
    start = {"L[1]": L, "EI[1]": EI, "c[1]": c, "m_link[1]": m_link, "m_payload": m_payload,
             "J_payload": J_payload, "J_hub[1]": HELD, "phi0[1,1]": amplitude, "tolerance": tolerance,
             "integrator": "DOPRI5", **_OFF}
    r = run_plant(fmu_1x1, start, stop_time=periods * per_period * step, step=step)
    fit = fit_damped_sinusoid(r["time"], r["phi[1,1]"], ref["omega_d"])
    return {"closed_form": ref, "fit": fit,
            "omega_d_error": fit["omega_d"] / ref["omega_d"] - 1,
            "zeta_error": fit["zeta"] / ref["zeta"] - 1,
            "log_decrement_fmu": 2 * math.pi * fit["sigma"] / fit["omega_d"],
            "held_hub_rotation": float(np.max(np.abs(r["theta[1]"])))}


def fmu_chain_mode_decay(fmu_1xN, N: int, discretization="paper", modes=(0, 1, 2), EI=6.6667, c=0.01, L=0.5,
                         m_link=0.3924, m_payload=0.1, J_payload=0.005, amplitude=1e-5, periods=6,
                         per_period=160, tolerance=1e-12) -> list:
    """For each mode of the held N-bar link (:func:`chain_modes`), start the plant FMU in it
    (spring angles and rates of ``Re(shape e^{lambda t})`` at t = 0) and fit the decay of the
    spring with the largest share of the mode. Returns one dict per mode: closed form and fit."""
    from harness.verification.plant_run import run_plant

    M, K, C, D = chain_matrices(N, L, EI, m_link, c, m_payload, J_payload, discretization)
    out = []
    for k in modes:
        mode = chain_modes(M, K, C)[k]
        v = mode["shape"] / np.max(np.abs(D @ mode["shape"])) * amplitude
        phi0, dphi0 = (D @ v).real, (D @ (mode["lambda"] * v)).real
        step = 2 * math.pi / mode["omega_d"] / per_period
        start = {"L[1]": L, "EI[1]": EI, "c[1]": c, "m_link[1]": m_link, "m_payload": m_payload,
                 "J_payload": J_payload, "J_hub[1]": HELD, "tolerance": tolerance, "integrator": "DOPRI5", **_OFF}
        start.update({f"phi0[1,{j + 1}]": float(phi0[j]) for j in range(N)})
        start.update({f"dphi0[1,{j + 1}]": float(dphi0[j]) for j in range(N)})
        r = run_plant(fmu_1xN, start, stop_time=periods * per_period * step, step=step)
        j = int(np.argmax(np.abs(D @ mode["shape"])))
        fit = fit_damped_sinusoid(r["time"], r[f"phi[1,{j + 1}]"], mode["omega_d"])
        out.append({"mode": k + 1, "closed_form": {x: mode[x] for x in ("omega_n", "zeta", "omega_d")}, "fit": fit,
                    "omega_d_error": fit["omega_d"] / mode["omega_d"] - 1, "zeta_error": fit["zeta"] / mode["zeta"] - 1})
    return out


def _rotor(J_hub, k_f, tau_S, tau_C, v_s, extra=None):
    """A bare rotor: one soft bar of negligible mass (1e-8 kg, EI 1e-6 N m^2: its reaction on the
    rotor is below 1e-7 of the friction torque) on the joint, nothing at its tip."""
    start = {"J_hub[1]": J_hub, "m_link[1]": 1e-8, "EI[1]": 1e-6, "m_payload": 0.0, "J_payload": 0.0, "c[1]": 0.0,
             "k_f[1]": k_f, "tau_S[1]": tau_S, "tau_C[1]": tau_C, "v_s[1]": v_s, "gravity": 0.0,
             "tolerance": 1e-11, "integrator": "DOPRI5"}
    start.update(extra or {})
    return start


def fmu_steady_friction(fmu_1x1, speeds_over_vs=(0.1, 0.5, 1.0, 2.0, 5.0), tau_S=0.2, tau_C=0.1, v_s=0.1,
                        k_f=1000.0, settle_rates=30.0) -> list:
    """The joint driven at constant speeds (a hub too heavy to slow down), long enough for the
    friction state to settle (``settle_rates`` relaxation times ``tau_L / (k_f v)``): the friction
    torque against :func:`stribeck_limit`. One dict per speed."""
    from harness.verification.plant_run import run_plant

    out = []
    for r_v in speeds_over_vs:
        for sign in (1.0, -1.0):
            v = sign * r_v * v_s
            tl = abs(float(stribeck_limit(v, tau_S, tau_C, v_s)))
            T = settle_rates * tl / (k_f * abs(v))
            r = run_plant(fmu_1x1, _rotor(HELD, k_f, tau_S, tau_C, v_s, {"dtheta0[1]": v}), stop_time=T, step=T / 100)
            expected = float(stribeck_limit(v, tau_S, tau_C, v_s))
            out.append({"v_over_vs": sign * r_v, "tau_f": float(r["tau_f[1]"][-1]), "closed_form": expected,
                        "relative_error": float(r["tau_f[1]"][-1] / expected - 1),
                        "speed_change": float(abs(r["dtheta[1]"][-1] / v - 1))})
    return out


def fmu_friction_against_scalar_ode(fmu_1x1, torque_kind="ramp", J=0.1, tau_S=0.2, tau_C=0.1, v_s=0.1, k_f=1000.0,
                                    step=1e-3) -> dict:
    """The rotor under a torque ramp (``ramp``: 0.1 N m/s for 3 s, through breakaway at ``tau_S``)
    or a presliding sine (``presliding``: ``0.5 tau_C sin(2 pi t)`` for 2 s) in the plant FMU and in
    :func:`rotor_with_friction`. Returns both and the largest differences relative to each
    signal's range; for the ramp, the friction torque's peak (breakaway), its error relative to
    ``tau_S`` and the applied torque then."""
    from harness.verification.plant_run import run_plant

    if torque_kind == "ramp":
        rate, T = 0.1, 3.0
        torque = lambda t: rate * t  # noqa: E731
    else:
        T = 2.0
        torque = lambda t: 0.5 * tau_C * math.sin(2 * math.pi * t)  # noqa: E731
    n = int(round(T / step))
    t = np.linspace(0.0, T, n + 1)
    # the FMU holds each step's input: both get the torque at each step's middle, held
    torques = np.array([torque((k + 0.5) * step) for k in range(n)])
    held = lambda s: torques[min(int(s / step + 1e-9), n - 1)]  # noqa: E731
    r = run_plant(fmu_1x1, _rotor(J, k_f, tau_S, tau_C, v_s), stop_time=T, step=step,
                  inputs=lambda s: {"tau[1]": held(s)})
    theta, w, tf = rotor_with_friction(J, t, torques, k_f, tau_S, tau_C, v_s)
    diff = {name: float(np.max(np.abs(r[col] - ref)) / max(np.ptp(ref), 1e-300))
            for name, col, ref in (("theta", "theta[1]", theta), ("dtheta", "dtheta[1]", w), ("tau_f", "tau_f[1]", tf))}
    out = {"t": t, "fmu": r, "ode": (theta, w, tf), "relative_difference": diff}
    if torque_kind == "ramp":
        # breakaway: where the friction torque peaks (eq. 12 bounds it by tau_L(0) = tau_S)
        k = int(np.argmax(r["tau_f[1]"]))
        out["peak_friction"] = float(r["tau_f[1]"][k])
        out["breakaway_torque"] = float(held(t[k]))
        out["peak_error"] = out["peak_friction"] / tau_S - 1
    return out
