//! Replay under faults: truncated and corrupt files replay what is readable, say where
//! they stopped and still write a valid MCAP; unknown topics are ignored; a missing
//! sensor topic is reported and the node runs on the rest; event streams that lead or
//! lag the scans by a scan still fuse.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use std::collections::BTreeSet;
use std::io::Cursor;
use std::path::PathBuf;
use subtrack_perception::fusion::{PacketDetector, Pursuit, default_rig};
use subtrack_perception::replay::synth::{SceneParams, Truth, write_scene};
use subtrack_perception::replay::{ReplayConfig, Summary, replay_with};

fn fixture() -> Vec<u8> {
    std::fs::read(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/person_walk.mcap"))
        .unwrap()
}

fn replay(bytes: &[u8]) -> (Summary, Vec<u8>) {
    let cfg = ReplayConfig {
        progress: false,
        ..Default::default()
    };
    let (s, out) = replay_with(
        Cursor::new(bytes),
        bytes.len() as u64,
        Cursor::new(Vec::new()),
        &cfg,
        PacketDetector::default(),
        Pursuit::default(),
    )
    .unwrap();
    (s, out.into_inner())
}

/// Reads a whole MCAP strictly (magic, records, summary, CRCs); returns its topics.
fn valid_topics(out: &[u8]) -> BTreeSet<String> {
    let summary = mcap::Summary::read(out)
        .unwrap()
        .expect("output has a summary");
    assert!(summary.stats.is_some());
    let mut topics = BTreeSet::new();
    for m in mcap::MessageStream::new(out).unwrap() {
        topics.insert(m.unwrap().channel.topic.clone());
    }
    topics
}

fn scene(p: SceneParams) -> (Vec<u8>, Truth) {
    let (c, t) = write_scene(Cursor::new(Vec::new()), &p, &default_rig()).unwrap();
    (c.into_inner(), t)
}

#[test]
fn truncated_log_replays_what_is_readable_and_says_where_it_stopped() {
    let full = fixture();
    let (all, _) = replay(&full);
    let cut = &full[..full.len() * 6 / 10];
    let (s, out) = replay(cut);
    let stop = s.stopped.clone().expect("truncation must be reported");
    assert!(
        stop.byte_offset > 0 && stop.byte_offset <= cut.len() as u64,
        "{stop:?}"
    );
    assert!(stop.messages > 0);
    assert!(s.to_string().contains("STOPPED"), "{s}");
    assert!(
        s.cycles > 0 && s.cycles < all.cycles,
        "{} of {}",
        s.cycles,
        all.cycles
    );
    assert!(s.fused > 0);
    assert!(valid_topics(&out).contains("/subtrack/target"));
}

#[test]
fn corrupt_chunk_is_skipped_and_the_chunks_after_it_replay() {
    let mut bad = fixture();
    let n = bad.len();
    for b in &mut bad[n / 2..n / 2 + 64] {
        *b ^= 0x5A;
    }
    let (all, _) = replay(&fixture());
    let (s, out) = replay(&bad);
    assert!(all.is_clean(), "{all}");
    assert!(!s.is_clean(), "{s}");
    assert_eq!(s.damage_count, 1, "{s}");
    let d = &s.damage[0];
    assert!(
        d.byte_offset < n as u64 / 2 && d.error.contains("chunk"),
        "{d:?}"
    );
    // One chunk (one scan's worth) lost, the chunks after it replayed.
    assert!(
        s.cycles + 2 >= all.cycles && s.cycles < all.cycles,
        "{} of {}",
        s.cycles,
        all.cycles
    );
    valid_topics(&out);
    // In uncompressed chunks a flipped byte decodes fine; the chunk CRC catches it and
    // no message of the damaged chunk reaches the node.
    let log = fixture();
    let mut w = mcap::WriteOptions::new()
        .compression(None)
        .chunk_size(Some(256 * 1024))
        .create(Cursor::new(Vec::new()))
        .unwrap();
    for m in mcap::MessageStream::new(&log).unwrap() {
        w.write(&m.unwrap()).unwrap();
    }
    w.finish().unwrap();
    let mut plain = w.into_inner().into_inner();
    let mid = plain.len() / 2;
    plain[mid] ^= 0x01;
    let (s, out) = replay(&plain);
    assert_eq!(s.damage_count, 1, "{s}");
    assert!(s.damage[0].error.contains("CRC"), "{:?}", s.damage);
    assert!(s.cycles + 2 >= all.cycles && s.fault_count == 0, "{s}");
    valid_topics(&out);
    // Not an MCAP at all: nothing to replay, still a valid (empty) output.
    let (s, out) = replay(b"this is not an mcap file");
    assert!(
        s.stopped
            .as_ref()
            .is_some_and(|e| e.error.contains("not an MCAP")),
        "{s}"
    );
    assert_eq!(s.cycles, 0);
    valid_topics(&out);
}

fn short(mut p: SceneParams) -> SceneParams {
    p.duration_us = 1_000_000;
    p
}

#[test]
fn missing_lidar_topic_is_reported_and_the_camera_alone_drives_the_reference() {
    let mut p = short(SceneParams::default());
    p.topics[1] = "/other/points".into();
    let (log, _) = scene(p);
    let (s, out) = replay(&log);
    assert_eq!(s.missing_topics, vec!["/ouster/points".to_string()]);
    assert_eq!(s.ignored_topics, vec!["/other/points".to_string()]);
    assert!(s.to_string().contains("MISSING"));
    assert_eq!(s.fused, 0);
    assert!(s.cases[1] >= 5, "camera-only cycles: {s}");
    assert!(valid_topics(&out).contains("/subtrack/cmd"));
}

#[test]
fn missing_event_topic_runs_on_the_lidar() {
    let mut p = short(SceneParams::default());
    p.topics[0] = "/elsewhere/events".into();
    let (log, _) = scene(p);
    let (s, _) = replay(&log);
    assert_eq!(s.missing_topics, vec!["/event_camera/events".to_string()]);
    assert_eq!(s.cycles, 10, "one cycle per scan: {s}");
    assert_eq!(s.fused, 0);
    assert!(s.lidar_clusters >= 20, "{s}");
}

#[test]
fn events_lagging_or_leading_by_a_scan_still_fuse() {
    for (events_delay_us, cloud_delay_us) in [(0, 0), (100_000, 0), (0, 100_000)] {
        let mut p = short(SceneParams::default());
        p.events_delay_us = events_delay_us;
        p.cloud_delay_us = cloud_delay_us;
        let (log, truth) = scene(p);
        let (s, _) = replay(&log);
        assert_eq!(
            s.cycles, 10,
            "delays {events_delay_us}/{cloud_delay_us}: {s}"
        );
        assert_eq!(s.fused, 8, "delays {events_delay_us}/{cloud_delay_us}: {s}");
        assert_eq!(truth.scans.len(), 10);
    }
}

#[test]
fn evt2_packets_and_lz4_or_uncompressed_chunks_replay_alike() {
    let base = short(SceneParams::default());
    let (log, _) = scene(base.clone());
    let (reference, _) = replay(&log);
    assert_eq!(reference.fused, 8);
    // EVT 2.0 instead of EVT 3.0: the same events, so the same detections.
    let (log2, _) = scene(SceneParams { evt2: true, ..base });
    let (s2, _) = replay(&log2);
    assert_eq!(
        (s2.cycles, s2.fused, s2.event_clusters),
        (reference.cycles, reference.fused, reference.event_clusters)
    );
    // The same messages in lz4 chunks, and in no chunks at all, written by the mcap crate.
    for (name, opts) in [
        (
            "lz4",
            mcap::WriteOptions::new().compression(Some(mcap::Compression::Lz4)),
        ),
        (
            "uncompressed",
            mcap::WriteOptions::new()
                .compression(None)
                .use_chunks(false),
        ),
    ] {
        let mut w = opts.create(Cursor::new(Vec::new())).unwrap();
        for m in mcap::MessageStream::new(&log).unwrap() {
            w.write(&m.unwrap()).unwrap();
        }
        w.finish().unwrap();
        let bytes = w.into_inner().into_inner();
        let (s, _) = replay(&bytes);
        assert_eq!(
            (s.cycles, s.fused, s.fault_count),
            (reference.cycles, reference.fused, 0),
            "{name}: {s}"
        );
    }
}
