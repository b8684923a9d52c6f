//! Plane geometry in f64 for the simulated world: vectors, segments, ray casts.

use core::ops::{Add, Mul, Neg, Sub};

/// A point or vector in the world plane, metres (x east, y north).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct V2 {
    /// East coordinate.
    pub x: f64,
    /// North coordinate.
    pub y: f64,
}

impl V2 {
    /// A vector from its coordinates.
    pub const fn new(x: f64, y: f64) -> Self {
        Self { x, y }
    }
    /// The unit vector at angle `a` (radians, counter-clockwise from x).
    pub fn from_angle(a: f64) -> Self {
        Self::new(a.cos(), a.sin())
    }
    /// Dot product.
    pub fn dot(self, o: Self) -> f64 {
        self.x * o.x + self.y * o.y
    }
    /// The z component of the cross product.
    pub fn cross(self, o: Self) -> f64 {
        self.x * o.y - self.y * o.x
    }
    /// Euclidean length.
    pub fn norm(self) -> f64 {
        self.x.hypot(self.y)
    }
    /// Distance to another point.
    pub fn dist(self, o: Self) -> f64 {
        (self - o).norm()
    }
    /// The vector scaled to unit length (zero stays zero).
    pub fn unit(self) -> Self {
        let n = self.norm();
        if n > 0.0 { self * (1.0 / n) } else { self }
    }
    /// The vector turned a quarter turn counter-clockwise.
    pub fn perp(self) -> Self {
        Self::new(-self.y, self.x)
    }
    /// Angle of the vector, radians.
    pub fn angle(self) -> f64 {
        self.y.atan2(self.x)
    }
    /// The vector rotated by `a` radians counter-clockwise.
    pub fn rotate(self, a: f64) -> Self {
        let (s, c) = a.sin_cos();
        Self::new(c * self.x - s * self.y, s * self.x + c * self.y)
    }
}

impl Add for V2 {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Self::new(self.x + o.x, self.y + o.y)
    }
}
impl Sub for V2 {
    type Output = Self;
    fn sub(self, o: Self) -> Self {
        Self::new(self.x - o.x, self.y - o.y)
    }
}
impl Mul<f64> for V2 {
    type Output = Self;
    fn mul(self, k: f64) -> Self {
        Self::new(self.x * k, self.y * k)
    }
}
impl Neg for V2 {
    type Output = Self;
    fn neg(self) -> Self {
        Self::new(-self.x, -self.y)
    }
}

/// Wraps an angle into (-π, π].
pub fn wrap(a: f64) -> f64 {
    use core::f64::consts::{PI, TAU};
    let r = (a + PI).rem_euclid(TAU) - PI;
    if r <= -PI { PI } else { r }
}

/// Distance along a ray (origin `o`, unit direction `d`) to segment `a`–`b`, if hit.
pub fn ray_segment(o: V2, d: V2, a: V2, b: V2) -> Option<f64> {
    let e = b - a;
    let den = d.cross(e);
    if den.abs() < 1e-12 {
        return None;
    }
    let w = a - o;
    let s = w.cross(e) / den;
    let u = w.cross(d) / den;
    (s > 1e-9 && (0.0..=1.0).contains(&u)).then_some(s)
}

/// Distances along a ray (unit direction) to a circle, entry then exit, if it meets it.
pub fn ray_circle(o: V2, d: V2, c: V2, r: f64) -> Option<(f64, f64)> {
    let w = o - c;
    let b = w.dot(d);
    let cc = w.dot(w) - r * r;
    let disc = b * b - cc;
    if disc < 0.0 {
        return None;
    }
    let q = disc.sqrt();
    Some((-b - q, -b + q))
}

/// Distance from point `p` to segment `a`–`b`, and the parameter of the nearest point.
pub fn point_segment(p: V2, a: V2, b: V2) -> (f64, f64) {
    let e = b - a;
    let l2 = e.dot(e);
    let u = if l2 > 0.0 {
        ((p - a).dot(e) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p.dist(a + e * u), u)
}

/// Total length of a polyline.
pub fn polyline_length(pts: &[V2]) -> f64 {
    pts.windows(2).map(|w| w[0].dist(w[1])).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ray_hits_segment_and_circle() {
        let o = V2::new(0.0, 0.0);
        let d = V2::new(1.0, 0.0);
        let s = ray_segment(o, d, V2::new(2.0, -1.0), V2::new(2.0, 1.0));
        assert!((s.unwrap_or(0.0) - 2.0).abs() < 1e-12);
        assert!(ray_segment(o, -d, V2::new(2.0, -1.0), V2::new(2.0, 1.0)).is_none());
        let (a, b) = ray_circle(o, d, V2::new(5.0, 0.0), 1.0).unwrap_or((0.0, 0.0));
        assert!((a - 4.0).abs() < 1e-12 && (b - 6.0).abs() < 1e-12);
        assert!(ray_circle(o, d, V2::new(5.0, 2.0), 1.0).is_none());
        assert!((wrap(3.0 * core::f64::consts::PI) - core::f64::consts::PI).abs() < 1e-12);
    }
}
