//! The comm task (thesis 3.7: the UDP read and write threads, priorities 33 and 32 of Table
//! 3.14): one signed MAVLink 2 link ([`link::UdpLink`]) to the peers and the positioning system.
//!
//! * out: each prediction of the control task, as `QUAD_PEER_STATE` with our state, to every
//!   peer (at the control rate);
//! * in: the peers' `QUAD_PEER_STATE` → [`PeerState`]; `QUAD_ANCHOR_RANGES` → a ranges
//!   [`PositionFix`] (anchor positions from the scenario's UWB layout); `ATT_POS_MOCAP` /
//!   `VISION_POSITION_ESTIMATE` → a position [`PositionFix`].
//!
//! Frames that are unsigned, replayed, too old, truncated or malformed never leave the codec:
//! they are counted by reason in the report (`link_drop_*`), and nothing else happens.
//!
//! Times on the wire (`time_usec`) are UNIX time, the clock the vehicles share; the topics'
//! stamps are this machine's `CLOCK_MONOTONIC` ([`ClockPair`] converts). A received time more
//! than [`WIRE_TIME_LEAD_NS`] ahead of ours or [`WIRE_TIME_AGE_NS`] behind it is implausible
//! (an unsynchronised clock, a corrupted or rogue sender): such a peer state is dropped
//! (`peer_packets_bad_time`: its prediction would be flown at the wrong delay, and one from
//! the far future would outrank every later packet of that peer), anchor ranges are stamped
//! on receipt instead (`anchor_ranges_restamped`: a range is still a range).
//!
//! With a ground link in the plan, the same loop also serves it ([`super::ground_link`]): telemetry
//! to the stations, their commands, targets and parameters in.

use std::net::SocketAddr;
use std::time::Duration;

use link::{Inbound, Link, LinkConfig, UdpLink};
use nalgebra::{Vector3, Vector4};

use super::{Fault, Plan, TaskError, TaskKind, TaskReport};
use crate::rt::{ClockPair, now_ns, priority};
use crate::topics::{PeerState, PositionFix, Prediction, Stamp, Trajectory};

/// Link id of the vehicle-to-vehicle link in the signatures (docs/link.md).
pub const PEER_LINK_ID: u8 = 1;

/// How far ahead of this machine's clock a received wire time may be \[ns\]: the clocks'
/// synchronisation error (chrony on a LAN: well under 1 ms).
pub const WIRE_TIME_LEAD_NS: u64 = 200_000_000;
/// How far behind it \[ns\]: older data is of no use (the failsafe gives a silent peer 1 s).
pub const WIRE_TIME_AGE_NS: u64 = 1_000_000_000;

/// The monotonic instant of the received wire time `t_us` (UNIX µs), when it lies within
/// [`WIRE_TIME_AGE_NS`] before and [`WIRE_TIME_LEAD_NS`] after `clocks`' instant.
pub fn wire_time_ns(t_us: u64, clocks: &ClockPair) -> Option<u64> {
    let t = clocks.to_monotonic_ns(t_us.saturating_mul(1000))?;
    let now = clocks.monotonic_ns;
    (t <= now.saturating_add(WIRE_TIME_LEAD_NS) && t.saturating_add(WIRE_TIME_AGE_NS) >= now)
        .then_some(t)
}

/// Runs the comm task of `vehicle` until the flight ends.
pub fn run(plan: &Plan, vehicle: usize) -> Result<TaskReport, TaskError> {
    let super::TaskContext {
        scenario,
        params,
        config,
        node,
        mut report,
    } = super::TaskContext::new(plan, TaskKind::Comm, vehicle, priority::UDP_READ)?;
    let mut ground = super::ground_link::GroundLink::open(plan, vehicle, &node, params, config)?;
    let anchors: Vec<[f64; 3]> = scenario
        .sensors
        .uwb
        .as_ref()
        .map(|u| u.anchors.clone())
        .unwrap_or_default();
    let control_dt = scenario.control_dt();
    let mut predictions = node.subscriber::<Prediction>()?;
    let mut peers_out = node.publisher::<PeerState>()?;
    let mut fixes_out = node.publisher::<PositionFix>()?;
    let config = LinkConfig::new(plan.key()?, Plan::system_id(vehicle), 1, PEER_LINK_ID);
    let address = plan.comm_bind_address(vehicle)?;
    let mut udp = UdpLink::bind(address, Link::new(config)).map_err(|source| TaskError::Io {
        what: format!("binding {address}"),
        source,
    })?;
    let mut destinations: Vec<SocketAddr> = Vec::with_capacity(plan.comm_addresses.len());
    for j in (0..plan.comm_addresses.len()).filter(|j| *j != vehicle) {
        destinations.push(plan.comm_address(j)?);
    }
    udp.set_destinations(destinations);
    let silence_at = plan.faults.iter().find_map(|f| match f {
        Fault::Silence { vehicle: v, t } if *v == vehicle => Some(*t),
        _ => None,
    });

    // The scenario's network faults on this vehicle's packets ([`mission::faults`]): judged at the
    // send time, drawn from a generator seeded like the simulator's.
    let mut network_faults = NetworkFaults::new(&scenario, vehicle, control_dt);
    let mut seq_peer = 0u64;
    let mut seq_fix = 0u64;
    let mut step = 0u32;
    while !plan.finished() {
        predictions.wait(Duration::from_millis(2))?;
        // Packets held back by a delay spike or reordering, due now.
        while let Some(msg) = network_faults.due(now_ns()) {
            udp.send(&msg).map_err(|source| TaskError::Io {
                what: "sending to the peers".into(),
                source,
            })?;
            report.count("peer_packets_sent", 1);
        }
        let clocks = ClockPair::now();
        if let Some(p) = predictions.latest()? {
            let t = plan.flight_time(p.stamp.t_ns);
            let fate = network_faults.fate(t);
            if silence_at.is_some_and(|s| t >= s) || fate == Fate::Withheld {
                report.count("silenced", 1);
            } else if fate == Fate::Lost {
                report.count("peer_packets_lost_by_fault", 1);
                step = step.wrapping_add(1);
            } else {
                let mut out = link::PeerState {
                    sender: Plan::system_id(vehicle),
                    t_us: clocks.to_unix_ns(p.stamp.t_ns) / 1000,
                    step,
                    state: p.state,
                    prediction: [[0.0; 2]; link::messages::PREDICTION_POINTS],
                    len: 0,
                };
                for (dst, src) in out.prediction.iter_mut().zip(p.trajectory.valid()) {
                    *dst = [src[0], src[2]];
                    out.len += 1;
                }
                match out.to_message() {
                    Ok(msg) => {
                        if let Fate::Delayed(by) = fate {
                            network_faults.hold(now_ns() + by, msg);
                            report.count("peer_packets_delayed_by_fault", 1);
                        } else {
                            udp.send(&msg).map_err(|source| TaskError::Io {
                                what: "sending to the peers".into(),
                                source,
                            })?;
                            report.count("peer_packets_sent", 1);
                        }
                    }
                    Err(_) => report.count("peer_packets_unsendable", 1),
                }
                step = step.wrapping_add(1);
            }
        }
        let mut publish_error = None;
        udp.poll(64, |received, _from| {
            let result = match received.inbound {
                Inbound::Peer(p) => {
                    let sender = usize::from(p.sender).wrapping_sub(1);
                    if sender == vehicle || sender >= plan.comm_addresses.len() {
                        report.count("peer_packets_foreign", 1);
                        return;
                    }
                    report.count("peer_packets_received", 1);
                    let Some(sent_ns) = wire_time_ns(p.t_us, &clocks) else {
                        report.count("peer_packets_bad_time", 1);
                        return;
                    };
                    let m = peer_state(&p, sender, sent_ns, control_dt, seq_peer);
                    seq_peer += 1;
                    m.and_then(|m| peers_out.send(&m).map(|_| ()).map_err(TaskError::from))
                }
                Inbound::Anchors(a) => {
                    let measured_ns = wire_time_ns(a.t_us, &clocks).unwrap_or_else(|| {
                        report.count("anchor_ranges_restamped", 1);
                        now_ns()
                    });
                    let mut sample = mission::RangeSample {
                        t: measured_ns as f64 * 1e-9,
                        count: 0,
                        anchors: [Vector3::zeros(); mission::sensors::MAX_ANCHORS],
                        ranges: [0.0; mission::sensors::MAX_ANCHORS],
                    };
                    for k in 0..a.count.min(mission::sensors::MAX_ANCHORS) {
                        if let Some(anchor) = anchors.get(usize::from(a.anchor_ids[k])) {
                            sample.anchors[sample.count] = Vector3::from(*anchor);
                            sample.ranges[sample.count] = a.ranges[k];
                            sample.count += 1;
                        }
                    }
                    report.count("anchor_ranges_received", 1);
                    seq_fix += 1;
                    PositionFix::from_ranges(&sample, seq_fix)
                        .map_err(TaskError::from)
                        .and_then(|m| fixes_out.send(&m).map(|_| ()).map_err(TaskError::from))
                }
                Inbound::Fix(f) => {
                    report.count("position_fixes_received", 1);
                    let variance = f.position_variance.unwrap_or([0.01; 3]);
                    seq_fix += 1;
                    PositionFix::position(
                        Stamp::new(now_ns(), seq_fix),
                        &Vector3::from(f.position),
                        &Vector3::from(variance),
                    )
                    .map_err(TaskError::from)
                    .and_then(|m| fixes_out.send(&m).map(|_| ()).map_err(TaskError::from))
                }
                Inbound::Other(_) => {
                    report.count("other_messages", 1);
                    Ok(())
                }
            };
            if let Err(e) = result {
                report.count("inbound_invalid", 1);
                // An IPC failure ends the task (after the batch); a bad packet is only counted.
                if let TaskError::Ipc(e) = e {
                    publish_error.get_or_insert(e);
                }
            }
        })
        .map_err(|source| TaskError::Io {
            what: "reading the link".into(),
            source,
        })?;
        if let Some(e) = publish_error {
            return Err(e.into());
        }
        // The ground link comes up with the flight (before its epoch no sensor task would
        // answer a command).
        if let Some(g) = ground.as_mut()
            && plan.flight_time(crate::rt::now_ns()) >= 0.0
        {
            g.serve(&mut report)?;
        }
    }
    if let Some(g) = &ground {
        g.finish(&mut report);
    }
    let counters = udp.link().counters();
    report.count("link_dropped_total", counters.dropped());
    for (reason, n) in counters.by_reason() {
        if n > 0 {
            report.count(&format!("link_drop_{reason}"), n);
        }
    }
    Ok(report)
}

/// A received peer packet, sent at the monotonic instant `sent_ns` ([`wire_time_ns`]), as the
/// catalogue's [`PeerState`]: the prediction's velocities are the points' differences (the
/// wire carries positions only, docs/link.md).
fn peer_state(
    p: &link::PeerState,
    sender: usize,
    sent_ns: u64,
    control_dt: f64,
    seq: u64,
) -> Result<PeerState, TaskError> {
    let n = p.len.min(p.prediction.len());
    let mut points = [Vector4::zeros(); link::messages::PREDICTION_POINTS];
    for k in 0..n {
        let [x, y] = p.prediction[k];
        let (px, py) = if k == 0 {
            (p.state[0], p.state[1])
        } else {
            (p.prediction[k - 1][0], p.prediction[k - 1][1])
        };
        points[k] = Vector4::new(x, (x - px) / control_dt, y, (y - py) / control_dt);
    }
    let trajectory = Trajectory::from_xy((control_dt * 1e9) as u64, &points[..n])?;
    let m = PeerState {
        stamp: Stamp::now(seq),
        sender_t_ns: sent_ns,
        sender: sender as u32,
        reserved: [0; 4],
        state: p.state,
        prediction: trajectory,
    };
    crate::topics::Topic::validate(&m)?;
    Ok(m)
}

/// What a network fault does to one outgoing packet.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Fate {
    /// Sent now.
    Sent,
    /// Not sent: the vehicle vanished (`peer_vanish`).
    Withheld,
    /// Lost (`packet_loss`).
    Lost,
    /// Sent this many ns later (`delay_spike`, `reordering`).
    Delayed(u64),
}

/// The `delay_spike`, `packet_loss`, `reordering` and `peer_vanish` faults of one vehicle's
/// comm task, with the packets they hold back.
struct NetworkFaults {
    faults: Vec<mission::Fault>,
    vehicle: usize,
    control_dt_ns: u64,
    rng: rand::rngs::SmallRng,
    held: Vec<(u64, link::MavMessage)>,
}

impl NetworkFaults {
    fn new(scenario: &mission::Scenario, vehicle: usize, control_dt: f64) -> Self {
        use rand::SeedableRng;
        Self {
            faults: scenario.faults.clone(),
            vehicle,
            control_dt_ns: (control_dt * 1e9).round() as u64,
            rng: rand::rngs::SmallRng::seed_from_u64(
                scenario.seed ^ (0x636F_6D6D_0000_0000 + vehicle as u64),
            ),
            held: Vec::new(),
        }
    }

    /// The fate of a packet sent at flight time `t`. A link already takes about one control
    /// step, so a spike to `steps` holds the packet `steps - 1` more.
    fn fate(&mut self, t: f64) -> Fate {
        use mission::FaultKind;
        use rand::Rng;
        let mut fate = Fate::Sent;
        for kind in mission::faults::active(&self.faults, self.vehicle, t) {
            match *kind {
                FaultKind::PeerVanish => return Fate::Withheld,
                FaultKind::PacketLoss { probability } if self.rng.random::<f64>() < probability => {
                    return Fate::Lost;
                }
                FaultKind::DelaySpike { steps } => {
                    fate = Fate::Delayed(u64::from(steps.saturating_sub(1)) * self.control_dt_ns)
                }
                FaultKind::Reordering { steps } => {
                    let extra = self.rng.random_range(0..=u64::from(steps));
                    fate = Fate::Delayed(extra * self.control_dt_ns)
                }
                _ => {}
            }
        }
        fate
    }

    /// Holds `msg` until `release_ns`.
    fn hold(&mut self, release_ns: u64, msg: link::MavMessage) {
        // At most a second of packets: the oldest go first when a fault holds more.
        if self.held.len() >= 64 {
            self.held.remove(0);
        }
        self.held.push((release_ns, msg));
    }

    /// A held packet due at `now_ns`, the earliest first.
    fn due(&mut self, now_ns: u64) -> Option<link::MavMessage> {
        let (index, _) = self
            .held
            .iter()
            .enumerate()
            .filter(|(_, (release, _))| *release <= now_ns)
            .min_by_key(|(_, (release, _))| *release)?;
        Some(self.held.remove(index).1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Vehicle B booted 1000 s after vehicle A: their monotonic clocks differ by that, their
    /// system clocks agree.
    const A: ClockPair = ClockPair {
        monotonic_ns: 2_000_000_000_000,
        unix_ns: 1_780_000_000_000_000_000,
    };
    const B: ClockPair = ClockPair {
        monotonic_ns: 1_000_000_000_000,
        unix_ns: A.unix_ns,
    };

    #[test]
    fn a_wire_time_is_the_same_instant_on_both_vehicles() {
        // A sends the state of 40 ms ago; B receives it at the same instant.
        let sent_on_a = A.monotonic_ns - 40_000_000;
        let t_us = A.to_unix_ns(sent_on_a) / 1000;
        let on_b = wire_time_ns(t_us, &B).expect("plausible");
        assert_eq!(B.monotonic_ns - on_b, 40_000_000);
        // The raw monotonic stamp (as sent before) is 1000 s away on B: refused.
        assert_eq!(wire_time_ns(sent_on_a / 1000, &B), None);
    }

    #[test]
    fn implausible_wire_times_are_refused() {
        let now_us = B.unix_ns / 1000;
        assert!(wire_time_ns(now_us + 150_000, &B).is_some()); // 0.15 s ahead
        assert_eq!(wire_time_ns(now_us + 250_000, &B), None); // 0.25 s ahead
        assert!(wire_time_ns(now_us - 900_000, &B).is_some()); // 0.9 s old
        assert_eq!(wire_time_ns(now_us - 1_100_000, &B), None); // 1.1 s old
        assert_eq!(wire_time_ns(u64::MAX, &B), None);
        assert_eq!(wire_time_ns(0, &B), None); // before the boot
    }

    #[test]
    fn the_clocks_read_together_convert_both_ways() {
        let clocks = ClockPair::now();
        assert!(clocks.unix_ns > 1_600_000_000_000_000_000, "{clocks:?}");
        let later = clocks.monotonic_ns + 123_456_789;
        assert_eq!(
            clocks.to_monotonic_ns(clocks.to_unix_ns(later)),
            Some(later)
        );
    }
}
