//! Prophesee event streams: decoding (EVT 3.0, EVT 2.0, DAT), the per-pixel frequency
//! filter, frequency-aware 8-connectivity clustering, and a synthetic scene generator.
//!
//! Data flows one way: bytes → [`evt3::Decoder`] (or [`evt2::Decoder`], [`dat::Decoder`])
//! → [`Event`]s → [`detector::Detector`] (the frequency filter of [`filter`], then the
//! clustering of [`cluster`]) → one [`cluster::EventCluster`] list per window, each giving a
//! [`subtrack_core::ImageCentroid`].
//!
//! Decoders are streaming: feed them byte slices of any length (file chunks or the
//! payloads of ROS `event_camera_msgs/EventPacket` messages) and they carry their state
//! (time base, row, vector base, a partial word) from one slice to the next. They hand
//! each event to an [`EventSink`], so decoding can feed the detector with no buffer in
//! between.

pub mod cluster;
pub mod csv;
pub mod dat;
pub mod detector;
mod error;
pub mod evt2;
pub mod evt3;
pub mod filter;
pub mod header;
pub mod reader;
pub mod reference;
pub mod synth;

pub use error::{DecodeError, DecodeErrorKind, Error};
pub use reader::EventReader;

use core::fmt;

/// One change-detection (CD) event.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct Event {
    /// Timestamp in microseconds, extended across the format's time-base wraps.
    pub t: u64,
    /// Column, `0..width`.
    pub x: u16,
    /// Row, `0..height`.
    pub y: u16,
    /// Polarity: 1 when the brightness went up (ON), 0 when it went down (OFF).
    pub p: u8,
}

/// Events of one row, time and polarity, as one EVT 3.0 vector (or `ADDR_X`) word gives
/// them: an event at `(x + i, y, t, p)` for each set bit `i` of `mask`, in increasing
/// `i`. Decoders hand runs over so that a consumer can treat neighbouring pixels as one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct Run {
    /// Timestamp in microseconds, as [`Event::t`].
    pub t: u64,
    /// Column of bit 0 of `mask`.
    pub x: u16,
    /// Row.
    pub y: u16,
    /// Which of the 12 columns from `x` on hold an event (bit 0: `x`); may be 0.
    pub mask: u16,
    /// Polarity, as [`Event::p`].
    pub p: u8,
}

impl Run {
    /// Hands the run's events to `sink` one by one, in stream order.
    #[inline(always)]
    pub fn expand<S: EventSink + ?Sized>(&self, sink: &mut S) {
        let mut m = u32::from(self.mask);
        while m != 0 {
            sink.event(Event {
                t: self.t,
                x: self.x.wrapping_add(m.trailing_zeros() as u16),
                y: self.y,
                p: self.p,
            });
            m &= m - 1;
        }
    }
}

/// An external trigger edge (EVT 3.0 and EVT 2.0 `EXT_TRIGGER` words).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct Trigger {
    /// Timestamp in microseconds.
    pub t: u64,
    /// Trigger channel.
    pub id: u8,
    /// Level after the edge (true: rising edge).
    pub value: bool,
}

/// Sensor size in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Geometry {
    /// Columns.
    pub width: u16,
    /// Rows.
    pub height: u16,
}

impl Geometry {
    /// Sony IMX636 (EVK4, Gen4.1).
    pub const IMX636: Self = Self::new(1280, 720);
    /// Prophesee Gen3 (VGA).
    pub const GEN3: Self = Self::new(640, 480);
    /// Prophesee GenX320.
    pub const GENX320: Self = Self::new(320, 320);
    /// Largest side any decoder accepts (EVT addresses have 11 bits).
    pub const MAX_SIDE: u16 = 2048;

    /// A geometry from its size.
    pub const fn new(width: u16, height: u16) -> Self {
        Self { width, height }
    }
    /// Number of pixels.
    pub const fn pixels(self) -> usize {
        self.width as usize * self.height as usize
    }
    /// Whether both sides are in `1..=MAX_SIDE`.
    pub const fn is_valid(self) -> bool {
        self.width >= 1
            && self.height >= 1
            && self.width <= Self::MAX_SIDE
            && self.height <= Self::MAX_SIDE
    }
}

/// The encodings this module decodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Format {
    /// Prophesee EVT 3.0: 16-bit words, vectorised addresses.
    Evt3,
    /// Prophesee EVT 2.0: 32-bit words.
    Evt2,
    /// Prophesee DAT: 8-byte CD records.
    Dat,
}

impl fmt::Display for Format {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Evt3 => "EVT 3.0",
            Self::Evt2 => "EVT 2.0",
            Self::Dat => "DAT",
        })
    }
}

impl Format {
    /// The format named by a ROS `event_camera_msgs/EventPacket` `encoding` field
    /// (`evt3`, `evt2`), if this module decodes it.
    pub fn from_ros_encoding(encoding: &str) -> Option<Self> {
        match encoding {
            "evt3" | "evt3.0" => Some(Self::Evt3),
            "evt2" | "evt2.0" => Some(Self::Evt2),
            _ => None,
        }
    }
}

/// Receives decoded events. Decoders are generic over it, so the calls inline.
pub trait EventSink {
    /// One CD event, in stream order.
    fn event(&mut self, e: Event);
    /// Several CD events, in stream order (decoders hand over blocks this way).
    #[inline(always)]
    fn events(&mut self, es: &[Event]) {
        for &e in es {
            self.event(e);
        }
    }
    /// Several runs of events, in stream order (the EVT 3.0 decoder hands its fast
    /// path's output over this way); by default each run's events go to
    /// [`EventSink::event`].
    #[inline(always)]
    fn runs(&mut self, rs: &[Run]) {
        for r in rs {
            r.expand(self);
        }
    }
    /// One external trigger; ignored unless overridden.
    fn trigger(&mut self, _t: Trigger) {}
}

impl EventSink for Vec<Event> {
    #[inline(always)]
    fn event(&mut self, e: Event) {
        self.push(e);
    }
    #[inline(always)]
    fn events(&mut self, es: &[Event]) {
        self.extend_from_slice(es);
    }
}

impl<S: EventSink + ?Sized> EventSink for &mut S {
    #[inline(always)]
    fn event(&mut self, e: Event) {
        (**self).event(e);
    }
    #[inline(always)]
    fn events(&mut self, es: &[Event]) {
        (**self).events(es);
    }
    #[inline(always)]
    fn runs(&mut self, rs: &[Run]) {
        (**self).runs(rs);
    }
    #[inline(always)]
    fn trigger(&mut self, t: Trigger) {
        (**self).trigger(t);
    }
}

/// Collects both events and triggers.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct EventBuffer {
    /// CD events in stream order.
    pub events: Vec<Event>,
    /// Triggers in stream order.
    pub triggers: Vec<Trigger>,
}

impl EventSink for EventBuffer {
    #[inline(always)]
    fn event(&mut self, e: Event) {
        self.events.push(e);
    }
    #[inline(always)]
    fn events(&mut self, es: &[Event]) {
        self.events.extend_from_slice(es);
    }
    fn trigger(&mut self, t: Trigger) {
        self.triggers.push(t);
    }
}

/// Counts kept by every decoder: what was decoded and what was skipped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DecodeStats {
    /// Bytes consumed (header excluded).
    pub bytes: u64,
    /// CD events handed to the sink.
    pub events: u64,
    /// Triggers handed to the sink.
    pub triggers: u64,
    /// Event words skipped because no time word had been seen yet (real cameras and ROS
    /// drivers can start a stream mid-way; the events' times are unknown).
    pub skipped_before_time: u64,
    /// `OTHERS` words (monitoring data), counted and skipped.
    pub others: u64,
    /// `CONTINUED` words (payload of `OTHERS`), counted and skipped.
    pub continued: u64,
    /// Time-base wraps (EVT 3.0: every 2^24 us; EVT 2.0: 2^34 us; DAT: 2^32 us).
    pub time_wraps: u64,
}

/// Ends one decode call over `len` bytes of `word`-byte words: advances the stream
/// position and the byte count past the words consumed (the faulty one included), and
/// turns a fault at word `i` into an error at its absolute byte offset.
pub(crate) fn settle(
    pos: &mut u64,
    bytes: &mut u64,
    len: usize,
    word: u64,
    format: Format,
    fault: Option<(usize, DecodeErrorKind)>,
) -> Result<(), DecodeError> {
    match fault {
        None => {
            *pos += len as u64;
            *bytes += len as u64;
            Ok(())
        }
        Some((i, kind)) => {
            let offset = *pos + word * i as u64;
            *pos = offset + word;
            *bytes += word * i as u64 + word;
            Err(DecodeError {
                format,
                offset,
                kind,
            })
        }
    }
}

/// Any of the three decoders, chosen at run time.
#[derive(Debug, Clone)]
pub enum AnyDecoder {
    /// EVT 3.0.
    Evt3(evt3::Decoder),
    /// EVT 2.0.
    Evt2(evt2::Decoder),
    /// DAT.
    Dat(dat::Decoder),
}

impl AnyDecoder {
    /// A decoder for `format` and `geometry`; `offset` is the stream offset of the first
    /// byte it will see (the header length for files, 0 for packets).
    pub fn new(format: Format, geometry: Geometry, offset: u64) -> Self {
        match format {
            Format::Evt3 => Self::Evt3(evt3::Decoder::with_offset(geometry, offset)),
            Format::Evt2 => Self::Evt2(evt2::Decoder::with_offset(geometry, offset)),
            Format::Dat => Self::Dat(dat::Decoder::with_offset(geometry, offset)),
        }
    }

    /// A decoder for the payloads of ROS `event_camera_msgs/EventPacket` messages with
    /// this `encoding`, `width` and `height`; `None` for encodings not decoded here.
    pub fn for_ros_packets(encoding: &str, width: u32, height: u32) -> Option<Self> {
        let format = Format::from_ros_encoding(encoding)?;
        let g = Geometry::new(u16::try_from(width).ok()?, u16::try_from(height).ok()?);
        g.is_valid().then(|| Self::new(format, g, 0))
    }

    /// Decodes the next bytes of the stream. See [`evt3::Decoder::decode`].
    #[inline]
    pub fn decode<S: EventSink>(&mut self, bytes: &[u8], sink: &mut S) -> Result<(), DecodeError> {
        match self {
            Self::Evt3(d) => d.decode(bytes, sink),
            Self::Evt2(d) => d.decode(bytes, sink),
            Self::Dat(d) => d.decode(bytes, sink),
        }
    }

    /// Ends the stream: an error if it stopped inside a word.
    pub fn finish(&self) -> Result<(), DecodeError> {
        match self {
            Self::Evt3(d) => d.finish(),
            Self::Evt2(d) => d.finish(),
            Self::Dat(d) => d.finish(),
        }
    }

    /// What has been decoded and skipped so far.
    pub fn stats(&self) -> DecodeStats {
        match self {
            Self::Evt3(d) => d.stats(),
            Self::Evt2(d) => d.stats(),
            Self::Dat(d) => d.stats(),
        }
    }

    /// The format decoded.
    pub fn format(&self) -> Format {
        match self {
            Self::Evt3(_) => Format::Evt3,
            Self::Evt2(_) => Format::Evt2,
            Self::Dat(_) => Format::Dat,
        }
    }

    /// The geometry events are checked against.
    pub fn geometry(&self) -> Geometry {
        match self {
            Self::Evt3(d) => d.geometry(),
            Self::Evt2(d) => d.geometry(),
            Self::Dat(d) => d.geometry(),
        }
    }
}
