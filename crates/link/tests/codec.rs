//! The codec: round trips, signing, replay protection, drops and their counters.

mod common;

use common::{key, link, other_key, payload, raw_frame, t0};
use link::dialect::{
    COMMAND_LONG_DATA, HEARTBEAT_DATA, MavCmd, MavMessage, QUAD_PEER_STATE_DATA, QUAD_PEER_STATE_ID,
};
use link::{
    AnchorRanges, DropReason, FixSource, Inbound, Link, LinkConfig, PeerState, PositionFix,
    SigningTime, ValueError, WorldConvention,
};
use proptest::prelude::*;
use std::time::Duration;

fn peer_state() -> PeerState {
    let mut prediction = [[0.0; 2]; 20];
    for (k, p) in prediction.iter_mut().enumerate() {
        *p = [0.25 * k as f64, -0.5 * k as f64];
    }
    PeerState {
        sender: 3,
        t_us: 1_234_567_890,
        step: 4711,
        state: [
            1.5, -2.25, 3.0, 0.5, -0.125, 0.0, 0.015625, -0.03125, 1.0, 0.5, 0.25, -0.75,
        ],
        prediction,
        len: 20,
    }
}

/// Sender: system 3 on link 0; receiver: system 1.
fn pair() -> (Link, Link) {
    (link(3, 0), link(1, 0))
}

#[test]
fn peer_state_round_trip() {
    let (mut tx, mut rx) = pair();
    let p = peer_state();
    let f = tx.encode_at(&p.to_message().unwrap(), t0());
    assert_eq!(
        f.as_bytes().len(),
        10 + 221 + 2 + 13,
        "full payload, signed"
    );
    let r = rx.receive_at(f.as_bytes(), t0()).unwrap();
    assert_eq!(r.header.system_id, 3);
    assert_eq!(r.signature.unwrap().timestamp, t0());
    assert_eq!(r.inbound, Inbound::Peer(p));
    // A shorter prediction: entries past len stay zero, and the payload is shorter on the wire.
    let mut short = p;
    short.len = 3;
    for k in 3..20 {
        short.prediction[k] = [0.0; 2];
    }
    let f = tx.encode_at(&short.to_message().unwrap(), t0());
    let r = rx.receive_at(f.as_bytes(), t0()).unwrap();
    assert_eq!(r.inbound, Inbound::Peer(short));
    assert_eq!(rx.counters().accepted, 2);
}

#[test]
fn anchor_ranges_round_trip() {
    let (mut tx, mut rx) = pair();
    let a = AnchorRanges {
        sender: 3,
        t_us: 99,
        anchor_ids: [10, 11, 12, 513, 0, 0, 0, 0],
        ranges: [1.5, 2.25, 3.125, 0.0, 0.0, 0.0, 0.0, 0.0],
        count: 4,
    };
    let f = tx.encode_at(&a.to_message().unwrap(), t0());
    let r = rx.receive_at(f.as_bytes(), t0()).unwrap();
    assert_eq!(r.inbound, Inbound::Anchors(a));
}

#[test]
fn position_fixes_round_trip_through_ned() {
    for convention in [WorldConvention::Nwu, WorldConvention::Enu] {
        let mut tx = link(200, 1);
        let mut rx = Link::new(LinkConfig {
            convention,
            ..LinkConfig::new(key(), 1, 1, 1)
        });
        let fix = PositionFix {
            sender: 200,
            t_us: 5_000_000,
            source: FixSource::Mocap,
            position: [1.0, 2.0, 1.5],
            orientation: link::messages::quat_from_euler_zyx(0.1, -0.2, 0.3),
            position_variance: Some([0.01, 0.04, 0.0025]),
            reset_counter: 0,
        };
        for (msg, source, reset) in [
            (fix.to_mocap(convention).unwrap(), FixSource::Mocap, 0),
            (
                PositionFix {
                    reset_counter: 7,
                    ..fix
                }
                .to_vision(convention)
                .unwrap(),
                FixSource::Vision,
                7,
            ),
        ] {
            let f = tx.encode_at(&msg, t0());
            let Inbound::Fix(got) = rx.receive_at(f.as_bytes(), t0()).unwrap().inbound else {
                panic!("not a fix");
            };
            assert_eq!(got.source, source);
            assert_eq!(got.reset_counter, reset);
            assert_eq!(got.t_us, fix.t_us);
            for i in 0..3 {
                assert!((got.position[i] - fix.position[i]).abs() < 1e-6);
                let (a, b) = (
                    got.position_variance.unwrap()[i],
                    fix.position_variance.unwrap()[i],
                );
                assert!((a - b).abs() < 1e-8, "{a} {b}");
            }
            for i in 0..4 {
                assert!((got.orientation[i] - fix.orientation[i]).abs() < 1e-6);
            }
        }
        // On the wire it is NED: z down.
        let MavMessage::ATT_POS_MOCAP(d) = fix.to_mocap(convention).unwrap() else {
            unreachable!()
        };
        assert_eq!(d.z, -1.5);
        // No covariance: NaN first, and None back.
        let f = tx.encode_at(
            &PositionFix {
                position_variance: None,
                ..fix
            }
            .to_mocap(convention)
            .unwrap(),
            t0(),
        );
        let Inbound::Fix(got) = rx.receive_at(f.as_bytes(), t0()).unwrap().inbound else {
            panic!("not a fix");
        };
        assert_eq!(got.position_variance, None);
    }
}

#[test]
fn common_messages_pass_through() {
    let (mut tx, mut rx) = pair();
    let msgs = [
        MavMessage::HEARTBEAT(HEARTBEAT_DATA::DEFAULT),
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            target_system: 3,
            target_component: 1,
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            param1: 1.0,
            ..COMMAND_LONG_DATA::DEFAULT
        }),
    ];
    for m in msgs {
        let f = tx.encode_at(&m, t0());
        let r = rx.receive_at(f.as_bytes(), t0()).unwrap();
        assert_eq!(r.inbound, Inbound::Other(m));
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]
    #[test]
    fn any_f32_peer_state_round_trips(
        state in proptest::array::uniform12(-1e6f32..1e6f32),
        pts in proptest::collection::vec((-1e4f32..1e4f32, -1e4f32..1e4f32), 0..=20),
        t_us in any::<u64>(),
        step in any::<u32>(),
    ) {
        let mut p = PeerState {
            sender: 3, t_us, step,
            state: state.map(f64::from),
            prediction: [[0.0; 2]; 20],
            len: pts.len(),
        };
        for (k, (x, y)) in pts.iter().enumerate() {
            p.prediction[k] = [f64::from(*x), f64::from(*y)];
        }
        let (mut tx, mut rx) = pair();
        let f = tx.encode_at(&p.to_message().unwrap(), t0());
        prop_assert_eq!(rx.receive_at(f.as_bytes(), t0()).unwrap().inbound, Inbound::Peer(p));
    }
}

#[test]
fn signatures_interoperate_with_mavlink_core() {
    use mavlink_core::{MAVLinkV2MessageRaw, MavHeader, SigningConfig, SigningData};
    // Ours verified by the library's verifier.
    let mut tx = link(3, 2);
    let f = tx.encode(&peer_state().to_message().unwrap());
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.as_mut_slice()[..f.as_bytes().len()].copy_from_slice(f.as_bytes());
    let lib = SigningData::from_config(SigningConfig::new(*key().as_bytes(), 0, true, false));
    assert!(lib.verify_signature(&raw));
    let wrong =
        SigningData::from_config(SigningConfig::new(*other_key().as_bytes(), 0, true, false));
    assert!(!wrong.verify_signature(&raw));
    // The library's signed frame verified by ours.
    let signer = SigningData::from_config(SigningConfig::new(*key().as_bytes(), 9, true, false));
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message_for_signing(
        MavHeader {
            system_id: 4,
            component_id: 1,
            sequence: 0,
        },
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA::DEFAULT),
    );
    signer.sign_message(&mut raw);
    let mut rx = link(1, 0);
    let frame = rx.decode(raw.raw_bytes()).unwrap();
    assert_eq!(frame.signature.unwrap().link_id, 9);
    assert_eq!(frame.header.system_id, 4);
}

#[test]
fn wrong_key_is_a_bad_signature() {
    let mut tx = Link::new(LinkConfig::new(other_key(), 3, 1, 0));
    let mut rx = link(1, 0);
    let f = tx.encode_at(&peer_state().to_message().unwrap(), t0());
    assert_eq!(
        rx.decode_at(f.as_bytes(), t0()),
        Err(DropReason::BadSignature)
    );
    assert_eq!(rx.counters().bad_signature, 1);
}

#[test]
fn every_tampered_byte_is_dropped() {
    let msg = peer_state().to_message().unwrap();
    let mut tx = link(3, 0);
    let len = tx.encode_at(&msg, t0()).as_bytes().len();
    let payload_end = 10 + 221;
    for i in 0..len {
        for flip in [0x01u8, 0x80, 0xFF] {
            // A fresh receiver each time, so a failure is the tampering, not a replay.
            let mut rx = link(1, 0);
            let mut f = tx.encode_at(&msg, t0()).as_bytes().to_vec();
            f[i] ^= flip;
            let r = rx.decode_at(&f, t0());
            assert!(r.is_err(), "byte {i} ^ {flip:#x} accepted");
            assert_eq!(rx.counters().accepted, 0);
            assert_eq!(rx.counters().dropped(), 1);
            let reason = r.unwrap_err();
            if (3..payload_end + 2).contains(&i) && !(7..10).contains(&i) {
                // Header fields past the flags, payload and CRC: the CRC catches it.
                assert_eq!(reason, DropReason::BadCrc, "byte {i}");
            } else if i >= payload_end + 2 {
                assert_eq!(reason, DropReason::BadSignature, "byte {i}");
            }
        }
    }
    // Tampering that keeps the CRC right (an attacker without the key) fails the signature.
    let mut rx = link(1, 0);
    let mut p = payload(&msg);
    p[20] ^= 0x40;
    let forged = raw_frame(
        3,
        1,
        0,
        QUAD_PEER_STATE_ID,
        &p,
        Some((&other_key(), 0, t0().0)),
    );
    assert_eq!(rx.decode_at(&forged, t0()), Err(DropReason::BadSignature));
}

#[test]
fn unsigned_is_dropped_unless_allowed() {
    let msg = MavMessage::HEARTBEAT(HEARTBEAT_DATA::DEFAULT);
    let unsigned = raw_frame(7, 1, 0, 0, &payload(&msg), None);
    let mut rx = link(1, 0);
    assert_eq!(rx.decode_at(&unsigned, t0()), Err(DropReason::Unsigned));
    assert_eq!(rx.counters().unsigned, 1);
    // The link's own unsigned encoder gives the same kind of frame.
    let mut sender = Link::new(LinkConfig::new(other_key(), 7, 1, 0));
    let encoded = sender.encode_unsigned(&msg);
    assert_eq!(
        rx.decode_at(encoded.as_bytes(), t0()),
        Err(DropReason::Unsigned)
    );
    assert_eq!(rx.counters().unsigned, 2);
    let mut bench = Link::new(LinkConfig {
        allow_unsigned: true,
        ..LinkConfig::new(key(), 1, 1, 0)
    });
    let frame = bench.decode_at(&unsigned, t0()).unwrap();
    assert_eq!(frame.signature, None);
    assert_eq!(frame.message, msg);
    // Signed frames are still verified on a bench link.
    let forged = raw_frame(7, 1, 0, 0, &payload(&msg), Some((&other_key(), 0, t0().0)));
    assert_eq!(
        bench.decode_at(&forged, t0()),
        Err(DropReason::BadSignature)
    );
    // MAVLink 1 is never accepted.
    let v1 = [0xFE, 9, 0, 7, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 3, 0, 0];
    assert_eq!(rx.decode_at(&v1, t0()), Err(DropReason::Version1));
    assert_eq!(bench.decode_at(&v1, t0()), Err(DropReason::Version1));
}

#[test]
fn a_replayed_frame_is_dropped_and_counted() {
    let (mut tx, mut rx) = pair();
    let captured = tx.encode_at(&peer_state().to_message().unwrap(), t0());
    assert!(rx.decode_at(captured.as_bytes(), t0()).is_ok());
    for k in 1..=3 {
        let later = t0().plus(100 * k);
        assert_eq!(
            rx.decode_at(captured.as_bytes(), later),
            Err(DropReason::Replayed)
        );
    }
    assert_eq!(rx.counters().replayed, 3);
    assert_eq!(rx.counters().accepted, 1);
    // The stream goes on.
    let next = tx.encode_at(&peer_state().to_message().unwrap(), t0().plus(10));
    assert!(rx.decode_at(next.as_bytes(), t0().plus(10)).is_ok());
}

#[test]
fn out_of_order_timestamps_per_stream() {
    let msg = MavMessage::HEARTBEAT(HEARTBEAT_DATA::DEFAULT);
    let mut tx = link(3, 0);
    let first = tx.encode_at(&msg, t0());
    let second = tx.encode_at(&msg, t0()); // same clock reading: timestamp + 1
    let mut rx = link(1, 0);
    let ts = |f: &link::EncodedFrame| rx_ts(f.as_bytes());
    assert_eq!(
        ts(&second),
        ts(&first) + 1,
        "strictly increasing on one link"
    );
    assert!(rx.decode_at(second.as_bytes(), t0()).is_ok());
    assert_eq!(
        rx.decode_at(first.as_bytes(), t0()),
        Err(DropReason::Replayed)
    );
    // Other streams (another link id, another component, another system) are independent,
    // even with older timestamps.
    let h = payload(&msg);
    for (sys, comp, link_id) in [(3, 1, 1), (3, 2, 0), (4, 1, 0)] {
        let f = raw_frame(sys, comp, 0, 0, &h, Some((&key(), link_id, t0().0 - 5)));
        assert!(rx.decode_at(&f, t0()).is_ok(), "{sys} {comp} {link_id}");
    }
    assert_eq!(rx.streams(), 4);
    // The transmit timestamp never goes back, even when the clock does.
    let back = tx.encode_at(&msg, SigningTime(t0().0 - 1_000_000));
    assert_eq!(ts(&back), ts(&second) + 1);
    let jump = tx.encode_at(&msg, t0().plus(500));
    assert_eq!(ts(&jump), t0().0 + 500);
}

fn rx_ts(f: &[u8]) -> u64 {
    let block = 10 + usize::from(f[1]) + 2;
    let mut b = [0u8; 8];
    b[..6].copy_from_slice(&f[block + 1..block + 7]);
    u64::from_le_bytes(b)
}

#[test]
fn timestamps_outside_the_window_are_stale() {
    let msg = payload(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::DEFAULT));
    let window = SigningTime::ticks(Duration::from_secs(10));
    let mut rx = link(1, 0);
    let at = |sys: u8, ts: u64| raw_frame(sys, 1, 0, 0, &msg, Some((&key(), 0, ts)));
    assert_eq!(
        rx.decode_at(&at(2, t0().0 - window - 1), t0()),
        Err(DropReason::Stale)
    );
    assert_eq!(
        rx.decode_at(&at(3, t0().0 + window + 1), t0()),
        Err(DropReason::Stale)
    );
    assert!(rx.decode_at(&at(4, t0().0 - window), t0()).is_ok());
    assert!(rx.decode_at(&at(5, t0().0 + window), t0()).is_ok());
    assert_eq!(rx.counters().stale, 2);
    // Configurable.
    let mut tight = Link::new(LinkConfig {
        max_age: Duration::from_millis(100),
        max_lead: Duration::from_millis(100),
        ..LinkConfig::new(key(), 1, 1, 0)
    });
    assert_eq!(
        tight.decode_at(&at(4, t0().0 - 20_000), t0()),
        Err(DropReason::Stale)
    );
    assert!(tight.decode_at(&at(4, t0().0 - 5_000), t0()).is_ok());
    // A clock that steps back does not reopen the window.
    assert_eq!(
        tight.decode_at(&at(6, t0().0 - 20_000), SigningTime(t0().0 - 20_000)),
        Err(DropReason::Stale)
    );
    // A receiver that restarted has no stream history: a capture inside the window is accepted
    // once (the window bounds this), then it is a replay again.
    let mut tx = link(3, 0);
    let captured = tx.encode_at(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::DEFAULT), t0());
    let mut restarted = link(1, 0);
    assert!(
        restarted
            .decode_at(captured.as_bytes(), t0().plus(100))
            .is_ok()
    );
    assert_eq!(
        restarted.decode_at(captured.as_bytes(), t0().plus(100)),
        Err(DropReason::Replayed)
    );
    assert_eq!(
        link(1, 0).decode_at(captured.as_bytes(), t0().plus(window + 1)),
        Err(DropReason::Stale)
    );
}

#[test]
fn truncated_at_every_length() {
    let (mut tx, _) = pair();
    let frames = [
        tx.encode_at(&peer_state().to_message().unwrap(), t0()),
        tx.encode_at(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::DEFAULT), t0()),
    ];
    for f in &frames {
        let bytes = f.as_bytes();
        let mut rx = link(1, 0);
        for n in 0..bytes.len() {
            assert_eq!(
                rx.decode_at(&bytes[..n], t0()),
                Err(DropReason::Truncated),
                "{n}"
            );
            let mut seen = Vec::new();
            rx.decode_datagram_at(&bytes[..n], t0(), |r| seen.push(r));
            assert!(seen.iter().all(|r| *r == Err(DropReason::Truncated)));
        }
        assert_eq!(rx.counters().accepted, 0);
        // One byte too many is malformed (a datagram carries whole frames).
        let mut long = bytes.to_vec();
        long.push(0);
        assert_eq!(rx.decode_at(&long, t0()), Err(DropReason::Malformed));
        assert!(rx.decode_at(bytes, t0()).is_ok());
    }
}

#[test]
fn unknown_and_malformed() {
    let mut rx = link(1, 0);
    let f = raw_frame(3, 1, 0, 54_499, &[1, 2, 3], Some((&key(), 0, t0().0)));
    assert_eq!(
        rx.decode_at(&f, t0()),
        Err(DropReason::UnknownMessage(54_499))
    );
    // An enum field out of range in an authentic frame: HEARTBEAT's type byte.
    let mut p = payload(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::DEFAULT));
    p.resize(9, 0);
    p[4] = 250;
    let f = raw_frame(3, 1, 0, 0, &p, Some((&key(), 0, t0().0)));
    assert_eq!(rx.decode_at(&f, t0()), Err(DropReason::Malformed));
    // Unknown incompatibility flags (incl. the non-standard 32-bit system id) and a bad start.
    let mut f = raw_frame(3, 1, 0, 0, &[0; 9], Some((&key(), 0, t0().0 + 1)));
    f[2] |= 0x02;
    assert_eq!(rx.decode_at(&f, t0()), Err(DropReason::Malformed));
    assert_eq!(rx.decode_at(&[0x55; 40], t0()), Err(DropReason::Malformed));
    let c = rx.counters();
    assert_eq!((c.unknown_message, c.malformed), (1, 3));
}

#[test]
fn invalid_values_are_counted_and_never_delivered() {
    let mut rx = link(1, 0);
    let mut d = QUAD_PEER_STATE_DATA::DEFAULT;
    d.state[2] = f32::NAN;
    let p = payload(&MavMessage::QUAD_PEER_STATE(d));
    let f = raw_frame(3, 1, 0, QUAD_PEER_STATE_ID, &p, Some((&key(), 0, t0().0)));
    assert_eq!(
        rx.receive_at(&f, t0()),
        Err(DropReason::InvalidValue(ValueError::NonFinite("state")))
    );
    assert_eq!(rx.counters().invalid_value, 1);
    assert_eq!(rx.counters().dropped(), 1);
}

#[test]
fn packed_datagrams() {
    let (mut tx, mut rx) = pair();
    let mut datagram = Vec::new();
    for _ in 0..3 {
        datagram.extend_from_slice(
            tx.encode_at(&peer_state().to_message().unwrap(), t0())
                .as_bytes(),
        );
    }
    datagram.extend_from_slice(&[0xFD, 200, 1]); // a cut-off fourth
    let mut got = Vec::new();
    rx.receive_datagram_at(&datagram, t0(), |r| got.push(r.map(|r| r.inbound)));
    assert_eq!(got.len(), 4);
    assert!(
        got[..3]
            .iter()
            .all(|r| *r == Ok(Inbound::Peer(peer_state())))
    );
    assert_eq!(got[3], Err(DropReason::Truncated));
}

#[test]
fn sequence_and_stream_table_bounds() {
    let mut tx = link(3, 0);
    let msg = MavMessage::HEARTBEAT(HEARTBEAT_DATA::DEFAULT);
    let seqs: Vec<u8> = (0..300)
        .map(|_| tx.encode_at(&msg, t0()).as_bytes()[4])
        .collect();
    assert_eq!(&seqs[..3], &[0, 1, 2]);
    assert_eq!(seqs[256], 0, "wraps");
    let mut rx = Link::new(LinkConfig {
        max_streams: 2,
        ..LinkConfig::new(key(), 1, 1, 0)
    });
    let h = payload(&msg);
    for sys in 10..20 {
        let f = raw_frame(sys, 1, 0, 0, &h, Some((&key(), 0, t0().0 + u64::from(sys))));
        assert!(rx.decode_at(&f, t0()).is_ok());
    }
    assert_eq!(rx.streams(), 2);
}
