//! Detection on synthetic scenes: reflectors blinking at the LiDAR's scan rate (with the
//! beam's sweep phase across pixels) among lamp flicker, moving edges, hot pixels and
//! 1 Mev/s of noise. Every window after the filter has locked must hold exactly one
//! cluster per reflector, within 0.5 px and 2 % of the truth, and nothing else.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use subtrack_perception::events::detector::{Detector, DetectorConfig};
use subtrack_perception::events::filter::Band;
use subtrack_perception::events::synth::{Edge, HotPixel, Lamp, Marker, Scene, Source};
use subtrack_perception::events::{Event, Geometry, evt3};

const G: Geometry = Geometry::IMX636;

fn distractors(mut sc: Scene) -> Scene {
    for (cx, cy, f) in [(900.0, 150.0, 100.0), (1100.0, 500.0, 120.0)] {
        sc = sc.with(Source::Lamp(Lamp {
            cx,
            cy,
            radius: 12.0,
            flicker_hz: f,
            events_per_edge: 1,
            jitter_us: 100.0,
            miss: 0.3,
        }));
    }
    sc = sc.with(Source::Edge(Edge {
        x0: 50.0,
        speed_px_s: 900.0,
        y0: 300,
        y1: 600,
        events_per_px: 2,
        jitter_us: 200.0,
    }));
    sc = sc.with(Source::Edge(Edge {
        x0: 1200.0,
        speed_px_s: -400.0,
        y0: 0,
        y1: 250,
        events_per_px: 1,
        jitter_us: 200.0,
    }));
    for i in 0..20u16 {
        sc = sc.with(Source::HotPixel(HotPixel {
            x: 37 * i + 11,
            y: 29 * i + 5,
            rate_hz: 30.0 + 60.0 * f64::from(i),
        }));
    }
    sc.with(Source::Noise(1_000_000.0))
}

/// Runs the detector over `secs` of the scene, returning per window (t_start, clusters).
fn run(
    sc: &Scene,
    cfg: &DetectorConfig,
    secs: u64,
) -> Vec<(u64, Vec<subtrack_perception::events::cluster::EventCluster>)> {
    let mut det = Detector::new(cfg).unwrap();
    let mut out = Vec::new();
    let mut ev = Vec::new();
    for s in 0..secs * 10 {
        ev.clear();
        sc.generate(s * 100_000, (s + 1) * 100_000, &mut ev);
        det.push_slice(&ev, |w| out.push((w.t_start, w.clusters.to_vec())));
    }
    det.finish(|w| out.push((w.t_start, w.clusters.to_vec())));
    out
}

fn check(
    sc: &Scene,
    windows: &[(u64, Vec<subtrack_perception::events::cluster::EventCluster>)],
    from_us: u64,
) {
    let markers: Vec<&Marker> = sc.markers().collect();
    let mut checked = 0;
    for (t, cl) in windows.iter().filter(|(t, _)| *t >= from_us) {
        assert_eq!(cl.len(), markers.len(), "window at {t} us: {cl:#?}");
        for m in &markers {
            let (u, v) = m.truth(G);
            let c = cl
                .iter()
                .min_by(|a, b| ((a.u - u).hypot(a.v - v)).total_cmp(&(b.u - u).hypot(b.v - v)))
                .unwrap();
            let err = (c.u - u).hypot(c.v - v);
            assert!(
                err <= 0.5,
                "window {t}: centroid off by {err} px: {c:?} vs ({u}, {v})"
            );
            let ferr = (f64::from(c.freq_hz) - m.rate_hz).abs() / m.rate_hz;
            assert!(ferr <= 0.02, "window {t}: frequency off by {ferr}: {c:?}");
            assert!(
                c.pixels as f32 >= 0.8 * m.pixels(G).len() as f32,
                "window {t}: {c:?}"
            );
            assert!(c.events >= c.pixels, "{c:?}");
            let (x0, y0, x1, y1) = c.bbox;
            assert!(
                f32::from(x0) <= c.u
                    && c.u <= f32::from(x1)
                    && f32::from(y0) <= c.v
                    && c.v <= f32::from(y1)
            );
            assert!(
                c.t_first >= *t && c.t_last < t + 100_000 && c.t_first <= c.t_last,
                "{c:?}"
            );
        }
        checked += 1;
    }
    assert!(checked >= 8, "only {checked} windows checked");
}

#[test]
fn reflectors_at_10hz_among_distractors() {
    let mut sc = Scene::new(G, 11);
    for (i, (x, y)) in [
        (200.3, 100.0),
        (640.0, 360.5),
        (1000.7, 650.2),
        (400.0, 420.0),
    ]
    .into_iter()
    .enumerate()
    {
        let mut m = Marker::new(x, y, 10.0);
        m.phase_us = 7_000.0 + 23_000.0 * i as f64;
        m.half_w = 2.5 + i as f32;
        sc = sc.with(Source::Marker(m));
    }
    let sc = distractors(sc);
    let cfg = DetectorConfig::new(G);
    let w = run(&sc, &cfg, 2);
    check(&sc, &w, 300_000);
}

#[test]
fn a_marker_cut_by_the_window_boundary_stays_whole() {
    // The sweep reaches the marker's columns across the 100 ms boundary.
    let mut m = Marker::new(500.0, 300.0, 10.0);
    m.phase_us = 0.0;
    m.half_w = 8.0;
    m.sweep_us_per_px = 50.0;
    let sc = Scene::new(G, 5)
        .with(Source::Marker(m))
        .with(Source::Noise(1_000_000.0));
    let w = run(&sc, &DetectorConfig::new(G), 2);
    check(&sc, &w, 300_000);
}

#[test]
fn two_lidars_at_10_and_20hz_are_separated() {
    // Two robots' reflectors side by side, touching: frequency keeps them apart.
    let a = Marker::new(600.0, 300.0, 10.0);
    let mut b = Marker::new(607.0, 300.0, 20.0);
    b.phase_us = 3_000.0;
    let c = Marker::new(200.0, 500.0, 20.0);
    let sc = distractors(
        Scene::new(G, 3)
            .with(Source::Marker(a))
            .with(Source::Marker(b))
            .with(Source::Marker(c)),
    );
    let mut cfg = DetectorConfig::new(G);
    cfg.filter.band = Band::OUSTER_10_AND_20HZ;
    let w = run(&sc, &cfg, 2);
    check(&sc, &w, 300_000);
    for (_, cl) in w.iter().filter(|(t, _)| *t >= 300_000) {
        let ten = cl.iter().filter(|c| (c.freq_hz - 10.0).abs() < 0.2).count();
        let twenty = cl.iter().filter(|c| (c.freq_hz - 20.0).abs() < 0.4).count();
        assert_eq!((ten, twenty), (1, 2), "{cl:?}");
    }
}

#[test]
fn the_10hz_band_ignores_a_20hz_lidar_and_vice_versa() {
    let sc = distractors(Scene::new(G, 9).with(Source::Marker(Marker::new(300.0, 300.0, 20.0))));
    let w = run(&sc, &DetectorConfig::new(G), 1);
    assert!(w.iter().all(|(_, c)| c.is_empty()), "{w:?}");
    let sc10 = distractors(Scene::new(G, 9).with(Source::Marker(Marker::new(300.0, 300.0, 10.0))));
    let mut cfg = DetectorConfig::new(G);
    cfg.filter.band = Band::OUSTER_20HZ;
    let w = run(&sc10, &cfg, 1);
    assert!(w.iter().all(|(_, c)| c.is_empty()), "{w:?}");
}

#[test]
fn distractors_alone_give_no_cluster() {
    let sc = distractors(Scene::new(G, 21));
    let w = run(&sc, &DetectorConfig::new(G), 2);
    assert!(w.len() >= 19);
    assert!(w.iter().all(|(_, c)| c.is_empty()), "{w:?}");
}

#[test]
fn decoding_the_encoded_scene_gives_the_same_windows() {
    let sc = distractors(Scene::new(G, 4).with(Source::Marker(Marker::new(321.0, 123.0, 10.0))));
    let mut ev: Vec<Event> = Vec::new();
    sc.generate(0, 600_000, &mut ev);
    let bytes = evt3::encode(&ev).unwrap();
    let cfg = DetectorConfig::new(G);
    let mut direct = Vec::new();
    let mut det = Detector::new(&cfg).unwrap();
    det.push_slice(&ev, |w| direct.push((w.t_start, w.clusters.to_vec())));
    let mut via = Vec::new();
    let mut det = Detector::new(&cfg).unwrap();
    let mut dec = evt3::Decoder::new(G);
    for chunk in bytes.chunks(65_537) {
        dec.decode(
            chunk,
            &mut det.sink(|w| via.push((w.t_start, w.clusters.to_vec()))),
        )
        .unwrap();
    }
    assert_eq!(direct, via);
    assert!(direct.iter().filter(|(_, c)| c.len() == 1).count() >= 3);
}

#[test]
fn windows_stay_right_past_the_stamp_cycle() {
    // 30 s = 300 windows: the per-pixel window stamps (1..=255) wrap and are reset once.
    let g = Geometry::new(64, 64);
    let m = Marker::new(30.3, 31.0, 10.0);
    let (u, v) = m.truth(g);
    let sc = Scene::new(g, 8)
        .with(Source::Marker(m))
        .with(Source::Noise(2_000.0));
    let mut det = Detector::new(&DetectorConfig::new(g)).unwrap();
    let mut ev = Vec::new();
    let mut windows = Vec::new();
    for s in 0..300u64 {
        ev.clear();
        sc.generate(s * 100_000, (s + 1) * 100_000, &mut ev);
        det.push_slice(&ev, |w| windows.push((w.t_start, w.clusters.to_vec())));
    }
    assert!(windows.len() >= 298);
    for (t, cl) in windows.iter().filter(|(t, _)| *t >= 300_000) {
        assert_eq!(cl.len(), 1, "window {t}: {cl:?}");
        let c = cl[0];
        assert!(
            (c.u - u).hypot(c.v - v) <= 0.5 && (c.freq_hz - 10.0).abs() <= 0.2,
            "window {t}: {c:?}"
        );
    }
    assert_eq!(det.stats().windows, windows.len() as u64);
}
