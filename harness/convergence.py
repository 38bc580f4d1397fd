"""The clamped link (hub held) against Euler-Bernoulli closed forms, as n_segments grows.

Small-deflection references: tip deflection ``P L^3 / (3 EI)`` and rotation
``P L^2 / (2 EI)`` under a dead tip load, and clamped-free frequencies
``(beta_n L)^2 sqrt(EI / (rho A L^4))``. (The large-deflection elastica study
is the verification issue's; these already separate first from second order.)
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import eigh
from scipy.optimize import fsolve

from fmu_src import ArmModel, ArmParameters

#: Roots of 1 + cos(x) cosh(x) = 0: clamped-free beam, no tip mass.
BETA_L = np.array([1.8751040687119611, 4.6940911329741745, 7.8547574382376126])


def cantilever(n_segments: int, discretization: str, EI: float = 6.6667, L: float = 0.5,
               m_link: float = 0.3924, **kw) -> ArmModel:
    """One link, no payload unless given, as an :class:`ArmModel`."""
    kw.setdefault("m_payload", 0.0)
    kw.setdefault("J_payload", 0.0)
    return ArmModel(ArmParameters(n_links=1, n_segments=n_segments, discretization=discretization,
                                  EI=EI, L=L, m_link=m_link, **kw))


def static_tip(model: ArmModel, P: float) -> tuple[float, float]:
    """Equilibrium under a dead tip load ``P`` (N) along -Y0 with the hub held.

    Returns the tip deflection (m, positive down) and the tip-frame rotation (rad, positive
    clockwise).
    """
    n = model.n_links

    def residual(Phi):
        q = np.concatenate([np.zeros(n), Phi])
        return (model.elastic_forces(q) + model.input_forces(q, F_tip=[0.0, -P]))[n:]

    Phi = fsolve(residual, np.zeros(model.n_q - n), xtol=1e-10)
    q = np.concatenate([np.zeros(n), Phi])
    return float(-model.tip_positions(q)[-1, 1]), float(-model.tip_frame_angles(q)[-1])


def clamped_frequencies(model: ArmModel, k: int = 3) -> np.ndarray:
    """First ``k`` natural frequencies (rad/s) about the straight pose, hub held."""
    n = model.n_links
    K = model.D.T @ np.diag(model.spring_b) @ model.D  # Hessian of sum b (1 - cos phi) at phi = 0
    M = model.mass_matrix(np.zeros(model.n_q))
    return np.sqrt(eigh(K[n:, n:], M[n:, n:], eigvals_only=True)[:k])


def euler_bernoulli_frequencies(EI: float = 6.6667, L: float = 0.5, m_link: float = 0.3924) -> np.ndarray:
    """First three clamped-free frequencies (rad/s) of the uniform beam."""
    return BETA_L ** 2 * np.sqrt(EI / (m_link / L * L ** 4))


def linear_study(discretization: str, n_segments=(4, 8, 16, 32, 64), EI=6.6667, L=0.5, m_link=0.3924):
    """Relative errors per segment count: dict of arrays ``deflection``, ``rotation``, ``frequency``
    (first mode), shape (len(n_segments),)."""
    P = 1e-4 * EI / L ** 2  # P L^2 / EI = 1e-4: linear regime
    exact_w = euler_bernoulli_frequencies(EI, L, m_link)
    out = {"n_segments": np.array(n_segments), "deflection": [], "rotation": [], "frequency": []}
    for N in n_segments:
        m = cantilever(N, discretization, EI, L, m_link)
        d, r = static_tip(m, P)
        out["deflection"].append(abs(d / (P * L ** 3 / (3 * EI)) - 1))
        out["rotation"].append(abs(r / (P * L ** 2 / (2 * EI)) - 1))
        out["frequency"].append(abs(clamped_frequencies(m, 1)[0] / exact_w[0] - 1))
    return {k: np.asarray(v) for k, v in out.items()}
