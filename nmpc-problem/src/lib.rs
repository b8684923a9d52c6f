//! The NMPC problem file (docs/nmpc.md, "The problem file"): one follower problem as
//! JSON, solved by the shipped controller and reported as JSON. It is how a user tunes the
//! controller (`subtrack nmpc --problem FILE`) without a robot: whatever the file leaves
//! out (horizon, step, standoff, weights, limits) comes from the robot's configuration.

mod input;
mod report;

use std::time::Instant;

use subtrack_core::CoreError;
use subtrack_core::Pose2;
use subtrack_core::nmpc::{Nmpc, NmpcParams, RealField, Solution, Target, Twist};
use subtrack_core::reference::ReferenceParams;

pub use report::Report;

use input::ProblemJson;

/// The horizons that can be solved (the horizon is a compile-time size of the core).
pub const HORIZONS: [usize; 3] = [20, 40, 60];

/// What a problem file leaves out: the robot configuration's controller and reference.
#[derive(Debug, Clone, Copy)]
pub struct Defaults {
    /// The controller's parameters (`dt` included).
    pub params: NmpcParams,
    /// The reference logic's parameters (the standoff included).
    pub reference: ReferenceParams,
    /// The horizon in steps.
    pub horizon: usize,
}

impl Default for Defaults {
    /// The core's own defaults (a 40-step horizon).
    fn default() -> Self {
        Self {
            params: NmpcParams::default(),
            reference: ReferenceParams::default(),
            horizon: 40,
        }
    }
}

/// Why a problem file cannot be solved; each names the field or rule.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ProblemError {
    /// Not JSON, or a field of the wrong type or name (serde's message names it).
    #[error("{0}")]
    Json(#[from] serde_json::Error),
    /// A number too large for the controller's 32-bit inputs.
    #[error(
        "{path} = {value:e} is out of range: the controller's inputs are 32-bit floats (|x| ≤ 3.4e38)"
    )]
    OutOfRange {
        /// Where, as `field.sub.index`.
        path: String,
        /// The number as written.
        value: f64,
    },
    /// Fields that contradict each other, or one that is missing.
    #[error("{0}")]
    Invalid(&'static str),
    /// The core refused an input; `what` says which stage.
    #[error("{what}: {source}")]
    Core {
        /// Which stage refused it.
        what: &'static str,
        /// The core's reason.
        source: CoreError,
    },
    /// A horizon that is not built in.
    #[error("horizon {0} is not built in: choose one of {HORIZONS:?} steps")]
    Horizon(usize),
    /// A scalar type other than f32 or f64.
    #[error("scalar {0:?} is not supported: choose \"f32\" or \"f64\"")]
    Scalar(String),
    /// A warm start whose length is not the horizon.
    #[error("warm_start: {given} inputs for a horizon of {horizon}")]
    WarmStart {
        /// Inputs given.
        given: usize,
        /// The horizon.
        horizon: usize,
    },
}

/// One problem, parsed and completed from the defaults.
#[derive(Debug, Clone)]
pub struct Problem {
    json: ProblemJson,
    params: NmpcParams,
    reference: ReferenceParams,
    horizon: usize,
}

/// Parses a problem file, filling what it leaves out from `defaults`.
pub fn parse(text: &str, defaults: &Defaults) -> Result<Problem, ProblemError> {
    let value: serde_json::Value = serde_json::from_str(text)?;
    check_f32_range(&value, &mut String::new())?;
    let json: ProblemJson = serde_json::from_value(value)?;
    let mut params = json.params.apply(defaults.params);
    if let Some(dt) = json.dt {
        params.dt = dt;
    }
    let reference = ReferenceParams {
        standoff: json.standoff.unwrap_or(defaults.reference.standoff),
        ..defaults.reference
    };
    let horizon = json.horizon.unwrap_or(defaults.horizon);
    Ok(Problem {
        json,
        params,
        reference,
        horizon,
    })
}

/// The first number in `v` that a 32-bit float cannot hold, with its path.
fn check_f32_range(v: &serde_json::Value, path: &mut String) -> Result<(), ProblemError> {
    let mut descend = |key: &dyn std::fmt::Display, child| {
        let len = path.len();
        if !path.is_empty() {
            path.push('.');
        }
        path.push_str(&key.to_string());
        let r = check_f32_range(child, path);
        path.truncate(len);
        r
    };
    match v {
        serde_json::Value::Number(n) => match n.as_f64() {
            Some(x) if x.abs() > f64::from(f32::MAX) => Err(ProblemError::OutOfRange {
                path: path.clone(),
                value: x,
            }),
            _ => Ok(()),
        },
        serde_json::Value::Array(items) => items
            .iter()
            .enumerate()
            .try_for_each(|(i, item)| descend(&i, item)),
        serde_json::Value::Object(map) => map.iter().try_for_each(|(k, item)| descend(k, item)),
        _ => Ok(()),
    }
}

impl Problem {
    /// The controller's parameters this problem is solved with.
    pub fn params(&self) -> &NmpcParams {
        &self.params
    }

    /// Solves the problem `repeat` times from the same start (cold, or the file's warm
    /// start) and reports the plan with the fastest solve time.
    pub fn solve(&self, repeat: u32) -> Result<Report, ProblemError> {
        let p = &self.json;
        let pose = Pose2::new(p.state.x, p.state.y, p.state.yaw);
        let u = Twist {
            v: p.previous_input.v,
            omega: p.previous_input.omega,
        };
        let (target, reference) = input::target(p, &pose, self.reference)?;
        self.params
            .validate()
            .map_err(|source| ProblemError::Core {
                what: "NMPC parameters",
                source,
            })?;
        let start = Start {
            pose,
            u,
            target,
            repeat,
            warm: p.warm_start.as_ref().map(|w| {
                w.iter()
                    .map(|t| Twist {
                        v: t.v,
                        omega: t.omega,
                    })
                    .collect()
            }),
        };
        let mut out = self.solve_sized(&start)?;
        out.set_reference(reference, target.person);
        Ok(out)
    }

    /// Dispatches to the built-in horizon and scalar type.
    fn solve_sized(&self, s: &Start) -> Result<Report, ProblemError> {
        macro_rules! go {
            ($t:ty, $h:literal) => {{
                let (sol, us) = s.solve::<$t, $h>(self.params)?;
                Ok(Report::new(&sol, us, self.params.dt, &self.json.scalar))
            }};
        }
        match (self.json.scalar.as_str(), self.horizon) {
            ("f64", 20) => go!(f64, 20),
            ("f64", 40) => go!(f64, 40),
            ("f64", 60) => go!(f64, 60),
            ("f32", 20) => go!(f32, 20),
            ("f32", 40) => go!(f32, 40),
            ("f32", 60) => go!(f32, 60),
            ("f32" | "f64", h) => Err(ProblemError::Horizon(h)),
            (s, _) => Err(ProblemError::Scalar(s.to_owned())),
        }
    }
}

/// Where a solve starts: the robot, its last command, the target, and a warm start.
struct Start {
    pose: Pose2,
    u: Twist<f32>,
    target: Target,
    repeat: u32,
    warm: Option<Vec<Twist<f32>>>,
}

impl Start {
    /// Solves with horizon `H` in scalar `T`, `repeat` times from the same start; the plan
    /// and the fastest time in microseconds.
    fn solve<T, const H: usize>(
        &self,
        params: NmpcParams,
    ) -> Result<(Solution<T, H>, f64), ProblemError>
    where
        T: RealField + Copy + Into<f64>,
    {
        let core = |what| move |source| ProblemError::Core { what, source };
        let mut best = f64::INFINITY;
        let mut last = None;
        for _ in 0..self.repeat.max(1) {
            let mut nmpc = Nmpc::<T, H>::new(params).map_err(core("NMPC parameters"))?;
            if let Some(w) = &self.warm {
                nmpc.set_warm_start(w)
                    .map_err(|_| ProblemError::WarmStart {
                        given: w.len(),
                        horizon: H,
                    })?;
            }
            let start = Instant::now();
            let sol = nmpc
                .solve(&self.pose, self.u, &self.target)
                .map_err(core("NMPC inputs"))?;
            best = best.min(start.elapsed().as_secs_f64() * 1e6);
            last = Some(sol);
        }
        last.map(|sol| (sol, best))
            .ok_or(ProblemError::Invalid("no solve ran"))
    }
}

#[cfg(test)]
mod tests;
