//! Writing MCAP logs: ROS 2 messages (`ros2msg` schemas, `cdr` encoding) for the
//! simulator and the fixtures, and Foxglove messages (the official SDK's schemas,
//! protobuf) for replay results.
//!
//! Output is deterministic: single-threaded zstd at a fixed level, a fixed library
//! string, no wall-clock time anywhere, channels numbered in order of first use.

use crate::ros::{EventPacket, Odometry, PointCloud2, PoseStamped, schemas};
use mcap::records::MessageHeader;
use std::collections::BTreeMap;
use std::io::{Seek, Write};
use thiserror::Error;

/// Why a log could not be written.
#[derive(Debug, Error)]
pub enum WriteError {
    /// The MCAP writer failed (I/O or a format rule), on this topic if any.
    #[error("writing MCAP{}: {source}", topic.as_ref().map(|t| format!(" topic {t}")).unwrap_or_default())]
    Mcap {
        /// The topic being written.
        topic: Option<String>,
        /// The underlying error.
        source: mcap::McapError,
    },
    /// A message could not be serialised to JSON.
    #[error("serialising a {schema} message to JSON: {source}")]
    Json {
        /// The schema.
        schema: String,
        /// The underlying error.
        source: serde_json::Error,
    },
    /// A payload could not be encoded (e.g. events the format cannot hold).
    #[error("encoding a payload: {0}")]
    Encode(String),
    /// A ROS schema this writer has no definition for.
    #[error("no ros2msg definition for schema {0}")]
    UnknownSchema(String),
}

/// The zstd level of a log by default (replay's results, `run`'s recording, `sensors
/// listen`): the cheapest level within 3 % of the best (`docs/benchmarks.md`).
pub const ZSTD_LEVEL: u32 = 3;

/// The zstd level of the demo's and the simulator's `run.mcap` (written faster than
/// real time, off the robot): the lowest that keeps the demo, event images included,
/// under 100 MB a minute (98.0 MB/min; level 3 gives 100.2; `docs/benchmarks.md`).
pub const SIM_ZSTD_LEVEL: u32 = 5;

/// Uncompressed bytes after which a chunk is closed.
pub const CHUNK_SIZE: u64 = 1024 * 1024;

struct Chan {
    id: u16,
    seq: u32,
}

/// An MCAP log writer with one channel per topic, deterministic output.
pub struct McapLogWriter<W: Write + Seek> {
    out: mcap::Writer<W>,
    /// By (topic, schema name): a copied input and an output may share a topic
    /// (`/tf_static`) with different schemas, each on its own channel.
    channels: BTreeMap<(String, String), Chan>,
    buf: Vec<u8>,
    points: PointRecord,
    /// Whether this is a ROS 2 bag (`ros2` profile): its channels then carry the
    /// `offered_qos_profiles` that rosbag2's player offers on playback.
    ros2: bool,
    /// Renders each cycle's event window when on ([`Self::with_event_images`]).
    events: Option<Box<super::event_image::EventImager>>,
}

impl<W: Write + Seek> McapLogWriter<W> {
    /// A writer with `profile` (`ros2` for ROS 2 logs, empty for mixed output), zstd chunks.
    pub fn new(w: W, profile: &str) -> Result<Self, WriteError> {
        Self::with_level(w, profile, ZSTD_LEVEL)
    }

    /// A writer with `profile` and zstd chunks at `level`.
    pub fn with_level(w: W, profile: &str, level: u32) -> Result<Self, WriteError> {
        let opts = mcap::WriteOptions::new()
            .profile(profile)
            .library(concat!("subtrack-perception/", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(level)
            .compression_threads(0)
            .chunk_size(Some(CHUNK_SIZE));
        Ok(Self {
            out: opts.create(w).map_err(|source| WriteError::Mcap {
                topic: None,
                source,
            })?,
            channels: BTreeMap::new(),
            buf: Vec::new(),
            points: PointRecord::Full,
            ros2: profile == "ros2",
            events: None,
        })
    }

    /// Keeps `points` of every `sensor_msgs/msg/PointCloud2` written from now on
    /// (default [`PointRecord::Full`]: as given).
    pub fn with_points(mut self, points: PointRecord) -> Self {
        self.points = points;
        self
    }

    /// Also decodes every `event_camera_msgs/msg/EventPacket` written from now on, so
    /// that [`write_ros_results`] adds each cycle's event image and the camera's
    /// calibration ([`ros_topic::EVENT_IMAGE`], [`ros_topic::CAMERA_INFO`]).
    pub fn with_event_images(mut self) -> Self {
        self.events = Some(Box::default());
        self
    }

    /// Keeps the events of `packet` (stamped `t_us`) for the event images without
    /// writing the packet (when event images are on).
    pub fn observe_event_packet(&mut self, t_us: u64, packet: &EventPacket<'_>) {
        if let Some(im) = self.events.as_mut() {
            im.push(t_us, packet);
        }
    }

    /// Writes the image of `window`'s events (its blinking clusters highlighted) and the
    /// calibration of `intrinsics`, stamped `stamp_ns`, in the `camera` frame; nothing
    /// when event images are off or no packet has been decoded yet.
    pub fn write_event_image(
        &mut self,
        intrinsics: &subtrack_core::frames::Intrinsics,
        window: &crate::fusion::EventWindow,
        stamp_ns: u64,
        t_ns: u64,
    ) -> Result<(), WriteError> {
        let Some(im) = self.events.as_mut() else {
            return Ok(());
        };
        let Some(frame) = im.render(window.t_start_us, window.t_end_us, &window.centroids) else {
            return Ok(());
        };
        let image = frame.ros(stamp_ns, frame::CAMERA).encode();
        self.write_cdr(ros_topic::EVENT_IMAGE, schemas::IMAGE, t_ns, &image)?;
        let info = super::event_image::camera_info(intrinsics, stamp_ns, frame::CAMERA);
        self.write_cdr(
            ros_topic::CAMERA_INFO,
            schemas::CAMERA_INFO,
            t_ns,
            &info.encode(),
        )
    }

    fn channel(
        &mut self,
        topic: &str,
        schema: &str,
        schema_encoding: &str,
        schema_data: &[u8],
        message_encoding: &str,
    ) -> Result<&mut Chan, WriteError> {
        let key = (topic.to_owned(), schema.to_owned());
        if !self.channels.contains_key(&key) {
            let err = |source| WriteError::Mcap {
                topic: Some(topic.to_owned()),
                source,
            };
            let sid = self
                .out
                .add_schema(schema, schema_encoding, schema_data)
                .map_err(err)?;
            let mut metadata = BTreeMap::new();
            if self.ros2 {
                metadata.insert(
                    "offered_qos_profiles".to_owned(),
                    offered_qos_profiles(topic),
                );
            }
            let id = self
                .out
                .add_channel(sid, topic, message_encoding, &metadata)
                .map_err(err)?;
            self.channels.insert(key.clone(), Chan { id, seq: 0 });
        }
        // Inserted just above when missing.
        self.channels
            .get_mut(&key)
            .ok_or_else(|| WriteError::UnknownSchema(schema.to_owned()))
    }

    fn put(
        &mut self,
        topic: &str,
        id: u16,
        seq: u32,
        t_ns: u64,
        data: &[u8],
    ) -> Result<(), WriteError> {
        self.out
            .write_to_known_channel(
                &MessageHeader {
                    channel_id: id,
                    sequence: seq,
                    log_time: t_ns,
                    publish_time: t_ns,
                },
                data,
            )
            .map_err(|source| WriteError::Mcap {
                topic: Some(topic.to_owned()),
                source,
            })
    }

    /// Writes an already-encoded CDR message of a ROS schema this crate knows
    /// (see [`schemas::definition`]) at `t_ns` (log and publish time).
    pub fn write_cdr(
        &mut self,
        topic: &str,
        schema: &str,
        t_ns: u64,
        cdr: &[u8],
    ) -> Result<(), WriteError> {
        let def = schemas::definition(schema)
            .ok_or_else(|| WriteError::UnknownSchema(schema.to_owned()))?;
        if schema == schemas::EVENT_PACKET
            && let Some(im) = self.events.as_mut()
        {
            match EventPacket::decode(cdr) {
                Ok(p) => {
                    let s = p.header.stamp.as_micros();
                    im.push(if s == 0 { t_ns / 1_000 } else { s }, &p);
                }
                Err(_) => im.undecoded += 1,
            }
        }
        let compacted;
        let cdr = match (schema, self.points) {
            (schemas::POINT_CLOUD2, PointRecord::None) => return Ok(()),
            (schemas::POINT_CLOUD2, PointRecord::Compact) => {
                let cloud = PointCloud2::decode(cdr)
                    .map_err(|e| WriteError::Encode(format!("topic {topic}: {e}")))?;
                compacted = compact_cloud(&cloud)?;
                &compacted[..]
            }
            _ => cdr,
        };
        let c = self.channel(topic, schema, "ros2msg", def.as_bytes(), "cdr")?;
        let (id, seq) = (c.id, c.seq);
        c.seq = c.seq.wrapping_add(1);
        if schema == schemas::IMAGE {
            return self.put_alone(topic, id, seq, t_ns, cdr);
        }
        self.put(topic, id, seq, t_ns, cdr)
    }

    /// Writes a message in a chunk of its own (the chunks before and after it closed).
    /// Images are written so: a mostly-zero image compressed in a chunk with point
    /// clouds and event packets costs a third more than alone (docs/benchmarks.md).
    fn put_alone(
        &mut self,
        topic: &str,
        id: u16,
        seq: u32,
        t_ns: u64,
        data: &[u8],
    ) -> Result<(), WriteError> {
        let err = |source| WriteError::Mcap {
            topic: Some(topic.to_owned()),
            source,
        };
        self.out.flush().map_err(err)?;
        self.put(topic, id, seq, t_ns, data)?;
        self.out.flush().map_err(err)
    }

    /// Copies a message of any schema as it is (for passing inputs through).
    #[allow(clippy::too_many_arguments)]
    pub fn write_raw(
        &mut self,
        topic: &str,
        schema: &str,
        schema_encoding: &str,
        schema_data: &[u8],
        message_encoding: &str,
        t_ns: u64,
        data: &[u8],
    ) -> Result<(), WriteError> {
        let c = self.channel(
            topic,
            schema,
            schema_encoding,
            schema_data,
            message_encoding,
        )?;
        let (id, seq) = (c.id, c.seq);
        c.seq = c.seq.wrapping_add(1);
        self.put(topic, id, seq, t_ns, data)
    }

    /// Writes a `sensor_msgs/msg/PointCloud2`.
    pub fn write_point_cloud(
        &mut self,
        topic: &str,
        t_ns: u64,
        msg: &PointCloud2<'_>,
    ) -> Result<(), WriteError> {
        self.write_cdr(topic, schemas::POINT_CLOUD2, t_ns, &msg.encode())
    }

    /// Writes an `event_camera_msgs/msg/EventPacket`.
    pub fn write_event_packet(
        &mut self,
        topic: &str,
        t_ns: u64,
        msg: &EventPacket<'_>,
    ) -> Result<(), WriteError> {
        self.write_cdr(topic, schemas::EVENT_PACKET, t_ns, &msg.encode())
    }

    /// Writes a `nav_msgs/msg/Odometry`.
    pub fn write_odometry(
        &mut self,
        topic: &str,
        t_ns: u64,
        msg: &Odometry,
    ) -> Result<(), WriteError> {
        self.write_cdr(topic, schemas::ODOMETRY, t_ns, &msg.encode())
    }

    /// Writes a `geometry_msgs/msg/PoseStamped`.
    pub fn write_pose_stamped(
        &mut self,
        topic: &str,
        t_ns: u64,
        msg: &PoseStamped,
    ) -> Result<(), WriteError> {
        self.write_cdr(topic, schemas::POSE_STAMPED, t_ns, &msg.encode())
    }

    /// Writes a JSON message whose schema is the JSON Schema `schema_json` named
    /// `schema` (e.g. `foxglove.SceneUpdate`).
    pub fn write_json<T: serde::Serialize>(
        &mut self,
        topic: &str,
        schema: &str,
        schema_json: &str,
        t_ns: u64,
        msg: &T,
    ) -> Result<(), WriteError> {
        let data = serde_json::to_vec(msg).map_err(|source| WriteError::Json {
            schema: schema.to_owned(),
            source,
        })?;
        let c = self.channel(topic, schema, "jsonschema", schema_json.as_bytes(), "json")?;
        let (id, seq) = (c.id, c.seq);
        c.seq = c.seq.wrapping_add(1);
        self.put(topic, id, seq, t_ns, &data)
    }

    /// Writes a message of one of the official Foxglove SDK's schemas (protobuf, with
    /// the SDK's own descriptor as the channel's schema) at `t_ns`.
    pub fn write_foxglove<T: foxglove::Encode>(
        &mut self,
        topic: &str,
        t_ns: u64,
        msg: &T,
    ) -> Result<(), WriteError> {
        self.buf.clear();
        msg.encode(&mut self.buf)
            .map_err(|e| WriteError::Encode(format!("topic {topic}: {e}")))?;
        let schema = T::get_schema().ok_or_else(|| {
            WriteError::UnknownSchema(format!("(no SDK schema for topic {topic})"))
        })?;
        let enc = T::get_message_encoding();
        let c = self.channel(topic, &schema.name, &schema.encoding, &schema.data, &enc)?;
        let (id, seq) = (c.id, c.seq);
        c.seq = c.seq.wrapping_add(1);
        let data = std::mem::take(&mut self.buf);
        let r = self.put(topic, id, seq, t_ns, &data);
        self.buf = data;
        r
    }

    /// Writes the summary and closes the file; returns the inner writer.
    pub fn finish(mut self) -> Result<W, WriteError> {
        self.out.finish().map_err(|source| WriteError::Mcap {
            topic: None,
            source,
        })?;
        let mut w = self.out.into_inner();
        w.flush().map_err(|e| WriteError::Mcap {
            topic: None,
            source: mcap::McapError::Io(e),
        })?;
        Ok(w)
    }
}

impl<W: Write + Seek> super::foxglove::FoxgloveSink for McapLogWriter<W> {
    fn write_foxglove<T: foxglove::Encode>(
        &mut self,
        topic: &str,
        t_ns: u64,
        msg: &T,
    ) -> Result<(), WriteError> {
        McapLogWriter::write_foxglove(self, topic, t_ns, msg)
    }

    fn write_json<T: serde::Serialize>(
        &mut self,
        topic: &str,
        schema: &str,
        schema_json: &str,
        t_ns: u64,
        msg: &T,
    ) -> Result<(), WriteError> {
        McapLogWriter::write_json(self, topic, schema, schema_json, t_ns, msg)
    }
}

/// The `offered_qos_profiles` of `topic` in a ROS 2 bag: the YAML list rosbag2 records
/// (one profile; the keys of `rosbag2_storage/qos.cpp`), which `ros2 bag play` offers
/// again. `/tf_static` is reliable and transient-local with depth 1, as tf2's static
/// broadcaster publishes it, so that a late subscriber still gets the tree; the
/// sensors' topics (`/ouster/points`, `/event_camera/events`) best effort, volatile,
/// depth 5, the sensor-data profile ouster-ros and metavision_driver publish with
/// (docs/formats.md); every other topic reliable and volatile. Policies are written as rmw's integers (history
/// 1 keep-last; reliability 1 reliable, 2 best effort; durability 1 transient-local, 2 volatile;
/// liveliness 1 automatic), not as names: rosbag2's MCAP reader parses the string as
/// bag version 2, where those keys are integers. Durations are rmw's infinite
/// (9223372036 s 854775807 ns), as Humble and later record them.
pub fn offered_qos_profiles(topic: &str) -> String {
    let (depth, reliability, durability) = match topic {
        "/tf_static" => (1, 1, 1),
        "/tf" => (100, 1, 2),
        "/ouster/points" | "/event_camera/events" => (5, 2, 2),
        _ => (10, 1, 2),
    };
    let inf = "\n    sec: 9223372036\n    nsec: 854775807";
    format!(
        "- history: 1\n  depth: {depth}\n  reliability: {reliability}\n  durability: {durability}\n  \
         deadline:{inf}\n  lifespan:{inf}\n  liveliness: 1\n  liveliness_lease_duration:{inf}\n  \
         avoid_ros_namespace_conventions: false"
    )
}

/// The frame names every output uses (sim, replay and run alike).
pub mod frame {
    /// The world frame (odometry origin).
    pub const ODOM: &str = "odom";
    /// The robot body.
    pub const BASE_LINK: &str = "base_link";
    /// The Ouster's housing frame, which its point clouds are stamped with.
    pub const OS_SENSOR: &str = "os_sensor";
    /// The Ouster's lidar frame (connector forward: 180° about z from `os_sensor`).
    pub const OS_LIDAR: &str = "os_lidar";
    /// The event camera's optical frame (z along the optical axis, x right, y down, as
    /// ROS camera frames and Foxglove's image panels expect).
    pub const CAMERA: &str = "camera";
}

/// Height of `os_lidar` above `os_sensor` on an OS0 (its `lidar_to_sensor_transform`,
/// 36.18 mm; another OS0 revision reports 38.195 mm).
pub const OS0_LIDAR_Z_M: f64 = 0.036_18;

pub use super::tf::Transform;
use super::tf::quat_mul;

fn yaw_q(yaw: f64) -> [f64; 4] {
    let (s, c) = (yaw * 0.5).sin_cos();
    [0.0, 0.0, s, c]
}

/// The one frame tree of every output: `odom → base_link → os_sensor → os_lidar` and
/// `base_link → camera`, the static part from the sensor rig.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameTree {
    /// World frame name (`odom` unless configured).
    pub world: String,
    /// Robot frame name (`base_link` unless configured).
    pub robot: String,
    /// The mountings.
    pub rig: subtrack_core::frames::SensorRig,
    /// The frame the rig's LiDAR mount places (the clouds' frame): `os_sensor` unless
    /// the log's transforms placed another ([`FrameTree::with_lidar_frame`]).
    pub lidar_frame: String,
}

impl FrameTree {
    /// The tree of `rig` with the given world and robot frame names.
    pub fn new(world: &str, robot: &str, rig: subtrack_core::frames::SensorRig) -> Self {
        Self {
            world: world.to_owned(),
            robot: robot.to_owned(),
            rig,
            lidar_frame: frame::OS_SENSOR.to_owned(),
        }
    }

    /// The same tree with the rig's LiDAR mount placing `lidar_frame` (the clouds'
    /// frame, when a log's transforms placed it).
    pub fn with_lidar_frame(mut self, lidar_frame: &str) -> Self {
        lidar_frame
            .trim_start_matches('/')
            .clone_into(&mut self.lidar_frame);
        self
    }

    /// The static transforms (for `/tf_static`): the rig's LiDAR mount is
    /// `base_link →` the clouds' frame (`os_sensor` by default), the Ouster's own
    /// `os_sensor → os_lidar` (its inverse when the clouds are in `os_lidar`, nothing
    /// for another frame), and the camera's optical frame in `base_link`.
    pub fn statics(&self) -> Vec<Transform> {
        let l = self.rig.lidar;
        let cam = self.rig.camera_origin_in_robot();
        // Optical axes (z forward, x right, y down) in a body frame (x forward, z up).
        let optical = [-0.5, 0.5, -0.5, 0.5];
        let cam_yaw = f64::from(l.yaw) + f64::from(self.rig.camera.yaw);
        let t = |parent: &str, child: &str, translation, rotation| Transform {
            parent: parent.to_owned(),
            child: child.to_owned(),
            translation,
            rotation,
        };
        let mount = [
            f64::from(l.translation.x),
            f64::from(l.translation.y),
            f64::from(l.translation.z),
        ];
        let mut out = vec![t(
            &self.robot,
            &self.lidar_frame,
            mount,
            yaw_q(f64::from(l.yaw)),
        )];
        // The Ouster's own pair; the inverse of a yaw of π and a lift is the same yaw
        // and a drop.
        let pi = yaw_q(std::f64::consts::PI);
        match self.lidar_frame.as_str() {
            frame::OS_SENSOR => out.push(t(
                frame::OS_SENSOR,
                frame::OS_LIDAR,
                [0.0, 0.0, OS0_LIDAR_Z_M],
                pi,
            )),
            frame::OS_LIDAR => out.push(t(
                frame::OS_LIDAR,
                frame::OS_SENSOR,
                [0.0, 0.0, -OS0_LIDAR_Z_M],
                pi,
            )),
            _ => {}
        }
        out.push(t(
            &self.robot,
            frame::CAMERA,
            [f64::from(cam.x), f64::from(cam.y), f64::from(cam.z)],
            quat_mul(yaw_q(cam_yaw), optical),
        ));
        out
    }

    /// The moving transform (for `/tf`): the robot's planar pose in the world.
    pub fn odometry(&self, x: f64, y: f64, yaw: f64) -> Transform {
        Transform {
            parent: self.world.clone(),
            child: self.robot.clone(),
            translation: [x, y, 0.0],
            rotation: yaw_q(yaw),
        }
    }

    /// `transforms` as a ROS 2 `tf2_msgs/msg/TFMessage` stamped `t_ns`.
    pub fn ros(transforms: &[Transform], t_ns: u64) -> crate::ros::TfMessage {
        crate::ros::TfMessage {
            transforms: transforms
                .iter()
                .map(|t| crate::ros::TransformStamped {
                    header: crate::ros::Header::new(t_ns, &t.parent),
                    child_frame_id: t.child.clone(),
                    translation: t.translation,
                    rotation: t.rotation,
                })
                .collect(),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    use crate::replay::tf::rotate;

    #[test]
    fn quantized_coordinates_stay_within_the_sensors_millimetre() {
        for v in [
            0.0f32, 1e-3, 0.5, -3.217_654, 12.345_678, -49.999, 75.0, 120.3,
        ] {
            let q = quantize(v);
            // Within 1 mm, the OS0's range resolution.
            assert!((q - v).abs() < 1e-3, "{v} -> {q}");
            // On the grid: q * 512 is a whole number, exactly.
            let k = q * 512.0;
            assert_eq!(k, k.round(), "{v}");
            // Below 64 m at least 9 low mantissa bits are zero (32–64 m: ulp 2^-18).
            if v.abs() < 64.0 {
                assert_eq!(q.to_bits() & 0x1ff, 0, "{v}");
            }
        }
        assert!(quantize(f32::NAN).is_nan());
    }

    #[test]
    fn compact_clouds_keep_xyz_and_reflectivity_and_none_drops_them() {
        use crate::lidar::{OusterPoint, ouster_fields};
        use crate::ros::{Header, PointCloud2};
        let mut data = Vec::new();
        for k in 0..6u16 {
            OusterPoint {
                xyz: [f32::from(k) * 0.5, -1.25, 3.0e-3],
                intensity: 812.5,
                t: 7,
                reflectivity: 250 + k * 2, // 260 and 262 clamp to 255
                ring: k,
                ambient: 17,
                range_mm: 1234,
            }
            .write_le(&mut data);
        }
        let cloud = PointCloud2 {
            header: Header::new(5, frame::OS_SENSOR),
            height: 2,
            width: 3,
            fields: ouster_fields(),
            is_bigendian: false,
            point_step: 48,
            row_step: 48 * 3,
            data: data.into(),
            is_dense: true,
        };
        let bytes = compact_cloud(&cloud).unwrap();
        let c = PointCloud2::decode(&bytes).unwrap();
        assert_eq!(
            (c.height, c.width, c.point_step, c.row_step),
            (2, 3, 13, 39)
        );
        assert_eq!(c.data.len(), 6 * 13);
        let l = crate::lidar::CloudLayout::of(&c, "reflectivity").unwrap();
        let mut seen = Vec::new();
        l.for_each_point(&c.data, |_, _, p| seen.push((l.x.read(p), l.value.read(p))));
        assert_eq!(seen[1], (quantize(0.5), 252.0));
        assert_eq!(seen[5].1, 255.0);
        let mut w = McapLogWriter::new(std::io::Cursor::new(Vec::new()), "ros2")
            .unwrap()
            .with_points(PointRecord::None);
        w.write_point_cloud("/p", 1, &cloud).unwrap();
        let out = w.finish().unwrap().into_inner();
        assert_eq!(mcap::MessageStream::new(&out).unwrap().count(), 0);
    }

    #[test]
    fn the_camera_frame_looks_along_the_robot_axis() {
        let tree = FrameTree::new("odom", "base_link", subtrack_core::frames::PAPER_RIG);
        let s = tree.statics();
        let names: Vec<_> = s
            .iter()
            .map(|t| (t.parent.as_str(), t.child.as_str()))
            .collect();
        assert_eq!(
            names,
            [
                ("base_link", "os_sensor"),
                ("os_sensor", "os_lidar"),
                ("base_link", "camera")
            ]
        );
        let cam = &s[2];
        let close = |a: [f64; 3], b: [f64; 3]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-12);
        // Optical z is the robot's forward x, optical x its right (-y), optical y down.
        assert!(close(
            rotate(cam.rotation, [0.0, 0.0, 1.0]),
            [1.0, 0.0, 0.0]
        ));
        assert!(close(
            rotate(cam.rotation, [1.0, 0.0, 0.0]),
            [0.0, -1.0, 0.0]
        ));
        assert!(close(
            rotate(cam.rotation, [0.0, 1.0, 0.0]),
            [0.0, 0.0, -1.0]
        ));
        // The camera is 8 cm under the LiDAR, which is 0.55 m up.
        assert!(
            (cam.translation[2] - 0.47).abs() < 1e-6,
            "{:?}",
            cam.translation
        );
        // os_lidar's x is os_sensor's -x.
        assert!(close(
            rotate(s[1].rotation, [1.0, 0.0, 0.0]),
            [-1.0, 0.0, 0.0]
        ));
    }
}

/// The follower's results as standard ROS 2 messages, for a bag (`ros2` profile, cdr):
/// topics [`ros_topic`].
pub mod ros_topic {
    /// `geometry_msgs/msg/PoseStamped`: the fused target in the world (when located).
    pub const TARGET: &str = "/subtrack/target_pose";
    /// `geometry_msgs/msg/PoseStamped`: the reference goal.
    pub const REFERENCE: &str = "/subtrack/reference";
    /// `nav_msgs/msg/Path`: the controller's planned poses.
    pub const PATH: &str = "/subtrack/predicted_path";
    /// `geometry_msgs/msg/Twist`: the commanded v (linear.x) and ω (angular.z).
    pub const CMD_VEL: &str = "/subtrack/cmd_vel";
    /// `visualization_msgs/msg/MarkerArray`: LiDAR clusters, target, event rays.
    pub const MARKERS: &str = "/subtrack/markers";
    /// `sensor_msgs/msg/Image` (`rgb8`, frame `camera`): each cycle's event window
    /// (when event images are on).
    pub const EVENT_IMAGE: &str = "/subtrack/events/image";
    /// `sensor_msgs/msg/CameraInfo`: the configured intrinsics, beside each image.
    pub const CAMERA_INFO: &str = "/subtrack/events/camera_info";
    /// `std_msgs/msg/Float64`: the planar distance from the robot (`base_link`) to the
    /// fused target, metres (when located).
    pub const DISTANCE: &str = "/subtrack/target_distance";
}

/// Writes one fusion cycle's results as standard ROS 2 messages in `world` (see
/// [`ros_topic`]).
pub fn write_ros_results<W: Write + Seek>(
    w: &mut McapLogWriter<W>,
    world: &str,
    rig: &subtrack_core::frames::SensorRig,
    c: &crate::fusion::CycleOutput,
    t_ns: u64,
) -> Result<(), WriteError> {
    use crate::ros::{Header, Marker, MarkerArray, Path, Pose, Twist};
    let header = Header::new(c.t_us * 1_000, world);
    let stamped = |pose| PoseStamped {
        header: header.clone(),
        pose,
    };
    if let Some(t) = &c.target {
        let p = Pose {
            position: [
                f64::from(t.world.x),
                f64::from(t.world.y),
                f64::from(t.world.z),
            ],
            ..Pose::default()
        };
        w.write_pose_stamped(ros_topic::TARGET, t_ns, &stamped(p))?;
        let d = crate::ros::Float64 {
            data: f64::from((t.world.x - c.pose.x).hypot(t.world.y - c.pose.y)),
        };
        w.write_cdr(ros_topic::DISTANCE, schemas::FLOAT64, t_ns, &d.encode())?;
    }
    let g = c.reference.goal;
    let goal = Pose::planar(f64::from(g.x), f64::from(g.y), f64::from(g.yaw));
    w.write_pose_stamped(ros_topic::REFERENCE, t_ns, &stamped(goal))?;
    let path = Path {
        header: header.clone(),
        poses: c
            .control
            .path
            .iter()
            .map(|p| {
                stamped(Pose::planar(
                    f64::from(p.x),
                    f64::from(p.y),
                    f64::from(p.yaw),
                ))
            })
            .collect(),
    };
    w.write_cdr(ros_topic::PATH, schemas::PATH, t_ns, &path.encode())?;
    let cmd = Twist {
        linear: [f64::from(c.control.command.v), 0.0, 0.0],
        angular: [0.0, 0.0, f64::from(c.control.command.omega)],
    };
    w.write_cdr(ros_topic::CMD_VEL, schemas::TWIST, t_ns, &cmd.encode())?;
    // Markers: clear the previous cycle's, then clusters, target and rays.
    let mut markers = vec![Marker {
        header: header.clone(),
        action: Marker::DELETEALL,
        ..Marker::default()
    }];
    let base = |ns: &str, id: usize, kind: i32, pose: Pose, scale, color| Marker {
        header: header.clone(),
        ns: ns.to_owned(),
        id: i32::try_from(id).unwrap_or(i32::MAX),
        kind,
        pose,
        scale,
        color,
        lifetime_ns: 250_000_000,
        ..Marker::default()
    };
    let yaw = f64::from(c.pose.yaw);
    for (i, (cl, wp)) in c.lidar_clusters.iter().zip(&c.lidar_world).enumerate() {
        let paired = c.pairing.event_for(i).is_some();
        let mut pose = Pose::planar(
            f64::from(wp.x),
            f64::from(wp.y),
            yaw + f64::from(rig.lidar.yaw),
        );
        pose.position[2] = f64::from(wp.z);
        let size = |k: usize| f64::from(cl.max[k] - cl.min[k]).max(0.05);
        let color = if paired {
            [0.1, 0.9, 0.2, 0.8]
        } else {
            [0.6, 0.6, 0.6, 0.5]
        };
        markers.push(base(
            "lidar_clusters",
            i,
            Marker::CUBE,
            pose,
            [size(0), size(1), size(2)],
            color,
        ));
    }
    if let Some(t) = &c.target {
        let pose = Pose {
            position: [
                f64::from(t.world.x),
                f64::from(t.world.y),
                f64::from(t.world.z),
            ],
            ..Pose::default()
        };
        let color = if t.fused {
            [0.1, 0.9, 0.2, 0.8]
        } else {
            [0.2, 0.5, 1.0, 0.9]
        };
        markers.push(base("target", 0, Marker::SPHERE, pose, [0.3; 3], color));
    }
    let cam = subtrack_core::frames::robot_to_world(rig.camera_origin_in_robot(), &c.pose);
    for (i, b) in c.event_bearings.iter().enumerate() {
        let mut pose = Pose::planar(f64::from(cam.x), f64::from(cam.y), yaw + f64::from(*b));
        pose.position[2] = f64::from(cam.z);
        markers.push(base(
            "event_rays",
            i,
            Marker::ARROW,
            pose,
            [6.0, 0.02, 0.02],
            [1.0, 0.55, 0.0, 0.9],
        ));
    }
    let m = MarkerArray { markers };
    w.write_cdr(ros_topic::MARKERS, schemas::MARKER_ARRAY, t_ns, &m.encode())?;
    match &c.window {
        Some(win) => w.write_event_image(&rig.intrinsics, win, c.t_us * 1_000, t_ns),
        None => Ok(()),
    }
}

/// Which point-cloud data a log keeps (`--record-points`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PointRecord {
    /// Every field as the driver published it (ouster-ros: 48 bytes a point).
    Full,
    /// `x`, `y`, `z` (float32) and `reflectivity` (uint8, the OS0's 8-bit
    /// reflectivity) with no padding: 13 bytes a point, still a standard
    /// `sensor_msgs/msg/PointCloud2` of the same rows and columns.
    #[default]
    Compact,
    /// No point clouds at all.
    None,
}

impl PointRecord {
    /// The names `--record-points` takes.
    pub const NAMES: [&'static str; 3] = ["full", "compact", "none"];

    /// By name (`full`, `compact`, `none`).
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "full" => Some(Self::Full),
            "compact" => Some(Self::Compact),
            "none" => Some(Self::None),
            _ => None,
        }
    }
}

/// The grid a compact cloud's coordinates are rounded to: 2^-9 m (1.95 mm), so every
/// coordinate is off by at most 0.98 mm at any range: under the OS0's 1 mm range
/// resolution (it reports whole millimetres) and far below its ±1.5–5 cm precision.
/// A float32 on this grid has its low mantissa bits zero (11 of 23 at 8–16 m, 14 at
/// 1–2 m), which zstd then stores in almost nothing (docs/benchmarks.md: 7 % smaller
/// than a 2^-10 m grid, 30 % smaller than rounding to 15 mantissa bits).
pub const COMPACT_GRID_M: f32 = 1.0 / 512.0;

/// `v` rounded to the nearest multiple of [`COMPACT_GRID_M`] (exact in float32 within
/// ±8 km; non-finite values unchanged).
pub fn quantize(v: f32) -> f32 {
    if !v.is_finite() {
        return v;
    }
    (v / COMPACT_GRID_M).round() * COMPACT_GRID_M
}

/// Bytes per point of a compact cloud.
pub const COMPACT_POINT_STEP: u32 = 13;

/// `cloud` with only x, y, z and reflectivity (clamped to 0..=255), no padding.
pub fn compact_cloud(cloud: &PointCloud2<'_>) -> Result<Vec<u8>, WriteError> {
    use crate::ros::{PointField, msgs::datatype};
    let layout = crate::lidar::CloudLayout::of(cloud, "reflectivity")
        .map_err(|e| WriteError::Encode(format!("compacting a point cloud: {e}")))?;
    let mut data = Vec::with_capacity(layout.len() * COMPACT_POINT_STEP as usize);
    layout.for_each_point(&cloud.data, |_, _, p| {
        for f in [layout.x, layout.y, layout.z] {
            data.extend_from_slice(&quantize(f.read(p)).to_le_bytes());
        }
        data.push(layout.value.read(p).round().clamp(0.0, 255.0) as u8);
    });
    let width = u32::try_from(layout.width).unwrap_or(u32::MAX);
    let out = PointCloud2 {
        header: cloud.header.clone(),
        height: cloud.height,
        width: cloud.width,
        fields: vec![
            PointField::new("x", 0, datatype::FLOAT32),
            PointField::new("y", 4, datatype::FLOAT32),
            PointField::new("z", 8, datatype::FLOAT32),
            PointField::new("reflectivity", 12, datatype::UINT8),
        ],
        is_bigendian: false,
        point_step: COMPACT_POINT_STEP,
        row_step: COMPACT_POINT_STEP * width,
        data: data.into(),
        is_dense: cloud.is_dense,
    };
    Ok(out.encode())
}
