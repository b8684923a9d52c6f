//! The fast detector against the reference (`events::reference`, the exact detector as
//! first written): identical windows, clusters and counts, bit for bit, on the real
//! recordings and on synthetic scenes, fed the way the CLI feeds it (decoder straight into
//! the detector) and the way the live path does (one event at a time).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use subtrack_perception::events::cluster::EventCluster;
use subtrack_perception::events::detector::{Detector, DetectorConfig, DetectorStats, Window};
use subtrack_perception::events::filter::Band;
use subtrack_perception::events::synth::{Edge, HotPixel, Lamp, Marker, RowEdge, Scene, Source};
use subtrack_perception::events::{Event, EventReader, Geometry, evt3, reference};

/// One window as compared: start, end, events, clusters.
type Win = (u64, u64, u64, Vec<EventCluster>);

fn record(out: &mut Vec<Win>) -> impl FnMut(&Window<'_>) + '_ {
    |w| out.push((w.t_start, w.t_end, w.events, w.clusters.to_vec()))
}

fn by_reference(cfg: &DetectorConfig, ev: &[Event]) -> (Vec<Win>, DetectorStats) {
    let mut det = reference::Detector::new(cfg).unwrap();
    let mut out = Vec::new();
    let mut f = record(&mut out);
    for &e in ev {
        det.push(e, &mut f);
    }
    det.finish(f);
    (out, det.stats())
}

/// The fast detector fed by the EVT 3.0 decoder through its sink, `chunk` bytes a call.
fn by_decoder(cfg: &DetectorConfig, bytes: &[u8], chunk: usize) -> (Vec<Win>, DetectorStats) {
    let mut det = Detector::new(cfg).unwrap();
    let mut out = Vec::new();
    let mut d = evt3::Decoder::new(cfg.geometry);
    {
        let mut sink = det.sink(record(&mut out));
        for c in bytes.chunks(chunk) {
            d.decode(c, &mut sink).unwrap();
        }
    }
    det.finish(record(&mut out));
    (out, det.stats())
}

/// The fast detector fed one event at a time (the live path's way).
fn by_push(cfg: &DetectorConfig, ev: &[Event]) -> (Vec<Win>, DetectorStats) {
    let mut det = Detector::new(cfg).unwrap();
    let mut out = Vec::new();
    let mut f = record(&mut out);
    for &e in ev {
        det.push(e, &mut f);
    }
    det.finish(f);
    (out, det.stats())
}

/// Checks all three ways agree; returns the clusters found (so a caller can check the
/// comparison was not vacuous).
fn compare(what: &str, cfg: &DetectorConfig, ev: &[Event], bytes: Option<&[u8]>) -> usize {
    let (want, want_stats) = by_reference(cfg, ev);
    let (got, got_stats) = by_push(cfg, ev);
    assert_eq!(got.len(), want.len(), "{what}: windows (push)");
    for (g, w) in got.iter().zip(&want) {
        assert_eq!(g, w, "{what}: window at {} us (push)", w.0);
    }
    assert_eq!(got_stats, want_stats, "{what}: stats (push)");
    if let Some(bytes) = bytes {
        for chunk in [bytes.len().max(1), 10_001] {
            let (got, got_stats) = by_decoder(cfg, bytes, chunk);
            assert_eq!(got.len(), want.len(), "{what}: windows (decoder, {chunk})");
            for (g, w) in got.iter().zip(&want) {
                assert_eq!(g, w, "{what}: window at {} us (decoder, {chunk})", w.0);
            }
            assert_eq!(got_stats, want_stats, "{what}: stats (decoder, {chunk})");
        }
    }
    want.iter().map(|w| w.3.len()).sum()
}

fn markers(mut sc: Scene, n: usize) -> Scene {
    for i in 0..n {
        let mut m = Marker::new(
            150.0 + 180.0 * i as f32,
            200.0 + 50.0 * i as f32,
            if i % 2 == 0 { 10.0 } else { 20.0 },
        );
        m.half_w = 8.0;
        m.half_h = 20.0;
        sc = sc.with(Source::Marker(m));
    }
    sc
}

/// The benches' two backgrounds, and the detection tests' distractors.
fn scenes() -> Vec<(&'static str, Scene)> {
    let g = Geometry::IMX636;
    let uniform = markers(Scene::new(g, 1), 6).with(Source::Noise(20e6));
    let mut motion = markers(Scene::new(g, 2), 6);
    for k in 0..4 {
        motion = motion.with(Source::RowEdge(RowEdge {
            y0: 180.0 * f64::from(k),
            speed_px_s: 3000.0 + 300.0 * f64::from(k),
            x0: 0,
            x1: 1280,
            fill: 0.5,
            events_per_px: 2,
            jitter_us: 20.0,
        }));
    }
    motion = motion
        .with(Source::Edge(Edge {
            x0: 0.0,
            speed_px_s: 2000.0,
            y0: 0,
            y1: 720,
            events_per_px: 2,
            jitter_us: 50.0,
        }))
        .with(Source::Noise(1e6));
    let mut busy = markers(Scene::new(g, 3), 4);
    for (cx, cy, f) in [(900.0, 150.0, 100.0), (1100.0, 500.0, 120.0)] {
        busy = busy.with(Source::Lamp(Lamp {
            cx,
            cy,
            radius: 12.0,
            flicker_hz: f,
            events_per_edge: 1,
            jitter_us: 100.0,
            miss: 0.3,
        }));
    }
    for i in 0..20u16 {
        busy = busy.with(Source::HotPixel(HotPixel {
            x: 37 * i + 11,
            y: 29 * i + 5,
            rate_hz: 30.0 + 60.0 * f64::from(i),
        }));
    }
    busy = busy.with(Source::Noise(1e6));
    vec![
        ("uniform", uniform),
        ("motion", motion),
        ("distractors", busy),
    ]
}

fn configs(g: Geometry) -> Vec<DetectorConfig> {
    let mut out = Vec::new();
    for (band, window_us, periods) in [
        (Band::OUSTER_10HZ, 100_000, 2),
        (Band::OUSTER_10_AND_20HZ, 100_000, 2),
        (Band::OUSTER_20HZ, 50_000, 1),
        (Band::OUSTER_10HZ, 33_000, 3),
    ] {
        let mut c = DetectorConfig::new(g);
        c.filter.band = band;
        c.filter.periods = periods;
        c.window_us = window_us;
        out.push(c);
    }
    out
}

#[test]
fn synthetic_scenes_give_the_reference_detections() {
    for (name, sc) in scenes() {
        let mut ev = Vec::new();
        // From just before 2^24 us, so a time-base wrap falls inside.
        let t0 = (1 << 24) - 150_000;
        let secs = if name == "distractors" {
            1_200_000
        } else {
            400_000
        };
        sc.generate(t0, t0 + secs, &mut ev);
        let bytes = evt3::encode(&ev).unwrap();
        let mut found = 0;
        for (k, cfg) in configs(Geometry::IMX636).iter().enumerate() {
            found += compare(&format!("{name}, config {k}"), cfg, &ev, Some(&bytes));
        }
        assert!(
            found > 0,
            "{name}: no cluster in any window, the comparison is vacuous"
        );
    }
}

#[test]
fn stamps_recycled_over_many_windows_give_the_reference_detections() {
    // 1.2 s in 1 ms windows: far more windows than any stamp's range.
    let sc = markers(Scene::new(Geometry::IMX636, 4), 3).with(Source::Noise(2e6));
    let mut ev = Vec::new();
    sc.generate(0, 1_200_000, &mut ev);
    let bytes = evt3::encode(&ev).unwrap();
    let mut cfg = DetectorConfig::new(Geometry::IMX636);
    cfg.window_us = 1_000;
    cfg.filter.band = Band::OUSTER_10_AND_20HZ;
    cfg.cluster.min_pixels = 1;
    let found = compare("1 ms windows", &cfg, &ev, Some(&bytes));
    assert!(found > 0);
}

#[test]
fn real_recordings_give_the_reference_detections() {
    for name in ["evt3.raw", "evt2.raw", "gen4.dat"] {
        let Some(path) = subtrack_testkit::data_file(&format!("prophesee/{name}")) else {
            eprintln!("SKIPPED: {name} (data opted out)");
            continue;
        };
        let mut r = EventReader::open(&path).unwrap();
        let g = r.geometry();
        let mut ev = Vec::new();
        r.read_all(&mut ev).unwrap();
        let body = std::fs::read(&path).unwrap();
        let bytes = (name == "evt3.raw").then(|| &body[r.header().len..]);
        let mut found = 0;
        for (k, mut cfg) in configs(g).into_iter().enumerate() {
            cfg.cluster.min_pixels = 1;
            found += compare(&format!("{name}, config {k}"), &cfg, &ev, bytes);
        }
        // The lamps of the recorded room flicker at twice the mains frequency.
        let mut cfg = DetectorConfig::new(g);
        cfg.filter.band = Band {
            lo_hz: 60.0,
            hi_hz: 150.0,
        };
        cfg.filter.burst_us = 1_000;
        cfg.window_us = 20_000;
        cfg.cluster.min_pixels = 1;
        found += compare(&format!("{name}, 60-150 Hz"), &cfg, &ev, bytes);
        eprintln!("{name}: {} events, {found} clusters compared", ev.len());
    }
}
