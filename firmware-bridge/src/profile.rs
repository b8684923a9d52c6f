//! Autopilot profiles: what each firmware really does with a setpoint, and how the link
//! must talk to it.
//!
//! The NMPC commands a forward speed `v` and a yaw rate `ω`. Autopilots do not all obey
//! that pair, so each profile maps it onto what its firmware follows, as the firmware's
//! own source handles the message:
//!
//! - [`AutopilotKind::Px4Rover`]: PX4's differential rover (`rover_differential`,
//!   `DifferentialOffboardMode`, PX4 v1.16 and main; v1.14/v1.15's `rover_pos_control`
//!   steers from the velocity direction the same way). In OFFBOARD a velocity setpoint
//!   becomes speed = |v_ned| and a yaw setpoint = atan2(v_east, v_north); the yaw rate is
//!   ignored, reverse is impossible, and an exactly zero velocity means "face north". The
//!   yaw controller (`DifferentialAttControl`) is a P loop (`RO_YAW_P`) on a setpoint
//!   slewed at `RO_YAW_RATE_LIM`. So the command becomes a body velocity of length `v`
//!   pointing `δ = ω·(1/RO_YAW_P + T/2)` off the nose (T the setpoint period): the P loop
//!   then turns at about ω on average over each period. The velocity goes in
//!   `MAV_FRAME_BODY_NED` with all three components used (PX4's `mavlink_receiver.cpp`
//!   drops the whole body velocity when any component is ignored) and PX4 rotates it with
//!   its own attitude, so no heading estimate of ours enters. A stop or a turn in place
//!   sends [`CREEP_SPEED`] along the wanted heading, never a zero vector.
//! - [`AutopilotKind::ArduPilotRover`]: ArduPilot Rover's GUIDED mode (custom mode 15).
//!   `GCS_MAVLink_Rover.cpp` takes a velocity + yaw-rate setpoint with all acceleration
//!   bits ignored as "turn rate and speed", with the sign of `vx` as the direction, so
//!   reverse works. Outside GUIDED setpoints are ignored without an answer; GUIDED stops
//!   the rover 3 s after the last target.

use core::f32::consts::FRAC_PI_2;

use mavlink::dialects::common::{
    MavAutopilot, MavFrame, PositionTargetTypemask, SET_POSITION_TARGET_LOCAL_NED_DATA,
};

use crate::convert::{VelocityCommand, velocity_setpoint};
use crate::px4::Px4Mode;

/// ArduPilot Rover's GUIDED mode number (`Mode::Number::GUIDED` in `Rover/mode.h`).
pub const ARDUPILOT_ROVER_GUIDED: u32 = 15;
/// ArduPilot Rover's HOLD mode number.
pub const ARDUPILOT_ROVER_HOLD: u32 = 4;
/// Speed sent instead of an exactly zero velocity to a PX4 rover, m/s: it keeps the
/// heading (or turns in place towards the wanted one) where a zero vector would point the
/// rover north. Below `RO_SPEED_TH` (0.1 m/s by default), so the speed loop treats it as
/// standing still.
pub const CREEP_SPEED: f32 = 0.01;
/// Type mask of the PX4-rover setpoint: ignore position (1|2|4), acceleration
/// (64|128|256), yaw (1024) and yaw rate (2048); use vx, vy and vz. `0x0DC7` = 3527.
pub const MASK_BODY_VELOCITY: u16 = 1 | 2 | 4 | 64 | 128 | 256 | 1024 | 2048;
/// The largest heading lead sent to a PX4 rover: a quarter turn off the nose.
pub const MAX_LEAD_RAD: f32 = FRAC_PI_2;

/// Which firmware the link talks to, and so how the command is mapped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum AutopilotKind {
    /// PX4 differential rover in OFFBOARD (the paper's robot).
    #[default]
    Px4Rover,
    /// ArduPilot Rover in GUIDED.
    ArduPilotRover,
}

/// The PX4 rover's yaw-controller gains, as its parameters hold them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Px4RoverGains {
    /// `RO_YAW_P`, 1/s: yaw-rate setpoint per radian of heading error.
    pub yaw_p: f32,
    /// `RO_YAW_RATE_LIM` in rad/s (PX4 stores degrees per second).
    pub yaw_rate_limit: f32,
}

impl Default for Px4RoverGains {
    fn default() -> Self {
        // PX4's own defaults are 0 (each airframe sets them); these are the values the
        // simulated rover and the paper's config use. A softer heading loop lags the
        // NMPC's turns: with RO_YAW_P = 3 and 90 °/s route B→A came to 1.47 m (standoff
        // 1.5 m); with 5 and 180 °/s the person was lost behind the board in
        // sign-occlusion (recall 0.27); hil-tests/README.md has the figures.
        Self {
            yaw_p: 10.0,
            yaw_rate_limit: 360f32.to_radians(),
        }
    }
}

/// A profile: the firmware and, for PX4, its yaw gains.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Profile {
    /// The firmware.
    pub kind: AutopilotKind,
    /// PX4 rover gains (unused for ArduPilot).
    pub px4_rover: Px4RoverGains,
}

impl AutopilotKind {
    /// The config name (`[autopilot] kind`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Px4Rover => "px4-rover",
            Self::ArduPilotRover => "ardupilot-rover",
        }
    }

    /// Parses a config name.
    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "px4-rover" => Some(Self::Px4Rover),
            "ardupilot-rover" => Some(Self::ArduPilotRover),
            _ => None,
        }
    }

    /// The `HEARTBEAT.autopilot` this firmware sends.
    pub fn firmware(self) -> MavAutopilot {
        match self {
            Self::Px4Rover => MavAutopilot::MAV_AUTOPILOT_PX4,
            Self::ArduPilotRover => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        }
    }

    /// Whether the firmware can drive backwards on command.
    pub fn allows_reverse(self) -> bool {
        matches!(self, Self::ArduPilotRover)
    }

    /// `MAV_CMD_DO_SET_MODE` param2 and param3 for the mode the link drives in.
    pub fn drive_mode_params(self) -> (f32, f32) {
        match self {
            Self::Px4Rover => (f32::from(crate::px4::MAIN_MODE_OFFBOARD), 0.0),
            Self::ArduPilotRover => (ARDUPILOT_ROVER_GUIDED as f32, 0.0),
        }
    }

    /// `MAV_CMD_DO_SET_MODE` param2 and param3 for the firmware's Hold (PX4 AUTO.LOITER,
    /// ArduPilot Rover HOLD 4): where `subtrack run` leaves the robot when it stops.
    pub fn hold_mode_params(self) -> (f32, f32) {
        match self {
            Self::Px4Rover => (
                f32::from(crate::px4::MAIN_MODE_AUTO),
                f32::from(crate::px4::SUB_MODE_AUTO_LOITER),
            ),
            Self::ArduPilotRover => (ARDUPILOT_ROVER_HOLD as f32, 0.0),
        }
    }

    /// True when a HEARTBEAT `custom_mode` is the mode the link drives in.
    pub fn in_drive_mode(self, custom_mode: u32) -> bool {
        match self {
            Self::Px4Rover => Px4Mode::from_custom_mode(custom_mode).is_offboard(),
            Self::ArduPilotRover => custom_mode == ARDUPILOT_ROVER_GUIDED,
        }
    }

    /// The firmware's name for a `custom_mode`.
    pub fn mode_name(self, custom_mode: u32) -> &'static str {
        match self {
            Self::Px4Rover => Px4Mode::from_custom_mode(custom_mode).name(),
            Self::ArduPilotRover => match custom_mode {
                0 => "MANUAL",
                1 => "ACRO",
                3 => "STEERING",
                4 => "HOLD",
                5 => "LOITER",
                6 => "FOLLOW",
                7 => "SIMPLE",
                10 => "AUTO",
                11 => "RTL",
                12 => "SMART_RTL",
                15 => "GUIDED",
                _ => "UNKNOWN",
            },
        }
    }
}

impl Profile {
    /// A profile of `kind` with default gains.
    pub fn new(kind: AutopilotKind) -> Self {
        Self {
            kind,
            ..Self::default()
        }
    }

    /// True when the gains can be used (finite and positive).
    pub fn is_valid(&self) -> bool {
        let g = self.px4_rover;
        g.yaw_p.is_finite()
            && g.yaw_p > 0.0
            && g.yaw_rate_limit.is_finite()
            && g.yaw_rate_limit > 0.0
    }

    /// The setpoint for an already sanitized command; `period_s` is the setpoint period.
    pub fn setpoint(
        &self,
        cmd: VelocityCommand,
        period_s: f32,
        time_boot_ms: u32,
        target: (u8, u8),
    ) -> SET_POSITION_TARGET_LOCAL_NED_DATA {
        match self.kind {
            AutopilotKind::Px4Rover => {
                px4_rover_setpoint(cmd, &self.px4_rover, period_s, time_boot_ms, target)
            }
            AutopilotKind::ArduPilotRover => velocity_setpoint(cmd, time_boot_ms, target),
        }
    }
}

/// The heading lead, radians clockwise off the nose (FRD), that makes a PX4 rover's yaw
/// P loop turn at `omega` (core convention, counter-clockwise positive): the P loop
/// answers a heading error `e` with the rate `P·e`, and the error shrinks by the turn
/// made over a setpoint period, so the mean rate over one period equals ω when
/// `e = ω·(1/P + T/2)`. Clamped to [`MAX_LEAD_RAD`].
pub fn px4_rover_lead(omega: f32, gains: &Px4RoverGains, period_s: f32) -> f32 {
    let lead = omega * (1.0 / gains.yaw_p + 0.5 * period_s);
    (-lead).clamp(-MAX_LEAD_RAD, MAX_LEAD_RAD)
}

/// The PX4-rover setpoint: a body-frame velocity of length `max(v, CREEP_SPEED)` pointing
/// [`px4_rover_lead`] off the nose, all three components used (see the module docs).
#[allow(deprecated)] // MAV_FRAME_BODY_NED: PX4 rotates it with its own attitude.
pub fn px4_rover_setpoint(
    cmd: VelocityCommand,
    gains: &Px4RoverGains,
    period_s: f32,
    time_boot_ms: u32,
    target: (u8, u8),
) -> SET_POSITION_TARGET_LOCAL_NED_DATA {
    let speed = cmd.v.max(CREEP_SPEED);
    let lead = px4_rover_lead(cmd.omega, gains, period_s);
    SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms,
        x: 0.0,
        y: 0.0,
        z: 0.0,
        vx: speed * libm::cosf(lead),
        vy: speed * libm::sinf(lead),
        vz: 0.0,
        afx: 0.0,
        afy: 0.0,
        afz: 0.0,
        yaw: 0.0,
        yaw_rate: 0.0,
        type_mask: PositionTargetTypemask::from_bits_retain(MASK_BODY_VELOCITY),
        target_system: target.0,
        target_component: target.1,
        coordinate_frame: MavFrame::MAV_FRAME_BODY_NED,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mask_and_names() {
        assert_eq!(MASK_BODY_VELOCITY, 3527);
        for k in [AutopilotKind::Px4Rover, AutopilotKind::ArduPilotRover] {
            assert_eq!(AutopilotKind::from_name(k.name()), Some(k));
        }
        assert_eq!(AutopilotKind::from_name("px4"), None);
        assert!(AutopilotKind::ArduPilotRover.in_drive_mode(15));
        assert!(
            !AutopilotKind::ArduPilotRover.in_drive_mode(6),
            "6 is FOLLOW"
        );
        assert!(AutopilotKind::Px4Rover.in_drive_mode(Px4Mode::OFFBOARD.to_custom_mode()));
    }

    #[test]
    fn px4_rover_never_sends_a_zero_vector_and_leads_the_turn() {
        let g = Px4RoverGains {
            yaw_p: 2.0,
            yaw_rate_limit: 1.5,
        };
        let sp = px4_rover_setpoint(VelocityCommand { v: 0.0, omega: 0.0 }, &g, 0.05, 0, (1, 1));
        assert_eq!(
            (sp.vx, sp.vy, sp.vz),
            (CREEP_SPEED, 0.0, 0.0),
            "stop keeps the heading"
        );
        // A counter-clockwise turn in place: creep towards a heading to the left (FRD −y).
        let sp = px4_rover_setpoint(
            VelocityCommand {
                v: -0.4,
                omega: 0.5,
            },
            &g,
            0.05,
            0,
            (1, 1),
        );
        let lead = libm::atan2f(sp.vy, sp.vx);
        assert!((lead + 0.5 * (0.5 + 0.025)).abs() < 1e-6, "{lead}");
        assert!(
            (libm::hypotf(sp.vx, sp.vy) - CREEP_SPEED).abs() < 1e-7,
            "no reverse"
        );
        let sp = px4_rover_setpoint(
            VelocityCommand {
                v: 1.0,
                omega: -0.2,
            },
            &g,
            0.05,
            0,
            (1, 1),
        );
        assert!((libm::hypotf(sp.vx, sp.vy) - 1.0).abs() < 1e-6);
        assert!(sp.vy > 0.0, "clockwise turn leads to the right");
        assert_eq!(
            sp.type_mask.bits() & (8 | 16 | 32),
            0,
            "all velocity components used"
        );
        let big = px4_rover_lead(50.0, &g, 0.05);
        assert_eq!(big, -MAX_LEAD_RAD);
    }
}
