//! Frequency-aware 8-connectivity clustering of the pixels locked in one window.
//!
//! Two locked pixels join when they touch (8-connectivity) and their periods agree within
//! [`ClusterConfig::tolerance`], so two reflectors blinking at 10 and 20 Hz side by side
//! stay two clusters. A cluster's centroid is the mean of its pixels' coordinates
//! (the unweighted mean: the sum of coordinates divided by the pixel count).
//!
//! A spinning LiDAR lights a reflector column by column, so one vest or sign seen by the
//! camera is a row of narrow stripes, one per LiDAR column, a few pixels apart. With
//! [`ClusterConfig::join`] set, the fragments of one blinking patch (frequencies within
//! the tolerance, boxes within [`JoinConfig::near_px`] of each other, or side by side
//! within [`JoinConfig::column_px`] with overlapping rows) are joined into one cluster
//! before `min_pixels` and before any capacity limit applies.

use subtrack_core::ImageCentroid;

use super::filter::PERIOD_UNIT_US;

/// Clusters kept per window; more are counted in [`ClusterStats::dropped`].
pub const MAX_CLUSTERS: usize = 256;

/// Settings of the clustering.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClusterConfig {
    /// Relative period difference allowed between neighbours.
    pub tolerance: f32,
    /// Fewest pixels a cluster needs (counted after fragments are joined).
    pub min_pixels: u32,
    /// How fragments of one blinking patch are joined; `None` keeps the 8-connected
    /// components as they are.
    pub join: Option<JoinConfig>,
}

impl Default for ClusterConfig {
    fn default() -> Self {
        Self {
            tolerance: 0.1,
            min_pixels: 4,
            join: None,
        }
    }
}

/// When two fragments with agreeing frequencies are one patch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct JoinConfig {
    /// Boxes at most this many pixels apart along both axes join (0: touching only).
    pub near_px: u16,
    /// Boxes whose rows overlap and that are at most this many pixels apart along the
    /// rows join: the LiDAR's column spacing as the camera sees it, plus `near_px`.
    pub column_px: u16,
}

impl JoinConfig {
    /// Pixels between two fragments of one patch, besides the column spacing.
    pub const NEAR_PX: u16 = 3;

    /// The joining for a LiDAR of `columns` columns per revolution seen through a lens of
    /// `fx` pixels: one column step, `fx · tan(2π / columns)` pixels, rounded up, plus
    /// [`JoinConfig::NEAR_PX`] (10 + 3 px at 512 columns and fx = 823 px).
    pub fn for_lidar(columns: u32, fx: f32) -> Self {
        let step = f64::from(fx) * (std::f64::consts::TAU / f64::from(columns.max(1))).tan();
        let step = step.ceil().clamp(0.0, 1000.0) as u16;
        Self {
            near_px: Self::NEAR_PX,
            column_px: step + Self::NEAR_PX,
        }
    }

    /// Whether boxes `a` and `b` (inclusive, (x0, y0, x1, y1)) are fragments of one patch.
    fn joins(&self, a: (u16, u16, u16, u16), b: (u16, u16, u16, u16)) -> bool {
        // Empty pixels between the boxes along each axis (negative: they overlap).
        let gap =
            |a0: u16, a1: u16, b0: u16, b1: u16| i32::from(a0.max(b0)) - i32::from(a1.min(b1)) - 1;
        let gx = gap(a.0, a.2, b.0, b.2);
        let gy = gap(a.1, a.3, b.1, b.3);
        let near = i32::from(self.near_px);
        (gx <= near && gy <= near) || (gy < 0 && gx <= i32::from(self.column_px))
    }
}

/// One cluster of locked pixels in one window.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EventCluster {
    /// Mean column of the cluster's pixels.
    pub u: f32,
    /// Mean row of the cluster's pixels.
    pub v: f32,
    /// Mean blink frequency of its pixels (Hz).
    pub freq_hz: f32,
    /// Distinct pixels.
    pub pixels: u32,
    /// Events on those pixels in the window (each pixel's count saturates at 255).
    pub events: u32,
    /// Bounding box, inclusive: (x_min, y_min, x_max, y_max).
    pub bbox: (u16, u16, u16, u16),
    /// Earliest pulse start among its pixels in the window (us).
    pub t_first: u64,
    /// Latest pulse start among its pixels in the window (us).
    pub t_last: u64,
}

impl EventCluster {
    /// The cluster as the fusion stage takes it.
    pub fn centroid(&self) -> ImageCentroid {
        ImageCentroid {
            u: self.u,
            v: self.v,
            freq_hz: self.freq_hz,
            pixels: self.pixels,
            events: self.events,
        }
    }
}

/// Counts over the life of a clusterer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ClusterStats {
    /// Clusters emitted.
    pub clusters: u64,
    /// Groups of locked pixels smaller than `min_pixels`, dropped.
    pub too_small: u64,
    /// Clusters beyond [`MAX_CLUSTERS`] in one window, dropped.
    pub dropped: u64,
    /// Fragments joined into another (each join counted once).
    pub joined: u64,
}

/// What the clustering reads of the filter's per-pixel state, for pixel index
/// `y * width + x` in the window being closed.
pub(crate) trait PixelStates {
    /// Listed as locked in this window and still locked (an index outside is not).
    fn usable(&self, i: usize) -> bool;
    /// The locked period in [`PERIOD_UNIT_US`] (see `filter::Pixel::locked_period`).
    fn locked_period(&self, i: usize) -> u32;
    /// Events of the pixel in this window (saturating at 255).
    fn count(&self, i: usize) -> u32;
    /// Start of the last pulse per polarity (us, wrapping).
    fn pulses(&self, i: usize) -> [u32; 2];
}

/// Workspace of the clustering, sized by the sensor at set-up.
#[derive(Debug, Clone)]
pub(crate) struct Clusterer {
    width: usize,
    height: usize,
    label: Vec<bool>,
    stack: Vec<u32>,
    tol_q10: u32,
    tolerance: f32,
    min_pixels: u32,
    join: Option<JoinConfig>,
    /// Every 8-connected component of the window, before joining and the limits.
    parts: Vec<EventCluster>,
    /// Union-find parents over `parts`.
    parent: Vec<u32>,
    /// Indices of `parts` sorted by their first column.
    order: Vec<u32>,
    pub clusters: Vec<EventCluster>,
    pub stats: ClusterStats,
}

impl Clusterer {
    pub fn new(width: u16, height: u16, c: &ClusterConfig) -> Self {
        let n = usize::from(width) * usize::from(height);
        Self {
            width: usize::from(width),
            height: usize::from(height),
            label: vec![false; n],
            stack: Vec::with_capacity(n),
            tol_q10: (c.tolerance.clamp(0.0, 1.0) * 1024.0) as u32,
            tolerance: c.tolerance.clamp(0.0, 1.0),
            min_pixels: c.min_pixels.max(1),
            join: c.join,
            parts: Vec::with_capacity(4 * MAX_CLUSTERS),
            parent: Vec::with_capacity(4 * MAX_CLUSTERS),
            order: Vec::with_capacity(4 * MAX_CLUSTERS),
            clusters: Vec::with_capacity(MAX_CLUSTERS),
            stats: ClusterStats::default(),
        }
    }

    /// Clusters the `active` pixels (those listed as locked in the current window) of
    /// `px` into `self.clusters`. `t_end` and `window_us` locate the window, to rebuild
    /// full pulse times.
    pub fn run<P: PixelStates>(&mut self, px: &P, active: &[u32], t_end: u64, window_us: u64) {
        self.clusters.clear();
        self.parts.clear();
        let (w, h) = (self.width, self.height);
        for &seed in active {
            let s = seed as usize;
            if self.label[s] || !px.usable(s) {
                continue;
            }
            self.label[s] = true;
            self.stack.clear();
            self.stack.push(seed);
            let (mut n, mut sx, mut sy, mut ev, mut sf) = (0u32, 0u64, 0u64, 0u32, 0f64);
            let (mut x0, mut y0, mut x1, mut y1) = (u16::MAX, u16::MAX, 0u16, 0u16);
            let (mut tf, mut tl) = (u64::MAX, 0u64);
            while let Some(i) = self.stack.pop() {
                let i = i as usize;
                let per = px.locked_period(i);
                let (x, y) = (i % w, i / w);
                n += 1;
                sx += x as u64;
                sy += y as u64;
                ev += px.count(i);
                sf += 1e6 / f64::from(per * PERIOD_UNIT_US);
                x0 = x0.min(x as u16);
                x1 = x1.max(x as u16);
                y0 = y0.min(y as u16);
                y1 = y1.max(y as u16);
                for pt in px.pulses(i) {
                    // Only pulses inside this window (the other polarity's last pulse may
                    // be older).
                    let age = u64::from((t_end as u32).wrapping_sub(pt));
                    if age >= 1 && age <= window_us {
                        tf = tf.min(t_end - age);
                        tl = tl.max(t_end - age);
                    }
                }
                let tol = (per * self.tol_q10) >> 10;
                for dy in [-1isize, 0, 1] {
                    let ny = y as isize + dy;
                    if ny < 0 || ny >= h as isize {
                        continue;
                    }
                    for dx in [-1isize, 0, 1] {
                        let nx = x as isize + dx;
                        if (dx == 0 && dy == 0) || nx < 0 || nx >= w as isize {
                            continue;
                        }
                        let j = ny as usize * w + nx as usize;
                        if self.label[j] {
                            continue;
                        }
                        if !px.usable(j) || px.locked_period(j).abs_diff(per) > tol {
                            continue;
                        }
                        self.label[j] = true;
                        self.stack.push(j as u32);
                    }
                }
            }
            self.parts.push(EventCluster {
                u: (sx as f64 / f64::from(n)) as f32,
                v: (sy as f64 / f64::from(n)) as f32,
                freq_hz: (sf / f64::from(n)) as f32,
                pixels: n,
                events: ev,
                bbox: (x0, y0, x1, y1),
                t_first: if tf == u64::MAX { t_end } else { tf },
                t_last: if tf == u64::MAX { t_end } else { tl },
            });
        }
        // Every labelled pixel is in `active` or a neighbour reached from it, and every
        // reached pixel was listed in this window, so clearing the active ones clears all.
        for &a in active {
            if let Some(l) = self.label.get_mut(a as usize) {
                *l = false;
            }
        }
        if let Some(j) = self.join {
            self.join_parts(j);
        }
        for c in &self.parts {
            if c.pixels == 0 {
                continue; // joined into another part
            }
            if c.pixels < self.min_pixels {
                self.stats.too_small += 1;
            } else if self.clusters.len() == MAX_CLUSTERS {
                self.stats.dropped += 1;
            } else {
                self.stats.clusters += 1;
                self.clusters.push(*c);
            }
        }
        self.clusters
            .sort_by(|a, b| b.pixels.cmp(&a.pixels).then(a.u.total_cmp(&b.u)));
    }

    /// Joins the fragments in `self.parts`: each joined part is merged into its group's
    /// first part and left with 0 pixels. A sweep over the parts sorted by first column
    /// compares only parts within `column_px` of each other along the rows.
    fn join_parts(&mut self, j: JoinConfig) {
        let n = self.parts.len();
        self.parent.clear();
        self.parent.extend(0..n as u32);
        self.order.clear();
        self.order.extend(0..n as u32);
        let parts = &self.parts;
        self.order.sort_by_key(|&i| parts[i as usize].bbox.0);
        let reach = i32::from(j.column_px.max(j.near_px)) + 1;
        for a in 0..n {
            let ia = self.order[a] as usize;
            let ba = self.parts[ia].bbox;
            for b in a + 1..n {
                let ib = self.order[b] as usize;
                let bb = self.parts[ib].bbox;
                if i32::from(bb.0) - i32::from(ba.2) > reach {
                    break;
                }
                let (fa, fb) = (self.parts[ia].freq_hz, self.parts[ib].freq_hz);
                if (fa - fb).abs() <= self.tolerance * fa.max(fb) && j.joins(ba, bb) {
                    let (ra, rb) = (find(&mut self.parent, ia), find(&mut self.parent, ib));
                    if ra != rb {
                        self.parent[ra.max(rb)] = ra.min(rb) as u32;
                    }
                }
            }
        }
        for i in 0..n {
            let r = find(&mut self.parent, i);
            if r != i {
                let c = std::mem::take(&mut self.parts[i]);
                merge(&mut self.parts[r], &c);
                self.stats.joined += 1;
            }
        }
    }
}

/// The root of `i` in the union-find `parent`, compressing the path on the way.
fn find(parent: &mut [u32], i: usize) -> usize {
    let mut r = i;
    while parent[r] as usize != r {
        r = parent[r] as usize;
    }
    let mut k = i;
    while parent[k] as usize != r {
        let next = parent[k] as usize;
        parent[k] = r as u32;
        k = next;
    }
    r
}

/// Adds cluster `b` to `a`: pixel-weighted centroid and frequency, sums, box and times.
fn merge(a: &mut EventCluster, b: &EventCluster) {
    let (na, nb) = (f64::from(a.pixels), f64::from(b.pixels));
    let n = (na + nb).max(1.0);
    let mean = |x: f32, y: f32| ((f64::from(x) * na + f64::from(y) * nb) / n) as f32;
    a.u = mean(a.u, b.u);
    a.v = mean(a.v, b.v);
    a.freq_hz = mean(a.freq_hz, b.freq_hz);
    a.pixels += b.pixels;
    a.events += b.events;
    a.bbox = (
        a.bbox.0.min(b.bbox.0),
        a.bbox.1.min(b.bbox.1),
        a.bbox.2.max(b.bbox.2),
        a.bbox.3.max(b.bbox.3),
    );
    a.t_first = a.t_first.min(b.t_first);
    a.t_last = a.t_last.max(b.t_last);
}
