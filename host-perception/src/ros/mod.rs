//! ROS 2 messages: CDR decoding and encoding of the messages subtrack reads from logs
//! and writes for simulation, and their `ros2msg` schemas.
//!
//! Checked byte for byte against the independent `rosbags` implementation
//! (`tests/ros_cdr_rosbags.rs`, `tests-py/ros/`).

pub mod cdr;
pub mod msgs;
pub mod schemas;

pub use cdr::{CdrError, CdrReader, CdrWriter};
pub use msgs::{
    CameraInfo, EventPacket, Float64, Header, Image, Marker, MarkerArray, Odometry, Path,
    PointCloud2, PointField, Pose, PoseStamped, StdString, TfMessage, Time, TransformStamped,
    Twist,
};

/// One-call CDR encoders for the messages a simulator or a fixture writes.
pub mod encode {
    use super::msgs::{EventPacket, Odometry, PointCloud2, PoseStamped};

    /// A `sensor_msgs/msg/PointCloud2` as little-endian CDR.
    pub fn point_cloud2(msg: &PointCloud2<'_>) -> Vec<u8> {
        msg.encode()
    }
    /// An `event_camera_msgs/msg/EventPacket` as little-endian CDR.
    pub fn event_packet(msg: &EventPacket<'_>) -> Vec<u8> {
        msg.encode()
    }
    /// A `nav_msgs/msg/Odometry` as little-endian CDR.
    pub fn odometry(msg: &Odometry) -> Vec<u8> {
        msg.encode()
    }
    /// A `geometry_msgs/msg/PoseStamped` as little-endian CDR.
    pub fn pose_stamped(msg: &PoseStamped) -> Vec<u8> {
        msg.encode()
    }
}

/// One-call CDR decoders, the inverse of [`encode`].
pub mod decode {
    use super::cdr::CdrError;
    use super::msgs::{EventPacket, Odometry, PointCloud2, PoseStamped};

    /// A `sensor_msgs/msg/PointCloud2`, borrowing the point data.
    pub fn point_cloud2(buf: &[u8]) -> Result<PointCloud2<'_>, CdrError> {
        PointCloud2::decode(buf)
    }
    /// An `event_camera_msgs/msg/EventPacket`, borrowing the event bytes.
    pub fn event_packet(buf: &[u8]) -> Result<EventPacket<'_>, CdrError> {
        EventPacket::decode(buf)
    }
    /// A `nav_msgs/msg/Odometry`.
    pub fn odometry(buf: &[u8]) -> Result<Odometry, CdrError> {
        Odometry::decode(buf)
    }
    /// A `geometry_msgs/msg/PoseStamped`.
    pub fn pose_stamped(buf: &[u8]) -> Result<PoseStamped, CdrError> {
        PoseStamped::decode(buf)
    }
}
