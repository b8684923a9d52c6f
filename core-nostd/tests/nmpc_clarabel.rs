//! The QPs the NMPC solves, cross-checked against clarabel's interior-point solution of
//! the same problem (with the exact penalty written as slack variables).
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::needless_range_loop,
    missing_docs,
    non_snake_case
)]

mod nmpc_common;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, SupportedConeT,
    ZeroConeT,
};
use nalgebra::{SMatrix, SVector};
use nmpc_common::{Person, Robot, reference};
use subtrack_core::nmpc::model::{NU, NX};
use subtrack_core::nmpc::qp::{Admm, LinearQp, QpSettings, QpStatus};
use subtrack_core::nmpc::{Nmpc, NmpcParams, Target, Twist};
use subtrack_core::reference::PersonPrediction;
use subtrack_core::{Point2, Pose2};

/// A small deterministic generator (xorshift64*), so failures reproduce.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.next()
    }
}

/// Clarabel's solution of `qp`: the states `z₁..z_N` and decisions `Δ₀..Δ_{N−1}`.
fn clarabel_solve<const N: usize>(qp: &LinearQp<f64, N>) -> (Vec<[f64; NX]>, Vec<[f64; NU]>, f64) {
    let nz = NX * N;
    let nd = NU * N;
    let n = nz + nd + N; // plus one slack per standoff row
    let zi = |k: usize, i: usize| NX * k + i;
    let di = |k: usize, i: usize| nz + NU * k + i;
    let si = |k: usize| nz + nd + k;
    // Objective: P is diagonal, so its upper triangle is itself.
    let mut pi = Vec::new();
    let mut pv = Vec::new();
    let mut q = vec![0.0; n];
    for k in 0..N {
        for i in 0..NX {
            pi.push(zi(k, i));
            pv.push(qp.q_diag[k][i]);
            q[zi(k, i)] = qp.q_lin[k][i];
        }
        for i in 0..NU {
            pi.push(di(k, i));
            pv.push(qp.r_diag[i]);
        }
        q[si(k)] = if qp.active[k] { qp.penalty } else { 0.0 };
    }
    let P = CscMatrix::new_from_triplets(n, n, pi.clone(), pi, pv);
    let (mut ar, mut ac, mut av, mut b) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let mut row = 0;
    // Dynamics: z_{k+1} − A z_k − B Δ_k = c_k (+ A z₀ at k = 0), the zero cone.
    for k in 0..N {
        for i in 0..NX {
            ar.push(row);
            ac.push(zi(k, i));
            av.push(1.0);
            let mut rhs = qp.c[k][i];
            for j in 0..NX {
                let a = qp.a[k][(i, j)];
                if k == 0 {
                    rhs += a * qp.z0[j];
                } else if a != 0.0 {
                    ar.push(row);
                    ac.push(zi(k - 1, j));
                    av.push(-a);
                }
            }
            for j in 0..NU {
                let bb = qp.b[k][(i, j)];
                if bb != 0.0 {
                    ar.push(row);
                    ac.push(di(k, j));
                    av.push(-bb);
                }
            }
            b.push(rhs);
            row += 1;
        }
    }
    let n_eq = row;
    let mut ineq = |cols: &[(usize, f64)], rhs: f64, row: &mut usize| {
        for &(c, v) in cols {
            ar.push(*row);
            ac.push(c);
            av.push(v);
        }
        b.push(rhs);
        *row += 1;
    };
    for k in 0..N {
        for i in 0..NU {
            ineq(&[(di(k, i), 1.0)], qp.du_max[i], &mut row);
            ineq(&[(di(k, i), -1.0)], -qp.du_min[i], &mut row);
            ineq(&[(zi(k, 3 + i), 1.0)], qp.u_max[i], &mut row);
            ineq(&[(zi(k, 3 + i), -1.0)], -qp.u_min[i], &mut row);
        }
        // σ ≥ 0, and nᵀp + σ ≥ l where the standoff row is present (σ = 0 elsewhere).
        ineq(&[(si(k), -1.0)], 0.0, &mut row);
        if qp.active[k] {
            ineq(
                &[
                    (zi(k, 0), -qp.normal[k][0]),
                    (zi(k, 1), -qp.normal[k][1]),
                    (si(k), -1.0),
                ],
                -qp.lower[k],
                &mut row,
            );
        } else {
            ineq(&[(si(k), 1.0)], 0.0, &mut row);
        }
    }
    let A = CscMatrix::new_from_triplets(row, n, ar, ac, av);
    let cones: Vec<SupportedConeT<f64>> = vec![ZeroConeT(n_eq), NonnegativeConeT(row - n_eq)];
    let settings = DefaultSettings {
        verbose: false,
        tol_gap_abs: 1e-11,
        tol_gap_rel: 1e-11,
        tol_feas: 1e-11,
        tol_ktratio: 1e-9,
        max_iter: 200,
        ..DefaultSettings::default()
    };
    let mut solver = DefaultSolver::new(&P, &q, &A, &b, &cones, settings).unwrap();
    solver.solve();
    assert!(
        matches!(
            solver.solution.status,
            SolverStatus::Solved | SolverStatus::AlmostSolved
        ),
        "clarabel: {:?}",
        solver.solution.status
    );
    let x = &solver.solution.x;
    let z = (0..N)
        .map(|k| core::array::from_fn(|i| x[zi(k, i)]))
        .collect();
    let d = (0..N)
        .map(|k| core::array::from_fn(|i| x[di(k, i)]))
        .collect();
    (z, d, solver.solution.obj_val)
}

/// Cases per group: 100 in optimised builds (`cargo test --release`: 300 QPs in all),
/// the first 10 in debug builds so that the debug test stays within CI's time.
const CASES: usize = if cfg!(debug_assertions) { 10 } else { 100 };
/// Every how many closed-loop steps a scripted QP is compared (100 of 300 in release).
const SCRIPTED_EVERY: usize = if cfg!(debug_assertions) { 30 } else { 3 };

/// The most ADMM iterations any case needed (printed with the figures).
static ITERATIONS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);

/// ADMM run to a tight tolerance (the closed loop uses a looser one).
fn tight() -> QpSettings {
    QpSettings {
        max_iterations: 300,
        check_every: 10,
        adapt_every: 50,
        eps_abs: 1e-10,
        eps_rel: 0.0,
        eps_standoff: 1e-10,
        polish: true,
        polish_rounds: 10,
        polish_refinements: 30,
        polish_weight: 1e5,
        ..QpSettings::default()
    }
}

/// Solves `qp` with ADMM from a cold start and compares with clarabel; returns the
/// largest difference in any state or decision, and whether ADMM met its tolerance.
fn compare<const N: usize>(qp: &LinearQp<f64, N>, what: &str) -> (f64, bool) {
    let mut admm = Admm::<f64, N>::new();
    let z0 = [qp.z0; N];
    let d0 = [SVector::<f64, NU>::zeros(); N];
    admm.init_split(qp, &z0, &d0);
    // ADMM from a cold start, polished; where the active-set guess is not yet right, ADMM
    // goes on from where it stopped (a test may spend far more than the controller does).
    let mut report = admm.solve(qp, &tight());
    let mut total = report.iterations;
    for _ in 0..12 {
        if report.status == QpStatus::Solved {
            break;
        }
        report = admm.solve(qp, &tight());
        total += report.iterations;
    }
    if report.status != QpStatus::Solved {
        // Polishing found no consistent active set (degenerate, nearly parallel standoff
        // rows): plain ADMM to a tighter tolerance instead.
        let long = QpSettings {
            max_iterations: 20_000,
            polish: false,
            ..tight()
        };
        report = admm.solve(qp, &long);
        total += report.iterations;
    }
    ITERATIONS.fetch_max(total as usize, std::sync::atomic::Ordering::Relaxed);
    let solved = report.status == QpStatus::Solved;
    let (zc, dc, obj) = clarabel_solve(qp);
    let mut diff = 0.0f64;
    for k in 0..N {
        for i in 0..NX {
            diff = diff.max((admm.z[k][i] - zc[k][i]).abs());
        }
        for i in 0..NU {
            diff = diff.max((admm.du[k][i] - dc[k][i]).abs());
        }
    }
    let f = qp.objective(&admm.z, &admm.du);
    if diff > 1e-5 {
        // Outside the bar (a degenerate QP that ADMM did not finish within the test's
        // budget): it must still be close, and is counted.
        assert!(
            diff <= 1e-3,
            "{what}: ADMM {diff:e} from clarabel ({report:?}, solved {solved})"
        );
        println!("{what}: {diff:e} from clarabel after {total} ADMM iterations (solved {solved})");
        return (diff, false);
    }
    // Both objectives are ½xᵀPx + qᵀx (+ M·σ), with no constant left out.
    assert!(
        (f - obj).abs() <= 1e-6 * (1.0 + obj.abs()),
        "{what}: objective {f} vs clarabel {obj}"
    );
    (diff, true)
}

/// Tallies of a batch of comparisons.
#[derive(Default)]
struct Tally {
    cases: usize,
    beyond: usize,
    worst: f64,
}

impl Tally {
    fn add(&mut self, (diff, within): (f64, bool)) {
        self.cases += 1;
        self.beyond += usize::from(!within);
        if within {
            self.worst = self.worst.max(diff);
        }
    }
    fn check(&self, what: &str) {
        println!(
            "{what}: {} cases, worst difference from clarabel {:e}; {} beyond 1e-5 (all within 1e-3)",
            self.cases, self.worst, self.beyond
        );
        assert!(
            self.beyond * 100 <= self.cases,
            "{what}: more than 1% of cases beyond 1e-5"
        );
    }
}

#[test]
fn random_general_qps_agree_with_clarabel() {
    const N: usize = 12;
    let mut rng = Rng(0x5eed_1234_abcd_0001);
    let mut tally = Tally::default();
    for case in 0..CASES {
        let mut qp = LinearQp::<f64, N>::zeroed();
        qp.z0 = SVector::from_fn(|i, _| {
            if i < 3 {
                rng.range(-2.0, 2.0)
            } else {
                rng.range(-0.5, 0.5)
            }
        });
        for k in 0..N {
            let mut a = SMatrix::<f64, NX, NX>::identity();
            for i in 0..3 {
                for j in 2..NX {
                    a[(i, j)] += rng.range(-0.1, 0.1);
                }
            }
            qp.a[k] = a;
            let mut b = SMatrix::<f64, NX, NU>::zeros();
            for i in 0..3 {
                for j in 0..NU {
                    b[(i, j)] = rng.range(-0.1, 0.1);
                }
            }
            b[(3, 0)] = 1.0;
            b[(4, 1)] = 1.0;
            qp.b[k] = b;
            qp.c[k] = SVector::from_fn(|i, _| if i < 3 { rng.range(-0.05, 0.05) } else { 0.0 });
            qp.q_diag[k] = SVector::from_fn(|_, _| rng.range(0.0, 10.0));
            qp.q_lin[k] = SVector::from_fn(|_, _| rng.range(-10.0, 10.0));
            qp.active[k] = rng.next() < 0.7;
            let ang = rng.range(-3.2, 3.2);
            qp.normal[k] = SVector::<f64, 2>::new(ang.cos(), ang.sin());
            qp.lower[k] = rng.range(-1.0, 1.5);
        }
        qp.r_diag = SVector::from_fn(|_, _| rng.range(0.5, 20.0));
        qp.du_max = SVector::from_fn(|_, _| rng.range(0.05, 0.3));
        qp.du_min = -qp.du_max;
        qp.u_max = SVector::from_fn(|_, _| rng.range(0.6, 1.5));
        qp.u_min = SVector::from_fn(|_, _| rng.range(-1.0, -0.5));
        qp.penalty = rng.range(1.0, 100.0);
        tally.add(compare(&qp, &format!("random case {case}")));
    }
    tally.check("random general QPs");
}

#[test]
fn nmpc_linearisations_agree_with_clarabel() {
    const N: usize = 40;
    // One QP per solve, from the held input when cold: the linearisations of the
    // real-time scheme (a cold solve's multi-start would pick other points).
    let params = NmpcParams {
        max_sqp_iterations: 1,
        cold_sqp_iterations: 1,
        cold_starts: 1,
        probe_iterations: 1,
        ..NmpcParams::default()
    };
    let mut rng = Rng(0x5eed_0000_2222_0002);
    let mut tally = Tally::default();
    let mut restoration = 0;
    // Random situations, with and without a person, feasible and not.
    for case in 0..CASES {
        let mut nmpc = Nmpc::<f64, N>::new(params).unwrap();
        let pose = Pose2::new(
            rng.range(-5.0, 5.0) as f32,
            rng.range(-5.0, 5.0) as f32,
            rng.range(-3.1, 3.1) as f32,
        );
        let u = Twist {
            v: rng.range(-0.8, 1.5) as f32,
            omega: rng.range(-2.0, 2.0) as f32,
        };
        let r = rng.range(0.5, 4.0);
        let bearing = rng.range(-3.1, 3.1);
        let person = Point2::new(
            pose.x + (r * bearing.cos()) as f32,
            pose.y + (r * bearing.sin()) as f32,
        );
        let velocity = Point2::new(rng.range(-1.5, 1.5) as f32, rng.range(-1.5, 1.5) as f32);
        let target = Target {
            goal: Pose2::new(
                rng.range(-5.0, 5.0) as f32,
                rng.range(-5.0, 5.0) as f32,
                rng.range(-3.1, 3.1) as f32,
            ),
            goal_velocity: Point2::default(),
            goal_fixed: false,
            person: if case % 5 == 4 {
                None
            } else {
                Some(PersonPrediction {
                    position: person,
                    velocity,
                })
            },
            standoff: 1.5,
        };
        let sol = nmpc.solve(&pose, u, &target).unwrap();
        // The real-time scheme's QPs: a solve that went on to the restoration phase
        // (whose QPs have no tracking cost: nearly LPs) is not compared.
        if sol.sqp_iterations > 1 || nmpc.last_qp_restores() {
            restoration += 1;
            continue;
        }
        tally.add(compare(nmpc.last_qp(), &format!("nmpc case {case}")));
    }
    // Scripted: the QPs met along a closed-loop follow, including the transients.
    let mut nmpc = Nmpc::<f64, N>::new(params).unwrap();
    let mut robot = Robot {
        x: 0.0,
        y: 0.0,
        yaw: 0.3,
    };
    let mut person = Person {
        x: 2.5,
        y: 1.0,
        heading: 0.0,
        speed: 0.0,
    };
    let mut u = Twist {
        v: 0.0f32,
        omega: 0.0f32,
    };
    for i in 0..300 {
        let target = Target::from(&reference(&robot, &person, 1.5));
        let sol = nmpc.solve(&robot.pose(), u, &target).unwrap();
        if i % SCRIPTED_EVERY == 0 && !nmpc.last_qp_restores() {
            tally.add(compare(nmpc.last_qp(), &format!("scripted step {i}")));
        }
        u = Twist {
            v: sol.command.v as f32,
            omega: sol.command.omega as f32,
        };
        robot.advance(sol.command.v, sol.command.omega, 0.05);
        let turn = if i > 150 && i < 170 { 3.0 } else { 0.2 };
        person.advance(if i < 200 { 0.75 } else { 0.0 }, 1.0, turn, 0.05);
    }
    tally.check("NMPC linearisations (random and scripted)");
    println!("random cases that went on to the restoration phase (not compared): {restoration}");
    println!(
        "most ADMM iterations in one case: {}",
        ITERATIONS.load(std::sync::atomic::Ordering::Relaxed)
    );
}
