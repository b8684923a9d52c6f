//! The NMPC over a 2,000-step closed-loop follow, against OpEn (PANOC + ALM) solving
//! the same optimal-control problem from the same states in the same run.
//!
//! Prints median and worst solve times, the time ratio, the OCP costs of both plans
//! (evaluated by one common function) and every constraint violation; then a small
//! criterion group times single warm solves.
//!
//! Run: `cargo bench -p subtrack-core --bench nmpc` (add `-- --quick-loop` to skip
//! criterion).
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::needless_range_loop,
    missing_docs
)]

use std::time::Instant;

use criterion::Criterion;
use optimization_engine::{
    SolverError,
    alm::{AlmCache, AlmFactory, AlmOptimizer, AlmProblem, NO_JACOBIAN_MAPPING, NO_MAPPING},
    constraints::{Ball2, Rectangle},
    core::{ExitStatus, panoc::PANOCCache},
};
use subtrack_core::nmpc::model::{InputVec, StateVec, step, step_jacobians};
use subtrack_core::nmpc::{Nmpc, NmpcParams, SolveStatus, Target, Twist};
use subtrack_core::reference::{Case, PersonPrediction, Reference};
use subtrack_core::{Point2, Pose2, wrap_angle};

const N: usize = 40;
const DT: f64 = 0.05;
const STEPS: usize = 2000;
const STANDOFF: f32 = 1.5;

/// One OCP instance in world coordinates (f64): what both solvers are given.
#[derive(Clone)]
struct Ocp {
    z0: StateVec<f64>,
    goal: Vec<[f64; 3]>,
    person: Vec<[f64; 2]>,
    keep: f64,
    p: NmpcParams,
}

impl Ocp {
    fn new(pose: &Pose2, u_prev: Twist<f32>, t: &Target, p: &NmpcParams) -> Self {
        let a0 = (
            (u_prev.v as f64).clamp(p.v_min as f64, p.v_max as f64),
            (u_prev.omega as f64).clamp(-p.omega_max as f64, p.omega_max as f64),
        );
        let goal_yaw = pose.yaw as f64 + wrap_angle(t.goal.yaw - pose.yaw) as f64;
        let person = t.person.unwrap();
        let (mut goal, mut pers) = (Vec::new(), Vec::new());
        for k in 0..N {
            let tk = p.dt as f64 * (k + 1) as f64;
            goal.push([
                t.goal.x as f64 + person.velocity.x as f64 * tk,
                t.goal.y as f64 + person.velocity.y as f64 * tk,
                goal_yaw,
            ]);
            pers.push([
                person.position.x as f64 + person.velocity.x as f64 * tk,
                person.position.y as f64 + person.velocity.y as f64 * tk,
            ]);
        }
        Self {
            z0: StateVec::new(pose.x as f64, pose.y as f64, pose.yaw as f64, a0.0, a0.1),
            goal,
            person: pers,
            keep: (t.standoff + p.standoff_margin) as f64,
            p: *p,
        }
    }

    fn rollout(&self, u: &[f64]) -> Vec<StateVec<f64>> {
        let mut z = self.z0;
        (0..N)
            .map(|k| {
                z = step(&z, &InputVec::new(u[2 * k], u[2 * k + 1]), self.p.dt as f64);
                z
            })
            .collect()
    }

    /// The objective of docs/nmpc.md on the nonlinear model (no standoff term).
    fn cost(&self, u: &[f64]) -> f64 {
        let p = &self.p;
        let zs = self.rollout(u);
        let mut f = 0.0;
        let mut prev = (self.z0[3], self.z0[4]);
        for k in 0..N {
            let m = if k == N - 1 { p.w_terminal as f64 } else { 1.0 };
            let (z, g) = (&zs[k], &self.goal[k]);
            f += 0.5
                * m
                * (p.w_position as f64 * ((z[0] - g[0]).powi(2) + (z[1] - g[1]).powi(2))
                    + p.w_heading as f64 * (z[2] - g[2]).powi(2));
            let (v, w) = (u[2 * k], u[2 * k + 1]);
            f += 0.5 * (p.w_v as f64 * v * v + p.w_omega as f64 * w * w);
            f += 0.5
                * (p.w_dv as f64 * (v - prev.0).powi(2) + p.w_domega as f64 * (w - prev.1).powi(2));
            prev = (v, w);
        }
        f
    }

    /// Gradient of a function of the rolled-out poses, given its partials `gp` (per
    /// step: x, y, yaw), by the adjoint of the dynamics; added into `grad`.
    fn backprop(&self, u: &[f64], gp: &[[f64; 3]], grad: &mut [f64]) {
        let mut z = self.z0;
        let mut jac = Vec::with_capacity(N);
        for k in 0..N {
            let d = InputVec::new(u[2 * k] - z[3], u[2 * k + 1] - z[4]);
            let (next, a, _) = step_jacobians(&z, &d, self.p.dt as f64);
            jac.push(a);
            z = next;
        }
        let (mut lx, mut ly, mut lt) = (0.0, 0.0, 0.0);
        for k in (0..N).rev() {
            lx += gp[k][0];
            ly += gp[k][1];
            lt += gp[k][2];
            let a = &jac[k];
            grad[2 * k] += lx * a[(0, 3)] + ly * a[(1, 3)];
            grad[2 * k + 1] += lx * a[(0, 4)] + ly * a[(1, 4)] + lt * a[(2, 4)];
            lt += lx * a[(0, 2)] + ly * a[(1, 2)];
        }
    }

    fn grad(&self, u: &[f64], grad: &mut [f64]) {
        let p = &self.p;
        let zs = self.rollout(u);
        let mut gp = vec![[0.0; 3]; N];
        for k in 0..N {
            let m = if k == N - 1 { p.w_terminal as f64 } else { 1.0 };
            gp[k] = [
                m * p.w_position as f64 * (zs[k][0] - self.goal[k][0]),
                m * p.w_position as f64 * (zs[k][1] - self.goal[k][1]),
                m * p.w_heading as f64 * (zs[k][2] - self.goal[k][2]),
            ];
        }
        grad.iter_mut().for_each(|g| *g = 0.0);
        let mut prev = (self.z0[3], self.z0[4]);
        for k in 0..N {
            let (v, w) = (u[2 * k], u[2 * k + 1]);
            grad[2 * k] += p.w_v as f64 * v + p.w_dv as f64 * (v - prev.0);
            grad[2 * k + 1] += p.w_omega as f64 * w + p.w_domega as f64 * (w - prev.1);
            if k + 1 < N {
                grad[2 * k] -= p.w_dv as f64 * (u[2 * k + 2] - v);
                grad[2 * k + 1] -= p.w_domega as f64 * (u[2 * k + 3] - w);
            }
            prev = (v, w);
        }
        self.backprop(u, &gp, grad);
    }

    /// F1: the input changes (2N) and the distances beyond the kept radius (N).
    fn f1(&self, u: &[f64], out: &mut [f64]) {
        let mut prev = (self.z0[3], self.z0[4]);
        for k in 0..N {
            out[2 * k] = u[2 * k] - prev.0;
            out[2 * k + 1] = u[2 * k + 1] - prev.1;
            prev = (u[2 * k], u[2 * k + 1]);
        }
        let zs = self.rollout(u);
        for k in 0..N {
            out[2 * N + k] = ((zs[k][0] - self.person[k][0]).powi(2)
                + (zs[k][1] - self.person[k][1]).powi(2))
            .sqrt()
                - self.keep;
        }
    }

    fn jf1t(&self, u: &[f64], d: &[f64], res: &mut [f64]) {
        res.iter_mut().for_each(|r| *r = 0.0);
        for k in 0..N {
            res[2 * k] += d[2 * k];
            res[2 * k + 1] += d[2 * k + 1];
            if k + 1 < N {
                res[2 * k] -= d[2 * k + 2];
                res[2 * k + 1] -= d[2 * k + 3];
            }
        }
        let zs = self.rollout(u);
        let mut gp = vec![[0.0; 3]; N];
        for k in 0..N {
            let (dx, dy) = (zs[k][0] - self.person[k][0], zs[k][1] - self.person[k][1]);
            let r = (dx * dx + dy * dy).sqrt().max(1e-9);
            gp[k] = [d[2 * N + k] * dx / r, d[2 * N + k] * dy / r, 0.0];
        }
        self.backprop(u, &gp, res);
    }

    /// (least distance to the person, greatest rate or bound excess) of a plan.
    fn violations(&self, u: &[f64]) -> (f64, f64) {
        let p = &self.p;
        let zs = self.rollout(u);
        let dmin = (0..N)
            .map(|k| {
                ((zs[k][0] - self.person[k][0]).powi(2) + (zs[k][1] - self.person[k][1]).powi(2))
                    .sqrt()
            })
            .fold(f64::INFINITY, f64::min);
        let mut excess = 0.0f64;
        let mut prev = (self.z0[3], self.z0[4]);
        for k in 0..N {
            let (v, w) = (u[2 * k], u[2 * k + 1]);
            excess = excess
                .max(v - p.v_max as f64)
                .max(p.v_min as f64 - v)
                .max(w.abs() - p.omega_max as f64);
            excess = excess
                .max((v - prev.0).abs() - p.dv_max as f64)
                .max((w - prev.1).abs() - p.domega_max as f64);
            prev = (v, w);
        }
        (dmin, excess)
    }
}

/// OpEn's PANOC + ALM on the same OCP: inputs boxed, rates and standoff through F1.
struct Open {
    cache: AlmCache<f64>,
    u: Vec<f64>,
    y: Vec<f64>,
}

impl Open {
    fn new() -> Self {
        Self {
            cache: AlmCache::new(PANOCCache::new(2 * N, 1e-4, 10), 3 * N, 0),
            u: vec![0.0; 2 * N],
            y: vec![0.0; 3 * N],
        }
    }

    fn solve(&mut self, ocp: &Ocp) -> (usize, bool, bool) {
        let p = &ocp.p;
        let (umin, umax): (Vec<f64>, Vec<f64>) = (0..N)
            .flat_map(|_| {
                [
                    (p.v_min as f64, p.v_max as f64),
                    (-p.omega_max as f64, p.omega_max as f64),
                ]
            })
            .unzip();
        let mut cmin = Vec::with_capacity(3 * N);
        let mut cmax = Vec::with_capacity(3 * N);
        for _ in 0..N {
            cmin.extend([-p.dv_max as f64, -p.domega_max as f64]);
            cmax.extend([p.dv_max as f64, p.domega_max as f64]);
        }
        cmin.extend(std::iter::repeat_n(0.0, N));
        cmax.extend(std::iter::repeat_n(f64::INFINITY, N));
        let bounds = Rectangle::new(Some(&umin), Some(&umax));
        let set_c = Rectangle::new(Some(&cmin), Some(&cmax));
        let set_y = Ball2::new(None, 1e12);
        let f = |u: &[f64], c: &mut f64| -> Result<(), SolverError> {
            *c = ocp.cost(u);
            Ok(())
        };
        let df = |u: &[f64], g: &mut [f64]| -> Result<(), SolverError> {
            ocp.grad(u, g);
            Ok(())
        };
        let f1 = |u: &[f64], o: &mut [f64]| -> Result<(), SolverError> {
            ocp.f1(u, o);
            Ok(())
        };
        let jf1t = |u: &[f64], d: &[f64], r: &mut [f64]| -> Result<(), SolverError> {
            ocp.jf1t(u, d, r);
            Ok(())
        };
        let factory = AlmFactory::new(
            f,
            df,
            Some(f1),
            Some(jf1t),
            NO_MAPPING,
            NO_JACOBIAN_MAPPING,
            Some(set_c),
            0,
        );
        let problem = AlmProblem::new(
            bounds,
            Some(set_c),
            Some(set_y),
            |u: &[f64], xi: &[f64], c: &mut f64| factory.psi(u, xi, c),
            |u: &[f64], xi: &[f64], g: &mut [f64]| factory.d_psi(u, xi, g),
            Some(f1),
            NO_MAPPING,
            3 * N,
            0,
        );
        // Warm start: the previous solution shifted by one step.
        let mut u: Vec<f64> = (0..N)
            .flat_map(|k| {
                let j = (k + 1).min(N - 1);
                [self.u[2 * j], self.u[2 * j + 1]]
            })
            .collect();
        let y = self.y.clone();
        let env = |k: &str, d: f64| {
            std::env::var(k)
                .ok()
                .and_then(|s| s.parse().ok())
                .unwrap_or(d)
        };
        let mut opt = AlmOptimizer::new(&mut self.cache, problem)
            .with_delta_tolerance(1e-3)
            .with_epsilon_tolerance(1e-4)
            .with_max_outer_iterations(env("OPEN_OUTER", 20.0) as usize)
            .with_max_inner_iterations(env("OPEN_INNER", 500.0) as usize)
            .with_initial_penalty(env("OPEN_PENALTY", 1000.0))
            .with_penalty_update_factor(env("OPEN_FACTOR", 2.0))
            .with_initial_inner_tolerance(env("OPEN_INNER_TOL", 0.1))
            .with_initial_lagrange_multipliers(&y);
        let status = opt.solve(&mut u);
        let (iters, ok) = match &status {
            Ok(s) => {
                if let Some(m) = s.lagrange_multipliers() {
                    self.y = m.clone();
                }
                (
                    s.num_inner_iterations(),
                    s.exit_status() == ExitStatus::Converged,
                )
            }
            Err(_) => (0, false),
        };
        // A failed or diverged solve (it happens when the ALM penalty blows up): keep the
        // previous command over the horizon and restart OpEn's warm start from there.
        let failed = status.is_err() || u.iter().any(|x| !x.is_finite() || x.abs() > 1e3);
        if failed {
            u = (0..N).flat_map(|_| [ocp.z0[3], ocp.z0[4]]).collect();
            self.y.iter_mut().for_each(|y| *y = 0.0);
        }
        self.u = u;
        (iters, ok && !failed, failed)
    }
}

fn walk(t: f64) -> (f64, f64, f64) {
    let t = t % 40.0;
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

fn target(robot: &[f64; 3], person: &[f64; 4]) -> Target {
    let (dx, dy) = (person[0] - robot[0], person[1] - robot[1]);
    let r = (dx * dx + dy * dy).sqrt().max(1e-6);
    let reference = Reference {
        case: Case::Both,
        predicted: false,
        goal: Pose2::new(
            (person[0] - dx / r * STANDOFF as f64) as f32,
            (person[1] - dy / r * STANDOFF as f64) as f32,
            dy.atan2(dx) as f32,
        ),
        goal_fixed: false,
        person: Some(PersonPrediction {
            position: Point2::new(person[0] as f32, person[1] as f32),
            velocity: Point2::new(
                (person[3] * person[2].cos()) as f32,
                (person[3] * person[2].sin()) as f32,
            ),
        }),
        standoff: STANDOFF,
    };
    Target::from(&reference)
}

fn percentile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[((v.len() - 1) as f64 * q).round() as usize]
}

/// The gradients handed to OpEn, checked against central differences first.
fn check_gradients() {
    let p = NmpcParams::default();
    let tg = target(&[0.0, 0.0, 0.1], &[2.0, 0.5, 0.3, 0.75]);
    let ocp = Ocp::new(
        &Pose2::new(0.0, 0.0, 0.1),
        Twist {
            v: 0.4,
            omega: -0.2,
        },
        &tg,
        &p,
    );
    let u: Vec<f64> = (0..2 * N).map(|i| 0.3 * ((i as f64) * 0.7).sin()).collect();
    let d: Vec<f64> = (0..3 * N).map(|i| ((i as f64) * 1.3).cos()).collect();
    let mut g = vec![0.0; 2 * N];
    ocp.grad(&u, &mut g);
    let mut jt = vec![0.0; 2 * N];
    ocp.jf1t(&u, &d, &mut jt);
    let h = 1e-6;
    for i in 0..2 * N {
        let (mut up, mut um) = (u.clone(), u.clone());
        up[i] += h;
        um[i] -= h;
        let fd = (ocp.cost(&up) - ocp.cost(&um)) / (2.0 * h);
        assert!(
            (fd - g[i]).abs() < 1e-5 * (1.0 + fd.abs()),
            "cost gradient {i}: {fd} vs {}",
            g[i]
        );
        let (mut fp, mut fm) = (vec![0.0; 3 * N], vec![0.0; 3 * N]);
        ocp.f1(&up, &mut fp);
        ocp.f1(&um, &mut fm);
        let fd: f64 = (0..3 * N).map(|j| d[j] * (fp[j] - fm[j]) / (2.0 * h)).sum();
        assert!(
            (fd - jt[i]).abs() < 1e-5 * (1.0 + fd.abs()),
            "F1 Jacobian product {i}: {fd} vs {}",
            jt[i]
        );
    }
}

fn closed_loop() {
    check_gradients();
    let env = |k: &str, d: f64| {
        std::env::var(k)
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(d)
    };
    let mut p = NmpcParams::default();
    p.max_sqp_iterations = env("NMPC_SQP", p.max_sqp_iterations as f64) as u32;
    p.qp.max_iterations = env("NMPC_QP_ITERS", p.qp.max_iterations as f64) as u32;
    p.qp.rho = env("NMPC_RHO", p.qp.rho as f64) as f32;
    p.qp.adapt_every = env("NMPC_ADAPT", p.qp.adapt_every as f64) as u32;
    p.qp.eps_abs = env("NMPC_EPS_ABS", p.qp.eps_abs as f64) as f32;
    p.qp.eps_rel = env("NMPC_EPS_REL", p.qp.eps_rel as f64) as f32;
    p.qp.eps_standoff = env("NMPC_EPS_S", p.qp.eps_standoff as f64) as f32;
    p.standoff_margin = env("NMPC_MARGIN", p.standoff_margin as f64) as f32;
    p.qp.standoff_rho_scale = env("NMPC_SCALE", p.qp.standoff_rho_scale as f64) as f32;
    let mut n32 = Nmpc::<f32, N>::new(p).unwrap();
    let mut n64 = Nmpc::<f64, N>::new(p).unwrap();
    let mut open = Open::new();
    let mut robot = [0.0f64, 0.0, 0.0];
    let mut person = [3.0f64, 0.0, 0.0, 0.0]; // x, y, heading, speed
    let mut u = Twist {
        v: 0.0f32,
        omega: 0.0f32,
    };
    let (mut t32, mut t64, mut topen) = (Vec::new(), Vec::new(), Vec::new());
    let (mut c32, mut c64, mut copen) = (0.0, 0.0, 0.0);
    let (mut viol32, mut viol64, mut violopen) = (0usize, 0usize, 0usize);
    let (mut excess32, mut excessopen) = (0.0f64, 0.0f64);
    let (mut open_unconverged, mut open_better, mut open_failed) = (0usize, 0usize, 0usize);
    let mut min_d = f64::INFINITY;
    let mut open_iters = Vec::new();
    let mut iters = Vec::new();
    let mut infeasible = 0usize;
    let steps: usize = std::env::var("NMPC_BENCH_STEPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(STEPS);
    for i in 0..steps {
        let pose = Pose2::new(
            robot[0] as f32,
            robot[1] as f32,
            wrap_angle(robot[2] as f32),
        );
        let tg = target(&robot, &person);
        let ocp = Ocp::new(&pose, u, &tg, &p);
        // Each solve is timed three times from the same warm start and the fastest kept:
        // on a shared machine that removes pre-emption by other processes, not work.
        let mut best = f64::INFINITY;
        let mut sol32 = None;
        for _ in 0..3 {
            let mut c = n32.clone();
            let s = Instant::now();
            let r = c.solve(&pose, u, &tg).unwrap();
            best = best.min(s.elapsed().as_secs_f64());
            sol32 = Some((r, c));
        }
        let (sol32, c) = sol32.unwrap();
        n32 = c;
        t32.push(best);
        let mut best = f64::INFINITY;
        let mut sol64 = None;
        for _ in 0..3 {
            let mut c = n64.clone();
            let s = Instant::now();
            let r = c.solve(&pose, u, &tg).unwrap();
            best = best.min(s.elapsed().as_secs_f64());
            sol64 = Some((r, c));
        }
        let (sol64, c) = sol64.unwrap();
        n64 = c;
        t64.push(best);
        iters.push(sol32.qp_iterations as f64);
        infeasible += usize::from(sol32.status == SolveStatus::Infeasible);
        // OpEn likewise: three solves from the same warm start (its cache is reset by
        // every solve, so they are identical), the fastest kept.
        let (u_warm, y_warm) = (open.u.clone(), open.y.clone());
        let mut best = f64::INFINITY;
        let mut result = (0, false, false);
        for _ in 0..3 {
            open.u.clone_from(&u_warm);
            open.y.clone_from(&y_warm);
            let s = Instant::now();
            result = open.solve(&ocp);
            best = best.min(s.elapsed().as_secs_f64());
        }
        let (it, ok, failed) = result;
        open_failed += usize::from(failed);
        topen.push(best);
        open_iters.push(it as f64);
        open_unconverged += usize::from(!ok);
        let u32s: Vec<f64> = sol32
            .inputs
            .iter()
            .flat_map(|w| [w.v as f64, w.omega as f64])
            .collect();
        let u64s: Vec<f64> = sol64.inputs.iter().flat_map(|w| [w.v, w.omega]).collect();
        let (f32c, f64c, fo) = (ocp.cost(&u32s), ocp.cost(&u64s), ocp.cost(&open.u));
        c32 += f32c;
        c64 += f64c;
        copen += fo;
        open_better += usize::from(fo < f64c - 1e-9);
        let standoff = STANDOFF as f64 - 1e-3;
        let (d32, e32) = ocp.violations(&u32s);
        let (d64, _) = ocp.violations(&u64s);
        let (dop, eop) = ocp.violations(&open.u);
        viol32 += usize::from(d32 < standoff);
        viol64 += usize::from(d64 < standoff);
        violopen += usize::from(dop < standoff);
        excess32 = excess32.max(e32);
        excessopen = excessopen.max(eop);
        // The f32 controller drives the robot (it is what the microcontroller runs).
        let (v, w) = (sol32.command.v as f64, sol32.command.omega as f64);
        u = Twist {
            v: v as f32,
            omega: w as f32,
        };
        let n = 10;
        for _ in 0..n {
            let h = DT / n as f64;
            let ym = robot[2] + 0.5 * h * w;
            robot[0] += h * v * ym.cos();
            robot[1] += h * v * ym.sin();
            robot[2] += h * w;
        }
        if i > 0 && i.is_multiple_of(800) {
            // A new 40 s lap starts like the first: the person stands 3 m ahead of the
            // robot, facing the same way (a jump of the reference, as when a track is
            // re-acquired), so every lap poses the same relative problem.
            person = [
                robot[0] + 3.0 * robot[2].cos(),
                robot[1] + 3.0 * robot[2].sin(),
                robot[2],
                0.0,
            ];
        }
        let (sc, acc, tr) = walk(i as f64 * DT);
        let dv = (sc - person[3]).clamp(-acc * DT, acc * DT);
        let vm = person[3] + 0.5 * dv;
        let hm = person[2] + 0.5 * tr * DT;
        person[0] += vm * DT * hm.cos();
        person[1] += vm * DT * hm.sin();
        person[2] += tr * DT;
        person[3] += dv;
        let d = ((person[0] - robot[0]).powi(2) + (person[1] - robot[1]).powi(2)).sqrt();
        if std::env::var("NMPC_TRACE").is_ok()
            && (d < 1.5 || sol32.status == SolveStatus::Infeasible)
        {
            println!(
                "t {:.2} d {d:.3} status {:?} v {v:.3} w {w:.3} person speed {:.2} heading {:.2}",
                i as f64 * DT,
                sol32.status,
                person[3],
                person[2]
            );
        }
        min_d = min_d.min(d);
    }
    let us = |v: &mut Vec<f64>| {
        (
            percentile(v, 0.5) * 1e6,
            v.iter().cloned().fold(0.0, f64::max) * 1e6,
        )
    };
    let (m32, w32) = us(&mut t32);
    let (m64, w64) = us(&mut t64);
    let (mo, wo) = us(&mut topen);
    println!("closed loop: {steps} steps of {DT} s, horizon {N}, robot driven by the f32 NMPC");
    println!(
        "  solve time, median / worst (us): nmpc f32 {m32:.1} / {w32:.1}; nmpc f64 {m64:.1} / {w64:.1}; OpEn {mo:.1} / {wo:.1}"
    );
    println!(
        "  median ratio OpEn / nmpc: f32 {:.1}x, f64 {:.1}x; worst / median: f32 {:.2}, f64 {:.2}",
        mo / m32,
        mo / m64,
        w32 / m32,
        w64 / m64
    );
    println!(
        "  OCP cost summed over the run (same evaluator): nmpc f32 {c32:.3}, nmpc f64 {c64:.3}, OpEn {copen:.3}"
    );
    println!(
        "  steps where OpEn's plan cost is lower than nmpc f64's: {open_better}; OpEn not converged: {open_unconverged} (of which failed or diverged, replaced by holding the last command: {open_failed}); OpEn inner iterations median {:.0}",
        percentile(&mut open_iters, 0.5)
    );
    println!(
        "  nmpc f32 QP iterations per solve: median {:.0}, most {:.0}; solves reporting Infeasible {infeasible}",
        percentile(&mut iters.clone(), 0.5),
        iters.iter().cloned().fold(0.0, f64::max)
    );
    println!(
        "  plans intruding into the standoff: nmpc f32 {viol32}, nmpc f64 {viol64}, OpEn {violopen}"
    );
    println!(
        "  greatest bound or rate excess of a plan: nmpc f32 {excess32:.2e}, OpEn {excessopen:.2e}"
    );
    println!("  closed-loop minimum distance to the person: {min_d:.3} m");
}

/// One warm solve per criterion iteration along a steady follow: after each solve the
/// robot applies the command and the person walks on (0.75 m/s, gently curving); the
/// run restarts every 400 steps so the statistics stay stationary.
fn single_solves(c: &mut Criterion) {
    fn follow<T: subtrack_core::nmpc::RealField + Copy + Into<f64>>(c: &mut Criterion, name: &str) {
        let mut nmpc = Nmpc::<T, N>::new(NmpcParams::default()).unwrap();
        let start = ([0.0f64, 0.0, 0.0], [1.6f64, 0.0, 0.0, 0.75]);
        let (mut robot, mut person) = start;
        let mut u = Twist {
            v: 0.75f32,
            omega: 0.0f32,
        };
        let mut step = 0usize;
        c.bench_function(name, |b| {
            b.iter(|| {
                let pose = Pose2::new(
                    robot[0] as f32,
                    robot[1] as f32,
                    wrap_angle(robot[2] as f32),
                );
                let sol = nmpc.solve(&pose, u, &target(&robot, &person)).unwrap();
                let (v, w): (f64, f64) = (sol.command.v.into(), sol.command.omega.into());
                u = Twist {
                    v: v as f32,
                    omega: w as f32,
                };
                robot[2] += 0.5 * w * DT;
                robot[0] += v * DT * robot[2].cos();
                robot[1] += v * DT * robot[2].sin();
                robot[2] += 0.5 * w * DT;
                person[0] += person[3] * DT * person[2].cos();
                person[1] += person[3] * DT * person[2].sin();
                person[2] += 0.2 * DT;
                step += 1;
                if step.is_multiple_of(400) {
                    (robot, person) = start;
                    u = Twist {
                        v: 0.75,
                        omega: 0.0,
                    };
                    nmpc.reset();
                }
            })
        });
    }
    follow::<f32>(c, "nmpc_f32_n40_follow_step");
    follow::<f64>(c, "nmpc_f64_n40_follow_step");
}

fn main() {
    closed_loop();
    if std::env::args().any(|a| a == "--quick-loop") {
        return;
    }
    let mut c = Criterion::default()
        .sample_size(20)
        .warm_up_time(std::time::Duration::from_millis(500))
        .measurement_time(std::time::Duration::from_secs(2))
        .configure_from_args();
    single_solves(&mut c);
    c.final_summary();
}
