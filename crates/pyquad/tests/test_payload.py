"""pyquad.payload: Table 3.3 and the inverse kinematics from Python."""

import numpy as np
import pytest

from pyquad import payload

TRIANGLE = np.array([[-1.7321, -1.0, 0.0], [1.7321, -1.0, 0.0], [0.0, 2.0, 0.0]])


def test_table_3_3_first_configuration_read_transposed():
    block = np.array([[-2.3321, 1.9779, 0.3273], [-1.0, -0.41754, 1.4331], [0.8, 0.7755, 0.7559]])
    agents = block.T  # rows x, y, z; columns the agents
    lam = payload.tensions(TRIANGLE, agents, 1.0)
    np.testing.assert_allclose(lam, [4.0875, 4.2169, 4.3258], atol=1e-2)


def test_equal_tension_configuration_for_flat_and_tilted_payload():
    for orientation in [(0.0, 0.0, 0.0), (0.0, np.pi / 12, np.pi / 8)]:
        out = payload.inverse_kinematics(TRIANGLE, 1.0, orientation=orientation)
        np.testing.assert_allclose(out["tensions"], 9.81 / 3, atol=1e-9)
        assert out["residual"] < 1e-6
        lengths = np.linalg.norm(out["agents"] - out["attachment_points"], axis=1)
        np.testing.assert_allclose(lengths, 1.0, atol=1e-9)


def test_equal_altitude_configuration():
    out = payload.inverse_kinematics(TRIANGLE, 1.0, position=(0, 0, 1.0), altitude=1.8)
    np.testing.assert_allclose(out["agents"][:, 2], 1.8, atol=1e-9)
    assert out["residual"] < 1e-6
    # Splayed tethers carry more than a third of the weight each.
    assert (out["tensions"] > 9.81 / 3).all()


def test_tether_force_points_to_the_attachment():
    np.testing.assert_allclose(payload.tether_force([0, 0, 1], [0, 0, 0], 2.0), [0, 0, -2.0])


def test_errors_name_the_argument():
    with pytest.raises(ValueError, match="`agents`"):
        payload.tensions(TRIANGLE, np.zeros((2, 3)), 1.0)
    with pytest.raises(ValueError, match="`attach_points`"):
        payload.tensions(np.zeros((3, 2)), np.zeros((3, 3)), 1.0)
    with pytest.raises(ValueError, match="`orientation`"):
        payload.inverse_kinematics(TRIANGLE, 1.0, orientation=(0.0, np.nan, 0.0))
    with pytest.raises(ValueError, match="mass"):
        payload.inverse_kinematics(TRIANGLE, -1.0)
    with pytest.raises(ValueError, match="equilibrium"):
        payload.tensions(TRIANGLE, TRIANGLE + [0.6, 0.0, 0.8], 1.0, tolerance=1e-3)
