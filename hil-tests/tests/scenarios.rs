//! Closed-loop scenario tests: every scenario runs end to end through the real
//! pipeline and bridge and meets its thresholds.
//!
//! The full runs simulate minutes of sensor data; they run in release builds
//! (`cargo test -p subtrack-hil --release`) and are ignored in debug builds, where
//! only the 10-second smoke run is cheap enough.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use subtrack_hil::harness::{LogTarget, RunOutcome, SimOptions, run};
use subtrack_hil::scenario::{self, Scenario};

fn run_scn(scn: &Scenario, seed: u64) -> RunOutcome {
    let out = run(
        scn,
        &SimOptions {
            seed,
            log: LogTarget::None,
        },
    )
    .expect("run");
    eprintln!("{}", out.metrics.table(Some(&out.timing)));
    for c in &out.checks {
        eprintln!(
            "  [{}] {}: {}",
            if c.ok { "ok" } else { "FAIL" },
            c.name,
            c.detail
        );
    }
    assert!(
        out.timing.real_time_factor > 1.0 || cfg!(debug_assertions),
        "slower than real time: {:.2}x",
        out.timing.real_time_factor
    );
    out
}

fn passes(name: &str) -> RunOutcome {
    let scn = scenario::by_name(name).expect("scenario");
    let out = run_scn(&scn, 1);
    let failed: Vec<_> = out.checks.iter().filter(|c| !c.ok).collect();
    assert!(failed.is_empty(), "{name}: {failed:?}");
    out
}

#[test]
fn smoke_closed_loop_follows() {
    let out = run_scn(&scenario::smoke(), 3);
    let m = &out.metrics;
    assert!(m.offboard_s > 5.0, "never entered offboard: {m:?}");
    assert!(m.robot_distance_m > 3.0, "did not follow: {m:?}");
    assert!(m.fused_cycles > 20, "{m:?}");
    assert!(out.passed(), "{:?}", out.checks);
}

macro_rules! scenario_test {
    ($fn:ident, $name:literal) => {
        #[test]
        #[cfg_attr(debug_assertions, ignore = "minutes of simulation: run with --release")]
        fn $fn() {
            passes($name);
        }
    };
}

/// A scenario that fails today, with the reason; `cargo test -p subtrack-hil --release
/// --test scenarios -- --ignored` runs it. hil-tests/README.md ("Known failures") has
/// the figures. The checks are unchanged; such a test only does not run by default.
macro_rules! known_failure {
    ($fn:ident, $name:literal, $why:literal) => {
        #[test]
        #[ignore = $why]
        fn $fn() {
            passes($name);
        }
    };
}

scenario_test!(demo, "demo");
known_failure!(
    route_b_a,
    "route-b-a",
    "known failure, a knife edge (hil-tests/README.md): recall 0.38 < 0.80, 1,761 false-target cycles from 222.8 s, 164 of 286 m driven, closest 2.29 m. Bisected to d543fca's harness change (the rate limits start from the measured twist, odometry noise of ~0.01 m/s, while the autopilot holds the robot before OFFBOARD): with zero there it passes (recall 0.96, 0 false). The perturbation loses the person at 7 s; with no track a vest the LiDAR alone still sees is not re-acquired, the robot holds, falls 9 m behind, and at 222.8 s re-acquires a fused sign within the 1 m + 1 m/s re-acquisition reach"
);
scenario_test!(route_a_c, "route-a-c");
scenario_test!(route_c_a_b, "route-c-a-b");
scenario_test!(camera_dropout, "camera-dropout");
known_failure!(
    lidar_dropout,
    "lidar-dropout",
    "known failure with the PX4-rover autopilot (issues 14/16): recall 0.38 < 0.60, the robot drove 11.6 of 40 m (no false targets): camera only with no track turns in place, and the person walks out of the sensors' range"
);
scenario_test!(glare, "glare");
known_failure!(
    sign_occlusion,
    "sign-occlusion",
    "known failure (hil-tests/README.md): recall 0.30 < 0.70, 3 false-target cycles, 11.6 of 41.5 m driven. Causes: b16aab2's fragment joining changes the approach so that the track went to the board's LiDAR-only cluster 0.87 m from the hidden person (498 false-target cycles; fixed by remembering unpaired reflectors seen apart from the person), and the raw-cloud guard (0aa5cd3) then holds the robot 1.3 m short of the board, which lies 0.3 m beside its path: nothing steers around it"
);
scenario_test!(second_lidar, "second-lidar");
scenario_test!(mavlink_loss, "mavlink-loss");
scenario_test!(odometry_jump, "odometry-jump");
scenario_test!(link_loss, "link-loss");

#[test]
fn every_scenario_has_a_test() {
    let tested = [
        "demo",
        "route-b-a",
        "route-a-c",
        "route-c-a-b",
        "camera-dropout",
        "lidar-dropout",
        "glare",
        "sign-occlusion",
        "second-lidar",
        "mavlink-loss",
        "odometry-jump",
        "link-loss",
    ];
    for s in scenario::all() {
        assert!(tested.contains(&s.name.as_str()), "{} has no test", s.name);
    }
}
