"""The linearized plant: the closed form against finite differences of the nonlinear plant; positive real."""
import numpy as np
import pytest

from fmu_src.parameters import ArmParameters
from fmu_src.plant import PlantInputs, PlantSimulator
from harness.verification import checks as ck
from harness.verification.linear import collocated_system, frequency_response, linearize, modes


@pytest.mark.parametrize("disc", ["paper", "second-order"])
def test_linearization_equals_finite_differences_of_the_plant(disc):
    p = ArmParameters(n_links=2, n_segments=3, discretization=disc)
    theta0, phi0 = [0.3, -0.8], np.array([[0.01, -0.02, 0.0], [0.0, 0.01, 0.02]])
    A, B, C, _ = linearize(p, theta0, phi0)
    sim = PlantSimulator(p)
    sim.reset(theta0=theta0, phi0=phi0)
    y0 = sim.y.copy()
    nx, nu = A.shape[0], B.shape[1]

    def f(x, u):
        y = y0.copy()
        y[:nx] = x
        return sim.rhs(0.0, y, PlantInputs(u[:2], u[2:].reshape(2, 3)))[:nx]

    # Linearize about the equilibrium: the springs' own moments are balanced by a constant input.
    m = sim.model
    u0 = np.concatenate([np.zeros(2), (p.spring_stiffness().ravel() * np.sin(m.D @ sim.q))])
    x0 = y0[:nx]
    assert np.max(np.abs(f(x0, u0))) < 1e-9  # it is an equilibrium
    h = 1e-6
    Afd = np.column_stack([(f(x0 + h * e, u0) - f(x0 - h * e, u0)) / (2 * h) for e in np.eye(nx)])
    Bfd = np.column_stack([(f(x0, u0 + h * e) - f(x0, u0 - h * e)) / (2 * h) for e in np.eye(nu)])
    np.testing.assert_allclose(A, Afd, atol=1e-6 * np.abs(A).max())
    np.testing.assert_allclose(B, Bfd, atol=1e-6 * np.abs(B).max())
    # Collocated output: the conjugate velocities [dtheta, dphi] of the inputs [tau, M].
    nq = m.n_q
    dq = np.random.default_rng(0).normal(size=nq)
    x = np.zeros(nx)
    x[nq:2 * nq] = dq
    np.testing.assert_allclose(C @ x, np.concatenate([dq[:2], m.spring_angles(dq).ravel()]), atol=1e-12)


@pytest.mark.parametrize("from_code", [False, True])
def test_linearized_plant_is_positive_real_and_stable(from_code):
    """Also from the FMU's own (compiled) right-hand side, where passivity is not built in."""
    p = ArmParameters(n_links=2, n_segments=4)
    sys_ = collocated_system(p, theta0=[0.4, -0.9], from_code=from_code)
    w = np.logspace(-1, 5, 1500)
    assert ck.check_positive_real(w, frequency_response(sys_, w)).passed
    assert np.max(sys_.poles().real) <= 1e-9
    with np.errstate(invalid="ignore", divide="ignore"):
        md = modes(sys_, 4)
    assert len(md) == 4 and all(f > 0 and 0 <= z < 1 for f, z in md)
    # Without structural damping and friction the chain is lossless: still positive real, poles on the axis.
    lossless = collocated_system(ArmParameters(n_links=2, n_segments=4, c=[0, 0], k_f=[0, 0]))
    assert np.max(np.abs(lossless.poles().real)) < 1e-6


def test_a_negative_damping_makes_the_code_linearization_not_positive_real(monkeypatch):
    """The check can fail: the same code with the Rayleigh damping's sign flipped."""
    from fmu_src import model

    p = ArmParameters(n_links=2, n_segments=4)
    original = model.ArmModel.__init__

    def flipped(self, params):
        original(self, params)
        self.spring_c = -self.spring_c

    monkeypatch.setattr(model.ArmModel, "__init__", flipped)
    sys_ = collocated_system(p, theta0=[0.4, -0.9], from_code=True)
    w = np.logspace(-1, 5, 1500)
    assert not ck.check_positive_real(w, frequency_response(sys_, w)).passed
