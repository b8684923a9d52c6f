//! Fragments of one blinking patch are joined before any capacity limit (issue 19).
//!
//! A spinning LiDAR lights a vest column by column, so the camera sees a row of narrow
//! stripes one column step apart (about 10 px at 512 columns through an 823 px lens).
//! Here the vest is 36 one-pixel-wide stripes 10 px apart, beside a small sign whose
//! few pixels make fewer events than any stripe: cut to the pairing capacity by event
//! count, the 37 clusters lost the sign. Joined, the vest is one cluster whose centroid
//! is the mean of all its pixels, and the sign is kept by quality.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use subtrack_core::pairing::CAPACITY;
use subtrack_perception::events::Geometry;
use subtrack_perception::events::cluster::{EventCluster, JoinConfig};
use subtrack_perception::events::detector::{Detector, DetectorConfig};
use subtrack_perception::events::filter::Band;
use subtrack_perception::events::synth::{Marker, Scene, Source};
use subtrack_perception::fusion::events::keep_best;

const G: Geometry = Geometry::IMX636;
const STRIPES: usize = 36;

fn stripe(i: usize) -> Marker {
    let mut m = Marker::new(300.0 + 10.0 * i as f32, 360.0, 10.0);
    m.half_w = 0.5;
    m.half_h = 8.0;
    m
}

fn sign() -> Marker {
    let mut m = Marker::new(1000.0, 200.0, 10.0);
    m.half_w = 1.5;
    m.half_h = 1.5;
    m.events_per_edge = 1;
    m.phase_us = 60_000.0;
    m
}

fn scene() -> Scene {
    let mut sc = Scene::new(G, 5);
    for i in 0..STRIPES {
        sc = sc.with(Source::Marker(stripe(i)));
    }
    sc.with(Source::Marker(sign()))
        .with(Source::Noise(200_000.0))
}

/// Clusters of every window starting at or after 0.5 s (the filter has locked), 1.5 s.
fn windows(join: Option<JoinConfig>) -> Vec<Vec<EventCluster>> {
    let mut cfg = DetectorConfig::new(G);
    cfg.cluster.join = join;
    let mut det = Detector::new(&cfg).unwrap();
    let sc = scene();
    let mut out = Vec::new();
    let mut ev = Vec::new();
    for s in 0..15u64 {
        ev.clear();
        sc.generate(s * 100_000, (s + 1) * 100_000, &mut ev);
        det.push_slice(&ev, |w| {
            if w.t_start >= 500_000 {
                out.push(w.clusters.to_vec());
            }
        });
    }
    out
}

fn mean_truth(ms: &[Marker]) -> (f32, f32, usize) {
    let px: Vec<(u16, u16)> = ms.iter().flat_map(|m| m.pixels(G)).collect();
    let n = px.len() as f64;
    let u = px.iter().map(|p| f64::from(p.0)).sum::<f64>() / n;
    let v = px.iter().map(|p| f64::from(p.1)).sum::<f64>() / n;
    (u as f32, v as f32, px.len())
}

#[test]
fn the_column_step_follows_the_lidar_and_the_lens() {
    // fx · tan(2π / columns), rounded up, plus 3 px.
    assert_eq!(JoinConfig::for_lidar(512, 823.0).column_px, 11 + 3);
    assert_eq!(JoinConfig::for_lidar(1024, 823.0).column_px, 6 + 3);
    assert_eq!(JoinConfig::for_lidar(2048, 823.0).column_px, 3 + 3);
}

#[test]
fn a_vests_column_stripes_are_one_cluster_and_the_sign_survives_the_cut() {
    let split = windows(None);
    assert!(!split.is_empty());
    // Without joining the vest is its stripes (the situation the issue met).
    assert!(
        split.iter().all(|w| w.len() > CAPACITY),
        "{:?}",
        split.iter().map(Vec::len).collect::<Vec<_>>()
    );

    let joined = windows(Some(JoinConfig::for_lidar(512, 823.0)));
    assert!(joined.len() >= 8, "{} windows", joined.len());
    let stripes: Vec<Marker> = (0..STRIPES).map(stripe).collect();
    let (vu, vv, vn) = mean_truth(&stripes);
    let (su, sv, _) = mean_truth(&[sign()]);
    for (k, w) in joined.iter().enumerate() {
        assert_eq!(w.len(), 2, "window {k}: {w:#?}");
        let vest = &w[0];
        // Within 2 px (0.14°, against the 5° pairing gate) of the mean of all stripe
        // pixels: a pixel that misses its pulses shifts the mean of a 350 px wide patch.
        assert!(
            (vest.u - vu).hypot(vest.v - vv) <= 2.0,
            "window {k}: vest at ({}, {}) with {} of {vn} pixels, truth ({vu}, {vv})",
            vest.u,
            vest.v,
            vest.pixels
        );
        assert!(
            vest.pixels as f32 >= 0.8 * vn as f32,
            "window {k}: {vest:?}"
        );
        assert!(vest.bbox.0 <= 300 && vest.bbox.2 >= 300 + 10 * (STRIPES as u16 - 1));
        let s = &w[1];
        assert!((s.u - su).hypot(s.v - sv) <= 0.5, "window {k}: sign {s:?}");
        // What enters pairing: chosen by quality, the sign is kept.
        let mut c: Vec<_> = w.iter().map(EventCluster::centroid).collect();
        keep_best(&mut c, CAPACITY, 10.0);
        assert!(c.iter().any(|c| (c.u - su).hypot(c.v - sv) <= 0.5));
    }
}

#[test]
fn quality_keeps_a_whole_small_sign_over_busy_fragments_off_the_scan_rate() {
    use subtrack_core::ImageCentroid;
    let c = |u: f32, freq_hz: f32, pixels: u32, events: u32| ImageCentroid {
        u,
        v: 100.0,
        freq_hz,
        pixels,
        events,
    };
    // 20 fragments of another robot's 20 Hz LiDAR light, busy; our 10 Hz sign, quiet.
    let mut v: Vec<_> = (0..20).map(|i| c(10.0 * i as f32, 20.0, 30, 900)).collect();
    v.push(c(700.0, 10.1, 12, 40));
    keep_best(&mut v, CAPACITY, 10.0);
    assert_eq!(v.len(), CAPACITY);
    assert_eq!(v[0].u, 700.0, "{v:?}");
}

#[test]
fn patches_at_other_frequencies_or_rows_stay_apart() {
    let mut cfg = DetectorConfig::new(G);
    cfg.cluster.join = Some(JoinConfig::for_lidar(512, 823.0));
    cfg.filter.band = Band::OUSTER_10_AND_20HZ;
    let mut det = Detector::new(&cfg).unwrap();
    // A 10 Hz and a 20 Hz patch 6 px apart; a 10 Hz patch 30 px below the first.
    let mut a = Marker::new(400.0, 300.0, 10.0);
    a.half_w = 2.0;
    let mut b = Marker::new(410.0, 300.0, 20.0);
    b.half_w = 2.0;
    let mut c = Marker::new(400.0, 330.0, 10.0);
    c.half_w = 2.0;
    let sc = Scene::new(G, 9)
        .with(Source::Marker(a))
        .with(Source::Marker(b))
        .with(Source::Marker(c));
    let mut n = Vec::new();
    let mut ev = Vec::new();
    for s in 0..15u64 {
        ev.clear();
        sc.generate(s * 100_000, (s + 1) * 100_000, &mut ev);
        det.push_slice(&ev, |w| {
            if w.t_start >= 500_000 {
                n.push(w.clusters.len());
            }
        });
    }
    assert!(n.len() >= 8 && n.iter().all(|&k| k == 3), "{n:?}");
}
