//! Determinism and replay: the same seed gives the same metrics and a byte-identical
//! MCAP log, and replaying that log through the perception crate's replay gives the
//! run's fusion cycles back.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::Cursor;
use subtrack_hil::harness::{LogTarget, SimOptions, pipeline_config, run};
use subtrack_hil::scenario;
use subtrack_perception::fusion::{NmpcController, PacketDetector};
use subtrack_perception::replay::{ReplayConfig, replay_with};

fn logged(seed: u64) -> subtrack_hil::harness::RunOutcome {
    run(
        &scenario::smoke(),
        &SimOptions {
            seed,
            log: LogTarget::Memory,
        },
    )
    .expect("run")
}

#[test]
fn same_seed_same_metrics_and_bytes_and_replay_agrees() {
    let a = logged(11);
    let b = logged(11);
    assert_eq!(a.metrics, b.metrics);
    let (la, lb) = (a.log.as_ref().unwrap(), b.log.as_ref().unwrap());
    assert!(la.len() > 1_000_000, "log of {} bytes", la.len());
    assert!(la == lb, "logs differ ({} vs {} bytes)", la.len(), lb.len());
    let c = logged(12);
    assert_ne!(a.metrics, c.metrics, "another seed gives another run");

    // Replay the log with the simulated robot's settings: the same cycles come out.
    let p = pipeline_config(&scenario::smoke().lidar);
    let cfg = ReplayConfig {
        fusion: p.fusion.clone(),
        events: p.events,
        progress: false,
        ..ReplayConfig::default()
    };
    let (summary, _) = replay_with(
        Cursor::new(la.clone()),
        la.len() as u64,
        Cursor::new(Vec::new()),
        &cfg,
        PacketDetector::new(p.events),
        NmpcController::new(p.nmpc).unwrap(),
    )
    .expect("replay");
    assert!(summary.missing_topics.is_empty(), "{summary:?}");
    assert_eq!(summary.fault_count, 0, "{summary:?}");
    assert_eq!(summary.cycles, a.metrics.cycles, "{summary:?}");
    assert_eq!(summary.fused, a.metrics.fused_cycles, "{summary:?}");
}

/// Prints a digest of one closed-loop run's log. `.ci/run` runs this test in the
/// workspace build and in the simulator crate's own build and compares the two lines:
/// feature unification must not change the numerics (nalgebra's `libm-force`).
#[test]
fn closed_loop_digest() {
    let run = logged(11);
    let log = run.log.as_ref().unwrap();
    // FNV-1a, 64 bit: a stable fingerprint, not a security property.
    let digest = log.iter().fold(0xcbf2_9ce4_8422_2325_u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    });
    println!("closed-loop digest: {digest:016x} ({} bytes)", log.len());
}
