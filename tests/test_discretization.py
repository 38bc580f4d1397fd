"""The two discretizations against Euler-Bernoulli closed forms (small deflection).

Paper: first order in 1/n_segments; second-order: second order, for the static
tip deflection and rotation and for the first three natural frequencies.
"""
import numpy as np
import pytest

from harness.checks import observed_orders
from harness.convergence import (cantilever, clamped_frequencies, euler_bernoulli_frequencies,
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
