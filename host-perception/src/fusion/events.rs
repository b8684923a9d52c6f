//! The event camera side of the node: ROS `EventPacket`s decoded (EVT 3.0 or 2.0) into
//! the events detector, its windows mapped from the camera's clock onto the log's.
//!
//! The camera stamps events with its own microsecond clock; the driver stamps each
//! packet's header with the host's time, at or after the packet's first event. The
//! offset between the two clocks is the smallest delay `header − first event` seen over
//! the last [`ClockMap::SPAN_US`] of camera time (a minimum filter: the driver's delays
//! only ever add), re-estimated with every packet, so the two clocks may drift apart
//! (100 ppm is 0.36 s an hour) and the mapping follows. A window that would map before
//! the host clock's zero is refused with an error. A change of encoding or geometry (a
//! camera restarted with other settings) starts a new decoder, detector and clock.

use super::EventSource;
use super::align::EventWindow;
use crate::events::cluster::JoinConfig;
use crate::events::detector::{Detector, DetectorConfig, Window};
use crate::events::filter::ConfigError;
use crate::events::{AnyDecoder, DecodeError, Event, EventSink, Geometry};
use crate::ros::EventPacket;
use subtrack_core::ImageCentroid;
use subtrack_core::TimeUs;

/// Settings of the event side: the detector's, less the geometry (from the packets).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EventParams {
    /// Frequency filter.
    pub filter: crate::events::filter::FilterConfig,
    /// Clustering.
    pub cluster: crate::events::cluster::ClusterConfig,
    /// Window length, µs.
    pub window_us: u64,
}

impl Default for EventParams {
    /// The detector's defaults, with the fragments of one patch joined for the default
    /// rig (fx 823 px) and LiDAR (1024 columns).
    fn default() -> Self {
        let d = DetectorConfig::new(Geometry::IMX636);
        let mut cluster = d.cluster;
        cluster.join = Some(JoinConfig::for_lidar(
            1024,
            subtrack_core::frames::PAPER_RIG.intrinsics.fx,
        ));
        Self {
            filter: d.filter,
            cluster,
            window_us: d.window_us,
        }
    }
}

/// How well an event cluster looks like a reflector lit by this robot's LiDAR: its
/// locked pixels (the area blinking at one frequency), discounted by how far its
/// frequency is from the scan rate `scan_hz` (halved at 10 % off). Unlike the event
/// count, it does not favour a fragment with a few busy pixels over a whole small sign.
pub fn quality(c: &ImageCentroid, scan_hz: f32) -> f32 {
    let off = if scan_hz > 0.0 {
        (c.freq_hz - scan_hz).abs() / scan_hz
    } else {
        0.0
    };
    c.pixels as f32 / (1.0 + (off / 0.1) * (off / 0.1))
}

/// Keeps the `capacity` clusters of best [`quality`] (ties: more events, then smaller
/// column, so the choice is deterministic), in order of quality; drops invalid ones.
pub fn keep_best(centroids: &mut Vec<ImageCentroid>, capacity: usize, scan_hz: f32) {
    centroids.retain(|c| c.validate().is_ok());
    centroids.sort_by(|a, b| {
        quality(b, scan_hz)
            .total_cmp(&quality(a, scan_hz))
            .then(b.events.cmp(&a.events))
            .then(a.u.total_cmp(&b.u))
    });
    centroids.truncate(capacity);
}

/// The camera-to-host clock offset, re-estimated from every packet: the minimum of the
/// delays `host stamp − camera time` over the last [`ClockMap::SPAN_US`] of camera time.
#[derive(Debug, Clone, Default)]
pub struct ClockMap {
    /// (camera time, delay), delays increasing from front to back (a monotonic queue:
    /// the front is the window's minimum).
    samples: std::collections::VecDeque<(u64, i128)>,
    /// Camera time of the latest sample.
    last_cam: Option<u64>,
    /// Times the estimate was started afresh (camera time went back, or the delay
    /// jumped by more than [`ClockMap::JUMP_US`]).
    pub resets: u64,
}

impl ClockMap {
    /// Camera time over which the smallest delay is taken, µs: long enough to hold
    /// packets the driver sent without delay, short enough that 100 ppm of drift moves
    /// the offset by 0.2 ms only.
    pub const SPAN_US: u64 = 2_000_000;
    /// A delay this far from the current estimate is a new clock (a camera restarted,
    /// the host's clock stepped), not jitter, µs.
    pub const JUMP_US: i128 = 1_000_000;

    /// Adds the delay of a packet whose first event has camera time `cam_us` and whose
    /// header stamp is `host_us`.
    pub fn observe(&mut self, cam_us: u64, host_us: TimeUs) {
        let delay = i128::from(host_us) - i128::from(cam_us);
        let jumped = self
            .offset_us()
            .is_some_and(|o| (delay - o).abs() > Self::JUMP_US);
        if self.last_cam.is_some_and(|l| cam_us < l) || jumped {
            self.samples.clear();
            self.resets += 1;
        }
        self.last_cam = Some(cam_us);
        while self.samples.back().is_some_and(|&(_, d)| d >= delay) {
            self.samples.pop_back();
        }
        self.samples.push_back((cam_us, delay));
        while self
            .samples
            .front()
            .is_some_and(|&(t, _)| t + Self::SPAN_US < cam_us)
        {
            self.samples.pop_front();
        }
    }

    /// The current offset `host − camera`, µs, once a packet with an event was seen.
    pub fn offset_us(&self) -> Option<i128> {
        self.samples.front().map(|&(_, d)| d)
    }

    /// Camera time `cam_us` on the host's clock; an error when it would fall before the
    /// host clock's zero or past its range (the offset is then wrong, not the time).
    pub fn map(&self, cam_us: u64) -> Result<TimeUs, EventPacketError> {
        let off = self.offset_us().unwrap_or(0);
        let t = i128::from(cam_us) + off;
        u64::try_from(t).map_err(|_| EventPacketError::Clock {
            cam_us,
            host_us: t,
            offset_us: off,
        })
    }

    /// Forgets everything (a new camera stream).
    pub fn restart(&mut self) {
        self.samples.clear();
        self.last_cam = None;
    }
}

/// Why an event packet, or a window it closed, could not be used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EventPacketError {
    /// No decoder for the packet's encoding and geometry.
    #[error("unsupported encoding `{encoding}` or geometry {width}x{height}")]
    Unsupported {
        /// The packet's `encoding` field.
        encoding: String,
        /// Its width.
        width: u32,
        /// Its height.
        height: u32,
    },
    /// The detector refused the configured settings for this geometry.
    #[error("event detector settings: {0}")]
    Settings(#[from] ConfigError),
    /// The packet's event words are damaged.
    #[error("{0}")]
    Decode(#[from] DecodeError),
    /// A window's camera time maps before the host clock's zero or past its range.
    #[error(
        "camera time {cam_us} us maps to {host_us} us on the host clock (offset {offset_us} us): \
         the packets' header stamps are inconsistent with their events"
    )]
    Clock {
        /// The camera time.
        cam_us: u64,
        /// Where it maps.
        host_us: i128,
        /// The offset host − camera.
        offset_us: i128,
    },
}

type Pending = Vec<(u64, u64, Vec<ImageCentroid>)>;

/// Decoder and detector, made when the first packet tells the encoding and geometry.
pub struct PacketDetector {
    params: EventParams,
    state: Option<(AnyDecoder, Detector, String, u32, u32)>,
    clock: ClockMap,
    windows: Pending,
    /// Packets decoded.
    pub packets: u64,
    /// Events decoded.
    pub events: u64,
    /// Times the encoding or geometry changed and the stream was started afresh.
    pub stream_changes: u64,
    /// Windows refused because their time mapped before the host clock's zero.
    pub refused_windows: u64,
}

impl PacketDetector {
    /// A detector with these settings.
    pub fn new(params: EventParams) -> Self {
        Self {
            params,
            state: None,
            clock: ClockMap::default(),
            windows: Vec::new(),
            packets: 0,
            events: 0,
            stream_changes: 0,
            refused_windows: 0,
        }
    }

    /// The camera-to-host clock estimate.
    pub fn clock(&self) -> &ClockMap {
        &self.clock
    }

    /// Maps the pending windows onto the host clock into `out`; the first window that
    /// cannot be mapped is the error (the others are still delivered).
    fn drain(&mut self, out: &mut Vec<EventWindow>) -> Result<(), EventPacketError> {
        let mut first_err = None;
        for (a, b, c) in std::mem::take(&mut self.windows) {
            match (self.clock.map(a), self.clock.map(b)) {
                (Ok(t_start_us), Ok(t_end_us)) => out.push(EventWindow {
                    t_start_us,
                    t_end_us,
                    centroids: c,
                }),
                (Err(e), _) | (_, Err(e)) => {
                    self.refused_windows += 1;
                    first_err.get_or_insert(e);
                }
            }
        }
        first_err.map_or(Ok(()), Err)
    }

    /// Makes the decoder and detector for `packet`'s encoding and geometry.
    fn start(&mut self, packet: &EventPacket<'_>) -> Result<(), EventPacketError> {
        let dec = AnyDecoder::for_ros_packets(&packet.encoding, packet.width, packet.height)
            .ok_or_else(|| EventPacketError::Unsupported {
                encoding: packet.encoding.clone(),
                width: packet.width,
                height: packet.height,
            })?;
        let mut cfg = DetectorConfig::new(dec.geometry());
        cfg.filter = self.params.filter;
        cfg.cluster = self.params.cluster;
        cfg.window_us = self.params.window_us;
        let det = Detector::new(&cfg)?;
        self.state = Some((
            dec,
            det,
            packet.encoding.clone(),
            packet.width,
            packet.height,
        ));
        Ok(())
    }

    /// Closes the current stream: its last window is mapped with the old clock.
    fn end_stream(&mut self) {
        if let Some((_, det, ..)) = self.state.as_mut() {
            det.finish(collect(&mut self.windows));
        }
    }
}

/// A window callback that keeps the window's times and centroids in `windows`.
fn collect(windows: &mut Pending) -> impl FnMut(&Window<'_>) + '_ {
    move |w: &Window<'_>| {
        windows.push((
            w.t_start,
            w.t_end,
            w.clusters.iter().map(|c| c.centroid()).collect(),
        ));
    }
}

impl Default for PacketDetector {
    fn default() -> Self {
        Self::new(EventParams::default())
    }
}

struct Sink<'a> {
    det: &'a mut Detector,
    windows: &'a mut Pending,
    first: Option<u64>,
    n: u64,
}

impl EventSink for Sink<'_> {
    #[inline(always)]
    fn event(&mut self, e: Event) {
        if self.first.is_none() {
            self.first = Some(e.t);
        }
        self.n += 1;
        let windows = &mut *self.windows;
        self.det.push(e, &mut |w: &Window<'_>| {
            windows.push((
                w.t_start,
                w.t_end,
                w.clusters.iter().map(|c| c.centroid()).collect(),
            ));
        });
    }
}

impl EventSource for PacketDetector {
    fn push_packet(
        &mut self,
        t_us: TimeUs,
        packet: &EventPacket<'_>,
        out: &mut Vec<EventWindow>,
    ) -> Result<(), EventPacketError> {
        let changed = self.state.as_ref().is_some_and(|(_, _, enc, w, h)| {
            *enc != packet.encoding || *w != packet.width || *h != packet.height
        });
        if changed {
            // A new stream: what the old one held is delivered on the old clock.
            self.end_stream();
            let r = self.drain(out);
            self.state = None;
            self.clock.restart();
            self.stream_changes += 1;
            r?;
        }
        if self.state.is_none() {
            self.start(packet)?;
        }
        // `start` set the decoder or returned its error.
        let Some((dec, det, ..)) = self.state.as_mut() else {
            return Err(EventPacketError::Unsupported {
                encoding: packet.encoding.clone(),
                width: packet.width,
                height: packet.height,
            });
        };
        let mut sink = Sink {
            det,
            windows: &mut self.windows,
            first: None,
            n: 0,
        };
        let r = dec.decode(&packet.events, &mut sink);
        let (first, n) = (sink.first, sink.n);
        self.packets += 1;
        self.events += n;
        if let Some(f) = first {
            self.clock.observe(f, t_us);
        }
        let mapped = self.drain(out);
        r?;
        mapped
    }

    fn flush(&mut self, out: &mut Vec<EventWindow>) {
        self.end_stream();
        // A window that cannot be mapped is counted in `refused_windows`.
        let _ = self.drain(out);
    }
}
