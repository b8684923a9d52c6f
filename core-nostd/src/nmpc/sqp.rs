//! The globalised SQP: an ℓ1 exact-penalty merit function with a backtracking
//! (Armijo) line search along the QP step, and a restoration phase that maximises the
//! least distance to the predicted person when the elastic SQP cannot keep the standoff.
//!
//! Both phases use the same convex subproblem ([`super::qp`]); they differ only in its
//! weights: the tracking phase carries the OCP's cost, the restoration phase only the
//! input-rate terms (scaled down) and the hinge on a trial keep-out radius.

// Index loops over the fixed horizon read like the equations in docs/nmpc.md.
#![allow(clippy::needless_range_loop)]

use super::model::{InputVec, cst};
use super::qp::QpStatus;
use super::{Nmpc, RealField};

/// Which problem an SQP run minimises.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Phase<T> {
    /// The OCP: tracking, effort and rate cost plus the ℓ1 penalty on the standoff.
    Track,
    /// Restoration: small rate cost plus the ℓ1 penalty for keeping `radius` away.
    Restore {
        /// The trial keep-out radius, metres.
        radius: T,
    },
}

/// How an SQP run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum SqpEnd {
    /// The step (or the QP model's predicted decrease) fell within tolerance.
    Converged,
    /// The iteration cap came first.
    Capped,
    /// The line search found no decrease along the QP step (an inexact QP): the last
    /// accepted iterate is kept.
    Stalled,
    /// A non-finite value or a failed factorisation.
    NumericalError,
}

/// Counters and outcome of one SQP run.
#[derive(Debug, Clone, Copy)]
pub(super) struct SqpRun {
    pub iterations: u32,
    pub qp_iterations: u32,
    pub end: SqpEnd,
}

/// Step fractions tried by the line search: 1, ½, …, 2⁻⁽ᴸ⁻¹⁾.
const LINE_SEARCH_STEPS: u32 = 8;
/// Armijo's sufficient-decrease fraction of the QP model's predicted decrease.
const ARMIJO: f32 = 1e-4;
/// Number of fixed starting plans (4 speeds × 5 turn rates).
const SEEDS: usize = 20;
/// Most starts of a cold solve's multi-start.
pub(super) const MAX_STARTS: usize = 8;
/// Scale of the rate weights in the restoration QP (small: distance comes first).
pub(super) const RESTORE_RATE_SCALE: f32 = 0.05;

impl<T: RealField + Copy, const N: usize> Nmpc<T, N> {
    /// The merit of the current `zbar`/`dubar`: the phase's cost plus the exact ℓ1
    /// penalty `M Σ max(0, radius − ‖p_k − o_k‖)` on the nonlinear model.
    pub(super) fn merit(&self, phase: Phase<T>) -> T {
        let (base, radius) = match phase {
            Phase::Track => (self.objective(), self.radius),
            Phase::Restore { radius } => (self.rate_objective(), radius),
        };
        base + self.penalty * self.intrusion(radius)
    }

    /// `Σ max(0, radius − ‖p_k − o_k‖)` over the plan (0 without a person).
    pub(super) fn intrusion(&self, radius: T) -> T {
        let mut s = T::zero();
        if self.has_person {
            for k in 0..N {
                let dx = self.zbar[k][0] - self.person[k][0];
                let dy = self.zbar[k][1] - self.person[k][1];
                s += (radius - (dx * dx + dy * dy).sqrt()).max(T::zero());
            }
        }
        s
    }

    /// The restoration phase's cost: the scaled input-rate terms.
    fn rate_objective(&self) -> T {
        let p = &self.params;
        let half: T = cst(0.5 * RESTORE_RATE_SCALE);
        let (wdv, wdw): (T, T) = (cst(p.w_dv), cst(p.w_domega));
        let mut f = T::zero();
        for d in &self.dubar {
            f += half * (wdv * d[0] * d[0] + wdw * d[1] * d[1]);
        }
        f
    }

    /// Sets the plan to `ubase + α·udir`, made admissible and rolled out.
    fn try_step(&mut self, alpha: T) {
        for k in 0..N {
            self.ubar[k] = self.ubase[k] + self.udir[k] * alpha;
        }
        let a0 = self.a0;
        let z0 = self.z0;
        self.make_admissible(&a0);
        self.rollout(&z0);
    }

    /// Up to `max_iterations` SQP iterations of `phase` from the current plan, each a QP
    /// step globalised by a backtracking line search on the merit function.
    pub(super) fn sqp(&mut self, phase: Phase<T>, max_iterations: u32) -> SqpRun {
        self.sqp_with(phase, max_iterations, self.params.qp.max_iterations)
    }

    /// [`Self::sqp`] with each QP capped at `qp_iterations` ADMM iterations.
    fn sqp_with(&mut self, phase: Phase<T>, max_iterations: u32, qp_iterations: u32) -> SqpRun {
        let mut run = SqpRun {
            iterations: 0,
            qp_iterations: 0,
            end: SqpEnd::Capped,
        };
        let tol: T = cst(self.params.sqp_tolerance);
        let mut settings = self.params.qp;
        settings.max_iterations = qp_iterations;
        let mut phi = self.merit(phase);
        for _ in 0..max_iterations {
            run.iterations += 1;
            self.linearize(phase);
            self.admm.init_split(&self.qp, &self.zbar, &self.dubar);
            let report = self.admm.solve(&self.qp, &settings);
            run.qp_iterations += report.iterations;
            let pred = self.qp.objective(&self.zbar, &self.dubar)
                - self.qp.objective(&self.admm.z, &self.admm.du);
            let mut step = T::zero();
            for k in 0..N {
                self.ubase[k] = self.ubar[k];
                let u = InputVec::new(self.admm.z[k][3], self.admm.z[k][4]);
                self.udir[k] = u - self.ubar[k];
                step = step.max(self.udir[k].amax());
            }
            if report.status == QpStatus::NumericalError || !step.is_finite() || !pred.is_finite() {
                run.end = SqpEnd::NumericalError;
                return run;
            }
            let solved = report.status == QpStatus::Solved;
            let flat = pred <= cst::<T>(1e-7) * (T::one() + phi.abs());
            if solved && (step <= tol || flat) {
                run.end = SqpEnd::Converged;
                return run;
            }
            match self.line_search(phase, phi, pred.max(T::zero())) {
                Some((alpha, value)) => {
                    phi = value;
                    if solved && alpha * step <= tol {
                        run.end = SqpEnd::Converged;
                        return run;
                    }
                }
                None => {
                    run.end = if flat {
                        SqpEnd::Converged
                    } else {
                        SqpEnd::Stalled
                    };
                    return run;
                }
            }
        }
        run
    }

    /// Backtracks from the full step until the merit decreases by Armijo's fraction of
    /// the predicted decrease; returns (α, merit), or `None` with the plan reset to
    /// `ubase` when no step fraction decreases it.
    fn line_search(&mut self, phase: Phase<T>, phi0: T, pred: T) -> Option<(T, T)> {
        let mut alpha = T::one();
        let half: T = cst(0.5);
        for _ in 0..LINE_SEARCH_STEPS {
            self.try_step(alpha);
            let phi = self.merit(phase);
            if phi.is_finite() && phi <= phi0 - cst::<T>(ARMIJO) * alpha * pred {
                return Some((alpha, phi));
            }
            alpha *= half;
        }
        self.try_step(T::zero());
        None
    }

    /// Sets the plan to fixed starting plan `i` of [`SEEDS`]: each input ramped at the
    /// rate limits towards a constant target (reverse, stop, half or full speed, each
    /// with full or half turn either way or none), made admissible and rolled out.
    fn seed(&mut self, i: usize) {
        let (lo, hi, rate) = self.input_bounds();
        let half: T = cst(0.5);
        let speeds = [lo[0], T::zero(), hi[0] * half, hi[0]];
        let turns = [lo[1], lo[1] * half, T::zero(), hi[1] * half, hi[1]];
        let (v_goal, w_goal) = (speeds[i % 4], turns[(i / 4) % 5]);
        let (a0, z0) = (self.a0, self.z0);
        let mut prev = a0;
        for k in 0..N {
            let v = super::clampt(v_goal, prev[0] - rate[0], prev[0] + rate[0]);
            let w = super::clampt(w_goal, prev[1] - rate[1], prev[1] + rate[1]);
            self.ubar[k] = InputVec::new(v, w);
            prev = self.ubar[k];
        }
        self.make_admissible(&a0);
        self.rollout(&z0);
    }

    /// The score of the current plan for picking starts: the merit for the tracking
    /// phase, the negated least distance for the restoration.
    fn score(&self, phase: Phase<T>) -> T {
        match phase {
            Phase::Track => self.merit(phase),
            Phase::Restore { .. } => -self.min_distance(),
        }
    }

    /// Loads starting plan `i` of [`SEEDS`], or `hold` for `i == SEEDS`, made
    /// admissible and rolled out.
    fn load_start(&mut self, i: usize, hold: &[InputVec<T>; N]) {
        if i < SEEDS {
            self.seed(i);
        } else {
            self.ubar = *hold;
            let (a0, z0) = (self.a0, self.z0);
            self.make_admissible(&a0);
            self.rollout(&z0);
        }
    }

    /// The `k` best-scoring of the [`SEEDS`] starting plans and `hold` (index `SEEDS`),
    /// best first, by rollouts only; returns them with their count (≤ `k`).
    fn top_starts(
        &mut self,
        phase: Phase<T>,
        k: usize,
        hold: &[InputVec<T>; N],
    ) -> ([(T, usize); MAX_STARTS], usize) {
        let mut top = [(T::zero(), SEEDS); MAX_STARTS];
        let k = k.clamp(1, MAX_STARTS);
        let mut filled = 0;
        for i in 0..=SEEDS {
            self.load_start(i, hold);
            let s = self.score(phase);
            let mut j = filled;
            while j > 0 && s < top[j - 1].0 {
                if j < k {
                    top[j] = top[j - 1];
                }
                j -= 1;
            }
            if j < k {
                top[j] = (s, i);
                filled = (filled + 1).min(k);
            }
        }
        (top, filled)
    }

    /// A cold solve's multi-start: the `starts` best-scoring starting plans (the held
    /// previous input among them) each get `probe_iterations` SQP iterations of QPs
    /// capped at `probe_qp_iterations` (the probes only rank the starts); the SQP then
    /// goes on from the best result up to `cap` iterations in all. Returns the whole run.
    /// One start is the held previous input alone.
    pub(super) fn multi_start(&mut self, starts: usize, cap: u32) -> SqpRun {
        let (probe, probe_qp) = (
            self.params.probe_iterations,
            self.params.probe_qp_iterations,
        );
        let phase = Phase::Track;
        let starts = starts.clamp(1, MAX_STARTS);
        if starts == 1 {
            return self.sqp(phase, cap);
        }
        let hold = self.ubar;
        let (top, filled) = self.top_starts(phase, starts, &hold);
        let mut total = SqpRun {
            iterations: 0,
            qp_iterations: 0,
            end: SqpEnd::Capped,
        };
        let mut best = (cst::<T>(f32::INFINITY), SqpEnd::Capped);
        for &(_, i) in &top[..filled] {
            self.load_start(i, &hold);
            self.admm.reset_multipliers();
            let run = self.sqp_with(phase, probe, probe_qp);
            total.iterations += run.iterations;
            total.qp_iterations += run.qp_iterations;
            let m = self.merit(phase);
            if run.end != SqpEnd::NumericalError && m < best.0 {
                best = (m, run.end);
                self.ubest = self.ubar;
            }
        }
        self.use_best();
        total.end = best.1;
        if best.1 == SqpEnd::Capped && total.iterations < cap {
            let run = self.sqp(phase, cap - total.iterations);
            total.iterations += run.iterations;
            total.qp_iterations += run.qp_iterations;
            total.end = run.end;
        }
        total
    }

    /// The least distance from the plan to the predicted person (∞ without one).
    pub(super) fn min_distance(&self) -> T {
        let mut dmin: T = cst(f32::INFINITY);
        if self.has_person {
            for k in 0..N {
                let dx = self.zbar[k][0] - self.person[k][0];
                let dy = self.zbar[k][1] - self.person[k][1];
                dmin = dmin.min((dx * dx + dy * dy).sqrt());
            }
        }
        dmin
    }

    /// Restoration: searches for the admissible plan of greatest least distance. With
    /// more than one trial (a cold solve), from each of the `starts` starting plans of
    /// greatest least distance (the current plan among the candidates) in turn, since
    /// the max-min problem has local optima (which way to turn away); with one (a warm
    /// cycle), from the current plan. Leaves the best plan in `ubar` and `ubest` and
    /// returns (its least distance, QP iterations, SQP iterations).
    pub(super) fn maximise_distance(
        &mut self,
        start: T,
        trials: u32,
        iterations: u32,
        starts: usize,
    ) -> (T, u32, u32) {
        if trials <= 1 {
            return self.bisect(start, trials, iterations);
        }
        let hold = self.ubar;
        let (top, filled) = self.top_starts(Phase::Restore { radius: start }, starts, &hold);
        let mut best = (cst::<T>(f32::NEG_INFINITY), hold);
        let (mut qp_it, mut sqp_it) = (0, 0);
        for &(_, i) in &top[..filled] {
            self.load_start(i, &hold);
            let (d, q, s) = self.bisect(start, trials, iterations);
            (qp_it, sqp_it) = (qp_it + q, sqp_it + s);
            if d > best.0 {
                best = (d, self.ubar);
            }
            if d >= self.radius - cst(self.params.qp.eps_standoff) {
                break;
            }
        }
        self.ubest = best.1;
        self.use_best();
        (best.0, qp_it, sqp_it)
    }

    /// One bisection on a trial radius (the first one `start`) in `[current least
    /// distance, OCP radius]` from the current plan, each trial an SQP run of the
    /// restoration phase from the best plan so far. Leaves the best plan in `ubar` and
    /// returns (its least distance, QP iterations, SQP iterations). Stops early once a
    /// plan keeps the OCP radius.
    fn bisect(&mut self, start: T, trials: u32, iterations: u32) -> (T, u32, u32) {
        let tol: T = cst(self.params.qp.eps_standoff);
        let half: T = cst(0.5);
        let mut best = self.min_distance();
        self.ubest = self.ubar;
        let (mut lo, mut hi) = (best, self.radius);
        let (mut qp_it, mut sqp_it) = (0, 0);
        let mut radius = start;
        // Whether `ubar` is the best plan already (then it needs no second rollout).
        let mut at_best = true;
        for _ in 0..trials {
            self.admm.reset_multipliers();
            let run = self.sqp(Phase::Restore { radius }, iterations);
            qp_it += run.qp_iterations;
            sqp_it += run.iterations;
            let d = if run.end == SqpEnd::NumericalError {
                cst(f32::NEG_INFINITY)
            } else {
                self.min_distance()
            };
            at_best = d > best;
            if at_best {
                best = d;
                self.ubest = self.ubar;
            }
            if best >= self.radius - tol {
                break;
            }
            if d >= radius - tol {
                lo = radius;
            } else {
                hi = radius;
            }
            lo = lo.max(best);
            radius = (lo + hi) * half;
            self.use_best();
            at_best = true;
        }
        if !at_best {
            self.use_best();
        }
        self.admm.reset_multipliers();
        (best, qp_it, sqp_it)
    }

    /// Makes the best plan so far (`ubest`) the current one, admissible and rolled out.
    pub(super) fn use_best(&mut self) {
        self.ubar = self.ubest;
        let (a0, z0) = (self.a0, self.z0);
        self.make_admissible(&a0);
        self.rollout(&z0);
    }
}
