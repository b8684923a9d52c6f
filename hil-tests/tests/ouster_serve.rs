//! The simulated OS0 as Ouster UDP (`sim --serve --ouster-udp`), checked by the
//! independent peer ouster-sdk 1.0.1 (PyPI; tests-py/ouster_peer.py `decode`).
//!
//! Two rendered scans (a person 3 m ahead, then 3.5 m) go through the served sensor's
//! own path ([`OusterSink`]: the cloud as the simulator publishes it, to packets, to a
//! 127.0.0.1 UDP socket); ouster-sdk reads the metadata file the simulator writes and
//! decodes the packets received. Asserted, for the simulator's profile
//! (RNG19_RFL8_SIG16_NIR16) and LEGACY, RNG15_RFL8_NIR8 and the dual profile:
//! - ouster-sdk's destaggered RANGE, REFLECTIVITY, SIGNAL and NEAR_IR equal the
//!   rendered scan's range, reflectivity, intensity and ambient byte for byte (RNG15:
//!   as that profile carries them, range in 8 mm units, near-IR in 16s), so a wrong field
//!   or stagger fails;
//! - its XYZ of every pixel is the point the renderer cast, to 1 mm plus the profile's
//!   range step (the metadata's beam angles agree with the stagger);
//! - every packet's header: packet type 1, the frame id (65535, then 0: it wraps), the
//!   metadata's init_id and serial (ouster-sdk's `validate` finds no fault), the CRC-64
//!   ouster-sdk computes; every column's measurement id, timestamp and valid status.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::time::Duration;
use subtrack_hil::geom::V2;
use subtrack_hil::harness::EPOCH_US;
use subtrack_hil::lidar::{Actors, LidarConfig, OusterPoint, Scan, SensorPose, render_scan};
use subtrack_hil::ouster::{OusterSink, SIM_SERIAL, sim_metadata, sim_metadata_json};
use subtrack_hil::person::{PersonState, Vest};
use subtrack_hil::rng::Rng;
use subtrack_hil::scenario::ci_lidar;
use subtrack_hil::serve::SensorSink;
use subtrack_hil::world::Mine;
use subtrack_perception::lidar::cloud::{OUSTER_POINT_STEP, ouster_fields};
use subtrack_perception::ouster::Profile;
use subtrack_perception::ros::{Header, PointCloud2};

/// The other sensors' sink: nothing is published to it here.
struct Nowhere;

impl SensorSink for Nowhere {
    fn prepare(&mut self, topics: &[(&str, &str)], _: Duration) -> Result<(), String> {
        assert!(topics.iter().all(|(t, _)| *t != "/ouster/points"));
        Ok(())
    }
    fn publish(&mut self, topic: &str, _: &str, _: u64, _: &[u8]) -> Result<(), String> {
        panic!("{topic} handed on")
    }
}

fn scan(cfg: &LidarConfig, ahead: f64, stamp_us: u64, seed: u64) -> Scan {
    let mine = Mine::standard();
    let sensor = |_f: f64| SensorPose {
        origin: V2::new(-40.0, 0.0),
        z: 0.75,
        yaw: 0.0,
    };
    let actors = |_f: f64| Actors {
        person: PersonState {
            position: V2::new(-40.0 + ahead, 0.0),
            velocity: V2::default(),
            heading: 0.0,
            looking_back: false,
            walked_m: 0.0,
        },
        other: None,
    };
    let mut rng = Rng::new(seed);
    render_scan(
        cfg,
        &mine,
        &Vest::default(),
        stamp_us,
        &sensor,
        &actors,
        &mut rng,
    )
}

/// The cloud of a scan as the simulator publishes it (ouster-ros's layout).
fn cloud_cdr(s: &Scan) -> Vec<u8> {
    PointCloud2 {
        header: Header::new((s.stamp_us + EPOCH_US) * 1000, "os_sensor"),
        height: u32::from(s.channels),
        width: u32::from(s.columns),
        fields: ouster_fields(),
        is_bigendian: false,
        point_step: OUSTER_POINT_STEP,
        row_step: OUSTER_POINT_STEP * u32::from(s.columns),
        data: s.to_bytes().into(),
        is_dense: false,
    }
    .encode()
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("subtrack-ouster-serve-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// Serves `scans` through the sink to a local socket; gives the datagrams received.
fn serve(meta_profile: Profile, cfg: &LidarConfig, scans: &[Scan]) -> (String, Vec<Vec<u8>>) {
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let port = rx.local_addr().unwrap().port();
    let meta = sim_metadata(cfg, meta_profile, port, 0x00ab_cdef);
    let json = sim_metadata_json(&meta);
    let got = std::thread::scope(|s| {
        let h = s.spawn(|| {
            let mut got = Vec::new();
            let mut buf = vec![0u8; 65_536];
            while let Ok(n) = rx.recv(&mut buf) {
                got.push(buf[..n].to_vec());
            }
            got
        });
        let mut sink =
            OusterSink::new(Nowhere, meta, cfg.rate_hz, rx.local_addr().unwrap()).unwrap();
        sink.prepare(&subtrack_hil::harness::SENSOR_TOPICS, Duration::ZERO)
            .unwrap();
        for sc in scans {
            sink.publish(
                "/ouster/points",
                "sensor_msgs/msg/PointCloud2",
                0,
                &cloud_cdr(sc),
            )
            .unwrap();
        }
        drop(sink);
        h.join().unwrap()
    });
    (json, got)
}

/// Runs ouster-sdk on the metadata and packets; gives its JSON and the output prefix.
fn peer_decode(name: &str, meta_json: &str, packets: &[Vec<u8>]) -> (serde_json::Value, PathBuf) {
    let meta = scratch(&format!("{name}.json"));
    std::fs::write(&meta, meta_json).unwrap();
    let bin = scratch(&format!("{name}.packets"));
    std::fs::write(&bin, packets.concat()).unwrap();
    let out = scratch(name);
    let script = subtrack_testkit::workspace_root().join("tests-py/ouster_peer.py");
    let o = std::process::Command::new(subtrack_testkit::ouster_python())
        .arg(script)
        .arg("decode")
        .args([&meta, &bin, &out])
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "peer: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let text = std::fs::read_to_string(format!("{}.json", out.display())).unwrap();
    (serde_json::from_str(&text).unwrap(), out)
}

/// A field file of ouster-sdk as unsigned values (its dtype from its size).
fn field(prefix: &Path, i: usize, name: &str, pixels: usize) -> Vec<u64> {
    let b = std::fs::read(format!("{}.{i}.{name}", prefix.display())).unwrap();
    let width = b.len() / pixels;
    assert!(
        [1, 2, 4, 8].contains(&width) && b.len() == width * pixels,
        "{name}"
    );
    b.chunks_exact(width)
        .map(|c| c.iter().rev().fold(0u64, |a, &x| (a << 8) | u64::from(x)))
        .collect()
}

/// What the profile carries of a rendered point, as ouster-sdk scales it.
fn expected(p: Profile, pt: &OusterPoint) -> [u64; 4] {
    let signal = u64::from(pt.intensity.round() as u16);
    let (range, refl, nir) = (
        u64::from(pt.range),
        u64::from(pt.reflectivity),
        u64::from(pt.ambient),
    );
    match p {
        Profile::Rng15Rfl8Nir8 => [range >> 3 << 3, refl, 0, nir.min(255 << 4) >> 4 << 4],
        _ => [range, refl, signal, nir],
    }
}

fn check_profile(profile: Profile) {
    let cfg = ci_lidar();
    let period = cfg.period_us();
    // Frame ids 65535 and 0: the second scan's id wraps.
    let t0 = 65_535 * period;
    let scans = [scan(&cfg, 3.0, t0, 1), scan(&cfg, 3.5, t0 + period, 2)];
    let (meta, packets) = serve(profile, &cfg, &scans);
    let (h, w) = (usize::from(cfg.channels), usize::from(cfg.columns));
    assert_eq!(packets.len(), 2 * w / 16, "{profile:?}: packets received");
    let name = profile.name();
    let (peer, prefix) = peer_decode(name, &meta, &packets);

    // Headers.
    let legacy = profile == Profile::Legacy;
    for (k, p) in peer["packets"].as_array().unwrap().iter().enumerate() {
        let fid = if k < w / 16 { 65_535 } else { 0 };
        assert_eq!(p["frame_id"], fid, "{name} packet {k}");
        assert!(
            p["validate"].as_str().unwrap().ends_with("NONE"),
            "{name} {p}"
        );
        if !legacy {
            assert_eq!(p["packet_type"], 1, "{name} {p}");
            assert_eq!(p["init_id"], 0x00ab_cdef, "{name} {p}");
            assert_eq!(p["prod_sn"], SIM_SERIAL, "{name} {p}");
            assert_eq!(p["crc"], p["calculated_crc"], "{name} {p}");
        }
    }
    let frames = peer["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 2, "{name}");
    let quantum = if profile == Profile::Rng15Rfl8Nir8 {
        8e-3
    } else {
        0.0
    };
    for (i, (f, sc)) in frames.iter().zip(&scans).enumerate() {
        let stamp_ns = (sc.stamp_us + EPOCH_US) * 1000;
        for m in 0..w {
            assert_eq!(f["measurement_id"][m], m, "{name} frame {i}");
            let ts = stamp_ns + m as u64 * period * 1000 / w as u64;
            assert_eq!(f["timestamp"][m], ts, "{name} frame {i} column {m}");
            let valid = if legacy { 0xffff_ffff_u64 } else { 1 };
            assert_eq!(f["status"][m], valid, "{name} frame {i} column {m}");
        }
        // Fields, destaggered by ouster-sdk, against the rendered image.
        let names = ["RANGE", "REFLECTIVITY", "SIGNAL", "NEAR_IR"];
        let got: Vec<Vec<u64>> = names
            .iter()
            .map(|n| match profile {
                Profile::Rng15Rfl8Nir8 if *n == "SIGNAL" => vec![0; h * w],
                _ => field(&prefix, i, n, h * w),
            })
            .collect();
        for (px, pt) in sc.points.iter().enumerate() {
            let want = expected(profile, pt);
            for (k, n) in names.iter().enumerate() {
                assert_eq!(
                    got[k][px],
                    want[k],
                    "{name} frame {i}: {n} of row {}, column {}",
                    px / w,
                    px % w
                );
            }
        }
        // Points: ouster-sdk's XYZ of each pixel is the point the renderer cast.
        let b = std::fs::read(format!("{}.{i}.xyz", prefix.display())).unwrap();
        let xyz: Vec<f64> = b
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
            .collect();
        let mut worst = 0f64;
        for (px, pt) in sc.points.iter().enumerate() {
            for (d, v) in [pt.x, pt.y, pt.z].into_iter().enumerate() {
                worst = worst.max((xyz[px * 3 + d] - f64::from(v)).abs());
            }
        }
        assert!(
            worst < 1e-3 + quantum,
            "{name} frame {i}: XYZ off by {worst} m"
        );
    }
}

#[test]
fn ouster_sdk_decodes_the_simulated_sensor_rng19() {
    check_profile(Profile::Rng19Rfl8Sig16Nir16);
}

#[test]
fn ouster_sdk_decodes_the_simulated_sensor_legacy() {
    check_profile(Profile::Legacy);
}

#[test]
fn ouster_sdk_decodes_the_simulated_sensor_rng15() {
    check_profile(Profile::Rng15Rfl8Nir8);
}

#[test]
fn ouster_sdk_decodes_the_simulated_sensor_dual() {
    check_profile(Profile::Rng19Rfl8Sig16Nir16Dual);
}
