//! `lidar detect`: per-scan LiDAR detections of a log as JSON lines, for tuning the
//! reflectivity threshold and the clustering.

use super::{ReplayError, Stop};
use crate::lidar::{LidarDetector, LidarParams};
use crate::ros::{PointCloud2, schemas};
use std::collections::BTreeMap;
use std::io::{Read, Seek, Write};

/// One scan's line of output.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ScanLine {
    /// Scan stamp, µs.
    pub t_us: u64,
    /// Index of the message in the file.
    pub index: u64,
    /// Filter counts.
    pub stats: crate::lidar::FilterStats,
    /// Threshold used.
    pub threshold: f32,
    /// K-means iterations (0 for radius clustering).
    pub iterations: u32,
    /// The clusters, largest first.
    pub clusters: Vec<ClusterLine>,
}

/// One cluster in a [`ScanLine`].
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ClusterLine {
    /// Centroid in the LiDAR frame, m.
    pub centroid: [f32; 3],
    /// Points.
    pub points: u32,
    /// Bounding box corners, m.
    pub min: [f32; 3],
    /// Bounding box corners, m.
    pub max: [f32; 3],
    /// Mean reflectivity (or intensity).
    pub mean_value: f32,
    /// Points on a surface with the rock around them (a sign on a wall or roof); a
    /// cluster made mostly of them is not a person candidate.
    pub surface_points: u32,
}

/// What a detection run saw.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DetectSummary {
    /// Scans detected.
    pub scans: u64,
    /// Scans that could not be decoded (with the reason, first 16).
    pub faults: Vec<(u64, String)>,
    /// Where reading stopped, when the file is damaged.
    pub stopped: Option<Stop>,
    /// Damaged parts of the file that were skipped (first 64).
    pub damage: Vec<super::log::Damage>,
    /// How many damaged parts were skipped.
    pub damage_count: u64,
    /// Every topic of the log with its schema name.
    pub topics: BTreeMap<String, String>,
    /// Messages on the topic.
    pub on_topic: u64,
}

impl DetectSummary {
    /// True when the file was read whole and every scan of the topic was usable.
    pub fn is_clean(&self) -> bool {
        self.stopped.is_none() && self.damage_count == 0 && self.faults.is_empty()
    }
}

/// Runs the LiDAR detector on every `PointCloud2` of `topic` in the MCAP `input`,
/// writing one JSON line per scan to `out`. `clusters_hint` is `n` for K-means
/// (`m = n + 1`); radius clustering ignores it.
pub fn detect_lidar<R: Read + Seek, W: Write>(
    input: R,
    input_len: u64,
    topic: &str,
    params: &LidarParams,
    clusters_hint: usize,
    out: &mut W,
) -> Result<DetectSummary, ReplayError> {
    let mut det = LidarDetector::new(params.clone());
    let mut summary = DetectSummary::default();
    let io = |source| ReplayError::Io {
        path: "output".into(),
        source,
    };
    let mut reader = super::log::LogReader::new(input, input_len);
    let mut index = 0u64;
    while let Some(msg) = reader.next_message().map_err(|source| ReplayError::Io {
        path: "input".into(),
        source,
    })? {
        index += 1;
        let index = index - 1;
        summary
            .topics
            .entry(msg.channel.topic.clone())
            .or_insert_with(|| {
                msg.channel
                    .schema
                    .as_ref()
                    .map(|s| s.name.clone())
                    .unwrap_or_default()
            });
        if msg.channel.topic != topic {
            continue;
        }
        summary.on_topic += 1;
        if msg
            .channel
            .schema
            .as_ref()
            .is_some_and(|s| s.name != schemas::POINT_CLOUD2)
        {
            if summary.faults.len() < 16 {
                summary
                    .faults
                    .push((index, "not a sensor_msgs/msg/PointCloud2".into()));
            }
            continue;
        }
        let cloud = match PointCloud2::decode(&msg.data) {
            Ok(c) => c,
            Err(e) => {
                if summary.faults.len() < 16 {
                    summary.faults.push((index, e.to_string()));
                }
                continue;
            }
        };
        let t_us = match cloud.header.stamp.as_micros() {
            0 => msg.log_time / 1_000,
            t => t,
        };
        match det.detect(&cloud, clusters_hint) {
            Ok(d) => {
                let line = ScanLine {
                    t_us,
                    index,
                    stats: d.stats,
                    threshold: d.threshold,
                    iterations: d.iterations,
                    clusters: d
                        .clusters
                        .iter()
                        .map(|c| ClusterLine {
                            centroid: [c.centroid.x, c.centroid.y, c.centroid.z],
                            points: c.centroid.points,
                            min: c.min,
                            max: c.max,
                            mean_value: c.mean_value,
                            surface_points: c.surface_points,
                        })
                        .collect(),
                };
                serde_json::to_writer(&mut *out, &line)
                    .map_err(|e| io(std::io::Error::other(e)))?;
                out.write_all(b"\n").map_err(io)?;
                summary.scans += 1;
            }
            Err(e) => {
                if summary.faults.len() < 16 {
                    summary.faults.push((index, e.to_string()));
                }
            }
        }
    }
    summary.stopped = reader.stopped.take();
    summary.damage = std::mem::take(&mut reader.damage);
    summary.damage_count = reader.damage_count;
    Ok(summary)
}
