//! The closed loop: the world and sensors rendered in real formats, fed through the
//! real decoders and fusion node; the NMPC's command sent by the real MAVLink link over
//! UDP loopback to a simulated PX4, whose commanded velocity drives the vehicle model.
//!
//! One run, on one simulated clock (µs), in 5 ms ticks:
//! 1. MAVLink: the simulated PX4 publishes HEARTBEAT and ODOMETRY (from the wheel
//!    odometry, with its drift) and the link answers with heartbeats and setpoints; the
//!    bytes cross real UDP sockets on 127.0.0.1, optionally losing datagrams.
//! 2. The vehicle follows the autopilot's commanded velocity (zero outside OFFBOARD).
//! 3. Each tick the camera's events of the last 5 ms (EVT 3.0 words in one
//!    `EventPacket`, as the Prophesee driver publishes a packet every few ms) and, at
//!    the end of each LiDAR revolution, the scan (`PointCloud2`, ouster-ros layout)
//!    are rendered from the recorded truth, CDR-encoded, written to the MCAP log,
//!    decoded again and fed with the link's pose fixes (`nav_msgs/Odometry`) to the
//!    fusion node in log-time order — the same order `subtrack replay` reads them
//!    from the file. The node's newest command goes to the link.
//!
//! Nothing from the truth reaches the pipeline except through those messages.

use crate::camera::{CamEvent, CameraConfig, Frame, LightSource, render_window};
use crate::geom::{V2, wrap};
use crate::lidar::{Actors, OtherRobot, SensorPose, render_scan};
use crate::metrics::{self, CycleSample, MetricParams, Metrics, Timing, TruthSample};
use crate::person::{PersonState, Vest};
use crate::report::{self, Marker};
use crate::rng::Rng;
use crate::scenario::{Fault, Scenario};
use crate::serve::{SensorSink, ServedAutopilot};
use crate::vehicle::{Odometry, Vehicle, VehicleParams};
use crate::world::Mine;
use std::collections::BTreeMap;
use std::io::{self, Cursor, Seek, Write};
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use subtrack_bridge::bridge::Bridge;
use subtrack_bridge::sim::{SimAutopilot, SimConfig, SimFirmware};
use subtrack_bridge::transport::{Endpoint, Transport, TransportError, Udp};
use subtrack_bridge::wire::Codec;
use subtrack_bridge::{
    AutopilotKind, Event as LinkEvent, Link, LinkConfig, LinkState, Profile, VelocityCommand,
};
use subtrack_core::Pose2;
use subtrack_core::frames::SensorRig;
use subtrack_core::nmpc::NmpcParams;
use subtrack_perception::events::evt3::Encoder;
use subtrack_perception::fusion::NmpcController;
use subtrack_perception::fusion::events::{EventParams, PacketDetector};
use subtrack_perception::fusion::{
    Command, CycleOutput, FusionNode, FusionParams, Input, default_rig,
};
use subtrack_perception::lidar::cloud::{OUSTER_POINT_STEP, ouster_fields};
pub use subtrack_perception::replay::writer::PointRecord;
use subtrack_perception::replay::writer::{FrameTree, write_ros_results};
use subtrack_perception::replay::{McapLogWriter, WriteError};
use subtrack_perception::ros::{
    EventPacket, Header, Odometry as OdomMsg, PointCloud2, Pose as RosPose, StdString, schemas,
};
use thiserror::Error;

/// Topic of the LiDAR's point clouds (ouster-ros default).
pub const TOPIC_POINTS: &str = "/ouster/points";
/// Topic of the event camera's packets (the Prophesee ROS driver's default).
pub const TOPIC_EVENTS: &str = "/event_camera/events";
/// Topic of the robot's odometry.
pub const TOPIC_ODOM: &str = "/odom";
/// Topic of each fusion cycle's result as the simulator saw it (a JSON object in a
/// `std_msgs/msg/String`, so the log stays a ROS 2 bag of standard messages).
pub const TOPIC_CYCLE: &str = "/subtrack/sim/cycle";
/// Topic of the simulation's ground truth (JSON in a `std_msgs/msg/String`), for scoring replays.
pub const TOPIC_TRUTH: &str = "/subtrack/sim/truth";
/// Topic of the MAVLink link's events (JSON in a `std_msgs/msg/String`: refusals, acks,
/// failsafes, heartbeat loss).
pub const TOPIC_LINK_EVENTS: &str = "/subtrack/link/events";

/// Why a run failed to complete.
#[derive(Debug, Error)]
pub enum SimError {
    /// A socket or file operation failed.
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: String,
        /// The OS error.
        #[source]
        source: io::Error,
    },
    /// The loopback MAVLink exchange lost sync (a datagram never arrived).
    #[error("MAVLink loopback: {0}")]
    Link(String),
    /// The pipeline refused a message the simulator produced (a bug on one side).
    #[error("pipeline: {0}")]
    Pipeline(String),
    /// The MCAP log could not be written.
    #[error("MCAP log: {0}")]
    Log(#[from] WriteError),
    /// A parameter was rejected.
    #[error("configuration: {0}")]
    Config(String),
    /// An external autopilot never sent a HEARTBEAT.
    #[error(
        "no autopilot answered in {waited_s:.0} s (no HEARTBEAT arrived): is it running, and \
         sending to this address and port?"
    )]
    NoAutopilot {
        /// How long the simulation waited.
        waited_s: f64,
    },
}

/// The flag that stops every simulation of this process at its next tick (the CLI sets
/// it from SIGINT); the run then ends as if its scenario were that long, its log is
/// finished and [`RunOutcome::interrupted_at_s`] says when.
static STOP: std::sync::OnceLock<std::sync::Arc<std::sync::atomic::AtomicBool>> =
    std::sync::OnceLock::new();

/// Makes `flag` the stop flag of every simulation of this process (once; later calls are
/// ignored).
pub fn set_stop_flag(flag: std::sync::Arc<std::sync::atomic::AtomicBool>) {
    let _ = STOP.set(flag);
}

fn stop_requested() -> bool {
    STOP.get()
        .is_some_and(|f| f.load(std::sync::atomic::Ordering::Relaxed))
}

/// How long a run against an external autopilot waits for its first HEARTBEAT (PX4 and
/// ArduPilot send one a second) before it stops with [`SimError::NoAutopilot`].
pub const NO_AUTOPILOT_TIMEOUT_US: u64 = 10_000_000;

fn io_err(what: &str) -> impl FnOnce(io::Error) -> SimError + '_ {
    move |source| SimError::Io {
        what: what.to_string(),
        source,
    }
}

/// Where the run's MCAP log goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LogTarget {
    /// No log.
    None,
    /// A file, keeping these point-cloud fields (`--record-points`).
    File(PathBuf, PointRecord),
    /// In memory, returned in [`RunOutcome::log`] (tests compare bytes).
    Memory,
}

/// How to run a scenario.
#[derive(Debug, Clone, PartialEq)]
pub struct SimOptions {
    /// The seed of every random draw.
    pub seed: u64,
    /// The log.
    pub log: LogTarget,
}

/// A pass/fail check of a run against its scenario's thresholds.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Check {
    /// What is checked.
    pub name: String,
    /// Whether it passed.
    pub ok: bool,
    /// The figure and the bound.
    pub detail: String,
}

/// Everything a run produced.
#[derive(Debug, Clone)]
pub struct RunOutcome {
    /// Deterministic metrics.
    pub metrics: Metrics,
    /// Wall-clock costs.
    pub timing: Timing,
    /// Threshold checks.
    pub checks: Vec<Check>,
    /// The truth at 100 Hz.
    pub truth: Vec<TruthSample>,
    /// Every fusion cycle, scored.
    pub cycles: Vec<CycleSample>,
    /// Fault intervals for the report.
    pub markers: Vec<Marker>,
    /// The log's bytes, for [`LogTarget::Memory`].
    pub log: Option<Vec<u8>>,
    /// Every event of the MAVLink link, with its simulation time in seconds.
    pub link_events: Vec<(f64, String)>,
    /// Simulation time at which the stop flag ended the run early ([`set_stop_flag`]).
    pub interrupted_at_s: Option<f64>,
}

impl RunOutcome {
    /// Whether every check passed.
    pub fn passed(&self) -> bool {
        self.checks.iter().all(|c| c.ok)
    }

    /// Metrics, timing and checks as one JSON document.
    pub fn to_json(&self) -> String {
        let v = serde_json::json!({
            "metrics": self.metrics,
            "timing": self.timing,
            "checks": self.checks,
            "passed": self.passed(),
        });
        serde_json::to_string_pretty(&v).unwrap_or_default()
    }
}

trait WriteSeek: Write + Seek {}
impl<T: Write + Seek> WriteSeek for T {}

/// An in-memory log the run keeps a handle on.
#[derive(Clone, Default)]
struct SharedCursor(std::rc::Rc<std::cell::RefCell<Cursor<Vec<u8>>>>);

impl Write for SharedCursor {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.0.borrow_mut().write(buf)
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

impl Seek for SharedCursor {
    fn seek(&mut self, pos: io::SeekFrom) -> io::Result<u64> {
        self.0.borrow_mut().seek(pos)
    }
}

/// The simulated PX4 and the real link, joined by two UDP sockets on 127.0.0.1.
struct MavLoop {
    link: Link,
    codec: Codec,
    companion: Udp,
    ap: SimAutopilot,
    ap_sock: UdpSocket,
    loss: f64,
    rng: Rng,
    dropped: u64,
    buf: Vec<u8>,
}

const RECV_TIMEOUT: Duration = Duration::from_secs(2);

impl MavLoop {
    fn new(loss: f64, rng: Rng, kind: AutopilotKind) -> Result<Self, SimError> {
        let ap_sock = UdpSocket::bind("127.0.0.1:0").map_err(io_err("bind autopilot socket"))?;
        let ap_addr = ap_sock.local_addr().map_err(io_err("autopilot address"))?;
        let companion = Udp::out(ap_addr).map_err(io_err("open companion socket"))?;
        let comp_addr = companion
            .local_addr()
            .map_err(io_err("companion address"))?;
        ap_sock
            .connect(comp_addr)
            .map_err(io_err("connect autopilot socket"))?;
        ap_sock
            .set_read_timeout(Some(RECV_TIMEOUT))
            .map_err(io_err("socket timeout"))?;
        let cfg = LinkConfig {
            arm: true,
            profile: Profile::new(kind),
            ..LinkConfig::default()
        };
        let link = Link::new(cfg).map_err(|e| SimError::Config(format!("link: {e}")))?;
        let firmware = match kind {
            AutopilotKind::Px4Rover => SimFirmware::Px4Rover,
            AutopilotKind::ArduPilotRover => SimFirmware::ArduPilotRover,
        };
        Ok(Self {
            codec: Codec::new(cfg.system_id, cfg.component_id, cfg.signing),
            link,
            companion,
            ap: SimAutopilot::new(SimConfig::for_firmware(firmware)),
            ap_sock,
            loss,
            rng,
            dropped: 0,
            buf: vec![0u8; 4096],
        })
    }

    /// One exchange at link time `t`: autopilot → companion, then companion → autopilot.
    fn tick(&mut self, t: u64) -> Result<Vec<LinkEvent>, SimError> {
        let mut sent = 0;
        for d in self.ap.poll(t) {
            if self.rng.chance(self.loss) {
                self.dropped += 1;
                continue;
            }
            self.ap_sock.send(&d).map_err(io_err("autopilot send"))?;
            sent += 1;
        }
        for _ in 0..sent {
            let n = self
                .companion
                .recv(&mut self.buf, RECV_TIMEOUT)
                .map_err(io_err("companion receive"))?;
            if n == 0 {
                return Err(SimError::Link(format!(
                    "a datagram from the autopilot did not arrive at t = {t} us"
                )));
            }
            let mut frames = Vec::new();
            self.codec.decode(&self.buf[..n], |f| frames.push(f));
            for f in frames {
                // Frames the link does not use are counted in its own stats.
                let _ = self.link.handle_frame(t, &f);
            }
        }
        let poll = self.link.poll(t);
        let mut sent = 0;
        for m in &poll.messages {
            let frame = self.codec.encode(t, m);
            if self.rng.chance(self.loss) {
                self.dropped += 1;
                continue;
            }
            self.companion
                .send(frame.as_bytes())
                .map_err(io_err("companion send"))?;
            sent += 1;
        }
        for _ in 0..sent {
            let n = self
                .ap_sock
                .recv(&mut self.buf)
                .map_err(io_err("autopilot receive"))?;
            self.ap.handle_bytes(t, &self.buf[..n]);
        }
        Ok(poll.events.into_iter().collect())
    }
}

/// What the pipeline drives: the simulated PX4 with the vehicle model, or an external
/// autopilot (PX4 SITL) whose telemetry gives the vehicle pose.
enum Plant {
    Sim {
        mav: Box<MavLoop>,
        vehicle: Vehicle,
        odom: Odometry,
    },
    External {
        bridge: Box<Bridge>,
        /// Where the autopilot's local origin sits in the mine (position, yaw): set from
        /// its first pose fix, which is placed at the route's start (`start`), so the
        /// autopilot's own start pose and heading count, not an assumed origin.
        origin: Option<(V2, f64)>,
        /// The robot's start in the mine.
        start: (V2, f64),
        pose: (V2, f64),
        v: f64,
        prev: Option<(u64, V2, f64)>,
        /// How far the bridge's real-time clock is ahead of the simulation's (it runs
        /// ahead when rendering is slower than real time), µs.
        ahead_us: u64,
    },
    /// The simulated PX4 and the vehicle model, the MAVLink served in real time to an
    /// external companion (`subtrack run`, see [`crate::serve`]); `idle` is the link the
    /// simulator's own node commands, never connected.
    Served {
        ap: Box<ServedAutopilot>,
        vehicle: Vehicle,
        odom: Odometry,
        idle: Box<Link>,
    },
}

/// The vehicle one tick under `ap`'s commanded velocity (zero outside OFFBOARD); true
/// while under offboard control.
fn drive(ap: &mut SimAutopilot, vehicle: &mut Vehicle, odom: &mut Odometry, t_us: u64) -> bool {
    drive_with(ap.commanded_velocity(t_us), vehicle, odom)
}

/// The vehicle one tick under `cmd` (zero when `None`); true while commanded.
fn drive_with(cmd: Option<VelocityCommand>, vehicle: &mut Vehicle, odom: &mut Odometry) -> bool {
    let dt = TICK_US as f64 * 1e-6;
    let c = cmd.unwrap_or_default();
    vehicle.step(f64::from(c.v), f64::from(c.omega), dt);
    odom.step(vehicle.v, vehicle.omega, dt);
    cmd.is_some()
}

impl Plant {
    /// The robot's latest pose fix: the link's, or the served vehicle's odometry.
    fn pose_fix(&self) -> Option<subtrack_bridge::link::PoseFix> {
        match self {
            Plant::Served { ap, .. } => ap.fix(),
            _ => self.link_ref().pose(),
        }
    }
    /// Whether the autopilot is under offboard control now.
    fn in_offboard(&self) -> bool {
        match self {
            Plant::Served { ap, .. } => ap.in_drive_mode(),
            _ => self.link_ref().state() == LinkState::Offboard,
        }
    }
    fn link(&mut self) -> &mut Link {
        match self {
            Plant::Sim { mav, .. } => &mut mav.link,
            Plant::External { bridge, .. } => bridge.link_mut(),
            Plant::Served { idle, .. } => idle,
        }
    }
    fn link_ref(&self) -> &Link {
        match self {
            Plant::Sim { mav, .. } => &mav.link,
            Plant::External { bridge, .. } => bridge.link(),
            Plant::Served { idle, .. } => idle,
        }
    }
    /// A simulation time on the link's clock: the same in the simulation; shifted by how
    /// far real time has run ahead with an external autopilot.
    fn link_time(&self, sim_us: u64) -> u64 {
        match self {
            Plant::Sim { .. } | Plant::Served { .. } => sim_us,
            Plant::External { ahead_us, .. } => sim_us + ahead_us,
        }
    }
    /// The MAVLink exchange for the tick starting at `t_us`.
    fn exchange(&mut self, t_us: u64, silent: bool) -> Result<Vec<LinkEvent>, SimError> {
        match self {
            Plant::Sim { mav, odom, .. } => {
                mav.ap.set_silent(silent);
                mav.ap.set_pose(Pose2::new(
                    odom.position.x as f32,
                    odom.position.y as f32,
                    odom.yaw as f32,
                ));
                mav.tick(t_us)
            }
            Plant::Served { ap, odom, .. } => {
                let pose = Pose2::new(
                    odom.position.x as f32,
                    odom.position.y as f32,
                    odom.yaw as f32,
                );
                ap.exchange(t_us, silent, pose)?;
                Ok(Vec::new())
            }
            Plant::External {
                bridge, ahead_us, ..
            } => {
                // Real time: step the bridge until its clock reaches the tick's end.
                let mut events = Vec::new();
                *ahead_us = bridge.now_us().saturating_sub(t_us + TICK_US);
                loop {
                    let now = bridge.now_us();
                    if now >= t_us + TICK_US {
                        break;
                    }
                    let wait = Duration::from_micros((t_us + TICK_US - now).min(5_000));
                    events.extend(
                        bridge
                            .step(wait)
                            .map_err(io_err("external autopilot link"))?,
                    );
                }
                if bridge.link().autopilot().is_none() && t_us >= NO_AUTOPILOT_TIMEOUT_US {
                    return Err(SimError::NoAutopilot {
                        waited_s: t_us as f64 * 1e-6,
                    });
                }
                Ok(events)
            }
        }
    }
    /// Advances the vehicle one tick from `t_us`; true while it is under offboard control.
    fn advance(&mut self, t_us: u64) -> bool {
        match self {
            Plant::Sim {
                mav, vehicle, odom, ..
            } => drive(&mut mav.ap, vehicle, odom, t_us),
            Plant::Served {
                ap, vehicle, odom, ..
            } => drive_with(ap.commanded_velocity(t_us), vehicle, odom),
            Plant::External {
                bridge,
                origin,
                start,
                pose,
                v,
                prev,
                ..
            } => {
                if let Some(fix) = bridge.link().pose() {
                    let local = V2::new(f64::from(fix.pose.x), f64::from(fix.pose.y));
                    let origin = *origin.get_or_insert_with(|| {
                        let yaw = wrap(start.1 - f64::from(fix.pose.yaw));
                        (start.0 - local.rotate(yaw), yaw)
                    });
                    let p = origin.0 + local.rotate(origin.1);
                    let yaw = wrap(origin.1 + f64::from(fix.pose.yaw));
                    if let Some((at, p0, _)) = *prev
                        && fix.at_us > at
                    {
                        *v = (p - p0).dot(V2::from_angle(yaw)) / ((fix.at_us - at) as f64 * 1e-6);
                    }
                    *prev = Some((fix.at_us, p, yaw));
                    *pose = (p, yaw);
                }
                bridge.link().state() == LinkState::Offboard
            }
        }
    }
    /// True pose and speed.
    fn truth(&self) -> (V2, f64, f64) {
        match self {
            Plant::Sim { vehicle, .. } | Plant::Served { vehicle, .. } => {
                (vehicle.position, vehicle.yaw, vehicle.v)
            }
            Plant::External { pose, v, .. } => (pose.0, pose.1, *v),
        }
    }
    /// The pose the robot believes (its odometry frame).
    fn odom(&self) -> (V2, f64) {
        match self {
            Plant::Sim { odom, .. } | Plant::Served { odom, .. } => (odom.position, odom.yaw),
            Plant::External {
                origin,
                start,
                pose,
                ..
            } => {
                let (o, oy) = origin.unwrap_or(*start);
                ((pose.0 - o).rotate(-oy), wrap(pose.1 - oy))
            }
        }
    }
    fn jump_odom(&mut self, by: V2, dyaw: f64) {
        if let Plant::Sim { odom, .. } | Plant::Served { odom, .. } = self {
            odom.jump(by, dyaw);
        }
    }
    fn dropped(&self) -> u64 {
        match self {
            Plant::Sim { mav, .. } => mav.dropped,
            Plant::External { .. } | Plant::Served { .. } => 0,
        }
    }
}

/// The truth at one tick, kept for rendering and scoring.
#[derive(Debug, Clone, Copy)]
struct Tick {
    robot: V2,
    yaw: f64,
    odom: V2,
    odom_yaw: f64,
}

/// The sensor head's placement, from the pipeline's own rig (so the simulator and the
/// fusion node agree on it).
#[derive(Debug, Clone, Copy)]
struct Head {
    lidar_xy: V2,
    lidar_z: f64,
    lidar_yaw: f64,
    cam_xy: V2,
    cam_z: f64,
    cam_yaw: f64,
}

impl Head {
    fn from_rig(r: &SensorRig) -> Self {
        let l = r.lidar.translation;
        let c = r.camera.translation;
        let lidar_yaw = f64::from(r.lidar.yaw);
        Self {
            lidar_xy: V2::new(f64::from(l.x), f64::from(l.y)),
            lidar_z: f64::from(l.z),
            lidar_yaw,
            cam_xy: V2::new(f64::from(c.x), f64::from(c.y)).rotate(lidar_yaw),
            cam_z: f64::from(l.z + c.z),
            cam_yaw: lidar_yaw + f64::from(r.camera.yaw),
        }
    }
    fn lidar(&self, p: V2, yaw: f64) -> SensorPose {
        SensorPose {
            origin: p + self.lidar_xy.rotate(yaw),
            z: self.lidar_z,
            yaw: yaw + self.lidar_yaw,
        }
    }
    fn camera(&self, p: V2, yaw: f64) -> SensorPose {
        SensorPose {
            origin: p + (self.lidar_xy + self.cam_xy).rotate(yaw),
            z: self.cam_z,
            yaw: yaw + self.cam_yaw,
        }
    }
}

#[derive(Debug)]
enum Msg {
    Cloud(Vec<u8>),
    Events(Vec<u8>),
    Odom(Vec<u8>),
}

impl Msg {
    fn order(&self) -> u8 {
        match self {
            Msg::Odom(_) => 0,
            Msg::Events(_) => 1,
            Msg::Cloud(_) => 2,
        }
    }
}

/// Time spent per stage, accumulated.
#[derive(Default)]
struct Stages(BTreeMap<&'static str, Duration>);

impl Stages {
    fn time<T>(&mut self, stage: &'static str, f: impl FnOnce() -> T) -> T {
        let t0 = Instant::now();
        let r = f();
        *self.0.entry(stage).or_default() += t0.elapsed();
        r
    }
}

/// Message stamps and log times are the simulation clock plus this (ROS tools read a
/// zero stamp as "no stamp"), µs.
pub const EPOCH_US: u64 = 1_000_000;
/// The safety distance the metrics check, metres (the paper's 1.5 m).
pub const STANDOFF_M: f64 = 1.5;
/// The distance the simulated robot follows at (the reference logic's default
/// `follow_distance`), metres: 1.5 m plus the braking-and-latency margin at walking
/// speed.
pub const FOLLOW_M: f64 = 2.0;
/// The simulation step: vehicle, MAVLink exchange and one event packet, µs.
const TICK_US: u64 = 5_000;
/// How far (in time) the second robot trails ours, µs.
const OTHER_LAG_US: f64 = 2.5e6;

fn active(faults: &[Fault], t: f64, pick: impl Fn(&Fault) -> Option<(f64, f64)>) -> bool {
    faults.iter().filter_map(pick).any(|(a, b)| t >= a && t < b)
}

/// The pipeline's settings for the simulated robot; `subtrack replay` of a run's log
/// with these settings reproduces the run's fusion cycles (which depend on the inputs
/// only; replay's stock controller may command differently).
#[derive(Debug, Clone, PartialEq)]
pub struct PipelineConfig {
    /// The fusion node.
    pub fusion: FusionParams,
    /// The event side (detector).
    pub events: EventParams,
    /// The NMPC.
    pub nmpc: NmpcParams,
}

/// The simulated robot's pipeline settings for a LiDAR mode: the library defaults
/// (goal [`FOLLOW_M`] behind the person, constraint at [`STANDOFF_M`]) with one
/// adjustment, documented in the crate README: the fusion node calls the controller
/// once per LiDAR scan, so the NMPC's step is the scan period, with its per-step rate
/// limits scaled to keep the default accelerations (2 m/s², 3 rad/s²).
pub fn pipeline_config(lidar: &crate::lidar::LidarConfig) -> PipelineConfig {
    let period_us = lidar.period_us();
    let fusion = FusionParams {
        scan_period_us: period_us,
        align_tolerance_us: period_us,
        lidar_silence_us: 3 * period_us,
        ..FusionParams::default()
    };
    let d = NmpcParams::default();
    let dt = period_us as f32 * 1e-6;
    let nmpc = NmpcParams {
        dt,
        dv_max: d.dv_max / d.dt * dt,
        domega_max: d.domega_max / d.dt * dt,
        ..d
    };
    let mut events = EventParams {
        window_us: period_us,
        ..EventParams::default()
    };
    if lidar.rate_hz > 15.0 {
        events.filter.band = subtrack_perception::events::filter::Band::OUSTER_20HZ;
    }
    PipelineConfig {
        fusion,
        events,
        nmpc,
    }
}

/// Runs one scenario to the end against the simulated PX4 rover (the paper's robot).
pub fn run(scn: &Scenario, opts: &SimOptions) -> Result<RunOutcome, SimError> {
    run_with(scn, opts, None, AutopilotKind::Px4Rover)
}

/// Runs one scenario to the end against the simulated autopilot of `kind`, the link
/// configured with the same profile.
pub fn run_with_autopilot(
    scn: &Scenario,
    opts: &SimOptions,
    kind: AutopilotKind,
) -> Result<RunOutcome, SimError> {
    run_with(scn, opts, None, kind)
}

/// Runs a scenario in real time against an external autopilot (PX4 SITL or a robot)
/// at `url` (`udpout:HOST:PORT`, `udpin:ADDR:PORT`), with the link configured as `link`
/// (the `[mavlink]` and `[autopilot]` sections: arming only if set): the vehicle pose comes from the
/// autopilot's telemetry, its local origin placed at the route's start behind the
/// person, facing along the route, and the sensors are rendered from it. Faults that
/// act on the simulated autopilot (packet loss, link loss, odometry jump) do not
/// apply. Writes the usual files into `dir` when given.
pub fn run_external(
    scn: &Scenario,
    seed: u64,
    url: &str,
    link: LinkConfig,
    dir: Option<&Path>,
) -> Result<RunOutcome, SimError> {
    let log = match dir {
        Some(d) => {
            std::fs::create_dir_all(d).map_err(io_err("create output folder"))?;
            LogTarget::File(d.join("run.mcap"), PointRecord::default())
        }
        None => LogTarget::None,
    };
    let out = run_with(
        scn,
        &SimOptions { seed, log },
        Some((url, link)),
        link.profile.kind,
    )?;
    if let Some(d) = dir {
        write_reports(scn, &out, d)?;
    }
    Ok(out)
}

fn run_with(
    scn: &Scenario,
    opts: &SimOptions,
    external: Option<(&str, LinkConfig)>,
    kind: AutopilotKind,
) -> Result<RunOutcome, SimError> {
    run_loop(scn, opts, external, kind, None)
}

/// The sensor topics a served run publishes, with their ROS 2 types.
pub const SENSOR_TOPICS: [(&str, &str); 3] = [
    (TOPIC_POINTS, schemas::POINT_CLOUD2),
    (TOPIC_EVENTS, schemas::EVENT_PACKET),
    (TOPIC_ODOM, schemas::ODOMETRY),
];

/// Runs `scn` in real time with `ap` serving an external companion and the sensors
/// going to `sink` too (see [`crate::serve::run_served`]); writes the usual files into
/// `dir` when given. `ap` is taken for the run and handed back at its end.
pub(crate) fn run_served_with(
    scn: &Scenario,
    seed: u64,
    ap: &mut Option<ServedAutopilot>,
    sink: &mut dyn SensorSink,
    dir: Option<&Path>,
) -> Result<RunOutcome, SimError> {
    let log = match dir {
        Some(d) => {
            std::fs::create_dir_all(d).map_err(io_err("create output folder"))?;
            LogTarget::File(d.join("run.mcap"), PointRecord::default())
        }
        None => LogTarget::None,
    };
    let opts = SimOptions { seed, log };
    let out = run_loop(scn, &opts, None, AutopilotKind::Px4Rover, Some((ap, sink)))?;
    if let Some(d) = dir {
        write_reports(scn, &out, d)?;
    }
    Ok(out)
}

/// One run: the tick loop (see the module's documentation). It is one function because
/// the stages share the tick's state (truth, poses, outbox); each stage is marked.
fn run_loop(
    scn: &Scenario,
    opts: &SimOptions,
    external: Option<(&str, LinkConfig)>,
    kind: AutopilotKind,
    served: Option<(&mut Option<ServedAutopilot>, &mut dyn SensorSink)>,
) -> Result<RunOutcome, SimError> {
    let (served_ap, mut sink, slot) = match served {
        Some((slot, s)) => (slot.take(), Some(s), Some(slot)),
        None => (None, None, None),
    };
    let wall0 = Instant::now();
    let mut stages = Stages::default();
    let root = Rng::new(opts.seed);
    let mine = scn.mine();
    let vest = Vest::default();
    let route = &scn.route;
    let lidar = scn.lidar;
    let period_us = lidar.period_us();
    let rig = default_rig();
    let head = Head::from_rig(&rig);
    let k = &rig.intrinsics;
    let cam = CameraConfig {
        width: k.width,
        height: k.height,
        fx: f64::from(k.fx),
        fy: f64::from(k.fy),
        cx: f64::from(k.cx),
        cy: f64::from(k.cy),
        ..CameraConfig::default()
    };
    let PipelineConfig {
        fusion,
        events: event_params,
        mut nmpc,
    } = pipeline_config(&lidar);
    if !kind.allows_reverse() {
        // The PX4 rover cannot reverse: the controller plans forward speeds only.
        nmpc.v_min = nmpc.v_min.max(0.0);
    }
    let standoff = STANDOFF_M;
    let reverse_speed = f64::from(-nmpc.v_min).max(0.0);
    let events = PacketDetector::new(event_params);
    let controller =
        NmpcController::new(nmpc).map_err(|e| SimError::Config(format!("NMPC: {e}")))?;
    let mut node = FusionNode::new(fusion.clone(), events, controller)
        .map_err(|e| SimError::Config(e.to_string()))?;

    // The vehicle starts behind the person, facing along the route.
    let p0 = route.state_at(0.0);
    let dir0 = (route.points[1] - route.points[0]).unit();
    let start = p0.position - dir0 * 2.5;
    let yaw0 = dir0.angle();
    let vparams = VehicleParams {
        accel_max: f64::from(nmpc.dv_max / nmpc.dt).max(0.5),
        alpha_max: f64::from(nmpc.domega_max / nmpc.dt).max(0.5),
        ..VehicleParams::default()
    };
    let loss = scn
        .faults
        .iter()
        .find_map(|f| match f {
            Fault::PacketLoss(x) => Some(*x),
            _ => None,
        })
        .unwrap_or(0.0);
    let mut plant = match (external, served_ap) {
        (_, Some(ap)) => Plant::Served {
            ap: Box::new(ap),
            vehicle: Vehicle::new(start, yaw0, vparams),
            odom: Odometry::new(start, yaw0, root.fork(1)),
            idle: Box::new(
                Link::new(LinkConfig::default())
                    .map_err(|e| SimError::Config(format!("link: {e}")))?,
            ),
        },
        (None, None) => Plant::Sim {
            mav: Box::new(MavLoop::new(loss, root.fork(2), kind)?),
            vehicle: Vehicle::new(start, yaw0, vparams),
            odom: Odometry::new(start, yaw0, root.fork(1)),
        },
        (Some((url, cfg)), None) => {
            let endpoint: Endpoint = url
                .parse()
                .map_err(|e: TransportError| SimError::Config(e.to_string()))?;
            Plant::External {
                bridge: Box::new(
                    Bridge::open(&endpoint, cfg)
                        .map_err(|e| SimError::Config(format!("autopilot {url}: {e}")))?,
                ),
                origin: None,
                start: (start, yaw0),
                pose: (start, yaw0),
                v: 0.0,
                prev: None,
                ahead_us: 0,
            }
        }
    };
    let mut lidar_rng = root.fork(3);
    let mut cam_rng = root.fork(4);
    let hot = cam.hot_pixel_sites(&mut root.fork(5));
    let second = scn.faults.iter().find_map(|f| match f {
        Fault::SecondLidar(hz) => Some(*hz),
        _ => None,
    });
    let second_phase = root.fork(6).below(100_000);

    let memory = SharedCursor::default();
    let mut writer: Option<McapLogWriter<Box<dyn WriteSeek>>> = match &opts.log {
        LogTarget::None => None,
        LogTarget::File(p, points) => {
            if let Some(dir) = p.parent() {
                std::fs::create_dir_all(dir).map_err(io_err("create output folder"))?;
            }
            let f = std::fs::File::create(p).map_err(io_err("create the MCAP log"))?;
            let w: Box<dyn WriteSeek> = Box::new(io::BufWriter::new(f));
            // The demo's bag: event images too, at the level that keeps it under
            // 100 MB a minute (docs/benchmarks.md).
            let level = subtrack_perception::replay::writer::SIM_ZSTD_LEVEL;
            Some(
                McapLogWriter::with_level(w, "ros2", level)?
                    .with_points(*points)
                    .with_event_images(),
            )
        }
        LogTarget::Memory => {
            let w: Box<dyn WriteSeek> = Box::new(memory.clone());
            Some(McapLogWriter::new(w, "ros2")?)
        }
    };
    // The one frame tree of every output: its static part once, at the start.
    let tree = FrameTree::new("odom", "base_link", rig);
    if let Some(w) = writer.as_mut() {
        let tf = FrameTree::ros(&tree.statics(), EPOCH_US * 1000);
        w.write_cdr(
            "/tf_static",
            schemas::TF_MESSAGE,
            EPOCH_US * 1000,
            &tf.encode(),
        )?;
    }

    let duration_us = (scn.duration_s() * 1e6).round() as u64;
    let n_ticks = duration_us.div_ceil(TICK_US);
    let mut ticks: Vec<Tick> = Vec::with_capacity(n_ticks as usize + 1);
    let mut truth: Vec<TruthSample> = Vec::with_capacity(n_ticks as usize + 1);
    let mut scored: Vec<CycleSample> = Vec::new();
    let mut outbox: Vec<(u64, Msg)> = Vec::new();
    let mut encoder = Encoder::new();
    let mut seq = 0u64;
    let mut last_fix: Option<(u64, Pose2)> = None;
    // The twist the odometry measured last: what the wheels do while the autopilot,
    // not our setpoints, drives them.
    let mut measured = Command::default();
    let mut cycles: Vec<CycleOutput> = Vec::new();
    let mut offboard_ticks = 0u64;
    let mut min_wall = f64::INFINITY;
    let mut link_log: Vec<(f64, String)> = Vec::new();
    let mut jumped = vec![false; scn.faults.len()];
    let mut events_buf: Vec<CamEvent> = Vec::new();
    if !period_us.is_multiple_of(TICK_US) {
        return Err(SimError::Config(format!(
            "the LiDAR period ({period_us} us) must be a multiple of the {TICK_US} us step"
        )));
    }
    let spot_seed = root.fork(7).next_u64();

    let push_tick =
        |ticks: &mut Vec<Tick>, truth: &mut Vec<TruthSample>, t_us: u64, plant: &Plant| {
            let (robot, yaw, speed) = plant.truth();
            let (odom_p, odom_yaw) = plant.odom();
            let t = t_us as f64 * 1e-6;
            let p = route.state_at(t);
            ticks.push(Tick {
                robot,
                yaw,
                odom: odom_p,
                odom_yaw,
            });
            truth.push(TruthSample {
                t,
                robot,
                robot_yaw: yaw,
                person: p.position,
                person_vel: p.velocity,
                robot_v: speed,
                section: mine.section_at(p.position),
            });
        };
    push_tick(&mut ticks, &mut truth, 0, &plant);

    let mut interrupted_at_s = None;
    for tick in 0..n_ticks {
        let t_us = tick * TICK_US;
        let t = t_us as f64 * 1e-6;
        if stop_requested() {
            interrupted_at_s = Some(t);
            break;
        }
        // Faults on the autopilot and odometry.
        let silent = active(&scn.faults, t, |f| match f {
            Fault::LinkLoss(a, b) => Some((*a, *b)),
            _ => None,
        });
        for (i, f) in scn.faults.iter().enumerate() {
            if let Fault::OdometryJump(at, by, dyaw) = f
                && !jumped[i]
                && t >= *at
            {
                plant.jump_odom(*by, *dyaw);
                jumped[i] = true;
            }
        }
        // 1. MAVLink.
        let link_events = stages.time("mavlink", || plant.exchange(t_us, silent))?;
        for e in link_events {
            match e {
                LinkEvent::Connected { .. } if plant.link().state() == LinkState::Connected => {
                    let _ = plant.link().start_streaming(t_us);
                    let _ = plant.link().request_offboard();
                }
                LinkEvent::CommandRefused { .. }
                | LinkEvent::CommandTimedOut { .. }
                | LinkEvent::OffboardNotConfirmed
                | LinkEvent::OffboardLeft { .. } => {
                    let _ = plant.link().request_offboard();
                }
                _ => {}
            }
            if let Some(w) = writer.as_mut() {
                let msg = serde_json::json!({ "t_us": t_us, "event": e.to_string() });
                stages.time("log", || {
                    w.write_cdr(
                        TOPIC_LINK_EVENTS,
                        schemas::STRING,
                        (t_us + EPOCH_US) * 1000,
                        &StdString {
                            data: msg.to_string(),
                        }
                        .encode(),
                    )
                })?;
            }
            link_log.push((t, e.to_string()));
        }
        // Retry an entry that was refused while the stream was too young.
        if plant.link().state() == LinkState::Streaming && !plant.link().entry_in_progress() {
            let _ = plant.link().request_offboard();
        }
        if let Some(fix) = plant.pose_fix()
            && last_fix.is_none_or(|(at, _)| fix.at_us > at)
        {
            let (v, w) = match last_fix {
                Some((at, prev)) if fix.at_us > at => {
                    let dt = (fix.at_us - at) as f64 * 1e-6;
                    let dx = f64::from(fix.pose.x - prev.x);
                    let dy = f64::from(fix.pose.y - prev.y);
                    let fwd =
                        dx * f64::from(fix.pose.yaw).cos() + dy * f64::from(fix.pose.yaw).sin();
                    (fwd / dt, wrap(f64::from(fix.pose.yaw - prev.yaw)) / dt)
                }
                _ => (0.0, 0.0),
            };
            let msg = OdomMsg::planar(
                Header::new((fix.at_us + EPOCH_US) * 1000, "odom"),
                "base_link",
                RosPose::planar(
                    f64::from(fix.pose.x),
                    f64::from(fix.pose.y),
                    f64::from(fix.pose.yaw),
                ),
                v,
                w,
            );
            outbox.push(((fix.at_us + EPOCH_US) * 1000, Msg::Odom(msg.encode())));
            last_fix = Some((fix.at_us, fix.pose));
            measured = Command {
                v: v as f32,
                omega: w as f32,
            };
        }
        // 2. The vehicle.
        if stages.time("vehicle", || plant.advance(t_us)) {
            offboard_ticks += 1;
        } else {
            // The autopilot holds the robot (no offboard, link lost): our setpoints are
            // not applied, and the controller's rate limits must start from what the
            // wheels do (the measured twist: zero once the hold has stopped them).
            node.set_applied_command(measured);
        }
        let (robot_now, robot_yaw, _) = plant.truth();
        min_wall = min_wall.min(mine.wall_clearance(robot_now));
        let t_next = t_us + TICK_US;
        push_tick(&mut ticks, &mut truth, t_next, &plant);

        // 3. Sensors: the camera's events for this tick, and at the end of each
        //    revolution the LiDAR scan.
        let pose_at = |tu: f64| -> (V2, f64) {
            let idx = tu / TICK_US as f64;
            let i = (idx.floor().max(0.0) as usize).min(ticks.len() - 1);
            let j = (i + 1).min(ticks.len() - 1);
            let f = idx - i as f64;
            let (a, b) = (&ticks[i], &ticks[j]);
            (
                a.robot + (b.robot - a.robot) * f,
                a.yaw + wrap(b.yaw - a.yaw) * f,
            )
        };
        let other_at = |tu: f64| -> Option<OtherRobot> {
            second?;
            let (p, yaw) = pose_at((tu - OTHER_LAG_US).max(0.0));
            // Before it has a history, the other robot waits behind ours.
            let back = if tu < OTHER_LAG_US {
                2.5 - tu * 1e-6
            } else {
                0.0
            };
            Some(OtherRobot {
                position: p - V2::from_angle(yaw) * back + V2::from_angle(yaw).perp() * 0.6,
                radius: 0.35,
                height: 0.7,
            })
        };
        let actors_at = |tu: f64| Actors {
            person: route.state_at(tu * 1e-6),
            other: other_at(tu),
        };
        let (c0, c1) = (t_us, t_next);
        let mid = (c0 + c1) as f64 / 2.0;
        let (p_start, y_start) = pose_at(c0 as f64);
        let (p_end, y_end) = pose_at(c1 as f64);
        let (p_mid, y_mid) = pose_at(mid);
        let actors = actors_at(mid);
        let person: PersonState = actors.person;
        let glare_fault = active(&scn.faults, mid * 1e-6, |f| match f {
            Fault::Glare(a, b) => Some((*a, *b)),
            _ => None,
        });
        let glare = if person.looking_back {
            Some(person.heading)
        } else if glare_fault {
            Some((head.camera(p_mid, y_mid).origin - person.position).angle())
        } else {
            None
        };
        let mut sources = vec![LightSource {
            pose: head.lidar(p_mid, y_mid),
            lidar,
            phase_us: 0,
            own: true,
        }];
        if let (Some(hz), Some(o)) = (second, actors.other) {
            let (_, oy) = pose_at((mid - OTHER_LAG_US).max(0.0));
            let mut l2 = lidar;
            l2.rate_hz = hz;
            l2.azimuth_window_deg = None;
            sources.push(LightSource {
                pose: SensorPose {
                    origin: o.position,
                    z: o.height + 0.1,
                    yaw: oy,
                },
                lidar: l2,
                phase_us: second_phase,
                own: false,
            });
        }
        let frame = Frame {
            mine: &mine,
            vest: &vest,
            actors,
            cam_start: head.camera(p_start, y_start),
            cam_end: head.camera(p_end, y_end),
            sources: &sources,
            spot_seed,
            glare,
        };
        events_buf.clear();
        stages.time("render camera", || {
            render_window(&cam, &frame, c0, c1, &hot, &mut cam_rng, &mut events_buf)
        });
        let camera_down = active(&scn.faults, mid * 1e-6, |f| match f {
            Fault::CameraDropout(a, b) => Some((*a, *b)),
            _ => None,
        });
        if !camera_down {
            let pkt = stages.time("encode", || -> Result<Vec<u8>, SimError> {
                let mut words = Vec::new();
                for e in &events_buf {
                    encoder
                        .push(
                            subtrack_perception::events::Event {
                                t: e.t_us,
                                x: e.x,
                                y: e.y,
                                p: u8::from(e.on),
                            },
                            &mut words,
                        )
                        .map_err(|e| SimError::Pipeline(format!("EVT3 encoder: {e}")))?;
                }
                encoder.flush(&mut words);
                // The driver stamps a packet with the time of its first event.
                let stamp = events_buf.first().map_or(c0, |e| e.t_us);
                let pkt = EventPacket {
                    header: Header::new((stamp + EPOCH_US) * 1000, "camera"),
                    height: u32::from(cam.height),
                    width: u32::from(cam.width),
                    seq,
                    time_base: 0,
                    encoding: "evt3".into(),
                    is_bigendian: false,
                    events: words.into(),
                };
                Ok(pkt.encode())
            })?;
            seq += 1;
            outbox.push(((c1 + EPOCH_US) * 1000, Msg::Events(pkt)));
        }
        let end_of_scan = t_next.is_multiple_of(period_us);
        let t0 = t_next.saturating_sub(period_us);
        let lidar_down = active(&scn.faults, t0 as f64 * 1e-6, |f| match f {
            Fault::LidarDropout(a, b) => Some((*a, *b)),
            _ => None,
        });
        if end_of_scan && !lidar_down {
            let scan = stages.time("render lidar", || {
                render_scan(
                    &lidar,
                    &mine,
                    &vest,
                    t0,
                    &|f| {
                        let (p, y) = pose_at(t0 as f64 + f * period_us as f64);
                        head.lidar(p, y)
                    },
                    &|f| actors_at(t0 as f64 + f * period_us as f64),
                    &mut lidar_rng,
                )
            });
            let cdr = stages.time("encode", || {
                let data = scan.to_bytes();
                PointCloud2 {
                    header: Header::new((t0 + EPOCH_US) * 1000, "os_sensor"),
                    height: u32::from(scan.channels),
                    width: u32::from(scan.columns),
                    fields: ouster_fields(),
                    is_bigendian: false,
                    point_step: OUSTER_POINT_STEP,
                    row_step: OUSTER_POINT_STEP * u32::from(scan.columns),
                    data: data.into(),
                    is_dense: false,
                }
                .encode()
            });
            outbox.push(((t_next + EPOCH_US) * 1000, Msg::Cloud(cdr)));
        }
        // Feed the node and the log in log-time order.
        outbox.sort_by_key(|(t, m)| (*t, m.order()));
        cycles.clear();
        for (log_ns, msg) in outbox.drain(..) {
            if let Some(sink) = sink.as_mut() {
                let (topic, ty, b) = match &msg {
                    Msg::Cloud(b) => (TOPIC_POINTS, schemas::POINT_CLOUD2, b),
                    Msg::Events(b) => (TOPIC_EVENTS, schemas::EVENT_PACKET, b),
                    Msg::Odom(b) => (TOPIC_ODOM, schemas::ODOMETRY, b),
                };
                stages
                    .time("serve", || sink.publish(topic, ty, log_ns, b))
                    .map_err(|e| SimError::Link(format!("publishing {topic}: {e}")))?;
            }
            if let Some(w) = writer.as_mut() {
                stages.time("log", || -> Result<(), WriteError> {
                    match &msg {
                        Msg::Cloud(b) => {
                            w.write_cdr(TOPIC_POINTS, schemas::POINT_CLOUD2, log_ns, b)
                        }
                        Msg::Events(b) => {
                            w.write_cdr(TOPIC_EVENTS, schemas::EVENT_PACKET, log_ns, b)
                        }
                        Msg::Odom(b) => {
                            w.write_cdr(TOPIC_ODOM, schemas::ODOMETRY, log_ns, b)?;
                            // The same pose as the tree's moving part, `odom → base_link`.
                            let o = OdomMsg::decode(b)
                                .map_err(|e| WriteError::Encode(e.to_string()))?;
                            let (p, yaw) = (o.pose.position, o.pose.yaw());
                            let tf = FrameTree::ros(
                                &[tree.odometry(p[0], p[1], yaw)],
                                o.header.stamp.as_nanos(),
                            );
                            w.write_cdr("/tf", schemas::TF_MESSAGE, log_ns, &tf.encode())
                        }
                    }
                })?;
            }
            stages.time("pipeline", || -> Result<(), SimError> {
                let bad = |e: &dyn std::fmt::Display| SimError::Pipeline(e.to_string());
                match &msg {
                    Msg::Cloud(b) => {
                        let c = PointCloud2::decode(b).map_err(|e| bad(&e))?;
                        let stamp = c.header.stamp.as_micros();
                        node.push(Input::Cloud(stamp, &c), &mut cycles)
                            .map_err(|e| bad(&e))?;
                    }
                    Msg::Events(b) => {
                        let p = EventPacket::decode(b).map_err(|e| bad(&e))?;
                        // As a replay does: the packet's header stamp.
                        let stamp = p.header.stamp.as_micros();
                        node.push(Input::Events(stamp, &p), &mut cycles)
                            .map_err(|e| bad(&e))?;
                    }
                    Msg::Odom(b) => {
                        let o = OdomMsg::decode(b).map_err(|e| bad(&e))?;
                        let pose = Pose2::new(
                            o.pose.position[0] as f32,
                            o.pose.position[1] as f32,
                            o.pose.yaw() as f32,
                        );
                        node.push(Input::Pose(o.header.stamp.as_micros(), pose), &mut cycles)
                            .map_err(|e| bad(&e))?;
                    }
                }
                Ok(())
            })?;
        }
        // Score the cycles, log them and send the newest command.
        for c in &cycles {
            let s = score(c, &ticks, route, &mine, &vest, &cam, &head);
            if let Some(w) = writer.as_mut() {
                let msg = serde_json::json!({
                    "t_us": c.t_us.saturating_sub(EPOCH_US),
                    "case": format!("{:?}", c.reference.case),
                    "target": c.target.as_ref().map(|t| [t.world.x, t.world.y, t.world.z]),
                    "fused": c.target.as_ref().is_some_and(|t| t.fused),
                    "v": c.control.command.v,
                    "omega": c.control.command.omega,
                    "status": c.control.status,
                });
                stages.time("log", || {
                    w.write_cdr(
                        TOPIC_CYCLE,
                        schemas::STRING,
                        (t_next + EPOCH_US) * 1000,
                        &StdString {
                            data: msg.to_string(),
                        }
                        .encode(),
                    )?;
                    // The results as standard ROS 2 messages (target, path, cmd_vel, markers).
                    write_ros_results(w, "odom", &rig, c, (t_next + EPOCH_US) * 1000)
                })?;
            }
            scored.push(s);
        }
        if let Some(c) = cycles.last() {
            let cmd = c.control.command;
            // The perception time on the link's clock: one clock for both.
            let at = plant.link_time(c.t_us.saturating_sub(EPOCH_US));
            plant.link().set_velocity(
                VelocityCommand {
                    v: cmd.v,
                    omega: cmd.omega,
                },
                at,
            );
        }
        if let Some(w) = writer.as_mut()
            && end_of_scan
        {
            let (bc, bz) = vest.band_centroid(&person);
            let msg = serde_json::json!({
                "t_us": t_next,
                "robot": [robot_now.x, robot_now.y, robot_yaw],
                "person": [person.position.x, person.position.y, person.heading],
                "bands_centroid": [bc.x, bc.y, bz],
            });
            stages.time("log", || {
                w.write_cdr(
                    TOPIC_TRUTH,
                    schemas::STRING,
                    (t_next + EPOCH_US) * 1000,
                    &StdString {
                        data: msg.to_string(),
                    }
                    .encode(),
                )
            })?;
        }
    }
    // End of input: the node processes what it still holds, as a replay does.
    cycles.clear();
    stages
        .time("pipeline", || node.finish(&mut cycles))
        .map_err(|e| SimError::Pipeline(e.to_string()))?;
    for c in &cycles {
        scored.push(score(c, &ticks, route, &mine, &vest, &cam, &head));
    }
    let log = match writer {
        Some(w) => {
            let mut inner = stages.time("log", || w.finish())?;
            inner.flush().map_err(io_err("write the MCAP log"))?;
            drop(inner);
            match &opts.log {
                LogTarget::Memory => Some(memory.0.borrow().get_ref().clone()),
                _ => None,
            }
        }
        None => None,
    };

    if let Plant::Served { ap, .. } = &plant {
        let (n, worst) = ap.late();
        let t = truth.last().map_or(0.0, |s| s.t);
        link_log.push((
            t,
            format!(
                "served in real time: {n} ticks started > 5 ms late, worst {:.1} ms",
                worst.as_secs_f64() * 1e3
            ),
        ));
    }
    let mp = MetricParams {
        standoff,
        follow: FOLLOW_M,
        reverse_speed,
        warmup_s: route.lead_in_s + 5.0,
    };
    let mut m = metrics::compute(&scn.name, opts.seed, &truth, &scored, &mp);
    m.mavlink_dropped = plant.dropped();
    m.offboard_s = offboard_ticks as f64 * TICK_US as f64 * 1e-6;
    m.min_wall_clearance_m = min_wall;
    let wall = wall0.elapsed().as_secs_f64();
    let timing = Timing {
        stages_s: stages
            .0
            .iter()
            .map(|(k, v)| (k.to_string(), v.as_secs_f64()))
            .collect(),
        wall_s: wall,
        real_time_factor: if wall > 0.0 { m.sim_s / wall } else { 0.0 },
    };
    let checks = checks(scn, &m, &truth, plant.in_offboard());
    if let (Plant::Served { ap, .. }, Some(slot)) = (plant, slot) {
        *slot = Some(*ap);
    }
    let markers = scn
        .faults
        .iter()
        .filter_map(|f| {
            f.window().map(|(a, b)| Marker {
                from_s: a,
                to_s: b,
                label: f.label(),
            })
        })
        .collect();
    Ok(RunOutcome {
        metrics: m,
        timing,
        checks,
        truth,
        cycles: scored,
        markers,
        log,
        link_events: link_log,
        interrupted_at_s,
    })
}

/// Scores one fusion cycle against the truth at its time.
fn score(
    c: &CycleOutput,
    ticks: &[Tick],
    route: &crate::person::Route,
    mine: &Mine,
    vest: &Vest,
    cam: &CameraConfig,
    head: &Head,
) -> CycleSample {
    let t_us = c.t_us.saturating_sub(EPOCH_US);
    let t = t_us as f64 * 1e-6;
    let i = ((t_us / TICK_US) as usize).min(ticks.len().saturating_sub(1));
    let tk = ticks.get(i).copied().unwrap_or(Tick {
        robot: V2::default(),
        yaw: 0.0,
        odom: V2::default(),
        odom_yaw: 0.0,
    });
    let p = route.state_at(t);
    let (truth, _) = vest.band_centroid(&p);
    let camp = head.camera(tk.robot, tk.yaw);
    let rel = (truth - camp.origin).rotate(-camp.yaw);
    let half_fov = (cam.cx / cam.fx).atan() - 0.05;
    let dist = rel.norm();
    let los = mine
        .cast(camp.origin, (truth - camp.origin).unit(), dist + 1.0)
        .wall
        .is_none_or(|w| w > dist);
    let visible = rel.x > 0.5 && rel.y.atan2(rel.x).abs() < half_fov && dist < 15.0 && los;
    // Map the odometry-frame estimate to the world with the true pose.
    let estimate = c.target.as_ref().map(|tg| {
        let e = V2::new(f64::from(tg.world.x), f64::from(tg.world.y));
        let local = (e - tk.odom).rotate(-tk.odom_yaw);
        tk.robot + local.rotate(tk.yaw)
    });
    let cmd = c.control.command;
    CycleSample {
        t,
        have_scan: c.have_scan,
        visible,
        section: mine.section_at(p.position),
        truth,
        estimate,
        fused: c.target.as_ref().is_some_and(|t| t.fused),
        command_finite: cmd.v.is_finite() && cmd.omega.is_finite(),
        pose_stale: c.pose_stale,
    }
}

fn check(name: &str, ok: bool, detail: String) -> Check {
    Check {
        name: name.to_string(),
        ok,
        detail,
    }
}

/// The scenario's threshold checks, and the fault-specific ones.
fn checks(scn: &Scenario, m: &Metrics, truth: &[TruthSample], offboard_end: bool) -> Vec<Check> {
    let th = &scn.thresholds;
    let mut v = vec![
        check(
            "standoff kept",
            m.standoff_violation_s <= th.max_violation_s,
            format!(
                "{:.2} s below {:.1} m while admissible (max {:.2} s); min distance {:.2} m",
                m.standoff_violation_s, th.min_distance_m, th.max_violation_s, m.min_distance_m
            ),
        ),
        // Only where the person came at the robot faster than it can reverse may the
        // distance drop below the standoff; every other sample counts.
        check(
            "min distance",
            m.min_distance_admissible_m >= th.min_distance_m,
            format!(
                "{:.2} m while the robot could keep it (min {:.2} m); {:.2} m overall",
                m.min_distance_admissible_m, th.min_distance_m, m.min_distance_m
            ),
        ),
        check(
            "no NaN commands",
            m.nan_commands == 0,
            format!("{}", m.nan_commands),
        ),
        check(
            "recall",
            m.recall_all.recall >= th.min_recall,
            format!("{:.3} (min {:.2})", m.recall_all.recall, th.min_recall),
        ),
        check(
            "target RMSE",
            m.target_rmse_m <= th.max_rmse_m,
            format!("{:.3} m (max {:.2} m)", m.target_rmse_m, th.max_rmse_m),
        ),
        check(
            "false targets",
            m.false_targets <= th.max_false_targets,
            format!("{} (max {})", m.false_targets, th.max_false_targets),
        ),
        check(
            "following distance",
            m.following_mean_m <= th.max_following_mean_m,
            format!(
                "mean {:.2} m (max {:.2} m)",
                m.following_mean_m, th.max_following_mean_m
            ),
        ),
        check(
            "robot kept up",
            m.robot_distance_m >= th.min_progress * (m.person_distance_m - 2.0).max(0.0),
            format!(
                "drove {:.1} m for the person's {:.1} m (min {:.0} %)",
                m.robot_distance_m,
                m.person_distance_m,
                th.min_progress * 100.0
            ),
        ),
    ];
    for f in &scn.faults {
        if let Fault::LinkLoss(a, b) = f {
            // Heartbeat timeout (1.5 s) + PX4's offboard loss (1 s): stopped before the
            // link comes back.
            let at = truth.iter().find(|s| s.t >= *b - 0.05);
            let speed = at.map_or(f64::INFINITY, |s| s.robot_v.abs());
            v.push(check(
                "stopped while the autopilot was silent",
                speed < 0.05,
                format!("speed {speed:.3} m/s at {b:.1} s (silent from {a:.1} s)"),
            ));
            v.push(check(
                "offboard re-entered",
                offboard_end,
                format!("link in offboard at the end: {offboard_end}"),
            ));
        }
    }
    v
}

/// Runs a scenario and writes `run.mcap`, `report.svg` and `metrics.json` into `dir`.
pub fn run_to_dir(scn: &Scenario, seed: u64, dir: &Path) -> Result<RunOutcome, SimError> {
    run_to_dir_with(scn, seed, dir, PointRecord::default())
}

/// [`run_to_dir`] keeping `points` of the point clouds in `run.mcap`.
pub fn run_to_dir_with(
    scn: &Scenario,
    seed: u64,
    dir: &Path,
    points: PointRecord,
) -> Result<RunOutcome, SimError> {
    std::fs::create_dir_all(dir).map_err(io_err("create output folder"))?;
    // Written beside run.mcap and renamed over it when complete: a run that fails or is
    // killed leaves the previous run.mcap as it was.
    let out_err = |e: subtrack_perception::outfile::OutFileError| SimError::Io {
        what: "write run.mcap".into(),
        source: io::Error::other(e),
    };
    let log = subtrack_perception::outfile::OutputFile::create(&dir.join("run.mcap"), &[])
        .map_err(out_err)?;
    let out = run(
        scn,
        &SimOptions {
            seed,
            log: LogTarget::File(log.temp_path().to_owned(), points),
        },
    )?;
    log.commit().map_err(out_err)?;
    write_reports(scn, &out, dir)?;
    Ok(out)
}

fn write_reports(scn: &Scenario, out: &RunOutcome, dir: &Path) -> Result<(), SimError> {
    let svg = report::svg(
        &scn.mine(),
        &out.truth,
        &out.cycles,
        &out.metrics,
        &out.markers,
        scn.full_map,
        FOLLOW_M,
    );
    std::fs::write(dir.join("report.svg"), svg).map_err(io_err("write report.svg"))?;
    std::fs::write(dir.join("metrics.json"), out.to_json())
        .map_err(io_err("write metrics.json"))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_metrics_check_the_distances_the_pipeline_uses() {
        let lidar = crate::lidar::LidarConfig::os0(32, 512, 10.0);
        let r = pipeline_config(&lidar).fusion.reference;
        assert_eq!(f64::from(r.standoff), STANDOFF_M);
        assert_eq!(f64::from(r.follow_distance), FOLLOW_M);
    }
}
