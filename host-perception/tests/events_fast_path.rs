//! The EVT 3.0 decoder's fast path (blocks of `evt3::BLOCK` words) against its exact
//! word-by-word path, on the real recording and on synthetic scenes: the same events, in
//! the same order, and the same counts. Fed in slices shorter than one block, the decoder
//! never fills a block, so only the exact path runs; fed whole, nearly every block goes
//! through the fast path.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use subtrack_perception::events::synth::{Edge, Marker, RowEdge, Scene, Source};
use subtrack_perception::events::{DecodeStats, EventBuffer, Geometry, evt3, header};

/// Decodes `bytes` in slices of `chunk` bytes.
fn decode(g: Geometry, bytes: &[u8], chunk: usize) -> (EventBuffer, DecodeStats) {
    let mut d = evt3::Decoder::new(g);
    let mut out = EventBuffer::default();
    for c in bytes.chunks(chunk) {
        d.decode(c, &mut out).unwrap();
    }
    d.finish().unwrap();
    (out, d.stats())
}

/// Whole (fast path) and in slices of one block less a word (exact path only) agree.
fn fast_matches_exact(what: &str, g: Geometry, bytes: &[u8]) -> usize {
    let (fast, fast_stats) = decode(g, bytes, bytes.len().max(1));
    let (exact, exact_stats) = decode(g, bytes, 2 * evt3::BLOCK - 2);
    assert_eq!(fast_stats, exact_stats, "{what}: counts differ");
    assert!(fast == exact, "{what}: events differ");
    fast.events.len()
}

#[test]
fn real_recording_decodes_the_same_through_both_paths() {
    let Some(path) = subtrack_testkit::data_file("prophesee/evt3.raw") else {
        eprintln!("SKIPPED: evt3.raw (data opted out)");
        return;
    };
    let body = std::fs::read(path).unwrap();
    let start = header::header_len(&body).unwrap();
    let n = fast_matches_exact("evt3.raw", Geometry::IMX636, &body[start..]);
    assert!(n > 1_000_000, "only {n} events");
}

#[test]
fn synthetic_scenes_decode_the_same_through_both_paths() {
    let g = Geometry::IMX636;
    let marker = |x, y, hz| Source::Marker(Marker::new(x, y, hz));
    let scenes = [
        ("noise", Scene::new(g, 3).with(Source::Noise(20e6))),
        (
            "motion",
            Scene::new(g, 4)
                .with(Source::RowEdge(RowEdge {
                    y0: 100.0,
                    speed_px_s: 3000.0,
                    x0: 0,
                    x1: 1280,
                    fill: 0.5,
                    events_per_px: 2,
                    jitter_us: 20.0,
                }))
                .with(Source::Edge(Edge {
                    x0: 0.0,
                    speed_px_s: 2000.0,
                    y0: 0,
                    y1: 720,
                    events_per_px: 2,
                    jitter_us: 50.0,
                }))
                .with(marker(300.0, 300.0, 10.0))
                .with(marker(900.0, 500.0, 20.0)),
        ),
    ];
    for (name, sc) in scenes {
        let mut ev = Vec::new();
        // Past one wrap of the 24-bit time base (16.8 s): the fast path hands wraps over.
        sc.generate(16_700_000, 16_900_000, &mut ev);
        let bytes = evt3::encode(&ev).unwrap();
        let n = fast_matches_exact(name, g, &bytes);
        assert_eq!(n, ev.len(), "{name}: events lost");
    }
}
