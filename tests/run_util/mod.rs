//! Helpers shared by the `subtrack run` end-to-end tests: the commands a recording
//! holds, replay's commands, messages per topic, and the independent readers' check of a
//! recording and its replay.
#![allow(clippy::unwrap_used, dead_code)]

use std::path::{Path, PathBuf};
use subtrack_perception::replay::log::LogReader;

pub mod live_view;

/// The (stamp ns, v bits, ω bits) of every `TwistStamped` on `topic`, from CDR by hand.
pub fn recorded_commands(file: &Path, topic: &str) -> Vec<(u64, u64, u64)> {
    let f = std::fs::File::open(file).unwrap();
    let len = f.metadata().unwrap().len();
    let mut r = LogReader::new(std::io::BufReader::new(f), len);
    let mut out = Vec::new();
    while let Some(m) = r.next_message().unwrap() {
        if m.channel.topic != topic {
            continue;
        }
        let d = &m.data[4..];
        let sec = u32::from_le_bytes(d[0..4].try_into().unwrap()) as u64;
        let nsec = u32::from_le_bytes(d[4..8].try_into().unwrap()) as u64;
        let slen = u32::from_le_bytes(d[8..12].try_into().unwrap()) as usize;
        let at = (12 + slen).div_ceil(8) * 8;
        let f64_at =
            |i: usize| f64::from_le_bytes(d[at + 8 * i..at + 8 * i + 8].try_into().unwrap());
        out.push((
            sec * 1_000_000_000 + nsec,
            f64_at(0).to_bits(),
            f64_at(5).to_bits(),
        ));
    }
    out
}

/// The (log time ns, v bits, ω bits) of replay's `/subtrack/cmd` (JSON).
pub fn replayed_commands(file: &Path) -> Vec<(u64, u64, u64)> {
    let f = std::fs::File::open(file).unwrap();
    let len = f.metadata().unwrap().len();
    let mut r = LogReader::new(std::io::BufReader::new(f), len);
    let mut out = Vec::new();
    while let Some(m) = r.next_message().unwrap() {
        if m.channel.topic != "/subtrack/cmd" {
            continue;
        }
        // The number texts, parsed with Rust's correctly rounded parser (serde_json's
        // default float parsing may be 1 ulp off).
        let text = std::str::from_utf8(&m.data).unwrap();
        let field = |k: &str| -> f64 {
            let at = text.find(&format!("\"{k}\":")).unwrap() + k.len() + 3;
            let end = text[at..].find([',', '}']).unwrap();
            text[at..at + end].trim().parse().unwrap()
        };
        out.push((m.log_time, field("v").to_bits(), field("omega").to_bits()));
    }
    out
}

/// Messages per topic of an MCAP file.
pub fn topic_counts(file: &Path) -> std::collections::BTreeMap<String, u64> {
    let f = std::fs::File::open(file).unwrap();
    let len = f.metadata().unwrap().len();
    let mut r = LogReader::new(std::io::BufReader::new(f), len);
    let mut out = std::collections::BTreeMap::new();
    while let Some(m) = r.next_message().unwrap() {
        *out.entry(m.channel.topic.clone()).or_insert(0) += 1;
    }
    out
}

/// Every input `run` counted on its exit lines (`stderr`) is in the recording, as many
/// times as it was received, and none is empty.
pub fn assert_recorded_as_received(counts: &std::collections::BTreeMap<String, u64>, stderr: &str) {
    for (input, topic) in [
        ("lidar", "/ouster/points"),
        ("events", "/event_camera/events"),
        ("odometry", "/odom"),
    ] {
        let line = stderr
            .lines()
            .find(|l| l.starts_with(input) && l.ends_with(" messages"))
            .unwrap_or_else(|| panic!("no count of {input} in:\n{stderr}"));
        let n: u64 = line.split_whitespace().nth(1).unwrap().parse().unwrap();
        assert!(n > 0, "{input}: nothing received");
        assert_eq!(
            counts.get(topic).copied(),
            Some(n),
            "{topic} recorded vs received"
        );
    }
}

pub fn only_file(dir: &Path, suffix: &str) -> PathBuf {
    let files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(suffix))
        .collect();
    assert_eq!(
        files.len(),
        1,
        "{suffix} files in {}: {files:?}",
        dir.display()
    );
    files[0].clone()
}

/// Readers nobody here wrote accept both files: the recording is a ROS 2 bag by
/// rosbag2's reader preconditions, every message decoded and re-serialised byte for byte
/// by rosbags' Humble and Jazzy stores (`tests-py/ros/bag_check.py`), and replay's output
/// validates against the official Foxglove schemas (`tests-py/foxglove/validate.mjs`).
pub fn assert_peers_accept(bag: &Path, foxglove_file: &Path) {
    let o = std::process::Command::new(subtrack_testkit::python())
        .arg(subtrack_testkit::workspace_root().join("tests-py/ros/bag_check.py"))
        .arg(bag)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "bag_check.py: {text}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let v: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
    assert_eq!(v["bag"], true, "{v}");
    assert!(v["errors"].as_array().unwrap().is_empty(), "{v}");
    let o = std::process::Command::new("node")
        .arg(subtrack_testkit::foxglove_validator())
        .arg(foxglove_file)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "validate.mjs: {text}{}",
        String::from_utf8_lossy(&o.stderr)
    );
}
