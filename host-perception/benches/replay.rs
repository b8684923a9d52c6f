//! Replay speed as a multiple of real time: the 2 s synthetic recording (OS0-128 at
//! 512 columns, EVT 3.0 packets, odometry) through the whole pipeline into an
//! in-memory output MCAP, with the NMPC as the controller (the `subtrack replay`
//! pipeline). Real-time factor = 2 s / the measured time per replay.
#![allow(missing_docs, clippy::unwrap_used, clippy::expect_used)]

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use std::io::Cursor;
use subtrack_core::nmpc::NmpcParams;
use subtrack_perception::fusion::{NmpcController, PacketDetector, default_rig};
use subtrack_perception::replay::synth::{SceneParams, write_scene};
use subtrack_perception::replay::{ReplayConfig, replay_with};

fn bench(c: &mut Criterion) {
    let (log, _) = write_scene(
        Cursor::new(Vec::new()),
        &SceneParams::default(),
        &default_rig(),
    )
    .unwrap();
    let log = log.into_inner();
    let cfg = ReplayConfig {
        progress: false,
        ..Default::default()
    };
    let mut g = c.benchmark_group("replay");
    g.sample_size(10);
    g.bench_function("synthetic_2s_log", |b| {
        b.iter(|| {
            let (s, out) = replay_with(
                Cursor::new(black_box(&log)),
                log.len() as u64,
                Cursor::new(Vec::new()),
                &cfg,
                PacketDetector::default(),
                NmpcController::new(NmpcParams::default()).unwrap(),
            )
            .unwrap();
            black_box((s.fused, out.into_inner().len()))
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
