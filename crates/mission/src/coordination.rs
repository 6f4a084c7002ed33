//! What the vehicles share and how they coordinate (thesis 2.3, 3.2.6): the [`Packet`] one
//! vehicle sends its peers each control step, and the scenario-level settings every autopilot
//! reads: strategy, links, formation, planner, schedule, obstacles ([`Coordination`]).
//!
//! How packets travel (delay, jitter, loss, the centralized strategy's current states) is the
//! world's: `sim::network` in simulation, the comm task's links on board.

use planner::PredictionShift;
use serde::{Deserialize, Serialize};

/// Capacity of a packet's shared prediction: the planner's horizon (the position MPC horizon
/// T = 20 of Table 4.1), the one prediction length of the stack (the MAVLink dialect's array,
/// `link::messages::PREDICTION_POINTS`, is checked against it at compile time in `onboard`).
pub const PREDICTION_CAPACITY: usize = planner::HORIZON;

/// What one vehicle tells the others each control step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Packet {
    /// Index of the sending vehicle.
    pub sender: usize,
    /// Control step `k` at which `state` was sampled and `prediction` computed.
    pub step: u64,
    /// Time of that step \[s\].
    pub t: f64,
    /// The sender's state (its estimate; the true state for now).
    pub state: model::State,
    /// Predicted `[x, v_x, y, v_y]` at steps `k + 1 … k + len` (position MPC, (3.64)).
    pub prediction: [[f64; 4]; PREDICTION_CAPACITY],
    /// Number of valid entries of `prediction` (0 = no prediction shared).
    pub len: usize,
}

impl Packet {
    /// A packet with a state and no prediction.
    pub fn new(sender: usize, step: u64, t: f64, state: model::State) -> Self {
        Self {
            sender,
            step,
            t,
            state,
            prediction: [[0.0; 4]; PREDICTION_CAPACITY],
            len: 0,
        }
    }

    /// The valid part of the prediction.
    pub fn predicted(&self) -> &[[f64; 4]] {
        &self.prediction[..self.len.min(PREDICTION_CAPACITY)]
    }
}

/// How the vehicles share information (thesis 2.3).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Strategy {
    /// No communication: no peers (default).
    #[default]
    None,
    /// Delayed states only (2.3.2).
    Decentralized,
    /// Delayed states and predictions; the receiver picks the prediction matching the delay (2.3.3, 3.2.6).
    Distributed,
    /// Current states of all vehicles, zero delay (2.3.1).
    Centralized,
}

fn default_delay() -> u32 {
    5
}

/// `[network]` of a scenario.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetworkConfig {
    /// Strategy, default `none`.
    pub strategy: Strategy,
    /// Link delay t_z \[control steps\], default 5 (4.1.2); ≥ 1 for decentralized / distributed.
    #[serde(default = "default_delay")]
    pub delay_steps: u32,
    /// Jitter \[control steps\]: each packet's delay is `delay_steps + U{−j … j}`, at least 1. Default 0.
    pub jitter_steps: u32,
    /// Probability that a packet is lost on a link, in `[0, 1)`. Default 0.
    pub loss_probability: f64,
    /// Prediction index rule of the distributed strategy, default `delay`.
    pub prediction_index: PredictionShift,
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self {
            strategy: Strategy::None,
            delay_steps: default_delay(),
            jitter_steps: 0,
            loss_probability: 0.0,
            prediction_index: PredictionShift::Delay,
        }
    }
}

impl NetworkConfig {
    /// Checks the values; errors name the field path.
    pub fn check(&self) -> Result<(), (String, String)> {
        if matches!(
            self.strategy,
            Strategy::Decentralized | Strategy::Distributed
        ) && self.delay_steps == 0
        {
            return Err((
                "network.delay_steps".to_string(),
                "must be ≥ 1 for the decentralized and distributed strategies (a packet sent \
                 after step k arrives at step k + delay_steps)"
                    .to_string(),
            ));
        }
        if self.jitter_steps > 1000 || self.delay_steps > 100_000 {
            return Err((
                "network.delay_steps".to_string(),
                "delay_steps ≤ 100000 and jitter_steps ≤ 1000".to_string(),
            ));
        }
        if !(self.loss_probability >= 0.0 && self.loss_probability < 1.0) {
            return Err((
                "network.loss_probability".to_string(),
                format!("must be in [0, 1) (is {})", self.loss_probability),
            ));
        }
        Ok(())
    }
}

/// `[planner]` of a scenario: planner options the autopilot applies.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerConfig {
    /// Ramp the target reference (3.68). Default false (existing scenarios fly steps).
    pub ramp: bool,
    /// Ramp step α \[m\], default 0.2 (4.1.4).
    pub ramp_step: f64,
    /// Inner avoidance circle r_obs \[m\] around obstacles and peers (3.3.2); default 0.5.
    pub r_obs: f64,
    /// Outer circle r_obs,lim \[m\] where avoidance starts; default 0.8.
    pub r_obs_lim: f64,
    /// Step α of the temporary reference around the circle \[m\]; default 0.1 (with 0.2 the
    /// MPC-flown agent cut into the critical region by up to 0.08 m).
    pub avoidance_step: f64,
    /// Margin \[m\] between the critical region r_obs and the circle the temporary reference
    /// runs on (r_obs + margin); default 0 (the thesis: the trajectory on r_obs). A vehicle
    /// tracks that circle only as well as it knows where it is and as its load lets it: the
    /// payload's flagship on estimates cut up to 5 cm into r_obs with no margin
    /// (`docs/deviations.md` T9). r_obs + margin must stay below r_obs,lim.
    pub avoidance_margin: f64,
}

impl PlannerConfig {
    /// Defaults: no ramp, α = 0.2 m, r_obs = 0.5 m, r_obs,lim = 0.8 m (`docs/deviations.md`, P7),
    /// no avoidance margin.
    pub const DEFAULT: PlannerConfig = PlannerConfig {
        ramp: false,
        ramp_step: 0.2,
        r_obs: 0.5,
        r_obs_lim: 0.8,
        avoidance_step: 0.1,
        avoidance_margin: 0.0,
    };
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// How the reference schedule advances (`[schedule]`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Advance {
    /// Each reference holds from its `t` (default).
    #[default]
    Time,
    /// Reference set `m + 1` (entry `m + 1` of every vehicle) is given once every vehicle is within
    /// `vicinity` (x-y) of its entry `m` and the entry's `t` has passed (4.1.2).
    OnArrival,
}

/// `[schedule]` of a scenario.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScheduleConfig {
    /// Time- or arrival-driven.
    pub advance: Advance,
    /// Arrival radius \[m\] (x-y), default 0.02 (4.1.2); also the TOA vicinity of the metrics.
    pub vicinity: f64,
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        Self {
            advance: Advance::Time,
            vicinity: 0.02,
        }
    }
}

/// Scenario-level coordination settings, handed to every autopilot in [`crate::Observation`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Coordination {
    /// The links.
    pub network: NetworkConfig,
    /// Desired pair distances d_ij \[m\] (N × N, symmetric, 0 = unconstrained), when the scenario
    /// has a `[formation]`.
    pub formation: Option<Vec<Vec<f64>>>,
    /// Planner options.
    pub planner: PlannerConfig,
    /// Schedule.
    pub schedule: ScheduleConfig,
    /// Static obstacles (x-y points, `[[obstacles]]`), avoided by OCA (3.3.2) at r_obs.
    pub obstacles: Vec<[f64; 2]>,
}

impl Coordination {
    /// No network, no formation, no ramp, time schedule.
    pub const NONE: Coordination = Coordination {
        network: NetworkConfig {
            strategy: Strategy::None,
            delay_steps: 5,
            jitter_steps: 0,
            loss_probability: 0.0,
            prediction_index: PredictionShift::Delay,
        },
        formation: None,
        planner: PlannerConfig::DEFAULT,
        schedule: ScheduleConfig {
            advance: Advance::Time,
            vicinity: 0.02,
        },
        obstacles: Vec::new(),
    };
}

/// Pair distances of a regular N-gon with side `side`, vehicles in order around it.
pub fn regular_polygon_distances(n: usize, side: f64) -> Vec<Vec<f64>> {
    let s = (core::f64::consts::PI / n as f64).sin();
    (0..n)
        .map(|i| {
            (0..n)
                .map(|j| {
                    if i == j {
                        0.0
                    } else {
                        let k = i.abs_diff(j) as f64;
                        side * (core::f64::consts::PI * k / n as f64).sin() / s
                    }
                })
                .collect()
        })
        .collect()
}
