//! Closed-loop tests of the NMPC: a simulated unicycle follows a scripted person.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::needless_range_loop,
    missing_docs
)]

mod nmpc_common;

use nalgebra::RealField;
use nmpc_common::{Person, Robot, reference};
use subtrack_core::nmpc::{Nmpc, NmpcParams, SolveStatus, Target, Twist};

const DT: f64 = 0.05;
const STANDOFF: f32 = 1.5;

/// The walk: (commanded speed, acceleration limit, turn rate) at time `t`.
/// 0.75 m/s along a curve, a stop, a resumed walk, then a sudden turn back towards the
/// robot walking at 0.45 m/s (slower than the robot's 0.5 m/s reverse), then a stop.
fn walk(t: f64) -> (f64, f64, f64) {
    match t {
        t if t < 2.0 => (0.75, 0.8, 0.0),
        t if t < 10.0 => (0.75, 0.8, 0.25),
        t if t < 14.0 => (0.75, 0.8, -0.15),
        t if t < 17.0 => (0.0, 0.8, 0.0),
        t if t < 26.0 => (0.75, 0.8, 0.1),
        t if t < 26.5 => (0.45, 1.0, 0.0),
        t if t < 26.5 + core::f64::consts::PI / 3.0 => (0.45, 1.0, 3.0),
        t if t < 34.0 => (0.45, 1.0, 0.0),
        _ => (0.0, 0.8, 0.0),
    }
}

struct Run {
    min_distance: f64,
    steady_error: f64,
    infeasible_steps: usize,
    max_iterations: u32,
}

fn follow<T: RealField + Copy + Into<f64>>(steps: usize) -> Run {
    let mut nmpc = Nmpc::<T, 40>::new(NmpcParams::default()).unwrap();
    let mut robot = Robot {
        x: 0.0,
        y: 0.0,
        yaw: 0.0,
    };
    let mut person = Person {
        x: 3.0,
        y: 0.0,
        heading: 0.0,
        speed: 0.0,
    };
    let mut u = Twist {
        v: 0.0f32,
        omega: 0.0f32,
    };
    let p = *nmpc.params();
    let (mut min_d, mut err_sum, mut err_n, mut infeasible, mut max_it) =
        (f64::INFINITY, 0.0, 0, 0, 0);
    for i in 0..steps {
        let t = i as f64 * DT;
        let target = Target::from(&reference(&robot, &person, STANDOFF));
        let sol = nmpc.solve(&robot.pose(), u, &target).unwrap();
        let v: f64 = sol.command.v.into();
        let w: f64 = sol.command.omega.into();
        assert!(v.is_finite() && w.is_finite());
        assert!(
            v >= p.v_min as f64 - 1e-6 && v <= p.v_max as f64 + 1e-6,
            "v {v}"
        );
        assert!(w.abs() <= p.omega_max as f64 + 1e-6);
        assert!(
            (v - u.v as f64).abs() <= p.dv_max as f64 + 1e-5,
            "dv at {t}"
        );
        assert!(
            (w - u.omega as f64).abs() <= p.domega_max as f64 + 1e-5,
            "dw at {t}"
        );
        if sol.status == SolveStatus::Infeasible {
            infeasible += 1;
        }
        max_it = max_it.max(sol.qp_iterations);
        u = Twist {
            v: v as f32,
            omega: w as f32,
        };
        robot.advance(v, w, DT);
        let (sc, acc, tr) = walk(t);
        person.advance(sc, acc, tr, DT);
        let d = person.distance(&robot);
        min_d = min_d.min(d);
        // Steady following: the long curved walk, after the start-up transient.
        if (6.0..10.0).contains(&t) || (21.0..26.0).contains(&t) {
            err_sum += (d - STANDOFF as f64).abs();
            err_n += 1;
        }
    }
    Run {
        min_distance: min_d,
        steady_error: err_sum / err_n.max(1) as f64,
        infeasible_steps: infeasible,
        max_iterations: max_it,
    }
}

#[test]
fn follows_a_walking_person_without_breaking_the_standoff_f32() {
    let run = follow::<f32>(800);
    println!(
        "f32: steady following error {:.3} m, minimum distance {:.3} m, infeasible steps {}, max QP iterations {}",
        run.steady_error, run.min_distance, run.infeasible_steps, run.max_iterations
    );
    assert!(
        run.min_distance >= STANDOFF as f64 - 1e-3,
        "standoff broken: {}",
        run.min_distance
    );
    assert!(
        run.steady_error < 0.25,
        "following error {}",
        run.steady_error
    );
    assert_eq!(run.infeasible_steps, 0);
}

#[test]
fn follows_a_walking_person_without_breaking_the_standoff_f64() {
    let run = follow::<f64>(800);
    println!(
        "f64: steady following error {:.3} m, minimum distance {:.3} m, infeasible steps {}, max QP iterations {}",
        run.steady_error, run.min_distance, run.infeasible_steps, run.max_iterations
    );
    assert!(
        run.min_distance >= STANDOFF as f64 - 1e-3,
        "standoff broken: {}",
        run.min_distance
    );
    assert!(
        run.steady_error < 0.25,
        "following error {}",
        run.steady_error
    );
    assert_eq!(run.infeasible_steps, 0);
}

/// Closed loop of a head-on charge at 1.5 m/s from 2.0 m, robot at rest, for
/// `charge_steps` steps of the 60 simulated: (least distance kept, infeasible steps
/// during the charge, least distance of straight reversing at the rate limit).
fn charge<T: RealField + Copy + Into<f64>>(charge_steps: usize) -> (f64, usize, f64) {
    let p = NmpcParams::default();
    let start = || Person {
        x: 2.0,
        y: 0.0,
        heading: core::f64::consts::PI,
        speed: 1.5,
    };
    let speed = |i: usize| if i < charge_steps { 1.5 } else { 0.0 };
    // One admissible policy: reverse straight at the rate limit.
    let (mut robot, mut person) = (
        Robot {
            x: 0.0,
            y: 0.0,
            yaw: 0.0,
        },
        start(),
    );
    let (mut v, mut escape) = (0.0f64, f64::INFINITY);
    for i in 0..60 {
        v = (v - p.dv_max as f64).max(p.v_min as f64);
        robot.advance(v, 0.0, DT);
        person.advance(speed(i), 1e3, 0.0, DT);
        escape = escape.min(person.distance(&robot));
    }
    let (mut robot, mut person) = (
        Robot {
            x: 0.0,
            y: 0.0,
            yaw: 0.0,
        },
        start(),
    );
    let mut u = Twist {
        v: 0.0f32,
        omega: 0.0f32,
    };
    let mut nmpc = Nmpc::<T, 40>::new(p).unwrap();
    let (mut min_d, mut infeasible) = (f64::INFINITY, 0);
    for i in 0..60 {
        let target = Target::from(&reference(&robot, &person, STANDOFF));
        let s = nmpc.solve(&robot.pose(), u, &target).unwrap();
        let (v, w): (f64, f64) = (s.command.v.into(), s.command.omega.into());
        if i < charge_steps && s.status == SolveStatus::Infeasible {
            infeasible += 1;
        }
        assert!(v >= p.v_min as f64 - 1e-6 && (v - u.v as f64).abs() <= p.dv_max as f64 + 1e-5);
        u = Twist {
            v: v as f32,
            omega: w as f32,
        };
        robot.advance(v, w, DT);
        person.advance(speed(i), 1e3, 0.0, DT);
        min_d = min_d.min(person.distance(&robot));
    }
    (min_d, infeasible, escape)
}

/// The person charges head-on at 1.5 m/s, faster than the robot's 1.2 m/s top speed and
/// its 0.5 m/s reverse: no admissible command keeps the standoff, and the controller
/// must say so on (nearly) every step of the charge.
///
/// Each cycle plans the greatest least distance against the predicted charge, which
/// continues over the whole 2 s horizon: a dodge to the side, since reversing alone is
/// run over. When the charge does continue (3 s), the controller must keep at least
/// what straight reversing keeps. When the person stops after 1 s, which the prediction
/// cannot know, the dodge keeps less than reversing would have (printed, docs/nmpc.md);
/// the plan of each cycle is checked against an independent search in
/// `the_infeasible_plan_keeps_the_distance_of_an_independent_search`.
#[test]
fn dodges_a_charge_and_says_infeasible() {
    for (name, (kept, infeasible, escape), steps) in [
        ("f32, 3 s charge", charge::<f32>(60), 60),
        ("f64, 3 s charge", charge::<f64>(60), 60),
        ("f32, 1 s charge", charge::<f32>(20), 20),
        ("f64, 1 s charge", charge::<f64>(20), 20),
    ] {
        println!(
            "{name}: least distance {kept:.4} m, straight reversing {escape:.4} m, infeasible steps during the charge {infeasible}/{steps}"
        );
        assert!(infeasible + 2 >= steps.min(30), "{name}: {infeasible}");
        if steps == 60 {
            assert!(
                kept >= escape,
                "{name}: kept {kept}, reversing keeps {escape}"
            );
        }
    }
}

/// The exact step of docs/nmpc.md, written independently for the search below.
fn exact_step(x: &mut [f64; 3], v: f64, w: f64) {
    let a = w * DT / 2.0;
    let s = if a.abs() < 1e-9 { 1.0 } else { a.sin() / a };
    x[0] += v * DT * s * (x[2] + a).cos();
    x[1] += v * DT * s * (x[2] + a).sin();
    x[2] += w * DT;
}

/// Least distance to the predicted person of the admissible sequence that approaches,
/// segment by segment (10 steps each), the target inputs `targets` at the rate limits.
fn segment_plan_distance(
    p: &NmpcParams,
    x0: [f64; 3],
    u0: [f64; 2],
    person: [f64; 4],
    targets: &[[f64; 2]; 4],
) -> f64 {
    let (mut x, mut u, mut dmin) = (x0, u0, f64::INFINITY);
    for k in 0..40 {
        let t = targets[k / 10];
        let v = t[0].clamp(u[0] - p.dv_max as f64, u[0] + p.dv_max as f64);
        let w = t[1].clamp(u[1] - p.domega_max as f64, u[1] + p.domega_max as f64);
        u = [
            v.clamp(p.v_min as f64, p.v_max as f64),
            w.clamp(-p.omega_max as f64, p.omega_max as f64),
        ];
        exact_step(&mut x, u[0], u[1]);
        let tk = DT * (k + 1) as f64;
        let (ox, oy) = (person[0] + person[2] * tk, person[1] + person[3] * tk);
        dmin = dmin.min(((x[0] - ox).powi(2) + (x[1] - oy).powi(2)).sqrt());
    }
    dmin
}

/// An independent lower bound on the greatest least distance: a grid over four-segment
/// target sequences (4 speeds × 5 turn rates per segment), then a seeded random local
/// search around the best one.
fn searched_max_min(p: &NmpcParams, x0: [f64; 3], u0: [f64; 2], person: [f64; 4]) -> f64 {
    let vs = [p.v_min as f64, 0.0, 0.6, p.v_max as f64];
    let om = p.omega_max as f64;
    let ws = [-om, -om / 2.0, 0.0, om / 2.0, om];
    let mut best = (f64::NEG_INFINITY, [[0.0; 2]; 4]);
    for code in 0..20usize.pow(4) {
        let mut t = [[0.0; 2]; 4];
        let mut c = code;
        for seg in &mut t {
            *seg = [vs[c % 4], ws[(c / 4) % 5]];
            c /= 20;
        }
        let d = segment_plan_distance(p, x0, u0, person, &t);
        if d > best.0 {
            best = (d, t);
        }
    }
    let mut seed = 0x2545_f491_4f6c_dd1du64;
    let mut rnd = || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    for i in 0..20_000 {
        let scale = if i < 10_000 { 0.5 } else { 0.1 };
        let mut t = best.1;
        for seg in &mut t {
            seg[0] = (seg[0] + scale * 1.7 * rnd()).clamp(p.v_min as f64, p.v_max as f64);
            seg[1] = (seg[1] + scale * 3.0 * rnd()).clamp(-om, om);
        }
        let d = segment_plan_distance(p, x0, u0, person, &t);
        if d > best.0 {
            best = (d, t);
        }
    }
    best.0
}

/// Where no admissible plan keeps the standoff, the solver says `Infeasible` and plans
/// a least distance within 2 cm of (or above) an independent search over admissible
/// input sequences: head-on, from the side, from behind, and at a moving robot.
#[test]
fn the_infeasible_plan_keeps_the_distance_of_an_independent_search() {
    let p = NmpcParams::default();
    // (robot yaw, previous (v, ω), person (x, y, vx, vy))
    let cases = [
        (0.0, [0.0, 0.0], [2.0, 0.0, -1.5, 0.0]),
        (0.0, [0.0, 0.0], [0.0, 2.0, 0.0, -1.5]),
        (0.0, [0.0, 0.0], [-1.8, 0.3, 1.5, 0.0]),
        (0.5, [0.8, 0.3], [2.2, 1.0, -1.4, -0.5]),
    ];
    for (yaw, u0, person) in cases {
        let bound = searched_max_min(&p, [0.0, 0.0, yaw], u0, person);
        let target = Target {
            goal: subtrack_core::Pose2::new(person[0] as f32 * 0.3, person[1] as f32 * 0.3, 0.0),
            goal_velocity: subtrack_core::Point2::default(),
            goal_fixed: false,
            person: Some(subtrack_core::reference::PersonPrediction {
                position: subtrack_core::Point2::new(person[0] as f32, person[1] as f32),
                velocity: subtrack_core::Point2::new(person[2] as f32, person[3] as f32),
            }),
            standoff: STANDOFF,
        };
        let pose = subtrack_core::Pose2::new(0.0, 0.0, yaw as f32);
        let u = Twist {
            v: u0[0] as f32,
            omega: u0[1] as f32,
        };
        let s64 = Nmpc::<f64, 40>::new(p)
            .unwrap()
            .solve(&pose, u, &target)
            .unwrap();
        let s32 = Nmpc::<f32, 40>::new(p)
            .unwrap()
            .solve(&pose, u, &target)
            .unwrap();
        println!(
            "person {person:?}: searched max-min {bound:.4} m, solver f64 {:.4} m ({}), f32 {:.4} m ({})",
            s64.min_distance,
            s64.status.name(),
            s32.min_distance,
            s32.status.name()
        );
        assert!(
            bound < STANDOFF as f64,
            "the case must be infeasible: {bound}"
        );
        assert_eq!(s64.status, SolveStatus::Infeasible);
        assert_eq!(s32.status, SolveStatus::Infeasible);
        assert!(
            s64.min_distance >= bound - 0.02,
            "f64 {} < {bound}",
            s64.min_distance
        );
        assert!(
            f64::from(s32.min_distance) >= bound - 0.02,
            "f32 {} < {bound}",
            s32.min_distance
        );
    }
}
