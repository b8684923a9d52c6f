//! Closed-loop scenario tests: every scenario runs end to end and meets its thresholds.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use subtrack_hil::harness::{LogTarget, SimOptions, run};
use subtrack_hil::scenario;

fn run_named(name: &str, seed: u64) -> subtrack_hil::harness::RunOutcome {
    let scn = scenario::by_name(name).expect("scenario");
    let out = run(
        &scn,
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
    out
}

#[test]
fn demo_passes() {
    let out = run_named("demo", 1);
    assert!(out.passed());
}
