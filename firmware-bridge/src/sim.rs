//! Simulated autopilots (feature `sim`), for loopback tests and the closed-loop simulator.
//! Each speaks MAVLink 2 bytes and behaves as its firmware's source shows it.
//!
//! **PX4 differential rover** ([`SimFirmware::Px4Rover`], PX4 v1.16 / main):
//! - `mavlink_receiver.cpp`: a `SET_POSITION_TARGET_LOCAL_NED` in `LOCAL_NED` takes each
//!   component the mask does not ignore; in `BODY_NED` the velocity is used only when
//!   none of vx, vy, vz is ignored, rotated into NED by the vehicle's attitude; any other
//!   frame is refused. A setpoint with no position, velocity or acceleration (yaw or yaw
//!   rate only) is dropped as invalid and is not proof of life for the offboard stream.
//! - `DifferentialOffboardMode`: a velocity setpoint becomes speed = |v_ned| and a yaw
//!   setpoint atan2(v_east, v_north) (zero velocity: north); the yaw rate is never used.
//! - `DifferentialAttControl`: the yaw setpoint is slewed at `RO_YAW_RATE_LIM` and a P
//!   loop (`RO_YAW_P`) gives the yaw rate, clamped to `RO_YAW_RATE_LIM`.
//! - Commander (v1.14+): OFFBOARD is accepted, armed or not, once valid setpoints have
//!   arrived for ~1 s with no gap over 0.5 s, else `TEMPORARILY_REJECTED`; arming can be
//!   held back (`TEMPORARILY_REJECTED`) by a test; in OFFBOARD, no valid setpoint for
//!   `COM_OF_LOSS_T` (1 s) → Hold.
//! - HEARTBEAT 1 Hz, ODOMETRY 30 Hz (boot clock in `time_usec`).
//!
//! **ArduPilot Rover** ([`SimFirmware::ArduPilotRover`], `Rover/GCS_MAVLink_Rover.cpp`,
//! `Rover/mode_guided.cpp`):
//! - Modes by number (GUIDED 15, HOLD 4, FOLLOW 6 …). Setpoints outside GUIDED are ignored
//!   without an answer. In GUIDED, velocity + yaw rate with acceleration ignored is "turn
//!   rate and speed", speed = |v| with the sign of vx (reverse works); yaw rate or yaw
//!   alone turns in place; acceleration not ignored is dropped.
//! - GUIDED stops the rover 3 s after the last target; no mode change.
//! - LOCAL_POSITION_NED and ATTITUDE at 1 Hz until `MAV_CMD_SET_MESSAGE_INTERVAL`.
//!
//! Faults for tests: silence, forced refusals, dropped acknowledgements, held-back
//! arming, a reboot.

use std::vec::Vec;

use mavlink::dialects::common::{
    ATTITUDE_DATA, COMMAND_ACK_DATA, COMMAND_LONG_DATA, HEARTBEAT_DATA, LOCAL_POSITION_NED_DATA,
    MavAutopilot, MavCmd, MavFrame, MavMessage, MavModeFlag, MavParamType, MavResult, MavSeverity,
    MavState, MavType, ODOMETRY_DATA, PARAM_REQUEST_READ_DATA, PARAM_VALUE_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA, STATUSTEXT_DATA,
};
use subtrack_core::{Pose2, wrap_angle};

use crate::convert::{VelocityCommand, world_to_ned};
use crate::profile::{ARDUPILOT_ROVER_GUIDED, ARDUPILOT_ROVER_HOLD, Px4RoverGains};
use crate::px4::Px4Mode;
use crate::signing::{SignatureCheck, SigningConfig};
use crate::wire::{Codec, Frame};

/// Which firmware the simulated autopilot behaves like.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SimFirmware {
    /// PX4 `rover_differential` in OFFBOARD.
    #[default]
    Px4Rover,
    /// ArduPilot Rover in GUIDED.
    ArduPilotRover,
}

/// How the simulated autopilot behaves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimConfig {
    /// The firmware.
    pub firmware: SimFirmware,
    /// PX4's `RO_YAW_P` and `RO_YAW_RATE_LIM`.
    pub px4_rover: Px4RoverGains,
    /// Its system id.
    pub system_id: u8,
    /// Its component id.
    pub component_id: u8,
    /// Vehicle type in its heartbeat.
    pub vehicle: MavType,
    /// HEARTBEAT period.
    pub heartbeat_period_us: u64,
    /// ODOMETRY period (PX4).
    pub odometry_period_us: u64,
    /// Setpoint streaming time needed before OFFBOARD is accepted (PX4).
    pub offboard_lead_us: u64,
    /// Largest gap between valid setpoints for the stream to count (PX4: > 2 Hz).
    pub max_setpoint_gap_us: u64,
    /// `COM_OF_LOSS_T`: valid-setpoint silence in OFFBOARD before the failsafe (PX4).
    pub offboard_loss_timeout_us: u64,
    /// GUIDED's stop after the last target (ArduPilot: 3 s).
    pub guided_timeout_us: u64,
    /// Whether arming is allowed at all (else `DENIED`).
    pub arming_allowed: bool,
    /// Signing: sign what it sends and, if required, reject unsigned commands.
    pub signing: Option<SigningConfig>,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            firmware: SimFirmware::Px4Rover,
            px4_rover: Px4RoverGains::default(),
            system_id: 1,
            component_id: 1,
            vehicle: MavType::MAV_TYPE_GROUND_ROVER,
            heartbeat_period_us: 1_000_000,
            odometry_period_us: 33_333,
            offboard_lead_us: 1_000_000,
            max_setpoint_gap_us: 500_000,
            offboard_loss_timeout_us: 1_000_000,
            guided_timeout_us: 3_000_000,
            arming_allowed: true,
            signing: None,
        }
    }
}

impl SimConfig {
    /// The defaults for `firmware`.
    pub fn for_firmware(firmware: SimFirmware) -> Self {
        Self {
            firmware,
            ..Self::default()
        }
    }
}

/// Counters of what the simulated autopilot saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SimStats {
    /// Setpoints received (valid or not).
    pub setpoints: u64,
    /// Setpoints dropped as the firmware drops them (invalid mask, wrong frame, wrong mode).
    pub setpoints_dropped: u64,
    /// Companion heartbeats received.
    pub heartbeats: u64,
    /// Commands received.
    pub commands: u64,
    /// Acks sent.
    pub acks_sent: u64,
    /// Acks deliberately dropped.
    pub acks_dropped: u64,
    /// Frames rejected for signing.
    pub signature_rejected: u64,
    /// Times the offboard-loss failsafe (PX4) or the GUIDED timeout (ArduPilot) fired.
    pub offboard_failsafes: u64,
}

/// What the firmware keeps from the latest valid setpoint.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Target {
    /// PX4: the trajectory setpoint's horizontal NED velocity (NaN where not given).
    Px4Velocity { north: f32, east: f32 },
    /// PX4: a position setpoint (not followed by this simulation: it stands still).
    Px4Position,
    /// ArduPilot: speed (signed) and turn rate (rad/s, clockwise positive).
    TurnRateAndSpeed { speed: f32, turn_rate: f32 },
    /// ArduPilot: heading (NED, rad) and speed.
    HeadingAndSpeed { heading: f32, speed: f32 },
}

/// The simulated autopilot.
#[derive(Debug)]
pub struct SimAutopilot {
    cfg: SimConfig,
    codec: Codec,
    /// PX4 custom mode or ArduPilot mode number, as its HEARTBEAT carries it.
    custom_mode: u32,
    armed: bool,
    pose: Pose2,
    stream_since: Option<u64>,
    last_setpoint: Option<(SET_POSITION_TARGET_LOCAL_NED_DATA, u64)>,
    target: Option<(Target, u64)>,
    /// PX4's slewed yaw setpoint (NED) and the time of the last controller step.
    adjusted_yaw: Option<f32>,
    last_control: Option<u64>,
    next_heartbeat: u64,
    next_odometry: u64,
    /// ArduPilot's LOCAL_POSITION_NED and ATTITUDE intervals, and their next times.
    intervals: [(u64, u64); 2],
    boot_at: u64,
    silent_until: u64,
    outbox: Vec<MavMessage>,
    silent: bool,
    refuse_mode: Option<MavResult>,
    hold_back_arming: u32,
    drop_acks: u32,
    stats: SimStats,
}

impl SimAutopilot {
    /// An autopilot in Hold, disarmed, at the world origin.
    pub fn new(cfg: SimConfig) -> Self {
        Self {
            codec: Codec::new(cfg.system_id, cfg.component_id, cfg.signing),
            custom_mode: Self::hold_mode(cfg.firmware),
            cfg,
            armed: false,
            pose: Pose2::default(),
            stream_since: None,
            last_setpoint: None,
            target: None,
            adjusted_yaw: None,
            last_control: None,
            next_heartbeat: 0,
            next_odometry: 0,
            intervals: [(1_000_000, 0); 2],
            boot_at: 0,
            silent_until: 0,
            outbox: Vec::new(),
            silent: false,
            refuse_mode: None,
            hold_back_arming: 0,
            drop_acks: 0,
            stats: SimStats::default(),
        }
    }

    fn hold_mode(fw: SimFirmware) -> u32 {
        match fw {
            SimFirmware::Px4Rover => Px4Mode::HOLD.to_custom_mode(),
            SimFirmware::ArduPilotRover => ARDUPILOT_ROVER_HOLD,
        }
    }

    /// The PX4 mode (meaningful for the PX4 firmware).
    pub fn mode(&self) -> Px4Mode {
        Px4Mode::from_custom_mode(self.custom_mode)
    }
    /// The raw custom mode (ArduPilot: the mode number).
    pub fn custom_mode(&self) -> u32 {
        self.custom_mode
    }
    /// True in the mode the companion drives in (OFFBOARD, GUIDED).
    pub fn in_drive_mode(&self) -> bool {
        match self.cfg.firmware {
            SimFirmware::Px4Rover => self.mode().is_offboard(),
            SimFirmware::ArduPilotRover => self.custom_mode == ARDUPILOT_ROVER_GUIDED,
        }
    }
    /// Armed or not.
    pub fn armed(&self) -> bool {
        self.armed
    }
    /// Counters.
    pub fn stats(&self) -> SimStats {
        self.stats
    }
    /// Sets the vehicle pose (core world frame): published, and the attitude PX4 uses.
    pub fn set_pose(&mut self, pose: Pose2) {
        self.pose = pose;
    }
    /// Switches the mode as a pilot would (PX4 modes).
    pub fn set_mode(&mut self, mode: Px4Mode) {
        self.custom_mode = mode.to_custom_mode();
    }
    /// Switches to a raw custom mode (ArduPilot mode number).
    pub fn set_custom_mode(&mut self, custom_mode: u32) {
        self.custom_mode = custom_mode;
    }
    /// Stops (or resumes) everything it sends, as if its link died.
    pub fn set_silent(&mut self, silent: bool) {
        self.silent = silent;
    }
    /// Answers every mode change with `result` instead of following the rules.
    pub fn refuse_mode_changes(&mut self, result: Option<MavResult>) {
        self.refuse_mode = result;
    }
    /// Answers the next `n` arming requests `TEMPORARILY_REJECTED` (PX4 v1.14+ while its
    /// arming checks do not yet pass).
    pub fn hold_back_arming(&mut self, n: u32) {
        self.hold_back_arming = n;
    }
    /// Drops the next `n` acknowledgements (they are never sent).
    pub fn drop_next_acks(&mut self, n: u32) {
        self.drop_acks = n;
    }
    /// Reboots at `t`: silent for `downtime_us`, then back disarmed in Hold with its boot
    /// clock from zero and every setpoint forgotten.
    pub fn reboot(&mut self, t: u64, downtime_us: u64) {
        let cfg = self.cfg;
        *self = Self {
            pose: self.pose,
            stats: self.stats,
            boot_at: t.saturating_add(downtime_us),
            silent_until: t.saturating_add(downtime_us),
            next_heartbeat: t.saturating_add(downtime_us),
            next_odometry: t.saturating_add(downtime_us),
            ..Self::new(cfg)
        };
    }

    /// True while the setpoint stream satisfies PX4's rule at time `t`.
    pub fn stream_valid(&self, t: u64) -> bool {
        match (self.stream_since, self.target.as_ref()) {
            (Some(since), Some(&(_, last))) => {
                t.saturating_sub(last) <= self.cfg.max_setpoint_gap_us
                    && t.saturating_sub(since) >= self.cfg.offboard_lead_us
            }
            _ => false,
        }
    }

    /// The latest setpoint received (valid or not), with its arrival time.
    pub fn last_setpoint(&self) -> Option<&(SET_POSITION_TARGET_LOCAL_NED_DATA, u64)> {
        self.last_setpoint.as_ref()
    }

    /// Runs the firmware's controllers to `t` and returns the forward speed and yaw rate
    /// (core convention) it drives the wheels at; `None` while it is not driven by the
    /// companion (not armed, or not in OFFBOARD / GUIDED): stand still.
    pub fn commanded_velocity(&mut self, t: u64) -> Option<VelocityCommand> {
        let dt = self
            .last_control
            .map_or(0.0, |l| t.saturating_sub(l) as f32 * 1e-6);
        self.last_control = Some(t);
        if !(self.in_drive_mode() && self.armed) {
            self.adjusted_yaw = None;
            return None;
        }
        let Some((target, at)) = self.target else {
            return Some(VelocityCommand::default());
        };
        Some(match target {
            Target::Px4Velocity { north, east } => self.px4_drive(north, east, dt),
            Target::Px4Position => VelocityCommand::default(),
            _ if t.saturating_sub(at) > self.cfg.guided_timeout_us => VelocityCommand::default(),
            Target::TurnRateAndSpeed { speed, turn_rate } => VelocityCommand {
                v: speed,
                omega: -turn_rate,
            },
            Target::HeadingAndSpeed { heading, speed } => {
                // Steering to a heading: a P loop standing in for ArduPilot's.
                let (_, _, yaw) = world_to_ned(self.pose);
                VelocityCommand {
                    v: speed,
                    omega: -2.0 * wrap_angle(heading - yaw),
                }
            }
        })
    }

    /// `DifferentialOffboardMode` + `DifferentialAttControl` for one controller step.
    fn px4_drive(&mut self, north: f32, east: f32, dt: f32) -> VelocityCommand {
        if !(north.is_finite() && east.is_finite()) {
            return VelocityCommand::default();
        }
        let speed = libm::hypotf(north, east);
        let yaw_sp = libm::atan2f(east, north);
        let (_, _, yaw) = world_to_ned(self.pose);
        let lim = self.cfg.px4_rover.yaw_rate_limit;
        let adjusted = self.adjusted_yaw.unwrap_or(yaw);
        let step = wrap_angle(yaw_sp - adjusted).clamp(-lim * dt, lim * dt);
        let adjusted = wrap_angle(adjusted + step);
        self.adjusted_yaw = Some(adjusted);
        let rate = (self.cfg.px4_rover.yaw_p * wrap_angle(adjusted - yaw)).clamp(-lim, lim);
        VelocityCommand {
            v: speed,
            omega: -rate,
        }
    }

    /// Takes bytes from the companion.
    pub fn handle_bytes(&mut self, t: u64, bytes: &[u8]) {
        let mut frames = Vec::new();
        self.codec.decode(bytes, |f| frames.push(f));
        if t < self.silent_until {
            return; // Still booting.
        }
        for f in frames {
            self.handle_frame(t, &f);
        }
    }

    fn handle_frame(&mut self, t: u64, f: &Frame) {
        if self.cfg.signing.is_some_and(|s| s.require_signed_incoming)
            && f.signature != SignatureCheck::Valid
        {
            self.stats.signature_rejected += 1;
            return;
        }
        match &f.message {
            MavMessage::HEARTBEAT(_) => self.stats.heartbeats += 1,
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp)
                if sp.target_system == self.cfg.system_id =>
            {
                self.stats.setpoints += 1;
                self.last_setpoint = Some((sp.clone(), t));
                let target = match self.cfg.firmware {
                    SimFirmware::Px4Rover => self.px4_target(sp),
                    SimFirmware::ArduPilotRover => self.ardupilot_target(sp),
                };
                match target {
                    Some(tg) => self.accept_target(t, tg),
                    None => self.stats.setpoints_dropped += 1,
                }
            }
            MavMessage::PARAM_REQUEST_READ(r)
                if r.target_system == self.cfg.system_id
                    && self.cfg.firmware == SimFirmware::Px4Rover =>
            {
                if let Some(v) = self.param_value(r) {
                    self.outbox.push(MavMessage::PARAM_VALUE(v));
                }
            }
            MavMessage::COMMAND_LONG(c) if c.target_system == self.cfg.system_id => {
                self.stats.commands += 1;
                let result = self.command(t, c);
                if self.drop_acks > 0 {
                    self.drop_acks -= 1;
                    self.stats.acks_dropped += 1;
                } else {
                    self.outbox.push(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                        command: c.command,
                        result,
                    }));
                    self.stats.acks_sent += 1;
                }
            }
            _ => {}
        }
    }

    /// PX4's answer to a read by name (`MavlinkParametersManager`): the yaw gains it
    /// simulates, in PX4's units; other names go unanswered.
    fn param_value(&self, r: &PARAM_REQUEST_READ_DATA) -> Option<PARAM_VALUE_DATA> {
        let g = self.cfg.px4_rover;
        let (index, value) = match (r.param_index, r.param_id.to_str().ok()?) {
            (-1, "RO_YAW_P") => (0, g.yaw_p),
            (-1, "RO_YAW_RATE_LIM") => (1, g.yaw_rate_limit.to_degrees()),
            _ => return None,
        };
        Some(PARAM_VALUE_DATA {
            param_value: value,
            param_count: 2,
            param_index: index,
            param_id: r.param_id,
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        })
    }

    fn accept_target(&mut self, t: u64, target: Target) {
        let gap_ok = self
            .target
            .as_ref()
            .is_some_and(|&(_, last)| t.saturating_sub(last) <= self.cfg.max_setpoint_gap_us);
        if !gap_ok {
            self.stream_since = Some(t);
        }
        self.target = Some((target, t));
    }

    /// `handle_message_set_position_target_local_ned` (PX4): `None` when dropped.
    #[allow(deprecated)] // MAV_FRAME_BODY_NED is what the firmware handles.
    fn px4_target(&mut self, sp: &SET_POSITION_TARGET_LOCAL_NED_DATA) -> Option<Target> {
        let m = sp.type_mask.bits();
        let use_if = |bit: u16, x: f32| if m & bit != 0 { f32::NAN } else { x };
        let (pos, vel, acc) = match sp.coordinate_frame {
            MavFrame::MAV_FRAME_LOCAL_NED => (
                [use_if(1, sp.x), use_if(2, sp.y), use_if(4, sp.z)],
                [use_if(8, sp.vx), use_if(16, sp.vy), use_if(32, sp.vz)],
                [use_if(64, sp.afx), use_if(128, sp.afy), use_if(256, sp.afz)],
            ),
            MavFrame::MAV_FRAME_BODY_NED => {
                let vel = if m & (8 | 16 | 32) != 0 {
                    [f32::NAN; 3]
                } else {
                    let (_, _, yaw) = world_to_ned(self.pose);
                    let (s, c) = (libm::sinf(yaw), libm::cosf(yaw));
                    [c * sp.vx - s * sp.vy, s * sp.vx + c * sp.vy, sp.vz]
                };
                let acc = if m & (64 | 128 | 256) != 0 {
                    [f32::NAN; 3]
                } else {
                    [0.0; 3] // rotated, but the rover never uses it
                };
                ([f32::NAN; 3], vel, acc)
            }
            _ => {
                self.statustext(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "SET_POSITION_TARGET_LOCAL_NED coordinate frame unsupported",
                );
                return None;
            }
        };
        let any = |v: [f32; 3]| v.iter().any(|x| x.is_finite());
        if any(pos) {
            Some(Target::Px4Position)
        } else if any(vel) {
            Some(Target::Px4Velocity {
                north: vel[0],
                east: vel[1],
            })
        } else if any(acc) {
            Some(Target::Px4Velocity {
                north: f32::NAN,
                east: f32::NAN,
            })
        } else {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "SET_POSITION_TARGET_LOCAL_NED invalid",
            );
            None
        }
    }

    /// `GCS_MAVLINK_Rover::handle_set_position_target_local_ned`: `None` when ignored.
    #[allow(deprecated)]
    fn ardupilot_target(&self, sp: &SET_POSITION_TARGET_LOCAL_NED_DATA) -> Option<Target> {
        if self.custom_mode != ARDUPILOT_ROVER_GUIDED {
            return None; // Not in GUIDED: ignored without an answer.
        }
        let body = match sp.coordinate_frame {
            MavFrame::MAV_FRAME_LOCAL_NED | MavFrame::MAV_FRAME_LOCAL_OFFSET_NED => false,
            MavFrame::MAV_FRAME_BODY_NED | MavFrame::MAV_FRAME_BODY_OFFSET_NED => true,
            _ => return None,
        };
        let m = sp.type_mask.bits();
        let pos_ignore = m & 7 != 0;
        let vel_ignore = m & 56 != 0;
        let acc_ignore = m & 448 != 0;
        let yaw_ignore = m & 1024 != 0;
        let rate_ignore = m & 2048 != 0;
        let (_, _, ahrs_yaw) = world_to_ned(self.pose);
        let mut heading = libm::atan2f(sp.vy, sp.vx);
        if body {
            heading = wrap_angle(heading + ahrs_yaw);
        }
        if !yaw_ignore {
            heading = if body {
                wrap_angle(sp.yaw + ahrs_yaw)
            } else {
                sp.yaw
            };
        }
        let mut speed = libm::hypotf(sp.vx, sp.vy);
        if !vel_ignore && (!yaw_ignore || !rate_ignore) && sp.vx < 0.0 {
            speed = -speed;
        }
        if !pos_ignore || !acc_ignore {
            return None; // Position targets are not modelled; acceleration is refused.
        }
        Some(match (vel_ignore, yaw_ignore, rate_ignore) {
            (false, true, true) | (false, false, true) => {
                Target::HeadingAndSpeed { heading, speed }
            }
            (false, true, false) => Target::TurnRateAndSpeed {
                speed,
                turn_rate: sp.yaw_rate,
            },
            (true, false, true) => Target::HeadingAndSpeed {
                heading,
                speed: 0.0,
            },
            (true, true, false) => Target::TurnRateAndSpeed {
                speed: 0.0,
                turn_rate: sp.yaw_rate,
            },
            _ => return None,
        })
    }

    fn command(&mut self, t: u64, c: &COMMAND_LONG_DATA) -> MavResult {
        match c.command {
            MavCmd::MAV_CMD_DO_SET_MODE => {
                if let Some(r) = self.refuse_mode {
                    return r;
                }
                let custom = c.param1 as u32
                    & u32::from(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits())
                    != 0;
                if !custom {
                    return MavResult::MAV_RESULT_UNSUPPORTED;
                }
                match self.cfg.firmware {
                    SimFirmware::Px4Rover => self.px4_set_mode(t, c),
                    SimFirmware::ArduPilotRover => {
                        let n = c.param2 as u32;
                        if !matches!(n, 0 | 1 | 3 | 4 | 5 | 6 | 7 | 10 | 11 | 12 | 15) {
                            return MavResult::MAV_RESULT_UNSUPPORTED;
                        }
                        self.custom_mode = n;
                        self.target = None;
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                }
            }
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => self.arm(t, c.param1),
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL
                if self.cfg.firmware == SimFirmware::ArduPilotRover =>
            {
                let slot = match c.param1 as u32 {
                    32 => 0,
                    30 => 1,
                    _ => return MavResult::MAV_RESULT_UNSUPPORTED,
                };
                let interval = if c.param2 > 0.0 {
                    c.param2 as u64
                } else {
                    1_000_000
                };
                self.intervals[slot] = (interval, t);
                MavResult::MAV_RESULT_ACCEPTED
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }

    fn px4_set_mode(&mut self, t: u64, c: &COMMAND_LONG_DATA) -> MavResult {
        let wanted = Px4Mode {
            main: c.param2 as u8,
            sub: c.param3 as u8,
        };
        if wanted.is_offboard() && !self.stream_valid(t) {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Switching to Offboard is currently not available",
            );
            return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
        }
        self.custom_mode = wanted.to_custom_mode();
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn arm(&mut self, t: u64, param1: f32) -> MavResult {
        if param1 == 0.0 {
            self.armed = false;
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        if !self.cfg.arming_allowed {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Arming denied: preflight checks",
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        let px4 = self.cfg.firmware == SimFirmware::Px4Rover;
        if self.hold_back_arming > 0 || (px4 && self.mode().is_offboard() && !self.stream_valid(t))
        {
            self.hold_back_arming = self.hold_back_arming.saturating_sub(1);
            return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
        }
        self.armed = true;
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn statustext(&mut self, severity: MavSeverity, text: &str) {
        self.outbox.push(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: text.into(),
        }));
    }

    fn heartbeat(&self) -> MavMessage {
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if self.armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: self.custom_mode,
            mavtype: self.cfg.vehicle,
            autopilot: match self.cfg.firmware {
                SimFirmware::Px4Rover => MavAutopilot::MAV_AUTOPILOT_PX4,
                SimFirmware::ArduPilotRover => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            },
            base_mode: base,
            system_status: if self.armed {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            },
            mavlink_version: 3,
        })
    }

    fn odometry(&self, boot_us: u64) -> MavMessage {
        let (x, y, yaw) = world_to_ned(self.pose);
        let q = [libm::cosf(yaw / 2.0), 0.0, 0.0, libm::sinf(yaw / 2.0)];
        let mut cov = [0.0f32; 21];
        cov[0] = f32::NAN; // "unknown covariance", as PX4 sends it without an estimate
        MavMessage::ODOMETRY(ODOMETRY_DATA {
            time_usec: boot_us,
            x,
            y,
            z: 0.0,
            q,
            vx: 0.0,
            vy: 0.0,
            vz: 0.0,
            rollspeed: 0.0,
            pitchspeed: 0.0,
            yawspeed: 0.0,
            pose_covariance: cov,
            velocity_covariance: cov,
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
        })
    }

    /// ArduPilot's LOCAL_POSITION_NED and ATTITUDE, each at its interval.
    fn ardupilot_telemetry(&mut self, t: u64, boot_ms: u32) {
        let (x, y, yaw) = world_to_ned(self.pose);
        for slot in 0..2 {
            let (interval, next) = self.intervals[slot];
            if t < next {
                continue;
            }
            self.intervals[slot].1 = t + interval;
            self.outbox.push(if slot == 0 {
                MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                    time_boot_ms: boot_ms,
                    x,
                    y,
                    z: 0.0,
                    vx: 0.0,
                    vy: 0.0,
                    vz: 0.0,
                })
            } else {
                MavMessage::ATTITUDE(ATTITUDE_DATA {
                    time_boot_ms: boot_ms,
                    roll: 0.0,
                    pitch: 0.0,
                    yaw,
                    rollspeed: 0.0,
                    pitchspeed: 0.0,
                    yawspeed: 0.0,
                })
            });
        }
    }

    /// Advances to `t` (failsafes, periodic messages) and returns the frames to send,
    /// one datagram each.
    pub fn poll(&mut self, t: u64) -> Vec<Vec<u8>> {
        if t < self.silent_until {
            return Vec::new();
        }
        let px4 = self.cfg.firmware == SimFirmware::Px4Rover;
        if px4
            && self.mode().is_offboard()
            && self
                .target
                .as_ref()
                .is_none_or(|&(_, last)| t.saturating_sub(last) > self.cfg.offboard_loss_timeout_us)
        {
            self.custom_mode = Px4Mode::HOLD.to_custom_mode();
            self.stats.offboard_failsafes += 1;
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Failsafe: offboard signal lost, Hold",
            );
        }
        if t >= self.next_heartbeat {
            let hb = self.heartbeat();
            self.outbox.insert(0, hb);
            self.next_heartbeat = t + self.cfg.heartbeat_period_us;
        }
        let boot_us = t.saturating_sub(self.boot_at);
        if px4 && t >= self.next_odometry {
            let o = self.odometry(boot_us);
            self.outbox.push(o);
            self.next_odometry = t + self.cfg.odometry_period_us;
        }
        if !px4 {
            self.ardupilot_telemetry(t, (boot_us / 1000) as u32);
        }
        let msgs = std::mem::take(&mut self.outbox);
        if self.silent {
            return Vec::new();
        }
        msgs.iter()
            .map(|m| self.codec.encode(t, m).as_bytes().to_vec())
            .collect()
    }
}

#[cfg(test)]
#[path = "sim_tests.rs"]
mod tests;
