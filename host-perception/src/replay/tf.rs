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
//! disagreement between the two is a warning naming both. The camera stays where the
//! configuration puts it on the robot (its mount is relative to the configured LiDAR
//! mount), re-expressed relative to the clouds' frame, so a flipped `os_lidar` needs no
//! flipped camera mount.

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

/// The rig for clouds in `cloud_frame`: the log's transforms when they place that frame
/// in `robot_frame`, else `config` unchanged; with a warning when the two disagree (by
/// more than 5 mm or 0.5°), or when the clouds are in `os_lidar` and the log has no
/// transform for it.
pub fn resolve_rig(
    config: &SensorRig,
    tf: &StaticTf,
    robot_frame: &str,
    cloud_frame: &str,
) -> (SensorRig, Vec<String>) {
    let mut warnings = Vec::new();
    let Some(cloud) = tf.lookup(robot_frame, cloud_frame) else {
        if cloud_frame.trim_start_matches('/') == "os_lidar" {
            warnings.push(format!(
                "the clouds are in `os_lidar` (x axis towards the connector, 180° from \
                 `os_sensor`), but the log has no /tf_static from `{robot_frame}` to it: the \
                 [lidar] mount (yaw {:.1}°) is taken as os_lidar's",
                config.lidar.yaw.to_degrees()
            ));
        }
        return (*config, warnings);
    };
    let lidar = LidarMount {
        translation: Point3::new(cloud.t[0] as f32, cloud.t[1] as f32, cloud.t[2] as f32),
        yaw: cloud.yaw() as f32,
    };
    if cloud.tilt() > 2f64.to_radians() {
        warnings.push(format!(
            "`{cloud_frame}` is tilted {:.1}° in `{robot_frame}`: only its yaw is used",
            cloud.tilt().to_degrees()
        ));
    }
    // The configured mount describes os_sensor when the log has it, else the clouds' frame.
    let (name, logged) = match tf.lookup(robot_frame, "os_sensor") {
        Some(s) => ("os_sensor", s),
        None => (cloud_frame, cloud),
    };
    let c = config.lidar;
    let dt = ((logged.t[0] - f64::from(c.translation.x)).powi(2)
        + (logged.t[1] - f64::from(c.translation.y)).powi(2)
        + (logged.t[2] - f64::from(c.translation.z)).powi(2))
    .sqrt();
    let dyaw = f64::from(wrap_angle((logged.yaw() - f64::from(c.yaw)) as f32)).abs();
    if dt > 0.005 || dyaw > 0.5f64.to_radians() {
        warnings.push(format!(
            "the log's /tf_static places `{name}` at ({:.3}, {:.3}, {:.3}) m, yaw {:.1}° in \
             `{robot_frame}`; the configuration's [lidar] mount says ({:.3}, {:.3}, {:.3}) m, \
             yaw {:.1}°: the log's transforms are used",
            logged.t[0],
            logged.t[1],
            logged.t[2],
            logged.yaw().to_degrees(),
            c.translation.x,
            c.translation.y,
            c.translation.z,
            c.yaw.to_degrees()
        ));
    }
    // The camera where the configuration puts it on the robot, relative to the clouds.
    let cam = config.camera_origin_in_robot();
    let d = Point3::new(
        cam.x - lidar.translation.x,
        cam.y - lidar.translation.y,
        cam.z - lidar.translation.z,
    );
    let (s, co) = (-lidar.yaw).sin_cos();
    let camera = CameraMount {
        translation: Point3::new(co * d.x - s * d.y, s * d.x + co * d.y, d.z),
        yaw: wrap_angle(config.lidar.yaw + config.camera.yaw - lidar.yaw),
    };
    let rig = SensorRig {
        intrinsics: config.intrinsics,
        camera,
        lidar,
    };
    (rig, warnings)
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
}
