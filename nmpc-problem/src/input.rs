//! The problem file's fields (docs/nmpc.md, "The problem file") and what they become: the
//! controller's parameters and its target.

use serde::Deserialize;
use subtrack_core::nmpc::{NmpcParams, Target};
use subtrack_core::reference::{
    Observation, PersonEstimate, PersonPrediction, ReferenceLogic, ReferenceParams,
};
use subtrack_core::{Point2, Point3, Pose2};

use crate::ProblemError;

/// A planar pose in the problem's world frame.
#[derive(Debug, Clone, Copy, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct PoseJson {
    pub(crate) x: f32,
    pub(crate) y: f32,
    pub(crate) yaw: f32,
}

/// A planar point or velocity.
#[derive(Debug, Clone, Copy, Deserialize, serde::Serialize, Default)]
#[serde(deny_unknown_fields)]
pub(crate) struct XyJson {
    pub(crate) x: f32,
    pub(crate) y: f32,
}

/// A forward speed and a turn rate.
#[derive(Debug, Clone, Copy, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub(crate) struct TwistJson {
    pub(crate) v: f32,
    pub(crate) omega: f32,
}

/// One observed person position, for a trajectory.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct SampleJson {
    /// Seconds, relative to now (≤ 0 for the past).
    pub(crate) t: f32,
    pub(crate) x: f32,
    pub(crate) y: f32,
}

/// The person to keep the standoff from: a position (+ velocity) or a trajectory.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct PersonJson {
    position: Option<XyJson>,
    velocity: Option<XyJson>,
    /// Past positions; position and velocity come from a least-squares line through them.
    trajectory: Option<Vec<SampleJson>>,
}

/// The four-case inputs: what the sensors saw this cycle, as the reference logic takes it.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub(crate) enum ObservationJson {
    Both { x: f32, y: f32 },
    CameraOnly { bearing: f32 },
    LidarOnly { x: f32, y: f32 },
    None,
}

/// The track's estimate, given with an observation.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct TrackJson {
    position: XyJson,
    #[serde(default)]
    velocity: XyJson,
    #[serde(default)]
    coasting: bool,
    #[serde(default)]
    unranged_s: f32,
    #[serde(default)]
    last_ranged: Option<XyJson>,
}

/// Every field of `NmpcParams`, optional; absent ones keep the configuration's values.
#[derive(Debug, Clone, Copy, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub(crate) struct ParamsJson {
    w_position: Option<f32>,
    w_heading: Option<f32>,
    w_terminal: Option<f32>,
    w_v: Option<f32>,
    w_omega: Option<f32>,
    w_dv: Option<f32>,
    w_domega: Option<f32>,
    v_min: Option<f32>,
    v_max: Option<f32>,
    omega_max: Option<f32>,
    dv_max: Option<f32>,
    domega_max: Option<f32>,
    standoff_margin: Option<f32>,
    standoff_penalty: Option<f32>,
    goal_follows_person: Option<bool>,
    max_sqp_iterations: Option<u32>,
    cold_sqp_iterations: Option<u32>,
    cold_starts: Option<u32>,
    probe_iterations: Option<u32>,
    probe_qp_iterations: Option<u32>,
    restore_trials: Option<u32>,
    restore_iterations: Option<u32>,
    restore_starts: Option<u32>,
    sqp_tolerance: Option<f32>,
    qp_max_iterations: Option<u32>,
    qp_rho: Option<f32>,
    qp_eps_abs: Option<f32>,
    qp_eps_rel: Option<f32>,
}

/// The whole file as written; absent `horizon`, `dt` and `standoff` come from the
/// configuration ([`crate::Defaults`]).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct ProblemJson {
    pub(crate) horizon: Option<usize>,
    pub(crate) dt: Option<f32>,
    #[serde(default = "default_scalar")]
    pub(crate) scalar: String,
    pub(crate) state: PoseJson,
    #[serde(default)]
    pub(crate) previous_input: TwistJson,
    pub(crate) goal: Option<PoseJson>,
    #[serde(default)]
    pub(crate) goal_velocity: XyJson,
    pub(crate) observation: Option<ObservationJson>,
    pub(crate) track: Option<TrackJson>,
    pub(crate) person: Option<PersonJson>,
    pub(crate) standoff: Option<f32>,
    #[serde(default)]
    pub(crate) params: ParamsJson,
    /// The previous cycle's planned inputs (`horizon` of them): a warm solve.
    pub(crate) warm_start: Option<Vec<TwistJson>>,
}

fn default_scalar() -> String {
    "f64".into()
}

impl ParamsJson {
    /// `base` with every field this file sets replaced.
    pub(crate) fn apply(&self, base: NmpcParams) -> NmpcParams {
        let mut n = base;
        macro_rules! set {
            ($($field:ident),*) => { $( if let Some(v) = self.$field { n.$field = v; } )* };
        }
        set!(
            w_position,
            w_heading,
            w_terminal,
            w_v,
            w_omega,
            w_dv,
            w_domega,
            v_min,
            v_max,
            omega_max,
            dv_max,
            domega_max,
            standoff_margin,
            standoff_penalty,
            goal_follows_person,
            max_sqp_iterations,
            cold_sqp_iterations,
            cold_starts,
            probe_iterations,
            probe_qp_iterations,
            restore_trials,
            restore_iterations,
            restore_starts,
            sqp_tolerance
        );
        macro_rules! set_qp {
            ($($json:ident => $field:ident),*) => {
                $( if let Some(v) = self.$json { n.qp.$field = v; } )*
            };
        }
        set_qp!(qp_max_iterations => max_iterations, qp_rho => rho,
            qp_eps_abs => eps_abs, qp_eps_rel => eps_rel);
        n
    }
}

/// Position now and velocity of a person from a trajectory: a least-squares line.
pub(crate) fn fit(samples: &[SampleJson]) -> Result<PersonPrediction, ProblemError> {
    let Some(last) = samples.iter().max_by(|a, b| a.t.total_cmp(&b.t)) else {
        return Err(ProblemError::Invalid("person.trajectory is empty"));
    };
    if samples.len() == 1 {
        return Ok(PersonPrediction {
            position: Point2::new(last.x, last.y),
            velocity: Point2::default(),
        });
    }
    let n = samples.len() as f64;
    let mean = |f: fn(&SampleJson) -> f32| samples.iter().map(|s| f64::from(f(s))).sum::<f64>() / n;
    let (mt, mx, my) = (mean(|s| s.t), mean(|s| s.x), mean(|s| s.y));
    let stt: f64 = samples.iter().map(|s| (f64::from(s.t) - mt).powi(2)).sum();
    if stt <= 0.0 {
        return Err(ProblemError::Invalid(
            "person.trajectory needs samples at two or more distinct times",
        ));
    }
    let slope = |f: fn(&SampleJson) -> f32, m: f64| {
        samples
            .iter()
            .map(|s| (f64::from(s.t) - mt) * (f64::from(f(s)) - m))
            .sum::<f64>()
            / stt
    };
    let (vx, vy) = (slope(|s| s.x, mx), slope(|s| s.y, my));
    // Position at t = 0 ("now"), on the fitted line.
    Ok(PersonPrediction {
        position: Point2::new((mx - vx * mt) as f32, (my - vy * mt) as f32),
        velocity: Point2::new(vx as f32, vy as f32),
    })
}

impl PersonJson {
    /// The person's position now and velocity.
    fn prediction(&self) -> Result<PersonPrediction, ProblemError> {
        match (&self.trajectory, self.position) {
            (Some(_), Some(_)) => Err(ProblemError::Invalid(
                "person: give either position (+ velocity) or trajectory, not both",
            )),
            (Some(_), None) if self.velocity.is_some() => Err(ProblemError::Invalid(
                "person: velocity comes from the trajectory; leave it out",
            )),
            (Some(t), None) => fit(t),
            (None, Some(pos)) => Ok(PersonPrediction {
                position: Point2::new(pos.x, pos.y),
                velocity: self
                    .velocity
                    .map_or(Point2::default(), |v| Point2::new(v.x, v.y)),
            }),
            (None, None) => Err(ProblemError::Invalid(
                "person: needs position (+ velocity) or trajectory",
            )),
        }
    }
}

impl ObservationJson {
    /// The reference logic's observation.
    fn observation(self) -> Observation {
        match self {
            Self::Both { x, y } => Observation::Both {
                person: Point3::new(x, y, 0.0),
            },
            Self::CameraOnly { bearing } => Observation::CameraOnly { bearing },
            Self::LidarOnly { x, y } => Observation::LidarOnly {
                person: Point3::new(x, y, 0.0),
            },
            Self::None => Observation::None,
        }
    }
}

impl TrackJson {
    /// The reference logic's person estimate.
    fn estimate(&self) -> PersonEstimate {
        let position = Point2::new(self.position.x, self.position.y);
        PersonEstimate {
            position,
            velocity: Point2::new(self.velocity.x, self.velocity.y),
            coasting: self.coasting,
            unranged_s: self.unranged_s,
            last_ranged: self.last_ranged.map_or(position, |q| Point2::new(q.x, q.y)),
        }
    }
}

/// Which reference case produced the target, when the four-case inputs were given.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub(crate) struct ReferenceOut {
    case: &'static str,
    predicted: bool,
    goal: PoseJson,
}

/// The controller's target, and the reference that produced it when an observation was
/// given. `reference` holds the standoff and the configuration's reference rules.
pub(crate) fn target(
    p: &ProblemJson,
    robot: &Pose2,
    reference: ReferenceParams,
) -> Result<(Target, Option<ReferenceOut>), ProblemError> {
    let person = p.person.as_ref().map(PersonJson::prediction).transpose()?;
    match (p.goal, p.observation) {
        (Some(_), Some(_)) => Err(ProblemError::Invalid(
            "give either goal or observation (the four-case inputs), not both",
        )),
        (None, None) => Err(ProblemError::Invalid(
            "needs a goal, or an observation for the four-case reference logic",
        )),
        (Some(g), None) => Ok((
            Target {
                goal: Pose2::new(g.x, g.y, g.yaw),
                goal_velocity: Point2::new(p.goal_velocity.x, p.goal_velocity.y),
                goal_fixed: false,
                person,
                standoff: reference.standoff,
            },
            None,
        )),
        (None, Some(_)) if person.is_some() => Err(ProblemError::Invalid(
            "with an observation, the person comes from it and from track; leave person out",
        )),
        (None, Some(obs)) => {
            let core = |what| move |source| ProblemError::Core { what, source };
            let mut logic = ReferenceLogic::new(reference).map_err(core("reference parameters"))?;
            let track = p.track.as_ref().map(TrackJson::estimate);
            let r = logic
                .update(robot, &obs.observation(), track.as_ref())
                .map_err(core("reference logic"))?;
            let out = ReferenceOut {
                case: r.case.name(),
                predicted: r.predicted,
                goal: PoseJson {
                    x: r.goal.x,
                    y: r.goal.y,
                    yaw: r.goal.yaw,
                },
            };
            Ok((Target::from(&r), Some(out)))
        }
    }
}
