//! Decode + filter + cluster of one full OS0-128 2048-column scan (262,144 points, the
//! ouster-ros layout, 12.6 MB): the scan's CDR message is decoded (borrowing the point
//! data), every point's reflectivity is read, the bright ones kept, and clustered.
//! Goal: 1 ms on one core. The scene: a floor and walls everywhere (every point has a
//! return), a person's two vest bands and two signs (a few hundred bright points).
#![allow(missing_docs, clippy::unwrap_used, clippy::expect_used)]

use criterion::{Criterion, criterion_group, criterion_main};
use std::borrow::Cow;
use std::hint::black_box;
use subtrack_perception::lidar::{
    ClusterMethod, KMeansParams, LidarDetector, LidarParams, OusterPoint, ouster_fields,
};
use subtrack_perception::ros::{Header, PointCloud2};

/// A 128 × 2048 scan inside a 4 m wide drift, with reflectors.
fn scan_cdr() -> Vec<u8> {
    let (rings, cols) = (128u32, 2048u32);
    let mut data = Vec::with_capacity((rings * cols * 48) as usize);
    for r in 0..rings {
        let el = (45.0f64 - 90.0 * (f64::from(r) + 0.5) / 128.0).to_radians();
        for c in 0..cols {
            let az = std::f64::consts::PI - std::f64::consts::TAU * (f64::from(c) + 0.5) / 2048.0;
            let d = [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()];
            // Walls at y = ±2, floor at z = -0.6, roof at z = 2.4, ends at x = ±20.
            let mut s = f64::INFINITY;
            for (k, lim) in [
                (1usize, 2.0),
                (1, -2.0),
                (2, -0.6),
                (2, 2.4),
                (0, 20.0),
                (0, -20.0),
            ] {
                let t = lim / d[k];
                if t > 0.0 && t < s {
                    s = t;
                }
            }
            let p = [s * d[0], s * d[1], s * d[2]];
            // The vest (two bands at 3 m ahead) and two signs.
            let band = p[0] > 2.9
                && (az.abs() < 0.06)
                && ((0.5..0.6).contains(&p[2]) || (0.75..0.85).contains(&p[2]));
            let sign = (az - 0.5).abs() < 0.03 && (1.0..1.3).contains(&p[2]);
            let sign2 = (az + 2.0).abs() < 0.03 && (0.9..1.2).contains(&p[2]);
            let refl = if band || sign || sign2 {
                240
            } else {
                10 + (c % 40) as u16
            };
            OusterPoint {
                xyz: [p[0] as f32, p[1] as f32, p[2] as f32],
                intensity: f32::from(refl) * 10.0,
                t: c * 48_828,
                reflectivity: refl,
                ring: r as u16,
                ambient: 30,
                range_mm: (s * 1000.0) as u32,
            }
            .write_le(&mut data);
        }
    }
    PointCloud2 {
        header: Header::new(1_700_000_000_000_000_000, "os_lidar"),
        height: rings,
        width: cols,
        fields: ouster_fields(),
        is_bigendian: false,
        point_step: 48,
        row_step: 48 * cols,
        data: Cow::Owned(data),
        is_dense: true,
    }
    .encode()
}

fn bench(c: &mut Criterion) {
    let cdr = scan_cdr();
    let mut g = c.benchmark_group("lidar_os0_128x2048");
    for (name, method) in [
        ("euclidean", ClusterMethod::default()),
        ("kmeans_m2", ClusterMethod::KMeans(KMeansParams::default())),
    ] {
        let mut det = LidarDetector::new(LidarParams {
            method,
            ..Default::default()
        });
        let probe = det.detect(&PointCloud2::decode(&cdr).unwrap(), 1).unwrap();
        assert_eq!(probe.stats.total, 262_144);
        assert!(probe.stats.kept > 50, "{:?}", probe.stats);
        g.bench_function(format!("decode_filter_cluster_{name}"), |b| {
            b.iter(|| {
                let cloud = PointCloud2::decode(black_box(&cdr)).unwrap();
                let d = det.detect(&cloud, 1).unwrap();
                black_box(d.clusters.len())
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
