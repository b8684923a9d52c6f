//! Range to x, y, z, exactly as ouster-sdk's `XYZLut` (`make_xyz_lut`) computes it.
//!
//! For channel `u` and measurement id `v` of a `w`-column frame, with the encoder
//! angle `θe = 2π − 2π·v/w`, the beam azimuth `θa = −azimuth[u]` and the altitude
//! `φ = altitude[u]` (radians):
//!
//! ```text
//! direction = (cos(θe+θa)·cos φ, sin(θe+θa)·cos φ, sin φ)
//! offset    = (cos θe·B03 − dx·d, sin θe·B03 − dy·d, −dz·d + B23)
//! ```
//!
//! where `B` is `beam_to_lidar_transform` and `d` the beam origin distance
//! (`B03`, or `√(B03² + B23²)` when `B23 ≠ 0`). A point is `direction·r + offset`
//! (both rotated by the chosen frame transform, `offset` also translated), scaled from
//! mm to m; a zero range gives the point (0, 0, 0), as ouster-sdk does.

use super::metadata::SensorMetadata;
use std::f64::consts::TAU;

/// The frame points are given in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PointFrame {
    /// `os_sensor` (ouster-ros's default; `lidar_to_sensor_transform` applied).
    #[default]
    Sensor,
    /// `os_lidar` (no transform).
    Lidar,
}

impl PointFrame {
    /// The ROS frame id.
    pub fn frame_id(self) -> &'static str {
        match self {
            Self::Sensor => "os_sensor",
            Self::Lidar => "os_lidar",
        }
    }
}

/// Per-pixel direction and offset, in metres, row-major `h × w` (staggered layout).
#[derive(Debug, Clone, PartialEq)]
pub struct XyzLut {
    /// Channels.
    pub height: usize,
    /// Columns.
    pub width: usize,
    direction: Vec<[f32; 3]>,
    offset: Vec<[f32; 3]>,
}

impl XyzLut {
    /// The table for a sensor, points in `frame`.
    pub fn new(meta: &SensorMetadata, frame: PointFrame) -> Self {
        let h = meta.format.pixels_per_column as usize;
        let w = meta.format.columns_per_frame as usize;
        let b = &meta.beam_to_lidar_transform;
        let t = match frame {
            PointFrame::Sensor => meta.lidar_to_sensor_transform,
            PointFrame::Lidar => identity(),
        };
        let d = if b[11] == 0.0 {
            b[3]
        } else {
            b[3].hypot(b[11])
        };
        let mut direction = Vec::with_capacity(h * w);
        let mut offset = Vec::with_capacity(h * w);
        for u in 0..h {
            let angle = |a: &[f64]| a.get(u).copied().unwrap_or(0.0).to_radians();
            let az = -angle(&meta.beam_azimuth_angles);
            let alt = angle(&meta.beam_altitude_angles);
            for v in 0..w {
                let enc = TAU - (v as f64 * (TAU / w as f64));
                let dir = [
                    (enc + az).cos() * alt.cos(),
                    (enc + az).sin() * alt.cos(),
                    alt.sin(),
                ];
                let off = [
                    enc.cos() * b[3] - dir[0] * d,
                    enc.sin() * b[3] - dir[1] * d,
                    -dir[2] * d + b[11],
                ];
                direction.push(scaled(rotate(&t, dir)));
                let o = rotate(&t, off);
                offset.push(scaled([o[0] + t[3], o[1] + t[7], o[2] + t[11]]));
            }
        }
        Self {
            height: h,
            width: w,
            direction,
            offset,
        }
    }

    /// The point of pixel `(row, col)` at `range_mm` (zero range: the origin).
    #[inline(always)]
    pub fn point(&self, row: usize, col: usize, range_mm: u32) -> [f32; 3] {
        let i = row * self.width + col;
        match (self.direction.get(i), self.offset.get(i)) {
            (Some(d), Some(o)) if range_mm != 0 => {
                let r = range_mm as f32;
                [d[0] * r + o[0], d[1] * r + o[1], d[2] * r + o[2]]
            }
            _ => [0.0; 3],
        }
    }
}

fn identity() -> [f64; 16] {
    let mut m = [0.0; 16];
    for i in 0..4 {
        m[i * 5] = 1.0;
    }
    m
}

/// `R·v` for the rotation part of a row-major 4×4.
fn rotate(t: &[f64; 16], v: [f64; 3]) -> [f64; 3] {
    [
        t[0] * v[0] + t[1] * v[1] + t[2] * v[2],
        t[4] * v[0] + t[5] * v[1] + t[6] * v[2],
        t[8] * v[0] + t[9] * v[1] + t[10] * v[2],
    ]
}

/// mm to m.
fn scaled(v: [f64; 3]) -> [f32; 3] {
    [
        (v[0] * 1e-3) as f32,
        (v[1] * 1e-3) as f32,
        (v[2] * 1e-3) as f32,
    ]
}
