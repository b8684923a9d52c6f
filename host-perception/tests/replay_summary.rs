//! `subtrack replay --summary OUT.json` on the committed fixture: the JSON has exactly
//! the keys docs/formats.md lists, and its numbers agree with the scene's ground truth
//! (the fixture's truth file, written by the generator, not by the code under test).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use serde_json::Value;
use std::collections::BTreeSet;
use std::io::Cursor;
use std::path::PathBuf;
use subtrack_core::nmpc::NmpcParams;
use subtrack_perception::fusion::{NmpcController, PacketDetector};
use subtrack_perception::replay::synth::Truth;
use subtrack_perception::replay::{ReplayConfig, replay_with};

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

/// The key sets of the summary's tables in docs/formats.md, by table heading.
fn documented() -> Vec<(String, BTreeSet<String>)> {
    let doc = std::fs::read_to_string(
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../docs/formats.md"),
    )
    .unwrap();
    let start = doc.find("### Replay summary").expect("summary section");
    let section = &doc[start..];
    let end = section[4..].find("\n### ").map_or(section.len(), |e| e + 4);
    let mut out: Vec<(String, BTreeSet<String>)> = Vec::new();
    for line in section[..end].lines() {
        if let Some(h) = line.strip_prefix("#### ") {
            out.push((h.trim().to_owned(), BTreeSet::new()));
        } else if let Some(rest) = line.strip_prefix("| `")
            && let Some((key, _)) = rest.split_once('`')
        {
            out.last_mut().unwrap().1.insert(key.to_owned());
        }
    }
    out
}

fn keys(v: &Value) -> BTreeSet<String> {
    v.as_object().unwrap().keys().cloned().collect()
}

fn table<'a>(doc: &'a [(String, BTreeSet<String>)], name: &str) -> &'a BTreeSet<String> {
    &doc.iter().find(|(h, _)| h == name).unwrap().1
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

fn replay_with_summary(
    bytes: &[u8],
    path: &std::path::Path,
) -> subtrack_perception::replay::Summary {
    let cfg = ReplayConfig {
        progress: false,
        summary_json: Some(path.to_owned()),
        ..Default::default()
    };
    let (s, _) = replay_with(
        Cursor::new(bytes),
        bytes.len() as u64,
        Cursor::new(Vec::new()),
        &cfg,
        PacketDetector::default(),
        NmpcController::new(NmpcParams::default()).unwrap(),
    )
    .unwrap();
    s
}

#[test]
fn the_summary_has_the_documented_keys_and_the_true_numbers() {
    let bytes = std::fs::read(fixtures().join("person_walk.mcap")).unwrap();
    let truth: Truth =
        serde_json::from_slice(&std::fs::read(fixtures().join("person_walk.truth.json")).unwrap())
            .unwrap();
    let dir = std::env::temp_dir().join(format!("subtrack-summary-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("summary.json");
    let summary = replay_with_summary(&bytes, &path);
    let json: Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();

    // The key sets are exactly the documented ones.
    let doc = documented();
    assert_eq!(&keys(&json), table(&doc, "top level"));
    assert_eq!(json["schema"], "subtrack.replay_summary/1");
    let cycles = json["cycles"].as_array().unwrap();
    assert_eq!(cycles.len() as u64, summary.cycles);
    for c in cycles {
        assert_eq!(&keys(c), table(&doc, "cycle"), "{c}");
        assert_eq!(&keys(&c["control"]), table(&doc, "control"));
        if !c["track"].is_null() {
            assert_eq!(&keys(&c["track"]), table(&doc, "track"));
        }
        for e in c["event_clusters"].as_array().unwrap() {
            assert_eq!(&keys(e), table(&doc, "event cluster"));
        }
        for l in c["lidar_clusters"].as_array().unwrap() {
            assert_eq!(&keys(l), table(&doc, "LiDAR cluster"));
        }
        for p in c["pairs"].as_array().unwrap() {
            assert_eq!(&keys(p), table(&doc, "pair"));
        }
    }
    let counts = &json["counts"];
    assert_eq!(&keys(counts), table(&doc, "counts"));
    assert_eq!(counts["cycles"].as_u64().unwrap(), summary.cycles);
    assert_eq!(counts["fused"].as_u64().unwrap(), summary.fused);
    assert_eq!(counts["both"].as_u64().unwrap(), summary.cases[0]);
    assert_eq!(counts["clean"], true);

    // The numbers against the truth, scan by scan.
    let mut checked = 0;
    for (k, s) in truth.scans.iter().enumerate() {
        if !(s.in_camera && s.band_points > 0) || k < 2 {
            continue;
        }
        let mid = s.t_us + 50_000;
        let c = cycles
            .iter()
            .find(|c| c["t_us"].as_u64() == Some(mid))
            .unwrap_or_else(|| panic!("no cycle for scan {k}"));
        assert_eq!(c["case"], "both", "scan {k}: {c}");
        assert_eq!(c["pose_stale"], false);
        // The target: the vest's bands within 5 cm (as the MCAP's target is).
        let t = &c["target"][0];
        let e = (0..3)
            .map(|i| (f(&t[i]) - s.bands_world[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(e <= 0.05, "scan {k}: target {t} is {e:.3} m off");
        assert_eq!(c["target"][1], true);
        // The track: the person walks 3.5 cm per cycle; the filtered position is
        // within two cycles' walk of the truth.
        let tr = &c["track"];
        let p = &tr["position"];
        let e =
            ((f(&p[0]) - s.bands_world[0]).powi(2) + (f(&p[1]) - s.bands_world[1]).powi(2)).sqrt();
        assert!(e <= 0.07, "scan {k}: track {p} is {e:.3} m off");
        assert!(tr["id"].as_u64().unwrap() >= 1);
        let cov = &tr["covariance"];
        for i in 0..4 {
            assert!(f(&cov[i][i]) > 0.0, "{cov}");
            for j in 0..4 {
                assert!((f(&cov[i][j]) - f(&cov[j][i])).abs() <= 1e-6 * f(&cov[i][i]).max(1e-6));
            }
        }
        // Each pair's bearings are its clusters' bearings and differ by at most the cost
        // and the 5° gate.
        let pairs = c["pairs"].as_array().unwrap();
        assert!(!pairs.is_empty(), "scan {k}: no pair");
        for pr in pairs {
            let ev = &c["event_clusters"][pr["event"].as_u64().unwrap() as usize];
            let li = &c["lidar_clusters"][pr["lidar"].as_u64().unwrap() as usize];
            assert_eq!(pr["event_bearing"], ev["bearing"]);
            assert_eq!(pr["lidar_bearing"], li["bearing"]);
            let d = (f(&pr["event_bearing"]) - f(&pr["lidar_bearing"])).abs();
            assert!(d <= f(&pr["cost"]) + 1e-6 && d <= 5f64.to_radians(), "{pr}");
        }
        // The NMPC solved, and planned to keep its distance from the person.
        let ctl = &c["control"];
        assert!(
            ["converged", "iteration_limit"].contains(&ctl["status"].as_str().unwrap()),
            "{ctl}"
        );
        assert!(ctl["sqp_iterations"].as_u64().unwrap() >= 1);
        assert!(f(&ctl["min_predicted_distance"]) > 0.5, "{ctl}");
        checked += 1;
    }
    assert!(checked >= 17, "only {checked} scans checked");
}
