//! The pairing equals brute-force enumeration on random inputs, ties and unequal sizes.
#![allow(clippy::unwrap_used)]

use proptest::prelude::*;
use subtrack_core::pairing::{Pairer, bearing_difference};

/// Best (pairs, cost) over every partial one-to-one matching of allowed pairs.
fn brute_force(e: &[f32], l: &[f32], gate: f32) -> (usize, f32) {
    struct Search<'a> {
        e: &'a [f32],
        l: &'a [f32],
        gate: f32,
        used: Vec<bool>,
        best: (usize, f32),
    }
    impl Search<'_> {
        fn go(&mut self, i: usize, pairs: usize, cost: f32) {
            if i == self.e.len() {
                if pairs > self.best.0 || (pairs == self.best.0 && cost < self.best.1) {
                    self.best = (pairs, cost);
                }
                return;
            }
            self.go(i + 1, pairs, cost);
            for j in 0..self.l.len() {
                let c = bearing_difference(self.e[i], self.l[j]);
                if !self.used[j] && c <= self.gate {
                    self.used[j] = true;
                    self.go(i + 1, pairs + 1, cost + c);
                    self.used[j] = false;
                }
            }
        }
    }
    let mut s = Search {
        e,
        l,
        gate,
        used: vec![false; l.len()],
        best: (0, 0.0),
    };
    s.go(0, 0, 0.0);
    s.best
}

fn bearings(max: usize) -> impl Strategy<Value = Vec<f32>> {
    // Quantised angles make ties common; the full circle exercises wrap-around.
    prop::collection::vec((-32i32..=32).prop_map(|k| k as f32 * 0.1), 0..=max)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn equals_brute_force(e in bearings(6), l in bearings(6), gate_k in prop::option::of(0u32..20)) {
        let gate = gate_k.map_or(f32::INFINITY, |k| k as f32 * 0.05);
        let mut p = Pairer::new();
        let r = p.pair_bearings(&e, &l, gate).unwrap();
        let (pairs, cost) = brute_force(&e, &l, gate);
        prop_assert_eq!(r.pairs.len(), pairs);
        prop_assert!((r.total_cost - cost).abs() < 1e-4, "ours {} brute {}", r.total_cost, cost);
        // One-to-one and every pair within the gate.
        for (a, pa) in r.pairs.iter().enumerate() {
            prop_assert!(pa.cost <= gate);
            for pb in &r.pairs[a + 1..] {
                prop_assert!(pa.event != pb.event && pa.lidar != pb.lidar);
            }
        }
    }

    #[test]
    fn continuous_bearings_equal_brute_force(
        e in prop::collection::vec(-3.2f32..3.2, 0..=6),
        l in prop::collection::vec(-3.2f32..3.2, 0..=6),
        gate in 0.0f32..1.0,
    ) {
        let mut p = Pairer::new();
        let r = p.pair_bearings(&e, &l, gate).unwrap();
        let (pairs, cost) = brute_force(&e, &l, gate);
        prop_assert_eq!(r.pairs.len(), pairs);
        prop_assert!((r.total_cost - cost).abs() < 1e-4);
    }
}
