//! The live path: only the returns bright enough to be a retro-reflector are kept, at
//! decode time, as the same [`KeptPoint`]s the `PointCloud2` filter produces, so the
//! clustering and everything after it is unchanged. A 262,144-pixel scan touches two
//! bytes per pixel and computes x, y, z only for the few kept ones.

use super::frame::FrameSink;
use super::packet::Column;
use super::xyz::XyzLut;
use crate::lidar::{FilterParams, FilterStats, KeptPoint, Threshold, ValueField};
use std::sync::Arc;
use thiserror::Error;

/// A filter the decode-time path cannot apply.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ReflectorError {
    /// Only `reflectivity` is thresholded at decode time.
    #[error("the Ouster UDP input thresholds `reflectivity` only, not `{0}`")]
    Field(String),
}

/// The decode-time filter, in the packet's units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReflectorFilter {
    /// Keep pixels whose reflectivity is at least this.
    pub threshold: f32,
    /// Nearest range kept, metres.
    pub min_range: f32,
    /// Farthest range kept, metres.
    pub max_range: f32,
}

impl ReflectorFilter {
    /// Whether a range (mm) is inside the kept interval, computed in f32 metres exactly
    /// as the `PointCloud2` filter computes it from ouster-ros's `range` field, so both
    /// paths keep the same points at the interval's ends.
    #[inline]
    pub fn in_range(&self, range_mm: u32) -> bool {
        let r = range_mm as f32 * 0.001;
        !(r < self.min_range || r > self.max_range)
    }
}

impl ReflectorFilter {
    /// The filter of the detector's parameters. An adaptive threshold needs the whole
    /// scan, so here it uses its floor.
    pub fn from_params(p: &FilterParams) -> Result<Self, ReflectorError> {
        if p.field != ValueField::Reflectivity {
            return Err(ReflectorError::Field(p.field.name().to_owned()));
        }
        let threshold = match p.threshold {
            Threshold::Fixed(t) => t,
            Threshold::Adaptive { floor, .. } => floor,
        };
        Ok(Self {
            threshold,
            min_range: p.min_range,
            max_range: p.max_range,
        })
    }
}

/// One scan's reflector returns, filled column by column by the assembler.
#[derive(Debug, Clone)]
pub struct ReflectorScan {
    lut: Arc<XyzLut>,
    filter: ReflectorFilter,
    /// The frame id.
    pub frame_id: u16,
    /// The kept points, in column arrival order.
    pub kept: Vec<KeptPoint>,
    /// The measurement id of each kept point (for its column's time).
    pub kept_column: Vec<u16>,
    /// Column timestamps, ns (0 for columns that did not arrive).
    pub timestamps: Vec<u64>,
    /// What the filter did (the same counts as the `PointCloud2` filter's).
    pub stats: FilterStats,
}

impl ReflectorScan {
    /// A scan using `lut` for x, y, z and `filter` for the threshold.
    pub fn new(lut: Arc<XyzLut>, filter: ReflectorFilter) -> Self {
        Self {
            timestamps: vec![0; lut.width],
            lut,
            filter,
            frame_id: 0,
            kept: Vec::new(),
            kept_column: Vec::new(),
            stats: FilterStats::default(),
        }
    }

    /// The threshold used.
    pub fn threshold(&self) -> f32 {
        self.filter.threshold
    }
}

impl FrameSink for ReflectorScan {
    fn start(&mut self, frame_id: u16) {
        self.frame_id = frame_id;
        self.kept.clear();
        self.kept_column.clear();
        self.timestamps.fill(0);
        self.stats = FilterStats::default();
    }

    fn column(&mut self, col: &Column<'_>) {
        let v = usize::from(col.measurement_id);
        if let Some(t) = self.timestamps.get_mut(v) {
            *t = col.timestamp;
        }
        let f = self.filter;
        // Reflectivity is an integer: keeping `value >= threshold` is keeping
        // `value >= ceil(threshold)`.
        let min = f.threshold.max(0.0).ceil().min(256.0) as u16;
        let (lut, stats) = (&self.lut, &mut self.stats);
        let (kept, kept_column) = (&mut self.kept, &mut self.kept_column);
        stats.total += lut.height as u32;
        let dim = col.bright_returns(min, |u, range| {
            if range == 0 {
                stats.zero_range += 1;
            } else if !f.in_range(range) {
                stats.out_of_range += 1;
            } else {
                stats.kept += 1;
                kept.push(KeptPoint {
                    p: lut.point(u, v, range),
                    value: f32::from(col.range_reflectivity(u).1),
                    ..KeptPoint::default()
                });
                kept_column.push(col.measurement_id);
            }
        });
        stats.below_threshold += dim;
    }
}
