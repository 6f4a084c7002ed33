//! The simulated links between the vehicles (thesis 2.3, 3.2.6, 4.1.2); the packet and the
//! coordination settings they carry are [`mission::coordination`]'s.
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

pub use mission::coordination::*;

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
