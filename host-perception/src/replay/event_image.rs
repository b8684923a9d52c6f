//! The event stream as pictures: each fusion cycle's window of events accumulated into
//! one RGB image (ON events blue, OFF events red, the events inside a blinking
//! cluster's circle green) with the camera's calibration beside it, so that the
//! cluster annotations, and the LiDAR clusters projected through the calibration, are
//! drawn over it in Foxglove's Image panel.
//!
//! Events are decoded from the packets a second time, here (the fusion node keeps no
//! pixels), and each is given its packet's stamp: a window's image holds the packets
//! stamped inside it, so it is exact to within one packet's span (5 ms in the demo).

use crate::events::{AnyDecoder, Event, EventSink};
use crate::ros::{CameraInfo, EventPacket, Header, Image};
use std::borrow::Cow;
use std::collections::VecDeque;
use subtrack_core::frames::Intrinsics;
use subtrack_core::{ImageCentroid, TimeUs};

// Each colour is one full channel: a lit pixel is then a single nonzero byte among
// zeros, which zstd stores as small as a mono8 pixel (measured on the demo's images:
// 15.5 KB an image at level 3, against 19.8 KB with mixed-channel colours).

/// Colour of a pixel whose last event in the window was ON (brighter): blue.
pub const ON: [u8; 3] = [0, 0, 255];
/// Colour of a pixel whose last event in the window was OFF (darker): red.
pub const OFF: [u8; 3] = [255, 0, 0];
/// Colour of a pixel with events inside a blinking cluster's circle: green.
pub const BLINK: [u8; 3] = [0, 255, 0];

/// Events older than this behind the newest packet are dropped, µs: a cycle is written
/// at most a scan and the pairing tolerance after its window (well under 1 s).
pub const KEEP_US: u64 = 1_000_000;
/// At most this many events are kept (12 bytes each: 96 MB), the oldest dropped first;
/// 8 Mev/s streams keep their whole last second.
pub const MAX_EVENTS: usize = 8_000_000;

/// Radius in pixels of a cluster's circle: the one its annotation draws, and the one
/// inside which its events are highlighted.
pub fn cluster_radius_px(c: &ImageCentroid) -> f64 {
    f64::from(c.pixels.max(1)).sqrt() * 0.75 + 3.0
}

#[derive(Debug, Clone, Copy)]
struct Stamped {
    t: TimeUs,
    x: u16,
    y: u16,
    on: bool,
}

struct Sink<'a> {
    t: TimeUs,
    out: &'a mut VecDeque<Stamped>,
}

impl EventSink for Sink<'_> {
    #[inline]
    fn event(&mut self, e: Event) {
        self.out.push_back(Stamped {
            t: self.t,
            x: e.x,
            y: e.y,
            on: e.p != 0,
        });
    }
}

/// One rendered image: RGB8, row by row, `width * 3` bytes a row.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// The pixels.
    pub rgb: &'a [u8],
    /// Events drawn.
    pub events: u64,
}

/// Accumulates recent events and renders a window of them (see the module docs).
#[derive(Default)]
pub struct EventImager {
    /// The decoder of the current stream, by (encoding, width, height).
    decoder: Option<((String, u32, u32), AnyDecoder)>,
    recent: VecDeque<Stamped>,
    rgb: Vec<u8>,
    /// Packets that could not be decoded (the fusion node reports them as faults).
    pub undecoded: u64,
}

impl EventImager {
    /// An empty imager.
    pub fn new() -> Self {
        Self::default()
    }

    /// Decodes the events of `packet`, stamped `t_us`; a packet in an encoding not
    /// decoded here, or one that fails, is counted in [`Self::undecoded`] and skipped.
    pub fn push(&mut self, t_us: TimeUs, packet: &EventPacket<'_>) {
        let key = (packet.encoding.clone(), packet.width, packet.height);
        if self.decoder.as_ref().is_none_or(|(k, _)| *k != key) {
            self.decoder = AnyDecoder::for_ros_packets(&key.0, key.1, key.2).map(|d| (key, d));
            self.recent.clear();
        }
        let Some((_, d)) = self.decoder.as_mut() else {
            self.undecoded += 1;
            return;
        };
        let mut sink = Sink {
            t: t_us,
            out: &mut self.recent,
        };
        if d.decode(&packet.events, &mut sink).is_err() {
            self.undecoded += 1;
            self.decoder = None;
        }
        let oldest = t_us.saturating_sub(KEEP_US);
        while self
            .recent
            .front()
            .is_some_and(|e| e.t < oldest || self.recent.len() > MAX_EVENTS)
        {
            self.recent.pop_front();
        }
    }

    /// The image of the events stamped in `from_us..=to_us`, those inside a circle of
    /// `blinking` highlighted; `None` before any packet was decoded.
    pub fn render(
        &mut self,
        from_us: TimeUs,
        to_us: TimeUs,
        blinking: &[ImageCentroid],
    ) -> Option<Frame<'_>> {
        let ((_, width, height), _) = self.decoder.as_ref()?;
        let (w, h) = (*width as usize, *height as usize);
        self.rgb.clear();
        self.rgb.resize(w * h * 3, 0);
        let circles: Vec<(f64, f64, f64)> = blinking
            .iter()
            .map(|c| {
                let r = cluster_radius_px(c);
                (f64::from(c.u), f64::from(c.v), r * r)
            })
            .collect();
        let mut events = 0;
        for e in self
            .recent
            .iter()
            .filter(|e| e.t >= from_us && e.t <= to_us)
        {
            let (x, y) = (usize::from(e.x), usize::from(e.y));
            if x >= w || y >= h {
                continue;
            }
            let (fx, fy) = (x as f64, y as f64);
            let inside = circles
                .iter()
                .any(|&(u, v, r2)| (fx - u).powi(2) + (fy - v).powi(2) <= r2);
            let colour = match (inside, e.on) {
                (true, _) => BLINK,
                (false, true) => ON,
                (false, false) => OFF,
            };
            let i = (y * w + x) * 3;
            self.rgb[i..i + 3].copy_from_slice(&colour);
            events += 1;
        }
        Some(Frame {
            width: *width,
            height: *height,
            rgb: &self.rgb,
            events,
        })
    }
}

impl Frame<'_> {
    /// As a `sensor_msgs/msg/Image` (`rgb8`) stamped `t_ns` in `frame_id`.
    pub fn ros(&self, t_ns: u64, frame_id: &str) -> Image<'_> {
        Image {
            header: Header::new(t_ns, frame_id),
            height: self.height,
            width: self.width,
            encoding: "rgb8".into(),
            is_bigendian: false,
            step: self.width * 3,
            data: Cow::Borrowed(self.rgb),
        }
    }
}

/// The pinhole matrices of `k`: `K` (3×3) and `P` (3×4, no stereo offset), row-major.
pub fn pinhole(k: &Intrinsics) -> ([f64; 9], [f64; 12]) {
    let (fx, fy, cx, cy) = (
        f64::from(k.fx),
        f64::from(k.fy),
        f64::from(k.cx),
        f64::from(k.cy),
    );
    (
        [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
        [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    )
}

/// The identity rotation, row-major (a monocular camera's `R`).
pub const IDENTITY: [f64; 9] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];

/// The configured intrinsics as a `sensor_msgs/msg/CameraInfo` stamped `t_ns` in
/// `frame_id`: `plumb_bob` with zero distortion (the pipeline's own pinhole model).
pub fn camera_info(k: &Intrinsics, t_ns: u64, frame_id: &str) -> CameraInfo {
    let (km, p) = pinhole(k);
    CameraInfo {
        header: Header::new(t_ns, frame_id),
        height: u32::from(k.height),
        width: u32::from(k.width),
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: km,
        r: IDENTITY,
        p,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// An EVT 2.0 packet (CD_ON 0x1, CD_OFF 0x0 words; TIME_HIGH 0x8) of `events`.
    fn packet(events: &[(u16, u16, bool)], width: u32, height: u32) -> EventPacket<'static> {
        let mut bytes = Vec::new();
        bytes.extend_from_slice(&(0x8u32 << 28).to_le_bytes());
        for &(x, y, on) in events {
            let w = (u32::from(on) << 28) | (u32::from(x) << 11) | u32::from(y);
            bytes.extend_from_slice(&w.to_le_bytes());
        }
        EventPacket {
            header: Header::new(1, "camera"),
            height,
            width,
            seq: 0,
            time_base: 0,
            encoding: "evt2".into(),
            is_bigendian: false,
            events: Cow::Owned(bytes),
        }
    }

    fn pixel(f: &Frame<'_>, x: usize, y: usize) -> [u8; 3] {
        let i = (y * f.width as usize + x) * 3;
        [f.rgb[i], f.rgb[i + 1], f.rgb[i + 2]]
    }

    #[test]
    fn a_window_shows_its_events_coloured_and_the_blinking_ones_highlighted() {
        let mut im = EventImager::new();
        assert!(im.render(0, 10, &[]).is_none());
        im.push(1_000, &packet(&[(10, 5, true), (20, 6, false)], 64, 32));
        im.push(2_000, &packet(&[(40, 16, true), (30, 30, false)], 64, 32));
        im.push(9_000, &packet(&[(1, 1, true)], 64, 32));
        assert_eq!(im.undecoded, 0);
        let blink = ImageCentroid {
            u: 41.0,
            v: 16.0,
            freq_hz: 1000.0,
            pixels: 4,
            events: 10,
        };
        let f = im.render(500, 2_500, &[blink]).unwrap();
        assert_eq!(
            (f.width, f.height, f.rgb.len(), f.events),
            (64, 32, 64 * 32 * 3, 4)
        );
        assert_eq!(pixel(&f, 10, 5), ON);
        assert_eq!(pixel(&f, 20, 6), OFF);
        assert_eq!(pixel(&f, 40, 16), BLINK);
        assert_eq!(pixel(&f, 30, 30), OFF, "outside the circle");
        assert_eq!(pixel(&f, 1, 1), [0, 0, 0], "after the window");
        let lit = f.rgb.chunks(3).filter(|p| p != &[0, 0, 0]).count();
        assert_eq!(lit, 4);
        let ros = f.ros(5, "camera");
        assert_eq!((ros.step, ros.encoding.as_str()), (192, "rgb8"));
    }

    #[test]
    fn old_events_are_dropped_and_bad_packets_counted() {
        let mut im = EventImager::new();
        im.push(0, &packet(&[(3, 3, true)], 16, 16));
        im.push(KEEP_US + 1, &packet(&[(4, 4, true)], 16, 16));
        assert_eq!(im.render(0, u64::MAX, &[]).unwrap().events, 1);
        let mut bad = packet(&[], 16, 16);
        bad.encoding = "mono".into();
        im.push(KEEP_US + 2, &bad);
        assert_eq!(im.undecoded, 1);
        assert!(im.render(0, u64::MAX, &[]).is_none());
    }

    #[test]
    fn camera_info_is_the_configured_pinhole() {
        let k = subtrack_core::frames::PAPER_RIG.intrinsics;
        let c = camera_info(&k, 1, "camera");
        assert_eq!((c.width, c.height), (1280, 720));
        assert_eq!(c.k, [823.0, 0.0, 640.0, 0.0, 823.0, 360.0, 0.0, 0.0, 1.0]);
        assert_eq!(c.p[2], 640.0);
        assert_eq!(c.p[6], 360.0);
    }
}
