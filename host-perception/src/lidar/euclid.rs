//! Euclidean (radius) clustering: points closer than `radius` to each other are linked,
//! and each connected group of at least `min_points` is a cluster. Unlike K-means it
//! needs no cluster count, so one vest is one cluster however many bands it has.
//!
//! Points are binned into a grid of `radius`-sized cells (sorted keys, no hashing, so
//! the result is deterministic); each occupied cell looks up its 26 neighbours once
//! (binary search over the occupied cells), each pair of points in neighbouring cells
//! is compared once, and groups are joined with a union–find. Cost
//! `O(N log N + C·27·log C + N·k)` for `C` occupied cells and `k` points per
//! neighbourhood.

use super::Cluster;
use super::filter::KeptPoint;

/// Parameters of the radius clustering.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EuclidParams {
    /// Link distance, metres: larger than the gap between a vest's bands, smaller
    /// than the distance between two people or a person and a sign.
    pub radius: f32,
    /// Groups with fewer points are dropped as noise.
    pub min_points: u32,
}

impl Default for EuclidParams {
    fn default() -> Self {
        Self {
            radius: 0.3,
            min_points: 3,
        }
    }
}

/// Reusable storage for the radius clustering.
#[derive(Debug, Clone, Default)]
pub struct Euclid {
    keyed: Vec<(u64, u32)>,
    cells: Vec<(u64, [i64; 3], u32, u32)>,
    parent: Vec<u32>,
    label: Vec<u32>,
    roots: Vec<u32>,
    root_label: Vec<u32>,
    acc: Vec<[f64; 4]>,
}

const BIAS: i64 = 1 << 20;

fn cell_key(c: [i64; 3]) -> u64 {
    let f = |v: i64| ((v + BIAS).clamp(0, (1 << 21) - 1)) as u64;
    (f(c[0]) << 42) | (f(c[1]) << 21) | f(c[2])
}

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let g = parent[parent[i as usize] as usize];
        parent[i as usize] = g;
        i = g;
    }
    i
}

impl Euclid {
    /// Clusters `points`, appending clusters of at least `min_points` to `out`.
    pub fn run(&mut self, points: &[KeptPoint], params: &EuclidParams, out: &mut Vec<Cluster>) {
        let n = points.len();
        if n == 0 || params.radius.is_nan() || params.radius <= 0.0 {
            return;
        }
        let inv = 1.0 / params.radius;
        let cell = |p: [f32; 3]| {
            [
                (p[0] * inv).floor() as i64,
                (p[1] * inv).floor() as i64,
                (p[2] * inv).floor() as i64,
            ]
        };
        self.keyed.clear();
        self.keyed.extend(
            points
                .iter()
                .enumerate()
                .map(|(i, p)| (cell_key(cell(p.p)), i as u32)),
        );
        self.keyed.sort_unstable();
        self.parent.clear();
        self.parent.extend(0..n as u32);
        // Occupied cells: key, coordinates and the range of their points in `keyed`.
        self.cells.clear();
        let mut i = 0;
        while i < n {
            let key = self.keyed[i].0;
            let mut j = i + 1;
            while j < n && self.keyed[j].0 == key {
                j += 1;
            }
            let c = cell(points[self.keyed[i].1 as usize].p);
            self.cells.push((key, c, i as u32, j as u32));
            i = j;
        }
        let r2 = params.radius * params.radius;
        for a in 0..self.cells.len() {
            let (_, ca, a0, a1) = self.cells[a];
            for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        let key = cell_key([ca[0] + dx, ca[1] + dy, ca[2] + dz]);
                        let Ok(b) = self.cells.binary_search_by_key(&key, |c| c.0) else {
                            continue;
                        };
                        // Each pair of cells once (and each pair of points in a cell once).
                        if b < a {
                            continue;
                        }
                        let (_, _, b0, b1) = self.cells[b];
                        for pa in a0..a1 {
                            let i = self.keyed[pa as usize].1;
                            let pi = points[i as usize].p;
                            let from = if a == b { pa + 1 } else { b0 };
                            for pb in from..b1 {
                                let j = self.keyed[pb as usize].1;
                                if dist2(pi, points[j as usize].p) <= r2 {
                                    let (x, y) =
                                        (find(&mut self.parent, i), find(&mut self.parent, j));
                                    if x != y {
                                        let (lo, hi) = if x < y { (x, y) } else { (y, x) };
                                        self.parent[hi as usize] = lo;
                                    }
                                }
                            }
                        }
                    }
                }
            }
        }
        // Label groups by their root (the lowest index in the group: deterministic).
        self.roots.clear();
        self.label.clear();
        self.label.resize(n, u32::MAX);
        self.root_label.clear();
        self.root_label.resize(n, u32::MAX);
        let root_label = &mut self.root_label;
        for i in 0..n as u32 {
            let r = find(&mut self.parent, i);
            if root_label[r as usize] == u32::MAX {
                root_label[r as usize] = self.roots.len() as u32;
                self.roots.push(r);
            }
            self.label[i as usize] = root_label[r as usize];
        }
        let first = out.len();
        super::collect_clusters(points, &self.label, self.roots.len(), &mut self.acc, out);
        let min = params.min_points;
        let mut write = first;
        for read in first..out.len() {
            if out[read].centroid.points >= min {
                out.swap(write, read);
                write += 1;
            }
        }
        out.truncate(write);
    }
}

fn dist2(a: [f32; 3], b: [f32; 3]) -> f32 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
}
