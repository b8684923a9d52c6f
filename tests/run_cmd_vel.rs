//! `subtrack run` with `[autopilot] kind = "ros2-cmd-vel"`, end to end in a network
//! namespace with only `lo`: a simulated route's sensors are published over ROS 2 DDS in
//! real time, and an independent ROS 2 peer (Eclipse Cyclone DDS, `tests-py/dds/
//! ros2_peer.py`, the upstream Twist layout, a reliable keep-last-10 reader as base
//! drivers make) subscribes to `/cmd_vel` in place of the base driver.
//!
//! Asserted:
//! - wire format and QoS: Cyclone receives Twists (none if the writer were best effort)
//!   whose linear.x and angular.z are exactly the v and ω `run` recorded as handed out,
//!   and whose other four fields are 0 (a wrong layout puts them elsewhere);
//! - the zero-twist watchdog: once the odometry stops (the other sensors still flowing),
//!   every Twist is zero within `perception_stale_s` + a margin, and zeros keep coming at
//!   the command rate (20 Hz) — a driver that keeps the last twist stops;
//! - a stalled pipeline (`--fault-stall-pipeline`, the loop that runs the node and the
//!   solver stops turning for 1.5 s): Twists keep coming at the command rate from their
//!   own thread, and they are zeros once the last command is older than the timeout;
//! - SIGINT: exit 0, about 1 s of zero twists, the last Twist received is a zero.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use subtrack_perception::replay::log::LogReader;
use subtrack_testkit::{netns, python, workspace_root};

mod run_util;
use run_util::{only_file, recorded_commands};

const BIN: &str = env!("CARGO_BIN_EXE_subtrack");
/// The slice of the smoke route published: log seconds [START, START + LEN).
const START_S: f64 = 1.0;
const LEN_S: f64 = 8.5;
/// The odometry stops this long after the first message (the other sensors go on).
const ODOM_STOP_S: f64 = 5.0;
/// `mavlink.perception_stale_s`, the input watchdog's limit (shipped default).
const STALE_S: f64 = 0.5;
/// `autopilot.cmd_vel_hz` (shipped default).
const RATE_HZ: f64 = 20.0;
/// `autopilot.cmd_vel_timeout_s` (shipped default).
const TIMEOUT_S: f64 = 0.5;
/// The injected pipeline stall, seconds after `run` started: before the odometry stops.
const STALL: &str = "3.5:1.5";

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("subtrack-cmdvel-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

struct Msg {
    topic: String,
    ty: &'static str,
    t_s: f64,
    cdr: Vec<u8>,
}

/// The smoke route's sensor messages in the slice, from a simulated run's log.
fn slice(dir: &Path) -> Vec<Msg> {
    let o = Command::new(BIN)
        .args(["sim", "--scenario", "smoke", "--out", dir.to_str().unwrap()])
        .output()
        .unwrap();
    let log = dir.join("run.mcap");
    assert!(
        log.exists(),
        "sim failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let f = std::fs::File::open(&log).unwrap();
    let len = f.metadata().unwrap().len();
    let mut r = LogReader::new(std::io::BufReader::new(f), len);
    let (mut out, mut t0) = (Vec::new(), None);
    while let Some(m) = r.next_message().unwrap() {
        let ty = match m.channel.topic.as_str() {
            "/ouster/points" => "sensor_msgs/msg/PointCloud2",
            "/event_camera/events" => "event_camera_msgs/msg/EventPacket",
            "/odom" => "nav_msgs/msg/Odometry",
            _ => continue,
        };
        let t = m.log_time as f64 * 1e-9;
        let rel = t - *t0.get_or_insert(t) - START_S;
        if (0.0..LEN_S).contains(&rel) {
            out.push(Msg {
                topic: m.channel.topic.clone(),
                ty,
                t_s: rel,
                cdr: m.data,
            });
        }
    }
    assert!(out.len() > 100, "{} messages in the slice", out.len());
    out
}

/// Publishes the slice in real time (odometry only before `ODOM_STOP_S`); returns the
/// wall time of the first message and of the last odometry sent.
fn publish(msgs: &[Msg]) -> (Instant, Instant) {
    let mut pubs = subtrack_live::publish::SensorPublisher::new(0).unwrap();
    for m in msgs {
        pubs.advertise(&m.topic, m.ty).unwrap();
    }
    assert!(
        pubs.wait_matched(Duration::from_secs(20)).is_empty(),
        "run never subscribed"
    );
    std::thread::sleep(Duration::from_millis(500));
    let t0 = Instant::now();
    let mut last_odom = t0;
    for m in msgs {
        if m.topic == "/odom" && m.t_s >= ODOM_STOP_S {
            continue;
        }
        if let Some(w) = Duration::from_secs_f64(m.t_s).checked_sub(t0.elapsed()) {
            std::thread::sleep(w);
        }
        pubs.publish(&m.topic, m.ty, &m.cdr, None).unwrap();
        if m.topic == "/odom" {
            last_odom = Instant::now();
        }
    }
    (t0, last_odom)
}

/// One Twist Cyclone received: when, and its six fields (f64 bit patterns).
#[derive(Debug, Clone, Copy)]
struct Got {
    at: Instant,
    /// The wall clock then, ns since the epoch (the recording's log times).
    wall_ns: u64,
    linear: [u64; 3],
    angular: [u64; 3],
}

impl Got {
    fn v(&self) -> f64 {
        f64::from_bits(self.linear[0])
    }
    fn omega(&self) -> f64 {
        f64::from_bits(self.angular[2])
    }
    fn is_zero(&self) -> bool {
        self.v() == 0.0 && self.omega() == 0.0
    }
}

fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
}

/// The `std_msgs/String` texts of `topic` in the recording, with their log times (ns).
fn recorded_texts(file: &Path, topic: &str) -> Vec<(u64, String)> {
    let f = std::fs::File::open(file).unwrap();
    let len = f.metadata().unwrap().len();
    let mut r = LogReader::new(std::io::BufReader::new(f), len);
    let mut out = Vec::new();
    while let Some(m) = r.next_message().unwrap() {
        if m.channel.topic == topic {
            let n = u32::from_le_bytes(m.data[4..8].try_into().unwrap()) as usize;
            let text = String::from_utf8_lossy(&m.data[8..8 + n - 1]).into_owned();
            out.push((m.log_time, text));
        }
    }
    out
}

fn bits3(v: &Value) -> [u64; 3] {
    let a: Vec<u64> = v
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_u64().unwrap())
        .collect();
    [a[0], a[1], a[2]]
}

/// The Cyclone peer reading `/cmd_vel`; its Twists collected with their arrival time.
fn cyclone_base() -> (Child, Arc<Mutex<Vec<Got>>>) {
    let mut child = Command::new(python())
        .arg(workspace_root().join("tests-py/dds/ros2_peer.py"))
        .args(["subscribe", "--topics", "/cmd_vel", "--seconds", "120"])
        .args(["--expect", "1000000"])
        .stdout(Stdio::piped())
        .spawn()
        .expect("start the Cyclone DDS peer");
    let out = child.stdout.take().unwrap();
    let got = Arc::new(Mutex::new(Vec::new()));
    let g2 = got.clone();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines() {
            let Ok(line) = line else { break };
            let v: Value = serde_json::from_str(&line).expect("peer prints JSON");
            if v.get("ready").is_some() {
                let _ = tx.send(());
                continue;
            }
            let f = &v["fields"];
            g2.lock().unwrap().push(Got {
                at: Instant::now(),
                wall_ns: wall_ns(),
                linear: bits3(&f["linear"]),
                angular: bits3(&f["angular"]),
            });
        }
    });
    rx.recv_timeout(Duration::from_secs(60))
        .expect("the Cyclone peer never got ready");
    (child, got)
}

#[test]
fn run_publishes_twists_a_ros_base_reads_and_zeros_when_odometry_stops() {
    if !netns::isolate("run_publishes_twists_a_ros_base_reads_and_zeros_when_odometry_stops") {
        return;
    }
    let dir = temp_dir("e2e");
    let msgs = slice(&dir.join("sim"));
    let (mut peer, got) = cyclone_base();
    let cfg = dir.join("cmd_vel.toml");
    // The shipped defaults with the ROS base profile; reverse is allowed with it.
    std::fs::write(
        &cfg,
        "[autopilot]\nkind = \"ros2-cmd-vel\"\n[nmpc]\nv_min = -0.3\n",
    )
    .unwrap();
    let rec = dir.join("rec");
    let log = dir.join("run.err");
    let run = Command::new(BIN)
        .args(["--config", cfg.to_str().unwrap(), "run", "--record"])
        .arg(&rec)
        .args(["--fault-stall-pipeline", STALL])
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let (t0, last_odom) = publish(&msgs);
    std::thread::sleep(Duration::from_millis(300));
    let t_int = Instant::now();
    Command::new("kill")
        .args(["-INT", &run.id().to_string()])
        .status()
        .unwrap();
    let status = run.wait_with_output().unwrap().status;
    std::thread::sleep(Duration::from_millis(500));
    let _ = peer.kill();
    let _ = peer.wait();
    let err = std::fs::read_to_string(&log).unwrap();
    println!("--- run\n{err}");
    assert!(status.success(), "run exit {status}");
    let got = got.lock().unwrap().clone();

    // Wire format: only linear.x and angular.z carry anything, and they are exactly the
    // v and ω run handed out (recorded as f64 of the f32 command).
    assert!(
        got.len() > 50,
        "{} Twists reached the Cyclone reader",
        got.len()
    );
    for g in &got {
        assert_eq!(
            [g.linear[1], g.linear[2], g.angular[0], g.angular[1]],
            [0; 4],
            "{g:?}"
        );
    }
    let file = only_file(&rec, ".mcap");
    let handed: std::collections::BTreeSet<(u64, u64)> =
        recorded_commands(&file, "/subtrack/run/setpoint")
            .iter()
            .map(|c| (c.1, c.2))
            .collect();
    let moving: Vec<&Got> = got.iter().filter(|g| !g.is_zero()).collect();
    println!(
        "{} Twists received, {} non-zero, {} distinct commands handed out",
        got.len(),
        moving.len(),
        handed.len()
    );
    assert!(
        moving.len() >= 20,
        "only {} non-zero Twists: the robot was never driven",
        moving.len()
    );
    for g in &moving {
        assert!(
            handed.contains(&(g.linear[0], g.angular[2])),
            "Twist v {} ω {} was never handed out by run",
            g.v(),
            g.omega()
        );
    }
    assert!(got[0].at > t0, "a Twist before the first sensor message");

    // The stall: the recovery's log time and how long the loop stood still.
    let links = recorded_texts(&file, "/subtrack/run/link");
    let (t_back, back) = links
        .iter()
        .find(|(_, l)| l.starts_with("watchdog: stage pipeline turns again after"))
        .expect("the stall's end is in the recording");
    let stalled_ms: u64 = back
        .split_whitespace()
        .nth(6)
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("{back}"));
    assert!(stalled_ms >= 1_400, "{back} (1.5 s injected)");
    let t_stall = t_back - stalled_ms * 1_000_000;
    let during: Vec<&Got> = got
        .iter()
        .filter(|g| g.wall_ns >= t_stall && g.wall_ns < *t_back)
        .collect();
    let due = stalled_ms as f64 * 1e-3 * RATE_HZ;
    assert!(
        during.len() as f64 >= 0.8 * due,
        "{} Twists during the {stalled_ms} ms stall, {due:.0} due",
        during.len()
    );
    let stale_from = t_stall + ((TIMEOUT_S + 0.3) * 1e9) as u64;
    for g in during.iter().filter(|g| g.wall_ns >= stale_from) {
        assert!(
            g.is_zero(),
            "v {} ω {} {} ms into the stall",
            g.v(),
            g.omega(),
            (g.wall_ns - t_stall) / 1_000_000
        );
    }

    // The zero-twist watchdog after the odometry stopped.
    let zero_from = last_odom + Duration::from_secs_f64(STALE_S + 0.3);
    for g in got.iter().filter(|g| g.at >= zero_from) {
        assert!(
            g.is_zero(),
            "v {} ω {} at {:.2} s after the last odometry",
            g.v(),
            g.omega(),
            (g.at - last_odom).as_secs_f64()
        );
    }
    let (a, b) = (
        last_odom + Duration::from_secs(1),
        t0 + Duration::from_secs_f64(LEN_S),
    );
    let n = got.iter().filter(|g| g.at >= a && g.at < b).count();
    let want = (b - a).as_secs_f64() * RATE_HZ;
    assert!(
        n as f64 >= 0.8 * want && n as f64 <= 1.25 * want,
        "{n} zero Twists while odometry was silent, {want:.0} due at {RATE_HZ} Hz"
    );

    // The stop: about 1 s of zeros at the rate, and a zero is the last word.
    let stop_n = got.iter().filter(|g| g.at >= t_int).count() as f64;
    assert!(
        (0.75 * RATE_HZ..=1.3 * RATE_HZ).contains(&stop_n),
        "{stop_n} Twists after SIGINT: 1 s at {RATE_HZ} Hz due"
    );
    assert!(got.last().unwrap().is_zero());
    let zeros: f64 = err
        .split("stop: ")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no stop line:\n{err}"));
    assert!(
        (0.75 * RATE_HZ..=1.3 * RATE_HZ).contains(&zeros),
        "run reports {zeros} zero Twists in its 1 s stop"
    );
    let _ = std::fs::remove_dir_all(&dir);
}
