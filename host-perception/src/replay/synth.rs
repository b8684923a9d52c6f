//! A synthetic, recording-style robot log with ground truth: a person wearing a vest
//! with two retro-reflective bands walks ahead of a moving robot in a mine drift with
//! two reflective signs; an Ouster OS0-128 (ouster-ros `PointCloud2` layout) scans at
//! 10 Hz and a Prophesee IMX636 (EVT 3.0 `EventPacket`s) sees the bands and the sign in
//! its view blink each time the LiDAR's beams sweep over them; odometry at 50 Hz.
//!
//! It writes through the same CDR encoders and [`McapLogWriter`] a simulator uses,
//! so replay tests run on the bytes a robot would record. Everything is a function of
//! [`SceneParams`] (seeded noise), so the same parameters give the same file.

use super::writer::{McapLogWriter, WriteError};
use crate::events::Event;
use crate::events::evt3::Encoder;
use crate::lidar::cloud::{OUSTER_POINT_STEP, OusterPoint, ouster_fields};
use crate::lidar::kmeans::SplitMix64;
use crate::ros::{EventPacket, Header, Odometry, PointCloud2, Pose};
use std::borrow::Cow;
use std::io::{Seek, Write};
use subtrack_core::frames::SensorRig;

/// What the scene holds and how it is recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneParams {
    /// Log length, µs.
    pub duration_us: u64,
    /// ROS time of the log's start, µs.
    pub t0_us: u64,
    /// LiDAR revolution, µs.
    pub scan_period_us: u64,
    /// Columns per revolution (512, 1024 or 2048).
    pub columns: u32,
    /// Beams (rows).
    pub rings: u32,
    /// Vertical field of view, degrees (symmetric about the horizon).
    pub vertical_fov_deg: f64,
    /// Event packet length, µs.
    pub packet_us: u64,
    /// Uniform background event rate over the sensor, events/s.
    pub noise_rate_hz: f64,
    /// Seed of the noise.
    pub seed: u64,
    /// Robot forward speed, m/s, and turn rate, rad/s.
    pub robot_twist: (f64, f64),
    /// Person start position in the world, m, and velocity, m/s.
    pub person: ([f64; 2], [f64; 2]),
    /// Floor returns farther than this are lost (grazing incidence on a wet floor), m.
    pub floor_max_range: f64,
    /// Delay added to the log time of every event packet, µs (events lagging).
    pub events_delay_us: u64,
    /// Delay added to the log time of every scan, µs (events leading).
    pub cloud_delay_us: u64,
    /// Topics written.
    pub topics: [String; 3],
    /// Retro-reflective signs on the walls (world frame).
    pub signs: Vec<Sign>,
    /// Write EVT 2.0 packets (`encoding` `evt2`) instead of EVT 3.0.
    pub evt2: bool,
    /// The frame the clouds are written in.
    pub lidar_frame: LidarFrame,
}

/// The frame of the clouds, as ouster-ros offers them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LidarFrame {
    /// `os_sensor` (the housing; the rig's LiDAR mount), with no `/tf_static`.
    OsSensor,
    /// `os_lidar` (x towards the connector, 180° from `os_sensor`, origin
    /// [`OS0_LIDAR_Z_M`] above it), with `/tf_static` (`base_link → os_sensor →
    /// os_lidar`, `base_link →` [`EVENTS_FRAME`]) as ouster-ros and the camera driver
    /// publish it.
    OsLidarWithTf,
}

pub use super::writer::OS0_LIDAR_Z_M;

/// A retro-reflective sign: a vertical rectangle in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sign {
    /// Centre on the floor plane (x, y), m.
    pub centre: [f64; 2],
    /// Unit normal (horizontal), towards where it is seen from.
    pub normal: [f64; 2],
    /// Width, m.
    pub width: f64,
    /// Lower and upper edge heights, m.
    pub z: (f64, f64),
}

impl Default for SceneParams {
    fn default() -> Self {
        Self {
            duration_us: 2_000_000,
            t0_us: 1_700_000_000_000_000,
            scan_period_us: 100_000,
            columns: 512,
            rings: 128,
            vertical_fov_deg: 90.0,
            packet_us: 10_000,
            noise_rate_hz: 15_000.0,
            seed: 7,
            robot_twist: (0.3, 0.05),
            person: ([3.2, 0.4], [0.35, 0.05]),
            floor_max_range: 2.2,
            events_delay_us: 0,
            cloud_delay_us: 0,
            topics: [
                "/event_camera/events".into(),
                "/ouster/points".into(),
                "/odom".into(),
            ],
            // One ahead-left (in the camera's view) and one to the right (outside it).
            evt2: false,
            lidar_frame: LidarFrame::OsSensor,
            signs: vec![
                Sign {
                    centre: [8.5, 2.6],
                    normal: [-1.0, 0.0],
                    width: 0.45,
                    z: (1.7, 2.0),
                },
                Sign {
                    centre: [0.8, -2.6],
                    normal: [0.0, 1.0],
                    width: 0.45,
                    z: (1.4, 1.7),
                },
            ],
        }
    }
}

/// The topic of the static transforms.
pub const TF_STATIC_TOPIC: &str = "/tf_static";

/// The event packets' `frame_id` (metavision_driver's default), which the log's
/// `/tf_static` places as the camera's optical frame.
pub const EVENTS_FRAME: &str = "event_camera";

/// Height of the vest bands' lower and upper edges above the floor, m.
pub const BANDS: [(f64, f64); 2] = [(1.10, 1.20), (1.35, 1.45)];
/// Width of the bands, m.
pub const BAND_WIDTH: f64 = 0.36;
/// Reflectivity of the bands and signs (Ouster scale: retro-reflective above 100).
pub const REFLECTOR: u16 = 250;

/// The truth for one scan.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TruthScan {
    /// Stamp of the scan (its start), µs.
    pub t_us: u64,
    /// When the beams crossed the person, µs.
    pub t_cross_us: u64,
    /// Centroid of the two bands (area-weighted) in the world frame at that time, m.
    pub bands_world: [f64; 3],
    /// LiDAR points that fell on the bands this scan.
    pub band_points: u32,
    /// Whether the bands are in the camera's view (and blinking).
    pub in_camera: bool,
}

/// The ground truth of a scene.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct Truth {
    /// One entry per scan.
    pub scans: Vec<TruthScan>,
    /// Event packets written.
    pub packets: u64,
    /// Events written.
    pub events: u64,
}

#[derive(Clone, Copy)]
struct Rect {
    centre: [f64; 3],
    normal: [f64; 2],
    width: f64,
    z: (f64, f64),
    refl: u16,
    band: bool,
}

fn robot_pose(p: &SceneParams, t: f64) -> [f64; 3] {
    let (v, w) = p.robot_twist;
    let yaw = w * t;
    if w.abs() < 1e-9 {
        [v * t, 0.0, 0.0]
    } else {
        [v / w * yaw.sin(), v / w * (1.0 - yaw.cos()), yaw]
    }
}

fn person_xy(p: &SceneParams, t: f64) -> [f64; 2] {
    let (s, v) = p.person;
    [s[0] + v[0] * t, s[1] + v[1] * t]
}

/// LiDAR origin (world) and yaw at time `t` (s since the log start).
fn lidar_at(p: &SceneParams, rig: &SensorRig, t: f64) -> ([f64; 3], f64) {
    let [x, y, yaw] = robot_pose(p, t);
    let m = rig.lidar.translation;
    let (s, c) = yaw.sin_cos();
    let (mx, my) = (f64::from(m.x), f64::from(m.y));
    (
        [x + c * mx - s * my, y + s * mx + c * my, f64::from(m.z)],
        yaw + f64::from(rig.lidar.yaw),
    )
}

fn rects(p: &SceneParams, rig: &SensorRig, t: f64) -> Vec<Rect> {
    let (o, _) = lidar_at(p, rig, t);
    let pp = person_xy(p, t);
    let d = [o[0] - pp[0], o[1] - pp[1]];
    let n = (d[0] * d[0] + d[1] * d[1]).sqrt().max(1e-6);
    let normal = [d[0] / n, d[1] / n];
    let mut out = Vec::new();
    // The bands lie on the torso's surface, 1 cm proud of it so they are hit first.
    for &(lo, hi) in &BANDS {
        out.push(Rect {
            centre: [pp[0] + normal[0] * 0.01, pp[1] + normal[1] * 0.01, 0.0],
            normal,
            width: BAND_WIDTH,
            z: (lo, hi),
            refl: REFLECTOR,
            band: true,
        });
    }
    out.push(Rect {
        centre: [pp[0], pp[1], 0.0],
        normal,
        width: 0.42,
        z: (0.85, 1.65),
        refl: 25,
        band: false,
    });
    for sign in &p.signs {
        out.push(Rect {
            centre: [sign.centre[0], sign.centre[1], 0.0],
            normal: sign.normal,
            width: sign.width,
            z: sign.z,
            refl: 240,
            band: false,
        });
    }
    out
}

/// Hits a ray (origin `o`, unit direction `d`) with the rectangles; nearest wins.
fn cast(o: [f64; 3], d: [f64; 3], rs: &[Rect]) -> Option<(f64, Rect)> {
    let mut best: Option<(f64, Rect)> = None;
    for r in rs {
        let dn = d[0] * r.normal[0] + d[1] * r.normal[1];
        if dn.abs() < 1e-9 {
            continue;
        }
        let s = ((r.centre[0] - o[0]) * r.normal[0] + (r.centre[1] - o[1]) * r.normal[1]) / dn;
        if s <= 0.0 || best.is_some_and(|(b, _)| s >= b) {
            continue;
        }
        let x = [o[0] + s * d[0], o[1] + s * d[1], o[2] + s * d[2]];
        let u = (x[0] - r.centre[0]) * -r.normal[1] + (x[1] - r.centre[1]) * r.normal[0];
        if u.abs() <= r.width / 2.0 && x[2] >= r.z.0 && x[2] <= r.z.1 {
            best = Some((s, *r));
        }
    }
    best
}

/// Azimuth of column `c`: ouster-ros starts a scan facing backwards, so the front
/// (where the camera looks) is swept at mid-scan.
fn column_azimuth(p: &SceneParams, c: u32) -> f64 {
    std::f64::consts::PI - std::f64::consts::TAU * (f64::from(c) + 0.5) / f64::from(p.columns)
}

fn ring_elevation(p: &SceneParams, r: u32) -> f64 {
    let half = p.vertical_fov_deg.to_radians() / 2.0;
    half - 2.0 * half * (f64::from(r) + 0.5) / f64::from(p.rings)
}

/// Fraction of the scan at which the beams point along azimuth `az` (lidar frame).
fn sweep_fraction(az: f64) -> f64 {
    let f = (std::f64::consts::PI - az) / std::f64::consts::TAU;
    f.rem_euclid(1.0)
}

/// Projects a world point into the camera at time `t`: pixel, or `None` behind it.
fn project(p: &SceneParams, rig: &SensorRig, t: f64, x: [f64; 3]) -> Option<(f64, f64)> {
    let (o, yaw) = lidar_at(p, rig, t);
    let (s, c) = yaw.sin_cos();
    let d = [x[0] - o[0], x[1] - o[1], x[2] - o[2]];
    let l = [c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]];
    let ct = rig.camera.translation;
    let q = [
        l[0] - f64::from(ct.x),
        l[1] - f64::from(ct.y),
        l[2] - f64::from(ct.z),
    ];
    let (s2, c2) = f64::from(rig.camera.yaw).sin_cos();
    let cam = [c2 * q[0] + s2 * q[1], -s2 * q[0] + c2 * q[1], q[2]];
    if cam[0] <= 0.1 {
        return None;
    }
    let k = &rig.intrinsics;
    Some((
        f64::from(k.cx) - f64::from(k.fx) * cam[1] / cam[0],
        f64::from(k.cy) - f64::from(k.fy) * cam[2] / cam[0],
    ))
}

/// Writes the scene's log to `w` and returns its ground truth.
pub fn write_scene<W: Write + Seek>(
    w: W,
    p: &SceneParams,
    rig: &SensorRig,
) -> Result<(W, Truth), WriteError> {
    let mut log = McapLogWriter::new(w, "ros2")?;
    let mut truth = Truth::default();
    let mut msgs: Vec<(u64, u8, Vec<u8>)> = Vec::new();
    let period = p.scan_period_us as f64 * 1e-6;
    let scans = p.duration_us / p.scan_period_us;
    let mut events: Vec<Event> = Vec::new();
    let mut rng = SplitMix64::new(p.seed);
    // Camera clock: starts 0.5 s before the log.
    let cam0 = 500_000u64;
    let (width, height) = (rig.intrinsics.width, rig.intrinsics.height);
    for k in 0..scans {
        let ts = k as f64 * period;
        let mut data = Vec::with_capacity((p.columns * p.rings * OUSTER_POINT_STEP) as usize);
        let mut band_points = 0u32;
        let mut pts = vec![OusterPoint::default(); (p.columns * p.rings) as usize];
        for c in 0..p.columns {
            let frac = (f64::from(c) + 0.5) / f64::from(p.columns);
            let t = ts + frac * period;
            let (o, yaw) = lidar_at(p, rig, t);
            let rs = rects(p, rig, t);
            let az = column_azimuth(p, c);
            for r in 0..p.rings {
                let el = ring_elevation(p, r);
                let (se, ce) = el.sin_cos();
                let (sa, ca) = (az + yaw).sin_cos();
                let d = [ce * ca, ce * sa, se];
                let mut hit = cast(o, d, &rs).map(|(s, r)| (s, r.refl, r.band));
                if d[2] < 0.0 {
                    let s = -o[2] / d[2];
                    if s <= p.floor_max_range && hit.is_none_or(|(h, _, _)| s < h) {
                        let fx = o[0] + s * d[0];
                        hit = Some((
                            s,
                            12 + ((fx * 3.0).floor().rem_euclid(4.0) as u16) * 6,
                            false,
                        ));
                    }
                }
                let Some((s, refl, band)) = hit else { continue };
                if band {
                    band_points += 1;
                }
                let range_mm = (s * 1000.0).round() as u32;
                let rm = f64::from(range_mm) / 1000.0;
                let (sl, cl) = az.sin_cos();
                let dl = [ce * cl, ce * sl, se];
                let xyz = match p.lidar_frame {
                    LidarFrame::OsSensor => [rm * dl[0], rm * dl[1], rm * dl[2]],
                    // os_lidar: rotated 180° about z, origin OS0_LIDAR_Z_M higher.
                    LidarFrame::OsLidarWithTf => {
                        [-rm * dl[0], -rm * dl[1], rm * dl[2] - OS0_LIDAR_Z_M]
                    }
                };
                pts[(r * p.columns + c) as usize] = OusterPoint {
                    xyz: xyz.map(|v| v as f32),
                    intensity: (f64::from(refl) * 40.0 / rm.max(0.5)) as f32,
                    t: (frac * period * 1e9) as u32,
                    reflectivity: refl,
                    ring: r as u16,
                    ambient: 20,
                    range_mm,
                };
            }
        }
        for pt in &pts {
            pt.write_le(&mut data);
        }
        let t_scan_us = p.t0_us + k * p.scan_period_us;
        let cloud = PointCloud2 {
            header: Header::new(
                t_scan_us * 1_000,
                match p.lidar_frame {
                    LidarFrame::OsSensor => "os_sensor",
                    LidarFrame::OsLidarWithTf => "os_lidar",
                },
            ),
            height: p.rings,
            width: p.columns,
            fields: ouster_fields(),
            is_bigendian: false,
            point_step: OUSTER_POINT_STEP,
            row_step: OUSTER_POINT_STEP * p.columns,
            data: Cow::Owned(data),
            is_dense: false,
        };
        msgs.push((
            t_scan_us + p.scan_period_us + p.cloud_delay_us,
            1,
            cloud.encode(),
        ));

        // When do the beams cross the person? Iterate on the moving geometry.
        let mut tc = ts + period / 2.0;
        for _ in 0..3 {
            let (o, yaw) = lidar_at(p, rig, tc);
            let pp = person_xy(p, tc);
            let az = (pp[1] - o[1]).atan2(pp[0] - o[0]) - yaw;
            tc = ts + sweep_fraction(az) * period;
        }
        let pp = person_xy(p, tc);
        let zc = BANDS.iter().map(|b| (b.0 + b.1) / 2.0).sum::<f64>() / BANDS.len() as f64;
        let centre = project(p, rig, tc, [pp[0], pp[1], zc]);
        let in_camera = centre.is_some_and(|(u, v)| {
            u > 40.0 && u < f64::from(width) - 40.0 && v > 40.0 && v < f64::from(height) - 40.0
        });
        // Normal of the band surface: 1 cm towards the LiDAR.
        let (o, _) = lidar_at(p, rig, tc);
        let d = [o[0] - pp[0], o[1] - pp[1]];
        let n = (d[0] * d[0] + d[1] * d[1]).sqrt().max(1e-6);
        truth.scans.push(TruthScan {
            t_us: t_scan_us,
            t_cross_us: p.t0_us + (tc * 1e6).round() as u64,
            bands_world: [pp[0] + d[0] / n * 0.01, pp[1] + d[1] / n * 0.01, zc],
            band_points,
            in_camera,
        });

        // Events: every reflector pixel in view pulses when the beams sweep over it.
        let tm = ts + period / 2.0;
        for r in rects(p, rig, tm).iter().filter(|r| r.refl > 100) {
            let tan = [-r.normal[1], r.normal[0]];
            let mut seen = std::collections::BTreeSet::new();
            // Sample finer than a pixel's footprint, so no pixel of the reflector is missed.
            let (o, _) = lidar_at(p, rig, tm);
            let range = ((r.centre[0] - o[0]).powi(2) + (r.centre[1] - o[1]).powi(2)).sqrt();
            let step = (0.4 * range / f64::from(rig.intrinsics.fx)).min(0.004);
            let steps_u = (r.width / step).ceil() as i32;
            let steps_z = ((r.z.1 - r.z.0) / step).ceil() as i32;
            for i in 0..=steps_u {
                let u = -r.width / 2.0 + r.width * f64::from(i) / f64::from(steps_u);
                for j in 0..=steps_z {
                    let z = r.z.0 + (r.z.1 - r.z.0) * f64::from(j) / f64::from(steps_z);
                    let x = [r.centre[0] + tan[0] * u, r.centre[1] + tan[1] * u, z];
                    let Some((pu, pv)) = project(p, rig, tm, x) else {
                        continue;
                    };
                    if pu < 0.0 || pv < 0.0 || pu >= f64::from(width) || pv >= f64::from(height) {
                        continue;
                    }
                    let (px, py) = (pu as u16, pv as u16);
                    if seen.insert((px, py)) {
                        let (o, yaw) = lidar_at(p, rig, tm);
                        let az = (x[1] - o[1]).atan2(x[0] - o[0]) - yaw;
                        let t_us = (ts + sweep_fraction(az) * period) * 1e6;
                        let t = cam0 + t_us.round() as u64;
                        // A short ON burst as the beam lights the pixel, OFF as it leaves.
                        events.push(Event {
                            t,
                            x: px,
                            y: py,
                            p: 1,
                        });
                        events.push(Event {
                            t: t + 300,
                            x: px,
                            y: py,
                            p: 0,
                        });
                    }
                }
            }
        }
    }
    // Background noise, uniform over the sensor and the log.
    let n_noise = (p.noise_rate_hz * p.duration_us as f64 * 1e-6) as u64;
    for _ in 0..n_noise {
        events.push(Event {
            t: cam0 + rng.next_u64() % p.duration_us,
            x: (rng.next_u64() % u64::from(width)) as u16,
            y: (rng.next_u64() % u64::from(height)) as u16,
            p: (rng.next_u64() & 1) as u8,
        });
    }
    events.sort_unstable_by_key(|e| (e.t, e.y, e.x, e.p));
    events.dedup();
    truth.events = events.len() as u64;

    // Event packets: the driver stamps each with the ROS time of its start.
    let mut enc = Encoder::new();
    let mut start = 0usize;
    let mut seq = 0u64;
    let packets = p.duration_us.div_ceil(p.packet_us);
    for k in 0..packets {
        let end_cam = cam0 + (k + 1) * p.packet_us;
        let stop = start + events[start..].partition_point(|e| e.t < end_cam);
        let mut bytes = Vec::new();
        if p.evt2 {
            // Each EVT 2.0 packet opens with its own TIME_HIGH word.
            bytes = crate::events::evt2::encode(&events[start..stop])
                .ok_or_else(|| WriteError::Encode("EVT 2.0: an event is out of range".into()))?;
        } else {
            for &e in &events[start..stop] {
                enc.push(e, &mut bytes)
                    .map_err(|e| WriteError::Encode(format!("EVT 3.0: {e}")))?;
            }
            enc.flush(&mut bytes);
        }
        let t_first = events
            .get(start)
            .filter(|_| stop > start)
            .map_or(cam0 + k * p.packet_us, |e| e.t);
        start = stop;
        if bytes.is_empty() {
            continue;
        }
        let stamp_us = p.t0_us + (t_first - cam0);
        let pkt = EventPacket {
            header: Header::new(stamp_us * 1_000, EVENTS_FRAME),
            height: u32::from(height),
            width: u32::from(width),
            seq,
            time_base: 0,
            encoding: if p.evt2 { "evt2" } else { "evt3" }.into(),
            is_bigendian: false,
            events: Cow::Owned(bytes),
        };
        seq += 1;
        msgs.push((
            p.t0_us + (k + 1) * p.packet_us + p.events_delay_us,
            0,
            pkt.encode(),
        ));
    }
    truth.packets = seq;

    // Odometry at 50 Hz.
    let mut t = 0u64;
    while t <= p.duration_us {
        let [x, y, yaw] = robot_pose(p, t as f64 * 1e-6);
        let o = Odometry::planar(
            Header::new((p.t0_us + t) * 1_000, "odom"),
            "base_link",
            Pose::planar(x, y, yaw),
            p.robot_twist.0,
            p.robot_twist.1,
        );
        msgs.push((p.t0_us + t, 2, o.encode()));
        t += 20_000;
    }

    if p.lidar_frame == LidarFrame::OsLidarWithTf {
        // Latched at the start of the recording, as `ros2 bag record` keeps it.
        let tree = super::writer::FrameTree::new("odom", "base_link", *rig);
        let mut statics = tree.statics();
        for t in &mut statics {
            if t.child == super::writer::frame::CAMERA {
                t.child = EVENTS_FRAME.to_owned();
            }
        }
        let tf = super::writer::FrameTree::ros(&statics, p.t0_us * 1_000);
        log.write_cdr(
            TF_STATIC_TOPIC,
            crate::ros::schemas::TF_MESSAGE,
            p.t0_us * 1_000,
            &tf.encode(),
        )?;
    }
    msgs.sort_by_key(|m| (m.0, m.1));
    for (t, k, data) in msgs {
        let topic = &p.topics[usize::from(k)];
        let schema = match k {
            0 => crate::ros::schemas::EVENT_PACKET,
            1 => crate::ros::schemas::POINT_CLOUD2,
            _ => crate::ros::schemas::ODOMETRY,
        };
        log.write_cdr(topic, schema, t * 1_000, &data)?;
    }
    Ok((log.finish()?, truth))
}
