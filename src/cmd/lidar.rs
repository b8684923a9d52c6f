//! `subtrack lidar`: LiDAR reflector detection on recorded logs.

use std::io::{BufReader, Write};
use std::path::PathBuf;

use anyhow::{Context, Result};
use subtrack_config::RobotConfig;
use subtrack_perception::lidar::{ClusterMethod, KMeansParams, Threshold};
use subtrack_perception::replay::detect_lidar;

/// LiDAR subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Print each scan's filter counts and clusters as one JSON line on standard output
    /// (for tuning the threshold and the clustering), a summary on standard error.
    Detect {
        /// The log (ROS 2 MCAP with `sensor_msgs/msg/PointCloud2`).
        input: PathBuf,
        /// Point-cloud topic (default: `topics.points` of the configuration).
        #[arg(long, value_name = "T")]
        topic: Option<String>,
        /// Keep points at or above this value (default: `lidar.reflector_threshold`).
        #[arg(long, value_name = "V")]
        threshold: Option<f32>,
        /// Use K-means with this many clusters instead of the configured clustering.
        #[arg(long, value_name = "M")]
        kmeans: Option<usize>,
    },
}

/// Runs one subcommand.
pub fn run(cmd: Command, cfg: &RobotConfig) -> Result<()> {
    let Command::Detect {
        input,
        topic,
        threshold,
        kmeans,
    } = cmd;
    let mut params = super::replay::lidar_params(cfg);
    if let Some(t) = threshold {
        params.filter.threshold = Threshold::Fixed(t);
    }
    let mut hint = 0;
    if let Some(m) = kmeans {
        params.method = ClusterMethod::KMeans(KMeansParams::default());
        hint = m.saturating_sub(1);
    }
    let topic = topic.unwrap_or_else(|| cfg.topics.points.clone());
    let f = std::fs::File::open(&input).with_context(|| format!("opening {}", input.display()))?;
    let mut out = crate::output::stdout()?;
    let s = detect_lidar(BufReader::new(f), &topic, &params, hint, &mut out)
        .with_context(|| format!("reading {}", input.display()))?;
    out.flush()?;
    errln!("{}: {} scans on {topic}", input.display(), s.scans);
    for (i, e) in &s.faults {
        errln!("  message #{i}: {e}");
    }
    if let Some(stop) = &s.stopped {
        errln!(
            "  reading stopped after {} messages, {} bytes into the file: {}",
            stop.messages,
            stop.byte_offset,
            stop.error
        );
    }
    Ok(())
}
