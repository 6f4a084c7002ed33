//! The fault layer of `[[faults]]` ([`sim::faults`]): each kind acts where it should (sensors,
//! motors, network, the runner), only in its window and on its vehicle, and bad entries are
//! refused naming the field.

use model::Pwm;
use sim::{Autopilot, FaultKind, Measurement, Observation, Packet, Scenario, World, WorldOutput};

const BASE: &str = r#"
name = "faults"
duration = 2.0
[network]
strategy = "distributed"
delay_steps = 2
[sensors.imu]
rate_hz = 100.0
[sensors.uwb]
rate_hz = 10.0
[[vehicles]]
initial_position = [0.0, 0.0, 2.0]
[[vehicles.references]]
t = 0.0
position = [0.0, 0.0, 2.0]
[[vehicles]]
initial_position = [2.0, 0.0, 2.0]
[[vehicles.references]]
t = 0.0
position = [2.0, 0.0, 2.0]
"#;

fn with(faults: &str) -> Scenario {
    Scenario::from_toml_str(&format!("{BASE}\n{faults}")).unwrap()
}

/// What the world delivers to vehicle 0 and 1 over the run, motors at hover: (t, sample).
fn sensed(s: &Scenario) -> Vec<(usize, Measurement)> {
    let mut world = World::new(s).unwrap();
    let hover = Pwm::repeat(model::Params::default().hover_pwm());
    for p in world.plants_mut() {
        p.command(&hover);
    }
    let mut out = Vec::new();
    for _ in 0..(s.duration * s.plant_rate_hz) as usize {
        world
            .step(&mut |o| {
                if let WorldOutput::Measurement(i, m) = o {
                    out.push((i, m));
                }
            })
            .unwrap();
    }
    out
}

fn window(m: &Measurement) -> bool {
    let t = match m {
        Measurement::Imu(s) => s.t,
        Measurement::Ranges(r) => r.t,
    };
    (0.5..1.0).contains(&(t + 1e-9))
}

#[test]
fn sensor_faults_act_on_their_vehicle_in_their_window() {
    let nominal = sensed(&with(""));
    let nan = sensed(&with(
        "[[faults]]\nkind = \"imu_nan\"\nvehicle = 0\nstart = 0.5\nduration = 0.5",
    ));
    assert_eq!(nominal.len(), nan.len());
    for ((i, a), (_, b)) in nominal.iter().zip(&nan) {
        match (a, b) {
            (Measurement::Imu(a), Measurement::Imu(b))
                if *i == 0 && window(&Measurement::Imu(*a)) =>
            {
                assert!(b.gyro.iter().chain(b.accel.iter()).all(|v| v.is_nan()));
            }
            // Outside the window, and on the other vehicle, bit for bit the same samples.
            _ => assert_eq!(a, b),
        }
    }
    let dropout = sensed(&with(
        "[[faults]]\nkind = \"imu_dropout\"\nvehicle = 1\nstart = 0.5\nduration = 0.5",
    ));
    assert_eq!(nominal.len() - dropout.len(), 50);
    assert!(
        !dropout
            .iter()
            .any(|(i, m)| *i == 1 && matches!(m, Measurement::Imu(_)) && window(m))
    );
    let saturated = sensed(&with(
        "[[faults]]\nkind = \"accel_saturation\"\nvehicle = 0\nstart = 0.5\nduration = 0.5",
    ));
    let limit = 2.0 * model::Params::default().gravity;
    for (i, m) in &saturated {
        if let Measurement::Imu(s) = m
            && *i == 0
            && window(m)
        {
            assert!(s.accel.iter().all(|a| (a.abs() - limit).abs() < 1e-12));
            assert_eq!(s.accel_saturated, [true; 3]);
        }
    }
    let lost = sensed(&with(
        "[[faults]]\nkind = \"fix_loss\"\nvehicle = 0\nstart = 0.5\nduration = 0.5",
    ));
    assert_eq!(nominal.len() - lost.len(), 5);
    let outliers = sensed(&with(
        "[[faults]]\nkind = \"uwb_outliers\"\nvehicle = 0\nstart = 0.5\nduration = 0.5\nmagnitude = 3.0",
    ));
    let mut corrupted = 0;
    for ((i, a), (_, b)) in nominal.iter().zip(&outliers) {
        if let (Measurement::Ranges(a), Measurement::Ranges(b)) = (a, b) {
            let off: Vec<f64> = (0..a.count).map(|k| b.ranges[k] - a.ranges[k]).collect();
            if *i == 0 && window(&Measurement::Ranges(*a)) {
                // One range 3 m long, the anchor changing from fix to fix.
                assert_eq!(off.iter().filter(|d| (**d - 3.0).abs() < 1e-9).count(), 1);
                assert_eq!(off.iter().filter(|d| **d == 0.0).count(), a.count - 1);
                corrupted += 1;
            } else {
                assert!(off.iter().all(|d| *d == 0.0));
            }
        }
    }
    assert_eq!(corrupted, 5);
}

#[test]
fn a_weak_motor_gives_less_thrust() {
    let s = with("[[faults]]\nkind = \"motor_loss\"\nvehicle = 1\nmotor = 2\nthrust_factor = 0.7");
    let mut world = World::new(&s).unwrap();
    let hover = Pwm::repeat(model::Params::default().hover_pwm());
    for p in world.plants_mut() {
        p.command(&hover);
    }
    for _ in 0..40 {
        world.step(&mut |_| {}).unwrap();
    }
    let (healthy, weak) = (world.plants()[0].state(), world.plants()[1].state());
    // The same command: vehicle 1 sinks (7.5 % less thrust) and rolls and yaws off level.
    assert!(healthy[5].abs() < 1e-9 && healthy[6].abs() < 1e-12);
    assert!(weak[5] < -0.05, "vz {}", weak[5]);
    assert!(weak[6].abs() > 1e-3 || weak[7].abs() > 1e-3);
}

/// Sends its state; records the steps of the packets it sees.
struct Listener {
    seen: Vec<Vec<(usize, u64)>>,
    missed: usize,
}

impl Autopilot for Listener {
    type Telemetry = ();
    fn step(&mut self, o: &Observation<'_>) -> (Pwm, ()) {
        self.seen
            .push(o.peers.iter().map(|p| (p.sender, p.step)).collect());
        (Pwm::repeat(model::Params::default().hover_pwm()), ())
    }
    fn packet(&self) -> Option<Packet> {
        None
    }
    fn missed_deadline(&mut self, _t: f64) {
        self.missed += 1;
    }
}

fn listen(s: &Scenario) -> (Vec<Listener>, sim::RunResult<()>) {
    let mut a: Vec<Listener> = (0..2)
        .map(|_| Listener {
            seen: Vec::new(),
            missed: 0,
        })
        .collect();
    let r = sim::run(s, &mut a, &mut |_| {}).unwrap();
    (a, r)
}

/// The step of the newest packet of vehicle 1 that vehicle 0 holds at each control step.
fn newest_from_1(l: &Listener) -> Vec<Option<u64>> {
    l.seen
        .iter()
        .map(|peers| peers.iter().find(|p| p.0 == 1).map(|p| p.1))
        .collect()
}

#[test]
fn network_faults_act_on_the_senders_packets() {
    let (nominal, _) = listen(&with(""));
    let base = newest_from_1(&nominal[0]);
    // Delay 2 steps: at step k the newest is k − 2.
    assert_eq!(base[30], Some(28));
    // A vanished vehicle 1 (from 0.5 s = step 20): vehicle 0 keeps its last packet.
    let (vanished, _) = listen(&with(
        "[[faults]]\nkind = \"peer_vanish\"\nvehicle = 1\nstart = 0.5",
    ));
    let newest = newest_from_1(&vanished[0]);
    assert_eq!(newest[79], Some(19));
    assert_eq!(newest_from_1(&vanished[1]), newest_from_1(&nominal[1]));
    // A spike to 10 steps over [0.5, 1.0): packets sent then arrive 10 steps after sending.
    let (spiked, _) = listen(&with(
        "[[faults]]\nkind = \"delay_spike\"\nvehicle = 1\nstart = 0.5\nduration = 0.5\nsteps = 10",
    ));
    let newest = newest_from_1(&spiked[0]);
    assert_eq!(newest[25], Some(19), "nothing new arrives during the spike");
    assert_eq!(newest[30], Some(20));
    assert_eq!(newest[60], Some(58), "back to 2 steps after it");
    // Losing everything in the window: the same as vanishing there, then back.
    let (lossy, _) = listen(&with(
        "[[faults]]\nkind = \"packet_loss\"\nvehicle = 1\nstart = 0.5\nduration = 0.5\nprobability = 1.0",
    ));
    let newest = newest_from_1(&lossy[0]);
    assert_eq!(newest[41], Some(19));
    assert_eq!(newest[50], Some(48));
    // Reordering: packets arrive late and out of order, the newest is kept, never older.
    let (reordered, _) = listen(&with(
        "[[faults]]\nkind = \"reordering\"\nvehicle = 1\nstart = 0.5\nduration = 1.0\nsteps = 6",
    ));
    let newest: Vec<u64> = newest_from_1(&reordered[0]).into_iter().flatten().collect();
    assert!(newest.windows(2).all(|w| w[0] <= w[1]));
    assert_ne!(newest, base.into_iter().flatten().collect::<Vec<_>>());
}

#[test]
fn a_deadline_miss_streak_holds_the_previous_command() {
    let (listeners, run) = listen(&with(
        "[[faults]]\nkind = \"deadline_misses\"\nvehicle = 0\nstart = 0.5\nduration = 0.25",
    ));
    assert_eq!(listeners[0].missed, 10);
    assert_eq!(listeners[1].missed, 0);
    assert_eq!(run.vehicles[0].commanded_pwm.len(), run.t.len());
}

#[test]
fn bad_fault_entries_are_refused_naming_the_field() {
    let field = |faults: &str| {
        Scenario::from_toml_str(&format!("{BASE}\n{faults}"))
            .unwrap_err()
            .field()
            .map(str::to_owned)
    };
    assert_eq!(
        field("[[faults]]\nkind = \"imu_nan\"\nvehicle = 2").as_deref(),
        Some("faults[0].vehicle")
    );
    assert_eq!(
        field("[[faults]]\nkind = \"fix_loss\"\nvehicle = 0\n[[faults]]\nkind = \"motor_loss\"\nvehicle = 0")
            .as_deref(),
        Some("faults[1].motor")
    );
    assert_eq!(
        field("[[faults]]\nkind = \"gremlins\"\nvehicle = 0").as_deref(),
        Some("faults[0].kind")
    );
    // A task kill needs the flight's processes: the in-process runner refuses it.
    let s = with("[[faults]]\nkind = \"task_kill\"\nvehicle = 0\nstart = 1.0");
    assert!(matches!(
        s.faults[0].kind,
        FaultKind::TaskKill {
            restart_after: None
        }
    ));
    let mut a: Vec<Listener> = (0..2)
        .map(|_| Listener {
            seen: Vec::new(),
            missed: 0,
        })
        .collect();
    let e = sim::run(&s, &mut a, &mut |_| {}).unwrap_err();
    assert_eq!(e.field(), Some("faults[0].kind"));
    assert!(e.to_string().contains("flight sil"), "{e}");
}
