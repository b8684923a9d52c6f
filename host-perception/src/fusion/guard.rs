//! The raw-cloud guard: the last line between the plan and whatever stands in its way.
//!
//! The controller keeps the standoff from the person it tracks; a person it does not
//! track (no vest the camera sees blink, no reflective band the LiDAR picks out, or a
//! track that went to a sign instead) is invisible to it. The guard looks at every
//! LiDAR return, reflective or not, between [`GuardParams::min_height`] and
//! [`GuardParams::max_height`] above the floor, keeps those inside the corridor the
//! planned path sweeps (half the robot's width plus a margin either side of it,
//! extended straight on past the plan's end, behind the robot when it reverses), and
//! clamps the commanded speed so that the robot can stop, after its reaction time, the
//! standoff short of the nearest one:
//!
//! `v ≤ −a·τ + √((a·τ)² + 2·a·(s − standoff))`,
//!
//! with `s` the distance along the path to the return, `a` the braking deceleration and
//! `τ` the reaction time (scan, latency and the wheels' lag). Returns within
//! [`GuardParams::tracked_radius`] of the tracked person are left to the controller,
//! which keeps the standoff from them with their velocity.

use subtrack_core::frames::{SensorRig, robot_to_world};
use subtrack_core::{CoreError, Point2, Point3, Pose2};

/// Parameters of the raw-cloud guard.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GuardParams {
    /// Whether the guard clamps the command (default true).
    pub enabled: bool,
    /// Half the corridor's width: half the robot's width plus a margin, metres
    /// (default 0.5: the 0.5 m wide Pioneer 3AT, 0.25 m of margin either side).
    pub half_width: f32,
    /// Returns lower than this above the floor are ignored (the floor, its bumps),
    /// metres (default 0.3).
    pub min_height: f32,
    /// Returns higher than this are ignored (the roof, lamps), metres (default 2.0).
    pub max_height: f32,
    /// Deceleration the base brakes with, m/s² (default 1.0, under the 1.2 m/s² of
    /// the Pioneer 3AT's speed controllers).
    pub decel: f32,
    /// Time from a scan to the wheels acting on the command derived from it, seconds
    /// (default 0.3: one 0.1 s scan, processing, and the 0.12 s wheel lag).
    pub reaction_s: f32,
    /// Returns this close to the tracked person's position are the controller's
    /// business, metres (default 0.6: a person's body around the vest's centre).
    pub tracked_radius: f32,
    /// A scan older than this no longer guards the command, µs (default 0.5 s).
    pub max_age_us: u64,
}

impl Default for GuardParams {
    fn default() -> Self {
        Self {
            enabled: true,
            half_width: 0.5,
            min_height: 0.3,
            max_height: 2.0,
            decel: 1.0,
            reaction_s: 0.3,
            tracked_radius: 0.6,
            max_age_us: 500_000,
        }
    }
}

impl GuardParams {
    /// Checks that the distances and the deceleration are positive and finite.
    pub fn validate(&self) -> Result<(), CoreError> {
        let positive = |v: f32, what: &'static str| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(CoreError::InvalidParameter(what))
            }
        };
        positive(self.half_width, "guard half_width")?;
        positive(self.decel, "guard decel")?;
        positive(self.max_height - self.min_height, "guard max_height")?;
        if !(self.reaction_s.is_finite() && self.reaction_s >= 0.0) {
            return Err(CoreError::InvalidParameter("guard reaction_s"));
        }
        if !(self.tracked_radius.is_finite() && self.tracked_radius >= 0.0) {
            return Err(CoreError::InvalidParameter("guard tracked_radius"));
        }
        Ok(())
    }

    /// The largest speed from which the robot stops `clearance` metres further on.
    pub fn speed_for(&self, clearance: f32) -> f32 {
        let at = self.decel * self.reaction_s;
        (-at + (at * at + 2.0 * self.decel * clearance.max(0.0)).sqrt()).max(0.0)
    }

    /// How far the guard must look for a robot at `speed`: the standoff plus the
    /// reaction and braking distance, metres.
    pub fn reach(&self, standoff: f32, speed: f32) -> f32 {
        let v = speed.abs();
        standoff + v * self.reaction_s + v * v / (2.0 * self.decel)
    }
}

/// The returns that may stand in the robot's way, from one scan: horizontal points in
/// the robot frame at the scan's time, filled once per scan, their storage reused.
#[derive(Debug, Clone, Default)]
pub struct Obstacles {
    points: Vec<Point2>,
}

impl Obstacles {
    /// The points kept (robot frame).
    pub fn points(&self) -> &[Point2] {
        &self.points
    }

    /// Clears the set.
    pub fn clear(&mut self) {
        self.points.clear();
    }

    /// Adds one return given in the LiDAR frame if it lies in the height band and
    /// within `range` metres (horizontally) of the robot, outside its own footprint.
    pub fn push_lidar(&mut self, rig: &SensorRig, p: &GuardParams, range: f32, xyz: [f32; 3]) {
        if !(xyz[0].is_finite() && xyz[1].is_finite() && xyz[2].is_finite()) {
            return;
        }
        let r = rig.lidar_to_robot(Point3::new(xyz[0], xyz[1], xyz[2]));
        if r.z < p.min_height || r.z > p.max_height {
            return;
        }
        let d2 = r.x * r.x + r.y * r.y;
        // The robot's own body (and returns the sensor makes of it) are not obstacles.
        if d2 > range * range || (r.x.abs() < 0.35 && r.y.abs() < 0.3) {
            return;
        }
        self.points.push(Point2::new(r.x, r.y));
    }
}

/// The fastest any base here drives, m/s: the guard collects returns out to the
/// reach at this speed.
const TOP_SPEED: f32 = 1.5;

/// The guard as the fusion node runs it: the last scan's returns and the pose they
/// were seen from, and the rule applied to every command.
#[derive(Debug, Clone)]
pub struct Guard {
    params: GuardParams,
    obstacles: Obstacles,
    scan: Option<(u64, Pose2)>,
}

impl Guard {
    /// A guard with validated parameters.
    pub fn new(params: GuardParams) -> Result<Self, CoreError> {
        params.validate()?;
        Ok(Self {
            params,
            obstacles: Obstacles::default(),
            scan: None,
        })
    }

    /// Collects the returns of one scan (every point, whatever its reflectivity) that
    /// may matter to a robot keeping `standoff`, into `out` (cleared first).
    pub fn collect(
        &self,
        layout: &crate::lidar::CloudLayout,
        data: &[u8],
        rig: &SensorRig,
        standoff: f32,
        out: &mut Obstacles,
    ) {
        out.clear();
        let range = self.params.reach(standoff, TOP_SPEED) + self.params.half_width + 1.0;
        layout.for_each_point(data, |_, _, b| {
            let xyz = [layout.x.read(b), layout.y.read(b), layout.z.read(b)];
            out.push_lidar(rig, &self.params, range, xyz);
        });
    }

    /// Takes a processed scan's returns, seen from `pose` at `t_us`.
    pub fn take_scan(&mut self, t_us: u64, pose: &Pose2, obstacles: &Obstacles) {
        self.obstacles.points.clone_from(&obstacles.points);
        self.scan = Some((t_us, *pose));
    }

    /// Clamps `control`'s speed against the last scan (if it is recent enough), the
    /// tracked person at `tracked` left to the controller; records what it did.
    pub fn apply(
        &self,
        t_us: u64,
        pose: &Pose2,
        tracked: Option<Point2>,
        standoff: f32,
        mut control: super::ControlOutput,
    ) -> super::ControlOutput {
        let Some((at, scan_pose)) = self.scan else {
            return control;
        };
        if !self.params.enabled || t_us.saturating_sub(at) > self.params.max_age_us {
            return control;
        }
        let (v, outcome) = clamp(
            &self.params,
            standoff,
            &self.obstacles,
            &scan_pose,
            pose,
            &control.path,
            tracked,
            control.command.v,
        );
        control.command.v = v;
        control.guard = Some(outcome);
        control
    }
}

/// What the guard did to one command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GuardOutcome {
    /// Distance along the path to the nearest return in the corridor, metres
    /// (infinite when none lies within reach).
    pub distance: f32,
    /// The largest speed that still stops the standoff short of it, m/s.
    pub limit: f32,
    /// Whether the command was clamped.
    pub clamped: bool,
}

/// The path the robot sweeps: the robot's pose, then the planned poses, then straight
/// on along the last heading (backwards when `reverse`) until `reach` metres.
fn corridor(pose: &Pose2, plan: &[Pose2], reverse: bool, reach: f32) -> Vec<Point2> {
    let mut path = Vec::with_capacity(plan.len() + 2);
    path.push(pose.position());
    let mut length = 0.0;
    for p in plan {
        let q = p.position();
        if let Some(&last) = path.last() {
            length += q.distance(last);
        }
        path.push(q);
    }
    let end = plan.last().unwrap_or(pose);
    let (s, c) = end.yaw.sin_cos();
    let sign = if reverse { -1.0 } else { 1.0 };
    let rest = (reach - length).max(0.0) + 0.5;
    let e = end.position();
    path.push(Point2::new(e.x + sign * c * rest, e.y + sign * s * rest));
    path
}

/// Returns whose place along the path is within this of the robot's centre lie
/// alongside its body (half its 0.5 m length plus margin), metres.
const ALONGSIDE_M: f32 = 0.4;

/// Distance along `path` (from the robot's centre) of the first place where `q` lies
/// within `half_width` of it, if ever, ignoring places alongside the robot.
fn along(path: &[Point2], q: Point2, half_width: f32) -> Option<f32> {
    // The path's closest place to `q`, and how far along it that lies.
    let (mut s0, mut best) = (0.0, (f32::INFINITY, 0.0));
    for w in path.windows(2) {
        let (a, b) = (w[0], w[1]);
        let ab = b - a;
        let len = ab.norm();
        let t = if len > 1e-6 {
            ((q - a).dot(ab) / (len * len)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let lateral = q.distance(a + ab.scale(t));
        if lateral < best.0 {
            best = (lateral, s0 + t * len);
        }
        s0 += len;
    }
    // Alongside or behind the robot's body (another robot beside it, a wall it
    // passes): driving on does not hit it.
    (best.0 <= half_width && best.1 > ALONGSIDE_M).then_some(best.1)
}

/// Clamps `(v, omega)` so that the robot, following `plan` from `pose`, stops the
/// standoff short of every obstacle (robot frame at `scan_pose`) in its corridor,
/// ignoring those within the tracked radius of `tracked`.
#[allow(clippy::too_many_arguments)]
pub fn clamp(
    p: &GuardParams,
    standoff: f32,
    obstacles: &Obstacles,
    scan_pose: &Pose2,
    pose: &Pose2,
    plan: &[Pose2],
    tracked: Option<Point2>,
    v: f32,
) -> (f32, GuardOutcome) {
    let reverse = v < 0.0;
    let reach = p.reach(standoff, v.abs().max(1.5));
    let path = corridor(pose, plan, reverse, reach);
    let mut distance = f32::INFINITY;
    for &o in obstacles.points() {
        let w = robot_to_world(Point3::new(o.x, o.y, 0.0), scan_pose).xy();
        if tracked.is_some_and(|t| t.distance(w) <= p.tracked_radius) {
            continue;
        }
        if w.distance(pose.position()) > reach + p.half_width {
            continue;
        }
        if let Some(s) = along(&path, w, p.half_width) {
            distance = distance.min(s);
        }
    }
    let limit = p.speed_for(distance - standoff);
    let clamped = v.abs() > limit;
    let v = if clamped { limit.copysign(v) } else { v };
    (
        v,
        GuardOutcome {
            distance,
            limit,
            clamped,
        },
    )
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn obstacles_at(points: &[(f32, f32)]) -> Obstacles {
        Obstacles {
            points: points.iter().map(|&(x, y)| Point2::new(x, y)).collect(),
        }
    }

    #[test]
    fn the_speed_limit_stops_the_standoff_short() {
        let p = GuardParams::default();
        // From the limit, reaction then braking covers exactly the clearance.
        for d in [0.1f32, 0.5, 1.0, 3.0] {
            let v = p.speed_for(d);
            let covered = v * p.reaction_s + v * v / (2.0 * p.decel);
            assert!((covered - d).abs() < 1e-4, "{d}: {v} covers {covered}");
        }
        assert_eq!(p.speed_for(-1.0), 0.0);
    }

    #[test]
    fn a_return_in_the_corridor_clamps_one_beside_it_does_not() {
        let p = GuardParams::default();
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let plan: Vec<Pose2> = (1..=10)
            .map(|k| Pose2::new(0.1 * k as f32, 0.0, 0.0))
            .collect();
        let ahead = obstacles_at(&[(2.0, 0.1)]);
        let (v, o) = clamp(&p, 1.5, &ahead, &pose, &pose, &plan, None, 1.2);
        assert!(o.clamped && v < 0.8, "{v} {o:?}");
        // Beside the robot's body (another robot alongside): not in the way.
        let alongside = obstacles_at(&[(0.3, 0.35), (0.0, -0.4)]);
        let (v, o) = clamp(&p, 1.5, &alongside, &pose, &pose, &plan, None, 1.2);
        assert!(!o.clamped && v == 1.2, "{v} {o:?}");
        let beside = obstacles_at(&[(2.0, 0.9)]);
        let (v, o) = clamp(&p, 1.5, &beside, &pose, &pose, &plan, None, 1.2);
        assert!(!o.clamped && v == 1.2, "{v} {o:?}");
        // The tracked person's own returns are left to the controller.
        let (v, _) = clamp(
            &p,
            1.5,
            &ahead,
            &pose,
            &pose,
            &plan,
            Some(Point2::new(2.1, 0.0)),
            1.2,
        );
        assert_eq!(v, 1.2);
        // Reversing: a return behind clamps, one ahead does not.
        let behind = obstacles_at(&[(-1.55, 0.0)]);
        let back: Vec<Pose2> = (1..=10)
            .map(|k| Pose2::new(-0.05 * k as f32, 0.0, 0.0))
            .collect();
        let (v, o) = clamp(&p, 1.5, &behind, &pose, &pose, &back, None, -0.5);
        assert!(o.clamped && v > -0.2 && v <= 0.0, "{v} {o:?}");
        let (v, _) = clamp(&p, 1.5, &ahead, &pose, &pose, &back, None, -0.5);
        assert_eq!(v, -0.5);
    }

    #[test]
    fn a_turning_plan_sweeps_its_own_corridor() {
        let p = GuardParams::default();
        let pose = Pose2::new(0.0, 0.0, 0.0);
        // A plan turning left through a quarter circle of radius 2 m.
        let plan: Vec<Pose2> = (1..=20)
            .map(|k| {
                let a = k as f32 * 0.08;
                Pose2::new(2.0 * a.sin(), 2.0 * (1.0 - a.cos()), a)
            })
            .collect();
        // Straight ahead 2.5 m is off the bend; on the bend at 2.2 m along it is not.
        let straight = obstacles_at(&[(2.5, -0.2)]);
        assert!(
            !clamp(&p, 1.5, &straight, &pose, &pose, &plan, None, 1.0)
                .1
                .clamped
        );
        let a = 1.1f32;
        let on_bend = obstacles_at(&[(2.0 * a.sin(), 2.0 * (1.0 - a.cos()))]);
        assert!(
            clamp(&p, 1.5, &on_bend, &pose, &pose, &plan, None, 1.0)
                .1
                .clamped
        );
    }
}
