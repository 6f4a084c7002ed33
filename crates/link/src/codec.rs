//! The socket-free codec of one link: signed MAVLink 2 frames out, verified frames in.
//!
//! Decoding checks, in this order (the first failure is the drop reason, counted in
//! [`DropCounters`]): frame start and length ([`DropReason::Truncated`], [`DropReason::Malformed`],
//! [`DropReason::Version1`]), message id ([`DropReason::UnknownMessage`]), CRC
//! ([`DropReason::BadCrc`]), signature present ([`DropReason::Unsigned`]) and valid
//! ([`DropReason::BadSignature`]), timestamp newer than the stream's last one
//! ([`DropReason::Replayed`]) and inside the window around the local clock
//! ([`DropReason::Stale`]), payload ([`DropReason::Malformed`]). No input makes it panic.

use crate::dialect::{self, MavMessage};
use crate::messages::{Inbound, ValueError, WorldConvention};
use crate::signing::{self, MAX_TIMESTAMP, SigningKey, SigningTime};
use mavlink_core::{MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};
use std::collections::HashMap;
use std::time::Duration;

/// MAVLink 2 start-of-frame byte.
pub const STX_V2: u8 = 0xFD;
/// MAVLink 1 start-of-frame byte.
pub const STX_V1: u8 = 0xFE;
/// The incompatibility flag of a signed frame.
pub const IFLAG_SIGNED: u8 = 0x01;
/// STX and the 9-byte header.
const HEADER_LEN: usize = 10;
const CRC_LEN: usize = 2;
/// Link id, 6-byte timestamp, 6-byte signature.
const SIGNATURE_BLOCK_LEN: usize = 13;
/// Largest MAVLink 2 frame: 10 + 255 + 2 + 13.
pub const MAX_FRAME_LEN: usize = HEADER_LEN + 255 + CRC_LEN + SIGNATURE_BLOCK_LEN;
/// Smallest MAVLink 2 frame (empty payload, unsigned).
pub const MIN_FRAME_LEN: usize = HEADER_LEN + CRC_LEN;

/// Configuration of one link.
#[derive(Debug, Clone)]
pub struct LinkConfig {
    /// The swarm's secret key.
    pub key: SigningKey,
    /// Link id written into outgoing signatures (one per physical link of this system:
    /// docs/link.md gives the allocation).
    pub link_id: u8,
    /// This system's id (the vehicle's id, 1 … 250; 255 is the ground station by convention).
    pub system_id: u8,
    /// This component's id (1 = autopilot).
    pub component_id: u8,
    /// Accept unsigned MAVLink 2 frames (lab benches only). Default false.
    pub allow_unsigned: bool,
    /// Oldest signing timestamp accepted, behind the local clock. Default 10 s.
    pub max_age: Duration,
    /// Newest signing timestamp accepted, ahead of the local clock. Default 10 s.
    pub max_lead: Duration,
    /// Streams ((system, component, link id)) remembered for replay protection; past that the
    /// stream heard from longest ago is forgotten. Default 256.
    pub max_streams: usize,
    /// How the standard NED position-fix messages map to the world frame.
    pub convention: WorldConvention,
}

impl LinkConfig {
    /// A configuration with the defaults (signed only, ±10 s window).
    pub fn new(key: SigningKey, system_id: u8, component_id: u8, link_id: u8) -> Self {
        Self {
            key,
            link_id,
            system_id,
            component_id,
            allow_unsigned: false,
            max_age: Duration::from_secs(10),
            max_lead: Duration::from_secs(10),
            max_streams: 256,
            convention: WorldConvention::default(),
        }
    }
}

/// Why a frame was dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DropReason {
    /// Shorter than its header says (or than a header).
    #[error("truncated frame")]
    Truncated,
    /// Not a MAVLink 2 frame, unknown incompatibility flags, bytes after the frame, or a payload
    /// the message's parser refuses.
    #[error("malformed frame")]
    Malformed,
    /// A MAVLink 1 frame (it cannot be signed).
    #[error("MAVLink 1 frame")]
    Version1,
    /// A message id the dialect does not define.
    #[error("unknown message id {0}")]
    UnknownMessage(u32),
    /// Checksum mismatch.
    #[error("bad CRC")]
    BadCrc,
    /// No signature, and unsigned frames are not allowed.
    #[error("unsigned frame")]
    Unsigned,
    /// The signature does not match the swarm key.
    #[error("bad signature")]
    BadSignature,
    /// The timestamp is not newer than the last one accepted on its stream.
    #[error("replayed frame (timestamp not newer than the stream's last)")]
    Replayed,
    /// The timestamp is outside the window around the local clock.
    #[error("timestamp outside the accepted window")]
    Stale,
    /// Authentic, but a value is non-finite or out of range (the typed layer).
    #[error("invalid value: {0}")]
    InvalidValue(ValueError),
}

impl DropReason {
    /// The reason's name, as [`DropCounters::by_reason`] names its count.
    pub fn name(&self) -> &'static str {
        match self {
            DropReason::Truncated => "truncated",
            DropReason::Malformed => "malformed",
            DropReason::Version1 => "version1",
            DropReason::UnknownMessage(_) => "unknown_message",
            DropReason::BadCrc => "bad_crc",
            DropReason::Unsigned => "unsigned",
            DropReason::BadSignature => "bad_signature",
            DropReason::Replayed => "replayed",
            DropReason::Stale => "stale",
            DropReason::InvalidValue(_) => "invalid_value",
        }
    }
}

/// Frames seen by a link, by outcome.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DropCounters {
    /// Frames that passed every check of [`Link::decode`].
    pub accepted: u64,
    /// [`DropReason::Truncated`].
    pub truncated: u64,
    /// [`DropReason::Malformed`].
    pub malformed: u64,
    /// [`DropReason::Version1`].
    pub version1: u64,
    /// [`DropReason::UnknownMessage`].
    pub unknown_message: u64,
    /// [`DropReason::BadCrc`].
    pub bad_crc: u64,
    /// [`DropReason::Unsigned`].
    pub unsigned: u64,
    /// [`DropReason::BadSignature`].
    pub bad_signature: u64,
    /// [`DropReason::Replayed`].
    pub replayed: u64,
    /// [`DropReason::Stale`].
    pub stale: u64,
    /// [`DropReason::InvalidValue`]: accepted frames that the typed layer ([`Link::receive`])
    /// then refused. They are also counted in `accepted`.
    pub invalid_value: u64,
}

impl DropCounters {
    /// Frames dropped, all reasons together.
    pub fn dropped(&self) -> u64 {
        self.by_reason().iter().map(|(_, n)| n).sum()
    }

    /// The drops by reason, named as the fields.
    pub fn by_reason(&self) -> [(&'static str, u64); 10] {
        [
            ("truncated", self.truncated),
            ("malformed", self.malformed),
            ("version1", self.version1),
            ("unknown_message", self.unknown_message),
            ("bad_crc", self.bad_crc),
            ("unsigned", self.unsigned),
            ("bad_signature", self.bad_signature),
            ("replayed", self.replayed),
            ("stale", self.stale),
            ("invalid_value", self.invalid_value),
        ]
    }

    fn count(&mut self, reason: &DropReason) {
        let c = match reason {
            DropReason::Truncated => &mut self.truncated,
            DropReason::Malformed => &mut self.malformed,
            DropReason::Version1 => &mut self.version1,
            DropReason::UnknownMessage(_) => &mut self.unknown_message,
            DropReason::BadCrc => &mut self.bad_crc,
            DropReason::Unsigned => &mut self.unsigned,
            DropReason::BadSignature => &mut self.bad_signature,
            DropReason::Replayed => &mut self.replayed,
            DropReason::Stale => &mut self.stale,
            DropReason::InvalidValue(_) => &mut self.invalid_value,
        };
        *c = c.saturating_add(1);
    }
}

/// The sender fields of a frame's header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    /// Sender system id.
    pub system_id: u8,
    /// Sender component id.
    pub component_id: u8,
    /// Sender's sequence number.
    pub sequence: u8,
}

/// The signature block of a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Signature {
    /// Sender's link id.
    pub link_id: u8,
    /// Sender's signing timestamp.
    pub timestamp: SigningTime,
}

/// A frame that passed every check.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Sender.
    pub header: Header,
    /// The verified signature (None only for unsigned frames under `allow_unsigned`).
    pub signature: Option<Signature>,
    /// The message.
    pub message: MavMessage,
}

/// A frame decoded and converted to the project's types by [`Link::receive`].
#[derive(Debug, Clone, PartialEq)]
pub struct Received {
    /// Sender.
    pub header: Header,
    /// The verified signature (None only for unsigned frames under `allow_unsigned`).
    pub signature: Option<Signature>,
    /// The message, typed.
    pub inbound: Inbound,
}

/// An encoded, signed frame ready to send.
#[derive(Clone)]
pub struct EncodedFrame(MAVLinkV2MessageRaw);

impl EncodedFrame {
    /// The frame's bytes.
    pub fn as_bytes(&self) -> &[u8] {
        self.0.raw_bytes()
    }
}

impl core::fmt::Debug for EncodedFrame {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "EncodedFrame({:02x?})", self.as_bytes())
    }
}

type StreamKey = (u8, u8, u8);

/// One link's codec: its signing state (outgoing sequence and timestamp, the last timestamp
/// of every incoming stream) and its counters. Independent of any socket.
#[derive(Debug)]
pub struct Link {
    config: LinkConfig,
    sequence: u8,
    last_tx: Option<u64>,
    local: u64,
    streams: HashMap<StreamKey, u64>,
    counters: DropCounters,
}

/// Where the frame at the start of a buffer ends, and whether it is signed.
fn frame_extent(bytes: &[u8]) -> Result<(usize, bool), DropReason> {
    match bytes.first() {
        None => return Err(DropReason::Truncated),
        Some(&STX_V2) => {}
        Some(&STX_V1) => return Err(DropReason::Version1),
        Some(_) => return Err(DropReason::Malformed),
    }
    if bytes.len() < HEADER_LEN {
        return Err(DropReason::Truncated);
    }
    let flags = bytes[2];
    if flags & !IFLAG_SIGNED != 0 {
        // Unknown incompatibility flags (including rust-mavlink's non-standard 32-bit system id).
        return Err(DropReason::Malformed);
    }
    let signed = flags & IFLAG_SIGNED != 0;
    let len =
        HEADER_LEN + usize::from(bytes[1]) + CRC_LEN + if signed { SIGNATURE_BLOCK_LEN } else { 0 };
    if bytes.len() < len {
        return Err(DropReason::Truncated);
    }
    Ok((len, signed))
}

impl Link {
    /// A link with `config` and zeroed counters.
    pub fn new(config: LinkConfig) -> Self {
        Self {
            config,
            sequence: 0,
            last_tx: None,
            local: 0,
            streams: HashMap::new(),
            counters: DropCounters::default(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &LinkConfig {
        &self.config
    }

    /// The counters since the link was made.
    pub fn counters(&self) -> &DropCounters {
        &self.counters
    }

    /// Streams currently remembered for replay protection.
    pub fn streams(&self) -> usize {
        self.streams.len()
    }

    /// `msg` as a signed frame, stamped with the system clock.
    pub fn encode(&mut self, msg: &MavMessage) -> EncodedFrame {
        self.encode_at(msg, SigningTime::now())
    }

    /// `msg` as a signed frame with signing timestamp `max(now, previous + 1)`, so the link's
    /// timestamps strictly increase even if the clock steps back or frames go out faster than
    /// one per 10 µs.
    pub fn encode_at(&mut self, msg: &MavMessage, now: SigningTime) -> EncodedFrame {
        let ts = match self.last_tx {
            Some(last) => now.0.max(last.saturating_add(1)).min(MAX_TIMESTAMP),
            None => now.0.min(MAX_TIMESTAMP),
        };
        self.last_tx = Some(ts);
        let header = self.next_header();
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message_for_signing(header, msg);
        *raw.signature_link_id_mut() = self.config.link_id;
        raw.signature_timestamp_bytes_mut()
            .copy_from_slice(&ts.to_le_bytes()[..6]);
        let mut sig = [0u8; 6];
        raw.calculate_signature(self.config.key.as_bytes(), &mut sig);
        raw.signature_value_mut().copy_from_slice(&sig);
        EncodedFrame(raw)
    }

    /// The header of the next outgoing frame (its sequence number taken).
    fn next_header(&mut self) -> MavHeader {
        let header = MavHeader {
            system_id: u32::from(self.config.system_id),
            component_id: self.config.component_id,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        header
    }

    /// `msg` as an unsigned MAVLink 2 frame with this link's ids: what a bench tool or a sender
    /// without the key produces. Signed links drop it ([`DropReason::Unsigned`]) unless
    /// [`LinkConfig::allow_unsigned`]; the sending tests of the receiving side use it.
    pub fn encode_unsigned(&mut self, msg: &MavMessage) -> EncodedFrame {
        let header = self.next_header();
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message(header, msg);
        EncodedFrame(raw)
    }

    /// Decode exactly one frame (bytes after it are [`DropReason::Malformed`]) against the
    /// system clock.
    pub fn decode(&mut self, bytes: &[u8]) -> Result<Frame, DropReason> {
        self.decode_at(bytes, SigningTime::now())
    }

    /// Decode exactly one frame with the local clock reading `now`. Every outcome is counted.
    pub fn decode_at(&mut self, bytes: &[u8], now: SigningTime) -> Result<Frame, DropReason> {
        let result = match frame_extent(bytes) {
            Ok((len, _)) if len != bytes.len() => Err(DropReason::Malformed),
            Ok((len, signed)) => self.check(&bytes[..len], signed, now),
            Err(e) => Err(e),
        };
        self.tally(&result);
        result
    }

    /// Decode every frame of a datagram (senders may pack several), calling `each` with each
    /// outcome, against the system clock. A frame whose extent cannot be read ends the datagram.
    pub fn decode_datagram(
        &mut self,
        datagram: &[u8],
        each: impl FnMut(Result<Frame, DropReason>),
    ) {
        self.decode_datagram_at(datagram, SigningTime::now(), each);
    }

    /// [`Link::decode_datagram`] with the local clock reading `now`.
    pub fn decode_datagram_at(
        &mut self,
        datagram: &[u8],
        now: SigningTime,
        mut each: impl FnMut(Result<Frame, DropReason>),
    ) {
        let mut rest = datagram;
        while !rest.is_empty() {
            let result = match frame_extent(rest) {
                Ok((len, signed)) => {
                    let r = self.check(&rest[..len], signed, now);
                    rest = &rest[len..];
                    r
                }
                Err(e) => {
                    rest = &[];
                    Err(e)
                }
            };
            self.tally(&result);
            each(result);
        }
    }

    /// Decode one frame and convert it to the project's types ([`Inbound`]); a value the typed
    /// layer refuses is [`DropReason::InvalidValue`], counted.
    pub fn receive_at(&mut self, bytes: &[u8], now: SigningTime) -> Result<Received, DropReason> {
        let frame = self.decode_at(bytes, now)?;
        self.typed(frame)
    }

    /// [`Link::receive_at`] against the system clock.
    pub fn receive(&mut self, bytes: &[u8]) -> Result<Received, DropReason> {
        self.receive_at(bytes, SigningTime::now())
    }

    /// [`Link::decode_datagram_at`] followed by the conversion of [`Link::receive_at`].
    pub fn receive_datagram_at(
        &mut self,
        datagram: &[u8],
        now: SigningTime,
        mut each: impl FnMut(Result<Received, DropReason>),
    ) {
        let mut frames = Vec::new();
        self.decode_datagram_at(datagram, now, |r| frames.push(r));
        for r in frames {
            each(r.and_then(|f| self.typed(f)));
        }
    }

    fn typed(&mut self, frame: Frame) -> Result<Received, DropReason> {
        match Inbound::from_message(
            frame.header.system_id,
            frame.message,
            self.config.convention,
        ) {
            Ok(inbound) => Ok(Received {
                header: frame.header,
                signature: frame.signature,
                inbound,
            }),
            Err(e) => {
                let reason = DropReason::InvalidValue(e);
                self.counters.count(&reason);
                Err(reason)
            }
        }
    }

    fn tally(&mut self, result: &Result<Frame, DropReason>) {
        match result {
            Ok(_) => self.counters.accepted = self.counters.accepted.saturating_add(1),
            Err(e) => self.counters.count(e),
        }
    }

    /// Checks of one frame whose extent is known (`frame` is exactly the frame).
    fn check(&mut self, frame: &[u8], signed: bool, now: SigningTime) -> Result<Frame, DropReason> {
        let payload_len = usize::from(frame[1]);
        let header = Header {
            sequence: frame[4],
            system_id: frame[5],
            component_id: frame[6],
        };
        let id = u32::from_le_bytes([frame[7], frame[8], frame[9], 0]);
        if !dialect::is_known(id) {
            return Err(DropReason::UnknownMessage(id));
        }
        let crc_end = HEADER_LEN + payload_len;
        let crc = u16::from_le_bytes([frame[crc_end], frame[crc_end + 1]]);
        if crc != mavlink_core::calculate_crc(&frame[1..crc_end], dialect::crc_extra(id)) {
            return Err(DropReason::BadCrc);
        }
        let signature = if signed {
            let block = crc_end + CRC_LEN;
            let link_id = frame[block];
            let mut ts = [0u8; 8];
            ts[..6].copy_from_slice(&frame[block + 1..block + 7]);
            let timestamp = u64::from_le_bytes(ts);
            let expected = signing::signature(&self.config.key, &frame[..block + 7]);
            if !signing::same_signature(&frame[block + 7..], &expected) {
                return Err(DropReason::BadSignature);
            }
            let stream = (header.system_id, header.component_id, link_id);
            if self
                .streams
                .get(&stream)
                .is_some_and(|&last| timestamp <= last)
            {
                return Err(DropReason::Replayed);
            }
            // The local clock never runs backwards for the window.
            self.local = self.local.max(now.0);
            let oldest = self
                .local
                .saturating_sub(SigningTime::ticks(self.config.max_age));
            let newest = self
                .local
                .saturating_add(SigningTime::ticks(self.config.max_lead));
            if timestamp < oldest || timestamp > newest {
                return Err(DropReason::Stale);
            }
            self.remember(stream, timestamp);
            Some(Signature {
                link_id,
                timestamp: SigningTime(timestamp),
            })
        } else if self.config.allow_unsigned {
            None
        } else {
            return Err(DropReason::Unsigned);
        };
        let payload = &frame[HEADER_LEN..crc_end];
        let message = MavMessage::parse(MavlinkVersion::V2, id, payload)
            .map_err(|_| DropReason::Malformed)?;
        Ok(Frame {
            header,
            signature,
            message,
        })
    }

    fn remember(&mut self, stream: StreamKey, timestamp: u64) {
        if !self.streams.contains_key(&stream)
            && self.streams.len() >= self.config.max_streams.max(1)
            && let Some(oldest) = self
                .streams
                .iter()
                .min_by_key(|(_, ts)| **ts)
                .map(|(k, _)| *k)
        {
            self.streams.remove(&oldest);
        }
        self.streams.insert(stream, timestamp);
    }
}

/// Payload bytes of a message as MAVLink 2 serialises them (trailing zeros removed).
pub fn payload_len(msg: &MavMessage) -> usize {
    let mut buf = [0u8; 255];
    msg.ser(MavlinkVersion::V2, &mut buf)
}
