//! One-to-one pairing of event-camera centroids with LiDAR centroids.
//!
//! The paper's objective: choose pairs, each centroid in at most one, minimising the
//! sum of `|Δbearing|`. Here a configurable gate refuses any pair whose bearings differ
//! by more than `gate`; among the pairings that use allowed pairs only, the one with
//! the most pairs wins, and among those the one with the least sum. With no gate
//! (`f32::INFINITY`) and `n ≤ m` this is exactly the paper's assignment.
//!
//! [`Pairer::pair_angles`] pairs on the 2-D angle instead: azimuth and elevation, both
//! seen from the camera's optical centre, each gated on its own, the cost being the
//! angular distance `hypot(Δazimuth, Δelevation)`. A helmet lamp above the vest shares
//! the vest's azimuth but not its elevation, so it no longer takes the vest's LiDAR cluster.
//!
//! Solved exactly by the Kuhn–Munkres (Hungarian) algorithm with potentials on the
//! square matrix padded with zero-cost dummies, gated pairs costing a constant larger
//! than any sum of allowed costs. Worst case `O(K³)` for `K = max(n, m) ≤ CAPACITY`:
//! about `K³ + 3K²` comparisons, under 6,000 for `K = 16`. All storage is fixed.

use crate::error::{CoreError, finite};
use crate::types::wrap_angle;
use heapless::Vec;

/// The most centroids of each kind one pairing accepts.
pub const CAPACITY: usize = 16;

const SIZE: usize = CAPACITY + 1;

/// One accepted pair.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pair {
    /// Index into the event centroids.
    pub event: usize,
    /// Index into the LiDAR centroids.
    pub lidar: usize,
    /// The pair's cost, `|Δbearing|` in radians.
    pub cost: f32,
}

/// The result of a pairing: the pairs, sorted by event index, and their total cost.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Pairing {
    /// Accepted pairs, sorted by event index.
    pub pairs: Vec<Pair, CAPACITY>,
    /// Sum of the accepted pairs' costs, radians.
    pub total_cost: f32,
}

impl Pairing {
    /// The LiDAR index paired with event centroid `event`, if any.
    pub fn lidar_for(&self, event: usize) -> Option<usize> {
        self.pairs
            .iter()
            .find(|p| p.event == event)
            .map(|p| p.lidar)
    }
    /// The event index paired with LiDAR centroid `lidar`, if any.
    pub fn event_for(&self, lidar: usize) -> Option<usize> {
        self.pairs
            .iter()
            .find(|p| p.lidar == lidar)
            .map(|p| p.event)
    }
}

/// Fixed storage for the Hungarian algorithm, made once and reused every cycle.
#[derive(Debug, Clone)]
pub struct Pairer {
    cost: [[f32; SIZE]; SIZE],
    u: [f32; SIZE],
    v: [f32; SIZE],
    p: [usize; SIZE],
    way: [usize; SIZE],
    minv: [f32; SIZE],
    used: [bool; SIZE],
}

impl Default for Pairer {
    fn default() -> Self {
        Self::new()
    }
}

/// `|a - b|` wrapped into [0, π].
pub fn bearing_difference(a: f32, b: f32) -> f32 {
    wrap_angle(a - b).abs()
}

/// A direction seen from the camera's optical centre, radians.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Angle2 {
    /// Azimuth from the robot's forward axis, counter-clockwise positive.
    pub azimuth: f32,
    /// Elevation above the horizontal plane, up positive.
    pub elevation: f32,
}

impl Pairer {
    /// Storage for pairings of up to [`CAPACITY`] centroids of each kind.
    pub const fn new() -> Self {
        Self {
            cost: [[0.0; SIZE]; SIZE],
            u: [0.0; SIZE],
            v: [0.0; SIZE],
            p: [0; SIZE],
            way: [0; SIZE],
            minv: [0.0; SIZE],
            used: [false; SIZE],
        }
    }

    /// Pairs event bearings with LiDAR bearings (radians, same origin and axes),
    /// refusing pairs whose difference exceeds `gate` (radians, ≥ 0; `INFINITY` for none).
    pub fn pair_bearings(
        &mut self,
        event_bearings: &[f32],
        lidar_bearings: &[f32],
        gate: f32,
    ) -> Result<Pairing, CoreError> {
        for &b in event_bearings {
            finite(b, "event bearing")?;
        }
        for &b in lidar_bearings {
            finite(b, "lidar bearing")?;
        }
        self.pair_costs(event_bearings.len(), lidar_bearings.len(), gate, |i, j| {
            bearing_difference(event_bearings[i], lidar_bearings[j])
        })
    }

    /// Pairs event directions with LiDAR directions (same origin and axes) on the 2-D
    /// angle: a pair is refused when its azimuths differ by more than `azimuth_gate` or
    /// its elevations by more than `elevation_gate` (radians, ≥ 0); an allowed pair costs
    /// `hypot(Δazimuth, Δelevation)`.
    pub fn pair_angles(
        &mut self,
        events: &[Angle2],
        lidar: &[Angle2],
        azimuth_gate: f32,
        elevation_gate: f32,
    ) -> Result<Pairing, CoreError> {
        for a in events {
            finite(a.azimuth, "event bearing")?;
            finite(a.elevation, "event elevation")?;
        }
        for a in lidar {
            finite(a.azimuth, "lidar bearing")?;
            finite(a.elevation, "lidar elevation")?;
        }
        for g in [azimuth_gate, elevation_gate] {
            if g.is_nan() || g < 0.0 {
                return Err(CoreError::InvalidParameter("pairing gate"));
            }
        }
        self.pair_gated(events.len(), lidar.len(), |i, j| {
            let da = bearing_difference(events[i].azimuth, lidar[j].azimuth);
            let de = (events[i].elevation - lidar[j].elevation).abs();
            (da <= azimuth_gate && de <= elevation_gate).then(|| libm::hypotf(da, de))
        })
    }

    /// Pairs `n` rows with `m` columns by any finite, non-negative cost function,
    /// refusing pairs costing more than `gate`.
    pub fn pair_costs(
        &mut self,
        n: usize,
        m: usize,
        gate: f32,
        cost: impl Fn(usize, usize) -> f32,
    ) -> Result<Pairing, CoreError> {
        if gate.is_nan() || gate < 0.0 {
            return Err(CoreError::InvalidParameter("pairing gate"));
        }
        self.pair_gated(n, m, |i, j| {
            let c = cost(i, j);
            // A non-finite or negative cost is passed on, for `pair_gated` to refuse.
            if c.is_finite() && c > gate {
                None
            } else {
                Some(c)
            }
        })
    }

    /// Pairs `n` rows with `m` columns; `cost` gives an allowed pair's finite,
    /// non-negative cost, or `None` for a refused pair.
    fn pair_gated(
        &mut self,
        n: usize,
        m: usize,
        cost: impl Fn(usize, usize) -> Option<f32>,
    ) -> Result<Pairing, CoreError> {
        if n > CAPACITY {
            return Err(CoreError::CapacityExceeded {
                what: "event centroids",
                capacity: CAPACITY,
            });
        }
        if m > CAPACITY {
            return Err(CoreError::CapacityExceeded {
                what: "lidar centroids",
                capacity: CAPACITY,
            });
        }
        let k = n.max(m);
        let mut out = Pairing::default();
        if n == 0 || m == 0 {
            return Ok(out);
        }
        // Fill the padded matrix; record the largest allowed cost to size the penalty.
        let mut max_allowed = 0.0f32;
        for i in 0..n {
            for j in 0..m {
                if let Some(c) = cost(i, j) {
                    if !c.is_finite() || c < 0.0 {
                        return Err(CoreError::NonFinite("pair cost"));
                    }
                    max_allowed = max_allowed.max(c);
                }
            }
        }
        // Any sum of allowed costs is below `k * max_allowed`; one refused pair costs more.
        let refused = (k as f32 + 1.0) * (max_allowed + 1.0);
        for i in 0..k {
            for j in 0..k {
                self.cost[i + 1][j + 1] = if i < n && j < m {
                    cost(i, j).unwrap_or(refused)
                } else {
                    0.0
                };
            }
        }
        self.hungarian(k);
        for j in 1..=k {
            let i = self.p[j];
            if i == 0 {
                continue;
            }
            let (row, col) = (i - 1, j - 1);
            if row < n
                && col < m
                && let Some(c) = cost(row, col)
            {
                // Capacity checked above: at most min(n, m) ≤ CAPACITY pairs.
                let _ = out.pairs.push(Pair {
                    event: row,
                    lidar: col,
                    cost: c,
                });
                out.total_cost += c;
            }
        }
        out.pairs.sort_unstable_by_key(|p| p.event);
        Ok(out)
    }

    /// Kuhn–Munkres with potentials on the 1-based `k × k` matrix in `self.cost`;
    /// leaves the row assigned to each column in `self.p`.
    fn hungarian(&mut self, k: usize) {
        self.u[..=k].fill(0.0);
        self.v[..=k].fill(0.0);
        self.p[..=k].fill(0);
        self.way[..=k].fill(0);
        for i in 1..=k {
            self.p[0] = i;
            let mut j0 = 0usize;
            self.minv[..=k].fill(f32::INFINITY);
            self.used[..=k].fill(false);
            // Each pass marks one more column used, so this ends within k + 1 passes.
            for _ in 0..=k {
                self.used[j0] = true;
                let i0 = self.p[j0];
                let mut delta = f32::INFINITY;
                let mut j1 = 0usize;
                for j in 1..=k {
                    if !self.used[j] {
                        let cur = self.cost[i0][j] - self.u[i0] - self.v[j];
                        if cur < self.minv[j] {
                            self.minv[j] = cur;
                            self.way[j] = j0;
                        }
                        if self.minv[j] < delta {
                            delta = self.minv[j];
                            j1 = j;
                        }
                    }
                }
                for j in 0..=k {
                    if self.used[j] {
                        self.u[self.p[j]] += delta;
                        self.v[j] -= delta;
                    } else {
                        self.minv[j] -= delta;
                    }
                }
                j0 = j1;
                if self.p[j0] == 0 {
                    break;
                }
            }
            // Augment along the alternating path back to the virtual column 0.
            for _ in 0..=k {
                let j1 = self.way[j0];
                self.p[j0] = self.p[j1];
                j0 = j1;
                if j0 == 0 {
                    break;
                }
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn no_clusters_gives_no_pairs() {
        let mut p = Pairer::new();
        assert!(
            p.pair_bearings(&[], &[0.1, 0.2], 1.0)
                .unwrap()
                .pairs
                .is_empty()
        );
        assert!(p.pair_bearings(&[0.1], &[], 1.0).unwrap().pairs.is_empty());
    }

    #[test]
    fn more_lidar_than_event_clusters_picks_the_closest() {
        let mut p = Pairer::new();
        let r = p
            .pair_bearings(&[0.30, -0.40], &[-0.41, 0.9, 0.31], f32::INFINITY)
            .unwrap();
        assert_eq!(r.lidar_for(0), Some(2));
        assert_eq!(r.lidar_for(1), Some(0));
        assert!((r.total_cost - 0.02).abs() < 1e-5);
    }

    #[test]
    fn greedy_would_be_wrong() {
        // Greedy takes (0,0) at cost 0.0 and then (1,1) at 1.0; optimum is 0.2 + 0.2.
        let mut p = Pairer::new();
        let r = p
            .pair_costs(2, 2, f32::INFINITY, |i, j| [[0.0, 0.2], [1.0, 0.2]][i][j])
            .unwrap();
        assert!((r.total_cost - 0.2).abs() < 1e-6, "{r:?}");
        assert_eq!(r.lidar_for(0), Some(0));
        assert_eq!(r.lidar_for(1), Some(1));
    }

    #[test]
    fn gate_refuses_far_pairs() {
        let mut p = Pairer::new();
        let r = p.pair_bearings(&[0.0, 1.0], &[0.05, -1.0], 0.2).unwrap();
        assert_eq!(r.pairs.len(), 1);
        assert_eq!(r.lidar_for(0), Some(0));
        assert_eq!(r.event_for(1), None);
    }

    #[test]
    fn bearings_wrap_around_behind_the_robot() {
        let mut p = Pairer::new();
        let r = p.pair_bearings(&[3.1], &[-3.1, 0.0], 0.2).unwrap();
        assert_eq!(r.lidar_for(0), Some(0));
        assert!((r.total_cost - (2.0 * core::f32::consts::PI - 6.2)).abs() < 1e-4);
    }

    #[test]
    fn non_finite_and_capacity_are_errors() {
        let mut p = Pairer::new();
        assert_eq!(
            p.pair_bearings(&[f32::NAN], &[0.0], 1.0),
            Err(CoreError::NonFinite("event bearing"))
        );
        let many = [0.0f32; CAPACITY + 1];
        assert!(matches!(
            p.pair_bearings(&[0.0], &many, 1.0),
            Err(CoreError::CapacityExceeded { .. })
        ));
        assert_eq!(
            p.pair_bearings(&[0.0], &[0.0], -1.0),
            Err(CoreError::InvalidParameter("pairing gate"))
        );
    }

    #[test]
    fn full_capacity_is_solved() {
        let mut p = Pairer::new();
        let mut e = [0.0f32; CAPACITY];
        let mut l = [0.0f32; CAPACITY];
        for i in 0..CAPACITY {
            e[i] = i as f32 * 0.1;
            l[CAPACITY - 1 - i] = i as f32 * 0.1 + 0.01;
        }
        let r = p.pair_bearings(&e, &l, 0.05).unwrap();
        assert_eq!(r.pairs.len(), CAPACITY);
        assert!((r.total_cost - 0.01 * CAPACITY as f32).abs() < 1e-4);
    }
}
