"""Rigid limit: with very stiff links the arm follows the closed-form two-link rigid-arm dynamics."""
import numpy as np
from scipy.integrate import solve_ivp

from fmu_src import ArmParameters, PlantInputs, PlantSimulator


def rigid_two_link_rhs(p: ArmParameters, tau):
    """Textbook two-link arm: links of mass m_i with the bar chain's lumped mass
    distribution (first moment m L/2, second moment m L^2 (1/3 + 1/(6 N^2))),
    hubs (m_h, J_h) at the joints, payload (m_p, J_p) at the tip."""
    N = p.n_segments
    L1, L2 = p.L
    m1, m2 = p.m_link
    I1, I2 = m1 * L1 ** 2 * (1 / 3 + 1 / (6 * N ** 2)), m2 * L2 ** 2 * (1 / 3 + 1 / (6 * N ** 2))
    Jh1, Jh2 = p.J_hub
    mh2 = p.m_hub[1]
    mp, Jp = p.m_payload, p.J_payload
    k = L1 * (m2 * L2 / 2 + mp * L2)
    c22 = I2 + Jh2 + mp * L2 ** 2 + Jp
    c11 = Jh1 + I1 + (m2 + mh2 + mp) * L1 ** 2 + c22

    def rhs(t, y):
        th2, w1, w2 = y[1], y[2], y[3]
        M = np.array([[c11 + 2 * k * np.cos(th2), c22 + k * np.cos(th2)],
                      [c22 + k * np.cos(th2), c22]])
        h = np.array([-k * np.sin(th2) * (2 * w1 * w2 + w2 ** 2), k * np.sin(th2) * w1 ** 2])
        return np.concatenate([[w1, w2], np.linalg.solve(M, tau - h)])
    return rhs


def test_stiff_arm_follows_rigid_two_link_dynamics():
    tau = np.array([0.8, -0.3])
    p = ArmParameters(EI=6.6667e3, c=0.02, k_f=0.0)  # 1000x stiffer than the paper's links
    sim = PlantSimulator(p, rtol=1e-9, atol=1e-11, method="DOP853")
    sim.reset(theta0=[0.2, 0.9])
    T = 0.3
    ts = np.linspace(0, T, 31)
    theta = [sim.q[:2].copy()]
    for k in range(30):
        sim.advance(ts[k + 1] - ts[k], PlantInputs(tau, np.zeros((2, 4))))
        theta.append(sim.q[:2].copy())
    theta = np.array(theta)
    ref = solve_ivp(rigid_two_link_rhs(p, tau), (0, T), [0.2, 0.9, 0, 0], t_eval=ts,
                    rtol=1e-11, atol=1e-12).y[:2].T
    travel = np.abs(ref[-1] - ref[0])
    assert np.all(travel > 0.05)  # the arm really moved
    err = np.max(np.abs(theta - ref), axis=0)
    assert np.all(err < 2e-3 * travel), err
    # Softer links deviate more: the comparison can fail.
    soft = PlantSimulator(ArmParameters(EI=0.05, c=0.02, k_f=0.0), rtol=1e-9, atol=1e-11, method="DOP853")
    soft.reset(theta0=[0.2, 0.9])
    soft.advance(T, PlantInputs(tau, np.zeros((2, 4))))
    assert np.max(np.abs(soft.q[:2] - ref[-1])) > 10 * np.max(err)
