//! The topic catalogue's conversions: round trips, and non-finite or out-of-range values refused
//! with a typed error.

use flight::topics::{
    self, FixKind, ImuSample, LoopId, LoopTiming, Mode, PeerState, PositionFix, PwmCommand,
    Reaction, Stamp, StateEstimate, Topic, TopicError, Trajectory, Trigger, imu_saturation,
};
use nalgebra::{Vector3, Vector4};

fn sim_imu() -> sim::ImuSample {
    sim::ImuSample {
        t: 1.25,
        gyro: Vector3::new(0.1, -0.2, 0.3),
        accel: Vector3::new(0.0, 0.5, 9.81),
        accel_saturated: [false, true, false],
        mag: None,
    }
}

#[test]
fn imu_round_trip() {
    let s = sim_imu();
    let m = ImuSample::from_sim(&s, 7).expect("valid");
    assert_eq!(m.stamp, Stamp::new(1_250_000_000, 7));
    assert_eq!(m.saturation, imu_saturation::ACCEL_Y);
    assert_eq!(m.mag_fresh, 0);
    assert_eq!(m.to_sim().expect("valid"), s);
    let marg = sim::ImuSample {
        mag: Some(Vector3::new(20.5, -1.25, -43.0)),
        ..s
    };
    let m = ImuSample::from_sim(&marg, 8).expect("valid");
    assert_eq!((m.mag, m.mag_fresh), ([20.5, -1.25, -43.0], 1));
    assert_eq!(m.to_sim().expect("valid"), marg);
    assert_eq!(ImuSample::SERVICE, topics::service::IMU);
}

#[test]
fn imu_rejects_nan_and_infinity() {
    let mut s = sim_imu();
    s.gyro.y = f64::NAN;
    assert!(matches!(
        ImuSample::from_sim(&s, 0),
        Err(TopicError::NonFinite { field: "gyro", .. })
    ));
    let mut s = sim_imu();
    s.accel.z = f64::INFINITY;
    assert!(matches!(
        ImuSample::try_from(&s),
        Err(TopicError::NonFinite { field: "accel", .. })
    ));
    let mut s = sim_imu();
    s.t = f64::NAN;
    assert!(ImuSample::from_sim(&s, 0).is_err());
    s.t = -1.0;
    assert!(matches!(
        ImuSample::from_sim(&s, 0),
        Err(TopicError::OutOfRange { field: "t", .. })
    ));
    // A corrupt message read from shared memory is refused on the way out too.
    let mut m = ImuSample::from_sim(&sim_imu(), 0).expect("valid");
    m.gyro[0] = f64::NAN;
    assert!(m.to_sim().is_err());
    m.gyro[0] = 0.0;
    m.saturation = 0x80;
    assert!(matches!(m.validate(), Err(TopicError::InvalidCode { .. })));
    // A magnetometer sample is checked only when it is flagged fresh.
    let mut m = ImuSample::from_sim(&sim_imu(), 0).expect("valid");
    m.mag = [f64::NAN; 3];
    assert!(m.validate().is_ok());
    m.mag_fresh = 1;
    assert!(matches!(
        m.validate(),
        Err(TopicError::NonFinite { field: "mag", .. })
    ));
    m.mag_fresh = 2;
    assert!(matches!(
        m.validate(),
        Err(TopicError::InvalidCode {
            field: "mag_fresh",
            ..
        })
    ));
}

#[test]
fn pwm_round_trip_and_rejections() {
    let pwm = Vector4::new(56.7, 50.0, 0.0, 100.0);
    let m = PwmCommand::from_pwm(Stamp::new(1, 2), &pwm, [false, false, true, true]).expect("ok");
    assert_eq!(m.clipped, 0b1100);
    assert_eq!(m.to_pwm().expect("valid"), pwm);
    assert_eq!(model::Pwm::try_from(&m).expect("valid"), pwm);
    let out = model::MixerOutput {
        pwm,
        clipped: [false; 4],
    };
    assert_eq!(
        PwmCommand::from_mixer(Stamp::default(), &out)
            .expect("ok")
            .to_pwm()
            .expect("valid"),
        pwm
    );

    let nan = Vector4::new(50.0, f64::NAN, 50.0, 50.0);
    assert!(matches!(
        PwmCommand::from_pwm(Stamp::default(), &nan, [false; 4]),
        Err(TopicError::NonFinite { field: "pwm", .. })
    ));
    let over = Vector4::new(50.0, 100.5, 50.0, 50.0);
    assert!(matches!(
        PwmCommand::from_pwm(Stamp::default(), &over, [false; 4]),
        Err(TopicError::OutOfRange { field: "pwm", .. })
    ));
}

#[test]
fn state_estimate_validation() {
    let mut x = model::State::zeros();
    x[2] = 1.0;
    let d = Vector3::new(0.0, 0.0, -0.1);
    let mut cov = [1e-3; topics::ESTIMATED];
    cov[14] = f64::INFINITY; // unobserved is allowed
    let e = StateEstimate::new(
        Stamp::new(5, 1),
        &x,
        &d,
        &cov,
        topics::estimate_flags::CALIBRATED,
    )
    .expect("valid");
    assert_eq!(e.model_state().expect("valid"), x);
    x[7] = f64::NAN;
    assert!(StateEstimate::new(Stamp::default(), &x, &d, &cov, 0).is_err());
    x[7] = 0.0;
    cov[0] = f64::NAN;
    assert!(StateEstimate::new(Stamp::default(), &x, &d, &cov, 0).is_err());
    cov[0] = -1.0;
    assert!(matches!(
        StateEstimate::new(Stamp::default(), &x, &d, &cov, 0),
        Err(TopicError::OutOfRange {
            field: "covariance",
            ..
        })
    ));
}

#[test]
fn peer_state_to_planner() {
    let points: Vec<Vector4<f64>> = (0..25)
        .map(|k| Vector4::new(k as f64, 1.0, 0.5, 0.0))
        .collect();
    let traj = Trajectory::from_xy(25_000_000, &points).expect("valid");
    assert_eq!(
        traj.len as usize,
        topics::MAX_PREDICTION,
        "capped at the horizon"
    );
    let mut state = [0.0; topics::STATES];
    state[0] = 1.0; // x
    state[1] = 2.0; // y
    state[3] = 0.3; // v_x
    state[4] = 0.4; // v_y
    let p = PeerState {
        stamp: Stamp::new(10, 0),
        sender_t_ns: 2_000_000,
        sender: 2,
        reserved: [0; 4],
        state,
        prediction: traj,
    };
    let info = p.to_peer_info().expect("valid");
    assert_eq!(info.id, 2);
    assert_eq!(info.timestamp_us, 2000);
    assert_eq!(info.state, Vector4::new(1.0, 0.3, 2.0, 0.4));
    assert_eq!(info.len, 20);
    assert_eq!(info.prediction[3], Vector4::new(3.0, 1.0, 0.5, 0.0));

    let mut bad = p;
    bad.prediction.points[5][0] = f64::NAN;
    assert!(bad.to_peer_info().is_err());
    let mut bad = p;
    bad.prediction.len = 21;
    assert!(matches!(bad.validate(), Err(TopicError::TooLong { .. })));
    // NaN beyond `len` is not looked at.
    let mut ok = p;
    ok.prediction.len = 2;
    ok.prediction.points[5][0] = f64::NAN;
    assert!(ok.validate().is_ok());
}

#[test]
fn position_fixes() {
    let fix = PositionFix::position(
        Stamp::new(1, 1),
        &Vector3::new(1.0, 2.0, 3.0),
        &Vector3::new(1e-4, 1e-4, 4e-4),
    )
    .expect("valid");
    assert_eq!(FixKind::try_from(fix.kind), Ok(FixKind::Position));
    assert!(
        PositionFix::position(
            Stamp::default(),
            &Vector3::new(f64::NAN, 0.0, 0.0),
            &Vector3::zeros()
        )
        .is_err()
    );
    assert!(
        PositionFix::position(
            Stamp::default(),
            &Vector3::zeros(),
            &Vector3::new(-1.0, 0.0, 0.0)
        )
        .is_err()
    );

    let mut r = sim::RangeSample {
        t: 0.5,
        count: 4,
        anchors: [Vector3::zeros(); sim::sensors::MAX_ANCHORS],
        ranges: [0.0; sim::sensors::MAX_ANCHORS],
    };
    for i in 0..4 {
        r.anchors[i] = Vector3::new(i as f64, 0.0, 2.0);
        r.ranges[i] = 1.0 + i as f64;
    }
    let m = PositionFix::from_ranges(&r, 3).expect("valid");
    assert_eq!(m.anchor_count, 4);
    assert_eq!(m.to_ranges().expect("valid"), r);
    assert!(fix.to_ranges().is_err(), "a position fix has no ranges");
    r.ranges[2] = f64::NAN;
    assert!(PositionFix::from_ranges(&r, 0).is_err());
    let mut m2 = m;
    m2.kind = 9;
    assert!(matches!(
        m2.validate(),
        Err(TopicError::InvalidCode { field: "kind", .. })
    ));
}

#[test]
fn failsafe_and_timing_codes() {
    let e = topics::FailsafeEvent::new(
        Stamp::new(1, 0),
        Mode::Flying,
        Mode::Landing,
        Trigger::PositionLost,
        Reaction::Land,
        0,
    );
    assert_eq!(
        e.decode().expect("valid"),
        (
            Mode::Flying,
            Mode::Landing,
            Trigger::PositionLost,
            Reaction::Land
        )
    );
    let mut lp = flight::rt::PeriodicLoop::new(std::time::Duration::from_millis(1)).expect("loop");
    lp.wait();
    lp.wait();
    let t = LoopTiming::from_stats(Stamp::new(2, 0), LoopId::Control, lp.stats(), 0);
    assert_eq!(t.iterations, 2);
    assert_eq!(t.period_ns, 1_000_000);
    assert!(t.validate().is_ok());
    let mut bad = t;
    bad.loop_id = 7;
    assert!(bad.validate().is_err());
}
