//! Properties of the estimators over arbitrary finite input (hostile input hardening): a filter either takes a
//! sample or refuses it with a typed error; its estimate is never NaN or infinite.

use estimator::ekf::{DecoupledEkf, Ekf15, EkfSettings, Measurement};
use estimator::madgwick::{Madgwick, MadgwickSettings};
use estimator::multilateration::multilaterate;
use model::{Input, Params, State};
use nalgebra::Vector3;
use proptest::prelude::*;

/// Finite numbers of every scale a broken sensor produces.
fn finite() -> impl Strategy<Value = f64> {
    prop_oneof![
        6 => -20.0f64..20.0,
        2 => -1e6f64..1e6,
        1 => -1e300f64..1e300,
        1 => Just(0.0),
    ]
}

fn vector() -> impl Strategy<Value = Vector3<f64>> {
    (finite(), finite(), finite()).prop_map(|(x, y, z)| Vector3::new(x, y, z))
}

fn measurement() -> impl Strategy<Value = Measurement> {
    (
        proptest::option::of(vector()),
        proptest::option::of(vector()),
        proptest::option::of(vector()),
    )
        .prop_map(|(position, attitude, rates)| Measurement {
            position,
            attitude,
            rates,
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2_000))]

    #[test]
    fn madgwick_stays_finite(samples in proptest::collection::vec((vector(), vector()), 1..50)) {
        let mut filter = Madgwick::new(MadgwickSettings::default()).unwrap();
        for (gyro, accel) in &samples {
            let _ = filter.update_imu(gyro, accel);
            let (roll, pitch, yaw) = filter.euler_zyx();
            prop_assert!(roll.is_finite() && pitch.is_finite() && yaw.is_finite(),
                "after gyro {gyro:?} accel {accel:?}");
        }
    }

    #[test]
    fn the_decoupled_ekf_is_finite_or_refuses(
        steps in proptest::collection::vec((measurement(), finite(), finite()), 1..40)
    ) {
        let params = Params::default();
        let mut ekf = DecoupledEkf::new(params, EkfSettings::default(), &State::zeros()).unwrap();
        for (y, thrust, torque) in &steps {
            let u = Input::new(*thrust, *torque, 0.0, 0.0);
            if let Ok(out) = ekf.step(&u, y) {
                prop_assert!(out.state.iter().all(|v| v.is_finite()), "{y:?} {u:?}");
                prop_assert!(out.disturbance.iter().all(|v| v.is_finite()));
            }
        }
    }

    #[test]
    fn the_full_ekf_is_finite_or_refuses(
        steps in proptest::collection::vec((measurement(), finite()), 1..20)
    ) {
        let params = Params::default();
        let mut ekf = Ekf15::new(params, EkfSettings::default(), &State::zeros()).unwrap();
        for (y, thrust) in &steps {
            let u = Input::new(*thrust, 0.0, 0.0, 0.0);
            if let Ok(out) = ekf.step(&u, y) {
                prop_assert!(out.state.iter().all(|v| v.is_finite()), "{y:?} {u:?}");
            }
        }
    }

    #[test]
    fn multilateration_is_finite_or_an_error(
        anchors in proptest::collection::vec(vector(), 0..8),
        ranges in proptest::collection::vec(finite(), 0..8),
    ) {
        if let Ok(fix) = multilaterate(&anchors, &ranges, None) {
            prop_assert!(fix.position.iter().all(|v| v.is_finite()));
            prop_assert!(fix.rms_residual.is_finite());
        }
    }
}
