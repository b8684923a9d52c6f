#![doc = include_str!("../README.md")]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

mod error;
mod names;
mod node;
mod publisher;
mod qos;
mod raw;
mod subscription;

pub use error::{Cause, DdsError};
pub use names::{RosTopic, RosType};
pub use node::{DdsNode, MAX_DOMAIN_ID, resolve_domain_id};
pub use publisher::RawPublisher;
pub use qos::Qos;
pub use raw::RawCdr;
pub use subscription::{RawMessage, RawSubscription, timestamp_from_ns, timestamp_ns};

/// The ROS 2 types subtrack reads and writes, spelled as ROS 2 names them.
pub mod types {
    /// `sensor_msgs/msg/PointCloud2` (ouster-ros's `/ouster/points`).
    pub const POINT_CLOUD2: &str = "sensor_msgs/msg/PointCloud2";
    /// `event_camera_msgs/msg/EventPacket` (metavision_driver's `/event_camera/events`).
    pub const EVENT_PACKET: &str = "event_camera_msgs/msg/EventPacket";
    /// `nav_msgs/msg/Odometry` (a LiDAR odometry node's output).
    pub const ODOMETRY: &str = "nav_msgs/msg/Odometry";
    /// `geometry_msgs/msg/Twist` (`cmd_vel`).
    pub const TWIST: &str = "geometry_msgs/msg/Twist";
}
