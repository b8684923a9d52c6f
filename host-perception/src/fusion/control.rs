//! The controller behind one call: the fusion node hands it the robot pose and the
//! reference and gets back a command and the plan it intends to follow.

use subtrack_core::reference::Reference;
use subtrack_core::{CoreError, Pose2, TimeUs};

/// A velocity command for the differential-drive base.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Command {
    /// Linear speed, m/s (negative: reversing).
    pub v: f32,
    /// Angular speed, rad/s, counter-clockwise.
    pub omega: f32,
}

/// What a controller returns for one cycle.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ControlOutput {
    /// The command to apply now.
    pub command: Command,
    /// The planned poses over the horizon (world frame), for display.
    pub path: Vec<Pose2>,
    /// A short status word (`converged`, `iteration_limit`, …).
    pub status: &'static str,
    /// What the raw-cloud guard found on the path and whether it clamped the speed
    /// (`None` when it did not run: a stop, no recent scan, or the guard off).
    pub guard: Option<super::guard::GuardOutcome>,
    /// The NMPC's figures for this command (`None` when no NMPC solved: a stop, a
    /// pursuit law).
    pub solve: Option<SolveFigures>,
}

/// What one NMPC solve reports, for logs and the replay summary.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveFigures {
    /// SQP iterations performed.
    pub sqp_iterations: u32,
    /// ADMM iterations, summed over the SQP iterations.
    pub qp_iterations: u32,
    /// The plan's objective on the nonlinear model.
    pub cost: f32,
    /// Least planned distance to the person's predicted position, metres (infinite
    /// without a person).
    pub min_distance: f32,
    /// Greatest intrusion into the standoff over the plan, metres.
    pub max_violation: f32,
}

impl ControlOutput {
    /// A zero-velocity command with no plan, and why.
    pub fn stop(status: &'static str) -> Self {
        Self {
            command: Command { v: 0.0, omega: 0.0 },
            path: Vec::new(),
            status,
            guard: None,
            solve: None,
        }
    }

    /// The output for an NMPC solution: its first command, its planned path and status.
    pub fn from_solution<const N: usize>(sol: &subtrack_core::nmpc::Solution<f32, N>) -> Self {
        Self {
            command: Command {
                v: sol.command.v,
                omega: sol.command.omega,
            },
            path: sol
                .states
                .iter()
                .map(|s| Pose2::new(s.x, s.y, subtrack_core::wrap_angle(s.yaw)))
                .collect(),
            status: sol.status.name(),
            guard: None,
            solve: Some(SolveFigures {
                sqp_iterations: sol.sqp_iterations,
                qp_iterations: sol.qp_iterations,
                cost: sol.cost,
                min_distance: sol.min_distance,
                max_violation: sol.max_violation,
            }),
        }
    }
}

/// Anything that turns a reference into a command: the NMPC on the robot and in
/// replay, a simpler law in tests.
pub trait Controller {
    /// One control cycle at time `t_us` from the robot's pose and the reference.
    fn control(
        &mut self,
        t_us: TimeUs,
        pose: &Pose2,
        reference: &Reference,
    ) -> Result<ControlOutput, CoreError>;

    /// Tells the controller which command the vehicle actually applied last (zero
    /// while the node stopped it, the bridge held it or the link was lost; the
    /// clamped one after the raw-cloud guard), so its rate limits continue from what
    /// the wheels do, not from what it asked for. A stateless law ignores it.
    fn set_applied(&mut self, command: Command);
}

impl<C: Controller + ?Sized> Controller for Box<C> {
    fn control(
        &mut self,
        t_us: TimeUs,
        pose: &Pose2,
        reference: &Reference,
    ) -> Result<ControlOutput, CoreError> {
        (**self).control(t_us, pose, reference)
    }

    fn set_applied(&mut self, command: Command) {
        (**self).set_applied(command);
    }
}

/// A pursuit law for tests and for builds without the NMPC: turn towards the goal,
/// drive at a speed proportional to its distance, both bounded; the plan is the
/// command rolled out over `horizon` steps of `dt`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pursuit {
    /// Speed per metre of distance to the goal, 1/s.
    pub k_v: f32,
    /// Turn rate per radian of heading error, 1/s.
    pub k_w: f32,
    /// Largest speed, m/s.
    pub v_max: f32,
    /// Largest turn rate, rad/s.
    pub w_max: f32,
    /// Plan step, s.
    pub dt: f32,
    /// Plan steps.
    pub horizon: usize,
}

impl Default for Pursuit {
    fn default() -> Self {
        Self {
            k_v: 0.8,
            k_w: 1.5,
            v_max: 1.2,
            w_max: 1.5,
            dt: 0.05,
            horizon: 40,
        }
    }
}

impl Controller for Pursuit {
    fn control(
        &mut self,
        _t_us: TimeUs,
        pose: &Pose2,
        reference: &Reference,
    ) -> Result<ControlOutput, CoreError> {
        pose.validate()?;
        reference.goal.validate()?;
        let d = reference.goal.position() - pose.position();
        let dist = d.norm();
        let heading = if dist > 0.05 {
            d.y.atan2(d.x)
        } else {
            reference.goal.yaw
        };
        let err = subtrack_core::wrap_angle(heading - pose.yaw);
        let omega = (self.k_w * err).clamp(-self.w_max, self.w_max);
        let v = (self.k_v * dist * err.cos().max(0.0)).clamp(0.0, self.v_max);
        let mut p = *pose;
        let mut path = Vec::with_capacity(self.horizon);
        for _ in 0..self.horizon {
            let (s, c) = p.yaw.sin_cos();
            p = Pose2::new(
                p.x + v * c * self.dt,
                p.y + v * s * self.dt,
                subtrack_core::wrap_angle(p.yaw + omega * self.dt),
            );
            path.push(p);
        }
        Ok(ControlOutput {
            command: Command { v, omega },
            path,
            status: "pursuit",
            guard: None,
            solve: None,
        })
    }

    fn set_applied(&mut self, _command: Command) {}
}

/// The core's NMPC behind [`Controller`]: it keeps the previous command for the
/// rate limits and the warm start, and reports the solver's status.
#[derive(Debug, Clone)]
pub struct NmpcController {
    nmpc: subtrack_core::nmpc::Nmpc<f32>,
    u_prev: subtrack_core::nmpc::Twist<f32>,
}

impl NmpcController {
    /// A controller with validated parameters (the workspace is allocated here, once).
    pub fn new(params: subtrack_core::nmpc::NmpcParams) -> Result<Self, CoreError> {
        Ok(Self {
            nmpc: subtrack_core::nmpc::Nmpc::new(params)?,
            u_prev: subtrack_core::nmpc::Twist::default(),
        })
    }

    /// The parameters in use.
    pub fn params(&self) -> &subtrack_core::nmpc::NmpcParams {
        self.nmpc.params()
    }
}

impl Controller for NmpcController {
    fn control(
        &mut self,
        _t_us: TimeUs,
        pose: &Pose2,
        reference: &Reference,
    ) -> Result<ControlOutput, CoreError> {
        let sol = self.nmpc.solve(
            pose,
            self.u_prev,
            &subtrack_core::nmpc::Target::from(reference),
        )?;
        self.u_prev = sol.command;
        Ok(ControlOutput::from_solution(&sol))
    }

    fn set_applied(&mut self, command: Command) {
        self.u_prev = subtrack_core::nmpc::Twist {
            v: command.v,
            omega: command.omega,
        };
    }
}
