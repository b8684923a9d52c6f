//! One control cycle after perception, in one place: centroids and a pose in, a
//! bounded velocity command out. Pairing → world frame → track → four-case reference →
//! NMPC. The fusion node on the robot computer, the simulator and the firmware image
//! all call [`Follower::step`], so the logic after the centroids has one code path.
//!
//! How the observation is chosen each cycle:
//! 1. Event and LiDAR centroids are paired by bearing (gated). Each pair is a candidate
//!    person position in the world frame.
//! 2. With a live track, the pair closest to its prediction within the gate is the
//!    person (`Both`); failing that, the unpaired LiDAR centroid closest to it
//!    (`LidarOnly`); failing that, the unpaired event centroid whose bearing is closest
//!    to the track's, within `camera_gate` (`CameraOnly`).
//! 3. Without a track, the pair nearest the forward axis starts one (a person to follow
//!    is one whose vest blinks at our scan rate *and* returns our beams); failing that,
//!    the event centroid nearest the forward axis gives a bearing reference.
//! 4. Otherwise nothing is seen: the reference logic follows the coasting track, then holds.

use crate::error::{CoreError, finite};
use crate::frames::{SensorRig, bearing_to};
use crate::nmpc::{Nmpc, NmpcParams, Solution, Target, Twist};
use crate::pairing::{CAPACITY, Pairer, Pairing};
use crate::reference::{Observation, Reference, ReferenceLogic, ReferenceParams};
use crate::track::{Track, TrackParams, UpdateOutcome};
use crate::types::{ImageCentroid, LidarCentroid, Point3, Pose2, TimeUs, wrap_angle};
use heapless::Vec;

/// Parameters of the follower: the rig, the gates, and each stage's parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FollowParams {
    /// Where the sensors sit.
    pub rig: SensorRig,
    /// Largest bearing difference of an event–LiDAR pair, radians.
    pub pairing_gate: f32,
    /// Largest bearing difference between a camera-only centroid and the track, radians.
    pub camera_gate: f32,
    /// The track's parameters.
    pub track: TrackParams,
    /// The reference logic's parameters.
    pub reference: ReferenceParams,
    /// The controller's parameters.
    pub nmpc: NmpcParams,
}

/// What one cycle decided, for logs, the bridge and the tests.
#[derive(Debug, Clone)]
pub struct FollowOutput<const N: usize> {
    /// The pairing of this cycle's centroids.
    pub pairing: Pairing,
    /// The observation handed to the reference logic.
    pub observation: Observation,
    /// Index of the LiDAR centroid taken for the person, if any.
    pub target_lidar: Option<usize>,
    /// Index of the event centroid taken for the person, if any.
    pub target_event: Option<usize>,
    /// The fused person position in the world frame, when a LiDAR centroid was used.
    pub target_world: Option<Point3>,
    /// The reference of this cycle.
    pub reference: Reference,
    /// The controller's solution; its `command` is what to send.
    pub solution: Solution<f32, N>,
}

/// The follower: every stage's state, made once.
#[derive(Debug, Clone)]
pub struct Follower<const N: usize> {
    params: FollowParams,
    pairer: Pairer,
    track: Track,
    logic: ReferenceLogic,
    nmpc: Nmpc<f32, N>,
    last_command: Twist<f32>,
    last_t: Option<TimeUs>,
}

impl<const N: usize> Follower<N> {
    /// A follower with validated parameters.
    pub fn new(params: FollowParams) -> Result<Self, CoreError> {
        params.rig.validate()?;
        if params.pairing_gate.is_nan() || params.pairing_gate <= 0.0 {
            return Err(CoreError::InvalidParameter("pairing_gate"));
        }
        if params.camera_gate.is_nan() || params.camera_gate <= 0.0 {
            return Err(CoreError::InvalidParameter("camera_gate"));
        }
        Ok(Self {
            params,
            pairer: Pairer::new(),
            track: Track::new(params.track)?,
            logic: ReferenceLogic::new(params.reference)?,
            nmpc: Nmpc::new(params.nmpc)?,
            last_command: Twist::default(),
            last_t: None,
        })
    }

    /// The parameters in use.
    pub fn params(&self) -> &FollowParams {
        &self.params
    }

    /// The person's track.
    pub fn track(&self) -> &Track {
        &self.track
    }

    /// Forgets the person and the warm start (e.g. after an odometry jump).
    pub fn reset(&mut self) {
        self.track.clear();
        self.nmpc.reset();
    }

    /// The command applied in the previous cycle (the NMPC's rate limits start from it).
    pub fn last_command(&self) -> Twist<f32> {
        self.last_command
    }

    /// Tells the follower which command the vehicle actually applied last (e.g. zero
    /// while the bridge held the robot), so the rate limits start from the truth.
    pub fn set_applied_command(&mut self, command: Twist<f32>) {
        self.last_command = command;
    }

    /// One cycle at time `t_us`, with the robot's pose and this window's centroids.
    pub fn step(
        &mut self,
        t_us: TimeUs,
        pose: &Pose2,
        events: &[ImageCentroid],
        lidar: &[LidarCentroid],
    ) -> Result<FollowOutput<N>, CoreError> {
        pose.validate()?;
        if self.last_t.is_some_and(|t| t_us < t) {
            return Err(CoreError::TimeWentBackwards("follower step"));
        }
        if events.len() > CAPACITY {
            return Err(CoreError::CapacityExceeded {
                what: "event centroids",
                capacity: CAPACITY,
            });
        }
        if lidar.len() > CAPACITY {
            return Err(CoreError::CapacityExceeded {
                what: "lidar centroids",
                capacity: CAPACITY,
            });
        }
        let rig = self.params.rig;
        let mut eb: Vec<f32, CAPACITY> = Vec::new();
        for e in events {
            let _ = eb.push(rig.image_bearing(e)?);
        }
        let mut lb: Vec<f32, CAPACITY> = Vec::new();
        let mut world: Vec<Point3, CAPACITY> = Vec::new();
        for l in lidar {
            let _ = lb.push(rig.lidar_bearing_from_camera(l)?);
            let _ = world.push(rig.lidar_to_world(l, pose)?);
        }
        let pairing = self
            .pairer
            .pair_bearings(&eb, &lb, self.params.pairing_gate)?;
        self.track.predict(t_us)?;
        self.last_t = Some(t_us);

        let mut paired: Vec<Point3, CAPACITY> = Vec::new();
        for p in &pairing.pairs {
            let _ = paired.push(world[p.lidar]);
        }
        let mut observation = Observation::None;
        let (mut target_lidar, mut target_event) = (None, None);
        if let Some(pos) = self.track.position() {
            if let Some(k) = self.track.select(&paired) {
                let pair = pairing.pairs[k];
                if let UpdateOutcome::Accepted { .. } =
                    self.track.update(t_us, world[pair.lidar])?
                {
                    observation = Observation::Both {
                        person: world[pair.lidar],
                    };
                    (target_lidar, target_event) = (Some(pair.lidar), Some(pair.event));
                }
            }
            if target_lidar.is_none() {
                let unpaired = |j: &usize| pairing.event_for(*j).is_none();
                let mut lone: Vec<Point3, CAPACITY> = Vec::new();
                let mut lone_idx: Vec<usize, CAPACITY> = Vec::new();
                for j in (0..lidar.len()).filter(unpaired) {
                    let _ = lone.push(world[j]);
                    let _ = lone_idx.push(j);
                }
                if let Some(k) = self.track.select(&lone) {
                    let j = lone_idx[k];
                    if let UpdateOutcome::Accepted { .. } = self.track.update(t_us, world[j])? {
                        observation = Observation::LidarOnly { person: world[j] };
                        target_lidar = Some(j);
                    }
                }
            }
            if target_lidar.is_none() {
                let predicted = bearing_to(pos.xy(), pose);
                if let Some(i) = nearest_bearing(&eb, predicted, |i| pairing.lidar_for(i).is_none())
                    && bearing_gap(eb[i], predicted) <= self.params.camera_gate
                {
                    observation = Observation::CameraOnly { bearing: eb[i] };
                    target_event = Some(i);
                }
            }
        } else if let Some(k) = nearest_bearing_of_pairs(&pairing, &eb) {
            let pair = pairing.pairs[k];
            self.track.update(t_us, world[pair.lidar])?;
            observation = Observation::Both {
                person: world[pair.lidar],
            };
            (target_lidar, target_event) = (Some(pair.lidar), Some(pair.event));
        } else if let Some(i) = nearest_bearing(&eb, 0.0, |_| true) {
            observation = Observation::CameraOnly { bearing: eb[i] };
            target_event = Some(i);
        }

        let estimate = self.track.estimate();
        let reference = self.logic.update(pose, &observation, estimate.as_ref())?;
        let solution = self
            .nmpc
            .solve(pose, self.last_command, &Target::from(&reference))?;
        self.last_command = solution.command;
        let target_world = target_lidar.map(|j| world[j]);
        Ok(FollowOutput {
            pairing,
            observation,
            target_lidar,
            target_event,
            target_world,
            reference,
            solution,
        })
    }
}

fn bearing_gap(a: f32, b: f32) -> f32 {
    wrap_angle(a - b).abs()
}

/// Index of the bearing closest to `to` among those `keep` admits.
fn nearest_bearing(bearings: &[f32], to: f32, keep: impl Fn(usize) -> bool) -> Option<usize> {
    let mut best: Option<(usize, f32)> = None;
    for (i, &b) in bearings.iter().enumerate() {
        let gap = bearing_gap(b, to);
        if keep(i) && best.is_none_or(|(_, g)| gap < g) {
            best = Some((i, gap));
        }
    }
    best.map(|(i, _)| i)
}

/// Index (into the pairs) of the pair whose event bearing is nearest the forward axis.
fn nearest_bearing_of_pairs(pairing: &Pairing, eb: &[f32]) -> Option<usize> {
    let mut best: Option<(usize, f32)> = None;
    for (k, p) in pairing.pairs.iter().enumerate() {
        let gap = bearing_gap(eb[p.event], 0.0);
        if best.is_none_or(|(_, g)| gap < g) {
            best = Some((k, gap));
        }
    }
    best.map(|(k, _)| k)
}

/// Checks a command before it leaves the core: finite and within the bounds.
pub fn admissible(cmd: &Twist<f32>, p: &NmpcParams) -> bool {
    finite(cmd.v, "v").is_ok()
        && finite(cmd.omega, "omega").is_ok()
        && cmd.v >= p.v_min - 1e-6
        && cmd.v <= p.v_max + 1e-6
        && cmd.omega.abs() <= p.omega_max + 1e-6
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::frames::{CameraMount, Intrinsics, LidarMount, world_to_robot};
    use crate::reference::Case;

    const H: usize = 20;

    fn params() -> FollowParams {
        FollowParams {
            rig: SensorRig {
                intrinsics: Intrinsics {
                    fx: 1000.0,
                    fy: 1000.0,
                    cx: 640.0,
                    cy: 360.0,
                    width: 1280,
                    height: 720,
                },
                camera: CameraMount {
                    translation: Point3::new(0.0, 0.0, -0.08),
                    yaw: 0.0,
                },
                lidar: LidarMount {
                    translation: Point3::new(0.0, 0.0, 0.5),
                    yaw: 0.0,
                },
            },
            pairing_gate: 5f32.to_radians(),
            camera_gate: 10f32.to_radians(),
            track: TrackParams::default(),
            reference: ReferenceParams::default(),
            nmpc: NmpcParams::default(),
        }
    }

    /// What the two sensors report for a reflector at world point `p`.
    fn see(p: &FollowParams, pose: &Pose2, w: Point3) -> (ImageCentroid, LidarCentroid) {
        let r = world_to_robot(w.xy(), pose);
        let l = LidarCentroid {
            x: r.x,
            y: r.y,
            z: w.z - 0.5,
            points: 20,
        };
        let cam = p.rig.camera_origin_in_robot();
        let b = libm::atan2f(r.y - cam.y, r.x - cam.x);
        let u = p.rig.intrinsics.cx - p.rig.intrinsics.fx * libm::tanf(b);
        (
            ImageCentroid {
                u,
                v: 300.0,
                freq_hz: 10.0,
                pixels: 30,
                events: 200,
            },
            l,
        )
    }

    #[test]
    fn a_person_seen_by_both_sensors_is_followed_at_the_standoff() {
        let p = params();
        let mut f = Follower::<H>::new(p).unwrap();
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let person = Point3::new(4.0, 0.5, 1.2);
        let (e, l) = see(&p, &pose, person);
        let out = f.step(0, &pose, &[e], &[l]).unwrap();
        assert_eq!(out.reference.case, Case::Both);
        let w = out.target_world.unwrap();
        assert!(w.xy().distance(person.xy()) < 1e-4);
        assert!((out.reference.goal.position().distance(person.xy()) - 1.5).abs() < 1e-3);
        assert!(
            out.solution.command.v > 0.0,
            "drives towards the person: {:?}",
            out.solution.command
        );
        assert!(admissible(&out.solution.command, &p.nmpc));
    }

    #[test]
    fn a_sign_does_not_steal_the_track() {
        let p = params();
        let mut f = Follower::<H>::new(p).unwrap();
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let sign = Point3::new(6.0, -2.5, 1.8);
        for k in 0..10u64 {
            let person = Point3::new(4.0 + 0.075 * k as f32, 0.5, 1.2);
            let (pe, pl) = see(&p, &pose, person);
            let (se, sl) = see(&p, &pose, sign);
            // The sign's clusters come first, and the person walks away from it.
            let out = f.step(k * 100_000, &pose, &[se, pe], &[sl, pl]).unwrap();
            if k == 0 {
                // Without a track, the pair nearest the forward axis starts it.
                assert_eq!(out.target_lidar, Some(1));
            }
            assert_eq!(out.target_lidar, Some(1), "cycle {k}");
            assert_eq!(out.reference.case, Case::Both);
        }
    }

    #[test]
    fn each_sensor_alone_gives_its_case() {
        let p = params();
        let mut f = Follower::<H>::new(p).unwrap();
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let mut t = 0;
        for k in 0..5 {
            let (e, l) = see(&p, &pose, Point3::new(4.0 + 0.05 * k as f32, 0.0, 1.2));
            f.step(t, &pose, &[e], &[l]).unwrap();
            t += 100_000;
        }
        let (e, l) = see(&p, &pose, Point3::new(4.25, 0.0, 1.2));
        let out = f.step(t, &pose, &[], &[l]).unwrap();
        assert_eq!(out.reference.case, Case::LidarOnly);
        t += 100_000;
        let out = f.step(t, &pose, &[e], &[]).unwrap();
        assert_eq!(out.reference.case, Case::CameraOnly);
        t += 100_000;
        let out = f.step(t, &pose, &[], &[]).unwrap();
        assert_eq!(
            (out.reference.case, out.reference.predicted),
            (Case::Hold, true)
        );
        // Past the coast timeout the track is gone: hold where the person was lost.
        t += 3_000_000;
        let out = f.step(t, &pose, &[], &[]).unwrap();
        assert_eq!(
            (out.reference.case, out.reference.predicted),
            (Case::Hold, false)
        );
        assert_eq!(out.reference.goal, pose);
        assert!(admissible(&out.solution.command, &p.nmpc));
    }

    #[test]
    fn bad_input_is_an_error() {
        let p = params();
        let mut f = Follower::<H>::new(p).unwrap();
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let nan = LidarCentroid {
            x: f32::NAN,
            ..Default::default()
        };
        assert_eq!(
            f.step(0, &pose, &[], &[nan]).err(),
            Some(CoreError::NonFinite("lidar centroid x"))
        );
        f.step(10, &pose, &[], &[]).unwrap();
        assert_eq!(
            f.step(5, &pose, &[], &[]).err(),
            Some(CoreError::TimeWentBackwards("follower step"))
        );
    }
}
