//! Frequency-aware 8-connectivity clustering of the pixels locked in one window.
//!
//! Two locked pixels join when they touch (8-connectivity) and their periods agree within
//! [`ClusterConfig::tolerance`], so two reflectors blinking at 10 and 20 Hz side by side
//! stay two clusters. A cluster's centroid is the mean of its pixels' coordinates
//! (the unweighted mean: the sum of coordinates divided by the pixel count).

use subtrack_core::ImageCentroid;

use super::filter::PERIOD_UNIT_US;

/// Clusters kept per window; more are counted in [`ClusterStats::dropped`].
pub const MAX_CLUSTERS: usize = 256;

/// Settings of the clustering.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClusterConfig {
    /// Relative period difference allowed between neighbours.
    pub tolerance: f32,
    /// Fewest pixels a cluster needs.
    pub min_pixels: u32,
}

impl Default for ClusterConfig {
    fn default() -> Self {
        Self {
            tolerance: 0.1,
            min_pixels: 4,
        }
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
    min_pixels: u32,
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
            min_pixels: c.min_pixels.max(1),
            clusters: Vec::with_capacity(MAX_CLUSTERS),
            stats: ClusterStats::default(),
        }
    }

    /// Clusters the `active` pixels (those listed as locked in the current window) of
    /// `px` into `self.clusters`. `t_end` and `window_us` locate the window, to rebuild
    /// full pulse times.
    pub fn run<P: PixelStates>(&mut self, px: &P, active: &[u32], t_end: u64, window_us: u64) {
        self.clusters.clear();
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
            if n < self.min_pixels {
                self.stats.too_small += 1;
                continue;
            }
            if self.clusters.len() == MAX_CLUSTERS {
                self.stats.dropped += 1;
                continue;
            }
            self.stats.clusters += 1;
            self.clusters.push(EventCluster {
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
        self.clusters
            .sort_by(|a, b| b.pixels.cmp(&a.pixels).then(a.u.total_cmp(&b.u)));
    }
}
