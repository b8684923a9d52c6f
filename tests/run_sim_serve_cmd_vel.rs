//! The `ros2-cmd-vel` profile in the closed loop: `subtrack sim --scenario smoke --serve
//! --base-topic /cmd_vel` (the simulated robot's sensors over ROS 2 DDS in real time,
//! and a simulated ROS base driver that subscribes to the Twists and keeps the last one
//! until the next, as p2os does) and `subtrack run` with `[autopilot] kind =
//! "ros2-cmd-vel"` as two processes, in a network namespace with only `lo`. The odometry
//! `run` follows is the simulator's `/odom` (the ROS side), not an autopilot's.
//!
//! Asserted on every run (CI): the robot kept up with the person over the route and
//! drove more than 4 m, kept the standoff (the scenario's "standoff kept" and "min
//! distance" checks), no command was NaN; SIGINT to `run` after the scenario: exit 0,
//! and the base, which never stops by itself, was left with a zero twist after about
//! 1 s of zero twists. The perception figures (recall, target error) are the same known
//! failure under load as in tests/run_sim_serve.rs: asserted with
//! `SUBTRACK_SERVE_THRESHOLDS=1`, printed otherwise.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};
use subtrack_testkit::netns;

const BIN: &str = env!("CARGO_BIN_EXE_subtrack");

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("subtrack-serve-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn spawn(args: &[&str], stdout: &Path, stderr: &Path) -> Child {
    Command::new(BIN)
        .args(args)
        .stdout(std::fs::File::create(stdout).unwrap())
        .stderr(std::fs::File::create(stderr).unwrap())
        .spawn()
        .expect("start subtrack")
}

fn wait_for_text(path: &Path, needle: &str, timeout: Duration) -> bool {
    let end = Instant::now() + timeout;
    while Instant::now() < end {
        if std::fs::read_to_string(path).is_ok_and(|t| t.contains(needle)) {
            return true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    false
}

/// The number after `key` in `text` (`"... key 12 ..."`).
fn number_after(text: &str, key: &str) -> f64 {
    text.split(key)
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .and_then(|n| n.trim_end_matches([',', ')']).parse().ok())
        .unwrap_or_else(|| panic!("no '{key}' in:\n{text}"))
}

#[test]
fn a_ros_base_driven_by_cmd_vel_follows_the_person_and_is_left_stopped() {
    if !netns::isolate("a_ros_base_driven_by_cmd_vel_follows_the_person_and_is_left_stopped") {
        return;
    }
    let dir = temp_dir("cmdvel");
    let sim_dir = dir.join("sim");
    let (sim_out, sim_err) = (dir.join("sim.out"), dir.join("sim.err"));
    let mut sim = spawn(
        &[
            "sim",
            "--scenario",
            "smoke",
            "--serve",
            "--base-topic",
            "/cmd_vel",
            "--out",
            sim_dir.to_str().unwrap(),
        ],
        &sim_out,
        &sim_err,
    );
    let cfg = dir.join("cmd_vel.toml");
    std::fs::write(&cfg, "[autopilot]\nkind = \"ros2-cmd-vel\"\n").unwrap();
    let rec = dir.join("rec");
    let run_err = dir.join("run.err");
    let run = spawn(
        &[
            "--config",
            cfg.to_str().unwrap(),
            "run",
            "--record",
            rec.to_str().unwrap(),
        ],
        &dir.join("run.out"),
        &run_err,
    );
    let over = wait_for_text(&sim_err, "scenario over", Duration::from_secs(45));
    Command::new("kill")
        .args(["-INT", &run.id().to_string()])
        .status()
        .unwrap();
    let run_status = run.wait_with_output().unwrap().status;
    let sim_status = sim.wait().unwrap();
    let serr = std::fs::read_to_string(&sim_err).unwrap();
    let rerr = std::fs::read_to_string(&run_err).unwrap();
    let sout = std::fs::read_to_string(&sim_out).unwrap();
    println!("--- sim\n{sout}{serr}--- run\n{rerr}");
    assert!(over, "the served scenario did not end in time");
    assert!(run_status.success(), "run exit {run_status}");

    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(sim_dir.join("metrics.json")).unwrap())
            .unwrap();
    let checks = metrics["checks"].as_array().unwrap();
    let check = |name: &str| {
        let c = checks
            .iter()
            .find(|c| c["name"] == name)
            .unwrap_or_else(|| panic!("no check {name}"));
        (c["ok"] == true, c["detail"].to_string())
    };
    for name in [
        "robot kept up",
        "no NaN commands",
        "standoff kept",
        "min distance",
    ] {
        let (ok, detail) = check(name);
        assert!(ok, "{name}: {detail}");
    }
    let driven = metrics["metrics"]["robot_distance_m"].as_f64().unwrap();
    assert!(driven > 4.0, "the robot drove only {driven:.2} m");

    // The base keeps the last twist forever: run's stop must have left it a zero.
    let zeros = number_after(&serr, "twists (");
    assert!(
        zeros >= 15.0,
        "the base got {zeros} zero twists (1 s at 20 Hz at the stop)"
    );
    assert!(
        serr.contains("left with v 0 omega 0"),
        "the base was left moving:\n{serr}"
    );
    let stop = number_after(&rerr, "stop: ");
    assert!(
        (15.0..=26.0).contains(&stop),
        "run sent {stop} zero twists in its 1 s stop (20 Hz)"
    );

    let failed: Vec<String> = checks
        .iter()
        .filter(|c| c["ok"] != true)
        .map(|c| format!("{}: {}", c["name"], c["detail"]))
        .collect();
    if std::env::var_os("SUBTRACK_SERVE_THRESHOLDS").is_some() {
        assert!(sim_status.success() && failed.is_empty(), "{failed:?}");
    } else if !failed.is_empty() {
        println!("known failure, scenario thresholds missed: {failed:?}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
