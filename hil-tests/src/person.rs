//! The person: a route walked at 0.7–0.8 m/s with stops and turns, and the vest
//! whose two horizontal retro-reflective bands (front and back) the sensors see.

use crate::geom::{V2, polyline_length, wrap};
use crate::world::point_along;
use core::f64::consts::PI;

/// A stop along a route.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stop {
    /// Where along the route the person stops, metres from the start.
    pub at_m: f64,
    /// How long, seconds.
    pub duration_s: f64,
    /// Whether the person turns round to look back at the robot (their helmet lamp
    /// then shines into the camera: a glare episode).
    pub look_back: bool,
}

/// A walked route: a polyline, a walking speed and stops.
#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    /// Name, e.g. `"B→A"`.
    pub name: String,
    /// The path, metres in the world frame.
    pub points: Vec<V2>,
    /// Walking speed, m/s.
    pub speed: f64,
    /// Stops, sorted by `at_m`.
    pub stops: Vec<Stop>,
    /// Seconds the person stands at the start before walking (not part of the
    /// route time), so the robot can enter offboard mode.
    pub lead_in_s: f64,
}

/// Where the person is and what they do at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PersonState {
    /// Position of the body axis on the floor.
    pub position: V2,
    /// Velocity, m/s.
    pub velocity: V2,
    /// Direction the chest faces, radians.
    pub heading: f64,
    /// Whether the person is looking back at the robot (glare episode).
    pub looking_back: bool,
    /// Distance walked so far, metres.
    pub walked_m: f64,
}

impl Route {
    /// Route length, metres.
    pub fn length(&self) -> f64 {
        polyline_length(&self.points)
    }

    /// Time from the end of the lead-in to arrival, seconds.
    pub fn walk_time(&self) -> f64 {
        self.length() / self.speed + self.stops.iter().map(|s| s.duration_s).sum::<f64>()
    }

    /// Total time from the start of the simulation to arrival, seconds.
    pub fn total_time(&self) -> f64 {
        self.lead_in_s + self.walk_time()
    }

    /// Distance walked at time `t` and whether the person is stopped (and looking back).
    fn progress(&self, t: f64) -> (f64, Option<&Stop>) {
        let mut t = t - self.lead_in_s;
        if t <= 0.0 {
            return (0.0, None);
        }
        let len = self.length();
        let mut s = 0.0;
        for stop in &self.stops {
            let walk = (stop.at_m - s).max(0.0) / self.speed;
            if t < walk {
                return (s + t * self.speed, None);
            }
            t -= walk;
            s = stop.at_m.max(s);
            if t < stop.duration_s {
                return (s, Some(stop));
            }
            t -= stop.duration_s;
        }
        ((s + t * self.speed).min(len), None)
    }

    /// The person's state at simulation time `t`, seconds.
    pub fn state_at(&self, t: f64) -> PersonState {
        let (s, stop) = self.progress(t);
        let (p, _) = point_along(&self.points, s).unwrap_or((V2::default(), V2::new(1.0, 0.0)));
        // Heading from a short window around s: turns are smooth over about a metre.
        let back = point_along(&self.points, s - 0.6).map_or(p, |x| x.0);
        let ahead = point_along(&self.points, s + 0.6).map_or(p, |x| x.0);
        let dir = ahead - back;
        let heading = if dir.norm() > 1e-6 { dir.angle() } else { 0.0 };
        let moving = stop.is_none() && s > 0.0 && s < self.length() && t > self.lead_in_s;
        let dt = 0.05;
        let velocity = if moving {
            let (s2, _) = self.progress(t + dt);
            let p2 = point_along(&self.points, s2).map_or(p, |x| x.0);
            (p2 - p) * (1.0 / dt)
        } else {
            V2::default()
        };
        let looking_back = stop.is_some_and(|st| st.look_back);
        PersonState {
            position: p,
            velocity,
            heading: if looking_back {
                wrap(heading + PI)
            } else {
                heading
            },
            looking_back,
            walked_m: s,
        }
    }
}

/// The person's body and vest geometry.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Vest {
    /// Body radius (a vertical cylinder), metres.
    pub radius: f64,
    /// Body height, metres.
    pub height: f64,
    /// The two reflective bands, (bottom, top) heights in metres.
    pub bands: [(f64, f64); 2],
    /// Half angle of each band's arc around the body, front and back, radians.
    pub half_angle: f64,
    /// Helmet-lamp height, metres.
    pub lamp_height: f64,
}

impl Default for Vest {
    fn default() -> Self {
        Self {
            radius: 0.2,
            height: 1.75,
            bands: [(1.0, 1.05), (1.25, 1.30)],
            half_angle: 70f64.to_radians(),
            lamp_height: 1.72,
        }
    }
}

impl Vest {
    /// Whether the body surface point at angle `alpha` (world) and height `z` is on a
    /// reflective band, for a person facing `heading`.
    pub fn is_band(&self, heading: f64, alpha: f64, z: f64) -> bool {
        let in_height = self.bands.iter().any(|(lo, hi)| z >= *lo && z <= *hi);
        if !in_height {
            return false;
        }
        let rel = wrap(alpha - heading);
        rel.abs() <= self.half_angle || (PI - rel.abs()) <= self.half_angle
    }

    /// The true centroid of the reflective bands (the figure target errors are
    /// measured against): area-weighted mean of the band surfaces, front and back.
    pub fn band_centroid(&self, st: &PersonState) -> (V2, f64) {
        // Each arc of half angle b at radius r has its centroid r·sin(b)/b from the
        // axis towards its middle; front and back arcs of equal size cancel.
        let k = self.radius * self.half_angle.sin() / self.half_angle;
        let f = V2::from_angle(st.heading) * k;
        let mut z = 0.0;
        let mut area = 0.0;
        for (lo, hi) in self.bands {
            z += 0.5 * (lo + hi) * (hi - lo);
            area += hi - lo;
        }
        let z = if area > 0.0 { z / area } else { 0.0 };
        (st.position + (f + -f) * 0.5, z)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn straight() -> Route {
        Route {
            name: "test".into(),
            points: vec![V2::new(0.0, 0.0), V2::new(10.0, 0.0), V2::new(10.0, 10.0)],
            speed: 0.75,
            stops: vec![Stop {
                at_m: 5.0,
                duration_s: 4.0,
                look_back: true,
            }],
            lead_in_s: 2.0,
        }
    }

    #[test]
    fn walks_stops_and_turns() {
        let r = straight();
        assert!((r.walk_time() - (20.0 / 0.75 + 4.0)).abs() < 1e-9);
        let s0 = r.state_at(1.0);
        assert_eq!(s0.position, V2::new(0.0, 0.0));
        assert_eq!(s0.velocity, V2::default());
        let s1 = r.state_at(2.0 + 2.0);
        assert!((s1.position.x - 1.5).abs() < 1e-9);
        assert!((s1.velocity.norm() - 0.75).abs() < 1e-6);
        // During the stop the person looks back.
        let s2 = r.state_at(2.0 + 5.0 / 0.75 + 1.0);
        assert!(s2.looking_back);
        assert!((s2.position.x - 5.0).abs() < 1e-9);
        assert!((wrap(s2.heading - PI)).abs() < 1e-9);
        // After the corner the person heads north.
        let s3 = r.state_at(2.0 + 4.0 + 15.0 / 0.75);
        assert!((s3.heading - PI / 2.0).abs() < 1e-6, "{}", s3.heading);
        // At the end the person stands at the last point.
        let s4 = r.state_at(1000.0);
        assert!(s4.position.dist(V2::new(10.0, 10.0)) < 1e-9);
        assert_eq!(s4.velocity, V2::default());
    }

    #[test]
    fn vest_bands_front_and_back_only() {
        let v = Vest::default();
        assert!(v.is_band(0.0, 0.0, 1.02));
        assert!(v.is_band(0.0, PI, 1.27));
        assert!(!v.is_band(0.0, PI / 2.0, 1.02), "no band on the sides");
        assert!(!v.is_band(0.0, 0.0, 1.15), "gap between the bands");
        let st = straight().state_at(5.0);
        let (c, z) = v.band_centroid(&st);
        assert!(c.dist(st.position) < 1e-9);
        assert!((z - 1.15).abs() < 1e-9);
    }
}
