//! The event camera side of the node: ROS `EventPacket`s decoded (EVT 3.0 or 2.0) into
//! the events detector, its windows mapped from the camera's clock onto the log's.
//!
//! The camera stamps events with its own microsecond clock; the driver stamps each
//! packet's header with the ROS time of its first event. The offset between the two is
//! taken from the first packet that holds an event and kept (a fixed offset: the clocks
//! do not drift measurably over a log).

use super::EventSource;
use super::align::EventWindow;
use crate::events::cluster::JoinConfig;
use crate::events::detector::{Detector, DetectorConfig, Window};
use crate::events::{AnyDecoder, Event, EventSink, Geometry};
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

/// Decoder and detector, made when the first packet tells the encoding and geometry.
pub struct PacketDetector {
    params: EventParams,
    state: Option<(AnyDecoder, Detector, String, u32, u32)>,
    offset_us: Option<i128>,
    windows: Vec<(u64, u64, Vec<subtrack_core::ImageCentroid>)>,
    /// Packets decoded.
    pub packets: u64,
    /// Events decoded.
    pub events: u64,
}

impl PacketDetector {
    /// A detector with these settings.
    pub fn new(params: EventParams) -> Self {
        Self {
            params,
            state: None,
            offset_us: None,
            windows: Vec::new(),
            packets: 0,
            events: 0,
        }
    }

    fn map(&self, t: u64) -> TimeUs {
        let off = self.offset_us.unwrap_or(0);
        u64::try_from(i128::from(t) + off).unwrap_or(0)
    }

    fn drain(&mut self, out: &mut Vec<EventWindow>) {
        for (a, b, c) in std::mem::take(&mut self.windows) {
            out.push(EventWindow {
                t_start_us: self.map(a),
                t_end_us: self.map(b),
                centroids: c,
            });
        }
    }
}

impl Default for PacketDetector {
    fn default() -> Self {
        Self::new(EventParams::default())
    }
}

struct Sink<'a> {
    det: &'a mut Detector,
    windows: &'a mut Vec<(u64, u64, Vec<subtrack_core::ImageCentroid>)>,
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
    ) -> Result<(), String> {
        let fresh = match &self.state {
            Some((_, _, enc, w, h)) => {
                if *enc != packet.encoding || *w != packet.width || *h != packet.height {
                    return Err(format!(
                        "packet is {} {}x{}, the stream was {enc} {w}x{h}",
                        packet.encoding, packet.width, packet.height
                    ));
                }
                false
            }
            None => true,
        };
        if fresh {
            let dec = AnyDecoder::for_ros_packets(&packet.encoding, packet.width, packet.height)
                .ok_or_else(|| {
                    format!(
                        "unsupported encoding `{}` or geometry {}x{}",
                        packet.encoding, packet.width, packet.height
                    )
                })?;
            let mut cfg = DetectorConfig::new(dec.geometry());
            cfg.filter = self.params.filter;
            cfg.cluster = self.params.cluster;
            cfg.window_us = self.params.window_us;
            let det = Detector::new(&cfg).map_err(|e| e.to_string())?;
            self.state = Some((
                dec,
                det,
                packet.encoding.clone(),
                packet.width,
                packet.height,
            ));
        }
        let Some((dec, det, ..)) = self.state.as_mut() else {
            return Err("event decoder missing".into());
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
        if self.offset_us.is_none()
            && let Some(f) = first
        {
            self.offset_us = Some(i128::from(t_us) - i128::from(f));
        }
        self.drain(out);
        r.map_err(|e| e.to_string())
    }

    fn flush(&mut self, out: &mut Vec<EventWindow>) {
        if let Some((_, det, ..)) = self.state.as_mut() {
            let windows = &mut self.windows;
            det.finish(|w: &Window<'_>| {
                windows.push((
                    w.t_start,
                    w.t_end,
                    w.clusters.iter().map(|c| c.centroid()).collect(),
                ));
            });
        }
        self.drain(out);
    }
}
