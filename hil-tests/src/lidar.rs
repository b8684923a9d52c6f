//! The Ouster OS0 model: a ray-caster against the mine, the person and a second
//! robot, producing points in the ouster-ros `Point` layout.
//!
//! Geometry (Ouster's conventions, in the `os_sensor` frame, x forward, z up):
//! channel (ring) 0 is the top beam, beams spread uniformly over the vertical field of
//! view (90° for an OS0); column 0 points backwards and columns sweep clockwise seen
//! from above, `azimuth = π − 2π·column/columns`, column `c` measured
//! `c/columns` of a revolution after the scan starts. Points are organised
//! row-major (`ring * columns + column`), no-return points are all zero, as
//! ouster-ros publishes them. Ouster's per-beam azimuth offsets and the 15 mm
//! beam-origin offset are not modelled (a real driver removes them in its xyz output).

use crate::geom::{V2, ray_circle};
use crate::person::{PersonState, Vest};
use crate::rng::Rng;
use crate::world::Mine;
use core::f64::consts::{PI, TAU};

/// Scan-mode settings of the simulated OS0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LidarConfig {
    /// Channels (rings): 32, 64 or 128.
    pub channels: u16,
    /// Columns per revolution: 512, 1024 or 2048.
    pub columns: u16,
    /// Revolutions per second: 10 or 20.
    pub rate_hz: f64,
    /// Vertical field of view, degrees (90 for an OS0).
    pub vfov_deg: f64,
    /// Closest range reported, metres.
    pub min_range: f64,
    /// Farthest range for diffuse surfaces, metres (retro-reflectors reach twice as far).
    pub max_range: f64,
    /// Range noise (one sigma), metres.
    pub range_sigma: f64,
    /// Ouster's `azimuth_window` in degrees of the sensor frame (from, to,
    /// counter-clockwise); columns outside it return nothing. `None`: full circle.
    pub azimuth_window_deg: Option<(f64, f64)>,
}

impl LidarConfig {
    /// An OS0 in the given mode, full field of view.
    pub fn os0(channels: u16, columns: u16, rate_hz: f64) -> Self {
        Self {
            channels,
            columns,
            rate_hz,
            vfov_deg: 90.0,
            min_range: 0.5,
            max_range: 40.0,
            range_sigma: 0.01,
            azimuth_window_deg: None,
        }
    }

    /// Scan period, microseconds.
    pub fn period_us(&self) -> u64 {
        (1e6 / self.rate_hz).round() as u64
    }

    /// Elevation of a ring, radians (ring 0 at the top).
    pub fn elevation(&self, ring: u16) -> f64 {
        let half = self.vfov_deg.to_radians() / 2.0;
        if self.channels <= 1 {
            return 0.0;
        }
        half - 2.0 * half * ring as f64 / (self.channels - 1) as f64
    }

    /// Azimuth of a column in the sensor frame, radians.
    pub fn azimuth(&self, column: u16) -> f64 {
        PI - TAU * column as f64 / self.columns as f64
    }

    /// Fraction of a revolution after the scan start at which the beam points at
    /// sensor-frame azimuth `az` (the inverse of [`LidarConfig::azimuth`]).
    pub fn sweep_fraction(az: f64) -> f64 {
        ((PI - az) / TAU).rem_euclid(1.0)
    }

    /// Whether a sensor-frame azimuth lies in the configured azimuth window.
    pub fn in_window(&self, az: f64) -> bool {
        match self.azimuth_window_deg {
            None => true,
            Some((from, to)) => {
                let a = az.to_degrees().rem_euclid(360.0);
                let (f, t) = (from.rem_euclid(360.0), to.rem_euclid(360.0));
                if f <= t {
                    a >= f && a <= t
                } else {
                    a >= f || a <= t
                }
            }
        }
    }
}

/// One point in the ouster-ros `original` layout (48 bytes on the wire).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct OusterPoint {
    /// x in the sensor frame, metres.
    pub x: f32,
    /// y in the sensor frame, metres.
    pub y: f32,
    /// z in the sensor frame, metres.
    pub z: f32,
    /// Signal photons (no fixed maximum).
    pub intensity: f32,
    /// Nanoseconds since the scan started.
    pub t: u32,
    /// Calibrated reflectivity, 0–255 (retro-reflectors near the top).
    pub reflectivity: u16,
    /// Channel (beam) index, 0 at the top.
    pub ring: u16,
    /// Ambient (near-infrared background) counts.
    pub ambient: u16,
    /// Range in millimetres; 0 for no return.
    pub range: u32,
}

/// Bytes per point in the ouster-ros layout.
pub const POINT_STEP: usize = 48;

impl OusterPoint {
    /// Appends the point's 48 little-endian bytes (offsets as ouster-ros:
    /// x 0, y 4, z 8, intensity 16, t 20, reflectivity 24, ring 26, ambient 28, range 32).
    pub fn write_le(&self, out: &mut Vec<u8>) {
        let mut b = [0u8; POINT_STEP];
        b[0..4].copy_from_slice(&self.x.to_le_bytes());
        b[4..8].copy_from_slice(&self.y.to_le_bytes());
        b[8..12].copy_from_slice(&self.z.to_le_bytes());
        b[16..20].copy_from_slice(&self.intensity.to_le_bytes());
        b[20..24].copy_from_slice(&self.t.to_le_bytes());
        b[24..26].copy_from_slice(&self.reflectivity.to_le_bytes());
        b[26..28].copy_from_slice(&self.ring.to_le_bytes());
        b[28..30].copy_from_slice(&self.ambient.to_le_bytes());
        b[32..36].copy_from_slice(&self.range.to_le_bytes());
        out.extend_from_slice(&b);
    }
}

/// One revolution: an organised cloud `channels` rows by `columns` columns.
#[derive(Debug, Clone, PartialEq)]
pub struct Scan {
    /// Time of column 0, microseconds.
    pub stamp_us: u64,
    /// Rows.
    pub channels: u16,
    /// Columns.
    pub columns: u16,
    /// Points, row-major.
    pub points: Vec<OusterPoint>,
}

impl Scan {
    /// The cloud's data bytes in the ouster-ros layout (row-major, 48 bytes a point).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.points.len() * POINT_STEP);
        for p in &self.points {
            p.write_le(&mut out);
        }
        out
    }
}

/// Where a LiDAR is in the world at some instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorPose {
    /// Origin in the plane.
    pub origin: V2,
    /// Height of the optical centre above the floor, metres.
    pub z: f64,
    /// Yaw of the sensor frame's x axis, radians.
    pub yaw: f64,
}

/// A second robot: a body other sensors see.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OtherRobot {
    /// Position.
    pub position: V2,
    /// Body radius, metres.
    pub radius: f64,
    /// Body height, metres.
    pub height: f64,
}

/// What a single beam hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Target {
    /// Rock (walls, floor, roof).
    Rock,
    /// The person's clothing.
    Body,
    /// A reflective vest band.
    Band,
    /// A reflective sign.
    Sign(usize),
    /// The other robot.
    Robot,
}

/// The moving things in the scene at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Actors {
    /// The person.
    pub person: PersonState,
    /// The second robot, if present.
    pub other: Option<OtherRobot>,
}

/// One LiDAR beam in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Beam {
    /// Origin in the plane.
    pub origin: V2,
    /// Origin height, metres.
    pub z: f64,
    /// Horizontal direction, unit vector.
    pub dir: V2,
    /// Elevation, radians.
    pub elevation: f64,
}

/// Casts one beam; returns (horizontal distance, what it hit, slant range), or
/// `None` beyond `max` (twice `max` for retro-reflectors).
pub fn cast_beam(
    mine: &Mine,
    vest: &Vest,
    actors: &Actors,
    beam: &Beam,
    max: f64,
) -> Option<(f64, Target, f64)> {
    let (o, z0, d, el) = (beam.origin, beam.z, beam.dir, beam.elevation);
    let hits = mine.cast(o, d, max * 2.0);
    let tan = el.tan();
    let cosel = el.cos().max(1e-6);
    // Background: floor, roof or wall.
    let roof = mine.height_at(o);
    let mut best = (f64::INFINITY, Target::Rock);
    if tan < -1e-9 {
        best.0 = z0 / -tan;
    } else if tan > 1e-9 {
        best.0 = (roof - z0) / tan;
    }
    if let Some(w) = hits.wall
        && w < best.0
    {
        best.0 = w;
    }
    if let Some((i, s)) = hits.sign {
        let z = z0 + s * tan;
        let sg = &mine.signs[i];
        if s < best.0 && z >= sg.z_lo && z <= sg.z_hi {
            best = (s, Target::Sign(i));
        }
    }
    let p = &actors.person;
    if let Some((s, _)) = ray_circle(o, d, p.position, vest.radius)
        && s > 0.0
        && s < best.0
    {
        let z = z0 + s * tan;
        if (0.0..=vest.height).contains(&z) {
            let alpha = (o + d * s - p.position).angle();
            let t = if vest.is_band(p.heading, alpha, z) {
                Target::Band
            } else {
                Target::Body
            };
            best = (s, t);
        }
    }
    if let Some(r) = &actors.other
        && let Some((s, _)) = ray_circle(o, d, r.position, r.radius)
        && s > 0.0
        && s < best.0
    {
        let z = z0 + s * tan;
        if (0.0..=r.height).contains(&z) {
            best = (s, Target::Robot);
        }
    }
    let range = best.0 / cosel;
    let retro = matches!(best.1, Target::Band | Target::Sign(_));
    let limit = if retro { max * 2.0 } else { max };
    (best.0.is_finite() && range <= limit).then_some((best.0, best.1, range))
}

/// Renders one revolution. `sensor_at(f)` and `actors_at(f)` give the sensor pose and
/// the scene at fraction `f` of the revolution (0 at column 0), so motion during the
/// sweep distorts the cloud as it does on a real spinning LiDAR.
pub fn render_scan(
    cfg: &LidarConfig,
    mine: &Mine,
    vest: &Vest,
    stamp_us: u64,
    sensor_at: &dyn Fn(f64) -> SensorPose,
    actors_at: &dyn Fn(f64) -> Actors,
    rng: &mut Rng,
) -> Scan {
    let (nc, nw) = (cfg.channels as usize, cfg.columns as usize);
    let mut points = vec![OusterPoint::default(); nc * nw];
    let elevations: Vec<(f64, f64)> = (0..cfg.channels)
        .map(|r| {
            let e = cfg.elevation(r);
            (e, e.cos())
        })
        .collect();
    let period_ns = 1e9 / cfg.rate_hz;
    for col in 0..cfg.columns {
        let az = cfg.azimuth(col);
        if !cfg.in_window(az) {
            continue;
        }
        let f = col as f64 / nw as f64;
        let s = sensor_at(f);
        let actors = actors_at(f);
        let light = mine.section_at(s.origin).light();
        let d = V2::from_angle(s.yaw + az);
        let t_ns = (f * period_ns) as u32;
        for (ring, &(el, cosel)) in elevations.iter().enumerate() {
            let beam = Beam {
                origin: s.origin,
                z: s.z,
                dir: d,
                elevation: el,
            };
            let Some((_, what, range)) = cast_beam(mine, vest, &actors, &beam, cfg.max_range)
            else {
                continue;
            };
            let range = range + rng.normal() * cfg.range_sigma;
            if range < cfg.min_range {
                continue;
            }
            let refl: f64 = match what {
                Target::Rock => 12.0 + 10.0 * rng.uniform(),
                Target::Body => 25.0 + 10.0 * rng.uniform(),
                Target::Robot => 40.0 + 10.0 * rng.uniform(),
                Target::Band => 225.0 + 25.0 * rng.uniform(),
                Target::Sign(_) => 205.0 + 35.0 * rng.uniform(),
            };
            let signal = (refl * 3000.0 / (range * range).max(0.25)).min(60_000.0);
            let intensity = (signal + rng.normal() * signal.sqrt()).max(0.0);
            let ambient = (light * 400.0 + rng.uniform() * 20.0).round();
            let horiz = range * cosel;
            let p = &mut points[ring * nw + col as usize];
            *p = OusterPoint {
                x: (horiz * az.cos()) as f32,
                y: (horiz * az.sin()) as f32,
                z: (range * el.sin()) as f32,
                intensity: intensity as f32,
                t: t_ns,
                reflectivity: refl.round().clamp(0.0, 255.0) as u16,
                ring: ring as u16,
                ambient: ambient as u16,
                range: (range * 1000.0).round() as u32,
            };
        }
    }
    Scan {
        stamp_us,
        channels: cfg.channels,
        columns: cfg.columns,
        points,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom::V2;

    fn person_at(p: V2, heading: f64) -> Actors {
        Actors {
            person: PersonState {
                position: p,
                velocity: V2::default(),
                heading,
                looking_back: false,
                walked_m: 0.0,
            },
            other: None,
        }
    }

    #[test]
    fn geometry_follows_ouster_conventions() {
        let c = LidarConfig::os0(32, 1024, 10.0);
        assert!((c.elevation(0) - PI / 4.0).abs() < 1e-12);
        assert!((c.elevation(31) + PI / 4.0).abs() < 1e-12);
        assert!((c.azimuth(0) - PI).abs() < 1e-12);
        assert!(c.azimuth(512).abs() < 1e-12, "forward at mid-scan");
        assert!(
            (c.azimuth(256) - PI / 2.0).abs() < 1e-12,
            "clockwise: left before front"
        );
        assert!((LidarConfig::sweep_fraction(0.0) - 0.5).abs() < 1e-12);
        assert!((LidarConfig::sweep_fraction(c.azimuth(100)) - 100.0 / 1024.0).abs() < 1e-9);
        let mut w = c;
        w.azimuth_window_deg = Some((270.0, 90.0));
        assert!(w.in_window(0.0) && w.in_window(-1.0) && !w.in_window(PI));
    }

    #[test]
    fn vest_bands_and_signs_are_bright_rock_is_dark() {
        let mine = Mine::standard();
        let vest = Vest::default();
        let cfg = LidarConfig::os0(128, 1024, 10.0);
        let o = V2::new(-40.0, 0.0);
        let person = V2::new(-37.0, 0.0);
        let sensor = |_f: f64| SensorPose {
            origin: o,
            z: 0.75,
            yaw: 0.0,
        };
        let actors = |_f: f64| person_at(person, 0.0);
        let mut rng = Rng::new(1);
        let scan = render_scan(&cfg, &mine, &vest, 0, &sensor, &actors, &mut rng);
        assert_eq!(scan.points.len(), 128 * 1024);
        assert_eq!(scan.to_bytes().len(), 128 * 1024 * POINT_STEP);
        let bright: Vec<&OusterPoint> = scan
            .points
            .iter()
            .filter(|p| p.reflectivity > 200)
            .collect();
        // Bright points on the person's back bands: about 3 m ahead, at band height.
        let on_person: Vec<_> = bright
            .iter()
            .filter(|p| (p.x - 2.8).abs() < 0.3 && p.y.abs() < 0.3)
            .collect();
        assert!(on_person.len() >= 10, "{}", on_person.len());
        for p in &on_person {
            let z = p.z as f64 + 0.75;
            assert!((0.99..=1.31).contains(&z), "band height {z}");
            assert!(!(1.06..1.24).contains(&z), "not between bands {z}");
            assert!(
                (p.t as f64 - 5e7).abs() < 2e6,
                "forward points mid-scan: {}",
                p.t
            );
        }
        // Rock returns everywhere else, with low reflectivity and a range in mm.
        let rock = scan
            .points
            .iter()
            .filter(|p| p.range > 0 && p.reflectivity < 40)
            .count();
        assert!(rock > 100_000, "{rock}");
        let p = scan
            .points
            .iter()
            .find(|p| p.range > 0)
            .copied()
            .unwrap_or_default();
        let r = (p.x * p.x + p.y * p.y + p.z * p.z).sqrt() * 1000.0;
        assert!((r - p.range as f32).abs() < 1.0);
    }

    #[test]
    fn the_person_occludes_what_is_behind() {
        let mine = Mine::standard();
        let vest = Vest::default();
        let a = person_at(V2::new(-37.0, 0.0), 0.0);
        let beam = Beam {
            origin: V2::new(-40.0, 0.0),
            z: 0.75,
            dir: V2::new(1.0, 0.0),
            elevation: 0.0,
        };
        let hit = cast_beam(&mine, &vest, &a, &beam, 40.0);
        let (s, what, _) = hit.unwrap_or((0.0, Target::Rock, 0.0));
        assert_eq!(what, Target::Body);
        assert!((s - 2.8).abs() < 1e-9);
    }
}
