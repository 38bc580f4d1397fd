"""The plant FMU's dissipation against closed forms and independent solutions (harness.verification.dissipation,
written without fmu_src): Rayleigh damping of one bar and of every mode of a chain, the Stribeck
friction of eq. 12 at constant speeds, breakaway under a torque ramp, and the presliding loop."""
import numpy as np
import pytest

from harness.verification import dissipation as ds
from harness.build import build_plant


@pytest.fixture(scope="module")
def one_bar(fmu_dir):
    return build_plant(1, 1, "paper", fmu_dir)


def test_the_chain_reference_of_one_bar_is_the_damped_oscillator():
    """The two independent references agree where they overlap (N = 1, paper)."""
    L, EI, m, c, mp, Jp = 0.5, 6.6667, 0.3924, 0.15, 0.1, 0.005
    mode = ds.chain_modes(*ds.chain_matrices(1, L, EI, m, c, mp, Jp)[:3])[0]
    ref = ds.damped_oscillator(ds.one_bar_inertia(L, m, mp, Jp), EI / L, c)
    assert mode["omega_d"] == pytest.approx(ref["omega_d"], rel=1e-13)
    assert mode["zeta"] == pytest.approx(ref["zeta"], rel=1e-12)


def test_one_bar_free_decay_has_the_frequency_and_decrement_of_the_closed_form(one_bar):
    r = ds.fmu_one_bar_decay(one_bar)
    assert abs(r["omega_d_error"]) < 1e-6, r
    assert abs(r["zeta_error"]) < 1e-6, r
    assert r["log_decrement_fmu"] == pytest.approx(r["closed_form"]["log_decrement"], rel=1e-6)
    assert r["held_hub_rotation"] < 1e-12 and r["fit"]["rms_residual"] < 1e-6


@pytest.mark.parametrize("disc", ["paper", "second-order"])
def test_every_mode_of_a_four_bar_link_decays_as_the_linearized_chain_says(fmu_dir, disc):
    fmu = build_plant(1, 4, disc, fmu_dir)
    for m in ds.fmu_chain_mode_decay(fmu, 4, disc, modes=(0, 1, 2, 3)):
        assert abs(m["omega_d_error"]) < 1e-6, m
        assert abs(m["zeta_error"]) < 1e-6, m
        assert m["fit"]["rms_residual"] < 1e-6, m  # it decayed as one mode: the start was that mode


def test_friction_at_constant_speed_is_the_stribeck_curve(one_bar):
    results = ds.fmu_steady_friction(one_bar)
    assert {r["v_over_vs"] for r in results} == {s * v for v in (0.1, 0.5, 1, 2, 5) for s in (1, -1)}
    for r in results:
        assert abs(r["relative_error"]) < 1e-6, r
        assert r["speed_change"] < 1e-9, r  # the speed was held


@pytest.mark.parametrize("kind", ["ramp", "presliding"])
def test_the_rotor_follows_the_scalar_friction_ode(one_bar, kind):
    r = ds.fmu_friction_against_scalar_ode(one_bar, kind)
    for name, diff in r["relative_difference"].items():
        assert diff < 1e-6, (name, diff)
    theta, w, tf = r["ode"]
    if kind == "ramp":
        # breakaway: the friction torque peaks just under tau_S, then the joint slides (Stribeck)
        assert -1e-2 < r["peak_error"] < 0, r["peak_error"]
        assert w[-1] > 0.5 and tf[-1] == pytest.approx(0.1, rel=1e-2)
    else:
        # presliding: the applied torque (0.05 N m) stays below tau_C, the joint never slides
        assert np.max(np.abs(w)) < 1e-2 and np.max(np.abs(tf)) < 0.1
        # a hysteresis loop: around it the friction torque does net work on the joint
        assert r["fmu"]["W_fric"][-1] > 0 and np.trapezoid(tf, theta) > 0
