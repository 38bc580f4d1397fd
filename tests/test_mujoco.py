"""The plant FMU against an independent engine: MuJoCo's multibody dynamics of the same bar chain
(harness.verification.mujoco_chain, which uses nothing of fmu_src), in the linear-spring regime (|phi| <= 1e-3
rad), friction off: trajectories agree to 1e-4 of their amplitude over 1 s."""
import numpy as np
import pytest

pytest.importorskip("mujoco", reason="the mujoco package (pip install -e '.[test]') is the independent engine")

from harness.verification import mujoco_chain as mc  # noqa: E402
from harness.build import build_plant  # noqa: E402

TOPOLOGIES = [(1, 4, "paper", 0.005), (2, 4, "paper", 0.005), (2, 8, "paper", 0.005), (1, 4, "second-order", 0.0)]
LIMIT = 1e-4


def _inputs(n, N):
    def u(t):
        return {"tau": 0.02 * np.sin(2 * np.pi * np.arange(1, n + 1) * t),
                "M": 1e-3 * np.cos(5 * t + np.arange(n * N)).reshape(n, N),
                "F_tip": np.array([0.005 * np.sin(7 * t), 0.01 * np.cos(3 * t)])}
    return u


@pytest.mark.parametrize("n, N, disc, Jp", TOPOLOGIES)
@pytest.mark.parametrize("case", ["free", "damped", "inputs"])
def test_fmu_and_mujoco_trajectories_agree(fmu_dir, n, N, disc, Jp, case):
    fmu = build_plant(n, N, disc, fmu_dir)
    phi0 = 6e-4 * np.sin(np.arange(1, n * N + 1)).reshape(n, N) if case != "inputs" else None
    r = mc.compare_with_fmu(fmu, n, N, disc, stop_time=1.0, phi0=phi0, J_payload=Jp,
                            c=0.0 if case == "free" else 0.15, inputs=_inputs(n, N) if case == "inputs" else None)
    assert not r["warnings"], r["warnings"]
    assert 1e-5 < r["phi_amplitude"] <= 1.1e-3  # it moved, and stayed in the linear-spring regime
    for key in ("theta_error", "phi_error", "dtheta_error", "dphi_error"):
        assert r[key] < LIMIT, (key, r[key])


def test_fmu_and_mujoco_agree_under_gravity(fmu_dir):
    fmu = build_plant(2, 4, "paper", fmu_dir)
    r = mc.compare_with_fmu(fmu, 2, 4, "paper", stop_time=1.0, theta0=[0.3, -0.4], gravity=0.5)
    assert abs(r["fmu"]["theta[1]"][-1] - 0.3) > 1e-3  # gravity turned the arm
    for key in ("theta_error", "phi_error", "dtheta_error", "dphi_error"):
        assert r[key] < LIMIT, (key, r[key])


def test_there_is_no_mujoco_model_where_the_mapping_is_not_exact():
    with pytest.raises(ValueError, match="no exact MuJoCo model"):
        mc.mjcf(2, 4, "second-order")


@pytest.mark.parametrize("case", ["damped", "inputs"])
def test_fmu_and_mujoco_agree_with_parameters_that_differ_per_link(fmu_dir, case):
    """c, EI, m_link, m_hub, J_hub different on each link: a parameter of one link read for the other
    shows as a difference far above the limit."""
    fmu = build_plant(2, 4, "paper", fmu_dir)
    phi0 = 6e-4 * np.sin(np.arange(1, 9)).reshape(2, 4) if case == "damped" else None
    r = mc.compare_with_fmu(fmu, 2, 4, "paper", stop_time=1.0, phi0=phi0, inputs=_inputs(2, 4) if case == "inputs" else None,
                            **mc.PER_LINK)
    assert not r["warnings"], r["warnings"]
    for key in ("theta_error", "phi_error", "dtheta_error", "dphi_error"):
        assert r[key] < LIMIT, (key, r[key])
    # the same comparison with link 2's damping taken from link 1 in MuJoCo only is far off
    if case == "damped":
        wrong = dict(mc.PER_LINK, c=(0.15, 0.15))
        mj = mc.simulate(mc.mjcf(2, 4, "paper", **wrong), 2, 4, np.zeros(2), phi0, 1.0, 1e-3)
        diff = np.max(np.abs(mj["phi"] - r["mujoco"]["phi"])) / r["phi_amplitude"]
        assert diff > 100 * LIMIT, diff


def test_the_linearized_plant_has_the_poles_of_mujocos_chain():
    """The plant's own right-hand side, linearized, against MuJoCo's mass matrix with the hinges'
    springs and dampers, per-link parameters that differ: every oscillatory pole within 1e-7."""
    from fmu_src.parameters import ArmParameters
    from harness.verification.linear import linearize_code

    theta0 = [0.4, -0.9]
    p = ArmParameters(n_links=2, n_segments=4, k_f=0.0, **{k: list(v) for k, v in mc.PER_LINK.items()})
    ours = np.linalg.eigvals(linearize_code(p, theta0=theta0)[0])
    theirs = mc.linear_poles(2, 4, theta0, **mc.PER_LINK)
    osc = [np.sort_complex(x[np.abs(x.imag) > 1e-6 * np.max(np.abs(x))]) for x in (ours, theirs)]
    assert osc[0].size == osc[1].size == 16
    assert np.max(np.abs(osc[0] - osc[1]) / np.abs(osc[1])) < 1e-7
    # a 10 % heavier hub 2 in MuJoCo moves some pole far beyond that
    heavier = mc.linear_poles(2, 4, theta0, **dict(mc.PER_LINK, J_hub=(0.1, 0.044)))
    moved = np.sort_complex(heavier[np.abs(heavier.imag) > 1e-6 * np.max(np.abs(heavier))])
    assert np.max(np.abs(moved - osc[1]) / np.abs(osc[1])) > 1e-4
