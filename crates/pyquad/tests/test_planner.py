"""pyquad.planner: formation geometry, avoidance and ramp from Python."""

import numpy as np
import pytest

from pyquad import planner


def polygon(n, side):
    r = side / (2 * np.sin(np.pi / n))
    a = 2 * np.pi * np.arange(n) / n
    return np.column_stack([r * np.cos(a), r * np.sin(a)])


@pytest.mark.parametrize("n", [3, 4, 5])
def test_agents_on_formation_are_their_own_reference(n):
    p = polygon(n, 1.0)
    for i in range(n):
        out = planner.formation_reference(i, p, 1.0)
        np.testing.assert_allclose(out["point"], p[i], atol=1e-9)
        assert out["reason"] == "Nominal"


def test_iterated_references_reach_the_desired_distances():
    rng = np.random.default_rng(0)
    p = rng.uniform(-2, 2, (4, 2))
    for _ in range(60):
        p = np.array([planner.formation_reference(i, p, 1.0)["point"] for i in range(4)]) * 0.5 + p * 0.5
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    want = np.linalg.norm(polygon(4, 1.0)[:, None] - polygon(4, 1.0)[None], axis=-1)
    np.testing.assert_allclose(np.sort(d.ravel()), np.sort(want.ravel()), atol=0.02)


def test_degenerate_geometry_gives_a_defined_reference_and_a_reason():
    out = planner.formation_reference(0, np.zeros((3, 2)), 1.0)
    assert np.all(np.isfinite(out["point"])) and out["reason"] != "Nominal"
    impossible = np.array([[0, 3.0, 1.0], [3.0, 0, 1.0], [1.0, 1.0, 0]])
    out = planner.formation_reference(2, polygon(3, 1.0), impossible)
    assert np.all(np.isfinite(out["point"])) and out["reason"] == "InconsistentDistances"


def test_avoidance_steers_around_an_obstacle():
    av = planner.Avoidance(r_obs=0.5)
    out = av.reference([-0.6, 0.0], [0.5, 0.0], [3.0, 0.0], [[0.0, 0.0]])
    assert out["mode"] == "Oca"
    assert abs(np.linalg.norm(out["point"]) - 0.5) < 1e-6
    clear = planner.avoidance_reference([-2.0, 3.0], [0.0, 0.0], [3.0, 3.0], [[0.0, 0.0]])
    assert clear["mode"] == "Target"


def test_ramp_moves_alpha_towards_the_target():
    np.testing.assert_allclose(planner.ramp([0.0, 0.0], [3.0, 4.0]), [0.12, 0.16])
    np.testing.assert_allclose(planner.ramp([0.0, 0.0, 1.0], [0.0, 0.1, 1.0]), [0.0, 0.1, 1.0])


def test_bad_input_names_the_argument():
    with pytest.raises(ValueError, match="`positions`"):
        planner.formation_reference(0, np.zeros((3, 3)), 1.0)
    with pytest.raises(ValueError, match="`i`"):
        planner.formation_reference(5, np.zeros((3, 2)), 1.0)
    # (refused before the n x n distance table of a scalar side is built)
    with pytest.raises(ValueError, match="3 to 6 agents"):
        planner.formation_reference(0, np.zeros((100_000, 2)), 1.0)
    with pytest.raises(ValueError, match="r_obs_lim"):
        planner.Avoidance(r_obs=1.0, r_obs_lim=0.5)
    with pytest.raises(ValueError, match="`target`"):
        planner.ramp([0.0, 0.0], [np.nan, 0.0])
