//! The link state machine: what to send to the autopilot and when, and what its messages
//! mean for subtrack.
//!
//! ```text
//!                 autopilot HEARTBEAT                start_streaming()
//!  Disconnected ───────────────────────▶ Connected ───────────────────▶ Streaming
//!       ▲   ▲                              │   ▲        stop_streaming()   │   ▲
//!       │   └──── heartbeat lost ──────────┘   └───────────────────────────┤   │
//!       │                                                                  │   │ mode left
//!       │                        HEARTBEAT shows OFFBOARD (after           ▼   │ OFFBOARD
//!       └──────── heartbeat lost ──────────── Offboard ◀── request_offboard() ─┘
//! ```
//!
//! The machine never reads a clock: every entry point takes the time `t` in microseconds
//! on one monotonic clock chosen by the caller. [`Link::handle_frame`] feeds it incoming
//! frames; [`Link::poll`] returns the messages due now and the events that happened.
//! Transitions the caller asks for return a typed [`TransitionError`] when they are not
//! allowed from the current state, leaving the link unchanged.

use heapless::{Deque, Vec};
use mavlink::dialects::common::{
    COMMAND_LONG_DATA, HEARTBEAT_DATA, MavAutopilot, MavCmd, MavFrame, MavMessage, MavModeFlag,
    MavResult, MavSeverity, MavState, MavType, PARAM_VALUE_DATA,
};
use subtrack_core::{Pose2, TimeUs};

use crate::convert::{
    Limits, Sanitized, VelocityCommand, ned_to_world, position_setpoint, sanitize_position,
    sanitize_velocity, yaw_from_quaternion,
};
use crate::params::{self, GAIN_PARAMS, GAIN_REQUEST_ATTEMPTS, GainReads, GainStep};
use crate::profile::{AutopilotKind, Profile};
use crate::px4::Px4Mode;
use crate::signing::{SignatureCheck, SigningConfig};
use crate::wire::Frame;

/// The slowest setpoint stream the link accepts (PX4 needs more than 2 Hz; we insist on 10).
pub const MAX_SETPOINT_PERIOD_US: u64 = 100_000;
/// The shortest setpoint stream before asking for OFFBOARD (PX4 wants about one second).
pub const MIN_OFFBOARD_LEAD_US: u64 = 1_000_000;
/// Most messages one [`Link::poll`] can return.
pub const MAX_POLL_MESSAGES: usize = 4;
/// Events kept between polls; older ones are dropped (and counted) when it overflows.
pub const EVENT_QUEUE: usize = 16;
/// Longest wait between retries of a command the autopilot refused for now.
pub const MAX_BACKOFF_US: u64 = 8_000_000;
/// Telemetry interval asked of an ArduPilot (`SET_MESSAGE_INTERVAL`): 30 Hz for
/// LOCAL_POSITION_NED and ATTITUDE, whose default stream is 1 Hz.
pub const ARDUPILOT_TELEMETRY_INTERVAL_US: u64 = 33_333;
/// How often the telemetry-interval requests are repeated while connected (an ArduPilot
/// that rebooted forgets them).
pub const TELEMETRY_REQUEST_PERIOD_US: u64 = 5_000_000;
/// A step back in the autopilot's boot clock larger than this means it rebooted.
pub const REBOOT_CLOCK_STEP_US: u64 = 1_000_000;

/// Everything the link needs to know up front.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkConfig {
    /// Our system id (usually the autopilot's, as PX4 expects for a companion computer).
    pub system_id: u8,
    /// Our component id (191, `MAV_COMP_ID_ONBOARD_COMPUTER`).
    pub component_id: u8,
    /// The autopilot's system id; messages from any other system are ignored.
    pub autopilot_system_id: u8,
    /// The autopilot's component id (1, `MAV_COMP_ID_AUTOPILOT1`).
    pub autopilot_component_id: u8,
    /// Period of our HEARTBEAT (1 s).
    pub heartbeat_period_us: u64,
    /// Period of the setpoint stream; at most [`MAX_SETPOINT_PERIOD_US`] (≥ 10 Hz).
    pub setpoint_period_us: u64,
    /// Autopilot silence (no frame from it at all) after which the link reports it lost
    /// and stops commanding motion. Any frame counts, not only HEARTBEAT: PX4 streams
    /// ODOMETRY at 30 Hz or more, so on a lossy radio one lost 1 Hz heartbeat is not
    /// mistaken for a dead autopilot.
    pub heartbeat_timeout_us: u64,
    /// Longest wait for a HEARTBEAT while other frames still arrive: past it the mode
    /// and armed state the link acts on are too old to trust, and the autopilot counts
    /// as lost all the same (default 5 s: four 1 Hz heartbeats lost in a row).
    pub heartbeat_stale_us: u64,
    /// Perception age beyond which the link sends a zero-velocity hold instead of the
    /// command (a perception time more than this far in the future counts as stale too).
    pub perception_timeout_us: u64,
    /// How long to stream setpoints before asking for OFFBOARD; at least [`MIN_OFFBOARD_LEAD_US`].
    pub offboard_lead_us: u64,
    /// Time to wait for a COMMAND_ACK before sending the command again.
    pub command_timeout_us: u64,
    /// How many times a command is sent before giving up.
    pub command_attempts: u8,
    /// Time to wait, after the mode change is acknowledged, for a HEARTBEAT showing OFFBOARD.
    pub mode_confirm_timeout_us: u64,
    /// Arm the vehicle after entering OFFBOARD. Off by default: arming is never implicit.
    pub arm: bool,
    /// Arm again after the autopilot rebooted. Off by default: a rebooted autopilot is
    /// never re-armed unless this is set.
    pub rearm_after_reboot: bool,
    /// Which firmware, and how the command is mapped onto what it obeys.
    pub profile: Profile,
    /// Bounds on what is sent.
    pub limits: Limits,
    /// MAVLink 2 signing, when the autopilot has a key installed.
    pub signing: Option<SigningConfig>,
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            system_id: 1,
            component_id: 191,
            autopilot_system_id: 1,
            autopilot_component_id: 1,
            heartbeat_period_us: 1_000_000,
            setpoint_period_us: 50_000,
            heartbeat_timeout_us: 1_500_000,
            heartbeat_stale_us: 5_000_000,
            perception_timeout_us: 500_000,
            offboard_lead_us: 1_000_000,
            command_timeout_us: 500_000,
            command_attempts: 5,
            mode_confirm_timeout_us: 3_000_000,
            arm: false,
            rearm_after_reboot: false,
            profile: Profile::default(),
            limits: Limits::default(),
            signing: None,
        }
    }
}

/// A configuration rule that was broken, by field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConfigError {
    /// `setpoint_period_us` is zero or slower than 10 Hz.
    SetpointRate,
    /// `heartbeat_period_us` is zero.
    HeartbeatPeriod,
    /// `offboard_lead_us` is shorter than one second.
    OffboardLead,
    /// `command_attempts` is zero or `command_timeout_us` is zero.
    CommandRetry,
    /// `heartbeat_timeout_us` or `perception_timeout_us` is zero.
    Timeout,
    /// Our (system, component) equals the autopilot's.
    SameIdentity,
    /// A limit is non-finite or not positive.
    Limits,
    /// The profile's gains are non-finite or not positive.
    Profile,
}

impl core::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Self::SetpointRate => "setpoint_period_us must be in 1..=100000 (at least 10 Hz)",
            Self::HeartbeatPeriod => "heartbeat_period_us must be positive",
            Self::OffboardLead => {
                "offboard_lead_us must be at least 1000000 (PX4 wants ~1 s of setpoints)"
            }
            Self::CommandRetry => "command_attempts and command_timeout_us must be positive",
            Self::Timeout => {
                "heartbeat_timeout_us and perception_timeout_us must be positive, heartbeat_stale_us at least heartbeat_timeout_us"
            }
            Self::SameIdentity => "our system/component id must differ from the autopilot's",
            Self::Limits => "limits must be finite and positive",
            Self::Profile => "the PX4 rover gains (RO_YAW_P, RO_YAW_RATE_LIM) must be finite and positive",
        })
    }
}

impl LinkConfig {
    /// Checks every rule documented on the fields.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.setpoint_period_us == 0 || self.setpoint_period_us > MAX_SETPOINT_PERIOD_US {
            return Err(ConfigError::SetpointRate);
        }
        if self.heartbeat_period_us == 0 {
            return Err(ConfigError::HeartbeatPeriod);
        }
        if self.offboard_lead_us < MIN_OFFBOARD_LEAD_US {
            return Err(ConfigError::OffboardLead);
        }
        if self.command_attempts == 0 || self.command_timeout_us == 0 {
            return Err(ConfigError::CommandRetry);
        }
        if self.heartbeat_timeout_us == 0
            || self.heartbeat_stale_us < self.heartbeat_timeout_us
            || self.perception_timeout_us == 0
            || self.mode_confirm_timeout_us == 0
        {
            return Err(ConfigError::Timeout);
        }
        if (self.system_id, self.component_id)
            == (self.autopilot_system_id, self.autopilot_component_id)
        {
            return Err(ConfigError::SameIdentity);
        }
        let l = self.limits;
        let ok = |x: f32| x.is_finite() && x > 0.0;
        if !(ok(l.max_speed) && ok(l.max_yaw_rate) && ok(l.max_position)) {
            return Err(ConfigError::Limits);
        }
        if !self.profile.is_valid() {
            return Err(ConfigError::Profile);
        }
        Ok(())
    }
}

/// Where the link stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkState {
    /// No autopilot heartbeat within the timeout: nothing but our heartbeat is sent.
    Disconnected,
    /// The autopilot is alive; no setpoints are sent.
    Connected,
    /// Setpoints stream at the configured rate; the autopilot is not (yet) in OFFBOARD.
    Streaming,
    /// Setpoints stream and the autopilot's heartbeat shows OFFBOARD.
    Offboard,
}

/// Why a requested transition was refused; the link is left as it was.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TransitionError {
    /// The transition needs a live autopilot.
    NotConnected,
    /// Setpoints are already streaming.
    AlreadyStreaming,
    /// The transition needs the setpoint stream running.
    NotStreaming,
    /// The autopilot is already in OFFBOARD.
    AlreadyOffboard,
    /// An OFFBOARD entry is already under way.
    EntryInProgress,
    /// The autopilot's heartbeat names another firmware than the configured profile.
    WrongFirmware,
}

impl core::fmt::Display for TransitionError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(match self {
            Self::NotConnected => "no heartbeat from the autopilot",
            Self::AlreadyStreaming => "setpoints are already streaming",
            Self::NotStreaming => "setpoints are not streaming",
            Self::AlreadyOffboard => "the autopilot is already in OFFBOARD",
            Self::EntryInProgress => "an OFFBOARD entry is already under way",
            Self::WrongFirmware => {
                "the autopilot's firmware does not match the configured [autopilot] kind"
            }
        })
    }
}

/// The commands the link sends to the autopilot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Px4Command {
    /// `MAV_CMD_DO_SET_MODE` to the profile's drive mode (PX4's OFFBOARD, ArduPilot's
    /// GUIDED).
    SetOffboard,
    /// `MAV_CMD_COMPONENT_ARM_DISARM` with param1 = 1.
    Arm,
}

impl Px4Command {
    /// The MAVLink command id.
    pub fn mav_cmd(self) -> MavCmd {
        match self {
            Self::SetOffboard => MavCmd::MAV_CMD_DO_SET_MODE,
            Self::Arm => MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        }
    }
}

/// Something the caller should know about; returned by [`Link::poll`].
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// First heartbeat from the autopilot (Disconnected → Connected).
    Connected {
        /// Autopilot firmware family.
        autopilot: MavAutopilot,
        /// Vehicle type.
        vehicle: MavType,
    },
    /// The autopilot fell silent for longer than `heartbeat_timeout_us`, or sent no
    /// HEARTBEAT for longer than `heartbeat_stale_us` (→ Disconnected); motion
    /// commands stopped.
    HeartbeatLost {
        /// Time since the last frame from the autopilot.
        silent_us: u64,
        /// Time since its last HEARTBEAT.
        heartbeat_age_us: u64,
    },
    /// Setpoints began streaming (Connected → Streaming).
    StreamingStarted,
    /// Setpoints stopped (→ Connected), at the caller's request.
    StreamingStopped,
    /// A command went out (first send or a retry).
    CommandSent {
        /// Which command.
        command: Px4Command,
        /// 1 for the first send.
        attempt: u8,
    },
    /// The autopilot accepted a command.
    CommandAccepted {
        /// Which command.
        command: Px4Command,
    },
    /// The autopilot refused a command for now (`TEMPORARILY_REJECTED`, or `DENIED` for
    /// the mode change); the link sends it again after `retry_in_us`, doubling the wait
    /// up to [`MAX_BACKOFF_US`].
    CommandRetrying {
        /// Which command.
        command: Px4Command,
        /// The autopilot's answer.
        result: MavResult,
        /// Wait before the next attempt.
        retry_in_us: u64,
    },
    /// The autopilot refused a command; the OFFBOARD entry is abandoned.
    CommandRefused {
        /// Which command.
        command: Px4Command,
        /// The autopilot's answer.
        result: MavResult,
    },
    /// No acknowledgement after every attempt; the OFFBOARD entry is abandoned.
    CommandTimedOut {
        /// Which command.
        command: Px4Command,
        /// How many times it was sent.
        attempts: u8,
    },
    /// The mode change was acknowledged but no heartbeat showed OFFBOARD in time.
    OffboardNotConfirmed,
    /// The autopilot's heartbeat shows OFFBOARD (→ Offboard).
    OffboardEntered,
    /// The heartbeat names another firmware than the configured profile: the link will
    /// not stream setpoints to it.
    FirmwareMismatch {
        /// The firmware the profile is written for.
        expected: MavAutopilot,
        /// The firmware the heartbeat names.
        found: MavAutopilot,
    },
    /// The autopilot's boot clock went back: it rebooted. Any entry under way stops, and
    /// it is not armed again unless `rearm_after_reboot` is set.
    AutopilotRebooted {
        /// Its boot clock before, µs.
        before_us: u64,
        /// Its boot clock now, µs.
        now_us: u64,
    },
    /// The mode change was accepted but arming was skipped: the autopilot rebooted and
    /// `rearm_after_reboot` is off.
    ArmSkippedAfterReboot,
    /// `ODOMETRY.reset_counter` changed: the autopilot's estimator reset, so its local
    /// frame (and the pose the link reports) may have jumped. Whoever keeps world-frame
    /// state (the person's track) must re-anchor it.
    OdometryReset {
        /// The counter before.
        from: u8,
        /// The counter now.
        to: u8,
    },
    /// The autopilot left OFFBOARD (pilot, failsafe); the link does not re-enter by itself.
    OffboardLeft {
        /// The mode it is in now.
        mode: Px4Mode,
    },
    /// The armed flag in the autopilot's heartbeat changed.
    ArmedChanged {
        /// Armed now.
        armed: bool,
    },
    /// The perception timestamp got older than the limit: setpoints are now a zero-velocity hold.
    PerceptionStale {
        /// Age of the newest perception, or `None` when there was never a command.
        age_us: Option<u64>,
    },
    /// A fresh command arrived after a stale period: setpoints follow it again.
    PerceptionFresh,
    /// The PX4 rover answered a gain read (`RO_YAW_P`, `RO_YAW_RATE_LIM`): the heading
    /// lead uses its value from now on (when usable). Values in PX4's units.
    GainRead {
        /// The parameter.
        name: &'static str,
        /// The autopilot's value.
        value: f32,
        /// The value the config gave.
        configured: f32,
        /// Finite and positive, so taken; otherwise the config's value stays.
        used: bool,
    },
    /// The PX4 rover never answered a gain read: the config's value stays.
    GainUnanswered {
        /// The parameter.
        name: &'static str,
        /// Requests sent.
        attempts: u8,
        /// The config's value, in PX4's units.
        configured: f32,
    },
    /// A `STATUSTEXT` from the autopilot (logged by the caller).
    StatusText {
        /// Severity.
        severity: MavSeverity,
        /// The text, NUL-padded.
        text: [u8; 50],
    },
}

impl core::fmt::Display for Event {
    /// One line for the log, saying what happened and what the link does about it.
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Connected { autopilot, vehicle } => {
                write!(f, "autopilot connected: {autopilot:?}, {vehicle:?}")
            }
            Self::HeartbeatLost {
                silent_us,
                heartbeat_age_us,
            } => write!(
                f,
                "autopilot lost ({} ms silent, last heartbeat {} ms ago): motion commands stopped",
                silent_us / 1000,
                heartbeat_age_us / 1000
            ),
            Self::StreamingStarted => f.write_str("setpoint stream started"),
            Self::StreamingStopped => f.write_str("setpoint stream stopped"),
            Self::CommandSent { command, attempt } => {
                write!(f, "{command:?} sent (attempt {attempt})")
            }
            Self::CommandAccepted { command } => write!(f, "{command:?} accepted"),
            Self::CommandRetrying {
                command,
                result,
                retry_in_us,
            } => write!(
                f,
                "{command:?} refused for now: {result:?}; retrying in {} ms",
                retry_in_us / 1000
            ),
            Self::FirmwareMismatch { expected, found } => write!(
                f,
                "autopilot firmware {found:?} does not match the profile ({expected:?}): not streaming"
            ),
            Self::AutopilotRebooted { before_us, now_us } => write!(
                f,
                "autopilot rebooted (boot clock {} ms -> {} ms)",
                before_us / 1000,
                now_us / 1000
            ),
            Self::GainRead {
                name,
                value,
                configured,
                used: true,
            } => write!(
                f,
                "autopilot {name} = {value} (config {configured}): the heading lead uses the autopilot's"
            ),
            Self::GainRead {
                name,
                value,
                configured,
                used: false,
            } => write!(
                f,
                "autopilot {name} = {value} is unusable: the heading lead keeps the config's {configured}"
            ),
            Self::GainUnanswered {
                name,
                attempts,
                configured,
            } => write!(
                f,
                "autopilot did not answer {name} after {attempts} requests: the heading lead keeps the config's {configured}"
            ),
            Self::OdometryReset { from, to } => write!(
                f,
                "autopilot odometry reset (reset_counter {from} -> {to}): the world frame moved"
            ),
            Self::ArmSkippedAfterReboot => {
                f.write_str("not arming: the autopilot rebooted and rearm_after_reboot is off")
            }
            Self::CommandRefused { command, result } => {
                write!(
                    f,
                    "{command:?} REFUSED by the autopilot: {result:?}; OFFBOARD entry abandoned"
                )
            }
            Self::CommandTimedOut { command, attempts } => write!(
                f,
                "{command:?} not acknowledged after {attempts} attempts; OFFBOARD entry abandoned"
            ),
            Self::OffboardNotConfirmed => {
                f.write_str("mode change acknowledged but the heartbeat never showed OFFBOARD")
            }
            Self::OffboardEntered => f.write_str("autopilot in OFFBOARD"),
            Self::OffboardLeft { mode } => write!(
                f,
                "autopilot left OFFBOARD for {} (no automatic re-entry)",
                mode.name()
            ),
            Self::ArmedChanged { armed } => f.write_str(if *armed {
                "vehicle armed"
            } else {
                "vehicle disarmed"
            }),
            Self::PerceptionStale { age_us: Some(a) } => {
                write!(
                    f,
                    "perception stale ({} ms old): holding at zero velocity",
                    a / 1000
                )
            }
            Self::PerceptionStale { age_us: None } => {
                f.write_str("no command yet: holding at zero velocity")
            }
            Self::PerceptionFresh => f.write_str("perception fresh again: following commands"),
            Self::StatusText { severity, text } => {
                let end = text.iter().position(|&c| c == 0).unwrap_or(text.len());
                let msg = core::str::from_utf8(&text[..end]).unwrap_or("(not UTF-8)");
                write!(f, "autopilot says ({severity:?}): {msg}")
            }
        }
    }
}

/// What one [`Link::poll`] produced.
#[derive(Debug, Default)]
pub struct Poll {
    /// Messages to send now, in order.
    pub messages: Vec<MavMessage, MAX_POLL_MESSAGES>,
    /// Events since the last poll, oldest first.
    pub events: Vec<Event, EVENT_QUEUE>,
}

/// Why [`Link::handle_frame`] did not act on a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ignored {
    /// Not from the configured autopilot system/component.
    Foreign,
    /// Signing is required and the frame was unsigned.
    Unsigned,
    /// Signing is required and the signature did not match.
    BadSignature,
    /// Signing is required and the frame replayed an old timestamp.
    Replayed,
    /// A message type the link does not use.
    NotUsed,
    /// A used message with unusable content (NaN pose, unknown frame, unrelated ack).
    Invalid,
}

/// The autopilot as its latest heartbeat describes it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AutopilotStatus {
    /// Firmware family (PX4 is `MAV_AUTOPILOT_PX4`).
    pub autopilot: MavAutopilot,
    /// Vehicle type.
    pub vehicle: MavType,
    /// PX4 mode decoded from `custom_mode` (meaningful when the custom-mode flag is set).
    pub mode: Px4Mode,
    /// Raw `custom_mode`.
    pub custom_mode: u32,
    /// Raw `base_mode`.
    pub base_mode: MavModeFlag,
    /// Armed flag.
    pub armed: bool,
    /// System status.
    pub system_status: MavState,
    /// Link time of that heartbeat.
    pub at_us: TimeUs,
}

/// Where the latest pose came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseSource {
    /// `ODOMETRY`.
    Odometry,
    /// `LOCAL_POSITION_NED` with the yaw of the latest `ATTITUDE`.
    LocalPositionAttitude,
}

/// The robot's pose in the core's world frame, with its provenance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseFix {
    /// The pose.
    pub pose: Pose2,
    /// Link time it arrived.
    pub at_us: TimeUs,
    /// Which message(s) it came from.
    pub source: PoseSource,
}

/// Counters over the link's life.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// HEARTBEATs sent.
    pub heartbeats_sent: u64,
    /// Setpoints sent (commands and holds).
    pub setpoints_sent: u64,
    /// Setpoints that were zero-velocity holds.
    pub holds_sent: u64,
    /// COMMAND_LONGs sent (with retries).
    pub commands_sent: u64,
    /// Frames from other systems/components, ignored.
    pub foreign: u64,
    /// Frames rejected for missing, bad or replayed signatures.
    pub signature_rejected: u64,
    /// Autopilot messages with unusable content.
    pub invalid: u64,
    /// Command fields that were non-finite, replaced by the hold value.
    pub non_finite_fields: u64,
    /// Command fields clamped to their limit.
    pub clamped_fields: u64,
    /// Events dropped because the queue was full.
    pub events_dropped: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Setpoint {
    Velocity(VelocityCommand),
    Position(Pose2),
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Entry {
    /// No OFFBOARD entry wanted.
    Idle,
    /// Waiting for the stream to have run long enough.
    Lead,
    /// A command is out, waiting for its ack.
    Command {
        command: Px4Command,
        attempt: u8,
        sent_at: TimeUs,
        /// Refusals for now so far (sets the back-off).
        refusals: u8,
    },
    /// Refused for now; sent again at `until`.
    Backoff {
        command: Px4Command,
        until: TimeUs,
        refusals: u8,
    },
    /// Acknowledged; waiting for the heartbeat to show OFFBOARD.
    AwaitMode { since: TimeUs },
}

/// Odometry newer than this keeps LOCAL_POSITION_NED from overriding it.
const ODOMETRY_PREFERRED_US: u64 = 1_000_000;
/// ATTITUDE older than this is not combined with LOCAL_POSITION_NED.
const ATTITUDE_MAX_AGE_US: u64 = 500_000;

/// The MAVLink link to one PX4 autopilot.
#[derive(Debug)]
pub struct Link {
    cfg: LinkConfig,
    state: LinkState,
    autopilot: Option<AutopilotStatus>,
    next_heartbeat: TimeUs,
    next_setpoint: TimeUs,
    streaming_since: TimeUs,
    entry: Entry,
    setpoint: Option<(Setpoint, TimeUs)>,
    stale: bool,
    pose: Option<PoseFix>,
    last_odometry: Option<TimeUs>,
    /// Link time of the latest frame from the autopilot, of any kind.
    last_heard: TimeUs,
    attitude_yaw: Option<(f32, TimeUs)>,
    events: Deque<Event, EVENT_QUEUE>,
    stats: LinkStats,
    /// The autopilot's boot clock as ODOMETRY.time_usec and as the `time_boot_ms` of
    /// ATTITUDE / LOCAL_POSITION_NED last showed it (two clocks: a sender may fill
    /// ODOMETRY with UNIX time).
    boot_clock: [Option<u64>; 2],
    /// The autopilot rebooted during this link's life.
    rebooted: bool,
    /// When the next SET_MESSAGE_INTERVAL requests go out (ArduPilot), and whether the
    /// second of the pair is still due.
    next_telemetry_request: TimeUs,
    attitude_request_due: bool,
    /// The latest `ODOMETRY.reset_counter`.
    reset_counter: Option<u8>,
    /// Reading the PX4 rover's yaw gains from the autopilot (module `params`).
    gain_reads: GainReads,
}

impl Link {
    /// A link in `Disconnected`, after checking `cfg`.
    pub fn new(cfg: LinkConfig) -> Result<Self, ConfigError> {
        cfg.validate()?;
        Ok(Self {
            cfg,
            state: LinkState::Disconnected,
            autopilot: None,
            next_heartbeat: 0,
            next_setpoint: 0,
            streaming_since: 0,
            entry: Entry::Idle,
            setpoint: None,
            stale: false,
            pose: None,
            last_odometry: None,
            last_heard: 0,
            attitude_yaw: None,
            events: Deque::new(),
            stats: LinkStats::default(),
            boot_clock: [None; 2],
            rebooted: false,
            next_telemetry_request: 0,
            attitude_request_due: false,
            reset_counter: None,
            gain_reads: GainReads::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &LinkConfig {
        &self.cfg
    }
    /// The current state.
    pub fn state(&self) -> LinkState {
        self.state
    }
    /// The autopilot's latest heartbeat, if any was ever received.
    pub fn autopilot(&self) -> Option<&AutopilotStatus> {
        self.autopilot.as_ref()
    }
    /// The latest robot pose from the autopilot.
    pub fn pose(&self) -> Option<PoseFix> {
        self.pose
    }
    /// Counters.
    pub fn stats(&self) -> LinkStats {
        self.stats
    }
    /// True while an OFFBOARD entry (stream lead, commands, confirmation) is under way.
    pub fn entry_in_progress(&self) -> bool {
        self.entry != Entry::Idle
    }

    fn push_event(&mut self, e: Event) {
        if self.events.is_full() {
            self.events.pop_front();
            self.stats.events_dropped += 1;
        }
        // Cannot fail: there is room now.
        let _ = self.events.push_back(e);
    }

    fn count(&mut self, s: Sanitized) -> Sanitized {
        self.stats.non_finite_fields += u64::from(s.non_finite);
        self.stats.clamped_fields += u64::from(s.clamped);
        s
    }

    /// Sets the velocity command (core body frame) and the timestamp of the perception it
    /// was computed from. Non-finite fields become 0 and excess values are clamped; the
    /// returned [`Sanitized`] says what changed (also counted in [`LinkStats`]).
    pub fn set_velocity(&mut self, cmd: VelocityCommand, perception_us: TimeUs) -> Sanitized {
        let (c, s) = sanitize_velocity(cmd, &self.cfg.limits);
        self.setpoint = Some((Setpoint::Velocity(c), perception_us));
        self.count(s)
    }

    /// Sets a world-frame position setpoint (for autopilots that prefer position control)
    /// and its perception timestamp. A non-finite coordinate leaves a zero-velocity hold
    /// in its place.
    pub fn set_position(&mut self, pose: Pose2, perception_us: TimeUs) -> Sanitized {
        let (p, s) = sanitize_position(pose, &self.cfg.limits);
        self.setpoint = Some((
            p.map_or(
                Setpoint::Velocity(VelocityCommand::default()),
                Setpoint::Position,
            ),
            perception_us,
        ));
        self.count(s)
    }

    /// Connected → Streaming: begin the setpoint stream (holds until a fresh command).
    pub fn start_streaming(&mut self, t: TimeUs) -> Result<(), TransitionError> {
        match self.state {
            LinkState::Disconnected => Err(TransitionError::NotConnected),
            LinkState::Streaming | LinkState::Offboard => Err(TransitionError::AlreadyStreaming),
            LinkState::Connected if !self.firmware_matches() => Err(TransitionError::WrongFirmware),
            LinkState::Connected => {
                self.state = if self.autopilot_in_offboard() {
                    LinkState::Offboard
                } else {
                    LinkState::Streaming
                };
                self.streaming_since = t;
                self.next_setpoint = t;
                self.push_event(Event::StreamingStarted);
                if self.state == LinkState::Offboard {
                    self.push_event(Event::OffboardEntered);
                }
                Ok(())
            }
        }
    }

    /// Streaming/Offboard → Connected: stop sending setpoints. In OFFBOARD, PX4 then
    /// applies its offboard-loss failsafe after `COM_OF_LOSS_T`.
    pub fn stop_streaming(&mut self) -> Result<(), TransitionError> {
        match self.state {
            LinkState::Disconnected => Err(TransitionError::NotConnected),
            LinkState::Connected => Err(TransitionError::NotStreaming),
            LinkState::Streaming | LinkState::Offboard => {
                self.state = LinkState::Connected;
                self.entry = Entry::Idle;
                self.push_event(Event::StreamingStopped);
                Ok(())
            }
        }
    }

    /// Streaming → Offboard: once setpoints have streamed for `offboard_lead_us`, send
    /// `MAV_CMD_DO_SET_MODE` (OFFBOARD), then — only if `arm` is configured —
    /// `MAV_CMD_COMPONENT_ARM_DISARM`, each retried until acknowledged.
    pub fn request_offboard(&mut self) -> Result<(), TransitionError> {
        match (self.state, self.entry) {
            (LinkState::Disconnected, _) => Err(TransitionError::NotConnected),
            (LinkState::Connected, _) => Err(TransitionError::NotStreaming),
            (LinkState::Offboard, _) => Err(TransitionError::AlreadyOffboard),
            (LinkState::Streaming, Entry::Idle) => {
                self.entry = Entry::Lead;
                Ok(())
            }
            (LinkState::Streaming, _) => Err(TransitionError::EntryInProgress),
        }
    }

    /// True when the autopilot's heartbeat names the profile's firmware.
    pub fn firmware_matches(&self) -> bool {
        self.autopilot
            .is_some_and(|a| a.autopilot == self.cfg.profile.kind.firmware())
    }

    /// True when the autopilot rebooted during this link's life.
    pub fn autopilot_rebooted(&self) -> bool {
        self.rebooted
    }

    fn autopilot_in_offboard(&self) -> bool {
        let kind = self.cfg.profile.kind;
        self.autopilot.is_some_and(|a| {
            kind.in_drive_mode(a.custom_mode)
                && a.base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        })
    }

    fn autopilot_armed(&self) -> bool {
        self.autopilot.is_some_and(|a| a.armed)
    }

    /// Acts on one incoming frame; returns why it was ignored, if it was.
    pub fn handle_frame(&mut self, t: TimeUs, frame: &Frame) -> Result<(), Ignored> {
        if let Some(sig) = self.cfg.signing
            && sig.require_signed_incoming
        {
            let reason = match frame.signature {
                SignatureCheck::Valid => None,
                SignatureCheck::Unsigned => Some(Ignored::Unsigned),
                SignatureCheck::BadSignature => Some(Ignored::BadSignature),
                SignatureCheck::Replayed => Some(Ignored::Replayed),
            };
            if let Some(r) = reason {
                self.stats.signature_rejected += 1;
                return Err(r);
            }
        }
        if (frame.system_id, frame.component_id)
            != (
                self.cfg.autopilot_system_id,
                self.cfg.autopilot_component_id,
            )
        {
            self.stats.foreign += 1;
            return Err(Ignored::Foreign);
        }
        self.last_heard = self.last_heard.max(t);
        if let MavMessage::ODOMETRY(_) = frame.message {
            let to = frame.extensions[0];
            match self.reset_counter.replace(to) {
                Some(from) if from != to => self.push_event(Event::OdometryReset { from, to }),
                _ => {}
            }
        }
        let r = self.handle_message(t, &frame.message);
        if r == Err(Ignored::Invalid) {
            self.stats.invalid += 1;
        }
        r
    }

    /// Acts on a message already known to come from the autopilot (and, with signing,
    /// correctly signed). [`Link::handle_frame`] is the checked entry point.
    fn handle_message(&mut self, t: TimeUs, msg: &MavMessage) -> Result<(), Ignored> {
        match msg {
            MavMessage::HEARTBEAT(hb) => {
                self.on_heartbeat(t, hb);
                Ok(())
            }
            MavMessage::COMMAND_ACK(ack) => self.on_ack(t, ack.command, ack.result),
            MavMessage::ODOMETRY(o) => {
                let frame_ok = matches!(
                    o.frame_id,
                    MavFrame::MAV_FRAME_LOCAL_NED | MavFrame::MAV_FRAME_LOCAL_FRD
                );
                self.boot_clock(0, o.time_usec);
                let yaw = yaw_from_quaternion(o.q);
                if !(frame_ok && o.x.is_finite() && o.y.is_finite() && yaw.is_finite()) {
                    return Err(Ignored::Invalid);
                }
                self.pose = Some(PoseFix {
                    pose: ned_to_world(o.x, o.y, yaw),
                    at_us: t,
                    source: PoseSource::Odometry,
                });
                self.last_odometry = Some(t);
                Ok(())
            }
            MavMessage::ATTITUDE(a) => {
                self.boot_clock(1, u64::from(a.time_boot_ms) * 1000);
                if !a.yaw.is_finite() {
                    return Err(Ignored::Invalid);
                }
                self.attitude_yaw = Some((a.yaw, t));
                Ok(())
            }
            MavMessage::LOCAL_POSITION_NED(p) => {
                self.boot_clock(1, u64::from(p.time_boot_ms) * 1000);
                if self
                    .last_odometry
                    .is_some_and(|o| t.saturating_sub(o) < ODOMETRY_PREFERRED_US)
                {
                    return Ok(()); // ODOMETRY is the better source while it flows.
                }
                let Some((yaw, at)) = self.attitude_yaw else {
                    return Err(Ignored::Invalid);
                };
                if t.saturating_sub(at) > ATTITUDE_MAX_AGE_US
                    || !(p.x.is_finite() && p.y.is_finite())
                {
                    return Err(Ignored::Invalid);
                }
                self.pose = Some(PoseFix {
                    pose: ned_to_world(p.x, p.y, yaw),
                    at_us: t,
                    source: PoseSource::LocalPositionAttitude,
                });
                Ok(())
            }
            MavMessage::PARAM_VALUE(p) => self.on_param_value(p),
            MavMessage::STATUSTEXT(s) => {
                let mut text = [0u8; 50];
                text.copy_from_slice(&s.text[..]);
                self.push_event(Event::StatusText {
                    severity: s.severity,
                    text,
                });
                Ok(())
            }
            _ => Err(Ignored::NotUsed),
        }
    }

    fn on_heartbeat(&mut self, t: TimeUs, hb: &HEARTBEAT_DATA) {
        let was_armed = self.autopilot_armed();
        let had = self.autopilot.is_some();
        self.autopilot = Some(AutopilotStatus {
            autopilot: hb.autopilot,
            vehicle: hb.mavtype,
            mode: Px4Mode::from_custom_mode(hb.custom_mode),
            custom_mode: hb.custom_mode,
            base_mode: hb.base_mode,
            armed: hb
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
            system_status: hb.system_status,
            at_us: t,
        });
        if self.state == LinkState::Disconnected {
            self.state = LinkState::Connected;
            self.push_event(Event::Connected {
                autopilot: hb.autopilot,
                vehicle: hb.mavtype,
            });
            self.next_telemetry_request = t;
            let expected = self.cfg.profile.kind.firmware();
            if hb.autopilot != expected {
                self.push_event(Event::FirmwareMismatch {
                    expected,
                    found: hb.autopilot,
                });
            }
        }
        let armed = self.autopilot_armed();
        if had && armed != was_armed {
            self.push_event(Event::ArmedChanged { armed });
        }
        let offboard = self.autopilot_in_offboard();
        match self.state {
            LinkState::Streaming if offboard => {
                // Entered OFFBOARD: ours after the ack, or a pilot switching to it.
                let arm_pending = matches!(
                    self.entry,
                    Entry::Command {
                        command: Px4Command::Arm,
                        ..
                    } | Entry::Backoff {
                        command: Px4Command::Arm,
                        ..
                    }
                );
                if !arm_pending {
                    self.entry = Entry::Idle;
                }
                self.state = LinkState::Offboard;
                self.push_event(Event::OffboardEntered);
            }
            LinkState::Offboard if !offboard => {
                self.state = LinkState::Streaming;
                self.entry = Entry::Idle;
                let mode = Px4Mode::from_custom_mode(hb.custom_mode);
                self.push_event(Event::OffboardLeft { mode });
            }
            _ => {}
        }
    }

    fn on_ack(&mut self, t: TimeUs, cmd: MavCmd, result: MavResult) -> Result<(), Ignored> {
        if cmd == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL {
            return Ok(()); // Telemetry rates: repeated anyway, nothing waits on the ack.
        }
        let Entry::Command {
            command,
            attempt,
            refusals,
            ..
        } = self.entry
        else {
            return Err(Ignored::Invalid);
        };
        if command.mav_cmd() != cmd {
            return Err(Ignored::Invalid);
        }
        match result {
            MavResult::MAV_RESULT_ACCEPTED => {
                self.push_event(Event::CommandAccepted { command });
                self.entry = self.after_accepted(t, command);
            }
            // Still working on it: give it another timeout before resending.
            MavResult::MAV_RESULT_IN_PROGRESS => {
                self.entry = Entry::Command {
                    command,
                    attempt,
                    sent_at: t,
                    refusals,
                }
            }
            // PX4 answers TEMPORARILY_REJECTED while, e.g., the setpoint stream is not yet
            // valid or arming checks still fail; a mode change DENIED now may be allowed
            // later (a pilot's switch, a failsafe clearing). Both are retried with a
            // doubling wait, never at the poll rate.
            MavResult::MAV_RESULT_TEMPORARILY_REJECTED | MavResult::MAV_RESULT_DENIED
                if result == MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                    || command == Px4Command::SetOffboard =>
            {
                let shift = u32::from(refusals.min(16));
                let retry_in_us = self
                    .cfg
                    .command_timeout_us
                    .saturating_mul(1 << shift)
                    .min(MAX_BACKOFF_US);
                self.entry = Entry::Backoff {
                    command,
                    until: t.saturating_add(retry_in_us),
                    refusals: refusals.saturating_add(1),
                };
                self.push_event(Event::CommandRetrying {
                    command,
                    result,
                    retry_in_us,
                });
            }
            _ => {
                self.entry = Entry::Idle;
                self.push_event(Event::CommandRefused { command, result });
            }
        }
        Ok(())
    }

    /// The entry step after `command` was accepted: arm (only if configured, and after a
    /// reboot only if re-arming is allowed), else wait for the mode to show.
    fn after_accepted(&mut self, t: TimeUs, command: Px4Command) -> Entry {
        let want_arm =
            command == Px4Command::SetOffboard && self.cfg.arm && !self.autopilot_armed();
        if want_arm && self.rebooted && !self.cfg.rearm_after_reboot {
            self.push_event(Event::ArmSkippedAfterReboot);
        } else if want_arm {
            return Entry::Command {
                command: Px4Command::Arm,
                attempt: 0,
                sent_at: t,
                refusals: 0,
            };
        }
        if self.state == LinkState::Offboard {
            Entry::Idle
        } else {
            Entry::AwaitMode { since: t }
        }
    }

    fn command_message(&self, command: Px4Command, attempt: u8) -> MavMessage {
        let (p1, p2) = match command {
            // param1: base mode with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED; param2: the
            // firmware's mode number (PX4 main mode 6, ArduPilot Rover GUIDED 15).
            Px4Command::SetOffboard => (
                f32::from(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits()),
                self.cfg.profile.kind.drive_mode_params().0,
            ),
            // param1: 1 = arm; param2: 0 = no force.
            Px4Command::Arm => (1.0, 0.0),
        };
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p1,
            param2: p2,
            param3: 0.0,
            param4: 0.0,
            param5: 0.0,
            param6: 0.0,
            param7: 0.0,
            command: command.mav_cmd(),
            target_system: self.cfg.autopilot_system_id,
            target_component: self.cfg.autopilot_component_id,
            confirmation: attempt.saturating_sub(1),
        })
    }

    /// `MAV_CMD_DO_SET_MODE` to the firmware's Hold (PX4 AUTO.LOITER, ArduPilot HOLD):
    /// what a companion sends when it stops driving. Built here so the ids and mode
    /// numbers are the link's; the caller sends it (`Bridge::send_message`) and
    /// confirms it from the heartbeat.
    pub fn hold_command(&self) -> MavMessage {
        let (p2, p3) = self.cfg.profile.kind.hold_mode_params();
        self.command_long(
            MavCmd::MAV_CMD_DO_SET_MODE,
            f32::from(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits()),
            p2,
            p3,
        )
    }

    /// `MAV_CMD_COMPONENT_ARM_DISARM` with param1 = 0 (disarm, not forced).
    pub fn disarm_command(&self) -> MavMessage {
        self.command_long(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 0.0, 0.0)
    }

    /// Makes the next [`Link::poll`] send the setpoint now instead of at its period's
    /// tick, so a fresh command leaves at once (the stream's period stays the upper
    /// bound between setpoints).
    pub fn setpoint_due_now(&mut self) {
        self.next_setpoint = 0;
    }

    fn command_long(&self, command: MavCmd, p1: f32, p2: f32, p3: f32) -> MavMessage {
        MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p1,
            param2: p2,
            param3: p3,
            param4: 0.0,
            param5: 0.0,
            param6: 0.0,
            param7: 0.0,
            command,
            target_system: self.cfg.autopilot_system_id,
            target_component: self.cfg.autopilot_component_id,
            confirmation: 0,
        })
    }

    /// Our HEARTBEAT, every field explicit (the crate's bitflag defaults are traps).
    pub fn heartbeat_message() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    fn setpoint_message(&mut self, t: TimeUs) -> MavMessage {
        let target = (
            self.cfg.autopilot_system_id,
            self.cfg.autopilot_component_id,
        );
        let ms = (t / 1000) as u32;
        // Fresh: no older than the limit. A timestamp more than the limit in the future
        // means the caller mixed clocks; it must not keep a command alive forever.
        let limit = self.cfg.perception_timeout_us;
        let fresh = self
            .setpoint
            .filter(|(_, p)| t.saturating_sub(*p) <= limit && *p <= t.saturating_add(limit));
        match (fresh, self.stale) {
            (None, false) => {
                self.stale = true;
                let age_us = self.setpoint.map(|(_, p)| t.saturating_sub(p));
                self.push_event(Event::PerceptionStale { age_us });
            }
            (Some(_), true) => {
                self.stale = false;
                self.push_event(Event::PerceptionFresh);
            }
            _ => {}
        }
        self.stats.setpoints_sent += 1;
        let period_s = self.cfg.setpoint_period_us as f32 * 1e-6;
        let profile = self.cfg.profile;
        let sp = match fresh {
            Some((Setpoint::Velocity(c), _)) => profile.setpoint(c, period_s, ms, target),
            Some((Setpoint::Position(p), _)) => position_setpoint(p, ms, target),
            None => {
                self.stats.holds_sent += 1;
                profile.setpoint(VelocityCommand::default(), period_s, ms, target)
            }
        };
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp)
    }

    /// Advances timers to `t`: returns the messages due (heartbeat, setpoint, command) and
    /// the events since the last poll. Call at least at the setpoint rate.
    pub fn poll(&mut self, t: TimeUs) -> Poll {
        let mut out = Poll::default();
        // Supervision first: a silent autopilot stops everything that commands motion.
        if self.state != LinkState::Disconnected
            && let Some(ap) = self.autopilot
        {
            // Every frame, heartbeats included, passes through `last_heard`.
            let silent_us = t.saturating_sub(self.last_heard);
            let heartbeat_age_us = t.saturating_sub(ap.at_us);
            if silent_us > self.cfg.heartbeat_timeout_us
                || heartbeat_age_us > self.cfg.heartbeat_stale_us
            {
                self.state = LinkState::Disconnected;
                self.entry = Entry::Idle;
                // A new connection reads the gains again (the autopilot may have rebooted
                // with other parameters).
                self.gain_reads = GainReads::default();
                self.push_event(Event::HeartbeatLost {
                    silent_us,
                    heartbeat_age_us,
                });
            }
        }
        if t >= self.next_heartbeat {
            let _ = out.messages.push(Self::heartbeat_message());
            self.stats.heartbeats_sent += 1;
            self.next_heartbeat = next_tick(self.next_heartbeat, self.cfg.heartbeat_period_us, t);
        }
        let streaming = matches!(self.state, LinkState::Streaming | LinkState::Offboard);
        if streaming && t >= self.next_setpoint {
            let m = self.setpoint_message(t);
            let _ = out.messages.push(m);
            self.next_setpoint = next_tick(self.next_setpoint, self.cfg.setpoint_period_us, t);
        }
        if streaming && let Some(m) = self.step_entry(t) {
            let _ = out.messages.push(m);
        }
        if let Some(m) = self.telemetry_request(t) {
            let _ = out.messages.push(m);
        }
        if let Some(m) = self.gain_request(t) {
            let _ = out.messages.push(m);
        }
        while let Some(e) = self.events.pop_front() {
            let _ = out.events.push(e);
        }
        out
    }

    fn step_entry(&mut self, t: TimeUs) -> Option<MavMessage> {
        match self.entry {
            Entry::Idle => None,
            Entry::Lead => {
                if t.saturating_sub(self.streaming_since) < self.cfg.offboard_lead_us {
                    return None;
                }
                if self.autopilot_in_offboard() {
                    self.entry = Entry::Idle;
                    return None;
                }
                self.send_command(t, Px4Command::SetOffboard, 1)
            }
            Entry::Backoff {
                command,
                until,
                refusals,
            } => {
                if t < until {
                    return None;
                }
                self.send_command_after(t, command, 1, refusals)
            }
            Entry::Command {
                command,
                attempt,
                sent_at,
                refusals,
            } => {
                if attempt == 0 {
                    return self.send_command_after(t, command, 1, refusals);
                }
                if t.saturating_sub(sent_at) < self.cfg.command_timeout_us {
                    return None;
                }
                if attempt >= self.cfg.command_attempts {
                    self.entry = Entry::Idle;
                    self.push_event(Event::CommandTimedOut {
                        command,
                        attempts: attempt,
                    });
                    return None;
                }
                self.send_command_after(t, command, attempt + 1, refusals)
            }
            Entry::AwaitMode { since } => {
                if self.state == LinkState::Offboard {
                    self.entry = Entry::Idle;
                } else if t.saturating_sub(since) > self.cfg.mode_confirm_timeout_us {
                    self.entry = Entry::Idle;
                    self.push_event(Event::OffboardNotConfirmed);
                }
                None
            }
        }
    }

    fn send_command(&mut self, t: TimeUs, command: Px4Command, attempt: u8) -> Option<MavMessage> {
        self.send_command_after(t, command, attempt, 0)
    }

    fn send_command_after(
        &mut self,
        t: TimeUs,
        command: Px4Command,
        attempt: u8,
        refusals: u8,
    ) -> Option<MavMessage> {
        self.entry = Entry::Command {
            command,
            attempt,
            sent_at: t,
            refusals,
        };
        self.stats.commands_sent += 1;
        self.push_event(Event::CommandSent { command, attempt });
        Some(self.command_message(command, attempt))
    }
}

impl Link {
    /// ArduPilot streams LOCAL_POSITION_NED and ATTITUDE at 1 Hz unless asked: while
    /// connected, `MAV_CMD_SET_MESSAGE_INTERVAL` for each, one per poll, every
    /// [`TELEMETRY_REQUEST_PERIOD_US`].
    fn telemetry_request(&mut self, t: TimeUs) -> Option<MavMessage> {
        if self.cfg.profile.kind != AutopilotKind::ArduPilotRover
            || self.state == LinkState::Disconnected
        {
            return None;
        }
        let id = if self.attitude_request_due {
            self.attitude_request_due = false;
            30 // ATTITUDE
        } else if t >= self.next_telemetry_request {
            self.next_telemetry_request = t.saturating_add(TELEMETRY_REQUEST_PERIOD_US);
            self.attitude_request_due = true;
            32 // LOCAL_POSITION_NED
        } else {
            return None;
        };
        self.stats.commands_sent += 1;
        Some(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: id as f32,
            param2: ARDUPILOT_TELEMETRY_INTERVAL_US as f32,
            param3: 0.0,
            param4: 0.0,
            param5: 0.0,
            param6: 0.0,
            param7: 0.0,
            command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            target_system: self.cfg.autopilot_system_id,
            target_component: self.cfg.autopilot_component_id,
            confirmation: 0,
        }))
    }

    /// The next `PARAM_REQUEST_READ` of the PX4 rover's yaw gains, while connected.
    fn gain_request(&mut self, t: TimeUs) -> Option<MavMessage> {
        if self.cfg.profile.kind != AutopilotKind::Px4Rover || self.state == LinkState::Disconnected
        {
            return None;
        }
        match self.gain_reads.due(t)? {
            GainStep::Request(i) => Some(params::request(
                i,
                self.cfg.autopilot_system_id,
                self.cfg.autopilot_component_id,
            )),
            GainStep::GaveUp(i) => {
                let configured = params::configured(&self.cfg.profile.px4_rover, i);
                self.push_event(Event::GainUnanswered {
                    name: GAIN_PARAMS[i],
                    attempts: GAIN_REQUEST_ATTEMPTS,
                    configured: params::in_px4_units(i, configured),
                });
                None
            }
        }
    }

    /// A `PARAM_VALUE`: one of the yaw gains asked for replaces the config's.
    fn on_param_value(&mut self, p: &PARAM_VALUE_DATA) -> Result<(), Ignored> {
        if self.cfg.profile.kind != AutopilotKind::Px4Rover {
            return Err(Ignored::NotUsed);
        }
        let i = self.gain_reads.answered(p).ok_or(Ignored::NotUsed)?;
        let gains = &mut self.cfg.profile.px4_rover;
        let configured = params::in_px4_units(i, params::configured(gains, i));
        let used = params::apply(gains, i, p.param_value);
        self.push_event(Event::GainRead {
            name: GAIN_PARAMS[i],
            value: p.param_value,
            configured,
            used,
        });
        Ok(())
    }

    /// Tracks the autopilot's boot clock (`which`: 0 ODOMETRY, 1 `time_boot_ms`); a step
    /// back of more than [`REBOOT_CLOCK_STEP_US`] is a reboot.
    fn boot_clock(&mut self, which: usize, now_us: u64) {
        if let Some(before_us) = self.boot_clock[which]
            && now_us.saturating_add(REBOOT_CLOCK_STEP_US) < before_us
        {
            self.rebooted = true;
            self.entry = Entry::Idle;
            self.gain_reads = GainReads::default();
            self.push_event(Event::AutopilotRebooted { before_us, now_us });
        }
        self.boot_clock[which] = Some(now_us);
    }
}

/// The next deadline of a periodic timer: one period on, but never in the past (a late
/// poll does not cause a burst).
fn next_tick(prev: TimeUs, period: u64, now: TimeUs) -> TimeUs {
    let next = prev.saturating_add(period);
    if next <= now {
        now.saturating_add(period)
    } else {
        next
    }
}

#[cfg(test)]
#[path = "link_tests.rs"]
mod tests;
