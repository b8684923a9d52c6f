//! Prophesee EVT 2.0: a streaming decoder (and a small encoder for tests and fuzz seeds).
//!
//! Little-endian 32-bit words, type in bits 31..28:
//!
//! | type | word | fields |
//! |---|---|---|
//! | `0x0` | `CD_OFF` | time bits 5..0 in 27..22, x in 21..11, y in 10..0 |
//! | `0x1` | `CD_ON` | same |
//! | `0x8` | `EV_TIME_HIGH` | time bits 33..6 in 27..0 |
//! | `0xA` | `EXT_TRIGGER` | time bits 5..0 in 27..22, channel in 12..8, value in bit 0 |
//! | `0xE` | `OTHERS` | counted, skipped |
//! | `0xF` | `CONTINUED` | counted, skipped |
//!
//! Other types are errors. The 34-bit time wraps every 2^34 us (4.8 h): a `TIME_HIGH`
//! at least 2^27 steps below the previous one is a wrap. Events before the first
//! `TIME_HIGH` are counted in [`DecodeStats::skipped_before_time`] and dropped.

use super::{
    DecodeError, DecodeErrorKind, DecodeStats, Event, EventSink, Format, Geometry, Trigger, settle,
};

/// Microseconds in one period of the 34-bit time.
pub const TIME_PERIOD_US: u64 = 1 << 34;
const WRAP_THRESHOLD: u32 = 1 << 27;

#[derive(Debug, Clone, Copy, Default)]
struct Regs {
    have_time: bool,
    time_high: u32,
    epoch: u64,
    t_high: u64,
}

/// Streaming EVT 2.0 decoder; the same contract as [`super::evt3::Decoder`].
#[derive(Debug, Clone)]
pub struct Decoder {
    geometry: Geometry,
    regs: Regs,
    pos: u64,
    carry: [u8; 4],
    carry_len: usize,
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
            regs: Regs::default(),
            pos: offset,
            carry: [0; 4],
            carry_len: 0,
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

    /// Decodes the next `bytes`; see [`super::evt3::Decoder::decode`].
    pub fn decode<S: EventSink>(
        &mut self,
        mut bytes: &[u8],
        sink: &mut S,
    ) -> Result<(), DecodeError> {
        if self.carry_len > 0 {
            let take = (4 - self.carry_len).min(bytes.len());
            self.carry[self.carry_len..self.carry_len + take].copy_from_slice(&bytes[..take]);
            self.carry_len += take;
            bytes = &bytes[take..];
            if self.carry_len < 4 {
                self.pos += take as u64;
                self.stats.bytes += take as u64;
                return Ok(());
            }
            let w = self.carry;
            self.pos -= (4 - take) as u64;
            self.stats.bytes -= (4 - take) as u64;
            self.carry_len = 0;
            self.run(&w, sink)?;
        }
        let whole = bytes.len() & !3;
        self.run(&bytes[..whole], sink)?;
        let rest = &bytes[whole..];
        self.carry[..rest.len()].copy_from_slice(rest);
        self.carry_len = rest.len();
        self.pos += rest.len() as u64;
        self.stats.bytes += rest.len() as u64;
        Ok(())
    }

    /// Ends the stream: [`DecodeErrorKind::Truncated`] if it stopped inside a word.
    pub fn finish(&self) -> Result<(), DecodeError> {
        if self.carry_len == 0 {
            return Ok(());
        }
        Err(DecodeError {
            format: Format::Evt2,
            offset: self.pos - self.carry_len as u64,
            kind: DecodeErrorKind::Truncated {
                need: 4,
                got: self.carry_len as u8,
            },
        })
    }

    #[inline(always)]
    fn run<S: EventSink>(&mut self, words: &[u8], sink: &mut S) -> Result<(), DecodeError> {
        let g = self.geometry;
        let mut r = self.regs;
        let (mut events, mut skipped, mut others, mut continued, mut wraps, mut triggers) =
            (0u64, 0u64, 0u64, 0u64, 0u64, 0u64);
        let mut fault = None;
        for (i, c) in words.chunks_exact(4).enumerate() {
            let w = u32::from_le_bytes([c[0], c[1], c[2], c[3]]);
            match w >> 28 {
                0x0 | 0x1 => {
                    let x = ((w >> 11) & 0x7FF) as u16;
                    let y = (w & 0x7FF) as u16;
                    if x >= g.width || y >= g.height {
                        fault = Some((
                            i,
                            DecodeErrorKind::OutOfGeometry {
                                x: u32::from(x),
                                y: u32::from(y),
                                width: g.width,
                                height: g.height,
                            },
                        ));
                        break;
                    }
                    if r.have_time {
                        sink.event(Event {
                            t: r.t_high | u64::from((w >> 22) & 0x3F),
                            x,
                            y,
                            p: (w >> 28) as u8,
                        });
                        events += 1;
                    } else {
                        skipped += 1;
                    }
                }
                0x8 => {
                    let th = w & 0x0FFF_FFFF;
                    if r.have_time && th < r.time_high && r.time_high - th >= WRAP_THRESHOLD {
                        r.epoch += TIME_PERIOD_US;
                        wraps += 1;
                    }
                    r.have_time = true;
                    r.time_high = th;
                    r.t_high = r.epoch | (u64::from(th) << 6);
                }
                0xA => {
                    if r.have_time {
                        sink.trigger(Trigger {
                            t: r.t_high | u64::from((w >> 22) & 0x3F),
                            id: ((w >> 8) & 0x1F) as u8,
                            value: w & 1 == 1,
                        });
                        triggers += 1;
                    } else {
                        skipped += 1;
                    }
                }
                0xE => others += 1,
                0xF => continued += 1,
                t => {
                    fault = Some((
                        i,
                        DecodeErrorKind::UnknownWord {
                            word: w,
                            word_type: t as u8,
                        },
                    ));
                    break;
                }
            }
        }
        self.regs = r;
        let s = &mut self.stats;
        s.events += events;
        s.skipped_before_time += skipped;
        s.others += others;
        s.continued += continued;
        s.time_wraps += wraps;
        s.triggers += triggers;
        settle(
            &mut self.pos,
            &mut s.bytes,
            words.len(),
            4,
            Format::Evt2,
            fault,
        )
    }
}

/// Encodes events (times non-decreasing, x and y below 2048) as EVT 2.0 words, no header;
/// `None` if an event breaks those rules. For tests and fuzz seeds.
pub fn encode(events: &[Event]) -> Option<Vec<u8>> {
    let mut out = Vec::with_capacity(events.len() * 4 + 64);
    let mut high: Option<u64> = None;
    let mut last = 0;
    for e in events {
        if e.t < last || e.x >= 2048 || e.y >= 2048 {
            return None;
        }
        last = e.t;
        let h = e.t >> 6;
        if high != Some(h) {
            let mut c = match high {
                Some(c) => c,
                None if h >= 1 << 28 => {
                    out.extend_from_slice(&0x8000_0000u32.to_le_bytes());
                    0
                }
                None => h,
            };
            while h - c > 1 << 26 {
                c += 1 << 26;
                out.extend_from_slice(&(0x8000_0000 | (c & 0x0FFF_FFFF) as u32).to_le_bytes());
            }
            out.extend_from_slice(&(0x8000_0000 | (h & 0x0FFF_FFFF) as u32).to_le_bytes());
            high = Some(h);
        }
        let w = (u32::from(e.p & 1) << 28)
            | (((e.t & 0x3F) as u32) << 22)
            | (u32::from(e.x) << 11)
            | u32::from(e.y);
        out.extend_from_slice(&w.to_le_bytes());
    }
    Some(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::events::EventBuffer;

    #[test]
    fn words_and_faults() {
        let ws: [u32; 6] = [
            0x1000_0801,
            0x8000_0010,
            0x1040_0801,
            0x0FC0_1002,
            0xA080_0301,
            0xE000_0000,
        ];
        let b: Vec<u8> = ws.iter().flat_map(|w| w.to_le_bytes()).collect();
        let mut d = Decoder::new(Geometry::GEN3);
        let mut buf = EventBuffer::default();
        d.decode(&b, &mut buf).unwrap();
        assert_eq!(
            buf.events,
            vec![
                Event {
                    t: 0x400 + 1,
                    x: 1,
                    y: 1,
                    p: 1
                },
                Event {
                    t: 0x400 + 63,
                    x: 2,
                    y: 2,
                    p: 0
                },
            ]
        );
        assert_eq!(
            buf.triggers,
            vec![Trigger {
                t: 0x402,
                id: 3,
                value: true
            }]
        );
        assert_eq!(d.stats().skipped_before_time, 1);
        let bad = [0x8000_0000u32, 0x3000_0000];
        let b: Vec<u8> = bad.iter().flat_map(|w| w.to_le_bytes()).collect();
        let e = Decoder::new(Geometry::GEN3)
            .decode(&b, &mut buf)
            .unwrap_err();
        assert_eq!(e.offset, 4);
    }

    #[test]
    fn round_trip_split_anywhere() {
        let ev: Vec<Event> = (0..300u64)
            .map(|i| Event {
                t: i * i * 977 + (1 << 35),
                x: (i * 7 % 640) as u16,
                y: (i % 480) as u16,
                p: (i % 2) as u8,
            })
            .collect();
        let b = encode(&ev).unwrap();
        for cut in [0, 1, 2, 3, 5, b.len() / 2 + 1, b.len()] {
            let mut d = Decoder::new(Geometry::GEN3);
            let mut out = Vec::new();
            d.decode(&b[..cut], &mut out).unwrap();
            d.decode(&b[cut..], &mut out).unwrap();
            d.finish().unwrap();
            assert_eq!(out, ev);
        }
    }
}
