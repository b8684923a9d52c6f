//! Every Foxglove message a replay writes, checked against the official Foxglove schemas
//! by an independent validator (`tests-py/foxglove/validate.mjs`: @mcap/core reads the
//! file, the protobuf definitions come from @foxglove/schemas' schema table, ajv checks
//! each message against @foxglove/schemas' JSON Schemas; versions pinned in its
//! package-lock.json, installed by `npm ci` on first use).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use serde_json::Value;
use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::process::Command;
use subtrack_core::nmpc::NmpcParams;
use subtrack_perception::fusion::{NmpcController, PacketDetector};
use subtrack_perception::replay::{McapLogWriter, ReplayConfig, replay_with};

/// Runs the validator on `files`; returns its exit status and one summary per file.
fn validate(files: &[&Path]) -> (bool, Vec<Value>) {
    let out = Command::new("node")
        .arg(subtrack_testkit::foxglove_validator())
        .args(files)
        .output()
        .expect("node");
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert!(
        out.status.code() != Some(2),
        "validator: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let sums = stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    (out.status.success(), sums)
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("subtrack-fox-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn replay_fixture(copy_inputs: bool) -> Vec<u8> {
    let bytes = std::fs::read(
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/person_walk.mcap"),
    )
    .unwrap();
    let cfg = ReplayConfig {
        progress: false,
        copy_inputs,
        ..Default::default()
    };
    let (_, out) = replay_with(
        Cursor::new(&bytes),
        bytes.len() as u64,
        Cursor::new(Vec::new()),
        &cfg,
        PacketDetector::default(),
        NmpcController::new(NmpcParams::default()).unwrap(),
    )
    .unwrap();
    out.into_inner()
}

#[test]
fn every_foxglove_message_of_a_replay_is_valid() {
    let d = scratch("replay");
    let plain = d.join("replay.mcap");
    let copied = d.join("replay-copy.mcap");
    std::fs::write(&plain, replay_fixture(false)).unwrap();
    std::fs::write(&copied, replay_fixture(true)).unwrap();
    let (ok, sums) = validate(&[&plain, &copied]);
    assert!(ok, "{sums:#?}");
    for s in &sums {
        assert!(s["errors"].as_array().unwrap().is_empty(), "{s}");
        let by = &s["by_schema"];
        assert_eq!(
            by["foxglove.FrameTransforms"].as_u64().unwrap_or(0),
            21,
            "{s}"
        );
        for schema in [
            "foxglove.ImageAnnotations",
            "foxglove.SceneUpdate",
            "foxglove.PoseInFrame",
            "foxglove.PosesInFrame",
        ] {
            assert!(by[schema].as_u64().unwrap_or(0) >= 12, "{schema}: {s}");
        }
        // Every Foxglove schema is the SDK's protobuf one: none is JSON.
        assert!(s["encodings"].get("json").is_none_or(|n| n == 1), "{s}");
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// The validator fails a SceneUpdate written in the old, hand-written JSON form
/// (entities without `cylinders`, `lines`, `triangles`, `models`).
#[test]
fn the_validator_rejects_a_stale_scene_update() {
    let d = scratch("stale");
    let path = d.join("stale.mcap");
    let mut w = McapLogWriter::new(Cursor::new(Vec::new()), "").unwrap();
    let msg = serde_json::json!({"deletions": [], "entities": [{
        "timestamp": {"sec": 1, "nsec": 0}, "frame_id": "odom", "id": "t",
        "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": false, "metadata": [],
        "arrows": [], "cubes": [], "spheres": [], "texts": []}]});
    w.write_json("/x", "foxglove.SceneUpdate", "{}", 1, &msg)
        .unwrap();
    std::fs::write(&path, w.finish().unwrap().into_inner()).unwrap();
    let (ok, sums) = validate(&[&path]);
    assert!(!ok, "{sums:#?}");
    let errors = sums[0]["errors"].to_string();
    assert!(errors.contains("cylinders"), "{errors}");
    let _ = std::fs::remove_dir_all(&d);
}
