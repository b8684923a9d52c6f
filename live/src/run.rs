//! `subtrack run`: the follower on the robot. Live inputs → the fusion node replay and
//! simulation use → the autopilot link, with a flight recorder.
//!
//! Determinism: the node sees only the received messages and their times. Each message
//! gets a log time (its host receive time, made strictly increasing) and is fed to the
//! node exactly as `subtrack replay` feeds a recorded message with that log time (header
//! stamp, else the log time), in the same order; the recording holds those messages
//! with those log times. So replay of the recording runs the same cycles and computes the
//! same commands, bit for bit. Wall-clock time is used only outside the node: for the
//! link's timers, the input watchdog, the status line and the latency figures.
//!
//! Safe start: nothing is streamed to the autopilot until every input has delivered,
//! the robot's pose is known (odometry) and the autopilot's heartbeat names the
//! configured firmware. Safe stop (interrupt, duration): zero setpoints for
//! [`STOP_ZERO`], then Hold, then a disarm only if this run armed the vehicle.
//!
//! With the `ros2-cmd-vel` profile ([`crate::cmd_vel`]) there is no MAVLink link: the
//! start waits for a subscriber of the Twist topic instead of a heartbeat, the commands
//! leave as Twists with the zero-twist watchdog, and the stop is zero twists for
//! [`STOP_ZERO`].

use crate::cmd_vel::{CmdVelOptions, CmdVelOut};
use crate::input::Event as InputEvent;
use crate::listen::{Running, describe, start};
use crate::live_view::LiveView;
use crate::recorder::{self, RecordOptions, Recorder};
use crate::watchdog::{Beat, Transition, Watchdog};
use crate::{InputPlan, LiveError, SourcePlan, plan};
use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use subtrack_bridge::VelocityCommand;
use subtrack_bridge::bridge::Bridge;
use subtrack_bridge::link::{Event as LinkEvent, LinkConfig, LinkState};
use subtrack_bridge::transport::Endpoint;
use subtrack_config::{OdometryInput, RobotConfig};
use subtrack_core::{Pose2, TimeUs};
use subtrack_perception::fusion::{CycleOutput, FusionNode, Input, NmpcController, PacketDetector};
use subtrack_perception::replay::ReplayConfig;
use subtrack_perception::ros::{EventPacket, Header, Odometry, PointCloud2, Pose, schemas};

/// How long zero setpoints are sent when stopping.
pub const STOP_ZERO: Duration = Duration::from_secs(1);
/// How long the stop waits for the heartbeat to confirm Hold, and then the disarm.
pub const STOP_CONFIRM: Duration = Duration::from_millis(1500);
/// Output topic: the node's command of every cycle (`geometry_msgs/msg/TwistStamped`,
/// stamped with the cycle time): what replay must reproduce.
pub const TOPIC_CMD: &str = "/subtrack/run/cmd";
/// Output topic: each command handed to the link, after the start gate and the input
/// watchdog (`TwistStamped`, stamped with its log time).
pub const TOPIC_SETPOINT: &str = "/subtrack/run/setpoint";
/// Output topic: link events, one line each (`std_msgs/msg/String`).
pub const TOPIC_LINK: &str = "/subtrack/run/link";
/// Output topic: the health of the run once a second, JSON (`std_msgs/msg/String`).
pub const TOPIC_HEALTH: &str = "/subtrack/health";
/// Schema name of the health JSON in the live view (`json` encoding).
pub const HEALTH_SCHEMA_NAME: &str = "subtrack.Health";
/// JSON Schema of the health JSON (what `Rt::health_json` writes), for the live view.
pub const HEALTH_SCHEMA: &str = r#"{"title":"subtrack.Health","type":"object","properties":{"inputs":{"type":"array","items":{"type":"object","properties":{"name":{"type":"string"},"rate_hz":{"type":"number"},"messages":{"type":"integer"}},"required":["name","rate_hz","messages"]}},"case":{"type":"string"},"link":{"type":"string"},"armed":{"type":"boolean"},"started":{"type":"boolean"},"watchdog_stop":{"type":"boolean"},"stalled":{"type":"array","items":{"type":"string"}},"cycles":{"type":"integer"},"latency_ms":{"type":["object","null"],"properties":{"p50":{"type":"number"},"p99":{"type":"number"},"max":{"type":"number"}}}},"required":["inputs","case","link","armed","started","watchdog_stop","stalled","cycles","latency_ms"]}"#;
/// Output topic: the latency summary written when the run ends, JSON.
pub const TOPIC_SUMMARY: &str = "/subtrack/run/summary";
/// After the pipeline stage recovers from a stall, the robot stays stopped this long
/// (the commands of the cycles that piled up are stale).
pub const STALL_HOLD: Duration = Duration::from_secs(1);

/// A stall to inject into the pipeline stage (fault drills and tests): the loop that
/// runs the fusion node and the solver stops turning for `duration`, `at` after the start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StallFault {
    /// When, after the start.
    pub at: Duration,
    /// How long.
    pub duration: Duration,
}

/// What `run` needs, all decided by the caller (config, flags, environment).
pub struct RunOptions {
    /// Topics and the node's parameters: the mapping `subtrack replay` uses.
    pub pipeline: ReplayConfig,
    /// The NMPC.
    pub nmpc: subtrack_core::nmpc::NmpcParams,
    /// The autopilot link (with `cmd_vel`, only its perception timeout is used).
    pub link: LinkConfig,
    /// Where the autopilot is (unused with `cmd_vel`).
    pub endpoint: Endpoint,
    /// `Some`: the `ros2-cmd-vel` profile, Twists over DDS instead of the MAVLink link.
    pub cmd_vel: Option<CmdVelOptions>,
    /// The flight recorder; `None` records nothing.
    pub record: Option<RecordOptions>,
    /// Stop after this long (tests, benches); `None`: until interrupted.
    pub duration: Option<Duration>,
    /// Set by SIGINT/SIGTERM: stop safely.
    pub interrupt: Arc<AtomicBool>,
    /// Draw the status line (a terminal).
    pub status_line: bool,
    /// `ROS_DOMAIN_ID`, if set.
    pub ros_domain_env: Option<String>,
    /// A pipeline stall to inject (drills and tests); `None` on a robot.
    pub stall_fault: Option<StallFault>,
    /// Where the live view listens (`[live_view]`); `None`: no live view.
    pub live_view: Option<std::net::SocketAddr>,
}

/// Latency from the last datum of a cycle to its setpoint leaving the socket.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Latency {
    samples_us: Vec<u64>,
}

impl Latency {
    /// Adds one figure, µs.
    pub fn push(&mut self, us: u64) {
        self.samples_us.push(us);
    }
    /// Figures so far.
    pub fn count(&self) -> usize {
        self.samples_us.len()
    }
    /// (p50, p99, max) in ms; `None` without figures.
    pub fn summary_ms(&self) -> Option<(f64, f64, f64)> {
        let mut v = self.samples_us.clone();
        if v.is_empty() {
            return None;
        }
        v.sort_unstable();
        let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize] as f64 * 1e-3;
        Some((at(0.5), at(0.99), at(1.0)))
    }
}

impl std::fmt::Display for Latency {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.summary_ms() {
            Some((a, b, c)) => write!(
                f,
                "p50 {a:.2} ms, p99 {b:.2} ms, max {c:.2} ms over {} setpoints",
                self.count()
            ),
            None => f.write_str("no setpoint sent"),
        }
    }
}

/// How the stop went.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StopReport {
    /// Zero setpoints sent during the stop.
    pub zero_setpoints: u64,
    /// Hold asked for (the link was streaming).
    pub hold_requested: bool,
    /// The heartbeat showed the robot out of the drive mode afterwards.
    pub hold_confirmed: bool,
    /// A disarm was sent (only when this run armed the vehicle).
    pub disarm_sent: bool,
}

/// What a run did.
#[derive(Debug, Clone, Default)]
pub struct RunReport {
    /// Messages per input, in plan order.
    pub messages: Vec<(String, u64)>,
    /// Fusion cycles.
    pub cycles: u64,
    /// Messages the node could not use.
    pub faults: u64,
    /// Whether the start conditions were met and setpoints streamed.
    pub started: bool,
    /// Times the input watchdog stopped the robot.
    pub watchdog_stops: u64,
    /// Stages the stalled-stage watchdog found stalled (each stall once).
    pub stalls: Vec<String>,
    /// Latency figures.
    pub latency: Latency,
    /// The stop.
    pub stop: StopReport,
    /// Recording files written.
    pub files: Vec<PathBuf>,
    /// The live view, when it ran.
    pub live_view: Option<crate::live_view::ViewReport>,
}

impl std::fmt::Display for RunReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for (n, m) in &self.messages {
            writeln!(f, "{n:<9} {m} messages")?;
        }
        writeln!(
            f,
            "{} cycles, {} unusable messages, {} watchdog stops, {} stage stalls; started: {}",
            self.cycles,
            self.faults,
            self.watchdog_stops,
            self.stalls.len(),
            self.started
        )?;
        writeln!(f, "latency: {}", self.latency)?;
        let s = &self.stop;
        writeln!(
            f,
            "stop: {} zero setpoints, hold requested {}, confirmed {}, disarm sent {}",
            s.zero_setpoints, s.hold_requested, s.hold_confirmed, s.disarm_sent
        )?;
        for p in &self.files {
            writeln!(f, "recorded {}", p.display())?;
        }
        if let Some(v) = &self.live_view {
            writeln!(
                f,
                "live view: {} cycles served, {} items dropped, {} unusable",
                v.cycles, v.dropped, v.errors
            )?;
        }
        Ok(())
    }
}

fn wall_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// Which node input a plan feeds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Cloud,
    Events,
    Odometry,
}

fn kind_of(p: &InputPlan) -> Kind {
    match p.name {
        "lidar" => Kind::Cloud,
        "events" => Kind::Events,
        _ => Kind::Odometry,
    }
}

/// Stamp of a message in µs: the header stamp, or the log time when it is zero (the
/// rule `subtrack replay` applies to recorded messages).
pub(crate) fn stamp_us(header: &Header, log_time_ns: u64) -> TimeUs {
    let s = header.stamp.as_micros();
    if s == 0 { log_time_ns / 1_000 } else { s }
}

type Node = FusionNode<PacketDetector, NmpcController>;

/// Decodes one message and pushes it into the node as replay does.
fn feed(
    node: &mut Node,
    kind: Kind,
    log_ns: u64,
    cdr: &[u8],
    out: &mut Vec<CycleOutput>,
) -> Result<(), String> {
    let r = match kind {
        Kind::Events => {
            let p = EventPacket::decode(cdr).map_err(|e| format!("EventPacket: {e}"))?;
            node.push(Input::Events(stamp_us(&p.header, log_ns), &p), out)
        }
        Kind::Cloud => {
            let c = PointCloud2::decode(cdr).map_err(|e| format!("PointCloud2: {e}"))?;
            node.push(Input::Cloud(stamp_us(&c.header, log_ns), &c), out)
        }
        Kind::Odometry => {
            let o = Odometry::decode(cdr).map_err(|e| format!("{}: {e}", schemas::ODOMETRY))?;
            let p = &o.pose;
            let pose = Pose2::new(p.position[0] as f32, p.position[1] as f32, p.yaw() as f32);
            if !(pose.x.is_finite() && pose.y.is_finite() && pose.yaw.is_finite()) {
                return Err(format!("{}: pose is not finite", schemas::ODOMETRY));
            }
            node.push(Input::Pose(stamp_us(&o.header, log_ns), pose), out)
        }
    };
    r.map_err(|e| e.to_string())
}

/// The run in progress.
struct Rt<'a> {
    opts: &'a RunOptions,
    plans: Vec<InputPlan>,
    node: Node,
    /// The MAVLink link (`None` with the `ros2-cmd-vel` profile).
    bridge: Option<Bridge>,
    /// The Twist publisher of the `ros2-cmd-vel` profile.
    cmd_vel: Option<CmdVelOut>,
    recorder: Option<Recorder>,
    /// The live view (`[live_view]`): handed every event packet and cycle, never waited for.
    view: Option<LiveView>,
    cycles: Vec<CycleOutput>,
    report: RunReport,
    last_log_ns: u64,
    /// Per input: messages, and when the last came.
    seen: Vec<(u64, Option<Instant>)>,
    last_pose_at: Option<u64>,
    started: bool,
    /// Armed when the run first started streaming (`None` before): a disarm at the
    /// stop only if this run armed it.
    armed_at_start: Option<bool>,
    held_by_watchdog: bool,
    /// Receive time of the datum whose command waits for the next setpoint.
    pending: Option<u64>,
    setpoints_before: u64,
    /// The first error met while stopping (the stop went on past it).
    stop_error: Option<LiveError>,
    last_case: &'static str,
    t0: Instant,
    /// `/subtrack/health` over DDS, when the run has a DDS participant.
    health: Option<subtrack_dds::RawPublisher>,
    /// Stages stalled now (the stalled-stage watchdog).
    stalled: Vec<String>,
    /// The robot stays stopped until then after the pipeline recovered from a stall.
    stall_hold_until: Option<Instant>,
}

impl Rt<'_> {
    fn log_time(&mut self, receive_ns: u64) -> u64 {
        let t = receive_ns.max(self.last_log_ns + 1);
        self.last_log_ns = t;
        t
    }

    fn record_output(
        &mut self,
        topic: &str,
        schema: &str,
        t_ns: u64,
        cdr: &[u8],
    ) -> Result<(), LiveError> {
        match self.recorder.as_mut() {
            Some(r) => r.record(topic, schema, t_ns, cdr),
            None => Ok(()),
        }
    }

    /// One received message: recorded, fed, its cycles' commands handed on.
    fn message(&mut self, input: usize, cdr: &[u8], receive_ns: u64) -> Result<(), LiveError> {
        let log_ns = self.log_time(receive_ns);
        let p = &self.plans[input];
        let (topic, schema, kind) = (
            p.topic.clone(),
            crate::input::schema_of(p.ros_type),
            kind_of(p),
        );
        self.seen[input].0 += 1;
        self.seen[input].1 = Some(Instant::now());
        if let Some(r) = self.recorder.as_mut() {
            r.record(&topic, schema, log_ns, cdr)?;
        }
        // Before the node's cycles, as replay keeps the events for the images.
        if let (Some(v), Kind::Events) = (&self.view, kind) {
            v.events(log_ns, || cdr.to_vec());
        }
        if let Err(e) = feed(&mut self.node, kind, log_ns, cdr, &mut self.cycles) {
            self.report.faults += 1;
            let line = format!("unusable {topic} message: {e}");
            self.record_output(
                TOPIC_LINK,
                recorder::STRING,
                log_ns,
                &recorder::string_msg(&line),
            )?;
        }
        self.take_cycles(log_ns, Some(receive_ns))
    }

    /// Records each new cycle's command and, once started, hands the last to the link.
    fn take_cycles(&mut self, log_ns: u64, receive_ns: Option<u64>) -> Result<(), LiveError> {
        let cycles = std::mem::take(&mut self.cycles);
        let frame = self.opts.pipeline.robot_frame.clone();
        for c in &cycles {
            self.report.cycles += 1;
            self.last_case = c.reference.case.name();
            let cmd = c.control.command;
            let msg = recorder::twist_stamped(c.t_us * 1_000, &frame, cmd.v, cmd.omega);
            self.record_output(TOPIC_CMD, recorder::TWIST_STAMPED, log_ns, &msg)?;
            if let Some(v) = &self.view {
                v.cycle(c);
            }
        }
        if let Some(c) = cycles.last()
            && self.started
            && !self.held_by_watchdog
            && !self.stall_held()
        {
            let cmd = c.control.command;
            // Recorded at the time it is handed to the link, not the datum's.
            let t = self.log_time(wall_ns());
            self.send(
                VelocityCommand {
                    v: cmd.v,
                    omega: cmd.omega,
                },
                t,
            )?;
            self.pending = receive_ns;
        }
        self.cycles = cycles;
        self.cycles.clear();
        Ok(())
    }

    /// Hands a command to the link, to leave at the next step; recorded.
    fn send(&mut self, cmd: VelocityCommand, log_ns: u64) -> Result<(), LiveError> {
        // The last line of defence on both paths (the MAVLink link applies it again): a
        // non-finite field becomes 0, a finite one is clamped to the link's limits.
        let (cmd, _) = subtrack_bridge::convert::sanitize_velocity(cmd, &self.opts.link.limits);
        if let Some(c) = &self.cmd_vel {
            c.set(cmd);
        } else if let Some(b) = self.bridge.as_mut() {
            let t = b.now_us();
            let link = b.link_mut();
            link.set_velocity(cmd, t);
            link.setpoint_due_now();
        }
        let frame = self.opts.pipeline.robot_frame.clone();
        let msg = recorder::twist_stamped(log_ns, &frame, cmd.v, cmd.omega);
        self.record_output(TOPIC_SETPOINT, recorder::TWIST_STAMPED, log_ns, &msg)
    }

    /// One turn of the link; link events recorded and printed.
    fn step_link(&mut self, wait: Duration, status: &mut dyn Write) -> Result<(), LiveError> {
        // (line, whether the autopilot was lost), commands sent so far, streaming now.
        let (events, sent, streaming): (Vec<(String, bool)>, u64, bool) =
            match (self.cmd_vel.as_ref(), self.bridge.as_mut()) {
                (Some(c), _) => {
                    if !c.alive() {
                        // Its exit sent a zero; nothing else can reach the base now.
                        return Err(LiveError::Link {
                            endpoint: format!("{} (ros2-cmd-vel)", c.topic()),
                            reason: "the Twist publishing thread ended".into(),
                        });
                    }
                    // The Twists leave from their own thread; this only paces the loop.
                    std::thread::sleep(wait);
                    let lines = c.take_events().into_iter().map(|l| (l, false));
                    (lines.collect(), c.sent(), self.started)
                }
                (None, Some(b)) => {
                    let ev = b.step(wait).map_err(|e| LiveError::Link {
                        endpoint: format!("{:?}", self.opts.endpoint),
                        reason: e.to_string(),
                    })?;
                    let ev = ev.into_iter().map(|e| {
                        let lost = matches!(e, LinkEvent::HeartbeatLost { .. });
                        (e.to_string(), lost)
                    });
                    let link = b.link();
                    let on = matches!(link.state(), LinkState::Streaming | LinkState::Offboard);
                    (ev.collect(), link.stats().setpoints_sent, on)
                }
                (None, None) => (Vec::new(), 0, false),
            };
        if sent > self.setpoints_before
            && let Some(r) = self.pending.take()
        {
            self.report
                .latency
                .push(wall_ns().saturating_sub(r) / 1_000);
        }
        self.setpoints_before = sent;
        if !streaming {
            // Nothing is streamed: a datum's command never leaves, it has no latency.
            self.pending = None;
        }
        for (line, lost) in events {
            let _ = writeln!(
                status,
                "{}link: {line}",
                if self.opts.status_line {
                    "\r\x1b[K"
                } else {
                    ""
                }
            );
            let t = self.log_time(wall_ns());
            self.record_output(
                TOPIC_LINK,
                recorder::STRING,
                t,
                &recorder::string_msg(&line),
            )?;
            if lost {
                // The link is Disconnected: streaming resumes after the start gate passes again.
                self.started = false;
            }
        }
        self.mavlink_odometry()
    }

    /// With `odometry = "mavlink"`, each new pose from the autopilot becomes an
    /// Odometry message of the odometry input: recorded and fed like a received one.
    fn mavlink_odometry(&mut self) -> Result<(), LiveError> {
        let Some(i) = self
            .plans
            .iter()
            .position(|p| matches!(p.source, SourcePlan::Mavlink))
        else {
            return Ok(());
        };
        let Some(fix) = self.bridge.as_ref().and_then(|b| b.link().pose()) else {
            return Ok(());
        };
        if self.last_pose_at == Some(fix.at_us) {
            return Ok(());
        }
        self.last_pose_at = Some(fix.at_us);
        let now = wall_ns();
        let header = Header::new(now, &self.opts.pipeline.world_frame);
        let pose = Pose::planar(
            f64::from(fix.pose.x),
            f64::from(fix.pose.y),
            f64::from(fix.pose.yaw),
        );
        let odom = Odometry::planar(header, &self.opts.pipeline.robot_frame, pose, 0.0, 0.0);
        self.message(i, &odom.encode(), now)
    }

    /// What the start still waits for; empty when it may stream.
    fn waiting_for(&self, opened: &[bool]) -> Vec<String> {
        let mut w = Vec::new();
        for (i, p) in self.plans.iter().enumerate() {
            let counts = opened[i] || matches!(p.source, SourcePlan::Mavlink);
            if counts && self.seen[i].0 == 0 {
                w.push(format!("{} ({})", p.name, describe(&p.source)));
            }
        }
        if let Some(c) = &self.cmd_vel
            && c.matched() == 0
        {
            w.push(format!("a subscriber of {} (the base driver)", c.topic()));
        }
        let Some(link) = self.bridge.as_ref().map(Bridge::link) else {
            return w;
        };
        match link.state() {
            LinkState::Disconnected => w.push(format!(
                "the autopilot's heartbeat on {:?}",
                self.opts.endpoint
            )),
            _ if !link.firmware_matches() => w.push(format!(
                "an autopilot of kind {} (the heartbeat names another firmware)",
                link.config().profile.kind.name()
            )),
            _ => {}
        }
        w
    }

    /// Starts streaming once nothing is waited for.
    fn try_start(&mut self, opened: &[bool]) -> Result<(), LiveError> {
        if self.started || !self.waiting_for(opened).is_empty() {
            return Ok(());
        }
        if let Some(c) = &self.cmd_vel {
            c.begin();
            // Nothing to arm or disarm over cmd_vel.
            self.armed_at_start.get_or_insert(false);
        }
        if let Some(b) = self.bridge.as_mut() {
            let t = b.now_us();
            let link = b.link_mut();
            if link.state() == LinkState::Connected {
                // Cannot fail: connected with the right firmware (checked just above).
                let _ = link.start_streaming(t);
            }
            if link.state() == LinkState::Streaming {
                let _ = link.request_offboard();
            }
            let armed = link.autopilot().is_some_and(|a| a.armed);
            self.armed_at_start.get_or_insert(armed);
        }
        self.started = true;
        self.report.started = true;
        Ok(())
    }

    /// Stops the robot while an input is silent for longer than the perception timeout.
    fn watchdog(&mut self, opened: &[bool]) -> Result<(), LiveError> {
        let limit = Duration::from_micros(self.opts.link.perception_timeout_us);
        let silent = self
            .seen
            .iter()
            .enumerate()
            .any(|(i, (_, at))| opened[i] && at.is_some_and(|a| a.elapsed() > limit));
        if silent && !self.held_by_watchdog && self.started {
            self.report.watchdog_stops += 1;
            let t = self.log_time(wall_ns());
            self.send(VelocityCommand::default(), t)?;
        }
        self.held_by_watchdog = silent;
        Ok(())
    }
}

impl Rt<'_> {
    /// Whether the stalled-stage watchdog holds the robot now.
    fn stall_held(&self) -> bool {
        !self.stalled.is_empty() || self.stall_hold_until.is_some_and(|t| Instant::now() < t)
    }

    /// A stall found or ended by the watchdog: recorded, the robot stopped.
    fn stall(&mut self, t: Transition, status: &mut dyn Write) -> Result<(), LiveError> {
        let line = t.to_string();
        match t {
            Transition::Stalled { stage, .. } => {
                // Printed at once by the watchdog thread (this loop may be what stalled).
                self.report.stalls.push(stage.clone());
                self.stalled.push(stage);
            }
            Transition::Recovered { stage, .. } => {
                let _ = writeln!(
                    status,
                    "{}{line}",
                    if self.opts.status_line {
                        "\r\x1b[K"
                    } else {
                        ""
                    }
                );
                self.stalled.retain(|s| *s != stage);
                if stage == PIPELINE {
                    self.stall_hold_until = Some(Instant::now() + STALL_HOLD);
                }
            }
        }
        let t_ns = self.log_time(wall_ns());
        self.record_output(
            TOPIC_LINK,
            recorder::STRING,
            t_ns,
            &recorder::string_msg(&line),
        )?;
        if self.started {
            self.send(VelocityCommand::default(), t_ns)?;
        }
        Ok(())
    }

    /// The status line's text: per-input rates, reference case, link, latency.
    fn status_text(&self, rates: &[f64]) -> String {
        let mut parts: Vec<String> = self
            .plans
            .iter()
            .zip(rates)
            .map(|(p, r)| format!("{} {r:.1} Hz", p.name))
            .collect();
        let (state, mode, armed) = self.output_state();
        parts.push(format!("case {}", self.last_case));
        parts.push(format!(
            "link {state} {mode}{}",
            if armed { " ARMED" } else { "" }
        ));
        parts.push(match self.report.latency.summary_ms() {
            Some((a, b, c)) => format!("lat {a:.1}/{b:.1}/{c:.1} ms"),
            None => "lat -".into(),
        });
        parts.join(" | ")
    }

    /// The command output's state for the status line and the health: the link state
    /// (`Twist` / `TwistWaiting` with `ros2-cmd-vel`), the autopilot's mode, armed.
    fn output_state(&self) -> (String, &'static str, bool) {
        match &self.bridge {
            Some(b) => {
                let link = b.link();
                let (mode, armed) = link.autopilot().map_or(("-", false), |a| {
                    (link.config().profile.kind.mode_name(a.custom_mode), a.armed)
                });
                (format!("{:?}", link.state()), mode, armed)
            }
            None if self.started => ("Twist".into(), "-", false),
            None => ("TwistWaiting".into(), "-", false),
        }
    }

    /// The health message: the status as JSON.
    fn health_json(&self, rates: &[f64]) -> String {
        let (state, _, armed) = self.output_state();
        let lat = self.report.latency.summary_ms();
        let inputs: Vec<String> = self
            .plans
            .iter()
            .zip(rates)
            .zip(&self.seen)
            .map(|((p, r), (n, _))| {
                format!(
                    "{{\"name\":\"{}\",\"rate_hz\":{r:.2},\"messages\":{n}}}",
                    p.name
                )
            })
            .collect();
        format!(
            "{{\"inputs\":[{}],\"case\":\"{}\",\"link\":\"{}\",\"armed\":{},\"started\":{},\"watchdog_stop\":{},\"stalled\":[{}],\"cycles\":{},\"latency_ms\":{}}}",
            inputs.join(","),
            self.last_case,
            state,
            armed,
            self.started,
            self.held_by_watchdog,
            self.stalled
                .iter()
                .map(|s| format!("\"{s}\""))
                .collect::<Vec<_>>()
                .join(","),
            self.report.cycles,
            lat.map_or("null".into(), |(a, b, c)| format!(
                "{{\"p50\":{a:.3},\"p99\":{b:.3},\"max\":{c:.3}}}"
            ))
        )
    }

    /// The summary written to [`TOPIC_SUMMARY`] at the end: latency, counts, the stop,
    /// the stalls and the node's compute time per stage (s), as JSON.
    fn summary_json(&self) -> String {
        let r = &self.report;
        let latency = r.latency.summary_ms().map_or("null".into(), |(a, b, c)| {
            format!(
                "{{\"p50\":{a:.3},\"p99\":{b:.3},\"max\":{c:.3},\"count\":{}}}",
                r.latency.count()
            )
        });
        let messages: Vec<String> = self
            .plans
            .iter()
            .zip(&self.seen)
            .map(|(p, (n, _))| format!("\"{}\":{n}", p.name))
            .collect();
        let st = self.node.times();
        let stalls: Vec<String> = r.stalls.iter().map(|s| format!("\"{s}\"")).collect();
        format!(
            "{{\"latency_ms\":{latency},\"cycles\":{},\"seconds\":{:.3},\"messages\":{{{}}},\"unusable\":{},\"watchdog_stops\":{},\"stalls\":[{}],\"stop\":{{\"zero_setpoints\":{},\"hold_requested\":{},\"hold_confirmed\":{},\"disarm_sent\":{}}},\"stage_s\":{{\"events\":{:.6},\"lidar_filter\":{:.6},\"lidar_cluster\":{:.6},\"fuse\":{:.6},\"control\":{:.6}}}}}",
            r.cycles,
            self.t0.elapsed().as_secs_f64(),
            messages.join(","),
            r.faults,
            r.watchdog_stops,
            stalls.join(","),
            r.stop.zero_setpoints,
            r.stop.hold_requested,
            r.stop.hold_confirmed,
            r.stop.disarm_sent,
            st.events.as_secs_f64(),
            st.lidar_filter.as_secs_f64(),
            st.lidar_cluster.as_secs_f64(),
            st.fuse.as_secs_f64(),
            st.control.as_secs_f64(),
        )
    }

    /// The stop of the profile in use: zero setpoints (or Twists) for [`STOP_ZERO`], then
    /// for MAVLink Hold and a disarm if this run armed.
    fn safe_stop(&mut self, status: &mut dyn Write) -> Result<(), LiveError> {
        let r = if self.cmd_vel.is_some() {
            self.stop_cmd_vel(status)
        } else {
            self.stop_mavlink(status)
        };
        // A link or recording error while stopping did not cut the stop short: it is
        // reported now.
        r.and(self.stop_error.take().map_or(Ok(()), Err))
    }

    /// One turn of the link while stopping: an error (a full disk for the recorder, a
    /// failed send) is kept, the first one, and the stop goes on.
    fn step_stopping(&mut self, status: &mut dyn Write) {
        if let Err(e) = self.step_link(Duration::from_millis(5), status) {
            self.stop_error.get_or_insert(e);
        }
    }

    /// The MAVLink profiles' stop: zero setpoints for [`STOP_ZERO`], Hold, and disarm
    /// if `run` armed.
    fn stop_mavlink(&mut self, status: &mut dyn Write) -> Result<(), LiveError> {
        let Some(link) = self.bridge.as_ref().map(Bridge::link) else {
            return Ok(());
        };
        let streaming = matches!(link.state(), LinkState::Streaming | LinkState::Offboard);
        if streaming {
            let before = self.mav()?.link().stats().setpoints_sent;
            let end = Instant::now() + STOP_ZERO;
            while Instant::now() < end {
                let b = self.mav()?;
                let t = b.now_us();
                b.link_mut().set_velocity(VelocityCommand::default(), t);
                self.step_stopping(status);
            }
            self.report.stop.zero_setpoints = self.mav()?.link().stats().setpoints_sent - before;
            self.report.stop.hold_requested = true;
            let _ = self.mav()?.link_mut().stop_streaming();
            let hold = self.mav()?.link().hold_command();
            self.report.stop.hold_confirmed = self.confirm(&hold, status, |l| {
                l.autopilot()
                    .is_some_and(|a| !l.config().profile.kind.in_drive_mode(a.custom_mode))
            })?;
        }
        let armed_at_start = self.armed_at_start;
        let link = self.mav()?.link();
        let armed_now = link.autopilot().is_some_and(|a| a.armed);
        if link.config().arm && armed_at_start == Some(false) && armed_now {
            let disarm = link.disarm_command();
            self.report.stop.disarm_sent = true;
            self.confirm(&disarm, status, |l| l.autopilot().is_some_and(|a| !a.armed))?;
        }
        Ok(())
    }

    /// The `ros2-cmd-vel` stop: zero twists at the command rate for [`STOP_ZERO`] (if
    /// the run had started), then the publisher ends; the base keeps the last, a zero.
    fn stop_cmd_vel(&mut self, status: &mut dyn Write) -> Result<(), LiveError> {
        let Some(c) = self.cmd_vel.as_ref() else {
            return Ok(());
        };
        if self.started {
            let before = c.sent();
            let end = Instant::now() + STOP_ZERO;
            while Instant::now() < end {
                if let Some(c) = &self.cmd_vel {
                    c.set(VelocityCommand::default());
                }
                self.step_stopping(status);
            }
            let sent = self.cmd_vel.as_ref().map_or(before, CmdVelOut::sent);
            self.report.stop.zero_setpoints = sent - before;
        }
        if let Some(c) = self.cmd_vel.as_mut() {
            c.stop();
        }
        Ok(())
    }

    /// The MAVLink link (the MAVLink profiles' stop only).
    fn mav(&mut self) -> Result<&mut Bridge, LiveError> {
        self.bridge
            .as_mut()
            .ok_or_else(|| LiveError::Config("this autopilot profile has no MAVLink link".into()))
    }

    /// Sends `m` every 0.3 s until `done` holds or [`STOP_CONFIRM`] passes.
    fn confirm(
        &mut self,
        m: &subtrack_bridge::common::MavMessage,
        status: &mut dyn Write,
        done: impl Fn(&subtrack_bridge::Link) -> bool,
    ) -> Result<bool, LiveError> {
        let end = Instant::now() + STOP_CONFIRM;
        let mut next = Instant::now();
        while Instant::now() < end {
            if Instant::now() >= next {
                // A failed send is retried at the next turn.
                let _ = self.mav()?.send_message(m);
                next += Duration::from_millis(300);
            }
            self.step_stopping(status);
            if done(self.mav()?.link()) {
                return Ok(true);
            }
        }
        Ok(false)
    }
}

/// Runs the follower until `opts.interrupt` is set or `opts.duration` passes, then
/// stops safely; returns what it did. `status` gets the waiting messages, link events
/// and (on a terminal) the status line.
pub fn run(
    cfg: &RobotConfig,
    opts: &RunOptions,
    status: &mut dyn Write,
) -> Result<RunReport, LiveError> {
    let plans = plan(cfg);
    let controller =
        NmpcController::new(opts.nmpc).map_err(|e| LiveError::Config(format!("nmpc: {e}")))?;
    let node = FusionNode::new(
        opts.pipeline.fusion.clone(),
        PacketDetector::new(opts.pipeline.events),
        controller,
    )
    .map_err(|e| LiveError::Config(e.to_string()))?;
    let bridge = match opts.cmd_vel {
        Some(_) => None,
        None => Some(
            Bridge::open(&opts.endpoint, opts.link)
                .map_err(|e| LiveError::Config(format!("autopilot {:?}: {e}", opts.endpoint)))?,
        ),
    };
    let recorder = opts.record.clone().map(Recorder::create).transpose()?;
    let view = start_live_view(opts, status);
    let mut running = start(cfg, &plans, opts.ros_domain_env.as_deref())?;
    let cmd_vel = match (&opts.cmd_vel, running.node.as_ref()) {
        (None, _) => None,
        (Some(c), Some(n)) => {
            let p = n
                .publisher(
                    &c.topic,
                    subtrack_dds::types::TWIST,
                    subtrack_dds::Qos::Reliable,
                )
                .map_err(|source| LiveError::Dds {
                    input: "cmd_vel",
                    source,
                })?;
            Some(CmdVelOut::spawn(p, c)?)
        }
        (Some(_), None) => {
            return Err(LiveError::Config(
                "autopilot kind ros2-cmd-vel needs a ROS 2 input (the odometry) to share its \
                 DDS participant"
                    .into(),
            ));
        }
    };
    let mut dog = running
        .watchdog
        .take()
        .unwrap_or_else(|| Watchdog::new(Instant::now()));
    let beat = dog.stage(
        PIPELINE,
        Duration::from_micros(opts.link.perception_timeout_us),
    );
    let dog = spawn_watchdog(dog)?;
    let mut rt = Rt {
        opts,
        seen: vec![(0, None); plans.len()],
        plans,
        node,
        bridge,
        cmd_vel,
        recorder,
        view,
        cycles: Vec::new(),
        report: RunReport::default(),
        last_log_ns: 0,
        last_pose_at: None,
        started: false,
        armed_at_start: None,
        held_by_watchdog: false,
        pending: None,
        setpoints_before: 0,
        stop_error: None,
        last_case: "-",
        t0: Instant::now(),
        health: None,
        stalled: Vec::new(),
        stall_hold_until: None,
    };
    // Reliable, keep last 10: a monitor that subscribes late still gets the latest.
    rt.health = match running.node.as_ref() {
        Some(n) => Some(
            n.publisher(TOPIC_HEALTH, recorder::STRING, subtrack_dds::Qos::Reliable)
                .map_err(|source| LiveError::Dds {
                    input: "health",
                    source,
                })?,
        ),
        None => None,
    };
    if matches!(cfg.inputs.odometry, OdometryInput::Mavlink) {
        let _ = writeln!(status, "odometry: from the autopilot's MAVLink pose");
    }
    let result = pump(&mut rt, &running, &dog, &beat, status);
    // Nothing but zeros from here: the inputs and the watchdog take a while to stop.
    if let Some(c) = &rt.cmd_vel {
        c.set(VelocityCommand::default());
    }
    let opened = running.opened.clone();
    // The Twist publisher lives on the inputs' participant: kept until its zeros are out.
    let participant = running.node.take();
    running.stop();
    dog.stop();
    let stopped = rt.safe_stop(status);
    drop(participant);
    // The pending scans and windows: their commands are recorded (replay runs them too).
    let mut rest = Vec::new();
    if rt.node.finish(&mut rest).is_err() {
        rt.report.faults += 1;
    }
    rt.cycles = rest;
    let t = rt.log_time(wall_ns());
    rt.started = false;
    rt.take_cycles(t, None)?;
    if opts.status_line {
        let _ = writeln!(status);
    }
    let summary = rt.summary_json();
    let t = rt.log_time(wall_ns());
    rt.record_output(
        TOPIC_SUMMARY,
        recorder::STRING,
        t,
        &recorder::string_msg(&summary),
    )?;
    rt.report.messages = rt
        .plans
        .iter()
        .zip(&rt.seen)
        .zip(&opened)
        .map(|((p, (n, _)), _)| (p.name.to_owned(), *n))
        .collect();
    rt.report.live_view = rt.view.take().map(LiveView::stop);
    if let Some(r) = rt.recorder.take() {
        rt.report.files = r.finish()?;
    }
    result?;
    stopped?;
    Ok(rt.report)
}

/// The live view on `opts.live_view`, announced on `status`. One that cannot start
/// (the port is taken) is reported and the run goes on without it: a viewer is never a
/// reason not to drive.
fn start_live_view(opts: &RunOptions, status: &mut dyn Write) -> Option<LiveView> {
    let address = opts.live_view?;
    match LiveView::start(address, &opts.pipeline) {
        Ok(v) => {
            let _ = writeln!(status, "live view: ws://{} (Foxglove)", v.address());
            Some(v)
        }
        Err(e) => {
            let _ = writeln!(status, "{e}; running without it");
            None
        }
    }
}

/// The pipeline stage's name in the stalled-stage watchdog.
pub const PIPELINE: &str = "pipeline";

/// The stalled-stage watchdog's thread: checks every 20 ms, prints each stall at once
/// (the pipeline may be what stalled) and hands every transition to the pipeline.
struct DogThread {
    rx: std::sync::mpsc::Receiver<Transition>,
    stop: Arc<AtomicBool>,
    thread: std::thread::JoinHandle<()>,
}

impl DogThread {
    fn stop(self) {
        self.stop.store(true, Ordering::Relaxed);
        let _ = self.thread.join();
    }
}

fn spawn_watchdog(mut dog: Watchdog) -> Result<DogThread, LiveError> {
    let (tx, rx) = std::sync::mpsc::channel();
    let stop = Arc::new(AtomicBool::new(false));
    let s2 = stop.clone();
    let thread = std::thread::Builder::new()
        .name("watchdog".into())
        .spawn(move || {
            while !s2.load(Ordering::Relaxed) {
                for t in dog.check(Instant::now()) {
                    let line = matches!(t, Transition::Stalled { .. }).then(|| t.to_string());
                    if tx.send(t).is_err() {
                        return;
                    }
                    if let Some(line) = line {
                        eprintln!("{line}");
                    }
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        })
        .map_err(|source| LiveError::Thread {
            input: "watchdog",
            source,
        })?;
    Ok(DogThread { rx, stop, thread })
}

/// The loop: inputs in, link turns, start gate, watchdogs, status, until stopped.
fn pump(
    rt: &mut Rt<'_>,
    running: &Running,
    dog: &DogThread,
    beat: &Beat,
    status: &mut dyn Write,
) -> Result<(), LiveError> {
    let start_at = Instant::now();
    let mut stall = rt.opts.stall_fault;
    let mut next_tick = start_at + Duration::from_secs(1);
    let mut window: Vec<u64> = vec![0; rt.plans.len()];
    let mut last_wait = String::new();
    loop {
        if rt.opts.interrupt.load(Ordering::Relaxed)
            || rt.opts.duration.is_some_and(|d| start_at.elapsed() >= d)
        {
            return Ok(());
        }
        beat.beat();
        if let Some(f) = stall
            && start_at.elapsed() >= f.at
        {
            // The injected fault: this loop (node, solver, link) stops turning.
            stall = None;
            std::thread::sleep(f.duration);
        }
        while let Ok(t) = dog.rx.try_recv() {
            rt.stall(t, status)?;
        }
        for _ in 0..64 {
            match running.rx.try_recv() {
                Ok(InputEvent::Sample(s)) => {
                    window[s.input] += 1;
                    rt.message(s.input, &s.cdr, s.receive_time_ns)?;
                }
                Ok(InputEvent::Failed(i, reason)) => {
                    let _ = writeln!(status, "input {} stopped: {reason}", rt.plans[i].name);
                }
                Err(_) => break,
            }
        }
        rt.step_link(Duration::from_millis(1), status)?;
        rt.try_start(&running.opened)?;
        rt.watchdog(&running.opened)?;
        if Instant::now() >= next_tick {
            next_tick += Duration::from_secs(1);
            let rates: Vec<f64> = window.iter().map(|&n| n as f64).collect();
            window.iter_mut().for_each(|n| *n = 0);
            if !rt.started {
                let w = rt.waiting_for(&running.opened).join(", ");
                if !w.is_empty() && w != last_wait {
                    let _ = writeln!(
                        status,
                        "{}waiting for {w}",
                        if rt.opts.status_line { "\r\x1b[K" } else { "" }
                    );
                    last_wait = w;
                }
            }
            let json = rt.health_json(&rates);
            let health = recorder::string_msg(&json);
            let t = rt.log_time(wall_ns());
            rt.record_output(TOPIC_HEALTH, recorder::STRING, t, &health)?;
            if let Some(v) = rt.view.as_ref() {
                v.health(t, json);
            }
            if let Some(p) = rt.health.as_ref() {
                // Best effort: a monitor's absence or a full queue never stops the run.
                let _ = p.publish(&health, Some(t));
            }
            if rt.opts.status_line {
                let _ = write!(status, "\r\x1b[K{}", rt.status_text(&rates));
                let _ = status.flush();
            }
        }
    }
}
