//! Frames and bearings: where the LiDAR and camera sit on the robot, how a pixel
//! becomes a bearing, and how a LiDAR point reaches the world frame.
//!
//! Frames (REP 103, x forward, y left, z up):
//! - **robot**: the base frame, origin between the wheels on the ground.
//! - **lidar**: the LiDAR's point-cloud frame, placed on the robot by [`LidarMount`].
//! - **camera**: the event camera, placed relative to the LiDAR by [`CameraMount`]
//!   (it sits under the LiDAR). Its optical frame has x right, y down, z along the axis.
//! - **world**: the odometry frame, in which the robot has a [`Pose2`].

use crate::error::{CoreError, finite};
use crate::types::{ImageCentroid, LidarCentroid, Point2, Point3, Pose2, wrap_angle};

/// Pinhole intrinsics of the event camera, in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    /// Focal length along u.
    pub fx: f32,
    /// Focal length along v.
    pub fy: f32,
    /// Principal point column.
    pub cx: f32,
    /// Principal point row.
    pub cy: f32,
    /// Image width in pixels.
    pub width: u16,
    /// Image height in pixels.
    pub height: u16,
}

impl Intrinsics {
    /// Checks that focal lengths are positive and the principal point is finite.
    pub fn validate(&self) -> Result<(), CoreError> {
        if finite(self.fx, "fx")? <= 0.0 {
            return Err(CoreError::InvalidParameter("fx"));
        }
        if finite(self.fy, "fy")? <= 0.0 {
            return Err(CoreError::InvalidParameter("fy"));
        }
        finite(self.cx, "cx")?;
        finite(self.cy, "cy")?;
        if self.width == 0 || self.height == 0 {
            return Err(CoreError::InvalidParameter("image size"));
        }
        Ok(())
    }
}

/// Where the LiDAR sits on the robot: translation of its origin and yaw of its axes.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LidarMount {
    /// Translation of the LiDAR origin in the robot frame, metres.
    pub translation: Point3,
    /// Yaw of the LiDAR axes relative to the robot axes, radians (π for an Ouster
    /// publishing in its connector-forward `os_lidar` frame mounted facing forward).
    pub yaw: f32,
}

/// Where the camera sits relative to the LiDAR: translation of its optical centre in
/// the LiDAR frame and yaw of its optical axis from the LiDAR's x axis.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CameraMount {
    /// Optical centre in the LiDAR frame, metres (z negative: the camera is below).
    pub translation: Point3,
    /// Yaw of the optical axis from the LiDAR's x axis, radians, counter-clockwise.
    pub yaw: f32,
}

/// The whole sensor head: intrinsics and both mountings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorRig {
    /// Event-camera intrinsics.
    pub intrinsics: Intrinsics,
    /// Camera relative to the LiDAR.
    pub camera: CameraMount,
    /// LiDAR relative to the robot.
    pub lidar: LidarMount,
}

/// The paper's sensor head: a Prophesee EVK4 (IMX636, 1280×720, 4.86 µm pixels) behind a
/// 4 mm lens (fx = fy = 823 px: 75° × 47° field of view) 8 cm under an Ouster OS0
/// mounted 0.55 m up on the robot's centre, all facing forward. The defaults of the
/// configuration, the fusion node and the firmware fixture.
pub const PAPER_RIG: SensorRig = SensorRig {
    intrinsics: Intrinsics {
        fx: 823.0,
        fy: 823.0,
        cx: 640.0,
        cy: 360.0,
        width: 1280,
        height: 720,
    },
    camera: CameraMount {
        translation: Point3::new(0.0, 0.0, -0.08),
        yaw: 0.0,
    },
    lidar: LidarMount {
        translation: Point3::new(0.0, 0.0, 0.55),
        yaw: 0.0,
    },
};

fn rotate_z(p: Point3, yaw: f32) -> Point3 {
    let (s, c) = libm::sincosf(yaw);
    Point3::new(c * p.x - s * p.y, s * p.x + c * p.y, p.z)
}

impl SensorRig {
    /// Checks every parameter of the rig.
    pub fn validate(&self) -> Result<(), CoreError> {
        self.intrinsics.validate()?;
        for (v, what) in [
            (self.camera.translation.x, "camera translation x"),
            (self.camera.translation.y, "camera translation y"),
            (self.camera.translation.z, "camera translation z"),
            (self.camera.yaw, "camera yaw"),
            (self.lidar.translation.x, "lidar translation x"),
            (self.lidar.translation.y, "lidar translation y"),
            (self.lidar.translation.z, "lidar translation z"),
            (self.lidar.yaw, "lidar yaw"),
        ] {
            finite(v, what)?;
        }
        Ok(())
    }

    /// A point in the LiDAR frame expressed in the robot frame.
    pub fn lidar_to_robot(&self, p: Point3) -> Point3 {
        let r = rotate_z(p, self.lidar.yaw);
        let t = self.lidar.translation;
        Point3::new(r.x + t.x, r.y + t.y, r.z + t.z)
    }

    /// The camera's optical centre in the robot frame.
    pub fn camera_origin_in_robot(&self) -> Point3 {
        self.lidar_to_robot(self.camera.translation)
    }

    /// Bearing of an image centroid from the robot's forward axis, radians,
    /// counter-clockwise positive (a target left of the axis has a positive bearing).
    ///
    /// The pixel is back-projected through the pinhole, `((u-cx)/fx, (v-cy)/fy, 1)`,
    /// so the bearing is `-atan((u-cx)/fx)` plus the camera's and LiDAR's yaw. It is
    /// the direction of the ray from the camera's optical centre; see
    /// [`SensorRig::lidar_bearing_from_camera`] for the matching LiDAR bearing.
    pub fn image_bearing(&self, c: &ImageCentroid) -> Result<f32, CoreError> {
        c.validate()?;
        let k = &self.intrinsics;
        let xn = (c.u - k.cx) / k.fx;
        Ok(wrap_angle(
            -libm::atanf(xn) + self.camera.yaw + self.lidar.yaw,
        ))
    }

    /// Elevation of an image centroid's ray above the camera's horizontal plane, radians.
    pub fn image_elevation(&self, c: &ImageCentroid) -> Result<f32, CoreError> {
        c.validate()?;
        let k = &self.intrinsics;
        let xn = (c.u - k.cx) / k.fx;
        let yn = (c.v - k.cy) / k.fy;
        Ok(libm::atan2f(-yn, libm::hypotf(1.0, xn)))
    }

    /// Bearing of a LiDAR centroid from the robot's forward axis, seen from the
    /// camera's optical centre, radians. Seen from the same point as the image
    /// bearing, the two agree for the same object regardless of its range (no parallax).
    pub fn lidar_bearing_from_camera(&self, c: &LidarCentroid) -> Result<f32, CoreError> {
        c.validate()?;
        let p = self.lidar_to_robot(Point3::new(c.x, c.y, c.z));
        let o = self.camera_origin_in_robot();
        Ok(libm::atan2f(p.y - o.y, p.x - o.x))
    }

    /// Elevation of a LiDAR centroid above the camera's horizontal plane, seen from the
    /// camera's optical centre, radians: the 3-D position projected into the camera,
    /// to compare with [`SensorRig::image_elevation`] of the same object.
    pub fn lidar_elevation_from_camera(&self, c: &LidarCentroid) -> Result<f32, CoreError> {
        c.validate()?;
        let p = self.lidar_to_robot(Point3::new(c.x, c.y, c.z));
        let o = self.camera_origin_in_robot();
        Ok(libm::atan2f(p.z - o.z, libm::hypotf(p.x - o.x, p.y - o.y)))
    }

    /// Bearing of a LiDAR centroid from the robot's forward axis, seen from the robot
    /// origin, radians: the direction the robot must turn to face the target.
    pub fn lidar_bearing(&self, c: &LidarCentroid) -> Result<f32, CoreError> {
        c.validate()?;
        let p = self.lidar_to_robot(Point3::new(c.x, c.y, c.z));
        Ok(libm::atan2f(p.y, p.x))
    }

    /// A LiDAR centroid in the world frame, by the robot pose (the paper's 2-D
    /// transform: rotation by yaw and translation in the plane, z unchanged).
    pub fn lidar_to_world(&self, c: &LidarCentroid, pose: &Pose2) -> Result<Point3, CoreError> {
        c.validate()?;
        pose.validate()?;
        Ok(robot_to_world(
            self.lidar_to_robot(Point3::new(c.x, c.y, c.z)),
            pose,
        ))
    }
}

/// A robot-frame point in the world frame; z is unchanged.
pub fn robot_to_world(p: Point3, pose: &Pose2) -> Point3 {
    let r = rotate_z(p, pose.yaw);
    Point3::new(r.x + pose.x, r.y + pose.y, r.z)
}

/// A world-frame planar point in the robot frame.
pub fn world_to_robot(p: Point2, pose: &Pose2) -> Point2 {
    let d = Point3::new(p.x - pose.x, p.y - pose.y, 0.0);
    rotate_z(d, -pose.yaw).xy()
}

/// Bearing of a world point from the robot's forward axis, radians.
pub fn bearing_to(p: Point2, pose: &Pose2) -> f32 {
    let r = world_to_robot(p, pose);
    libm::atan2f(r.y, r.x)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use core::f32::consts::{FRAC_PI_2, PI};

    fn rig() -> SensorRig {
        SensorRig {
            intrinsics: Intrinsics {
                fx: 640.0,
                fy: 640.0,
                cx: 640.0,
                cy: 360.0,
                width: 1280,
                height: 720,
            },
            camera: CameraMount {
                translation: Point3::new(0.0, 0.0, -0.08),
                yaw: 0.0,
            },
            lidar: LidarMount {
                translation: Point3::new(0.1, 0.0, 0.5),
                yaw: 0.0,
            },
        }
    }

    fn centroid(u: f32, v: f32) -> ImageCentroid {
        ImageCentroid {
            u,
            v,
            freq_hz: 10.0,
            pixels: 10,
            events: 100,
        }
    }

    #[test]
    fn principal_point_looks_straight_ahead() {
        let b = rig().image_bearing(&centroid(640.0, 360.0)).unwrap();
        assert!(b.abs() < 1e-6);
    }

    #[test]
    fn pixel_right_of_centre_has_negative_bearing() {
        // u - cx = fx: 45 degrees to the right.
        let b = rig().image_bearing(&centroid(1280.0, 100.0)).unwrap();
        assert!((b + PI / 4.0).abs() < 1e-5, "{b}");
    }

    #[test]
    fn image_and_lidar_bearings_agree_for_the_same_point() {
        let r = rig();
        // A point 3 m ahead, 1 m left of the camera centre, in the lidar frame.
        let cam = r.camera.translation;
        let p = LidarCentroid {
            x: 3.0 + cam.x,
            y: 1.0 + cam.y,
            z: 0.2,
            points: 5,
        };
        let u = r.intrinsics.cx - r.intrinsics.fx * (1.0 / 3.0);
        let bi = r.image_bearing(&centroid(u, 300.0)).unwrap();
        let bl = r.lidar_bearing_from_camera(&p).unwrap();
        assert!((bi - bl).abs() < 1e-5, "{bi} vs {bl}");
    }

    #[test]
    fn image_and_lidar_elevations_agree_for_the_same_point() {
        let r = rig();
        let cam = r.camera.translation;
        // 3 m ahead, 1 m left and 0.5 m above the camera centre, in the lidar frame.
        let p = LidarCentroid {
            x: 3.0 + cam.x,
            y: 1.0 + cam.y,
            z: 0.5 + cam.z,
            points: 5,
        };
        let k = r.intrinsics;
        let c = centroid(k.cx - k.fx / 3.0, k.cy - k.fy * 0.5 / 3.0);
        let ei = r.image_elevation(&c).unwrap();
        let el = r.lidar_elevation_from_camera(&p).unwrap();
        assert!((ei - el).abs() < 1e-5, "{ei} vs {el}");
        assert!((el - libm::atan2f(0.5, libm::hypotf(3.0, 1.0))).abs() < 1e-5);
    }

    #[test]
    fn lidar_yaw_offset_rotates_bearings() {
        let mut r = rig();
        r.lidar.yaw = PI; // Ouster os_lidar frame: x towards the connector.
        let behind_in_lidar = LidarCentroid {
            x: -2.0,
            y: 0.0,
            z: 0.0,
            points: 1,
        };
        let b = r.lidar_bearing(&behind_in_lidar).unwrap();
        assert!(b.abs() < 1e-5, "{b}");
    }

    #[test]
    fn paper_transform_to_world() {
        let r = SensorRig {
            lidar: LidarMount::default(),
            ..rig()
        };
        let pose = Pose2::new(10.0, 5.0, FRAC_PI_2);
        let c = LidarCentroid {
            x: 2.0,
            y: 0.0,
            z: 1.2,
            points: 1,
        };
        let w = r.lidar_to_world(&c, &pose).unwrap();
        assert!((w.x - 10.0).abs() < 1e-5 && (w.y - 7.0).abs() < 1e-5);
        assert_eq!(w.z, 1.2);
        let back = world_to_robot(w.xy(), &pose);
        assert!((back.x - 2.0).abs() < 1e-5 && back.y.abs() < 1e-5);
        assert!(bearing_to(w.xy(), &pose).abs() < 1e-5);
    }

    #[test]
    fn target_behind_the_robot() {
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let b = bearing_to(Point2::new(-3.0, 0.0), &pose);
        assert!((b.abs() - PI).abs() < 1e-5);
    }

    #[test]
    fn non_finite_input_is_rejected() {
        let r = rig();
        assert_eq!(
            r.image_bearing(&centroid(f32::NAN, 1.0)),
            Err(CoreError::NonFinite("image centroid u"))
        );
        let c = LidarCentroid {
            z: f32::INFINITY,
            ..Default::default()
        };
        assert_eq!(
            r.lidar_bearing(&c),
            Err(CoreError::NonFinite("lidar centroid z"))
        );
        let mut bad = r;
        bad.intrinsics.fx = 0.0;
        assert_eq!(bad.validate(), Err(CoreError::InvalidParameter("fx")));
    }
}
