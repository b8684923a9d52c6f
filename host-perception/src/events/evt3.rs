//! Prophesee EVT 3.0: a streaming decoder and an encoder.
//!
//! Little-endian 16-bit words, type in bits 15..12:
//!
//! | type | word | fields |
//! |---|---|---|
//! | `0x0` | `ADDR_Y` | y in 10..0, system type in 11 (ignored) |
//! | `0x2` | `ADDR_X` | x in 10..0, polarity in 11; emits one event at (x, y, t) |
//! | `0x3` | `VECT_BASE_X` | x in 10..0, polarity in 11, for the vectors that follow |
//! | `0x4` | `VECT_12` | 12-bit mask: an event at base + i for each set bit i; base += 12 |
//! | `0x5` | `VECT_8` | 8-bit mask; base += 8 |
//! | `0x6` | `TIME_LOW` | time bits 11..0 |
//! | `0x7` | `CONTINUED_4` | payload of `OTHERS` (counted, skipped) |
//! | `0x8` | `TIME_HIGH` | time bits 23..12; the low bits restart at 0 |
//! | `0xA` | `EXT_TRIGGER` | value in bit 0, channel in 11..8 |
//! | `0xE` | `OTHERS` | monitoring (counted, skipped) |
//! | `0xF` | `CONTINUED_12` | payload of `OTHERS` (counted, skipped) |
//!
//! Types `0x1`, `0x9`, `0xB`, `0xC` and `0xD` are not defined and are errors.
//!
//! The 24-bit time base wraps every 2^24 us (16.78 s). The decoder extends it: a
//! `TIME_HIGH` at least 2048 steps (8.4 s) below the previous one is a wrap; a smaller
//! step back is taken as time going back (it never happens on real cameras, which step
//! `TIME_HIGH` by +1 or repeat it). Events (and triggers) before the first `TIME_HIGH`
//! have no known time: they are counted in [`DecodeStats::skipped_before_time`] and
//! dropped, as the camera vendor's own decoder does.

use super::{
    DecodeError, DecodeErrorKind, DecodeStats, Event, EventSink, Format, Geometry, Run, Trigger,
    settle,
};

/// Words per block of the fast path.
pub const BLOCK: usize = 32;
/// Runs held back before they go to the sink: several blocks' worth, so that a consumer
/// can overlap the cache misses of many pixels.
const RUNS: usize = 8 * BLOCK;

/// Set bits of every 12-bit vector mask, for the fast path's event count.
static POPCOUNT_12: [u8; 4096] = {
    let mut t = [0u8; 4096];
    let mut i = 1;
    while i < 4096 {
        t[i] = t[i >> 1] + (i & 1) as u8;
        i += 1;
    }
    t
};

/// A `TIME_HIGH` this many steps below the previous one is a wrap of the time base.
pub const WRAP_THRESHOLD: u32 = 2048;
// The fast path's wrap test `th + WRAP_THRESHOLD <= last` is the exact path's
// `th < last && last - th >= WRAP_THRESHOLD`.
/// Microseconds in one period of the 24-bit time base.
pub const TIME_PERIOD_US: u64 = 1 << 24;

/// Word type codes (bits 15..12).
pub mod word {
    /// `ADDR_Y`.
    pub const ADDR_Y: u16 = 0x0;
    /// `ADDR_X`.
    pub const ADDR_X: u16 = 0x2;
    /// `VECT_BASE_X`.
    pub const VECT_BASE_X: u16 = 0x3;
    /// `VECT_12`.
    pub const VECT_12: u16 = 0x4;
    /// `VECT_8`.
    pub const VECT_8: u16 = 0x5;
    /// `TIME_LOW`.
    pub const TIME_LOW: u16 = 0x6;
    /// `CONTINUED_4`.
    pub const CONTINUED_4: u16 = 0x7;
    /// `TIME_HIGH`.
    pub const TIME_HIGH: u16 = 0x8;
    /// `EXT_TRIGGER`.
    pub const EXT_TRIGGER: u16 = 0xA;
    /// `OTHERS`.
    pub const OTHERS: u16 = 0xE;
    /// `CONTINUED_12`.
    pub const CONTINUED_12: u16 = 0xF;
}

/// The decoder's registers: everything that carries from one word to the next.
#[derive(Debug, Clone, Copy, Default)]
struct Regs {
    have_time: bool,
    y: u16,
    base_x: u32,
    vect_p: u8,
    /// Last raw `TIME_HIGH` value (12 bits).
    time_high: u32,
    /// Wraps so far times 2^24.
    epoch: u64,
    /// epoch + time_high << 12.
    t_high: u64,
    /// Full time of the next event.
    t: u64,
}

/// Streaming EVT 3.0 decoder. Feed it byte slices of any length with [`Decoder::decode`];
/// call [`Decoder::finish`] at the end of the stream.
#[derive(Debug, Clone)]
pub struct Decoder {
    geometry: Geometry,
    regs: Regs,
    /// Stream offset of the next byte.
    pos: u64,
    /// First byte of a word split between two slices.
    carry: Option<u8>,
    stats: DecodeStats,
}

impl Decoder {
    /// A decoder for a stream from a sensor of this geometry, starting at offset 0.
    pub fn new(geometry: Geometry) -> Self {
        Self::with_offset(geometry, 0)
    }

    /// A decoder whose first byte is at stream offset `offset` (the header length, for
    /// files), so that error offsets count from the start of the file.
    pub fn with_offset(geometry: Geometry, offset: u64) -> Self {
        Self {
            geometry,
            regs: Regs::default(),
            pos: offset,
            carry: None,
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

    /// Time of the next event, once a `TIME_HIGH` has been seen.
    pub fn time(&self) -> Option<u64> {
        self.regs.have_time.then_some(self.regs.t)
    }

    /// Decodes the next `bytes` of the stream, handing every event and trigger to `sink`
    /// in stream order. A word split between two calls is completed by the next call.
    ///
    /// On a fault, the events before the faulty word have been handed to the sink, the
    /// rest of `bytes` is not decoded, and the decoder is positioned after the faulty
    /// word: to skip it, call again with the bytes from [`Decoder::position`] on.
    pub fn decode<S: EventSink>(
        &mut self,
        mut bytes: &[u8],
        sink: &mut S,
    ) -> Result<(), DecodeError> {
        if let Some(lo) = self.carry {
            let Some((&hi, rest)) = bytes.split_first() else {
                return Ok(());
            };
            self.carry = None;
            self.pos -= 1;
            self.stats.bytes -= 1;
            self.run(&[lo, hi], sink)?;
            bytes = rest;
        }
        let even = bytes.len() & !1;
        self.run(&bytes[..even], sink)?;
        if even < bytes.len() {
            self.carry = Some(bytes[even]);
            self.pos += 1;
            self.stats.bytes += 1;
        }
        Ok(())
    }

    /// Ends the stream: [`DecodeErrorKind::Truncated`] if it stopped inside a word.
    pub fn finish(&self) -> Result<(), DecodeError> {
        match self.carry {
            Some(_) => Err(DecodeError {
                format: Format::Evt3,
                offset: self.pos - 1,
                kind: DecodeErrorKind::Truncated { need: 2, got: 1 },
            }),
            None => Ok(()),
        }
    }

    /// Decodes whole words (`words.len()` is even): blocks of [`BLOCK`] words through the
    /// fast path, any block it declines (a fault, a trigger, no time yet) and the tail
    /// through the exact word-by-word path. The fast path's runs go to the sink up to
    /// [`RUNS`] at a time, always before anything the exact path hands over.
    #[inline(always)]
    fn run<S: EventSink>(&mut self, words: &[u8], sink: &mut S) -> Result<(), DecodeError> {
        let mut buf = [Run::default(); RUNS];
        let mut n = 0;
        let mut blocks = words.chunks_exact(2 * BLOCK);
        for blk in &mut blocks {
            if n + BLOCK > RUNS {
                sink.runs(&buf[..n]);
                n = 0;
            }
            let out = buf[n..]
                .first_chunk_mut::<BLOCK>()
                .and_then(|out| self.fast_block(blk, out));
            match out {
                Some(k) => n += k,
                None => {
                    sink.runs(&buf[..n]);
                    n = 0;
                    self.run_exact(blk, sink)?;
                }
            }
        }
        sink.runs(&buf[..n]);
        self.run_exact(blocks.remainder(), sink)
    }

    /// The fast path over one block of [`BLOCK`] words: one `match` per word on local
    /// copies of the registers, a [`Run`] written for each `ADDR_X` and non-empty vector.
    /// Returns the runs kept in `out`, or `None`, having changed nothing, if the block
    /// holds anything else (a fault, a trigger, an unknown word, a time wrap) or no time
    /// is known yet: the exact path then takes it.
    ///
    /// A branch-free version (every word's effect applied with selects, a run written
    /// at every word) compiled to about 120 instructions per word, most of them spills
    /// and selects of registers the word does not touch; this one is a few per word. Its
    /// branches follow the word types, which repeat in patterns the predictor learns
    /// (`ADDR_Y`, `ADDR_X` for noise; `TIME_LOW`, `ADDR_Y`, `VECT_BASE_X`, vectors for
    /// motion): `docs/benchmarks.md` has both, counted by cachegrind.
    #[inline(always)]
    fn fast_block(&mut self, blk: &[u8], out: &mut [Run; BLOCK]) -> Option<usize> {
        if !self.regs.have_time {
            return None;
        }
        let width = u64::from(self.geometry.width);
        let height = self.geometry.height;
        let mut r = self.regs;
        let (mut n, mut others, mut continued, mut events) = (0, 0u64, 0u64, 0u32);
        // The time as its two halves: `t_high` and the last TIME_LOW since (the time of
        // the next event is their sum; a TIME_HIGH clears the low half).
        let (mut hi, mut lo) = (r.t_high, r.t & 0xFFF);
        for (c, _) in blk.chunks_exact(2).zip(0..BLOCK) {
            let w = u16::from_le_bytes([c[0], c[1]]);
            let v11 = w & 0x7FF;
            match w >> 12 {
                word::ADDR_X => {
                    if u64::from(v11) >= width {
                        return None;
                    }
                    *out.get_mut(n)? = Run {
                        t: hi | lo,
                        x: v11,
                        y: r.y,
                        mask: 1,
                        p: ((w >> 11) & 1) as u8,
                    };
                    n += 1;
                    events += 1;
                }
                word::ADDR_Y => {
                    if v11 >= height {
                        return None;
                    }
                    r.y = v11;
                }
                word::TIME_LOW => lo = u64::from(w & 0xFFF),
                word::VECT_12 | word::VECT_8 => {
                    let (mask, step) = if w >> 12 == word::VECT_12 {
                        (w & 0xFFF, 12)
                    } else {
                        (w & 0xFF, 8)
                    };
                    if mask != 0 {
                        // The vector's last event must lie inside the sensor.
                        if u64::from(r.base_x) + 15 - u64::from(mask.leading_zeros()) >= width {
                            return None;
                        }
                        *out.get_mut(n)? = Run {
                            t: hi | lo,
                            x: r.base_x as u16,
                            y: r.y,
                            mask,
                            p: r.vect_p,
                        };
                        n += 1;
                        // A table, not `count_ones`: the baseline x86-64 target has no
                        // `popcnt`, and its fallback is a dozen instructions.
                        events += u32::from(POPCOUNT_12[usize::from(mask & 0xFFF)]);
                    }
                    r.base_x = r.base_x.saturating_add(step);
                }
                word::VECT_BASE_X => {
                    r.base_x = u32::from(v11);
                    r.vect_p = ((w >> 11) & 1) as u8;
                }
                word::TIME_HIGH => {
                    let th = u32::from(w & 0xFFF);
                    if th + WRAP_THRESHOLD <= r.time_high {
                        return None; // a wrap: the exact path counts it
                    }
                    r.time_high = th;
                    hi = r.epoch | (u64::from(th) << 12);
                    lo = 0;
                }
                word::OTHERS => others += 1,
                word::CONTINUED_4 | word::CONTINUED_12 => continued += 1,
                _ => return None, // triggers and undefined types
            }
        }
        r.t_high = hi;
        r.t = hi | lo;
        self.regs = r;
        let s = &mut self.stats;
        s.events += u64::from(events);
        s.others += others;
        s.continued += continued;
        s.bytes += blk.len() as u64;
        self.pos += blk.len() as u64;
        Some(n)
    }

    /// Decodes whole words one by one, exactly, with precise fault offsets.
    fn run_exact<S: EventSink>(&mut self, words: &[u8], sink: &mut S) -> Result<(), DecodeError> {
        let width = u32::from(self.geometry.width);
        let height = self.geometry.height;
        let mut r = self.regs;
        let mut events = 0u64;
        let mut skipped = 0u64;
        let mut others = 0u64;
        let mut continued = 0u64;
        let mut wraps = 0u64;
        let mut triggers = 0u64;
        let mut fault: Option<(usize, DecodeErrorKind)> = None;
        for (i, c) in words.chunks_exact(2).enumerate() {
            let w = u16::from_le_bytes([c[0], c[1]]);
            match w >> 12 {
                word::ADDR_Y => {
                    let y = w & 0x7FF;
                    if y >= height {
                        fault = Some((i, oob(0, u32::from(y), self.geometry)));
                        break;
                    }
                    r.y = y;
                }
                word::ADDR_X => {
                    let x = w & 0x7FF;
                    if u32::from(x) >= width {
                        fault = Some((i, oob(u32::from(x), u32::from(r.y), self.geometry)));
                        break;
                    }
                    if r.have_time {
                        sink.event(Event {
                            t: r.t,
                            x,
                            y: r.y,
                            p: ((w >> 11) & 1) as u8,
                        });
                        events += 1;
                    } else {
                        skipped += 1;
                    }
                }
                word::TIME_LOW => {
                    r.t = r.t_high | u64::from(w & 0xFFF);
                }
                word::TIME_HIGH => {
                    let th = u32::from(w & 0xFFF);
                    if r.have_time && th < r.time_high && r.time_high - th >= WRAP_THRESHOLD {
                        r.epoch += TIME_PERIOD_US;
                        wraps += 1;
                    }
                    r.have_time = true;
                    r.time_high = th;
                    r.t_high = r.epoch | (u64::from(th) << 12);
                    r.t = r.t_high;
                }
                word::VECT_BASE_X => {
                    r.base_x = u32::from(w & 0x7FF);
                    r.vect_p = ((w >> 11) & 1) as u8;
                }
                word::VECT_12 | word::VECT_8 => {
                    let (mask, step) = if w >> 12 == word::VECT_12 {
                        (u32::from(w & 0xFFF), 12)
                    } else {
                        (u32::from(w & 0xFF), 8)
                    };
                    if mask != 0 {
                        let top = u64::from(r.base_x) + 31 - u64::from(mask.leading_zeros());
                        if top >= u64::from(width) {
                            let x = u32::try_from(top).unwrap_or(u32::MAX);
                            fault = Some((i, oob(x, u32::from(r.y), self.geometry)));
                            break;
                        }
                        if r.have_time {
                            let mut m = mask;
                            while m != 0 {
                                let b = m.trailing_zeros();
                                sink.event(Event {
                                    t: r.t,
                                    x: (r.base_x + b) as u16,
                                    y: r.y,
                                    p: r.vect_p,
                                });
                                m &= m - 1;
                            }
                            events += u64::from(mask.count_ones());
                        } else {
                            skipped += u64::from(mask.count_ones());
                        }
                    }
                    r.base_x = r.base_x.saturating_add(step);
                }
                word::EXT_TRIGGER => {
                    if r.have_time {
                        sink.trigger(Trigger {
                            t: r.t,
                            id: ((w >> 8) & 0xF) as u8,
                            value: w & 1 == 1,
                        });
                        triggers += 1;
                    } else {
                        skipped += 1;
                    }
                }
                word::OTHERS => others += 1,
                word::CONTINUED_4 | word::CONTINUED_12 => continued += 1,
                t => {
                    fault = Some((
                        i,
                        DecodeErrorKind::UnknownWord {
                            word: u32::from(w),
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
            2,
            Format::Evt3,
            fault,
        )
    }
}

fn oob(x: u32, y: u32, g: Geometry) -> DecodeErrorKind {
    DecodeErrorKind::OutOfGeometry {
        x,
        y,
        width: g.width,
        height: g.height,
    }
}

/// Why an event or trigger cannot be encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    /// Times must not decrease.
    #[error("time {t} us is before the previous {previous} us")]
    TimeWentBack {
        /// The new time.
        t: u64,
        /// The previous time.
        previous: u64,
    },
    /// EVT 3.0 addresses have 11 bits.
    #[error("address x={x}, y={y} does not fit in 11 bits")]
    AddressTooLarge {
        /// Column.
        x: u16,
        /// Row.
        y: u16,
    },
    /// Trigger channels have 4 bits.
    #[error("trigger channel {0} does not fit in 4 bits")]
    TriggerIdTooLarge(u8),
}

/// Consecutive events of one row, time and polarity, packed into one vector.
#[derive(Debug, Clone, Copy)]
struct Group {
    t: u64,
    y: u16,
    p: u8,
    base: u32,
    mask: u32,
    last_x: u16,
}

/// EVT 3.0 encoder: turns a stream of events (times non-decreasing) into words, the way
/// an IMX636 does: `TIME_HIGH`/`TIME_LOW` when the time changes, `ADDR_Y` when the row
/// changes, `ADDR_X` for a lone event and `VECT_BASE_X` + `VECT_12` for runs of events
/// of one row, time and polarity with increasing x. Decoding the output gives back the
/// same events in the same order.
///
/// Time starts at 0, so a first event after 2^24 us is preceded by the `TIME_HIGH`
/// steps that bring the decoder's time base there; gaps longer than 2^22 us are bridged
/// the same way, so the decoder never mistakes a jump for a wrap.
#[derive(Debug, Clone, Default)]
pub struct Encoder {
    /// Time the decoder will stamp the next event with.
    cur_t: Option<u64>,
    /// The decoder's `t >> 12` (time base with wraps).
    cur_high: Option<u64>,
    cur_y: Option<u16>,
    /// The decoder's vector base and polarity.
    cur_base: Option<(u32, u8)>,
    group: Option<Group>,
    last_t: u64,
}

impl Encoder {
    /// An encoder at the start of a stream.
    pub fn new() -> Self {
        Self::default()
    }

    /// The text header of a `.raw` file for this geometry.
    pub fn header(geometry: Geometry) -> Vec<u8> {
        format!(
            "% evt 3.0\n% format EVT3;height={h};width={w}\n% geometry {w}x{h}\n% end\n",
            w = geometry.width,
            h = geometry.height
        )
        .into_bytes()
    }

    /// Appends the words for one event to `out` (some may be held back to pack a vector;
    /// [`Encoder::flush`] writes them).
    pub fn push(&mut self, e: Event, out: &mut Vec<u8>) -> Result<(), EncodeError> {
        if e.x >= Geometry::MAX_SIDE || e.y >= Geometry::MAX_SIDE {
            return Err(EncodeError::AddressTooLarge { x: e.x, y: e.y });
        }
        if e.t < self.last_t {
            return Err(EncodeError::TimeWentBack {
                t: e.t,
                previous: self.last_t,
            });
        }
        self.last_t = e.t;
        let p = e.p & 1;
        let x = u32::from(e.x);
        if let Some(g) = &mut self.group {
            if g.t == e.t && g.y == e.y && g.p == p && e.x > g.last_x && x < g.base + 12 {
                g.mask |= 1 << (x - g.base);
                g.last_x = e.x;
                return Ok(());
            }
            self.flush(out);
        }
        let base = match self.cur_base {
            Some((b, bp))
                if bp == p
                    && self.cur_t == Some(e.t)
                    && self.cur_y == Some(e.y)
                    && x >= b
                    && x < b + 12 =>
            {
                b
            }
            _ => x,
        };
        self.group = Some(Group {
            t: e.t,
            y: e.y,
            p,
            base,
            mask: 1 << (x - base),
            last_x: e.x,
        });
        Ok(())
    }

    /// Appends the words for one trigger (after any held-back events).
    pub fn trigger(&mut self, t: Trigger, out: &mut Vec<u8>) -> Result<(), EncodeError> {
        if t.id > 0xF {
            return Err(EncodeError::TriggerIdTooLarge(t.id));
        }
        if t.t < self.last_t {
            return Err(EncodeError::TimeWentBack {
                t: t.t,
                previous: self.last_t,
            });
        }
        self.flush(out);
        self.last_t = t.t;
        self.time(t.t, out);
        put(
            out,
            word::EXT_TRIGGER << 12 | u16::from(t.id) << 8 | u16::from(t.value),
        );
        Ok(())
    }

    /// Writes any held-back events. Call at the end of the stream (or of a packet).
    pub fn flush(&mut self, out: &mut Vec<u8>) {
        let Some(g) = self.group.take() else {
            return;
        };
        self.time(g.t, out);
        if self.cur_y != Some(g.y) {
            put(out, word::ADDR_Y << 12 | g.y);
            self.cur_y = Some(g.y);
        }
        if g.mask.count_ones() == 1 {
            let x = g.base + g.mask.trailing_zeros();
            put(out, word::ADDR_X << 12 | u16::from(g.p) << 11 | x as u16);
        } else {
            if self.cur_base != Some((g.base, g.p)) {
                put(
                    out,
                    word::VECT_BASE_X << 12 | u16::from(g.p) << 11 | g.base as u16,
                );
            }
            put(out, word::VECT_12 << 12 | g.mask as u16);
            self.cur_base = Some((g.base + 12, g.p));
        }
    }

    /// Brings the decoder's time to `t` (never backwards).
    fn time(&mut self, t: u64, out: &mut Vec<u8>) {
        if self.cur_t == Some(t) {
            return;
        }
        let high = t >> 12;
        if self.cur_high == Some(high) {
            put(out, word::TIME_LOW << 12 | (t & 0xFFF) as u16);
        } else {
            let mut c = match self.cur_high {
                Some(c) => c,
                None if high >= 4096 => {
                    put(out, word::TIME_HIGH << 12);
                    0
                }
                None => high,
            };
            while high - c > 1024 {
                c += 1024;
                put(out, word::TIME_HIGH << 12 | (c & 0xFFF) as u16);
            }
            put(out, word::TIME_HIGH << 12 | (high & 0xFFF) as u16);
            self.cur_high = Some(high);
            if t & 0xFFF != 0 {
                put(out, word::TIME_LOW << 12 | (t & 0xFFF) as u16);
            }
        }
        self.cur_t = Some(t);
        // A new time invalidates nothing else: the decoder keeps y and the vector base.
    }
}

#[inline(always)]
fn put(out: &mut Vec<u8>, w: u16) {
    out.extend_from_slice(&w.to_le_bytes());
}

/// Encodes a whole event list (times non-decreasing) into EVT 3.0 words, no header.
pub fn encode(events: &[Event]) -> Result<Vec<u8>, EncodeError> {
    let mut out = Vec::with_capacity(events.len() * 4);
    let mut enc = Encoder::new();
    for &e in events {
        enc.push(e, &mut out)?;
    }
    enc.flush(&mut out);
    Ok(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::events::EventBuffer;

    fn words(ws: &[u16]) -> Vec<u8> {
        ws.iter().flat_map(|w| w.to_le_bytes()).collect()
    }

    fn decode_all(bytes: &[u8], g: Geometry) -> (Result<(), DecodeError>, EventBuffer, Decoder) {
        let mut d = Decoder::new(g);
        let mut b = EventBuffer::default();
        let r = d.decode(bytes, &mut b).and_then(|()| d.finish());
        (r, b, d)
    }

    #[test]
    fn every_word_type() {
        let b = words(&[
            0x2005, // ADDR_X before time: skipped
            0x8001, // TIME_HIGH 1 -> t = 4096
            0x0007, // ADDR_Y 7
            0x2803, // ADDR_X 3, ON
            0x6010, // TIME_LOW 16 -> t = 4112
            0x3864, // VECT_BASE_X 100, ON
            0x4805, // VECT_12 bits 0, 2, 11 -> 100, 102, 111
            0x5003, // VECT_8 bits 0, 1 at base 112 -> 112, 113
            0xE123, // OTHERS
            0x7001, // CONTINUED_4
            0xF001, // CONTINUED_12
            0xA301, // EXT_TRIGGER id 3 rising
            0x0102, // ADDR_Y 258 with system bit clear
        ]);
        let (r, buf, d) = decode_all(&b, Geometry::IMX636);
        r.unwrap();
        let ev = |t, x, y, p| Event { t, x, y, p };
        assert_eq!(
            buf.events,
            vec![
                ev(4096, 3, 7, 1),
                ev(4112, 100, 7, 1),
                ev(4112, 102, 7, 1),
                ev(4112, 111, 7, 1),
                ev(4112, 112, 7, 1),
                ev(4112, 113, 7, 1),
            ]
        );
        assert_eq!(
            buf.triggers,
            vec![Trigger {
                t: 4112,
                id: 3,
                value: true
            }]
        );
        let s = d.stats();
        assert_eq!(
            (s.skipped_before_time, s.others, s.continued, s.events),
            (1, 1, 2, 6)
        );
    }

    #[test]
    fn time_high_resets_low_bits_and_wraps() {
        let b = words(&[
            0x8FFF, 0x6FFF, 0x2001, 0x8000, 0x2002, 0x8001, 0x6001, 0x2003,
        ]);
        let (r, buf, d) = decode_all(&b, Geometry::IMX636);
        r.unwrap();
        let t: Vec<u64> = buf.events.iter().map(|e| e.t).collect();
        assert_eq!(t, vec![0xFF_FFFF, 1 << 24, (1 << 24) + 4097]);
        assert_eq!(d.stats().time_wraps, 1);
    }

    #[test]
    fn faults_carry_offsets_and_keep_earlier_events() {
        let b = words(&[0x8000, 0x2001, 0x9000, 0x2002]);
        let (r, buf, d) = decode_all(&b, Geometry::IMX636);
        let e = r.unwrap_err();
        assert_eq!(e.offset, 4);
        assert!(matches!(
            e.kind,
            DecodeErrorKind::UnknownWord { word_type: 9, .. }
        ));
        assert_eq!(buf.events.len(), 1);
        assert_eq!(d.position(), 6);
        // x outside a 640-wide sensor, y outside a 480-high one, a vector past the edge.
        for (ws, off) in [
            (vec![0x8000, 0x2280], 2),
            (vec![0x8000, 0x01E0], 2),
            (vec![0x8000, 0x327A, 0x4800], 4),
        ] {
            let (r, _, _) = decode_all(&words(&ws), Geometry::GEN3);
            let e = r.unwrap_err();
            assert_eq!(e.offset, off);
            assert!(matches!(e.kind, DecodeErrorKind::OutOfGeometry { .. }));
        }
        let (r, _, _) = decode_all(&[0x00, 0x80, 0x01], Geometry::GEN3);
        assert_eq!(
            r.unwrap_err().kind,
            DecodeErrorKind::Truncated { need: 2, got: 1 }
        );
    }

    #[test]
    fn split_anywhere_gives_the_same_events() {
        let b = words(&[
            0x8001, 0x0007, 0x2803, 0x6010, 0x3864, 0x4805, 0x5003, 0xA301, 0x2001,
        ]);
        let (_, whole, _) = decode_all(&b, Geometry::IMX636);
        for cut in 0..=b.len() {
            let mut d = Decoder::new(Geometry::IMX636);
            let mut buf = EventBuffer::default();
            d.decode(&b[..cut], &mut buf).unwrap();
            d.decode(&b[cut..], &mut buf).unwrap();
            d.finish().unwrap();
            assert_eq!(buf, whole);
        }
    }

    /// Byte-by-byte feeding never fills a block, so it runs the exact path only: the
    /// fast path must agree with it on every stream, faults included.
    #[test]
    fn fast_path_agrees_with_the_exact_path() {
        let mut rng = crate::events::synth::Rng::new(5);
        for case in 0..400 {
            let n = 16 + rng.below(400) as usize;
            let ws: Vec<u16> = (0..n)
                .map(|i| {
                    if i == 0 {
                        return 0x8000 | rng.below(0x1000) as u16;
                    }
                    let r = rng.below(1000);
                    let ty: u16 = match r {
                        0..300 => 0x2,
                        300..500 => 0x0,
                        500..650 => 0x6,
                        650..700 => 0x8,
                        700..760 => 0x3,
                        760..860 => 0x4,
                        860..900 => 0x5,
                        900..940 => 0xE,
                        940..980 => [0x7, 0xF][rng.below(2) as usize],
                        _ => [0x1, 0x9, 0xA, 0xB, 0xC, 0xD][rng.below(6) as usize],
                    };
                    let v = rng.below(0x1000) as u16;
                    let v = if case % 4 == 0 { v } else { v % 600 };
                    (ty << 12) | v
                })
                .collect();
            let b = words(&ws);
            let g = Geometry::new(640, 700);
            let (r1, b1, d1) = decode_all(&b, g);
            let mut d2 = Decoder::new(g);
            let mut b2 = EventBuffer::default();
            let mut r2 = Ok(());
            for pair in b.chunks(1) {
                r2 = d2.decode(pair, &mut b2);
                if r2.is_err() {
                    break;
                }
            }
            let r2 = r2.and_then(|()| d2.finish());
            assert_eq!(r1, r2, "case {case}");
            assert_eq!(b1, b2, "case {case}");
            if r1.is_ok() {
                assert_eq!(d1.stats(), d2.stats(), "case {case}");
            }
        }
    }

    #[test]
    fn encoder_round_trip() {
        let mut ev = Vec::new();
        let mut t = 3u64;
        for i in 0..5000u32 {
            t += u64::from(i % 7) * 311 + if i % 1000 == 999 { 9_000_000 } else { 0 };
            let y = (i * 37 % 720) as u16;
            let n = 1 + i % 30;
            for k in 0..n {
                ev.push(Event {
                    t,
                    x: ((i * 13 + k * (1 + i % 3)) % 1280) as u16,
                    y,
                    p: (i % 2) as u8,
                });
            }
        }
        let bytes = encode(&ev).unwrap();
        let (r, buf, _) = decode_all(&bytes, Geometry::IMX636);
        r.unwrap();
        assert_eq!(buf.events, ev);
        assert!(bytes.len() < ev.len() * 2, "vectors must pack runs");
    }
}
