//! LiDAR detection: the field list drives decoding (any offsets, datatypes, byte order,
//! padding, organised or not), bad points are dropped and counted, and both clusterings
//! behave: K-means is deterministic with m = n + 1 and handles degenerate inputs, the
//! radius clustering keeps one vest whole.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::needless_range_loop,
    missing_docs
)]

use proptest::prelude::*;
use std::borrow::Cow;
use subtrack_perception::lidar::{
    CloudError, ClusterMethod, EuclidParams, FilterParams, KMeansParams, LidarDetector,
    LidarParams, OusterPoint, Threshold, ValueField, ouster_fields,
};
use subtrack_perception::ros::msgs::datatype;
use subtrack_perception::ros::{Header, PointCloud2, PointField};

fn ouster(points: &[OusterPoint], height: u32) -> PointCloud2<'static> {
    let mut data = Vec::new();
    for p in points {
        p.write_le(&mut data);
    }
    let width = points.len() as u32 / height;
    PointCloud2 {
        header: Header::new(5_000_000_000, "os_lidar"),
        height,
        width,
        fields: ouster_fields(),
        is_bigendian: false,
        point_step: 48,
        row_step: 48 * width,
        data: Cow::Owned(data),
        is_dense: false,
    }
}

fn bright(x: f32, y: f32, z: f32) -> OusterPoint {
    let r = (x * x + y * y + z * z).sqrt();
    OusterPoint {
        xyz: [x, y, z],
        intensity: 2000.0,
        reflectivity: 250,
        range_mm: (r * 1000.0) as u32,
        ..Default::default()
    }
}

/// A vest (two bands 0.25 m apart) at 3 m and a sign at 6 m, plus dim and bad points.
fn scene() -> Vec<OusterPoint> {
    let mut v = Vec::new();
    for i in 0..8 {
        let y = -0.16 + 0.045 * i as f32;
        v.push(bright(3.0, y, 0.55));
        v.push(bright(3.0, y, 0.80));
        v.push(bright(6.0, 2.0 + 0.04 * i as f32, 1.2));
    }
    for i in 0..40 {
        let mut dim = bright(4.0, -1.0 + 0.05 * i as f32, -0.5);
        dim.reflectivity = 20;
        v.push(dim);
    }
    v.push(bright(f32::NAN, 1.0, 0.0));
    v.push(OusterPoint::default()); // no return
    v.push(bright(0.1, 0.0, 0.0)); // the robot itself
    v.push(bright(80.0, 0.0, 0.0)); // too far
    v
}

fn detector(method: ClusterMethod) -> LidarDetector {
    LidarDetector::new(LidarParams {
        method,
        ..Default::default()
    })
}

#[test]
fn bad_points_are_dropped_and_counted() {
    let pts = scene();
    let c = ouster(&pts, 1);
    let mut d = detector(ClusterMethod::default());
    let r = d.detect(&c, 1).unwrap();
    assert_eq!(r.stats.total, pts.len() as u32);
    assert_eq!(
        r.stats.below_threshold, 41,
        "40 dim points and the no-return zeros"
    );
    assert_eq!(r.stats.non_finite, 1);
    assert_eq!(
        r.stats.zero_range, 0,
        "the zero point is dim (reflectivity 0)"
    );
    assert_eq!(r.stats.out_of_range, 2);
    assert_eq!(r.stats.kept, 24);
    // A bright point with no return (ouster-ros zeros) counts as zero range.
    let z = OusterPoint {
        reflectivity: 255,
        ..Default::default()
    };
    let r = d
        .detect(&ouster(&[z, bright(1.0, 0.0, 0.0)], 1), 0)
        .unwrap();
    assert_eq!((r.stats.zero_range, r.stats.kept), (1, 1));
}

#[test]
fn radius_clustering_keeps_the_vest_whole() {
    let mut d = detector(ClusterMethod::default());
    let r = d.detect(&ouster(&scene(), 1), 1).unwrap();
    assert_eq!(r.clusters.len(), 2, "{:?}", r.clusters);
    let vest = &r.clusters[0];
    assert_eq!(vest.centroid.points, 16);
    assert!((vest.centroid.x - 3.0).abs() < 1e-4 && (vest.centroid.z - 0.675).abs() < 1e-4);
    assert_eq!(r.clusters[1].centroid.points, 8);
    assert!((r.clusters[1].centroid.x - 6.0).abs() < 1e-4);
    assert_eq!(r.iterations, 0);
}

#[test]
fn kmeans_with_m_n_plus_1_is_deterministic_and_splits_the_vest_when_forced() {
    let c = ouster(&scene(), 1);
    let mut a = detector(ClusterMethod::KMeans(KMeansParams::default()));
    let mut b = detector(ClusterMethod::KMeans(KMeansParams::default()));
    // n = 1 event cluster: m = 2, the vest and the sign.
    let ra = a.detect(&c, 1).unwrap().clone();
    let rb = b.detect(&c, 1).unwrap().clone();
    assert_eq!(ra, rb);
    assert_eq!(ra.clusters.len(), 2);
    assert_eq!(ra.clusters[0].centroid.points, 16);
    assert!(ra.iterations >= 1 && ra.iterations <= KMeansParams::default().max_iter);
    // n = 2 (the camera saw both bands): m = 3 splits the vest into its bands.
    let r3 = a.detect(&c, 2).unwrap();
    assert_eq!(r3.clusters.len(), 3);
    let mut pts: Vec<u32> = r3.clusters.iter().map(|c| c.centroid.points).collect();
    pts.sort_unstable();
    assert_eq!(pts, vec![8, 8, 8]);
}

#[test]
fn kmeans_degenerate_inputs() {
    let mut d = detector(ClusterMethod::KMeans(KMeansParams::default()));
    // No points, or fewer distinct points than m: fewer clusters, never empty ones.
    assert!(d.detect(&ouster(&[], 1), 3).unwrap().clusters.is_empty());
    let same = vec![bright(2.0, 0.0, 0.0); 5];
    let r = d.detect(&ouster(&same, 1), 4).unwrap();
    assert_eq!(r.clusters.len(), 1);
    assert_eq!(r.clusters[0].centroid.points, 5);
    let two = [bright(2.0, 0.0, 0.0), bright(2.0, 1.0, 0.0)];
    let r = d.detect(&ouster(&two, 1), 9).unwrap();
    assert_eq!(r.clusters.len(), 2);
}

#[test]
fn organised_cloud_with_row_padding_and_big_endian_custom_layout() {
    // A custom layout: range-less, f64 coordinates, u8 intensity, big-endian, 3 bytes of
    // padding at the end of every row, two rows.
    let fields = vec![
        PointField::new("intensity", 0, datatype::UINT8),
        PointField::new("x", 4, datatype::FLOAT64),
        PointField::new("y", 12, datatype::FLOAT64),
        PointField::new("z", 20, datatype::FLOAT64),
    ];
    let pts: [[f64; 4]; 4] = [
        [3.0, 0.1, 0.5, 200.0],
        [3.0, 0.2, 0.5, 10.0],
        [3.0, 0.15, 0.6, 250.0],
        [9.0, 0.0, 0.0, 240.0],
    ];
    let mut data = Vec::new();
    for row in pts.chunks(2) {
        for p in row {
            let mut b = vec![0u8; 28];
            b[0] = p[3] as u8;
            b[4..12].copy_from_slice(&p[0].to_be_bytes());
            b[12..20].copy_from_slice(&p[1].to_be_bytes());
            b[20..28].copy_from_slice(&p[2].to_be_bytes());
            data.extend_from_slice(&b);
        }
        data.extend_from_slice(&[0xEE; 3]);
    }
    let c = PointCloud2 {
        header: Header::default(),
        height: 2,
        width: 2,
        fields,
        is_bigendian: true,
        point_step: 28,
        row_step: 59,
        data: Cow::Owned(data),
        is_dense: true,
    };
    let mut d = LidarDetector::new(LidarParams {
        filter: FilterParams {
            field: ValueField::Intensity,
            threshold: Threshold::Fixed(100.0),
            ..Default::default()
        },
        method: ClusterMethod::Euclidean(EuclidParams {
            radius: 0.3,
            min_points: 1,
        }),
        ..Default::default()
    });
    let r = d.detect(&c, 0).unwrap();
    assert_eq!(r.stats.kept, 3);
    assert_eq!(r.clusters.len(), 2);
    assert_eq!(r.clusters[0].centroid.points, 2);
    assert!((r.clusters[0].centroid.y - 0.125).abs() < 1e-6);
    assert!((r.clusters[1].centroid.x - 9.0).abs() < 1e-6);
}

#[test]
fn adaptive_threshold_follows_the_scan() {
    let mut pts = scene();
    for p in &mut pts {
        p.intensity = if p.reflectivity > 100 { 5000.0 } else { 300.0 };
    }
    let mut d = LidarDetector::new(LidarParams {
        filter: FilterParams {
            field: ValueField::Intensity,
            threshold: Threshold::Adaptive {
                k_sigma: 1.0,
                floor: 50.0,
            },
            ..Default::default()
        },
        ..Default::default()
    });
    let r = d.detect(&ouster(&pts, 1), 1).unwrap();
    assert!(
        r.threshold > 300.0 && r.threshold < 5000.0,
        "{}",
        r.threshold
    );
    assert_eq!(r.stats.kept, 24);
}

#[test]
fn inconsistent_layouts_are_errors_naming_the_field() {
    let mut c = ouster(&scene(), 1);
    c.fields[5].datatype = datatype::FLOAT64; // reflectivity f64 at 24: fine (ends at 32)
    assert!(detector(ClusterMethod::default()).detect(&c, 0).is_ok());
    c.fields[0].offset = 45; // x f32 at 45 ends at 49 > 48
    let e = detector(ClusterMethod::default())
        .detect(&c, 0)
        .unwrap_err();
    assert!(
        matches!(e, CloudError::FieldPastPointStep { ref name, .. } if name == "x"),
        "{e}"
    );
    assert!(e.to_string().contains("`x`"));
    let mut c = ouster(&scene(), 1);
    c.width += 1;
    c.row_step += 48;
    let e = detector(ClusterMethod::default())
        .detect(&c, 0)
        .unwrap_err();
    assert!(matches!(e, CloudError::DataLength { .. }), "{e}");
    let mut c = ouster(&scene(), 1);
    c.fields.retain(|f| f.name != "reflectivity");
    let e = detector(ClusterMethod::default())
        .detect(&c, 0)
        .unwrap_err();
    assert!(e.to_string().contains("reflectivity"), "{e}");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    /// Any bytes under any field list: detection never panics, and when it succeeds the
    /// counts add up and every centroid is finite and inside its box.
    #[test]
    fn arbitrary_clouds_never_panic(
        data in proptest::collection::vec(any::<u8>(), 0..600),
        offsets in proptest::collection::vec(0u32..64, 4),
        types in proptest::collection::vec(0u8..10, 4),
        point_step in 0u32..64,
        width in 0u32..20,
        height in 0u32..4,
        kmeans in any::<bool>(),
        n in 0usize..5,
    ) {
        let names = ["x", "y", "z", "reflectivity"];
        let fields = (0..4).map(|i| PointField::new(names[i], offsets[i], types[i])).collect();
        let c = PointCloud2 {
            header: Header::default(),
            height,
            width,
            fields,
            is_bigendian: data.first().is_some_and(|b| b & 1 == 1),
            point_step,
            row_step: point_step * width,
            data: Cow::Owned(data),
            is_dense: false,
        };
        let method = if kmeans { ClusterMethod::KMeans(KMeansParams::default()) } else {
            ClusterMethod::Euclidean(EuclidParams { radius: 0.5, min_points: 1 })
        };
        if let Ok(r) = detector(method).detect(&c, n) {
            let s = r.stats;
            prop_assert_eq!(s.total, s.non_finite + s.zero_range + s.out_of_range + s.below_threshold + s.kept);
            let in_clusters: u32 = r.clusters.iter().map(|c| c.centroid.points).sum();
            prop_assert_eq!(in_clusters, s.kept);
            for cl in &r.clusters {
                let p = [cl.centroid.x, cl.centroid.y, cl.centroid.z];
                for d in 0..3 {
                    prop_assert!(p[d].is_finite());
                    prop_assert!(p[d] >= cl.min[d] - 1e-3 && p[d] <= cl.max[d] + 1e-3);
                }
            }
        }
    }
}
