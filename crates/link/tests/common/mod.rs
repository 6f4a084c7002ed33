//! Helpers shared by the link's integration tests: keys, links and hand-built frames.
#![allow(dead_code)]

use link::dialect::{self, MavMessage};
use link::{Link, LinkConfig, SigningKey, SigningTime};
use sha2::{Digest, Sha256};
use std::time::Duration;

/// 2025-06-01 00:00:00 UTC as a signing timestamp: the tests' local clock.
pub fn t0() -> SigningTime {
    SigningTime::from_unix(Duration::from_secs(1_748_736_000))
}

pub fn key() -> SigningKey {
    SigningKey::from_passphrase("quadswarm test swarm").unwrap()
}

pub fn other_key() -> SigningKey {
    SigningKey::from_passphrase("someone else").unwrap()
}

/// A link of system `sys` (component 1) on link id `link_id` with the test key.
pub fn link(sys: u8, link_id: u8) -> Link {
    Link::new(LinkConfig::new(key(), sys, 1, link_id))
}

/// A MAVLink 2 frame built by hand: `signed` = (key, link id, timestamp).
pub fn raw_frame(
    sys: u8,
    comp: u8,
    seq: u8,
    msg_id: u32,
    payload: &[u8],
    signed: Option<(&SigningKey, u8, u64)>,
) -> Vec<u8> {
    assert!(payload.len() <= 255);
    let id = msg_id.to_le_bytes();
    let flags = if signed.is_some() { 1 } else { 0 };
    let mut f = vec![
        0xFD,
        payload.len() as u8,
        flags,
        0,
        seq,
        sys,
        comp,
        id[0],
        id[1],
        id[2],
    ];
    f.extend_from_slice(payload);
    let crc = mavlink_core::calculate_crc(&f[1..], dialect::crc_extra(msg_id));
    f.extend_from_slice(&crc.to_le_bytes());
    if let Some((key, link_id, ts)) = signed {
        f.push(link_id);
        f.extend_from_slice(&ts.to_le_bytes()[..6]);
        let mut h = Sha256::new();
        h.update(key.as_bytes());
        h.update(&f);
        f.extend_from_slice(&h.finalize()[..6]);
    }
    f
}

/// The MAVLink 2 payload of `msg` (trailing zeros removed).
pub fn payload(msg: &MavMessage) -> Vec<u8> {
    use mavlink_core::{MavlinkVersion, Message};
    let mut buf = [0u8; 255];
    let n = msg.ser(MavlinkVersion::V2, &mut buf);
    buf[..n].to_vec()
}

/// Every message id of the dialect.
pub fn known_ids() -> Vec<u32> {
    (0..=65_535).filter(|&id| dialect::is_known(id)).collect()
}
