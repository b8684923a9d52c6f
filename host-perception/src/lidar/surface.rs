//! Reflectors that lie on a surface: a sign on a wall or a roof returns from the same
//! plane as the rock around it, while a vest is free-standing (the person's outline
//! ends and the returns beside it come from farther away). Such points are marked, and
//! a cluster made mostly of them is not a person candidate.
//!
//! The test runs along the rows of an organized cloud (ouster-ros clouds are
//! destaggered: neighbouring columns are neighbouring azimuths). For each run of kept
//! points in a row it takes the non-reflective returns a lateral gap beyond both ends
//! (past a person's arms and the stripes' blooming halo) and asks whether the run lies
//! on the straight line between them (a plane seen along one elevation). A free-standing
//! reflector is off that line by its distance from whatever is behind it; a reflector on
//! a roof is off it by only the sagitta of the roof's circle over the chord (1.5 cm for
//! 0.6 m at 3 m).

use super::cloud::CloudLayout;
use super::filter::KeptPoint;

/// Parameters of the surface test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceParams {
    /// Off: no point is marked.
    pub enabled: bool,
    /// Lateral distance skipped beyond each end of a run, metres: a person's arms beside
    /// the stripes (≈ 0.1 m) and the halo of a retro-reflector's bright returns.
    pub gap_m: f32,
    /// Lateral width sampled beyond the gap on each side, metres.
    pub window_m: f32,
    /// A run closer than this to the line between its two sides lies on the surface,
    /// metres: well under the 0.2–0.3 m a vest stands in front of a wall it leans on,
    /// above the sagitta of a roof and the LiDAR's range noise (≈ 1–3 cm).
    pub tolerance_m: f32,
    /// Points within this horizontal distance of the tracked person are never set aside,
    /// metres: the person who holds their arms out, or carries a pipe, beside the
    /// stripes looks like a surface to the test, and must not be lost for it (a walking
    /// person moves 0.15 m a scan).
    pub track_gate_m: f32,
}

impl Default for SurfaceParams {
    fn default() -> Self {
        Self {
            enabled: true,
            gap_m: 0.25,
            window_m: 0.25,
            tolerance_m: 0.08,
            track_gate_m: 0.8,
        }
    }
}

/// Kept points closer together than this many columns in a row form one run.
const RUN_HOLE: usize = 2;
/// Fewest valid returns a side must offer.
const MIN_SIDE: usize = 2;

/// Marks the kept points (`on_surface`) whose run in their row lies on the line between
/// the non-reflective returns on either side. `kept` holds the points of `data` with
/// their indices, in row-major order, as [`super::filter::filter`] leaves them;
/// `filter` gives the value at and above which a point is reflective (`threshold`) and
/// the nearest range a side return may have (nearer ones are the robot's own body). An
/// unorganized cloud (one row) is left unmarked. Returns the points marked.
pub fn mark(
    layout: &CloudLayout,
    data: &[u8],
    params: &SurfaceParams,
    filter: (f32, f32),
    kept: &mut [KeptPoint],
) -> u32 {
    if !params.enabled || layout.height < 2 || layout.width < 8 {
        return 0;
    }
    let mut marked = 0;
    let mut start = 0;
    while start < kept.len() {
        let end = run_end(kept, start, layout.width);
        if on_surface(layout, data, params, filter, &kept[start..end]) {
            for p in &mut kept[start..end] {
                p.on_surface = true;
            }
            marked += (end - start) as u32;
        }
        start = end;
    }
    marked
}

/// The end (exclusive) of the run that starts at `start`: the same row, columns at most
/// [`RUN_HOLE`] apart.
fn run_end(kept: &[KeptPoint], start: usize, width: usize) -> usize {
    let row = kept[start].index as usize / width;
    let mut end = start + 1;
    while end < kept.len() {
        let (prev, next) = (kept[end - 1].index as usize, kept[end].index as usize);
        if next / width != row || next - prev > RUN_HOLE {
            break;
        }
        end += 1;
    }
    end
}

/// Whether one run lies on the line between its two sides.
fn on_surface(
    layout: &CloudLayout,
    data: &[u8],
    params: &SurfaceParams,
    filter: (f32, f32),
    run: &[KeptPoint],
) -> bool {
    let (Some(first), Some(last)) = (run.first(), run.last()) else {
        return false;
    };
    let n = run.len() as f32;
    let mut m = [0f32; 3];
    for p in run {
        for (a, v) in m.iter_mut().zip(p.p) {
            *a += v / n;
        }
    }
    let w = layout.width;
    let horizontal = m[0].hypot(m[1]).max(0.1);
    // Columns per metre at the run's distance.
    let per_m = w as f32 / (core::f32::consts::TAU * horizontal);
    let gap = ((params.gap_m * per_m).ceil() as usize).clamp(1, w / 8);
    let width = ((params.window_m * per_m).ceil() as usize).clamp(1, w / 8);
    let row = first.index as usize / w;
    let (c0, c1) = (first.index as usize % w, last.index as usize % w);
    let side = |from: usize, step: isize| {
        let cols = (0..width).map(move |k| {
            let off = (gap + k) as isize * step;
            (from as isize + off).rem_euclid(w as isize) as usize
        });
        side_mean(layout, data, filter, row, cols)
    };
    let (Some(l), Some(r)) = (side(c0, -1), side(c1, 1)) else {
        return false;
    };
    distance_to_segment(m, l, r).is_some_and(|d| d <= params.tolerance_m)
}

/// Mean of the valid non-reflective returns of `row` at `cols` beyond `min_range`, if
/// at least [`MIN_SIDE`] of them are.
fn side_mean(
    layout: &CloudLayout,
    data: &[u8],
    (threshold, min_range): (f32, f32),
    row: usize,
    cols: impl Iterator<Item = usize>,
) -> Option<[f32; 3]> {
    let (mut sum, mut n) = ([0f32; 3], 0usize);
    for col in cols {
        let at = row * layout.row_step + col * layout.point_step;
        let Some(b) = data.get(at..at + layout.point_step) else {
            continue;
        };
        let p = [layout.x.read(b), layout.y.read(b), layout.z.read(b)];
        let v = layout.value.read(b);
        let finite = p.iter().all(|c| c.is_finite()) && v.is_finite();
        let near = p[0] * p[0] + p[1] * p[1] + p[2] * p[2] < min_range * min_range;
        if !finite || v >= threshold || p == [0.0; 3] || near {
            continue;
        }
        for (s, c) in sum.iter_mut().zip(p) {
            *s += c;
        }
        n += 1;
    }
    (n >= MIN_SIDE).then(|| sum.map(|s| s / n as f32))
}

/// Distance from `m` to the line through `a` and `b`, when `m` projects between them
/// (a run outside its sides is not on their surface).
fn distance_to_segment(m: [f32; 3], a: [f32; 3], b: [f32; 3]) -> Option<f32> {
    let ab = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    let am = [m[0] - a[0], m[1] - a[1], m[2] - a[2]];
    let len2 = ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2];
    if len2.is_nan() || len2 <= 1e-6 {
        return None;
    }
    let t = (ab[0] * am[0] + ab[1] * am[1] + ab[2] * am[2]) / len2;
    if !(0.0..=1.0).contains(&t) {
        return None;
    }
    let foot = [a[0] + ab[0] * t, a[1] + ab[1] * t, a[2] + ab[2] * t];
    let d = [m[0] - foot[0], m[1] - foot[1], m[2] - foot[2]];
    Some((d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::lidar::cloud::{OUSTER_POINT_STEP, OusterPoint, ouster_fields};
    use crate::lidar::filter::{FilterParams, filter};
    use crate::ros::{Header, PointCloud2};
    use std::borrow::Cow;

    const ROWS: usize = 32;
    const COLS: usize = 1024;

    /// What a beam can hit: the nearest of these wins.
    enum Thing {
        /// The vertical wall `x = at`, reflective where `|y - y0| <= half` and
        /// `z` in `zs`.
        Wall {
            at: f32,
            sign: Option<(f32, f32, (f32, f32))>,
        },
        /// The roof `z = at`, reflective within `half` of (x0, y0).
        Roof {
            at: f32,
            sign: Option<(f32, f32, f32)>,
        },
        /// A person: a vertical cylinder (centre, radius, height) with reflective bands
        /// at heights `bands` on its front half.
        Person {
            c: [f32; 2],
            r: f32,
            bands: (f32, f32),
        },
        /// Arms held out either side of the person: non-reflective boards `x = at`,
        /// `inner <= |y| <= outer`, at heights `zs`.
        Arms {
            at: f32,
            inner: f32,
            outer: f32,
            zs: (f32, f32),
        },
    }

    /// One hit: range and reflectivity.
    fn cast(scene: &[Thing], d: [f32; 3]) -> Option<(f32, u16)> {
        let mut best: Option<(f32, u16)> = None;
        let mut take = |s: f32, refl: u16| {
            if s > 0.05 && best.is_none_or(|b| s < b.0) {
                best = Some((s, refl));
            }
        };
        for t in scene {
            match *t {
                Thing::Wall { at, sign } => {
                    if d[0] > 1e-6 {
                        let s = at / d[0];
                        let (y, z) = (s * d[1], s * d[2]);
                        let lit = sign.is_some_and(|(y0, half, (z0, z1))| {
                            (y - y0).abs() <= half && (z0..=z1).contains(&z)
                        });
                        take(s, if lit { 250 } else { 20 });
                    }
                }
                Thing::Roof { at, sign } => {
                    if d[2] > 1e-6 {
                        let s = at / d[2];
                        let (x, y) = (s * d[0], s * d[1]);
                        let lit = sign.is_some_and(|(x0, y0, half)| {
                            (x - x0).abs() <= half && (y - y0).abs() <= half
                        });
                        take(s, if lit { 250 } else { 20 });
                    }
                }
                Thing::Arms {
                    at,
                    inner,
                    outer,
                    zs,
                } => {
                    if d[0] > 1e-6 {
                        let s = at / d[0];
                        let (y, z) = (s * d[1], s * d[2]);
                        if (inner..=outer).contains(&y.abs()) && (zs.0..=zs.1).contains(&z) {
                            take(s, 15);
                        }
                    }
                }
                Thing::Person { c, r, bands } => {
                    let h = (d[0] * d[0] + d[1] * d[1]).sqrt();
                    let (ux, uy) = (d[0] / h, d[1] / h);
                    let b = ux * c[0] + uy * c[1];
                    let disc = b * b - (c[0] * c[0] + c[1] * c[1] - r * r);
                    if disc >= 0.0 {
                        let sh = b - disc.sqrt();
                        let z = sh * d[2] / h;
                        if (0.0..=1.8).contains(&z) {
                            let lit = (bands.0..=bands.1).contains(&z);
                            take(sh / h, if lit { 250 } else { 15 });
                        }
                    }
                }
            }
        }
        best
    }

    /// An organized 32 × 1024 cloud of `scene` seen from (0, 0, 0).
    fn render(scene: &[Thing]) -> PointCloud2<'static> {
        let mut data = Vec::new();
        for row in 0..ROWS {
            let el = (-22.5 + 45.0 * row as f32 / (ROWS - 1) as f32).to_radians();
            for col in 0..COLS {
                let az = core::f32::consts::TAU * col as f32 / COLS as f32;
                let d = [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()];
                let p = match cast(scene, d) {
                    Some((s, refl)) => OusterPoint {
                        xyz: [s * d[0], s * d[1], s * d[2]],
                        reflectivity: refl,
                        range_mm: (s * 1000.0) as u32,
                        ..Default::default()
                    },
                    None => OusterPoint::default(),
                };
                p.write_le(&mut data);
            }
        }
        PointCloud2 {
            header: Header::new(0, "os_sensor"),
            height: ROWS as u32,
            width: COLS as u32,
            fields: ouster_fields(),
            is_bigendian: false,
            point_step: OUSTER_POINT_STEP,
            row_step: OUSTER_POINT_STEP * COLS as u32,
            data: Cow::Owned(data),
            is_dense: false,
        }
    }

    /// (kept points, marked) of a scene.
    fn marked(scene: &[Thing]) -> (usize, u32) {
        let c = render(scene);
        let l = CloudLayout::of(&c, "reflectivity").unwrap();
        let mut kept = Vec::new();
        let (_, threshold) = filter(&l, &c.data, &FilterParams::default(), &mut kept);
        let n = mark(
            &l,
            &c.data,
            &SurfaceParams::default(),
            (threshold, 0.3),
            &mut kept,
        );
        assert_eq!(n as usize, kept.iter().filter(|p| p.on_surface).count());
        (kept.len(), n)
    }

    fn sign_on_wall(at: f32) -> Thing {
        Thing::Wall {
            at,
            sign: Some((1.5, 0.2, (-0.3, 0.3))),
        }
    }

    fn person(x: f32) -> Thing {
        Thing::Person {
            c: [x, 0.0],
            r: 0.2,
            bands: (-0.4, 0.2),
        }
    }

    #[test]
    fn a_sign_on_a_wall_is_on_the_surface() {
        for at in [2.5, 4.0, 7.0] {
            let (kept, n) = marked(&[sign_on_wall(at)]);
            assert!(kept >= 4, "wall at {at}: {kept} kept");
            assert!(
                n as usize * 10 >= kept * 9,
                "wall at {at}: {n} of {kept} marked"
            );
        }
    }

    #[test]
    fn a_sign_on_the_roof_is_on_the_surface() {
        let roof = Thing::Roof {
            at: 1.5,
            sign: Some((4.0, 0.0, 0.4)),
        };
        let (kept, n) = marked(&[roof]);
        assert!(kept >= 4, "{kept} kept");
        assert!(n as usize * 10 >= kept * 9, "{n} of {kept} marked");
    }

    #[test]
    fn a_vest_in_the_open_or_before_a_wall_is_free_standing() {
        let wall = |at| Thing::Wall { at, sign: None };
        // In the open; 1 m before a wall; leaning on it (the chest 0.25 m before it).
        for scene in [
            vec![person(3.0)],
            vec![person(3.0), wall(4.0)],
            vec![person(3.0), wall(3.05)],
        ] {
            let (kept, n) = marked(&scene);
            assert!(kept >= 4, "{kept} kept");
            assert_eq!(n, 0, "{n} of {kept} marked");
        }
        // Beside a sign on the wall behind: the vest stays free, the sign is on the wall.
        let (kept, n) = marked(&[person(3.0), sign_on_wall(5.0)]);
        let (vest, _) = marked(&[person(3.0)]);
        assert_eq!(
            n as usize,
            kept - vest,
            "{n} marked of {kept} ({vest} vest)"
        );
    }

    #[test]
    fn arms_held_out_beside_the_stripes_look_like_a_surface() {
        // Why the fusion node never sets aside points near the tracked person
        // (`track_gate_m`): arms (or a carried pipe) level with the stripes, 0.7 m to
        // either side, at the stripes' depth, pass the test on the stripes' rows.
        let arms = Thing::Arms {
            at: 2.85,
            inner: 0.2,
            outer: 0.8,
            zs: (-0.4, 0.2),
        };
        let (kept, n) = marked(&[person(3.0), arms]);
        assert!(kept >= 4 && n > 0, "{n} of {kept} marked");
    }

    #[test]
    fn an_unorganized_cloud_is_left_unmarked() {
        let mut c = render(&[sign_on_wall(3.0)]);
        c.width *= c.height;
        c.height = 1;
        c.row_step = c.width * c.point_step;
        let l = CloudLayout::of(&c, "reflectivity").unwrap();
        let mut kept = Vec::new();
        let (_, t) = filter(&l, &c.data, &FilterParams::default(), &mut kept);
        assert!(!kept.is_empty());
        assert_eq!(
            mark(&l, &c.data, &SurfaceParams::default(), (t, 0.3), &mut kept),
            0
        );
    }
}
