//! Communication between the vehicles (thesis 2.3, 3.2.6, 4.1.2) and the scenario-level
//! coordination settings the autopilots read: strategy, formation, planner, schedule.
//!
//! # Packets and links
//!
//! After each control step `k` the runner asks every autopilot for its outgoing [`Packet`]
//! ([`crate::Autopilot::packet`]): sender id, time stamp (control step and time), state and the
//! position MPC's predicted x-y trajectory. For the **decentralized** and **distributed**
//! strategies the packet travels on one link per ordered pair (sender, receiver) with a delay of
//! `t_z = delay_steps` control steps, optionally jittered by a uniform integer in
//! `[−jitter_steps, jitter_steps]` (the delay never drops below 1 step) and lost with probability
//! `loss_probability`: a packet sent after step `k` is delivered at the start of step `k + t_z`, so
//! at step `k` a receiver sees `x_{j, k − t_z}` as in 4.1.2. The receiver keeps, per peer, the
//! delivered packet with the newest stamp (out-of-order arrivals with jitter do not overwrite a
//! newer one; after a loss the older packet stays and its measured delay grows). These latest
//! packets are what [`crate::Observation::peers`] holds (peers that never delivered are absent).
//! Random draws come from one `SmallRng` seeded from the scenario seed: runs repeat exactly.
//!
//! For the **centralized** strategy (2.3.1) the runner instead hands every vehicle the *current*
//! state of every other vehicle (zero delay), stamped with the current step, with the prediction
//! of that vehicle's latest packet (computed one step earlier: its entry 0 is `x_{k | k−1}`, not
//! `x_{k+1 | k}`; the agent reads only the state). A zero-delay distributed strategy would give
//! the same formation positions: the prediction index p = t_z = 0 is the current state
//! (`docs/deviations.md`, N7). `none` passes no peers.

use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// Capacity of a packet's shared prediction (the position MPC horizon T = 20 of Table 4.1).
pub const PREDICTION_CAPACITY: usize = 20;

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

/// Which prediction entry compensates a measured delay of `t_z` steps (4.1.2, Fig. 4.5).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PredictionIndex {
    /// p = t_z (3.2.6; default).
    #[default]
    Delay,
    /// p = t_z − 1.
    DelayMinusOne,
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
    pub prediction_index: PredictionIndex,
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self {
            strategy: Strategy::None,
            delay_steps: default_delay(),
            jitter_steps: 0,
            loss_probability: 0.0,
            prediction_index: PredictionIndex::Delay,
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
            prediction_index: PredictionIndex::Delay,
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
    let s = (std::f64::consts::PI / n as f64).sin();
    (0..n)
        .map(|i| {
            (0..n)
                .map(|j| {
                    if i == j {
                        0.0
                    } else {
                        let k = i.abs_diff(j) as f64;
                        side * (std::f64::consts::PI * k / n as f64).sin() / s
                    }
                })
                .collect()
        })
        .collect()
}

/// The simulated links of a run (see the module docs).
#[derive(Clone, Debug)]
pub struct Network {
    config: NetworkConfig,
    n: usize,
    rng: SmallRng,
    /// (delivery step, receiver, packet), in send order.
    in_flight: Vec<(u64, usize, Packet)>,
    /// `latest[receiver][sender]`.
    latest: Vec<Vec<Option<Packet>>>,
    /// Packets lost so far.
    lost: usize,
    /// Packets delivered so far.
    delivered: usize,
    /// The scenario's network faults ([`crate::faults`]).
    faults: Vec<crate::Fault>,
    /// Packets a vanished vehicle did not send.
    withheld: usize,
}

impl Network {
    /// Links between `n` vehicles, seeded from the scenario seed.
    pub fn new(config: NetworkConfig, n: usize, seed: u64) -> Self {
        let stream = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0x6E65_7477_6F72_6B00;
        Self {
            config,
            n,
            rng: SmallRng::seed_from_u64(stream),
            in_flight: Vec::new(),
            latest: vec![vec![None; n]; n],
            lost: 0,
            delivered: 0,
            faults: Vec::new(),
            withheld: 0,
        }
    }

    /// The same links with the network faults of `faults` (`delay_spike`, `packet_loss`,
    /// `reordering`, `peer_vanish`; the others are ignored here), judged at each packet's send
    /// time.
    pub fn with_faults(mut self, faults: &[crate::Fault]) -> Self {
        use crate::FaultKind::*;
        self.faults = faults
            .iter()
            .filter(|f| {
                matches!(
                    f.kind,
                    DelaySpike { .. } | PacketLoss { .. } | Reordering { .. } | PeerVanish
                )
            })
            .copied()
            .collect();
        self
    }

    /// Sends `packet` (sent after step `packet.step`) to every other vehicle.
    pub fn send(&mut self, packet: Packet) {
        if !matches!(
            self.config.strategy,
            Strategy::Decentralized | Strategy::Distributed
        ) {
            return;
        }
        // The sender's faults at the send time: (vanished, extra loss, delay override, spread).
        let (mut vanished, mut loss, mut spike, mut spread) = (false, 0.0f64, None, 0u32);
        for kind in crate::faults::active(&self.faults, packet.sender, packet.t) {
            match *kind {
                crate::FaultKind::PeerVanish => vanished = true,
                crate::FaultKind::PacketLoss { probability } => loss = loss.max(probability),
                crate::FaultKind::DelaySpike { steps } => {
                    spike = Some(spike.map_or(steps, |s: u32| s.max(steps)))
                }
                crate::FaultKind::Reordering { steps } => spread = spread.max(steps),
                _ => {}
            }
        }
        if vanished {
            self.withheld += 1;
            return;
        }
        for receiver in 0..self.n {
            if receiver == packet.sender {
                continue;
            }
            if self.config.loss_probability > 0.0
                && self.rng.random::<f64>() < self.config.loss_probability
            {
                self.lost += 1;
                continue;
            }
            if loss > 0.0 && self.rng.random::<f64>() < loss {
                self.lost += 1;
                continue;
            }
            let jitter = if self.config.jitter_steps > 0 {
                let j = self.config.jitter_steps as i64;
                self.rng.random_range(-j..=j)
            } else {
                0
            };
            let base = spike.unwrap_or(self.config.delay_steps) as i64;
            let extra = if spread > 0 {
                self.rng.random_range(0..=spread as i64)
            } else {
                0
            };
            let delay = (base + jitter + extra).max(1) as u64;
            self.in_flight.push((packet.step + delay, receiver, packet));
        }
    }

    /// Delivers every packet due at or before `step`.
    pub fn deliver(&mut self, step: u64) {
        let latest = &mut self.latest;
        let mut delivered = 0;
        self.in_flight.retain(|(due, receiver, packet)| {
            if *due > step {
                return true;
            }
            let slot = &mut latest[*receiver][packet.sender];
            if slot.is_none_or(|p| p.step < packet.step) {
                *slot = Some(*packet);
            }
            delivered += 1;
            false
        });
        self.delivered += delivered;
    }

    /// The newest delivered packet of each peer of `receiver`, by sender index.
    pub fn peers(&self, receiver: usize) -> Vec<Packet> {
        self.latest[receiver].iter().flatten().copied().collect()
    }

    /// Packets lost so far (all links).
    pub fn lost(&self) -> usize {
        self.lost
    }

    /// Packets delivered so far (all links).
    pub fn delivered(&self) -> usize {
        self.delivered
    }

    /// Packets not sent because their sender had vanished (`peer_vanish`).
    pub fn withheld(&self) -> usize {
        self.withheld
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn packet(sender: usize, step: u64) -> Packet {
        let mut s = model::State::zeros();
        s[0] = step as f64;
        Packet::new(sender, step, step as f64 * 0.025, s)
    }

    fn config(delay: u32) -> NetworkConfig {
        NetworkConfig {
            strategy: Strategy::Distributed,
            delay_steps: delay,
            ..NetworkConfig::default()
        }
    }

    #[test]
    fn a_packet_arrives_after_exactly_the_delay() {
        let mut net = Network::new(config(5), 3, 0);
        for k in 0..20u64 {
            net.deliver(k);
            let peers = net.peers(0);
            if k < 5 {
                assert!(peers.is_empty());
            } else {
                assert_eq!(peers.len(), 2);
                assert!(peers.iter().all(|p| p.step == k - 5));
            }
            for sender in 0..3 {
                net.send(packet(sender, k));
            }
        }
        assert!(net.peers(1).iter().all(|p| p.sender != 1));
    }

    #[test]
    fn loss_and_jitter_are_deterministic_and_keep_the_newest() {
        let run = |seed| {
            let mut net = Network::new(
                NetworkConfig {
                    jitter_steps: 3,
                    loss_probability: 0.3,
                    ..config(5)
                },
                2,
                seed,
            );
            let mut seen = Vec::new();
            let mut newest = 0;
            for k in 0..200u64 {
                net.deliver(k);
                if let Some(p) = net.peers(1).first() {
                    assert!(p.step >= newest, "older packet replaced a newer one");
                    newest = p.step;
                    assert!(k - p.step >= 2);
                    seen.push(p.step);
                }
                net.send(packet(0, k));
            }
            (seen, net.lost())
        };
        let (a, lost) = run(7);
        assert_eq!((a.clone(), lost), run(7));
        assert!(lost > 30 && lost < 90, "lost {lost}");
        assert_ne!(a, run(8).0);
    }

    #[test]
    fn regular_triangle_and_square() {
        let d = regular_polygon_distances(3, 2.0);
        assert!((d[0][1] - 2.0).abs() < 1e-12 && (d[0][2] - 2.0).abs() < 1e-12);
        let d = regular_polygon_distances(4, 1.0);
        assert!((d[0][1] - 1.0).abs() < 1e-12);
        assert!((d[0][2] - 2f64.sqrt()).abs() < 1e-12);
        assert_eq!(d[1][1], 0.0);
    }
}
