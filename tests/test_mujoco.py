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
