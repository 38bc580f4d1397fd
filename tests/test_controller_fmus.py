"""The comparator FMUs (JointPD, ComputedTorque, CompositeControl) compute their laws, with the
parameters set through FMI (gains, shaping, nominal model, actuator limit); the energy-based
controller FMU honours tau_max; a law without virtual springs refuses the interface system."""
import numpy as np
import pytest

from fmu_src.joint_control import LAWS
from fmu_src.parameters import ArmParameters, ParameterError
from fmu_src.trajectory import Trajectory
from harness.build import build_system
from harness.controllers import build_controller_fmu
from harness.engine.fmu_instance import FMUInstance

N_LINKS, N = 2, 4
NAMES = [f"theta[{i + 1}]" for i in range(2)] + [f"dtheta[{i + 1}]" for i in range(2)]
NAMES += [f"phi[{i + 1},{j + 1}]" for i in range(2) for j in range(N)]
NAMES += [f"dphi[{i + 1},{j + 1}]" for i in range(2) for j in range(N)]


@pytest.mark.parametrize("name,model,extra", [
    ("pd", "JointPD", {"shaping": 2}),
    ("computed-torque", "ComputedTorque", {"m_payload": 0.3, "J_hub[2]": 0.07, "gravity": 9.81}),
    ("composite", "CompositeControl", {"m_payload": 0.2, "EI[1]": 5.0, "fast_gain": 0.5})])
def test_the_fmu_computes_its_law(fmu_dir, name, model, extra):
    fmu = build_controller_fmu(name, N_LINKS, N, "paper", fmu_dir)
    Kp, Kd, tau_max = np.array([30.0, 12.0]), np.array([7.0, 3.0]), np.array([0.0, 1.5])
    params = {"trajectory": 2, "T_task": 2.0, "elbow": -1, **extra}
    params.update({f"Kp[{i + 1}]": Kp[i] for i in range(2)})
    params.update({f"Kd[{i + 1}]": Kd[i] for i in range(2)})
    params.update({f"tau_max[{i + 1}]": tau_max[i] for i in range(2)})
    nominal = {}
    for k, v in extra.items():
        if k in ("shaping", "fast_gain"):
            continue
        base, _, idx = k.partition("[")
        if idx:
            arr = np.array(getattr(ArmParameters(), base), float)
            arr[int(idx[:-1]) - 1] = v
            nominal[base] = arr
        else:
            nominal[base] = v
    p = ArmParameters(n_links=2, n_segments=N, **nominal)
    kw = {"tau_max": tau_max, "shaping": extra.get("shaping", 0)}
    if model == "CompositeControl":
        kw["fast_gain"] = extra["fast_gain"]
    law = LAWS[model](p, Trajectory(2, p.L, T_task=2.0, elbow=-1), Kp, Kd, **kw)
    rng = np.random.default_rng(11)
    with FMUInstance(fmu, "ctrl") as c:
        c.initialize(params)
        t, h = 0.0, 0.1
        for k in range(6):
            x = np.concatenate([np.array([0.6, -1.1]) * k / 6 + rng.normal(scale=0.05, size=2),
                                rng.normal(scale=0.3, size=2), rng.normal(scale=5e-3, size=2 * N),
                                rng.normal(scale=0.05, size=2 * N)])
            c.set(dict(zip(NAMES, x)))
            c.do_step(h)
            t += h
            got = c.get(["tau[1]", "tau[2]", "theta_ref[1]", "theta_ref[2]", "M[1,1]"])
            want = law.actions(x[:2], x[2:4], x[4:4 + 2 * N].reshape(2, N), x[4 + 2 * N:].reshape(2, N), t)
            np.testing.assert_allclose(got[:2], want.tau, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(got[2:4], law.reference.at(t)[0], rtol=1e-12, atol=1e-14)
            assert got[4] == 0.0 and abs(got[1]) <= 1.5


def test_energy_controller_fmu_clips_at_tau_max(fmu_dir):
    from harness.build import build_controller

    fmu = build_controller(2, N, "paper", fmu_dir)
    x = dict(zip(NAMES, np.concatenate([[0.05, -0.1], np.zeros(2 + 4 * N)])))
    out = []
    for limit in (0.0, 2.0):
        with FMUInstance(fmu, "ctrl") as c:
            c.initialize({"trajectory": 1, "T_task": 2.0, "elbow": -1, "tau_max[1]": limit, "tau_max[2]": limit})
            c.set(x)
            c.do_step(0.01)
            out.append(c.get(["tau[1]", "tau[2]"]))
    free, clipped = np.array(out[0]), np.array(out[1])
    assert np.abs(free).max() > 2.0
    np.testing.assert_allclose(clipped, np.clip(free, -2.0, 2.0), rtol=1e-12)


def test_a_law_without_virtual_springs_refuses_the_interface_system(tmp_path):
    with pytest.raises(ParameterError, match="interface"):
        build_system(2, 2, "paper", tmp_path, kind="interface", controller="pd")


def test_energy_controller_through_the_joints_alone(fmu_dir):
    """``moments`` = 0: the same joint torques, no moments, and the power of the moments it does not
    apply booked with the damper, so the ledger still closes."""
    from harness.build import build_controller

    fmu = build_controller(2, N, "paper", fmu_dir)
    rng = np.random.default_rng(2)
    x = dict(zip(NAMES, np.concatenate([[0.05, -0.1], rng.normal(scale=0.3, size=2),
                                        rng.normal(scale=5e-3, size=2 * N), rng.normal(scale=0.05, size=2 * N)])))
    outs = ["tau[1]", "tau[2]", "M[1,1]", "M[2,3]", "P_plant", "P_cdamp", "P_ref", "U_c"]
    got = {}
    for moments in (1, 0):
        with FMUInstance(fmu, "ctrl") as c:
            c.initialize({"trajectory": 1, "T_task": 2.0, "elbow": -1, "Cc[1]": 50.0, "Cc[2]": 50.0,
                          "moments": moments})
            c.set(x)
            c.do_step(0.01)
            got[moments] = dict(zip(outs, c.get(outs)))
    assert got[0]["tau[1]"] == got[1]["tau[1]"] and got[0]["tau[2]"] == got[1]["tau[2]"]
    assert got[1]["M[1,1]"] != 0.0 and got[0]["M[1,1]"] == 0.0 and got[0]["M[2,3]"] == 0.0
    assert got[0]["P_plant"] != pytest.approx(got[1]["P_plant"])
    assert got[0]["P_plant"] + got[0]["P_cdamp"] == pytest.approx(got[1]["P_plant"] + got[1]["P_cdamp"], rel=1e-12)
