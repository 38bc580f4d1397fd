"""Kinematics: tip Jacobians against finite differences, geometry of the straight arm, parameters."""
import numpy as np
import pytest

from fmu_src import ArmModel, ArmParameters, ParameterError


@pytest.mark.parametrize("disc", ["paper", "second-order"])
def test_tip_jacobians_match_finite_differences(disc):
    model = ArmModel(ArmParameters(n_links=3, n_segments=3, discretization=disc, L=[0.4, 0.5, 0.3]))
    rng = np.random.default_rng(1)
    q = rng.uniform(-1, 1, model.n_q)
    J = model.tip_jacobians(q)
    eps = 1e-6
    for k in range(model.n_q):
        dq = np.zeros(model.n_q)
        dq[k] = eps
        fd = (model.tip_positions(q + dq) - model.tip_positions(q - dq)) / (2 * eps)
        np.testing.assert_allclose(J[:, :, k], fd, atol=1e-9)


def test_straight_arm_geometry_and_joint_angles():
    model = ArmModel(ArmParameters())  # paper: 2 x 0.5 m
    q = model.coordinates_from([np.pi / 2, -np.pi / 2], np.zeros((2, 4)))
    np.testing.assert_allclose(model.tip_positions(q), [[0.0, 0.5], [0.5, 0.5]], atol=1e-15)
    # a bent link 1 turns link 2's frame by the last bar's angle (stator rigid with the last bar)
    q = model.coordinates_from([0.0, 0.0], [[0.1, 0, 0, 0], [0, 0, 0, 0]])
    assert model.absolute_angles(q)[1] == pytest.approx(0.1)
    assert model.elastic_energy(q) == pytest.approx(6.6667 / 0.125 * (1 - np.cos(0.1)))


@pytest.mark.parametrize("kwargs,name", [
    ({"n_links": 0}, "n_links"), ({"n_segments": 2.5}, "n_segments"),
    ({"discretization": "fem"}, "discretization"), ({"L": [0.5, -0.5]}, "L[2]"),
    ({"EI": [1.0, 1.0, 1.0]}, "EI"), ({"gravity": float("nan")}, "gravity"),
])
def test_invalid_parameters_name_the_parameter(kwargs, name):
    with pytest.raises(ParameterError) as err:
        ArmParameters(**kwargs)
    assert err.value.name == name and name in str(err.value)
