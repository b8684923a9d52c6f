//! Interop with an independent MAVLink implementation: pymavlink decodes our stream
//! (message types, rates, field values, signatures) and acts as a PX4-like autopilot for
//! the offboard sequence; the probe describes it. Loopback only, bounded in time.
//!
//! Python with pymavlink comes from `subtrack_testkit::python()` (`$SUBTRACK_PYTHON`, else
//! the workspace's `.venv`, created from `tests-py/requirements.txt` on first use). A Python
//! without pymavlink fails the test; it is never skipped.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::{Duration, Instant};

use serde_json::Value;
use subtrack_bridge::bridge::Bridge;
use subtrack_bridge::link::{Event, LinkConfig, LinkState, Px4Command};
use subtrack_bridge::transport::Endpoint;
use subtrack_bridge::{SigningConfig, SigningKey, VelocityCommand};

fn workspace() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn python() -> PathBuf {
    let py = subtrack_testkit::python();
    let ok = Command::new(&py)
        .args(["-c", "import pymavlink"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "pymavlink interop needs Python with pymavlink at {}",
        py.display()
    );
    py
}

struct Peer {
    child: Child,
    stdin: Option<ChildStdin>,
    lines: Receiver<String>,
    port: u16,
}

impl Peer {
    fn start(args: &[&str]) -> Self {
        let script = workspace().join("tests-py/px4_peer.py");
        let mut child = Command::new(python())
            .arg(script)
            .args(["--seconds", "15"])
            .args(args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start the pymavlink peer");
        let stdout = child.stdout.take().unwrap();
        let (tx, lines) = channel();
        std::thread::spawn(move || {
            for l in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(l).is_err() {
                    break;
                }
            }
        });
        let first = lines
            .recv_timeout(Duration::from_secs(20))
            .expect("peer printed no PORT line");
        let port = first
            .strip_prefix("PORT ")
            .and_then(|p| p.parse().ok())
            .expect("PORT line");
        let stdin = child.stdin.take();
        Self {
            child,
            stdin,
            lines,
            port,
        }
    }

    fn endpoint(&self) -> Endpoint {
        Endpoint::UdpOut(std::net::SocketAddr::from(([127, 0, 0, 1], self.port)))
    }

    /// Closes its stdin (it stops) and returns its JSON summary.
    fn finish(mut self) -> Value {
        drop(self.stdin.take());
        let line = self
            .lines
            .recv_timeout(Duration::from_secs(10))
            .expect("peer printed no summary");
        let _ = self.child.wait();
        serde_json::from_str(&line).expect("summary is JSON")
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn key() -> [u8; 32] {
    let mut k = [0u8; 32];
    for (i, b) in k.iter_mut().enumerate() {
        *b = (i as u8).wrapping_mul(37).wrapping_add(11);
    }
    k
}

fn hex(k: &[u8]) -> String {
    k.iter().map(|b| format!("{b:02x}")).collect()
}

fn signing(k: [u8; 32]) -> SigningConfig {
    SigningConfig {
        key: SigningKey(k),
        link_id: 2,
        timestamp_at_t0: 0,
        require_signed_incoming: true,
    }
}

fn run_until(
    b: &mut Bridge,
    limit: Duration,
    cmd: VelocityCommand,
    mut done: impl FnMut(&Bridge) -> bool,
) -> Vec<Event> {
    let end = Instant::now() + limit;
    let mut ev = Vec::new();
    while Instant::now() < end {
        let t = b.now_us();
        b.link_mut().set_velocity(cmd, t);
        ev.extend(b.step(Duration::from_millis(5)).unwrap());
        if done(b) {
            break;
        }
    }
    ev
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

#[test]
fn pymavlink_decodes_our_signed_stream_and_drives_the_offboard_sequence() {
    let peer = Peer::start(&[
        "--key",
        &hex(&key()),
        "--require-signed",
        "--pose",
        "2.5,-1.5,0.3",
    ]);
    let cfg = LinkConfig {
        arm: true,
        setpoint_period_us: 50_000,
        signing: Some(signing(key())),
        ..Default::default()
    };
    let mut b = Bridge::open(&peer.endpoint(), cfg).unwrap();
    let cmd = VelocityCommand { v: 0.6, omega: 0.3 };
    run_until(&mut b, Duration::from_secs(5), cmd, |b| {
        b.link().state() == LinkState::Connected
    });
    assert_eq!(
        b.link().state(),
        LinkState::Connected,
        "no signed heartbeat from pymavlink"
    );
    let t = b.now_us();
    b.link_mut().start_streaming(t).unwrap();
    b.link_mut().request_offboard().unwrap();
    let events = run_until(&mut b, Duration::from_secs(6), cmd, |b| {
        b.link().state() == LinkState::Offboard && b.link().autopilot().is_some_and(|a| a.armed)
    });
    assert_eq!(b.link().state(), LinkState::Offboard, "{events:?}");
    assert!(
        events.contains(&Event::CommandAccepted {
            command: Px4Command::Arm
        }),
        "{events:?}"
    );
    run_until(&mut b, Duration::from_millis(1500), cmd, |_| false);
    let pose = b.link().pose().expect("pose from pymavlink ODOMETRY").pose;
    assert!(
        (pose.x - 2.5).abs() < 1e-4 && (pose.y + 1.5).abs() < 1e-4 && (pose.yaw - 0.3).abs() < 1e-4,
        "{pose:?}"
    );
    let ours = b.tx_counts().values().sum::<u64>();
    drop(b);
    let s = peer.finish();
    eprintln!("pymavlink summary: {s}");

    // Every frame we sent was decoded and its signature verified by pymavlink.
    let decoded: u64 = s["counts"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert!(
        decoded + 2 >= ours && decoded > 40,
        "pymavlink decoded {decoded} of our {ours} frames"
    );
    assert_eq!(s["signed"]["unsigned"], 0);
    assert_eq!(s["signing"]["badsig"], 0);
    assert_eq!(s["bad_data"], 0);
    assert!(s["signing"]["goodsig"].as_u64().unwrap() >= decoded);
    assert_eq!(s["sources"], serde_json::json!(["1/191"]));

    let hb = &s["heartbeat"];
    assert_eq!(hb["type"], 18, "MAV_TYPE_ONBOARD_CONTROLLER");
    assert_eq!(hb["autopilot"], 8, "MAV_AUTOPILOT_INVALID");
    assert_eq!(hb["base_mode"], 0);
    assert_eq!(hb["custom_mode"], 0);
    assert_eq!(hb["system_status"], 4, "MAV_STATE_ACTIVE");
    assert_eq!(hb["mavlink_version"], 3);
    let hb_rate = f(&s["rates"]["HEARTBEAT"]);
    assert!((0.9..=1.1).contains(&hb_rate), "heartbeat {hb_rate} Hz");

    // The PX4-rover mapping: a body velocity of length v = 0.6 pointing
    // ω·(1/RO_YAW_P + T/2) to the left (FRD −y) for a CCW ω = 0.3, every component used.
    let sp = &s["setpoint"];
    assert_eq!(sp["coordinate_frame"], 8, "MAV_FRAME_BODY_NED");
    assert_eq!(sp["type_mask"], 3527);
    let (vx, vy) = (f(&sp["vx"]), f(&sp["vy"]));
    assert!((vx.hypot(vy) - 0.6).abs() < 1e-6, "{sp}");
    let g = subtrack_bridge::Px4RoverGains::default();
    let lead = -0.3 * (1.0 / f64::from(g.yaw_p) + 0.025);
    assert!((vy.atan2(vx) - lead).abs() < 1e-6, "{sp}");
    assert_eq!(f(&sp["vz"]), 0.0);
    assert_eq!(s["dropped_setpoints"], 0, "PX4 took every setpoint");
    assert_eq!(
        (sp["target_system"].clone(), sp["target_component"].clone()),
        (1.into(), 1.into())
    );
    let sp_rate = f(&s["setpoint_rate_in_offboard"]);
    assert!(
        (17.0..=23.0).contains(&sp_rate),
        "setpoint rate {sp_rate} Hz, configured 20"
    );
    let rate = f(&s["rates"]["SET_POSITION_TARGET_LOCAL_NED"]);
    assert!((17.0..=23.0).contains(&rate), "{rate}");

    let cmds = s["commands"].as_array().unwrap();
    let set_mode: Vec<_> = cmds.iter().filter(|c| c["command"] == 176).collect();
    let arm: Vec<_> = cmds.iter().filter(|c| c["command"] == 400).collect();
    // One mode change, or two when the peer judged the stream a few ms short of its
    // second (TEMPORARILY_REJECTED, retried after the 0.5 s back-off, not at once).
    assert!((1..=2).contains(&set_mode.len()), "{cmds:?}");
    if let [a, b] = set_mode[..] {
        assert!(f(&b["t"]) - f(&a["t"]) > 0.45, "{cmds:?}");
    }
    assert_eq!(
        (f(&set_mode[0]["param1"]), f(&set_mode[0]["param2"])),
        (1.0, 6.0)
    );
    assert_eq!(arm.len(), 1);
    assert_eq!(f(&arm[0]["param1"]), 1.0);
    let first_sp_to_mode = f(&set_mode[0]["t"]);
    assert!(
        first_sp_to_mode > 0.9,
        "mode change sent before a second of setpoints"
    );
    assert_eq!(s["final"]["mode"], 6 << 16);
    assert_eq!(s["final"]["armed"], true);
}

#[test]
fn pymavlink_with_another_key_is_rejected_both_ways() {
    let mut other = key();
    other[0] ^= 0xFF;
    let peer = Peer::start(&["--key", &hex(&other), "--require-signed"]);
    let cfg = LinkConfig {
        signing: Some(signing(key())),
        ..Default::default()
    };
    let mut b = Bridge::open(&peer.endpoint(), cfg).unwrap();
    run_until(
        &mut b,
        Duration::from_millis(2500),
        VelocityCommand::default(),
        |_| false,
    );
    assert_eq!(
        b.link().state(),
        LinkState::Disconnected,
        "a wrongly signed heartbeat was accepted"
    );
    assert!(b.link().stats().signature_rejected >= 2);
    assert!(b.parser_stats().bad_signature >= 2);
    drop(b);
    let s = peer.finish();
    assert!(s["signing"]["badsig"].as_u64().unwrap() >= 2, "{s}");
    assert_eq!(s["signing"]["goodsig"], 0);
}

#[test]
fn unsigned_pymavlink_is_rejected_when_signing_is_required() {
    let peer = Peer::start(&[]);
    let cfg = LinkConfig {
        signing: Some(signing(key())),
        ..Default::default()
    };
    let mut b = Bridge::open(&peer.endpoint(), cfg).unwrap();
    run_until(
        &mut b,
        Duration::from_millis(2000),
        VelocityCommand::default(),
        |_| false,
    );
    assert_eq!(b.link().state(), LinkState::Disconnected);
    assert!(
        b.link().stats().signature_rejected >= 10,
        "heartbeats and odometry all rejected"
    );
    drop(b);
    let s = peer.finish();
    // Unsigned pymavlink still decodes our signed frames (it ignores signatures without a key).
    assert!(s["counts"]["HEARTBEAT"].as_u64().unwrap() >= 1);
}

#[test]
fn denied_mode_change_from_pymavlink_is_retried_with_back_off() {
    let peer = Peer::start(&["--refuse-mode", "2"]);
    let mut b = Bridge::open(&peer.endpoint(), LinkConfig::default()).unwrap();
    let cmd = VelocityCommand { v: 0.2, omega: 0.0 };
    run_until(&mut b, Duration::from_secs(5), cmd, |b| {
        b.link().state() == LinkState::Connected
    });
    let t = b.now_us();
    b.link_mut().start_streaming(t).unwrap();
    b.link_mut().request_offboard().unwrap();
    let mut refused = false;
    let end = Instant::now() + Duration::from_secs(5);
    while Instant::now() < end && !refused {
        let ev = run_until(&mut b, Duration::from_millis(50), cmd, |_| false);
        refused = ev.iter().any(|e| {
            matches!(
                e,
                Event::CommandRetrying {
                    command: Px4Command::SetOffboard,
                    ..
                }
            )
        });
    }
    assert!(refused);
    run_until(&mut b, Duration::from_millis(2000), cmd, |_| false);
    assert_eq!(b.link().state(), LinkState::Streaming);
    drop(b);
    let s = peer.finish();
    // Retried after 0.5 s, then after 1 s, 2 s …: never at the poll rate.
    let times: Vec<f64> = s["commands"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| f(&c["t"]))
        .collect();
    assert!((3..=4).contains(&times.len()), "{times:?}");
    let gaps: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    assert!(
        (0.4..0.7).contains(&gaps[0]) && (0.9..1.2).contains(&gaps[1]),
        "{gaps:?}"
    );
}

#[test]
fn probe_describes_a_pymavlink_autopilot() {
    let peer = Peer::start(&["--pose", "1,2,0", "--odometry-hz", "25"]);
    let r = subtrack_bridge::probe::probe(
        &peer.endpoint(),
        Duration::from_secs(2),
        LinkConfig::default(),
    )
    .unwrap();
    let text = r.to_string();
    eprintln!("{text}");
    let a = r.autopilot.expect("autopilot heard");
    assert_eq!(
        a.autopilot,
        subtrack_bridge::common::MavAutopilot::MAV_AUTOPILOT_PX4
    );
    assert_eq!(
        a.vehicle,
        subtrack_bridge::common::MavType::MAV_TYPE_GROUND_ROVER
    );
    assert_eq!(a.mode.name(), "AUTO.LOITER");
    assert!(!a.armed);
    let p = r.pose.expect("pose").pose;
    assert!((p.x - 1.0).abs() < 1e-4 && (p.y - 2.0).abs() < 1e-4 && p.yaw.abs() < 1e-4);
    let rate = |n: &str| {
        r.rates
            .iter()
            .find(|(name, ..)| name == n)
            .map_or(0.0, |r| r.2)
    };
    assert!((18.0..=27.0).contains(&rate("ODOMETRY")), "{text}");
    assert!((0.4..=1.6).contains(&rate("HEARTBEAT")), "{text}");
    for needle in [
        "PX4 on a GROUND_ROVER",
        "mode       AUTO.LOITER",
        "armed      no",
        "ODOMETRY",
        "x 1.000 m, y 2.000 m",
    ] {
        assert!(text.contains(needle), "missing '{needle}' in:\n{text}");
    }
    drop(peer.finish());
}

/// pymavlink decodes the ODOMETRY we send PX4, extensions included: the frame, the
/// estimator type PX4's receiver requires (VISION) and the reset counter.
#[test]
fn pymavlink_decodes_our_odometry_with_its_extensions() {
    use subtrack_bridge::convert::{OdometryFix, odometry_message};
    use subtrack_bridge::wire::Codec;
    let mut codec = Codec::new(1, 191, None);
    let mut hex_frames = Vec::new();
    for (k, counter) in [0u8, 0, 7].into_iter().enumerate() {
        let fix = OdometryFix {
            time_usec: 1_000 + k as u64,
            position: [1.5, 2.0, 0.25],
            orientation: [0.5f32.cos(), 0.0, 0.0, 0.5f32.sin()],
            linear: [0.6, 0.0, 0.0],
            angular: [0.0, 0.0, 0.3],
            pose_covariance: core::array::from_fn(|i| if i % 7 == 0 { 0.01 } else { 0.0 }),
            twist_covariance: [f32::NAN; 36],
            reset_counter: counter,
        };
        let (m, ext) = odometry_message(&fix);
        let f = codec.encode_extended(
            k as u64,
            &subtrack_bridge::common::MavMessage::ODOMETRY(m),
            &ext,
        );
        hex_frames.push(hex(f.as_bytes()));
    }
    let script = r#"
import json, os, sys
os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mav
m = mav.MAVLink(None)
out = []
for line in sys.stdin:
    for msg in m.parse_buffer(bytes.fromhex(line.strip())) or []:
        d = msg.to_dict()
        out.append({k: d[k] for k in ("mavpackettype", "x", "y", "z", "q", "yawspeed", "frame_id",
                    "child_frame_id", "reset_counter", "estimator_type", "pose_covariance")})
print(json.dumps(out))
"#;
    let mut child = Command::new(python())
        .args(["-c", script])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    {
        use std::io::Write;
        let mut stdin = child.stdin.take().unwrap();
        writeln!(stdin, "{}", hex_frames.join("\n")).unwrap();
    }
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success());
    let v: Value = serde_json::from_slice(&out.stdout).unwrap();
    let msgs = v.as_array().unwrap();
    assert_eq!(msgs.len(), 3, "{v}");
    let m = &msgs[0];
    assert_eq!(m["mavpackettype"], "ODOMETRY");
    assert_eq!(m["frame_id"], 20, "MAV_FRAME_LOCAL_FRD");
    assert_eq!(m["child_frame_id"], 12, "MAV_FRAME_BODY_FRD");
    assert_eq!(m["estimator_type"], 2, "MAV_ESTIMATOR_TYPE_VISION");
    assert_eq!(
        (f(&m["x"]), f(&m["y"]), f(&m["z"])),
        (1.5, -2.0, -0.25),
        "FLU -> FRD"
    );
    assert!((f(&m["yawspeed"]) + 0.3).abs() < 1e-6);
    assert!((f(&m["pose_covariance"][0]) - 0.01).abs() < 1e-9);
    assert!((f(&m["pose_covariance"][6]) - 0.01).abs() < 1e-9, "y-y");
    assert_eq!(msgs[1]["reset_counter"], 0);
    assert_eq!(msgs[2]["reset_counter"], 7);
}

/// The yaw gains are read from a pymavlink autopilot by name and replace the config's:
/// pymavlink decodes our PARAM_REQUEST_READ and we decode its PARAM_VALUE.
#[test]
fn px4_rover_gains_are_read_from_a_pymavlink_autopilot() {
    let peer = Peer::start(&["--param", "RO_YAW_P=7.5", "--param", "RO_YAW_RATE_LIM=200"]);
    let mut b = Bridge::open(&peer.endpoint(), LinkConfig::default()).unwrap();
    let ev = run_until(
        &mut b,
        Duration::from_secs(6),
        VelocityCommand::default(),
        |b| {
            b.link().config().profile.px4_rover.yaw_p == 7.5
                && (b.link().config().profile.px4_rover.yaw_rate_limit - 200f32.to_radians()).abs()
                    < 1e-5
        },
    );
    let g = b.link().config().profile.px4_rover;
    assert_eq!(g.yaw_p, 7.5, "{ev:?}");
    assert!(
        (g.yaw_rate_limit - 200f32.to_radians()).abs() < 1e-5,
        "{ev:?}"
    );
    let read: Vec<_> = ev
        .iter()
        .filter_map(|e| match e {
            Event::GainRead {
                name,
                value,
                used: true,
                ..
            } => Some((*name, *value)),
            _ => None,
        })
        .collect();
    assert_eq!(read, [("RO_YAW_P", 7.5), ("RO_YAW_RATE_LIM", 200.0)]);
    let v = peer.finish();
    let requests = v["param_requests"].as_array().unwrap();
    let ids: Vec<&str> = requests.iter().map(|r| r["id"].as_str().unwrap()).collect();
    assert_eq!(ids, ["RO_YAW_P", "RO_YAW_RATE_LIM"], "{v}");
    for r in requests {
        assert_eq!(r["index"], -1);
        assert_eq!(r["target"], serde_json::json!([1, 1]));
    }
}
