//! One control cycle after perception, in one place: centroids and a pose in, a
//! reference (and, with the NMPC, a bounded velocity command) out. Pairing → grouping
//! into a person → world frame → track → four-case reference → NMPC. The fusion node on
//! the robot computer and the simulator call [`Tracker::update`] (then their controller),
//! the firmware image calls [`Follower::step`] (the same tracker, then the core's NMPC),
//! so the logic after the centroids has one code path.
//!
//! How the observation is chosen each cycle:
//! 1. Event and LiDAR centroids are paired by bearing (gated). Paired LiDAR centroids
//!    within `person_radius` of each other (horizontally) are one person — the two
//!    reflective bands of a vest often make two clusters — merged into their
//!    point-weighted centroid: the candidates.
//! 2. With a live track, the candidate closest to its prediction within the gate is the
//!    person (`Both`); failing that, the unpaired LiDAR centroids, grouped the same way
//!    (`LidarOnly`: the camera may have missed the person while a sign was paired;
//!    only within [`LIDAR_ONLY_GATE`] of the prediction);
//!    failing that, the unpaired event centroid
//!    whose bearing is closest to the track's, within `camera_gate` (`CameraOnly`).
//! 3. Without a track, the candidate nearest the robot's forward axis starts one (a
//!    person to follow is one whose vest blinks at our scan rate *and* returns our
//!    beams; signs on the walls are off to the side); failing that, the event centroid
//!    nearest the forward axis gives a bearing reference (with no range, the robot
//!    only turns in place towards it).
//!    A camera-only bearing also corrects the track (a bearing-only Kalman update), so a
//!    person the LiDAR misses for a while is still tracked when it sees them again.
//! 4. Otherwise nothing is seen: the reference logic follows the coasting track, then holds.
//!
//! While the person is tracked, every other fused reflector more than 1 m from them is
//! remembered for two minutes as a distractor (a sign blinks and reflects like a vest);
//! a lost person is never re-acquired within 0.6 m of one.

use crate::error::{CoreError, finite};
use crate::frames::{SensorRig, bearing_to, robot_to_world};
use crate::nmpc::{Nmpc, NmpcParams, Solution, Target, Twist};
use crate::pairing::{Angle2, CAPACITY, Pairer, Pairing};
use crate::reference::{
    Case, Observation, PersonEstimate, Reference, ReferenceLogic, ReferenceParams, reanchored_pose,
};
use crate::track::{Track, TrackParams, UpdateOutcome};
use crate::types::{ImageCentroid, LidarCentroid, Point2, Point3, Pose2, TimeUs, wrap_angle};
use heapless::Vec;

/// Parameters of the tracker: the rig, the gates, grouping, track and reference logic.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerParams {
    /// Where the sensors sit.
    pub rig: SensorRig,
    /// Largest bearing difference of an event–LiDAR pair, radians.
    pub pairing_gate: f32,
    /// Largest bearing difference between a camera-only centroid and the track, radians.
    pub camera_gate: f32,
    /// LiDAR centroids closer than this (horizontally, metres) are one person; 0 never groups.
    pub person_radius: f32,
    /// The track's parameters.
    pub track: TrackParams,
    /// The reference logic's parameters.
    pub reference: ReferenceParams,
}

impl TrackerParams {
    /// Checks the rig, the gates and the radius (the stages check their own parameters).
    pub fn validate(&self) -> Result<(), CoreError> {
        self.rig.validate()?;
        if finite(self.pairing_gate, "pairing_gate")? <= 0.0 {
            return Err(CoreError::InvalidParameter("pairing_gate"));
        }
        if finite(self.camera_gate, "camera_gate")? <= 0.0 {
            return Err(CoreError::InvalidParameter("camera_gate"));
        }
        if finite(self.person_radius, "person_radius")? < 0.0 {
            return Err(CoreError::InvalidParameter("person_radius"));
        }
        Ok(())
    }
}

/// The person chosen this cycle: one or more LiDAR centroids merged.
#[derive(Debug, Clone, PartialEq)]
pub struct Chosen {
    /// Position in the world frame (point-weighted centroid of the merged centroids).
    pub world: Point3,
    /// The same in the LiDAR frame.
    pub lidar: LidarCentroid,
    /// Indices of the merged LiDAR centroids, ascending.
    pub clusters: Vec<usize, CAPACITY>,
    /// Whether both sensors saw it (false: the LiDAR alone, accepted by the track).
    pub fused: bool,
}

/// What the tracker decided this cycle.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// Bearings of the event centroids (from the camera centre), radians.
    pub event_bearings: Vec<f32, CAPACITY>,
    /// Bearings of the LiDAR centroids (from the camera centre), radians.
    pub lidar_bearings: Vec<f32, CAPACITY>,
    /// The LiDAR centroids in the world frame.
    pub lidar_world: Vec<Point3, CAPACITY>,
    /// The pairing of this cycle's centroids.
    pub pairing: Pairing,
    /// The person taken from the LiDAR, if any.
    pub chosen: Option<Chosen>,
    /// Index of the event centroid taken for a camera-only bearing, if any.
    pub camera_event: Option<usize>,
    /// The observation handed to the reference logic.
    pub observation: Observation,
    /// The track's estimate after this cycle.
    pub track: Option<PersonEstimate>,
    /// The reference of this cycle.
    pub reference: Reference,
    /// Whether this cycle's pose jumped farther from the last one than the robot can
    /// move (an odometry reset or relocalisation): the track was dropped and every
    /// world-frame memory moved with the frame before the cycle.
    pub odometry_jump: bool,
}

/// How many distractors (reflectors seen while the person was tracked elsewhere) are remembered.
pub const DISTRACTORS: usize = 16;

/// A candidate this close to a remembered distractor is not acquired as the person, metres.
pub const DISTRACTOR_RADIUS: f32 = 0.6;

/// How long a distractor is remembered after it was last seen, µs.
pub const DISTRACTOR_MEMORY_US: TimeUs = 120_000_000;

/// A track without a detection for longer than this is coasting: its gate has grown, so
/// remembered distractors are kept out of it, µs.
const COASTING_US: TimeUs = 300_000;

/// A LiDAR cluster the camera did not confirm (the `LidarOnly` case) is taken for the
/// person only this close to the track's prediction, metres, however wide the track's
/// gate has grown while coasting: a lone reflective cluster is weaker evidence than a
/// fused pair, and a coasting gate otherwise reaches the signs on the walls.
pub const LIDAR_ONLY_GATE: f32 = 1.0;

/// While the track coasts, a candidate is taken only within `COAST_GATE_M +
/// COAST_GATE_RATE · coast time` of its prediction, metres: the distance a walker's
/// stop or turn can put between them and a constant-velocity prediction, plus an
/// odometry jump's worth (the simulated 0.4 m and 4° needed 1 m; 0.5 m lost the person
/// after the jump). The track's χ² gate grows faster (its acceleration noise covers a
/// robot turning under it), and after a second or two it reaches the signs on the walls.
pub const COAST_GATE_M: f32 = 1.0;
/// See [`COAST_GATE_M`], m/s.
pub const COAST_GATE_RATE: f32 = 1.0;

/// While holding after a loss the robot faces the lost person's last ranged position
/// walked on at their velocity for at most this long, seconds.
pub const SEARCH_LOOKAHEAD_S: f32 = 2.0;

/// After the track is lost, a new one starts only within this distance (plus
/// [`REACQUIRE_RATE`] per second since the person was last ranged) of where they
/// could have walked, metres; a sign across the gallery is not the person who
/// vanished a second ago.
pub const REACQUIRE_M: f32 = 1.0;
/// See [`REACQUIRE_M`], m/s.
pub const REACQUIRE_RATE: f32 = 1.0;
/// How long after a loss [`REACQUIRE_M`] applies, µs; after it, anyone blinking and
/// reflecting ahead may be taken (the operator can always reset).
pub const REACQUIRE_WINDOW_US: TimeUs = 10_000_000;

/// A pose this much faster than any robot here moves (the bases' top speed is 1.2 m/s,
/// with margin for odometry noise and interpolation) is an odometry jump, m/s.
pub const ODOMETRY_JUMP_SPEED: f32 = 2.5;
/// A heading change this much faster than any base turns (1.6 rad/s at most) is an
/// odometry jump, rad/s.
pub const ODOMETRY_JUMP_TURN_RATE: f32 = 3.5;
/// Slack on top of [`ODOMETRY_JUMP_SPEED`] · dt, metres, and on
/// [`ODOMETRY_JUMP_TURN_RATE`] · dt, radians: odometry noise between two cycles.
pub const ODOMETRY_JUMP_SLACK: f32 = 0.1;

/// Whether the pose moved from `a` to `b` in `dt_us` faster than physics allows.
pub fn odometry_jumped(a: &Pose2, b: &Pose2, dt_us: TimeUs) -> bool {
    let dt = dt_us as f32 * 1e-6;
    let step = a.position().distance(b.position());
    let turn = wrap_angle(b.yaw - a.yaw).abs();
    step > ODOMETRY_JUMP_SPEED * dt + ODOMETRY_JUMP_SLACK
        || turn > ODOMETRY_JUMP_TURN_RATE * dt + ODOMETRY_JUMP_SLACK
}

/// A fused candidate farther than this from the tracked person is remembered as a distractor, metres.
const DISTRACTOR_MIN_SEPARATION: f32 = 1.0;

/// A reflector that blinked and returned the beams while the person was tracked
/// elsewhere: a sign, or another vest. Remembered so that re-acquiring a lost person
/// does not take it for them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Distractor {
    /// World position.
    pub position: Point2,
    /// When it was last seen, µs.
    pub last_seen_us: TimeUs,
}

/// Pairing, grouping, track and reference logic: everything between the centroids and
/// the controller, with all storage made once.
#[derive(Debug, Clone)]
pub struct Tracker {
    params: TrackerParams,
    pairer: Pairer,
    track: Track,
    logic: ReferenceLogic,
    distractors: Vec<Distractor, DISTRACTORS>,
    /// The person's last estimate while tracked, and its time: after the track is
    /// lost, a new one starts only within a walker's reach of it.
    lost: Option<(PersonEstimate, TimeUs)>,
    last_t: Option<TimeUs>,
    /// The previous cycle's pose and time, to detect odometry jumps.
    last_pose: Option<(TimeUs, Pose2)>,
}

impl Tracker {
    /// A tracker with validated parameters.
    pub fn new(params: TrackerParams) -> Result<Self, CoreError> {
        params.validate()?;
        Ok(Self {
            params,
            pairer: Pairer::new(),
            track: Track::new(params.track)?,
            logic: ReferenceLogic::new(params.reference)?,
            distractors: Vec::new(),
            lost: None,
            last_t: None,
            last_pose: None,
        })
    }

    /// The reflectors remembered as not being the person.
    pub fn distractors(&self) -> &[Distractor] {
        &self.distractors
    }

    fn near_distractor(&self, p: Point2, t_us: TimeUs) -> bool {
        self.distractors.iter().any(|d| {
            t_us.saturating_sub(d.last_seen_us) <= DISTRACTOR_MEMORY_US
                && d.position.distance(p) <= DISTRACTOR_RADIUS
        })
    }

    fn remember_distractor(&mut self, p: Point2, t_us: TimeUs) {
        let fresh = Distractor {
            position: p,
            last_seen_us: t_us,
        };
        if let Some(d) = self
            .distractors
            .iter_mut()
            .find(|d| d.position.distance(p) <= DISTRACTOR_RADIUS)
        {
            *d = fresh;
            return;
        }
        if self.distractors.push(fresh).is_err() {
            // Full: forget the one seen longest ago.
            let mut oldest = 0;
            for (i, d) in self.distractors.iter().enumerate() {
                if d.last_seen_us < self.distractors[oldest].last_seen_us {
                    oldest = i;
                }
            }
            self.distractors[oldest] = fresh;
        }
    }

    /// The parameters in use.
    pub fn params(&self) -> &TrackerParams {
        &self.params
    }

    /// The person's track.
    pub fn track(&self) -> &Track {
        &self.track
    }

    /// Forgets everything held in the world frame: the person's track, the lost
    /// person, the distractors, the latched hold pose, the last time and pose. Called
    /// on an odometry jump (the world frame moved under them) and after a lost
    /// covariance; the next cycle starts afresh, at any time.
    pub fn reset(&mut self) {
        self.track.clear();
        self.lost = None;
        self.distractors.clear();
        self.logic.reset();
        self.last_t = None;
        self.last_pose = None;
    }

    /// After an odometry jump (the robot was at `from` just before, is at `to` now,
    /// and did not move; its world frame did): the track is dropped, its last
    /// estimate kept as the lost person, and every world-frame memory (lost person,
    /// distractors, latched hold pose) moved with the frame, so re-acquisition stays
    /// near the person and off the remembered signs.
    fn reanchor(&mut self, from: &Pose2, to: &Pose2, t_us: TimeUs) {
        if let Some(e) = self.track.estimate() {
            self.lost = Some((e, t_us));
        }
        self.track.clear();
        let map = |p: Point2| reanchored_pose(&Pose2::new(p.x, p.y, 0.0), from, to).position();
        let (s, c) = libm::sincosf(wrap_angle(to.yaw - from.yaw));
        let rot = |v: Point2| Point2::new(c * v.x - s * v.y, s * v.x + c * v.y);
        for d in self.distractors.iter_mut() {
            d.position = map(d.position);
        }
        if let Some((e, _)) = self.lost.as_mut() {
            e.position = map(e.position);
            e.last_ranged = map(e.last_ranged);
            e.velocity = rot(e.velocity);
        }
        self.logic.reanchor(from, to);
    }

    /// The person lost last, and how long their range has been unknown by `t_us`
    /// (seconds), within [`REACQUIRE_WINDOW_US`] of the loss.
    fn lost_unranged(&self, t_us: TimeUs) -> Option<(PersonEstimate, f32)> {
        let (e, at) = self.lost?;
        let since = t_us.saturating_sub(at);
        (since <= REACQUIRE_WINDOW_US).then_some((e, since as f32 * 1e-6 + e.unranged_s))
    }

    /// The heading from `from` towards where the lost person was heading (their last
    /// ranged position walked on for at most [`SEARCH_LOOKAHEAD_S`]).
    fn facing_lost(&self, from: &Pose2, t_us: TimeUs) -> Option<f32> {
        let (e, unranged_s) = self.lost_unranged(t_us)?;
        let p = e.last_ranged + e.velocity.scale(unranged_s.min(SEARCH_LOOKAHEAD_S));
        let d = p - from.position();
        (d.norm() > 0.3).then(|| libm::atan2f(d.y, d.x))
    }

    /// Whether `p` is where the lost person could be by `t_us`: within
    /// [`REACQUIRE_M`] + [`REACQUIRE_RATE`] · (time since last ranged) of the segment
    /// from where they were last ranged to where walking on would have taken them
    /// (they stopped, or walked on, or anything near either). Always true once
    /// [`REACQUIRE_WINDOW_US`] has passed, or with no person lost.
    fn within_reach_of_lost(&self, p: Point2, t_us: TimeUs) -> bool {
        let Some((e, dt)) = self.lost_unranged(t_us) else {
            return true;
        };
        distance_to_segment(p, e.last_ranged, e.velocity.scale(dt))
            <= REACQUIRE_M + REACQUIRE_RATE * dt
    }

    /// One cycle at time `t_us`, with the robot's pose and this window's centroids (at
    /// most [`CAPACITY`] of each; the caller keeps the strongest).
    pub fn update(
        &mut self,
        t_us: TimeUs,
        pose: &Pose2,
        events: &[ImageCentroid],
        lidar: &[LidarCentroid],
    ) -> Result<Decision, CoreError> {
        pose.validate()?;
        if self.last_t.is_some_and(|t| t_us < t) {
            return Err(CoreError::TimeWentBackwards("tracker update"));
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
        let odometry_jump = self
            .last_pose
            .is_some_and(|(t0, p0)| odometry_jumped(&p0, pose, t_us.saturating_sub(t0)));
        if let (true, Some((_, before))) = (odometry_jump, self.last_pose) {
            self.reanchor(&before, pose, t_us);
        }
        // Kept from when the pose last changed: a pose held while odometry was stale
        // may then move as far as the robot could have driven meanwhile.
        if self.last_pose.is_none_or(|(_, p0)| p0 != *pose) {
            self.last_pose = Some((t_us, *pose));
        }
        let rig = self.params.rig;
        let mut event_bearings: Vec<f32, CAPACITY> = Vec::new();
        let mut event_angles: Vec<Angle2, CAPACITY> = Vec::new();
        for e in events {
            let azimuth = rig.image_bearing(e)?;
            let _ = event_bearings.push(azimuth);
            let elevation = rig.image_elevation(e)?;
            let _ = event_angles.push(Angle2 { azimuth, elevation });
        }
        let mut lidar_bearings: Vec<f32, CAPACITY> = Vec::new();
        let mut lidar_angles: Vec<Angle2, CAPACITY> = Vec::new();
        let mut lidar_world: Vec<Point3, CAPACITY> = Vec::new();
        for l in lidar {
            let azimuth = rig.lidar_bearing_from_camera(l)?;
            let _ = lidar_bearings.push(azimuth);
            let elevation = rig.lidar_elevation_from_camera(l)?;
            let _ = lidar_angles.push(Angle2 { azimuth, elevation });
            let _ = lidar_world.push(rig.lidar_to_world(l, pose)?);
        }
        // Gated on azimuth and elevation alike (the same angular gate on each axis).
        let gate = self.params.pairing_gate;
        let pairing = self
            .pairer
            .pair_angles(&event_angles, &lidar_angles, gate, gate)?;
        self.track.predict(t_us)?;
        self.last_t = Some(t_us);

        let radius = self.params.person_radius;
        let mut paired: Vec<usize, CAPACITY> = Vec::new();
        for p in &pairing.pairs {
            let _ = paired.push(p.lidar);
        }
        let candidates = groups(&paired, lidar, &lidar_world, radius, true);
        let tracking = self.track.position();
        let mut chosen = match tracking {
            Some(_) => self.select(&candidates, t_us, false),
            None => {
                // Re-acquiring: never a reflector remembered as a distractor.
                let mut fresh: Vec<Chosen, CAPACITY> = Vec::new();
                for c in candidates.iter().filter(|c| {
                    !self.near_distractor(c.world.xy(), t_us)
                        && self.within_reach_of_lost(c.world.xy(), t_us)
                }) {
                    let _ = fresh.push(c.clone());
                }
                nearest_forward_axis(&fresh, &rig)
            }
        };
        // While the person is tracked, every other fused reflector is a distractor.
        if let (Some(person), Some(_)) = (&chosen, self.track.estimate()) {
            let p = person.world.xy();
            for c in &candidates {
                if c.world.xy().distance(p) > DISTRACTOR_MIN_SEPARATION {
                    self.remember_distractor(c.world.xy(), t_us);
                }
            }
        }
        {
            // The unpaired LiDAR clusters, grouped like the pairs (scoped: the firmware's
            // stack is tight).
            let mut lone_idx: Vec<usize, CAPACITY> = Vec::new();
            for j in (0..lidar.len()).filter(|&j| pairing.event_for(j).is_none()) {
                let _ = lone_idx.push(j);
            }
            let lone = groups(&lone_idx, lidar, &lidar_world, radius, false);
            if let (None, Some(p)) = (&chosen, tracking) {
                // The person may be the one the camera missed, while a sign was paired.
                chosen = self.lidar_only(&lone, p.xy(), t_us);
            }
            if let (Some(person), Some(_)) = (&chosen, self.track.estimate()) {
                self.remember_lone(person.world.xy(), &lone, t_us);
            }
        }
        let mut observation = Observation::None;
        let mut camera_event = None;
        if let Some(c) = &chosen {
            match self.track.update(t_us, c.world)? {
                UpdateOutcome::Rejected { .. } => chosen = None,
                UpdateOutcome::Started | UpdateOutcome::Accepted { .. } => {
                    observation = if c.fused {
                        Observation::Both { person: c.world }
                    } else {
                        Observation::LidarOnly { person: c.world }
                    };
                }
            }
        }
        if chosen.is_none() {
            let unpaired = |i: usize| pairing.lidar_for(i).is_none();
            let pick = match tracking {
                Some(pos) => {
                    let predicted = bearing_to(pos.xy(), pose);
                    nearest_bearing(&event_bearings, predicted, unpaired).filter(|&i| {
                        bearing_gap(event_bearings[i], predicted) <= self.params.camera_gate
                    })
                }
                None => nearest_bearing(&event_bearings, 0.0, |_| true),
            };
            if let Some(i) = pick {
                observation = Observation::CameraOnly {
                    bearing: event_bearings[i],
                };
                camera_event = Some(i);
                if tracking.is_some() {
                    // The bearing keeps the track alive on its ray until the LiDAR is back.
                    let origin = robot_to_world(rig.camera_origin_in_robot(), pose).xy();
                    self.track.update_bearing(
                        t_us,
                        origin,
                        wrap_angle(pose.yaw + event_bearings[i]),
                    )?;
                }
            }
        }
        let track = self.track.estimate();
        if let Some(e) = track {
            self.lost = Some((e, t_us));
        }
        let mut reference = self.logic.update(pose, &observation, track.as_ref())?;
        if reference.case == Case::Hold
            && reference.person.is_none()
            && let Some(facing) = self.facing_lost(&reference.goal, t_us)
        {
            // Holding where the person was lost, face where they were going: the
            // camera's field of view covers them again sooner than the old heading.
            reference.goal.yaw = facing;
        }
        Ok(Decision {
            event_bearings,
            lidar_bearings,
            lidar_world,
            pairing,
            chosen,
            camera_event,
            observation,
            track,
            reference,
            odometry_jump,
        })
    }

    /// The LiDAR cluster the camera did not confirm that is taken for the person
    /// (`LidarOnly`), from the unpaired groups `lone`, for the track predicted at
    /// `predicted`: the one its gate accepts within [`LIDAR_ONLY_GATE`] of the
    /// prediction, never a reflector remembered as not being the person (a lone
    /// cluster is weaker evidence than a fused pair: a board the person walks behind
    /// is 0.9 m from them when its cluster is the only one left).
    fn lidar_only(
        &self,
        lone: &Vec<Chosen, CAPACITY>,
        predicted: Point2,
        t_us: TimeUs,
    ) -> Option<Chosen> {
        self.select(lone, t_us, true)
            .filter(|c| c.world.xy().distance(predicted) <= LIDAR_ONLY_GATE)
    }

    /// While the person at `person` is tracked, every unpaired reflective cluster
    /// `lone` that the grouping keeps apart from them, farther than
    /// [`DISTRACTOR_RADIUS`] (and the person radius), is something else (a board, a
    /// sign the camera does not see blink): remembered as a distractor, so that a lone
    /// cluster there is never taken for the person when they are hidden.
    fn remember_lone(&mut self, person: Point2, lone: &Vec<Chosen, CAPACITY>, t_us: TimeUs) {
        let apart = DISTRACTOR_RADIUS.max(self.params.person_radius);
        for c in lone {
            if c.world.xy().distance(person) > apart {
                self.remember_distractor(c.world.xy(), t_us);
            }
        }
    }

    /// The candidate the track's gate accepts, nearest its prediction.
    ///
    /// While the track coasts (no detection for 0.3 s) its gate widens with the
    /// prediction's uncertainty; then a reflector remembered as a distractor is never
    /// taken (the person is not a sign), nor one beyond a walker's reach of the
    /// prediction ([`COAST_GATE_M`]). With `lone` (LiDAR-only candidates) a remembered
    /// distractor is never taken, coasting or not.
    fn select(
        &self,
        candidates: &Vec<Chosen, CAPACITY>,
        t_us: TimeUs,
        lone: bool,
    ) -> Option<Chosen> {
        let coast_us = self.track.since_last_hit_us().unwrap_or(0);
        let coasting = coast_us > COASTING_US;
        let reach = COAST_GATE_M + COAST_GATE_RATE * coast_us as f32 * 1e-6;
        let predicted = self.track.position().map(|p| p.xy());
        let mut kept: Vec<Chosen, CAPACITY> = Vec::new();
        let mut worlds: Vec<Point3, CAPACITY> = Vec::new();
        for c in candidates {
            let out_of_reach = predicted.is_some_and(|p| c.world.xy().distance(p) > reach);
            let distractor = self.near_distractor(c.world.xy(), t_us);
            if (coasting && (out_of_reach || distractor)) || (lone && distractor) {
                continue;
            }
            let _ = worlds.push(c.world);
            let _ = kept.push(c.clone());
        }
        self.track
            .select(&worlds)
            .and_then(|i| kept.get(i).cloned())
    }
}

/// Groups LiDAR centroids (by index) lying within `radius` of each other horizontally
/// (single linkage) and merges each group into its point-weighted centroid.
fn groups(
    indices: &[usize],
    lidar: &[LidarCentroid],
    world: &[Point3],
    radius: f32,
    fused: bool,
) -> Vec<Chosen, CAPACITY> {
    let mut sorted: Vec<usize, CAPACITY> = Vec::new();
    for &i in indices {
        let _ = sorted.push(i);
    }
    sorted.sort_unstable();
    let mut group_of = [usize::MAX; CAPACITY];
    let mut out: Vec<Chosen, CAPACITY> = Vec::new();
    for a in 0..sorted.len() {
        if group_of[a] != usize::MAX {
            continue;
        }
        let g = out.len();
        group_of[a] = g;
        // Grow the group: every member pulls in the unassigned centroids near it.
        let mut members: Vec<usize, CAPACITY> = Vec::new();
        let _ = members.push(a);
        let mut k = 0;
        while k < members.len() {
            let i = members[k];
            for b in 0..sorted.len() {
                if group_of[b] == usize::MAX
                    && world[sorted[i]].xy().distance(world[sorted[b]].xy()) <= radius
                {
                    group_of[b] = g;
                    let _ = members.push(b);
                }
            }
            k += 1;
        }
        let mut clusters: Vec<usize, CAPACITY> = Vec::new();
        for &m in &members {
            let _ = clusters.push(sorted[m]);
        }
        clusters.sort_unstable();
        let _ = out.push(merge(&clusters, lidar, world, fused));
    }
    out
}

/// Point-weighted centroid of a group of LiDAR centroids, in both frames.
fn merge(
    clusters: &Vec<usize, CAPACITY>,
    lidar: &[LidarCentroid],
    world: &[Point3],
    fused: bool,
) -> Chosen {
    let (mut l, mut w, mut n) = ([0f32; 3], [0f32; 3], 0u32);
    for &i in clusters {
        let c = &lidar[i];
        let k = c.points.max(1) as f32;
        l[0] += c.x * k;
        l[1] += c.y * k;
        l[2] += c.z * k;
        w[0] += world[i].x * k;
        w[1] += world[i].y * k;
        w[2] += world[i].z * k;
        n += c.points.max(1);
    }
    let k = 1.0 / n.max(1) as f32;
    Chosen {
        world: Point3::new(w[0] * k, w[1] * k, w[2] * k),
        lidar: LidarCentroid {
            x: l[0] * k,
            y: l[1] * k,
            z: l[2] * k,
            points: n,
        },
        clusters: clusters.clone(),
        fused,
    }
}

/// The candidate nearest the robot's forward axis.
fn nearest_forward_axis(candidates: &Vec<Chosen, CAPACITY>, rig: &SensorRig) -> Option<Chosen> {
    let mut best: Option<(usize, f32)> = None;
    for (k, c) in candidates.iter().enumerate() {
        let gap = rig.lidar_bearing(&c.lidar).map_or(f32::INFINITY, f32::abs);
        if best.is_none_or(|(_, g)| gap < g) {
            best = Some((k, gap));
        }
    }
    best.and_then(|(k, _)| candidates.get(k).cloned())
}

/// Distance from `p` to the segment from `a` to `a + ab`, metres.
fn distance_to_segment(p: Point2, a: Point2, ab: Point2) -> f32 {
    let len2 = ab.dot(ab);
    let s = if len2 > 1e-9 {
        ((p - a).dot(ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    p.distance(a + ab.scale(s))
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

/// Parameters of the follower: the tracker's and the controller's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FollowParams {
    /// Pairing, grouping, track and reference logic.
    pub tracker: TrackerParams,
    /// The controller's parameters.
    pub nmpc: NmpcParams,
}

/// What one cycle of the follower decided.
#[derive(Debug, Clone)]
pub struct FollowOutput<const N: usize> {
    /// The tracker's decision (pairing, person, reference); on a braked cycle, nothing
    /// seen and a hold where the robot is.
    pub decision: Decision,
    /// The controller's solution; its `command` is what to send. On a braked cycle,
    /// status [`SolveStatus::NumericalError`](crate::nmpc::SolveStatus::NumericalError)
    /// and a command that brakes from the last one within the rate limits.
    pub solution: Solution<f32, N>,
    /// Why this cycle braked instead of following (a stage refused its input, or the
    /// track's covariance was lost and the tracker reset); `None` on a normal cycle.
    pub fault: Option<CoreError>,
}

/// The tracker followed by the core's NMPC: centroids and a pose in, a command out.
#[derive(Debug, Clone)]
pub struct Follower<const N: usize> {
    tracker: Tracker,
    nmpc: Nmpc<f32, N>,
    last_command: Twist<f32>,
}

impl<const N: usize> Follower<N> {
    /// A follower with validated parameters.
    pub fn new(params: FollowParams) -> Result<Self, CoreError> {
        Ok(Self {
            tracker: Tracker::new(params.tracker)?,
            nmpc: Nmpc::new(params.nmpc)?,
            last_command: Twist::default(),
        })
    }

    /// The tracker.
    pub fn tracker(&self) -> &Tracker {
        &self.tracker
    }

    /// Forgets the person and the warm start (e.g. after an odometry jump).
    pub fn reset(&mut self) {
        self.tracker.reset();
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

    /// One cycle: the tracker, then one NMPC solve towards its reference. Always a
    /// command: when a stage refuses this cycle's input (bad centroids or pose, time
    /// going backwards, a lost track covariance), the command brakes from the last one
    /// within the rate limits and [`FollowOutput::fault`] says why; after an internal
    /// failure (not the caller's input) the tracker and the warm start are reset.
    pub fn step(
        &mut self,
        t_us: TimeUs,
        pose: &Pose2,
        events: &[ImageCentroid],
        lidar: &[LidarCentroid],
    ) -> FollowOutput<N> {
        let decision = match self.tracker.update(t_us, pose, events, lidar) {
            Ok(d) => d,
            Err(e) => return self.brake(pose, e),
        };
        match self
            .nmpc
            .solve(pose, self.last_command, &Target::from(&decision.reference))
        {
            Ok(solution) => {
                self.last_command = solution.command;
                FollowOutput {
                    decision,
                    solution,
                    fault: None,
                }
            }
            Err(e) => self.brake(pose, e),
        }
    }

    /// A braked cycle: the last command brought towards zero by one step of the rate
    /// limits, a hold where the robot is, and the fault.
    fn brake(&mut self, pose: &Pose2, fault: CoreError) -> FollowOutput<N> {
        if fault == CoreError::NonFinite("track covariance") {
            self.reset();
        }
        let p = self.nmpc.params();
        let u = self.last_command;
        let command = Twist {
            v: u.v - u.v.clamp(-p.dv_max, p.dv_max),
            omega: u.omega - u.omega.clamp(-p.domega_max, p.domega_max),
        };
        let command = if admissible(&command, p) {
            command
        } else {
            Twist::default()
        };
        self.last_command = command;
        let here = if pose.validate().is_ok() {
            *pose
        } else {
            Pose2::default()
        };
        let reference = Reference {
            case: Case::Hold,
            predicted: false,
            goal: here,
            goal_fixed: true,
            person: None,
            standoff: self.tracker.params.reference.standoff,
        };
        let solution = Solution {
            status: crate::nmpc::SolveStatus::NumericalError,
            sqp_iterations: 0,
            qp_iterations: 0,
            cost: 0.0,
            min_distance: f32::INFINITY,
            max_violation: 0.0,
            command,
            inputs: [command; N],
            states: [crate::nmpc::PlanPose::default(); N],
        };
        FollowOutput {
            decision: Decision {
                event_bearings: Vec::new(),
                lidar_bearings: Vec::new(),
                lidar_world: Vec::new(),
                pairing: Pairing::default(),
                chosen: None,
                camera_event: None,
                observation: Observation::None,
                track: None,
                reference,
                odometry_jump: false,
            },
            solution,
            fault: Some(fault),
        }
    }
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
            tracker: TrackerParams {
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
                person_radius: 0.4,
                track: TrackParams::default(),
                reference: ReferenceParams::default(),
            },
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
        let cam = p.tracker.rig.camera_origin_in_robot();
        let b = libm::atan2f(r.y - cam.y, r.x - cam.x);
        let u = p.tracker.rig.intrinsics.cx - p.tracker.rig.intrinsics.fx * libm::tanf(b);
        // The row where the point's height appears (pairing gates on elevation too).
        let up = w.z - cam.z;
        let v = p.tracker.rig.intrinsics.cy - p.tracker.rig.intrinsics.fy * up / (r.x - cam.x);
        (
            ImageCentroid {
                u,
                v,
                freq_hz: 10.0,
                pixels: 30,
                events: 200,
            },
            l,
        )
    }

    #[test]
    fn a_person_seen_by_both_sensors_is_followed_at_the_follow_distance() {
        let p = params();
        let mut f = Follower::<H>::new(p).unwrap();
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let person = Point3::new(4.0, 0.5, 1.2);
        let (e, l) = see(&p, &pose, person);
        let out = f.step(0, &pose, &[e], &[l]);
        assert_eq!(out.decision.reference.case, Case::Both);
        let w = out.decision.chosen.as_ref().unwrap().world;
        assert!(w.xy().distance(person.xy()) < 1e-4);
        let r = &out.decision.reference;
        assert!((r.goal.position().distance(person.xy()) - 2.0).abs() < 1e-3);
        assert_eq!(r.standoff, 1.5);
        assert!(
            out.solution.command.v > 0.0,
            "drives towards the person: {:?}",
            out.solution.command
        );
        assert!(admissible(&out.solution.command, &p.nmpc));
    }

    /// The sign-occlusion scenario's false target (t = 16.3 s, seed 1): the person
    /// walks behind a board 0.87 m to the side of their path, which the LiDAR returns
    /// but the camera does not see blink; when the person's own cluster vanishes, the
    /// board's lone cluster, inside the 1 m LiDAR-only gate, must not become the track.
    #[test]
    fn a_board_seen_beside_the_person_is_not_taken_for_them_when_they_hide() {
        let p = params();
        let mut f = Follower::<H>::new(p).unwrap();
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let board = Point3::new(4.4, -0.87, 1.2);
        let (_, bl) = see(&p, &pose, board);
        let mut t = 0;
        for k in 0..10u64 {
            let person = Point3::new(3.5 + 0.075 * k as f32, 0.0, 1.2);
            let (pe, pl) = see(&p, &pose, person);
            let out = f.step(t, &pose, &[pe], &[pl, bl]);
            assert_eq!(out.decision.chosen.map(|c| c.clusters[0]), Some(0));
            t += 100_000;
        }
        // The person is hidden: only the board's cluster is left, 0.9 m from the track.
        for _ in 0..10 {
            let out = f.step(t, &pose, &[], &[bl]);
            let est = out.decision.track.map(|e| e.position);
            assert!(
                out.decision.chosen.is_none(),
                "the board was taken: {:?}",
                out.decision.chosen
            );
            assert!(est.is_none_or(|e| e.distance(board.xy()) > 0.5), "{est:?}");
            t += 100_000;
        }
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
            let out = f.step(k * 100_000, &pose, &[se, pe], &[sl, pl]);
            if k == 0 {
                // Without a track, the pair nearest the forward axis starts it.
                assert_eq!(out.decision.chosen.as_ref().map(|c| c.clusters[0]), Some(1));
            }
            assert_eq!(
                out.decision.chosen.as_ref().map(|c| c.clusters[0]),
                Some(1),
                "cycle {k}"
            );
            assert_eq!(out.decision.reference.case, Case::Both);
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
            f.step(t, &pose, &[e], &[l]);
            t += 100_000;
        }
        let (e, l) = see(&p, &pose, Point3::new(4.25, 0.0, 1.2));
        let out = f.step(t, &pose, &[], &[l]);
        assert_eq!(out.decision.reference.case, Case::LidarOnly);
        t += 100_000;
        let out = f.step(t, &pose, &[e], &[]);
        assert_eq!(out.decision.reference.case, Case::CameraOnly);
        t += 100_000;
        let out = f.step(t, &pose, &[], &[]);
        assert_eq!(
            (
                out.decision.reference.case,
                out.decision.reference.predicted
            ),
            (Case::Hold, true)
        );
        // Past the coast timeout the track is gone: hold where the person was lost.
        t += 3_000_000;
        let out = f.step(t, &pose, &[], &[]);
        assert_eq!(
            (
                out.decision.reference.case,
                out.decision.reference.predicted
            ),
            (Case::Hold, false)
        );
        assert_eq!(out.decision.reference.goal, pose);
        assert!(admissible(&out.solution.command, &p.nmpc));
    }

    #[test]
    fn the_two_bands_of_a_vest_are_one_person() {
        let p = params();
        let mut f = Follower::<H>::new(p).unwrap();
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let (e1, l1) = see(&p, &pose, Point3::new(4.0, 0.5, 1.0));
        let (mut e2, mut l2) = see(&p, &pose, Point3::new(4.05, 0.52, 1.3));
        l2.points = 60;
        e2.v = 250.0;
        let out = f.step(0, &pose, &[e1, e2], &[l1, l2]);
        assert_eq!(out.decision.pairing.pairs.len(), 2);
        let c = out.decision.chosen.unwrap();
        assert_eq!(c.clusters.as_slice(), &[0, 1]);
        // Point-weighted: 20 points at the lower band, 60 at the upper one.
        assert!(
            (c.world.x - (4.0 * 20.0 + 4.05 * 60.0) / 80.0).abs() < 1e-4,
            "{c:?}"
        );
        assert!((c.world.z - (1.0 * 20.0 + 1.3 * 60.0) / 80.0).abs() < 1e-4);
        assert_eq!(c.lidar.points, 80);
    }

    #[test]
    fn the_person_missed_by_the_camera_is_kept_while_a_sign_is_paired() {
        let p = params();
        let mut f = Follower::<H>::new(p).unwrap();
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let sign = Point3::new(6.0, -2.5, 1.8);
        let mut t = 0;
        for k in 0..5 {
            let (e, l) = see(&p, &pose, Point3::new(4.0 + 0.05 * k as f32, 0.5, 1.2));
            f.step(t, &pose, &[e], &[l]);
            t += 100_000;
        }
        let (_, pl) = see(&p, &pose, Point3::new(4.25, 0.5, 1.2));
        let (se, sl) = see(&p, &pose, sign);
        let out = f.step(t, &pose, &[se], &[sl, pl]);
        assert_eq!(out.decision.reference.case, Case::LidarOnly);
        assert_eq!(out.decision.chosen.unwrap().clusters.as_slice(), &[1]);
    }

    #[test]
    fn a_lost_person_is_not_reacquired_on_a_remembered_sign() {
        let p = params();
        let mut f = Follower::<H>::new(p).unwrap();
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let sign = Point3::new(5.0, 1.2, 1.6);
        let mut t = 0;
        for k in 0..10 {
            let person = Point3::new(3.0, 0.1 - 0.05 * k as f32, 1.2);
            let (pe, pl) = see(&p, &pose, person);
            let (se, sl) = see(&p, &pose, sign);
            f.step(t, &pose, &[pe, se], &[pl, sl]);
            t += 100_000;
        }
        assert_eq!(
            f.tracker().distractors().len(),
            1,
            "{:?} {:?}",
            f.tracker().distractors(),
            f.tracker().track().position()
        );
        // The person vanishes past the coast timeout; the sign stays in view.
        t += 2_000_000;
        let (se, sl) = see(&p, &pose, sign);
        let out = f.step(t, &pose, &[se], &[sl]);
        assert!(
            out.decision.chosen.is_none(),
            "the sign was taken: {:?} {:?} {:?}",
            out.decision.chosen,
            f.tracker().distractors(),
            out.decision.observation
        );
        // The person comes back to the side: re-acquired.
        t += 100_000;
        let (pe, pl) = see(&p, &pose, Point3::new(3.5, -1.5, 1.2));
        let out = f.step(t, &pose, &[se, pe], &[sl, pl]);
        assert_eq!(out.decision.chosen.map(|c| c.clusters[0]), Some(1));
    }

    #[test]
    fn a_coasting_track_does_not_drift_onto_a_remembered_sign() {
        let p = params();
        let mut f = Follower::<H>::new(p).unwrap();
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let sign = Point3::new(6.0, 1.5, 1.45);
        let mut t = 0;
        for _ in 0..10 {
            let (pe, pl) = see(&p, &pose, Point3::new(4.0, 0.0, 1.2));
            let (se, sl) = see(&p, &pose, sign);
            f.step(t, &pose, &[pe, se], &[pl, sl]);
            t += 100_000;
        }
        // The person is out of sight for a second: the grown gate would reach the sign.
        for _ in 0..10 {
            let (se, sl) = see(&p, &pose, sign);
            let out = f.step(t, &pose, &[se], &[sl]);
            assert!(
                out.decision.chosen.is_none(),
                "took the sign: {:?}",
                out.decision.chosen
            );
            t += 100_000;
        }
    }

    /// Ten cycles of the person alone at (4, 0), walking nowhere; returns the next time.
    fn track_person_at(f: &mut Follower<H>, p: &FollowParams, pose: &Pose2) -> TimeUs {
        let mut t = 0;
        for _ in 0..10 {
            let (e, l) = see(p, pose, Point3::new(4.0, 0.0, 1.2));
            f.step(t, pose, &[e], &[l]);
            t += 100_000;
        }
        t
    }

    /// `cycles` cycles of 0.1 s seeing nothing from `pose`, from `t`; returns the next time.
    fn unseen(f: &mut Follower<H>, pose: &Pose2, mut t: TimeUs, cycles: usize) -> TimeUs {
        for _ in 0..cycles {
            f.step(t, pose, &[], &[]);
            t += 100_000;
        }
        t
    }

    #[test]
    fn a_coasting_track_takes_nothing_beyond_a_walkers_reach() {
        let p = params();
        let mut f = Follower::<H>::new(p).unwrap();
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let mut t = track_person_at(&mut f, &p, &pose);
        // Unseen for 0.8 s, then a fresh (never seen) fused reflector 2.2 m from the
        // prediction: beyond 1.0 + 1.0 m/s · 0.9 s, though inside the χ² gate.
        t = unseen(&mut f, &pose, t, 8);
        let far = Point3::new(4.0, 2.2, 1.2);
        let (e, l) = see(&p, &pose, far);
        let out = f.step(t, &pose, &[e], &[l]);
        assert!(out.decision.chosen.is_none(), "{:?}", out.decision.chosen);
        // The person themselves, 0.3 m on, is taken back.
        t += 100_000;
        let (e, l) = see(&p, &pose, Point3::new(4.3, 0.0, 1.2));
        let out = f.step(t, &pose, &[e], &[l]);
        assert_eq!(out.decision.reference.case, Case::Both);
    }

    #[test]
    fn a_lone_lidar_cluster_is_the_person_only_near_the_prediction() {
        let p = params();
        let mut f = Follower::<H>::new(p).unwrap();
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let mut t = track_person_at(&mut f, &p, &pose);
        // Unseen for 0.8 s (the track's gate and the coasting reach have grown past
        // 1.2 m), then a lone reflective cluster 1.2 m off: not the person.
        t = unseen(&mut f, &pose, t, 8);
        let (_, l) = see(&p, &pose, Point3::new(4.0, 1.2, 1.2));
        let out = f.step(t, &pose, &[], &[l]);
        assert!(out.decision.chosen.is_none(), "{:?}", out.decision.chosen);
        let (_, l) = see(&p, &pose, Point3::new(4.1, 0.2, 1.2));
        let out = f.step(t + 100_000, &pose, &[], &[l]);
        assert_eq!(out.decision.reference.case, Case::LidarOnly);
    }

    #[test]
    fn a_lost_person_is_reacquired_only_within_reach_for_a_while() {
        let p = params();
        let mut f = Follower::<H>::new(p).unwrap();
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let mut t = track_person_at(&mut f, &p, &pose);
        // Unseen past the coast timeout: the track is gone.
        t = unseen(&mut f, &pose, t, 20);
        assert!(f.tracker().track().estimate().is_none());
        // A reflector 4 m across from where the person vanished is not them (2 s after
        // the last range: reach 1 + 1.0 m/s · 2 s = 3 m) ...
        let sign = Point3::new(4.5, -4.0, 1.2);
        let (e, l) = see(&p, &pose, sign);
        let out = f.step(t, &pose, &[e], &[l]);
        assert!(out.decision.chosen.is_none(), "{:?}", out.decision.chosen);
        // ... the person reappearing near there is,
        let (e, l) = see(&p, &pose, Point3::new(4.6, 0.3, 1.2));
        let out = f.step(t + 100_000, &pose, &[e], &[l]);
        assert!(out.decision.chosen.is_some());
        // and after the window anyone blinking and reflecting ahead may be taken.
        let mut g = Follower::<H>::new(p).unwrap();
        let mut t = track_person_at(&mut g, &p, &pose);
        t += REACQUIRE_WINDOW_US + 2_000_000;
        let (e, l) = see(&p, &pose, sign);
        let out = g.step(t, &pose, &[e], &[l]);
        assert!(out.decision.chosen.is_some());
    }

    #[test]
    fn holding_after_a_loss_faces_where_the_person_was_going() {
        let p = params();
        let mut f = Follower::<H>::new(p).unwrap();
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let mut t = track_person_at(&mut f, &p, &pose);
        // The robot turns away (to 1.2 rad, at 1.5 rad/s) and sees nothing until the
        // track is gone.
        let turned = Pose2::new(0.0, 0.0, 1.2);
        let mut last = None;
        for k in 0..25 {
            let yaw = (0.15 * (k + 1) as f32).min(1.2);
            last = Some(f.step(t, &Pose2::new(0.0, 0.0, yaw), &[], &[]));
            t += 100_000;
        }
        let r = last.unwrap().decision.reference;
        assert_eq!((r.case, r.predicted), (Case::Hold, false));
        assert_eq!(r.goal.position(), turned.position(), "holds its position");
        assert!(
            r.goal.yaw.abs() < 0.1,
            "faces the person's last place: {r:?}"
        );
    }

    #[test]
    fn camera_bearings_carry_the_track_through_a_lidar_dropout() {
        let p = params();
        let mut f = Follower::<H>::new(p).unwrap();
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let mut t = 0;
        for _ in 0..10 {
            let (e, l) = see(&p, &pose, Point3::new(4.0, 0.5, 1.2));
            f.step(t, &pose, &[e], &[l]);
            t += 100_000;
        }
        // 3 s of camera only: twice the coast timeout.
        for _ in 0..30 {
            let (e, _) = see(&p, &pose, Point3::new(4.0, 0.5, 1.2));
            let out = f.step(t, &pose, &[e], &[]);
            assert_eq!(out.decision.reference.case, Case::CameraOnly);
            t += 100_000;
        }
        assert!(
            f.tracker().track().estimate().is_some(),
            "the track survived"
        );
        let (e, l) = see(&p, &pose, Point3::new(4.0, 0.5, 1.2));
        let out = f.step(t, &pose, &[e], &[l]);
        assert_eq!(out.decision.reference.case, Case::Both);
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
            f.step(0, &pose, &[], &[nan]).fault,
            Some(CoreError::NonFinite("lidar centroid x"))
        );
        f.step(10, &pose, &[], &[]);
        assert_eq!(
            f.step(5, &pose, &[], &[]).fault,
            Some(CoreError::TimeWentBackwards("tracker update"))
        );
    }

    #[test]
    fn a_refused_cycle_brakes_with_a_status_and_the_follower_goes_on() {
        let p = params();
        let mut f = Follower::<H>::new(p).unwrap();
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let person = Point3::new(8.0, 0.0, 1.2);
        let mut t = 0;
        for _ in 0..15 {
            let (e, l) = see(&p, &pose, person);
            assert!(f.step(t, &pose, &[e], &[l]).fault.is_none());
            t += 100_000;
        }
        let v0 = f.last_command().v;
        assert!(v0 > 2.0 * p.nmpc.dv_max, "at speed: {v0}");
        let nan = LidarCentroid {
            x: f32::NAN,
            ..Default::default()
        };
        let out = f.step(t, &pose, &[], &[nan]);
        assert_eq!(out.fault, Some(CoreError::NonFinite("lidar centroid x")));
        // One step of the rate limit towards zero, not a jump to zero or no command.
        assert!(
            (out.solution.command.v - (v0 - p.nmpc.dv_max)).abs() < 1e-5,
            "{:?}",
            out.solution.command
        );
        assert!(admissible(&out.solution.command, &p.nmpc));
        assert_eq!(out.decision.reference.case, Case::Hold);
        assert_eq!(f.last_command(), out.solution.command);
        let out = f.step(t, &Pose2::new(f32::NAN, 0.0, 0.0), &[], &[]);
        assert_eq!(out.fault, Some(CoreError::NonFinite("pose x")));
        assert!(admissible(&out.solution.command, &p.nmpc));
        assert!(out.solution.command.v < v0 - p.nmpc.dv_max);
        // The next clean cycle follows again.
        let (e, l) = see(&p, &pose, person);
        let out = f.step(t + 100_000, &pose, &[e], &[l]);
        assert!(out.fault.is_none());
        assert_eq!(out.decision.reference.case, Case::Both);
    }

    #[test]
    fn reset_forgets_every_world_frame_state() {
        let p = params();
        let mut f = Follower::<H>::new(p).unwrap();
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let sign = Point3::new(5.0, 1.2, 1.6);
        let mut t = 0;
        for k in 0..10 {
            let (pe, pl) = see(&p, &pose, Point3::new(3.0, 0.1 - 0.05 * k as f32, 1.2));
            let (se, sl) = see(&p, &pose, sign);
            f.step(t, &pose, &[pe, se], &[pl, sl]);
            t += 100_000;
        }
        assert_eq!(f.tracker().distractors().len(), 1);
        // Lost past the coast timeout: the hold pose is latched here.
        t = unseen(&mut f, &pose, t + 2_000_000, 2);
        f.reset();
        assert!(f.tracker().distractors().is_empty());
        assert!(f.tracker().track().estimate().is_none());
        // The last time is forgotten (a restarted clock is accepted) and so is the
        // latched hold: holding starts afresh where the robot now is.
        let moved = Pose2::new(0.5, 0.2, 0.0);
        let out = f.step(0, &moved, &[], &[]);
        assert!(out.fault.is_none(), "{:?}", out.fault);
        assert_eq!(out.decision.reference.goal.position(), moved.position());
        assert!(t > 0);
    }

    #[test]
    fn an_odometry_jump_resets_the_world_frame_state() {
        let p = params();
        let mut f = Follower::<H>::new(p).unwrap();
        let pose = Pose2::new(0.0, 0.0, 0.0);
        let sign = Point3::new(5.0, 1.2, 1.6);
        let mut t = 0;
        for k in 0..10 {
            let (pe, pl) = see(&p, &pose, Point3::new(3.0, 0.1 - 0.05 * k as f32, 1.2));
            let (se, sl) = see(&p, &pose, sign);
            assert!(
                !f.step(t, &pose, &[pe, se], &[pl, sl])
                    .decision
                    .odometry_jump
            );
            t += 100_000;
        }
        assert_eq!(f.tracker().distractors().len(), 1);
        // Driving at full speed moves 0.12 m in a cycle: no jump.
        let driven = Pose2::new(0.12, 0.0, 0.02);
        let out = f.step(t, &driven, &[], &[]);
        assert!(!out.decision.odometry_jump);
        assert!(f.tracker().track().estimate().is_some());
        t += 100_000;
        // The odometry moves 0.5 m and 5 degrees in one cycle: the world frame moved.
        let jumped = Pose2::new(0.62, 0.0, 0.11);
        let sign_before = f.tracker().distractors()[0].position;
        let out = f.step(t, &jumped, &[], &[]);
        assert!(out.decision.odometry_jump);
        assert!(out.fault.is_none());
        assert!(
            f.tracker().track().estimate().is_none(),
            "the track is dropped"
        );
        // The remembered sign moved with the frame: it stays where the robot sees it.
        let seen_before = world_to_robot(sign_before, &driven);
        let seen_after = world_to_robot(f.tracker().distractors()[0].position, &jumped);
        assert!(
            seen_before.distance(seen_after) < 1e-4,
            "{seen_before:?} {seen_after:?}"
        );
        // The person is re-acquired where they were, relative to the robot, and the
        // sign is not taken for them.
        t += 100_000;
        let person = robot_to_world(Point3::new(3.0 - 0.12, -0.4, 1.2 - 0.5), &jumped);
        let (pe, pl) = see(&p, &jumped, Point3::new(person.x, person.y, 1.2));
        let s_w = robot_to_world(Point3::new(seen_after.x, seen_after.y, 0.0), &jumped);
        let (se, sl) = see(&p, &jumped, Point3::new(s_w.x, s_w.y, 1.6));
        let out = f.step(t, &jumped, &[se, pe], &[sl, pl]);
        assert_eq!(out.decision.chosen.map(|c| c.clusters[0]), Some(1));
        assert!(odometry_jumped(&driven, &jumped, 100_000));
        assert!(!odometry_jumped(&pose, &jumped, 1_000_000));
        // A pose held for 2 s (stale odometry) that then moves 1 m is no jump.
        t += 100_000;
        for _ in 0..20 {
            assert!(!f.step(t, &jumped, &[], &[]).decision.odometry_jump);
            t += 100_000;
        }
        let on = Pose2::new(jumped.x + 1.0, 0.0, jumped.yaw);
        assert!(!f.step(t, &on, &[], &[]).decision.odometry_jump);
    }
}
