//! Against ouster-sdk 1.0.1 (PyPI, tests-py/ouster_peer.py): every real capture, the
//! column-window, CRC and two-sensors-on-one-port ones included, decodes to ouster-sdk's
//! own frames (the MD5 of every field, FLAGS too), and the points equal ouster-sdk's
//! `XYZLut` in os_sensor and os_lidar to 1 mm; the decode-time reflector filter keeps
//! exactly the bright pixels, at ouster-sdk's points.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod ouster_util;
use ouster_util::*;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use subtrack_perception::lidar::{FilterParams, LidarDetector, LidarParams, Threshold};
use subtrack_perception::ouster::{
    Assembler, Frame, PointFrame, ReflectorFilter, ReflectorScan, SensorMetadata, XyzLut,
    frame_to_cloud,
};

/// Runs the peer on a capture; gives its frame digests and the prefix of its XYZ files.
fn peer_frames(meta: &str, pcap: &str) -> (Vec<HashMap<String, String>>, PathBuf) {
    let dir = std::env::temp_dir().join(format!("subtrack-ouster-peer-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let prefix = dir.join(pcap.replace('.', "_") + &meta.replace('.', "_"));
    let script = subtrack_testkit::workspace_root().join("tests-py/ouster_peer.py");
    let out = std::process::Command::new(ouster_python())
        .arg(script)
        .arg("frames")
        .arg(data(meta).unwrap())
        .arg(data(pcap).unwrap())
        .arg(&prefix)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "peer: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = std::fs::read_to_string(prefix.with_extension("json"))
        .unwrap_or_else(|_| std::fs::read_to_string(format!("{}.json", prefix.display())).unwrap());
    (serde_json::from_str(&text).unwrap(), prefix)
}

fn read_xyz(prefix: &std::path::Path, i: usize, frame: PointFrame) -> Vec<f64> {
    let path = format!("{}.{i}.{}.xyz", prefix.display(), frame.frame_id());
    let bytes = std::fs::read(path).unwrap();
    bytes
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

/// Largest distance between our points and ouster-sdk's, metres.
fn max_xyz_error(frame: &Frame, lut: &XyzLut, sdk: &[f64]) -> f64 {
    let mut worst = 0f64;
    for u in 0..frame.height {
        for v in 0..frame.width {
            let i = u * frame.width + v;
            let p = lut.point(u, v, frame.range[i]);
            for d in 0..3 {
                worst = worst.max((f64::from(p[d]) - sdk[i * 3 + d]).abs());
            }
        }
    }
    worst
}

/// The reflector path keeps exactly the pixels the filter rule selects from the full
/// frame, each at ouster-sdk's point.
fn check_reflectors(
    meta: &SensorMetadata,
    payloads: &[Vec<u8>],
    frames: &[Frame],
    sdk: &[Vec<f64>],
) {
    let params = FilterParams {
        threshold: subtrack_perception::lidar::Threshold::Fixed(30.0),
        ..FilterParams::default()
    };
    let filter = ReflectorFilter::from_params(&params).unwrap();
    let lut = Arc::new(XyzLut::new(meta, PointFrame::Sensor));
    let mut asm = Assembler::for_sensor(meta, ReflectorScan::new(lut, filter));
    let mut scans = Vec::new();
    for p in payloads {
        asm.push(p, |s, _| scans.push(s.clone()));
    }
    asm.flush(|s, _| scans.push(s.clone()));
    assert_eq!(scans.len(), frames.len());
    for ((scan, frame), sdk) in scans.iter().zip(frames).zip(sdk) {
        let w = frame.width;
        let expected = (0..frame.range.len())
            .filter(|&i| {
                let r = frame.range[i];
                // The PointCloud2 filter's rule: range field (mm) × 0.001 in f32.
                let m = r as f32 * 0.001;
                f32::from(frame.reflectivity[i]) >= 30.0 && r > 0 && (0.3..=30.0).contains(&m)
            })
            .count();
        assert_eq!(scan.kept.len(), expected);
        assert_eq!(scan.stats.kept as usize, expected);
        for (k, &v) in scan.kept.iter().zip(&scan.kept_column) {
            let v = usize::from(v);
            let near = (0..frame.height).any(|u| {
                let i = (u * w + v) * 3;
                (0..3).all(|d| (f64::from(k.p[d]) - sdk[i + d]).abs() < 1e-3)
            });
            assert!(
                near,
                "kept point {:?} of column {v} is not an ouster-sdk point",
                k.p
            );
        }
    }
}

/// The recording cloud is ouster-ros's layout destaggered as ouster-sdk destaggers, and
/// the unchanged `PointCloud2` detector finds in it the clusters the decode-time path
/// finds.
fn check_cloud(
    meta: &SensorMetadata,
    payloads: &[Vec<u8>],
    frame: &Frame,
    prefix: &Path,
    i: usize,
) {
    let lut = XyzLut::new(meta, PointFrame::Sensor);
    let cloud = frame_to_cloud(frame, meta, &lut, PointFrame::Sensor, 0);
    assert_eq!(
        (cloud.height as usize, cloud.width as usize),
        (frame.height, frame.width)
    );
    assert_eq!(cloud.header.frame_id, "os_sensor");
    let sdk: Vec<u32> = std::fs::read(format!("{}.{i}.range_destaggered", prefix.display()))
        .unwrap()
        .chunks_exact(4)
        .map(|c| u32::from_le_bytes(c.try_into().unwrap()))
        .collect();
    for (k, point) in cloud.data.chunks_exact(48).enumerate() {
        assert_eq!(
            u32::from_le_bytes(point[32..36].try_into().unwrap()),
            sdk[k],
            "point {k}"
        );
    }
    if i > 0 {
        return;
    }
    let params = LidarParams {
        filter: FilterParams {
            threshold: Threshold::Fixed(30.0),
            ..FilterParams::default()
        },
        ..LidarParams::default()
    };
    let mut from_cloud = LidarDetector::new(params.clone());
    let a = from_cloud.detect(&cloud, 0).unwrap().clone();
    let filter = ReflectorFilter::from_params(&params.filter).unwrap();
    let mut asm = Assembler::for_sensor(meta, ReflectorScan::new(Arc::new(lut), filter));
    let mut live = LidarDetector::new(params);
    let mut b = None;
    for p in payloads {
        asm.push(p, |s, _| {
            b.get_or_insert_with(|| live.detect_kept(&s.kept, s.stats, s.threshold(), 0).clone());
        });
    }
    asm.flush(|s, _| {
        b.get_or_insert_with(|| live.detect_kept(&s.kept, s.stats, s.threshold(), 0).clone());
    });
    let b = b.unwrap();
    assert_eq!(a.stats.kept, b.stats.kept);
    assert_eq!(a.clusters.len(), b.clusters.len());
    let key =
        |c: &subtrack_perception::lidar::Cluster| (c.centroid.points, (c.centroid.x * 1e3) as i64);
    let (mut ca, mut cb) = (a.clusters.clone(), b.clusters.clone());
    ca.sort_by_key(key);
    cb.sort_by_key(key);
    for (x, y) in ca.iter().zip(&cb) {
        assert_eq!(x.centroid.points, y.centroid.points);
        assert!(
            (x.centroid.x - y.centroid.x).abs() < 1e-4
                && (x.centroid.z - y.centroid.z).abs() < 1e-4
        );
    }
}

fn check(meta_name: &str, pcap: &str) {
    if data(pcap).is_none() {
        eprintln!("SKIPPED {pcap}: data opted out");
        return;
    }
    let meta = metadata(meta_name);
    let (want, prefix) = peer_frames(meta_name, pcap);
    let port = meta.udp_port_lidar.unwrap_or(7502);
    let payloads: Vec<Vec<u8>> = lidar_payloads(pcap)
        .into_iter()
        .filter(|d| d.dst_port == port)
        .map(|d| d.payload)
        .collect();
    let (frames, stats) = decode_frames(&meta, payloads.clone());
    assert_eq!(frames.len(), want.len(), "{pcap}: frames ({stats:?})");
    let mut sdk_sensor = Vec::new();
    for (i, ((frame, _), want)) in frames.iter().zip(&want).enumerate() {
        let got = frame_digest(frame);
        assert!(want.contains_key("RANGE") && want.contains_key("FLAGS"));
        for (k, v) in want {
            assert_eq!(got.get(k), Some(v), "{pcap} frame {i} field {k}");
        }
        for pf in [PointFrame::Sensor, PointFrame::Lidar] {
            let sdk = read_xyz(&prefix, i, pf);
            let err = max_xyz_error(frame, &XyzLut::new(&meta, pf), &sdk);
            assert!(
                err < 1e-3,
                "{pcap} frame {i} {pf:?}: {err} m from ouster-sdk"
            );
            if pf == PointFrame::Sensor {
                sdk_sensor.push(sdk);
            }
        }
    }
    for (i, (frame, _)) in frames.iter().enumerate() {
        check_cloud(&meta, &payloads, frame, &prefix, i);
    }
    let only_frames: Vec<Frame> = frames.into_iter().map(|f| f.0).collect();
    check_reflectors(&meta, &payloads, &only_frames, &sdk_sensor);
}

#[test]
fn os0_128_rng15() {
    check(
        "OS-0-128-U1_v2.3.0_1024x10.json",
        "OS-0-128-U1_v2.3.0_1024x10.pcap",
    );
}

#[test]
fn os0_32_rng19_dual() {
    check(
        "OS-0-32-U1_v2.2.0_1024x10.json",
        "OS-0-32-U1_v2.2.0_1024x10.pcap",
    );
}

#[test]
fn os1_32_legacy() {
    check(
        "OS-1-32-G_v2.1.1_1024x10.json",
        "OS-1-32-G_v2.1.1_1024x10.pcap",
    );
}

#[test]
fn os2_128_rng19() {
    check(
        "OS-2-128-U1_v2.3.0_1024x10.json",
        "OS-2-128-U1_v2.3.0_1024x10.pcap",
    );
}

#[test]
fn column_window() {
    check("windowed_frame1_0.json", "windowed_frame1.pcap");
}

#[test]
fn crc_capture() {
    check("crc_test.json", "crc_test.pcap");
}

#[test]
fn two_sensors_same_ports() {
    // Each sensor's metadata takes its own packet (the capture has one of each); the
    // other sensor's is refused by its size, and counted: the OS1-64's 12,608 bytes are
    // short of the OS0-128's 24,896 (truncated), the OS0-128's too long for the OS1-64.
    for (m, truncated, wrong_size) in [
        ("same_ports_legacy.1.json", 1, 0),
        ("same_ports_legacy.2.json", 0, 1),
    ] {
        check(m, "same_ports_legacy.pcap");
        let meta = metadata(m);
        let payloads = lidar_payloads("same_ports_legacy.pcap")
            .into_iter()
            .map(|d| d.payload);
        let (_, stats) = decode_frames(&meta, payloads);
        assert_eq!(
            (stats.packets, stats.truncated, stats.wrong_size),
            (1, truncated, wrong_size),
            "{m}: {stats:?}"
        );
    }
}
