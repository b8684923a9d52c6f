//! subtrack's ROS 2 CDR encoders, decoders, schemas and MCAP output checked against an
//! independent implementation: the `rosbags` Python package (and the `mcap` package's
//! reader), run from the workspace's virtual environment.
//!
//! Python comes from `subtrack_testkit::python()` (`$SUBTRACK_PYTHON`, else the workspace's
//! `.venv`, created from `tests-py/requirements.txt` on first use).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use serde_json::{Value, json};
use std::borrow::Cow;
use std::path::{Path, PathBuf};
use std::process::Command;
use subtrack_perception::fusion::{PacketDetector, Pursuit};
use subtrack_perception::lidar::{OusterPoint, ouster_fields};
use subtrack_perception::replay::{ReplayConfig, replay_file_with};
use subtrack_perception::ros::{EventPacket, Header, Odometry, PointCloud2, Pose, PoseStamped};

fn workspace() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn python() -> PathBuf {
    subtrack_testkit::python()
}

fn peer(args: &[&str]) -> String {
    let script = workspace().join("tests-py/ros").join(args[0]);
    let out = Command::new(python())
        .arg(&script)
        .args(&args[1..])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{} failed: {}",
        script.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("subtrack-ros-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn header_json(h: &Header) -> Value {
    json!({"stamp": {"sec": h.stamp.sec, "nanosec": h.stamp.nanosec}, "frame_id": h.frame_id})
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

fn pose_json(p: &Pose) -> Value {
    let [x, y, z] = p.position;
    let [qx, qy, qz, qw] = p.orientation;
    json!({"position": {"x": x, "y": y, "z": z}, "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}})
}

/// Messages with awkward sizes: every string length mod 4, odd payloads, NaN-free
/// non-trivial floats, so each alignment rule is exercised.
fn specs() -> Vec<Value> {
    let mut v = Vec::new();
    for (i, frame) in ["", "a", "ab", "abc", "os_lidar"].iter().enumerate() {
        let h = Header::new(1_700_000_123_456_789_000 + i as u64 * 7, frame);
        let mut data = Vec::new();
        for k in 0..(3 + i) {
            OusterPoint {
                xyz: [k as f32 * 0.5, -1.25, 3.0e-3],
                intensity: 812.5,
                t: 48_828 * k as u32,
                reflectivity: 250 - k as u16,
                ring: k as u16,
                ambient: 17,
                range_mm: 1234 + k as u32,
            }
            .write_le(&mut data);
        }
        let n = (3 + i) as u32;
        let pc = PointCloud2 {
            header: h.clone(),
            height: 1,
            width: n,
            fields: ouster_fields(),
            is_bigendian: false,
            point_step: 48,
            row_step: 48 * n,
            data: Cow::Owned(data),
            is_dense: i % 2 == 0,
        };
        v.push(json!({
            "type": "sensor_msgs/msg/PointCloud2",
            "msg": {
                "header": header_json(&pc.header), "height": pc.height, "width": pc.width,
                "fields": pc.fields.iter().map(|f| json!({"name": f.name, "offset": f.offset, "datatype": f.datatype, "count": f.count})).collect::<Vec<_>>(),
                "is_bigendian": pc.is_bigendian, "point_step": pc.point_step, "row_step": pc.row_step,
                "data": hex(&pc.data), "is_dense": pc.is_dense
            },
            "cdr": hex(&pc.encode()),
        }));
        let ep = EventPacket {
            header: h.clone(),
            height: 720,
            width: 1280,
            seq: 0x0102_0304_0506_0708 + i as u64,
            time_base: 99,
            encoding: ["evt3", "evt2", "mono", "e", "evt3.0"][i].into(),
            is_bigendian: i == 3,
            events: Cow::Owned((0..(2 * i + 1) as u8).collect()),
        };
        v.push(json!({
            "type": "event_camera_msgs/msg/EventPacket",
            "msg": {
                "header": header_json(&ep.header), "height": ep.height, "width": ep.width, "seq": ep.seq,
                "time_base": ep.time_base, "encoding": ep.encoding, "is_bigendian": ep.is_bigendian,
                "events": hex(&ep.events)
            },
            "cdr": hex(&ep.encode()),
        }));
        let mut od = Odometry::planar(
            h.clone(),
            &"base_link"[..4 + i],
            Pose::planar(1.5, -2.25, 0.3 * i as f64),
            0.4,
            -0.2,
        );
        od.pose.position[2] = 0.125;
        for (k, c) in od.pose_covariance.iter_mut().enumerate() {
            *c = k as f64 * 0.01;
        }
        od.twist_covariance[35] = 4.5;
        v.push(json!({
            "type": "nav_msgs/msg/Odometry",
            "msg": {
                "header": header_json(&od.header), "child_frame_id": od.child_frame_id,
                "pose": {"pose": pose_json(&od.pose), "covariance": od.pose_covariance.to_vec()},
                "twist": {"twist": {
                    "linear": {"x": od.linear[0], "y": od.linear[1], "z": od.linear[2]},
                    "angular": {"x": od.angular[0], "y": od.angular[1], "z": od.angular[2]}},
                    "covariance": od.twist_covariance.to_vec()}
            },
            "cdr": hex(&od.encode()),
        }));
        let ps = PoseStamped {
            header: h,
            pose: Pose::planar(-3.0, 4.0, -1.0),
        };
        v.push(json!({
            "type": "geometry_msgs/msg/PoseStamped",
            "msg": {"header": header_json(&ps.header), "pose": pose_json(&ps.pose)},
            "cdr": hex(&ps.encode()),
        }));
    }
    v
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

#[test]
fn cdr_is_byte_identical_to_rosbags_both_ways() {
    let d = scratch("cdr");
    let specs = specs();
    std::fs::write(d.join("in.json"), serde_json::to_vec(&specs).unwrap()).unwrap();
    let (i, o) = (d.join("in.json"), d.join("out.json"));
    peer(&[
        "cdr_peer.py",
        "cdr",
        i.to_str().unwrap(),
        o.to_str().unwrap(),
    ]);
    let results: Vec<Value> = serde_json::from_slice(&std::fs::read(&o).unwrap()).unwrap();
    assert_eq!(results.len(), specs.len());
    for (s, r) in specs.iter().zip(&results) {
        let ty = s["type"].as_str().unwrap();
        // rosbags decodes our bytes to the same fields...
        assert_eq!(r["decoded_equal"], true, "{ty}: {}", r["mismatch"]);
        // ...and encodes the same fields to the same bytes.
        assert_eq!(r["cdr"], s["cdr"], "{ty}: rosbags bytes differ");
        // Our decoders read rosbags' bytes back (already identical; decode for the record).
        let theirs = unhex(r["cdr"].as_str().unwrap());
        match ty {
            "sensor_msgs/msg/PointCloud2" => assert_eq!(
                hex(&PointCloud2::decode(&theirs).unwrap().encode()),
                s["cdr"]
            ),
            "event_camera_msgs/msg/EventPacket" => assert_eq!(
                hex(&EventPacket::decode(&theirs).unwrap().encode()),
                s["cdr"]
            ),
            "nav_msgs/msg/Odometry" => {
                assert_eq!(hex(&Odometry::decode(&theirs).unwrap().encode()), s["cdr"])
            }
            _ => assert_eq!(
                hex(&PoseStamped::decode(&theirs).unwrap().encode()),
                s["cdr"]
            ),
        }
    }
}

#[test]
fn rosbags_reads_the_fixture_we_wrote() {
    let f = workspace().join("host-perception/tests/fixtures/person_walk.mcap");
    let out = peer(&["cdr_peer.py", "read-mcap", f.to_str().unwrap()]);
    let lines: Vec<Value> = out
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 200 + 20 + 101);
    let clouds: Vec<&Value> = lines
        .iter()
        .filter(|l| l["topic"] == "/ouster/points")
        .collect();
    assert_eq!(clouds.len(), 20);
    assert_eq!(clouds[0]["points"], 128 * 512);
    assert_eq!(
        clouds[0]["fields"],
        json!([
            "x",
            "y",
            "z",
            "intensity",
            "t",
            "reflectivity",
            "ring",
            "ambient",
            "range"
        ])
    );
    assert_eq!(
        clouds[3]["stamp"],
        json!([1_700_000_000u64, 300_000_000u32])
    );
    let ev = lines
        .iter()
        .find(|l| l["topic"] == "/event_camera/events")
        .unwrap();
    assert_eq!(ev["encoding"], "evt3");
    let odom: Vec<&Value> = lines.iter().filter(|l| l["topic"] == "/odom").collect();
    let last = odom.last().unwrap()["position"][0].as_f64().unwrap();
    assert!(
        (last - 0.3 / 0.05 * (0.05f64 * 2.0).sin()).abs() < 1e-9,
        "{last}"
    );
}

fn find_mcap(dir: &Path) -> PathBuf {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|e| e == "mcap"))
        .unwrap()
}

#[test]
fn replay_runs_on_a_bag_written_by_rosbags() {
    let d = scratch("bag");
    let bag = d.join("bag");
    let truth: Value =
        serde_json::from_str(peer(&["write_bag.py", bag.to_str().unwrap()]).trim()).unwrap();
    let input = find_mcap(&bag);
    let output = d.join("out.mcap");
    let cfg = ReplayConfig {
        progress: false,
        ..Default::default()
    };
    let s = replay_file_with(
        &input,
        &output,
        &cfg,
        PacketDetector::default(),
        Pursuit::default(),
    )
    .unwrap();
    assert_eq!(s.ignored_topics, vec!["/rosout_text".to_string()], "{s}");
    assert!(
        s.missing_topics.is_empty() && s.fault_count == 0 && s.stopped.is_none(),
        "{s}"
    );
    assert_eq!(s.messages["/ouster/points"], 12);
    // The frequency filter locks on the third blink: 10 of the 12 scans fuse.
    assert_eq!(s.fused, 10, "{s}");
    let gt: Vec<f64> = truth["bands_world"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let out = std::fs::read(&output).unwrap();
    let mut n = 0;
    for m in mcap::MessageStream::new(&out).unwrap() {
        let m = m.unwrap();
        if m.channel.topic != "/subtrack/target" {
            continue;
        }
        let u = <foxglove::schemas::SceneUpdate as foxglove::Decode>::decode(&m.data[..]).unwrap();
        if let Some(sp) = u.entities[0].spheres.first() {
            let p = sp.pose.unwrap().position.unwrap();
            let e = ((p.x - gt[0]).powi(2) + (p.y - gt[1]).powi(2) + (p.z - gt[2]).powi(2)).sqrt();
            assert!(e < 0.05, "target {p:?} is {e:.3} m from the bands {gt:?}");
            n += 1;
        }
    }
    assert_eq!(n, 10);
    // An independent reader (the `mcap` package, CRCs checked) opens the output and
    // finds every documented topic with its Foxglove schema (protobuf, from the SDK) or
    // our own JSON one.
    let sum: Value =
        serde_json::from_str(peer(&["cdr_peer.py", "summary", output.to_str().unwrap()]).trim())
            .unwrap();
    assert_eq!(sum["json_ok"], true);
    let expect = [
        ("/tf", "foxglove.FrameTransforms"),
        ("/tf_static", "foxglove.FrameTransforms"),
        ("/subtrack/event_clusters", "foxglove.ImageAnnotations"),
        ("/subtrack/events/image", "foxglove.RawImage"),
        ("/subtrack/events/camera_info", "foxglove.CameraCalibration"),
        ("/subtrack/event_rays", "foxglove.SceneUpdate"),
        ("/subtrack/lidar_clusters", "foxglove.SceneUpdate"),
        ("/subtrack/target", "foxglove.SceneUpdate"),
        ("/subtrack/reference", "foxglove.PoseInFrame"),
        ("/subtrack/predicted_path", "foxglove.PosesInFrame"),
        ("/subtrack/cmd", "subtrack.Command"),
    ];
    let topics = sum["topics"].as_object().unwrap();
    assert_eq!(topics.len(), expect.len(), "{topics:?}");
    for (t, schema) in expect {
        let enc = if schema.starts_with("foxglove.") {
            ("protobuf", "protobuf")
        } else {
            ("jsonschema", "json")
        };
        assert_eq!(topics[t]["schema"], schema, "{t}");
        assert_eq!(topics[t]["schema_encoding"], enc.0, "{t}");
        assert_eq!(topics[t]["message_encoding"], enc.1, "{t}");
        let least = if t == "/tf_static" { 1 } else { 12 };
        assert!(topics[t]["count"].as_u64().unwrap() >= least, "{t}");
    }
    let _ = std::fs::remove_dir_all(&d);
}

/// `ReplayConfig::bag`: replay's results as a ROS 2 bag, which rosbag2's reader
/// preconditions and rosbags' Humble and Jazzy stores accept (`tests-py/ros/bag_check.py`):
/// the tree, the follower's results and the event images, every message decoded.
#[test]
fn replay_results_as_a_ros2_bag_are_valid_for_rosbags() {
    let d = scratch("results-bag");
    let input = workspace().join("host-perception/tests/fixtures/person_walk.mcap");
    let (output, bag) = (d.join("out.mcap"), d.join("results.mcap"));
    let cfg = ReplayConfig {
        progress: false,
        bag: Some(bag.clone()),
        ..Default::default()
    };
    let s = replay_file_with(
        &input,
        &output,
        &cfg,
        PacketDetector::default(),
        Pursuit::default(),
    )
    .unwrap();
    assert!(s.is_clean(), "{s}");
    let o = Command::new(python())
        .arg(workspace().join("tests-py/ros/bag_check.py"))
        .arg(&bag)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let b: Value = serde_json::from_str(text.trim()).unwrap();
    assert_eq!(b["bag"], true, "{b}");
    assert_eq!(b["serialization_formats"], json!(["cdr"]), "{b}");
    let cycles = s.cycles;
    for (t, ty) in [
        ("/tf", "tf2_msgs/msg/TFMessage"),
        ("/subtrack/reference", "geometry_msgs/msg/PoseStamped"),
        ("/subtrack/predicted_path", "nav_msgs/msg/Path"),
        ("/subtrack/cmd_vel", "geometry_msgs/msg/Twist"),
        ("/subtrack/markers", "visualization_msgs/msg/MarkerArray"),
    ] {
        assert_eq!(b["topics"][t]["type"], ty, "{t}: {b}");
        assert_eq!(b["topics"][t]["count"], cycles, "{t}: {b}");
    }
    assert_eq!(b["topics"]["/tf_static"]["count"], 1, "{b}");
    let images = b["topics"]["/subtrack/events/image"]["count"]
        .as_u64()
        .unwrap();
    assert!(images > 0 && images <= cycles, "{b}");
    assert_eq!(b["topics"]["/subtrack/events/camera_info"]["count"], images);
    assert_eq!(b["tf_edges"]["/tf"], json!(["odom>base_link"]), "{b}");
    assert!(
        b["topics"]["/subtrack/target_pose"]["count"]
            .as_u64()
            .unwrap()
            >= 10,
        "{b}"
    );
    let _ = std::fs::remove_dir_all(&d);
}
