//! K-means on the kept points with a forced cluster count (the paper's `m = n + 1`),
//! seeded by k-means++ from a fixed seed so that the same scan always gives the same
//! clusters.
//!
//! Time bound: seeding is `O(m·N)`, each Lloyd iteration `O(m·N)`, and at most
//! `max_iter` iterations run (the loop also stops when no assignment changes). A
//! cluster left empty is re-seeded at the point farthest from its centroid.

use super::Cluster;
use super::filter::KeptPoint;

/// Parameters of K-means.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct KMeansParams {
    /// Seed of the k-means++ draw (fixed: replay is exact).
    pub seed: u64,
    /// The most Lloyd iterations per scan.
    pub max_iter: u32,
}

impl Default for KMeansParams {
    fn default() -> Self {
        Self {
            seed: 0x5eed_1da7,
            max_iter: 25,
        }
    }
}

/// SplitMix64: a tiny, well-mixed generator; passed a seed, never read from a clock.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator from its seed.
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// A uniform draw in [0, 1).
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
}

/// Reusable storage for K-means.
#[derive(Debug, Clone, Default)]
pub struct KMeans {
    centres: Vec<[f32; 3]>,
    assign: Vec<u32>,
    d2: Vec<f32>,
    sums: Vec<[f64; 3]>,
    counts: Vec<u32>,
    acc: Vec<[f64; 4]>,
}

fn dist2(a: [f32; 3], b: [f32; 3]) -> f32 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
}

impl KMeans {
    /// Clusters `points` into `m` clusters (fewer when there are fewer distinct
    /// points), appending the non-empty ones to `out`; returns the iterations run.
    pub fn run(
        &mut self,
        points: &[KeptPoint],
        m: usize,
        params: &KMeansParams,
        out: &mut Vec<Cluster>,
    ) -> u32 {
        let n = points.len();
        let m = m.min(n);
        if m == 0 {
            return 0;
        }
        self.seed(points, m, params.seed);
        self.assign.clear();
        self.assign.resize(n, u32::MAX);
        let mut iters = 0;
        while iters < params.max_iter {
            iters += 1;
            let mut changed = false;
            for (i, p) in points.iter().enumerate() {
                let mut best = (0u32, f32::INFINITY);
                for (j, c) in self.centres.iter().enumerate() {
                    let d = dist2(p.p, *c);
                    if d < best.1 {
                        best = (j as u32, d);
                    }
                }
                self.d2[i] = best.1;
                if self.assign[i] != best.0 {
                    self.assign[i] = best.0;
                    changed = true;
                }
            }
            self.update_centres(points);
            if !changed {
                break;
            }
        }
        super::collect_clusters(points, &self.assign, m, &mut self.acc, out);
        iters
    }

    fn seed(&mut self, points: &[KeptPoint], m: usize, seed: u64) {
        let mut rng = SplitMix64::new(seed);
        let n = points.len();
        self.centres.clear();
        let first = (rng.next_u64() % n as u64) as usize;
        self.centres.push(points[first].p);
        self.d2.clear();
        self.d2
            .extend(points.iter().map(|p| dist2(p.p, points[first].p)));
        while self.centres.len() < m {
            let total: f64 = self.d2.iter().map(|&d| f64::from(d)).sum();
            if total <= 0.0 {
                // Every point coincides with a centre: no further distinct centre exists.
                break;
            }
            let mut target = rng.next_f64() * total;
            let mut pick = n - 1;
            for (i, &d) in self.d2.iter().enumerate() {
                target -= f64::from(d);
                if target < 0.0 {
                    pick = i;
                    break;
                }
            }
            let c = points[pick].p;
            self.centres.push(c);
            for (d, p) in self.d2.iter_mut().zip(points) {
                *d = d.min(dist2(p.p, c));
            }
        }
    }

    fn update_centres(&mut self, points: &[KeptPoint]) {
        let m = self.centres.len();
        self.sums.clear();
        self.sums.resize(m, [0.0; 3]);
        self.counts.clear();
        self.counts.resize(m, 0);
        for (p, &a) in points.iter().zip(&self.assign) {
            let s = &mut self.sums[a as usize];
            s[0] += f64::from(p.p[0]);
            s[1] += f64::from(p.p[1]);
            s[2] += f64::from(p.p[2]);
            self.counts[a as usize] += 1;
        }
        for j in 0..m {
            if self.counts[j] > 0 {
                let k = 1.0 / f64::from(self.counts[j]);
                let s = self.sums[j];
                self.centres[j] = [(s[0] * k) as f32, (s[1] * k) as f32, (s[2] * k) as f32];
            } else {
                // Empty cluster: move it to the point worst served by its centre.
                let far = self
                    .d2
                    .iter()
                    .enumerate()
                    .fold(
                        (0usize, -1.0f32),
                        |b, (i, &d)| if d > b.1 { (i, d) } else { b },
                    );
                self.centres[j] = points[far.0].p;
                self.d2[far.0] = 0.0;
            }
        }
    }
}
