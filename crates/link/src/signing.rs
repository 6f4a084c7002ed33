//! MAVLink 2 signing material: the swarm key and the signing timestamp
//! (<https://mavlink.io/en/guide/message_signing.html>).

use sha2::{Digest, Sha256};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// Unix time of 2015-01-01 00:00:00 UTC, the epoch of MAVLink signing timestamps [s].
pub const SIGNING_EPOCH_UNIX_S: u64 = 1_420_070_400;

/// Largest signing timestamp (48 bits).
pub const MAX_TIMESTAMP: u64 = (1 << 48) - 1;

/// The 32-byte secret key shared by every vehicle (and ground station) of one swarm.
///
/// `Debug` does not print it.
#[derive(Clone, PartialEq, Eq)]
pub struct SigningKey([u8; 32]);

impl core::fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("SigningKey(..)")
    }
}

/// A key that could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    /// Not 64 hexadecimal digits.
    #[error("a signing key is 64 hexadecimal digits (32 bytes)")]
    BadHex,
    /// The all-zero key (an unprovisioned default), refused.
    #[error("the all-zero signing key is refused (not provisioned)")]
    Zero,
}

impl SigningKey {
    /// A key from its 32 bytes. The all-zero key is refused.
    pub fn new(bytes: [u8; 32]) -> Result<Self, KeyError> {
        if bytes == [0; 32] {
            return Err(KeyError::Zero);
        }
        Ok(Self(bytes))
    }

    /// A key from 64 hexadecimal digits (surrounding white space ignored), the format of the key
    /// file (docs/link.md).
    pub fn from_hex(text: &str) -> Result<Self, KeyError> {
        let text = text.trim().as_bytes();
        if text.len() != 64 {
            return Err(KeyError::BadHex);
        }
        let mut bytes = [0u8; 32];
        for (b, pair) in bytes.iter_mut().zip(text.chunks_exact(2)) {
            let hi = hex_digit(pair[0]).ok_or(KeyError::BadHex)?;
            let lo = hex_digit(pair[1]).ok_or(KeyError::BadHex)?;
            *b = (hi << 4) | lo;
        }
        Self::new(bytes)
    }

    /// The key MAVProxy's `signing setup <passphrase>` derives: SHA-256 of the passphrase, so a
    /// ground station set up that way talks to the swarm.
    pub fn from_passphrase(passphrase: &str) -> Result<Self, KeyError> {
        let digest = Sha256::digest(passphrase.as_bytes());
        let mut bytes = [0u8; 32];
        bytes.copy_from_slice(&digest);
        Self::new(bytes)
    }

    /// The key as 64 lower-case hexadecimal digits.
    pub fn to_hex(&self) -> String {
        self.0.iter().map(|b| format!("{b:02x}")).collect()
    }

    /// The key's bytes.
    pub fn as_bytes(&self) -> &[u8; 32] {
        &self.0
    }
}

fn hex_digit(c: u8) -> Option<u8> {
    match c {
        b'0'..=b'9' => Some(c - b'0'),
        b'a'..=b'f' => Some(c - b'a' + 10),
        b'A'..=b'F' => Some(c - b'A' + 10),
        _ => None,
    }
}

/// A MAVLink signing timestamp: 48 bits of 10 µs units since 2015-01-01 00:00:00 UTC.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
pub struct SigningTime(pub u64);

impl SigningTime {
    /// The timestamp of a Unix time (saturating at 0 before 2015 and at 48 bits).
    pub fn from_unix(since_unix_epoch: Duration) -> Self {
        let us = since_unix_epoch.as_micros();
        let ticks = us.saturating_sub(u128::from(SIGNING_EPOCH_UNIX_S) * 1_000_000) / 10;
        Self(ticks.min(u128::from(MAX_TIMESTAMP)) as u64)
    }

    /// The timestamp of the system clock now (0 if the clock reads before 2015).
    pub fn now() -> Self {
        SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(Self::from_unix)
            .unwrap_or_default()
    }

    /// A span of time in timestamp units (10 µs), saturating.
    pub fn ticks(span: Duration) -> u64 {
        (span.as_micros() / 10).min(u128::from(MAX_TIMESTAMP)) as u64
    }

    /// This timestamp `ticks` units later, saturating at 48 bits.
    pub fn plus(self, ticks: u64) -> Self {
        Self(self.0.saturating_add(ticks).min(MAX_TIMESTAMP))
    }
}

/// The 6-byte signature of a MAVLink 2 frame: the first 48 bits of
/// SHA-256(key ‖ frame up to and including the timestamp).
pub(crate) fn signature(key: &SigningKey, signed_part: &[u8]) -> [u8; 6] {
    let mut h = Sha256::new();
    h.update(key.as_bytes());
    h.update(signed_part);
    let digest = h.finalize();
    let mut out = [0u8; 6];
    out.copy_from_slice(&digest[..6]);
    out
}

/// Equality of two signatures without an early exit.
pub(crate) fn same_signature(a: &[u8], b: &[u8; 6]) -> bool {
    a.len() == 6 && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hex_round_trip_and_refusals() {
        let hex = "00112233445566778899aabbccddeeff00112233445566778899AABBCCDDEEFF";
        let k = SigningKey::from_hex(&format!("  {hex}\n")).unwrap();
        assert_eq!(k.to_hex(), hex.to_lowercase());
        assert_eq!(SigningKey::from_hex("abc"), Err(KeyError::BadHex));
        assert_eq!(SigningKey::from_hex(&"g".repeat(64)), Err(KeyError::BadHex));
        assert_eq!(SigningKey::from_hex(&"0".repeat(64)), Err(KeyError::Zero));
        assert_eq!(format!("{k:?}"), "SigningKey(..)");
    }

    #[test]
    fn passphrase_is_sha256() {
        // SHA-256("abc"), the FIPS 180-2 test vector.
        let k = SigningKey::from_passphrase("abc").unwrap();
        assert_eq!(
            k.to_hex(),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }

    #[test]
    fn timestamp_epoch_and_units() {
        let at = |s: u64, us: u64| {
            SigningTime::from_unix(Duration::from_secs(s) + Duration::from_micros(us))
        };
        assert_eq!(at(SIGNING_EPOCH_UNIX_S, 0), SigningTime(0));
        assert_eq!(at(SIGNING_EPOCH_UNIX_S, 25), SigningTime(2));
        assert_eq!(at(SIGNING_EPOCH_UNIX_S + 1, 0), SigningTime(100_000));
        assert_eq!(at(0, 0), SigningTime(0));
        assert_eq!(at(u64::MAX / 2, 0), SigningTime(MAX_TIMESTAMP));
        assert!(SigningTime::now().0 > 10 * 365 * 86_400 * 100_000);
        assert_eq!(SigningTime::ticks(Duration::from_secs(10)), 1_000_000);
        assert_eq!(
            SigningTime(MAX_TIMESTAMP).plus(5),
            SigningTime(MAX_TIMESTAMP)
        );
    }
}
