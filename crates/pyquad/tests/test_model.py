"""pyquad.model and pyquad.Params: the Rust model through Python, and the boundary checks."""

import numpy as np
import pytest

import pyquad
from pyquad import model


def hover_state():
    return np.zeros(12)


def test_params_default_fields_are_readable():
    p = pyquad.Params.default()
    assert p.mass == pytest.approx(0.4234)
    assert p.inertia_zz == pytest.approx(0.0023)
    assert set(p.to_dict()) == set(pyquad.Params.field_names())
    assert p.hover_pwm == pytest.approx(56.7, abs=0.05)


def test_params_overrides_are_validated_and_named():
    assert pyquad.Params(mass=0.5).mass == 0.5
    with pytest.raises(ValueError, match="mass"):
        pyquad.Params(mass=-1.0)
    with pytest.raises(ValueError, match="masss"):
        pyquad.Params(masss=0.4)
    with pytest.raises(ValueError, match="drag_constant"):
        pyquad.Params(drag_constant=float("nan"))
    with pytest.raises(AttributeError):
        pyquad.Params.default().no_such_field


def test_params_toml_round_trip():
    p = pyquad.Params(mass=0.45)
    assert pyquad.Params.from_toml(p.to_toml()) == p
    with pytest.raises(ValueError, match="arm_length"):
        pyquad.Params.from_toml(p.to_toml().replace("arm_length", "arm_lenght"))


def test_hover_mixer_gives_56_7_percent():
    p = pyquad.Params.default()
    pwm, clipped = model.mixer([p.mass * p.gravity, 0.0, 0.0, 0.0])
    assert pwm.shape == (4,) and clipped.dtype == bool
    np.testing.assert_allclose(pwm, 56.7, atol=0.05)
    assert not clipped.any()
    np.testing.assert_allclose(model.thrust_torque(pwm), [p.mass * p.gravity, 0, 0, 0], atol=1e-9)


def test_mixer_reports_clipping():
    pwm, clipped = model.mixer([4.15, 0.6, 0.0, 0.0])
    assert clipped.tolist() == [True, False, True, False]
    assert pwm.min() >= 0.0 and pwm.max() <= 100.0


def test_dynamics_at_hover_is_zero_and_disturbance_accelerates():
    p = pyquad.Params.default()
    u = [p.mass * p.gravity, 0.0, 0.0, 0.0]
    dx = model.dynamics(hover_state(), u)
    assert dx.shape == (12,)
    np.testing.assert_allclose(dx, 0.0, atol=1e-12)
    dx = model.dynamics(hover_state(), u, d=[0.5, 0.0, 0.0])
    assert dx[3] == pytest.approx(0.5 / p.mass)


def test_jacobians_match_finite_differences():
    rng = np.random.default_rng(3)
    x = rng.uniform(-0.5, 0.5, 12)
    u = np.array([4.0, 0.01, -0.02, 0.003])
    a, b = model.jacobians(x, u)
    assert a.shape == (12, 12) and b.shape == (12, 4)
    h = 1e-6
    fd = np.column_stack([(model.dynamics(x + h * e, u) - model.dynamics(x - h * e, u)) / (2 * h) for e in np.eye(12)])
    np.testing.assert_allclose(a, fd, atol=1e-6)


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda: model.dynamics(np.zeros(11), np.zeros(4)), "`x`"),
        (lambda: model.dynamics(np.zeros(12), np.zeros((2, 2))), "`u`"),
        (lambda: model.dynamics(np.zeros(12), np.zeros(4), d=[np.nan, 0, 0]), "`d`"),
        (lambda: model.jacobians(np.zeros(12), "abc"), "`u`"),
        (lambda: model.mixer([1.0, 2.0]), "`u_phys`"),
        (lambda: model.thrust_torque([50.0, 50.0, np.inf, 50.0]), "`pwm`"),
    ],
)
def test_bad_arrays_raise_value_error_naming_the_argument(call, name):
    with pytest.raises(ValueError, match=name):
        call()
