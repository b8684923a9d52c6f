//! `subtrack replay`: run the whole pipeline on a recorded ROS 2 MCAP log and write the
//! results as Foxglove topics to a new MCAP file.

use std::path::PathBuf;

use anyhow::{Context, Result};
use subtrack_config::{LidarClustering, ReflectorField, RobotConfig};
use subtrack_perception::events::cluster::JoinConfig;
use subtrack_perception::fusion::{EventParams, FusionParams, GuardParams};
use subtrack_perception::lidar::{
    ClusterMethod, EuclidParams, FilterParams, KMeansParams, LidarParams, Threshold, ValueField,
};
use subtrack_perception::replay::{ReplayConfig, replay_file};

/// Arguments of `subtrack replay`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The recorded log (ROS 2 MCAP: `ros2msg` schemas, `cdr` messages).
    pub input: PathBuf,
    /// Where to write the results.
    #[arg(long, value_name = "OUT.mcap")]
    pub out: PathBuf,
    /// Copy the input messages of the replayed topics into the output too.
    #[arg(long)]
    pub copy_inputs: bool,
    /// Also write every cycle's numbers (track, pairs, case, NMPC) and the run's counts
    /// as JSON (schema `subtrack.replay_summary/1`, docs/formats.md).
    #[arg(long, value_name = "OUT.json")]
    pub summary: Option<PathBuf>,
    /// Also write the results as a ROS 2 bag (`ros2` profile, cdr only: the frame tree,
    /// the follower's results and the event images as standard ROS 2 messages,
    /// docs/formats.md), which `ros2 bag play` and rosbags take.
    #[arg(long, value_name = "BAG.mcap")]
    pub bag: Option<PathBuf>,
    /// Event topic (default: `topics.events` of the configuration).
    #[arg(long, value_name = "TOPIC")]
    pub events_topic: Option<String>,
    /// Point-cloud topic (default: `topics.points`).
    #[arg(long, value_name = "TOPIC")]
    pub points_topic: Option<String>,
    /// Odometry topic (default: `topics.odom`).
    #[arg(long, value_name = "TOPIC")]
    pub odom_topic: Option<String>,
}

/// The LiDAR detector's parameters from the configuration.
pub fn lidar_params(cfg: &RobotConfig) -> LidarParams {
    let l = &cfg.lidar;
    LidarParams {
        filter: FilterParams {
            field: match l.reflector_field {
                ReflectorField::Reflectivity => ValueField::Reflectivity,
                ReflectorField::Intensity => ValueField::Intensity,
            },
            threshold: Threshold::Fixed(l.reflector_threshold),
            min_range: l.min_range,
            max_range: l.max_range,
        },
        method: match l.clustering {
            LidarClustering::Euclidean => ClusterMethod::Euclidean(EuclidParams {
                radius: l.cluster_radius,
                min_points: l.min_cluster_points,
            }),
            LidarClustering::Kmeans => ClusterMethod::KMeans(KMeansParams::default()),
        },
        surface: Default::default(),
    }
}

/// The replay's configuration from the robot configuration.
pub fn replay_config(cfg: &RobotConfig) -> ReplayConfig {
    let period_us = (1e6 / f64::from(cfg.lidar.scan_hz.max(1.0))).round() as u64;
    let d = EventParams::default();
    let mut events = EventParams {
        window_us: (f64::from(cfg.events.window_ms) * 1e3).round() as u64,
        ..d
    };
    events.filter.band.lo_hz = cfg.events.band_hz[0];
    events.filter.band.hi_hz = cfg.events.band_hz[1];
    events.cluster.tolerance = cfg.events.freq_tolerance;
    events.cluster.min_pixels = cfg.events.min_pixels;
    // Fragments one LiDAR column step apart, as this camera sees it, are one patch.
    events.cluster.join = Some(JoinConfig::for_lidar(
        u32::from(cfg.lidar.columns),
        cfg.camera.fx,
    ));
    ReplayConfig {
        events_topic: cfg.topics.events.clone(),
        cloud_topic: cfg.topics.points.clone(),
        odom_topic: cfg.topics.odom.clone(),
        fusion: FusionParams {
            rig: cfg.sensor_rig(),
            lidar: lidar_params(cfg),
            pairing_gate: cfg.pairing_gate(),
            camera_gate: cfg.tracker_params().camera_gate,
            person_radius: cfg.fusion.person_radius,
            track: cfg.track_params(),
            reference: cfg.reference_params(),
            scan_period_us: period_us,
            align_tolerance_us: (f64::from(cfg.fusion.max_sync_ms) * 1e3).round() as u64,
            lidar_silence_us: 3 * period_us,
            pose_timeout_us: (f64::from(cfg.fusion.pose_timeout_ms) * 1e3).round() as u64,
            guard: guard_params(cfg),
        },
        events,
        ..ReplayConfig::default()
    }
}

/// The raw-cloud guard's parameters from the `fusion.guard_*` keys.
pub fn guard_params(cfg: &RobotConfig) -> GuardParams {
    let f = &cfg.fusion;
    GuardParams {
        enabled: f.guard_enabled,
        half_width: f.guard_half_width,
        min_height: f.guard_min_height,
        max_height: f.guard_max_height,
        decel: f.guard_decel,
        reaction_s: f.guard_reaction_s,
        tracked_radius: f.guard_tracked_radius,
        ..GuardParams::default()
    }
}

/// Runs `subtrack replay`.
pub fn run(args: Args, cfg: &RobotConfig) -> Result<()> {
    let mut rc = replay_config(cfg);
    rc.copy_inputs = args.copy_inputs;
    rc.summary_json = args.summary.clone();
    if let Some(bag) = &args.bag {
        use subtrack_perception::outfile::same_file;
        if same_file(bag, &args.input) || same_file(bag, &args.out) {
            anyhow::bail!(
                "--bag {} names the input or the --out file; give the bag its own path",
                bag.display()
            );
        }
    }
    rc.bag = args.bag.clone();
    rc.lidar_layout = Some((u32::from(cfg.lidar.channels), u32::from(cfg.lidar.columns)));
    if let Some(t) = args.events_topic {
        rc.events_topic = t;
    }
    if let Some(t) = args.points_topic {
        rc.cloud_topic = t;
    }
    if let Some(t) = args.odom_topic {
        rc.odom_topic = t;
    }
    // Output = input is refused before anything is opened.
    subtrack_perception::outfile::check_target(&args.out, &[&args.input])?;
    // Ctrl-C stops reading and finishes the output (a valid MCAP); a second one kills.
    let flag = rc.interrupt.0.clone();
    signal_hook::flag::register_conditional_default(signal_hook::consts::SIGINT, flag.clone())
        .and_then(|_| signal_hook::flag::register(signal_hook::consts::SIGINT, flag))
        .context("installing the SIGINT handler")?;
    let summary = replay_file(&args.input, &args.out, &rc, cfg.nmpc_params())
        .with_context(|| format!("replaying {}", args.input.display()))?;
    err!("{summary}");
    errln!("wrote {}", args.out.display());
    if summary.interrupted {
        return Err(crate::output::interrupted(format!(
            "{} covers {} of the log only",
            args.out.display(),
            args.input.display()
        )));
    }
    if !summary.is_clean() {
        return Err(crate::output::damaged(format!(
            "{}: {}",
            args.input.display(),
            summary.problems().join("; ")
        )));
    }
    Ok(())
}
