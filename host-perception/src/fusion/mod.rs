//! The fusion node: one code path for replay, simulation and the live robot.
//!
//! Fed timestamped messages (event packets, point clouds, odometry) in any
//! interleaving, it matches each LiDAR scan with the event window nearest it in time
//! (the event stream may lead or lag the scans by up to one scan), clusters the scan's
//! bright points (K-means with `m = n + 1`, or by radius), and hands both cluster lists
//! to the core's [`Tracker`] — pairing by bearing, grouping of paired LiDAR clusters into
//! one person, track, the four reference cases: the same code the firmware image runs —
//! then calls the controller. Each
//! cycle's results come out as a [`CycleOutput`], plain data the caller logs, draws
//! or sends to the robot.
//!
//! A scan is processed when the event windows have run past it by the tolerance, or
//! when a later scan shows that the events are late by more than a scan (then the scan
//! is processed without the camera); when no scan has come for
//! [`FusionParams::lidar_silence_us`], event windows are processed alone.

pub mod align;
pub mod control;
pub mod events;
pub mod guard;

pub use align::{EventWindow, PoseHistory, WindowQueue};
pub use control::{Command, ControlOutput, Controller, NmpcController, Pursuit};
pub use events::{EventPacketError, EventParams, PacketDetector};
pub use guard::{GuardOutcome, GuardParams};

use crate::lidar::{self, CloudError, Cluster, FilterStats, KeptPoint, LidarDetector, LidarParams};
use crate::ros::{EventPacket, PointCloud2};
use std::collections::VecDeque;
use subtrack_core::follow::{Tracker, TrackerParams};
use subtrack_core::frames::SensorRig;
use subtrack_core::pairing::{CAPACITY, Pairing};
use subtrack_core::reference::{Observation, PersonEstimate, Reference, ReferenceParams};
use subtrack_core::track::TrackParams;
use subtrack_core::{CoreError, ImageCentroid, LidarCentroid, Point2, Point3, Pose2, TimeUs};
use thiserror::Error;

/// Turns event packets into windows of image centroids (the events detector, or a
/// stand-in in tests).
pub trait EventSource {
    /// Feeds one packet received at `t_us`; appends the windows it closed to `out`.
    fn push_packet(
        &mut self,
        t_us: TimeUs,
        packet: &EventPacket<'_>,
        out: &mut Vec<EventWindow>,
    ) -> Result<(), EventPacketError>;
    /// Ends the stream, appending the last (partial) window if any.
    fn flush(&mut self, out: &mut Vec<EventWindow>);
}

/// An input the node could not use; the node itself stays usable.
#[derive(Debug, Error)]
pub enum FusionError {
    /// A point cloud's layout is inconsistent.
    #[error("point cloud at {t_us} us: {source}")]
    Cloud {
        /// Stamp of the cloud.
        t_us: TimeUs,
        /// What is wrong with it.
        source: CloudError,
    },
    /// The event source refused a packet.
    #[error("event packet seq {seq} at {t_us} us: {source}")]
    Events {
        /// Stamp of the packet.
        t_us: TimeUs,
        /// Its sequence number.
        seq: u64,
        /// Why.
        #[source]
        source: EventPacketError,
    },
    /// A core stage refused its input.
    #[error("{stage} at {t_us} us: {source}")]
    Core {
        /// The stage (`pairing`, `track`, `reference`, `controller`).
        stage: &'static str,
        /// Cycle time.
        t_us: TimeUs,
        /// The rule broken.
        source: CoreError,
    },
    /// A parameter of the node is out of range.
    #[error("fusion parameter: {0}")]
    Params(CoreError),
}

/// Parameters of the fusion node; the robot configuration maps onto this.
#[derive(Debug, Clone, PartialEq)]
pub struct FusionParams {
    /// Camera intrinsics and the camera and LiDAR mountings.
    pub rig: SensorRig,
    /// LiDAR filter and clustering.
    pub lidar: LidarParams,
    /// Largest bearing difference of an accepted event–LiDAR pair, radians.
    pub pairing_gate: f32,
    /// Largest bearing difference between a camera-only cluster and the track, radians.
    pub camera_gate: f32,
    /// Paired LiDAR clusters closer than this to each other (horizontally, metres)
    /// belong to one person (two vest bands, or a vest split by K-means).
    pub person_radius: f32,
    /// The person's track.
    pub track: TrackParams,
    /// The four-case reference logic.
    pub reference: ReferenceParams,
    /// The LiDAR's scan period, µs (100,000 at 10 Hz).
    pub scan_period_us: TimeUs,
    /// Largest time between a scan's middle and its event window's middle, µs
    /// (default: one scan period, so events may lead or lag by a scan).
    pub align_tolerance_us: TimeUs,
    /// With no scan for this long, event windows are processed alone, µs.
    pub lidar_silence_us: TimeUs,
    /// A cycle whose latest odometry sample (at or before its time) is older than this
    /// has a stale pose, µs (default
    /// 0.5 s; odometry normally arrives at 30 Hz or more). Its detections are not fed
    /// to the track, which would otherwise be placed from where the robot was, and the
    /// command is a stop: the autopilot link is the usual cause, and the bridge stops
    /// commanding on its own heartbeat timeout later.
    pub pose_timeout_us: TimeUs,
    /// The raw-cloud guard: every LiDAR return in the planned path's corridor clamps
    /// the speed so that the robot stops the standoff short of it.
    pub guard: GuardParams,
}

impl Default for FusionParams {
    fn default() -> Self {
        Self {
            rig: default_rig(),
            lidar: LidarParams::default(),
            pairing_gate: 5f32.to_radians(),
            camera_gate: 10f32.to_radians(),
            person_radius: 0.6,
            track: TrackParams::default(),
            reference: ReferenceParams::default(),
            scan_period_us: 100_000,
            align_tolerance_us: 100_000,
            lidar_silence_us: 300_000,
            pose_timeout_us: 500_000,
            guard: GuardParams::default(),
        }
    }
}

impl FusionParams {
    /// The core tracker's parameters (pairing, grouping, track, reference).
    pub fn tracker(&self) -> TrackerParams {
        TrackerParams {
            rig: self.rig,
            pairing_gate: self.pairing_gate,
            camera_gate: self.camera_gate,
            person_radius: self.person_radius,
            track: self.track,
            reference: self.reference,
        }
    }
}

/// The default sensor head, the paper's robot as `subtrack-config` describes it: a
/// Prophesee EVK4 (IMX636, 1280×720) behind a 4 mm lens (fx = fy = 823 px, a 75°
/// horizontal field of view) 8 cm under an Ouster OS0 mounted 0.55 m up on the robot's
/// centre, all facing forward.
pub fn default_rig() -> SensorRig {
    subtrack_core::frames::PAPER_RIG
}

/// One input message, timestamped in µs on the log's clock.
#[derive(Debug, Clone, Copy)]
pub enum Input<'m, 'a> {
    /// An event packet.
    Events(TimeUs, &'m EventPacket<'a>),
    /// A LiDAR scan (stamped at its start).
    Cloud(TimeUs, &'m PointCloud2<'a>),
    /// The robot's pose in the world (odometry) frame.
    Pose(TimeUs, Pose2),
}

/// The person as the two sensors located them this cycle.
#[derive(Debug, Clone, PartialEq)]
pub struct Target {
    /// Position in the world frame (point-weighted centroid of the person's clusters).
    pub world: Point3,
    /// The same in the LiDAR frame.
    pub lidar: LidarCentroid,
    /// Indices (into [`CycleOutput::lidar_clusters`]) of the clusters merged.
    pub clusters: Vec<usize>,
    /// Whether both sensors saw it (false: the LiDAR alone, accepted by the track).
    pub fused: bool,
}

/// Everything one cycle produced.
#[derive(Debug, Clone, PartialEq)]
pub struct CycleOutput {
    /// Cycle time, µs (the scan's middle, or the window's middle without LiDAR).
    pub t_us: TimeUs,
    /// The robot pose used (identity when no odometry has arrived: detections are then
    /// tracked in the robot's own frame, and the command is a stop, `no_pose`).
    pub pose: Pose2,
    /// Whether `pose` came from odometry.
    pub have_pose: bool,
    /// Whether the odometry at the cycle's time was older than [`FusionParams::pose_timeout_us`]:
    /// this cycle's detections were withheld from the track and the command is a stop.
    pub pose_stale: bool,
    /// The event window used, if any (its clusters: those that entered pairing).
    pub window: Option<EventWindow>,
    /// The window's clusters before the cut to the pairing capacity.
    pub event_clusters_detected: usize,
    /// Bearings of the window's clusters, radians.
    pub event_bearings: Vec<f32>,
    /// Whether a LiDAR scan was part of this cycle.
    pub have_scan: bool,
    /// The scan's filter counts.
    pub lidar_stats: FilterStats,
    /// The scan's clusters (LiDAR frame, largest first, at most the pairing capacity).
    pub lidar_clusters: Vec<Cluster>,
    /// The scan's reflective points set aside as lying on a surface (a sign on a wall
    /// or roof) before clustering: not in any of [`CycleOutput::lidar_clusters`].
    pub surface_points: usize,
    /// The same clusters in the world frame.
    pub lidar_world: Vec<Point3>,
    /// Bearings of the LiDAR clusters seen from the camera, radians.
    pub lidar_bearings: Vec<f32>,
    /// The accepted event–LiDAR pairs.
    pub pairing: Pairing,
    /// The person this cycle, if located.
    pub target: Option<Target>,
    /// What was observed (the reference case's input).
    pub observation: Observation,
    /// The track's estimate after the update.
    pub track: Option<PersonEstimate>,
    /// The track itself after the update, whatever its status (`None` while empty).
    pub track_state: Option<TrackState>,
    /// The reference handed to the controller.
    pub reference: Reference,
    /// The controller's command and plan.
    pub control: ControlOutput,
}

/// The person's track as the replay summary reports it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackState {
    /// Which track: one more each time a track is started afresh.
    pub id: u32,
    /// Tentative, confirmed, coasting (or empty when it timed out).
    pub status: subtrack_core::track::TrackStatus,
    /// Position, world frame (z smoothed), metres.
    pub position: Point3,
    /// State covariance over (x, y, vx, vy), row by row.
    pub covariance: [[f32; 4]; 4],
}

struct PendingScan {
    t_us: TimeUs,
    stats: FilterStats,
    kept: Vec<KeptPoint>,
    obstacles: guard::Obstacles,
}

/// Time spent per stage of the node. Diagnostics only: measured with the monotonic
/// clock around each stage, never read by the algorithms, so outputs do not depend on it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StageTimes {
    /// Event decoding and detection.
    pub events: std::time::Duration,
    /// Point-cloud layout check and reflectivity filter.
    pub lidar_filter: std::time::Duration,
    /// Clustering of the kept points.
    pub lidar_cluster: std::time::Duration,
    /// Bearings, pairing, grouping, track and reference.
    pub fuse: std::time::Duration,
    /// The controller.
    pub control: std::time::Duration,
}

/// Counters of what the node did, for the replay summary.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NodeStats {
    /// Cycles run.
    pub cycles: u64,
    /// Cycles with a scan and a matching event window.
    pub cycles_both_inputs: u64,
    /// Cycles with a scan but no event window in tolerance.
    pub cycles_scan_only: u64,
    /// Cycles from event windows alone (LiDAR silent).
    pub cycles_events_only: u64,
    /// Cycles where both sensors located the person.
    pub fused: u64,
    /// Event windows received.
    pub windows: u64,
    /// Inputs dropped because they went back in time.
    pub out_of_order: u64,
    /// Reflective LiDAR points set aside as lying on a surface (a sign on a wall or
    /// roof), before clustering.
    pub surface_points: u64,
}

/// The fusion node; `E` makes event windows, `C` is the controller.
pub struct FusionNode<E, C> {
    params: FusionParams,
    events: E,
    controller: C,
    detector: LidarDetector,
    tracker: Tracker,
    windows: WindowQueue,
    scans: VecDeque<PendingScan>,
    poses: PoseHistory,
    new_windows: Vec<EventWindow>,
    last_scan_us: Option<TimeUs>,
    last_cycle_us: Option<TimeUs>,
    stats: NodeStats,
    times: StageTimes,
    spare: Vec<Vec<KeptPoint>>,
    /// The scan's points that may be a person (the clustering's input).
    candidates: Vec<KeptPoint>,
    guard: guard::Guard,
}

impl<E: EventSource, C: Controller> FusionNode<E, C> {
    /// A node with validated parameters, an event source and a controller.
    pub fn new(params: FusionParams, events: E, controller: C) -> Result<Self, FusionError> {
        if params.scan_period_us == 0 {
            return Err(FusionError::Params(CoreError::InvalidParameter(
                "scan_period_us",
            )));
        }
        Ok(Self {
            tracker: Tracker::new(params.tracker()).map_err(FusionError::Params)?,
            guard: guard::Guard::new(params.guard).map_err(FusionError::Params)?,
            detector: LidarDetector::new(params.lidar.clone()),
            params,
            events,
            controller,
            windows: WindowQueue::new(16),
            scans: VecDeque::new(),
            poses: PoseHistory::new(256),
            new_windows: Vec::new(),
            last_scan_us: None,
            last_cycle_us: None,
            stats: NodeStats::default(),
            times: StageTimes::default(),
            spare: Vec::new(),
            candidates: Vec::new(),
        })
    }

    /// The parameters in use.
    pub fn params(&self) -> &FusionParams {
        &self.params
    }

    /// Replaces the sensor rig (a log's own transforms, known once its first cloud is
    /// read); the tracker starts afresh with it.
    pub fn set_rig(&mut self, rig: SensorRig) -> Result<(), FusionError> {
        let mut params = self.params.clone();
        params.rig = rig;
        self.tracker = Tracker::new(params.tracker()).map_err(FusionError::Params)?;
        self.params = params;
        Ok(())
    }

    /// What the node has done so far.
    pub fn stats(&self) -> NodeStats {
        self.stats
    }

    /// Time spent per stage so far.
    pub fn times(&self) -> StageTimes {
        self.times
    }

    /// Tells the controller which command the vehicle actually applied (zero while the
    /// bridge held the robot or the link was down), so the next command's rate limits
    /// start from it rather than from the last one asked for.
    pub fn set_applied_command(&mut self, command: Command) {
        self.controller.set_applied(command);
    }

    /// The event source (for its own statistics).
    pub fn events(&self) -> &E {
        &self.events
    }

    /// Feeds one message; appends the cycles it completed to `out`.
    pub fn push(
        &mut self,
        input: Input<'_, '_>,
        out: &mut Vec<CycleOutput>,
    ) -> Result<(), FusionError> {
        match input {
            Input::Pose(t, pose) => {
                if pose.validate().is_err() || !self.poses.push(t, pose) {
                    self.stats.out_of_order += 1;
                }
            }
            Input::Events(t, packet) => {
                self.new_windows.clear();
                let t0 = std::time::Instant::now();
                let r = self.events.push_packet(t, packet, &mut self.new_windows);
                self.times.events += t0.elapsed();
                self.take_windows();
                r.map_err(|source| FusionError::Events {
                    t_us: t,
                    seq: packet.seq,
                    source,
                })?;
            }
            Input::Cloud(t, cloud) => {
                if self.last_scan_us.is_some_and(|l| t <= l) {
                    self.stats.out_of_order += 1;
                    return Ok(());
                }
                let mut kept = self.spare.pop().unwrap_or_default();
                let t0 = std::time::Instant::now();
                let mut obstacles = guard::Obstacles::default();
                let stats = self.filter(cloud, &mut kept, &mut obstacles);
                self.times.lidar_filter += t0.elapsed();
                let stats = stats.map_err(|source| FusionError::Cloud { t_us: t, source })?;
                self.last_scan_us = Some(t);
                self.scans.push_back(PendingScan {
                    t_us: t,
                    stats,
                    kept,
                    obstacles,
                });
            }
        }
        self.run_ready(false, out)
    }

    /// Ends the input: processes every pending scan and window.
    pub fn finish(&mut self, out: &mut Vec<CycleOutput>) -> Result<(), FusionError> {
        self.new_windows.clear();
        self.events.flush(&mut self.new_windows);
        self.take_windows();
        self.run_ready(true, out)
    }

    fn take_windows(&mut self) {
        for w in self.new_windows.drain(..) {
            self.stats.windows += 1;
            self.windows.push(w);
        }
    }

    fn filter(
        &mut self,
        cloud: &PointCloud2<'_>,
        kept: &mut Vec<KeptPoint>,
        obstacles: &mut guard::Obstacles,
    ) -> Result<FilterStats, CloudError> {
        let layout = lidar::CloudLayout::of(cloud, self.params.lidar.filter.field.name())?;
        let (stats, threshold) =
            lidar::filter::filter(&layout, &cloud.data, &self.params.lidar.filter, kept);
        let p = &self.params.lidar;
        let filter = (threshold, p.filter.min_range);
        lidar::surface::mark(&layout, &cloud.data, &p.surface, filter, kept);
        let standoff = self.params.reference.standoff;
        self.guard
            .collect(&layout, &cloud.data, &self.params.rig, standoff, obstacles);
        Ok(stats)
    }

    /// Fills the clustering's input with the scan's kept points that may be a person:
    /// those not on a surface ([`lidar::surface`]), and every one within the surface
    /// test's gate of the tracked person (whose arms held out may look like a wall).
    /// Returns the points set aside.
    fn person_candidates(&mut self, kept: &[KeptPoint], pose: &Pose2) -> usize {
        let gate = self.params.lidar.surface.track_gate_m;
        let rig = &self.params.rig;
        // The track in the LiDAR frame, horizontally.
        let track = self.tracker.track().position().map(|p| {
            let r = subtrack_core::frames::world_to_robot(Point2::new(p.x, p.y), pose);
            let l = rig.lidar;
            let (dx, dy) = (r.x - l.translation.x, r.y - l.translation.y);
            let (s, c) = (-l.yaw).sin_cos();
            (c * dx - s * dy, s * dx + c * dy)
        });
        let near_track =
            |k: &KeptPoint| track.is_some_and(|(x, y)| (k.p[0] - x).hypot(k.p[1] - y) <= gate);
        self.candidates.clear();
        self.candidates.extend(
            kept.iter()
                .filter(|k| !k.on_surface || near_track(k))
                .copied(),
        );
        kept.len() - self.candidates.len()
    }

    fn run_ready(&mut self, flush: bool, out: &mut Vec<CycleOutput>) -> Result<(), FusionError> {
        let period = self.params.scan_period_us;
        let tol = self.params.align_tolerance_us;
        while let Some(front) = self.scans.front() {
            let mid = front.t_us + period / 2;
            let events_past = self.windows.horizon_us().is_some_and(|h| h >= mid + tol);
            let scans_past = self
                .last_scan_us
                .is_some_and(|l| l >= front.t_us + 2 * period);
            if !(flush || events_past || scans_past) {
                break;
            }
            let Some(scan) = self.scans.pop_front() else {
                break;
            };
            // Windows that ended long before this scan will never match one: run them alone
            // only if the LiDAR was silent then.
            let window = self.windows.take_nearest(mid, tol);
            let r = self.cycle(mid, Some(&scan), window, out);
            let mut kept = scan.kept;
            kept.clear();
            self.spare.push(kept);
            r?;
        }
        // LiDAR silent: event windows alone.
        let silence = self.params.lidar_silence_us;
        let horizon = self.windows.horizon_us().unwrap_or(0);
        let lidar_silent = match self.last_scan_us {
            None => horizon >= silence || flush,
            Some(l) => horizon > l + silence,
        };
        if lidar_silent && self.scans.is_empty() {
            let before = if flush {
                TimeUs::MAX
            } else {
                horizon.saturating_sub(tol)
            };
            for w in self.windows.take_unused_before(before) {
                if self.last_scan_us.is_some_and(|l| w.t_end_us <= l + period) {
                    continue;
                }
                self.cycle(w.mid_us(), None, Some(w), out)?;
            }
        }
        Ok(())
    }

    fn cycle(
        &mut self,
        t_us: TimeUs,
        scan: Option<&PendingScan>,
        window: Option<EventWindow>,
        out: &mut Vec<CycleOutput>,
    ) -> Result<(), FusionError> {
        if self.last_cycle_us.is_some_and(|l| t_us < l) {
            self.stats.out_of_order += 1;
            return Ok(());
        }
        self.last_cycle_us = Some(t_us);
        self.stats.cycles += 1;
        match (scan.is_some(), window.is_some()) {
            (true, true) => self.stats.cycles_both_inputs += 1,
            (true, false) => self.stats.cycles_scan_only += 1,
            _ => self.stats.cycles_events_only += 1,
        }
        let core = |stage: &'static str| {
            move |source| FusionError::Core {
                stage,
                t_us,
                source,
            }
        };
        let have_pose = !self.poses.is_empty();
        let pose = self.poses.at(t_us).unwrap_or_default();
        let pose_stale = self
            .poses
            .age_us(t_us)
            .is_some_and(|age| age > self.params.pose_timeout_us);

        // Event side: at most CAPACITY clusters (fragments were joined by the detector),
        // the ones of best quality.
        let mut centroids: Vec<ImageCentroid> = window
            .as_ref()
            .map(|w| w.centroids.clone())
            .unwrap_or_default();
        let event_clusters_detected = centroids.len();
        let scan_hz = 1e6 / self.params.scan_period_us as f32;
        events::keep_best(&mut centroids, CAPACITY, scan_hz);

        // LiDAR side: m = n + 1 for K-means, over the points that may be a person.
        let mut surface_points = 0;
        let (lidar_stats, mut lidar_clusters) = match scan {
            Some(s) => {
                let t0 = std::time::Instant::now();
                surface_points = self.person_candidates(&s.kept, &pose);
                let clusters = self.detector.cluster(&self.candidates, centroids.len());
                self.times.lidar_cluster += t0.elapsed();
                (s.stats, clusters.to_vec())
            }
            None => (FilterStats::default(), Vec::new()),
        };
        self.stats.surface_points += surface_points as u64;
        lidar_clusters.truncate(CAPACITY);
        let lidar: Vec<LidarCentroid> = lidar_clusters.iter().map(|c| c.centroid).collect();

        // Pairing, grouping into a person, track and reference: the core's one code path.
        let t_fuse = std::time::Instant::now();
        let d = if pose_stale {
            // Where the robot is now is unknown: the track only predicts.
            self.tracker.update(t_us, &pose, &[], &[])
        } else {
            self.tracker.update(t_us, &pose, &centroids, &lidar)
        }
        .map_err(core("tracker"))?;
        let target = d.chosen.as_ref().map(|c| Target {
            world: c.world,
            lidar: c.lidar,
            clusters: c.clusters.to_vec(),
            fused: c.fused,
        });
        if target.as_ref().is_some_and(|t| t.fused) {
            self.stats.fused += 1;
        }
        let t1 = std::time::Instant::now();
        self.times.fuse += t1.saturating_duration_since(t_fuse);
        // Without a pose, or with a stale one, the robot does not know where it is: it
        // stops, and the controller's rate limits restart from that stop.
        let control = if !have_pose || pose_stale {
            let stop = ControlOutput::stop(if have_pose { "pose_stale" } else { "no_pose" });
            self.controller.set_applied(stop.command);
            Ok(stop)
        } else {
            if let Some(s) = scan {
                self.guard.take_scan(t_us, &pose, &s.obstacles);
            }
            let tracked = d.track.map(|t| t.position);
            let standoff = self.params.reference.standoff;
            self.controller
                .control(t_us, &pose, &d.reference)
                .map(|c| self.guard.apply(t_us, &pose, tracked, standoff, c))
        };
        if let Ok(c) = &control
            && c.guard.is_some_and(|g| g.clamped)
        {
            // The rate limits continue from the clamped speed actually sent.
            self.controller.set_applied(c.command);
        }
        self.times.control += t1.elapsed();
        let control = control.map_err(core("controller"))?;
        let tr = self.tracker.track();
        let track_state = tr.position().map(|position| TrackState {
            id: tr.id(),
            status: tr.status(t_us),
            position,
            covariance: tr.covariance(),
        });
        out.push(CycleOutput {
            t_us,
            pose,
            have_pose,
            pose_stale,
            window: window.map(|mut w| {
                w.centroids = centroids;
                w
            }),
            event_clusters_detected,
            event_bearings: d.event_bearings.to_vec(),
            have_scan: scan.is_some(),
            lidar_stats,
            lidar_clusters,
            surface_points,
            lidar_world: d.lidar_world.to_vec(),
            lidar_bearings: d.lidar_bearings.to_vec(),
            pairing: d.pairing,
            target,
            observation: d.observation,
            track: d.track,
            track_state,
            reference: d.reference,
            control,
        });
        Ok(())
    }
}
