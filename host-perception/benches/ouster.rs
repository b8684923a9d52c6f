//! Ouster UDP input at full rate (`cargo bench -p subtrack-perception --bench ouster`).
//!
//! 1. Packets → clusters of one OS0-128 2048×10 scan (262,144 pixels, 128 packets of
//!    RNG19_RFL8_SIG16_NIR16 with CRC-64, or RNG15_RFL8_NIR8, or LEGACY): every packet
//!    checked and placed, the bright returns kept at decode time, clustered. p50 and max
//!    over `SUBTRACK_OUSTER_BENCH_SCANS` scans (default 300). Goal: ≤ 0.5 ms on one core.
//! 2. Loopback streaming at the sensor's rate (1,280 packets/s, 2.6 M points/s) into
//!    the live receiver for `SUBTRACK_OUSTER_BENCH_SECONDS` (default 5; 60 for the
//!    recorded figure), clustering every scan: packets lost by subtrack (counted from
//!    frame and column ids and checked against the sender's count) and the socket
//!    buffer granted.
//!
//! The scene: a 4 m wide drift (every pixel has a return, reflectivity 10-49), a
//! person's two vest bands and two signs (reflectivity 240).
#![allow(missing_docs, clippy::unwrap_used, clippy::expect_used)]

use std::hint::black_box;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use subtrack_perception::lidar::{LidarDetector, LidarParams};
use subtrack_perception::ouster::{
    Assembler, OusterReceiver, PointFrame, Profile, ReceiverConfig, ReflectorFilter, ReflectorScan,
    SensorMetadata, Sizes, XyzLut, crc64_xz,
};

const W: usize = 2048;
const H: usize = 128;
const CPP: usize = 16;
const INIT_ID: u32 = 5_431_292;
const SERIAL: u64 = 122_150_000_150;

/// The real OS0-128's metadata, switched to 2048x10 and `profile`.
fn metadata(profile: Profile, crc: bool) -> SensorMetadata {
    let path = subtrack_testkit::data_file("ouster/OS-0-128-U1_v2.3.0_1024x10.json")
        .expect("the shared OS0-128 metadata");
    let mut m = SensorMetadata::from_file(&path).unwrap();
    m.format.columns_per_frame = W as u32;
    m.format.column_window.end = W as u32 - 1;
    m.format.profile = profile;
    // Firmware 3.x writes the footer CRC-64 (subtrack requires it once one was valid).
    m.firmware = if crc { "v3.1.0" } else { "v2.3.0" }.into();
    m.init_id = INIT_ID;
    m.serial = SERIAL;
    m
}

/// Range (mm) and reflectivity of pixel (row, col) in the drift scene.
fn scene(meta: &SensorMetadata, u: usize, v: usize) -> (u32, u8) {
    let el = meta.beam_altitude_angles[u].to_radians();
    let az = std::f64::consts::PI - std::f64::consts::TAU * (v as f64 + 0.5) / W as f64;
    let d = [el.cos() * az.cos(), el.cos() * az.sin(), el.sin()];
    let mut s = f64::INFINITY;
    for (k, lim) in [
        (1, 2.0),
        (1, -2.0),
        (2, -0.6),
        (2, 2.4),
        (0, 20.0),
        (0, -20.0),
    ] {
        let t: f64 = lim / d[k];
        if t > 0.0 && t < s {
            s = t;
        }
    }
    let z = s * d[2];
    let band =
        s * d[0] > 2.9 && az.abs() < 0.06 && ((0.5..0.6).contains(&z) || (0.75..0.85).contains(&z));
    let sign = (az - 0.5).abs() < 0.03 && (1.0..1.3).contains(&z);
    let sign2 = (az + 2.0).abs() < 0.03 && (0.9..1.2).contains(&z);
    let refl = if band || sign || sign2 {
        240
    } else {
        10 + (v % 40) as u8
    };
    ((s * 1000.0) as u32, refl)
}

/// The packets of frame `fid` (sensor timestamps from `t0`).
fn encode_frame(meta: &SensorMetadata, fid: u16, t0: u64, px: &[(u32, u8)]) -> Vec<Vec<u8>> {
    let p = meta.format.profile;
    let s = Sizes::of(p, H, CPP);
    (0..W / CPP)
        .map(|k| {
            let mut b = vec![0u8; s.packet];
            if p != Profile::Legacy {
                b[0] = 1;
                b[2..4].copy_from_slice(&fid.to_le_bytes());
                b[4..7].copy_from_slice(&INIT_ID.to_le_bytes()[..3]);
                b[7..12].copy_from_slice(&SERIAL.to_le_bytes()[..5]);
            }
            for c in 0..CPP {
                let v = k * CPP + c;
                let col = &mut b[s.header + c * s.column..][..s.column];
                col[0..8].copy_from_slice(&(t0 + v as u64 * 48_828).to_le_bytes());
                col[8..10].copy_from_slice(&(v as u16).to_le_bytes());
                if p == Profile::Legacy {
                    col[10..12].copy_from_slice(&fid.to_le_bytes());
                    col[s.column - 4..].copy_from_slice(&u32::MAX.to_le_bytes());
                } else {
                    col[10] = 1;
                }
                for u in 0..H {
                    let (r, refl) = px[u * W + v];
                    let q = &mut col[s.col_header + u * s.pixel..][..s.pixel];
                    match p {
                        Profile::Rng15Rfl8Nir8 => {
                            q[0..2].copy_from_slice(&(((r / 8).min(0x7fff)) as u16).to_le_bytes());
                            q[2] = refl;
                        }
                        _ => {
                            q[0..4].copy_from_slice(&r.min(0x7ffff).to_le_bytes());
                            let at = if p == Profile::Rng19Rfl8Sig16Nir16Dual {
                                3
                            } else {
                                4
                            };
                            q[at] = refl;
                        }
                    }
                }
            }
            if p != Profile::Legacy {
                let n = b.len() - 8;
                let crc = crc64_xz(&b[..n]);
                b[n..].copy_from_slice(&crc.to_le_bytes());
            }
            b
        })
        .collect()
}

/// Renumbers a frame's packets (a sensor counts frames up), CRC updated.
fn set_frame_id(packets: &mut [Vec<u8>], fid: u16, profile: Profile) {
    let s = Sizes::of(profile, H, CPP);
    for b in packets {
        if profile == Profile::Legacy {
            for c in 0..CPP {
                let at = c * s.column + 10;
                b[at..at + 2].copy_from_slice(&fid.to_le_bytes());
            }
            continue;
        }
        b[2..4].copy_from_slice(&fid.to_le_bytes());
        let n = b.len() - 8;
        let crc = crc64_xz(&b[..n]);
        b[n..].copy_from_slice(&crc.to_le_bytes());
    }
}

fn scene_pixels(meta: &SensorMetadata) -> Vec<(u32, u8)> {
    (0..H * W).map(|i| scene(meta, i / W, i % W)).collect()
}

fn percentile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn new_scan(meta: &SensorMetadata, params: &LidarParams) -> Assembler<ReflectorScan> {
    let lut = Arc::new(XyzLut::new(meta, PointFrame::Sensor));
    let filter = ReflectorFilter::from_params(&params.filter).unwrap();
    Assembler::for_sensor(meta, ReflectorScan::new(lut, filter))
}

fn decode_cost(profile: Profile, crc: bool, scans: usize) {
    let meta = metadata(profile, crc);
    let px = scene_pixels(&meta);
    let mut frame = encode_frame(&meta, 0, 0, &px);
    let params = LidarParams::default();
    let mut asm = new_scan(&meta, &params);
    let mut det = LidarDetector::new(params);
    let mut times = Vec::with_capacity(scans);
    let mut clusters = 0;
    for i in 0..scans + 10 {
        set_frame_id(&mut frame, i as u16, profile);
        let t = Instant::now();
        for p in &frame {
            asm.push(black_box(p), |s, _| {
                let d = det.detect_kept(&s.kept, s.stats, s.threshold(), 1);
                clusters = d.clusters.len();
            });
        }
        if i >= 10 {
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    let st = asm.stats();
    assert_eq!((st.packets_refused(), st.frames_partial), (0, 0), "{st:?}");
    let kept = asm.sink().kept.len();
    let (p50, max) = (percentile(&mut times, 0.5), percentile(&mut times, 1.0));
    println!(
        "ouster decode+filter+cluster {:<28} {:<6} 2048x128: p50 {p50:.3} ms, max {max:.3} ms \
         ({kept} kept, {clusters} clusters, {scans} scans)",
        profile.name(),
        if crc { "CRC" } else { "no CRC" }
    );
}

fn streaming(seconds: f64) {
    let meta = metadata(Profile::Rng19Rfl8Sig16Nir16, true);
    let px = scene_pixels(&meta);
    let params = LidarParams::default();
    let cfg = ReceiverConfig {
        bind: "127.0.0.1:0".parse().unwrap(),
        ..ReceiverConfig::default()
    };
    let mut rx = OusterReceiver::bind(&cfg, new_scan(&meta, &params)).unwrap();
    let port = rx.local_addr().port();
    let frames = (seconds * 10.0).ceil() as usize;
    let packets: Vec<Vec<Vec<u8>>> = (0..frames)
        .map(|f| encode_frame(&meta, f as u16, f as u64 * 100_000_000, &px))
        .collect();
    let mut det = LidarDetector::new(params);
    let done = AtomicBool::new(false);
    let mut scan_ms = Vec::new();
    std::thread::scope(|s| {
        s.spawn(|| {
            let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
            let start = Instant::now();
            let period = Duration::from_secs_f64(0.1 / (W / CPP) as f64);
            for (i, p) in packets.iter().flatten().enumerate() {
                let due = period * i as u32;
                if let Some(wait) = due.checked_sub(start.elapsed()) {
                    std::thread::sleep(wait);
                }
                sock.send_to(p, ("127.0.0.1", port)).unwrap();
            }
            done.store(true, Ordering::SeqCst);
        });
        loop {
            let finished = done.load(Ordering::SeqCst);
            let r = rx
                .receive(|sc, _| {
                    let t = Instant::now();
                    black_box(det.detect_kept(&sc.kept, sc.stats, sc.threshold(), 1));
                    scan_ms.push(t.elapsed().as_secs_f64() * 1e3);
                })
                .unwrap();
            if finished && r.timeouts > 0 {
                break;
            }
        }
    });
    let st = *rx.stats();
    let sent = (frames * W / CPP) as u64;
    let lost_by_ids = st.packets_lost(rx.assembler().format());
    println!(
        "ouster loopback stream {seconds} s at 1280 packets/s (2.6 M points/s, {} MB/s): \
         sent {sent}, accepted {}, lost {} (from frame/column ids: {lost_by_ids}), \
         frames complete {} partial {}, socket buffer granted {} bytes, \
         cluster p50 {:.3} ms",
        Sizes::of(Profile::Rng19Rfl8Sig16Nir16, H, CPP).packet as f64 * 1280.0 / 1e6,
        st.packets,
        sent - st.packets,
        st.frames_complete,
        st.frames_partial,
        rx.recv_buffer_bytes(),
        percentile(&mut scan_ms, 0.5),
    );
}

fn main() {
    // `cargo bench` passes --bench; `cargo test --benches` does not: then run briefly.
    let full = std::env::args().any(|a| a == "--bench");
    let env = |k: &str, d: f64| {
        std::env::var(k)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(d)
    };
    let scans = if full {
        env("SUBTRACK_OUSTER_BENCH_SCANS", 300.0)
    } else {
        3.0
    } as usize;
    for (p, crc) in [
        (Profile::Rng19Rfl8Sig16Nir16, true),
        (Profile::Rng19Rfl8Sig16Nir16, false),
        (Profile::Rng15Rfl8Nir8, true),
        (Profile::Rng15Rfl8Nir8, false),
        (Profile::Rng19Rfl8Sig16Nir16Dual, false),
        (Profile::Legacy, false),
    ] {
        decode_cost(p, crc, scans);
    }
    streaming(if full {
        env("SUBTRACK_OUSTER_BENCH_SECONDS", 5.0)
    } else {
        0.3
    });
}
