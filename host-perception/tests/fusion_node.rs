//! The fusion node on scripted inputs: the four reference cases, alignment with events
//! leading or lagging by a scan, grouping of a vest split by K-means, and bad inputs.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use std::borrow::Cow;
use std::collections::BTreeMap;
use subtrack_core::reference::{Case, Observation};
use subtrack_core::{ImageCentroid, Pose2, TimeUs};
use subtrack_perception::fusion::{
    CycleOutput, EventSource, EventWindow, FusionNode, FusionParams, Input, Pursuit, default_rig,
};
use subtrack_perception::lidar::{
    ClusterMethod, KMeansParams, LidarParams, OusterPoint, ouster_fields,
};
use subtrack_perception::ros::{EventPacket, Header, PointCloud2};

/// Emits the windows scripted for each packet's `seq`.
struct Scripted(BTreeMap<u64, Vec<EventWindow>>);

impl EventSource for Scripted {
    fn push_packet(
        &mut self,
        _t: TimeUs,
        p: &EventPacket<'_>,
        out: &mut Vec<EventWindow>,
    ) -> Result<(), subtrack_perception::fusion::EventPacketError> {
        if p.encoding != "evt3" {
            return Err(subtrack_perception::fusion::EventPacketError::Unsupported {
                encoding: p.encoding.clone(),
                width: p.width,
                height: p.height,
            });
        }
        out.extend(self.0.remove(&p.seq).unwrap_or_default());
        Ok(())
    }
    fn flush(&mut self, _out: &mut Vec<EventWindow>) {}
}

fn packet(seq: u64) -> EventPacket<'static> {
    EventPacket {
        header: Header::default(),
        height: 720,
        width: 1280,
        seq,
        time_base: 0,
        encoding: "evt3".into(),
        is_bigendian: false,
        events: Cow::Borrowed(&[]),
    }
}

/// The pixel where the default camera sees a point given in the LiDAR frame.
fn pixel(p: [f32; 3]) -> (f32, f32) {
    let r = default_rig();
    let c = r.camera.translation;
    let (x, y, z) = (p[0] - c.x, p[1] - c.y, p[2] - c.z);
    let k = r.intrinsics;
    (k.cx - k.fx * y / x, k.cy - k.fy * z / x)
}

fn centroid(p: [f32; 3]) -> ImageCentroid {
    let (u, v) = pixel(p);
    ImageCentroid {
        u,
        v,
        freq_hz: 10.0,
        pixels: 200,
        events: 400,
    }
}

/// A cloud with bright blobs (LiDAR frame) of 12 points each, bands 0.25 m apart.
fn cloud(t_us: u64, blobs: &[[f32; 3]]) -> PointCloud2<'static> {
    let mut data = Vec::new();
    let mut n = 0;
    for b in blobs {
        for i in 0..6 {
            for dz in [0.0, 0.25] {
                let p = [b[0], b[1] - 0.1 + 0.04 * i as f32, b[2] + dz];
                let r = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
                OusterPoint {
                    xyz: p,
                    reflectivity: 250,
                    range_mm: (r * 1000.0) as u32,
                    ..Default::default()
                }
                .write_le(&mut data);
                n += 1;
            }
        }
    }
    PointCloud2 {
        header: Header::new(t_us * 1000, "os_lidar"),
        height: 1,
        width: n,
        fields: ouster_fields(),
        is_bigendian: false,
        point_step: 48,
        row_step: 48 * n,
        data: Cow::Owned(data),
        is_dense: true,
    }
}

const VEST: [f32; 3] = [3.0, 0.5, 0.55];
const SIGN: [f32; 3] = [3.0, -2.5, 1.2];
const P: u64 = 100_000;

fn window(k: u64, pts: &[[f32; 3]]) -> EventWindow {
    EventWindow {
        t_start_us: k * P,
        t_end_us: (k + 1) * P,
        // The centre of the two bands.
        centroids: pts
            .iter()
            .map(|p| centroid([p[0], p[1], p[2] + 0.125]))
            .collect(),
    }
}

fn node(
    params: FusionParams,
    script: BTreeMap<u64, Vec<EventWindow>>,
) -> FusionNode<Scripted, Pursuit> {
    FusionNode::new(params, Scripted(script), Pursuit::default()).unwrap()
}

/// Runs `scans` scans of `blobs(k)` with the event window of scan k delivered
/// `lead` scans early (negative: late).
fn run(
    params: FusionParams,
    scans: u64,
    lead: i64,
    blobs: impl Fn(u64) -> Vec<[f32; 3]>,
    events: impl Fn(u64) -> Vec<[f32; 3]>,
) -> Vec<CycleOutput> {
    let mut script = BTreeMap::new();
    for k in 0..scans {
        let e = events(k);
        if !e.is_empty() {
            script.insert(k, vec![window(k, &e)]);
        }
    }
    let mut n = node(params, script);
    let mut out = Vec::new();
    let mut msgs: Vec<(i64, u8, u64)> = Vec::new();
    for k in 0..scans {
        // The scan is published when it ends; the window when it closes, shifted by `lead`.
        msgs.push(((k as i64 + 1) * P as i64, 1, k));
        msgs.push(((k as i64 + 1 - lead) * P as i64, 0, k));
    }
    msgs.sort();
    for (_, kind, k) in msgs {
        let t = k * P;
        n.push(Input::Pose(t, Pose2::new(0.0, 0.0, 0.0)), &mut out)
            .unwrap();
        if kind == 1 {
            n.push(Input::Cloud(t, &cloud(t, &blobs(k))), &mut out)
                .unwrap();
        } else {
            n.push(Input::Events(t, &packet(k)), &mut out).unwrap();
        }
    }
    n.finish(&mut out).unwrap();
    out
}

fn world(p: [f32; 3]) -> [f32; 3] {
    let l = default_rig().lidar.translation;
    [p[0] + l.x, p[1] + l.y, p[2] + 0.125 + l.z]
}

#[test]
fn both_sensors_fuse_and_the_sign_is_not_taken() {
    let out = run(
        FusionParams::default(),
        6,
        0,
        |_| vec![VEST, SIGN],
        |_| vec![VEST],
    );
    assert_eq!(out.len(), 6);
    let w = world(VEST);
    for c in &out {
        assert!(c.window.is_some() && c.have_scan);
        assert_eq!(c.lidar_clusters.len(), 2);
        let t = c.target.as_ref().unwrap();
        assert!(t.fused);
        assert!(
            (t.world.x - w[0]).abs() < 1e-3
                && (t.world.y - w[1]).abs() < 1e-3
                && (t.world.z - w[2]).abs() < 1e-3,
            "{:?}",
            t.world
        );
        assert!(matches!(c.observation, Observation::Both { .. }));
        assert_eq!(c.reference.case, Case::Both);
    }
    assert!(
        out.last().unwrap().track.is_some(),
        "confirmed after three hits"
    );
}

#[test]
fn events_leading_or_lagging_by_one_scan_still_pair() {
    for lead in [-1, 1] {
        let out = run(
            FusionParams::default(),
            8,
            lead,
            |_| vec![VEST],
            |_| vec![VEST],
        );
        assert_eq!(out.len(), 8, "lead {lead}");
        let fused = out
            .iter()
            .filter(|c| c.target.as_ref().is_some_and(|t| t.fused))
            .count();
        assert_eq!(fused, 8, "lead {lead}");
        for (k, c) in out.iter().enumerate() {
            assert_eq!(
                c.window.as_ref().unwrap().t_start_us,
                k as u64 * P,
                "lead {lead}: window of scan {k}"
            );
        }
    }
}

#[test]
fn lidar_only_then_hold_when_the_camera_loses_the_vest() {
    // Camera sees the vest for 5 scans, then nothing; the LiDAR keeps seeing it (and the sign).
    let out = run(
        FusionParams::default(),
        10,
        0,
        |_| vec![VEST, SIGN],
        |k| if k < 5 { vec![VEST] } else { vec![] },
    );
    for c in &out[5..] {
        assert!(
            matches!(c.observation, Observation::LidarOnly { .. }),
            "{:?}",
            c.observation
        );
        assert_eq!(c.reference.case, Case::LidarOnly);
        let t = c.target.as_ref().unwrap();
        assert!(
            !t.fused && (t.world.y - 0.5).abs() < 0.01,
            "the vest, not the sign: {:?}",
            t.world
        );
    }
    // Without the camera from the start, a reflective cluster is never taken for a person.
    let out = run(
        FusionParams::default(),
        4,
        0,
        |_| vec![VEST, SIGN],
        |_| vec![],
    );
    assert!(
        out.iter()
            .all(|c| c.target.is_none() && c.reference.case == Case::Hold)
    );
}

#[test]
fn camera_only_when_the_lidar_is_silent() {
    let mut script = BTreeMap::new();
    for k in 0..8 {
        script.insert(k, vec![window(k, &[VEST])]);
    }
    let mut n = node(FusionParams::default(), script);
    let mut out = Vec::new();
    for k in 0..8 {
        n.push(Input::Events((k + 1) * P, &packet(k)), &mut out)
            .unwrap();
    }
    n.finish(&mut out).unwrap();
    assert!(out.len() >= 6, "{}", out.len());
    for c in &out {
        assert!(!c.have_scan);
        match c.observation {
            Observation::CameraOnly { bearing } => {
                let expect = (VEST[1] / (VEST[0] - default_rig().camera.translation.x)).atan();
                assert!((bearing - expect).abs() < 1e-3, "{bearing} vs {expect}");
            }
            ref o => panic!("{o:?}"),
        }
        assert_eq!(c.reference.case, Case::CameraOnly);
        assert!(!c.have_pose);
    }
    assert_eq!(n.stats().cycles_events_only as usize, out.len());
}

#[test]
fn kmeans_split_vest_is_grouped_back_into_one_target() {
    let params = FusionParams {
        lidar: LidarParams {
            method: ClusterMethod::KMeans(KMeansParams::default()),
            ..Default::default()
        },
        ..FusionParams::default()
    };
    // The camera sees the two bands as two clusters (n = 2, m = 3): K-means splits the
    // vest into its bands, both pair, and the node merges them.
    let mut script = BTreeMap::new();
    let lo = centroid(VEST);
    let hi = centroid([VEST[0], VEST[1], VEST[2] + 0.25]);
    script.insert(
        0,
        vec![EventWindow {
            t_start_us: 0,
            t_end_us: P,
            centroids: vec![lo, hi],
        }],
    );
    let mut n = node(params, script);
    let mut out = Vec::new();
    n.push(Input::Events(0, &packet(0)), &mut out).unwrap();
    n.push(Input::Cloud(0, &cloud(0, &[VEST, SIGN])), &mut out)
        .unwrap();
    n.finish(&mut out).unwrap();
    assert_eq!(out.len(), 1);
    let c = &out[0];
    assert_eq!(c.lidar_clusters.len(), 3);
    assert_eq!(c.pairing.pairs.len(), 2);
    let t = c.target.as_ref().unwrap();
    assert_eq!(t.clusters.len(), 2);
    assert_eq!(t.lidar.points, 12);
    let w = world(VEST);
    assert!(
        (t.world.z - w[2]).abs() < 1e-3 && (t.world.y - w[1]).abs() < 1e-3,
        "{:?}",
        t.world
    );
}

#[test]
fn bad_inputs_are_errors_and_the_node_goes_on() {
    let mut n = node(FusionParams::default(), BTreeMap::new());
    let mut out = Vec::new();
    let mut bad = cloud(0, &[VEST]);
    bad.data.to_mut().truncate(10);
    let e = n.push(Input::Cloud(0, &bad), &mut out).unwrap_err();
    assert!(e.to_string().contains("data is 10 bytes"), "{e}");
    let mut p = packet(1);
    p.encoding = "mono".into();
    let e = n.push(Input::Events(0, &p), &mut out).unwrap_err();
    assert!(
        e.to_string().contains("seq 1") && e.to_string().contains("unsupported encoding `mono`"),
        "{e}"
    );
    n.push(Input::Cloud(P, &cloud(P, &[VEST])), &mut out)
        .unwrap();
    // A scan older than the last one is dropped and counted.
    n.push(Input::Cloud(0, &cloud(0, &[VEST])), &mut out)
        .unwrap();
    n.push(Input::Pose(5, Pose2::new(f32::NAN, 0.0, 0.0)), &mut out)
        .unwrap();
    n.finish(&mut out).unwrap();
    assert_eq!(out.len(), 1);
    assert_eq!(n.stats().out_of_order, 2);
    let bad_params = FusionParams {
        pairing_gate: f32::NAN,
        ..FusionParams::default()
    };
    assert!(FusionNode::new(bad_params, Scripted(BTreeMap::new()), Pursuit::default()).is_err());
}

#[test]
fn stale_odometry_withholds_detections_from_the_track_and_stops() {
    // Odometry for scans 0..5 and again from scan 12; the vest is seen throughout.
    let scans = 16;
    let mut script = BTreeMap::new();
    for k in 0..scans {
        script.insert(k, vec![window(k, &[VEST])]);
    }
    let mut n = node(FusionParams::default(), script);
    let mut out = Vec::new();
    for k in 0..scans {
        let t = k * P;
        if !(5..12).contains(&k) {
            n.push(Input::Pose(t, Pose2::new(0.0, 0.0, 0.0)), &mut out)
                .unwrap();
        }
        n.push(Input::Events(t, &packet(k)), &mut out).unwrap();
        n.push(Input::Cloud(t, &cloud(t, &[VEST])), &mut out)
            .unwrap();
    }
    n.finish(&mut out).unwrap();
    assert_eq!(out.len(), scans as usize);
    for (k, c) in out.iter().enumerate() {
        // The cycle of scan k is at its middle; the newest pose is scan 4's until 12.
        let stale = (9..12).contains(&k);
        assert_eq!(c.pose_stale, stale, "scan {k}");
        if stale {
            assert!(c.target.is_none(), "scan {k}: {:?}", c.target);
            assert_eq!(c.observation, Observation::None);
            assert_eq!((c.control.command.v, c.control.command.omega), (0.0, 0.0));
            assert_eq!(c.control.status, "pose_stale");
            assert!(c.track.is_some_and(|t| t.coasting), "the track coasts");
        } else {
            assert!(c.target.as_ref().is_some_and(|t| t.fused), "scan {k}");
        }
    }
}
