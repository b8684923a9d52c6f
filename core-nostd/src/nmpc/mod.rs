//! Nonlinear model-predictive control of a differential-drive robot following a person:
//! a unicycle over a fixed horizon, bounded inputs, per-step rate limits and a hard
//! standoff from the person's predicted path, solved in bounded time.
//!
//! The method (written out in `docs/nmpc.md`): sequential quadratic programming with
//! real-time iterations. Each iteration linearises the exact discrete unicycle about
//! the warm-started trajectory, takes the standoff as the tangent half-plane of the
//! keep-out disc (an inner approximation), and solves the resulting QP with ADMM whose
//! equality step is a Riccati sweep ([`qp`]). Everything lives in fixed arrays sized by
//! the horizon `N`; iteration counts are capped by [`NmpcParams`].

// Index loops over the fixed horizon read like the equations in docs/nmpc.md.
#![allow(clippy::needless_range_loop)]

pub mod model;
pub mod qp;
mod sqp;

use nalgebra::SVector;

/// The scalar trait the controller is generic over (`f32` on the MCU, `f64` on a host),
/// re-exported so callers need no direct nalgebra dependency.
pub use nalgebra::RealField;

use crate::error::{CoreError, finite};
use crate::reference::{PersonPrediction, Reference};
use crate::types::{Point2, Pose2, wrap_angle};
use model::{InputVec, StateVec, cst, step, step_jacobians};
use qp::{Admm, LinearQp, QpSettings};
use sqp::{Phase, RESTORE_RATE_SCALE, SqpEnd};

/// How much stiffer the exact penalty is when the SQP resumes from a restored plan.
const RETRACK_PENALTY_SCALE: f32 = 1.0;

/// The default horizon: 40 steps of 50 ms, 2 s.
pub const DEFAULT_HORIZON: usize = 40;

/// Weights, bounds, step and iteration caps of the controller.
///
/// The cost is `½ Σ` of the weights times squared errors (see `docs/nmpc.md`).
/// Defaults suit a Pioneer 3-AT class skid-steer robot following at walking pace.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NmpcParams {
    /// Step length in seconds (default 0.05).
    pub dt: f32,
    /// Weight on squared position error per step, 1/m² (default 4).
    pub w_position: f32,
    /// Weight on squared heading error per step, 1/rad² (default 0.5).
    pub w_heading: f32,
    /// Multiplier of the position and heading weights at the last step (default 10).
    pub w_terminal: f32,
    /// Weight on squared linear speed, the input effort (default 0.05).
    pub w_v: f32,
    /// Weight on squared angular speed, the input effort (default 0.05).
    pub w_omega: f32,
    /// Weight on the squared per-step change of v (default 20).
    pub w_dv: f32,
    /// Weight on the squared per-step change of ω (default 5).
    pub w_domega: f32,
    /// Least linear speed, m/s; negative allows reversing (default −0.5).
    pub v_min: f32,
    /// Greatest linear speed, m/s (default 1.2).
    pub v_max: f32,
    /// Greatest angular speed magnitude, rad/s (default 1.5).
    pub omega_max: f32,
    /// Greatest change of v per step, m/s (default 0.1, i.e. 2 m/s² at 50 ms).
    pub dv_max: f32,
    /// Greatest change of ω per step, rad/s (default 0.15, i.e. 3 rad/s² at 50 ms).
    pub domega_max: f32,
    /// Safety margin added to the standoff, metres (default 0.05): the OCP keeps
    /// `‖p_k − o_k‖ ≥ standoff + standoff_margin` (docs/nmpc.md), a buffer against the
    /// prediction's and the solver's errors.
    pub standoff_margin: f32,
    /// Exact-penalty weight per metre of standoff intrusion per step (default 200).
    pub standoff_penalty: f32,
    /// Whether the goal moves with the person's predicted velocity over the horizon
    /// (default true), so the robot follows without lag.
    pub goal_follows_person: bool,
    /// Most SQP iterations per warm solve (default 1, the real-time iteration: one QP
    /// per cycle, the warm start carrying the convergence across cycles).
    pub max_sqp_iterations: u32,
    /// Most SQP iterations of a cold solve (no warm start: acquisition, after a loss or
    /// a [`Nmpc::reset`]), which iterates until converged or this cap (default 30).
    pub cold_sqp_iterations: u32,
    /// Starting plans a cold solve tries (default 8, at most 8): the best-scoring of
    /// 20 fixed plans and the held previous input, each given `probe_iterations`; 1 is
    /// the held previous input alone.
    pub cold_starts: u32,
    /// SQP iterations each start of a cold solve gets before the best goes on (default 2).
    pub probe_iterations: u32,
    /// ADMM iterations of each QP of those probes (default 30, the full QPs 40): the
    /// probes only rank the starts, and the saved iterations bound the cold solve's cost.
    pub probe_qp_iterations: u32,
    /// Trial radii of a cold solve's restoration phase, the bisection that looks for
    /// the plan of greatest least distance when the standoff is not kept (default 8).
    pub restore_trials: u32,
    /// SQP iterations per restoration trial of a cold solve (default 4).
    pub restore_iterations: u32,
    /// Starting plans a cold solve's restoration bisects from, those of greatest least
    /// distance (default 3, at most 8): the max-min problem has local optima, and one
    /// start ended 2.5 cm short of the reference's max-min plan on a CI problem.
    pub restore_starts: u32,
    /// The SQP stops when no planned input moves by more than this (default 1e-3).
    pub sqp_tolerance: f32,
    /// Settings of the QP solver (iteration cap, tolerances, ρ).
    pub qp: QpSettings,
}

impl Default for NmpcParams {
    fn default() -> Self {
        Self {
            dt: 0.05,
            w_position: 4.0,
            w_heading: 0.5,
            w_terminal: 10.0,
            w_v: 0.05,
            w_omega: 0.05,
            w_dv: 20.0,
            w_domega: 5.0,
            v_min: -0.5,
            v_max: 1.2,
            omega_max: 1.5,
            dv_max: 0.1,
            domega_max: 0.15,
            standoff_margin: 0.05,
            standoff_penalty: 200.0,
            goal_follows_person: true,
            max_sqp_iterations: 1,
            cold_sqp_iterations: 30,
            cold_starts: 8,
            probe_iterations: 2,
            probe_qp_iterations: 30,
            restore_trials: 8,
            restore_iterations: 4,
            restore_starts: 3,
            sqp_tolerance: 1e-3,
            qp: QpSettings::default(),
        }
    }
}

fn positive(v: f32, name: &'static str) -> Result<(), CoreError> {
    if finite(v, name)? > 0.0 {
        Ok(())
    } else {
        Err(CoreError::InvalidParameter(name))
    }
}

fn non_negative(v: f32, name: &'static str) -> Result<(), CoreError> {
    if finite(v, name)? >= 0.0 {
        Ok(())
    } else {
        Err(CoreError::InvalidParameter(name))
    }
}

impl NmpcParams {
    /// Checks every parameter against its documented range, naming the first bad one.
    pub fn validate(&self) -> Result<(), CoreError> {
        positive(self.dt, "dt")?;
        if self.dt > 1.0 {
            return Err(CoreError::InvalidParameter("dt"));
        }
        non_negative(self.w_position, "w_position")?;
        non_negative(self.w_heading, "w_heading")?;
        non_negative(self.w_terminal, "w_terminal")?;
        non_negative(self.w_v, "w_v")?;
        non_negative(self.w_omega, "w_omega")?;
        positive(self.w_dv, "w_dv")?;
        positive(self.w_domega, "w_domega")?;
        finite(self.v_min, "v_min")?;
        finite(self.v_max, "v_max")?;
        if self.v_min > 0.0 {
            return Err(CoreError::InvalidParameter("v_min"));
        }
        if self.v_max < 0.0 || self.v_max <= self.v_min {
            return Err(CoreError::InvalidParameter("v_max"));
        }
        positive(self.omega_max, "omega_max")?;
        positive(self.dv_max, "dv_max")?;
        positive(self.domega_max, "domega_max")?;
        non_negative(self.standoff_margin, "standoff_margin")?;
        positive(self.standoff_penalty, "standoff_penalty")?;
        if self.max_sqp_iterations == 0 || self.max_sqp_iterations > 20 {
            return Err(CoreError::InvalidParameter("max_sqp_iterations"));
        }
        if self.cold_sqp_iterations == 0 || self.cold_sqp_iterations > 200 {
            return Err(CoreError::InvalidParameter("cold_sqp_iterations"));
        }
        if self.cold_starts == 0 || self.cold_starts as usize > sqp::MAX_STARTS {
            return Err(CoreError::InvalidParameter("cold_starts"));
        }
        if self.probe_iterations == 0 || self.probe_iterations > self.cold_sqp_iterations {
            return Err(CoreError::InvalidParameter("probe_iterations"));
        }
        if self.probe_qp_iterations == 0 || self.probe_qp_iterations > self.qp.max_iterations {
            return Err(CoreError::InvalidParameter("probe_qp_iterations"));
        }
        if self.restore_trials == 0 || self.restore_trials > 30 {
            return Err(CoreError::InvalidParameter("restore_trials"));
        }
        if self.restore_iterations == 0 || self.restore_iterations > 50 {
            return Err(CoreError::InvalidParameter("restore_iterations"));
        }
        if self.restore_starts == 0 || self.restore_starts as usize > sqp::MAX_STARTS {
            return Err(CoreError::InvalidParameter("restore_starts"));
        }
        positive(self.sqp_tolerance, "sqp_tolerance")?;
        let q = &self.qp;
        if q.max_iterations == 0 || q.max_iterations > 100_000 {
            return Err(CoreError::InvalidParameter("qp.max_iterations"));
        }
        if q.check_every == 0 {
            return Err(CoreError::InvalidParameter("qp.check_every"));
        }
        positive(q.eps_abs, "qp.eps_abs")?;
        non_negative(q.eps_rel, "qp.eps_rel")?;
        positive(q.eps_standoff, "qp.eps_standoff")?;
        if !(finite(q.alpha, "qp.alpha")? > 0.0 && q.alpha < 2.0) {
            return Err(CoreError::InvalidParameter("qp.alpha"));
        }
        positive(q.rho, "qp.rho")?;
        positive(q.rho_min, "qp.rho_min")?;
        positive(q.rho_max, "qp.rho_max")?;
        positive(q.standoff_rho_scale, "qp.standoff_rho_scale")?;
        positive(q.polish_weight, "qp.polish_weight")?;
        if q.rho_min > q.rho_max {
            return Err(CoreError::InvalidParameter("qp.rho_max"));
        }
        Ok(())
    }
}

/// A velocity command of the unicycle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Twist<T> {
    /// Linear speed along the robot's heading, m/s.
    pub v: T,
    /// Angular speed, rad/s, counter-clockwise.
    pub omega: T,
}

/// A planned pose of the robot (world frame; yaw unwrapped from the current heading).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PlanPose<T> {
    /// World x, metres.
    pub x: T,
    /// World y, metres.
    pub y: T,
    /// Heading, radians, continuous from the current yaw (not wrapped).
    pub yaw: T,
}

/// What the controller aims at: a goal pose (optionally moving) and the person to keep
/// away from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    /// The pose to reach (world frame).
    pub goal: Pose2,
    /// Velocity at which the goal moves over the horizon (world frame, m/s); used
    /// when [`NmpcParams::goal_follows_person`] is false or there is no person.
    pub goal_velocity: Point2,
    /// The goal stays where it is over the horizon, whatever the person does (the
    /// LiDAR-only "turn towards them in place" reference).
    pub goal_fixed: bool,
    /// The person's constant-velocity prediction; `None` removes the standoff.
    pub person: Option<PersonPrediction>,
    /// The distance to keep from the person's predicted positions, metres.
    pub standoff: f32,
}

impl From<&Reference> for Target {
    fn from(r: &Reference) -> Self {
        Self {
            goal: r.goal,
            goal_velocity: Point2::default(),
            goal_fixed: r.goal_fixed,
            person: r.person,
            standoff: r.standoff,
        }
    }
}

/// How a solve ended. Every status comes with a finite, admissible command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SolveStatus {
    /// The SQP step and the QP residuals met their tolerances.
    Converged,
    /// An iteration cap was reached first; the plan is the best iterate, admissible.
    IterationLimit,
    /// No admissible plan keeps the standoff from the predicted person: the plan is the
    /// one that intrudes least (it brakes and backs away as the bounds allow).
    Infeasible,
    /// The numerics failed (a non-finite value or a failed factorisation): the command
    /// is the safe fallback (brake within the rate limits, backing off if the person
    /// is close ahead), and the warm start is reset.
    NumericalError,
}

impl SolveStatus {
    /// A short lowercase word for logs and JSON (`converged`, `iteration_limit`, …).
    pub fn name(self) -> &'static str {
        match self {
            Self::Converged => "converged",
            Self::IterationLimit => "iteration_limit",
            Self::Infeasible => "infeasible",
            Self::NumericalError => "numerical_error",
        }
    }
}

/// The result of one solve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Solution<T, const N: usize> {
    /// How the solve ended.
    pub status: SolveStatus,
    /// SQP iterations performed.
    pub sqp_iterations: u32,
    /// ADMM iterations performed, summed over the SQP iterations.
    pub qp_iterations: u32,
    /// The objective (tracking, effort and rate terms) of the plan, on the nonlinear model.
    pub cost: T,
    /// Least distance from a planned position to the person's predicted position at the
    /// same step, metres (infinite without a person).
    pub min_distance: T,
    /// Greatest intrusion into the standoff over the plan, metres (0 when kept).
    pub max_violation: T,
    /// The command to apply now: the first planned input.
    pub command: Twist<T>,
    /// The planned inputs, one per step.
    pub inputs: [Twist<T>; N],
    /// The planned poses after each step (the nonlinear model rolled out).
    pub states: [PlanPose<T>; N],
}

/// The controller: parameters and a workspace made once, solved every cycle.
#[derive(Debug, Clone)]
pub struct Nmpc<T: RealField + Copy, const N: usize = DEFAULT_HORIZON> {
    params: NmpcParams,
    qp: LinearQp<T, N>,
    admm: Admm<T, N>,
    zbar: [StateVec<T>; N],
    dubar: [InputVec<T>; N],
    ubar: [InputVec<T>; N],
    warm: Option<[InputVec<T>; N]>,
    person: [SVector<T, 2>; N],
    goal: [StateVec<T>; N],
    /// Line search: the plan the step starts from and the QP's step.
    ubase: [InputVec<T>; N],
    udir: [InputVec<T>; N],
    /// Restoration: the best plan found so far.
    ubest: [InputVec<T>; N],
    /// The current solve's start state, previous input, person flag, OCP keep-out
    /// radius (standoff + margin) and exact-penalty weight.
    z0: StateVec<T>,
    a0: InputVec<T>,
    has_person: bool,
    radius: T,
    penalty: T,
    /// While the standoff cannot be kept: the greatest least distance found last cycle.
    restoring: Option<T>,
    /// Whether the last QP filled was one of the restoration phase.
    last_restores: bool,
}

/// Clamps without the panics of the std `clamp` on odd bounds.
#[inline]
fn clampt<T: RealField + Copy>(x: T, lo: T, hi: T) -> T {
    if x < lo {
        lo
    } else if x > hi {
        hi
    } else {
        x
    }
}

fn check_target(t: &Target) -> Result<(), CoreError> {
    t.goal.validate()?;
    if !t.goal_velocity.is_finite() {
        return Err(CoreError::NonFinite("goal velocity"));
    }
    if let Some(p) = &t.person {
        if !p.position.is_finite() {
            return Err(CoreError::NonFinite("person position"));
        }
        if !p.velocity.is_finite() {
            return Err(CoreError::NonFinite("person velocity"));
        }
    }
    if finite(t.standoff, "standoff")? < 0.0 {
        return Err(CoreError::InvalidParameter("standoff"));
    }
    Ok(())
}

impl<T: RealField + Copy, const N: usize> Nmpc<T, N> {
    /// A controller with validated parameters; the workspace is allocated here, once.
    pub fn new(params: NmpcParams) -> Result<Self, CoreError> {
        const { assert!(N >= 2 && N <= 400, "horizon must be 2..=400 steps") };
        params.validate()?;
        Ok(Self {
            params,
            qp: LinearQp::zeroed(),
            admm: Admm::new(),
            zbar: [StateVec::zeros(); N],
            dubar: [InputVec::zeros(); N],
            ubar: [InputVec::zeros(); N],
            warm: None,
            person: [SVector::zeros(); N],
            goal: [StateVec::zeros(); N],
            ubase: [InputVec::zeros(); N],
            udir: [InputVec::zeros(); N],
            ubest: [InputVec::zeros(); N],
            z0: StateVec::zeros(),
            a0: InputVec::zeros(),
            has_person: false,
            radius: T::zero(),
            penalty: T::one(),
            restoring: None,
            last_restores: false,
        })
    }

    /// The parameters in use.
    pub fn params(&self) -> &NmpcParams {
        &self.params
    }

    /// Forgets the warm start (after a reset, a long pause, or a jump in the state).
    pub fn reset(&mut self) {
        self.warm = None;
        self.restoring = None;
        self.admm.reset_multipliers();
    }

    /// Sets the warm start: `plan` is taken as the previous cycle's planned inputs (as a
    /// [`Solution::inputs`]), so the next solve shifts it one step and takes the warm,
    /// real-time path. `Err(InvalidParameter("warm start length"))` unless it has `N`
    /// inputs, `Err(NonFinite("warm start"))` for a non-finite one.
    pub fn set_warm_start(&mut self, plan: &[Twist<f32>]) -> Result<(), CoreError> {
        if plan.len() != N {
            return Err(CoreError::InvalidParameter("warm start length"));
        }
        let mut w = [InputVec::zeros(); N];
        for (k, u) in plan.iter().enumerate() {
            if !(u.v.is_finite() && u.omega.is_finite()) {
                return Err(CoreError::NonFinite("warm start"));
            }
            w[k] = InputVec::new(cst(u.v), cst(u.omega));
        }
        self.warm = Some(w);
        self.restoring = None;
        self.admm.reset_multipliers();
        Ok(())
    }

    /// The QP of the last SQP iteration (for inspection and for cross-checks).
    pub fn last_qp(&self) -> &LinearQp<T, N> {
        &self.qp
    }

    /// Whether [`Self::last_qp`] belongs to the restoration phase (no tracking cost,
    /// scaled rate weights, a trial radius) rather than to the OCP's tracking phase.
    pub fn last_qp_restores(&self) -> bool {
        self.last_restores
    }

    fn input_bounds(&self) -> (InputVec<T>, InputVec<T>, InputVec<T>) {
        let p = &self.params;
        (
            InputVec::new(cst(p.v_min), cst(-p.omega_max)),
            InputVec::new(cst(p.v_max), cst(p.omega_max)),
            InputVec::new(cst(p.dv_max), cst(p.domega_max)),
        )
    }

    /// Makes `ubar` admissible: each input within the rate limits of the one before
    /// (starting from `a0`), then within the bounds; fills `dubar`.
    fn make_admissible(&mut self, a0: &InputVec<T>) {
        let (lo, hi, rate) = self.input_bounds();
        let mut prev = *a0;
        for k in 0..N {
            let mut u = self.ubar[k];
            for i in 0..2 {
                let x = if u[i].is_finite() { u[i] } else { prev[i] };
                u[i] = clampt(
                    clampt(x, prev[i] - rate[i], prev[i] + rate[i]),
                    lo[i],
                    hi[i],
                );
            }
            self.dubar[k] = u - prev;
            self.ubar[k] = u;
            prev = u;
        }
    }

    fn rollout(&mut self, z0: &StateVec<T>) {
        let dt: T = cst(self.params.dt);
        let mut z = *z0;
        for k in 0..N {
            z = step(&z, &self.ubar[k], dt);
            self.zbar[k] = z;
        }
    }

    /// The objective of the current `zbar`/`dubar` on the nonlinear model.
    fn objective(&self) -> T {
        let p = &self.params;
        let half: T = cst(0.5);
        let (wp, wh, wt): (T, T, T) = (cst(p.w_position), cst(p.w_heading), cst(p.w_terminal));
        let (wv, ww, wdv, wdw): (T, T, T, T) =
            (cst(p.w_v), cst(p.w_omega), cst(p.w_dv), cst(p.w_domega));
        let mut f = T::zero();
        for k in 0..N {
            let z = &self.zbar[k];
            let g = &self.goal[k];
            let m = if k == N - 1 { wt } else { T::one() };
            let ex = z[0] - g[0];
            let ey = z[1] - g[1];
            let eh = z[2] - g[2];
            f += half * m * (wp * (ex * ex + ey * ey) + wh * eh * eh);
            f += half * (wv * z[3] * z[3] + ww * z[4] * z[4]);
            let d = &self.dubar[k];
            f += half * (wdv * d[0] * d[0] + wdw * d[1] * d[1]);
        }
        f
    }

    /// Least distance to the person over the plan and the greatest intrusion into the
    /// OCP's keep-out radius (standoff + margin).
    fn distances(&self) -> (T, T) {
        if !self.has_person {
            return (cst(f32::INFINITY), T::zero());
        }
        let dmin = self.min_distance();
        (dmin, (self.radius - dmin).max(T::zero()))
    }

    /// Fills the QP of `phase` from the linearisation about `zbar`/`dubar`.
    fn linearize(&mut self, phase: Phase<T>) {
        let p = &self.params;
        let dt: T = cst(p.dt);
        let (mut wp, mut wh, wt): (T, T, T) =
            (cst(p.w_position), cst(p.w_heading), cst(p.w_terminal));
        let (mut wv, mut ww): (T, T) = (cst(p.w_v), cst(p.w_omega));
        let mut rate_scale = T::one();
        let keep = match phase {
            Phase::Track => self.radius,
            Phase::Restore { radius } => {
                (wp, wh, wv, ww) = (T::zero(), T::zero(), T::zero(), T::zero());
                rate_scale = cst(RESTORE_RATE_SCALE);
                radius
            }
        };
        let (lo, hi, rate) = self.input_bounds();
        let (z0, has_person) = (self.z0, self.has_person);
        self.last_restores = matches!(phase, Phase::Restore { .. });
        let qp = &mut self.qp;
        qp.z0 = z0;
        qp.r_diag = InputVec::new(cst(p.w_dv), cst(p.w_domega)) * rate_scale;
        qp.du_min = -rate;
        qp.du_max = rate;
        qp.u_min = lo;
        qp.u_max = hi;
        qp.penalty = self.penalty;
        let tiny: T = cst(1e-6);
        let mut prev = z0;
        for k in 0..N {
            let (next, a, b) = step_jacobians(&prev, &self.dubar[k], dt);
            qp.a[k] = a;
            qp.b[k] = b;
            qp.c[k] = next - a * prev - b * self.dubar[k];
            let m = if k == N - 1 { wt } else { T::one() };
            let g = &self.goal[k];
            qp.q_diag[k] = StateVec::new(m * wp, m * wp, m * wh, wv, ww);
            qp.q_lin[k] = StateVec::new(
                -m * wp * g[0],
                -m * wp * g[1],
                -m * wh * g[2],
                T::zero(),
                T::zero(),
            );
            qp.active[k] = has_person;
            if has_person {
                let o = self.person[k];
                let zb = &self.zbar[k];
                let mut n = SVector::<T, 2>::new(zb[0] - o[0], zb[1] - o[1]);
                let len = n.norm();
                if !len.is_finite() || len <= tiny {
                    // The plan sits on the person: push away from the start position, or
                    // straight back along the heading when that coincides too.
                    n = SVector::<T, 2>::new(z0[0] - o[0], z0[1] - o[1]);
                    if n.norm() <= tiny {
                        let (s, c) = z0[2].sin_cos();
                        n = SVector::<T, 2>::new(-c, -s);
                    }
                }
                let len = n.norm();
                n /= len;
                // A plan cannot cross the keep-out disc without entering it: when the
                // predicted person would pass through the plan, the side flips between
                // two steps; keep the side of the step before, so every row agrees on
                // which way to give way.
                if k > 0 && qp.active[k - 1] && n.dot(&qp.normal[k - 1]) < T::zero() {
                    n = qp.normal[k - 1];
                }
                qp.normal[k] = n;
                qp.lower[k] = keep + n.dot(&o);
            }
            prev = next;
        }
    }

    /// The safe fallback after a numerical failure: brake (or back off from a close
    /// person ahead, forward from one behind) and stop turning, within the rate limits.
    fn fallback(&mut self) {
        let (lo, hi, rate) = self.input_bounds();
        let z0 = self.z0;
        let mut v_goal = T::zero();
        if self.has_person {
            let o = self.person[0];
            let (s, c) = z0[2].sin_cos();
            let ahead = (o[0] - z0[0]) * c + (o[1] - z0[1]) * s;
            let dist = ((o[0] - z0[0]) * (o[0] - z0[0]) + (o[1] - z0[1]) * (o[1] - z0[1])).sqrt();
            if dist < self.radius && ahead > T::zero() {
                v_goal = lo[0];
            } else if dist < self.radius && ahead < T::zero() {
                v_goal = hi[0];
            }
        }
        let mut prev = self.a0;
        for k in 0..N {
            let v = clampt(v_goal, prev[0] - rate[0], prev[0] + rate[0]);
            let w = clampt(T::zero(), prev[1] - rate[1], prev[1] + rate[1]);
            self.ubar[k] = InputVec::new(v, w);
            prev = self.ubar[k];
        }
        let a0 = self.a0;
        self.make_admissible(&a0);
        self.rollout(&z0);
    }

    /// The SQP of one solve from the warm-started plan; returns (status, SQP iterations,
    /// QP iterations) and leaves the plan in `ubar`/`zbar`.
    ///
    /// Warm: `max_sqp_iterations` globalised iterations (the real-time scheme), or, while
    /// the standoff cannot be kept, one restoration trial. Cold: the globalised SQP until
    /// converged or `cold_sqp_iterations`; if its plan intrudes, the restoration phase
    /// looks for a plan that keeps the radius (then the SQP resumes from it with a
    /// stiffer penalty) or else returns the plan of greatest least distance, `Infeasible`.
    fn iterate(&mut self, cold: bool) -> (SolveStatus, u32, u32) {
        let p = self.params;
        let tol: T = cst(p.qp.eps_standoff);
        let cap = if cold {
            p.cold_sqp_iterations
        } else {
            p.max_sqp_iterations
        };
        let run = if cold {
            self.multi_start(p.cold_starts as usize, cap)
        } else {
            self.sqp(Phase::Track, cap)
        };
        let (mut sqp_it, mut qp_it) = (run.iterations, run.qp_iterations);
        if run.end == SqpEnd::NumericalError || !self.plan_is_finite() {
            self.fallback();
            self.reset();
            return (SolveStatus::NumericalError, sqp_it, qp_it);
        }
        let mut status = Self::status_of(run.end);
        // Cold: the plan must keep the OCP's radius. Warm (one real-time iteration): a
        // plan inside the margin but outside the standoff is an iterate on its way, the
        // next cycles finish it; one inside the standoff starts the restoration.
        let slack: T = if cold {
            T::zero()
        } else {
            cst(p.standoff_margin)
        };
        if !self.has_person || self.distances().1 <= tol + slack {
            self.restoring = None;
            return (status, sqp_it, qp_it);
        }
        let (start, trials, iterations) = match (cold, self.restoring) {
            (true, _) => (self.radius, p.restore_trials, p.restore_iterations),
            (false, None) => (self.radius, 1, 1),
            (false, Some(prev)) => {
                let step = ((self.radius - prev) * cst(0.25)).max(cst(0.02));
                ((prev + step).min(self.radius), 1, 1)
            }
        };
        let starts = p.restore_starts as usize;
        let (best, q, s) = self.maximise_distance(start, trials, iterations, starts);
        (sqp_it, qp_it) = (sqp_it + s, qp_it + q);
        if best >= self.radius - tol && cold {
            // A plan keeps the radius: optimise from it with a stiffer penalty, and keep
            // the restored plan if the optimum found still intrudes.
            self.penalty *= cst(RETRACK_PENALTY_SCALE);
            let run = self.sqp(Phase::Track, cap);
            (sqp_it, qp_it) = (sqp_it + run.iterations, qp_it + run.qp_iterations);
            status = Self::status_of(run.end);
            if run.end == SqpEnd::NumericalError || self.distances().1 > tol {
                self.use_best();
                status = SolveStatus::IterationLimit;
            }
            self.restoring = None;
            return (status, sqp_it, qp_it);
        }
        (self.restoration_status(best, slack), sqp_it, qp_it)
    }

    /// The status after a restoration phase that reached least distance `best`.
    fn restoration_status(&mut self, best: T, slack: T) -> SolveStatus {
        if best >= self.radius - slack - cst::<T>(self.params.qp.eps_standoff) {
            self.restoring = None;
            SolveStatus::IterationLimit
        } else {
            self.restoring = Some(best);
            SolveStatus::Infeasible
        }
    }

    fn status_of(end: SqpEnd) -> SolveStatus {
        match end {
            SqpEnd::Converged => SolveStatus::Converged,
            SqpEnd::NumericalError => SolveStatus::NumericalError,
            SqpEnd::Capped | SqpEnd::Stalled => SolveStatus::IterationLimit,
        }
    }

    fn plan_is_finite(&self) -> bool {
        self.objective().is_finite() && self.zbar.iter().all(|z| z.iter().all(|x| x.is_finite()))
    }

    /// One control cycle: the plan from the robot's pose and previous command towards
    /// the target.
    ///
    /// `Err` only for non-finite inputs or a negative standoff; every other outcome is
    /// a [`SolveStatus`] with a finite command inside every bound. A previous command
    /// outside the bounds is first clamped into them; the rate limits then apply from
    /// the clamped value.
    pub fn solve(
        &mut self,
        pose: &Pose2,
        u_prev: Twist<f32>,
        target: &Target,
    ) -> Result<Solution<T, N>, CoreError> {
        pose.validate()?;
        finite(u_prev.v, "previous v")?;
        finite(u_prev.omega, "previous omega")?;
        check_target(target)?;
        let p = self.params;
        // Work relative to the current position so f32 keeps its precision far from the origin.
        let origin = pose.position();
        let a0 = InputVec::<T>::new(
            cst(u_prev.v.clamp(p.v_min, p.v_max)),
            cst(u_prev.omega.clamp(-p.omega_max, p.omega_max)),
        );
        let z0 = StateVec::<T>::new(T::zero(), T::zero(), cst(pose.yaw), a0[0], a0[1]);
        self.load_target(pose, target);
        let cold = self.start_plan(&a0);
        self.z0 = z0;
        self.a0 = a0;
        self.has_person = target.person.is_some();
        self.radius = cst::<T>(target.standoff) + cst(p.standoff_margin);
        self.penalty = cst(p.standoff_penalty);
        self.make_admissible(&a0);
        self.rollout(&z0);

        let (status, sqp_iterations, qp_iterations) = self.iterate(cold);
        if status != SolveStatus::NumericalError {
            self.warm = Some(self.ubar);
        }
        Ok(self.solution(origin, status, sqp_iterations, qp_iterations))
    }

    /// Fills the horizon's goal and person positions, relative to the robot's position.
    fn load_target(&mut self, pose: &Pose2, target: &Target) {
        let p = self.params;
        let origin = pose.position();
        let goal_yaw = pose.yaw + wrap_angle(target.goal.yaw - pose.yaw);
        let gv = match (&target.person, p.goal_follows_person) {
            _ if target.goal_fixed => Point2::default(),
            (Some(person), true) => person.velocity,
            _ => target.goal_velocity,
        };
        let g0 = target.goal.position() - origin;
        for k in 0..N {
            let t = p.dt * (k + 1) as f32;
            let g = g0 + gv.scale(t);
            self.goal[k] = StateVec::new(cst(g.x), cst(g.y), cst(goal_yaw), T::zero(), T::zero());
            if let Some(person) = &target.person {
                let o = person.at(t) - origin;
                self.person[k] = SVector::<T, 2>::new(cst(o.x), cst(o.y));
            }
        }
    }

    /// The first iterate: the previous plan shifted by one step (warm), or the last
    /// command `a0` held (cold). Returns whether the start is cold.
    fn start_plan(&mut self, a0: &InputVec<T>) -> bool {
        match &self.warm {
            Some(w) => {
                for k in 0..N {
                    self.ubar[k] = w[(k + 1).min(N - 1)];
                }
                self.admm.shift_multipliers();
                false
            }
            None => {
                self.ubar = [*a0; N];
                self.admm.reset_multipliers();
                self.restoring = None;
                true
            }
        }
    }

    /// The current plan as a [`Solution`], back in the world frame (`origin` added).
    fn solution(
        &self,
        origin: Point2,
        status: SolveStatus,
        sqp_iterations: u32,
        qp_iterations: u32,
    ) -> Solution<T, N> {
        let (min_distance, max_violation) = self.distances();
        let (ox, oy): (T, T) = (cst(origin.x), cst(origin.y));
        let inputs: [Twist<T>; N] = core::array::from_fn(|k| Twist {
            v: self.ubar[k][0],
            omega: self.ubar[k][1],
        });
        let states: [PlanPose<T>; N] = core::array::from_fn(|k| PlanPose {
            x: self.zbar[k][0] + ox,
            y: self.zbar[k][1] + oy,
            yaw: self.zbar[k][2],
        });
        Solution {
            status,
            sqp_iterations,
            qp_iterations,
            cost: self.objective(),
            min_distance,
            max_violation,
            command: inputs[0],
            inputs,
            states,
        }
    }
}
