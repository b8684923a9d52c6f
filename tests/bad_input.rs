//! Bad input over every command, run on the built binary: each case gives the exit
//! code it must end with (docs/cli.md) and a phrase standard error must contain. No
//! case may panic (exit 101), abort (134) or run past its time cap, and no input may
//! change. Every file lives in a temporary folder made for the run.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use std::io::{Cursor, Read};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use subtrack_perception::replay::McapLogWriter;
use subtrack_perception::replay::log::LogReader;
use subtrack_perception::ros::{Header, Odometry, Pose, Time};

const BIN: &str = env!("CARGO_BIN_EXE_subtrack");
/// Per case: the slowest (a replay of the 2 s fixture) takes well under a second.
const CAP: Duration = Duration::from_secs(60);
/// Per case: a virtual-memory cap (KiB) far above any honest run, far below the
/// terabytes a trusted length field would ask for.
const MEM_KIB: u64 = 4 << 20;

fn workdir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("subtrack-bad-input-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn fixture() -> Vec<u8> {
    std::fs::read(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("host-perception/tests/fixtures/person_walk.mcap"),
    )
    .unwrap()
}

/// A small EVT 3.0 recording: a header, then time words and a few events.
fn evt3() -> Vec<u8> {
    let mut b = b"% evt 3.0\n% format EVT3;height=720;width=1280\n% end\n".to_vec();
    for i in 0..2000u16 {
        for w in [
            0x8000u16,
            0x6000 | (i & 0xFFF),
            (i % 700) & 0x7FF,
            0x2000 | (i % 1200),
        ] {
            b.extend_from_slice(&w.to_le_bytes());
        }
    }
    b
}

/// How a case runs the binary.
#[derive(Clone, Copy, PartialEq)]
enum Io {
    /// Standard streams captured.
    Normal,
    /// Standard output a pipe whose reader has gone.
    StdoutGone,
    /// Standard error a pipe whose reader has gone.
    StderrGone,
    /// Standard output closed before the start (`>&-`).
    StdoutClosed,
}

struct Case {
    name: &'static str,
    args: Vec<String>,
    io: Io,
    code: i32,
    stderr: &'static str,
}

fn case(name: &'static str, args: &[&str], code: i32, stderr: &'static str) -> Case {
    Case {
        name,
        args: args.iter().map(|s| s.to_string()).collect(),
        io: Io::Normal,
        code,
        stderr,
    }
}

fn with_io(mut c: Case, io: Io) -> Case {
    c.io = io;
    c
}

/// Runs a case under the memory and time caps; returns (exit code, stderr).
fn run(c: &Case, dir: &Path) -> (i32, String) {
    let redirect = if c.io == Io::StdoutClosed { " >&-" } else { "" };
    // A reader that goes away is gone before the command writes (no race).
    let wait = if matches!(c.io, Io::StdoutGone | Io::StderrGone) {
        "sleep 0.3; "
    } else {
        ""
    };
    let script = format!("ulimit -v {MEM_KIB}; {wait}exec \"$0\" \"$@\"{redirect}");
    let mut cmd = Command::new("sh");
    cmd.arg("-c")
        .arg(script)
        .arg(BIN)
        .args(&c.args)
        .current_dir(dir);
    cmd.stdin(Stdio::null());
    cmd.stdout(if c.io == Io::StdoutClosed {
        Stdio::inherit()
    } else {
        Stdio::piped()
    });
    cmd.stderr(Stdio::piped());
    let mut child = cmd.spawn().unwrap();
    let mut out = child.stdout.take();
    let mut err = child.stderr.take();
    if c.io == Io::StdoutGone {
        drop(out.take());
    }
    if c.io == Io::StderrGone {
        drop(err.take());
    }
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        if let Some(mut e) = err {
            let _ = e.read_to_string(&mut s);
        }
        s
    });
    let drain = std::thread::spawn(move || {
        if let Some(mut o) = out {
            let _ = std::io::copy(&mut o, &mut std::io::sink());
        }
    });
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > CAP {
            let _ = child.kill();
            panic!("{}: still running after {CAP:?} (a hang)", c.name);
        }
        std::thread::sleep(Duration::from_millis(10));
    };
    drain.join().unwrap();
    let stderr = reader.join().unwrap();
    (status.code().unwrap_or(-1), stderr)
}

/// A log whose every odometry pose is NaN.
fn nan_odometry() -> Vec<u8> {
    let mut w = McapLogWriter::new(Cursor::new(Vec::new()), "ros2").unwrap();
    for i in 0..20u64 {
        let t = 1_000_000_000 + i * 50_000_000;
        let header = Header {
            stamp: Time::from_nanos(t),
            frame_id: "odom".into(),
        };
        let pose = Pose {
            position: [f64::NAN, f64::INFINITY, 0.0],
            orientation: [0.0, 0.0, f64::NAN, 1.0],
        };
        w.write_odometry(
            "/odom",
            t,
            &Odometry::planar(header, "base_link", pose, 0.0, 0.0),
        )
        .unwrap();
    }
    w.finish().unwrap().into_inner()
}

/// The fixture with its messages written in reverse file order.
fn reversed(log: &[u8]) -> Vec<u8> {
    let mut r = LogReader::new(Cursor::new(log), log.len() as u64);
    let mut msgs = Vec::new();
    while let Some(m) = r.next_message().unwrap() {
        msgs.push(m);
    }
    let mut w = McapLogWriter::new(Cursor::new(Vec::new()), "ros2").unwrap();
    for m in msgs.iter().rev() {
        let s = m.channel.schema.as_ref().unwrap();
        w.write_raw(
            &m.channel.topic,
            &s.name,
            &s.encoding,
            &s.data,
            "cdr",
            m.log_time,
            &m.data,
        )
        .unwrap();
    }
    w.finish().unwrap().into_inner()
}

/// The fixture with the length field of the record after the header set to 2^40.
fn huge_length(log: &[u8]) -> Vec<u8> {
    let mut d = log.to_vec();
    let first = 8 + 9 + u64::from_le_bytes(d[9..17].try_into().unwrap()) as usize;
    d[first + 1..first + 9].copy_from_slice(&(1u64 << 40).to_le_bytes());
    d
}

fn write_inputs(dir: &Path) -> Vec<(&'static str, Vec<u8>)> {
    let log = fixture();
    let n = log.len();
    let mut flipped = log.clone();
    flipped[n / 2] ^= 0xFF;
    let files = vec![
        ("in.raw", evt3()),
        ("in.mcap", log.clone()),
        ("huge.mcap", huge_length(&log)),
        ("cut.mcap", log[..n * 6 / 10].to_vec()),
        ("flip.mcap", flipped),
        ("text.mcap", b"not an MCAP file\n".to_vec()),
        ("empty.mcap", Vec::new()),
        ("nan.mcap", nan_odometry()),
        ("reversed.mcap", reversed(&log)),
        ("empty.dat", Vec::new()),
        (
            "short.dat",
            b"% Version 2\n% Width 640\n% Height 480\n".to_vec(),
        ),
        ("bad.toml", b"[events]\nwindow_ms = -1.0\n".to_vec()),
        (
            "band.toml",
            b"[events]\nband_hz = [0.001, 0.002]\n".to_vec(),
        ),
        (
            "band3.toml",
            b"[events]\nband_hz = [8.0, 12.0, 16.0]\n".to_vec(),
        ),
        ("window.toml", b"[events]\nwindow_ms = 1e-30\n".to_vec()),
        ("setpoint.toml", b"[mavlink]\nsetpoint_hz = 1e30\n".to_vec()),
        ("url.toml", b"[mavlink]\nurl = \"udpout:\"\n".to_vec()),
        (
            "compid.toml",
            b"[mavlink]\nautopilot_component_id = 0\n".to_vec(),
        ),
        ("horizon.toml", b"[nmpc]\nhorizon_s = 3.0\n".to_vec()),
        (
            "standoff.toml",
            b"[fusion]\nstandoff = 3.0\nfollow_distance = 3.5\n".to_vec(),
        ),
        // A header-less EVT 3.0 stream whose first word's low byte is 0x25 ('%').
        (
            "percent.raw",
            evt3()[b"% evt 3.0\n% format EVT3;height=720;width=1280\n% end\n".len()..]
                .iter()
                .enumerate()
                .map(|(i, &b)| if i == 0 { 0x25 } else { b })
                .collect(),
        ),
        (
            "huge.json",
            include_str!("../docs/examples/nmpc_follow.json")
                .replace("\"x\": 2.6", "\"x\": 1e39")
                .into_bytes(),
        ),
    ];
    for (name, bytes) in &files {
        std::fs::write(dir.join(name), bytes).unwrap();
    }
    std::fs::create_dir_all(dir.join("folder.mcap")).unwrap();
    std::os::unix::fs::symlink("in.raw", dir.join("link.raw")).unwrap();
    std::os::unix::fs::symlink("in.mcap", dir.join("link.mcap")).unwrap();
    files
}

fn cases() -> Vec<Case> {
    vec![
        // 16: a configuration the simulation would not read is refused by name.
        case(
            "demo --config",
            &["--config", "standoff.toml", "demo", "--out", "d"],
            2,
            "does not read a configuration",
        ),
        case(
            "sim --config",
            &["--config", "standoff.toml", "sim", "--scenario", "demo"],
            2,
            "drop --config",
        ),
        // 19: an external autopilot that never answers is named, after 10 s, not 64.
        case(
            "sim --autopilot, nothing there",
            &[
                "sim",
                "--scenario",
                "camera-dropout",
                "--autopilot",
                "udpin:127.0.0.1:0",
            ],
            1,
            "no autopilot answered in 10 s",
        ),
        // 20: a '%' that starts binary data is not taken for a header.
        case(
            "events decode, header-less 0x25",
            &["events", "decode", "percent.raw", "-o", "p.csv"],
            3,
            "holding binary data",
        ),
        // 20: a number no 32-bit float holds is named by its path, not "pose x".
        case(
            "nmpc, 1e39",
            &["nmpc", "--problem", "huge.json"],
            1,
            "observation.both.x = 1e39 is out of range",
        ),
        // 1: lengths that would allocate terabytes.
        case(
            "replay, chunk length 2^40",
            &["replay", "huge.mcap", "--out", "o1.mcap"],
            3,
            "claims",
        ),
        case(
            "lidar detect, chunk length 2^40",
            &["lidar", "detect", "huge.mcap"],
            3,
            "claims",
        ),
        // 2, 3: closed pipes.
        with_io(
            case("config defaults | (gone)", &["config", "defaults"], 141, ""),
            Io::StdoutGone,
        ),
        with_io(
            case("sim --list | (gone)", &["sim", "--list"], 141, ""),
            Io::StdoutGone,
        ),
        with_io(
            case(
                "lidar detect | (gone)",
                &["lidar", "detect", "in.mcap"],
                141,
                "",
            ),
            Io::StdoutGone,
        ),
        with_io(
            case(
                "events decode 2>(gone)",
                &["events", "decode", "in.raw", "-o", "o.csv"],
                0,
                "",
            ),
            Io::StderrGone,
        ),
        with_io(
            case(
                "replay 2>(gone)",
                &["replay", "in.mcap", "--out", "o2.mcap"],
                0,
                "",
            ),
            Io::StderrGone,
        ),
        // 4, 5, 6: output = input.
        case(
            "events decode IN -o IN",
            &["events", "decode", "in.raw", "-o", "in.raw"],
            2,
            "it is the input",
        ),
        case(
            "events decode IN -o symlink",
            &["events", "decode", "in.raw", "-o", "link.raw"],
            2,
            "it is the input",
        ),
        case(
            "events decode symlink -o ./IN",
            &["events", "decode", "link.raw", "-o", "./in.raw"],
            2,
            "it is the input",
        ),
        case(
            "replay IN --out IN",
            &["replay", "in.mcap", "--out", "in.mcap"],
            2,
            "it is the input",
        ),
        case(
            "replay IN --out symlink",
            &["replay", "in.mcap", "--out", "link.mcap"],
            2,
            "it is the input",
        ),
        // 7: damaged or foreign files.
        case(
            "replay truncated",
            &["replay", "cut.mcap", "--out", "o3.mcap"],
            3,
            "input damaged",
        ),
        case(
            "replay flipped byte",
            &["replay", "flip.mcap", "--out", "o4.mcap"],
            3,
            "CRC mismatch",
        ),
        case(
            "replay text",
            &["replay", "text.mcap", "--out", "o5.mcap"],
            3,
            "not an MCAP",
        ),
        case(
            "replay empty",
            &["replay", "empty.mcap", "--out", "o6.mcap"],
            3,
            "not an MCAP",
        ),
        case(
            "replay a RAW file",
            &["replay", "in.raw", "--out", "o7.mcap"],
            3,
            "not an MCAP",
        ),
        case(
            "replay a folder",
            &["replay", "folder.mcap", "--out", "o8.mcap"],
            1,
            "folder",
        ),
        // 8: unusable messages, a topic that is not there.
        case(
            "replay, no configured odometry",
            &[
                "replay",
                "in.mcap",
                "--out",
                "o9.mcap",
                "--odom-topic",
                "/nope",
            ],
            3,
            "missing topic",
        ),
        // 9: NaN odometry.
        case(
            "replay, NaN odometry",
            &["replay", "nan.mcap", "--out", "o10.mcap"],
            3,
            "not finite",
        ),
        // 10: out of order, put back in order.
        case(
            "replay, reversed log",
            &["replay", "reversed.mcap", "--out", "o11.mcap"],
            0,
            "out of log-time order",
        ),
        // 11: lidar detect arguments.
        case(
            "lidar detect --threshold nan",
            &["lidar", "detect", "in.mcap", "--threshold", "NaN"],
            2,
            "--threshold",
        ),
        case(
            "lidar detect --topic /nope",
            &["lidar", "detect", "in.mcap", "--topic", "/nope"],
            2,
            "not in the log",
        ),
        case(
            "lidar detect --topic /odom",
            &["lidar", "detect", "in.mcap", "--topic", "/odom"],
            2,
            "carries nav_msgs/msg/Odometry",
        ),
        // 12: DAT files without their type and size bytes.
        case(
            "events decode empty .dat",
            &["events", "decode", "empty.dat"],
            3,
            "ends inside a word",
        ),
        case(
            "events detect empty .dat",
            &["events", "detect", "empty.dat"],
            3,
            "ends inside a word",
        ),
        case(
            "events decode header-only .dat",
            &["events", "decode", "short.dat"],
            3,
            "ends inside a word",
        ),
        // 13: standard output closed.
        with_io(
            case(
                "events decode >&-",
                &["events", "decode", "in.raw"],
                1,
                "standard output is closed",
            ),
            Io::StdoutClosed,
        ),
        // 20: help on a closed standard output is a failure, not a silent 0.
        with_io(
            case("--help >&-", &["--help"], 1, "standard output is closed"),
            Io::StdoutClosed,
        ),
        case("a bad argument", &["--bogus"], 2, "unexpected argument"),
        // 14: configuration.
        case(
            "config check, bad value",
            &["--config", "bad.toml", "config", "check"],
            2,
            "events.window_ms",
        ),
        case(
            "config check, band below the filter",
            &["--config", "band.toml", "config", "check"],
            2,
            "events.band_hz",
        ),
        case(
            "config check, 3-value band",
            &["--config", "band3.toml", "config", "check"],
            2,
            "exactly 2",
        ),
        case(
            "config check, window 1e-30",
            &["--config", "window.toml", "config", "check"],
            2,
            "events.window_ms",
        ),
        case(
            "config check, setpoint 1e30",
            &["--config", "setpoint.toml", "config", "check"],
            2,
            "mavlink.setpoint_hz",
        ),
        case(
            "config check, url udpout:",
            &["--config", "url.toml", "config", "check"],
            2,
            "mavlink.url",
        ),
        case(
            "config check, component 0",
            &["--config", "compid.toml", "config", "check"],
            2,
            "autopilot_component_id",
        ),
        // 15: a horizon the controller cannot plan is refused, by every command.
        case(
            "config check, horizon 3 s",
            &["--config", "horizon.toml", "config", "check"],
            2,
            "nmpc.horizon_s",
        ),
        case(
            "replay, horizon 3 s",
            &[
                "--config",
                "horizon.toml",
                "replay",
                "in.mcap",
                "--out",
                "o12.mcap",
            ],
            2,
            "nmpc.horizon_s",
        ),
        // 20: messages that name the right thing.
        case(
            "replay --out missing/o.mcap",
            &["replay", "in.mcap", "--out", "missing/o.mcap"],
            2,
            "does not exist",
        ),
        case(
            "events detect, bad --window-ms",
            &["events", "detect", "in.raw", "--window-ms", "0"],
            2,
            "--window-ms",
        ),
    ]
}

#[test]
fn bad_input_never_panics_hangs_destroys_or_exits_0() {
    let dir = workdir();
    let inputs = write_inputs(&dir);
    let mut failures = Vec::new();
    for c in cases() {
        let (code, stderr) = run(&c, &dir);
        let ok = code == c.code && stderr.contains(c.stderr) && !stderr.contains("panicked");
        if !ok {
            failures.push(format!(
                "{}: exit {code} (want {}), stderr lacks {:?} or panicked:\n{stderr}",
                c.name, c.code, c.stderr
            ));
        }
    }
    for (name, bytes) in &inputs {
        assert_eq!(
            &std::fs::read(dir.join(name)).unwrap(),
            bytes,
            "{name} was changed"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(failures.is_empty(), "{}", failures.join("\n\n"));
}

/// Row 18: a heartbeat at the end of a 60,000-byte datagram is read (a 2,048-byte
/// receive buffer cut it off and the probe heard no autopilot).
#[test]
fn mavlink_probe_reads_whole_datagrams() {
    use subtrack_bridge::Codec;
    use subtrack_bridge::common::{
        HEARTBEAT_DATA, MavAutopilot, MavMessage, MavModeFlag, MavState, MavType,
    };
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let child = Command::new(BIN)
        .args([
            "mavlink",
            "probe",
            &format!("udpin:127.0.0.1:{port}"),
            "--seconds",
            "2",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GROUND_ROVER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    });
    let frame = Codec::new(1, 1, None).encode(0, &hb);
    let mut datagram = vec![0u8; 60_000 - frame.as_bytes().len()];
    datagram.extend_from_slice(frame.as_bytes());
    let tx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    for _ in 0..15 {
        let _ = tx.send_to(&datagram, ("127.0.0.1", port));
        std::thread::sleep(Duration::from_millis(100));
    }
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
}

/// Row 17: Ctrl-C during a replay finishes the output, a valid MCAP, and exits 130.
#[test]
fn sigint_during_replay_leaves_a_valid_output() {
    use subtrack_perception::fusion::default_rig;
    use subtrack_perception::replay::synth::{SceneParams, write_scene};
    let dir = std::env::temp_dir().join(format!("subtrack-sigint-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let p = SceneParams {
        duration_us: 12_000_000,
        ..SceneParams::default()
    };
    let (log, _) = write_scene(Cursor::new(Vec::new()), &p, &default_rig()).unwrap();
    let log = log.into_inner();
    std::fs::write(dir.join("long.mcap"), &log).unwrap();
    let child = Command::new(BIN)
        .args(["replay", "long.mcap", "--out", "out.mcap"])
        .current_dir(&dir)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Interrupt once the first output chunk is on disk (messages are flowing), long
    // before the end of the 12 s log.
    let out = interrupt_once_written(child, &dir, ".out.mcap.", 2000);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("interrupted"), "{stderr}");
    assert_reads_clean(&dir.join("out.mcap"));
    assert_eq!(std::fs::read(dir.join("long.mcap")).unwrap(), log);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// SIGINT during `demo` stops the simulation at its next tick and finishes run.mcap
/// (with the report and metrics) instead of leaving only a temporary file: exit 130.
#[test]
fn sigint_during_demo_finishes_run_mcap() {
    let dir = std::env::temp_dir().join(format!("subtrack-sigint-demo-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let child = Command::new(BIN)
        .args(["demo", "--out", "d", "--record-points", "none"])
        .current_dir(&dir)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Interrupt once the log is being written, long before the 64 s route ends.
    let out = interrupt_once_written(child, &dir.join("d"), ".run.mcap.", 100_000);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("stopped by SIGINT at"), "{stderr}");
    assert_reads_clean(&dir.join("d/run.mcap"));
    assert!(dir.join("d/metrics.json").exists() && dir.join("d/report.svg").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Sends SIGINT to `child` once a temporary output in `dir` whose name starts with
/// `prefix` holds more than `min_len` bytes (the command is writing), and waits for it.
fn interrupt_once_written(
    mut child: std::process::Child,
    dir: &Path,
    prefix: &str,
    min_len: u64,
) -> std::process::Output {
    let t0 = Instant::now();
    loop {
        let tmp = std::fs::read_dir(dir).ok().and_then(|d| {
            d.filter_map(|e| e.ok())
                .find(|e| e.file_name().to_string_lossy().starts_with(prefix))
        });
        if tmp.is_some_and(|e| e.metadata().is_ok_and(|m| m.len() > min_len)) {
            break;
        }
        assert!(
            child.try_wait().unwrap().is_none(),
            "the command ended before the interrupt"
        );
        assert!(t0.elapsed() < CAP, "no {prefix}* output appeared");
        std::thread::sleep(Duration::from_millis(5));
    }
    // The shell's own `kill`: no procps needed.
    let killed = Command::new("sh")
        .args(["-c", &format!("kill -INT {}", child.id())])
        .status()
        .unwrap();
    assert!(killed.success());
    let t0 = Instant::now();
    while child.try_wait().unwrap().is_none() {
        assert!(t0.elapsed() < CAP, "the command did not stop after SIGINT");
        std::thread::sleep(Duration::from_millis(10));
    }
    child.wait_with_output().unwrap()
}

/// Every message of the MCAP file at `path` reads, with no damage and no early stop.
fn assert_reads_clean(path: &Path) {
    let written = std::fs::read(path).unwrap();
    let mut r = LogReader::new(Cursor::new(&written), written.len() as u64);
    let mut n = 0;
    while r.next_message().unwrap().is_some() {
        n += 1;
    }
    assert!(
        n > 0 && r.damage.is_empty() && r.stopped.is_none(),
        "{}: {n} messages, {:?} {:?}",
        path.display(),
        r.damage,
        r.stopped
    );
}
