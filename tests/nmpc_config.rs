//! `subtrack nmpc` honours `--config`: what the problem file leaves out (here the
//! standoff and the follow distance) comes from the robot configuration.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use std::process::Command;

const BIN: &str = env!("CARGO_BIN_EXE_subtrack");

/// The plan's distance travelled (m) for the follow example without its own standoff.
fn travel(config: Option<&str>) -> f64 {
    let dir = std::env::temp_dir().join(format!("subtrack-nmpc-config-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut problem: serde_json::Value =
        serde_json::from_str(include_str!("../docs/examples/nmpc_follow.json")).unwrap();
    problem.as_object_mut().unwrap().remove("standoff");
    let path = dir.join("follow.json");
    std::fs::write(&path, problem.to_string()).unwrap();
    let mut cmd = Command::new(BIN);
    if let Some(text) = config {
        let cfg = dir.join("robot.toml");
        std::fs::write(&cfg, text).unwrap();
        cmd.arg("--config").arg(cfg);
    }
    let out = cmd
        .arg("nmpc")
        .arg("--problem")
        .arg(&path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let dt = report["dt"].as_f64().unwrap();
    let inputs = report["inputs"].as_array().unwrap();
    inputs.iter().map(|u| u["v"].as_f64().unwrap() * dt).sum()
}

#[test]
fn the_configured_standoff_is_the_problems_default() {
    // The person is 2.63 m ahead, walking away: with the built-in 1.5 m standoff the robot
    // follows; with a 3 m one it backs off.
    let near = travel(None);
    let far = travel(Some("[fusion]\nstandoff = 3.0\nfollow_distance = 3.5\n"));
    assert!(near > 1.0 && far < 0.0, "travel {near} m vs {far} m");
}
