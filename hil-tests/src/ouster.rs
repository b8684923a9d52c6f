//! The simulated OS0 as the real one arrives: UDP lidar packets and the metadata JSON
//! that decodes them (`subtrack sim --serve --ouster-udp`).
//!
//! The metadata describes the simulated sensor exactly (see [`sim_metadata`]): its
//! mode, the renderer's uniform beam elevations, and an OS0-like stagger whose beam
//! azimuth offsets are the stagger's own (`360° · pixel_shift_by_row / columns`), so
//! that ouster-sdk's (and the decoder's) XYZ of every pixel is the point the renderer
//! cast. No beam-origin offset (the renderer casts from the optical centre). The
//! renderer measures every beam of a destaggered column at that column's time; the
//! packets carry the staggered column's time, which is earlier or later by the shift
//! (up to 16/512 of a revolution, 3 ms at 10 Hz): the column timestamps are the
//! sensor's, the pixels the renderer's.
//!
//! [`OusterSink`] wraps the sink of the other sensors: each rendered scan becomes one
//! frame of packets, sent in measurement-id order and paced over [`SPREAD`] of the
//! scan period. A sensor sends each packet as soon as its columns are measured, so its
//! last packet leaves at the end of the scan; the simulator renders a scan whole at
//! its end, so pacing the packets over the whole next period would complete every
//! frame one period late (one served smoke run so: recall 0.43, below its 0.45). Over
//! a tenth of it (two runs: recall 0.55 and 0.61, every threshold of the scenario met)
//! the frame completes about when the sensor's would, and the packets still arrive
//! one by one, not as one burst into the receive buffer.

use crate::harness::{EPOCH_US, TOPIC_POINTS};
use crate::lidar::LidarConfig;
use crate::serve::SensorSink;
use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::time::{Duration, Instant};
use subtrack_perception::ouster::{
    ColumnWindow, DataFormat, LidarMode, PacketEncoder, Pixel, Profile, SensorIdentity,
    SensorMetadata, metadata_json,
};
use subtrack_perception::ros::PointCloud2;

/// The simulated sensor's serial number (`prod_sn`, 40 bits; not a real unit's).
pub const SIM_SERIAL: u64 = 990_000_000_001;
/// The simulated sensor's firmware (`build_rev`): 3.x, so packets carry a CRC-64.
pub const SIM_FIRMWARE: &str = "v3.1.0";
/// An OS0's beam azimuth offsets in a group of four beams, degrees (the shared
/// OS0-128 captures have 10.86, 3.57, -3.62, -10.67); the simulated stagger rounds them
/// to whole columns.
const OS0_AZIMUTHS_DEG: [f64; 4] = [10.9, 3.6, -3.6, -10.9];

/// The simulated sensor's `pixel_shift_by_row`: its beams' azimuth offsets (an OS0's
/// four, ±10.9° and ±3.6°) in columns.
pub fn sim_pixel_shifts(cfg: &LidarConfig) -> Vec<i32> {
    let w = f64::from(cfg.columns);
    (0..usize::from(cfg.channels))
        .map(|u| (OS0_AZIMUTHS_DEG[u % 4] * w / 360.0).round() as i32)
        .collect()
}

/// The metadata of the simulated sensor `cfg` in `profile`, sending lidar packets to
/// `udp_port_lidar`; `init_id` is its initialisation id (24 bits).
pub fn sim_metadata(
    cfg: &LidarConfig,
    profile: Profile,
    udp_port_lidar: u16,
    init_id: u32,
) -> SensorMetadata {
    let (h, w) = (u32::from(cfg.channels), u32::from(cfg.columns));
    let shifts = sim_pixel_shifts(cfg);
    let mut eye = [0.0; 16];
    for i in 0..4 {
        eye[i * 5] = 1.0;
    }
    // os_lidar is os_sensor turned 180° about z (Ouster's convention), same origin.
    let mut l2s = eye;
    l2s[0] = -1.0;
    l2s[5] = -1.0;
    SensorMetadata {
        format: DataFormat {
            pixels_per_column: h,
            columns_per_packet: 16,
            columns_per_frame: w,
            column_window: ColumnWindow {
                start: 0,
                end: w - 1,
            },
            profile,
            pixel_shift_by_row: shifts.clone(),
        },
        lidar_mode: Some(LidarMode {
            columns: w,
            hz: cfg.rate_hz.round() as u32,
        }),
        beam_altitude_angles: (0..cfg.channels)
            .map(|r| cfg.elevation(r).to_degrees())
            .collect(),
        beam_azimuth_angles: shifts
            .iter()
            .map(|&s| f64::from(s) * 360.0 / f64::from(w))
            .collect(),
        lidar_origin_to_beam_origin_mm: 0.0,
        beam_to_lidar_transform: eye,
        lidar_to_sensor_transform: l2s,
        init_id: init_id & 0x00ff_ffff,
        serial: SIM_SERIAL,
        firmware: SIM_FIRMWARE.into(),
        udp_port_lidar: Some(udp_port_lidar),
    }
}

/// The metadata JSON of [`sim_metadata`] (firmware 3.x layout, as the sensor's API
/// returns it).
pub fn sim_metadata_json(meta: &SensorMetadata) -> String {
    metadata_json(
        meta,
        &SensorIdentity {
            prod_line: format!("OS-0-{}", meta.format.pixels_per_column),
            udp_port_imu: meta.udp_port_lidar.map_or(7503, |p| p.wrapping_add(1)),
        },
    )
}

/// The pixels of an organised cloud in the ouster-ros `Point` layout (48-byte points:
/// intensity f32 at 16, reflectivity u16 at 24, ambient u16 at 28, range u32 at 32),
/// row-major: the destaggered image the encoder takes. Signal is the intensity rounded
/// and saturated to 16 bits, reflectivity saturated to 8.
pub fn cloud_pixels(data: &[u8], point_step: usize) -> Vec<Pixel> {
    let f32_at = |p: &[u8], a: usize| f32::from_le_bytes([p[a], p[a + 1], p[a + 2], p[a + 3]]);
    let u16_at = |p: &[u8], a: usize| u16::from_le_bytes([p[a], p[a + 1]]);
    data.chunks_exact(point_step.max(36))
        .map(|p| Pixel {
            range: u32::from_le_bytes([p[32], p[33], p[34], p[35]]),
            reflectivity: u16_at(p, 24).min(255) as u8,
            signal: f32_at(p, 16).round().clamp(0.0, 65_535.0) as u16,
            near_ir: u16_at(p, 28),
            ..Pixel::default()
        })
        .collect()
}

/// Frames of packets due at an instant.
type Batch = (Instant, Vec<Vec<u8>>);

/// A [`SensorSink`] that sends the lidar as Ouster UDP packets to `dest` and hands
/// every other topic to `inner`.
pub struct OusterSink<S> {
    inner: S,
    meta: SensorMetadata,
    encoder: PacketEncoder,
    period: Duration,
    tx: Option<Sender<Batch>>,
    sender: Option<std::thread::JoinHandle<()>>,
    stats: Arc<SendStats>,
}

/// What the packet sender did, for the end-of-run line.
#[derive(Debug, Default)]
pub struct SendStats {
    /// Packets sent.
    pub packets: AtomicU64,
    /// Frames sent.
    pub frames: AtomicU64,
    /// Packets the socket refused (no receiver yet, buffer full): lost, as on a wire.
    pub send_errors: AtomicU64,
}

impl<S: SensorSink> OusterSink<S> {
    /// Sends the lidar of the sensor `meta` describes (rotating at `rate_hz`) to `dest`
    /// from an ephemeral 127.0.0.1 port (or the unspecified address for a non-loopback
    /// `dest`).
    pub fn new(
        inner: S,
        meta: SensorMetadata,
        rate_hz: f64,
        dest: SocketAddr,
    ) -> std::io::Result<Self> {
        let local: SocketAddr = if dest.ip().is_loopback() {
            SocketAddr::new(dest.ip(), 0)
        } else if dest.is_ipv4() {
            "0.0.0.0:0".parse().map_err(std::io::Error::other)?
        } else {
            "[::]:0".parse().map_err(std::io::Error::other)?
        };
        let sock = UdpSocket::bind(local)?;
        let stats = Arc::new(SendStats::default());
        let (tx, rx) = channel();
        let st = stats.clone();
        let period = Duration::from_secs_f64(1.0 / rate_hz.max(1.0));
        let sender = std::thread::Builder::new()
            .name("ouster-udp".into())
            .spawn(move || send_loop(&sock, dest, period, &rx, &st))?;
        Ok(Self {
            inner,
            encoder: PacketEncoder::for_sensor(&meta),
            meta,
            period,
            tx: Some(tx),
            sender: Some(sender),
            stats,
        })
    }

    /// The sender's counts (shared: they grow while it sends).
    pub fn stats(&self) -> Arc<SendStats> {
        self.stats.clone()
    }

    /// Encodes one cloud (CDR) into the packets of one frame and queues them.
    fn send_cloud(&mut self, cdr: &[u8]) -> Result<(), String> {
        let cloud = PointCloud2::decode(cdr).map_err(|e| format!("cloud: {e}"))?;
        let (h, w) = (
            self.meta.format.pixels_per_column,
            self.meta.format.columns_per_frame,
        );
        if cloud.height != h || cloud.width != w {
            return Err(format!(
                "a {}x{} cloud for a {h}x{w} sensor",
                cloud.height, cloud.width
            ));
        }
        let stamp_ns = cloud.header.stamp.as_nanos();
        let period_ns = self.period.as_nanos() as u64;
        // The sensor counts frames while it spins: a dropped scan skips a frame id.
        let frame_id =
            ((stamp_ns / 1000).saturating_sub(EPOCH_US) * 1000 / period_ns.max(1)) as u16;
        let pixels = cloud_pixels(&cloud.data, cloud.point_step as usize);
        let ts = |m: u32| stamp_ns + u64::from(m) * period_ns / u64::from(w);
        let mut packets = Vec::new();
        self.encoder
            .encode(frame_id, &pixels, &ts, |b| packets.push(b.to_vec()))
            .map_err(|e| e.to_string())?;
        let tx = self.tx.as_ref().ok_or("the packet sender has stopped")?;
        tx.send((Instant::now(), packets))
            .map_err(|_| "the packet sender has stopped".to_string())
    }
}

/// The part of the scan period over which a frame's packets are paced.
pub const SPREAD: f64 = 0.1;

/// Sends each batch's packets evenly over [`SPREAD`] of a scan `period` from its
/// instant, in order (a late batch starts at once, after the one before).
fn send_loop(
    sock: &UdpSocket,
    dest: SocketAddr,
    period: Duration,
    rx: &Receiver<Batch>,
    stats: &SendStats,
) {
    while let Ok((at, packets)) = rx.recv() {
        let n = u32::try_from(packets.len().max(1)).unwrap_or(u32::MAX);
        let step = period.mul_f64(SPREAD) / n;
        let start = at.max(Instant::now());
        for (k, p) in (0u32..).zip(&packets) {
            let due = start + step * k;
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
            let c = match sock.send_to(p, dest) {
                Ok(_) => &stats.packets,
                Err(_) => &stats.send_errors,
            };
            c.fetch_add(1, Ordering::Relaxed);
        }
        stats.frames.fetch_add(1, Ordering::Relaxed);
    }
}

impl<S: SensorSink> SensorSink for OusterSink<S> {
    fn prepare(&mut self, topics: &[(&str, &str)], timeout: Duration) -> Result<(), String> {
        let others: Vec<(&str, &str)> = topics
            .iter()
            .copied()
            .filter(|(t, _)| *t != TOPIC_POINTS)
            .collect();
        self.inner.prepare(&others, timeout)
    }

    fn publish(
        &mut self,
        topic: &str,
        ros_type: &str,
        stamp_ns: u64,
        cdr: &[u8],
    ) -> Result<(), String> {
        if topic == TOPIC_POINTS {
            self.send_cloud(cdr)
        } else {
            self.inner.publish(topic, ros_type, stamp_ns, cdr)
        }
    }
}

impl<S> Drop for OusterSink<S> {
    /// Lets the sender finish the frames queued, then joins it.
    fn drop(&mut self) {
        self.tx = None;
        if let Some(h) = self.sender.take() {
            let _ = h.join();
        }
    }
}
