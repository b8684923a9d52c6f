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

/// The person charges head-on at 1.5 m/s, faster than the robot's 1.2 m/s top speed and
/// its 0.5 m/s reverse, for 1 s and then stops.
///
/// Best achievable: within 1 s the robot cannot turn the 114° it would need before
/// driving forward moves it away faster than reversing does (it turns at most about
/// 1.3 rad with the ω rate limit), so no admissible command separates faster than
/// 0.5 m/s, and straight reversing at the full rate limit is optimal. The figure is
/// computed below by simulating exactly that escape.
#[test]
fn keeps_the_largest_distance_the_bounds_allow_when_charged() {
    let p = NmpcParams::default();
    let d0 = 2.0;
    let charge_speed = 1.5;
    let charge_steps = 20;
    let start = |robot: &Robot| Person {
        x: robot.x + d0,
        y: robot.y,
        heading: core::f64::consts::PI,
        speed: charge_speed,
    };

    // The best escape: reverse straight at the rate limit.
    let mut robot = Robot {
        x: 0.0,
        y: 0.0,
        yaw: 0.0,
    };
    let mut person = start(&robot);
    let mut v = 0.0f64;
    let mut best = f64::INFINITY;
    for i in 0..60 {
        v = (v - p.dv_max as f64).max(p.v_min as f64);
        robot.advance(v, 0.0, DT);
        let sc = if i < charge_steps { charge_speed } else { 0.0 };
        person.advance(sc, 1e3, 0.0, DT);
        best = best.min(person.distance(&robot));
    }

    for f64_run in [false, true] {
        let mut robot = Robot {
            x: 0.0,
            y: 0.0,
            yaw: 0.0,
        };
        let mut person = start(&robot);
        let mut u = Twist {
            v: 0.0f32,
            omega: 0.0f32,
        };
        let mut nmpc32 = Nmpc::<f32, 40>::new(p).unwrap();
        let mut nmpc64 = Nmpc::<f64, 40>::new(p).unwrap();
        let mut min_d = f64::INFINITY;
        let mut infeasible_during_charge = 0;
        for i in 0..60 {
            let target = Target::from(&reference(&robot, &person, STANDOFF));
            let (status, v, w) = if f64_run {
                let s = nmpc64.solve(&robot.pose(), u, &target).unwrap();
                (s.status, s.command.v, s.command.omega)
            } else {
                let s = nmpc32.solve(&robot.pose(), u, &target).unwrap();
                (s.status, s.command.v as f64, s.command.omega as f64)
            };
            if i < charge_steps && status == SolveStatus::Infeasible {
                infeasible_during_charge += 1;
            }
            assert!(v >= p.v_min as f64 - 1e-6 && (v - u.v as f64).abs() <= p.dv_max as f64 + 1e-5);
            u = Twist {
                v: v as f32,
                omega: w as f32,
            };
            robot.advance(v, w, DT);
            let sc = if i < charge_steps { charge_speed } else { 0.0 };
            person.advance(sc, 1e3, 0.0, DT);
            min_d = min_d.min(person.distance(&robot));
        }
        println!(
            "charge ({}): minimum distance {min_d:.4} m, best achievable {best:.4} m, infeasible steps during the charge {infeasible_during_charge}/{charge_steps}",
            if f64_run { "f64" } else { "f32" }
        );
        // On `Infeasible` the controller backs straight off at the rate limit, which is
        // the optimum here: it must keep the best achievable distance to the millimetre.
        assert!(
            min_d >= best - 1e-3,
            "kept {min_d}, the bounds allow {best}"
        );
        assert!(
            min_d <= best + 1e-6,
            "better than the proven optimum? {min_d} > {best}"
        );
        // The controller must say so while the standoff cannot be kept.
        assert!(
            infeasible_during_charge >= charge_steps - 2,
            "{infeasible_during_charge}"
        );
    }
}
