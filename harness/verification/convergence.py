"""The clamped link (hub held) against exact references, as n_segments grows.

* :func:`linear_study`: small deflection (``P L^2/EI = 1e-4``) against
  Euler-Bernoulli: tip deflection ``P L^3 / (3 EI)``, rotation ``P L^2 / (2 EI)``,
  first clamped-free frequency.
* :func:`elastica_study`: large deflection (``P L^2/EI`` up to 10) against the
  exact elastica (:mod:`harness.verification.elastica`): tip deflection, shortening, rotation.
* :func:`buckling_study`: the critical axial tip load against Euler's.
* :func:`frequency_study`: the first three frequencies, with and without a tip
  mass and tip inertia, against Euler-Bernoulli with the same tip body.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import eigh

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


def static_tip(model: ArmModel, P: float, load_steps: int | None = None, Fx: float = 0.0):
    """Equilibrium under a dead tip load ``P`` (N) along -Y0 (plus ``Fx`` along X0) with the hub held.

    Newton's method on the spring angles with the exact tangent stiffness (elastic
    plus load stiffness), continued in the load from the straight pose.

    Returns the tip deflection (m, positive down) and the tip-frame rotation (rad,
    positive clockwise).
    """
    q = equilibrium(model, np.array([Fx, -P]), load_steps)
    return float(-model.tip_positions(q)[-1, 1]), float(-model.tip_frame_angles(q)[-1])


def equilibrium(model: ArmModel, F_tip, load_steps: int | None = None) -> np.ndarray:
    """Coordinates ``q`` (n_q,) of the held-hub equilibrium under the dead tip force ``F_tip`` (N, (2,))."""
    n, nq = model.n_links, model.n_q
    F_tip = np.asarray(F_tip, float)
    Tb = model.T[n:, n:]          # bar angles from the spring coordinates, hub held
    l = model.bar_length
    K_el = model.D[:, n:]
    if load_steps is None:
        alpha = float(np.hypot(*F_tip)) * model.params.L.sum() ** 2 / float(np.min(model.params.EI))
        load_steps = int(np.clip(np.ceil(4 * alpha), 1, 80))
    Phi = np.zeros(nq - n)
    for lam in np.linspace(0.0, 1.0, load_steps + 1)[1:]:
        F = lam * F_tip
        for _ in range(60):
            beta = Tb @ Phi
            phi = K_el @ Phi
            c, s = np.cos(beta), np.sin(beta)
            R = -K_el.T @ (model.spring_b * np.sin(phi)) + Tb.T @ (l * (c * F[1] - s * F[0]))
            J = (-K_el.T @ (model.spring_b[:, None] * np.cos(phi)[:, None] * K_el)
                 + Tb.T @ (np.diag(l * (-s * F[1] - c * F[0])) @ Tb))
            dPhi = np.linalg.solve(J, -R)
            Phi = Phi + dPhi
            if np.max(np.abs(dPhi)) < 1e-13 * max(1.0, np.max(np.abs(Phi))):
                break
        else:
            raise RuntimeError(f"static equilibrium did not converge at load factor {lam:g}")
    return np.concatenate([np.zeros(n), Phi])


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


#: Tip loads of the elastica study, P L^2 / EI.
ALPHAS = (0.5, 1.0, 2.0, 5.0, 10.0)


def elastica_study(discretization: str, n_segments=(2, 4, 8, 16, 32, 64, 128), alphas=ALPHAS,
                   EI=6.6667, L=0.5) -> dict:
    """Errors of the bar chain's tip against the exact elastica.

    Returns ``{"n_segments", "alphas", "deflection", "rotation", "shortening", "chain"}``:
    absolute errors over ``L`` (deflection, shortening) and in rad (rotation), arrays of
    shape (len(alphas), len(n_segments)); ``chain`` holds the chain's own values.
    """
    from harness.verification.elastica import elastica_tip

    out = {"n_segments": np.array(n_segments), "alphas": np.array(alphas)}
    for key in ("deflection", "rotation", "shortening"):
        out[key] = np.zeros((len(alphas), len(n_segments)))
        out["chain_" + key] = np.zeros((len(alphas), len(n_segments)))
    for a_i, alpha in enumerate(alphas):
        exact = elastica_tip(alpha)
        P = alpha * EI / L ** 2
        for n_i, N in enumerate(n_segments):
            m = cantilever(N, discretization, EI, L)
            q = equilibrium(m, [0.0, -P])
            tip = m.tip_positions(q)[-1]
            chain = {"deflection": -tip[1] / L, "shortening": 1.0 - tip[0] / L,
                     "rotation": -float(m.tip_frame_angles(q)[-1])}
            for key, v in chain.items():
                out["chain_" + key][a_i, n_i] = v
                out[key][a_i, n_i] = abs(v - exact[key])
    return out


def buckling_load(model: ArmModel) -> float:
    """Critical dead axial tip load (N) of the held-hub chain: the smallest ``P`` at which the
    straight pose loses stability, ``K_el x = P K_geo x`` with ``K_geo`` the Hessian of
    ``-x_tip`` in the spring coordinates."""
    n = model.n_links
    Tb = model.T[n:, n:]
    K_el = model.D[:, n:].T @ np.diag(model.spring_b) @ model.D[:, n:]
    K_geo = Tb.T @ np.diag(model.bar_length) @ Tb
    return float(eigh(K_el, K_geo, eigvals_only=True)[0])


def buckling_study(discretization: str, n_segments=(2, 4, 8, 16, 32, 64, 128), EI=6.6667, L=0.5) -> dict:
    """Relative error of the chain's buckling load against Euler's ``pi^2 EI / (4 L^2)``."""
    from harness.verification.elastica import euler_buckling_load

    exact = euler_buckling_load(EI, L)
    loads = np.array([buckling_load(cantilever(N, discretization, EI, L)) for N in n_segments])
    return {"n_segments": np.array(n_segments), "load": loads, "exact": exact,
            "error": np.abs(loads / exact - 1)}


def frequency_study(discretization: str, n_segments=(2, 4, 8, 16, 32, 64, 128), tip_mass=0.0,
                    tip_inertia=0.0, EI=6.6667, L=0.5, m_link=0.3924) -> dict:
    """Relative errors of the first three frequencies of the chain with a tip body, against
    Euler-Bernoulli with the same body (:func:`harness.verification.elastica.beam_frequencies`).
    ``error`` has shape (3, len(n_segments))."""
    from harness.verification.elastica import beam_frequencies

    exact = beam_frequencies(EI, L, m_link, tip_mass, tip_inertia, 3)
    err = np.zeros((3, len(n_segments)))
    for k, N in enumerate(n_segments):
        m = cantilever(N, discretization, EI, L, m_link, m_payload=tip_mass, J_payload=tip_inertia)
        err[:, k] = np.abs(clamped_frequencies(m, 3)[:3] / exact - 1) if N >= 3 else np.nan
    return {"n_segments": np.array(n_segments), "exact": exact, "error": err}
