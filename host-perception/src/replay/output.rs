//! Turns each fusion cycle into the Foxglove output topics (listed in `docs/formats.md`).

use super::foxglove::{
    Arrow, Circle, Color, CommandMsg, Cube, FrameTransform, ImageAnnotations, KeyValue, Point2,
    Pose, PoseInFrame, PosesInFrame, Quaternion, SceneEntity, SceneUpdate, Sphere, Text,
    TextAnnotation, Time, Vector3, schema,
};
use super::{McapLogWriter, ReplayConfig, Summary, WriteError};
use crate::fusion::CycleOutput;
use std::io::{Seek, Write};
use subtrack_core::Point3;
use subtrack_core::frames::SensorRig;
use subtrack_core::frames::robot_to_world;
use subtrack_core::reference::Case;

/// Output topic: robot pose and sensor mountings.
pub const TOPIC_TF: &str = "/tf";
/// Output topic: event clusters on the image.
pub const TOPIC_EVENT_CLUSTERS: &str = "/subtrack/event_clusters";
/// Output topic: event-cluster bearings as rays in the world.
pub const TOPIC_EVENT_RAYS: &str = "/subtrack/event_rays";
/// Output topic: LiDAR clusters.
pub const TOPIC_LIDAR_CLUSTERS: &str = "/subtrack/lidar_clusters";
/// Output topic: the paired target in the world frame.
pub const TOPIC_TARGET: &str = "/subtrack/target";
/// Output topic: the reference goal pose.
pub const TOPIC_REFERENCE: &str = "/subtrack/reference";
/// Output topic: the controller's predicted path.
pub const TOPIC_PATH: &str = "/subtrack/predicted_path";
/// Output topic: the commanded (v, ω).
pub const TOPIC_CMD: &str = "/subtrack/cmd";

const GREEN: Color = Color {
    r: 0.1,
    g: 0.9,
    b: 0.2,
    a: 0.8,
};
const GREY: Color = Color {
    r: 0.6,
    g: 0.6,
    b: 0.6,
    a: 0.5,
};
const ORANGE: Color = Color {
    r: 1.0,
    g: 0.55,
    b: 0.0,
    a: 0.9,
};
const BLUE: Color = Color {
    r: 0.2,
    g: 0.5,
    b: 1.0,
    a: 0.9,
};
const CLEAR: Color = Color {
    r: 0.0,
    g: 0.0,
    b: 0.0,
    a: 0.0,
};

pub(crate) struct OutputWriter {
    world: String,
    robot: String,
    lidar: String,
    camera: String,
    rig: SensorRig,
    schemas: std::collections::BTreeMap<&'static str, String>,
}

fn v3(p: Point3) -> Vector3 {
    Vector3 {
        x: f64::from(p.x),
        y: f64::from(p.y),
        z: f64::from(p.z),
    }
}

impl OutputWriter {
    pub(crate) fn new(config: &ReplayConfig) -> Self {
        let mut schemas = std::collections::BTreeMap::new();
        for n in [
            "foxglove.SceneUpdate",
            "foxglove.PoseInFrame",
            "foxglove.PosesInFrame",
            "foxglove.FrameTransform",
            "foxglove.ImageAnnotations",
            "subtrack.Command",
        ] {
            schemas.insert(n, schema(n).unwrap_or_default());
        }
        Self {
            world: config.world_frame.clone(),
            robot: config.robot_frame.clone(),
            lidar: "os_lidar".into(),
            camera: "event_camera".into(),
            rig: config.fusion.rig,
            schemas,
        }
    }

    fn put<W: Write + Seek, T: serde::Serialize>(
        &self,
        w: &mut McapLogWriter<W>,
        topic: &str,
        name: &'static str,
        t_ns: u64,
        msg: &T,
    ) -> Result<(), WriteError> {
        let s = self.schemas.get(name).map(String::as_str).unwrap_or("{}");
        w.write_json(topic, name, s, t_ns, msg)
    }

    pub(crate) fn write<W: Write + Seek>(
        &mut self,
        w: &mut McapLogWriter<W>,
        c: &CycleOutput,
        summary: &mut Summary,
    ) -> Result<(), WriteError> {
        let t_ns = c.t_us * 1_000;
        let ts = Time::from_micros(c.t_us);
        let life = Time::from_micros(250_000);
        summary.event_clusters += c.window.as_ref().map_or(0, |w| w.centroids.len() as u64);
        summary.lidar_clusters += c.lidar_clusters.len() as u64;
        summary.cases[match c.reference.case {
            Case::Both => 0,
            Case::CameraOnly => 1,
            Case::LidarOnly => 2,
            Case::Hold => 3,
        }] += 1;

        // Frames: world → robot (odometry), robot → LiDAR, LiDAR → camera.
        let yaw = f64::from(c.pose.yaw);
        self.put(
            w,
            TOPIC_TF,
            "foxglove.FrameTransform",
            t_ns,
            &FrameTransform {
                timestamp: ts,
                parent_frame_id: self.world.clone(),
                child_frame_id: self.robot.clone(),
                translation: Vector3 {
                    x: f64::from(c.pose.x),
                    y: f64::from(c.pose.y),
                    z: 0.0,
                },
                rotation: Quaternion::yaw(yaw),
            },
        )?;
        let mounts = self.rig;
        self.put(
            w,
            TOPIC_TF,
            "foxglove.FrameTransform",
            t_ns,
            &FrameTransform {
                timestamp: ts,
                parent_frame_id: self.robot.clone(),
                child_frame_id: self.lidar.clone(),
                translation: v3(mounts.lidar.translation),
                rotation: Quaternion::yaw(f64::from(mounts.lidar.yaw)),
            },
        )?;
        self.put(
            w,
            TOPIC_TF,
            "foxglove.FrameTransform",
            t_ns,
            &FrameTransform {
                timestamp: ts,
                parent_frame_id: self.lidar.clone(),
                child_frame_id: self.camera.clone(),
                translation: v3(mounts.camera.translation),
                rotation: Quaternion::yaw(f64::from(mounts.camera.yaw)),
            },
        )?;

        // Event clusters on the image, and as rays from the camera in the world.
        let centroids = c
            .window
            .as_ref()
            .map(|w| w.centroids.as_slice())
            .unwrap_or(&[]);
        let paired_event = |i: usize| c.pairing.lidar_for(i).is_some();
        let ann = ImageAnnotations {
            circles: centroids
                .iter()
                .enumerate()
                .map(|(i, e)| Circle {
                    timestamp: ts,
                    position: Point2 {
                        x: f64::from(e.u),
                        y: f64::from(e.v),
                    },
                    diameter: (f64::from(e.pixels.max(1))).sqrt() * 1.5 + 6.0,
                    thickness: 2.0,
                    fill_color: CLEAR,
                    outline_color: if paired_event(i) { GREEN } else { ORANGE },
                })
                .collect(),
            points: Vec::new(),
            texts: centroids
                .iter()
                .map(|e| TextAnnotation {
                    timestamp: ts,
                    position: Point2 {
                        x: f64::from(e.u) + 8.0,
                        y: f64::from(e.v) - 8.0,
                    },
                    text: format!("{:.1} Hz, {} ev", e.freq_hz, e.events),
                    font_size: 14.0,
                    text_color: ORANGE,
                    background_color: CLEAR,
                })
                .collect(),
        };
        self.put(
            w,
            TOPIC_EVENT_CLUSTERS,
            "foxglove.ImageAnnotations",
            t_ns,
            &ann,
        )?;
        let cam = robot_to_world(self.rig.camera_origin_in_robot(), &c.pose);
        let mut rays = SceneEntity::new(ts, &self.world, "event_rays", life);
        for (i, b) in c.event_bearings.iter().enumerate() {
            rays.arrows.push(Arrow {
                pose: Pose::new(
                    f64::from(cam.x),
                    f64::from(cam.y),
                    f64::from(cam.z),
                    yaw + f64::from(*b),
                ),
                shaft_length: 6.0,
                shaft_diameter: 0.02,
                head_length: 0.2,
                head_diameter: 0.08,
                color: if paired_event(i) { GREEN } else { ORANGE },
            });
        }
        self.scene(w, TOPIC_EVENT_RAYS, t_ns, rays)?;

        // LiDAR clusters: boxes in the world frame, green when paired.
        let mut boxes = SceneEntity::new(ts, &self.world, "lidar_clusters", life);
        let lidar_yaw = yaw + f64::from(mounts.lidar.yaw);
        for (i, (cl, wp)) in c.lidar_clusters.iter().zip(&c.lidar_world).enumerate() {
            let paired = c.pairing.event_for(i).is_some();
            let size = Vector3 {
                x: f64::from(cl.max[0] - cl.min[0]).max(0.05),
                y: f64::from(cl.max[1] - cl.min[1]).max(0.05),
                z: f64::from(cl.max[2] - cl.min[2]).max(0.05),
            };
            boxes.cubes.push(Cube {
                pose: Pose::new(f64::from(wp.x), f64::from(wp.y), f64::from(wp.z), lidar_yaw),
                size,
                color: if paired { GREEN } else { GREY },
            });
            boxes.metadata.push(KeyValue {
                key: format!("cluster {i}"),
                value: format!(
                    "{} points, mean value {:.0}",
                    cl.centroid.points, cl.mean_value
                ),
            });
        }
        self.scene(w, TOPIC_LIDAR_CLUSTERS, t_ns, boxes)?;

        // The target.
        let mut target = SceneEntity::new(ts, &self.world, "target", life);
        if let Some(t) = &c.target {
            target.spheres.push(Sphere {
                pose: Pose::new(
                    f64::from(t.world.x),
                    f64::from(t.world.y),
                    f64::from(t.world.z),
                    0.0,
                ),
                size: Vector3 {
                    x: 0.3,
                    y: 0.3,
                    z: 0.3,
                },
                color: if t.fused { GREEN } else { BLUE },
            });
            target.texts.push(Text {
                pose: Pose::new(
                    f64::from(t.world.x),
                    f64::from(t.world.y),
                    f64::from(t.world.z) + 0.4,
                    0.0,
                ),
                billboard: true,
                font_size: 14.0,
                scale_invariant: true,
                color: GREEN,
                text: format!(
                    "{} ({:.2}, {:.2}, {:.2})",
                    if t.fused { "fused" } else { "lidar only" },
                    t.world.x,
                    t.world.y,
                    t.world.z
                ),
            });
            target.metadata.push(KeyValue {
                key: "points".into(),
                value: t.lidar.points.to_string(),
            });
        }
        if let Some(e) = &c.track {
            target.metadata.push(KeyValue {
                key: "track".into(),
                value: format!(
                    "({:.2}, {:.2}) m, ({:.2}, {:.2}) m/s{}",
                    e.position.x,
                    e.position.y,
                    e.velocity.x,
                    e.velocity.y,
                    if e.coasting { ", coasting" } else { "" }
                ),
            });
        }
        self.scene(w, TOPIC_TARGET, t_ns, target)?;

        // Reference, path and command.
        let g = c.reference.goal;
        self.put(
            w,
            TOPIC_REFERENCE,
            "foxglove.PoseInFrame",
            t_ns,
            &PoseInFrame {
                timestamp: ts,
                frame_id: self.world.clone(),
                pose: Pose::new(f64::from(g.x), f64::from(g.y), 0.0, f64::from(g.yaw)),
            },
        )?;
        self.put(
            w,
            TOPIC_PATH,
            "foxglove.PosesInFrame",
            t_ns,
            &PosesInFrame {
                timestamp: ts,
                frame_id: self.world.clone(),
                poses: c
                    .control
                    .path
                    .iter()
                    .map(|p| Pose::new(f64::from(p.x), f64::from(p.y), 0.0, f64::from(p.yaw)))
                    .collect(),
            },
        )?;
        self.put(
            w,
            TOPIC_CMD,
            "subtrack.Command",
            t_ns,
            &CommandMsg {
                timestamp: ts,
                v: f64::from(c.control.command.v),
                omega: f64::from(c.control.command.omega),
                case: c.reference.case.name(),
                predicted: c.reference.predicted,
                status: c.control.status,
                event_clusters: centroids.len() as u32,
                lidar_clusters: c.lidar_clusters.len() as u32,
                pairs: c.pairing.pairs.len() as u32,
            },
        )
    }

    fn scene<W: Write + Seek>(
        &self,
        w: &mut McapLogWriter<W>,
        topic: &str,
        t_ns: u64,
        e: SceneEntity,
    ) -> Result<(), WriteError> {
        self.put(
            w,
            topic,
            "foxglove.SceneUpdate",
            t_ns,
            &SceneUpdate {
                deletions: Vec::new(),
                entities: vec![e],
            },
        )
    }
}
