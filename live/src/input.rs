//! The live inputs a configuration names, and the threads that read them.

use crate::LiveError;
use std::sync::mpsc::SyncSender;
use std::sync::{
    Arc,
    atomic::{AtomicBool, Ordering},
};
use std::time::Duration;
use subtrack_config::{EventsInput, LidarInput, OdometryInput, OusterUdpInput, RobotConfig};
use subtrack_dds::{DdsNode, Qos, RawSubscription, types};
use subtrack_perception::ros::{decode, schemas};

/// One message from an input.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Sample {
    /// Index of the input in the plan.
    pub input: usize,
    /// The message as little-endian ROS 2 CDR (encapsulation header included).
    pub cdr: Vec<u8>,
    /// The sensor's own time, ns: the message's header stamp (for Ouster UDP, the
    /// packets' timestamps in the sensor's timestamp mode); `None` when it reads 0.
    pub sensor_time_ns: Option<u64>,
    /// The host's wall clock when the message arrived, ns since the Unix epoch.
    pub receive_time_ns: u64,
    /// Losses of this input so far: DDS samples missing from the writer's sequence,
    /// or, for Ouster UDP, lidar packets missing from the frame and column ids.
    pub lost: u64,
}

/// Where an input comes from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SourcePlan {
    /// A ROS 2 topic over DDS, matched with the sensor-data QoS.
    Ros2 {
        /// The ROS 2 topic.
        topic: String,
    },
    /// An Ouster sensor's UDP packets.
    OusterUdp(OusterUdpInput),
    /// The autopilot's MAVLink ODOMETRY (read by the bridge, not opened here).
    Mavlink,
}

/// One input to open.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InputPlan {
    /// Its name in reports: `lidar`, `events` or `odometry`.
    pub name: &'static str,
    /// The ROS 2 type of its messages (`sensor_msgs/msg/PointCloud2`, …).
    pub ros_type: &'static str,
    /// The topic it is recorded under (the ROS 2 topic, or `[topics]` for UDP input).
    pub topic: String,
    /// Where it comes from.
    pub source: SourcePlan,
}

/// The inputs of `cfg`'s `[inputs]`, in the order lidar, events, odometry.
pub fn plan(cfg: &RobotConfig) -> Vec<InputPlan> {
    let (i, t) = (&cfg.inputs, &cfg.topics);
    let lidar = match &i.lidar {
        LidarInput::Ros2(r) => ros2(r.topic_or(&t.points)),
        LidarInput::OusterUdp(o) => SourcePlan::OusterUdp(o.clone()),
    };
    let EventsInput::Ros2(e) = &i.events;
    let odom = match &i.odometry {
        OdometryInput::Ros2(r) => ros2(r.topic_or(&t.odom)),
        OdometryInput::Mavlink => SourcePlan::Mavlink,
    };
    let topic_of = |s: &SourcePlan, default: &str| match s {
        SourcePlan::Ros2 { topic } => topic.clone(),
        _ => default.to_owned(),
    };
    vec![
        InputPlan {
            name: "lidar",
            ros_type: types::POINT_CLOUD2,
            topic: topic_of(&lidar, &t.points),
            source: lidar,
        },
        InputPlan {
            name: "events",
            ros_type: types::EVENT_PACKET,
            topic: e.topic_or(&t.events).to_owned(),
            source: ros2(e.topic_or(&t.events)),
        },
        InputPlan {
            name: "odometry",
            ros_type: types::ODOMETRY,
            topic: topic_of(&odom, &t.odom),
            source: odom,
        },
    ]
}

fn ros2(topic: &str) -> SourcePlan {
    SourcePlan::Ros2 {
        topic: topic.to_owned(),
    }
}

/// The `ros2msg` schema name MCAP records `ros_type` under (`pkg/msg/T`).
pub fn schema_of(ros_type: &str) -> &'static str {
    match ros_type {
        types::POINT_CLOUD2 => schemas::POINT_CLOUD2,
        types::EVENT_PACKET => schemas::EVENT_PACKET,
        _ => schemas::ODOMETRY,
    }
}

/// The header stamp of a CDR message of `ros_type`, ns; `None` if 0 or undecodable.
pub fn header_stamp_ns(ros_type: &str, cdr: &[u8]) -> Option<u64> {
    let ns = match ros_type {
        types::POINT_CLOUD2 => decode::point_cloud2(cdr).ok()?.header.stamp.as_nanos(),
        types::EVENT_PACKET => decode::event_packet(cdr).ok()?.header.stamp.as_nanos(),
        types::ODOMETRY => decode::odometry(cdr).ok()?.header.stamp.as_nanos(),
        _ => return None,
    };
    (ns != 0).then_some(ns)
}

/// Subscribes to a ROS 2 input.
pub fn open_ros2(
    node: &DdsNode,
    plan: &InputPlan,
    topic: &str,
) -> Result<RawSubscription, LiveError> {
    node.subscribe(topic, plan.ros_type, Qos::SensorData)
        .map_err(|source| LiveError::Dds {
            input: plan.name,
            source,
        })
}

/// What a reading thread reports to the listener.
#[derive(Debug)]
pub enum Event {
    /// A message.
    Sample(Sample),
    /// The input failed and its thread stopped.
    Failed(usize, String),
}

/// Reads `sub` until `stop` is set, sending each message as a [`Sample`]; `beat`s at
/// every turn (at least every 50 ms while the thread runs).
pub fn run_ros2(
    index: usize,
    ros_type: &'static str,
    mut sub: RawSubscription,
    tx: SyncSender<Event>,
    stop: Arc<AtomicBool>,
    beat: crate::watchdog::Beat,
) {
    while !stop.load(Ordering::Relaxed) {
        beat.beat();
        let m = match sub.recv(Duration::from_millis(50)) {
            Ok(Some(m)) => m,
            Ok(None) => continue,
            Err(e) => {
                let _ = tx.send(Event::Failed(index, e.to_string()));
                return;
            }
        };
        let sample = Sample {
            input: index,
            sensor_time_ns: header_stamp_ns(ros_type, &m.cdr),
            receive_time_ns: m.receive_time_ns,
            lost: sub.lost(),
            cdr: m.cdr,
        };
        if tx.send(Event::Sample(sample)).is_err() {
            return;
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn the_plan_follows_inputs_and_topics() {
        let d = plan(&RobotConfig::default());
        let names: Vec<_> = d.iter().map(|p| (p.name, p.topic.as_str())).collect();
        assert_eq!(
            names,
            [
                ("lidar", "/ouster/points"),
                ("events", "/event_camera/events"),
                ("odometry", "/odom")
            ]
        );
        assert!(
            d.iter()
                .all(|p| matches!(p.source, SourcePlan::Ros2 { .. }))
        );
        let text = "[topics]\npoints = \"/os/points\"\n[inputs.lidar]\nkind = \"ouster-udp\"\n\
                    metadata = \"m.json\"\n[inputs.events]\nkind = \"ros2\"\ntopic = \"/ev\"\n\
                    [inputs.odometry]\nkind = \"mavlink\"\n";
        let p = plan(&RobotConfig::from_toml(text, "t").unwrap());
        assert!(matches!(&p[0].source, SourcePlan::OusterUdp(o) if o.metadata == "m.json"));
        assert_eq!(
            p[0].topic, "/os/points",
            "UDP frames are recorded under topics.points"
        );
        assert_eq!(
            p[1].source,
            SourcePlan::Ros2 {
                topic: "/ev".into()
            }
        );
        assert_eq!(p[2].source, SourcePlan::Mavlink);
    }

    #[test]
    fn stamps_come_from_the_headers() {
        use subtrack_perception::ros::{Header, Odometry, Pose, encode};
        let h = Header::new(1_700_000_000_123_456_789, "odom");
        let cdr = encode::odometry(&Odometry::planar(
            h,
            "base",
            Pose::planar(0.0, 0.0, 0.0),
            0.0,
            0.0,
        ));
        assert_eq!(
            header_stamp_ns(types::ODOMETRY, &cdr),
            Some(1_700_000_000_123_456_789)
        );
        let h0 = Header::new(0, "odom");
        let cdr = encode::odometry(&Odometry::planar(
            h0,
            "base",
            Pose::planar(0.0, 0.0, 0.0),
            0.0,
            0.0,
        ));
        assert_eq!(
            header_stamp_ns(types::ODOMETRY, &cdr),
            None,
            "0 is no stamp"
        );
        assert_eq!(header_stamp_ns(types::POINT_CLOUD2, &[0, 1, 0, 0]), None);
    }
}
