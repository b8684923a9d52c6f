//! The log's own frames: `/tf_static` (`tf2_msgs/msg/TFMessage`, as ouster-ros and the
//! camera drivers publish it) and the clouds' `frame_id` place the LiDAR on the robot.
//!
//! ouster-ros publishes its clouds in `os_lidar` by default, whose x axis points to the
//! connector (180° about z from `os_sensor`) and whose origin lies 36.18 mm (one OS0
//! revision) or 38.195 mm (another) above `os_sensor`'s: the metadata's
//! `lidar_to_sensor_transform`, which ouster-ros writes to `/tf_static` as
//! `os_sensor → os_lidar`. When the log holds a chain of static transforms from the
//! robot frame to the clouds' frame, that chain is the LiDAR mount; the configuration's
//! `[lidar]` mount (which describes `os_sensor`) applies only when it does not, and a
//! disagreement between the two is a warning naming both. The camera likewise: when the
//! log places the events' frame (`EventPacket.header.frame_id`), that is the camera's
//! mount; else it stays where the configuration puts it on the robot. Either way it is
//! re-expressed relative to the clouds' frame, so a flipped `os_lidar` needs no flipped
//! camera mount.

use crate::ros::{CdrError, CdrReader};
use subtrack_core::frames::{CameraMount, LidarMount, SensorRig};
use subtrack_core::{Point3, wrap_angle};

/// One transform of a frame tree (`/tf_static`, `/tf`): `child`'s origin and axes in
/// `parent`.
#[derive(Debug, Clone, PartialEq)]
pub struct Transform {
    /// Parent frame.
    pub parent: String,
    /// Child frame.
    pub child: String,
    /// Translation of the child's origin in the parent, metres.
    pub translation: [f64; 3],
    /// Rotation of the child's axes in the parent, quaternion x, y, z, w.
    pub rotation: [f64; 4],
}

/// A rigid transform (translation, unit quaternion x, y, z, w).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rigid {
    /// Translation, metres.
    pub t: [f64; 3],
    /// Rotation, quaternion x, y, z, w.
    pub q: [f64; 4],
}

/// The quaternion product `a·b` (x, y, z, w).
pub(crate) fn quat_mul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [ax, ay, az, aw] = a;
    let [bx, by, bz, bw] = b;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

/// `v` rotated by the unit quaternion `q`.
pub(crate) fn rotate(q: [f64; 4], v: [f64; 3]) -> [f64; 3] {
    let p = quat_mul(
        quat_mul(q, [v[0], v[1], v[2], 0.0]),
        [-q[0], -q[1], -q[2], q[3]],
    );
    [p[0], p[1], p[2]]
}

impl Rigid {
    /// The identity.
    pub const IDENTITY: Rigid = Rigid {
        t: [0.0; 3],
        q: [0.0, 0.0, 0.0, 1.0],
    };

    /// `self ∘ b`: `b` expressed in `self`'s parent.
    pub fn then(&self, b: &Rigid) -> Rigid {
        let r = rotate(self.q, b.t);
        Rigid {
            t: [self.t[0] + r[0], self.t[1] + r[1], self.t[2] + r[2]],
            q: quat_mul(self.q, b.q),
        }
    }

    /// Rotation about z, radians.
    pub fn yaw(&self) -> f64 {
        let [x, y, z, w] = self.q;
        (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
    }

    /// Angle between the child's z axis and the parent's, radians (0 for a level mount).
    pub fn tilt(&self) -> f64 {
        let z = rotate(self.q, [0.0, 0.0, 1.0]);
        z[2].clamp(-1.0, 1.0).acos()
    }
}

/// The static transforms of a log.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StaticTf {
    /// Every transform, the latest per child frame.
    pub transforms: Vec<Transform>,
}

fn read_string(r: &mut CdrReader<'_>, field: &'static str) -> Result<String, CdrError> {
    r.string(field)
}

impl StaticTf {
    /// Adds the transforms of one `tf2_msgs/msg/TFMessage` (CDR); a child seen again
    /// takes its new parent and pose.
    pub fn add_message(&mut self, data: &[u8]) -> Result<(), CdrError> {
        let mut r = CdrReader::new(data)?;
        let n = r.sequence_len("transforms")?;
        for _ in 0..n {
            let _sec = r.i32("header.stamp.sec")?;
            let _nsec = r.u32("header.stamp.nanosec")?;
            let parent = read_string(&mut r, "header.frame_id")?;
            let child = read_string(&mut r, "child_frame_id")?;
            let translation = r.f64_array::<3>("transform.translation")?;
            let rotation = r.f64_array::<4>("transform.rotation")?;
            let t = Transform {
                parent: parent.trim_start_matches('/').to_owned(),
                child: child.trim_start_matches('/').to_owned(),
                translation,
                rotation,
            };
            self.transforms.retain(|o| o.child != t.child);
            self.transforms.push(t);
        }
        Ok(())
    }

    /// `frame` in `root`, by the chain of parents from `frame` up to `root`.
    pub fn lookup(&self, root: &str, frame: &str) -> Option<Rigid> {
        let mut acc = Rigid::IDENTITY;
        let mut at = frame.trim_start_matches('/');
        // A tree of frames is shallow; a cycle in a broken log ends here.
        for _ in 0..32 {
            if at == root {
                return Some(acc);
            }
            let e = self.transforms.iter().find(|t| t.child == at)?;
            let n = e.rotation.iter().map(|v| v * v).sum::<f64>().sqrt();
            if !(n > 0.5 && e.translation.iter().all(|v| v.is_finite())) {
                return None;
            }
            let q = e.rotation.map(|v| v / n);
            acc = Rigid {
                t: e.translation,
                q,
            }
            .then(&acc);
            at = e.parent.as_str();
        }
        None
    }
}

/// The rig for clouds in `cloud_frame` and events in `camera_frame`: each sensor where
/// the log's transforms place its frame in `robot_frame`, else where `config` puts it;
/// with a warning when the two disagree (by more than 5 mm or 0.5°), or when the clouds
/// are in `os_lidar` and the log has no transform for it.
pub fn resolve_rig(
    config: &SensorRig,
    tf: &StaticTf,
    robot_frame: &str,
    cloud_frame: &str,
    camera_frame: Option<&str>,
) -> (SensorRig, Vec<String>) {
    let mut warnings = Vec::new();
    let logged_cloud = tf.lookup(robot_frame, cloud_frame);
    let logged_camera = camera_frame.and_then(|f| Some((f, tf.lookup(robot_frame, f)?)));
    if logged_cloud.is_none() && logged_camera.is_none() {
        warn_unplaced_os_lidar(config, robot_frame, cloud_frame, &mut warnings);
        return (*config, warnings);
    }
    let lidar = match logged_cloud {
        Some(cloud) => lidar_from_log(config, tf, robot_frame, cloud_frame, &cloud, &mut warnings),
        None => {
            warn_unplaced_os_lidar(config, robot_frame, cloud_frame, &mut warnings);
            config.lidar
        }
    };
    let camera = match logged_camera {
        Some((frame, cam)) => {
            camera_from_log(config, &lidar, robot_frame, frame, &cam, &mut warnings)
        }
        None => camera_in(
            &lidar,
            config.camera_origin_in_robot(),
            config.lidar.yaw + config.camera.yaw,
        ),
    };
    let rig = SensorRig {
        intrinsics: config.intrinsics,
        camera,
        lidar,
    };
    (rig, warnings)
}

/// Warns when the clouds are in `os_lidar` but the log does not place that frame.
fn warn_unplaced_os_lidar(
    config: &SensorRig,
    robot_frame: &str,
    cloud_frame: &str,
    warnings: &mut Vec<String>,
) {
    if cloud_frame.trim_start_matches('/') == "os_lidar" {
        warnings.push(format!(
            "the clouds are in `os_lidar` (x axis towards the connector, 180° from \
             `os_sensor`), but the log has no /tf_static from `{robot_frame}` to it: the \
             [lidar] mount (yaw {:.1}°) is taken as os_lidar's",
            config.lidar.yaw.to_degrees()
        ));
    }
}

/// The LiDAR mount the log gives for the clouds' frame (`cloud` in the robot frame),
/// warning when it is tilted or disagrees with the configured mount.
fn lidar_from_log(
    config: &SensorRig,
    tf: &StaticTf,
    robot_frame: &str,
    cloud_frame: &str,
    cloud: &Rigid,
    warnings: &mut Vec<String>,
) -> LidarMount {
    if cloud.tilt() > 2f64.to_radians() {
        warnings.push(format!(
            "`{cloud_frame}` is tilted {:.1}° in `{robot_frame}`: only its yaw is used",
            cloud.tilt().to_degrees()
        ));
    }
    // The configured mount describes os_sensor when the log has it, else the clouds' frame.
    let (name, logged) = match tf.lookup(robot_frame, "os_sensor") {
        Some(s) => (String::from("os_sensor"), s),
        None => (cloud_frame.to_owned(), *cloud),
    };
    let c = config.lidar;
    let what = format!("`{name}`");
    warn_if_unlike(
        warnings,
        robot_frame,
        &what,
        "[lidar]",
        &logged,
        c.translation,
        c.yaw,
    );
    LidarMount {
        translation: Point3::new(cloud.t[0] as f32, cloud.t[1] as f32, cloud.t[2] as f32),
        yaw: cloud.yaw() as f32,
    }
}

/// The camera mount relative to `lidar` for a camera whose frame the log places at
/// `cam` in the robot frame, warning when it is tilted or rolled, or disagrees with
/// the configured mount.
///
/// A frame named `*optical*` is an optical frame (z along the optical axis, x right,
/// y down: REP 103 and `sensor_msgs/CameraInfo`); so is any frame whose z axis is
/// level. A frame whose z axis points up is a body frame (x along the optical axis).
fn camera_from_log(
    config: &SensorRig,
    lidar: &LidarMount,
    robot_frame: &str,
    frame: &str,
    cam: &Rigid,
    warnings: &mut Vec<String>,
) -> CameraMount {
    let up = rotate(cam.q, [0.0, 0.0, 1.0])[2];
    let optical = frame.contains("optical") || up.abs() < std::f64::consts::FRAC_1_SQRT_2;
    let (forward, right) = if optical {
        (
            rotate(cam.q, [0.0, 0.0, 1.0]),
            rotate(cam.q, [1.0, 0.0, 0.0]),
        )
    } else {
        (
            rotate(cam.q, [1.0, 0.0, 0.0]),
            rotate(cam.q, [0.0, -1.0, 0.0]),
        )
    };
    let tilt = forward[2].clamp(-1.0, 1.0).asin().abs();
    let roll = right[2].clamp(-1.0, 1.0).asin().abs();
    if tilt > 2f64.to_radians() || roll > 2f64.to_radians() {
        warnings.push(format!(
            "the camera frame `{frame}` is tilted {:.1}° and rolled {:.1}° in \
             `{robot_frame}`: only the yaw of its optical axis is used",
            tilt.to_degrees(),
            roll.to_degrees()
        ));
    }
    let yaw = forward[1].atan2(forward[0]);
    let c = config.camera_origin_in_robot();
    let logged = Rigid {
        t: cam.t,
        q: [0.0, 0.0, (yaw * 0.5).sin(), (yaw * 0.5).cos()],
    };
    let what = format!("the camera frame `{frame}`");
    let configured_yaw = config.lidar.yaw + config.camera.yaw;
    warn_if_unlike(
        warnings,
        robot_frame,
        &what,
        "[camera]",
        &logged,
        c,
        configured_yaw,
    );
    let origin = Point3::new(cam.t[0] as f32, cam.t[1] as f32, cam.t[2] as f32);
    camera_in(lidar, origin, yaw as f32)
}

/// A camera at `origin` (robot frame) whose optical axis has yaw `yaw` in the robot
/// frame, expressed relative to `lidar`.
fn camera_in(lidar: &LidarMount, origin: Point3, yaw: f32) -> CameraMount {
    let d = Point3::new(
        origin.x - lidar.translation.x,
        origin.y - lidar.translation.y,
        origin.z - lidar.translation.z,
    );
    let (s, co) = (-lidar.yaw).sin_cos();
    CameraMount {
        translation: Point3::new(co * d.x - s * d.y, s * d.x + co * d.y, d.z),
        yaw: wrap_angle(yaw - lidar.yaw),
    }
}

/// Warns, naming both, when the log places `what` more than 5 mm or 0.5° away from
/// where the configuration's `section` (origin `at`, yaw `yaw` in the robot frame) does.
fn warn_if_unlike(
    warnings: &mut Vec<String>,
    robot_frame: &str,
    what: &str,
    section: &str,
    logged: &Rigid,
    at: Point3,
    yaw: f32,
) {
    let dt = ((logged.t[0] - f64::from(at.x)).powi(2)
        + (logged.t[1] - f64::from(at.y)).powi(2)
        + (logged.t[2] - f64::from(at.z)).powi(2))
    .sqrt();
    let dyaw = f64::from(wrap_angle((logged.yaw() - f64::from(yaw)) as f32)).abs();
    if dt > 0.005 || dyaw > 0.5f64.to_radians() {
        warnings.push(format!(
            "the log's /tf_static places {what} at ({:.3}, {:.3}, {:.3}) m, yaw {:.1}° in \
             `{robot_frame}`; the configuration's {section} mount says ({:.3}, {:.3}, \
             {:.3}) m, yaw {:.1}°: the log's transforms are used",
            logged.t[0],
            logged.t[1],
            logged.t[2],
            logged.yaw().to_degrees(),
            at.x,
            at.y,
            at.z,
            yaw.to_degrees()
        ));
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn yaw_q(yaw: f64) -> [f64; 4] {
        let (s, c) = (yaw * 0.5).sin_cos();
        [0.0, 0.0, s, c]
    }

    #[test]
    fn os_lidar_through_os_sensor() {
        let tf = StaticTf {
            transforms: vec![
                Transform {
                    parent: "base_link".into(),
                    child: "os_sensor".into(),
                    translation: [0.1, 0.0, 0.55],
                    rotation: yaw_q(0.0),
                },
                Transform {
                    parent: "os_sensor".into(),
                    child: "os_lidar".into(),
                    translation: [0.0, 0.0, 0.036_18],
                    rotation: yaw_q(std::f64::consts::PI),
                },
            ],
        };
        let r = tf.lookup("base_link", "os_lidar").unwrap();
        assert!((r.t[0] - 0.1).abs() < 1e-12 && (r.t[2] - 0.586_18).abs() < 1e-12);
        assert!((r.yaw().abs() - std::f64::consts::PI).abs() < 1e-9);
        // A point 2 m along os_lidar's x is 1.9 m behind base_link.
        let p = r.then(&Rigid {
            t: [2.0, 0.0, 0.0],
            q: Rigid::IDENTITY.q,
        });
        assert!((p.t[0] + 1.9).abs() < 1e-9, "{p:?}");
        assert!(tf.lookup("base_link", "camera").is_none());
    }
    fn rig_with_camera(frame: &str, rotation: [f64; 4]) -> (SensorRig, Vec<String>) {
        let tf = StaticTf {
            transforms: vec![
                Transform {
                    parent: "base_link".into(),
                    child: "os_sensor".into(),
                    translation: [0.1, 0.0, 0.55],
                    rotation: yaw_q(0.0),
                },
                Transform {
                    parent: "base_link".into(),
                    child: frame.into(),
                    translation: [0.12, 0.02, 0.47],
                    rotation,
                },
            ],
        };
        let config = subtrack_core::frames::PAPER_RIG;
        resolve_rig(&config, &tf, "base_link", "os_sensor", Some(frame))
    }

    #[test]
    fn camera_frames_optical_or_body_give_the_optical_axis_yaw() {
        let yaw = 30f64.to_radians();
        // REP 103's optical axes (z forward, x right, y down) in a body frame.
        let optical = quat_mul(yaw_q(yaw), [-0.5, 0.5, -0.5, 0.5]);
        for (frame, q) in [
            ("event_camera_optical_frame", optical),
            ("event_camera", optical),
            ("camera_link", yaw_q(yaw)),
        ] {
            let (rig, warnings) = rig_with_camera(frame, q);
            assert!(
                (f64::from(rig.camera.yaw) - yaw).abs() < 1e-5,
                "{frame}: {:?}",
                rig.camera
            );
            let t = rig.camera.translation;
            assert!(
                (t.x - 0.02).abs() < 1e-6 && (t.y - 0.02).abs() < 1e-6 && (t.z + 0.08).abs() < 1e-6,
                "{t:?}"
            );
            // The paper rig's camera faces forward: 30° off is a warning naming both.
            assert!(
                warnings
                    .iter()
                    .any(|w| w.contains(frame) && w.contains("30.0")),
                "{warnings:?}"
            );
        }
    }

    #[test]
    fn a_tilted_camera_frame_is_a_warning() {
        let pitch = 10f64.to_radians();
        let q = [0.0, (pitch * 0.5).sin(), 0.0, (pitch * 0.5).cos()];
        let (_, warnings) = rig_with_camera("camera_link", q);
        assert!(
            warnings.iter().any(|w| w.contains("tilted 10.0")),
            "{warnings:?}"
        );
    }
}
