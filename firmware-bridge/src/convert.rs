//! Frame conventions between subtrack's core and PX4, and the value checks that keep bad
//! numbers off the wire.
//!
//! - **Core body frame**: x forward, y left, z up; the yaw rate ω is counter-clockwise
//!   positive seen from above.
//! - **MAVLink body frame (FRD)**: x forward, y right, z down; a positive yaw rate turns
//!   clockwise seen from above. So `vx = v`, `vy = 0`, `vz = 0`, `yaw_rate = −ω`.
//! - **Core world frame** (ENU-like, the odometry frame): x, y horizontal, z up, yaw
//!   counter-clockwise from x.
//! - **PX4 local frame (NED)**: x north, y east, z down, yaw clockwise from north.
//!   The conversion is the standard ENU↔NED swap (the one MAVROS uses):
//!   `x_ned = y_w`, `y_ned = x_w`, `z_ned = −z_w`, `yaw_ned = π/2 − yaw_w`, and back
//!   `x_w = y_ned`, `y_w = x_ned`, `yaw_w = π/2 − yaw_ned`. It is its own inverse.

use core::f32::consts::FRAC_PI_2;

use mavlink::dialects::common::{
    MavEstimatorType, MavFrame, ODOMETRY_DATA, PositionTargetTypemask,
    SET_POSITION_TARGET_LOCAL_NED_DATA,
};
use subtrack_core::{Pose2, wrap_angle};

/// Type mask for a body velocity + yaw-rate setpoint: ignore position (1|2|4),
/// acceleration (64|128|256) and yaw (1024); use vx, vy, vz and yaw rate. `0x05C7` = 1479.
pub const MASK_VELOCITY_YAW_RATE: u16 = 1 | 2 | 4 | 64 | 128 | 256 | 1024;
/// Type mask for a world position + yaw setpoint on a ground vehicle: ignore z (4),
/// velocity (8|16|32), acceleration (64|128|256) and yaw rate (2048); use x, y and yaw.
/// `0x09FC` = 2556.
pub const MASK_POSITION_YAW: u16 = 4 | 8 | 16 | 32 | 64 | 128 | 256 | 2048;

/// The NMPC's output for the bridge: forward speed and yaw rate in the core's body frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VelocityCommand {
    /// Forward speed in m/s.
    pub v: f32,
    /// Yaw rate in rad/s, counter-clockwise positive (core convention).
    pub omega: f32,
}

/// Bounds that a command must respect before it is sent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Largest |forward speed| in m/s.
    pub max_speed: f32,
    /// Largest |yaw rate| in rad/s.
    pub max_yaw_rate: f32,
    /// Largest |x| or |y| of a world position setpoint, in metres.
    pub max_position: f32,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_speed: 2.0,
            max_yaw_rate: 2.0,
            max_position: 10_000.0,
        }
    }
}

/// What [`sanitize_velocity`] or [`sanitize_position`] had to change, per field.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Sanitized {
    /// Fields that were NaN or infinite and were replaced by zero (the hold value).
    pub non_finite: u8,
    /// Fields that were finite but outside their bound and were clamped.
    pub clamped: u8,
}

impl Sanitized {
    /// True when nothing had to change.
    pub fn is_clean(self) -> bool {
        self.non_finite == 0 && self.clamped == 0
    }
}

fn clamp_field(x: f32, bound: f32, s: &mut Sanitized) -> f32 {
    if !x.is_finite() {
        s.non_finite += 1;
        0.0
    } else if x.abs() > bound {
        s.clamped += 1;
        x.clamp(-bound, bound)
    } else {
        x
    }
}

/// Makes a velocity command safe to send: a non-finite field becomes 0 (so a NaN speed
/// means stop, never "full speed"), and a finite field is clamped to its limit.
pub fn sanitize_velocity(cmd: VelocityCommand, limits: &Limits) -> (VelocityCommand, Sanitized) {
    let mut s = Sanitized::default();
    let v = clamp_field(cmd.v, limits.max_speed.abs(), &mut s);
    let omega = clamp_field(cmd.omega, limits.max_yaw_rate.abs(), &mut s);
    (VelocityCommand { v, omega }, s)
}

/// Makes a world position setpoint safe to send; `None` when a coordinate is non-finite
/// (there is no safe substitute for an unknown position: the caller holds instead).
pub fn sanitize_position(p: Pose2, limits: &Limits) -> (Option<Pose2>, Sanitized) {
    let mut s = Sanitized::default();
    let x = clamp_field(p.x, limits.max_position.abs(), &mut s);
    let y = clamp_field(p.y, limits.max_position.abs(), &mut s);
    let yaw = clamp_field(p.yaw, f32::MAX, &mut s);
    if s.non_finite > 0 {
        (None, s)
    } else {
        (Some(Pose2::new(x, y, wrap_angle(yaw))), s)
    }
}

/// World (ENU-like) → NED, for a horizontal position and heading.
pub fn world_to_ned(p: Pose2) -> (f32, f32, f32) {
    (p.y, p.x, wrap_angle(FRAC_PI_2 - p.yaw))
}

/// NED → world (ENU-like), for a horizontal position and heading.
pub fn ned_to_world(x_ned: f32, y_ned: f32, yaw_ned: f32) -> Pose2 {
    Pose2::new(y_ned, x_ned, wrap_angle(FRAC_PI_2 - yaw_ned))
}

/// Yaw (rotation about the down axis) of a body-FRD→NED quaternion `[w, x, y, z]`, as
/// MAVLink's `ODOMETRY.q` carries it.
pub fn yaw_from_quaternion(q: [f32; 4]) -> f32 {
    let [w, x, y, z] = q;
    libm::atan2f(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
}

/// The body-frame velocity + yaw-rate setpoint for an already sanitized command.
#[allow(deprecated)] // MAV_FRAME_BODY_NED is what PX4's offboard velocity path documents.
pub fn velocity_setpoint(
    cmd: VelocityCommand,
    time_boot_ms: u32,
    target: (u8, u8),
) -> SET_POSITION_TARGET_LOCAL_NED_DATA {
    SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms,
        x: 0.0,
        y: 0.0,
        z: 0.0,
        vx: cmd.v,
        vy: 0.0,
        vz: 0.0,
        afx: 0.0,
        afy: 0.0,
        afz: 0.0,
        yaw: 0.0,
        yaw_rate: -cmd.omega,
        type_mask: PositionTargetTypemask::from_bits_retain(MASK_VELOCITY_YAW_RATE),
        target_system: target.0,
        target_component: target.1,
        coordinate_frame: MavFrame::MAV_FRAME_BODY_NED,
    }
}

/// The local-NED position + yaw setpoint for an already sanitized world pose.
pub fn position_setpoint(
    p: Pose2,
    time_boot_ms: u32,
    target: (u8, u8),
) -> SET_POSITION_TARGET_LOCAL_NED_DATA {
    let (x, y, yaw) = world_to_ned(p);
    SET_POSITION_TARGET_LOCAL_NED_DATA {
        time_boot_ms,
        x,
        y,
        z: 0.0,
        vx: 0.0,
        vy: 0.0,
        vz: 0.0,
        afx: 0.0,
        afy: 0.0,
        afz: 0.0,
        yaw,
        yaw_rate: 0.0,
        type_mask: PositionTargetTypemask::from_bits_retain(MASK_POSITION_YAW),
        target_system: target.0,
        target_component: target.1,
        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
    }
}

/// The core-convention command a body velocity setpoint asks for (inverse of
/// [`velocity_setpoint`]); used by the simulated autopilot.
pub fn command_from_setpoint(sp: &SET_POSITION_TARGET_LOCAL_NED_DATA) -> VelocityCommand {
    VelocityCommand {
        v: sp.vx,
        omega: -sp.yaw_rate,
    }
}

/// An odometry estimate to forward to the autopilot (LiDAR odometry), in the ROS
/// conventions its source uses (REP 103: the odometry frame x forward at start, y left,
/// z up; the body x forward, y left, z up), so the caller copies a `nav_msgs/Odometry`
/// field by field.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdometryFix {
    /// Time of the estimate, µs (the autopilot's `TIMESYNC` maps it onto its clock).
    pub time_usec: u64,
    /// Position in the odometry frame, m.
    pub position: [f32; 3],
    /// Orientation body → odometry frame, `[w, x, y, z]`.
    pub orientation: [f32; 4],
    /// Linear velocity in the body frame, m/s.
    pub linear: [f32; 3],
    /// Angular velocity in the body frame, rad/s.
    pub angular: [f32; 3],
    /// Pose covariance, 6×6 row-major over (x, y, z, roll, pitch, yaw), as ROS has it; a
    /// NaN first element means unknown.
    pub pose_covariance: [f32; 36],
    /// Twist covariance, 6×6 row-major.
    pub twist_covariance: [f32; 36],
    /// Counts the estimator's resets (a jump of the odometry frame): PX4 resets its
    /// external-vision fusion when it changes.
    pub reset_counter: u8,
}

/// Signs of the FLU → FRD flip per axis of (x, y, z, roll, pitch, yaw).
const FLU_TO_FRD: [f32; 6] = [1.0, -1.0, -1.0, 1.0, -1.0, -1.0];

/// The upper triangle (21 values, row by row, as MAVLink stores it) of a 6×6 row-major
/// covariance after the FLU → FRD flip; NaN first means unknown and is kept.
fn frd_upper_triangle(c: &[f32; 36]) -> [f32; 21] {
    let mut out = [0.0f32; 21];
    if c[0].is_nan() {
        out[0] = f32::NAN;
        return out;
    }
    let mut k = 0;
    for i in 0..6 {
        for j in i..6 {
            out[k] = c[i * 6 + j] * FLU_TO_FRD[i] * FLU_TO_FRD[j];
            k += 1;
        }
    }
    out
}

/// The MAVLink `ODOMETRY` for an estimate, as PX4's EKF2 fuses external vision:
/// `frame_id` = `MAV_FRAME_LOCAL_FRD` (not aligned with north: the odometry starts where
/// the robot starts), `child_frame_id` = `MAV_FRAME_BODY_FRD`, FLU → FRD by flipping y and
/// z (and the quaternion's y and z). Returns the message and its extension bytes
/// (`reset_counter`, `estimator_type` = `MAV_ESTIMATOR_TYPE_VISION`, `quality` = 0
/// unknown), which go out with [`crate::wire::Encoder::encode_extended`].
pub fn odometry_message(fix: &OdometryFix) -> (ODOMETRY_DATA, [u8; 3]) {
    let [x, y, z] = fix.position;
    let [qw, qx, qy, qz] = fix.orientation;
    let [vx, vy, vz] = fix.linear;
    let [wx, wy, wz] = fix.angular;
    let msg = ODOMETRY_DATA {
        time_usec: fix.time_usec,
        x,
        y: -y,
        z: -z,
        q: [qw, qx, -qy, -qz],
        vx,
        vy: -vy,
        vz: -vz,
        rollspeed: wx,
        pitchspeed: -wy,
        yawspeed: -wz,
        pose_covariance: frd_upper_triangle(&fix.pose_covariance),
        velocity_covariance: frd_upper_triangle(&fix.twist_covariance),
        frame_id: MavFrame::MAV_FRAME_LOCAL_FRD,
        child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
    };
    let ext = [
        fix.reset_counter,
        MavEstimatorType::MAV_ESTIMATOR_TYPE_VISION as u8,
        0,
    ];
    (msg, ext)
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::f32::consts::PI;

    #[test]
    fn masks_have_the_documented_values() {
        assert_eq!(MASK_VELOCITY_YAW_RATE, 1479);
        assert_eq!(MASK_VELOCITY_YAW_RATE, 0x05C7);
        assert_eq!(MASK_POSITION_YAW, 2556);
    }

    #[test]
    fn ccw_yaw_rate_becomes_negative_frd_yaw_rate() {
        let sp = velocity_setpoint(VelocityCommand { v: 1.5, omega: 0.4 }, 7, (1, 1));
        assert_eq!(sp.vx, 1.5);
        assert_eq!(sp.vy, 0.0);
        assert_eq!(sp.yaw_rate, -0.4);
        assert_eq!(sp.type_mask.bits(), 1479);
        assert_eq!(
            command_from_setpoint(&sp),
            VelocityCommand { v: 1.5, omega: 0.4 }
        );
    }

    #[test]
    fn enu_ned_swap_is_an_involution_with_expected_axes() {
        // Facing world +x (yaw 0) is facing NED east (yaw +π/2).
        let (x, y, yaw) = world_to_ned(Pose2::new(3.0, 4.0, 0.0));
        assert_eq!((x, y), (4.0, 3.0));
        assert!((yaw - FRAC_PI_2).abs() < 1e-6);
        // Facing world +y (left, CCW 90°) is facing north (yaw 0).
        let (_, _, yaw) = world_to_ned(Pose2::new(0.0, 0.0, FRAC_PI_2));
        assert!(yaw.abs() < 1e-6);
        let back = ned_to_world(x, y, 0.3);
        assert_eq!((back.x, back.y), (3.0, 4.0));
        let (_, _, y2) = world_to_ned(back);
        assert!((y2 - 0.3).abs() < 1e-6);
    }

    #[test]
    fn odometry_flips_flu_to_frd_and_keeps_the_covariance_upper_triangle() {
        let a: f32 = 0.5; // yaw left (CCW) in FLU
        let mut cov = [0.0f32; 36];
        for i in 0..6 {
            cov[i * 6 + i] = (i + 1) as f32;
        }
        cov[1] = 0.3; // x-y
        cov[6] = 0.3;
        let fix = OdometryFix {
            time_usec: 7,
            position: [1.0, 2.0, 0.5],
            orientation: [libm::cosf(a / 2.0), 0.0, 0.0, libm::sinf(a / 2.0)],
            linear: [0.7, 0.1, 0.0],
            angular: [0.0, 0.0, 0.2],
            pose_covariance: cov,
            twist_covariance: [f32::NAN; 36],
            reset_counter: 3,
        };
        let (m, ext) = odometry_message(&fix);
        assert_eq!((m.x, m.y, m.z), (1.0, -2.0, -0.5));
        assert!(
            (yaw_from_quaternion(m.q) + a).abs() < 1e-6,
            "FRD yaw is clockwise"
        );
        assert_eq!((m.vx, m.vy, m.yawspeed), (0.7, -0.1, -0.2));
        assert_eq!(m.pose_covariance[0], 1.0);
        assert_eq!(m.pose_covariance[1], -0.3, "x-y flips sign");
        assert_eq!(m.pose_covariance[6], 2.0, "y-y is the 7th of the triangle");
        assert_eq!(m.pose_covariance[20], 6.0);
        assert!(m.velocity_covariance[0].is_nan());
        assert_eq!(ext, [3, 2, 0]);
        assert_eq!(m.frame_id, MavFrame::MAV_FRAME_LOCAL_FRD);
    }

    #[test]
    fn quaternion_yaw() {
        let a: f32 = 0.7;
        let q = [libm::cosf(a / 2.0), 0.0, 0.0, libm::sinf(a / 2.0)];
        assert!((yaw_from_quaternion(q) - a).abs() < 1e-5);
        let q = [0.0, 0.0, 0.0, 1.0];
        assert!((yaw_from_quaternion(q).abs() - PI).abs() < 1e-5);
    }

    #[test]
    fn nan_becomes_zero_and_large_values_are_clamped() {
        let l = Limits::default();
        let (c, s) = sanitize_velocity(
            VelocityCommand {
                v: f32::NAN,
                omega: 9.0,
            },
            &l,
        );
        assert_eq!(c, VelocityCommand { v: 0.0, omega: 2.0 });
        assert_eq!(
            s,
            Sanitized {
                non_finite: 1,
                clamped: 1
            }
        );
        let (c, s) = sanitize_velocity(
            VelocityCommand {
                v: -f32::INFINITY,
                omega: -0.1,
            },
            &l,
        );
        assert_eq!(
            c,
            VelocityCommand {
                v: 0.0,
                omega: -0.1
            }
        );
        assert_eq!(s.non_finite, 1);
        let (c, s) = sanitize_velocity(
            VelocityCommand {
                v: 1.0,
                omega: -0.1,
            },
            &l,
        );
        assert!(s.is_clean());
        assert_eq!(c.v, 1.0);
        let (p, s) = sanitize_position(Pose2::new(f32::NAN, 0.0, 0.0), &l);
        assert!(p.is_none() && s.non_finite == 1);
        let (p, s) = sanitize_position(Pose2::new(1e9, -2.0, 7.0), &l);
        let p = p.unwrap_or_default();
        assert_eq!((p.x, p.y, s.clamped), (10_000.0, -2.0, 1));
        assert!(p.yaw <= PI && p.yaw > -PI);
    }
}
