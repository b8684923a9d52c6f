#![doc = include_str!("../README.md")]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

use serde::{Deserialize, Serialize};
use std::path::Path;
use subtrack_core::follow::TrackerParams;
use subtrack_core::frames::{CameraMount, Intrinsics, LidarMount, PAPER_RIG, SensorRig};
use subtrack_core::nmpc::NmpcParams;
use subtrack_core::reference::ReferenceParams;
use subtrack_core::track::TrackParams;
use subtrack_core::types::Point3;

/// A configuration that could not be read or breaks a rule; names the file and key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The TOML did not parse or named an unknown key (the message names it and its line).
    #[error("config {path}: {message}")]
    Parse {
        /// The file (or `<string>`).
        path: String,
        /// The parser's message, with line, column and key.
        message: String,
    },
    /// A key's value is outside its allowed range.
    #[error("config key `{key}` = {value}: {rule}")]
    OutOfRange {
        /// Dotted key, e.g. `nmpc.v_max`.
        key: &'static str,
        /// The value found.
        value: String,
        /// The rule it breaks.
        rule: &'static str,
    },
}

/// The whole robot's configuration, one TOML file read by every command (`--config`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RobotConfig {
    /// The robot platform.
    pub robot: Robot,
    /// The event camera: intrinsics and mounting.
    pub camera: Camera,
    /// The LiDAR: mode, mounting and reflector detection.
    pub lidar: Lidar,
    /// Event-camera detection: frequency band, window, clustering.
    pub events: Events,
    /// Pairing and the reference logic.
    pub fusion: Fusion,
    /// The person's track.
    pub track: Track,
    /// The model-predictive controller.
    pub nmpc: Nmpc,
    /// The MAVLink link to the autopilot.
    pub mavlink: Mavlink,
    /// Which autopilot firmware drives the wheels, and how it is commanded.
    pub autopilot: Autopilot,
    /// ROS 2 topic names in recorded logs.
    pub topics: Topics,
    /// Where the live sensors come from (`subtrack sensors listen`).
    pub inputs: Inputs,
    /// `subtrack run`'s live view (a Foxglove WebSocket server).
    pub live_view: LiveView,
}

/// `subtrack run`'s live view: a Foxglove WebSocket server (`foxglove.sdk.v1`)
/// serving, while the robot runs, the topics `subtrack replay` writes to its output.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LiveView {
    /// Whether `run` serves it.
    pub enabled: bool,
    /// Where it listens, `HOST:PORT`. `127.0.0.1` keeps it on the robot (reach it over an
    /// SSH tunnel); `0.0.0.0` opens it to every network the robot is on, to anyone there
    /// (the protocol has no authentication; docs/deploy.md).
    pub address: std::net::SocketAddr,
}

impl Default for LiveView {
    fn default() -> Self {
        Self {
            enabled: true,
            address: std::net::SocketAddr::from(([127, 0, 0, 1], 8765)),
        }
    }
}

/// The robot platform.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Robot {
    /// Free-form name, for reports.
    pub name: String,
    /// Distance between left and right wheels, metres (skid-steer track width).
    pub track_width: f32,
}

impl Default for Robot {
    fn default() -> Self {
        Self {
            name: "Pioneer 3AT".into(),
            track_width: 0.40,
        }
    }
}

/// A mounting: translation in metres and yaw in degrees.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Mount {
    /// Forward offset, metres.
    pub x: f32,
    /// Left offset, metres.
    pub y: f32,
    /// Up offset, metres.
    pub z: f32,
    /// Yaw, degrees, counter-clockwise.
    pub yaw_deg: f32,
}

/// The event camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Camera {
    /// Sensor width in pixels.
    pub width: u16,
    /// Sensor height in pixels.
    pub height: u16,
    /// Focal length along u, pixels.
    pub fx: f32,
    /// Focal length along v, pixels.
    pub fy: f32,
    /// Principal point column, pixels.
    pub cx: f32,
    /// Principal point row, pixels.
    pub cy: f32,
    /// The camera's optical centre relative to the LiDAR frame.
    pub mount: Mount,
}

impl Default for Camera {
    fn default() -> Self {
        let r = PAPER_RIG;
        let k = r.intrinsics;
        let t = r.camera.translation;
        Self {
            width: k.width,
            height: k.height,
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
            mount: Mount {
                x: t.x,
                y: t.y,
                z: t.z,
                yaw_deg: r.camera.yaw.to_degrees(),
            },
        }
    }
}

/// Which point field marks a reflector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReflectorField {
    /// Calibrated reflectivity (0–255), recommended for retro-reflectors.
    Reflectivity,
    /// Raw signal intensity (no fixed maximum).
    Intensity,
}

/// Which clustering groups reflector points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LidarClustering {
    /// Euclidean (radius) clustering.
    Euclidean,
    /// K-means with m = n + 1 clusters (the paper's choice).
    Kmeans,
}

/// The LiDAR.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Lidar {
    /// Model name, for reports (e.g. `OS0-128`).
    pub model: String,
    /// Number of channels (beams).
    pub channels: u16,
    /// Columns per revolution (512, 1024 or 2048).
    pub columns: u16,
    /// Revolutions per second (10 or 20).
    pub scan_hz: f32,
    /// The LiDAR frame relative to the robot frame.
    pub mount: Mount,
    /// Which field marks a reflector.
    pub reflector_field: ReflectorField,
    /// Points at or above this value of `reflector_field` are kept.
    pub reflector_threshold: f32,
    /// Points nearer than this are dropped, metres (the robot's own body).
    pub min_range: f32,
    /// Points farther than this are dropped, metres.
    pub max_range: f32,
    /// Clustering of reflector points.
    pub clustering: LidarClustering,
    /// Neighbour radius of the Euclidean clustering, metres.
    pub cluster_radius: f32,
    /// Fewest points in a cluster.
    pub min_cluster_points: u32,
}

impl Default for Lidar {
    fn default() -> Self {
        let l = PAPER_RIG.lidar.translation;
        Self {
            model: "OS0-128".into(),
            channels: 128,
            columns: 1024,
            scan_hz: 10.0,
            mount: Mount {
                x: l.x,
                y: l.y,
                z: l.z,
                yaw_deg: PAPER_RIG.lidar.yaw.to_degrees(),
            },
            reflector_field: ReflectorField::Reflectivity,
            reflector_threshold: 200.0,
            min_range: 0.5,
            max_range: 40.0,
            clustering: LidarClustering::Euclidean,
            cluster_radius: 0.3,
            min_cluster_points: 3,
        }
    }
}

/// Event-camera detection.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Events {
    /// Pass band of blink frequencies, hertz, `[low, high]`.
    #[serde(deserialize_with = "exactly_two")]
    pub band_hz: [f32; 2],
    /// Clustering window, milliseconds (default one LiDAR revolution).
    pub window_ms: f32,
    /// Relative frequency difference under which neighbouring pixels join a cluster.
    pub freq_tolerance: f32,
    /// Fewest pixels in a cluster.
    pub min_pixels: u32,
}

impl Default for Events {
    fn default() -> Self {
        Self {
            band_hz: [8.0, 12.0],
            window_ms: 100.0,
            freq_tolerance: 0.1,
            min_pixels: 4,
        }
    }
}

/// Pairing and the reference logic.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Fusion {
    /// Largest bearing difference of an accepted pair, degrees.
    pub pairing_gate_deg: f32,
    /// Largest bearing difference between a camera-only cluster and the track, degrees.
    pub camera_gate_deg: f32,
    /// Paired LiDAR clusters closer than this (horizontally) are one person, metres.
    pub person_radius: f32,
    /// Distance kept from the person, metres (the NMPC's hard constraint).
    pub standoff: f32,
    /// Distance from the person at which the goal is placed, metres (≥ `standoff`).
    pub follow_distance: f32,
    /// Without a LiDAR range this long, the person may have stopped where last ranged, seconds.
    pub stop_assumed_after_s: f32,
    /// Largest time between an event window and a LiDAR scan that are fused, ms.
    pub max_sync_ms: f32,
    /// Odometry older than this makes a cycle's pose stale (no track update, stop), ms.
    pub pose_timeout_ms: f32,
    /// Whether the raw-cloud guard clamps the speed against every LiDAR return in the path.
    pub guard_enabled: bool,
    /// Half the guard's corridor: half the robot's width plus a margin, metres.
    pub guard_half_width: f32,
    /// The guard ignores returns lower than this above the floor, metres.
    pub guard_min_height: f32,
    /// The guard ignores returns higher than this above the floor, metres.
    pub guard_max_height: f32,
    /// Deceleration the guard assumes the base brakes with, m/s².
    pub guard_decel: f32,
    /// Time from a scan to the wheels acting on its command, seconds.
    pub guard_reaction_s: f32,
    /// Returns this close to the tracked person are left to the controller, metres.
    pub guard_tracked_radius: f32,
}

impl Default for Fusion {
    fn default() -> Self {
        Self {
            pairing_gate_deg: 5.0,
            camera_gate_deg: 10.0,
            person_radius: 0.4,
            standoff: 1.5,
            follow_distance: 2.0,
            stop_assumed_after_s: 0.3,
            max_sync_ms: 100.0,
            pose_timeout_ms: 500.0,
            guard_enabled: true,
            guard_half_width: 0.5,
            guard_min_height: 0.3,
            guard_max_height: 2.0,
            guard_decel: 1.0,
            guard_reaction_s: 0.3,
            guard_tracked_radius: 0.6,
        }
    }
}

/// The person's track.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Track {
    /// Standard deviation of the person's acceleration, m/s².
    pub accel_noise: f32,
    /// Standard deviation of a position measurement, metres.
    pub meas_sigma: f32,
    /// Gate on the squared Mahalanobis distance (9.21: 99 % for 2 dof).
    pub gate_chi2: f32,
    /// Detections before the track is confirmed.
    pub confirm_hits: u8,
    /// Seconds the track coasts on its prediction without a detection.
    pub coast_timeout_s: f32,
    /// Fastest believed person speed, m/s.
    pub max_speed: f32,
}

impl Default for Track {
    fn default() -> Self {
        let d = TrackParams::default();
        Self {
            accel_noise: d.accel_noise,
            meas_sigma: d.meas_sigma,
            gate_chi2: d.gate_chi2,
            confirm_hits: d.confirm_hits,
            coast_timeout_s: d.coast_timeout_us as f32 * 1e-6,
            max_speed: d.max_speed,
        }
    }
}

/// The model-predictive controller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Nmpc {
    /// Control step, seconds.
    pub dt: f32,
    /// Horizon, seconds (a multiple of `dt`; built-in horizons are 20, 40 and 60 steps).
    pub horizon_s: f32,
    /// Weight on position error.
    pub w_position: f32,
    /// Weight on heading error.
    pub w_heading: f32,
    /// Multiplier of the stage weights at the end of the horizon.
    pub w_terminal: f32,
    /// Weight on linear velocity.
    pub w_v: f32,
    /// Weight on angular velocity.
    pub w_omega: f32,
    /// Weight on the change of linear velocity per step.
    pub w_dv: f32,
    /// Weight on the change of angular velocity per step.
    pub w_domega: f32,
    /// Slowest (most negative: reversing) linear velocity, m/s.
    pub v_min: f32,
    /// Fastest linear velocity, m/s.
    pub v_max: f32,
    /// Largest angular velocity magnitude, rad/s.
    pub omega_max: f32,
    /// Largest change of linear velocity per step, m/s.
    pub dv_max: f32,
    /// Largest change of angular velocity per step, rad/s.
    pub domega_max: f32,
    /// Extra distance added to the standoff inside the optimiser, metres.
    pub standoff_margin: f32,
    /// SQP iterations per solve (1 is the classic real-time iteration).
    pub max_sqp_iterations: u32,
    /// ADMM iterations per QP (the solver's time bound).
    pub max_qp_iterations: u32,
}

impl Default for Nmpc {
    fn default() -> Self {
        let d = NmpcParams::default();
        Self {
            dt: d.dt,
            horizon_s: 2.0,
            w_position: d.w_position,
            w_heading: d.w_heading,
            w_terminal: d.w_terminal,
            w_v: d.w_v,
            w_omega: d.w_omega,
            w_dv: d.w_dv,
            w_domega: d.w_domega,
            // The default autopilot (PX4's differential rover) cannot reverse.
            v_min: 0.0,
            v_max: d.v_max,
            omega_max: d.omega_max,
            dv_max: d.dv_max,
            domega_max: d.domega_max,
            standoff_margin: d.standoff_margin,
            max_sqp_iterations: d.max_sqp_iterations,
            max_qp_iterations: d.qp.max_iterations,
        }
    }
}

/// The MAVLink link to the autopilot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Mavlink {
    /// Where the autopilot is: `udpout:HOST:PORT`, `udpin:ADDR:PORT` or `serial:DEV:BAUD`.
    pub url: String,
    /// Our system id (1–255).
    pub system_id: u8,
    /// Our component id (191 = MAV_COMP_ID_ONBOARD_COMPUTER).
    pub component_id: u8,
    /// The autopilot's system id.
    pub autopilot_system_id: u8,
    /// The autopilot's component id (1 = MAV_COMP_ID_AUTOPILOT1).
    pub autopilot_component_id: u8,
    /// Setpoint stream rate, hertz (≥ 10).
    pub setpoint_hz: f32,
    /// Whether subtrack may arm the vehicle (never implicit).
    pub arm: bool,
    /// Autopilot silence (no frame of any kind) after which motion stops, seconds.
    pub heartbeat_timeout_s: f32,
    /// Longest wait for a HEARTBEAT while other frames still arrive, seconds.
    pub heartbeat_stale_s: f32,
    /// Age past which perception counts as stale and the robot holds, seconds.
    pub perception_stale_s: f32,
    /// MAVLink 2 signing key as 64 hex characters; empty for no signing.
    pub signing_key_hex: String,
}

impl Default for Mavlink {
    fn default() -> Self {
        Self {
            url: "udpin:0.0.0.0:14540".into(),
            system_id: 1,
            component_id: 191,
            autopilot_system_id: 1,
            autopilot_component_id: 1,
            setpoint_hz: 20.0,
            arm: false,
            heartbeat_timeout_s: 1.5,
            heartbeat_stale_s: 5.0,
            perception_stale_s: 0.5,
            signing_key_hex: String::new(),
        }
    }
}

/// The autopilot firmware (`[autopilot]`): each kind has its own message mapping and
/// entry rules (docs/deploy.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum AutopilotKind {
    /// PX4's differential rover in OFFBOARD (PX4 v1.16 / main): steers from the velocity
    /// direction, no reverse.
    #[default]
    Px4Rover,
    /// ArduPilot Rover in GUIDED: forward speed and yaw rate, reverse allowed.
    ArdupilotRover,
    /// A ROS base driver (p2os, rosaria, a ros2_control diff drive): the command as
    /// `geometry_msgs/msg/Twist` on `autopilot.cmd_vel_topic` over DDS, no MAVLink.
    Ros2CmdVel,
}

/// The autopilot firmware and the gains the command mapping needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Autopilot {
    /// `px4-rover` (the paper's robot), `ardupilot-rover` or `ros2-cmd-vel`.
    pub kind: AutopilotKind,
    /// PX4's `RO_YAW_P` (1/s), as set on the autopilot.
    pub yaw_p: f32,
    /// PX4's `RO_YAW_RATE_LIM`, degrees per second, as set on the autopilot.
    pub yaw_rate_limit_deg_s: f32,
    /// Arm again after the autopilot rebooted (needs `mavlink.arm`); off: never.
    pub rearm_after_reboot: bool,
    /// `ros2-cmd-vel`: the ROS 2 topic of the Twist commands (reliable, keep last 10).
    pub cmd_vel_topic: String,
    /// `ros2-cmd-vel`: how often a Twist is published while running, hertz.
    pub cmd_vel_hz: f32,
    /// `ros2-cmd-vel`: a command older than this is replaced by a zero Twist, seconds.
    pub cmd_vel_timeout_s: f32,
}

impl Default for Autopilot {
    fn default() -> Self {
        Self {
            kind: AutopilotKind::Px4Rover,
            yaw_p: 10.0,
            yaw_rate_limit_deg_s: 360.0,
            rearm_after_reboot: false,
            cmd_vel_topic: "/cmd_vel".into(),
            cmd_vel_hz: 20.0,
            cmd_vel_timeout_s: 0.5,
        }
    }
}

/// ROS 2 topic names.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Topics {
    /// `event_camera_msgs/msg/EventPacket` topic.
    pub events: String,
    /// `sensor_msgs/msg/PointCloud2` topic.
    pub points: String,
    /// `nav_msgs/msg/Odometry` topic.
    pub odom: String,
}

impl Default for Topics {
    fn default() -> Self {
        Self {
            events: "/event_camera/events".into(),
            points: "/ouster/points".into(),
            odom: "/odom".into(),
        }
    }
}

/// Where the live sensors come from: per sensor a driver's ROS 2 topic over DDS, or
/// (the LiDAR) the Ouster's own UDP packets; odometry also from the autopilot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Inputs {
    /// DDS domain of the ROS 2 inputs; unset: `ROS_DOMAIN_ID`, else 0 (0..=232).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub domain_id: Option<u16>,
    /// An input that delivers nothing for this long is reported by name, seconds.
    pub silence_timeout_s: f32,
    /// The LiDAR.
    pub lidar: LidarInput,
    /// The event camera.
    pub events: EventsInput,
    /// The robot's odometry.
    pub odometry: OdometryInput,
}

impl Default for Inputs {
    fn default() -> Self {
        Self {
            domain_id: None,
            silence_timeout_s: 3.0,
            lidar: LidarInput::Ros2(Ros2Input::default()),
            events: EventsInput::Ros2(Ros2Input::default()),
            odometry: OdometryInput::Ros2(Ros2Input::default()),
        }
    }
}

/// A ROS 2 topic read over DDS.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2Input {
    /// The topic; empty: the matching `[topics]` entry.
    #[serde(skip_serializing_if = "String::is_empty")]
    pub topic: String,
}

impl Ros2Input {
    /// The topic to read: this one, else `default` (from `[topics]`).
    pub fn topic_or<'a>(&'a self, default: &'a str) -> &'a str {
        if self.topic.is_empty() {
            default
        } else {
            &self.topic
        }
    }
}

/// An Ouster sensor's UDP packets, decoded with its metadata.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OusterUdpInput {
    /// Local address to receive on (`0.0.0.0`: every interface; the sensor sends to
    /// the host set as its `udp_dest`).
    pub address: String,
    /// UDP port of the lidar packets (the sensor's `udp_port_lidar`).
    pub lidar_port: u16,
    /// UDP port of the IMU packets (`udp_port_imu`).
    pub imu_port: u16,
    /// The sensor's metadata JSON (`GET /api/v1/sensor/metadata`), relative to the
    /// working directory.
    pub metadata: String,
}

impl Default for OusterUdpInput {
    fn default() -> Self {
        Self {
            address: "0.0.0.0".into(),
            lidar_port: 7502,
            imu_port: 7503,
            metadata: String::new(),
        }
    }
}

/// Where the point clouds come from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum LidarInput {
    /// The Ouster's UDP packets.
    OusterUdp(OusterUdpInput),
    /// `sensor_msgs/msg/PointCloud2` from ouster-ros (default `topics.points`).
    Ros2(Ros2Input),
}

/// Where the events come from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum EventsInput {
    /// `event_camera_msgs/msg/EventPacket` from metavision_driver (default `topics.events`).
    Ros2(Ros2Input),
}

/// Where the odometry comes from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum OdometryInput {
    /// `nav_msgs/msg/Odometry` from an odometry node (default `topics.odom`).
    Ros2(Ros2Input),
    /// The autopilot's MAVLink ODOMETRY on the `[mavlink]` link.
    Mavlink,
}

fn check(
    ok: bool,
    key: &'static str,
    value: impl std::fmt::Display,
    rule: &'static str,
) -> Result<(), ConfigError> {
    if ok {
        Ok(())
    } else {
        Err(ConfigError::OutOfRange {
            key,
            value: value.to_string(),
            rule,
        })
    }
}

/// The lowest blink frequency the event filter can time: its longest period is
/// 65,535 units of 8 µs (`subtrack_perception::events::filter::MAX_PERIOD_US`).
pub const MIN_BAND_HZ: f32 = 1e6 / (8.0 * 65_535.0);
/// The highest blink frequency the event filter accepts.
pub const MAX_BAND_HZ: f32 = 10_000.0;

/// `udpout:HOST:PORT`, `udpin:ADDR:PORT` or `serial:DEVICE:BAUD`, each part present.
fn url_ok(url: &str) -> bool {
    let Some((scheme, rest)) = url.split_once(':') else {
        return false;
    };
    let Some((host, tail)) = rest.rsplit_once(':') else {
        return false;
    };
    match scheme {
        "udpout" | "udpin" => !host.is_empty() && tail.parse::<u16>().is_ok_and(|p| p > 0),
        "serial" => !host.is_empty() && tail.parse::<u32>().is_ok_and(|b| b > 0),
        _ => false,
    }
}

/// An absolute, fully qualified ROS 2 topic name (the ROS 2 name rules without `~` or
/// substitutions): `/` then tokens of `[A-Za-z0-9_]`, none empty or starting with a digit.
fn ros_topic_ok(name: &str) -> bool {
    let Some(rest) = name.strip_prefix('/') else {
        return false;
    };
    !rest.is_empty()
        && rest.split('/').all(|t| {
            !t.is_empty()
                && !t.starts_with(|c: char| c.is_ascii_digit())
                && t.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
        })
}

/// Exactly two numbers, `[low, high]` (a longer array is an error, not cut short).
fn exactly_two<'de, D: serde::Deserializer<'de>>(d: D) -> Result<[f32; 2], D::Error> {
    let v = Vec::<f32>::deserialize(d)?;
    <[f32; 2]>::try_from(v.as_slice()).map_err(|_| {
        serde::de::Error::custom(format!("band_hz needs exactly 2 values, got {}", v.len()))
    })
}

fn positive(key: &'static str, v: f32) -> Result<(), ConfigError> {
    check(
        v.is_finite() && v > 0.0,
        key,
        v,
        "must be a finite number > 0",
    )
}

fn non_negative(key: &'static str, v: f32) -> Result<(), ConfigError> {
    check(
        v.is_finite() && v >= 0.0,
        key,
        v,
        "must be a finite number >= 0",
    )
}

fn finite(key: &'static str, v: f32) -> Result<(), ConfigError> {
    check(v.is_finite(), key, v, "must be finite")
}

fn validate_ouster(o: &OusterUdpInput) -> Result<(), ConfigError> {
    check(
        o.address.parse::<std::net::IpAddr>().is_ok(),
        "inputs.lidar.address",
        &o.address,
        "must be an IP address to receive on (0.0.0.0 for every interface)",
    )?;
    check(
        o.lidar_port > 0,
        "inputs.lidar.lidar_port",
        o.lidar_port,
        "must be 1..=65535",
    )?;
    check(
        o.imu_port > 0 && o.imu_port != o.lidar_port,
        "inputs.lidar.imu_port",
        o.imu_port,
        "must be 1..=65535 and differ from inputs.lidar.lidar_port",
    )?;
    check(
        !o.metadata.is_empty(),
        "inputs.lidar.metadata",
        "\"\"",
        "must name the sensor's metadata JSON file",
    )
}

impl RobotConfig {
    /// Reads and validates a TOML file.
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml(&text, &path.display().to_string())
    }

    /// Parses and validates TOML text; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: Self = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: origin.into(),
            message: e.to_string(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Reads `path` if given, else the built-in defaults (the paper's robot).
    pub fn load(path: Option<&Path>) -> Result<Self, ConfigError> {
        match path {
            Some(p) => Self::from_file(p),
            None => Ok(Self::default()),
        }
    }

    /// The configuration as TOML text (what `subtrack config` would print).
    pub fn to_toml(&self) -> Result<String, ConfigError> {
        toml::to_string_pretty(self).map_err(|e| ConfigError::Parse {
            path: "<serialise>".into(),
            message: e.to_string(),
        })
    }

    /// Checks every range rule; the error names the first key that breaks one.
    pub fn validate(&self) -> Result<(), ConfigError> {
        positive("robot.track_width", self.robot.track_width)?;
        let c = &self.camera;
        check(c.width > 0, "camera.width", c.width, "must be > 0")?;
        check(c.height > 0, "camera.height", c.height, "must be > 0")?;
        positive("camera.fx", c.fx)?;
        positive("camera.fy", c.fy)?;
        check(
            c.cx.is_finite() && c.cx >= 0.0 && c.cx <= c.width as f32,
            "camera.cx",
            c.cx,
            "must lie within the image width",
        )?;
        check(
            c.cy.is_finite() && c.cy >= 0.0 && c.cy <= c.height as f32,
            "camera.cy",
            c.cy,
            "must lie within the image height",
        )?;
        for (k, v) in [
            ("camera.mount.x", c.mount.x),
            ("camera.mount.y", c.mount.y),
            ("camera.mount.z", c.mount.z),
            ("camera.mount.yaw_deg", c.mount.yaw_deg),
        ] {
            finite(k, v)?;
        }
        let l = &self.lidar;
        check(
            [32, 64, 128].contains(&l.channels) || (1..=128).contains(&l.channels),
            "lidar.channels",
            l.channels,
            "must be 1..=128",
        )?;
        check(
            [512, 1024, 2048].contains(&l.columns),
            "lidar.columns",
            l.columns,
            "must be 512, 1024 or 2048",
        )?;
        check(
            l.scan_hz == 10.0 || l.scan_hz == 20.0,
            "lidar.scan_hz",
            l.scan_hz,
            "must be 10 or 20 (Ouster modes)",
        )?;
        check(
            !(l.columns == 2048 && l.scan_hz == 20.0),
            "lidar.columns",
            l.columns,
            "2048 columns run at 10 Hz only",
        )?;
        for (k, v) in [
            ("lidar.mount.x", l.mount.x),
            ("lidar.mount.y", l.mount.y),
            ("lidar.mount.z", l.mount.z),
            ("lidar.mount.yaw_deg", l.mount.yaw_deg),
        ] {
            finite(k, v)?;
        }
        non_negative("lidar.reflector_threshold", l.reflector_threshold)?;
        non_negative("lidar.min_range", l.min_range)?;
        check(
            l.max_range.is_finite() && l.max_range > l.min_range,
            "lidar.max_range",
            l.max_range,
            "must be finite and > lidar.min_range",
        )?;
        positive("lidar.cluster_radius", l.cluster_radius)?;
        check(
            l.min_cluster_points >= 1,
            "lidar.min_cluster_points",
            l.min_cluster_points,
            "must be >= 1",
        )?;
        let e = &self.events;
        positive("events.band_hz", e.band_hz[0])?;
        check(
            e.band_hz[1].is_finite() && e.band_hz[1] > e.band_hz[0],
            "events.band_hz",
            format!("{:?}", e.band_hz),
            "must be [low, high] with 0 < low < high",
        )?;
        check(
            e.band_hz[0] >= MIN_BAND_HZ && e.band_hz[1] <= MAX_BAND_HZ,
            "events.band_hz",
            format!("{:?}", e.band_hz),
            "must lie within [0.0019, 10000] Hz (the event filter's period range)",
        )?;
        check(
            e.window_ms.is_finite() && e.window_ms >= 1.0,
            "events.window_ms",
            e.window_ms,
            "must be at least 1",
        )?;
        check(
            e.freq_tolerance.is_finite() && e.freq_tolerance > 0.0 && e.freq_tolerance < 1.0,
            "events.freq_tolerance",
            e.freq_tolerance,
            "must be in (0, 1)",
        )?;
        check(
            e.min_pixels >= 1,
            "events.min_pixels",
            e.min_pixels,
            "must be >= 1",
        )?;
        let f = &self.fusion;
        check(
            f.pairing_gate_deg.is_finite()
                && f.pairing_gate_deg > 0.0
                && f.pairing_gate_deg <= 180.0,
            "fusion.pairing_gate_deg",
            f.pairing_gate_deg,
            "must be in (0, 180]",
        )?;
        check(
            f.camera_gate_deg.is_finite() && f.camera_gate_deg > 0.0 && f.camera_gate_deg <= 180.0,
            "fusion.camera_gate_deg",
            f.camera_gate_deg,
            "must be in (0, 180]",
        )?;
        non_negative("fusion.person_radius", f.person_radius)?;
        positive("fusion.standoff", f.standoff)?;
        check(
            f.follow_distance.is_finite() && f.follow_distance >= f.standoff,
            "fusion.follow_distance",
            f.follow_distance,
            "must be >= fusion.standoff",
        )?;
        non_negative("fusion.stop_assumed_after_s", f.stop_assumed_after_s)?;
        positive("fusion.max_sync_ms", f.max_sync_ms)?;
        positive("fusion.pose_timeout_ms", f.pose_timeout_ms)?;
        positive("fusion.guard_half_width", f.guard_half_width)?;
        non_negative("fusion.guard_min_height", f.guard_min_height)?;
        check(
            f.guard_max_height.is_finite() && f.guard_max_height > f.guard_min_height,
            "fusion.guard_max_height",
            f.guard_max_height,
            "must be > fusion.guard_min_height",
        )?;
        positive("fusion.guard_decel", f.guard_decel)?;
        non_negative("fusion.guard_reaction_s", f.guard_reaction_s)?;
        non_negative("fusion.guard_tracked_radius", f.guard_tracked_radius)?;
        let t = &self.track;
        positive("track.accel_noise", t.accel_noise)?;
        positive("track.meas_sigma", t.meas_sigma)?;
        positive("track.gate_chi2", t.gate_chi2)?;
        check(
            t.confirm_hits >= 1,
            "track.confirm_hits",
            t.confirm_hits,
            "must be >= 1",
        )?;
        positive("track.coast_timeout_s", t.coast_timeout_s)?;
        positive("track.max_speed", t.max_speed)?;
        let n = &self.nmpc;
        positive("nmpc.dt", n.dt)?;
        positive("nmpc.horizon_s", n.horizon_s)?;
        let steps = n.horizon_s / n.dt;
        check(
            (steps - steps.round()).abs() < 1e-3,
            "nmpc.horizon_s",
            n.horizon_s,
            "must be a whole number of nmpc.dt steps",
        )?;
        // The controller's horizon is a compile-time size (habit 1): the config must
        // name exactly that many steps, or the replay would plan another horizon.
        check(
            steps.round() as usize == subtrack_core::nmpc::DEFAULT_HORIZON,
            "nmpc.horizon_s",
            n.horizon_s,
            "must be nmpc.dt × 40 (the controller plans 40 steps)",
        )?;
        for (k, v) in [
            ("nmpc.w_position", n.w_position),
            ("nmpc.w_heading", n.w_heading),
            ("nmpc.w_terminal", n.w_terminal),
            ("nmpc.w_v", n.w_v),
            ("nmpc.w_omega", n.w_omega),
            ("nmpc.w_dv", n.w_dv),
            ("nmpc.w_domega", n.w_domega),
        ] {
            non_negative(k, v)?;
        }
        check(
            n.v_min.is_finite() && n.v_min <= 0.0,
            "nmpc.v_min",
            n.v_min,
            "must be finite and <= 0 (0 forbids reversing)",
        )?;
        positive("nmpc.v_max", n.v_max)?;
        positive("nmpc.omega_max", n.omega_max)?;
        positive("nmpc.dv_max", n.dv_max)?;
        positive("nmpc.domega_max", n.domega_max)?;
        non_negative("nmpc.standoff_margin", n.standoff_margin)?;
        check(
            (1..=20).contains(&n.max_sqp_iterations),
            "nmpc.max_sqp_iterations",
            n.max_sqp_iterations,
            "must be 1..=20",
        )?;
        check(
            (1..=100_000).contains(&n.max_qp_iterations),
            "nmpc.max_qp_iterations",
            n.max_qp_iterations,
            "must be 1..=100000",
        )?;
        let a = &self.autopilot;
        check(
            a.kind != AutopilotKind::Px4Rover || n.v_min >= 0.0,
            "nmpc.v_min",
            n.v_min,
            "must be >= 0 with [autopilot] kind = \"px4-rover\": PX4's differential rover \
             steers from the velocity direction and cannot reverse",
        )?;
        positive("autopilot.yaw_p", a.yaw_p)?;
        positive("autopilot.yaw_rate_limit_deg_s", a.yaw_rate_limit_deg_s)?;
        self.validate_cmd_vel()?;
        let m = &self.mavlink;
        let scheme_ok = ["udpout:", "udpin:", "serial:"]
            .iter()
            .any(|s| m.url.starts_with(s));
        check(
            scheme_ok,
            "mavlink.url",
            &m.url,
            "must start with udpout:, udpin: or serial:",
        )?;
        check(
            m.system_id >= 1,
            "mavlink.system_id",
            m.system_id,
            "must be 1..=255",
        )?;
        check(
            m.component_id >= 1,
            "mavlink.component_id",
            m.component_id,
            "must be 1..=255",
        )?;
        check(
            m.autopilot_system_id >= 1,
            "mavlink.autopilot_system_id",
            m.autopilot_system_id,
            "must be 1..=255",
        )?;
        check(
            m.autopilot_component_id >= 1,
            "mavlink.autopilot_component_id",
            m.autopilot_component_id,
            "must be 1..=255 (0 is MAVLink's broadcast address)",
        )?;
        check(
            url_ok(&m.url),
            "mavlink.url",
            &m.url,
            "must be udpout:HOST:PORT, udpin:ADDR:PORT or serial:DEVICE:BAUD",
        )?;
        check(
            m.setpoint_hz <= 1000.0,
            "mavlink.setpoint_hz",
            m.setpoint_hz,
            "must be <= 1000 (1 ms between setpoints)",
        )?;
        check(
            m.setpoint_hz.is_finite() && m.setpoint_hz >= 10.0,
            "mavlink.setpoint_hz",
            m.setpoint_hz,
            "must be >= 10 (PX4 needs > 2 Hz; the bridge streams at >= 10)",
        )?;
        positive("mavlink.heartbeat_timeout_s", m.heartbeat_timeout_s)?;
        check(
            m.heartbeat_stale_s.is_finite() && m.heartbeat_stale_s >= m.heartbeat_timeout_s,
            "mavlink.heartbeat_stale_s",
            m.heartbeat_stale_s,
            "must be >= mavlink.heartbeat_timeout_s",
        )?;
        positive("mavlink.perception_stale_s", m.perception_stale_s)?;
        let key_ok = m.signing_key_hex.is_empty()
            || (m.signing_key_hex.len() == 64
                && m.signing_key_hex.bytes().all(|b| b.is_ascii_hexdigit()));
        check(
            key_ok,
            "mavlink.signing_key_hex",
            "<hidden>",
            "must be empty or 64 hex characters (a 32-byte key)",
        )?;
        for (k, v) in [
            ("topics.events", &self.topics.events),
            ("topics.points", &self.topics.points),
            ("topics.odom", &self.topics.odom),
        ] {
            check(
                v.starts_with('/'),
                k,
                v,
                "must be an absolute ROS topic name starting with '/'",
            )?;
        }
        self.validate_inputs()
    }

    /// The `ros2-cmd-vel` keys, and the settings that contradict that profile (a ROS base
    /// driver has no MAVLink link: nothing to arm, no autopilot pose).
    fn validate_cmd_vel(&self) -> Result<(), ConfigError> {
        let a = &self.autopilot;
        check(
            ros_topic_ok(&a.cmd_vel_topic),
            "autopilot.cmd_vel_topic",
            &a.cmd_vel_topic,
            "must be an absolute ROS 2 topic name: '/' then tokens of letters, digits and '_' \
             (not starting with a digit), separated by single '/'",
        )?;
        check(
            a.cmd_vel_hz.is_finite() && (10.0..=1000.0).contains(&a.cmd_vel_hz),
            "autopilot.cmd_vel_hz",
            a.cmd_vel_hz,
            "must be 10..=1000 (the zero-twist watchdog publishes at this rate)",
        )?;
        check(
            a.cmd_vel_timeout_s.is_finite()
                && a.cmd_vel_timeout_s > 0.0
                && a.cmd_vel_timeout_s <= 2.0
                && a.cmd_vel_timeout_s * a.cmd_vel_hz >= 2.0,
            "autopilot.cmd_vel_timeout_s",
            a.cmd_vel_timeout_s,
            "must be at least two periods of autopilot.cmd_vel_hz and at most 2 s (longer \
             and the zero-twist watchdog lets a stalled pipeline's last command drive on)",
        )?;
        if a.kind != AutopilotKind::Ros2CmdVel {
            return Ok(());
        }
        check(
            !self.mavlink.arm,
            "mavlink.arm",
            self.mavlink.arm,
            "must be false with [autopilot] kind = \"ros2-cmd-vel\": a ROS base driver is not \
             armed over MAVLink (enable its motors on the driver's side)",
        )?;
        check(
            !a.rearm_after_reboot,
            "autopilot.rearm_after_reboot",
            a.rearm_after_reboot,
            "must be false with [autopilot] kind = \"ros2-cmd-vel\": there is no autopilot to \
             re-arm",
        )?;
        check(
            !matches!(self.inputs.odometry, OdometryInput::Mavlink),
            "inputs.odometry.kind",
            "\"mavlink\"",
            "must be \"ros2\" with [autopilot] kind = \"ros2-cmd-vel\": there is no MAVLink \
             link to take the pose from (use the driver's or the LiDAR odometry's topic)",
        )
    }

    fn validate_inputs(&self) -> Result<(), ConfigError> {
        let i = &self.inputs;
        if let Some(d) = i.domain_id {
            check(
                d <= 232,
                "inputs.domain_id",
                d,
                "must be 0..=232 (DDS port mapping)",
            )?;
        }
        positive("inputs.silence_timeout_s", i.silence_timeout_s)?;
        let topic = |key: &'static str, r: &Ros2Input| {
            check(
                r.topic.is_empty() || r.topic.starts_with('/'),
                key,
                &r.topic,
                "must be empty (the [topics] entry) or an absolute ROS topic name",
            )
        };
        match &i.lidar {
            LidarInput::Ros2(r) => topic("inputs.lidar.topic", r)?,
            LidarInput::OusterUdp(o) => validate_ouster(o)?,
        }
        let EventsInput::Ros2(r) = &i.events;
        topic("inputs.events.topic", r)?;
        if let OdometryInput::Ros2(r) = &i.odometry {
            topic("inputs.odometry.topic", r)?;
        }
        Ok(())
    }

    /// The sensor head as the core needs it.
    pub fn sensor_rig(&self) -> SensorRig {
        let c = &self.camera;
        let l = &self.lidar;
        SensorRig {
            intrinsics: Intrinsics {
                fx: c.fx,
                fy: c.fy,
                cx: c.cx,
                cy: c.cy,
                width: c.width,
                height: c.height,
            },
            camera: CameraMount {
                translation: Point3::new(c.mount.x, c.mount.y, c.mount.z),
                yaw: c.mount.yaw_deg.to_radians(),
            },
            lidar: LidarMount {
                translation: Point3::new(l.mount.x, l.mount.y, l.mount.z),
                yaw: l.mount.yaw_deg.to_radians(),
            },
        }
    }

    /// The track's parameters as the core needs them.
    pub fn track_params(&self) -> TrackParams {
        let t = &self.track;
        TrackParams {
            accel_noise: t.accel_noise,
            meas_sigma: t.meas_sigma,
            gate_chi2: t.gate_chi2,
            confirm_hits: t.confirm_hits,
            coast_timeout_us: (t.coast_timeout_s as f64 * 1e6) as u64,
            max_speed: t.max_speed,
            ..TrackParams::default()
        }
    }

    /// The reference logic's parameters as the core needs them.
    pub fn reference_params(&self) -> ReferenceParams {
        ReferenceParams {
            standoff: self.fusion.standoff,
            follow_distance: self.fusion.follow_distance,
            stop_assumed_after_s: self.fusion.stop_assumed_after_s,
        }
    }

    /// The pairing gate in radians.
    pub fn pairing_gate(&self) -> f32 {
        self.fusion.pairing_gate_deg.to_radians()
    }

    /// The tracker's parameters (pairing, grouping, track, reference) as the core needs them.
    pub fn tracker_params(&self) -> TrackerParams {
        TrackerParams {
            rig: self.sensor_rig(),
            pairing_gate: self.pairing_gate(),
            camera_gate: self.fusion.camera_gate_deg.to_radians(),
            person_radius: self.fusion.person_radius,
            track: self.track_params(),
            reference: self.reference_params(),
        }
    }

    /// The controller's parameters as the core needs them (the rest at the core's defaults).
    pub fn nmpc_params(&self) -> NmpcParams {
        let n = &self.nmpc;
        let d = NmpcParams::default();
        NmpcParams {
            dt: n.dt,
            w_position: n.w_position,
            w_heading: n.w_heading,
            w_terminal: n.w_terminal,
            w_v: n.w_v,
            w_omega: n.w_omega,
            w_dv: n.w_dv,
            w_domega: n.w_domega,
            v_min: n.v_min,
            v_max: n.v_max,
            omega_max: n.omega_max,
            dv_max: n.dv_max,
            domega_max: n.domega_max,
            standoff_margin: n.standoff_margin,
            max_sqp_iterations: n.max_sqp_iterations,
            qp: subtrack_core::nmpc::qp::QpSettings {
                max_iterations: n.max_qp_iterations,
                ..d.qp
            },
            ..d
        }
    }

    /// NMPC horizon in steps.
    pub fn nmpc_steps(&self) -> usize {
        (self.nmpc.horizon_s / self.nmpc.dt).round() as usize
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::panic)]
mod tests {
    use super::*;

    const EXAMPLE: &str = include_str!("../pioneer3at-os0-evk4.toml");

    #[test]
    fn the_example_config_is_valid_and_core_accepts_it() {
        let cfg = RobotConfig::from_toml(EXAMPLE, "example").unwrap();
        assert_eq!(cfg.lidar.channels, 128);
        assert_eq!(cfg.lidar.columns, 1024);
        assert_eq!(cfg.camera.width, 1280);
        cfg.sensor_rig().validate().unwrap();
        assert_eq!(
            cfg.sensor_rig(),
            PAPER_RIG,
            "the example is the paper's rig"
        );
        cfg.track_params().validate().unwrap();
        cfg.reference_params().validate().unwrap();
        cfg.tracker_params().validate().unwrap();
        cfg.nmpc_params().validate().unwrap();
        assert_eq!(
            cfg.nmpc_params(),
            NmpcParams {
                v_min: 0.0,
                ..NmpcParams::default()
            },
            "the example lists the core's defaults, with no reverse for the PX4 rover"
        );
        assert_eq!(cfg.nmpc_steps(), 40);
    }

    #[test]
    fn defaults_round_trip_through_toml() {
        let d = RobotConfig::default();
        d.validate().unwrap();
        let back = RobotConfig::from_toml(&d.to_toml().unwrap(), "defaults").unwrap();
        assert_eq!(back, d);
    }

    #[test]
    fn an_unknown_key_is_an_error_that_names_it() {
        let err = RobotConfig::from_toml("[nmpc]\nv_maximum = 2.0\n", "t.toml").unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("v_maximum") && msg.contains("t.toml"), "{msg}");
        let err = RobotConfig::from_toml("[nmpcc]\n", "t.toml").unwrap_err();
        assert!(err.to_string().contains("nmpcc"), "{err}");
    }

    #[test]
    fn out_of_range_values_name_the_key() {
        for (text, key) in [
            ("[nmpc]\nv_max = -1.0\n", "nmpc.v_max"),
            ("[fusion]\nstandoff = 0.0\n", "fusion.standoff"),
            (
                "[fusion]\nfollow_distance = 1.0\n",
                "fusion.follow_distance",
            ),
            ("[lidar]\nscan_hz = 15.0\n", "lidar.scan_hz"),
            ("[lidar]\ncolumns = 2048\nscan_hz = 20.0\n", "lidar.columns"),
            ("[events]\nband_hz = [12.0, 8.0]\n", "events.band_hz"),
            ("[nmpc]\nhorizon_s = 2.01\n", "nmpc.horizon_s"),
            (
                "[nmpc]\nmax_sqp_iterations = 0\n",
                "nmpc.max_sqp_iterations",
            ),
            ("[fusion]\nperson_radius = -0.1\n", "fusion.person_radius"),
            ("[mavlink]\nsetpoint_hz = 5.0\n", "mavlink.setpoint_hz"),
            ("[nmpc]\nv_min = -0.5\n", "nmpc.v_min"),
            ("[autopilot]\nyaw_p = 0.0\n", "autopilot.yaw_p"),
            (
                "[mavlink]\nheartbeat_timeout_s = 3.0\nheartbeat_stale_s = 2.0\n",
                "mavlink.heartbeat_stale_s",
            ),
            ("[mavlink]\nurl = \"tcp:1.2.3.4:5\"\n", "mavlink.url"),
            (
                "[mavlink]\nsigning_key_hex = \"abc\"\n",
                "mavlink.signing_key_hex",
            ),
            ("[camera]\ncx = 5000.0\n", "camera.cx"),
            ("[topics]\nodom = \"odom\"\n", "topics.odom"),
        ] {
            match RobotConfig::from_toml(text, "t.toml") {
                Err(ConfigError::OutOfRange { key: k, .. }) => assert_eq!(k, key, "{text}"),
                other => panic!("{text}: expected {key} out of range, got {other:?}"),
            }
        }
    }

    #[test]
    fn the_cmd_vel_profile_parses_and_refuses_what_contradicts_it() {
        let ok = "[autopilot]\nkind = \"ros2-cmd-vel\"\ncmd_vel_topic = \"/p3at/cmd_vel\"\n\
                  [nmpc]\nv_min = -0.5\n";
        let c = RobotConfig::from_toml(ok, "t.toml").unwrap();
        assert_eq!(c.autopilot.kind, AutopilotKind::Ros2CmdVel);
        assert_eq!(c.autopilot.cmd_vel_topic, "/p3at/cmd_vel");
        assert_eq!(RobotConfig::default().autopilot.cmd_vel_topic, "/cmd_vel");
        let k = "[autopilot]\nkind = \"ros2-cmd-vel\"\n";
        for (text, key) in [
            (format!("{k}[mavlink]\narm = true\n"), "mavlink.arm"),
            (
                format!("{k}rearm_after_reboot = true\n"),
                "autopilot.rearm_after_reboot",
            ),
            (
                format!("{k}[inputs.odometry]\nkind = \"mavlink\"\n"),
                "inputs.odometry.kind",
            ),
            (format!("{k}cmd_vel_hz = 5.0\n"), "autopilot.cmd_vel_hz"),
            (
                format!("{k}cmd_vel_timeout_s = 0.05\n"),
                "autopilot.cmd_vel_timeout_s",
            ),
            (
                format!("{k}cmd_vel_timeout_s = 1e20\n"),
                "autopilot.cmd_vel_timeout_s",
            ),
        ] {
            match RobotConfig::from_toml(&text, "t.toml") {
                Err(ConfigError::OutOfRange { key: got, .. }) => assert_eq!(got, key, "{text}"),
                other => panic!("{text}: expected {key} refused, got {other:?}"),
            }
        }
        for bad in [
            "cmd_vel",
            "/",
            "/cmd vel",
            "//cmd_vel",
            "/cmd_vel/",
            "/1cmd",
            "/a-b",
        ] {
            let text = format!("{k}cmd_vel_topic = \"{bad}\"\n");
            match RobotConfig::from_toml(&text, "t.toml") {
                Err(ConfigError::OutOfRange { key, .. }) => {
                    assert_eq!(key, "autopilot.cmd_vel_topic", "{bad}")
                }
                other => panic!("{bad}: expected the topic refused, got {other:?}"),
            }
        }
        // The MAVLink-only rules stay with their profiles: arming is fine for PX4.
        assert!(RobotConfig::from_toml("[mavlink]\narm = true\n", "t.toml").is_ok());
    }

    #[test]
    fn inputs_parse_and_name_their_keys() {
        let text = "[inputs]\ndomain_id = 7\n[inputs.lidar]\nkind = \"ouster-udp\"\n\
                    metadata = \"os0.json\"\n[inputs.odometry]\nkind = \"mavlink\"\n";
        let cfg = RobotConfig::from_toml(text, "t.toml").unwrap();
        assert_eq!(cfg.inputs.domain_id, Some(7));
        let LidarInput::OusterUdp(o) = &cfg.inputs.lidar else {
            panic!("{:?}", cfg.inputs.lidar)
        };
        assert_eq!(
            (o.lidar_port, o.imu_port, o.address.as_str()),
            (7502, 7503, "0.0.0.0")
        );
        assert_eq!(cfg.inputs.odometry, OdometryInput::Mavlink);
        let back = RobotConfig::from_toml(&cfg.to_toml().unwrap(), "back").unwrap();
        assert_eq!(back, cfg);
        let EventsInput::Ros2(e) = &cfg.inputs.events;
        assert_eq!(e.topic_or(&cfg.topics.events), "/event_camera/events");
        let example = RobotConfig::from_toml(EXAMPLE, "example").unwrap();
        assert_eq!(
            example.inputs,
            Inputs::default(),
            "the example lists the defaults"
        );
        for (text, key) in [
            ("[inputs]\ndomain_id = 300\n", "inputs.domain_id"),
            (
                "[inputs.lidar]\nkind = \"ouster-udp\"\n",
                "inputs.lidar.metadata",
            ),
            (
                "[inputs.lidar]\nkind = \"ouster-udp\"\nmetadata = \"m\"\naddress = \"os\"\n",
                "inputs.lidar.address",
            ),
            (
                "[inputs.lidar]\nkind = \"ouster-udp\"\nmetadata = \"m\"\nimu_port = 7502\n",
                "inputs.lidar.imu_port",
            ),
            (
                "[inputs.events]\nkind = \"ros2\"\ntopic = \"ev\"\n",
                "inputs.events.topic",
            ),
            (
                "[inputs]\nsilence_timeout_s = 0.0\n",
                "inputs.silence_timeout_s",
            ),
        ] {
            match RobotConfig::from_toml(text, "t.toml") {
                Err(ConfigError::OutOfRange { key: k, .. }) => assert_eq!(k, key, "{text}"),
                other => panic!("{text}: expected {key} out of range, got {other:?}"),
            }
        }
        let err = RobotConfig::from_toml("[inputs.lidar]\nkind = \"velodyne\"\n", "t.toml");
        assert!(err.unwrap_err().to_string().contains("velodyne"));
        let err = RobotConfig::from_toml("[inputs.lidar]\nkind = \"ros2\"\nport = 1\n", "t");
        assert!(err.unwrap_err().to_string().contains("port"));
    }

    #[test]
    fn a_missing_file_names_the_path() {
        let err = RobotConfig::from_file(Path::new("/nonexistent/robot.toml")).unwrap_err();
        assert!(err.to_string().contains("/nonexistent/robot.toml"));
    }
}
