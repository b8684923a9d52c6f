//! The convex subproblem of each SQP iteration and its fixed-size solver: ADMM whose
//! equality-constrained step is one Riccati sweep over the horizon.
//!
//! The QP, over the states `z₁..z_N` and decisions `Δ₀..Δ_{N−1}`:
//!
//! ```text
//! minimise   Σₖ ½ z_{k+1}ᵀ diag(qₖ) z_{k+1} + q̂ₖᵀ z_{k+1} + ½ Δₖᵀ diag(r) Δₖ
//!            + M Σₖ max(0, lₖ − nₖᵀ p_{k+1})                 (only where the standoff is active)
//! subject to z_{k+1} = Aₖ zₖ + Bₖ Δₖ + cₖ,   z₀ given,
//!            Δ_min ≤ Δₖ ≤ Δ_max,   u_min ≤ z_{k+1}[3..5] ≤ u_max,
//! ```
//!
//! where `p = z[0..2]` is the position. The exact L1 penalty on the linearised standoff
//! equals the hard constraint whenever that is feasible and `M` exceeds its multiplier,
//! and otherwise minimises the total intrusion; it keeps the QP feasible by design.
//!
//! ADMM splits `v = C x` (per step: `Δₖ`, `z_{k+1}[3..5]`, `nₖᵀ p_{k+1}`) from the
//! dynamics; the `x` step is an LQR solved by a Riccati sweep factored once per `ρ`.

// Index loops over the fixed horizon read like the equations in docs/nmpc.md.
#![allow(clippy::needless_range_loop)]

use nalgebra::{RealField, SMatrix, SVector};

use super::clampt;
use super::model::{InputVec, MatA, MatB, NU, NX, StateVec, cst};

/// Constraint values per step: Δv, Δω, v, ω, and the standoff row `nᵀp`.
pub const NC: usize = 5;

/// One linearised QP of the horizon, in fixed storage.
#[derive(Debug, Clone)]
pub struct LinearQp<T: RealField + Copy, const N: usize> {
    /// The initial state `z₀` (fixed).
    pub z0: StateVec<T>,
    /// State Jacobians `Aₖ` of step k. Structure the solver relies on: `A = I` except
    /// the block of rows 0..3 and columns 2..5 (how x, y, yaw depend on yaw, v, ω),
    /// which is free (its diagonal entry included).
    pub a: [MatA<T>; N],
    /// Decision Jacobians `Bₖ` of step k. Structure: rows 0..3 free, rows 3..5 the
    /// identity (the inputs are the last inputs plus the decisions).
    pub b: [MatB<T>; N],
    /// Affine terms `cₖ` of step k.
    pub c: [StateVec<T>; N],
    /// Diagonal state weights `qₖ` on `z_{k+1}` (non-negative).
    pub q_diag: [StateVec<T>; N],
    /// Linear state terms `q̂ₖ` on `z_{k+1}`.
    pub q_lin: [StateVec<T>; N],
    /// Diagonal decision weights `r` (positive).
    pub r_diag: InputVec<T>,
    /// Lower bounds on each decision `Δₖ`.
    pub du_min: InputVec<T>,
    /// Upper bounds on each decision `Δₖ`.
    pub du_max: InputVec<T>,
    /// Lower bounds on the inputs `z_{k+1}[3..5]`.
    pub u_min: InputVec<T>,
    /// Upper bounds on the inputs `z_{k+1}[3..5]`.
    pub u_max: InputVec<T>,
    /// Whether the standoff row of step k is present.
    pub active: [bool; N],
    /// Unit normals `nₖ` of the standoff half-planes on `p_{k+1}`.
    pub normal: [SVector<T, 2>; N],
    /// Right-hand sides `lₖ`: the standoff asks `nₖᵀ p_{k+1} ≥ lₖ`.
    pub lower: [T; N],
    /// Exact-penalty weight `M` per metre of intrusion per step.
    pub penalty: T,
}

impl<T: RealField + Copy, const N: usize> LinearQp<T, N> {
    /// An empty QP (zero dynamics, zero cost, no standoff), to be filled in.
    pub fn zeroed() -> Self {
        Self {
            z0: StateVec::zeros(),
            a: [MatA::identity(); N],
            b: [MatB::zeros(); N],
            c: [StateVec::zeros(); N],
            q_diag: [StateVec::zeros(); N],
            q_lin: [StateVec::zeros(); N],
            r_diag: InputVec::repeat(T::one()),
            du_min: InputVec::repeat(-T::one()),
            du_max: InputVec::repeat(T::one()),
            u_min: InputVec::repeat(-T::one()),
            u_max: InputVec::repeat(T::one()),
            active: [false; N],
            normal: [SVector::<T, 2>::zeros(); N],
            lower: [T::zero(); N],
            penalty: T::one(),
        }
    }

    /// The QP objective at a trajectory (states `z_{k+1}`, decisions `Δₖ`).
    pub fn objective(&self, z: &[StateVec<T>; N], du: &[InputVec<T>; N]) -> T {
        let half: T = cst(0.5);
        let mut f = T::zero();
        for k in 0..N {
            for i in 0..NX {
                f += half * self.q_diag[k][i] * z[k][i] * z[k][i] + self.q_lin[k][i] * z[k][i];
            }
            for i in 0..NU {
                f += half * self.r_diag[i] * du[k][i] * du[k][i];
            }
            if self.active[k] {
                let s = self.normal[k][0] * z[k][0] + self.normal[k][1] * z[k][1];
                f += self.penalty * (self.lower[k] - s).max(T::zero());
            }
        }
        f
    }
}

/// Settings of the ADMM solver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QpSettings {
    /// Most ADMM iterations per QP.
    pub max_iterations: u32,
    /// Residuals are checked (and the solve may stop) every this many iterations.
    pub check_every: u32,
    /// ρ may be adapted at every this many iterations (a multiple of `check_every`);
    /// each adaptation costs one Riccati factorisation. 0 disables adaptation.
    pub adapt_every: u32,
    /// Absolute tolerance on the primal and dual residuals (∞-norm).
    pub eps_abs: f32,
    /// Relative tolerance on the primal and dual residuals.
    pub eps_rel: f32,
    /// Absolute tolerance on the standoff rows' primal residual, metres: tighter than
    /// the rest, since a loose standoff row is a plan that grazes the person.
    pub eps_standoff: f32,
    /// Over-relaxation α ∈ (0, 2).
    pub alpha: f32,
    /// Initial penalty parameter ρ.
    pub rho: f32,
    /// Smallest ρ adaptation may choose.
    pub rho_min: f32,
    /// Largest ρ adaptation may choose.
    pub rho_max: f32,
    /// ρ of the standoff rows relative to the others (tighter rows converge faster with
    /// a larger ρ, as in OSQP).
    pub standoff_rho_scale: f32,
    /// Whether to polish: guess the active set from the ADMM iterate, solve the
    /// equality-constrained QP on it (one more factorisation and `polish_refinements + 1`
    /// sweeps) and keep the result only if it is feasible with multipliers of the right
    /// sign. Exact to rounding when the guess is right; meant for f64.
    pub polish: bool,
    /// Weight of the active rows while polishing (a large augmented-Lagrangian penalty).
    pub polish_weight: f32,
    /// Multiplier refinements while polishing (each one more sweep).
    pub polish_refinements: u32,
    /// Most active-set corrections while polishing (each one more factorisation).
    pub polish_rounds: u32,
}

impl Default for QpSettings {
    fn default() -> Self {
        Self {
            max_iterations: 40,
            check_every: 5,
            adapt_every: 20,
            eps_abs: 1e-3,
            eps_rel: 3e-3,
            eps_standoff: 1e-3,
            alpha: 1.6,
            rho: 10.0,
            rho_min: 1e-3,
            rho_max: 200.0,
            standoff_rho_scale: 30.0,
            polish: false,
            polish_weight: 1e6,
            polish_refinements: 4,
            polish_rounds: 4,
        }
    }
}

/// How an ADMM solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum QpStatus {
    /// Both residuals met the tolerances.
    Solved,
    /// The iteration cap was reached first; the last iterate is returned.
    IterationLimit,
    /// A factorisation or an iterate was not finite.
    NumericalError,
}

/// What an ADMM solve reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QpReport<T> {
    /// How the solve ended.
    pub status: QpStatus,
    /// ADMM iterations performed.
    pub iterations: u32,
    /// Riccati factorisations performed (1 + adaptations).
    pub factorizations: u32,
    /// Final primal residual ‖Cx − v‖∞.
    pub primal_residual: T,
    /// Final dual residual ρ‖v − v_prev‖∞.
    pub dual_residual: T,
    /// Final ρ.
    pub rho: T,
    /// Whether a polished solution was accepted.
    pub polished: bool,
}

/// The ADMM workspace: Riccati gains, iterates and multipliers, all fixed size.
#[derive(Debug, Clone)]
pub struct Admm<T: RealField + Copy, const N: usize> {
    gain: [SMatrix<T, NU, NX>; N],
    hinv: [SMatrix<T, NU, NU>; N],
    pc: [StateVec<T>; N],
    feed: [InputVec<T>; N],
    /// States `z_{k+1}` of the last x step.
    pub z: [StateVec<T>; N],
    /// Decisions `Δₖ` of the last x step.
    pub du: [InputVec<T>; N],
    /// Split variables `v = Π(Cx)` per step (Δv, Δω, v, ω, nᵀp).
    pub v: [[T; NC]; N],
    /// Multipliers of `Cx = v` per step (unscaled).
    pub y: [[T; NC]; N],
    /// Weights of `Cx = v` in the x step: ρ for every row during ADMM; large for the
    /// active rows and zero for the others while polishing.
    weight: [[T; NC]; N],
    rho: T,
    /// The first active-set correction of the last polish: (step, row, new class), with
    /// class 0 free, 1 at lower, 2 at upper, 3 in the penalty region.
    pub polish_failure: Option<(usize, usize, u8)>,
}

/// `M A` for an `A` with the structure of [`LinearQp::a`]: the identity except the block
/// of rows 0..3 and columns 2..5 (55 multiplications for 5 rows instead of 125).
#[inline]
fn mul_a<T: RealField + Copy, const R: usize>(
    m: &SMatrix<T, R, NX>,
    a: &MatA<T>,
) -> SMatrix<T, R, NX> {
    let mut out = *m;
    for j in 2..NX {
        for r in 0..R {
            let mut acc = m[(r, 0)] * a[(0, j)] + m[(r, 1)] * a[(1, j)] + m[(r, 2)] * a[(2, j)];
            if j >= 3 {
                acc += m[(r, j)];
            }
            out[(r, j)] = acc;
        }
    }
    out
}

impl<T: RealField + Copy, const N: usize> Default for Admm<T, N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: RealField + Copy, const N: usize> Admm<T, N> {
    /// A workspace with zero multipliers.
    pub fn new() -> Self {
        const { assert!(N >= 1 && N <= 400, "horizon must be 1..=400 steps") };
        Self {
            gain: [SMatrix::zeros(); N],
            hinv: [SMatrix::zeros(); N],
            pc: [StateVec::zeros(); N],
            feed: [InputVec::zeros(); N],
            z: [StateVec::zeros(); N],
            du: [InputVec::zeros(); N],
            v: [[T::zero(); NC]; N],
            y: [[T::zero(); NC]; N],
            weight: [[T::one(); NC]; N],
            rho: T::one(),
            polish_failure: None,
        }
    }

    /// Sets the multipliers to zero (a cold start).
    pub fn reset_multipliers(&mut self) {
        self.y = [[T::zero(); NC]; N];
    }

    /// Shifts the multipliers one step forward in time (warm start for the next cycle),
    /// repeating the last.
    pub fn shift_multipliers(&mut self) {
        for k in 0..N.saturating_sub(1) {
            self.y[k] = self.y[k + 1];
        }
    }

    /// The constraint values `C x` of step k for a trajectory.
    fn cx(qp: &LinearQp<T, N>, z: &StateVec<T>, du: &InputVec<T>, k: usize) -> [T; NC] {
        let s = if qp.active[k] {
            qp.normal[k][0] * z[0] + qp.normal[k][1] * z[1]
        } else {
            T::zero()
        };
        [du[0], du[1], z[3], z[4], s]
    }

    /// Projection (or, for the standoff row, the proximal map of the exact penalty) of
    /// `t` for constraint `i` of step `k`.
    fn prox(qp: &LinearQp<T, N>, t: T, i: usize, k: usize, rho: T) -> T {
        match i {
            0 | 1 => clampt(t, qp.du_min[i], qp.du_max[i]),
            2 | 3 => clampt(t, qp.u_min[i - 2], qp.u_max[i - 2]),
            _ => {
                if !qp.active[k] {
                    T::zero()
                } else {
                    let l = qp.lower[k];
                    let shift = qp.penalty / rho;
                    if t >= l {
                        t
                    } else if t >= l - shift {
                        l
                    } else {
                        t + shift
                    }
                }
            }
        }
    }

    /// Sets the split variables to the projection of `C x` at the given trajectory
    /// (the usual start: the previous plan, rolled out).
    pub fn init_split(&mut self, qp: &LinearQp<T, N>, z: &[StateVec<T>; N], du: &[InputVec<T>; N]) {
        for k in 0..N {
            let c = Self::cx(qp, &z[k], &du[k], k);
            for i in 0..NC {
                self.v[k][i] = Self::prox(qp, c[i], i, k, self.rho.max(cst(1e-6)));
            }
        }
    }

    /// The Riccati factorisation of the x step for the current ρ. Returns false when a
    /// pivot is not positive or a value is not finite.
    fn factor(&mut self, qp: &LinearQp<T, N>) -> bool {
        let weight = &self.weight;
        let q_tilde = |j: usize| {
            let w = &weight[j];
            let mut q = SMatrix::<T, NX, NX>::from_diagonal(&qp.q_diag[j]);
            q[(3, 3)] += w[2];
            q[(4, 4)] += w[3];
            if qp.active[j] {
                let n = qp.normal[j];
                q[(0, 0)] += w[4] * n[0] * n[0];
                q[(0, 1)] += w[4] * n[0] * n[1];
                q[(1, 0)] += w[4] * n[0] * n[1];
                q[(1, 1)] += w[4] * n[1] * n[1];
            }
            q
        };
        let mut p = q_tilde(N - 1);
        let half: T = cst(0.5);
        for k in (0..N).rev() {
            let a = &qp.a[k];
            let b = &qp.b[k];
            let pb = p * b;
            let mut h = b.transpose() * pb;
            h[(0, 0)] += qp.r_diag[0] + weight[k][0];
            h[(1, 1)] += qp.r_diag[1] + weight[k][1];
            let det = h[(0, 0)] * h[(1, 1)] - h[(0, 1)] * h[(1, 0)];
            if !(det > T::zero() && h[(0, 0)] > T::zero() && det.is_finite()) {
                return false;
            }
            let inv = SMatrix::<T, NU, NU>::new(h[(1, 1)], -h[(0, 1)], -h[(1, 0)], h[(0, 0)]) / det;
            let g = mul_a(&pb.transpose(), a);
            let gain = inv * g;
            self.hinv[k] = inv;
            self.gain[k] = gain;
            self.pc[k] = p * qp.c[k];
            if k > 0 {
                // Aᵀ P A as (Pᵀ... ) two structured products: M = P A, then Aᵀ M = (Mᵀ A)ᵀ.
                let pa = mul_a(&p, a);
                let next =
                    q_tilde(k - 1) + mul_a(&pa.transpose(), a).transpose() - g.transpose() * gain;
                p = (next + next.transpose()) * half;
            }
        }
        p.iter().all(|x| x.is_finite())
    }

    /// The ADMM weight of every row: ρ, times the scale on the standoff rows.
    fn set_weights(&mut self, settings: &QpSettings) {
        let scale: T = cst(settings.standoff_rho_scale);
        let rho = self.rho;
        self.weight = [[rho, rho, rho, rho, rho * scale]; N];
    }

    /// One x step: backward sweep of the linear terms, then forward rollout.
    fn x_step(&mut self, qp: &LinearQp<T, N>) {
        let weight = &self.weight;
        let q_lin = |j: usize, v: &[T; NC], y: &[T; NC]| {
            let w = &weight[j];
            let mut q = qp.q_lin[j];
            q[3] -= w[2] * v[2] - y[2];
            q[4] -= w[3] * v[3] - y[3];
            if qp.active[j] {
                let t = w[4] * v[4] - y[4];
                q[0] -= qp.normal[j][0] * t;
                q[1] -= qp.normal[j][1] * t;
            }
            q
        };
        let mut p = q_lin(N - 1, &self.v[N - 1], &self.y[N - 1]);
        for k in (0..N).rev() {
            let s = self.pc[k] + p;
            let w = &self.weight[k];
            let r = InputVec::<T>::new(
                -(w[0] * self.v[k][0] - self.y[k][0]),
                -(w[1] * self.v[k][1] - self.y[k][1]),
            );
            // The products with A and B use their structure (see [`LinearQp`]).
            let b = &qp.b[k];
            let h = InputVec::<T>::new(
                b[(0, 0)] * s[0] + b[(1, 0)] * s[1] + b[(2, 0)] * s[2] + s[3] + r[0],
                b[(0, 1)] * s[0] + b[(1, 1)] * s[1] + b[(2, 1)] * s[2] + s[4] + r[1],
            );
            self.feed[k] = self.hinv[k] * h;
            if k > 0 {
                let a = &qp.a[k];
                let g = &self.gain[k];
                let mut next = q_lin(k - 1, &self.v[k - 1], &self.y[k - 1]);
                for j in 0..NX {
                    // Column j of A: e_j for j < 2; rows 0..3 plus (j ≥ 3) the identity row.
                    let mut acc = -g[(0, j)] * h[0] - g[(1, j)] * h[1];
                    if j < 2 {
                        acc += s[j];
                    } else {
                        acc += a[(0, j)] * s[0] + a[(1, j)] * s[1] + a[(2, j)] * s[2];
                        if j >= 3 {
                            acc += s[j];
                        }
                    }
                    next[j] += acc;
                }
                p = next;
            }
        }
        let mut z = qp.z0;
        for k in 0..N {
            let g = &self.gain[k];
            let f = &self.feed[k];
            let mut du = InputVec::<T>::new(-f[0], -f[1]);
            for j in 0..NX {
                du[0] -= g[(0, j)] * z[j];
                du[1] -= g[(1, j)] * z[j];
            }
            let a = &qp.a[k];
            let b = &qp.b[k];
            let c = &qp.c[k];
            let mut next = StateVec::<T>::zeros();
            for i in 0..3 {
                let own = if i < 2 { z[i] } else { T::zero() };
                next[i] = own
                    + a[(i, 2)] * z[2]
                    + a[(i, 3)] * z[3]
                    + a[(i, 4)] * z[4]
                    + b[(i, 0)] * du[0]
                    + b[(i, 1)] * du[1]
                    + c[i];
            }
            next[3] = z[3] + du[0] + c[3];
            next[4] = z[4] + du[1] + c[4];
            z = next;
            self.du[k] = du;
            self.z[k] = z;
        }
    }

    /// Solves the QP from the current split variables and multipliers (set them with
    /// [`Admm::init_split`] and keep, shift or reset the multipliers first).
    ///
    /// Worst case: `max_iterations` x steps and updates, plus one factorisation at
    /// the start and one per adaptation.
    pub fn solve(&mut self, qp: &LinearQp<T, N>, settings: &QpSettings) -> QpReport<T> {
        let mut report = self.iterate(qp, settings);
        if settings.polish && report.status != QpStatus::NumericalError && self.polish(qp, settings)
        {
            report.polished = true;
            report.status = QpStatus::Solved;
        }
        report
    }

    /// Polishing (see [`QpSettings::polish`]); returns whether the result was kept.
    fn polish(&mut self, qp: &LinearQp<T, N>, settings: &QpSettings) -> bool {
        const FREE: u8 = 0;
        const LOWER: u8 = 1;
        const UPPER: u8 = 2;
        const PENALTY: u8 = 3;
        let saved = (self.z, self.du, self.v, self.y);
        self.polish_failure = None;
        let big: T = cst(settings.polish_weight);
        let m = qp.penalty;
        let mut kind = [[FREE; NC]; N];
        let mut goal = [[T::zero(); NC]; N];
        let bounds = |k: usize, i: usize| match i {
            0 | 1 => (qp.du_min[i], qp.du_max[i]),
            2 | 3 => (qp.u_min[i - 2], qp.u_max[i - 2]),
            _ => (qp.lower[k], T::zero()),
        };
        for k in 0..N {
            for i in 0..NC {
                let (v, y) = (self.v[k][i], self.y[k][i]);
                let (lo, hi) = bounds(k, i);
                let class = if i < 4 {
                    if v - lo < -y {
                        LOWER
                    } else if hi - v < y {
                        UPPER
                    } else {
                        FREE
                    }
                } else if !qp.active[k] {
                    FREE
                } else if lo - v > y + m {
                    PENALTY
                } else if v - lo < -y {
                    LOWER
                } else {
                    FREE
                };
                kind[k][i] = class;
            }
        }
        let mut ok = false;
        for _ in 0..settings.polish_rounds.max(1) {
            for k in 0..N {
                for i in 0..NC {
                    let class = kind[k][i];
                    self.weight[k][i] = if class == LOWER || class == UPPER {
                        big
                    } else {
                        T::zero()
                    };
                    let (lo, hi) = bounds(k, i);
                    match class {
                        LOWER => goal[k][i] = lo,
                        UPPER => goal[k][i] = hi,
                        PENALTY => self.y[k][i] = -m,
                        _ => self.y[k][i] = T::zero(),
                    }
                    self.v[k][i] = goal[k][i];
                }
            }
            if !self.factor(qp) {
                break;
            }
            for r in 0..=settings.polish_refinements {
                self.x_step(qp);
                if r == settings.polish_refinements {
                    break;
                }
                for k in 0..N {
                    let c = Self::cx(qp, &self.z[k], &self.du[k], k);
                    for i in 0..NC {
                        if kind[k][i] == LOWER || kind[k][i] == UPPER {
                            self.y[k][i] += big * (c[i] - goal[k][i]);
                        }
                    }
                }
            }
            // Accept only a KKT point: feasible, multipliers of the right sign. Rows that
            // fail move to the class they point to (a primal-dual active-set step).
            // Primal rows must hold to eps_abs; a multiplier may have the wrong sign by
            // a relative 1e-6 (degenerate rows, whose class does not change the optimum).
            let tol: T = cst::<T>(settings.eps_abs);
            let mut y_scale = T::one();
            for k in 0..N {
                for i in 0..NC {
                    y_scale = y_scale.max(self.y[k][i].abs());
                }
            }
            let tol_y = tol.max(y_scale * cst(1e-6));
            ok = true;
            for k in 0..N {
                let c = Self::cx(qp, &self.z[k], &self.du[k], k);
                for i in 0..NC {
                    let (lo, hi) = bounds(k, i);
                    let x = c[i];
                    // The multiplier the last sweep actually used.
                    let active = kind[k][i] == LOWER || kind[k][i] == UPPER;
                    let y = if active {
                        self.y[k][i] + big * (x - goal[k][i])
                    } else {
                        self.y[k][i]
                    };
                    if !x.is_finite() || !y.is_finite() {
                        ok = false;
                        continue;
                    }
                    let standoff = i == 4;
                    if standoff && !qp.active[k] {
                        continue;
                    }
                    if active && (x - goal[k][i]).abs() > tol {
                        ok = false;
                    }
                    let next = match kind[k][i] {
                        FREE if x < lo - tol => LOWER,
                        FREE if !standoff && x > hi + tol => UPPER,
                        LOWER if y > tol_y => FREE,
                        LOWER if standoff && y < -m - tol_y => PENALTY,
                        UPPER if y < -tol_y => FREE,
                        PENALTY if x > lo + tol => LOWER,
                        same => same,
                    };
                    if next != kind[k][i] {
                        ok = false;
                        kind[k][i] = next;
                        if self.polish_failure.is_none() {
                            self.polish_failure = Some((k, i, next));
                        }
                    }
                }
            }
            if ok {
                break;
            }
        }
        if ok {
            for k in 0..N {
                let c = Self::cx(qp, &self.z[k], &self.du[k], k);
                for i in 0..NC {
                    self.v[k][i] = if i < 4 {
                        Self::prox(qp, c[i], i, k, self.rho)
                    } else {
                        c[i]
                    };
                }
            }
        } else {
            (self.z, self.du, self.v, self.y) = saved;
        }
        self.set_weights(settings);
        ok
    }

    /// The ADMM iterations of [`Admm::solve`].
    fn iterate(&mut self, qp: &LinearQp<T, N>, settings: &QpSettings) -> QpReport<T> {
        let alpha: T = cst(settings.alpha);
        let rho_min: T = cst(settings.rho_min);
        let rho_max: T = cst(settings.rho_max);
        self.rho = clampt(cst(settings.rho), rho_min, rho_max);
        self.set_weights(settings);
        let mut report = QpReport {
            status: QpStatus::IterationLimit,
            iterations: 0,
            factorizations: 1,
            primal_residual: T::zero(),
            dual_residual: T::zero(),
            rho: self.rho,
            polished: false,
        };
        if !self.factor(qp) {
            report.status = QpStatus::NumericalError;
            return report;
        }
        let check_every = settings.check_every.max(1);
        let eps_abs: T = cst(settings.eps_abs);
        let eps_rel: T = cst(settings.eps_rel);
        let eps_standoff: T = cst(settings.eps_standoff);
        // Scale of the cost's linear terms: normalises the dual residual for ρ adaptation
        // when no constraint is active (all multipliers zero).
        let mut q_scale = T::zero();
        for k in 0..N {
            q_scale = q_scale.max(qp.q_lin[k].amax());
        }
        let mut inv = [T::one() / self.rho; NC];
        for it in 1..=settings.max_iterations {
            // Every step has the same weights: 1/ρ per row, refreshed after adaptation.
            for i in 0..NC {
                inv[i] = T::one() / self.weight[0][i];
            }
            self.x_step(qp);
            let rho = self.rho;
            // Residuals only where they are checked (and at the last iteration).
            let check = it % check_every == 0 || it == settings.max_iterations;
            let mut rp = T::zero();
            let mut rp_standoff = T::zero();
            let mut rd = T::zero();
            let mut norm_cx = T::zero();
            let mut norm_y = T::zero();
            for k in 0..N {
                let c = Self::cx(qp, &self.z[k], &self.du[k], k);
                for i in 0..NC {
                    let old = self.v[k][i];
                    let relaxed = alpha * c[i] + (T::one() - alpha) * old;
                    let rho_i = self.weight[k][i];
                    let new = Self::prox(qp, relaxed + self.y[k][i] * inv[i], i, k, rho_i);
                    self.y[k][i] += rho_i * (relaxed - new);
                    self.v[k][i] = new;
                    if check {
                        rp = rp.max((c[i] - new).abs());
                        if i == 4 {
                            rp_standoff = rp_standoff.max((c[i] - new).abs());
                        }
                        rd = rd.max(rho_i * (new - old).abs());
                        norm_cx = norm_cx.max(c[i].abs()).max(new.abs());
                        norm_y = norm_y.max(self.y[k][i].abs());
                    }
                }
            }
            report.iterations = it;
            if !check {
                continue;
            }
            report.primal_residual = rp;
            report.dual_residual = rd;
            if !(rp.is_finite() && rd.is_finite()) {
                report.status = QpStatus::NumericalError;
                return report;
            }
            if it % check_every != 0 {
                continue;
            }
            if rp <= eps_abs + eps_rel * norm_cx
                && rd <= eps_abs + eps_rel * norm_y
                && rp_standoff <= eps_standoff
            {
                report.status = QpStatus::Solved;
                return report;
            }
            if settings.adapt_every > 0
                && it % settings.adapt_every == 0
                && it < settings.max_iterations
            {
                let tiny: T = cst(1e-12);
                let num = rp / norm_cx.max(tiny);
                let den = (rd / norm_y.max(q_scale).max(tiny)).max(tiny);
                let ratio = (num / den).sqrt();
                if ratio > cst(5.0) || ratio < cst(0.2) {
                    let new_rho = clampt(rho * ratio, rho_min, rho_max);
                    if new_rho != rho {
                        self.rho = new_rho;
                        self.set_weights(settings);
                        report.rho = new_rho;
                        report.factorizations += 1;
                        if !self.factor(qp) {
                            report.status = QpStatus::NumericalError;
                            return report;
                        }
                    }
                }
            }
        }
        report
    }
}
