//! The report of one solve (docs/nmpc.md, "The output"): status, plan, cost and timing.

use serde::Serialize;
use subtrack_core::nmpc::Solution;
use subtrack_core::reference::PersonPrediction;

use crate::input::{ReferenceOut, XyJson};

/// A command in the report, in f64 whatever the solve's scalar.
#[derive(Debug, Clone, Copy, Serialize)]
struct TwistOut {
    v: f64,
    omega: f64,
}

/// A predicted state at time `t` after now.
#[derive(Debug, Clone, Copy, Serialize)]
struct StateOut {
    t: f64,
    x: f64,
    y: f64,
    yaw: f64,
}

/// The JSON report of one solve.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    status: &'static str,
    horizon: usize,
    dt: f32,
    scalar: String,
    sqp_iterations: u32,
    qp_iterations: u32,
    cost: f64,
    min_distance: Option<f64>,
    max_violation: f64,
    solve_time_us: f64,
    command: TwistOut,
    inputs: Vec<TwistOut>,
    states: Vec<StateOut>,
    reference: Option<ReferenceOut>,
    person: Option<XyJson>,
    person_velocity: Option<XyJson>,
}

impl Report {
    /// The report of `sol`, solved in `time_us` microseconds with step `dt`.
    pub(crate) fn new<T: Into<f64> + Copy, const H: usize>(
        sol: &Solution<T, H>,
        time_us: f64,
        dt: f32,
        scalar: &str,
    ) -> Self {
        let md: f64 = sol.min_distance.into();
        let twist = |v: T, omega: T| TwistOut {
            v: v.into(),
            omega: omega.into(),
        };
        Self {
            status: sol.status.name(),
            horizon: H,
            dt,
            scalar: scalar.to_owned(),
            sqp_iterations: sol.sqp_iterations,
            qp_iterations: sol.qp_iterations,
            cost: sol.cost.into(),
            min_distance: md.is_finite().then_some(md),
            max_violation: sol.max_violation.into(),
            solve_time_us: time_us,
            command: twist(sol.command.v, sol.command.omega),
            inputs: sol.inputs.iter().map(|i| twist(i.v, i.omega)).collect(),
            states: sol
                .states
                .iter()
                .enumerate()
                .map(|(k, s)| StateOut {
                    t: f64::from(dt) * (k + 1) as f64,
                    x: s.x.into(),
                    y: s.y.into(),
                    yaw: s.yaw.into(),
                })
                .collect(),
            reference: None,
            person: None,
            person_velocity: None,
        }
    }

    /// Adds the reference case that made the target and the person it avoids.
    pub(crate) fn set_reference(
        &mut self,
        reference: Option<ReferenceOut>,
        person: Option<PersonPrediction>,
    ) {
        self.reference = reference;
        let xy = |p: subtrack_core::Point2| XyJson { x: p.x, y: p.y };
        self.person = person.map(|p| xy(p.position));
        self.person_velocity = person.map(|p| xy(p.velocity));
    }

    /// The status name (`Converged`, `Infeasible`, …).
    pub fn status(&self) -> &'static str {
        self.status
    }

    /// The first command of the plan: (v, omega).
    pub fn command(&self) -> (f64, f64) {
        (self.command.v, self.command.omega)
    }

    /// The planned inputs, one per step: (v, omega).
    pub fn inputs(&self) -> impl Iterator<Item = (f64, f64)> + '_ {
        self.inputs.iter().map(|t| (t.v, t.omega))
    }

    /// The plan's least distance to the predicted person (None without a person).
    pub fn min_distance(&self) -> Option<f64> {
        self.min_distance
    }

    /// SQP iterations the solve took.
    pub fn sqp_iterations(&self) -> u32 {
        self.sqp_iterations
    }
}
