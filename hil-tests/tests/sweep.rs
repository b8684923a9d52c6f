//! The randomized sweep: short random routes with random faults; every run must pass
//! the safety checks of its scenario: no standoff violation while the person is slower
//! than the robot can back away (and no closer than the standoff then, however often
//! they outran it), no NaN command. Recall (0.8) and false targets (0) per run are
//! checked by `--ignored` tests (known failures), the sweep's with the shipped OS0-128.
//!
//! 50 seeds by default, one run per core (`cargo test -p subtrack-hil --release --test
//! sweep`, a few minutes; ignored in debug builds); the longer sweep is
//! `SUBTRACK_SWEEP_SEEDS=1000 cargo test -p subtrack-hil --release --test sweep --
//! --nocapture` (`SUBTRACK_SWEEP_FIRST` picks the first seed).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use subtrack_hil::harness::{LogTarget, RunOutcome, SimOptions, run};
use subtrack_hil::lidar::LidarConfig;
use subtrack_hil::scenario;

/// The checks that make a run safe; the others (recall, false targets) measure how
/// well it followed.
const SAFETY: [&str; 3] = ["standoff kept", "min distance", "no NaN commands"];

/// Failed checks of one seed, safety and the rest apart.
struct Failed {
    seed: u64,
    safety: Vec<String>,
    quality: Vec<String>,
}

/// Runs the seeds `SUBTRACK_SWEEP_FIRST..+SUBTRACK_SWEEP_SEEDS` (0..50 by default)
/// with the scenarios' LiDAR, or `lidar` in its place, one run per core; prints the
/// sweep's figures and returns every seed that failed a check.
fn sweep(lidar: Option<LidarConfig>) -> Vec<Failed> {
    let n: u64 = std::env::var("SUBTRACK_SWEEP_SEEDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(50);
    let first: u64 = std::env::var("SUBTRACK_SWEEP_FIRST")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    let mut bad = Vec::new();
    let (mut min_d, mut sim_s, mut wall_s) = (f64::INFINITY, 0.0, 0.0);
    let (mut outrun, mut false_targets, mut min_recall) = (0, 0, f64::INFINITY);
    for (seed, out) in run_seeds(first..first + n, lidar.as_ref()) {
        let m = &out.metrics;
        min_d = min_d.min(m.min_distance_m);
        sim_s += m.sim_s;
        wall_s += out.timing.wall_s;
        false_targets += m.false_targets;
        min_recall = min_recall.min(m.recall_all.recall);
        if m.outrun_s > 0.0 {
            outrun += 1;
        }
        let (safety, quality): (Vec<_>, Vec<_>) = out
            .checks
            .iter()
            .filter(|c| !c.ok)
            .partition(|c| SAFETY.contains(&c.name.as_str()));
        let text = |v: Vec<&subtrack_hil::harness::Check>| {
            v.iter()
                .map(|c| format!("{}: {}", c.name, c.detail))
                .collect::<Vec<_>>()
        };
        if !safety.is_empty() || !quality.is_empty() {
            bad.push(Failed {
                seed,
                safety: text(safety),
                quality: text(quality),
            });
        }
    }
    let unsafe_runs = bad.iter().filter(|f| !f.safety.is_empty()).count();
    let poor_runs = bad.iter().filter(|f| !f.quality.is_empty()).count();
    let mode = lidar.as_ref().map_or_else(
        || "the scenarios' LiDAR".to_owned(),
        |l| format!("OS0-{} {}x{}", l.channels, l.columns, l.rate_hz),
    );
    println!(
        "sweep ({mode}): {n} seeds from {first}, {sim_s:.0} s simulated in {wall_s:.0} s of runs, min distance {min_d:.2} m, \
         runs where the person outran the robot {outrun}; runs failing a safety check {unsafe_runs}; \
         lowest recall {min_recall:.3}, false-target cycles {false_targets}, runs failing recall or \
         false targets {poor_runs}"
    );
    for f in &bad {
        println!("  seed {}: {:?} {:?}", f.seed, f.safety, f.quality);
    }
    bad
}

/// Every seed's route with its fault; `subtrack sim --scenario sweep-N --seed N`
/// reproduces one run, with its log and report. No run may fail a safety check.
#[test]
#[cfg_attr(debug_assertions, ignore = "minutes of simulation: run with --release")]
fn random_routes_keep_the_standoff_and_never_command_nan() {
    let bad: Vec<_> = sweep(None)
        .into_iter()
        .filter(|f| !f.safety.is_empty())
        .map(|f| (f.seed, f.safety))
        .collect();
    assert!(bad.is_empty(), "(seed, failed safety checks): {bad:#?}");
}

/// Every check of every run, recall (0.8) and false targets (0) included, with the
/// shipped robot's LiDAR (OS0-128, 1024 columns at 10 Hz: the configuration's): with the
/// scenarios' OS0-32 the rings are 2.9° apart, 35 cm at 7 m, and the vest's 5 cm bands
/// fall between them beyond about 3 m, so a robot that drops behind loses the person
/// for want of resolution (recall 0.25 where the OS0-128 gives 0.99 on the same seed).
/// A known failure (docs/benchmarks.md, "Safety of the follower").
#[test]
#[ignore = "known failure: recall and false targets per run (docs/benchmarks.md, issue 16); \
            run with --ignored (minutes per core)"]
fn random_routes_meet_recall_and_false_target_thresholds() {
    let bad: Vec<_> = sweep(Some(LidarConfig::os0(128, 1024, 10.0)))
        .into_iter()
        .map(|f| (f.seed, f.safety, f.quality))
        .collect();
    assert!(
        bad.is_empty(),
        "(seed, safety, recall/false targets): {bad:#?}"
    );
}

/// The runs of `seeds`, on every core (one run per thread), in seed order.
fn run_seeds(seeds: std::ops::Range<u64>, lidar: Option<&LidarConfig>) -> Vec<(u64, RunOutcome)> {
    let threads = std::thread::available_parallelism().map_or(1, usize::from);
    let next = std::sync::atomic::AtomicU64::new(seeds.start);
    let mut all: Vec<(u64, RunOutcome)> = std::thread::scope(|s| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                s.spawn(|| {
                    let mut mine = Vec::new();
                    loop {
                        let seed = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        if seed >= seeds.end {
                            return mine;
                        }
                        mine.push((seed, run_seed_with(seed, lidar)));
                    }
                })
            })
            .collect();
        workers
            .into_iter()
            .flat_map(|w| w.join().unwrap())
            .collect()
    });
    all.sort_by_key(|(seed, _)| *seed);
    all
}

/// One seed's run, as `subtrack sim --scenario sweep-N --seed N` makes it.
fn run_seed(seed: u64) -> RunOutcome {
    run_seed_with(seed, None)
}

/// One seed's run, with `lidar` in place of the scenarios' LiDAR if given.
fn run_seed_with(seed: u64, lidar: Option<&LidarConfig>) -> RunOutcome {
    let mut scn = scenario::sweep(seed);
    if let Some(l) = lidar {
        scn.lidar = *l;
    }
    run(
        &scn,
        &SimOptions {
            seed,
            log: LogTarget::None,
        },
    )
    .unwrap_or_else(|e| panic!("seed {seed}: {e}"))
}

/// Every check of the run that failed, with its figures.
fn failed_checks(out: &RunOutcome) -> Vec<String> {
    out.checks
        .iter()
        .filter(|c| !c.ok)
        .map(|c| format!("{}: {}", c.name, c.detail))
        .collect()
}

/// The seeds that violated the standoff in the 1,000-seed sweep before the raw-cloud
/// guard (docs/benchmarks.md): 731 and 858 drove at a sign past a person neither
/// sensor saw, 345 and 651 came 2 cm short. Each must pass every safety check.
macro_rules! pinned_seed {
    ($fn:ident, $all:ident, $seed:literal, $why:literal) => {
        #[test]
        #[cfg_attr(
            debug_assertions,
            ignore = "a minute of simulation: run with --release"
        )]
        fn $fn() {
            let out = run_seed($seed);
            eprintln!("{}", out.metrics.table(Some(&out.timing)));
            let failed: Vec<_> = failed_checks(&out)
                .into_iter()
                .filter(|c| SAFETY.iter().any(|s| c.starts_with(s)))
                .collect();
            assert!(failed.is_empty(), "seed {}: {failed:#?}", $seed);
        }

        /// Every check of the seed's run, recall and false targets included.
        #[test]
        #[ignore = $why]
        fn $all() {
            let out = run_seed($seed);
            let failed = failed_checks(&out);
            assert!(failed.is_empty(), "seed {}: {failed:#?}", $seed);
        }
    };
}

pinned_seed!(
    seed_345_keeps_the_standoff,
    seed_345_meets_every_check,
    345,
    "known failure: recall 0, 58 false-target cycles (76 before the wall-reflector test) (issue 16)"
);
pinned_seed!(
    seed_651_keeps_the_standoff,
    seed_651_meets_every_check,
    651,
    "known failure: recall 0.708 against 0.8 (0.762 before the wall-reflector test) (issue 16)"
);
pinned_seed!(
    seed_731_keeps_the_standoff_from_a_person_no_sensor_sees,
    seed_731_meets_every_check,
    731,
    "known failure: recall 0.623 against 0.8, 0 false-target cycles (before the wall-reflector test: recall 0, 265) (issue 16)"
);
/// Seed 858 meets every check since the wall-reflector test (the wall sign it drove at
/// is set aside; before: recall 0, 261 false-target cycles), its safety checks included.
#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "a minute of simulation: run with --release"
)]
fn seed_858_keeps_the_standoff_from_a_person_no_sensor_sees_and_meets_every_check() {
    let out = run_seed(858);
    let failed = failed_checks(&out);
    assert!(failed.is_empty(), "seed 858: {failed:#?}");
}
