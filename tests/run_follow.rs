//! `subtrack run` end to end on loopback, in a network namespace with only `lo`: the
//! sensors of a simulated route are published over ROS 2 DDS in real time, a simulated
//! PX4 rover (written from the firmware's source, `subtrack-bridge`'s `sim` feature)
//! speaks MAVLink over UDP on 127.0.0.1, and `subtrack run` runs as a separate process.
//!
//! Asserted, on one run (one route slice keeps CI short):
//! - safe start: no setpoint reaches the autopilot before every input has delivered;
//! - it drives: OFFBOARD entered and non-zero setpoints while following;
//! - an input that stops (all sensors paused 1.5 s) stops the robot (zero setpoints),
//!   and driving resumes after;
//! - the autopilot falling silent for 2.5 s: the link reports it lost, stops commanding,
//!   and re-enters OFFBOARD when it speaks again;
//! - SIGINT: zero setpoints for about 1 s, Hold asked for and taken, exit 0;
//! - record-then-replay parity: `subtrack replay` of the recording computes every
//!   command of the live run bit for bit (the live run's commands are in the recording);
//! - `kill -9` of a second run mid-way: `subtrack recover` saves the completed chunks and
//!   `subtrack replay` reads the result.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use subtrack_bridge::sim::{SimAutopilot, SimConfig, SimFirmware};
use subtrack_perception::replay::log::LogReader;
use subtrack_testkit::netns;

mod run_util;
use run_util::{
    assert_recorded_as_received, only_file, recorded_commands, replayed_commands, topic_counts,
};

const BIN: &str = env!("CARGO_BIN_EXE_subtrack");
/// The slice of the demo route published: log seconds [START, START + LEN).
const START_S: f64 = 8.0;
const LEN_S: f64 = 14.0;
/// Sensor pause (wall seconds after the first message).
const PAUSE: (f64, f64) = (6.0, 7.5);
/// Autopilot silence (wall seconds after the autopilot thread started).
const SILENCE: (f64, f64) = (10.0, 12.5);

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("subtrack-run-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn subtrack(args: &[&str]) -> Output {
    Command::new(BIN).args(args).output().expect("run subtrack")
}

/// What the simulated autopilot saw, sampled every 10 ms.
#[derive(Debug, Clone, Copy)]
struct ApSample {
    t: f64,
    speed: Option<f32>,
    setpoints: u64,
    drive_mode: bool,
    armed: bool,
    custom_mode: u32,
}

struct Autopilot {
    port: u16,
    t0: Instant,
    stop: Arc<AtomicBool>,
    log: Arc<Mutex<Vec<ApSample>>>,
    thread: std::thread::JoinHandle<()>,
}

/// A simulated PX4 rover on 127.0.0.1 answering whoever sends to it; silent during
/// `silence` (seconds after start) when given.
fn autopilot(silence: Option<(f64, f64)>) -> Autopilot {
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(2)))
        .unwrap();
    let port = sock.local_addr().unwrap().port();
    let stop = Arc::new(AtomicBool::new(false));
    let log = Arc::new(Mutex::new(Vec::new()));
    let (s2, l2) = (stop.clone(), log.clone());
    let t0 = Instant::now();
    let thread = std::thread::spawn(move || {
        let mut ap = SimAutopilot::new(SimConfig::for_firmware(SimFirmware::Px4Rover));
        let mut peer = None;
        let mut buf = vec![0u8; 65_536];
        let mut next_sample = 0.0;
        let mut setpoints = 0u64;
        while !s2.load(Ordering::Relaxed) {
            let t_us = t0.elapsed().as_micros() as u64;
            let t = t_us as f64 * 1e-6;
            let silent = silence.is_some_and(|(a, b)| t >= a && t < b);
            ap.set_silent(silent);
            if let Ok((n, from)) = sock.recv_from(&mut buf) {
                peer = Some(from);
                let before = ap.last_setpoint().map(|s| s.1);
                ap.handle_bytes(t_us, &buf[..n]);
                if ap.last_setpoint().map(|s| s.1) != before {
                    setpoints += 1;
                }
            }
            for frame in ap.poll(t_us) {
                if let Some(p) = peer {
                    let _ = sock.send_to(&frame, p);
                }
            }
            if t >= next_sample {
                next_sample = t + 0.01;
                let speed = ap.commanded_velocity(t_us).map(|c| c.v.abs());
                l2.lock().unwrap().push(ApSample {
                    t,
                    speed,
                    setpoints,
                    drive_mode: ap.in_drive_mode(),
                    armed: ap.armed(),
                    custom_mode: ap.custom_mode(),
                });
            }
        }
    });
    Autopilot {
        port,
        t0,
        stop,
        log,
        thread,
    }
}

/// The demo route's sensors, from a simulated run's log.
fn route_log(dir: &Path) -> PathBuf {
    let o = subtrack(&["sim", "--scenario", "demo", "--out", dir.to_str().unwrap()]);
    assert!(
        o.status.success() || dir.join("run.mcap").exists(),
        "sim failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    dir.join("run.mcap")
}

struct Msg {
    topic: String,
    ty: &'static str,
    t_s: f64,
    cdr: Vec<u8>,
}

fn slice(log: &Path) -> Vec<Msg> {
    let f = std::fs::File::open(log).unwrap();
    let len = f.metadata().unwrap().len();
    let mut r = LogReader::new(std::io::BufReader::new(f), len);
    let mut out = Vec::new();
    let mut t0 = None;
    while let Some(m) = r.next_message().unwrap() {
        let ty = match m.channel.topic.as_str() {
            "/ouster/points" => "sensor_msgs/msg/PointCloud2",
            "/event_camera/events" => "event_camera_msgs/msg/EventPacket",
            "/odom" => "nav_msgs/msg/Odometry",
            _ => continue,
        };
        let t = m.log_time as f64 * 1e-9;
        let t0 = *t0.get_or_insert(t);
        let rel = t - t0 - START_S;
        if (0.0..LEN_S).contains(&rel) {
            out.push(Msg {
                topic: m.channel.topic.clone(),
                ty,
                t_s: rel,
                cdr: m.data,
            });
        }
    }
    assert!(
        out.len() > 100,
        "the route log has {} messages in the slice",
        out.len()
    );
    out
}

/// Publishes the slice in real time, skipping the messages of `pause`; returns when the
/// first message was due.
fn publish(msgs: &[Msg], pause: (f64, f64)) -> Instant {
    let mut pubs = subtrack_live::publish::SensorPublisher::new(0).unwrap();
    for m in msgs {
        pubs.advertise(&m.topic, m.ty).unwrap();
    }
    // Discovery: let the subscriber match first.
    std::thread::sleep(Duration::from_secs(2));
    let t0 = Instant::now();
    for m in msgs {
        let due = Duration::from_secs_f64(m.t_s);
        if let Some(w) = due.checked_sub(t0.elapsed()) {
            std::thread::sleep(w);
        }
        if m.t_s >= pause.0 && m.t_s < pause.1 {
            continue;
        }
        pubs.publish(&m.topic, m.ty, &m.cdr, None).unwrap();
    }
    t0
}

/// Starts `subtrack run`; its stderr goes to `rec`.log (a pipe could fill and block it).
/// `config` is added to the shipped defaults.
fn start_run(port: u16, rec: &Path, config: &str) -> Child {
    let log = std::fs::File::create(rec.with_extension("log")).unwrap();
    // The shipped defaults, except that this run may arm the (simulated) rover.
    let cfg = rec.with_extension("toml");
    std::fs::write(&cfg, format!("[mavlink]\narm = true\n{config}")).unwrap();
    Command::new(BIN)
        .args([
            "--config",
            cfg.to_str().unwrap(),
            "run",
            "--autopilot",
            &format!("udpout:127.0.0.1:{port}"),
            "--record",
            rec.to_str().unwrap(),
        ])
        .stdout(Stdio::null())
        .stderr(log)
        .spawn()
        .expect("start subtrack run")
}

#[test]
fn run_follows_stops_safely_records_and_replays_bit_for_bit() {
    // The npm peers are installed here, outside the namespace (npm needs the registry).
    subtrack_testkit::foxglove_validator();
    if !netns::isolate("run_follows_stops_safely_records_and_replays_bit_for_bit") {
        return;
    }
    let dir = temp_dir("e2e");
    let msgs = slice(&route_log(&dir.join("sim")));
    let (rec_a, rec_b) = (dir.join("rec-a"), dir.join("rec-b"));
    let ap_a = autopilot(Some(SILENCE));
    let ap_b = autopilot(None);
    // Run A serves the live view to an independent client; run B serves it (the shipped
    // address) to nobody.
    let live_port = run_util::live_view::free_port();
    let run_a = start_run(
        ap_a.port,
        &rec_a,
        &format!("[live_view]\naddress = \"127.0.0.1:{live_port}\"\n"),
    );
    let mut run_b = start_run(ap_b.port, &rec_b, "");
    let live_file = dir.join("live-a.mcap");
    let client = run_util::live_view::start_client(live_port, &live_file, 120);
    // Run B's viewer leaves 6 s in, mid-route (the sensors start about 2 s in).
    let leaver = run_util::live_view::start_client(8765, &dir.join("live-b.mcap"), 6);
    // A monitor of /subtrack/health (reliable, as the run offers it), for the route.
    let monitor = std::thread::spawn(|| {
        let node = subtrack_dds::DdsNode::new(0).unwrap();
        let mut sub = node
            .subscribe(
                "/subtrack/health",
                "std_msgs/msg/String",
                subtrack_dds::Qos::Reliable,
            )
            .unwrap();
        let end = Instant::now() + Duration::from_secs_f64(LEN_S + 2.0);
        let mut got = Vec::new();
        while Instant::now() < end {
            if let Ok(Some(m)) = sub.recv(Duration::from_millis(200)) {
                let n = u32::from_le_bytes(m.cdr[4..8].try_into().unwrap()) as usize;
                got.push(String::from_utf8_lossy(&m.cdr[8..8 + n - 1]).into_owned());
            }
        }
        got
    });
    let t_pub = publish(&msgs, PAUSE);
    // Sensor time 0 on the autopilot's clock.
    let offset = t_pub.duration_since(ap_a.t0).as_secs_f64();
    // kill -9 of run B after the route; SIGINT to run A.
    std::thread::sleep(Duration::from_millis(300));
    run_b.kill().unwrap();
    let _ = run_b.wait();
    let sigint = ap_a.log.lock().unwrap().last().unwrap().t;
    Command::new("kill")
        .args(["-INT", &run_a.id().to_string()])
        .status()
        .unwrap();
    let out_a = run_a.wait_with_output().unwrap();
    let err_a = std::fs::read_to_string(rec_a.with_extension("log")).unwrap();
    std::thread::sleep(Duration::from_millis(200));
    for ap in [&ap_a, &ap_b] {
        ap.stop.store(true, Ordering::Relaxed);
    }
    let log_a = ap_a.log.lock().unwrap().clone();
    println!("{err_a}");
    assert!(
        out_a.status.success(),
        "run exit {:?}: {err_a}",
        out_a.status
    );
    let _ = (ap_a.thread.join(), ap_b.thread.join());

    // The health topic: the status as JSON, once a second, over DDS.
    let health = monitor.join().unwrap();
    assert!(health.len() >= 8, "{} health messages", health.len());
    assert!(
        health
            .iter()
            .any(|h| h.contains("\"started\":true") && h.contains("\"inputs\":[")),
        "{health:?}"
    );

    // Safe start: no setpoint before the sensors (they begin ~2 s after the start).
    let first_sp = log_a
        .iter()
        .find(|s| s.setpoints > 0)
        .expect("no setpoint ever");
    assert!(
        first_sp.t > offset,
        "first setpoint at {:.2} s, before the first sensor message at {offset:.2} s",
        first_sp.t
    );
    // Driving: OFFBOARD entered, and it moved before the pause.
    let pause_ap = (PAUSE.0 + offset, PAUSE.1 + offset);
    assert!(
        log_a.iter().any(|s| s.drive_mode && s.t < pause_ap.0),
        "no OFFBOARD before the pause"
    );
    let moving = log_a
        .iter()
        .filter(|s| s.t < pause_ap.0 && s.speed.is_some_and(|v| v > 0.05))
        .count();
    assert!(moving > 10, "{moving} samples moving before the pause");
    // The pause: from 0.8 s after it (0.5 s watchdog + a setpoint) to its end, stopped.
    let during: Vec<f32> = log_a
        .iter()
        .filter(|s| s.t > pause_ap.0 + 0.8 && s.t < pause_ap.1)
        .filter_map(|s| s.speed)
        .collect();
    assert!(
        !during.is_empty() && during.iter().all(|&v| v <= 0.011),
        "moving while the sensors were silent: {during:?}"
    );
    // The autopilot's silence: the link reports it lost, and OFFBOARD comes back after.
    assert!(
        err_a.contains("lost"),
        "no heartbeat loss reported:\n{err_a}"
    );
    assert!(
        log_a.iter().any(|s| s.drive_mode && s.t > SILENCE.1 + 0.5),
        "OFFBOARD not re-entered after the autopilot spoke again"
    );
    // SIGINT: zero setpoints, then Hold (AUTO.LOITER).
    let after: Vec<&ApSample> = log_a.iter().filter(|s| s.t > sigint + 0.1).collect();
    assert!(
        after
            .iter()
            .filter(|s| !s.drive_mode)
            .all(|s| s.custom_mode == 0x0304_0000),
        "not in Hold after the stop"
    );
    assert_eq!(
        log_a.last().unwrap().custom_mode,
        0x0304_0000,
        "the run ended outside Hold"
    );
    let zero_window: Vec<f32> = after
        .iter()
        .filter(|s| s.t < sigint + 0.9 && s.drive_mode)
        .filter_map(|s| s.speed)
        .collect();
    assert!(
        zero_window.len() > 20 && zero_window.iter().all(|&v| v <= 0.011),
        "{zero_window:?}"
    );
    assert!(
        err_a.contains("hold requested true, confirmed true"),
        "{err_a}"
    );

    // It armed the rover (mavlink.arm = true), so it disarmed it.
    assert!(log_a.iter().any(|s| s.armed), "never armed");
    assert!(!log_a.last().unwrap().armed, "still armed after the stop");
    assert!(err_a.contains("disarm sent true"), "{err_a}");

    // Parity: replay of the recording computes the live run's commands bit for bit.
    let file_a = only_file(&rec_a, ".mcap");
    let live = recorded_commands(&file_a, "/subtrack/run/cmd");
    // The recording is complete: every message the run took in is in it.
    assert_recorded_as_received(&topic_counts(&file_a), &err_a);
    let out = dir.join("replay-a.mcap");
    let o = subtrack(&[
        "replay",
        file_a.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        o.status.success(),
        "replay: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let replayed = replayed_commands(&out);
    assert!(live.len() > 50, "{} live commands", live.len());
    assert!(
        live.iter().any(|c| f64::from_bits(c.1) > 0.05),
        "the live run never drove"
    );
    assert_eq!(live.len(), replayed.len(), "cycles live vs replay");
    for (i, (a, b)) in live.iter().zip(&replayed).enumerate() {
        assert_eq!(a, b, "command {i}: live (t, v, ω bits) vs replay");
    }
    // The recording is a bag ROS 2 tools take, its replay a file Foxglove takes.
    run_util::assert_peers_accept(&file_a, &out);
    // The live view served what replay wrote, to a client nobody here wrote.
    let summary = run_util::live_view::finish_client(client, true);
    run_util::live_view::assert_live_matches_replay(&live_file, &out, &summary, &err_a);

    // kill -9: the recording's completed chunks are recovered and replayed.
    let part = only_file(&rec_b, ".mcap.part");
    let o = subtrack(&["recover", part.to_str().unwrap()]);
    assert!(
        o.status.success(),
        "recover: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let fixed = PathBuf::from(part.to_string_lossy().trim_end_matches(".part"));
    let o = subtrack(&[
        "replay",
        fixed.to_str().unwrap(),
        "--out",
        dir.join("replay-b.mcap").to_str().unwrap(),
    ]);
    let text = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "replay of the recovered file: {text}");
    let n = recorded_commands(&fixed, "/subtrack/run/cmd").len();
    assert!(n > 20, "only {n} commands recovered after kill -9");
    // Its viewer left about 4 s into the 14 s route, and run B went on cycling.
    let left = run_util::live_view::finish_client(leaver, false);
    assert!(left["messages"].as_u64().unwrap() > 0, "{left}");
    assert!(
        n * 10 >= live.len() * 6,
        "run B: {n} commands recovered, run A made {}",
        live.len()
    );
    let _ = std::fs::remove_dir_all(&dir);
}
