//! K-means (m = n + 1) against radius clustering on the recording-style scenes: cluster
//! counts, how often the vest is split or merged, and the fused target's error against
//! the bands' true centroid. Prints the table recorded in `docs/tuning.md`
//! (`cargo test -p subtrack-perception --release --test lidar_tuning -- --nocapture`).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use std::io::Cursor;
use subtrack_core::Pose2;
use subtrack_perception::fusion::{
    CycleOutput, FusionNode, FusionParams, Input, PacketDetector, Pursuit, default_rig,
};
use subtrack_perception::lidar::{ClusterMethod, EuclidParams, KMeansParams, LidarParams};
use subtrack_perception::replay::synth::{SceneParams, Sign, Truth, write_scene};
use subtrack_perception::ros::{EventPacket, Odometry, PointCloud2};

fn run(log: &[u8], method: ClusterMethod) -> Vec<CycleOutput> {
    let params = FusionParams {
        lidar: LidarParams {
            method,
            ..Default::default()
        },
        ..FusionParams::default()
    };
    let mut node = FusionNode::new(params, PacketDetector::default(), Pursuit::default()).unwrap();
    let mut out = Vec::new();
    for m in mcap::MessageStream::new(log).unwrap() {
        let m = m.unwrap();
        match m.channel.topic.as_str() {
            "/event_camera/events" => {
                let p = EventPacket::decode(&m.data).unwrap();
                node.push(Input::Events(p.header.stamp.as_micros(), &p), &mut out)
                    .unwrap();
            }
            "/ouster/points" => {
                let c = PointCloud2::decode(&m.data).unwrap();
                node.push(Input::Cloud(c.header.stamp.as_micros(), &c), &mut out)
                    .unwrap();
            }
            _ => {
                let o = Odometry::decode(&m.data).unwrap();
                let pose = Pose2::new(
                    o.pose.position[0] as f32,
                    o.pose.position[1] as f32,
                    o.pose.yaw() as f32,
                );
                node.push(Input::Pose(o.header.stamp.as_micros(), pose), &mut out)
                    .unwrap();
            }
        }
    }
    node.finish(&mut out).unwrap();
    out
}

#[derive(Debug, Default)]
struct Row {
    scans: usize,
    fused: usize,
    clusters: f64,
    split: usize,
    merged: usize,
    mean_err: f64,
    max_err: f64,
}

fn score(out: &[CycleOutput], truth: &Truth) -> Row {
    let mut r = Row::default();
    let mut sum = 0.0;
    for (k, s) in truth.scans.iter().enumerate() {
        if k < 2 || !s.in_camera || s.band_points == 0 {
            continue;
        }
        let Some(c) = out.iter().find(|c| c.t_us == s.t_us + 50_000) else {
            continue;
        };
        r.scans += 1;
        r.clusters += c.lidar_clusters.len() as f64;
        let g = s.bands_world;
        // Clusters whose centroid lies near the vest, and whether one spans far beyond it.
        let near: Vec<usize> = (0..c.lidar_world.len())
            .filter(|&i| {
                let w = c.lidar_world[i];
                ((f64::from(w.x) - g[0]).powi(2) + (f64::from(w.y) - g[1]).powi(2)).sqrt() < 0.5
            })
            .collect();
        if near.len() > 1 {
            r.split += 1;
        }
        let wide = c.lidar_clusters.iter().any(|cl| {
            let e = [
                cl.max[0] - cl.min[0],
                cl.max[1] - cl.min[1],
                cl.max[2] - cl.min[2],
            ];
            e.iter().any(|&d| d > 1.0)
        });
        if wide {
            r.merged += 1;
        }
        if let Some(t) = c.target.as_ref().filter(|t| t.fused) {
            r.fused += 1;
            let e = ((f64::from(t.world.x) - g[0]).powi(2)
                + (f64::from(t.world.y) - g[1]).powi(2)
                + (f64::from(t.world.z) - g[2]).powi(2))
            .sqrt();
            sum += e;
            r.max_err = r.max_err.max(e);
        }
    }
    r.clusters /= r.scans.max(1) as f64;
    r.mean_err = sum / r.fused.max(1) as f64;
    r
}

#[test]
fn radius_clustering_beats_forced_kmeans_on_the_scenes() {
    let fixture = SceneParams::default();
    let mut crowded = SceneParams::default();
    // Two more signs the camera cannot see: the LiDAR sees five reflectors, m = n + 1 is 3.
    crowded.signs.push(Sign {
        centre: [1.5, 2.6],
        normal: [0.0, -1.0],
        width: 0.45,
        z: (1.5, 1.8),
    });
    crowded.signs.push(Sign {
        centre: [-2.0, -2.6],
        normal: [0.0, 1.0],
        width: 0.45,
        z: (1.5, 1.8),
    });
    let near = SceneParams {
        person: ([2.4, 0.2], [0.3, 0.02]),
        ..SceneParams::default()
    };
    // The person close (2.4 m): the bands are far apart in the image, two event clusters.
    println!(
        "| scene | clustering | scans | fused | LiDAR clusters/scan | vest split | clusters > 1 m | mean error (cm) | max error (cm) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for (name, p) in [
        ("fixture", fixture),
        ("five reflectors", crowded),
        ("person at 2.4 m", near),
    ] {
        let (log, truth) = write_scene(Cursor::new(Vec::new()), &p, &default_rig()).unwrap();
        let log = log.into_inner();
        let mut rows = Vec::new();
        for (mname, m) in [
            (
                "radius 0.3 m",
                ClusterMethod::Euclidean(EuclidParams::default()),
            ),
            (
                "K-means m = n + 1",
                ClusterMethod::KMeans(KMeansParams::default()),
            ),
        ] {
            let r = score(&run(&log, m), &truth);
            println!(
                "| {name} | {mname} | {} | {} | {:.1} | {} | {} | {:.1} | {:.1} |",
                r.scans,
                r.fused,
                r.clusters,
                r.split,
                r.merged,
                r.mean_err * 100.0,
                r.max_err * 100.0
            );
            rows.push(r);
        }
        let (e, k) = (&rows[0], &rows[1]);
        assert!(e.scans >= 15, "{name}: {e:?}");
        assert_eq!(
            e.fused, e.scans,
            "{name}: radius clustering must fuse every scan: {e:?}"
        );
        assert!(e.max_err <= 0.05, "{name}: {e:?}");
        assert_eq!((e.split, e.merged), (0, 0), "{name}: {e:?}");
        assert!(e.fused >= k.fused, "{name}: {e:?} vs {k:?}");
    }
}
