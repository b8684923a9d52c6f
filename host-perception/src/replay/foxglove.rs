//! Small builders over the official Foxglove SDK's schema types (`foxglove::schemas`),
//! which the output topics are written with (protobuf encoding, the SDK's own
//! descriptors), and the one message of ours, `subtrack.Command` (JSON).
//!
//! No schema is copied here: the SDK carries the current definitions, so a field
//! Foxglove adds (as `SceneEntity.cylinders` was) is in every file we write.

use super::WriteError;
use foxglove::schemas::{Color, Duration, Pose, Quaternion, Timestamp, Vector3};
use serde::Serialize;

/// Where the Foxglove output topics go: replay's MCAP file ([`super::McapLogWriter`]) or
/// `run`'s live view (a WebSocket server). One mapping from a cycle to its messages
/// ([`super::OutputWriter`]) writes to either, so the file and the live view carry the
/// same channels (topic, schema, encoding) and the same bytes.
pub trait FoxgloveSink {
    /// Writes `msg`, of one of the official SDK's schemas (protobuf, the SDK's own
    /// descriptor as the channel's schema), on `topic` at `t_ns`.
    fn write_foxglove<T: foxglove::Encode>(
        &mut self,
        topic: &str,
        t_ns: u64,
        msg: &T,
    ) -> Result<(), WriteError>;

    /// Writes `msg` as JSON on `topic` at `t_ns`, its schema the JSON Schema
    /// `schema_json` named `schema`.
    fn write_json<T: Serialize>(
        &mut self,
        topic: &str,
        schema: &str,
        schema_json: &str,
        t_ns: u64,
        msg: &T,
    ) -> Result<(), WriteError>;
}

/// A Foxglove timestamp from microseconds.
pub fn time(us: u64) -> Timestamp {
    let sec = u32::try_from(us / 1_000_000).unwrap_or(u32::MAX);
    Timestamp::new(sec, ((us % 1_000_000) * 1_000) as u32)
}

/// A Foxglove duration from microseconds (saturating at `i32::MAX` seconds).
pub fn duration(us: u64) -> Duration {
    let sec = i32::try_from(us / 1_000_000).unwrap_or(i32::MAX);
    Duration::new(sec, ((us % 1_000_000) * 1_000) as u32)
}

/// A rotation by `yaw` (radians) about z.
pub fn yaw_quaternion(yaw: f64) -> Quaternion {
    let (s, c) = (yaw * 0.5).sin_cos();
    Quaternion {
        x: 0.0,
        y: 0.0,
        z: s,
        w: c,
    }
}

/// A vector.
pub fn vec3(x: f64, y: f64, z: f64) -> Vector3 {
    Vector3 { x, y, z }
}

/// A pose at `(x, y, z)` heading `yaw`.
pub fn pose(x: f64, y: f64, z: f64, yaw: f64) -> Pose {
    Pose {
        position: Some(vec3(x, y, z)),
        orientation: Some(yaw_quaternion(yaw)),
    }
}

/// A colour, components in 0..1.
pub const fn color(r: f64, g: f64, b: f64, a: f64) -> Color {
    Color { r, g, b, a }
}

/// Schema name of [`CommandMsg`].
pub const COMMAND_SCHEMA_NAME: &str = "subtrack.Command";

/// JSON Schema of [`CommandMsg`] (our own message; Foxglove plots its fields).
pub const COMMAND_SCHEMA: &str = r#"{"title":"subtrack.Command","type":"object","properties":{"timestamp":{"type":"object","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}},"required":["sec","nsec"]},"v":{"type":"number"},"omega":{"type":"number"},"case":{"type":"string"},"predicted":{"type":"boolean"},"status":{"type":"string"},"event_clusters":{"type":"integer"},"lidar_clusters":{"type":"integer"},"pairs":{"type":"integer"}},"required":["timestamp","v","omega","case","predicted","status","event_clusters","lidar_clusters","pairs"]}"#;

/// A time as our JSON messages write it (`{sec, nsec}`, as Foxglove reads JSON times).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct JsonTime {
    /// Seconds.
    pub sec: u64,
    /// Nanoseconds.
    pub nsec: u32,
}

impl JsonTime {
    /// From microseconds.
    pub fn from_micros(us: u64) -> Self {
        Self {
            sec: us / 1_000_000,
            nsec: ((us % 1_000_000) * 1_000) as u32,
        }
    }
}

/// `subtrack.Command`: the commanded velocities and what produced them.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CommandMsg {
    /// Time.
    pub timestamp: JsonTime,
    /// Linear speed, m/s.
    pub v: f64,
    /// Angular speed, rad/s.
    pub omega: f64,
    /// Reference case (`both`, `camera_only`, `lidar_only`, `hold`).
    pub case: &'static str,
    /// Whether the reference came from the track's prediction.
    pub predicted: bool,
    /// Controller status.
    pub status: &'static str,
    /// Event clusters in the window.
    pub event_clusters: u32,
    /// LiDAR clusters in the scan.
    pub lidar_clusters: u32,
    /// Accepted pairs.
    pub pairs: u32,
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use foxglove::Encode;

    #[test]
    fn times_split_into_seconds_and_nanoseconds() {
        let t = time(1_500_001);
        assert_eq!((t.sec(), t.nsec()), (1, 500_001_000));
        let d = duration(250_000);
        assert_eq!((d.sec(), d.nsec()), (0, 250_000_000));
    }

    #[test]
    fn sdk_schemas_are_protobuf_descriptors_with_every_primitive() {
        let s = foxglove::schemas::SceneUpdate::get_schema().unwrap();
        assert_eq!(s.name, "foxglove.SceneUpdate");
        assert_eq!(s.encoding, "protobuf");
        // The descriptor set names the primitives the hand-written copy lacked.
        let text = String::from_utf8_lossy(&s.data);
        for f in ["cylinders", "lines", "triangles", "models"] {
            assert!(text.contains(f), "{f}");
        }
        let v: serde_json::Value = serde_json::from_str(COMMAND_SCHEMA).unwrap();
        assert_eq!(v["title"], COMMAND_SCHEMA_NAME);
    }
}
