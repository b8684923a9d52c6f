//! `subtrack sensors listen` against an independent ROS 2 peer (Cyclone DDS,
//! `tests-py/dds/ros2_peer.py`), in a network namespace with only loopback: it records
//! what the peer publishes, and `subtrack replay` reads the recording unchanged; a
//! silent input is named and fails the command.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use subtrack_testkit::{netns, python, workspace_root};

#[path = "run_util/mod.rs"]
mod run_util;
use run_util::assert_peers_accept;

const BIN: &str = env!("CARGO_BIN_EXE_subtrack");
const COUNT: usize = 20;

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("subtrack-listen-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn subtrack(args: &[&str]) -> Output {
    Command::new(BIN).args(args).output().expect("run subtrack")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The `  TOPIC: N` lines of replay's summary.
fn replay_counts(text: &str) -> BTreeMap<String, usize> {
    text.lines()
        .filter_map(|l| {
            let (t, n) = l.trim().split_once(": ")?;
            Some((t.to_owned(), n.split_whitespace().next()?.parse().ok()?))
        })
        .filter(|(t, _): &(String, usize)| t.starts_with('/'))
        .collect()
}

fn peer(args: &[&str]) -> std::process::Child {
    Command::new(python())
        .arg(workspace_root().join("tests-py/dds/ros2_peer.py"))
        .args(args)
        .stdout(Stdio::null())
        .spawn()
        .expect("start the Cyclone DDS peer")
}

#[test]
fn listen_records_what_cyclone_publishes_and_replay_reads_it() {
    if !netns::isolate("listen_records_what_cyclone_publishes_and_replay_reads_it") {
        return;
    }
    let dir = temp_dir("record");
    let (rec, out) = (dir.join("x.mcap"), dir.join("y.mcap"));
    let count = COUNT.to_string();
    // Small clouds (16 x 128 points), 20 of each message at 20 ms: done in about 1 s.
    let mut p = peer(&[
        "publish", "--count", &count, "--rows", "16", "--cols", "128",
    ]);
    let o = subtrack(&[
        "sensors",
        "listen",
        "--seconds",
        "4",
        "--record",
        rec.to_str().unwrap(),
    ]);
    assert!(p.wait().unwrap().success(), "the peer found no reader");
    let err = stderr(&o);
    assert!(o.status.success(), "sensors listen failed: {err}");
    for name in ["lidar", "events", "odometry"] {
        let line = err
            .lines()
            .find(|l| l.starts_with(name))
            .unwrap_or_default();
        assert!(
            line.contains(&format!(": {COUNT} messages")),
            "{name}: {err}"
        );
        assert!(line.contains(" 0 lost"), "{name}: {line}");
    }
    let o = subtrack(&[
        "replay",
        rec.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = stderr(&o);
    assert!(o.status.success(), "replay of the recording failed: {err}");
    let counts = replay_counts(&err);
    for topic in ["/ouster/points", "/event_camera/events", "/odom"] {
        assert_eq!(counts.get(topic), Some(&COUNT), "{topic}: {err}");
    }
    assert!(out.is_file());
    assert_peers_accept(&rec, &out);
    std::fs::remove_dir_all(&dir).unwrap();
}

fn write_config(dir: &Path, text: &str) -> PathBuf {
    let p = dir.join("robot.toml");
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn a_silent_input_is_named_and_fails_the_command() {
    if !netns::isolate("a_silent_input_is_named_and_fails_the_command") {
        return;
    }
    let dir = temp_dir("silent");
    let cfg = write_config(&dir, "[inputs]\nsilence_timeout_s = 0.5\n");
    // Only the odometry is published: the LiDAR and the camera stay silent.
    let mut p = peer(&[
        "publish",
        "--topics",
        "/odom",
        "--count",
        "60",
        "--period-ms",
        "20",
    ]);
    let o = subtrack(&[
        "sensors",
        "listen",
        "--seconds",
        "2.5",
        "--config",
        cfg.to_str().unwrap(),
    ]);
    let _ = p.wait();
    let err = stderr(&o);
    assert!(
        !o.status.success(),
        "must fail when inputs never arrived: {err}"
    );
    assert!(
        err.contains(
            "no message from lidar (ros2 /ouster/points), events (ros2 /event_camera/events)"
        ),
        "{err}"
    );
    assert!(
        err.contains("input lidar (ros2 /ouster/points): nothing yet"),
        "{err}"
    );
    assert!(
        err.contains("no publisher of rt/ouster/points discovered"),
        "{err}"
    );
    let odom = err
        .lines()
        .find(|l| l.starts_with("odometry"))
        .unwrap_or_default();
    assert!(!odom.contains(": 0 messages"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[path = "../host-perception/tests/ouster_util/mod.rs"]
mod ouster_util;

/// The real OS0-32 capture (RNG19 dual returns) sent over loopback into the Ouster UDP
/// input at the sensor's rate, with Cyclone publishing the camera and odometry topics:
/// every frame is recorded as a PointCloud2 that replay reads.
#[test]
fn listen_records_an_ouster_over_udp_as_pointcloud2() {
    if !netns::isolate("listen_records_an_ouster_over_udp_as_pointcloud2") {
        return;
    }
    let name = "OS-0-32-U1_v2.2.0_1024x10";
    let Some(meta) = ouster_util::data(&format!("{name}.json")) else {
        return;
    };
    let packets: Vec<Vec<u8>> = ouster_util::lidar_payloads(&format!("{name}.pcap"))
        .into_iter()
        .filter(|d| d.dst_port == 7502)
        .map(|d| d.payload)
        .collect();
    // Non-legacy profiles: the frame id is the u16 at byte 2 of the packet header.
    let frames: std::collections::BTreeSet<u16> = packets
        .iter()
        .map(|p| u16::from_le_bytes([p[2], p[3]]))
        .collect();
    assert!(!frames.is_empty(), "no lidar packet in the capture");
    let dir = temp_dir("ouster");
    let cfg = write_config(
        &dir,
        &format!(
            "[inputs.lidar]\nkind = \"ouster-udp\"\naddress = \"127.0.0.1\"\n\
             lidar_port = 17502\nimu_port = 17503\nmetadata = \"{}\"\n",
            meta.display()
        ),
    );
    let rec = dir.join("x.mcap");
    let topics = "/event_camera/events,/odom";
    let mut p = peer(&[
        "publish",
        "--topics",
        topics,
        "--count",
        "150",
        "--period-ms",
        "20",
    ]);
    let listen = Command::new(BIN)
        .args(["sensors", "listen", "--seconds", "5", "--record"])
        .arg(&rec)
        .arg("--config")
        .arg(&cfg)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(1500));
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    // 10 Hz x 64 packets: one packet every 1.5 ms, as the sensor sends them.
    for pkt in &packets {
        sock.send_to(pkt, "127.0.0.1:17502").unwrap();
        std::thread::sleep(std::time::Duration::from_micros(1500));
    }
    let o = listen.wait_with_output().unwrap();
    let _ = p.wait();
    let err = stderr(&o);
    assert!(o.status.success(), "sensors listen failed: {err}");
    let lidar = err
        .lines()
        .find(|l| l.starts_with("lidar"))
        .unwrap_or_default();
    let want = format!("ouster-udp 127.0.0.1:17502: {} messages", frames.len());
    assert!(lidar.contains(&want), "want `{want}`: {err}");
    let out = dir.join("y.mcap");
    let o = subtrack(&[
        "replay",
        rec.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = stderr(&o);
    assert!(o.status.success(), "replay of the recording failed: {err}");
    let counts = replay_counts(&err);
    assert_eq!(counts.get("/ouster/points"), Some(&frames.len()), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
