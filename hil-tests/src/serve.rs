//! The simulator as a live sensor source (`subtrack sim --serve`): the scenario runs in
//! real time, its rendered sensors go to a [`SensorSink`] (the CLI publishes them over
//! ROS 2 DDS or as Ouster UDP packets) instead of only the log, and the simulated PX4
//! rover speaks MAVLink over UDP to whoever sends to it — `subtrack run` in another
//! process, exactly as on the robot. The vehicle follows that companion's setpoints.
//!
//! The scoring is the closed loop's own: distances and progress from the truth of the
//! vehicle the companion drove; recall and target error from the simulator's copy of the
//! fusion node, fed the same messages (its commands go nowhere).

use crate::harness::{self, RunOutcome, SimError};
use crate::scenario::Scenario;
use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::path::Path;
use std::time::{Duration, Instant};
use subtrack_bridge::VelocityCommand;
use subtrack_bridge::link::{PoseFix, PoseSource};
use subtrack_bridge::sim::{SimAutopilot, SimConfig, SimFirmware};
use subtrack_core::Pose2;

/// Where the rendered sensor messages go while serving.
pub trait SensorSink {
    /// Prepares the topics (`(topic, ros_type)`) before the clock starts, and returns
    /// when their consumers are ready or after `timeout`; `Err` says what is missing.
    fn prepare(&mut self, topics: &[(&str, &str)], timeout: Duration) -> Result<(), String>;
    /// One message (little-endian CDR) of `topic`, stamped `stamp_ns` (ns), due now.
    fn publish(
        &mut self,
        topic: &str,
        ros_type: &str,
        stamp_ns: u64,
        cdr: &[u8],
    ) -> Result<(), String>;
}

/// How often the served vehicle's pose becomes an odometry message, µs (50 Hz, the
/// rate of PX4's ODOMETRY stream).
const FIX_PERIOD_US: u64 = 20_000;

/// The simulated autopilot on a UDP socket, paced by the wall clock: simulation time
/// `t` happens at `t0 + t`.
pub struct ServedAutopilot {
    ap: SimAutopilot,
    sock: UdpSocket,
    peer: Option<SocketAddr>,
    t0: Option<Instant>,
    buf: Vec<u8>,
    fix: Option<PoseFix>,
    /// Ticks that started late (rendering slower than real time), and the worst lag.
    late: (u64, Duration),
    /// When the companion last sent a datagram (or, to a ROS base, a Twist).
    heard: Option<Instant>,
    /// The last tick's time, µs.
    t_us: u64,
    /// `Some`: a ROS base driver drives the vehicle instead of the simulated autopilot.
    base: Option<RosBase>,
}

/// A ROS base driver's Twist subscription while serving (the CLI reads
/// `geometry_msgs/msg/Twist` over DDS; this crate stays free of DDS).
pub trait TwistSource {
    /// The Twists received since the last call, oldest first, as (linear.x, angular.z):
    /// the two fields a differential base obeys. `Err` says what could not be read.
    fn take(&mut self) -> Result<Vec<(f64, f64)>, String>;
}

/// The simulated ROS base driver, written from p2os's `cmdvel_cb` (p2os_driver/src/
/// p2os.cc): it obeys linear.x and angular.z of the last Twist and keeps it until the next
/// one, with no timeout of its own (p2os even re-sends an unchanged speed to the wheels
/// every 2 s). Only the companion's zero twists stop it.
pub struct RosBase {
    source: Box<dyn TwistSource>,
    last: Option<VelocityCommand>,
    received: u64,
    zeros: u64,
}

/// What the simulated ROS base saw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseReport {
    /// Twists received.
    pub received: u64,
    /// Of them, all-zero ones.
    pub zeros: u64,
    /// The command it was left with.
    pub last: Option<VelocityCommand>,
}

impl RosBase {
    /// Takes the Twists that came; the last one is the command from now on.
    fn poll(&mut self) -> Result<bool, SimError> {
        let got = self.source.take().map_err(SimError::Link)?;
        for &(v, omega) in &got {
            self.received += 1;
            self.zeros += u64::from(v == 0.0 && omega == 0.0);
            self.last = Some(VelocityCommand {
                v: v as f32,
                omega: omega as f32,
            });
        }
        Ok(!got.is_empty())
    }
}

impl ServedAutopilot {
    /// A simulated ROS base driver fed by `source` instead of the simulated autopilot
    /// (no MAVLink: the socket is an unused ephemeral one on 127.0.0.1).
    pub fn ros_base(source: Box<dyn TwistSource>) -> Result<Self, SimError> {
        let mut s = Self::bind(SocketAddr::from(([127, 0, 0, 1], 0)), SimFirmware::Px4Rover)?;
        s.base = Some(RosBase {
            source,
            last: None,
            received: 0,
            zeros: 0,
        });
        Ok(s)
    }

    /// The velocity the vehicle follows at `t_us`: the ROS base's last Twist, or the
    /// simulated autopilot's command (`None`: not under offboard control).
    pub(crate) fn commanded_velocity(&mut self, t_us: u64) -> Option<VelocityCommand> {
        match &self.base {
            Some(b) => b.last,
            None => self.ap.commanded_velocity(t_us),
        }
    }

    /// What the ROS base saw (`None` when serving the simulated autopilot).
    pub fn base_report(&self) -> Option<BaseReport> {
        self.base.as_ref().map(|b| BaseReport {
            received: b.received,
            zeros: b.zeros,
            last: b.last,
        })
    }

    /// Binds `addr` for the simulated `firmware`.
    pub fn bind(addr: SocketAddr, firmware: SimFirmware) -> Result<Self, SimError> {
        let sock = UdpSocket::bind(addr).map_err(|source| SimError::Io {
            what: format!("bind the autopilot's MAVLink socket {addr}"),
            source,
        })?;
        sock.set_nonblocking(true).map_err(|source| SimError::Io {
            what: "autopilot socket".into(),
            source,
        })?;
        Ok(Self {
            ap: SimAutopilot::new(SimConfig::for_firmware(firmware)),
            sock,
            peer: None,
            t0: None,
            buf: vec![0u8; 65_536],
            fix: None,
            late: (0, Duration::ZERO),
            heard: None,
            t_us: 0,
            base: None,
        })
    }

    /// The bound address.
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.sock.local_addr()
    }

    /// Waits for the companion's first datagram (its HEARTBEAT) for up to `timeout`.
    pub fn wait_for_companion(&mut self, timeout: Duration) -> Result<SocketAddr, SimError> {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            match self.sock.recv_from(&mut self.buf) {
                Ok((_, from)) => {
                    self.peer = Some(from);
                    return Ok(from);
                }
                Err(e) if is_wait(&e) => std::thread::sleep(Duration::from_millis(5)),
                Err(source) => {
                    return Err(SimError::Io {
                        what: "autopilot receive".into(),
                        source,
                    });
                }
            }
        }
        Err(SimError::Link(format!(
            "no companion sent MAVLink to {} in {:.0} s",
            self.local_addr().map_or("?".into(), |a| a.to_string()),
            timeout.as_secs_f64()
        )))
    }

    /// The exchange of the tick at `t_us`: waits for its wall time, hands the
    /// companion's datagrams to the autopilot, sends the autopilot's frames back.
    pub(crate) fn exchange(
        &mut self,
        t_us: u64,
        silent: bool,
        pose: Pose2,
    ) -> Result<(), SimError> {
        let t0 = *self.t0.get_or_insert_with(Instant::now);
        self.t_us = t_us;
        let due = t0 + Duration::from_micros(t_us);
        let lag = Instant::now().saturating_duration_since(due);
        if lag > Duration::from_millis(5) {
            self.late.0 += 1;
            self.late.1 = self.late.1.max(lag);
        }
        self.ap.set_silent(silent);
        self.ap.set_pose(pose);
        loop {
            match self.sock.recv_from(&mut self.buf) {
                Ok((n, from)) => {
                    self.peer = Some(from);
                    self.heard = Some(Instant::now());
                    self.ap.handle_bytes(t_us, &self.buf[..n]);
                    continue;
                }
                Err(e) if is_wait(&e) => {}
                Err(source) => {
                    return Err(SimError::Io {
                        what: "autopilot receive".into(),
                        source,
                    });
                }
            }
            let now = Instant::now();
            if now >= due {
                break;
            }
            std::thread::sleep((due - now).min(Duration::from_millis(1)));
        }
        if let Some(b) = self.base.as_mut()
            && b.poll()?
        {
            self.heard = Some(Instant::now());
        }
        for frame in self.ap.poll(t_us) {
            if let Some(p) = self.peer {
                // A companion gone for a moment loses datagrams, as over a radio.
                let _ = self.sock.send_to(&frame, p);
            }
        }
        if t_us.is_multiple_of(FIX_PERIOD_US) {
            self.fix = Some(PoseFix {
                pose,
                at_us: t_us,
                source: PoseSource::Odometry,
            });
        }
        Ok(())
    }

    /// Whether the autopilot is in its offboard drive mode (a ROS base: since its first
    /// Twist; it has no modes).
    pub(crate) fn in_drive_mode(&self) -> bool {
        match &self.base {
            Some(b) => b.last.is_some(),
            None => self.ap.in_drive_mode(),
        }
    }

    /// The robot's latest pose fix (the wheel odometry, at 50 Hz).
    pub(crate) fn fix(&self) -> Option<PoseFix> {
        self.fix
    }

    /// After the scenario: keeps answering the companion (the robot standing, its sensors
    /// silent) until it has sent nothing for `quiet` or `max` passes, so that its own
    /// stop (zero setpoints, Hold, disarm) completes; returns the autopilot's custom
    /// mode and armed state at the end.
    pub fn linger(&mut self, max: Duration, quiet: Duration) -> Result<(u32, bool), SimError> {
        let end = Instant::now() + max;
        let pose = self.fix.map_or(Pose2::new(0.0, 0.0, 0.0), |f| f.pose);
        let mut t = self.t_us;
        while Instant::now() < end && self.heard.is_some_and(|h| h.elapsed() < quiet) {
            t += 5_000;
            self.exchange(t, false, pose)?;
        }
        Ok((self.ap.custom_mode(), self.ap.armed()))
    }

    /// Ticks that started more than 5 ms late, and the worst lag.
    pub fn late(&self) -> (u64, Duration) {
        self.late
    }
}

fn is_wait(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut | io::ErrorKind::Interrupted
    )
}

/// How to serve a scenario.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// Where the simulated autopilot listens for the companion (PX4 SITL: 14580).
    pub mavlink: SocketAddr,
    /// How long to wait for the companion and the sensor consumers before starting.
    pub wait: Duration,
    /// The seed of every random draw.
    pub seed: u64,
    /// After the scenario, how long the autopilot may keep answering the companion
    /// (until it has been silent for 1 s) so that its stop completes.
    pub linger: Duration,
}

/// What the served autopilot was left in once the companion went quiet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Afterwards {
    /// The autopilot's custom mode at the end (PX4: main mode in byte 2, sub mode in
    /// byte 3; AUTO.LOITER is 0x0304_0000).
    pub custom_mode: u32,
    /// Whether it was still armed.
    pub armed: bool,
}

/// Runs `scn` in real time as a live sensor source: waits for a companion on
/// `opts.mavlink` and for `sink`'s consumers, then serves sensors and MAVLink until the
/// scenario ends; writes the usual files into `dir` when given. The last link event
/// says how many ticks started late (rendering slower than real time). `done` gets the
/// outcome when the scenario is over (its files written), before the autopilot lingers
/// for the companion's stop (see [`ServedAutopilot::linger`]).
pub fn run_served(
    scn: &Scenario,
    opts: &ServeOptions,
    sink: &mut dyn SensorSink,
    dir: Option<&Path>,
    done: &mut dyn FnMut(&RunOutcome),
) -> Result<(RunOutcome, Afterwards), SimError> {
    let mut ap = ServedAutopilot::bind(opts.mavlink, SimFirmware::Px4Rover)?;
    ap.wait_for_companion(opts.wait)?;
    sink.prepare(&harness::SENSOR_TOPICS, opts.wait)
        .map_err(|e| SimError::Link(format!("sensor consumers: {e}")))?;
    let mut slot = Some(ap);
    let out = harness::run_served_with(scn, opts.seed, &mut slot, sink, dir)?;
    done(&out);
    let (custom_mode, armed) = match slot.as_mut() {
        Some(ap) => ap.linger(opts.linger, Duration::from_secs(1))?,
        None => {
            return Err(SimError::Link(
                "the served autopilot was not handed back".into(),
            ));
        }
    };
    Ok((out, Afterwards { custom_mode, armed }))
}

/// Like [`run_served`], with a simulated ROS base driver ([`RosBase`]) fed by `source`
/// in place of the simulated PX4: the companion (`subtrack run` with `[autopilot] kind =
/// "ros2-cmd-vel"`) drives the vehicle with Twists. Starts once `sink`'s consumers are
/// ready; after the scenario the base keeps listening until no Twist came for 1 s (or
/// `opts.linger` passes), so that the companion's stop is seen; returns what the base saw.
pub fn run_served_base(
    scn: &Scenario,
    opts: &ServeOptions,
    source: Box<dyn TwistSource>,
    sink: &mut dyn SensorSink,
    dir: Option<&Path>,
    done: &mut dyn FnMut(&RunOutcome),
) -> Result<(RunOutcome, BaseReport), SimError> {
    let ap = ServedAutopilot::ros_base(source)?;
    sink.prepare(&harness::SENSOR_TOPICS, opts.wait)
        .map_err(|e| SimError::Link(format!("sensor consumers: {e}")))?;
    let mut slot = Some(ap);
    let out = harness::run_served_with(scn, opts.seed, &mut slot, sink, dir)?;
    done(&out);
    let lost = || SimError::Link("the served base was not handed back".into());
    let ap = slot.as_mut().ok_or_else(lost)?;
    ap.linger(opts.linger, Duration::from_secs(1))?;
    let report = ap.base_report().ok_or_else(lost)?;
    Ok((out, report))
}
