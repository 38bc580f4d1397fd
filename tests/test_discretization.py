"""The two discretizations against Euler-Bernoulli closed forms (small deflection).

Paper: first order in 1/n_segments; second-order: second order, for the static
tip deflection and rotation and for the first three natural frequencies.
"""
import numpy as np
import pytest

from harness.verification.checks import observed_orders
from harness.verification.convergence import (cantilever, clamped_frequencies, euler_bernoulli_frequencies,
                                              linear_study)


@pytest.mark.parametrize("disc,expected", [("paper", 1.0), ("second-order", 2.0)])
def test_static_tip_deflection_and_rotation_order(disc, expected):
    s = linear_study(disc, n_segments=(4, 8, 16, 32))
    p_d = observed_orders(s["n_segments"], s["deflection"])
    assert np.all(np.abs(p_d - expected) < 0.15), p_d
    if disc == "second-order":
        assert np.all(observed_orders(s["n_segments"], s["rotation"]) > 1.85), s["rotation"]


@pytest.mark.parametrize("disc,expected", [("paper", 1.0), ("second-order", 2.0)])
def test_natural_frequency_order(disc, expected):
    Ns = [8, 16, 32, 64]
    exact = euler_bernoulli_frequencies()
    errs = np.array([np.abs(clamped_frequencies(cantilever(N, disc)) / exact - 1) for N in Ns])
    for mode in range(3):
        orders = observed_orders(Ns, errs[:, mode])
        assert np.all(np.abs(orders[-2:] - expected) < 0.2), (mode, orders)


@pytest.mark.parametrize("disc, lo", [("paper", 0.9), ("second-order", 1.9)])
def test_large_deflection_elastica_orders(disc, lo):
    from harness.verification.checks import observed_orders
    from harness.verification.convergence import elastica_study

    s = elastica_study(disc, n_segments=(8, 16, 32), alphas=(1.0, 5.0))
    for q in ("deflection", "rotation", "shortening"):
        for e in s[q]:
            assert lo <= observed_orders(s["n_segments"], e)[-1] <= lo + 0.3, (q, e)


@pytest.mark.parametrize("disc, lo", [("paper", 0.9), ("second-order", 1.9)])
def test_buckling_and_tip_inertia_frequency_orders(disc, lo):
    """The tip inertia case is the one that exposed linear slope extrapolation (w = 1/2) as first order."""
    from harness.verification.checks import observed_orders
    from harness.verification.convergence import buckling_study, frequency_study

    b = buckling_study(disc, n_segments=(16, 32))
    assert observed_orders(b["n_segments"], b["error"])[-1] >= lo
    f = frequency_study(disc, n_segments=(32, 64, 128), tip_mass=0.1, tip_inertia=0.005)
    orders = [observed_orders(f["n_segments"], e)[-1] for e in f["error"][:2]]
    assert min(orders) >= lo, orders
