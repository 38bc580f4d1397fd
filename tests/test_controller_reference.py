"""The controller FMU against the paper's law written from scratch
(:mod:`harness.verification.controller_reference`: kinematics from the contract, the motion law
of eq. 17, the straight path of eq. 18 and the rigid two-link inverse kinematics for the desired
points, the virtual potential of eq. 13 and the Rayleigh function of eq. 15, their gradients by
central differences). Nothing of fmu_src is used for the reference."""
import numpy as np
import pytest

from harness.build import build_controller
from harness.verification import controller_reference as cr


@pytest.mark.parametrize("disc", ["paper", "second-order"])
def test_the_controller_fmu_computes_the_papers_law(fmu_dir, disc):
    fmu = build_controller(2, 4, disc, fmu_dir)
    for Kc, Cc in cr.GAINS:  # spring-dominated, then damper-dominated actions
        r = cr.fmu_against_law(fmu, disc, Kc=Kc, Cc=Cc)
        assert r["desired_error_m"] <= cr.DESIRED_LIMIT, r
        assert r["potential_error"] <= cr.POTENTIAL_LIMIT, r
        assert r["action_error"] <= cr.FORCE_LIMIT, r


def test_the_reference_sees_a_gain_and_a_timing_error():
    """The reference itself tells a 1 % gain and a 1 % time scaling apart from the true law."""
    rng = np.random.default_rng(0)
    theta, dtheta = np.array([0.3, -0.6]), rng.normal(scale=0.3, size=2)
    phi, dphi = rng.normal(scale=5e-3, size=(2, 4)), rng.normal(scale=0.05, size=(2, 4))
    L = np.array([0.5, 0.5])
    for (Kc, Cc), gain in zip(cr.GAINS, ("Kc", "Cc")):
        Kc, Cc = np.array(Kc), np.array(Cc)
        U, tau, M = cr.law(theta, dtheta, phi, dphi, 0.7, L, Kc, Cc, 2.0, "paper")
        Kc2, Cc2 = (1.01 * Kc, Cc) if gain == "Kc" else (Kc, 1.01 * Cc)
        _, tau2, M2 = cr.law(theta, dtheta, phi, dphi, 0.7, L, Kc2, Cc2, 2.0, "paper")
        scale = max(np.max(np.abs(tau)), np.max(np.abs(M)))
        assert max(np.max(np.abs(tau2 - tau)), np.max(np.abs(M2 - M))) / scale > 100 * cr.FORCE_LIMIT, gain
    assert np.max(np.abs(cr.desired(0.7 * 1.01, L, 2.0) - cr.desired(0.7, L, 2.0))) > 1e-4
