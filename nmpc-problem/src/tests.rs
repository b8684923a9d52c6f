#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use super::*;

const FOLLOW: &str = include_str!("../../docs/examples/nmpc_follow.json");
const CHARGE: &str = include_str!("../../docs/examples/nmpc_charge.json");

fn solve(text: &str) -> Report {
    parse(text, &Defaults::default()).unwrap().solve(1).unwrap()
}

#[test]
fn the_documented_examples_parse_and_solve() {
    for text in [FOLLOW, CHARGE] {
        let out = solve(text);
        assert_eq!(out.inputs().count(), 40);
        assert!(out.command().0.is_finite());
    }
}

#[test]
fn a_warm_start_takes_the_real_time_path() {
    let cold = solve(FOLLOW);
    assert!(cold.sqp_iterations() > 1, "{}", cold.sqp_iterations());
    let mut value: serde_json::Value = serde_json::from_str(FOLLOW).unwrap();
    let plan: Vec<serde_json::Value> = cold
        .inputs()
        .map(|(v, omega)| serde_json::json!({ "v": v, "omega": omega }))
        .collect();
    value["warm_start"] = serde_json::Value::from(plan[..].to_vec());
    let warm = solve(&value.to_string());
    assert_eq!(warm.sqp_iterations(), 1);
    value["warm_start"] = serde_json::Value::from(plan[1..].to_vec());
    let err = parse(&value.to_string(), &Defaults::default())
        .unwrap()
        .solve(1)
        .unwrap_err();
    assert!(err.to_string().contains("warm_start: 39 inputs"), "{err}");
}

#[test]
fn a_trajectory_is_fitted_by_a_line() {
    let s = |t, x, y| input::SampleJson { t, x, y };
    let p = input::fit(&[s(-0.2, 2.3, 1.0), s(-0.1, 2.15, 1.1), s(0.0, 2.0, 1.2)]).unwrap();
    assert!((p.velocity.x + 1.5).abs() < 1e-4 && (p.velocity.y - 1.0).abs() < 1e-4);
    assert!((p.position.x - 2.0).abs() < 1e-4 && (p.position.y - 1.2).abs() < 1e-4);
    assert!(input::fit(&[]).is_err());
}

#[test]
fn contradictory_or_unknown_inputs_are_refused() {
    let both =
        r#"{"state":{"x":0,"y":0,"yaw":0},"goal":{"x":1,"y":0,"yaw":0},"observation":"none"}"#;
    let err = parse(both, &Defaults::default())
        .unwrap()
        .solve(1)
        .unwrap_err();
    assert!(err.to_string().contains("not both"), "{err}");
    let unknown = r#"{"state":{"x":0,"y":0,"yaw":0},"goal":{"x":1,"y":0,"yaw":0},"speed":3}"#;
    let err = parse(unknown, &Defaults::default()).unwrap_err();
    assert!(err.to_string().contains("speed"), "{err}");
}

#[test]
fn a_number_beyond_f32_is_refused_by_its_path() {
    let mut value: serde_json::Value = serde_json::from_str(FOLLOW).unwrap();
    value["track"]["position"]["x"] = serde_json::json!(1e39);
    let err = parse(&value.to_string(), &Defaults::default()).unwrap_err();
    let text = err.to_string();
    assert!(
        matches!(err, ProblemError::OutOfRange { .. })
            && text.starts_with("track.position.x = 1e39"),
        "{text}"
    );
}

#[test]
fn what_the_file_leaves_out_comes_from_the_defaults() {
    // The follow example without its own standoff, horizon and speed limit.
    let mut value: serde_json::Value = serde_json::from_str(FOLLOW).unwrap();
    let obj = value.as_object_mut().unwrap();
    for key in ["standoff", "horizon"] {
        obj.remove(key);
    }
    obj["params"].as_object_mut().unwrap().remove("v_max");
    let text = value.to_string();
    let mut defaults = Defaults::default();
    defaults.reference.standoff = 3.0;
    defaults.reference.follow_distance = 3.5;
    defaults.horizon = 20;
    defaults.params.v_max = 0.4;
    let p = parse(&text, &defaults).unwrap();
    assert_eq!(p.params().v_max, 0.4);
    let out = p.solve(1).unwrap();
    assert_eq!(out.inputs().count(), 20);
    assert!(out.inputs().all(|(v, _)| v <= 0.4 + 1e-6));
    let near = parse(&text, &Defaults::default())
        .unwrap()
        .solve(1)
        .unwrap();
    let travel = |r: &Report| r.inputs().map(|(v, _)| v).sum::<f64>() * 0.05;
    // The person is 2.63 m away, walking away at 0.73 m/s: a 3 m standoff backs the robot
    // off, the built-in 1.5 m one follows.
    assert!(
        travel(&out) < 0.0 && travel(&near) > 1.0,
        "{} {}",
        travel(&out),
        travel(&near)
    );
}
