//! The decoder against random and mutated input: it must never panic, never accept a frame it
//! should not, and count every input.
//!
//! A seeded loop (reproducible, no extra tooling). The default is a
//! million inputs (3.3 s in the dev profile, 2.4 s in release on the loaded 2-core machine here;
//! most of it is making the inputs: SHA-256 and allocation); more, or another seed:
//!
//! ```sh
//! LINK_FUZZ_INPUTS=10000000 LINK_FUZZ_SEED=9 cargo test --release -p link --test fuzz -- --nocapture
//! ```
//!
//! `LINK_FUZZ_SEED` changes the seed (default 8). Inputs are drawn from five generators:
//! random bytes; random bytes behind a MAVLink 2 start byte and plausible header; genuine signed
//! frames with 1–8 random mutations (bit flips, byte writes, truncation, extension, insertion,
//! deletion, header field rewrites); authentic frames (right CRC, right signature, fresh
//! timestamp) around random payloads of every message id of the dialect, so the payload parsers
//! and the typed conversions see arbitrary bytes; and datagrams packing several of those. Every
//! frame accepted also goes through the ground link's request parser
//! ([`link::ground::request`]): no panic, and a position target it returns is finite.

mod common;

use common::{key, link, other_key, raw_frame};
use link::dialect::{self, MavMessage, Message, QUAD_ANCHOR_RANGES_ID, QUAD_PEER_STATE_ID};
use link::{DropReason, Inbound, Link, LinkConfig, PeerState, Received, SigningTime};
use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use std::time::Instant;

/// The ground link's parser on an accepted frame (addressed to system 1, for which random
/// targets often are): total, and a target it makes is finite. Returns whether it was a request.
fn ground_request(r: &Received) -> bool {
    let Inbound::Other(msg) = &r.inbound else {
        return false;
    };
    let sender = (r.header.system_id, r.header.component_id);
    for own in [1, r.header.system_id.wrapping_add(1)] {
        if let Ok(Some(link::ground::GroundRequest::Target(t))) =
            link::ground::request(msg, own, sender, link::WorldConvention::Nwu)
        {
            assert!(t.position.iter().all(|v| v.is_finite()), "{t:?}");
            assert!(t.yaw.is_none_or(f64::is_finite), "{t:?}");
        }
    }
    matches!(
        link::ground::request(msg, 1, sender, link::WorldConvention::Nwu),
        Ok(Some(_)) | Err(_)
    )
}

fn env_u64(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn random_bytes(rng: &mut SmallRng, max: usize) -> Vec<u8> {
    let n = rng.random_range(0..=max);
    (0..n).map(|_| rng.random()).collect()
}

fn mutate(rng: &mut SmallRng, f: &mut Vec<u8>) {
    for _ in 0..rng.random_range(1..=8) {
        match rng.random_range(0..7) {
            0 if !f.is_empty() => {
                let i = rng.random_range(0..f.len());
                f[i] ^= 1 << rng.random_range(0..8);
            }
            1 if !f.is_empty() => {
                let i = rng.random_range(0..f.len());
                f[i] = rng.random();
            }
            2 => {
                let n = rng.random_range(0..=f.len());
                f.truncate(n);
            }
            3 => {
                for _ in 0..rng.random_range(1..20) {
                    f.push(rng.random());
                }
            }
            4 => {
                let i = rng.random_range(0..=f.len());
                f.insert(i, rng.random());
            }
            5 if !f.is_empty() => {
                let i = rng.random_range(0..f.len());
                f.remove(i);
            }
            6 if f.len() > 9 => {
                // Header fields: length, flags, message id.
                let i = *[1usize, 2, 7, 8, 9]
                    .get(rng.random_range(0..5))
                    .unwrap_or(&1);
                f[i] = rng.random();
            }
            _ => {}
        }
    }
}

#[test]
fn decoder_survives_random_and_mutated_frames() {
    let inputs = env_u64("LINK_FUZZ_INPUTS", 1_000_000);
    let seed = env_u64("LINK_FUZZ_SEED", 8);
    let mut rng = SmallRng::seed_from_u64(seed);
    let ids = common::known_ids();
    assert!(
        ids.len() > 200,
        "common.xml and the dialect: {} ids",
        ids.len()
    );
    assert!(ids.contains(&QUAD_PEER_STATE_ID) && ids.contains(&QUAD_ANCHOR_RANGES_ID));

    let now = SigningTime::now();
    let mut tx = link(3, 0);
    let peer = PeerState {
        sender: 3,
        t_us: 1,
        step: 1,
        state: [0.1; 12],
        prediction: [[0.2, 0.3]; 20],
        len: 20,
    };
    let templates: Vec<MavMessage> = ids
        .iter()
        .filter_map(|&id| MavMessage::default_message_from_id(id))
        .chain([peer.to_message().unwrap()])
        .collect();

    // One receiver for the whole run (its stream table fills, its replay state is exercised),
    // and a bench receiver that takes unsigned frames.
    let mut rx = link(1, 0);
    let mut bench = Link::new(LinkConfig {
        allow_unsigned: true,
        ..LinkConfig::new(key(), 1, 1, 0)
    });
    let mut authentic_ts = now.0;
    let mut authentic_sent = 0u64;
    let mut authentic_ok = 0u64;
    let mut ground_requests = 0u64;
    let mut reached_parser = 0u64;
    let started = Instant::now();
    for i in 0..inputs {
        let kind = i % 5;
        let bytes: Vec<u8> = match kind {
            0 => random_bytes(&mut rng, 300),
            1 => {
                let mut f = vec![0xFD, rng.random(), rng.random_range(0..2), 0];
                f.extend(random_bytes(&mut rng, 290));
                f
            }
            2 => {
                let t = &templates[rng.random_range(0..templates.len())];
                let mut f = tx.encode_at(t, now).as_bytes().to_vec();
                mutate(&mut rng, &mut f);
                f
            }
            3 => {
                let id = ids[rng.random_range(0..ids.len())];
                let payload = random_bytes(&mut rng, 255);
                // One in 20 outside the ±10 s window; the rest fresh.
                let ts = match rng.random_range(0..40) {
                    0 => now.0 - 2_000_000,
                    1 => now.0 + 2_000_000,
                    _ => {
                        authentic_ts += 1;
                        authentic_sent += 1;
                        authentic_ts
                    }
                };
                let signer = if rng.random_range(0..10) == 0 {
                    other_key()
                } else {
                    key()
                };
                let mut f = raw_frame(
                    rng.random_range(1..6),
                    1,
                    rng.random(),
                    id,
                    &payload,
                    Some((&signer, 0, ts)),
                );
                if rng.random_range(0..4) == 0 {
                    mutate(&mut rng, &mut f);
                }
                f
            }
            _ => {
                let mut d = Vec::new();
                for _ in 0..rng.random_range(1..4) {
                    let t = &templates[rng.random_range(0..templates.len())];
                    d.extend_from_slice(tx.encode_at(t, now).as_bytes());
                }
                if rng.random_range(0..2) == 0 {
                    mutate(&mut rng, &mut d);
                }
                d
            }
        };
        let before = *rx.counters();
        let r = if kind == 4 {
            let mut n = 0;
            rx.receive_datagram_at(&bytes, now, |_| n += 1);
            assert!(n >= 1 || bytes.is_empty());
            None
        } else {
            Some(rx.receive_at(&bytes, now))
        };
        // Every input is counted (an authentic frame the typed layer refuses counts twice:
        // accepted and invalid_value).
        let after = *rx.counters();
        assert!(
            after.accepted + after.dropped() > before.accepted + before.dropped()
                || bytes.is_empty()
        );
        if let Some(r) = r {
            if let Ok(received) = &r {
                ground_requests += u64::from(ground_request(received));
            }
            match &r {
                Ok(_) => {
                    assert!(kind >= 2, "random bytes accepted: {bytes:02x?}");
                    if kind == 3 {
                        authentic_ok += 1;
                    }
                }
                Err(DropReason::InvalidValue(_)) | Err(DropReason::Malformed) if kind == 3 => {
                    reached_parser += 1
                }
                Err(_) => {}
            }
        }
        // The bench receiver sees the same bytes (with random ones as unsigned frames).
        if let Ok(received) = bench.receive_at(&bytes, now) {
            ground_requests += u64::from(ground_request(&received));
        }
        if kind == 1 && bytes.len() > 9 {
            // A random payload behind a right CRC, unsigned: reaches the parser on the bench.
            let id = ids[rng.random_range(0..ids.len())];
            let f = raw_frame(2, 1, 0, id, &bytes[..bytes.len().min(255)], None);
            if let Ok(received) = bench.receive_at(&f, now) {
                ground_requests += u64::from(ground_request(&received));
            }
            assert_eq!(rx.receive_at(&f, now).err(), Some(DropReason::Unsigned));
        }
    }
    let elapsed = started.elapsed();
    let c = rx.counters();
    println!(
        "fuzz: {inputs} inputs (seed {seed}) in {:.2} s, {:.2} µs/input; counters {c:?}; \
         authentic {authentic_ok}/{authentic_sent} accepted and typed, {reached_parser} refused by a parser or the typed layer; {ground_requests} ground requests parsed; bench {:?}",
        elapsed.as_secs_f64(),
        elapsed.as_secs_f64() * 1e6 / inputs as f64,
        bench.counters()
    );
    // The generators reach every stage.
    if inputs >= 1000 {
        assert!(authentic_ok > 0 && reached_parser > 0 && ground_requests > 0);
        for n in [
            c.truncated,
            c.malformed,
            c.version1,
            c.unknown_message,
            c.bad_crc,
            c.bad_signature,
            c.unsigned,
            c.replayed,
            c.stale,
            c.invalid_value,
        ] {
            assert!(n > 0, "{c:?}");
        }
        assert!(bench.counters().accepted > 0);
    }
}

/// Every prefix and every single-byte corruption of a frame of every message: no panic, never
/// accepted.
#[test]
fn every_message_truncated_and_corrupted() {
    let now = SigningTime::now();
    let mut tx = link(3, 0);
    for id in common::known_ids() {
        let msg = MavMessage::default_message_from_id(id).unwrap();
        let f = tx.encode_at(&msg, now);
        let bytes = f.as_bytes();
        let mut rx = link(1, 0);
        for n in 0..bytes.len() {
            assert_eq!(rx.decode_at(&bytes[..n], now), Err(DropReason::Truncated));
        }
        for i in 0..bytes.len() {
            let mut b = bytes.to_vec();
            b[i] ^= 0xA5;
            assert!(
                rx.decode_at(&b, now).is_err(),
                "{} byte {i}",
                dialect::crc_extra(id)
            );
        }
        assert!(rx.decode_at(bytes, now).is_ok(), "message {id}");
    }
}
