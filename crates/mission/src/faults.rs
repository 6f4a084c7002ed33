//! Fault injection: the `[[faults]]` of a scenario file, each a [`FaultKind`] on one vehicle
//! during `[start, start + duration)`. The same list acts on the in-process runner
//! (`sim::run`) and on `flight sil`:
//!
//! | kind | fields | acts in | what happens |
//! |---|---|---|---|
//! | `imu_nan` | | `sim::World` | every IMU sample reads NaN (gyro and accelerometer) |
//! | `imu_dropout` | | `sim::World` | no IMU samples |
//! | `accel_saturation` | | `sim::World` | every accelerometer axis reads its range limit (±`accel_range_g`) with the sign of the true value, flagged saturated |
//! | `uwb_outliers` | `magnitude` \[m\] (default 2) | `sim::World` | every fix has one range (cycling through the anchors) longer by `magnitude` |
//! | `fix_loss` | | `sim::World` | no UWB fixes |
//! | `delay_spike` | `steps` (default 30) | `sim::Network` / comm task | the vehicle's packets take `steps` control steps |
//! | `packet_loss` | `probability` (default 0.5) | `sim::Network` / comm task | each packet of the vehicle is lost with `probability` |
//! | `reordering` | `steps` (default 5) | `sim::Network` / comm task | each packet of the vehicle takes up to `steps` extra steps (uniform), so they arrive out of order |
//! | `peer_vanish` | | `sim::Network` / comm task | the vehicle sends nothing |
//! | `motor_loss` | `motor` (0–3), `thrust_factor` (default 0.7) | `sim::Plant` | that motor gives `thrust_factor` of its thrust (and torque) |
//! | `deadline_misses` | | `sim::run` / control task | every control step of the window misses its deadline: the previous command is held ([`crate::Autopilot::missed_deadline`]) |
//! | `task_kill` | `restart_after` \[s\] (optional) | `flight sil` only | the vehicle's control process is killed (SIGKILL), and restarted after `restart_after` |
//!
//! `duration` defaults to the rest of the run. Random choices (loss, reordering) draw from the
//! network's seeded generator, so a run stays deterministic.

use serde::Deserialize;

/// Default `uwb_outliers.magnitude` \[m\].
pub const DEFAULT_OUTLIER_MAGNITUDE: f64 = 2.0;
/// Default `delay_spike.steps` (the spike to 30 steps).
pub const DEFAULT_DELAY_SPIKE_STEPS: u32 = 30;
/// Default `packet_loss.probability`.
pub const DEFAULT_LOSS_PROBABILITY: f64 = 0.5;
/// Default `reordering.steps`.
pub const DEFAULT_REORDER_STEPS: u32 = 5;
/// Default `motor_loss.thrust_factor` (one motor losing 30 %).
pub const DEFAULT_THRUST_FACTOR: f64 = 0.7;

/// What goes wrong (module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FaultKind {
    /// IMU samples read NaN.
    ImuNan,
    /// No IMU samples.
    ImuDropout,
    /// The accelerometer reads its range limit on every axis.
    AccelSaturation,
    /// One range of every fix is `magnitude` too long \[m\].
    UwbOutliers {
        /// Added to one range \[m\].
        magnitude: f64,
    },
    /// No UWB fixes.
    FixLoss,
    /// The vehicle's packets take `steps` control steps.
    DelaySpike {
        /// Delay \[control steps\].
        steps: u32,
    },
    /// Each packet of the vehicle is lost with `probability`.
    PacketLoss {
        /// Loss probability in \[0, 1\].
        probability: f64,
    },
    /// Each packet takes up to `steps` extra control steps.
    Reordering {
        /// Largest extra delay \[control steps\].
        steps: u32,
    },
    /// The vehicle sends nothing.
    PeerVanish,
    /// One motor gives `thrust_factor` of its thrust.
    MotorLoss {
        /// Motor index 0–3.
        motor: usize,
        /// Fraction of the thrust left, in (0, 1\].
        thrust_factor: f64,
    },
    /// Every control step misses its deadline (the previous command is held).
    DeadlineMisses,
    /// The control process is killed (SIL only), restarted after `restart_after` \[s\].
    TaskKill {
        /// Restart delay \[s\], or never.
        restart_after: Option<f64>,
    },
}

impl FaultKind {
    /// The name used in scenario files.
    pub fn name(&self) -> &'static str {
        match self {
            FaultKind::ImuNan => "imu_nan",
            FaultKind::ImuDropout => "imu_dropout",
            FaultKind::AccelSaturation => "accel_saturation",
            FaultKind::UwbOutliers { .. } => "uwb_outliers",
            FaultKind::FixLoss => "fix_loss",
            FaultKind::DelaySpike { .. } => "delay_spike",
            FaultKind::PacketLoss { .. } => "packet_loss",
            FaultKind::Reordering { .. } => "reordering",
            FaultKind::PeerVanish => "peer_vanish",
            FaultKind::MotorLoss { .. } => "motor_loss",
            FaultKind::DeadlineMisses => "deadline_misses",
            FaultKind::TaskKill { .. } => "task_kill",
        }
    }

    /// Every kind's name, in the order of the module docs.
    pub const NAMES: [&'static str; 12] = [
        "imu_nan",
        "imu_dropout",
        "accel_saturation",
        "uwb_outliers",
        "fix_loss",
        "delay_spike",
        "packet_loss",
        "reordering",
        "peer_vanish",
        "motor_loss",
        "deadline_misses",
        "task_kill",
    ];
}

/// One injected fault.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fault {
    /// What goes wrong.
    pub kind: FaultKind,
    /// Index of the vehicle.
    pub vehicle: usize,
    /// Start \[s\].
    pub start: f64,
    /// Length \[s\] (`f64::INFINITY`: the rest of the run).
    pub duration: f64,
}

impl Fault {
    /// Whether the fault acts on `vehicle` at `t`.
    pub fn active(&self, vehicle: usize, t: f64) -> bool {
        // The same tolerance as the scenario's other windows, so a fault starting at a sample
        // instant covers that sample.
        const EPS: f64 = 1e-9;
        self.vehicle == vehicle && t + EPS >= self.start && t + EPS < self.start + self.duration
    }

    /// End of the window \[s\].
    pub fn end(&self) -> f64 {
        self.start + self.duration
    }
}

/// The faults of `vehicle` active at `t`, from `faults`.
pub fn active(faults: &[Fault], vehicle: usize, t: f64) -> impl Iterator<Item = &FaultKind> {
    faults
        .iter()
        .filter(move |f| f.active(vehicle, t))
        .map(|f| &f.kind)
}

/// The scenario file's `[[faults]]` entry.
#[derive(Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawFault {
    kind: String,
    vehicle: usize,
    #[serde(default)]
    start: f64,
    duration: Option<f64>,
    magnitude: Option<f64>,
    steps: Option<u32>,
    probability: Option<f64>,
    motor: Option<usize>,
    thrust_factor: Option<f64>,
    restart_after: Option<f64>,
}

/// The keys of a `[[faults]]` entry (for the scenario schema).
pub(crate) const RAW_KEYS: [&str; 10] = [
    "kind",
    "vehicle",
    "start",
    "duration",
    "magnitude",
    "steps",
    "probability",
    "motor",
    "thrust_factor",
    "restart_after",
];

impl RawFault {
    /// The validated fault `faults[index]` of a scenario with `vehicles` vehicles; errors name
    /// the field (`faults[2].motor`) and say what is wrong.
    pub(crate) fn validate(
        &self,
        index: usize,
        vehicles: usize,
    ) -> Result<Fault, (String, String)> {
        let field = |name: &str| format!("faults[{index}].{name}");
        let bad = |name: &str, message: String| Err((field(name), message));
        if self.vehicle >= vehicles {
            return bad(
                "vehicle",
                format!(
                    "is {} but the scenario has {vehicles} vehicle(s)",
                    self.vehicle
                ),
            );
        }
        if !(self.start.is_finite() && self.start >= 0.0) {
            return bad(
                "start",
                format!("must be finite and ≥ 0 (is {})", self.start),
            );
        }
        let duration = match self.duration {
            None => f64::INFINITY,
            Some(d) if d.is_finite() && d > 0.0 => d,
            Some(d) => return bad("duration", format!("must be finite and > 0 (is {d})")),
        };
        // Which optional fields the kind takes; any other one given is an error, so that a
        // misspelt kind's parameters are not silently ignored.
        let kind = match self.kind.as_str() {
            "imu_nan" => FaultKind::ImuNan,
            "imu_dropout" => FaultKind::ImuDropout,
            "accel_saturation" => FaultKind::AccelSaturation,
            "uwb_outliers" => FaultKind::UwbOutliers {
                magnitude: self.magnitude.unwrap_or(DEFAULT_OUTLIER_MAGNITUDE),
            },
            "fix_loss" => FaultKind::FixLoss,
            "delay_spike" => FaultKind::DelaySpike {
                steps: self.steps.unwrap_or(DEFAULT_DELAY_SPIKE_STEPS),
            },
            "packet_loss" => FaultKind::PacketLoss {
                probability: self.probability.unwrap_or(DEFAULT_LOSS_PROBABILITY),
            },
            "reordering" => FaultKind::Reordering {
                steps: self.steps.unwrap_or(DEFAULT_REORDER_STEPS),
            },
            "peer_vanish" => FaultKind::PeerVanish,
            "motor_loss" => FaultKind::MotorLoss {
                motor: match self.motor {
                    Some(m) => m,
                    None => return bad("motor", "motor_loss needs `motor` (0–3)".to_string()),
                },
                thrust_factor: self.thrust_factor.unwrap_or(DEFAULT_THRUST_FACTOR),
            },
            "deadline_misses" => FaultKind::DeadlineMisses,
            "task_kill" => FaultKind::TaskKill {
                restart_after: self.restart_after,
            },
            other => {
                return bad(
                    "kind",
                    format!(
                        "unknown fault `{other}`; one of {}",
                        FaultKind::NAMES.join(", ")
                    ),
                );
            }
        };
        let given = [
            ("magnitude", self.magnitude.is_some()),
            ("steps", self.steps.is_some()),
            ("probability", self.probability.is_some()),
            ("motor", self.motor.is_some()),
            ("thrust_factor", self.thrust_factor.is_some()),
            ("restart_after", self.restart_after.is_some()),
        ];
        let takes: &[&str] = match kind {
            FaultKind::UwbOutliers { .. } => &["magnitude"],
            FaultKind::DelaySpike { .. } | FaultKind::Reordering { .. } => &["steps"],
            FaultKind::PacketLoss { .. } => &["probability"],
            FaultKind::MotorLoss { .. } => &["motor", "thrust_factor"],
            FaultKind::TaskKill { .. } => &["restart_after"],
            _ => &[],
        };
        if let Some((name, _)) = given.iter().find(|(n, g)| *g && !takes.contains(n)) {
            return bad(name, format!("`{}` takes no `{name}`", kind.name()));
        }
        match kind {
            FaultKind::UwbOutliers { magnitude } if !(magnitude.is_finite() && magnitude > 0.0) => {
                return bad(
                    "magnitude",
                    format!("must be finite and > 0 (is {magnitude})"),
                );
            }
            FaultKind::DelaySpike { steps } | FaultKind::Reordering { steps }
                if !(1..=1000).contains(&steps) =>
            {
                return bad("steps", format!("must be in 1..=1000 (is {steps})"));
            }
            FaultKind::PacketLoss { probability } if !(0.0..=1.0).contains(&probability) => {
                return bad(
                    "probability",
                    format!("must be in [0, 1] (is {probability})"),
                );
            }
            FaultKind::MotorLoss { motor, .. } if motor > 3 => {
                return bad("motor", format!("must be 0–3 (is {motor})"));
            }
            FaultKind::MotorLoss { thrust_factor, .. }
                if !(thrust_factor > 0.0 && thrust_factor <= 1.0) =>
            {
                return bad(
                    "thrust_factor",
                    format!("must be in (0, 1] (is {thrust_factor})"),
                );
            }
            FaultKind::TaskKill {
                restart_after: Some(r),
            } if !(r.is_finite() && r > 0.0) => {
                return bad("restart_after", format!("must be finite and > 0 (is {r})"));
            }
            _ => {}
        }
        Ok(Fault {
            kind,
            vehicle: self.vehicle,
            start: self.start,
            duration,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw(kind: &str) -> RawFault {
        RawFault {
            kind: kind.to_string(),
            ..RawFault::default()
        }
    }

    #[test]
    fn every_kind_parses_with_its_defaults() {
        for name in FaultKind::NAMES {
            let mut r = raw(name);
            if name == "motor_loss" {
                r.motor = Some(2);
            }
            let f = r.validate(0, 1).unwrap();
            assert_eq!(f.kind.name(), name);
            assert_eq!(f.duration, f64::INFINITY);
        }
        let mut r = raw("motor_loss");
        r.motor = Some(1);
        assert_eq!(
            r.validate(0, 1).unwrap().kind,
            FaultKind::MotorLoss {
                motor: 1,
                thrust_factor: 0.7
            }
        );
    }

    #[test]
    fn bad_fields_are_named() {
        let field = |r: RawFault| r.validate(3, 2).unwrap_err().0;
        let mut r = raw("imu_nan");
        r.vehicle = 2;
        assert_eq!(field(r), "faults[3].vehicle");
        assert_eq!(field(raw("imu_nam")), "faults[3].kind");
        let mut r = raw("imu_nan");
        r.steps = Some(3);
        assert_eq!(field(r), "faults[3].steps");
        assert_eq!(field(raw("motor_loss")), "faults[3].motor");
        let mut r = raw("motor_loss");
        r.motor = Some(0);
        r.thrust_factor = Some(1.5);
        assert_eq!(field(r), "faults[3].thrust_factor");
        let mut r = raw("packet_loss");
        r.probability = Some(f64::NAN);
        assert_eq!(field(r), "faults[3].probability");
        let mut r = raw("fix_loss");
        r.duration = Some(0.0);
        assert_eq!(field(r), "faults[3].duration");
        let mut r = raw("fix_loss");
        r.start = -1.0;
        assert_eq!(field(r), "faults[3].start");
    }

    #[test]
    fn a_window_covers_its_start_and_not_its_end() {
        let f = Fault {
            kind: FaultKind::FixLoss,
            vehicle: 1,
            start: 3.0,
            duration: 3.0,
        };
        assert!(f.active(1, 3.0) && f.active(1, 5.999) && !f.active(1, 6.0));
        assert!(!f.active(0, 4.0) && !f.active(1, 2.9));
        assert_eq!(active(&[f], 1, 4.0).count(), 1);
    }
}
