"""pyquad.dare and pyquad.Fmpc."""

import numpy as np
import pytest

import pyquad


def test_dare_matches_the_matlab_example():
    a = np.array([[-0.9, -0.3], [0.7, 0.1]])
    b = np.array([[1.0], [1.0]])
    p = pyquad.dare(a, b, np.diag([1.0, 3.0]), np.array([[0.1]]))
    np.testing.assert_allclose(p, [[4.7687, 0.9438], [0.9438, 3.2369]], atol=1e-4)


def test_dare_refuses_an_unstabilisable_pair():
    a = np.diag([1.5, 0.5])
    b = np.array([[0.0], [1.0]])
    with pytest.raises(ValueError):
        pyquad.dare(a, b, np.eye(2), np.eye(1))


def double_integrator(dt=0.1):
    a = np.array([[1.0, dt], [0.0, 1.0]])
    b = np.array([[0.0], [dt]])
    return a, b


def test_unconstrained_mpc_with_dare_terminal_cost_is_the_lqr():
    a, b = double_integrator()
    q, r = np.diag([1.0, 0.1]), np.array([[0.01]])
    p = pyquad.dare(a, b, q, r)
    k = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
    mpc = pyquad.Fmpc(a, b, q, r, p, 10, 1e-8, 60, [-1e3], [1e3])
    x0 = np.array([1.0, -0.5])
    out = mpc.solve(x0)
    np.testing.assert_allclose(out["u0"], -k @ x0, rtol=1e-4, atol=1e-6)
    assert out["x"].shape == (10, 2) and out["u"].shape == (10, 1)


def test_bounds_are_respected_and_time_variant():
    a, b = double_integrator()
    q, r = np.diag([10.0, 1.0]), np.array([[0.01]])
    mpc = pyquad.Fmpc(a, b, q, r, q, 20, 1e-3, 5, [-0.5], [0.5])
    out = mpc.solve([5.0, 0.0])
    assert -0.5 <= out["u0"][0] <= 0.5 and out["u0"][0] < -0.4  # saturated towards the origin
    u_max = np.full((20, 1), 0.5)
    u_min = np.full((20, 1), -0.5)
    u_min[0] = -0.1
    out = mpc.solve([5.0, 0.0], u_min=u_min, u_max=u_max)
    assert out["u0"][0] >= -0.1
    assert np.all(out["u"] >= -0.5 - 1e-9) and np.all(out["u"] <= 0.5 + 1e-9)
    assert out["status"] in {"converged", "max_iterations", "line_search_stalled"}


def test_reference_tracking():
    a, b = double_integrator()
    q, r = np.diag([10.0, 1.0]), np.array([[0.01]])
    mpc = pyquad.Fmpc(a, b, q, r, q, 20, 1e-4, 20, [-2.0], [2.0])
    x = np.zeros(2)
    for _ in range(200):
        x = a @ x + b @ mpc.solve(x, x_ref=[1.0, 0.0])["u0"]
    np.testing.assert_allclose(x, [1.0, 0.0], atol=1e-3)


def test_bad_input_raises_value_error():
    a, b = double_integrator()
    q, r = np.eye(2), np.eye(1)
    with pytest.raises(ValueError, match="`B`"):
        pyquad.Fmpc(a, np.ones((3, 1)), q, r, q, 10, 1e-3, 5, [-1.0], [1.0])
    with pytest.raises(ValueError, match="u_min"):
        pyquad.Fmpc(a, b, q, r, q, 10, 1e-3, 5, [1.0], [-1.0])
    mpc = pyquad.Fmpc(a, b, q, r, q, 10, 1e-3, 5, [-1.0], [1.0])
    with pytest.raises(ValueError, match="`x0`"):
        mpc.solve([np.nan, 0.0])
    with pytest.raises(ValueError, match="`x_ref`"):
        mpc.solve([0.0, 0.0], x_ref=np.zeros((3, 2)))
    # sizes that would panic or exhaust memory are refused up front
    with pytest.raises(ValueError, match="one input"):
        pyquad.Fmpc(a, np.zeros((2, 0)), q, np.zeros((0, 0)), q, 5, 1e-3, 5, np.zeros((5, 0)), np.zeros((5, 0)))
    with pytest.raises(ValueError, match="`T`"):
        pyquad.Fmpc(a, b, q, r, q, 2**62, 1e-3, 5, [-1.0], [1.0])


def formation_axis(dt=0.1):
    """[x, v, x_f]: x_f integrates the same velocity as x (thesis 3.64)."""
    a = np.array([[1.0, dt, 0.0], [0.0, 1.0, 0.0], [0.0, dt, 1.0]])
    b = np.array([[0.0], [dt], [0.0]])
    return a, b


def test_embedding_solves_the_same_problem_on_fewer_states():
    a, b = formation_axis()
    q, r = np.diag([10.0, 1.0, 5.0]), np.array([[0.01]])
    qf = np.diag([100.0, 10.0, 50.0])
    e = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]])
    full = pyquad.Fmpc(a, b, q, r, qf, 20, 1e-4, 60, [-1.0], [1.0])
    reduced = pyquad.Fmpc(a, b, q, r, qf, 20, 1e-4, 60, [-1.0], [1.0], embedding=e)
    x0 = np.array([-0.5, 0.2, -0.3])  # x_f − x = 0.2, kept along the prediction
    x_ref = [1.0, 0.0, 0.4]
    want, got = full.solve(x0, x_ref=x_ref), reduced.solve(x0, x_ref=x_ref)
    np.testing.assert_allclose(got["u0"], want["u0"], atol=1e-6)
    np.testing.assert_allclose(got["x"], want["x"], atol=1e-5)
    np.testing.assert_allclose(got["x"][:, 2] - got["x"][:, 0], 0.2, atol=1e-12)
    assert got["x"].shape == (20, 3) and reduced.dims == (3, 1, 20)


def test_an_embedding_the_dynamics_leave_raises_value_error():
    a, b = formation_axis()
    q = np.eye(3)
    without_velocity = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    with pytest.raises(ValueError, match="A"):
        pyquad.Fmpc(a, b, q, np.eye(1), q, 10, 1e-3, 5, [-1.0], [1.0], embedding=without_velocity)
    with pytest.raises(ValueError, match="embedding"):
        pyquad.Fmpc(a, b, q, np.eye(1), q, 10, 1e-3, 5, [-1.0], [1.0], embedding=np.ones((2, 2)))
