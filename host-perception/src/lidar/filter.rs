//! The reflectivity (or intensity) filter: keeps the points bright enough to be a
//! retro-reflector and drops, counting each reason, the ones that cannot be used.

use super::cloud::{CloudLayout, Scalar};

/// Which field the filter thresholds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ValueField {
    /// Ouster's calibrated `reflectivity` (0–100 diffuse, 101–255 retro-reflective);
    /// recommended for reflectors.
    Reflectivity,
    /// Ouster's `intensity` (signal photon counts, range-dependent, no fixed maximum).
    Intensity,
    /// Any other field by name.
    Named(String),
}

impl ValueField {
    /// The field's name in the point cloud.
    pub fn name(&self) -> &str {
        match self {
            Self::Reflectivity => "reflectivity",
            Self::Intensity => "intensity",
            Self::Named(n) => n,
        }
    }
}

/// How the threshold is chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Threshold {
    /// Keep points whose value is at least this.
    Fixed(f32),
    /// Keep points at least `k_sigma` standard deviations above the scan's mean value
    /// (over points with a valid range), and never below `floor`. Costs a second pass.
    Adaptive {
        /// Standard deviations above the mean.
        k_sigma: f32,
        /// The lowest threshold allowed.
        floor: f32,
    },
}

/// Parameters of the filter.
#[derive(Debug, Clone, PartialEq)]
pub struct FilterParams {
    /// The field thresholded.
    pub field: ValueField,
    /// The threshold rule.
    pub threshold: Threshold,
    /// Points closer than this (metres) are dropped (the robot's own body).
    pub min_range: f32,
    /// Points farther than this (metres) are dropped.
    pub max_range: f32,
}

impl Default for FilterParams {
    fn default() -> Self {
        Self {
            field: ValueField::Reflectivity,
            // Ouster's calibrated scale puts retro-reflectors above 100.
            threshold: Threshold::Fixed(101.0),
            min_range: 0.3,
            max_range: 30.0,
        }
    }
}

/// What the filter did with one scan's points. Each point is counted once, under the
/// first reason found; the threshold is checked first, so a dim point is not inspected
/// further (that keeps the pass over a 262,144-point scan cheap).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct FilterStats {
    /// Points in the cloud.
    pub total: u32,
    /// Dropped: a coordinate or the value was NaN or infinite.
    pub non_finite: u32,
    /// Dropped: no return (zero range, or all-zero coordinates).
    pub zero_range: u32,
    /// Dropped: closer than `min_range` or farther than `max_range`.
    pub out_of_range: u32,
    /// Dropped: value below the threshold.
    pub below_threshold: u32,
    /// Kept.
    pub kept: u32,
}

/// A point that passed the filter.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct KeptPoint {
    /// x, y, z in the LiDAR frame, metres.
    pub p: [f32; 3],
    /// The thresholded value.
    pub value: f32,
    /// Index in the cloud (`row × width + column`; 0 where the points came from
    /// elsewhere, as the Ouster UDP input's).
    pub index: u32,
    /// Whether the point lies on a surface with the rock around it ([`super::surface`]).
    pub on_surface: bool,
}

enum Verdict {
    NonFinite,
    Zero,
    OutOfRange,
    Ok([f32; 3], f32),
}

#[inline(always)]
fn classify(l: &CloudLayout, b: &[u8], params: &FilterParams) -> Verdict {
    let p = [l.x.read(b), l.y.read(b), l.z.read(b)];
    let v = l.value.read(b);
    if !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite() && v.is_finite()) {
        return Verdict::NonFinite;
    }
    let r = match l.range {
        Some(rf) => rf.read(b) * l.range_scale,
        None => (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt(),
    };
    if r.is_nan() || r <= 0.0 || (p[0] == 0.0 && p[1] == 0.0 && p[2] == 0.0) {
        return Verdict::Zero;
    }
    if r < params.min_range || r > params.max_range {
        return Verdict::OutOfRange;
    }
    Verdict::Ok(p, v)
}

/// Filters the points of `data` laid out by `layout` into `out` (cleared first) and
/// returns the counts and the threshold used.
pub fn filter(
    layout: &CloudLayout,
    data: &[u8],
    params: &FilterParams,
    out: &mut Vec<KeptPoint>,
) -> (FilterStats, f32) {
    out.clear();
    let mut stats = FilterStats {
        total: u32::try_from(layout.len()).unwrap_or(u32::MAX),
        ..Default::default()
    };
    let threshold = match params.threshold {
        Threshold::Fixed(t) => t,
        Threshold::Adaptive { k_sigma, floor } => {
            let (mut n, mut sum, mut sum2) = (0u64, 0f64, 0f64);
            layout.for_each_point(data, |_, _, b| {
                if let Verdict::Ok(_, v) = classify(layout, b, params) {
                    n += 1;
                    sum += f64::from(v);
                    sum2 += f64::from(v) * f64::from(v);
                }
            });
            if n == 0 {
                floor
            } else {
                let mean = sum / n as f64;
                let var = (sum2 / n as f64 - mean * mean).max(0.0);
                ((mean + f64::from(k_sigma) * var.sqrt()) as f32).max(floor)
            }
        }
    };
    // The hot pass reads the value first and touches x, y, z only for bright points;
    // the common value layouts get a loop of their own (no per-point type dispatch).
    let (off, big) = (layout.value.offset, layout.value.big);
    match (layout.value.scalar, big) {
        (Scalar::U16, false) => pass(layout, data, params, threshold, &mut stats, out, |b| {
            b.get(off..off + 2)
                .map_or(0.0, |s| f32::from(u16::from_le_bytes([s[0], s[1]])))
        }),
        (Scalar::F32, false) => pass(layout, data, params, threshold, &mut stats, out, |b| {
            b.get(off..off + 4)
                .map_or(0.0, |s| f32::from_le_bytes([s[0], s[1], s[2], s[3]]))
        }),
        _ => {
            let v = layout.value;
            pass(layout, data, params, threshold, &mut stats, out, |b| {
                v.read(b)
            })
        }
    }
    (stats, threshold)
}

#[inline(always)]
fn pass(
    layout: &CloudLayout,
    data: &[u8],
    params: &FilterParams,
    threshold: f32,
    stats: &mut FilterStats,
    out: &mut Vec<KeptPoint>,
    value: impl Fn(&[u8]) -> f32,
) {
    let width = layout.width;
    layout.for_each_point(data, |row, col, b| {
        // NaN values are not below the threshold: they reach `classify` and are counted.
        if value(b) < threshold {
            stats.below_threshold += 1;
            return;
        }
        match classify(layout, b, params) {
            Verdict::NonFinite => stats.non_finite += 1,
            Verdict::Zero => stats.zero_range += 1,
            Verdict::OutOfRange => stats.out_of_range += 1,
            Verdict::Ok(p, v) => {
                stats.kept += 1;
                let index = u32::try_from(row * width + col).unwrap_or(u32::MAX);
                out.push(KeptPoint {
                    p,
                    value: v,
                    index,
                    on_surface: false,
                });
            }
        }
    });
}
