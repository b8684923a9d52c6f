//! `subtrack nmpc --problem FILE.json`: solve one NMPC problem and print the plan as
//! JSON — the tool for tuning the controller. The schema is in `docs/nmpc.md`.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};
use subtrack_core::nmpc::{Nmpc, NmpcParams, RealField, Solution, Target, Twist};
use subtrack_core::reference::{
    Observation, PersonEstimate, PersonPrediction, ReferenceLogic, ReferenceParams,
};
use subtrack_core::{Point2, Point3, Pose2};

/// Arguments of `subtrack nmpc`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The problem to solve (JSON; see docs/nmpc.md).
    #[arg(long, value_name = "FILE")]
    problem: PathBuf,
    /// Solve this many times from the same cold start and report the fastest time.
    #[arg(long, default_value_t = 1)]
    repeat: u32,
}

/// The horizons the command can solve (the horizon is a compile-time size of the core).
const HORIZONS: [usize; 3] = [20, 40, 60];

#[derive(Debug, Clone, Copy, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct PoseJson {
    x: f32,
    y: f32,
    yaw: f32,
}

#[derive(Debug, Clone, Copy, Deserialize, Serialize, Default)]
#[serde(deny_unknown_fields)]
struct XyJson {
    x: f32,
    y: f32,
}

#[derive(Debug, Clone, Copy, Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct TwistJson {
    v: f32,
    omega: f32,
}

/// One observed person position, for a trajectory.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
struct SampleJson {
    /// Seconds, relative to now (≤ 0 for the past).
    t: f32,
    x: f32,
    y: f32,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct PersonJson {
    position: Option<XyJson>,
    velocity: Option<XyJson>,
    /// Past positions; position and velocity come from a least-squares line through them.
    trajectory: Option<Vec<SampleJson>>,
}

/// The four-case inputs: what the sensors saw this cycle, as the reference logic takes it.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
enum ObservationJson {
    Both { x: f32, y: f32 },
    CameraOnly { bearing: f32 },
    LidarOnly { x: f32, y: f32 },
    None,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
struct TrackJson {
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

/// Every field of `NmpcParams`, optional; absent ones keep their defaults.
#[derive(Debug, Clone, Copy, Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct ParamsJson {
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
    restore_trials: Option<u32>,
    restore_iterations: Option<u32>,
    sqp_tolerance: Option<f32>,
    qp_max_iterations: Option<u32>,
    qp_rho: Option<f32>,
    qp_eps_abs: Option<f32>,
    qp_eps_rel: Option<f32>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct Problem {
    #[serde(default = "default_horizon")]
    horizon: usize,
    #[serde(default = "default_dt")]
    dt: f32,
    #[serde(default = "default_scalar")]
    scalar: String,
    state: PoseJson,
    #[serde(default)]
    previous_input: TwistJson,
    goal: Option<PoseJson>,
    #[serde(default)]
    goal_velocity: XyJson,
    observation: Option<ObservationJson>,
    track: Option<TrackJson>,
    person: Option<PersonJson>,
    #[serde(default = "default_standoff")]
    standoff: f32,
    #[serde(default)]
    params: ParamsJson,
    /// The previous cycle's planned inputs (`horizon` of them): a warm solve.
    warm_start: Option<Vec<TwistJson>>,
}

fn default_horizon() -> usize {
    40
}
fn default_dt() -> f32 {
    0.05
}
fn default_scalar() -> String {
    "f64".into()
}
fn default_standoff() -> f32 {
    1.5
}

#[derive(Debug, Serialize)]
struct TwistOut {
    v: f64,
    omega: f64,
}

#[derive(Debug, Serialize)]
struct StateOut {
    t: f64,
    x: f64,
    y: f64,
    yaw: f64,
}

#[derive(Debug, Serialize)]
struct ReferenceOut {
    case: &'static str,
    predicted: bool,
    goal: PoseJson,
}

#[derive(Debug, Serialize)]
struct Output {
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

fn params(p: &Problem) -> NmpcParams {
    let mut n = NmpcParams {
        dt: p.dt,
        ..NmpcParams::default()
    };
    let j = &p.params;
    macro_rules! set {
        ($($field:ident),*) => { $( if let Some(v) = j.$field { n.$field = v; } )* };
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
        restore_trials,
        restore_iterations,
        sqp_tolerance
    );
    if let Some(v) = j.qp_max_iterations {
        n.qp.max_iterations = v;
    }
    if let Some(v) = j.qp_rho {
        n.qp.rho = v;
    }
    if let Some(v) = j.qp_eps_abs {
        n.qp.eps_abs = v;
    }
    if let Some(v) = j.qp_eps_rel {
        n.qp.eps_rel = v;
    }
    n
}

/// Position now and velocity of a person from a trajectory: a least-squares line.
fn fit(samples: &[SampleJson]) -> anyhow::Result<PersonPrediction> {
    let Some(last) = samples.iter().max_by(|a, b| a.t.total_cmp(&b.t)) else {
        bail!("person.trajectory is empty");
    };
    if samples.len() == 1 {
        return Ok(PersonPrediction {
            position: Point2::new(last.x, last.y),
            velocity: Point2::default(),
        });
    }
    let n = samples.len() as f64;
    let mt = samples.iter().map(|s| s.t as f64).sum::<f64>() / n;
    let mx = samples.iter().map(|s| s.x as f64).sum::<f64>() / n;
    let my = samples.iter().map(|s| s.y as f64).sum::<f64>() / n;
    let stt: f64 = samples.iter().map(|s| (s.t as f64 - mt).powi(2)).sum();
    if stt <= 0.0 {
        bail!("person.trajectory needs samples at two or more distinct times");
    }
    let vx = samples
        .iter()
        .map(|s| (s.t as f64 - mt) * (s.x as f64 - mx))
        .sum::<f64>()
        / stt;
    let vy = samples
        .iter()
        .map(|s| (s.t as f64 - mt) * (s.y as f64 - my))
        .sum::<f64>()
        / stt;
    // Position at t = 0 ("now"), on the fitted line.
    let x = mx - vx * mt;
    let y = my - vy * mt;
    Ok(PersonPrediction {
        position: Point2::new(x as f32, y as f32),
        velocity: Point2::new(vx as f32, vy as f32),
    })
}

fn person(p: &Problem) -> anyhow::Result<Option<PersonPrediction>> {
    let Some(j) = &p.person else { return Ok(None) };
    match (&j.trajectory, j.position) {
        (Some(_), Some(_)) => {
            bail!("person: give either position (+ velocity) or trajectory, not both")
        }
        (Some(t), None) => {
            if j.velocity.is_some() {
                bail!("person: velocity comes from the trajectory; leave it out");
            }
            fit(t).map(Some)
        }
        (None, Some(pos)) => Ok(Some(PersonPrediction {
            position: Point2::new(pos.x, pos.y),
            velocity: j
                .velocity
                .map_or(Point2::default(), |v| Point2::new(v.x, v.y)),
        })),
        (None, None) => bail!("person: needs position (+ velocity) or trajectory"),
    }
}

/// The target, and the reference that produced it when the four-case inputs were given.
fn target(p: &Problem, robot: &Pose2) -> anyhow::Result<(Target, Option<ReferenceOut>)> {
    let person = person(p)?;
    match (p.goal, p.observation) {
        (Some(_), Some(_)) => {
            bail!("give either goal or observation (the four-case inputs), not both")
        }
        (None, None) => bail!("needs a goal, or an observation for the four-case reference logic"),
        (Some(g), None) => Ok((
            Target {
                goal: Pose2::new(g.x, g.y, g.yaw),
                goal_velocity: Point2::new(p.goal_velocity.x, p.goal_velocity.y),
                goal_fixed: false,
                person,
                standoff: p.standoff,
            },
            None,
        )),
        (None, Some(obs)) => {
            if person.is_some() {
                bail!(
                    "with an observation, the person comes from it and from track; leave person out"
                );
            }
            let obs = match obs {
                ObservationJson::Both { x, y } => Observation::Both {
                    person: Point3::new(x, y, 0.0),
                },
                ObservationJson::CameraOnly { bearing } => Observation::CameraOnly { bearing },
                ObservationJson::LidarOnly { x, y } => Observation::LidarOnly {
                    person: Point3::new(x, y, 0.0),
                },
                ObservationJson::None => Observation::None,
            };
            let track = p.track.map(|t| PersonEstimate {
                position: Point2::new(t.position.x, t.position.y),
                velocity: Point2::new(t.velocity.x, t.velocity.y),
                coasting: t.coasting,
                unranged_s: t.unranged_s,
                last_ranged: t
                    .last_ranged
                    .map_or(Point2::new(t.position.x, t.position.y), |q| {
                        Point2::new(q.x, q.y)
                    }),
            });
            let mut logic = ReferenceLogic::new(ReferenceParams {
                standoff: p.standoff,
                ..ReferenceParams::default()
            })
            .context("reference parameters")?;
            let r = logic
                .update(robot, &obs, track.as_ref())
                .context("reference logic")?;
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

/// Solves with horizon `H` in scalar `T`, `repeat` times from the same start (cold, or
/// the warm start when given).
fn solve<T, const H: usize>(
    params: NmpcParams,
    pose: &Pose2,
    u: Twist<f32>,
    target: &Target,
    repeat: u32,
    warm: Option<&[Twist<f32>]>,
) -> anyhow::Result<(Solution<T, H>, f64)>
where
    T: RealField + Copy + Into<f64>,
{
    let mut best = f64::INFINITY;
    let mut last = None;
    for _ in 0..repeat.max(1) {
        let mut nmpc = Nmpc::<T, H>::new(params).context("NMPC parameters")?;
        if let Some(w) = warm {
            nmpc.set_warm_start(w)
                .with_context(|| format!("warm_start: {} inputs for a horizon of {H}", w.len()))?;
        }
        let start = Instant::now();
        let sol = nmpc.solve(pose, u, target).context("NMPC inputs")?;
        best = best.min(start.elapsed().as_secs_f64() * 1e6);
        last = Some(sol);
    }
    let Some(sol) = last else {
        bail!("no solve ran")
    };
    Ok((sol, best))
}

fn output<T: Into<f64> + Copy, const H: usize>(
    sol: &Solution<T, H>,
    time_us: f64,
    p: &Problem,
) -> Output {
    let dt = p.dt as f64;
    let md: f64 = sol.min_distance.into();
    Output {
        status: sol.status.name(),
        horizon: H,
        dt: p.dt,
        scalar: p.scalar.clone(),
        sqp_iterations: sol.sqp_iterations,
        qp_iterations: sol.qp_iterations,
        cost: sol.cost.into(),
        min_distance: md.is_finite().then_some(md),
        max_violation: sol.max_violation.into(),
        solve_time_us: time_us,
        command: TwistOut {
            v: sol.command.v.into(),
            omega: sol.command.omega.into(),
        },
        inputs: sol
            .inputs
            .iter()
            .map(|i| TwistOut {
                v: i.v.into(),
                omega: i.omega.into(),
            })
            .collect(),
        states: sol
            .states
            .iter()
            .enumerate()
            .map(|(k, s)| StateOut {
                t: dt * (k + 1) as f64,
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

/// Runs `subtrack nmpc`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&args.problem)
        .with_context(|| format!("reading {}", args.problem.display()))?;
    let problem: Problem = serde_json::from_str(&text)
        .with_context(|| format!("parsing {}", args.problem.display()))?;
    let pose = Pose2::new(problem.state.x, problem.state.y, problem.state.yaw);
    let u = Twist {
        v: problem.previous_input.v,
        omega: problem.previous_input.omega,
    };
    let (target, reference) =
        target(&problem, &pose).with_context(|| format!("in {}", args.problem.display()))?;
    let params = params(&problem);
    params.validate().context("NMPC parameters")?;
    let warm: Option<Vec<Twist<f32>>> = problem.warm_start.as_ref().map(|w| {
        w.iter()
            .map(|t| Twist {
                v: t.v,
                omega: t.omega,
            })
            .collect()
    });
    macro_rules! go {
        ($t:ty, $h:literal) => {{
            let (sol, us) =
                solve::<$t, $h>(params, &pose, u, &target, args.repeat, warm.as_deref())?;
            output(&sol, us, &problem)
        }};
    }
    let mut out = match (problem.scalar.as_str(), problem.horizon) {
        ("f64", 20) => go!(f64, 20),
        ("f64", 40) => go!(f64, 40),
        ("f64", 60) => go!(f64, 60),
        ("f32", 20) => go!(f32, 20),
        ("f32", 40) => go!(f32, 40),
        ("f32", 60) => go!(f32, 60),
        ("f32" | "f64", h) => {
            bail!("horizon {h} is not built in: choose one of {HORIZONS:?} steps")
        }
        (s, _) => bail!("scalar {s:?} is not supported: choose \"f32\" or \"f64\""),
    };
    out.reference = reference;
    out.person = target.person.map(|p| XyJson {
        x: p.position.x,
        y: p.position.y,
    });
    out.person_velocity = target.person.map(|p| XyJson {
        x: p.velocity.x,
        y: p.velocity.y,
    });
    outln!("{}", serde_json::to_string_pretty(&out)?)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
    use super::*;

    fn parse(text: &str) -> Problem {
        serde_json::from_str(text).unwrap()
    }

    #[test]
    fn the_documented_examples_parse_and_solve() {
        for text in [
            include_str!("../../docs/examples/nmpc_follow.json"),
            include_str!("../../docs/examples/nmpc_charge.json"),
        ] {
            let p = parse(text);
            let pose = Pose2::new(p.state.x, p.state.y, p.state.yaw);
            let (target, _) = target(&p, &pose).unwrap();
            let (sol, _) =
                solve::<f64, 40>(params(&p), &pose, Twist::default(), &target, 1, None).unwrap();
            let out = output(&sol, 1.0, &p);
            assert_eq!(out.inputs.len(), 40);
            assert!(out.command.v.is_finite());
        }
    }

    #[test]
    fn a_warm_start_takes_the_real_time_path() {
        let p = parse(include_str!("../../docs/examples/nmpc_follow.json"));
        let pose = Pose2::new(p.state.x, p.state.y, p.state.yaw);
        let (target, _) = target(&p, &pose).unwrap();
        let (cold, _) =
            solve::<f64, 40>(params(&p), &pose, Twist::default(), &target, 1, None).unwrap();
        let plan: Vec<Twist<f32>> = cold
            .inputs
            .iter()
            .map(|u| Twist {
                v: u.v as f32,
                omega: u.omega as f32,
            })
            .collect();
        let (warm, _) =
            solve::<f64, 40>(params(&p), &pose, Twist::default(), &target, 1, Some(&plan)).unwrap();
        assert!(cold.sqp_iterations > 1, "{}", cold.sqp_iterations);
        assert_eq!(warm.sqp_iterations, 1);
        let err = solve::<f64, 40>(
            params(&p),
            &pose,
            Twist::default(),
            &target,
            1,
            Some(&plan[1..]),
        )
        .unwrap_err();
        assert!(
            format!("{err:#}").contains("warm_start: 39 inputs"),
            "{err:#}"
        );
    }

    #[test]
    fn a_trajectory_is_fitted_by_a_line() {
        let s = [
            SampleJson {
                t: -0.2,
                x: 2.3,
                y: 1.0,
            },
            SampleJson {
                t: -0.1,
                x: 2.15,
                y: 1.1,
            },
            SampleJson {
                t: 0.0,
                x: 2.0,
                y: 1.2,
            },
        ];
        let p = fit(&s).unwrap();
        assert!((p.velocity.x + 1.5).abs() < 1e-4 && (p.velocity.y - 1.0).abs() < 1e-4);
        assert!((p.position.x - 2.0).abs() < 1e-4 && (p.position.y - 1.2).abs() < 1e-4);
        assert!(fit(&[]).is_err());
    }

    #[test]
    fn contradictory_or_unknown_inputs_are_refused() {
        let both =
            r#"{"state":{"x":0,"y":0,"yaw":0},"goal":{"x":1,"y":0,"yaw":0},"observation":"none"}"#;
        let p = parse(both);
        assert!(target(&p, &Pose2::default()).is_err());
        let unknown = r#"{"state":{"x":0,"y":0,"yaw":0},"goal":{"x":1,"y":0,"yaw":0},"speed":3}"#;
        assert!(serde_json::from_str::<Problem>(unknown).is_err());
    }
}
