//! MAVLink 2 framing: packing messages into bytes and finding frames in a byte stream.
//!
//! Both directions are allocation-free and work in the `no_std` build. The parser never
//! panics on any input: garbage bytes, truncated frames, bad checksums and unknown message
//! ids are skipped and counted in [`ParserStats`].

use mavlink::dialects::common::MavMessage;
use mavlink::{MavlinkVersion, Message};

use crate::signing::{IFLAG_SIGNED, SIGNATURE_LEN, SignatureCheck, Signer};

/// MAVLink 2 start-of-frame marker.
pub const STX_V2: u8 = 0xFD;
/// MAVLink 1 start-of-frame marker (recognised only to be skipped whole).
pub const STX_V1: u8 = 0xFE;
/// Bytes from STX through message id in a MAVLink 2 frame.
pub const HEADER_LEN: usize = 10;
/// Largest MAVLink 2 frame: header, 255 payload bytes, CRC and signature.
pub const MAX_FRAME_LEN: usize = HEADER_LEN + 255 + 2 + SIGNATURE_LEN;
/// Extension bytes kept per frame (see [`Frame::extensions`]).
pub const MAX_EXTENSION_BYTES: usize = 4;
/// Message id of ODOMETRY, whose extensions (`reset_counter`, `estimator_type`, `quality`)
/// the link needs and the `mavlink` crate leaves out in `no_std` builds.
pub const ODOMETRY_ID: u32 = 331;
/// Length of ODOMETRY's payload without its extensions.
pub const ODOMETRY_BASE_LEN: usize = 230;

/// The payload length without extensions of the messages whose extensions are carried
/// ([`ODOMETRY_ID`] only).
fn extension_offset(id: u32) -> Option<usize> {
    (id == ODOMETRY_ID).then_some(ODOMETRY_BASE_LEN)
}

/// CRC-16/MCRF4XX (the X.25 checksum MAVLink uses), one byte at a time.
pub fn crc_accumulate(crc: u16, byte: u8) -> u16 {
    let mut tmp = byte ^ (crc as u8);
    tmp ^= tmp << 4;
    (crc >> 8) ^ ((tmp as u16) << 8) ^ ((tmp as u16) << 3) ^ ((tmp as u16) >> 4)
}

/// The MAVLink checksum of `data` followed by the message's CRC_EXTRA byte.
pub fn crc(data: &[u8], extra: u8) -> u16 {
    let c = data.iter().fold(0xFFFF, |c, &b| crc_accumulate(c, b));
    crc_accumulate(c, extra)
}

/// True when the common dialect defines message `id`.
fn known_message(id: u32) -> bool {
    MavMessage::default_message_from_id(id).is_some()
}

/// One packed frame, ready to send.
#[derive(Clone)]
pub struct EncodedFrame {
    buf: [u8; MAX_FRAME_LEN],
    len: usize,
}

impl EncodedFrame {
    /// The frame's bytes.
    pub fn as_bytes(&self) -> &[u8] {
        &self.buf[..self.len]
    }
}

impl core::fmt::Debug for EncodedFrame {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(f, "EncodedFrame({:02x?})", self.as_bytes())
    }
}

/// Packs messages as one MAVLink 2 source (system id, component id, sequence counter),
/// signing them when a [`Signer`] is given.
#[derive(Debug, Clone)]
pub struct Encoder {
    system_id: u8,
    component_id: u8,
    sequence: u8,
}

impl Encoder {
    /// An encoder for frames sent as `(system_id, component_id)`.
    pub fn new(system_id: u8, component_id: u8) -> Self {
        Self {
            system_id,
            component_id,
            sequence: 0,
        }
    }

    /// Packs `msg`; with `signer`, sets the signed flag and appends the signature for link
    /// time `t_us`.
    pub fn encode(
        &mut self,
        msg: &MavMessage,
        signer: Option<&mut Signer>,
        t_us: u64,
    ) -> EncodedFrame {
        self.encode_extended(msg, &[], signer, t_us)
    }

    /// Packs `msg` followed by MAVLink 2 extension bytes the `mavlink` crate does not
    /// carry (for ODOMETRY: `reset_counter`, `estimator_type`, `quality`); `extensions` is
    /// ignored for other messages.
    pub fn encode_extended(
        &mut self,
        msg: &MavMessage,
        extensions: &[u8],
        signer: Option<&mut Signer>,
        t_us: u64,
    ) -> EncodedFrame {
        let mut f = EncodedFrame {
            buf: [0; MAX_FRAME_LEN],
            len: 0,
        };
        let id = msg.message_id();
        let mut payload = [0u8; 255];
        // `ser` for V2 already drops trailing zero bytes (keeping at least one).
        let mut n = msg.ser(MavlinkVersion::V2, &mut payload).min(255);
        if let Some(base) = extension_offset(id)
            && extensions.iter().any(|&b| b != 0)
        {
            // The base payload is zero-padded back to its full length, the extensions
            // appended, and trailing zeros dropped again (MAVLink 2 truncation).
            let ext = &extensions[..extensions.len().min(255 - base)];
            payload[n..base].fill(0);
            payload[base..base + ext.len()].copy_from_slice(ext);
            n = base + ext.len();
            while n > 1 && payload[n - 1] == 0 {
                n -= 1;
            }
        }
        let b = &mut f.buf;
        b[0] = STX_V2;
        b[1] = n as u8;
        b[2] = if signer.is_some() { IFLAG_SIGNED } else { 0 };
        b[3] = 0;
        b[4] = self.sequence;
        b[5] = self.system_id;
        b[6] = self.component_id;
        b[7..10].copy_from_slice(&id.to_le_bytes()[..3]);
        b[HEADER_LEN..HEADER_LEN + n].copy_from_slice(&payload[..n]);
        let c = crc(&b[1..HEADER_LEN + n], MavMessage::extra_crc(id));
        b[HEADER_LEN + n..HEADER_LEN + n + 2].copy_from_slice(&c.to_le_bytes());
        let mut len = HEADER_LEN + n + 2;
        if let Some(s) = signer {
            let mut trailer = [0u8; SIGNATURE_LEN];
            s.sign(t_us, &b[..len], &mut trailer);
            b[len..len + SIGNATURE_LEN].copy_from_slice(&trailer);
            len += SIGNATURE_LEN;
        }
        f.len = len;
        self.sequence = self.sequence.wrapping_add(1);
        f
    }
}

/// A frame whose checksum matched, with its decoded message.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Sender system id.
    pub system_id: u8,
    /// Sender component id.
    pub component_id: u8,
    /// Sender's sequence number.
    pub sequence: u8,
    /// The decoded message.
    pub message: MavMessage,
    /// Whether the frame was signed, and if so whether the signature checked out.
    pub signature: SignatureCheck,
    /// The first extension bytes of messages whose extensions the `mavlink` crate drops
    /// (ODOMETRY: `reset_counter`, `estimator_type`, `quality`), zero when absent.
    pub extensions: [u8; MAX_EXTENSION_BYTES],
}

/// Counters of what the parser skipped; every byte it drops is counted somewhere.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ParserStats {
    /// Frames decoded.
    pub frames: u64,
    /// Bytes skipped while looking for a start-of-frame marker.
    pub garbage_bytes: u64,
    /// Frames whose checksum did not match.
    pub bad_crc: u64,
    /// Frames with incompatibility flags we do not understand (skipped whole).
    pub bad_flags: u64,
    /// Frames with a message id outside the common dialect (resumed one byte on).
    pub unknown_id: u64,
    /// Frames whose checksum matched but whose payload did not decode (e.g. an enum value
    /// outside the dialect).
    pub undecodable: u64,
    /// MAVLink 1 frames (skipped whole; this link speaks MAVLink 2 only).
    pub v1_frames: u64,
    /// Signed frames whose signature did not match.
    pub bad_signature: u64,
    /// Signed frames that replayed an old timestamp.
    pub replayed: u64,
}

/// Streaming MAVLink 2 frame finder over a fixed buffer.
///
/// Feed bytes with [`FrameParser::feed`], then take frames with [`FrameParser::next_frame`]
/// until it returns `None`; repeat. A false start-of-frame marker costs one byte: after a
/// bad checksum the parser resumes at the byte after the marker, so a real frame hidden in
/// garbage is still found.
#[derive(Clone)]
pub struct FrameParser {
    buf: [u8; 2 * MAX_FRAME_LEN],
    len: usize,
    stats: ParserStats,
}

impl Default for FrameParser {
    fn default() -> Self {
        Self::new()
    }
}

impl core::fmt::Debug for FrameParser {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("FrameParser")
            .field("buffered", &self.len)
            .field("stats", &self.stats)
            .finish()
    }
}

impl FrameParser {
    /// An empty parser.
    pub const fn new() -> Self {
        Self {
            buf: [0; 2 * MAX_FRAME_LEN],
            len: 0,
            stats: ParserStats {
                frames: 0,
                garbage_bytes: 0,
                bad_crc: 0,
                bad_flags: 0,
                unknown_id: 0,
                undecodable: 0,
                v1_frames: 0,
                bad_signature: 0,
                replayed: 0,
            },
        }
    }

    /// What has been skipped so far.
    pub fn stats(&self) -> ParserStats {
        self.stats
    }

    /// Copies as much of `input` as fits into the buffer and returns how many bytes it took.
    /// Call [`FrameParser::next_frame`] until `None` before feeding the rest.
    pub fn feed(&mut self, input: &[u8]) -> usize {
        let n = input.len().min(self.buf.len() - self.len);
        self.buf[self.len..self.len + n].copy_from_slice(&input[..n]);
        self.len += n;
        n
    }

    fn drop_front(&mut self, n: usize) {
        let n = n.min(self.len);
        self.buf.copy_within(n..self.len, 0);
        self.len -= n;
    }

    /// The next complete frame in the buffer, or `None` when more bytes are needed.
    /// With `signer`, signed frames are verified; the verdict is in [`Frame::signature`].
    pub fn next_frame(&mut self, mut signer: Option<&mut Signer>) -> Option<Frame> {
        loop {
            // Skip to a start-of-frame marker.
            let start = self.buf[..self.len]
                .iter()
                .position(|&b| b == STX_V2 || b == STX_V1);
            match start {
                None => {
                    self.stats.garbage_bytes += self.len as u64;
                    self.len = 0;
                    return None;
                }
                Some(0) => {}
                Some(s) => {
                    self.stats.garbage_bytes += s as u64;
                    self.drop_front(s);
                }
            }
            if self.buf[0] == STX_V1 {
                // MAVLink 1: STX len seq sys comp msgid payload crc(2).
                if self.len < 6 {
                    return None;
                }
                let total = 8 + self.buf[1] as usize;
                if self.len < total {
                    return None;
                }
                let id = self.buf[5] as u32;
                let c = crc(&self.buf[1..total - 2], MavMessage::extra_crc(id));
                if known_message(id)
                    && c.to_le_bytes() == [self.buf[total - 2], self.buf[total - 1]]
                {
                    self.stats.v1_frames += 1;
                    self.drop_front(total);
                } else {
                    self.stats.bad_crc += 1;
                    self.drop_front(1);
                }
                continue;
            }
            if self.len < HEADER_LEN {
                return None;
            }
            let plen = self.buf[1] as usize;
            let iflags = self.buf[2];
            let signed = iflags & IFLAG_SIGNED != 0;
            let total = HEADER_LEN + plen + 2 + if signed { SIGNATURE_LEN } else { 0 };
            if iflags & !IFLAG_SIGNED != 0 {
                self.stats.bad_flags += 1;
                self.drop_front(1);
                continue;
            }
            if self.len < total {
                return None;
            }
            let id = u32::from_le_bytes([self.buf[7], self.buf[8], self.buf[9], 0]);
            if !known_message(id) {
                // Without the message's CRC_EXTRA the frame cannot be checked, so its length
                // cannot be trusted either (a truncated frame followed by a good one looks
                // exactly like this): resume one byte on, like a bad checksum.
                self.stats.unknown_id += 1;
                self.drop_front(1);
                continue;
            }
            let crc_end = HEADER_LEN + plen;
            let c = crc(&self.buf[1..crc_end], MavMessage::extra_crc(id));
            if c.to_le_bytes() != [self.buf[crc_end], self.buf[crc_end + 1]] {
                self.stats.bad_crc += 1;
                self.drop_front(1);
                continue;
            }
            let (sysid, compid, seq) = (self.buf[5], self.buf[6], self.buf[4]);
            let signature = match (signed, signer.as_deref_mut()) {
                (false, _) => SignatureCheck::Unsigned,
                // Without a signer we cannot judge; report it as bad so it is never trusted.
                (true, None) => SignatureCheck::BadSignature,
                (true, Some(s)) => s.check(
                    sysid,
                    compid,
                    &self.buf[..crc_end + 2],
                    &self.buf[crc_end + 2..total],
                ),
            };
            match signature {
                SignatureCheck::BadSignature if signer.is_some() => self.stats.bad_signature += 1,
                SignatureCheck::Replayed => self.stats.replayed += 1,
                _ => {}
            }
            let parsed = MavMessage::parse(MavlinkVersion::V2, id, &self.buf[HEADER_LEN..crc_end]);
            let mut extensions = [0u8; MAX_EXTENSION_BYTES];
            if let Some(base) = extension_offset(id)
                && plen > base
            {
                let k = (plen - base).min(MAX_EXTENSION_BYTES);
                extensions[..k]
                    .copy_from_slice(&self.buf[HEADER_LEN + base..HEADER_LEN + base + k]);
            }
            self.drop_front(total);
            match parsed {
                Ok(message) => {
                    self.stats.frames += 1;
                    return Some(Frame {
                        system_id: sysid,
                        component_id: compid,
                        sequence: seq,
                        message,
                        signature,
                        extensions,
                    });
                }
                Err(_) => {
                    self.stats.undecodable += 1;
                    continue;
                }
            }
        }
    }
}

/// Feeds `input` through `parser` and hands every frame to `on_frame`; a convenience for
/// callers that hold a whole datagram.
pub fn parse_all(
    parser: &mut FrameParser,
    mut input: &[u8],
    mut signer: Option<&mut Signer>,
    mut on_frame: impl FnMut(Frame),
) {
    loop {
        let n = parser.feed(input);
        input = &input[n..];
        while let Some(f) = parser.next_frame(signer.as_deref_mut()) {
            on_frame(f);
        }
        if input.is_empty() {
            return;
        }
    }
}

/// Parser, encoder and optional signer of one MAVLink endpoint, bundled: bytes in,
/// frames out, and messages in, bytes out.
#[derive(Debug, Clone)]
pub struct Codec {
    parser: FrameParser,
    encoder: Encoder,
    signer: Option<Signer>,
}

impl Codec {
    /// A codec sending as `(system_id, component_id)`, signing with `signing` if given.
    pub fn new(
        system_id: u8,
        component_id: u8,
        signing: Option<crate::signing::SigningConfig>,
    ) -> Self {
        Self {
            parser: FrameParser::new(),
            encoder: Encoder::new(system_id, component_id),
            signer: signing.map(Signer::new),
        }
    }

    /// Packs (and signs) `msg` at link time `t_us`.
    pub fn encode(&mut self, t_us: u64, msg: &MavMessage) -> EncodedFrame {
        self.encoder.encode(msg, self.signer.as_mut(), t_us)
    }

    /// Packs `msg` with extension bytes (see [`Encoder::encode_extended`]).
    pub fn encode_extended(&mut self, t_us: u64, msg: &MavMessage, ext: &[u8]) -> EncodedFrame {
        self.encoder
            .encode_extended(msg, ext, self.signer.as_mut(), t_us)
    }

    /// Finds every frame in `bytes` (continuing any frame split across calls).
    pub fn decode(&mut self, bytes: &[u8], on_frame: impl FnMut(Frame)) {
        parse_all(&mut self.parser, bytes, self.signer.as_mut(), on_frame);
    }

    /// What the parser skipped so far.
    pub fn parser_stats(&self) -> ParserStats {
        self.parser.stats()
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
    use super::*;
    use crate::signing::{SigningConfig, SigningKey};
    use mavlink::dialects::common::*;

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 6 << 16,
            mavtype: MavType::MAV_TYPE_GROUND_ROVER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn collect(p: &mut FrameParser, bytes: &[u8]) -> std::vec::Vec<Frame> {
        let mut v = std::vec::Vec::new();
        parse_all(p, bytes, None, |f| v.push(f));
        v
    }

    #[test]
    fn crc_matches_known_vector() {
        // CRC-16/MCRF4XX check value for "123456789" is 0x6F91.
        let c = b"123456789"
            .iter()
            .fold(0xFFFF, |c, &b| crc_accumulate(c, b));
        assert_eq!(c, 0x6F91);
    }

    #[test]
    fn matches_the_mavlink_crate_encoder() {
        let mut e = Encoder::new(1, 191);
        let ours = e.encode(&heartbeat(), None, 0);
        let mut theirs = [0u8; 300];
        let hdr = mavlink::MavHeader {
            system_id: 1,
            component_id: 191,
            sequence: 0,
        };
        let n = mavlink::write_v2_msg(&mut &mut theirs[..], hdr, &heartbeat()).unwrap();
        assert_eq!(ours.as_bytes(), &theirs[..n]);
    }

    #[test]
    fn round_trip_with_garbage_and_split_input() {
        let mut e = Encoder::new(1, 1);
        let a = e.encode(&heartbeat(), None, 0);
        let b = e.encode(&heartbeat(), None, 0);
        let mut stream = std::vec::Vec::new();
        stream.extend_from_slice(&[0x00, 0xFD, 0x05, 0xFE, 0x11]);
        stream.extend_from_slice(a.as_bytes());
        stream.extend_from_slice(&[0xFD, 9, 0, 0]);
        stream.extend_from_slice(b.as_bytes());
        let mut p = FrameParser::new();
        let mut got = std::vec::Vec::new();
        for chunk in stream.chunks(3) {
            parse_all(&mut p, chunk, None, |f| got.push(f));
        }
        assert_eq!(got.len(), 2);
        assert_eq!(got[0].sequence, 0);
        assert_eq!(got[1].sequence, 1);
        assert_eq!(got[0].message, heartbeat());
        let s = p.stats();
        assert_eq!(s.frames, 2);
        assert!(s.garbage_bytes + s.bad_crc > 0);
    }

    #[test]
    fn bad_crc_is_counted_and_the_next_frame_found() {
        let mut e = Encoder::new(1, 1);
        let mut a = e.encode(&heartbeat(), None, 0).as_bytes().to_vec();
        let n = a.len();
        a[n - 1] ^= 0xFF;
        let b = e.encode(&heartbeat(), None, 0);
        a.extend_from_slice(b.as_bytes());
        let mut p = FrameParser::new();
        let got = collect(&mut p, &a);
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].sequence, 1);
        assert_eq!(p.stats().bad_crc, 1);
    }

    #[test]
    fn truncated_frame_waits_then_resyncs() {
        let mut e = Encoder::new(1, 1);
        let a = e.encode(&heartbeat(), None, 0);
        let mut p = FrameParser::new();
        assert!(collect(&mut p, &a.as_bytes()[..8]).is_empty());
        // The truncated frame is followed by a full one: the bad CRC makes it resync.
        let got = collect(&mut p, a.as_bytes());
        assert_eq!(got.len(), 1);
    }

    #[test]
    fn signed_frames_verify_and_tampering_is_detected() {
        let cfg = SigningConfig {
            key: SigningKey([1; 32]),
            link_id: 0,
            timestamp_at_t0: 5,
            require_signed_incoming: true,
        };
        let mut tx = Signer::new(cfg);
        let mut rx = Signer::new(cfg);
        let mut e = Encoder::new(1, 1);
        let f = e.encode(&heartbeat(), Some(&mut tx), 100);
        assert_eq!(f.as_bytes()[2], IFLAG_SIGNED);
        assert_eq!(
            f.as_bytes().len(),
            HEADER_LEN + heartbeat_len() + 2 + SIGNATURE_LEN
        );
        let mut p = FrameParser::new();
        let mut got = std::vec::Vec::new();
        parse_all(&mut p, f.as_bytes(), Some(&mut rx), |f| got.push(f));
        assert_eq!(got[0].signature, SignatureCheck::Valid);
        let mut t = f.as_bytes().to_vec();
        let n = t.len();
        t[n - 1] ^= 1;
        let mut got = std::vec::Vec::new();
        let mut rx2 = Signer::new(cfg);
        parse_all(&mut p, &t, Some(&mut rx2), |f| got.push(f));
        assert_eq!(got[0].signature, SignatureCheck::BadSignature);
        assert_eq!(p.stats().bad_signature, 1);
    }

    fn heartbeat_len() -> usize {
        let mut b = [0u8; 255];
        heartbeat().ser(MavlinkVersion::V2, &mut b)
    }

    #[test]
    fn unknown_ids_are_skipped_and_v1_frames_dropped_whole() {
        let mut raw = std::vec![STX_V2, 1, 0, 0, 0, 1, 1, 0xEE, 0xEE, 0x00, 0x42, 0, 0];
        let mut e = Encoder::new(1, 1);
        raw.extend_from_slice(e.encode(&heartbeat(), None, 0).as_bytes());
        let mut p = FrameParser::new();
        let got = collect(&mut p, &raw);
        assert_eq!(got.len(), 1);
        assert_eq!(p.stats().unknown_id, 1);
        let mut v1 = [0u8; 300];
        let hdr = mavlink::MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        };
        let n = mavlink::write_v1_msg(&mut &mut v1[..], hdr, &heartbeat()).unwrap();
        let got = collect(&mut p, &v1[..n]);
        assert!(got.is_empty());
        assert_eq!(p.stats().v1_frames, 1);
    }

    #[test]
    fn arbitrary_bytes_never_panic() {
        // A small deterministic LCG stands in for the fuzzer in the unit tests.
        let mut x: u32 = 12345;
        let mut p = FrameParser::new();
        let mut buf = [0u8; 4096];
        for _ in 0..50 {
            for b in buf.iter_mut() {
                x = x.wrapping_mul(1664525).wrapping_add(1013904223);
                *b = if x >> 28 == 0 {
                    STX_V2
                } else {
                    (x >> 24) as u8
                };
            }
            parse_all(&mut p, &buf, None, |_| {});
        }
        assert!(p.stats().garbage_bytes > 0);
    }
}
