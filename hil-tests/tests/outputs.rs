//! Every file the demo, a simulation and a replay write, checked by readers nobody here
//! wrote: `tests-py/ros/bag_check.py` (rosbag2's reader preconditions with the `mcap`
//! reader; every cdr message decoded and re-serialised byte for byte by rosbags' Humble
//! and Jazzy type stores) on each ROS 2 bag, and `tests-py/foxglove/validate.mjs`
//! (official @foxglove/schemas, ajv) on each Foxglove file. Both carry one frame tree:
//! `odom → base_link → os_sensor → os_lidar`, `base_link → camera`.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use subtrack_core::nmpc::NmpcParams;
use subtrack_hil::{harness, scenario};
use subtrack_perception::replay::{ReplayConfig, replay_file};

fn workspace() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("subtrack-out-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn lines(out: std::process::Output, what: &str) -> Vec<Value> {
    let stdout = String::from_utf8(out.stdout).unwrap();
    assert!(
        out.status.success(),
        "{what}: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

fn bag_check(files: &[&Path]) -> Vec<Value> {
    let out = Command::new(subtrack_testkit::python())
        .arg(workspace().join("tests-py/ros/bag_check.py"))
        .args(files)
        .output()
        .unwrap();
    lines(out, "bag_check.py")
}

fn foxglove_check(files: &[&Path]) -> Vec<Value> {
    let out = Command::new("node")
        .arg(subtrack_testkit::foxglove_validator())
        .args(files)
        .output()
        .expect("node");
    lines(out, "validate.mjs")
}

fn strings(v: &Value) -> Vec<String> {
    let mut s: Vec<String> = v
        .as_array()
        .map(|a| a.iter().map(|x| x.as_str().unwrap().to_owned()).collect())
        .unwrap_or_default();
    s.sort();
    s
}

const STATIC_EDGES: [&str; 3] = [
    "base_link>camera",
    "base_link>os_sensor",
    "os_sensor>os_lidar",
];

/// The bag's rules, its topics and its frames; its clouds `point_step` bytes a point.
fn assert_bag(b: &Value, point_step: u64) {
    assert_eq!(b["bag"], true, "{b}");
    assert!(b["errors"].as_array().unwrap().is_empty(), "{b}");
    assert_eq!(
        b["point_steps"]["/ouster/points"],
        serde_json::json!([point_step]),
        "{b}"
    );
    for t in [
        "/tf",
        "/tf_static",
        "/ouster/points",
        "/event_camera/events",
        "/odom",
    ] {
        assert!(
            b["topics"][t]["count"].as_u64().unwrap_or(0) >= 1,
            "{t}: {b}"
        );
    }
    assert_eq!(strings(&b["tf_edges"]["/tf_static"]), STATIC_EDGES, "{b}");
    assert_eq!(strings(&b["tf_edges"]["/tf"]), ["odom>base_link"], "{b}");
    assert_eq!(
        strings(&b["frames"]["/ouster/points"]),
        ["os_sensor"],
        "{b}"
    );
    assert_eq!(
        strings(&b["frames"]["/event_camera/events"]),
        ["camera"],
        "{b}"
    );
    assert_eq!(strings(&b["frames"]["/odom"]), ["odom"], "{b}");
    // Offered QoS as rosbag2 parses it: /tf_static transient-local (1), so `ros2 bag
    // play` latches the tree for late subscribers, the rest volatile (2); the sensors
    // best effort (2) as their drivers publish, the rest reliable (1).
    let qos = b["qos"].as_object().unwrap();
    assert_eq!(qos.len(), b["topics"].as_object().unwrap().len(), "{b}");
    for (t, q) in qos {
        let durability = if t == "/tf_static" { 1 } else { 2 };
        let sensor = matches!(t.as_str(), "/ouster/points" | "/event_camera/events");
        let reliability = if sensor { 2 } else { 1 };
        assert_eq!(
            q,
            &serde_json::json!({"reliability": reliability, "durability": durability}),
            "{t}"
        );
    }
    // The follower's results, as standard ROS 2 messages in the world frame.
    for (t, ty) in [
        ("/subtrack/target_pose", "geometry_msgs/msg/PoseStamped"),
        ("/subtrack/reference", "geometry_msgs/msg/PoseStamped"),
        ("/subtrack/predicted_path", "nav_msgs/msg/Path"),
        ("/subtrack/cmd_vel", "geometry_msgs/msg/Twist"),
        ("/subtrack/markers", "visualization_msgs/msg/MarkerArray"),
    ] {
        assert_eq!(b["topics"][t]["type"], ty, "{t}: {b}");
        assert!(b["topics"][t]["count"].as_u64().unwrap() >= 10, "{t}: {b}");
        if !matches!(t, "/subtrack/cmd_vel" | "/subtrack/markers") {
            assert_eq!(strings(&b["frames"][t]), ["odom"], "{t}: {b}");
        }
    }
    // Only the camera driver's own type is missing from rosbags' stores.
    assert_eq!(
        strings(&b["registered"]),
        ["event_camera_msgs/msg/EventPacket"],
        "{b}"
    );
}

/// The demo's event images (`sensor_msgs/msg/Image`, rgb8, the sensor's size, in the
/// camera frame, with events drawn) and the configured calibration beside them.
fn assert_event_images(b: &Value) {
    let images = b["topics"]["/subtrack/events/image"]["count"]
        .as_u64()
        .unwrap_or(0);
    let cycles = b["topics"]["/subtrack/reference"]["count"]
        .as_u64()
        .unwrap();
    // One per cycle with an event window: all but the first few of the demo's.
    assert!(
        images + 10 >= cycles && images <= cycles,
        "{images} of {cycles}"
    );
    assert_eq!(
        b["topics"]["/subtrack/events/camera_info"]["count"], images,
        "{b}"
    );
    let i = &b["images"]["/subtrack/events/image"];
    assert_eq!(i["sizes"], serde_json::json!([[1280, 720]]), "{b}");
    assert_eq!(i["encodings"], serde_json::json!(["rgb8"]), "{b}");
    assert!(i["lit_max"].as_u64().unwrap() > 1_000, "{b}");
    assert_eq!(strings(&b["frames"]["/subtrack/events/image"]), ["camera"]);
    let c = &b["camera_info"]["/subtrack/events/camera_info"];
    // The shipped configuration's intrinsics (config/pioneer3at-os0-evk4.toml).
    assert_eq!(
        c["k"],
        serde_json::json!([823.0, 0.0, 640.0, 0.0, 823.0, 360.0, 0.0, 0.0, 1.0]),
        "{b}"
    );
    assert_eq!(c["size"], serde_json::json!([1280, 720]), "{b}");
}

/// The leaves of a layout's mosaic (panel ids).
fn mosaic_leaves(node: &Value, out: &mut Vec<String>) {
    match node {
        Value::String(id) => out.push(id.clone()),
        Value::Object(o) => {
            for k in ["first", "second"] {
                mosaic_leaves(&o[k], out);
            }
        }
        other => panic!("layout node {other}"),
    }
}

/// Every topic the shipped layout (`docs/foxglove-layout.json`) names is one the demo's
/// bag writes, with the type its panel draws; the frames it follows are in the tree;
/// its mosaic places each configured panel once.
fn assert_layout_fits(b: &Value) {
    let text = std::fs::read_to_string(workspace().join("docs/foxglove-layout.json")).unwrap();
    let l: Value = serde_json::from_str(&text).unwrap();
    let panels = l["configById"].as_object().unwrap();
    let mut named = Vec::new();
    for p in panels.values() {
        named.extend(
            p["topics"]
                .as_object()
                .into_iter()
                .flat_map(|t| t.keys().cloned()),
        );
        let im = &p["imageMode"];
        for k in ["imageTopic", "calibrationTopic"] {
            named.extend(im[k].as_str().map(str::to_owned));
        }
        named.extend(
            im["annotations"]
                .as_object()
                .into_iter()
                .flat_map(|t| t.keys().cloned()),
        );
        for path in p["paths"].as_array().into_iter().flatten() {
            let v = path["value"].as_str().unwrap();
            named.push(v.split_once('.').unwrap().0.to_owned());
        }
    }
    assert!(named.len() >= 9, "{named:?}");
    for t in &named {
        assert!(
            b["topics"][t]["count"].as_u64().unwrap_or(0) > 0,
            "the layout names {t}, which the demo's bag does not write: {b}"
        );
    }
    for (t, ty) in [
        ("/subtrack/events/image", "sensor_msgs/msg/Image"),
        ("/subtrack/events/camera_info", "sensor_msgs/msg/CameraInfo"),
        ("/subtrack/target_distance", "std_msgs/msg/Float64"),
        ("/subtrack/cmd_vel", "geometry_msgs/msg/Twist"),
        ("/ouster/points", "sensor_msgs/msg/PointCloud2"),
    ] {
        assert!(named.iter().any(|n| n == t), "{t} not in the layout");
        assert_eq!(b["topics"][t]["type"], ty, "{t}");
    }
    let scene = &l["configById"]["3D!scene"];
    for f in [&scene["followTf"], &scene["layers"]["grid"]["frameId"]] {
        let f = f.as_str().unwrap();
        let in_tree = b["tf_edges"]["/tf"]
            .as_array()
            .unwrap()
            .iter()
            .chain(b["tf_edges"]["/tf_static"].as_array().unwrap())
            .any(|e| e.as_str().unwrap().split('>').any(|x| x == f));
        assert!(in_tree, "the layout follows {f}, not in the bag's tree");
    }
    let mut leaves = Vec::new();
    mosaic_leaves(&l["layout"], &mut leaves);
    leaves.sort();
    let mut ids: Vec<_> = panels.keys().cloned().collect();
    ids.sort();
    assert_eq!(leaves, ids);
}

#[test]
fn demo_and_its_replays_are_valid_for_their_readers() {
    let d = scratch("demo");
    let scn = scenario::by_name("demo").unwrap();
    harness::run_to_dir(&scn, 1, &d).unwrap();
    let run = d.join("run.mcap");
    let mut replays = Vec::new();
    for copy_inputs in [false, true] {
        let out = d.join(format!("replay-{copy_inputs}.mcap"));
        let cfg = ReplayConfig {
            progress: false,
            copy_inputs,
            ..Default::default()
        };
        let s = replay_file(&run, &out, &cfg, NmpcParams::default()).unwrap();
        assert!(s.is_clean(), "{s}");
        replays.push(out);
    }
    let bags = bag_check(&[&run, &replays[0], &replays[1]]);
    // The demo's default: compact clouds (x, y, z, reflectivity).
    assert_bag(&bags[0], 13);
    assert_event_images(&bags[0]);
    assert_layout_fits(&bags[0]);
    // The replay outputs are Foxglove files, and say so: not the ros2 profile.
    for b in &bags[1..] {
        assert_eq!(b["bag"], false, "{b}");
    }
    let fox = foxglove_check(&[&run, &replays[0], &replays[1]]);
    // The bag holds cdr only; the validator read every message of it.
    assert_eq!(
        fox[0]["encodings"]
            .as_object()
            .unwrap()
            .keys()
            .collect::<Vec<_>>(),
        ["cdr"]
    );
    for f in &fox {
        assert!(f["errors"].as_array().unwrap().is_empty(), "{f}");
    }
    // With --copy-inputs the input's /tf_static (tf2_msgs/TFMessage, cdr) is copied on
    // its own channel beside the Foxglove one.
    assert_eq!(
        fox[2]["by_schema"]["tf2_msgs/msg/TFMessage"], 1,
        "{}",
        fox[2]
    );
    for f in &fox[1..] {
        assert_eq!(strings(&f["tf_edges"]["/tf_static"]), STATIC_EDGES, "{f}");
        assert_eq!(strings(&f["tf_edges"]["/tf"]), ["odom>base_link"], "{f}");
        assert!(
            f["by_schema"]["foxglove.SceneUpdate"].as_u64().unwrap() > 100,
            "{f}"
        );
        // The event image of every cycle with a window, and the calibration beside it.
        let images = f["by_schema"]["foxglove.RawImage"].as_u64().unwrap_or(0);
        assert!(images > 600, "{f}");
        assert_eq!(f["by_schema"]["foxglove.CameraCalibration"], images, "{f}");
        assert_eq!(strings(&f["frames"]["/subtrack/events/image"]), ["camera"]);
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_simulation_log_is_a_ros2_bag() {
    let d = scratch("sim");
    let scn = scenario::smoke();
    harness::run_to_dir_with(&scn, 7, &d, harness::PointRecord::Full).unwrap();
    let bags = bag_check(&[&d.join("run.mcap")]);
    // `--record-points full`: ouster-ros's 48-byte points.
    assert_bag(&bags[0], 48);
    for t in ["/subtrack/sim/truth", "/subtrack/sim/cycle"] {
        assert_eq!(bags[0]["topics"][t]["type"], "std_msgs/msg/String", "{t}");
    }
    let _ = std::fs::remove_dir_all(&d);
}
