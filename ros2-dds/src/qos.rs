//! The two QoS profiles subtrack uses, as ROS 2 defines them.

use ros2_client::{
    QosProfile,
    qos::{Durability, History, Reliability, WhenFull},
};
use std::time::Duration;

/// How a topic is matched.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Qos {
    /// ROS 2's sensor-data profile (`rmw_qos_profile_sensor_data`): best effort,
    /// volatile, keep last 5. What ouster-ros, metavision_driver and odometry nodes
    /// publish with; a best-effort reader also receives reliable writers.
    SensorData,
    /// ROS 2's default profile: reliable, volatile, keep last 10. What `cmd_vel`
    /// subscribers expect: a best-effort writer never reaches a reliable reader.
    Reliable,
}

impl Qos {
    /// The profile's history depth.
    pub fn depth(self) -> usize {
        match self {
            Qos::SensorData => 5,
            Qos::Reliable => 10,
        }
    }

    /// The ros2-client profile.
    pub fn profile(self) -> QosProfile {
        let base = QosProfile::subscription_default()
            .durability(Durability::Volatile)
            .history(History::KeepLast {
                depth: self.depth(),
            });
        match self {
            Qos::SensorData => base.reliability(Reliability::BestEffort),
            // A full send window waits this long before `publish` gives up.
            Qos::Reliable => base.reliability(Reliability::Reliable {
                when_full: WhenFull::Wait(Duration::from_millis(100)),
            }),
        }
    }

    /// The profile's name for logs and docs.
    pub fn name(self) -> &'static str {
        match self {
            Qos::SensorData => "sensor data (best effort, volatile, keep last 5)",
            Qos::Reliable => "reliable (volatile, keep last 10)",
        }
    }
}
