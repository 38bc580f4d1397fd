"""Exact references for the clamped link: the elastica, Euler buckling, Euler-Bernoulli frequencies.

Elastica of a cantilever under a dead tip load ``P`` perpendicular to its
undeformed axis (Bisshopp and Drucker 1945), with ``alpha = P L^2 / EI``:
with ``theta(s)`` the tangent angle, ``EI theta'' = -P cos theta``,
``theta(0) = 0``, ``theta'(L) = 0``. The substitution
``1 + sin theta = 2 k^2 sin^2 phi`` gives

    sqrt(alpha) = K(k) - F(phi_0, k),          sin phi_0 = 1 / (k sqrt 2)
    delta_y / L = 1 - 2 (E(k) - E(phi_0, k)) / sqrt(alpha)
    x_tip / L   = 2 k cos(phi_0) / sqrt(alpha)
    theta_tip   = arcsin(2 k^2 - 1)

(``F``, ``E`` incomplete elliptic integrals of the first and second kind,
scipy's ``ellipkinc``/``ellipeinc`` with parameter ``m = k^2``). An independent
numerical solution of the same boundary-value problem (:func:`elastica_bvp`,
scipy's collocation solver) checks it.

Frequencies: clamped-free Euler-Bernoulli beam with a tip mass ``M_t`` and tip
rotary inertia ``J_t``; the natural boundary conditions at the tip,
``EI W'' = J_t w^2 W'`` and ``EI W''' = -M_t w^2 W``, with the clamped mode
``W = A (cosh bx - cos bx) + B (sinh bx - sin bx)`` give a 2x2 determinant whose
roots are found by bracketing (:func:`beam_frequencies`).

Buckling: a cantilever column under a dead axial tip load buckles at Euler's
``P_cr = pi^2 EI / (4 L^2)``.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy.integrate import solve_bvp
from scipy.optimize import brentq
from scipy.special import ellipeinc, ellipe, ellipk, ellipkinc


def _phi0(k):
    return np.arcsin(1.0 / (k * math.sqrt(2.0)))


def elastica_tip(alpha: float) -> dict:
    """Exact tip of the cantilever elastica under ``alpha = P L^2 / EI`` (> 0).

    Returns ``{"deflection": delta_y / L, "shortening": 1 - x_tip / L, "rotation": theta_tip (rad),
    "k": modulus}``: the tip's vertical deflection and horizontal shortening over ``L``
    and the tip slope.
    """
    if not (alpha > 0 and math.isfinite(alpha)):
        raise ValueError(f"alpha = {alpha!r} must be > 0 and finite")
    sa = math.sqrt(alpha)

    def f(k):
        m = k * k
        return ellipk(m) - ellipkinc(_phi0(k), m) - sa

    # k in (1/sqrt2, 1): f rises from -sqrt(alpha) to +inf.
    lo, hi = 1.0 / math.sqrt(2.0) * (1 + 1e-15), 1.0 - 1e-16
    k = brentq(f, lo, hi, xtol=1e-16, rtol=1e-15, maxiter=500)
    m, p0 = k * k, _phi0(k)
    deflection = 1.0 - 2.0 * (ellipe(m) - ellipeinc(p0, m)) / sa
    x_tip = 2.0 * k * math.cos(p0) / sa
    return {"deflection": float(deflection), "shortening": float(1.0 - x_tip),
            "rotation": float(math.asin(min(1.0, 2.0 * m - 1.0))), "k": float(k)}


def elastica_bvp(alpha: float, nodes: int = 2001, tol: float = 1e-10) -> dict:
    """The same tip quantities from a direct numerical solution of the boundary-value problem.

    Unknowns ``[theta, theta', x, y]`` on ``s in [0, 1]`` (lengths over ``L``):
    ``theta'' = -alpha cos theta``, ``x' = cos theta``, ``y' = sin theta`` (y downwards),
    ``theta(0) = x(0) = y(0) = 0``, ``theta'(1) = 0``.
    """
    s = np.linspace(0.0, 1.0, nodes)

    def bc(a, b):
        return np.array([a[0], b[1], a[2], a[3]])

    # Start from the small-deflection shape, and continue in the load (a large load from a
    # straight guess does not converge).
    a0 = min(alpha, 1.0)
    u = np.vstack([a0 * (s - s ** 2 / 2), a0 * (1 - s), s, a0 * (s ** 2 / 2 - s ** 3 / 6)])
    for a in np.geomspace(a0, alpha, max(2, int(math.ceil(math.log(alpha / a0 + 1) * 4)) + 1)):
        sol = solve_bvp(lambda s, u, a=a: np.vstack([u[1], -a * np.cos(u[0]), np.cos(u[0]), np.sin(u[0])]),
                        bc, s, u, tol=tol, max_nodes=200000)
        if not sol.success:
            raise RuntimeError(f"elastica BVP for alpha = {a:g} failed: {sol.message}")
        u = sol.sol(s)
    th, _, x, y = sol.sol(1.0)
    return {"deflection": float(y), "shortening": float(1.0 - x), "rotation": float(th)}


def euler_buckling_load(EI: float, L: float) -> float:
    """Critical dead axial tip load of a cantilever column (N): ``pi^2 EI / (4 L^2)``."""
    return math.pi ** 2 * EI / (4.0 * L ** 2)


def beam_frequencies(EI: float, L: float, m_link: float, tip_mass: float = 0.0, tip_inertia: float = 0.0,
                     count: int = 3) -> np.ndarray:
    """First ``count`` natural frequencies (rad/s) of a clamped-free Euler-Bernoulli beam with a tip body."""
    rhoA = m_link / L
    mu, j = tip_mass / (rhoA * L), tip_inertia / (rhoA * L ** 3)

    def det(b):  # b = beta L; boundary conditions at the tip, non-dimensional
        ch, sh, c, s = math.cosh(b), math.sinh(b), math.cos(b), math.sin(b)
        w2 = b ** 4  # omega^2 rhoA L^4 / EI
        # W, W', W'', W''' of the two clamped basis functions at x = L (derivatives in units of L)
        W = (ch - c, sh - s)
        W1 = (b * (sh + s), b * (ch - c))
        W2 = (b * b * (ch + c), b * b * (sh + s))
        W3 = (b ** 3 * (sh - s), b ** 3 * (ch + c))
        r1 = [W2[i] - j * w2 * W1[i] for i in (0, 1)]
        r2 = [W3[i] + mu * w2 * W[i] for i in (0, 1)]
        # Scale by cosh to keep the determinant O(1) as b grows.
        return (r1[0] * r2[1] - r1[1] * r2[0]) / (ch * ch * (1.0 + b ** 6))

    roots, grid = [], np.linspace(0.05, 4.0 * (count + 1), 4000 * (count + 1))
    vals = [det(b) for b in grid]
    for a, b, fa, fb in zip(grid, grid[1:], vals, vals[1:]):
        if fa == 0.0 or fa * fb < 0:
            roots.append(brentq(det, a, b, xtol=1e-15, rtol=1e-15))
            if len(roots) == count:
                break
    bl = np.array(roots)
    return bl ** 2 * math.sqrt(EI / (rhoA * L ** 4))


#: Published values checked against (lambda = P L^2/EI = 10): vertical tip deflection and
#: horizontal shortening over L, from K. Mattiasson, "Numerical results from large deflection beam
#: and frame problems analysed by means of elliptic integrals", Int. J. Numer. Meth. Eng. 17
#: (1981) 145-153, to 5 digits, as quoted in public source code (the original table was not
#: available here).
PUBLISHED = {10.0: {"deflection": 0.81061, "shortening": 0.55500,
                    "source": "Mattiasson (1981), IJNME 17:145-153, as quoted to 5 digits in public code"}}


def reference_tables(alphas=(0.5, 1.0, 2.0, 5.0, 10.0)) -> dict:
    """The exact references the convergence checks use, with their provenance (JSON-ready)."""
    import platform

    import scipy

    rows = []
    for a in alphas:
        e, b = elastica_tip(a), elastica_bvp(a)
        row = {"alpha": a, **{k: e[k] for k in ("deflection", "shortening", "rotation", "k")},
               "bvp_max_difference": max(abs(e[k] - b[k]) for k in b)}
        if a in PUBLISHED:
            row["published"] = PUBLISHED[a]
        rows.append(row)
    EI, L, m_link, M_t, J_t = 6.6667, 0.5, 0.3924, 0.1, 0.005
    freq = {
        "EI": EI, "L": L, "m_link": m_link,
        "no_tip_body": {"omega": beam_frequencies(EI, L, m_link).tolist()},
        "paper_payload": {"tip_mass": M_t, "tip_inertia": J_t,
                          "omega": beam_frequencies(EI, L, m_link, M_t, J_t).tolist()},
    }
    return {
        "provenance": {
            "computed_by": "harness.verification.elastica.reference_tables (flexarm)",
            "method": {
                "elastica": "elliptic integrals (scipy.special.ellipk/ellipkinc/ellipe/ellipeinc), modulus by "
                            "brentq; checked against scipy.integrate.solve_bvp on theta'' = -alpha cos theta "
                            "(tol 1e-10, load continuation): bvp_max_difference",
                "frequencies": "roots of the 2x2 tip boundary-condition determinant of the clamped "
                               "Euler-Bernoulli mode (EI W'' = J w^2 W', EI W''' = -M w^2 W), brentq",
                "buckling": "Euler: pi^2 EI / (4 L^2)",
            },
            "python": platform.python_version(), "scipy": scipy.__version__,
        },
        "cantilever_tip_load": {
            "definition": "dead tip load P perpendicular to the undeformed axis, alpha = P L^2/EI; "
                          "deflection = tip displacement along the load / L, shortening = 1 - x_tip/L, "
                          "rotation = tip slope (rad)",
            "rows": rows,
        },
        "clamped_free_frequencies_rad_s": freq,
        "euler_buckling_load_N": {"EI": EI, "L": L, "P_cr": euler_buckling_load(EI, L)},
    }


def write_reference_data(directory) -> Path:
    """Write ``elastica_references.json`` into ``directory`` and return its path."""
    import json

    path = Path(directory) / "elastica_references.json"
    path.write_text(json.dumps(reference_tables(), indent=2) + "\n")
    return path


def hencky_chain_tip_load(n_segments: int, L: float, EI: float, P: float) -> dict:
    """The paper's bar chain (every spring ``b = EI/eta`` with moment ``b sin phi``, contract) clamped at
    its root under a dead tip load ``P`` (N) along -y, solved as its own N equations (written here from
    the statics, nothing of the model library): spring ``j`` carries the load's moment about its point,
    ``b sin phi_j = -P sum_{k >= j} eta cos beta_k`` with ``beta_k = phi_1 + ... + phi_k``.

    Returns ``{"deflection"`` (m, downward positive), ``"phi"`` (rad, (N,)), ``"linear_factor"``}: the
    latter is the chain's deflection over the beam's in the linear limit, ``(1 + 1/N)(1 + 1/(2N))``
    (``sum k^2`` over the bars against ``L^3 / 3``), the discretization's known error."""
    from scipy.optimize import fsolve

    N = int(n_segments)
    eta = L / N
    b = EI / eta
    k = np.arange(N, 0, -1)                       # bars from spring j to the tip

    def residual(phi):
        beta = np.cumsum(phi)
        lever = np.cumsum((eta * np.cos(beta))[::-1])[::-1]
        return b * np.sin(phi) + P * lever

    guess = -P * eta * k / b
    phi, info, ok, msg = fsolve(residual, guess, xtol=1e-14, full_output=True)
    if ok != 1 or np.max(np.abs(residual(phi))) > 1e-9 * b:
        raise ValueError(f"hencky_chain_tip_load: no equilibrium found for P = {P!r} N ({msg})")
    beta = np.cumsum(phi)
    return {"deflection": float(-eta * np.sum(np.sin(beta))), "phi": phi,
            "linear_factor": (1.0 + 1.0 / N) * (1.0 + 0.5 / N)}
