//! The randomized sweep: short random routes with random faults; no run may violate
//! the standoff while the person is slower than the robot can back away, and no
//! command may be NaN.
//!
//! 50 seeds by default (`cargo test -p subtrack-hil --release --test sweep`, about
//! 1.5 min; minutes of simulation, so ignored in debug builds); the longer sweep is
//! `SUBTRACK_SWEEP_SEEDS=1000 cargo test -p subtrack-hil --release --test sweep --
//! --nocapture` (`SUBTRACK_SWEEP_FIRST` picks the first seed).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use subtrack_hil::harness::{LogTarget, SimOptions, run};
use subtrack_hil::scenario;

/// Every seed's route with its fault; `subtrack sim --scenario sweep-N --seed N`
/// reproduces one run, with its log and report.
#[test]
#[cfg_attr(debug_assertions, ignore = "minutes of simulation: run with --release")]
fn random_routes_keep_the_standoff_and_never_command_nan() {
    let n: u64 = std::env::var("SUBTRACK_SWEEP_SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(50);
    let first: u64 = std::env::var("SUBTRACK_SWEEP_FIRST")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    let mut bad = Vec::new();
    let mut min_d = f64::INFINITY;
    let mut sim_s = 0.0;
    let mut wall_s = 0.0;
    let mut outrun = 0;
    for seed in first..first + n {
        let scn = scenario::sweep(seed);
        let out = run(
            &scn,
            &SimOptions {
                seed,
                log: LogTarget::None,
            },
        )
        .unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        let m = &out.metrics;
        min_d = min_d.min(m.min_distance_m);
        sim_s += m.sim_s;
        wall_s += out.timing.wall_s;
        if m.outrun_s > 0.0 {
            outrun += 1;
        }
        if m.standoff_violation_s > 0.0 || m.nan_commands > 0 {
            bad.push((
                seed,
                m.standoff_violation_s,
                m.min_distance_m,
                m.nan_commands,
            ));
        }
    }
    println!(
        "sweep: {n} seeds from {first}, {sim_s:.0} s simulated in {wall_s:.0} s, min distance {min_d:.2} m, \
         runs where the person outran the robot {outrun}, violations {}",
        bad.len()
    );
    assert!(
        bad.is_empty(),
        "(seed, violation s, min distance, NaN commands): {bad:?}"
    );
}
