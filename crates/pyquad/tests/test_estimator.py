"""Estimators from Python: Madgwick, position KF, EKF, multilateration, identification."""

import numpy as np
import pytest

import pyquad


def test_madgwick_converges_from_a_30_degree_tilt_at_rest():
    roll = np.radians(30.0)
    # At rest the accelerometer sees gravity in the body frame of a vehicle rolled by 30°.
    acc = np.array([0.0, np.sin(roll), np.cos(roll)])
    f = pyquad.Madgwick(beta=0.05, dt=0.01)
    q = f.run(np.zeros((500, 3)), np.tile(acc, (500, 1)))
    assert q.shape == (500, 4)
    r, p, _ = pyquad.quat_to_euler(q[-1])
    assert abs(np.degrees(r) - 30.0) < 3.0 and abs(np.degrees(p)) < 3.0


def test_madgwick_refuses_nan_and_survives_zero_acceleration():
    f = pyquad.Madgwick()
    q0 = f.q.copy()
    with pytest.raises(ValueError, match="`gyr`"):
        f.update([np.nan, 0, 0], [0, 0, 1])
    np.testing.assert_array_equal(f.q, q0)
    q = f.update([0.1, 0.0, 0.0], [0.0, 0.0, 0.0])
    assert np.all(np.isfinite(q))


def test_quat_to_euler_of_a_yaw():
    yaw = 0.7
    assert pyquad.quat_to_euler([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]) == pytest.approx((0.0, 0.0, yaw))


def test_ca_kf_lags_less_than_cv_on_a_ramp():
    rng = np.random.default_rng(1)
    dt, a = 0.1, 0.5
    lags = {}
    for model in ("cv", "ca"):
        kf = pyquad.PositionKf(model=model, dt=dt, q=0.05, r=0.01, p0=[0.0, 0.0, 1.0])
        errs = []
        for k in range(300):
            t = k * dt
            truth = 0.5 * a * t * t
            z = np.array([truth, 0.0, 1.0]) + rng.normal(0.0, 0.1, 3)
            x = kf.step(z if k % 7 else None)  # every 7th fix missing
            if k > 100:
                errs.append(truth - x[0])
        lags[model] = np.mean(errs)
    assert abs(lags["ca"]) < abs(lags["cv"])


def test_ekf_estimates_a_constant_push():
    p = pyquad.Params.default()
    dt = 0.01
    ekf = pyquad.Ekf(decoupled=False)
    x = np.zeros(12)
    x[2] = 1.0
    hover = [p.mass * p.gravity, 0, 0, 0]
    push = np.array([0.5, 0.0, 0.0])
    rng = np.random.default_rng(0)
    out = None
    for k in range(400):
        # Truth: the hovering vehicle accelerates under the push (Euler steps).
        dx = pyquad.model.dynamics(x, hover, d=push)
        x = x + dt * dx
        pos = x[:3] + rng.normal(0, 0.05, 3) if k % 10 == 0 else None
        out = ekf.step(hover, position=pos, attitude=x[6:9], rates=x[9:12])
    assert out["disturbance_force"][0] == pytest.approx(0.5, rel=0.2)


def test_multilateration_reproduces_norrdine():
    anchors = np.array([[27.297, -4.953, 1.47], [25.475, -6.124, 2.36], [22.590, 0.524, 1.2]])
    sols = pyquad.multilaterate(anchors, [3.851, 3.875, 3.514])
    assert sols.shape == (2, 3)
    expected = np.array([[24.3506, -2.4811, 1.6667], [24.3123, -2.5205, 1.5365]])
    for e in expected:
        assert np.min(np.linalg.norm(sols - e, axis=1)) < 1e-3
    four = np.array([[0, 0, 0], [5, 0, 1], [0, 5, 2], [5, 5, 0.5]], dtype=float)
    point = np.array([1.0, 2.0, 1.5])
    fix = pyquad.multilaterate(four, np.linalg.norm(four - point, axis=1))
    np.testing.assert_allclose(fix[0], point, atol=1e-6)
    with pytest.raises(ValueError):
        pyquad.multilaterate(four, [-1.0, 1.0, 1.0, 1.0])


def test_identify_inertia_from_a_sine_torque():
    dt, inertia = 0.01, 0.001692037
    t = np.arange(0, 20, dt)
    tau = 0.002 * np.sin(2 * np.pi * 0.5 * t)
    omega = np.concatenate([[0.0], np.cumsum(tau[:-1] / inertia * dt)])
    assert pyquad.identify_inertia(omega, tau, dt) == pytest.approx(inertia, rel=0.02)


ROOM = np.array([[-3.0, -3.0, 0.2], [3.0, -3.0, 3.8], [3.0, 3.0, 0.2], [-3.0, 3.0, 3.8]])


def test_fix_noise_std_predicts_how_multilaterated_fixes_scatter():
    rng = np.random.default_rng(5)
    point = np.array([1.0, 0.0, 2.0])
    predicted = pyquad.fix_noise_std(ROOM, point, 0.1)
    true_ranges = np.linalg.norm(ROOM - point, axis=1)
    fixes = np.array(
        [pyquad.multilaterate(ROOM, true_ranges + rng.normal(0.0, 0.1, 4))[0] for _ in range(4000)]
    )
    np.testing.assert_allclose(fixes.std(axis=0), predicted, rtol=0.08)
    with pytest.raises(ValueError, match="anchors"):
        pyquad.fix_noise_std(ROOM[:2], point, 0.1)
    with pytest.raises(ValueError, match="range_noise_std"):
        pyquad.fix_noise_std(ROOM, point, 0.0)


def test_position_floor_is_the_steady_state_of_the_optimal_filter():
    # An independent Riccati iteration of the same model in numpy (x, v, tilt; a fix every
    # 10th IMU sample) gives the same steady-state sigma of x, averaged over a fix period.
    accel, gyro, fix, g, dt = 1.7116e-3 * 9.81, 2.903465e-3, 0.077, 9.81, 0.01
    floor = pyquad.position_floor(accel, gyro, fix, 10.0)
    a = np.array([[1, dt, 0.5 * g * dt**2], [0, 1, g * dt], [0, 0, 1]])
    wa = np.array([0.5 * dt**2, dt, 0.0]) * accel
    wg = np.array([g * dt**3 / 6, 0.5 * g * dt**2, dt]) * gyro
    q = np.outer(wa, wa) + np.outer(wg, wg)
    p = np.diag([10.0, 1.0, 0.0])
    trace = []
    for k in range(30000):
        p = a @ p @ a.T + q
        if k % 10 == 9:
            gain = p[:, 0] / (p[0, 0] + fix**2)
            p = p - np.outer(gain, p[0, :])
        trace.append(p[0, 0])
    sigma = np.sqrt(np.mean(trace[-1000:]))
    assert floor["sigma"] == pytest.approx(sigma, rel=0.01)
    assert floor["sigma_after_fix"] < floor["sigma"] < floor["sigma_before_fix"]
    # issue 4's 2 cm settling band is below it with 10 Hz fixes (docs/deviations.md O10)
    assert floor["sigma"] > 0.02
    with pytest.raises(ValueError, match="fix_rate_hz"):
        pyquad.position_floor(accel, gyro, fix, -1.0)
    with pytest.raises(ValueError, match="fix rate below"):
        pyquad.position_floor(accel, gyro, fix, 1e-300)


def test_a_position_kf_without_p0_starts_at_its_first_fix():
    # Fixes around (3, 3, 2), far outside the gate of a filter started at the origin.
    rng = np.random.default_rng(2)
    here = np.array([3.0, 3.0, 2.0])
    kf = pyquad.PositionKf(model="cv", dt=0.1, q=0.05, r=0.01)
    with pytest.raises(ValueError, match="p0"):
        kf.step(None)
    for _ in range(50):
        x = kf.step(here + rng.normal(0.0, 0.1, 3))
    assert kf.rejected == 0
    np.testing.assert_allclose(x[:3], here, atol=0.1)
    started = pyquad.PositionKf(model="ca", p0=[1.0, 2.0, 3.0])
    np.testing.assert_allclose(started.step(None)[:3], [1.0, 2.0, 3.0])
