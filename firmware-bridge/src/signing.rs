//! MAVLink 2 message signing that works without `std`.
//!
//! A signed frame has incompatibility flag `0x01` and a 13-byte trailer: link id (1 byte),
//! timestamp (6 bytes, little-endian, units of 10 µs since 2015-01-01 00:00 UTC) and the
//! signature (6 bytes): the first 48 bits of
//! `SHA-256(secret_key ‖ STX ‖ header ‖ payload ‖ CRC ‖ link_id ‖ timestamp)`.
//! The `mavlink` crate's own signing needs `std`; this module is the firmware's.

use sha2::{Digest, Sha256};

/// Length of the signature trailer appended to a signed MAVLink 2 frame.
pub const SIGNATURE_LEN: usize = 13;
/// The `incompat_flags` bit that marks a signed frame.
pub const IFLAG_SIGNED: u8 = 0x01;
/// Microseconds between 1970-01-01 and 2015-01-01 (the signing epoch), for callers that
/// derive the signing timestamp from UNIX time.
pub const UNIX_TO_SIGNING_EPOCH_US: u64 = 1_420_070_400_000_000;

/// A 32-byte shared secret, as `SETUP_SIGNING` installs it on the autopilot.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct SigningKey(pub [u8; 32]);

impl core::fmt::Debug for SigningKey {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        // Never print the secret.
        f.write_str("SigningKey(..)")
    }
}

impl SigningKey {
    /// Derives a key from a passphrase as pymavlink and MAVProxy do: SHA-256 of the UTF-8 text.
    pub fn from_passphrase(passphrase: &str) -> Self {
        let digest = Sha256::digest(passphrase.as_bytes());
        let mut key = [0u8; 32];
        key.copy_from_slice(&digest);
        Self(key)
    }

    /// Parses 64 hex digits (as `mavlink.signing_key_hex` holds the key); `None` otherwise.
    pub fn from_hex(hex: &str) -> Option<Self> {
        let b = hex.as_bytes();
        if b.len() != 64 {
            return None;
        }
        let digit = |c: u8| (c as char).to_digit(16).map(|d| d as u8);
        let mut key = [0u8; 32];
        for (i, k) in key.iter_mut().enumerate() {
            *k = (digit(b[2 * i])? << 4) | digit(b[2 * i + 1])?;
        }
        Some(Self(key))
    }

    /// The 48-bit signature of `frame` (STX through CRC), `link_id` and `timestamp`.
    pub fn signature(&self, frame: &[u8], link_id: u8, timestamp: u64) -> [u8; 6] {
        let mut h = Sha256::new();
        h.update(self.0);
        h.update(frame);
        h.update([link_id]);
        h.update(&timestamp.to_le_bytes()[..6]);
        let digest = h.finalize();
        let mut out = [0u8; 6];
        out.copy_from_slice(&digest[..6]);
        out
    }
}

/// Signing configuration for one link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SigningConfig {
    /// The shared secret.
    pub key: SigningKey,
    /// Our link id, written into every signed frame we send.
    pub link_id: u8,
    /// Signing timestamp (10 µs units since 2015-01-01) that corresponds to link time 0;
    /// std callers use [`crate::transport::signing_timestamp_now`].
    pub timestamp_at_t0: u64,
    /// Reject incoming frames that are unsigned or wrongly signed (the point of signing).
    pub require_signed_incoming: bool,
}

/// Outcome of checking an incoming frame's signature.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SignatureCheck {
    /// The frame carries no signature.
    Unsigned,
    /// Signed with our key, and newer than anything seen from that stream.
    Valid,
    /// Signed, but the signature does not match our key.
    BadSignature,
    /// Correct signature, but the timestamp is not newer than the last from the same stream.
    Replayed,
}

/// Number of (system, component, link) streams whose last timestamp we remember.
const STREAMS: usize = 8;

/// Outgoing timestamp generator and incoming replay guard for one signed link.
#[derive(Debug, Clone)]
pub struct Signer {
    config: SigningConfig,
    last_sent: u64,
    streams: [(u8, u8, u8, u64); STREAMS],
    used: usize,
    next_evict: usize,
}

impl Signer {
    /// A signer for `config`.
    pub fn new(config: SigningConfig) -> Self {
        Self {
            config,
            last_sent: 0,
            streams: [(0, 0, 0, 0); STREAMS],
            used: 0,
            next_evict: 0,
        }
    }

    /// The configuration this signer was made with.
    pub fn config(&self) -> &SigningConfig {
        &self.config
    }

    /// The timestamp for a frame sent at link time `t_us`: strictly increasing, as the
    /// specification requires, even when several frames go out within 10 µs.
    pub fn next_timestamp(&mut self, t_us: u64) -> u64 {
        let ts = self.config.timestamp_at_t0.saturating_add(t_us / 10);
        let ts = ts.max(self.last_sent.saturating_add(1)) & 0xFFFF_FFFF_FFFF;
        self.last_sent = ts;
        ts
    }

    /// Appends the 13-byte trailer to a frame whose incompat flag is already set.
    /// `frame` is STX through CRC; `out` receives the trailer.
    pub fn sign(&mut self, t_us: u64, frame: &[u8], out: &mut [u8; SIGNATURE_LEN]) {
        let ts = self.next_timestamp(t_us);
        let link_id = self.config.link_id;
        out[0] = link_id;
        out[1..7].copy_from_slice(&ts.to_le_bytes()[..6]);
        let sig = self.config.key.signature(frame, link_id, ts);
        out[7..13].copy_from_slice(&sig);
    }

    /// Checks the trailer of an incoming frame from `(sysid, compid)`; `frame` is STX
    /// through CRC. A valid frame advances that stream's timestamp.
    pub fn check(&mut self, sysid: u8, compid: u8, frame: &[u8], trailer: &[u8]) -> SignatureCheck {
        if trailer.len() != SIGNATURE_LEN {
            return SignatureCheck::Unsigned;
        }
        let link_id = trailer[0];
        let mut ts_bytes = [0u8; 8];
        ts_bytes[..6].copy_from_slice(&trailer[1..7]);
        let ts = u64::from_le_bytes(ts_bytes);
        let expected = self.config.key.signature(frame, link_id, ts);
        if !constant_time_eq(&expected, &trailer[7..13]) {
            return SignatureCheck::BadSignature;
        }
        let key = (sysid, compid, link_id);
        for s in self.streams[..self.used].iter_mut() {
            if (s.0, s.1, s.2) == key {
                if ts <= s.3 {
                    return SignatureCheck::Replayed;
                }
                s.3 = ts;
                return SignatureCheck::Valid;
            }
        }
        let slot = if self.used < STREAMS {
            self.used += 1;
            self.used - 1
        } else {
            let s = self.next_evict;
            self.next_evict = (self.next_evict + 1) % STREAMS;
            s
        };
        self.streams[slot] = (sysid, compid, link_id, ts);
        SignatureCheck::Valid
    }
}

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg() -> SigningConfig {
        SigningConfig {
            key: SigningKey([7; 32]),
            link_id: 3,
            timestamp_at_t0: 1_000,
            require_signed_incoming: true,
        }
    }

    #[test]
    fn timestamps_strictly_increase() {
        let mut s = Signer::new(cfg());
        let a = s.next_timestamp(0);
        let b = s.next_timestamp(0);
        let c = s.next_timestamp(5);
        let d = s.next_timestamp(1_000_000);
        assert_eq!(a, 1_000);
        assert!(b > a && c > b);
        assert_eq!(d, 1_000 + 100_000);
    }

    #[test]
    fn sign_then_check_and_replay() {
        let mut tx = Signer::new(cfg());
        let mut rx = Signer::new(cfg());
        let frame = [0xFD, 1, 1, 0, 0, 1, 1, 0, 0, 0, 42, 0x12, 0x34];
        let mut tr = [0u8; SIGNATURE_LEN];
        tx.sign(10, &frame, &mut tr);
        assert_eq!(rx.check(1, 1, &frame, &tr), SignatureCheck::Valid);
        assert_eq!(rx.check(1, 1, &frame, &tr), SignatureCheck::Replayed);
        let mut bad = tr;
        bad[12] ^= 1;
        assert_eq!(rx.check(1, 1, &frame, &bad), SignatureCheck::BadSignature);
        let mut other = Signer::new(SigningConfig {
            key: SigningKey([8; 32]),
            ..cfg()
        });
        let mut tr2 = [0u8; SIGNATURE_LEN];
        other.sign(20, &frame, &mut tr2);
        assert_eq!(rx.check(1, 1, &frame, &tr2), SignatureCheck::BadSignature);
    }

    #[test]
    fn hex_keys_parse() {
        let hex = "000102030405060708090a0b0c0d0e0f101112131415161718191A1B1C1D1E1F";
        let k = SigningKey::from_hex(hex).unwrap_or(SigningKey([0xFF; 32]));
        assert_eq!(k.0[1], 1);
        assert_eq!(k.0[31], 0x1F);
        assert!(SigningKey::from_hex(&hex[..62]).is_none());
        assert!(SigningKey::from_hex(&hex.replace('0', "g")).is_none());
    }

    #[test]
    fn passphrase_key_is_sha256_of_text() {
        // sha256("") = e3b0c442...
        let k = SigningKey::from_passphrase("");
        assert_eq!(&k.0[..4], &[0xe3, 0xb0, 0xc4, 0x42]);
    }
}
