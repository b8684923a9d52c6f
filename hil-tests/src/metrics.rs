//! Per-run metrics: how far the robot drove, how close it came, how well it kept its
//! distance, how often and how precisely the pipeline found the person, and what the
//! run cost. Deterministic figures are separate from wall-clock timings so that two
//! runs with the same seed can be compared exactly.

use crate::geom::V2;
use crate::world::Section;
use serde::Serialize;
use std::collections::BTreeMap;

/// One vehicle-rate sample of the truth (100 Hz).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TruthSample {
    /// Simulation time, seconds.
    pub t: f64,
    /// Robot position.
    pub robot: V2,
    /// Robot heading.
    pub robot_yaw: f64,
    /// Person position (body axis).
    pub person: V2,
    /// Person velocity.
    pub person_vel: V2,
    /// Robot speed (true), m/s.
    pub robot_v: f64,
    /// The lighting section the person is in.
    pub section: Section,
}

/// One fusion cycle as scored against the truth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CycleSample {
    /// Cycle time, seconds.
    pub t: f64,
    /// Whether the cycle had a LiDAR scan.
    pub have_scan: bool,
    /// Whether the person was in the camera's view and line of sight (and in range).
    pub visible: bool,
    /// The person's section.
    pub section: Section,
    /// True centroid of the vest's bands (world).
    pub truth: V2,
    /// The pipeline's target, mapped from the odometry frame to the world with the
    /// true pose (so odometry drift does not count as perception error).
    pub estimate: Option<V2>,
    /// Whether both sensors located it.
    pub fused: bool,
    /// The command was finite.
    pub command_finite: bool,
    /// The pipeline's odometry was stale: it withheld detections on purpose (not
    /// counted in the recall, counted in [`Metrics::pose_stale_cycles`]).
    pub pose_stale: bool,
}

/// Detections and visible cycles in one section.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Recall {
    /// Scan cycles in which the person was visible.
    pub visible: u64,
    /// Of those, cycles with a target within the match radius.
    pub detected: u64,
    /// detected / visible (1 when nothing was visible).
    pub recall: f64,
}

/// The deterministic metrics of a run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Metrics {
    /// Scenario name.
    pub scenario: String,
    /// Seed.
    pub seed: u64,
    /// Simulated seconds.
    pub sim_s: f64,
    /// Distance the person walked, metres.
    pub person_distance_m: f64,
    /// Distance the robot drove, metres.
    pub robot_distance_m: f64,
    /// Smallest robot–person distance (centre to centre), metres.
    pub min_distance_m: f64,
    /// Time below the standoff while the person moved slower than the robot can back
    /// away (a violation), seconds.
    pub standoff_violation_s: f64,
    /// Time below the standoff while the person approached faster than the robot's
    /// reverse limit (not the controller's fault; reported), seconds.
    pub outrun_s: f64,
    /// Smallest distance while the person approached faster than the robot can back
    /// away, metres (infinite when never outrun).
    pub min_distance_outrun_m: f64,
    /// Smallest distance at every other time, when keeping the standoff was the
    /// robot's job, metres (infinite when always outrun).
    pub min_distance_admissible_m: f64,
    /// RMS of (distance − following distance) while the person walks, metres.
    pub following_rms_m: f64,
    /// Mean robot–person distance while the person walks, metres.
    pub following_mean_m: f64,
    /// Recall per lighting section (key: section).
    pub recall: BTreeMap<String, Recall>,
    /// Overall recall.
    pub recall_all: Recall,
    /// RMS horizontal error of matched targets against the bands' true centroid, metres.
    pub target_rmse_m: f64,
    /// Cycles with a target farther than the false-target radius from the person.
    pub false_targets: u64,
    /// When the first false targets happened (simulated seconds, at most
    /// [`FALSE_TIMES_KEPT`]), to find them in the log.
    pub false_target_times_s: Vec<f64>,
    /// Fusion cycles.
    pub cycles: u64,
    /// Cycles with stale odometry, in which the pipeline located nobody on purpose.
    pub pose_stale_cycles: u64,
    /// Cycles where both sensors located the person.
    pub fused_cycles: u64,
    /// Non-finite commands out of the controller.
    pub nan_commands: u64,
    /// MAVLink datagrams dropped by the simulated link.
    pub mavlink_dropped: u64,
    /// Time the vehicle was commanded by offboard setpoints, seconds.
    pub offboard_s: f64,
    /// Closest approach of the robot to a wall, metres.
    pub min_wall_clearance_m: f64,
}

/// Wall-clock cost of a run (not deterministic).
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct Timing {
    /// Seconds per stage.
    pub stages_s: BTreeMap<String, f64>,
    /// Total wall time, seconds.
    pub wall_s: f64,
    /// Simulated seconds per wall second.
    pub real_time_factor: f64,
}

/// Radius within which a target counts as the person, metres.
pub const MATCH_RADIUS_M: f64 = 0.5;
/// Radius beyond which a target counts as false, metres.
pub const FALSE_RADIUS_M: f64 = 1.0;
/// How many false-target times [`Metrics::false_target_times_s`] keeps.
pub const FALSE_TIMES_KEPT: usize = 20;

/// Inputs to [`compute`] besides the samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MetricParams {
    /// Standoff (safety) distance, metres.
    pub standoff: f64,
    /// The distance the robot is told to follow at, metres.
    pub follow: f64,
    /// The robot's fastest reverse speed (magnitude), m/s.
    pub reverse_speed: f64,
    /// Samples before this time are not scored for following (start-up), seconds.
    pub warmup_s: f64,
}

/// Computes the metrics of a run from its samples.
pub fn compute(
    scenario: &str,
    seed: u64,
    truth: &[TruthSample],
    cycles: &[CycleSample],
    p: &MetricParams,
) -> Metrics {
    let mut robot_d = 0.0;
    let mut person_d = 0.0;
    let mut min_d = f64::INFINITY;
    let mut min_out = f64::INFINITY;
    let mut min_adm = f64::INFINITY;
    let (mut viol, mut outrun) = (0.0, 0.0);
    let (mut fe2, mut fsum, mut fn_) = (0.0, 0.0, 0u64);
    for w in truth.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        let dt = b.t - a.t;
        robot_d += a.robot.dist(b.robot);
        person_d += a.person.dist(b.person);
        let d = b.robot.dist(b.person);
        min_d = min_d.min(d);
        // The person's speed towards the robot.
        let towards = (b.robot - b.person).unit().dot(b.person_vel);
        let outran = towards > p.reverse_speed;
        if outran {
            min_out = min_out.min(d);
        } else {
            min_adm = min_adm.min(d);
        }
        if d < p.standoff {
            if outran {
                outrun += dt;
            } else {
                viol += dt;
            }
        }
        if b.t >= p.warmup_s && b.person_vel.norm() > 0.1 {
            fe2 += (d - p.follow).powi(2);
            fsum += d;
            fn_ += 1;
        }
    }
    let mut recall: BTreeMap<String, Recall> = BTreeMap::new();
    for s in Section::ALL {
        recall.insert(s.key().to_string(), Recall::default());
    }
    let mut all = Recall::default();
    let (mut e2, mut ne) = (0.0, 0u64);
    let mut false_targets = 0;
    let mut pose_stale_cycles = 0;
    let mut false_target_times_s = Vec::new();
    let mut nan = 0;
    let mut fused = 0;
    for c in cycles {
        if !c.command_finite {
            nan += 1;
        }
        if c.fused {
            fused += 1;
        }
        let err = c.estimate.map(|e| e.dist(c.truth));
        if err.is_some_and(|e| e > FALSE_RADIUS_M) {
            false_targets += 1;
            if false_target_times_s.len() < FALSE_TIMES_KEPT {
                false_target_times_s.push(c.t);
            }
        }
        if let Some(e) = err
            && e <= MATCH_RADIUS_M
        {
            e2 += e * e;
            ne += 1;
        }
        if c.pose_stale {
            pose_stale_cycles += 1;
        }
        if c.have_scan && c.visible && !c.pose_stale {
            let hit = err.is_some_and(|e| e <= MATCH_RADIUS_M);
            for r in [
                recall.entry(c.section.key().to_string()).or_default(),
                &mut all,
            ] {
                r.visible += 1;
                r.detected += u64::from(hit);
            }
        }
    }
    for r in recall.values_mut().chain([&mut all]) {
        r.recall = if r.visible > 0 {
            r.detected as f64 / r.visible as f64
        } else {
            1.0
        };
    }
    let rms = |s: f64, n: u64| if n > 0 { (s / n as f64).sqrt() } else { 0.0 };
    Metrics {
        scenario: scenario.to_string(),
        seed,
        sim_s: truth.last().map_or(0.0, |s| s.t),
        person_distance_m: person_d,
        robot_distance_m: robot_d,
        min_distance_m: min_d,
        standoff_violation_s: viol,
        outrun_s: outrun,
        min_distance_outrun_m: min_out,
        min_distance_admissible_m: min_adm,
        following_rms_m: rms(fe2, fn_),
        following_mean_m: if fn_ > 0 { fsum / fn_ as f64 } else { 0.0 },
        recall,
        recall_all: all,
        target_rmse_m: rms(e2, ne),
        false_targets,
        false_target_times_s,
        cycles: cycles.len() as u64,
        pose_stale_cycles,
        fused_cycles: fused,
        nan_commands: nan,
        mavlink_dropped: 0,
        offboard_s: 0.0,
        min_wall_clearance_m: f64::INFINITY,
    }
}

impl Metrics {
    /// The metrics as a plain-text table, one figure a line.
    pub fn table(&self, timing: Option<&Timing>) -> String {
        let mut s = String::new();
        let mut row = |k: &str, v: String| s.push_str(&format!("  {k:<34} {v}\n"));
        row(
            "scenario",
            format!("{} (seed {})", self.scenario, self.seed),
        );
        row("simulated", format!("{:.1} s", self.sim_s));
        row("person walked", format!("{:.1} m", self.person_distance_m));
        row("robot drove", format!("{:.1} m", self.robot_distance_m));
        row(
            "min robot-person distance",
            format!("{:.2} m", self.min_distance_m),
        );
        row(
            "standoff violations",
            format!("{:.2} s", self.standoff_violation_s),
        );
        if self.outrun_s > 0.0 || self.min_distance_outrun_m.is_finite() {
            row(
                "person outran the robot's bounds",
                format!(
                    "{:.2} s below standoff, min {:.2} m",
                    self.outrun_s, self.min_distance_outrun_m
                ),
            );
        }
        row(
            "following distance",
            format!(
                "mean {:.2} m, RMS error {:.2} m",
                self.following_mean_m, self.following_rms_m
            ),
        );
        for sct in Section::ALL {
            if let Some(r) = self.recall.get(sct.key())
                && r.visible > 0
            {
                row(
                    &format!("recall {}", sct.label()),
                    format!("{:.1} % ({}/{})", 100.0 * r.recall, r.detected, r.visible),
                );
            }
        }
        row(
            "recall overall",
            format!(
                "{:.1} % ({}/{})",
                100.0 * self.recall_all.recall,
                self.recall_all.detected,
                self.recall_all.visible
            ),
        );
        row(
            "target RMSE vs bands' centroid",
            format!("{:.3} m", self.target_rmse_m),
        );
        match (
            self.false_target_times_s.first(),
            self.false_target_times_s.last(),
        ) {
            (Some(a), Some(b)) => row(
                "false targets",
                format!(
                    "{} (first at {a:.1} s; the {}th at {b:.1} s)",
                    self.false_targets,
                    self.false_target_times_s.len()
                ),
            ),
            _ => row("false targets", format!("{}", self.false_targets)),
        }
        row(
            "fusion cycles (fused)",
            format!("{} ({})", self.cycles, self.fused_cycles),
        );
        if self.pose_stale_cycles > 0 {
            row(
                "cycles with stale odometry",
                format!("{} (no detection, stop)", self.pose_stale_cycles),
            );
        }
        row("NaN commands", format!("{}", self.nan_commands));
        row(
            "MAVLink datagrams dropped",
            format!("{}", self.mavlink_dropped),
        );
        row("offboard time", format!("{:.1} s", self.offboard_s));
        row(
            "min wall clearance",
            format!("{:.2} m", self.min_wall_clearance_m),
        );
        if let Some(t) = timing {
            for (k, v) in &t.stages_s {
                row(&format!("time: {k}"), format!("{v:.2} s"));
            }
            row(
                "wall time (real-time factor)",
                format!("{:.2} s ({:.1}x)", t.wall_s, t.real_time_factor),
            );
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ts(t: f64, robot: V2, person: V2, vel: V2) -> TruthSample {
        TruthSample {
            t,
            robot,
            robot_yaw: 0.0,
            person,
            person_vel: vel,
            robot_v: 0.0,
            section: Section::Roundel,
        }
    }

    #[test]
    fn violations_and_outrun_are_told_apart() {
        let p = MetricParams {
            standoff: 1.5,
            follow: 1.5,
            reverse_speed: 0.7,
            warmup_s: 0.0,
        };
        let slow = V2::new(-0.5, 0.0);
        let fast = V2::new(-2.0, 0.0);
        let truth = vec![
            ts(0.0, V2::new(0.0, 0.0), V2::new(2.0, 0.0), slow),
            ts(0.1, V2::new(0.0, 0.0), V2::new(1.4, 0.0), slow),
            ts(0.2, V2::new(0.0, 0.0), V2::new(1.2, 0.0), fast),
            ts(0.3, V2::new(0.0, 0.0), V2::new(1.0, 0.0), fast),
        ];
        let m = compute("t", 1, &truth, &[], &p);
        assert!((m.standoff_violation_s - 0.1).abs() < 1e-9);
        assert!((m.outrun_s - 0.2).abs() < 1e-9);
        assert!((m.min_distance_m - 1.0).abs() < 1e-9);
        assert!((m.min_distance_outrun_m - 1.0).abs() < 1e-9);
        // Outrun once does not excuse the other samples: 1.4 m while admissible.
        assert!((m.min_distance_admissible_m - 1.4).abs() < 1e-9);
        assert!((m.robot_distance_m).abs() < 1e-9);
        assert!((m.person_distance_m - 1.0).abs() < 1e-9);
    }

    #[test]
    fn recall_rmse_and_false_targets() {
        let c = |est: Option<V2>, visible: bool, s: Section| CycleSample {
            t: 0.0,
            have_scan: true,
            visible,
            section: s,
            truth: V2::new(0.0, 0.0),
            estimate: est,
            fused: est.is_some(),
            command_finite: true,
            pose_stale: false,
        };
        let blind = CycleSample {
            t: 2.0,
            pose_stale: true,
            ..c(None, true, Section::Entrance)
        };
        let cycles = vec![
            c(Some(V2::new(0.3, 0.0)), true, Section::Entrance),
            c(None, true, Section::Entrance),
            c(Some(V2::new(0.1, 0.0)), true, Section::Roundel),
            CycleSample {
                t: 1.5,
                ..c(Some(V2::new(5.0, 0.0)), false, Section::Roundel)
            },
            blind,
        ];
        let p = MetricParams {
            standoff: 1.5,
            follow: 1.5,
            reverse_speed: 0.7,
            warmup_s: 0.0,
        };
        let m = compute("t", 1, &[], &cycles, &p);
        assert_eq!(m.recall["entrance"].visible, 2);
        assert_eq!(m.recall["entrance"].detected, 1);
        assert!((m.recall["roundel"].recall - 1.0).abs() < 1e-12);
        assert_eq!(m.false_targets, 1);
        assert_eq!(m.false_target_times_s, [1.5]);
        // A cycle blind on purpose (stale odometry) is counted apart, not as a miss.
        assert_eq!(m.pose_stale_cycles, 1);
        assert!((m.target_rmse_m - (0.05f64).sqrt()).abs() < 1e-9);
        assert!(m.table(None).contains("false targets"));
    }
}
