//! Properties of the mixer over arbitrary inputs (hostile input hardening): whatever thrust and torques are
//! asked for — finite, huge, infinite or NaN — every PWM is finite and inside [0, 100] %, and
//! what the motors then produce is finite.

use model::{Input, Params, mixer};
use proptest::prelude::*;

fn any_value() -> impl Strategy<Value = f64> {
    prop_oneof![
        8 => -50.0f64..50.0,
        2 => -1e12f64..1e12,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(0.0),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(20_000))]

    #[test]
    fn every_pwm_is_finite_and_in_range(t in any_value(), a in any_value(), b in any_value(), c in any_value()) {
        let params = Params::default();
        let out = mixer::mix(&params, &Input::new(t, a, b, c));
        for v in out.pwm.iter() {
            prop_assert!(v.is_finite() && (0.0..=100.0).contains(v), "pwm {:?} for {:?}", out.pwm, (t, a, b, c));
        }
        let produced = mixer::thrust_torque(&params, &out.pwm);
        prop_assert!(produced.iter().all(|v| v.is_finite()));
        prop_assert!(produced[0] >= 0.0);
    }

    #[test]
    fn a_feasible_request_is_met(t in 0.5f64..6.0, a in -0.02f64..0.02, b in -0.02f64..0.02, c in -0.002f64..0.002) {
        let params = Params::default();
        let u = Input::new(t, a, b, c);
        let out = mixer::mix(&params, &u);
        if !out.saturated() {
            let produced = mixer::thrust_torque(&params, &out.pwm);
            prop_assert!((produced - u).norm() < 1e-6 * (1.0 + u.norm()), "{produced:?} vs {u:?}");
        }
    }
}
