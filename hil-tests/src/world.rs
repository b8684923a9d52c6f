//! The test mine: galleries with lighting sections, walls for ray casting, named
//! points, reflective signs and the wall features that make motion edges.
//!
//! The layout follows the paper's test mine in plan: an **Entrance** gallery (lit,
//! straight rectangular stretches) from the portal at **B** to a circular
//! **Roundel** (a ring gallery around a rock pillar, dark) with a short spur to **A**,
//! and the **Cave retreat** (long, mostly rectangular, low light) from the roundel to
//! **C**. Lengths are chosen so that the paper's routes measure what it reports:
//! B→A 286 m and A→C 352 m along the gallery centre lines.

use crate::geom::{V2, point_segment, polyline_length, ray_circle, ray_segment, wrap};
use core::f64::consts::{FRAC_PI_2, PI, TAU};

/// The lighting sections of the mine, each with its own light level.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
pub enum Section {
    /// Entrance gallery: rectangular, lit by fixed lamps.
    Entrance,
    /// The roundel and the spur to A: circular, dark.
    Roundel,
    /// The cave retreat: long, mostly rectangular, low light.
    CaveRetreat,
}

impl Section {
    /// All sections, in map order.
    pub const ALL: [Section; 3] = [Section::Entrance, Section::Roundel, Section::CaveRetreat];

    /// Human-readable name with its lighting.
    pub fn label(self) -> &'static str {
        match self {
            Section::Entrance => "Entrance (lit)",
            Section::Roundel => "Roundel (dark)",
            Section::CaveRetreat => "Cave retreat (low light)",
        }
    }

    /// Short key used in JSON.
    pub fn key(self) -> &'static str {
        match self {
            Section::Entrance => "entrance",
            Section::Roundel => "roundel",
            Section::CaveRetreat => "cave_retreat",
        }
    }

    /// Ambient light level, 0 (dark) to 1 (lit): drives LiDAR ambient counts,
    /// the event camera's reflector contrast and whether motion edges appear.
    pub fn light(self) -> f64 {
        match self {
            Section::Entrance => 1.0,
            Section::Roundel => 0.02,
            Section::CaveRetreat => 0.25,
        }
    }
}

/// What a 2-D ray hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Surface {
    /// Rock wall, up to the gallery height.
    Wall,
    /// A retro-reflective sign (index into [`Mine::signs`]).
    Sign(usize),
}

/// A wall piece for ray casting.
#[derive(Debug, Clone, PartialEq)]
pub enum Wall {
    /// A straight wall between two points.
    Segment(V2, V2),
    /// A circular wall with angular gaps (start, end) where galleries join.
    Circle {
        /// Centre.
        centre: V2,
        /// Radius.
        radius: f64,
        /// Gaps as (angle, half width), radians.
        gaps: Vec<(f64, f64)>,
    },
}

/// A gallery of the mine: a centre line, a width and a height.
#[derive(Debug, Clone, PartialEq)]
pub struct Gallery {
    /// Name of the gallery.
    pub name: &'static str,
    /// Its lighting section.
    pub section: Section,
    /// Centre line, from the roundel outwards.
    pub centre_line: Vec<V2>,
    /// Width between the walls, metres.
    pub width: f64,
    /// Height of the roof, metres.
    pub height: f64,
}

/// A retro-reflective sign: a vertical board (an arrow on a wall, or a free-standing
/// board) that returns LiDAR light like the vest's stripes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sign {
    /// One end of the board in plan.
    pub a: V2,
    /// The other end.
    pub b: V2,
    /// Lower edge height, metres.
    pub z_lo: f64,
    /// Upper edge height, metres.
    pub z_hi: f64,
}

impl Sign {
    /// Centre of the sign in space.
    pub fn centre(&self) -> (V2, f64) {
        ((self.a + self.b) * 0.5, 0.5 * (self.z_lo + self.z_hi))
    }
}

/// A vertical edge on a lit wall (a pipe, a lamp bracket, a rock edge) that makes
/// events when it moves across the image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Feature {
    /// Where it stands.
    pub at: V2,
    /// Bottom height.
    pub z_lo: f64,
    /// Top height.
    pub z_hi: f64,
}

/// The whole mine.
#[derive(Debug, Clone, PartialEq)]
pub struct Mine {
    /// Roundel centre.
    pub ring_centre: V2,
    /// Roundel centre-line radius.
    pub ring_radius: f64,
    /// Roundel gallery width.
    pub ring_width: f64,
    /// Roundel roof height.
    pub ring_height: f64,
    /// The straight galleries: entrance, spur to A, cave retreat.
    pub galleries: Vec<Gallery>,
    /// Walls for ray casting.
    pub walls: Vec<Wall>,
    /// Retro-reflective signs (distractors).
    pub signs: Vec<Sign>,
    /// Motion-edge features on lit walls.
    pub features: Vec<Feature>,
    /// Mains-powered roof lamps of the lit entrance (they flicker at 100 Hz).
    pub lamps: Vec<(V2, f64)>,
    /// Named point A (end of the spur off the roundel).
    pub a: V2,
    /// Named point B (the portal of the entrance).
    pub b: V2,
    /// Named point C (in the cave retreat).
    pub c: V2,
}

/// Length of route B→A in the paper, metres.
pub const PAPER_BA_M: f64 = 286.0;
/// Length of route A→C in the paper, metres.
pub const PAPER_AC_M: f64 = 352.0;

const RING_R: f64 = 18.0;
const RING_W: f64 = 6.0;
const SPUR_LEN: f64 = 40.0;

fn offset_polyline(pts: &[V2], off: f64) -> Vec<V2> {
    let n = pts.len();
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let d_in = if i > 0 {
            (pts[i] - pts[i - 1]).unit()
        } else {
            (pts[1] - pts[0]).unit()
        };
        let d_out = if i + 1 < n {
            (pts[i + 1] - pts[i]).unit()
        } else {
            d_in
        };
        let n_in = d_in.perp();
        let n_out = d_out.perp();
        let bis = (n_in + n_out).unit();
        let k = bis.dot(n_in).max(0.3);
        out.push(pts[i] + bis * (off / k));
    }
    out
}

impl Mine {
    /// The test mine with its standard dimensions.
    pub fn standard() -> Self {
        let c0 = V2::new(0.0, 0.0);
        let arc = FRAC_PI_2 * RING_R;
        // Entrance: west from the roundel, with two bends, to the portal B. The last
        // stretch is sized so that B→A measures the paper's 286 m.
        let mut entrance = vec![
            V2::new(-RING_R, 0.0),
            V2::new(-70.0, 0.0),
            V2::new(-120.0, -25.0),
            V2::new(-200.0, -25.0),
        ];
        let rest = PAPER_BA_M - arc - SPUR_LEN - polyline_length(&entrance);
        entrance.push(V2::new(-200.0 - rest, -25.0));
        let spur = vec![V2::new(0.0, RING_R), V2::new(0.0, RING_R + SPUR_LEN + 4.0)];
        // Cave retreat: east, south, then east again to C and a little beyond.
        let mut cave = vec![
            V2::new(RING_R, 0.0),
            V2::new(70.0, 0.0),
            V2::new(100.0, -30.0),
            V2::new(100.0, -120.0),
        ];
        let rest_c = PAPER_AC_M - arc - SPUR_LEN - polyline_length(&cave);
        let c = V2::new(100.0 + rest_c, -120.0);
        cave.push(V2::new(100.0 + rest_c + 12.0, -120.0));
        let b = entrance[entrance.len() - 1];
        let a = V2::new(0.0, RING_R + SPUR_LEN);
        let galleries = vec![
            Gallery {
                name: "entrance",
                section: Section::Entrance,
                centre_line: entrance,
                width: 6.0,
                height: 4.5,
            },
            Gallery {
                name: "spur to A",
                section: Section::Roundel,
                centre_line: spur,
                width: 7.0,
                height: 4.0,
            },
            Gallery {
                name: "cave retreat",
                section: Section::CaveRetreat,
                centre_line: cave,
                width: 5.0,
                height: 3.5,
            },
        ];
        let r_out = RING_R + RING_W / 2.0;
        let mut walls = Vec::new();
        let mut gaps = Vec::new();
        for g in &galleries {
            let start = g.centre_line[0];
            let half = g.width / 2.0;
            gaps.push(((start - c0).angle(), (half / r_out).asin()));
            let last = g.centre_line.len() - 1;
            for side in [-half, half] {
                let mut w = offset_polyline(&g.centre_line, side);
                // Start each wall where it leaves the roundel's outer wall.
                let dir = (w[1] - w[0]).unit();
                if let Some((_, exit)) = ray_circle(w[0] - dir * 10.0, dir, c0, r_out) {
                    w[0] = w[0] - dir * 10.0 + dir * exit;
                }
                for p in w.windows(2) {
                    walls.push(Wall::Segment(p[0], p[1]));
                }
            }
            // Dead ends, except the entrance portal which opens to the outside.
            if g.section != Section::Entrance {
                let e = g.centre_line[last];
                let n = (g.centre_line[last] - g.centre_line[last - 1])
                    .unit()
                    .perp();
                walls.push(Wall::Segment(e - n * half, e + n * half));
            }
        }
        walls.push(Wall::Circle {
            centre: c0,
            radius: r_out,
            gaps,
        });
        walls.push(Wall::Circle {
            centre: c0,
            radius: RING_R - RING_W / 2.0,
            gaps: Vec::new(),
        });
        // Arrow signs on the walls (distractors): at each junction and along galleries.
        let mut signs = Vec::new();
        let mut wall_sign = |g: &Gallery, along: f64, left: bool| {
            if let Some((p, d)) = point_along(&g.centre_line, along) {
                let n = d.perp() * if left { 1.0 } else { -1.0 };
                let at = p + n * (g.width / 2.0 - 0.05);
                signs.push(Sign {
                    a: at - d * 0.3,
                    b: at + d * 0.3,
                    z_lo: 1.3,
                    z_hi: 1.6,
                });
            }
        };
        wall_sign(&galleries[0], 8.0, true);
        wall_sign(&galleries[0], 60.0, false);
        wall_sign(&galleries[0], 150.0, true);
        wall_sign(&galleries[1], 12.0, false);
        wall_sign(&galleries[2], 10.0, false);
        wall_sign(&galleries[2], 120.0, true);
        wall_sign(&galleries[2], 240.0, false);
        // Motion-edge features on the lit entrance walls, every 2.5 m on both sides.
        let mut features = Vec::new();
        let g = &galleries[0];
        let len = polyline_length(&g.centre_line);
        let mut s = 1.0;
        while s < len {
            if let Some((p, d)) = point_along(&g.centre_line, s) {
                for side in [-1.0, 1.0] {
                    features.push(Feature {
                        at: p + d.perp() * (side * (g.width / 2.0 - 0.02)),
                        z_lo: 1.2,
                        z_hi: 2.2,
                    });
                }
            }
            s += 2.5;
        }
        let mut lamps = Vec::new();
        let mut s = 10.0;
        while s < len {
            if let Some((p, _)) = point_along(&g.centre_line, s) {
                lamps.push((p, g.height - 0.2));
            }
            s += 15.0;
        }
        Self {
            ring_centre: c0,
            ring_radius: RING_R,
            ring_width: RING_W,
            ring_height: 4.5,
            galleries,
            walls,
            signs,
            features,
            lamps,
            a,
            b,
            c,
        }
    }

    /// Adds a free-standing reflective board (for the "person passes behind a
    /// sign" scenario) and returns its index.
    pub fn add_sign(&mut self, sign: Sign) -> usize {
        self.signs.push(sign);
        self.signs.len() - 1
    }

    /// The lighting section a floor point belongs to.
    pub fn section_at(&self, p: V2) -> Section {
        if (p - self.ring_centre).norm() <= self.ring_radius + self.ring_width / 2.0 + 0.5 {
            return Section::Roundel;
        }
        let mut best = (f64::INFINITY, Section::Roundel);
        for g in &self.galleries {
            for w in g.centre_line.windows(2) {
                let (d, _) = point_segment(p, w[0], w[1]);
                if d < best.0 {
                    best = (d, g.section);
                }
            }
        }
        best.1
    }

    /// Roof height above a floor point, metres.
    pub fn height_at(&self, p: V2) -> f64 {
        if (p - self.ring_centre).norm() <= self.ring_radius + self.ring_width / 2.0 + 0.5 {
            return self.ring_height;
        }
        let mut best = (f64::INFINITY, 4.0);
        for g in &self.galleries {
            for w in g.centre_line.windows(2) {
                let (d, _) = point_segment(p, w[0], w[1]);
                if d < best.0 {
                    best = (d, g.height);
                }
            }
        }
        best.1
    }

    /// Distance from a floor point to the nearest wall, metres (for clearance checks).
    pub fn wall_clearance(&self, p: V2) -> f64 {
        let mut best = f64::INFINITY;
        for w in &self.walls {
            let d = match w {
                Wall::Segment(a, b) => point_segment(p, *a, *b).0,
                Wall::Circle {
                    centre,
                    radius,
                    gaps,
                } => {
                    let v = p - *centre;
                    let ang = v.angle();
                    if gaps.iter().any(|(g, h)| wrap(ang - g).abs() < *h) {
                        f64::INFINITY
                    } else {
                        (v.norm() - radius).abs()
                    }
                }
            };
            best = best.min(d);
        }
        best
    }

    /// Nearest wall or sign along a horizontal ray from `o` in unit direction `d`,
    /// within `max` metres. Signs are only reported with their height range, so the
    /// caller decides whether a tilted beam passes above or below them; the wall
    /// distance is always the nearest wall (signs do not stop the search).
    pub fn cast(&self, o: V2, d: V2, max: f64) -> RayHits {
        let mut wall = max;
        for w in &self.walls {
            match w {
                Wall::Segment(a, b) => {
                    if let Some(s) = ray_segment(o, d, *a, *b) {
                        wall = wall.min(s);
                    }
                }
                Wall::Circle {
                    centre,
                    radius,
                    gaps,
                } => {
                    if let Some((s0, s1)) = ray_circle(o, d, *centre, *radius) {
                        for s in [s0, s1] {
                            if s > 1e-6 && s < wall {
                                let ang = (o + d * s - *centre).angle();
                                if !gaps.iter().any(|(g, h)| wrap(ang - g).abs() < *h) {
                                    wall = s;
                                }
                            }
                        }
                    }
                }
            }
        }
        let mut sign = None;
        for (i, sg) in self.signs.iter().enumerate() {
            if let Some(s) = ray_segment(o, d, sg.a, sg.b)
                && s < wall
                && sign.is_none_or(|(_, s0)| s < s0)
            {
                sign = Some((i, s));
            }
        }
        RayHits {
            wall: (wall < max).then_some(wall),
            sign,
        }
    }

    /// Bounding box of the whole map (min, max), metres.
    pub fn bounds(&self) -> (V2, V2) {
        let mut lo = V2::new(f64::INFINITY, f64::INFINITY);
        let mut hi = V2::new(f64::NEG_INFINITY, f64::NEG_INFINITY);
        let r = self.ring_radius + self.ring_width;
        for p in self
            .galleries
            .iter()
            .flat_map(|g| g.centre_line.iter().copied())
            .chain([
                self.ring_centre + V2::new(r, r),
                self.ring_centre - V2::new(r, r),
            ])
        {
            lo = V2::new(lo.x.min(p.x), lo.y.min(p.y));
            hi = V2::new(hi.x.max(p.x), hi.y.max(p.y));
        }
        (lo, hi)
    }

    /// Points of the roundel's centre line from angle `from` to `to` (radians,
    /// shortest way), spaced about every 2 degrees.
    pub fn ring_arc(&self, from: f64, to: f64) -> Vec<V2> {
        let span = wrap(to - from);
        let n = ((span.abs() / (TAU / 180.0)).ceil() as usize).max(1);
        (0..=n)
            .map(|i| {
                let a = from + span * i as f64 / n as f64;
                self.ring_centre + V2::from_angle(a) * self.ring_radius
            })
            .collect()
    }
}

/// The 2-D ray-cast result: the nearest wall and the nearest sign before it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayHits {
    /// Distance to the nearest wall, if within range.
    pub wall: Option<f64>,
    /// Nearest sign in front of that wall: (index, distance).
    pub sign: Option<(usize, f64)>,
}

/// The point `s` metres along a polyline and the unit direction there.
pub fn point_along(pts: &[V2], s: f64) -> Option<(V2, V2)> {
    let mut left = s.max(0.0);
    for w in pts.windows(2) {
        let l = w[0].dist(w[1]);
        if left <= l && l > 0.0 {
            let d = (w[1] - w[0]).unit();
            return Some((w[0] + d * left, d));
        }
        left -= l;
    }
    let n = pts.len();
    (n >= 2).then(|| (pts[n - 1], (pts[n - 1] - pts[n - 2]).unit()))
}

/// Angle on the roundel of the entrance, spur and cave junctions, radians.
pub const JUNCTION_ANGLES: [f64; 3] = [PI, FRAC_PI_2, 0.0];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn named_points_and_sections() {
        let m = Mine::standard();
        assert_eq!(m.section_at(m.b + V2::new(2.0, 0.0)), Section::Entrance);
        assert_eq!(m.section_at(m.a), Section::Roundel);
        assert_eq!(m.section_at(m.c), Section::CaveRetreat);
        assert_eq!(m.section_at(V2::new(0.0, -18.0)), Section::Roundel);
        // Points on centre lines are well clear of the walls.
        assert!(m.wall_clearance(m.a) > 2.5);
        assert!(m.wall_clearance(m.c) > 2.0);
        assert!(m.wall_clearance(V2::new(0.0, -18.0)) > 2.9);
    }

    #[test]
    fn rays_inside_a_gallery_hit_its_walls() {
        let m = Mine::standard();
        // In the entrance's first straight (y = 0, width 6): walls 3 m either side.
        let o = V2::new(-40.0, 0.0);
        let up = m.cast(o, V2::new(0.0, 1.0), 100.0);
        let down = m.cast(o, V2::new(0.0, -1.0), 100.0);
        assert!((up.wall.unwrap_or(0.0) - 3.0).abs() < 1e-6, "{up:?}");
        assert!((down.wall.unwrap_or(0.0) - 3.0).abs() < 1e-6);
        // In the roundel, looking at the pillar.
        let r = m.cast(V2::new(0.0, -18.0), V2::new(0.0, 1.0), 100.0);
        assert!((r.wall.unwrap_or(0.0) - 3.0).abs() < 1e-6, "{r:?}");
        // Out of the portal there is nothing.
        let out = m.cast(m.b + V2::new(1.0, 0.0), V2::new(-1.0, 0.0), 100.0);
        assert_eq!(out.wall, None);
    }

    #[test]
    fn signs_sit_on_walls_and_are_seen_in_front_of_them() {
        let m = Mine::standard();
        let (c, z) = m.signs[0].centre();
        assert!(m.wall_clearance(c) < 0.1);
        assert!(z > 1.0 && z < 2.0);
        let o = V2::new(c.x, 0.0);
        let h = m.cast(o, (c - o).unit(), 50.0);
        let (i, s) = h.sign.unwrap_or((99, 0.0));
        assert_eq!(i, 0);
        assert!(s < h.wall.unwrap_or(0.0));
    }
}
