//! Property tests of the NMPC: for any finite input, every output is finite and inside
//! every bound, in f32 and in f64.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use proptest::prelude::*;
use subtrack_core::nmpc::{Nmpc, NmpcParams, SolveStatus, Target, Twist};
use subtrack_core::reference::PersonPrediction;
use subtrack_core::{CoreError, Point2, Pose2};

fn finite_f32(range: f32) -> impl Strategy<Value = f32> {
    prop_oneof![-range..range, Just(0.0f32), Just(range), Just(-range)]
}

fn target() -> impl Strategy<Value = Target> {
    (
        (finite_f32(1e3), finite_f32(1e3), finite_f32(100.0)),
        (finite_f32(5.0), finite_f32(5.0)),
        proptest::option::of((
            (finite_f32(1e3), finite_f32(1e3)),
            (finite_f32(5.0), finite_f32(5.0)),
        )),
        0.0f32..5.0,
    )
        .prop_map(|((gx, gy, gyaw), (vx, vy), person, standoff)| Target {
            goal: Pose2::new(gx, gy, gyaw),
            goal_velocity: Point2::new(vx, vy),
            goal_fixed: false,
            person: person.map(|((px, py), (qx, qy))| PersonPrediction {
                position: Point2::new(px, py),
                velocity: Point2::new(qx, qy),
            }),
            standoff,
        })
}

/// Checks one solution against every bound; `T` converted to f64 for the checks.
fn check(
    p: &NmpcParams,
    u_prev: Twist<f32>,
    status: SolveStatus,
    inputs: &[(f64, f64)],
    states: &[(f64, f64, f64)],
    cost: f64,
) {
    let tol = 1e-5;
    let mut prev = (
        (u_prev.v as f64).clamp(p.v_min as f64, p.v_max as f64),
        (u_prev.omega as f64).clamp(-p.omega_max as f64, p.omega_max as f64),
    );
    assert!(
        cost.is_finite() || status == SolveStatus::NumericalError,
        "cost {cost}"
    );
    for &(v, w) in inputs {
        assert!(v.is_finite() && w.is_finite());
        assert!(
            v >= p.v_min as f64 - tol && v <= p.v_max as f64 + tol,
            "v {v}"
        );
        assert!(w.abs() <= p.omega_max as f64 + tol, "omega {w}");
        assert!(
            (v - prev.0).abs() <= p.dv_max as f64 + tol,
            "dv {} -> {v}",
            prev.0
        );
        assert!(
            (w - prev.1).abs() <= p.domega_max as f64 + tol,
            "domega {} -> {w}",
            prev.1
        );
        prev = (v, w);
    }
    for &(x, y, yaw) in states {
        assert!(x.is_finite() && y.is_finite() && yaw.is_finite());
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn outputs_are_finite_and_within_bounds(
        x in finite_f32(1e3), y in finite_f32(1e3), yaw in finite_f32(100.0),
        v in finite_f32(10.0), w in finite_f32(10.0),
        t in target(),
        second in target(),
    ) {
        let p = NmpcParams::default();
        let pose = Pose2::new(x, y, yaw);
        let u = Twist { v, omega: w };
        let mut n32 = Nmpc::<f32, 20>::new(p).unwrap();
        let mut n64 = Nmpc::<f64, 20>::new(p).unwrap();
        // Twice each, so the warm-started path is exercised too (with a new target).
        for tg in [t, second] {
            let s = n32.solve(&pose, u, &tg).unwrap();
            let ins: Vec<_> = s.inputs.iter().map(|i| (i.v as f64, i.omega as f64)).collect();
            let sts: Vec<_> = s.states.iter().map(|q| (q.x as f64, q.y as f64, q.yaw as f64)).collect();
            check(&p, u, s.status, &ins, &sts, s.cost as f64);
            prop_assert_eq!(s.command, s.inputs[0]);
            prop_assert!(s.min_distance >= 0.0 && s.max_violation >= 0.0);
            let s = n64.solve(&pose, u, &tg).unwrap();
            let ins: Vec<_> = s.inputs.iter().map(|i| (i.v, i.omega)).collect();
            let sts: Vec<_> = s.states.iter().map(|q| (q.x, q.y, q.yaw)).collect();
            check(&p, u, s.status, &ins, &sts, s.cost);
            prop_assert_eq!(s.command, s.inputs[0]);
        }
    }

    #[test]
    fn non_finite_inputs_are_errors_not_panics(which in 0usize..5, bad in prop_oneof![Just(f32::NAN), Just(f32::INFINITY), Just(f32::NEG_INFINITY)]) {
        let mut n = Nmpc::<f32, 20>::new(NmpcParams::default()).unwrap();
        let mut pose = Pose2::new(0.0, 0.0, 0.0);
        let mut u = Twist { v: 0.0, omega: 0.0 };
        let mut t = Target { goal: Pose2::new(1.0, 0.0, 0.0), goal_velocity: Point2::default(), goal_fixed: false, person: None, standoff: 1.5 };
        match which {
            0 => pose.x = bad,
            1 => pose.yaw = bad,
            2 => u.v = bad,
            3 => t.goal.y = bad,
            _ => t.person = Some(PersonPrediction { position: Point2::new(bad, 0.0), velocity: Point2::default() }),
        }
        prop_assert!(matches!(n.solve(&pose, u, &t), Err(CoreError::NonFinite(_))));
    }
}

#[test]
fn invalid_parameters_are_named() {
    let bad = [
        (
            NmpcParams {
                dt: 0.0,
                ..NmpcParams::default()
            },
            "dt",
        ),
        (
            NmpcParams {
                v_min: 0.5,
                ..NmpcParams::default()
            },
            "v_min",
        ),
        (
            NmpcParams {
                v_max: -1.0,
                ..NmpcParams::default()
            },
            "v_max",
        ),
        (
            NmpcParams {
                omega_max: -1.0,
                ..NmpcParams::default()
            },
            "omega_max",
        ),
        (
            NmpcParams {
                dv_max: 0.0,
                ..NmpcParams::default()
            },
            "dv_max",
        ),
        (
            NmpcParams {
                w_dv: 0.0,
                ..NmpcParams::default()
            },
            "w_dv",
        ),
        (
            NmpcParams {
                w_position: -1.0,
                ..NmpcParams::default()
            },
            "w_position",
        ),
        (
            NmpcParams {
                max_sqp_iterations: 0,
                ..NmpcParams::default()
            },
            "max_sqp_iterations",
        ),
    ];
    for (p, name) in bad {
        assert_eq!(p.validate(), Err(CoreError::InvalidParameter(name)));
        assert!(Nmpc::<f32, 20>::new(p).is_err());
    }
    let nan = NmpcParams {
        w_heading: f32::NAN,
        ..NmpcParams::default()
    };
    assert_eq!(nan.validate(), Err(CoreError::NonFinite("w_heading")));
    assert_eq!(NmpcParams::default().validate(), Ok(()));
    let mut n = Nmpc::<f32, 20>::new(NmpcParams::default()).unwrap();
    let t = Target {
        goal: Pose2::default(),
        goal_velocity: Point2::default(),
        goal_fixed: false,
        person: None,
        standoff: -1.0,
    };
    assert_eq!(
        n.solve(&Pose2::default(), Twist::default(), &t)
            .unwrap_err(),
        CoreError::InvalidParameter("standoff")
    );
}

#[test]
fn a_robot_inside_the_standoff_backs_away_and_says_infeasible() {
    let mut n = Nmpc::<f32, 40>::new(NmpcParams::default()).unwrap();
    let person = PersonPrediction {
        position: Point2::new(0.8, 0.0),
        velocity: Point2::default(),
    };
    let t = Target {
        goal: Pose2::new(-0.7, 0.0, 0.0),
        goal_velocity: Point2::default(),
        goal_fixed: false,
        person: Some(person),
        standoff: 1.5,
    };
    let s = n
        .solve(&Pose2::new(0.0, 0.0, 0.0), Twist { v: 0.3, omega: 0.0 }, &t)
        .unwrap();
    assert_eq!(s.status, SolveStatus::Infeasible);
    // Brakes at the full rate limit: from 0.3 m/s to 0.2 m/s.
    assert!((s.command.v - 0.2).abs() < 1e-4, "{:?}", s.command);
    assert!(s.inputs[10].v < -0.4, "backs away: {:?}", s.inputs[10]);
}

#[test]
fn a_fixed_goal_turns_in_place_while_a_moving_one_drives() {
    // The LiDAR-only case: face a person 3 m ahead who walks across at 0.75 m/s.
    let person = PersonPrediction {
        position: Point2::new(3.0, 0.0),
        velocity: Point2::new(0.0, 0.75),
    };
    // Two seconds of closed loop (the real-time iteration converges across cycles).
    let first_seconds = |goal_fixed: bool| {
        let p = NmpcParams::default();
        let mut n = Nmpc::<f32, 40>::new(p).unwrap();
        let (mut pose, mut u, mut fastest) = (Pose2::default(), Twist::default(), 0.0f32);
        for k in 0..40 {
            let at = person.at(k as f32 * p.dt);
            let facing = (at.y - pose.y).atan2(at.x - pose.x);
            let t = Target {
                goal: Pose2::new(0.0, 0.0, facing),
                goal_velocity: Point2::default(),
                goal_fixed,
                person: Some(PersonPrediction {
                    position: at,
                    velocity: person.velocity,
                }),
                standoff: 1.5,
            };
            u = n.solve(&pose, u, &t).unwrap().command;
            fastest = fastest.max(u.v.abs());
            let (s, c) = (pose.yaw.sin(), pose.yaw.cos());
            pose = Pose2::new(
                pose.x + c * u.v * p.dt,
                pose.y + s * u.v * p.dt,
                pose.yaw + u.omega * p.dt,
            );
        }
        fastest
    };
    let fixed = first_seconds(true);
    let moving = first_seconds(false);
    assert!(fixed < 0.05, "turning in place drives at {fixed} m/s");
    assert!(
        moving > 0.2,
        "a goal moving with the person drives: {moving} m/s"
    );
}

#[test]
fn the_workspace_fits_the_microcontroller_budget() {
    // Core + bridge state and stack must fit 64 KiB on the Cortex-M7; the controller's
    // share at the default horizon in f32 is kept under 24 KiB (the solution returned
    // by value is counted separately).
    let ws = core::mem::size_of::<Nmpc<f32, 40>>();
    let sol = core::mem::size_of::<subtrack_core::nmpc::Solution<f32, 40>>();
    println!("Nmpc<f32, 40>: {ws} bytes; Solution<f32, 40>: {sol} bytes");
    assert!(ws <= 24 * 1024, "{ws}");
    assert!(sol <= 1024, "{sol}");
}
