//! The values that flow between stages: centroids from each sensor, poses, points.
//!
//! Conventions (ROS REP 103): metres, radians, right-handed frames with x forward,
//! y left, z up. Image coordinates are pixels with u to the right and v down.
//! Time is integer microseconds on one monotonic clock, always passed in.

use crate::error::{CoreError, finite};

/// A timestamp in microseconds on the robot's monotonic clock.
pub type TimeUs = u64;

/// The centroid of one cluster of blinking pixels in the event camera's image.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ImageCentroid {
    /// Column of the centroid in pixels (mean of the cluster's pixel columns).
    pub u: f32,
    /// Row of the centroid in pixels (mean of the cluster's pixel rows).
    pub v: f32,
    /// Blink frequency of the cluster in hertz.
    pub freq_hz: f32,
    /// Number of distinct pixels in the cluster.
    pub pixels: u32,
    /// Number of events that fell on those pixels in the window.
    pub events: u32,
}

impl ImageCentroid {
    /// Checks that every coordinate is finite.
    pub fn validate(&self) -> Result<(), CoreError> {
        finite(self.u, "image centroid u")?;
        finite(self.v, "image centroid v")?;
        finite(self.freq_hz, "image centroid frequency")?;
        Ok(())
    }
}

/// The centroid of one cluster of high-reflectivity LiDAR points, in the LiDAR's frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LidarCentroid {
    /// Forward coordinate in metres.
    pub x: f32,
    /// Left coordinate in metres.
    pub y: f32,
    /// Up coordinate in metres.
    pub z: f32,
    /// Number of points in the cluster.
    pub points: u32,
}

impl LidarCentroid {
    /// Checks that every coordinate is finite.
    pub fn validate(&self) -> Result<(), CoreError> {
        finite(self.x, "lidar centroid x")?;
        finite(self.y, "lidar centroid y")?;
        finite(self.z, "lidar centroid z")?;
        Ok(())
    }
}

/// A point or a vector in a plane, in metres.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Point2 {
    /// First coordinate.
    pub x: f32,
    /// Second coordinate.
    pub y: f32,
}

impl Point2 {
    /// A point from its coordinates.
    pub const fn new(x: f32, y: f32) -> Self {
        Self { x, y }
    }
    /// Euclidean length of the vector.
    pub fn norm(self) -> f32 {
        libm::hypotf(self.x, self.y)
    }
    /// Distance to another point.
    pub fn distance(self, other: Self) -> f32 {
        (other - self).norm()
    }
    /// Whether both coordinates are finite.
    pub fn is_finite(self) -> bool {
        self.x.is_finite() && self.y.is_finite()
    }
    /// The vector scaled by `k`.
    pub fn scale(self, k: f32) -> Self {
        Self::new(self.x * k, self.y * k)
    }
    /// Dot product with another vector.
    pub fn dot(self, other: Self) -> f32 {
        self.x * other.x + self.y * other.y
    }
}

impl core::ops::Sub for Point2 {
    type Output = Self;
    fn sub(self, o: Self) -> Self {
        Self::new(self.x - o.x, self.y - o.y)
    }
}

impl core::ops::Add for Point2 {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Self::new(self.x + o.x, self.y + o.y)
    }
}

/// A point in space, in metres.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Point3 {
    /// Forward (or world x) coordinate.
    pub x: f32,
    /// Left (or world y) coordinate.
    pub y: f32,
    /// Up coordinate.
    pub z: f32,
}

impl Point3 {
    /// A point from its coordinates.
    pub const fn new(x: f32, y: f32, z: f32) -> Self {
        Self { x, y, z }
    }
    /// The horizontal part of the point.
    pub const fn xy(self) -> Point2 {
        Point2::new(self.x, self.y)
    }
}

/// A planar robot pose in the world (odometry) frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Pose2 {
    /// World x in metres.
    pub x: f32,
    /// World y in metres.
    pub y: f32,
    /// Heading in radians, counter-clockwise from world x.
    pub yaw: f32,
}

impl Pose2 {
    /// A pose from its coordinates.
    pub const fn new(x: f32, y: f32, yaw: f32) -> Self {
        Self { x, y, yaw }
    }
    /// The position part of the pose.
    pub const fn position(self) -> Point2 {
        Point2::new(self.x, self.y)
    }
    /// Checks that every coordinate is finite.
    pub fn validate(&self) -> Result<(), CoreError> {
        finite(self.x, "pose x")?;
        finite(self.y, "pose y")?;
        finite(self.yaw, "pose yaw")?;
        Ok(())
    }
}

/// Wraps an angle into (-π, π].
pub fn wrap_angle(a: f32) -> f32 {
    use core::f32::consts::{PI, TAU};
    if !a.is_finite() {
        return a;
    }
    let mut r = libm::fmodf(a + PI, TAU);
    if r < 0.0 {
        r += TAU;
    }
    let out = r - PI;
    if out <= -PI { PI } else { out }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use core::f32::consts::PI;

    #[test]
    fn wrap_angle_stays_in_range() {
        for k in -20..=20 {
            let a = k as f32 * 0.7;
            let w = wrap_angle(a);
            assert!(w > -PI - 1e-6 && w <= PI + 1e-6, "{a} -> {w}");
            assert!((libm::sinf(w) - libm::sinf(a)).abs() < 1e-4);
            assert!((libm::cosf(w) - libm::cosf(a)).abs() < 1e-4);
        }
        assert_eq!(wrap_angle(-PI), PI);
    }

    #[test]
    fn validation_names_the_field() {
        let c = LidarCentroid {
            x: f32::NAN,
            ..Default::default()
        };
        assert_eq!(c.validate(), Err(CoreError::NonFinite("lidar centroid x")));
        let p = Pose2::new(0.0, f32::INFINITY, 0.0);
        assert_eq!(p.validate(), Err(CoreError::NonFinite("pose y")));
    }
}
