//! `subtrack replay --summary OUT.json`: every cycle's numbers as JSON, for a user to
//! check the tracking against their own truth (schema `subtrack.replay_summary/1`,
//! described in `docs/formats.md`).
//!
//! One JSON object: `schema`, `cycles` (one record per fusion cycle, in time order) and
//! `counts` (per run). It is written as the replay goes, so a long log does not hold its
//! records in memory; non-finite numbers are written as `null`.

use super::Summary;
use crate::fusion::CycleOutput;
use serde::Serialize;
use std::io::Write;

/// The schema name and version written in every summary.
pub const SCHEMA: &str = "subtrack.replay_summary/1";

/// The person's track in one cycle.
#[derive(Debug, Clone, Serialize)]
pub struct TrackRecord {
    /// Which track (one more each time a track is started afresh).
    pub id: u32,
    /// `tentative`, `confirmed`, `coasting` or `empty` (timed out).
    pub status: &'static str,
    /// Confirmed (or coasting after confirmation): the reference logic uses it.
    pub confirmed: bool,
    /// Position, world frame, metres (x, y, z).
    pub position: [f32; 3],
    /// Velocity, world frame, m/s; `null` until confirmed.
    pub velocity: Option<[f32; 2]>,
    /// State covariance over (x, y, vx, vy), row by row.
    pub covariance: [[f32; 4]; 4],
    /// Seconds since the last ranged (LiDAR) update; `null` until confirmed.
    pub unranged_s: Option<f32>,
}

/// One event cluster that entered pairing.
#[derive(Debug, Clone, Serialize)]
pub struct EventRecord {
    /// Column and row of the centroid, pixels.
    pub u: f32,
    /// Row of the centroid, pixels.
    pub v: f32,
    /// Blink frequency, Hz.
    pub freq_hz: f32,
    /// Locked pixels.
    pub pixels: u32,
    /// Events in the window.
    pub events: u32,
    /// Bearing from the camera centre, radians (counter-clockwise from forward).
    pub bearing: Option<f32>,
}

/// One LiDAR cluster of the cycle's scan.
#[derive(Debug, Clone, Serialize)]
pub struct LidarRecord {
    /// Centroid in the cloud's frame, metres.
    pub lidar: [f32; 3],
    /// Centroid in the world frame, metres.
    pub world: Option<[f32; 3]>,
    /// Points in the cluster.
    pub points: u32,
    /// Bearing from the camera centre, radians.
    pub bearing: Option<f32>,
}

/// One accepted event ↔ LiDAR pair.
#[derive(Debug, Clone, Serialize)]
pub struct PairRecord {
    /// Index into the cycle's `event_clusters`.
    pub event: usize,
    /// Index into the cycle's `lidar_clusters`.
    pub lidar: usize,
    /// The event cluster's bearing, radians.
    pub event_bearing: Option<f32>,
    /// The LiDAR cluster's bearing, radians.
    pub lidar_bearing: Option<f32>,
    /// The pair's angular cost, radians.
    pub cost: f32,
}

/// What the controller did.
#[derive(Debug, Clone, Serialize)]
pub struct ControlRecord {
    /// `converged`, `iteration_limit`, `infeasible`, `numerical_error`, or why it
    /// stopped (`pose_stale`, `no_pose`, …).
    pub status: &'static str,
    /// Commanded forward speed, m/s.
    pub v: f32,
    /// Commanded turn rate, rad/s.
    pub omega: f32,
    /// SQP iterations (`null` when no NMPC solved).
    pub sqp_iterations: Option<u32>,
    /// ADMM iterations summed over the SQP iterations.
    pub qp_iterations: Option<u32>,
    /// The plan's objective.
    pub cost: Option<f32>,
    /// Least planned distance to the predicted person, metres (`null`: no person).
    pub min_predicted_distance: Option<f32>,
    /// Greatest planned intrusion into the standoff, metres.
    pub max_violation: Option<f32>,
}

/// One fusion cycle.
#[derive(Debug, Clone, Serialize)]
pub struct CycleRecord {
    /// Cycle time on the log's clock, µs.
    pub t_us: u64,
    /// Robot pose used (x, y metres, yaw radians), world frame.
    pub pose: [f32; 3],
    /// Whether any odometry had arrived.
    pub have_pose: bool,
    /// Whether the odometry was older than the pose timeout (detections withheld).
    pub pose_stale: bool,
    /// Whether a LiDAR scan was part of the cycle.
    pub have_scan: bool,
    /// Whether an event window was part of the cycle.
    pub have_window: bool,
    /// Reference case: `both`, `camera_only`, `lidar_only`, `hold`.
    pub case: &'static str,
    /// The reference used the track's prediction (the person unseen this cycle).
    pub predicted: bool,
    /// The track after the update.
    pub track: Option<TrackRecord>,
    /// The window's clusters before the cut to the pairing capacity.
    pub event_clusters_detected: usize,
    /// The event clusters that entered pairing.
    pub event_clusters: Vec<EventRecord>,
    /// The scan's clusters.
    pub lidar_clusters: Vec<LidarRecord>,
    /// Accepted pairs.
    pub pairs: Vec<PairRecord>,
    /// The person located this cycle (world frame), and whether both sensors saw it.
    pub target: Option<([f32; 3], bool)>,
    /// The controller's output.
    pub control: ControlRecord,
}

/// Per-run counts.
#[derive(Debug, Clone, Serialize, Default)]
pub struct Counts {
    /// Fusion cycles.
    pub cycles: u64,
    /// Cycles by case.
    pub both: u64,
    /// Camera-only cycles.
    pub camera_only: u64,
    /// LiDAR-only cycles.
    pub lidar_only: u64,
    /// Hold cycles.
    pub hold: u64,
    /// Cycles where both sensors located the person.
    pub fused: u64,
    /// Cycles with a stale pose.
    pub pose_stale: u64,
    /// Cycles with a confirmed track.
    pub confirmed: u64,
    /// Tracks started.
    pub tracks: u32,
    /// Event windows detected.
    pub event_windows: u64,
    /// Event clusters detected (before the cut), over all cycles.
    pub event_clusters_detected: u64,
    /// Event clusters that entered pairing, over all cycles.
    pub event_clusters: u64,
    /// LiDAR clusters, over all cycles.
    pub lidar_clusters: u64,
    /// Pairs, over all cycles.
    pub pairs: u64,
    /// Messages that could not be used.
    pub faults: u64,
    /// The log was read whole and every configured message was usable.
    pub clean: bool,
}

fn finite(x: f32) -> Option<f32> {
    x.is_finite().then_some(x)
}

impl CycleRecord {
    /// The record of one cycle.
    pub fn of(c: &CycleOutput) -> Self {
        let centroids = c.window.as_ref().map_or(&[][..], |w| &w.centroids[..]);
        let eb = |i: usize| c.event_bearings.get(i).copied();
        let lb = |i: usize| c.lidar_bearings.get(i).copied();
        let solve = c.control.solve;
        Self {
            t_us: c.t_us,
            pose: [c.pose.x, c.pose.y, c.pose.yaw],
            have_pose: c.have_pose,
            pose_stale: c.pose_stale,
            have_scan: c.have_scan,
            have_window: c.window.is_some(),
            case: c.reference.case.name(),
            predicted: c.reference.predicted,
            track: track(c),
            event_clusters_detected: c.event_clusters_detected,
            event_clusters: centroids
                .iter()
                .enumerate()
                .map(|(i, e)| EventRecord {
                    u: e.u,
                    v: e.v,
                    freq_hz: e.freq_hz,
                    pixels: e.pixels,
                    events: e.events,
                    bearing: eb(i),
                })
                .collect(),
            lidar_clusters: c
                .lidar_clusters
                .iter()
                .enumerate()
                .map(|(j, l)| LidarRecord {
                    lidar: [l.centroid.x, l.centroid.y, l.centroid.z],
                    world: c.lidar_world.get(j).map(|w| [w.x, w.y, w.z]),
                    points: l.centroid.points,
                    bearing: lb(j),
                })
                .collect(),
            pairs: c
                .pairing
                .pairs
                .iter()
                .map(|p| PairRecord {
                    event: p.event,
                    lidar: p.lidar,
                    event_bearing: eb(p.event),
                    lidar_bearing: lb(p.lidar),
                    cost: p.cost,
                })
                .collect(),
            target: c
                .target
                .as_ref()
                .map(|t| ([t.world.x, t.world.y, t.world.z], t.fused)),
            control: ControlRecord {
                status: c.control.status,
                v: c.control.command.v,
                omega: c.control.command.omega,
                sqp_iterations: solve.map(|s| s.sqp_iterations),
                qp_iterations: solve.map(|s| s.qp_iterations),
                cost: solve.and_then(|s| finite(s.cost)),
                min_predicted_distance: solve.and_then(|s| finite(s.min_distance)),
                max_violation: solve.and_then(|s| finite(s.max_violation)),
            },
        }
    }
}

fn track(c: &CycleOutput) -> Option<TrackRecord> {
    use subtrack_core::track::TrackStatus;
    let s = c.track_state?;
    let (status, confirmed) = match s.status {
        TrackStatus::Empty => ("empty", false),
        TrackStatus::Tentative => ("tentative", false),
        TrackStatus::Confirmed => ("confirmed", true),
        TrackStatus::Coasting => ("coasting", true),
    };
    Some(TrackRecord {
        id: s.id,
        status,
        confirmed,
        position: [s.position.x, s.position.y, s.position.z],
        velocity: c.track.map(|e| [e.velocity.x, e.velocity.y]),
        covariance: s.covariance,
        unranged_s: c.track.map(|e| e.unranged_s),
    })
}

/// Writes a summary as the replay goes: [`SummaryWriter::cycle`] per cycle, then
/// [`SummaryWriter::finish`].
pub struct SummaryWriter<W: Write> {
    w: W,
    first: bool,
    counts: Counts,
}

impl<W: Write> SummaryWriter<W> {
    /// Starts the document on `w`.
    pub fn new(mut w: W) -> std::io::Result<Self> {
        write!(w, "{{\"schema\":\"{SCHEMA}\",\"cycles\":[")?;
        Ok(Self {
            w,
            first: true,
            counts: Counts::default(),
        })
    }

    /// Writes one cycle's record and counts it.
    pub fn cycle(&mut self, c: &CycleOutput) -> std::io::Result<()> {
        let r = CycleRecord::of(c);
        let n = &mut self.counts;
        n.pose_stale += u64::from(r.pose_stale);
        n.pairs += r.pairs.len() as u64;
        if let Some(t) = &r.track {
            n.confirmed += u64::from(t.confirmed);
            n.tracks = n.tracks.max(t.id);
        }
        if !self.first {
            self.w.write_all(b",\n")?;
        }
        self.first = false;
        serde_json::to_writer(&mut self.w, &r).map_err(std::io::Error::other)
    }

    /// Ends the document with the run's counts (from the replay's `summary`); returns
    /// the writer.
    pub fn finish(mut self, s: &Summary) -> std::io::Result<W> {
        let n = &mut self.counts;
        n.cycles = s.cycles;
        [n.both, n.camera_only, n.lidar_only, n.hold] = s.cases;
        n.fused = s.fused;
        n.event_windows = s.event_windows;
        n.event_clusters_detected = s.event_clusters_detected;
        n.event_clusters = s.event_clusters;
        n.lidar_clusters = s.lidar_clusters;
        n.faults = s.fault_count;
        n.clean = s.is_clean();
        self.w.write_all(b"],\n\"counts\":")?;
        serde_json::to_writer(&mut self.w, &self.counts).map_err(std::io::Error::other)?;
        self.w.write_all(b"}\n")?;
        self.w.flush()?;
        Ok(self.w)
    }
}
