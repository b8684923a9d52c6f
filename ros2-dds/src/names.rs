//! ROS 2 names and their DDS spellings: topic `/x/y` is DDS topic `rt/x/y`, message type
//! `pkg/msg/T` is DDS type `pkg::msg::dds_::T_` (ros2-client's mapping, the one every
//! ROS 2 middleware uses).

use crate::DdsError;
use ros2_client::{MessageTypeName, Name, NodeName};

/// An absolute ROS 2 topic name with its DDS topic name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RosTopic {
    ros: String,
    dds: String,
}

impl RosTopic {
    /// Checks a ROS 2 topic name (absolute: `/ouster/points`) and maps it to DDS.
    pub fn new(name: &str) -> Result<Self, DdsError> {
        let bad = |reason: String| DdsError::BadTopic {
            name: name.to_owned(),
            reason,
        };
        if !name.starts_with('/') {
            return Err(bad("must be absolute (start with '/')".into()));
        }
        let parsed = Name::parse(name).map_err(|e| bad(e.to_string()))?;
        // The node only matters for relative names, which were refused above.
        let node = NodeName::new("/", "subtrack").map_err(|e| bad(e.to_string()))?;
        Ok(Self {
            ros: name.to_owned(),
            dds: parsed.to_dds_name("rt", &node, ""),
        })
    }

    /// The ROS 2 name, e.g. `/ouster/points`.
    pub fn ros(&self) -> &str {
        &self.ros
    }

    /// The DDS topic name, e.g. `rt/ouster/points`.
    pub fn dds(&self) -> &str {
        &self.dds
    }
}

/// A ROS 2 message type (`package/msg/Type`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RosType {
    package: String,
    name: String,
}

impl RosType {
    /// Parses `package/msg/Type`, e.g. `sensor_msgs/msg/PointCloud2`.
    pub fn new(full: &str) -> Result<Self, DdsError> {
        let bad = || DdsError::BadType {
            name: full.to_owned(),
        };
        let mut parts = full.split('/');
        let (Some(package), Some("msg"), Some(name), None) =
            (parts.next(), parts.next(), parts.next(), parts.next())
        else {
            return Err(bad());
        };
        let ident = |s: &str| {
            !s.is_empty()
                && s.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_')
                && !s.as_bytes()[0].is_ascii_digit()
        };
        if !ident(package) || !ident(name) {
            return Err(bad());
        }
        Ok(Self {
            package: package.to_owned(),
            name: name.to_owned(),
        })
    }

    /// The ROS 2 spelling, `package/msg/Type`.
    pub fn ros(&self) -> String {
        format!("{}/msg/{}", self.package, self.name)
    }

    /// The DDS type name, e.g. `sensor_msgs::msg::dds_::PointCloud2_`.
    pub fn dds(&self) -> String {
        self.type_name().dds_msg_type()
    }

    pub(crate) fn type_name(&self) -> MessageTypeName {
        MessageTypeName::new(&self.package, &self.name)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn topics_map_to_rt_names() {
        let t = RosTopic::new("/ouster/points").unwrap();
        assert_eq!(t.dds(), "rt/ouster/points");
        assert_eq!(RosTopic::new("/odom").unwrap().dds(), "rt/odom");
        assert_eq!(
            RosTopic::new("/event_camera/events").unwrap().dds(),
            "rt/event_camera/events"
        );
    }

    #[test]
    fn bad_topics_are_refused_by_name() {
        for n in ["odom", "/a//b", "/a/", "/1a", ""] {
            let e = RosTopic::new(n).unwrap_err();
            assert!(matches!(e, DdsError::BadTopic { .. }), "{n}: {e}");
        }
    }

    #[test]
    fn types_map_to_dds_names() {
        let t = RosType::new("sensor_msgs/msg/PointCloud2").unwrap();
        assert_eq!(t.dds(), "sensor_msgs::msg::dds_::PointCloud2_");
        let t = RosType::new("event_camera_msgs/msg/EventPacket").unwrap();
        assert_eq!(t.dds(), "event_camera_msgs::msg::dds_::EventPacket_");
        assert_eq!(t.ros(), "event_camera_msgs/msg/EventPacket");
        for bad in [
            "nav_msgs/Odometry",
            "nav_msgs/srv/Odometry",
            "a/msg/b/c",
            "/msg/T",
        ] {
            assert!(RosType::new(bad).is_err(), "{bad}");
        }
    }
}
