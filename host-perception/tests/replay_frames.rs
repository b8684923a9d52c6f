//! Frames from the log (issue 19): the committed fixture's `os_lidar` + `/tf_static`
//! variant (`tests/fixtures/person_walk_os_lidar.mcap`: the same scene, its clouds in
//! ouster-ros's default `os_lidar` frame, 180° about z from `os_sensor` and 36.18 mm
//! above it, with the static transforms ouster-ros publishes) tracks exactly as the
//! `os_sensor` fixture does with the same configuration; without its `/tf_static` it is
//! the trap the issue met (every target behind the robot), and says so; a configured
//! mount that disagrees with the log's is a warning naming both; a cloud layout unlike
//! `[lidar] channels/columns` is a warning.
//!
//! Regenerate after a deliberate change with
//! `SUBTRACK_WRITE_FIXTURES=1 cargo test -p subtrack-perception --test replay_frames`.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use std::io::Cursor;
use std::path::PathBuf;
use subtrack_core::nmpc::NmpcParams;
use subtrack_perception::fusion::{NmpcController, PacketDetector, default_rig};
use subtrack_perception::replay::synth::{LidarFrame, SceneParams, write_scene};
use subtrack_perception::replay::{ReplayConfig, Summary, replay_with};

fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures")
}

/// The summary and the output file of a replay of `bytes`.
fn replay_output(bytes: &[u8], cfg: &ReplayConfig) -> (Summary, Vec<u8>) {
    let (s, out) = replay_with(
        Cursor::new(bytes),
        bytes.len() as u64,
        Cursor::new(Vec::new()),
        cfg,
        PacketDetector::default(),
        NmpcController::new(NmpcParams::default()).unwrap(),
    )
    .unwrap();
    (s, out.into_inner())
}

fn replay(bytes: &[u8], cfg: &ReplayConfig) -> (Summary, Vec<(u64, [f64; 3])>) {
    let (s, out) = replay_output(bytes, cfg);
    let mut v = Vec::new();
    for m in mcap::MessageStream::new(&out).unwrap() {
        let m = m.unwrap();
        if m.channel.topic == "/subtrack/target" {
            let u =
                <foxglove::schemas::SceneUpdate as foxglove::Decode>::decode(&m.data[..]).unwrap();
            if let Some(s) = u.entities[0].spheres.first() {
                let p = s.pose.unwrap().position.unwrap();
                v.push((m.log_time / 1000, [p.x, p.y, p.z]));
            }
        }
    }
    (s, v)
}

fn config() -> ReplayConfig {
    ReplayConfig {
        progress: false,
        ..Default::default()
    }
}

fn variant() -> Vec<u8> {
    let p = SceneParams {
        lidar_frame: LidarFrame::OsLidarWithTf,
        ..SceneParams::default()
    };
    let (c, _) = write_scene(Cursor::new(Vec::new()), &p, &default_rig()).unwrap();
    let bytes = c.into_inner();
    let path = dir().join("person_walk_os_lidar.mcap");
    if std::env::var_os("SUBTRACK_WRITE_FIXTURES").is_some() {
        std::fs::write(&path, &bytes).unwrap();
    }
    let committed = std::fs::read(&path).unwrap();
    assert!(committed.len() <= 5_000_000);
    let msgs = |b: &[u8]| -> Vec<(String, u64, Vec<u8>)> {
        mcap::MessageStream::new(b)
            .unwrap()
            .map(|m| {
                let m = m.unwrap();
                (m.channel.topic.clone(), m.log_time, m.data.into_owned())
            })
            .collect()
    };
    assert!(
        msgs(&committed) == msgs(&bytes),
        "the committed os_lidar fixture differs from the generator's; see the module docs"
    );
    committed
}

#[test]
fn the_os_lidar_variant_tracks_exactly_as_the_os_sensor_fixture() {
    let sensor = std::fs::read(dir().join("person_walk.mcap")).unwrap();
    let lidar = variant();
    let (sa, ta) = replay(&sensor, &config());
    let (sb, tb) = replay(&lidar, &config());
    assert!(sa.is_clean() && sb.is_clean(), "{sa}\n{sb}");
    assert_eq!(sa.lidar_frame, Some(("os_sensor".into(), false)));
    assert_eq!(sb.lidar_frame, Some(("os_lidar".into(), true)), "{sb}");
    assert_eq!(sa.camera_frame, Some(("event_camera".into(), false)));
    assert_eq!(sb.camera_frame, Some(("event_camera".into(), true)), "{sb}");
    assert!(sa.warnings.is_empty(), "{:?}", sa.warnings);
    assert!(sb.warnings.is_empty(), "{:?}", sb.warnings);
    assert!(ta.len() >= 17, "{} targets", ta.len());
    assert_eq!(sa.fused, sb.fused);
    assert_eq!(sa.cases, sb.cases);
    assert_eq!(ta.len(), tb.len());
    for ((t1, p1), (t2, p2)) in ta.iter().zip(&tb) {
        assert_eq!(t1, t2);
        let d = (0..3).map(|i| (p1[i] - p2[i]).powi(2)).sum::<f64>().sqrt();
        // The same points in another frame: equal to float rounding (f32 clouds).
        assert!(d <= 1e-3, "at {t1} us: {p1:?} vs {p2:?}");
    }
}

#[test]
fn without_its_tf_static_the_os_lidar_log_is_flagged() {
    let lidar = variant();
    let cfg = ReplayConfig {
        tf_static_topic: "/not_recorded".into(),
        ..config()
    };
    let (s, t) = replay(&lidar, &cfg);
    assert_eq!(s.lidar_frame, Some(("os_lidar".into(), false)));
    assert!(
        s.warnings
            .iter()
            .any(|w| w.contains("os_lidar") && w.contains("no /tf_static")),
        "{:?}",
        s.warnings
    );
    // The configured mount taken for os_lidar puts the person behind: never fused.
    assert_eq!(s.fused, 0, "{s}");
    assert!(t.is_empty());
}

#[test]
fn a_configured_mount_unlike_the_logs_is_a_warning_naming_both() {
    let lidar = variant();
    let mut cfg = config();
    cfg.fusion.rig.lidar.translation.z = 0.60;
    let (s, _) = replay(&lidar, &cfg);
    let w = s
        .warnings
        .iter()
        .find(|w| w.contains("/tf_static places `os_sensor`"))
        .unwrap_or_else(|| panic!("{:?}", s.warnings));
    assert!(w.contains("0.550") && w.contains("0.600"), "{w}");
    // The log's transforms are used: the tracking is unchanged.
    let (s0, _) = replay(&lidar, &config());
    assert_eq!(s.fused, s0.fused);
}

#[test]
fn a_cloud_layout_unlike_the_configured_lidar_is_a_warning() {
    let sensor = std::fs::read(dir().join("person_walk.mcap")).unwrap();
    let cfg = ReplayConfig {
        lidar_layout: Some((128, 1024)),
        ..config()
    };
    let (s, _) = replay(&sensor, &cfg);
    assert_eq!(s.warnings.len(), 1, "{:?}", s.warnings);
    assert!(
        s.warnings[0].contains("128 rows × 512 columns"),
        "{}",
        s.warnings[0]
    );
    let cfg = ReplayConfig {
        lidar_layout: Some((128, 512)),
        ..config()
    };
    assert!(replay(&sensor, &cfg).0.warnings.is_empty());
}

/// Track positions of two replays agree to float rounding, cycle by cycle.
fn same_tracks(a: &[(u64, [f64; 3])], b: &[(u64, [f64; 3])]) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|((t1, p1), (t2, p2))| {
            t1 == t2 && (0..3).map(|i| (p1[i] - p2[i]).powi(2)).sum::<f64>().sqrt() <= 1e-3
        })
}

#[test]
fn the_camera_is_placed_by_the_logs_transforms_over_a_wrong_configured_mount() {
    // The configured camera 12° off and 10 cm aside from where the log's /tf_static
    // (and the rendering) put it.
    let mut wrong = config();
    wrong.fusion.rig.camera.yaw += 12f32.to_radians();
    wrong.fusion.rig.camera.translation.y += 0.10;
    let lidar = variant();
    let (right, t_right) = replay(&lidar, &config());
    let (s, t) = replay(&lidar, &wrong);
    let w = s
        .warnings
        .iter()
        .find(|w| w.contains("places the camera frame `event_camera`"))
        .unwrap_or_else(|| panic!("{:?}", s.warnings));
    assert!(w.contains("[camera]") && w.contains("12.0"), "{w}");
    assert_eq!(s.camera_frame, Some(("event_camera".into(), true)));
    assert_eq!((s.fused, s.cases), (right.fused, right.cases), "{s}");
    assert!(same_tracks(&t, &t_right));
    // Without transforms for the camera the same wrong mount changes the tracking:
    // the mount matters, so the log's transforms were what placed it above.
    let sensor = std::fs::read(dir().join("person_walk.mcap")).unwrap();
    let (a, ta) = replay(&sensor, &config());
    let (b, tb) = replay(&sensor, &wrong);
    assert_eq!(b.camera_frame, Some(("event_camera".into(), false)));
    assert!(
        (a.fused, a.cases) != (b.fused, b.cases) || !same_tracks(&ta, &tb),
        "the wrong camera mount changed nothing: {a}\n{b}"
    );
}

/// The replay output's `/tf_static` transforms: (parent, child, translation, yaw).
fn output_statics(bytes: &[u8], cfg: &ReplayConfig) -> Vec<(String, String, [f64; 3], f64)> {
    let (_, out) = replay_output(bytes, cfg);
    let mut v = Vec::new();
    for m in mcap::MessageStream::new(&out).unwrap() {
        let m = m.unwrap();
        if m.channel.topic != "/tf_static" {
            continue;
        }
        let s =
            <foxglove::schemas::FrameTransforms as foxglove::Decode>::decode(&m.data[..]).unwrap();
        v.clear();
        for t in s.transforms {
            let p = t.translation.unwrap();
            let q = t.rotation.unwrap();
            // Yaw of the child's x axis, or of its z axis for the camera's optical frame.
            let axis = if t.child_frame_id == "camera" {
                [0.0, 0.0, 1.0]
            } else {
                [1.0, 0.0, 0.0]
            };
            let (x, y, z, w) = (q.x, q.y, q.z, q.w);
            let r = |a: [f64; 3]| {
                [
                    (1.0 - 2.0 * (y * y + z * z)) * a[0]
                        + 2.0 * (x * y - z * w) * a[1]
                        + 2.0 * (x * z + y * w) * a[2],
                    2.0 * (x * y + z * w) * a[0]
                        + (1.0 - 2.0 * (x * x + z * z)) * a[1]
                        + 2.0 * (y * z - x * w) * a[2],
                ]
            };
            let f = r(axis);
            v.push((
                t.parent_frame_id,
                t.child_frame_id,
                [p.x, p.y, p.z],
                f[1].atan2(f[0]),
            ));
        }
    }
    v
}

#[test]
fn the_outputs_frames_are_the_logs() {
    let find = |v: &[(String, String, [f64; 3], f64)], child: &str| {
        v.iter()
            .find(|t| t.1 == child)
            .cloned()
            .unwrap_or_else(|| panic!("{child}: {v:?}"))
    };
    // The os_lidar log: its clouds' frame is published where the log puts it (yaw π,
    // 36.18 mm above os_sensor's 0.55 m), os_sensor under it.
    let lidar = variant();
    let mut wrong = config();
    wrong.fusion.rig.camera.yaw += 12f32.to_radians();
    wrong.fusion.rig.lidar.translation.z = 0.60;
    let v = output_statics(&lidar, &wrong);
    let (parent, _, t, yaw) = find(&v, "os_lidar");
    assert_eq!(parent, "base_link");
    assert!(
        (t[2] - 0.586_18).abs() < 1e-4 && (yaw.abs() - std::f64::consts::PI).abs() < 1e-4,
        "{v:?}"
    );
    let (parent, _, t, _) = find(&v, "os_sensor");
    assert_eq!(parent, "os_lidar");
    assert!((t[2] + 0.036_18).abs() < 1e-6, "{v:?}");
    // The camera where the log puts it, not 12° off as configured.
    let (_, _, _, cam_yaw) = find(&v, "camera");
    assert!(cam_yaw.abs() < 1e-4, "{v:?}");
    // A log without transforms: the configuration's tree, as before.
    let sensor = std::fs::read(dir().join("person_walk.mcap")).unwrap();
    let v = output_statics(&sensor, &wrong);
    let (parent, _, t, _) = find(&v, "os_sensor");
    assert_eq!(parent, "base_link");
    assert!((t[2] - 0.60).abs() < 1e-6, "{v:?}");
    let (_, _, _, cam_yaw) = find(&v, "camera");
    assert!((cam_yaw - 12f64.to_radians()).abs() < 1e-4, "{v:?}");
}
