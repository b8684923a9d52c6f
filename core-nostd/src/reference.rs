//! The four-case reference logic of the paper: what the robot should aim for, given
//! which sensors see the person this cycle, always keeping the standoff distance.
//!
//! Two distances: the goal is placed `follow_distance` (2 m) from the person, and the
//! controller's hard constraint keeps `standoff` (1.5 m). Aiming at the constraint
//! itself puts every stop of the person inside it: the prediction keeps the goal
//! moving for a few cycles, and braking and latency do the rest.
//!
//! | sensors this cycle | reference |
//! |---|---|
//! | camera and LiDAR (a fused pair) | position: a point on the robot–person line, `follow_distance` short of the person, facing them |
//! | camera only | bearing: a point ahead along the camera's bearing, `follow_distance` short of the track's range; with no track (no range), turn in place towards the bearing, never translating towards an unranged detection |
//! | LiDAR only (the track's gated cluster) | turn towards it in place (the goal moving with them only while they walk away), backing off to `follow_distance` if closer than the standoff |
//! | neither | follow the track's prediction while it coasts, then hold the pose where the person was lost |

use crate::error::{CoreError, finite};
use crate::frames::{bearing_to, robot_to_world, world_to_robot};
use crate::types::{Point2, Point3, Pose2, wrap_angle};

/// What the sensors delivered about the person this cycle, in the world frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Observation {
    /// An event cluster paired with a LiDAR cluster: the person's position.
    Both {
        /// Person position (world frame, metres).
        person: Point3,
    },
    /// Only the event camera sees a blinking cluster: its bearing, no range.
    CameraOnly {
        /// Bearing from the robot's forward axis, radians, counter-clockwise.
        bearing: f32,
    },
    /// Only the LiDAR sees the person (a reflective cluster the track accepted).
    LidarOnly {
        /// Person position (world frame, metres).
        person: Point3,
    },
    /// Neither sensor sees the person.
    None,
}

/// A LiDAR-only person moving away from the robot at least this fast (m/s) drags the
/// turn-in-place goal along with them; slower, crossing or approaching, it stays put.
pub const WALKING_AWAY_MPS: f32 = 0.3;

/// Which of the four cases produced a reference.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Case {
    /// Both sensors: position reference.
    Both,
    /// Camera only: bearing reference at a point ahead.
    CameraOnly,
    /// LiDAR only: turn towards the person.
    LidarOnly,
    /// Neither: hold position (or follow the coasting track).
    Hold,
}

impl Case {
    /// A short lowercase word for logs and JSON (`both`, `camera_only`, `lidar_only`, `hold`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Both => "both",
            Self::CameraOnly => "camera_only",
            Self::LidarOnly => "lidar_only",
            Self::Hold => "hold",
        }
    }
}

/// Where the person is expected to be over the horizon: constant velocity from now.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PersonPrediction {
    /// Position now (world frame, metres).
    pub position: Point2,
    /// Velocity (world frame, m/s).
    pub velocity: Point2,
}

impl PersonPrediction {
    /// Predicted position `dt` seconds from now.
    pub fn at(&self, dt: f32) -> Point2 {
        self.position + self.velocity.scale(dt)
    }
}

/// The reference handed to the NMPC.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reference {
    /// Which case produced it.
    pub case: Case,
    /// True when the person was not seen this cycle and the track's prediction was used.
    pub predicted: bool,
    /// The pose the robot should reach (world frame).
    pub goal: Pose2,
    /// The goal stays put over the horizon (turning in place towards a person seen by
    /// the LiDAR alone); otherwise the controller may move it with the person.
    pub goal_fixed: bool,
    /// The person's predicted motion, for the standoff constraint; `None` when unknown.
    pub person: Option<PersonPrediction>,
    /// The distance the controller must keep from the person, metres (the goal lies
    /// farther, at the follow distance).
    pub standoff: f32,
}

/// A person estimate from the track, as the reference logic needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PersonEstimate {
    /// Position (world frame).
    pub position: Point2,
    /// Velocity (world frame).
    pub velocity: Point2,
    /// True while the track is predicting without a fresh measurement.
    pub coasting: bool,
    /// Seconds since the track's last position (ranged) measurement: the range is a
    /// prediction for that long, even while camera bearings keep the track on its ray.
    pub unranged_s: f32,
    /// The track's position just after that measurement.
    pub last_ranged: Point2,
}

impl PersonEstimate {
    /// The person's motion for the standoff constraint: the track's prediction, or,
    /// when the range has been a prediction for longer than `after_s`, the last ranged
    /// position at rest (the person may have stopped there; a robot that assumes so
    /// only lags if they walked on).
    pub fn for_standoff(&self, after_s: f32) -> PersonPrediction {
        if self.unranged_s > after_s {
            PersonPrediction {
                position: self.last_ranged,
                velocity: Point2::default(),
            }
        } else {
            PersonPrediction {
                position: self.position,
                velocity: self.velocity,
            }
        }
    }
}

/// Parameters of the reference logic.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceParams {
    /// Distance the controller must keep from the person, metres (default 1.5).
    pub standoff: f32,
    /// Distance from the person at which the goal is placed, metres (default 2.0; at
    /// least `standoff`).
    pub follow_distance: f32,
    /// After this long without a LiDAR range, seconds (default 0.3), the person may
    /// have stopped where last ranged: the standoff is kept from that point, at rest,
    /// rather than from the constant-velocity prediction walking on. It applies while
    /// they are unseen and while only camera bearings arrive (those keep the track on
    /// its ray but do not observe the range).
    pub stop_assumed_after_s: f32,
}

impl Default for ReferenceParams {
    fn default() -> Self {
        Self {
            standoff: 1.5,
            follow_distance: 2.0,
            stop_assumed_after_s: 0.3,
        }
    }
}

impl ReferenceParams {
    /// Checks that the distances are positive and finite, the follow distance no
    /// shorter than the standoff.
    pub fn validate(&self) -> Result<(), CoreError> {
        if finite(self.standoff, "standoff")? <= 0.0 {
            return Err(CoreError::InvalidParameter("standoff"));
        }
        if finite(self.follow_distance, "follow_distance")? < self.standoff {
            return Err(CoreError::InvalidParameter("follow_distance"));
        }
        if finite(self.stop_assumed_after_s, "stop_assumed_after_s")? < 0.0 {
            return Err(CoreError::InvalidParameter("stop_assumed_after_s"));
        }
        Ok(())
    }
}

/// The reference logic, with the one piece of state it needs: the pose latched when
/// the person was lost, so "hold" does not creep with the robot.
#[derive(Debug, Clone)]
pub struct ReferenceLogic {
    params: ReferenceParams,
    hold: Option<Pose2>,
}

/// The point `standoff` short of `person` on the line from `robot` to `person`,
/// facing the person. When the two coincide, the robot keeps its heading and backs
/// off along it.
fn standoff_goal(robot: &Pose2, person: Point2, standoff: f32) -> Pose2 {
    let d = person - robot.position();
    let r = d.norm();
    let (dir, yaw) = if r > 1e-3 {
        (d.scale(1.0 / r), libm::atan2f(d.y, d.x))
    } else {
        let (s, c) = libm::sincosf(robot.yaw);
        (Point2::new(c, s), robot.yaw)
    };
    let p = person - dir.scale(standoff);
    Pose2::new(p.x, p.y, yaw)
}

impl ReferenceLogic {
    /// A reference logic with validated parameters.
    pub fn new(params: ReferenceParams) -> Result<Self, CoreError> {
        params.validate()?;
        Ok(Self { params, hold: None })
    }

    /// The parameters in use.
    pub fn params(&self) -> &ReferenceParams {
        &self.params
    }

    /// Forgets the latched hold pose (it lies in a world frame that may have moved).
    pub fn reset(&mut self) {
        self.hold = None;
    }

    /// Moves the latched hold pose with the world frame: the robot, at `from` before
    /// an odometry jump, is at `to` after it without having moved.
    pub fn reanchor(&mut self, from: &Pose2, to: &Pose2) {
        if let Some(h) = self.hold.as_mut() {
            *h = reanchored_pose(h, from, to);
        }
    }

    /// The reference for this cycle, from the robot pose, this cycle's observation
    /// and the track's estimate of the person (if it has one).
    pub fn update(
        &mut self,
        robot: &Pose2,
        obs: &Observation,
        track: Option<&PersonEstimate>,
    ) -> Result<Reference, CoreError> {
        robot.validate()?;
        let standoff = self.params.standoff;
        let follow = self.params.follow_distance;
        let prediction = |p: Point2| {
            let velocity = track.map(|t| t.velocity).unwrap_or_default();
            PersonPrediction {
                position: p,
                velocity,
            }
        };
        if track.is_some_and(|t| !t.position.is_finite() || !t.velocity.is_finite()) {
            return Err(CoreError::NonFinite("track estimate"));
        }
        let reference = match *obs {
            Observation::Both { person } => {
                check_point(person, "person position")?;
                // The track's filtered position is steadier than one fused pair.
                let p = track
                    .filter(|t| !t.coasting)
                    .map_or(person.xy(), |t| t.position);
                Reference {
                    case: Case::Both,
                    predicted: false,
                    goal: standoff_goal(robot, p, follow),
                    goal_fixed: false,
                    person: Some(prediction(p)),
                    standoff,
                }
            }
            Observation::CameraOnly { bearing } => {
                finite(bearing, "camera bearing")?;
                let heading = wrap_angle(robot.yaw + bearing);
                let (s, c) = libm::sincosf(heading);
                match track {
                    // With a track (kept on the camera's ray by bearing updates) the point
                    // goes to the follow distance short of its range.
                    Some(t) => {
                        let step = (t.position.distance(robot.position()) - follow).max(0.0);
                        Reference {
                            case: Case::CameraOnly,
                            predicted: false,
                            goal: Pose2::new(robot.x + c * step, robot.y + s * step, heading),
                            goal_fixed: false,
                            person: Some(t.for_standoff(self.params.stop_assumed_after_s)),
                            standoff,
                        }
                    }
                    // No range at all: a blinking reflector the LiDAR does not return
                    // may be anything at any distance, so the robot turns in place to
                    // face it and never translates towards it.
                    None => Reference {
                        case: Case::CameraOnly,
                        predicted: false,
                        goal: Pose2::new(robot.x, robot.y, heading),
                        goal_fixed: true,
                        person: None,
                        standoff,
                    },
                }
            }
            Observation::LidarOnly { person } => {
                check_point(person, "person position")?;
                let p = person.xy();
                let yaw = wrap_angle(robot.yaw + bearing_to(p, robot));
                let backing_off = p.distance(robot.position()) < standoff;
                // Walking away, the goal may move with them (the robot follows while it
                // turns); crossing or coming back, it stays put: a goal dragged sideways
                // reverses the robot into the person's path.
                let towards = p - robot.position();
                let walking_away = track.is_some_and(|t| {
                    let r = towards.norm();
                    r > 1e-3 && t.velocity.dot(towards) / r >= WALKING_AWAY_MPS
                });
                let goal = if backing_off {
                    standoff_goal(robot, p, follow)
                } else {
                    Pose2::new(robot.x, robot.y, yaw)
                };
                Reference {
                    case: Case::LidarOnly,
                    predicted: false,
                    goal,
                    goal_fixed: !backing_off && !walking_away,
                    person: Some(prediction(p)),
                    standoff,
                }
            }
            Observation::None => match track {
                // Unranged for long, the person may have stopped where last seen: the
                // standoff is kept from there, at rest, while heading for the prediction.
                Some(t) => Reference {
                    case: Case::Hold,
                    predicted: true,
                    goal: standoff_goal(robot, t.position, follow),
                    goal_fixed: false,
                    person: Some(t.for_standoff(self.params.stop_assumed_after_s)),
                    standoff,
                },
                None => {
                    let hold = *self.hold.get_or_insert(*robot);
                    return Ok(Reference {
                        case: Case::Hold,
                        predicted: false,
                        goal: hold,
                        goal_fixed: true,
                        person: None,
                        standoff,
                    });
                }
            },
        };
        self.hold = None;
        Ok(reference)
    }
}

/// `p` carried along by the rigid motion of the world frame that takes `from` onto
/// `to` (an odometry jump: the robot stayed, its world frame moved).
pub fn reanchored_pose(p: &Pose2, from: &Pose2, to: &Pose2) -> Pose2 {
    let r = world_to_robot(p.position(), from);
    let w = robot_to_world(Point3::new(r.x, r.y, 0.0), to);
    Pose2::new(w.x, w.y, wrap_angle(p.yaw + to.yaw - from.yaw))
}

fn check_point(p: Point3, what: &'static str) -> Result<(), CoreError> {
    if p.x.is_finite() && p.y.is_finite() && p.z.is_finite() {
        Ok(())
    } else {
        Err(CoreError::NonFinite(what))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use core::f32::consts::{FRAC_PI_2, PI};

    fn logic() -> ReferenceLogic {
        ReferenceLogic::new(ReferenceParams::default()).unwrap()
    }

    fn est(x: f32, y: f32) -> PersonEstimate {
        PersonEstimate {
            position: Point2::new(x, y),
            velocity: Point2::new(0.5, 0.0),
            coasting: false,
            unranged_s: 0.0,
            last_ranged: Point2::new(x, y),
        }
    }

    #[test]
    fn both_sensors_give_a_position_reference_at_the_follow_distance() {
        let robot = Pose2::new(0.0, 0.0, 0.0);
        let r = logic()
            .update(
                &robot,
                &Observation::Both {
                    person: Point3::new(4.0, 3.0, 1.2),
                },
                None,
            )
            .unwrap();
        assert_eq!(r.case, Case::Both);
        assert!((r.goal.position().distance(Point2::new(4.0, 3.0)) - 2.0).abs() < 1e-5);
        // The controller's constraint stays at the standoff.
        assert_eq!(r.standoff, 1.5);
        // On the robot–person line, facing the person.
        assert!(
            (r.goal.x - 4.0 * 3.0 / 5.0).abs() < 1e-5 && (r.goal.y - 3.0 * 3.0 / 5.0).abs() < 1e-5
        );
        assert!((r.goal.yaw - libm::atan2f(3.0, 4.0)).abs() < 1e-6);
        assert_eq!(r.person.unwrap().position, Point2::new(4.0, 3.0));
    }

    #[test]
    fn a_person_closer_than_the_standoff_makes_the_robot_back_off() {
        let robot = Pose2::new(0.0, 0.0, 0.0);
        for obs in [
            Observation::Both {
                person: Point3::new(0.5, 0.0, 1.2),
            },
            Observation::LidarOnly {
                person: Point3::new(0.5, 0.0, 1.2),
            },
        ] {
            let r = logic().update(&robot, &obs, None).unwrap();
            assert!((r.goal.x + 1.5).abs() < 1e-5, "{r:?}");
            assert!((r.goal.position().distance(Point2::new(0.5, 0.0)) - 2.0).abs() < 1e-5);
        }
    }

    #[test]
    fn camera_only_gives_a_bearing_reference_short_of_the_known_range() {
        let robot = Pose2::new(1.0, 1.0, FRAC_PI_2);
        let obs = Observation::CameraOnly { bearing: -0.3 };
        let r = logic().update(&robot, &obs, None).unwrap();
        assert_eq!(r.case, Case::CameraOnly);
        assert!((r.goal.yaw - (FRAC_PI_2 - 0.3)).abs() < 1e-6);
        // No range: turn in place to face the bearing, never a step towards it.
        assert_eq!(r.goal.position(), robot.position());
        assert!(
            r.goal_fixed,
            "the goal must not move with an unranged detection"
        );
        assert!(r.person.is_none());
        // The track says the person is 2.2 m away: step only 0.2 m.
        let t = est(1.0, 3.2);
        let r = logic().update(&robot, &obs, Some(&t)).unwrap();
        assert!((r.goal.position().distance(robot.position()) - 0.2).abs() < 1e-5);
        // Far: the point goes to the follow distance short of the track's range.
        let t = est(1.0, 5.5);
        let r = logic().update(&robot, &obs, Some(&t)).unwrap();
        assert!((r.goal.position().distance(robot.position()) - 2.5).abs() < 1e-5);
        // Closer than the follow distance: no step at all.
        let t = est(1.0, 2.8);
        let r = logic().update(&robot, &obs, Some(&t)).unwrap();
        assert!(r.goal.position().distance(robot.position()) < 1e-6);
    }

    #[test]
    fn lidar_only_turns_in_place_even_towards_a_target_behind() {
        let robot = Pose2::new(2.0, 0.0, 0.0);
        let r = logic()
            .update(
                &robot,
                &Observation::LidarOnly {
                    person: Point3::new(-2.0, 0.0, 1.0),
                },
                None,
            )
            .unwrap();
        assert_eq!(r.case, Case::LidarOnly);
        assert_eq!(r.goal.position(), robot.position());
        assert!((r.goal.yaw.abs() - PI).abs() < 1e-5);
        assert!(
            r.goal_fixed,
            "turning in place: the goal does not move with the person"
        );
        // A person walking away drags the goal along (the robot follows while turning);
        // one walking across does not.
        let ahead = Observation::LidarOnly {
            person: Point3::new(5.0, 0.0, 1.0),
        };
        let away = est(5.0, 0.0);
        assert!(
            !logic()
                .update(&robot, &ahead, Some(&away))
                .unwrap()
                .goal_fixed
        );
        let mut across = away;
        across.velocity = Point2::new(0.0, 0.75);
        assert!(
            logic()
                .update(&robot, &ahead, Some(&across))
                .unwrap()
                .goal_fixed
        );
    }

    #[test]
    fn neither_follows_a_coasting_track_then_holds_a_latched_pose() {
        let mut l = logic();
        let robot = Pose2::new(0.0, 0.0, 0.3);
        let mut t = est(5.0, 0.0);
        t.coasting = true;
        let r = l.update(&robot, &Observation::None, Some(&t)).unwrap();
        assert_eq!((r.case, r.predicted), (Case::Hold, true));
        assert!((r.goal.x - 3.0).abs() < 1e-5);
        let r1 = l.update(&robot, &Observation::None, None).unwrap();
        assert_eq!((r1.case, r1.predicted, r1.goal), (Case::Hold, false, robot));
        // The robot drifts; the hold pose stays where the person was lost.
        let r2 = l
            .update(&Pose2::new(0.2, 0.1, 0.4), &Observation::None, None)
            .unwrap();
        assert_eq!(r2.goal, robot);
        // Seeing the person again releases the hold.
        l.update(
            &robot,
            &Observation::LidarOnly {
                person: Point3::new(3.0, 0.0, 1.0),
            },
            None,
        )
        .unwrap();
        let moved = Pose2::new(1.0, 0.0, 0.0);
        assert_eq!(
            l.update(&moved, &Observation::None, None).unwrap().goal,
            moved
        );
    }

    #[test]
    fn a_person_unranged_for_long_is_kept_off_where_last_ranged_at_rest() {
        let mut l = logic();
        let robot = Pose2::new(0.0, 0.0, 0.0);
        // Predicted at x = 5 walking at 0.5 m/s; ranged 0.1 s ago: the prediction stands.
        let mut t = est(5.0, 0.0);
        t.coasting = true;
        t.unranged_s = 0.1;
        t.last_ranged = Point2::new(4.95, 0.0);
        let r = l.update(&robot, &Observation::None, Some(&t)).unwrap();
        let p = r.person.unwrap();
        assert_eq!((p.position, p.velocity), (t.position, t.velocity));
        // Ranged 1 s ago at x = 4.5: kept off there, at rest, whether the person is
        // unseen or seen by the camera alone; the goal still faces the prediction.
        t.unranged_s = 1.0;
        t.last_ranged = Point2::new(4.5, 0.0);
        for obs in [Observation::None, Observation::CameraOnly { bearing: 0.0 }] {
            let r = l.update(&robot, &obs, Some(&t)).unwrap();
            let p = r.person.unwrap();
            assert_eq!((p.position, p.velocity), (t.last_ranged, Point2::default()));
            if obs == Observation::None {
                assert!((r.goal.x - 3.0).abs() < 1e-5);
            }
        }
    }

    /// Whether a reference keeps the standoff from a person at `p` seen by the robot
    /// at `robot`: its goal lies at least the standoff from them, or no closer than the
    /// robot already is (turning in place, backing off, holding).
    fn keeps_standoff(r: &Reference, robot: &Pose2, p: Point2) -> bool {
        let after = r.goal.position().distance(p);
        let before = robot.position().distance(p);
        after >= r.standoff - 1e-4 || after >= before - 1e-4
    }

    #[test]
    fn every_case_keeps_the_standoff() {
        let mut l = logic();
        for k in 0..64 {
            let a = k as f32 * 0.1;
            let robot = Pose2::new(libm::cosf(a), libm::sinf(2.0 * a), a);
            let p = Point3::new(libm::cosf(3.0 * a) * 4.0, libm::sinf(a) * 4.0, 1.0);
            let t = est(p.x, p.y);
            let mut coasting = t;
            coasting.coasting = true;
            let bearing = bearing_to(p.xy(), &robot);
            let cases: [(Observation, Option<&PersonEstimate>); 7] = [
                (Observation::Both { person: p }, None),
                (Observation::Both { person: p }, Some(&t)),
                (Observation::LidarOnly { person: p }, None),
                (Observation::LidarOnly { person: p }, Some(&t)),
                (Observation::CameraOnly { bearing }, Some(&t)),
                // Camera only with no track: the person (or a sign) lies anywhere on
                // the ray, even closer than the standoff; the goal must not move.
                (Observation::CameraOnly { bearing }, None),
                (Observation::None, Some(&coasting)),
            ];
            for (obs, track) in cases {
                let r = l.update(&robot, &obs, track).unwrap();
                assert!(keeps_standoff(&r, &robot, p.xy()), "{obs:?} {r:?}");
                if track.is_none() && matches!(obs, Observation::CameraOnly { .. }) {
                    assert_eq!(r.goal.position(), robot.position(), "{r:?}");
                    // Whatever the range, a person anywhere on the ray is not approached.
                    for d in [0.3, 1.0, 1.6, 3.0] {
                        let (s, c) = libm::sincosf(robot.yaw + bearing);
                        let q = Point2::new(robot.x + c * d, robot.y + s * d);
                        assert!(keeps_standoff(&r, &robot, q), "{d} {r:?}");
                    }
                }
            }
            // Hold: the latched pose, wherever the robot drifts, and never towards them.
            let r0 = l.update(&robot, &Observation::None, None).unwrap();
            assert!(r0.goal_fixed && r0.person.is_none());
            assert!(keeps_standoff(&r0, &robot, p.xy()), "{r0:?}");
            let drifted = Pose2::new(robot.x + 0.1, robot.y, robot.yaw);
            let r1 = l.update(&drifted, &Observation::None, None).unwrap();
            assert_eq!(r1.goal, r0.goal);
        }
    }

    #[test]
    fn non_finite_input_is_rejected_not_propagated() {
        let mut l = logic();
        let robot = Pose2::new(0.0, 0.0, 0.0);
        let nan = Point3::new(f32::NAN, 0.0, 0.0);
        assert_eq!(
            l.update(&robot, &Observation::Both { person: nan }, None),
            Err(CoreError::NonFinite("person position"))
        );
        assert_eq!(
            l.update(
                &robot,
                &Observation::CameraOnly {
                    bearing: f32::INFINITY
                },
                None
            ),
            Err(CoreError::NonFinite("camera bearing"))
        );
        assert_eq!(
            l.update(&Pose2::new(f32::NAN, 0.0, 0.0), &Observation::None, None),
            Err(CoreError::NonFinite("pose x"))
        );
        let bad = est(f32::NAN, 0.0);
        assert_eq!(
            l.update(&robot, &Observation::None, Some(&bad)),
            Err(CoreError::NonFinite("track estimate"))
        );
        assert!(
            ReferenceLogic::new(ReferenceParams {
                standoff: 0.0,
                ..Default::default()
            })
            .is_err()
        );
        assert_eq!(
            ReferenceLogic::new(ReferenceParams {
                follow_distance: 1.2,
                ..Default::default()
            })
            .err(),
            Some(CoreError::InvalidParameter("follow_distance"))
        );
    }
}
