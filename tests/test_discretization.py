"""The two discretizations against the Euler-Bernoulli cantilever (small deflection).

The full study (large deflection, elastica, both orders) belongs to
`flexarm verify`; this checks the orders quickly in the linear regime, where
the references are closed-form: tip deflection P L^3 / (3 EI), tip rotation
P L^2 / (2 EI), and clamped-free frequencies (beta_n L)^2 sqrt(EI / (rho A L^4)).
"""
import numpy as np
import pytest
from scipy.linalg import eigh
from scipy.optimize import fsolve

from fmu_src import ArmModel, ArmParameters

EI, L, m = 6.6667, 0.5, 0.3924
BETA_L = np.array([1.8751040687, 4.6940911330, 7.8547574382])


def cantilever(N, disc, **kw):
    return ArmModel(ArmParameters(n_links=1, n_segments=N, discretization=disc, EI=EI, L=L,
                                  m_link=m, **kw))


def static_tip(model, P):
    """Equilibrium under a dead tip load P (N) along -Y0, hub held: (deflection, rotation)."""
    n = model.n_links

    def residual(Phi):
        q = np.concatenate([[0.0], Phi])
        return (model.elastic_forces(q) + model.input_forces(q, F_tip=[0.0, -P]))[n:]

    Phi = fsolve(residual, np.zeros(model.n_q - n), xtol=1e-10)
    q = np.concatenate([[0.0], Phi])
    return -model.tip_positions(q)[-1, 1], -model.tip_frame_angles(q)[-1]


def frequencies(model, k=3):
    """First k natural frequencies (rad/s) of the clamped link about the straight pose."""
    n = model.n_links
    q0 = np.zeros(model.n_q)
    K = model.D.T @ np.diag(model.spring_b) @ model.D
    M = model.mass_matrix(q0)
    w2 = eigh(K[n:, n:], M[n:, n:], eigvals_only=True)
    return np.sqrt(w2[:k])


def observed_order(errors):
    return np.log2(errors[:-1] / errors[1:])


@pytest.mark.parametrize("disc,expected", [("paper", 1.0), ("second-order", 2.0)])
def test_static_tip_deflection_and_rotation_order(disc, expected):
    P = 1e-4 * EI / L ** 2  # linear regime
    Ns = [4, 8, 16, 32]
    d_err, r_err = [], []
    for N in Ns:
        d, r = static_tip(cantilever(N, disc, m_payload=0.0, J_payload=0.0), P)
        d_err.append(abs(d / (P * L ** 3 / (3 * EI)) - 1))
        r_err.append(abs(r / (P * L ** 2 / (2 * EI)) - 1))
    p_d = observed_order(np.array(d_err))
    assert np.all(np.abs(p_d - expected) < 0.15), p_d
    if disc == "second-order":
        assert np.all(observed_order(np.array(r_err)) > 1.85), r_err


@pytest.mark.parametrize("disc,expected", [("paper", 1.0), ("second-order", 2.0)])
def test_natural_frequency_order(disc, expected):
    Ns = [8, 16, 32, 64]
    exact = BETA_L ** 2 * np.sqrt(EI / (m / L * L ** 4))
    errs = np.array([np.abs(frequencies(cantilever(N, disc, m_payload=0.0, J_payload=0.0)) / exact - 1)
                     for N in Ns])
    orders = observed_order(errs[:, 0])
    assert np.all(np.abs(orders - expected) < 0.2), orders
