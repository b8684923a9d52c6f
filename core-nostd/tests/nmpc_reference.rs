//! The NMPC against an independent NLP reference: CasADi + IPOPT, multi-start, solving
//! the OCP of docs/nmpc.md on a generated set of follower problems
//! (`tests-py/nmpc_reference.py`).
//!
//! Every cold solve (f32 and f64) is checked on the documented OCP, evaluated here from
//! the plan's inputs with this file's own model and cost: the plan is admissible, its
//! states are the model's, the reported cost is the documented one; then against the
//! reference: relative cost gap (p95 ≤ 1 %), no intrusion into the keep-out radius where
//! the reference keeps it, the same feasibility verdict (≥ 99 %), and on truly infeasible
//! problems a least distance within 2 cm of the reference's max-min plan.
//!
//! CI runs every 12th of the 500 problems (42); the full set:
//! `SUBTRACK_NMPC_REFERENCE_FULL=1 cargo test -p subtrack-core --release --test nmpc_reference -- --nocapture`.
//! `SUBTRACK_NMPC_REFERENCE_FILE=path` reuses a reference file written by the script.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::needless_range_loop,
    missing_docs
)]

use std::path::PathBuf;
use std::process::Command;

use nalgebra::RealField;
use subtrack_core::nmpc::{Nmpc, NmpcParams, Solution, SolveStatus, Target, Twist};
use subtrack_core::reference::PersonPrediction;
use subtrack_core::{Point2, Pose2};

const N: usize = 40;

/// One problem and the reference's answer (one line of the script's output).
#[derive(Debug, Clone, Copy)]
struct Problem {
    id: usize,
    yaw: f64,
    v_prev: f64,
    w_prev: f64,
    goal: [f64; 3],
    person: [f64; 4],
    standoff: f64,
    infeasible: bool,
    cost: f64,
    min_distance: f64,
}

fn reference_file() -> PathBuf {
    if let Ok(p) = std::env::var("SUBTRACK_NMPC_REFERENCE_FILE") {
        return PathBuf::from(p);
    }
    let full = std::env::var("SUBTRACK_NMPC_REFERENCE_FULL").is_ok_and(|v| v == "1");
    let root = subtrack_testkit::workspace_root();
    let out = std::env::temp_dir().join(format!(
        "subtrack_nmpc_reference_{}.txt",
        std::process::id()
    ));
    let status = Command::new(subtrack_testkit::python())
        .arg(root.join("tests-py/nmpc_reference.py"))
        .args([
            "--count",
            "500",
            "--seed",
            "15",
            "--every",
            if full { "1" } else { "12" },
        ])
        .arg("--out")
        .arg(&out)
        .status()
        .expect("run tests-py/nmpc_reference.py");
    assert!(status.success(), "the reference script failed: {status}");
    out
}

/// The problems and the reference's answers, computed once per test process (the tests
/// share them: the script takes minutes, and two runs would write the same file).
fn load() -> &'static [Problem] {
    static PROBLEMS: std::sync::OnceLock<Vec<Problem>> = std::sync::OnceLock::new();
    PROBLEMS.get_or_init(read_problems)
}

fn read_problems() -> Vec<Problem> {
    let text = std::fs::read_to_string(reference_file()).expect("reference file");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split_whitespace().collect();
    assert_eq!(header[0], "id");
    lines
        .map(|l| {
            let f: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
            Problem {
                id: f[0] as usize,
                yaw: f[2],
                v_prev: f[3],
                w_prev: f[4],
                goal: [f[5], f[6], f[7]],
                person: [f[8], f[9], f[10], f[11]],
                standoff: f[12],
                infeasible: f[13] != 0.0,
                cost: f[14],
                min_distance: f[15],
            }
        })
        .collect()
}

/// The documented exact step (docs/nmpc.md, "Model"), written independently here.
fn step(x: &mut [f64; 3], v: f64, w: f64, dt: f64) {
    let a = w * dt / 2.0;
    let s = if a.abs() < 1e-8 { 1.0 } else { a.sin() / a };
    x[0] += v * dt * s * (x[2] + a).cos();
    x[1] += v * dt * s * (x[2] + a).sin();
    x[2] += w * dt;
}

/// What the documented OCP says of a plan: (cost J, least distance, worst bound or rate
/// excess, worst state mismatch against the plan's own states).
fn evaluate<T: RealField + Copy + Into<f64>>(
    pr: &Problem,
    p: &NmpcParams,
    sol: &Solution<T, N>,
) -> (f64, f64, f64, f64) {
    let f = |x: f32| f64::from(x);
    let (dt, wt) = (f(p.dt), f(p.w_terminal));
    let mut prev = [
        pr.v_prev.clamp(f(p.v_min), f(p.v_max)),
        pr.w_prev.clamp(-f(p.omega_max), f(p.omega_max)),
    ];
    let gyaw = pr.yaw + subtrack_core::wrap_angle((pr.goal[2] - pr.yaw) as f32) as f64;
    let mut x = [0.0, 0.0, pr.yaw];
    let (mut j, mut dmin, mut excess, mut mismatch) = (0.0, f64::INFINITY, 0.0f64, 0.0f64);
    for k in 0..N {
        let (v, w): (f64, f64) = (sol.inputs[k].v.into(), sol.inputs[k].omega.into());
        excess = excess
            .max(v - f(p.v_max))
            .max(f(p.v_min) - v)
            .max(w.abs() - f(p.omega_max))
            .max((v - prev[0]).abs() - f(p.dv_max))
            .max((w - prev[1]).abs() - f(p.domega_max));
        step(&mut x, v, w, dt);
        let t = dt * (k + 1) as f64;
        let (gx, gy) = (pr.goal[0] + pr.person[2] * t, pr.goal[1] + pr.person[3] * t);
        let m = if k == N - 1 { wt } else { 1.0 };
        j += 0.5
            * m
            * (f(p.w_position) * ((x[0] - gx).powi(2) + (x[1] - gy).powi(2))
                + f(p.w_heading) * (x[2] - gyaw).powi(2));
        j += 0.5 * (f(p.w_v) * v * v + f(p.w_omega) * w * w);
        j += 0.5 * (f(p.w_dv) * (v - prev[0]).powi(2) + f(p.w_domega) * (w - prev[1]).powi(2));
        let (ox, oy) = (
            pr.person[0] + pr.person[2] * t,
            pr.person[1] + pr.person[3] * t,
        );
        dmin = dmin.min(((x[0] - ox).powi(2) + (x[1] - oy).powi(2)).sqrt());
        let s = &sol.states[k];
        let (sx, sy, sh): (f64, f64, f64) = (s.x.into(), s.y.into(), s.yaw.into());
        mismatch = mismatch
            .max((sx - x[0]).abs())
            .max((sy - x[1]).abs())
            .max((sh - x[2]).abs());
        prev = [v, w];
    }
    (j, dmin, excess, mismatch)
}

fn target(pr: &Problem) -> Target {
    Target {
        goal: Pose2::new(pr.goal[0] as f32, pr.goal[1] as f32, pr.goal[2] as f32),
        goal_velocity: Point2::default(),
        goal_fixed: false,
        person: Some(PersonPrediction {
            position: Point2::new(pr.person[0] as f32, pr.person[1] as f32),
            velocity: Point2::new(pr.person[2] as f32, pr.person[3] as f32),
        }),
        standoff: pr.standoff as f32,
    }
}

#[derive(Default)]
struct Figures {
    gaps: Vec<f64>,
    intrusions: Vec<(usize, f64)>,
    disagreements: Vec<usize>,
    short: Vec<(usize, f64)>,
    worst_short: f64,
    infeasible: usize,
    iterations: u32,
    /// Most ADMM iterations of one cold solve on a feasible problem (no restoration).
    feasible_iterations: u32,
}

fn run<T: RealField + Copy + Into<f64>>(problems: &[Problem], name: &str) -> Figures {
    let p = NmpcParams::default();
    let mut nmpc = Nmpc::<T, N>::new(p).unwrap();
    let mut fig = Figures::default();
    let radius = |pr: &Problem| pr.standoff + f64::from(p.standoff_margin);
    // The pose and the target enter as f32 (`Pose2`), so f64 plans agree to f32 rounding.
    let state_tol = if core::mem::size_of::<T>() == 4 {
        2e-4
    } else {
        1e-6
    };
    for pr in problems {
        nmpc.reset();
        let u = Twist {
            v: pr.v_prev as f32,
            omega: pr.w_prev as f32,
        };
        let sol = nmpc
            .solve(&Pose2::new(0.0, 0.0, pr.yaw as f32), u, &target(pr))
            .unwrap();
        let (j, dmin, excess, mismatch) = evaluate(pr, &p, &sol);
        assert!(
            excess <= 1e-5,
            "{name} problem {}: bound or rate broken by {excess}",
            pr.id
        );
        assert!(
            mismatch <= state_tol,
            "{name} problem {}: states off the model by {mismatch}",
            pr.id
        );
        let reported: f64 = sol.cost.into();
        assert!(
            (reported - j).abs() <= 1e-3 * (1.0 + j),
            "{name} problem {}: reported cost {reported}, documented cost {j}",
            pr.id
        );
        let said_infeasible = sol.status == SolveStatus::Infeasible;
        if std::env::var_os("SUBTRACK_NMPC_REFERENCE_VERBOSE").is_some() {
            println!(
                "{name} {:3} {:16} sqp {:3} qp {:5} J {j:10.4} ref {:10.4} gap {:9.5} % d {dmin:.4} ref {:.4}",
                pr.id,
                sol.status.name(),
                sol.sqp_iterations,
                sol.qp_iterations,
                pr.cost,
                100.0 * (j - pr.cost) / pr.cost,
                pr.min_distance
            );
        }
        fig.iterations = fig.iterations.max(sol.qp_iterations);
        if !pr.infeasible {
            fig.feasible_iterations = fig.feasible_iterations.max(sol.qp_iterations);
        }
        if said_infeasible != pr.infeasible {
            fig.disagreements.push(pr.id);
        }
        if pr.infeasible {
            fig.infeasible += 1;
            let short = pr.min_distance - dmin;
            fig.worst_short = fig.worst_short.max(short);
            if short > 0.02 {
                fig.short.push((pr.id, short));
            }
        } else {
            if dmin < radius(pr) - 1e-3 {
                fig.intrusions.push((pr.id, radius(pr) - dmin));
            }
            fig.gaps.push((j - pr.cost) / pr.cost.max(1e-9));
        }
    }
    fig.gaps.sort_by(f64::total_cmp);
    fig
}

fn percentile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn check(fig: &Figures, total: usize, name: &str) {
    let agreement = 1.0 - fig.disagreements.len() as f64 / total as f64;
    println!(
        "{name}: {total} problems ({} infeasible by the reference): relative cost gap median {:.4} % p95 {:.4} % max {:.4} %; \
         intrusions where the reference keeps the radius {} {:?}; status agreement {:.1} % (differ: {:?}); \
         infeasible: worst shortfall against the max-min plan {:.4} m {:?}; most ADMM iterations {} (feasible problems {})",
        fig.infeasible,
        100.0 * percentile(&fig.gaps, 0.5),
        100.0 * percentile(&fig.gaps, 0.95),
        100.0 * fig.gaps.last().copied().unwrap_or(0.0),
        fig.intrusions.len(),
        fig.intrusions,
        100.0 * agreement,
        fig.disagreements,
        fig.worst_short,
        fig.short,
        fig.iterations,
        fig.feasible_iterations,
    );
    assert!(
        percentile(&fig.gaps, 0.95) <= 0.01,
        "{name}: p95 cost gap above 1 %"
    );
    assert!(
        fig.intrusions.is_empty(),
        "{name}: intrusions {:?}",
        fig.intrusions
    );
    assert!(agreement >= 0.99, "{name}: status agreement {agreement}");
}

/// The figure for truly infeasible problems: the plan keeps within 2 cm of the
/// reference's max-min distance.
fn check_infeasible(fig: &Figures, name: &str) {
    assert!(
        fig.short.is_empty(),
        "{name}: infeasible plans short of the max-min {:?}",
        fig.short
    );
}

#[test]
fn cold_solves_reach_the_reference_optimum() {
    let problems = load();
    if std::env::var_os("SUBTRACK_NMPC_REFERENCE_FILE").is_none() {
        assert!(problems.len() >= 40, "only {} problems", problems.len());
    }
    let f64_fig = run::<f64>(problems, "f64");
    let f32_fig = run::<f32>(problems, "f32");
    check(&f64_fig, problems.len(), "f64");
    check(&f32_fig, problems.len(), "f32");
}

/// Truly infeasible problems: the plan keeps within 2 cm of the reference's max-min
/// distance. With one restoration start, problem 420 ended 2.46 cm short (a local optimum
/// of the max-min problem); `restore_starts` = 3 brings the worst to 0.9 mm.
#[test]
fn infeasible_plans_reach_the_max_min_distance() {
    let problems = load();
    check_infeasible(&run::<f64>(problems, "f64"), "f64");
    check_infeasible(&run::<f32>(problems, "f32"), "f32");
}
