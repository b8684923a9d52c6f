//! Turns each fusion cycle into the Foxglove output topics (listed in `docs/formats.md`).

use super::event_image::{EventImager, IDENTITY, cluster_radius_px, pinhole};
use super::foxglove::{
    COMMAND_SCHEMA, COMMAND_SCHEMA_NAME, CommandMsg, FoxgloveSink, JsonTime, color, duration, pose,
    time, vec3,
};
use super::writer::frame;
use super::writer::{FrameTree, Transform};
use super::{ReplayConfig, Summary, WriteError};
use crate::fusion::CycleOutput;
use foxglove::schemas::{
    ArrowPrimitive, CameraCalibration, CircleAnnotation, Color, CubePrimitive, FrameTransform,
    FrameTransforms, ImageAnnotations, KeyValuePair, Point2, PoseInFrame, PosesInFrame, Quaternion,
    RawImage, SceneEntity, SceneUpdate, SpherePrimitive, TextAnnotation, TextPrimitive, Timestamp,
};
use subtrack_core::frames::SensorRig;
use subtrack_core::frames::robot_to_world;
use subtrack_core::reference::Case;

/// Output topic: the robot's pose in the world (`odom → base_link`), every cycle.
pub const TOPIC_TF: &str = "/tf";
/// Output topic: the sensor mountings (the static part of the frame tree), once.
pub const TOPIC_TF_STATIC: &str = "/tf_static";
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
/// Output topic: each cycle's event window as an image (`foxglove.RawImage`, `rgb8`,
/// frame `camera`; see [`super::event_image`]).
pub const TOPIC_EVENT_IMAGE: &str = "/subtrack/events/image";
/// Output topic: the configured intrinsics (`foxglove.CameraCalibration`), beside each
/// image.
pub const TOPIC_CAMERA_CALIBRATION: &str = "/subtrack/events/camera_info";

const GREEN: Color = color(0.1, 0.9, 0.2, 0.8);
const GREY: Color = color(0.6, 0.6, 0.6, 0.5);
const ORANGE: Color = color(1.0, 0.55, 0.0, 0.9);
const BLUE: Color = color(0.2, 0.5, 1.0, 0.9);
const CLEAR: Color = color(0.0, 0.0, 0.0, 0.0);

/// Turns each cycle into the Foxglove output topics, into any [`FoxgloveSink`]: replay's
/// MCAP file and `run`'s live view use this one mapping.
pub struct OutputWriter {
    world: String,
    rig: SensorRig,
    tree: FrameTree,
    statics_written: bool,
    /// The events of recent packets, for the images.
    imager: EventImager,
}

/// An empty scene entity in `frame_id`, replaced by the next one with the same `id`.
fn entity(ts: Timestamp, frame_id: &str, id: &str, lifetime_us: u64) -> SceneEntity {
    SceneEntity {
        timestamp: Some(ts),
        frame_id: frame_id.to_owned(),
        id: id.to_owned(),
        lifetime: Some(duration(lifetime_us)),
        ..SceneEntity::default()
    }
}

impl OutputWriter {
    /// A writer for `config`'s frames and sensor rig.
    pub fn new(config: &ReplayConfig) -> Self {
        Self {
            world: config.world_frame.clone(),
            rig: config.fusion.rig,
            tree: FrameTree::new(&config.world_frame, &config.robot_frame, config.fusion.rig),
            statics_written: false,
            imager: EventImager::new(),
        }
    }

    /// Takes the rig the node runs with (placed from a log's transforms, with the
    /// clouds' frame), so the frames and drawings follow it; `/tf_static` is written
    /// again at the next cycle when it changed.
    pub fn set_rig(&mut self, rig: SensorRig, lidar_frame: &str) {
        let tree =
            FrameTree::new(&self.tree.world, &self.tree.robot, rig).with_lidar_frame(lidar_frame);
        if tree != self.tree {
            self.rig = rig;
            self.tree = tree;
            self.statics_written = false;
        }
    }

    /// Keeps the events of `packet` (stamped `t_us`) for the cycles' images.
    pub fn observe_events(&mut self, t_us: u64, packet: &crate::ros::EventPacket<'_>) {
        self.imager.push(t_us, packet);
    }

    /// Counts the cycle into `summary` and writes its topics ([`Self::publish`]).
    pub(crate) fn write<S: FoxgloveSink>(
        &mut self,
        w: &mut S,
        c: &CycleOutput,
        summary: &mut Summary,
    ) -> Result<(), WriteError> {
        summary.event_clusters += c.window.as_ref().map_or(0, |w| w.centroids.len() as u64);
        summary.lidar_clusters += c.lidar_clusters.len() as u64;
        summary.cases[match c.reference.case {
            Case::Both => 0,
            Case::CameraOnly => 1,
            Case::LidarOnly => 2,
            Case::Hold => 3,
        }] += 1;
        self.publish(w, c)
    }

    /// Writes the cycle's topics (`docs/formats.md`): `/tf_static` at the first cycle,
    /// then `/tf`, the event image and calibration, the clusters, the target, the
    /// reference, the path and the command, each stamped with the cycle time.
    pub fn publish<S: FoxgloveSink>(
        &mut self,
        w: &mut S,
        c: &CycleOutput,
    ) -> Result<(), WriteError> {
        self.transforms(w, c)?;
        self.event_image(w, c)?;
        self.event_clusters(w, c)?;
        self.lidar_clusters(w, c)?;
        self.target(w, c)?;
        self.plan(w, c)
    }

    /// Frames: the static tree once on `/tf_static`, then the robot's pose in the world
    /// (odometry) on `/tf` every cycle.
    fn transforms<S: FoxgloveSink>(
        &mut self,
        w: &mut S,
        c: &CycleOutput,
    ) -> Result<(), WriteError> {
        let (t_ns, ts) = (c.t_us * 1_000, time(c.t_us));
        let fox = |t: &Transform| FrameTransform {
            timestamp: Some(ts),
            parent_frame_id: t.parent.clone(),
            child_frame_id: t.child.clone(),
            translation: Some(vec3(t.translation[0], t.translation[1], t.translation[2])),
            rotation: Some(Quaternion {
                x: t.rotation[0],
                y: t.rotation[1],
                z: t.rotation[2],
                w: t.rotation[3],
            }),
        };
        if !self.statics_written {
            let s = FrameTransforms {
                transforms: self.tree.statics().iter().map(fox).collect(),
            };
            w.write_foxglove(TOPIC_TF_STATIC, t_ns, &s)?;
            self.statics_written = true;
        }
        let odom = self.tree.odometry(
            f64::from(c.pose.x),
            f64::from(c.pose.y),
            f64::from(c.pose.yaw),
        );
        let tf = FrameTransforms {
            transforms: vec![fox(&odom)],
        };
        w.write_foxglove(TOPIC_TF, t_ns, &tf)
    }

    /// Event clusters on the image, and as rays from the camera in the world.
    fn event_clusters<S: FoxgloveSink>(
        &self,
        w: &mut S,
        c: &CycleOutput,
    ) -> Result<(), WriteError> {
        let (t_ns, ts) = (c.t_us * 1_000, time(c.t_us));
        let centroids = c
            .window
            .as_ref()
            .map(|w| w.centroids.as_slice())
            .unwrap_or(&[]);
        let paired = |i: usize| c.pairing.lidar_for(i).is_some();
        let ann = ImageAnnotations {
            timestamp: Some(ts),
            circles: centroids
                .iter()
                .enumerate()
                .map(|(i, e)| CircleAnnotation {
                    timestamp: Some(ts),
                    position: Some(Point2 {
                        x: f64::from(e.u),
                        y: f64::from(e.v),
                    }),
                    diameter: 2.0 * cluster_radius_px(e),
                    thickness: 2.0,
                    fill_color: Some(CLEAR),
                    outline_color: Some(if paired(i) { GREEN } else { ORANGE }),
                    ..CircleAnnotation::default()
                })
                .collect(),
            texts: centroids
                .iter()
                .map(|e| TextAnnotation {
                    timestamp: Some(ts),
                    position: Some(Point2 {
                        x: f64::from(e.u) + 8.0,
                        y: f64::from(e.v) - 8.0,
                    }),
                    text: format!("{:.1} Hz, {} ev", e.freq_hz, e.events),
                    font_size: 14.0,
                    text_color: Some(ORANGE),
                    background_color: Some(CLEAR),
                    ..TextAnnotation::default()
                })
                .collect(),
            ..ImageAnnotations::default()
        };
        w.write_foxglove(TOPIC_EVENT_CLUSTERS, t_ns, &ann)?;
        let cam = robot_to_world(self.rig.camera_origin_in_robot(), &c.pose);
        let yaw = f64::from(c.pose.yaw);
        let mut rays = entity(ts, &self.world, "event_rays", LIFETIME_US);
        for (i, b) in c.event_bearings.iter().enumerate() {
            rays.arrows.push(ArrowPrimitive {
                pose: Some(pose(
                    f64::from(cam.x),
                    f64::from(cam.y),
                    f64::from(cam.z),
                    yaw + f64::from(*b),
                )),
                shaft_length: 6.0,
                shaft_diameter: 0.02,
                head_length: 0.2,
                head_diameter: 0.08,
                color: Some(if paired(i) { GREEN } else { ORANGE }),
            });
        }
        scene(w, TOPIC_EVENT_RAYS, t_ns, rays)
    }

    /// The cycle's event window as an image, with the camera's calibration.
    fn event_image<S: FoxgloveSink>(
        &mut self,
        w: &mut S,
        c: &CycleOutput,
    ) -> Result<(), WriteError> {
        let Some(win) = &c.window else {
            return Ok(());
        };
        let (t_ns, ts) = (c.t_us * 1_000, time(c.t_us));
        let Some(f) = self
            .imager
            .render(win.t_start_us, win.t_end_us, &win.centroids)
        else {
            return Ok(());
        };
        let image = RawImage {
            timestamp: Some(ts),
            frame_id: frame::CAMERA.to_owned(),
            width: f.width,
            height: f.height,
            encoding: "rgb8".to_owned(),
            step: f.width * 3,
            data: foxglove::bytes::Bytes::copy_from_slice(f.rgb),
        };
        w.write_foxglove(TOPIC_EVENT_IMAGE, t_ns, &image)?;
        let k = &self.rig.intrinsics;
        let (km, p) = pinhole(k);
        let calibration = CameraCalibration {
            timestamp: Some(ts),
            frame_id: frame::CAMERA.to_owned(),
            width: u32::from(k.width),
            height: u32::from(k.height),
            distortion_model: "plumb_bob".to_owned(),
            d: vec![0.0; 5],
            k: km.to_vec(),
            r: IDENTITY.to_vec(),
            p: p.to_vec(),
        };
        w.write_foxglove(TOPIC_CAMERA_CALIBRATION, t_ns, &calibration)
    }

    /// LiDAR clusters: boxes in the world frame, green when paired.
    fn lidar_clusters<S: FoxgloveSink>(
        &self,
        w: &mut S,
        c: &CycleOutput,
    ) -> Result<(), WriteError> {
        let (t_ns, ts) = (c.t_us * 1_000, time(c.t_us));
        let mut boxes = entity(ts, &self.world, "lidar_clusters", LIFETIME_US);
        let lidar_yaw = f64::from(c.pose.yaw) + f64::from(self.rig.lidar.yaw);
        for (i, (cl, wp)) in c.lidar_clusters.iter().zip(&c.lidar_world).enumerate() {
            let paired = c.pairing.event_for(i).is_some();
            let size = vec3(
                f64::from(cl.max[0] - cl.min[0]).max(0.05),
                f64::from(cl.max[1] - cl.min[1]).max(0.05),
                f64::from(cl.max[2] - cl.min[2]).max(0.05),
            );
            boxes.cubes.push(CubePrimitive {
                pose: Some(pose(
                    f64::from(wp.x),
                    f64::from(wp.y),
                    f64::from(wp.z),
                    lidar_yaw,
                )),
                size: Some(size),
                color: Some(if paired { GREEN } else { GREY }),
            });
            boxes.metadata.push(KeyValuePair {
                key: format!("cluster {i}"),
                value: format!(
                    "{} points, mean value {:.0}",
                    cl.centroid.points, cl.mean_value
                ),
            });
        }
        scene(w, TOPIC_LIDAR_CLUSTERS, t_ns, boxes)
    }

    /// The target: a sphere with a label, and the track's state as metadata.
    fn target<S: FoxgloveSink>(&self, w: &mut S, c: &CycleOutput) -> Result<(), WriteError> {
        let (t_ns, ts) = (c.t_us * 1_000, time(c.t_us));
        let mut target = entity(ts, &self.world, "target", LIFETIME_US);
        if let Some(t) = &c.target {
            let (x, y, z) = (
                f64::from(t.world.x),
                f64::from(t.world.y),
                f64::from(t.world.z),
            );
            target.spheres.push(SpherePrimitive {
                pose: Some(pose(x, y, z, 0.0)),
                size: Some(vec3(0.3, 0.3, 0.3)),
                color: Some(if t.fused { GREEN } else { BLUE }),
            });
            target.texts.push(TextPrimitive {
                pose: Some(pose(x, y, z + 0.4, 0.0)),
                billboard: true,
                font_size: 14.0,
                scale_invariant: true,
                color: Some(GREEN),
                text: format!(
                    "{} ({:.2}, {:.2}, {:.2})",
                    if t.fused { "fused" } else { "lidar only" },
                    t.world.x,
                    t.world.y,
                    t.world.z
                ),
            });
            target.metadata.push(KeyValuePair {
                key: "points".into(),
                value: t.lidar.points.to_string(),
            });
        }
        if let Some(e) = &c.track {
            target.metadata.push(KeyValuePair {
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
        scene(w, TOPIC_TARGET, t_ns, target)
    }

    /// Reference, predicted path and command.
    fn plan<S: FoxgloveSink>(&self, w: &mut S, c: &CycleOutput) -> Result<(), WriteError> {
        let (t_ns, ts) = (c.t_us * 1_000, time(c.t_us));
        let g = c.reference.goal;
        let goal = PoseInFrame {
            timestamp: Some(ts),
            frame_id: self.world.clone(),
            pose: Some(pose(f64::from(g.x), f64::from(g.y), 0.0, f64::from(g.yaw))),
        };
        w.write_foxglove(TOPIC_REFERENCE, t_ns, &goal)?;
        let path = PosesInFrame {
            timestamp: Some(ts),
            frame_id: self.world.clone(),
            poses: c
                .control
                .path
                .iter()
                .map(|p| pose(f64::from(p.x), f64::from(p.y), 0.0, f64::from(p.yaw)))
                .collect(),
        };
        w.write_foxglove(TOPIC_PATH, t_ns, &path)?;
        let cmd = CommandMsg {
            timestamp: JsonTime::from_micros(c.t_us),
            v: f64::from(c.control.command.v),
            omega: f64::from(c.control.command.omega),
            case: c.reference.case.name(),
            predicted: c.reference.predicted,
            status: c.control.status,
            event_clusters: c.window.as_ref().map_or(0, |w| w.centroids.len() as u32),
            lidar_clusters: c.lidar_clusters.len() as u32,
            pairs: c.pairing.pairs.len() as u32,
        };
        w.write_json(TOPIC_CMD, COMMAND_SCHEMA_NAME, COMMAND_SCHEMA, t_ns, &cmd)
    }
}

/// How long a scene entity stays when no newer one replaces it.
const LIFETIME_US: u64 = 250_000;

fn scene<S: FoxgloveSink>(
    w: &mut S,
    topic: &str,
    t_ns: u64,
    e: SceneEntity,
) -> Result<(), WriteError> {
    let u = SceneUpdate {
        deletions: Vec::new(),
        entities: vec![e],
    };
    w.write_foxglove(topic, t_ns, &u)
}
