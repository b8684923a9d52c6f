//! Benches of the event path, in millions of events per second (Mev/s), each beside what
//! it is compared with, in one run:
//!
//! - EVT 3.0 decoding alone (to runs, to events, into a `Vec`) beside the straightforward
//!   baseline of `baseline.rs`;
//! - decoding + frequency filter + clustering beside the exact reference detector
//!   (`events::reference`, the detector as first written, fed event by event) and the
//!   baseline;
//! - the live path: 10 ms `EventPacket`s through the fusion node's `PacketDetector`;
//!
//! on the real EVK4 recording and on synthetic mixes (reflectors + 20 Mev/s of
//! background). `-- --vs-faery` instead times `subtrack events detect` as a whole process
//! against faery's decoding of the same generated file (see [`vs_faery`]).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

mod baseline;
mod cputime;

use std::hint::black_box;
use std::time::Duration;

use criterion::{Criterion, Throughput, criterion_group};
use subtrack_perception::events::detector::{Detector, DetectorConfig, Window};
use subtrack_perception::events::synth::{Edge, Marker, RowEdge, Scene, Source};
use subtrack_perception::events::{Event, EventSink, Geometry, Run, evt3, header, reference};
use subtrack_perception::fusion::{EventSource, PacketDetector};
use subtrack_perception::ros::{EventPacket, Header};

mod vs_faery;

pub const G: Geometry = Geometry::IMX636;

/// Six reflectors of two robots (10 and 20 Hz, 17x41 px each) and a background of
/// about 20 Mev/s: `uniform` is that much uniform noise (the worst case: no two events
/// share a row and a time, and every event hits a random pixel), `scene` is motion
/// (horizontal edges over textured ground read out row by row, a vertical edge) plus
/// 1 Mev/s of noise.
fn synthetic(background: &str, ms: u64) -> (Vec<Event>, Vec<u8>) {
    let mut ev = Vec::new();
    scene(background).generate(0, ms * 1000, &mut ev);
    let bytes = evt3::encode(&ev).unwrap();
    (ev, bytes)
}

/// The scene of [`synthetic`].
pub fn scene(background: &str) -> Scene {
    let mut sc = Scene::new(G, 1);
    for i in 0..6 {
        let mut m = Marker::new(
            150.0 + 180.0 * i as f32,
            200.0 + 50.0 * i as f32,
            if i % 2 == 0 { 10.0 } else { 20.0 },
        );
        m.half_w = 8.0;
        m.half_h = 20.0;
        sc = sc.with(Source::Marker(m));
    }
    if background == "uniform" {
        sc = sc.with(Source::Noise(20e6));
    } else {
        for k in 0..4 {
            sc = sc.with(Source::RowEdge(RowEdge {
                y0: 180.0 * f64::from(k),
                speed_px_s: 3000.0 + 300.0 * f64::from(k),
                x0: 0,
                x1: 1280,
                fill: 0.5,
                events_per_px: 2,
                jitter_us: 20.0,
            }));
        }
        sc = sc.with(Source::Edge(Edge {
            x0: 0.0,
            speed_px_s: 2000.0,
            y0: 0,
            y1: 720,
            events_per_px: 2,
            jitter_us: 50.0,
        }));
        sc = sc.with(Source::Noise(1e6));
    }
    sc
}

fn real() -> Option<(Vec<Event>, Vec<u8>)> {
    let bytes = std::fs::read(subtrack_testkit::data_file("prophesee/evt3.raw")?).unwrap();
    let body = bytes[header::header_len(&bytes)?..].to_vec();
    let mut ev = Vec::new();
    evt3::Decoder::new(G).decode(&body, &mut ev).ok()?;
    Some((ev, body))
}

/// A sink that folds every event into a checksum: decoding with nothing stored, as when
/// the detector consumes the events.
#[derive(Default)]
struct Checksum(u64);

impl EventSink for Checksum {
    #[inline(always)]
    fn event(&mut self, e: Event) {
        self.0 = self
            .0
            .wrapping_mul(31)
            .wrapping_add(e.t ^ (u64::from(e.x) << 20) ^ (u64::from(e.y) << 40) ^ u64::from(e.p));
    }
}

/// A sink that folds every run into a checksum: decoding to runs (what the detector
/// takes) with nothing stored.
#[derive(Default)]
struct RunChecksum(u64);

impl EventSink for RunChecksum {
    #[inline(always)]
    fn event(&mut self, e: Event) {
        self.runs(&[Run {
            t: e.t,
            x: e.x,
            y: e.y,
            mask: 1,
            p: e.p,
        }]);
    }
    #[inline(always)]
    fn runs(&mut self, rs: &[Run]) {
        for r in rs {
            self.0 = self.0.wrapping_mul(31).wrapping_add(
                r.t ^ (u64::from(r.x) << 20)
                    ^ (u64::from(r.y) << 40)
                    ^ (u64::from(r.mask) << 52)
                    ^ u64::from(r.p),
            );
        }
    }
}

fn decode_runs(bytes: &[u8]) -> u64 {
    let mut d = evt3::Decoder::new(G);
    let mut s = RunChecksum::default();
    d.decode(bytes, &mut s).unwrap();
    s.0
}

fn decode_checksum(bytes: &[u8]) -> u64 {
    let mut d = evt3::Decoder::new(G);
    let mut s = Checksum::default();
    d.decode(bytes, &mut s).unwrap();
    s.0
}

fn decode_fast(bytes: &[u8], out: &mut Vec<Event>) {
    out.clear();
    let mut d = evt3::Decoder::new(G);
    d.decode(bytes, out).unwrap();
}

fn detect_fast(det: &mut Detector, bytes: &[u8]) -> usize {
    let mut n = 0;
    let mut d = evt3::Decoder::new(G);
    {
        let mut sink = det.sink(|w| n += w.clusters.len());
        d.decode(bytes, &mut sink).unwrap();
    }
    det.finish(|w| n += w.clusters.len());
    n
}

/// Feeds the reference detector event by event.
struct RefSink<'a, F> {
    det: &'a mut reference::Detector,
    on_window: F,
}

impl<F: FnMut(&Window<'_>)> EventSink for RefSink<'_, F> {
    #[inline(always)]
    fn event(&mut self, e: Event) {
        self.det.push(e, &mut self.on_window);
    }
}

fn detect_reference(bytes: &[u8]) -> usize {
    let mut n = 0;
    let mut det = reference::Detector::new(&DetectorConfig::new(G)).unwrap();
    let mut d = evt3::Decoder::new(G);
    d.decode(
        bytes,
        &mut RefSink {
            det: &mut det,
            on_window: |w: &Window<'_>| n += w.clusters.len(),
        },
    )
    .unwrap();
    det.finish(|w| n += w.clusters.len());
    n
}

/// The events cut into 10 ms `EventPacket`s, as the ROS driver would publish them.
fn packets(ev: &[Event]) -> Vec<(u64, EventPacket<'static>)> {
    let mut out = Vec::new();
    let mut enc = evt3::Encoder::new();
    let mut buf = Vec::new();
    let mut start = ev.first().map_or(0, |e| e.t);
    for (i, e) in ev.iter().enumerate() {
        enc.push(*e, &mut buf).unwrap();
        let last = ev.get(i + 1).is_none_or(|n| n.t >= start + 10_000);
        if last {
            enc.flush(&mut buf);
            let pkt = EventPacket {
                header: Header::new(start * 1000, "camera"),
                height: u32::from(G.height),
                width: u32::from(G.width),
                seq: out.len() as u64,
                time_base: 0,
                encoding: "evt3".into(),
                is_bigendian: false,
                events: std::mem::take(&mut buf).into(),
            };
            out.push((start, pkt));
            start = ev.get(i + 1).map_or(start, |n| n.t);
        }
    }
    out
}

fn live(pkts: &[(u64, EventPacket<'static>)]) -> usize {
    let mut det = PacketDetector::default();
    let mut out = Vec::new();
    for (t, p) in pkts {
        det.push_packet(*t, p, &mut out).unwrap();
    }
    det.flush(&mut out);
    out.len()
}

fn detect_baseline(bytes: &[u8]) -> usize {
    let ev = baseline::decode_evt3(bytes);
    let mut det = baseline::Detector::default();
    for e in ev {
        det.push(e);
    }
    det.close();
    det.windows.iter().map(Vec::len).sum()
}

fn benches<M: criterion::measurement::Measurement>(c: &mut Criterion<M>, clock: &str) {
    let mut inputs = vec![
        ("uniform", synthetic("uniform", 300)),
        ("scene", synthetic("scene", 300)),
    ];
    if let Some(r) = real() {
        inputs.push(("evk4_recording", r));
    } else {
        eprintln!("SKIPPED: the real recording (set SUBTRACK_DATA_DIR)");
    }
    for (name, (ev, bytes)) in &inputs {
        let secs = (ev.last().map_or(0, |e| e.t) - ev.first().map_or(0, |e| e.t)) as f64 * 1e-6;
        eprintln!(
            "{name}: {} events over {secs:.2} s ({:.1} Mev/s), {} bytes ({:.2} bytes/event)",
            ev.len(),
            ev.len() as f64 / secs.max(1e-9) / 1e6,
            bytes.len(),
            bytes.len() as f64 / ev.len() as f64
        );
        let mut g = c.benchmark_group(format!("{clock}/evt3_decode/{name}"));
        g.throughput(Throughput::Elements(ev.len() as u64));
        let mut out = Vec::with_capacity(ev.len());
        decode_fast(bytes, &mut out);
        assert!(out == *ev, "fast decoder disagrees");
        assert!(
            baseline::decode_evt3(bytes) == *ev,
            "baseline decoder disagrees"
        );
        let mut reference = Checksum::default();
        for &e in ev.iter() {
            reference.event(e);
        }
        assert_eq!(decode_checksum(bytes), reference.0);
        g.bench_function("fast_to_runs", |b| b.iter(|| decode_runs(black_box(bytes))));
        g.bench_function("fast_into_vec", |b| {
            b.iter(|| decode_fast(black_box(bytes), &mut out))
        });
        g.bench_function("fast_no_store", |b| {
            b.iter(|| decode_checksum(black_box(bytes)))
        });
        g.bench_function("baseline", |b| {
            b.iter(|| baseline::decode_evt3(black_box(bytes)))
        });
        g.finish();

        let mut g = c.benchmark_group(format!("{clock}/decode_filter_cluster/{name}"));
        g.throughput(Throughput::Elements(ev.len() as u64));
        let mut det = Detector::new(&DetectorConfig::new(G)).unwrap();
        g.bench_function("fast", |b| {
            b.iter(|| detect_fast(&mut det, black_box(bytes)))
        });
        g.bench_function("reference", |b| {
            b.iter(|| detect_reference(black_box(bytes)))
        });
        g.bench_function("baseline", |b| b.iter(|| detect_baseline(black_box(bytes))));
        g.finish();

        let pkts = packets(ev);
        let mut g = c.benchmark_group(format!("{clock}/live_10ms_packets/{name}"));
        g.throughput(Throughput::Elements(ev.len() as u64));
        g.bench_function("packet_detector", |b| b.iter(|| live(black_box(&pkts))));
        g.finish();
    }
}

fn config() -> Criterion {
    Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3))
}

criterion_group! {
    name = wall;
    config = config();
    targets = benches_wall
}

criterion_group! {
    name = cpu;
    config = config().with_measurement(cputime::CpuTime);
    targets = benches_cpu
}

fn benches_cpu(c: &mut Criterion<cputime::CpuTime>) {
    benches(c, "cpu");
}

fn benches_wall(c: &mut Criterion) {
    benches(c, "wall");
}

fn main() {
    if std::env::args().any(|a| a == "--vs-faery") {
        vs_faery::run();
        return;
    }
    cpu();
    wall();
    Criterion::default().configure_from_args().final_summary();
}
