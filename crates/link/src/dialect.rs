//! The generated `quadswarm` dialect: `common.xml` plus `QUAD_PEER_STATE` (54400) and
//! `QUAD_ANCHOR_RANGES` (54401), from `mavlink/quadswarm.xml` by mavlink-bindgen in `build.rs`.
//!
//! [`MavMessage`] is the one enum of every message the links carry; each `*_DATA` struct is a
//! message's fields as MAVLink defines them (f32, NED for the standard messages). The typed,
//! validated project structs are in [`crate::messages`].

#[allow(
    missing_docs,
    clippy::all,
    clippy::pedantic,
    unused_imports,
    unused_qualifications,
    non_camel_case_types,
    unreachable_patterns,
    rustdoc::all
)]
mod generated {
    include!(concat!(env!("OUT_DIR"), "/mod.rs"));
}

pub use generated::quadswarm::*;
pub use mavlink_core::Message;

/// Message id of `QUAD_PEER_STATE`.
pub const QUAD_PEER_STATE_ID: u32 = <QUAD_PEER_STATE_DATA as mavlink_core::MessageData>::ID;
/// Message id of `QUAD_ANCHOR_RANGES`.
pub const QUAD_ANCHOR_RANGES_ID: u32 = <QUAD_ANCHOR_RANGES_DATA as mavlink_core::MessageData>::ID;

/// Whether `id` is a message of the dialect (and so has a CRC extra and a parser).
pub fn is_known(id: u32) -> bool {
    MavMessage::default_message_from_id(id).is_some()
}

/// The CRC extra byte of message `id` (0 for an unknown id; check [`is_known`] first).
pub fn crc_extra(id: u32) -> u8 {
    MavMessage::extra_crc(id)
}
