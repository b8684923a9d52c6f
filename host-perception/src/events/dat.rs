//! Prophesee DAT: after the `%` header, one byte of event type and one of record size,
//! then 8-byte little-endian records: u32 timestamp (us), u32 packing x in bits 13..0,
//! y in 27..14 and polarity in 31..28 (any non-zero value is ON).
//!
//! Only CD records are decoded: type `0x0C` (or `0x00`, written by old tools) with size 8;
//! any other pair is [`DecodeErrorKind::UnsupportedDatType`]. The 32-bit time wraps every
//! 2^32 us (71.6 min): a timestamp at least 2^31 below the previous one is a wrap.

use super::{
    DecodeError, DecodeErrorKind, DecodeStats, Event, EventSink, Format, Geometry, settle,
};

/// Event type byte of CD records.
pub const CD_TYPE: u8 = 0x0C;
/// Size byte of CD records.
pub const CD_SIZE: u8 = 8;

/// Streaming DAT decoder (for the bytes after the `%` header, starting with the type and
/// size bytes); the same contract as [`super::evt3::Decoder`].
#[derive(Debug, Clone)]
pub struct Decoder {
    geometry: Geometry,
    pos: u64,
    /// The type and size bytes are still to come.
    prelude: bool,
    carry: [u8; 8],
    carry_len: usize,
    last_t: u32,
    epoch: u64,
    stats: DecodeStats,
}

impl Decoder {
    /// A decoder for a stream from a sensor of this geometry, starting at offset 0.
    pub fn new(geometry: Geometry) -> Self {
        Self::with_offset(geometry, 0)
    }

    /// A decoder whose first byte is at stream offset `offset`.
    pub fn with_offset(geometry: Geometry, offset: u64) -> Self {
        Self {
            geometry,
            pos: offset,
            prelude: true,
            carry: [0; 8],
            carry_len: 0,
            last_t: 0,
            epoch: 0,
            stats: DecodeStats::default(),
        }
    }

    /// The geometry events are checked against.
    pub fn geometry(&self) -> Geometry {
        self.geometry
    }

    /// What has been decoded and skipped so far.
    pub fn stats(&self) -> DecodeStats {
        self.stats
    }

    /// Stream offset of the next byte the decoder expects.
    pub fn position(&self) -> u64 {
        self.pos
    }

    fn need(&self) -> usize {
        if self.prelude { 2 } else { 8 }
    }

    /// Decodes the next `bytes`; see [`super::evt3::Decoder::decode`].
    pub fn decode<S: EventSink>(
        &mut self,
        mut bytes: &[u8],
        sink: &mut S,
    ) -> Result<(), DecodeError> {
        while self.carry_len > 0 || (self.prelude && !bytes.is_empty()) {
            let need = self.need();
            let take = (need - self.carry_len).min(bytes.len());
            self.carry[self.carry_len..self.carry_len + take].copy_from_slice(&bytes[..take]);
            self.carry_len += take;
            bytes = &bytes[take..];
            self.pos += take as u64;
            self.stats.bytes += take as u64;
            if self.carry_len < need {
                return Ok(());
            }
            let rec = self.carry;
            self.carry_len = 0;
            self.pos -= need as u64;
            self.stats.bytes -= need as u64;
            if self.prelude {
                let (event_type, size) = (rec[0], rec[1]);
                let at = self.pos;
                self.pos += 2;
                self.stats.bytes += 2;
                if !(event_type == CD_TYPE || event_type == 0) || size != CD_SIZE {
                    return Err(DecodeError {
                        format: Format::Dat,
                        offset: at,
                        kind: DecodeErrorKind::UnsupportedDatType { event_type, size },
                    });
                }
                self.prelude = false;
            } else {
                self.run(&rec, sink)?;
            }
        }
        let whole = bytes.len() & !7;
        self.run(&bytes[..whole], sink)?;
        let rest = &bytes[whole..];
        self.carry[..rest.len()].copy_from_slice(rest);
        self.carry_len = rest.len();
        self.pos += rest.len() as u64;
        self.stats.bytes += rest.len() as u64;
        Ok(())
    }

    /// Ends the stream: [`DecodeErrorKind::Truncated`] if it stopped inside a record.
    pub fn finish(&self) -> Result<(), DecodeError> {
        // A stream that ends before its type and size bytes (an empty file, a header
        // cut short) is truncated, not an empty recording.
        if self.carry_len == 0 && !self.prelude {
            return Ok(());
        }
        Err(DecodeError {
            format: Format::Dat,
            offset: self.pos - self.carry_len as u64,
            kind: DecodeErrorKind::Truncated {
                need: self.need() as u8,
                got: self.carry_len as u8,
            },
        })
    }

    #[inline(always)]
    fn run<S: EventSink>(&mut self, recs: &[u8], sink: &mut S) -> Result<(), DecodeError> {
        let g = self.geometry;
        let mut last_t = self.last_t;
        let mut epoch = self.epoch;
        let mut wraps = 0;
        let mut fault = None;
        let mut n = 0usize;
        for (i, c) in recs.chunks_exact(8).enumerate() {
            let t = u32::from_le_bytes([c[0], c[1], c[2], c[3]]);
            let d = u32::from_le_bytes([c[4], c[5], c[6], c[7]]);
            let x = d & 0x3FFF;
            let y = (d >> 14) & 0x3FFF;
            if x >= u32::from(g.width) || y >= u32::from(g.height) {
                fault = Some((
                    i,
                    DecodeErrorKind::OutOfGeometry {
                        x,
                        y,
                        width: g.width,
                        height: g.height,
                    },
                ));
                break;
            }
            if t < last_t && last_t - t >= 1 << 31 {
                epoch += 1 << 32;
                wraps += 1;
            }
            last_t = t;
            sink.event(Event {
                t: epoch | u64::from(t),
                x: x as u16,
                y: y as u16,
                p: u8::from(d >> 28 != 0),
            });
            n += 1;
        }
        self.last_t = last_t;
        self.epoch = epoch;
        self.stats.events += n as u64;
        self.stats.time_wraps += wraps;
        settle(
            &mut self.pos,
            &mut self.stats.bytes,
            recs.len(),
            8,
            Format::Dat,
            fault,
        )
    }
}

/// Encodes events as a DAT body (type and size bytes, then records; no text header).
/// Times are taken modulo 2^32. For tests and fuzz seeds.
pub fn encode(events: &[Event]) -> Vec<u8> {
    let mut out = Vec::with_capacity(2 + events.len() * 8);
    out.extend_from_slice(&[CD_TYPE, CD_SIZE]);
    for e in events {
        out.extend_from_slice(&(e.t as u32).to_le_bytes());
        let d =
            u32::from(e.x & 0x3FFF) | (u32::from(e.y & 0x3FFF) << 14) | (u32::from(e.p & 1) << 28);
        out.extend_from_slice(&d.to_le_bytes());
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_split_anywhere_and_faults() {
        let ev: Vec<Event> = (0..100u64)
            .map(|i| Event {
                t: i * 1000,
                x: (i * 7 % 640) as u16,
                y: (i % 480) as u16,
                p: (i % 2) as u8,
            })
            .collect();
        let b = encode(&ev);
        for cut in 0..b.len().min(40) {
            let mut d = Decoder::new(Geometry::GEN3);
            let mut out = Vec::new();
            d.decode(&b[..cut], &mut out).unwrap();
            d.decode(&b[cut..], &mut out).unwrap();
            d.finish().unwrap();
            assert_eq!(out, ev);
        }
        let mut d = Decoder::new(Geometry::GEN3);
        let mut out = Vec::new();
        d.decode(&b[..b.len() - 3], &mut out).unwrap();
        assert_eq!(
            d.finish().unwrap_err().kind,
            DecodeErrorKind::Truncated { need: 8, got: 5 }
        );
        let e = Decoder::new(Geometry::GEN3)
            .decode(&[0x0D, 8], &mut out)
            .unwrap_err();
        assert_eq!(
            e.kind,
            DecodeErrorKind::UnsupportedDatType {
                event_type: 0x0D,
                size: 8
            }
        );
        let e = Decoder::with_offset(Geometry::new(64, 64), 100)
            .decode(&b, &mut out)
            .unwrap_err();
        assert!(matches!(e.kind, DecodeErrorKind::OutOfGeometry { .. }));
        assert_eq!((e.offset - 102) % 8, 0);
    }
}
