//! `subtrack lidar`: LiDAR reflector detection on recorded logs.

use std::io::{BufReader, Write};
use std::path::PathBuf;

use anyhow::{Context, Result};
use subtrack_config::RobotConfig;
use subtrack_perception::lidar::{ClusterMethod, KMeansParams, Threshold};
use subtrack_perception::replay::{DetectSummary, detect_lidar};
use subtrack_perception::ros::schemas;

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
        if !(t.is_finite() && t >= 0.0) {
            return Err(crate::output::usage(format!(
                "--threshold must be a finite value >= 0, got {t}"
            )));
        }
        params.filter.threshold = Threshold::Fixed(t);
    }
    let mut hint = 0;
    if let Some(m) = kmeans {
        if m == 0 {
            return Err(crate::output::usage("--kmeans needs at least 1 cluster"));
        }
        params.method = ClusterMethod::KMeans(KMeansParams::default());
        hint = m - 1;
    }
    let topic = topic.unwrap_or_else(|| cfg.topics.points.clone());
    let f = std::fs::File::open(&input).with_context(|| format!("opening {}", input.display()))?;
    let len = f.metadata()?.len();
    anyhow::ensure!(
        !f.metadata()?.is_dir(),
        "{} is a folder, not an MCAP file",
        input.display()
    );
    let mut out = crate::output::stdout()?;
    let s = detect_lidar(BufReader::new(f), len, &topic, &params, hint, &mut out)
        .with_context(|| format!("reading {}", input.display()))?;
    out.flush()?;
    errln!("{}: {} scans on {topic}", input.display(), s.scans);
    for (i, e) in &s.faults {
        errln!("  message #{i}: {e}");
    }
    for d in &s.damage {
        errln!("  byte {}: {}", d.byte_offset, d.error);
    }
    if let Some(stop) = &s.stopped {
        errln!(
            "  reading stopped after {} messages, {} bytes into the file: {}",
            stop.messages,
            stop.byte_offset,
            stop.error
        );
    }
    check_topic(&s, &topic)?;
    if !s.is_clean() {
        return Err(crate::output::damaged(format!(
            "{}: {} unusable scan(s), {} damaged part(s){}",
            input.display(),
            s.faults.len(),
            s.damage_count,
            if s.stopped.is_some() {
                ", reading stopped early"
            } else {
                ""
            }
        )));
    }
    Ok(())
}

/// A topic absent from the log, or carrying another type, is refused by name.
fn check_topic(s: &DetectSummary, topic: &str) -> Result<()> {
    match s.topics.get(topic) {
        None if s.stopped.is_none() && s.damage_count == 0 => {
            let known: Vec<String> = s
                .topics
                .iter()
                .map(|(t, ty)| format!("{t} ({ty})"))
                .collect();
            Err(crate::output::usage(format!(
                "topic {topic} is not in the log; it has: {}",
                if known.is_empty() {
                    "no messages".into()
                } else {
                    known.join(", ")
                }
            )))
        }
        None => Err(crate::output::damaged(format!(
            "topic {topic} not found in the readable part of the log"
        ))),
        Some(ty) if ty != schemas::POINT_CLOUD2 => Err(crate::output::usage(format!(
            "topic {topic} carries {ty}, not {}",
            schemas::POINT_CLOUD2
        ))),
        Some(_) => Ok(()),
    }
}
