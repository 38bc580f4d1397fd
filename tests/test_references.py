"""The exact references in reference_data/: recomputed, cross-checked, and against theory and print."""
import json
import math
from pathlib import Path

import numpy as np
import pytest

from harness.verification.convergence import BETA_L
from harness.verification.elastica import (PUBLISHED, beam_frequencies, elastica_bvp, elastica_tip, euler_buckling_load,
                                           reference_tables)

STORED = json.loads((Path(__file__).parents[1] / "reference_data" / "elastica_references.json").read_text())


def test_stored_references_are_what_the_code_computes():
    fresh = reference_tables()
    for old, new in zip(STORED["cantilever_tip_load"]["rows"], fresh["cantilever_tip_load"]["rows"]):
        for key in ("alpha", "deflection", "shortening", "rotation"):
            assert new[key] == pytest.approx(old[key], rel=1e-12, abs=1e-15)
        assert old["bvp_max_difference"] < 1e-9  # the independent BVP solution agrees
    for case in ("no_tip_body", "paper_payload"):
        np.testing.assert_allclose(fresh["clamped_free_frequencies_rad_s"][case]["omega"],
                                   STORED["clamped_free_frequencies_rad_s"][case]["omega"], rtol=1e-12)


@pytest.mark.parametrize("alpha", [0.5, 3.0, 10.0])
def test_elliptic_solution_matches_the_boundary_value_problem(alpha):
    e, b = elastica_tip(alpha), elastica_bvp(alpha)
    for key in ("deflection", "shortening", "rotation"):
        assert e[key] == pytest.approx(b[key], abs=1e-9)


def test_elastica_against_print_and_small_deflection_theory():
    for alpha, pub in PUBLISHED.items():
        e = elastica_tip(alpha)
        assert e["deflection"] == pytest.approx(pub["deflection"], abs=1e-5)
        assert e["shortening"] == pytest.approx(pub["shortening"], abs=1e-5)
    e = elastica_tip(1e-3)  # linear theory: delta/L = alpha/3, theta = alpha/2
    assert e["deflection"] == pytest.approx(1e-3 / 3, rel=1e-5)
    assert e["rotation"] == pytest.approx(1e-3 / 2, rel=1e-5)


def test_beam_frequencies_against_classical_roots_and_limits():
    EI, L, m = 6.6667, 0.5, 0.3924
    scale = math.sqrt(EI / (m / L * L ** 4))
    np.testing.assert_allclose(beam_frequencies(EI, L, m), BETA_L ** 2 * scale, rtol=1e-12)
    big = 1e8
    roots = lambda **kw: np.sqrt(beam_frequencies(EI, L, m, **kw) / scale)  # noqa: E731
    np.testing.assert_allclose(roots(tip_mass=big), [3.92660231, 7.06858275, 10.21017612], rtol=1e-6)
    np.testing.assert_allclose(roots(tip_inertia=big), [2.36502037, 5.49780392, 8.63937983], rtol=1e-6)
    np.testing.assert_allclose(roots(tip_mass=big, tip_inertia=big), [4.73004074, 7.85320462, 10.9956078],
                               rtol=1e-6)
    # A tip body lowers every frequency.
    assert np.all(beam_frequencies(EI, L, m, 0.1, 0.005) < beam_frequencies(EI, L, m))
    assert euler_buckling_load(EI, L) == pytest.approx(math.pi ** 2 * EI / (4 * L ** 2))
