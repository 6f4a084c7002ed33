//! Runner tests with a simple cascaded-PD autopilot (not the MPC).

use model::{Input, Params, Pwm};
use nalgebra::Vector3;
use sim::{Autopilot, Event, Metrics, Observation, Scenario, SimError, run, scenarios_dir};

/// Cascaded PD: position → desired acceleration → attitude and thrust → torques → mixer.
struct Pd {
    params: Params,
}

const KP: f64 = 4.0;
const KD: f64 = 4.0;
const KP_ATT: f64 = 100.0;
const KD_ATT: f64 = 20.0;
const KP_YAW: f64 = 16.0;
const KD_YAW: f64 = 8.0;

fn wrap(a: f64) -> f64 {
    use std::f64::consts::PI;
    (a + PI).rem_euclid(2.0 * PI) - PI
}

impl Autopilot for Pd {
    /// The desired acceleration.
    type Telemetry = Vector3<f64>;

    fn step(&mut self, o: &Observation<'_>) -> (Pwm, Self::Telemetry) {
        let p = &self.params;
        let s = o
            .state
            .expect("a full-state scenario hands the autopilot the true state");
        let position = Vector3::new(s[0], s[1], s[2]);
        let velocity = Vector3::new(s[3], s[4], s[5]);
        let mut a = (o.reference.position - position) * KP - velocity * KD;
        if let Some(d) = o.known_disturbance {
            a -= d / p.mass;
        }
        let g = p.gravity;
        let (sy, cy) = s[8].sin_cos();
        let pitch = ((cy * a.x + sy * a.y) / g).clamp(-0.35, 0.35);
        let roll = ((sy * a.x - cy * a.y) / g).clamp(-0.35, 0.35);
        let thrust = p.mass * (g + a.z) / (s[6].cos() * s[7].cos());
        let u = Input::new(
            thrust,
            p.inertia_xx * (KP_ATT * (roll - s[6]) - KD_ATT * s[9]),
            p.inertia_yy * (KP_ATT * (pitch - s[7]) - KD_ATT * s[10]),
            p.inertia_zz * (KP_YAW * wrap(o.reference.yaw - s[8]) - KD_YAW * s[11]),
        );
        (model::mixer::mix(p, &u).pwm, a)
    }
}

/// Always the same command.
struct Constant(Pwm);

impl Autopilot for Constant {
    type Telemetry = ();
    fn step(&mut self, _: &Observation<'_>) -> (Pwm, ()) {
        (self.0, ())
    }
}

fn load(name: &str) -> Scenario {
    Scenario::load(scenarios_dir().join(format!("{name}.toml"))).unwrap()
}

fn pd_for(s: &Scenario) -> Vec<Pd> {
    s.vehicles.iter().map(|v| Pd { params: v.params }).collect()
}

fn fly(s: &Scenario) -> sim::RunResult<Vector3<f64>> {
    run(s, &mut pd_for(s), &mut |_| {}).unwrap()
}

#[test]
fn the_same_scenario_gives_bit_identical_results() {
    let s = load("x_step");
    let a = fly(&s);
    let b = fly(&s);
    assert_eq!(a, b);
    for (va, vb) in a.vehicles.iter().zip(&b.vehicles) {
        for (sa, sb) in va.states.iter().zip(&vb.states) {
            for (x, y) in sa.iter().zip(sb.iter()) {
                assert_eq!(x.to_bits(), y.to_bits());
            }
        }
    }
}

/// The observer of `run_observed` sees every control step once, in order, as soon as every
/// vehicle has flown it: what it reads at step k is what the finished run holds at k.
#[test]
fn the_observer_sees_each_step_as_the_run_records_it() {
    let s = load("x_step");
    let mut seen: Vec<(usize, f64, model::State, Vector3<f64>)> = Vec::new();
    let observed = sim::run_observed(&s, &mut pd_for(&s), &mut |_| {}, &mut |view| {
        assert_eq!(view.t.len(), view.k + 1);
        let v = &view.vehicles[0];
        assert_eq!(v.states.len(), view.k + 1);
        assert_eq!(v.telemetry.len(), view.k + 1);
        seen.push((
            view.k,
            view.t[view.k],
            v.states[view.k],
            v.telemetry[view.k],
        ));
    })
    .unwrap();
    assert_eq!(observed, fly(&s), "observing changes nothing");
    assert_eq!(seen.len(), observed.t.len());
    for (k, (step, t, state, telemetry)) in seen.iter().enumerate() {
        assert_eq!(*step, k);
        assert_eq!(*t, observed.t[k]);
        assert_eq!(*state, observed.vehicles[0].states[k]);
        assert_eq!(*telemetry, observed.vehicles[0].telemetry[k]);
    }
}

#[test]
fn pd_flies_the_x_step_with_sane_metrics() {
    let s = load("x_step");
    let r = fly(&s);
    assert_eq!(r.t.len(), 241);
    assert_eq!(r.t[0], 0.0);
    assert!((r.t[240] - 6.0).abs() < 1e-12);
    let v = &r.vehicles[0];
    assert_eq!(v.states.len(), r.t.len());
    assert_eq!(v.telemetry.len(), r.t.len());
    assert_eq!(v.pwm.len(), r.t.len());
    assert_eq!(v.references[39].position.x, 0.0);
    assert_eq!(v.references[40].position.x, 1.0);
    let m = &r.metrics.vehicles[0];
    eprintln!("{}", r.metrics.table());
    assert_eq!(m.x.step_time, Some(1.0));
    assert_eq!(m.x.step_size, Some(1.0));
    let settle = m.x.settling_time.expect("x settles");
    assert!(settle > 0.5 && settle < 4.5, "settling {settle}");
    let rise = m.x.rise_time.unwrap();
    assert!(rise > 0.2 && rise < settle, "rise {rise}");
    assert!(m.x.overshoot.unwrap() < 20.0, "{:?}", m.x);
    assert!(m.x.steady_state_error < 0.01, "{:?}", m.x);
    assert!((m.x.max_abs_error - 1.0).abs() < 1e-9);
    // y, z, yaw never change: no step metrics, small errors.
    for a in [&m.y, &m.z, &m.yaw] {
        assert_eq!(a.step_time, None);
        assert!(a.max_abs_error < 0.1, "{a:?}");
    }
    let dip = m.altitude_dip.unwrap();
    assert!(dip > 0.0 && dip < 0.1, "dip {dip}");
    assert!((m.max_horizontal_error - 1.0).abs() < 1e-9);
    assert_eq!(m.ground_contacts, 0);
    assert_eq!(m.max_impact_speed, None);
    assert_eq!(m.pwm_out_of_range, 0);
    assert_eq!(r.metrics.min_inter_vehicle_distance, None);
    assert_eq!(Metrics::from_run(&r), r.metrics);
    assert!(r.metrics.table().contains("min inter-vehicle distance: -"));
    // Metrics are plain serde data.
    let text = toml::to_string(&r.metrics).unwrap();
    assert!(text.contains("settling_time"), "{text}");
}

#[test]
fn hover_climb_is_a_z_step_from_the_initial_altitude() {
    let r = fly(&load("hover"));
    let z = &r.metrics.vehicles[0].z;
    assert_eq!(z.step_time, Some(0.0));
    assert!((z.step_size.unwrap() - 0.5).abs() < 1e-12);
    assert!(z.settling_time.unwrap() < 4.0, "{z:?}");
    assert!(z.steady_state_error < 0.01);
    assert_eq!(r.metrics.vehicles[0].altitude_dip, None);
}

#[test]
fn yaw_step_settles_and_holds_position() {
    let r = fly(&load("yaw_step"));
    let m = &r.metrics.vehicles[0];
    assert_eq!(m.yaw.step_time, Some(1.0));
    assert!(m.yaw.settling_time.unwrap() < 3.0, "{:?}", m.yaw);
    assert!(m.yaw.steady_state_error < 0.01);
    assert!(m.max_horizontal_error < 0.05, "{}", m.max_horizontal_error);
}

#[test]
fn feedforward_removes_the_disturbance_offset() {
    let with = fly(&load("disturbance_feedforward"));
    let without = fly(&load("disturbance_no_feedforward"));
    let v = &with.vehicles[0];
    assert!(
        v.disturbances
            .iter()
            .all(|d| *d == Vector3::new(0.5, 0.0, 0.0))
    );
    let ff = with.metrics.vehicles[0].x.steady_state_error;
    let no_ff = without.metrics.vehicles[0].x.steady_state_error;
    // PD alone settles where k_p e = d / m.
    let expected = 0.5 / Params::default().mass / KP;
    assert!(ff < 0.01, "with feed-forward {ff}");
    assert!(
        (no_ff - expected).abs() < 0.02,
        "without {no_ff} vs {expected}"
    );
}

#[test]
fn progress_is_reported_in_order_up_to_one() {
    let s = load("disturbance_feedforward");
    let mut seen = Vec::new();
    run(&s, &mut pd_for(&s), &mut |f| seen.push(f)).unwrap();
    assert!(seen.len() >= 2 && seen.len() <= 102, "{}", seen.len());
    assert!(seen.windows(2).all(|w| w[0] < w[1]));
    assert_eq!(seen[0], 0.0);
    assert_eq!(*seen.last().unwrap(), 1.0);
}

#[test]
fn wrong_number_of_autopilots_is_refused() {
    let s = load("x_step");
    let err = run(&s, &mut Vec::<Pd>::new(), &mut |_| {}).unwrap_err();
    assert!(matches!(
        err,
        SimError::AutopilotCount {
            vehicles: 1,
            autopilots: 0
        }
    ));
}

#[test]
fn nan_commands_are_clamped_counted_and_the_vehicle_lands() {
    let s = load("hover");
    let mut ap = [Constant(Pwm::repeat(f64::NAN))];
    let r = run(&s, &mut ap, &mut |_| {}).unwrap();
    let v = &r.vehicles[0];
    assert!(v.pwm.iter().all(|p| *p == Pwm::zeros()));
    assert!(v.commanded_pwm[0][0].is_nan());
    let m = &r.metrics.vehicles[0];
    assert_eq!(m.pwm_out_of_range, r.t.len());
    assert_eq!(m.ground_contacts, 1);
    // From 1.5 m: √(2 g h) ≈ 5.42 m/s in vacuum, a few % less with drag.
    let impact = m.max_impact_speed.unwrap();
    let vacuum = (2.0 * 9.81 * 1.5f64).sqrt();
    assert!(impact < vacuum && impact > 0.95 * vacuum, "{impact}");
    assert!(v.states.iter().all(|s| s[2] >= 0.0));
    assert!((m.time_saturated - s.duration).abs() < 1e-9);
    assert!(
        r.events
            .iter()
            .any(|e| matches!(e, Event::GroundContact(c) if c.vehicle == 0))
    );
}

#[test]
fn saturation_is_an_event_and_a_duration() {
    let s = Scenario::load_with_overrides(
        scenarios_dir().join("hover.toml"),
        &[
            ("duration", "1"),
            ("vehicles[0].initial_position", "[0, 0, 30]"),
        ],
    )
    .unwrap();
    let mut ap = [Constant(Pwm::repeat(100.0))];
    let r = run(&s, &mut ap, &mut |_| {}).unwrap();
    let m = &r.metrics.vehicles[0];
    assert!((m.time_saturated - 1.0).abs() < 1e-9);
    assert_eq!(m.pwm_out_of_range, 0);
    assert_eq!(
        r.events,
        vec![Event::Saturation {
            vehicle: 0,
            start: 0.0,
            end: 1.0
        }]
    );
}

#[test]
fn motor_lag_slows_the_response() {
    let path = scenarios_dir().join("x_step.toml");
    let fast = Scenario::load(&path).unwrap();
    let slow =
        Scenario::load_with_overrides(&path, &[("plant.motor_time_constant", "0.05")]).unwrap();
    let a = fly(&fast);
    let b = fly(&slow);
    assert_ne!(a.vehicles[0].states, b.vehicles[0].states);
    assert_ne!(b.vehicles[0].motor_pwm, b.vehicles[0].pwm);
    assert!(b.metrics.vehicles[0].x.settling_time.is_some());
}

#[test]
fn non_finite_state_stops_the_run_naming_vehicle_and_time() {
    let mut s = load("hover");
    s.disturbances.push(sim::Disturbance {
        vehicle: 0,
        force: Vector3::new(1e308, 0.0, 0.0),
        start: 0.5,
        end: f64::INFINITY,
        feedforward: false,
    });
    let err = run(&s, &mut pd_for(&s), &mut |_| {}).unwrap_err();
    match &err {
        SimError::NonFiniteState { vehicle: 0, t, .. } => assert!((t - 0.5025).abs() < 1e-9, "{t}"),
        other => panic!("{other:?}"),
    }
    assert!(err.to_string().contains("vehicle 0"));
}

#[test]
fn two_vehicles_report_their_minimum_distance() {
    let text = r#"
        name = "pair"
        duration = 2.0
        [[vehicles]]
        initial_position = [0.0, 0.0, 2.0]
        [[vehicles.references]]
        t = 0.0
        position = [0.0, 0.0, 2.0]
        [[vehicles]]
        initial_position = [1.0, 0.0, 2.0]
        [vehicles.params]
        mass = 0.45
        [[vehicles.references]]
        t = 0.0
        position = [1.0, 0.0, 2.0]
    "#;
    let s = Scenario::from_toml_str(text).unwrap();
    assert_eq!(s.vehicles[1].params.mass, 0.45);
    let r = fly(&s);
    let d = r.metrics.min_inter_vehicle_distance.unwrap();
    assert!((d - 1.0).abs() < 1e-3, "{d}");
    assert_eq!(r.metrics.vehicles.len(), 2);
}

#[test]
fn gusts_push_the_vehicle_by_the_recorded_force_and_repeat_with_the_seed() {
    let hover = std::fs::read_to_string(scenarios_dir().join("hover.toml")).unwrap();
    let gusty = |seed: u64| {
        let text = format!("{hover}\n[gusts]\nstd = [0.2, 0.1, 0.0]\ntime_constant = 0.3\n");
        Scenario::from_toml_str_with_overrides(&text, &[("seed", &seed.to_string())]).unwrap()
    };
    let (a, b, other) = (fly(&gusty(4)), fly(&gusty(4)), fly(&gusty(5)));
    let calm = fly(&load("hover"));
    let (v, calm_v) = (&a.vehicles[0], &calm.vehicles[0]);
    // The recorded true force is the gust: about its deviation, none on z, and the seed's.
    let fx: Vec<f64> = v.disturbances.iter().map(|d| d.x).collect();
    let rms = (fx.iter().map(|f| f * f).sum::<f64>() / fx.len() as f64).sqrt();
    assert!((0.08..0.4).contains(&rms), "gust rms {rms}");
    assert!(v.disturbances.iter().all(|d| d.z == 0.0));
    assert_eq!(v.disturbances, b.vehicles[0].disturbances);
    assert_eq!(v.states, b.vehicles[0].states);
    assert_ne!(v.disturbances, other.vehicles[0].disturbances);
    // The PD holds the vehicle against the gusts, not as still as in calm air.
    let spread = |states: &[model::State]| {
        states[states.len() / 2..]
            .iter()
            .map(|s| s[0].abs())
            .fold(0.0, f64::max)
    };
    let (gusty_spread, calm_spread) = (spread(&v.states), spread(&calm_v.states));
    assert!(
        gusty_spread > 10.0 * calm_spread.max(1e-6),
        "{gusty_spread} vs {calm_spread}"
    );
    assert!(gusty_spread < 0.2, "{gusty_spread}");
}

#[test]
fn bad_gusts_are_refused_by_key() {
    let hover = std::fs::read_to_string(scenarios_dir().join("hover.toml")).unwrap();
    for (table, key) in [
        ("std = [0.1, -1.0, 0.0]\ntime_constant = 1.0", "gusts.std"),
        (
            "std = [0.1, 0.1, 0.0]\ntime_constant = -1.0",
            "gusts.time_constant",
        ),
        (
            "std = [0.1, 0.1, 0.0]\ntime_constant = 1.0\nspeed = 3.0",
            "speed",
        ),
    ] {
        let text = format!("{hover}\n[gusts]\n{table}\n");
        let error = Scenario::from_toml_str(&text).unwrap_err().to_string();
        assert!(error.contains(key), "{key}: {error}");
    }
}
