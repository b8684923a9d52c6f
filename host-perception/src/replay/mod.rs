//! Replay of ROS 2 MCAP logs through the fusion node, writing the results as
//! Foxglove-native topics to a new MCAP file.
//!
//! Reads `ros2msg`/`cdr` logs (zstd or lz4 chunks, or none) in file order, decodes the
//! configured topics, feeds the [`FusionNode`] and writes every cycle's outputs (see
//! `docs/formats.md` for the topics). A log that is truncated or corrupt is replayed as
//! far as it can be read; where reading stopped is reported, and the output is still a
//! complete MCAP file. Topics not configured are ignored; a configured topic that never
//! appears is reported, and the node runs on the others.

mod detect;
pub mod event_image;
pub mod foxglove;
pub mod log;
pub mod output;
pub mod summary;
pub mod synth;
pub mod tf;
pub mod writer;

pub use detect::{ClusterLine, DetectSummary, ScanLine, detect_lidar};
pub use foxglove::FoxgloveSink;
pub use output::OutputWriter;
pub use writer::{McapLogWriter, WriteError};

use crate::fusion::{
    Controller, CycleOutput, EventSource, FusionError, FusionNode, FusionParams, Input,
};
use crate::ros::{EventPacket, Odometry, PointCloud2, PoseStamped, schemas};
use std::collections::BTreeMap;
use std::io::{IsTerminal, Read, Seek, Write};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use subtrack_core::frames::SensorRig;
use subtrack_core::{Pose2, TimeUs};
use thiserror::Error;

/// What to replay and how.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayConfig {
    /// Topic of `event_camera_msgs/msg/EventPacket`.
    pub events_topic: String,
    /// Topic of `sensor_msgs/msg/PointCloud2`.
    pub cloud_topic: String,
    /// Topic of `nav_msgs/msg/Odometry` (or `geometry_msgs/msg/PoseStamped`).
    pub odom_topic: String,
    /// The world (odometry) frame name used in the output.
    pub world_frame: String,
    /// The robot's base frame name used in the output.
    pub robot_frame: String,
    /// Copy the input messages of the configured topics into the output.
    pub copy_inputs: bool,
    /// Draw a progress bar on stderr (only when stderr is a terminal).
    pub progress: bool,
    /// The fusion node's parameters.
    pub fusion: FusionParams,
    /// The event detector's parameters.
    pub events: crate::fusion::EventParams,
    /// Set (by a SIGINT handler, say) to stop reading; the output is finished as usual.
    pub interrupt: Interrupt,
    /// Topic of the log's static transforms (`tf2_msgs/msg/TFMessage`); optional.
    pub tf_static_topic: String,
    /// The LiDAR's expected (channels, columns): a cloud of another height × width is
    /// a warning (`None`: not checked).
    pub lidar_layout: Option<(u32, u32)>,
    /// Also write every cycle's numbers as JSON here ([`summary`]; written beside it
    /// and renamed when complete).
    pub summary_json: Option<std::path::PathBuf>,
    /// Also write the results as a ROS 2 bag here (`ros2` profile, cdr only: `/tf_static`,
    /// `/tf`, the follower's results and the event images as standard ROS 2 messages,
    /// [`writer::ros_topic`]; written beside it and renamed when complete).
    pub bag: Option<std::path::PathBuf>,
}

/// A flag that stops a replay between two messages; clones share it.
#[derive(Debug, Clone, Default)]
pub struct Interrupt(pub Arc<AtomicBool>);

impl Interrupt {
    /// Whether the flag is set.
    pub fn is_set(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

impl PartialEq for Interrupt {
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.0, &other.0)
    }
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            events_topic: "/event_camera/events".into(),
            cloud_topic: "/ouster/points".into(),
            odom_topic: "/odom".into(),
            world_frame: "odom".into(),
            robot_frame: "base_link".into(),
            copy_inputs: false,
            progress: true,
            fusion: FusionParams::default(),
            events: crate::fusion::EventParams::default(),
            interrupt: Interrupt::default(),
            summary_json: None,
            bag: None,
            tf_static_topic: "/tf_static".into(),
            lidar_layout: None,
        }
    }
}

/// A replay that could not run at all (a readable log always yields a summary).
#[derive(Debug, Error)]
pub enum ReplayError {
    /// The output could not be written.
    #[error(transparent)]
    Write(#[from] WriteError),
    /// The node's parameters are invalid.
    #[error(transparent)]
    Fusion(#[from] FusionError),
    /// The output is one of the inputs, or could not be created or finished.
    #[error(transparent)]
    Output(#[from] crate::outfile::OutFileError),
    /// The input could not be opened or read.
    #[error("reading {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The error.
        source: std::io::Error,
    },
}

/// One message that could not be used (the replay went on).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MessageFault {
    /// Its topic.
    pub topic: String,
    /// Its index in the file (0-based, over all topics).
    pub index: u64,
    /// What was wrong.
    pub error: String,
}

/// Where and why reading stopped before the end of the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Stop {
    /// Bytes of the file read when the reader gave up (the fault lies in the last
    /// record read, at most one chunk before this offset).
    pub byte_offset: u64,
    /// Messages read before it.
    pub messages: u64,
    /// The reader's error.
    pub error: String,
}

/// Time spent per stage.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StageTimes {
    /// Reading and decompressing the MCAP file.
    pub read: Duration,
    /// CDR decoding of the input messages.
    pub decode: Duration,
    /// The fusion node (event detection, LiDAR filter and clustering, pairing, track,
    /// reference, controller).
    pub fusion: Duration,
    /// Writing the output.
    pub write: Duration,
    /// Inside the fusion node, by stage.
    pub node: crate::fusion::StageTimes,
}

/// What a replay did.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Summary {
    /// Messages read per topic (all topics, configured or not).
    pub messages: BTreeMap<String, u64>,
    /// Topics present but not configured (ignored).
    pub ignored_topics: Vec<String>,
    /// Configured topics with no message in the log.
    pub missing_topics: Vec<String>,
    /// Messages that could not be used (first 32 kept).
    pub faults: Vec<MessageFault>,
    /// How many messages could not be used.
    pub fault_count: u64,
    /// Set when reading stopped before the end of the file.
    pub stopped: Option<Stop>,
    /// Damaged parts of the file that were skipped (first 64 kept).
    pub damage: Vec<log::Damage>,
    /// How many damaged parts were skipped.
    pub damage_count: u64,
    /// Messages found out of log-time order and put back in order.
    pub reordered: u64,
    /// Messages dropped because they came too far out of order to be put back.
    pub late: u64,
    /// The replay was interrupted before the end of the log.
    pub interrupted: bool,
    /// Fusion cycles run.
    pub cycles: u64,
    /// Event windows detected.
    pub event_windows: u64,
    /// Event clusters over all cycles that entered pairing (after the cut to
    /// [`subtrack_core::pairing::CAPACITY`]).
    pub event_clusters: u64,
    /// Event clusters over all cycles as detected (fragments joined), before the cut.
    pub event_clusters_detected: u64,
    /// LiDAR clusters over all cycles.
    pub lidar_clusters: u64,
    /// Cycles in which both sensors located the person.
    pub fused: u64,
    /// Cycles by reference case: both, camera only, LiDAR only, hold.
    pub cases: [u64; 4],
    /// First and last message time in the log, µs.
    pub log_span_us: Option<(TimeUs, TimeUs)>,
    /// Where the LiDAR was placed from: the clouds' frame and whether the log's
    /// transforms or the configuration gave its mount.
    pub lidar_frame: Option<(String, bool)>,
    /// Where the camera was placed from: the events' frame and whether the log's
    /// transforms or the configuration gave its mount.
    pub camera_frame: Option<(String, bool)>,
    /// What a user should know about (frames disagreeing, a cloud layout unlike the
    /// configuration's); the replay went on.
    pub warnings: Vec<String>,
    /// Time per stage.
    pub times: StageTimes,
    /// Wall-clock time of the whole replay.
    pub wall: Duration,
}

impl Summary {
    /// True when the log was read whole and every configured message was usable: no
    /// damage, no cut, no unusable message, no missing topic, no interruption.
    pub fn is_clean(&self) -> bool {
        self.stopped.is_none()
            && self.damage_count == 0
            && self.fault_count == 0
            && self.late == 0
            && self.missing_topics.is_empty()
            && !self.interrupted
    }

    /// What made the replay unclean, one phrase per kind (empty when clean).
    pub fn problems(&self) -> Vec<String> {
        let mut v = Vec::new();
        if let Some(s) = &self.stopped {
            v.push(format!(
                "reading stopped at byte {}: {}",
                s.byte_offset, s.error
            ));
        }
        if self.damage_count > 0 {
            v.push(format!("{} damaged part(s) skipped", self.damage_count));
        }
        if self.fault_count > 0 {
            v.push(format!("{} unusable message(s)", self.fault_count));
        }
        if self.late > 0 {
            v.push(format!(
                "{} message(s) too far out of order, dropped",
                self.late
            ));
        }
        if !self.missing_topics.is_empty() {
            v.push(format!(
                "missing topic(s) {}",
                self.missing_topics.join(", ")
            ));
        }
        if self.interrupted {
            v.push("interrupted".into());
        }
        v
    }

    /// Log duration divided by replay wall time (how many times faster than real time).
    pub fn real_time_factor(&self) -> f64 {
        match self.log_span_us {
            Some((a, b)) if self.wall.as_secs_f64() > 0.0 => {
                (b - a) as f64 * 1e-6 / self.wall.as_secs_f64()
            }
            _ => 0.0,
        }
    }
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "messages per topic:")?;
        for (t, n) in &self.messages {
            let note = if self.ignored_topics.contains(t) {
                " (ignored)"
            } else {
                ""
            };
            writeln!(f, "  {t}: {n}{note}")?;
        }
        for t in &self.missing_topics {
            writeln!(f, "  {t}: MISSING (the pipeline ran on the other sensors)")?;
        }
        if let Some((frame, logged)) = &self.lidar_frame {
            let from = if *logged {
                "the log's /tf_static"
            } else {
                "the configuration's [lidar] mount"
            };
            writeln!(f, "clouds in `{frame}`, placed by {from}")?;
        }
        if let Some((frame, logged)) = &self.camera_frame {
            let from = if *logged {
                "the log's /tf_static"
            } else {
                "the configuration's [camera] mount"
            };
            writeln!(f, "events in `{frame}`, placed by {from}")?;
        }
        for w in &self.warnings {
            writeln!(f, "WARNING: {w}")?;
        }
        if let Some(s) = &self.stopped {
            writeln!(
                f,
                "reading STOPPED after {} messages, {} bytes into the file: {}",
                s.messages, s.byte_offset, s.error
            )?;
        }
        if self.damage_count > 0 {
            writeln!(f, "DAMAGED parts skipped: {}", self.damage_count)?;
            for d in &self.damage {
                writeln!(f, "  byte {}: {}", d.byte_offset, d.error)?;
            }
        }
        if self.reordered > 0 {
            writeln!(
                f,
                "messages out of log-time order: {} (replayed in log-time order)",
                self.reordered
            )?;
        }
        if self.late > 0 {
            writeln!(
                f,
                "messages DROPPED, too far out of order to put back: {}",
                self.late
            )?;
        }
        if self.interrupted {
            writeln!(f, "INTERRUPTED: the replay covers the log up to here")?;
        }
        if self.fault_count > 0 {
            writeln!(f, "unusable messages: {}", self.fault_count)?;
            for m in &self.faults {
                writeln!(f, "  #{} on {}: {}", m.index, m.topic, m.error)?;
            }
        }
        writeln!(
            f,
            "detections: {} cycles, {} event windows, {} event clusters ({} detected, {} cut), {} LiDAR clusters, {} fused",
            self.cycles,
            self.event_windows,
            self.event_clusters,
            self.event_clusters_detected,
            self.event_clusters_detected
                .saturating_sub(self.event_clusters),
            self.lidar_clusters,
            self.fused
        )?;
        writeln!(
            f,
            "reference cases: both {}, camera only {}, LiDAR only {}, hold {}",
            self.cases[0], self.cases[1], self.cases[2], self.cases[3]
        )?;
        let ms = |d: Duration| d.as_secs_f64() * 1e3;
        writeln!(
            f,
            "time per stage: read {:.1} ms, decode {:.1} ms, fusion {:.1} ms, write {:.1} ms; total {:.1} ms",
            ms(self.times.read),
            ms(self.times.decode),
            ms(self.times.fusion),
            ms(self.times.write),
            ms(self.wall)
        )?;
        let n = &self.times.node;
        writeln!(
            f,
            "  fusion: events {:.1} ms, LiDAR filter {:.1} ms, LiDAR clustering {:.1} ms, pairing/track/reference {:.1} ms, controller {:.1} ms",
            ms(n.events),
            ms(n.lidar_filter),
            ms(n.lidar_cluster),
            ms(n.fuse),
            ms(n.control)
        )?;
        if let Some((a, b)) = self.log_span_us {
            writeln!(
                f,
                "log span {:.2} s, real-time factor {:.1}x",
                (b - a) as f64 * 1e-6,
                self.real_time_factor()
            )?;
        }
        Ok(())
    }
}

struct Progress {
    enabled: bool,
    total: u64,
    last: Option<Instant>,
}

impl Progress {
    fn new(enabled: bool, total: u64) -> Self {
        Self {
            enabled: enabled && std::io::stderr().is_terminal(),
            total,
            last: None,
        }
    }
    fn update(&mut self, done: u64, messages: u64) {
        if !self.enabled {
            return;
        }
        let now = Instant::now();
        if self
            .last
            .is_some_and(|l| now.duration_since(l) < Duration::from_millis(100))
        {
            return;
        }
        self.last = Some(now);
        let frac = if self.total > 0 {
            (done as f64 / self.total as f64).min(1.0)
        } else {
            0.0
        };
        let w = 40;
        let full = (frac * w as f64) as usize;
        eprint!(
            "\r[{}{}] {:5.1}%  {} messages",
            "#".repeat(full),
            " ".repeat(w - full),
            frac * 100.0,
            messages
        );
    }
    fn done(&self) {
        if self.enabled {
            eprintln!();
        }
    }
}

/// Pose of an odometry or pose message in the plane.
fn planar(p: &crate::ros::Pose) -> Pose2 {
    Pose2::new(p.position[0] as f32, p.position[1] as f32, p.yaw() as f32)
}

/// Stamp of a message in µs: the header stamp, or the log time when the stamp is zero.
fn stamp_us(header: &crate::ros::Header, log_time_ns: u64) -> TimeUs {
    let s = header.stamp.as_micros();
    if s == 0 { log_time_ns / 1_000 } else { s }
}

/// Replays `input` (any reader over an MCAP file of `input_len` bytes) through a node
/// made of `events` and `controller`, writing to `out`. Messages are read with the
/// bounded reader of [`log`]: damaged chunks are skipped and reported, the rest is
/// replayed in log-time order.
pub fn replay_with<R: Read + Seek, W: Write + Seek, E: EventSource, C: Controller>(
    input: R,
    input_len: u64,
    out: W,
    config: &ReplayConfig,
    events: E,
    controller: C,
) -> Result<(Summary, W), ReplayError> {
    let started = Instant::now();
    let json = match &config.summary_json {
        Some(path) => {
            let f = crate::outfile::OutputFile::create(path, &[])?;
            let w = summary::SummaryWriter::new(std::io::BufWriter::new(f))
                .map_err(json_error(path))?;
            Some((path, w))
        }
        None => None,
    };
    let bag = match &config.bag {
        Some(path) => Some(RosBag::create(path, config)?),
        None => None,
    };
    let mut run = Run {
        json,
        bag,
        tf: tf::StaticTf::default(),
        cloud_frame: None,
        camera_frame: None,
        rig: config.fusion.rig,
        layout_warned: false,
        node: FusionNode::new(config.fusion.clone(), events, controller)?,
        writer: McapLogWriter::new(out, "")?,
        out_writer: output::OutputWriter::new(config),
        summary: Summary::default(),
        cycles: Vec::new(),
        config,
    };
    let mut reader = log::LogReader::new(input, input_len);
    let mut progress = Progress::new(config.progress, input_len);
    let mut index = 0u64;
    loop {
        if config.interrupt.is_set() {
            run.summary.interrupted = true;
            break;
        }
        let t_read = Instant::now();
        let item = reader.next_message().map_err(|source| ReplayError::Io {
            path: "input".into(),
            source,
        });
        run.summary.times.read += t_read.elapsed();
        let Some(msg) = item? else { break };
        progress.update(reader.position(), index + 1);
        run.message(index, &msg)?;
        index += 1;
    }
    let tf = Instant::now();
    if let Err(e) = run.node.finish(&mut run.cycles) {
        run.fault("(end of log)", index, e.to_string());
    }
    run.summary.times.fusion += tf.elapsed();
    let tw = Instant::now();
    run.drain()?;
    let Run {
        node,
        writer,
        mut summary,
        json,
        bag,
        ..
    } = run;
    if let Some(b) = bag {
        b.finish()?;
    }
    let out = writer.finish()?;
    summary.times.write += tw.elapsed();
    progress.done();
    summary.stopped = reader.stopped.take();
    summary.damage = std::mem::take(&mut reader.damage);
    summary.damage_count = reader.damage_count;
    summary.reordered = reader.reordered;
    summary.late = reader.late;
    topic_lists(&mut summary, config);
    summary.times.node = node.times();
    let ns = node.stats();
    summary.cycles = ns.cycles;
    summary.event_windows = ns.windows;
    summary.fused = ns.fused;
    if let Some((path, w)) = json {
        let f = w.finish(&summary).map_err(json_error(path))?;
        f.into_inner()
            .map_err(|e| json_error(path)(e.into_error()))?
            .commit()?;
    }
    summary.wall = started.elapsed();
    Ok((summary, out))
}

/// The error of writing the JSON summary at `path`.
fn json_error(path: &std::path::Path) -> impl Fn(std::io::Error) -> ReplayError + '_ {
    move |source| ReplayError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// Fills the ignored and missing topic lists.
fn topic_lists(summary: &mut Summary, config: &ReplayConfig) {
    let configured = [
        &config.events_topic,
        &config.cloud_topic,
        &config.odom_topic,
    ];
    for t in summary.messages.keys() {
        if !configured.iter().any(|c| c.as_str() == t) && *t != config.tf_static_topic {
            summary.ignored_topics.push(t.clone());
        }
    }
    for t in configured {
        if !summary.messages.contains_key(t.as_str()) {
            summary.missing_topics.push(t.clone());
        }
    }
}

/// One replay in progress: the node, the output and the summary.
struct Run<'a, W: Write + Seek, E: EventSource, C: Controller> {
    node: FusionNode<E, C>,
    writer: McapLogWriter<W>,
    out_writer: output::OutputWriter,
    summary: Summary,
    cycles: Vec<CycleOutput>,
    config: &'a ReplayConfig,
    tf: tf::StaticTf,
    /// The frames of the first cloud and the first event packet, once seen.
    cloud_frame: Option<String>,
    camera_frame: Option<String>,
    /// The rig the node runs with.
    rig: SensorRig,
    layout_warned: bool,
    json: Option<(
        &'a std::path::PathBuf,
        summary::SummaryWriter<std::io::BufWriter<crate::outfile::OutputFile>>,
    )>,
    bag: Option<RosBag<'a>>,
}

/// The results as a ROS 2 bag ([`ReplayConfig::bag`]).
struct RosBag<'a> {
    path: &'a std::path::PathBuf,
    writer: McapLogWriter<std::io::BufWriter<crate::outfile::OutputFile>>,
    tree: writer::FrameTree,
    statics_written: bool,
}

impl<'a> RosBag<'a> {
    fn create(path: &'a std::path::PathBuf, config: &ReplayConfig) -> Result<Self, ReplayError> {
        let f = crate::outfile::OutputFile::create(path, &[])?;
        let writer = McapLogWriter::new(std::io::BufWriter::new(f), "ros2")?.with_event_images();
        let tree =
            writer::FrameTree::new(&config.world_frame, &config.robot_frame, config.fusion.rig);
        Ok(Self {
            path,
            writer,
            tree,
            statics_written: false,
        })
    }

    /// As [`output::OutputWriter::set_rig`], for the bag.
    fn set_rig(&mut self, rig: SensorRig, lidar_frame: &str) {
        let tree = writer::FrameTree::new(&self.tree.world, &self.tree.robot, rig)
            .with_lidar_frame(lidar_frame);
        if tree != self.tree {
            self.tree = tree;
            self.statics_written = false;
        }
    }

    /// `/tf_static` once, `/tf`, then the cycle's results.
    fn cycle(
        &mut self,
        c: &CycleOutput,
        rig: &subtrack_core::frames::SensorRig,
    ) -> Result<(), ReplayError> {
        let t_ns = c.t_us * 1_000;
        if !self.statics_written {
            let s = writer::FrameTree::ros(&self.tree.statics(), t_ns);
            self.writer
                .write_cdr("/tf_static", schemas::TF_MESSAGE, t_ns, &s.encode())?;
            self.statics_written = true;
        }
        let odom = self.tree.odometry(
            f64::from(c.pose.x),
            f64::from(c.pose.y),
            f64::from(c.pose.yaw),
        );
        let tf = writer::FrameTree::ros(&[odom], t_ns);
        self.writer
            .write_cdr("/tf", schemas::TF_MESSAGE, t_ns, &tf.encode())?;
        writer::write_ros_results(&mut self.writer, &self.tree.world, rig, c, t_ns)?;
        Ok(())
    }

    fn finish(self) -> Result<(), ReplayError> {
        let path = self.path;
        let w = self.writer.finish()?;
        w.into_inner()
            .map_err(|e| json_error(path)(e.into_error()))?
            .commit()?;
        Ok(())
    }
}

impl<W: Write + Seek, E: EventSource, C: Controller> Run<'_, W, E, C> {
    fn fault(&mut self, topic: &str, index: u64, error: String) {
        self.summary.fault_count += 1;
        if self.summary.faults.len() < 32 {
            self.summary.faults.push(MessageFault {
                topic: topic.to_owned(),
                index,
                error,
            });
        }
    }

    fn drain(&mut self) -> Result<(), ReplayError> {
        let tw = Instant::now();
        for c in self.cycles.drain(..) {
            self.summary.event_clusters_detected += c.event_clusters_detected as u64;
            if let Some((path, w)) = &mut self.json {
                w.cycle(&c).map_err(json_error(path))?;
            }
            self.out_writer
                .write(&mut self.writer, &c, &mut self.summary)?;
            if let Some(b) = &mut self.bag {
                b.cycle(&c, &self.rig)?;
            }
        }
        self.summary.times.write += tw.elapsed();
        Ok(())
    }

    /// Counts, decodes and feeds one message; what cannot be used is a fault.
    fn message(&mut self, i: u64, msg: &log::LogMessage) -> Result<(), ReplayError> {
        let config = self.config;
        let topic = msg.channel.topic.as_str();
        *self.summary.messages.entry(topic.to_owned()).or_default() += 1;
        let t_log = msg.log_time / 1_000;
        self.summary.log_span_us = Some(match self.summary.log_span_us {
            None => (t_log, t_log),
            Some((a, b)) => (a.min(t_log), b.max(t_log)),
        });
        let configured = [
            &config.events_topic,
            &config.cloud_topic,
            &config.odom_topic,
            &config.tf_static_topic,
        ];
        if !configured.iter().any(|t| t.as_str() == topic) {
            return Ok(());
        }
        if msg.channel.message_encoding != "cdr" {
            let e = format!(
                "message encoding `{}` is not cdr",
                msg.channel.message_encoding
            );
            self.fault(topic, i, e);
            return Ok(());
        }
        if config.copy_inputs
            && let Some(s) = msg.channel.schema.as_ref()
        {
            let tw = Instant::now();
            self.writer.write_raw(
                topic,
                &s.name,
                &s.encoding,
                &s.data,
                "cdr",
                msg.log_time,
                &msg.data,
            )?;
            self.summary.times.write += tw.elapsed();
        }
        if let Err(e) = self.push(topic, msg) {
            self.fault(topic, i, e);
        }
        self.drain()
    }

    /// Decodes a message of a configured topic and pushes it into the node.
    fn push(&mut self, topic: &str, msg: &log::LogMessage) -> Result<(), String> {
        let config = self.config;
        let schema = msg
            .channel
            .schema
            .as_ref()
            .map(|s| s.name.as_str())
            .unwrap_or("");
        let data: &[u8] = &msg.data;
        let td = Instant::now();
        let input_err = |e: FusionError| e.to_string();
        if topic == config.events_topic && schema == schemas::EVENT_PACKET {
            let p = EventPacket::decode(data).map_err(|e| format!("EventPacket: {e}"))?;
            self.summary.times.decode += td.elapsed();
            self.place_camera(&p.header.frame_id)?;
            let tw = Instant::now();
            self.out_writer
                .observe_events(stamp_us(&p.header, msg.log_time), &p);
            if let Some(b) = &mut self.bag {
                b.writer
                    .observe_event_packet(stamp_us(&p.header, msg.log_time), &p);
            }
            self.summary.times.write += tw.elapsed();
            let tf = Instant::now();
            let r = self.node.push(
                Input::Events(stamp_us(&p.header, msg.log_time), &p),
                &mut self.cycles,
            );
            self.summary.times.fusion += tf.elapsed();
            r.map_err(input_err)
        } else if topic == config.tf_static_topic && schema == schemas::TF_MESSAGE {
            self.tf
                .add_message(data)
                .map_err(|e| format!("TFMessage: {e}"))
        } else if topic == config.cloud_topic && schema == schemas::POINT_CLOUD2 {
            let c = PointCloud2::decode(data).map_err(|e| format!("PointCloud2: {e}"))?;
            self.summary.times.decode += td.elapsed();
            self.place_lidar(&c)?;
            let tf = Instant::now();
            let r = self.node.push(
                Input::Cloud(stamp_us(&c.header, msg.log_time), &c),
                &mut self.cycles,
            );
            self.summary.times.fusion += tf.elapsed();
            r.map_err(input_err)
        } else if topic == config.odom_topic
            && (schema == schemas::ODOMETRY || schema == schemas::POSE_STAMPED)
        {
            let (t, pose) = if schema == schemas::ODOMETRY {
                Odometry::decode(data).map(|o| (stamp_us(&o.header, msg.log_time), o.pose))
            } else {
                PoseStamped::decode(data).map(|o| (stamp_us(&o.header, msg.log_time), o.pose))
            }
            .map_err(|e| format!("{schema}: {e}"))?;
            self.summary.times.decode += td.elapsed();
            let p = planar(&pose);
            // A NaN or infinite pose would put the robot anywhere: never fed.
            if !(p.x.is_finite() && p.y.is_finite() && p.yaw.is_finite()) {
                return Err(format!(
                    "{schema}: pose is not finite (position {:?}, orientation {:?})",
                    pose.position, pose.orientation
                ));
            }
            self.node
                .push(Input::Pose(t, p), &mut self.cycles)
                .map_err(input_err)
        } else {
            Err(format!(
                "schema `{schema}` is not what this topic should carry"
            ))
        }
    }
}

impl<W: Write + Seek, E: EventSource, C: Controller> Run<'_, W, E, C> {
    /// At the first cloud: places the LiDAR (and the camera, if an event packet came
    /// first) from the log's transforms ([`tf::resolve_rig`]); checks every cloud's
    /// layout against the configured LiDAR's, warning once.
    fn place_lidar(&mut self, c: &PointCloud2<'_>) -> Result<(), String> {
        let config = self.config;
        if self.cloud_frame.is_none() {
            self.cloud_frame = Some(c.header.frame_id.clone());
            self.resolve_rig()?;
        }
        if let Some((channels, columns)) = config.lidar_layout
            && (c.height, c.width) != (channels, columns)
            && !self.layout_warned
        {
            self.layout_warned = true;
            self.summary.warnings.push(format!(
                "the clouds on {} are {} rows × {} columns; [lidar] says channels = \
                 {channels}, columns = {columns} (the event clusters are joined along the \
                 configured column spacing)",
                config.cloud_topic, c.height, c.width
            ));
        }
        Ok(())
    }
}

impl<W: Write + Seek, E: EventSource, C: Controller> Run<'_, W, E, C> {
    /// At the first event packet: notes the camera's frame, and places the camera from
    /// the log's transforms if the LiDAR is placed already (else that happens at the
    /// first cloud). A rig that changes resets the node's tracker.
    fn place_camera(&mut self, frame: &str) -> Result<(), String> {
        if self.camera_frame.is_some() {
            return Ok(());
        }
        self.camera_frame = Some(frame.to_owned());
        match self.cloud_frame {
            Some(_) => self.resolve_rig(),
            None => Ok(()),
        }
    }

    /// The rig from the log's transforms to the frames seen so far (the configuration's
    /// mounts where it has none), given to the node when it changed.
    fn resolve_rig(&mut self) -> Result<(), String> {
        let config = self.config;
        let Some(cloud) = self.cloud_frame.as_deref() else {
            return Ok(());
        };
        let camera = self.camera_frame.as_deref();
        let robot = config.robot_frame.as_str();
        let (rig, warnings) = tf::resolve_rig(&config.fusion.rig, &self.tf, robot, cloud, camera);
        let placed = |f: &str| (f.to_owned(), self.tf.lookup(robot, f).is_some());
        self.summary.lidar_frame = Some(placed(cloud));
        self.summary.camera_frame = camera.map(placed);
        for w in warnings {
            if !self.summary.warnings.contains(&w) {
                self.summary.warnings.push(w);
            }
        }
        if rig != self.rig {
            self.rig = rig;
            self.node.set_rig(rig).map_err(|e| e.to_string())?;
        }
        // The outputs' frames follow the clouds' frame when the log placed it.
        let lidar_frame = match self.summary.lidar_frame {
            Some((ref f, true)) => f.as_str(),
            _ => writer::frame::OS_SENSOR,
        };
        self.out_writer.set_rig(rig, lidar_frame);
        if let Some(b) = &mut self.bag {
            b.set_rig(rig, lidar_frame);
        }
        Ok(())
    }
}

/// Replays the file at `input` into a new file at `output` with `events` and `controller`.
pub fn replay_file_with<E: EventSource, C: Controller>(
    input: &std::path::Path,
    output: &std::path::Path,
    config: &ReplayConfig,
    events: E,
    controller: C,
) -> Result<Summary, ReplayError> {
    let io = |path: &std::path::Path| {
        let path = path.display().to_string();
        move |source| ReplayError::Io { path, source }
    };
    // Output = input is refused before anything is opened for writing.
    crate::outfile::check_target(output, &[input])?;
    if let Some(j) = &config.summary_json {
        crate::outfile::check_target(j, &[input, output])?;
    }
    let f = std::fs::File::open(input).map_err(io(input))?;
    let meta = f.metadata().map_err(io(input))?;
    if meta.is_dir() {
        return Err(io(input)(std::io::Error::other(
            "it is a folder, not an MCAP file",
        )));
    }
    let o = crate::outfile::OutputFile::create(output, &[input])?;
    let (summary, w) = replay_with(
        std::io::BufReader::new(f),
        meta.len(),
        std::io::BufWriter::new(o),
        config,
        events,
        controller,
    )?;
    // The MCAP is complete (footer, summary, indexes): it replaces the target.
    let o = w.into_inner().map_err(|e| io(output)(e.into_error()))?;
    o.commit()?;
    Ok(summary)
}

/// Replays the file at `input` into `output` with the event detector and the NMPC,
/// the pipeline the robot runs.
pub fn replay_file(
    input: &std::path::Path,
    output: &std::path::Path,
    config: &ReplayConfig,
    nmpc: subtrack_core::nmpc::NmpcParams,
) -> Result<Summary, ReplayError> {
    let controller = crate::fusion::NmpcController::new(nmpc)
        .map_err(|e| ReplayError::Fusion(FusionError::Params(e)))?;
    replay_file_with(
        input,
        output,
        config,
        crate::fusion::PacketDetector::new(config.events),
        controller,
    )
}
