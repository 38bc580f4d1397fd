"""Joint friction (paper eq. 12): bounds, stick-slip, Stribeck, dissipation."""
import numpy as np

from fmu_src import ArmParameters, PlantInputs, PlantSimulator
from fmu_src.friction import friction_dissipation, friction_rate, limit_torque


def test_dissipated_power_is_never_negative_and_splits_the_joint_power():
    rng = np.random.default_rng(0)
    tau_S, tau_C, v_s, k_f = np.array([0.2]), np.array([0.1]), np.array([0.1]), np.array([1e3])
    for _ in range(2000):
        tf, v = rng.uniform(-0.3, 0.3, 1), rng.normal(0, 0.5, 1)
        P = friction_dissipation(tf, v, tau_S, tau_C, v_s, k_f)
        assert P >= 0.0
        # power taken from the joint = d/dt(stored) + dissipated
        stored_rate = tf / k_f * friction_rate(tf, v, tau_S, tau_C, v_s, k_f)
        assert np.isclose(tf[0] * v[0], stored_rate[0] + P, rtol=1e-12, atol=1e-15)


def test_ramp_shows_stick_slip_and_stribeck():
    # One stiff link (a near-rigid body on the friction joint), torque ramped 0 -> 0.4 N m in 2 s.
    p = ArmParameters(n_links=1, n_segments=2, EI=500.0, c=0.5)
    sim = PlantSimulator(p, rtol=1e-9, atol=1e-11)
    h, T = 1e-3, 2.0
    rows = []
    for k in range(int(T / h)):
        t = k * h
        sim.advance(h, PlantInputs(np.array([0.2 * t]), np.zeros((1, 2))))
        rows.append((t + h, 0.2 * (t + h), sim.dq[0], sim.tau_f[0], sim.energy_ledger()["W_fric"]))
    t, u, v, tf, wf = np.array(rows).T
    tau_L = limit_torque(v, 0.2, 0.1, 0.1)
    # bounded by the static torque at all times, and by tau_L up to the state's lag
    assert np.max(np.abs(tf)) <= 0.2 + 1e-9
    assert np.all(np.abs(tf) <= tau_L * 1.02 + 1e-4)
    # stick: while the applied torque is well below tau_S the joint barely moves
    stick = u < 0.15
    assert np.max(np.abs(v[stick])) < 5e-3
    # presliding: in stick the friction torque follows the applied torque
    assert np.allclose(tf[stick], u[stick], atol=5e-3)
    # slip: past breakaway the joint accelerates away
    assert v[-1] > 0.5
    # Stribeck: at breakaway friction reaches about tau_S, at speed it is eq. 12's limit torque,
    # written here from the paper (tau_S = 0.2, tau_C = 0.1 N m, v_s = 0.1 rad/s), not from the code.
    assert np.max(tf) > 0.19
    fast = v > 3 * 0.1
    tau_L_paper = 0.1 + (0.2 - 0.1) * np.exp(-(v[fast] / 0.1) ** 2)
    # The method's error there: the friction state follows tau_L with the time constant
    # tau_L / (k_f |v|) <= 0.2 / (1e3 * 0.3) s, so it lags by that times |d tau_L/dt| (at most 3e-7 N m
    # once v > 3 v_s on this ramp), plus the integrator's 1e-9 relative tolerance; 1e-6 N m is above
    # both and 1e-4 of the 0.01 N m a 10 % error of tau_C makes.
    assert np.max(np.abs(tf[fast] - tau_L_paper)) < 1e-6
    # dissipated energy never decreases
    assert np.all(np.diff(wf) >= -1e-15) and wf[-1] > 0


def test_friction_off_with_zero_k_f():
    p = ArmParameters(n_links=1, n_segments=2, k_f=0.0)
    sim = PlantSimulator(p)
    sim.advance(0.1, PlantInputs(np.array([0.05]), np.zeros((1, 2))))
    assert sim.tau_f[0] == 0.0 and sim.energy_ledger()["W_fric"] == 0.0
    assert sim.dq[0] > 0  # 0.05 N m < tau_S would stick if friction were on
