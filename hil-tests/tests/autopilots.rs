//! The closed loop against each simulated firmware, over UDP loopback: the PX4 rover is
//! the default of every scenario test; here the same short route runs against ArduPilot
//! Rover in GUIDED (speed and yaw rate, reverse allowed) and must meet the same checks.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use subtrack_bridge::AutopilotKind;
use subtrack_hil::harness::{LogTarget, SimOptions, run_with_autopilot};
use subtrack_hil::scenario;

fn smoke(kind: AutopilotKind) -> subtrack_hil::harness::RunOutcome {
    let out = run_with_autopilot(
        &scenario::smoke(),
        &SimOptions {
            seed: 3,
            log: LogTarget::None,
        },
        kind,
    )
    .expect("run");
    eprintln!("{}", out.metrics.table(Some(&out.timing)));
    for (t, e) in &out.link_events {
        eprintln!("  link {t:7.3} s  {e}");
    }
    out
}

#[test]
fn ardupilot_rover_in_guided_follows_and_keeps_the_standoff() {
    let out = smoke(AutopilotKind::ArduPilotRover);
    let m = &out.metrics;
    assert!(m.offboard_s > 5.0, "never in GUIDED: {m:?}");
    assert!(m.robot_distance_m > 3.0, "did not follow: {m:?}");
    assert!(out.passed(), "{:?}", out.checks);
    // GUIDED was asked for by its own number, and confirmed by the heartbeat alone.
    assert!(
        out.link_events
            .iter()
            .any(|(_, e)| e == "autopilot in OFFBOARD"),
        "{:?}",
        out.link_events
    );
}

#[test]
fn px4_rover_link_events_are_recorded() {
    let out = smoke(AutopilotKind::Px4Rover);
    assert!(out.passed(), "{:?}", out.checks);
    let names: Vec<&str> = out.link_events.iter().map(|(_, e)| e.as_str()).collect();
    assert!(
        names.iter().any(|e| e.starts_with("autopilot connected")),
        "{names:?}"
    );
    assert!(names.contains(&"SetOffboard accepted"), "{names:?}");
    assert!(names.contains(&"Arm accepted"), "{names:?}");
}
