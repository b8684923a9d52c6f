//! The live receiver over 127.0.0.1 UDP: ouster-sdk 1.0.1 encodes frames into packets
//! (`frame_to_packets`) for OS0-32/64/128 metadata in every profile, three lidar
//! modes and a wrapping column window, and sends them; subtrack's frames equal
//! ouster-sdk's (every field's MD5) and its points ouster-sdk's XYZ to 1 mm. A faulty
//! stream has each fault counted by name. The real captures replayed over UDP give
//! what decoding the pcap gives.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod ouster_util;
use ouster_util::*;
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use subtrack_perception::ouster::{
    Assembler, Frame, FrameInfo, FrameStats, OusterReceiver, PointFrame, ReceiverConfig,
    SensorMetadata, XyzLut,
};

fn config() -> ReceiverConfig {
    ReceiverConfig {
        bind: "127.0.0.1:0".parse().unwrap(),
        timeout: Duration::from_millis(300),
        ..ReceiverConfig::default()
    }
}

/// Receives until `send` has returned and the socket then fell silent.
fn receive_while(
    meta: &SensorMetadata,
    send: impl FnOnce(u16) + Send,
) -> (Vec<(Frame, FrameInfo)>, FrameStats, usize) {
    let asm = Assembler::for_sensor(meta, Frame::for_sensor(meta));
    let mut rx = OusterReceiver::bind(&config(), asm).unwrap();
    let port = rx.local_addr().port();
    let granted = rx.recv_buffer_bytes();
    let done = AtomicBool::new(false);
    let mut frames = Vec::new();
    std::thread::scope(|s| {
        s.spawn(|| {
            // Set even when the sender panics, so the receiving loop ends.
            struct Done<'a>(&'a AtomicBool);
            impl Drop for Done<'_> {
                fn drop(&mut self) {
                    self.0.store(true, Ordering::SeqCst);
                }
            }
            let _done = Done(&done);
            send(port);
        });
        let deadline = std::time::Instant::now() + Duration::from_secs(120);
        let mut idle_after_done = 0;
        while idle_after_done < 2 && std::time::Instant::now() < deadline {
            let finished = done.load(Ordering::SeqCst);
            let r = rx.receive(|f, i| frames.push((f.clone(), *i))).unwrap();
            if finished && r.timeouts > 0 {
                idle_after_done += 1;
            }
        }
    });
    (frames, *rx.stats(), granted)
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("subtrack-ouster-udp-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn peer(args: &[&std::ffi::OsStr]) {
    let script = subtrack_testkit::workspace_root().join("tests-py/ouster_peer.py");
    let out = std::process::Command::new(ouster_python())
        .arg(script)
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "peer: {}",
        String::from_utf8_lossy(&out.stderr)
    );
}

fn read_json(path: &Path) -> Vec<HashMap<String, String>> {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// Our frames, the counts, ouster-sdk's frame digests, the prefix of its files, and
/// the variant's metadata.
type Run = (
    Vec<(Frame, FrameInfo)>,
    FrameStats,
    Vec<HashMap<String, String>>,
    PathBuf,
    SensorMetadata,
);

/// Runs one variant through ouster-sdk and the receiver; gives our frames, the counts
/// and ouster-sdk's frames (digests, XYZ file prefix), with the variant's metadata.
fn run_variant(variant: &str) -> Option<Run> {
    let base = data("crc_test.json")?;
    let out = scratch(variant);
    peer(&[
        "meta".as_ref(),
        variant.as_ref(),
        base.as_os_str(),
        out.as_os_str(),
    ]);
    let meta =
        SensorMetadata::from_file(&PathBuf::from(format!("{}.meta.json", out.display()))).unwrap();
    let (frames, stats, granted) = receive_while(&meta, |port| {
        let port = port.to_string();
        peer(&[
            "send".as_ref(),
            variant.as_ref(),
            base.as_os_str(),
            port.as_ref(),
            out.as_os_str(),
        ]);
    });
    assert!(granted >= 1 << 20, "receive buffer {granted} bytes");
    let want = read_json(&PathBuf::from(format!("{}.json", out.display())));
    Some((frames, stats, want, out, meta))
}

fn check_frame(frame: &Frame, want: &HashMap<String, String>, meta: &SensorMetadata, xyz: &Path) {
    let got = frame_digest(frame);
    for (k, v) in want {
        assert_eq!(got.get(k), Some(v), "frame {} field {k}", frame.frame_id);
    }
    let sdk: Vec<f64> = std::fs::read(xyz)
        .unwrap()
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect();
    let lut = XyzLut::new(meta, PointFrame::Sensor);
    for u in 0..frame.height {
        for v in 0..frame.width {
            let i = u * frame.width + v;
            let p = lut.point(u, v, frame.range[i]);
            for d in 0..3 {
                let e = (f64::from(p[d]) - sdk[i * 3 + d]).abs();
                assert!(e < 1e-3, "pixel ({u}, {v}): {e} m from ouster-sdk");
            }
        }
    }
}

fn clean_variant(variant: &str) {
    let Some((frames, stats, want, out, meta)) = run_variant(variant) else {
        eprintln!("SKIPPED {variant}: data opted out");
        return;
    };
    assert_eq!(frames.len(), 3, "{variant}: {stats:?}");
    assert_eq!(want.len(), 3);
    for (i, ((frame, info), want)) in frames.iter().zip(&want).enumerate() {
        assert!(info.is_complete(), "{variant}: {info:?}");
        let xyz = PathBuf::from(format!("{}.{i}.os_sensor.xyz", out.display()));
        check_frame(frame, want, &meta, &xyz);
    }
    assert_eq!(stats.packets_refused(), 0, "{variant}: {stats:?}");
    assert_eq!((stats.frames_complete, stats.frames_partial), (3, 0));
}

#[test]
fn os0_128_rng19_1024x10() {
    clean_variant("os0-128-rng19-1024");
}

#[test]
fn os0_64_rng15_2048x10() {
    clean_variant("os0-64-rng15-2048");
}

#[test]
fn os0_32_dual_512x10() {
    clean_variant("os0-32-dual-512");
}

#[test]
fn os0_128_legacy_1024x10() {
    clean_variant("os0-128-legacy-1024");
}

#[test]
fn os0_128_rng15_wrapping_window() {
    clean_variant("os0-128-rng15-window");
}

#[test]
fn faults_are_counted_by_name() {
    let Some((frames, stats, want, out, meta)) = run_variant("faults") else {
        return;
    };
    let expected = FrameStats {
        packets: 64 * 3 - 1 + 1, // one lost, one repeated (accepted, no new column)
        truncated: 1,
        wrong_profile: 1,
        wrong_init_id: 1,
        late_packets: 1,
        duplicate_packets: 1,
        duplicate_columns: 16,
        reordered_packets: 1,
        frames_complete: 2,
        frames_partial: 1,
        columns_missing: 16,
        ..FrameStats::default()
    };
    assert_eq!(stats, expected);
    assert_eq!(frames.len(), 3);
    assert_eq!(frames[0].1.columns_received, 1024 - 16);
    // The frames after the faults are exactly ouster-sdk's.
    for i in 1..3 {
        let xyz = PathBuf::from(format!("{}.{i}.os_sensor.xyz", out.display()));
        check_frame(&frames[i].0, &want[i], &meta, &xyz);
    }
}

/// Each real capture's lidar packets, sent over UDP, give the frames decoding the pcap
/// gives (every field's MD5) and no refused packet.
#[test]
fn captures_replayed_over_udp() {
    for (name, meta_name) in [
        ("OS-0-128-U1_v2.3.0_1024x10", "OS-0-128-U1_v2.3.0_1024x10"),
        ("OS-0-32-U1_v2.2.0_1024x10", "OS-0-32-U1_v2.2.0_1024x10"),
        ("OS-1-32-G_v2.1.1_1024x10", "OS-1-32-G_v2.1.1_1024x10"),
        ("OS-2-128-U1_v2.3.0_1024x10", "OS-2-128-U1_v2.3.0_1024x10"),
        ("windowed_frame1", "windowed_frame1_0"),
        ("crc_test", "crc_test"),
    ] {
        if data(&format!("{name}.pcap")).is_none() {
            eprintln!("SKIPPED {name}: data opted out");
            continue;
        }
        let meta = metadata(&format!("{meta_name}.json"));
        let port = meta.udp_port_lidar.unwrap_or(7502);
        let payloads: Vec<Vec<u8>> = lidar_payloads(&format!("{name}.pcap"))
            .into_iter()
            .filter(|d| d.dst_port == port)
            .map(|d| d.payload)
            .collect();
        let (want, _) = decode_frames(&meta, payloads.clone());
        let (got, stats, _) = receive_while(&meta, |port| {
            let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
            for (i, p) in payloads.iter().enumerate() {
                sock.send_to(p, ("127.0.0.1", port)).unwrap();
                if i % 8 == 7 {
                    std::thread::sleep(Duration::from_millis(1));
                }
            }
        });
        assert_eq!(got.len(), want.len(), "{name}: {stats:?}");
        for ((g, gi), (w, wi)) in got.iter().zip(&want) {
            assert_eq!(frame_digest(g), frame_digest(w), "{name}");
            assert_eq!(gi.columns_received, wi.columns_received, "{name}");
        }
        assert_eq!(stats.packets_refused(), 0, "{name}: {stats:?}");
    }
}

/// Two LEGACY sensors on one port (their packets carry no ids): a receiver told its
/// sensor's source address takes only that sensor's packet and counts the other as
/// foreign, not as a refused packet.
#[test]
fn two_sensors_on_one_port_split_by_source() {
    if data("same_ports_legacy.pcap").is_none() {
        return;
    }
    let meta = metadata("same_ports_legacy.1.json");
    let payloads = lidar_payloads("same_ports_legacy.pcap");
    let (want, _) = decode_frames(
        &meta,
        payloads
            .iter()
            .filter(|d| d.payload.len() == 24_896)
            .map(|d| d.payload.clone()),
    );
    let cfg = ReceiverConfig {
        source: Some("127.0.0.2".parse().unwrap()),
        ..config()
    };
    let asm = Assembler::for_sensor(&meta, Frame::for_sensor(&meta));
    let mut rx = OusterReceiver::bind(&cfg, asm).unwrap();
    let port = rx.local_addr().port();
    // The OS0-128's packet from 127.0.0.2, the OS1-64's from 127.0.0.1.
    let a = std::net::UdpSocket::bind("127.0.0.2:0").unwrap();
    let b = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    for d in &payloads {
        let from = if d.payload.len() == 24_896 { &a } else { &b };
        from.send_to(&d.payload, ("127.0.0.1", port)).unwrap();
    }
    let mut frames = Vec::new();
    while frames.is_empty() {
        let r = rx.receive(|f, _| frames.push(f.clone())).unwrap();
        assert!(
            r.timeouts == 0 || !frames.is_empty(),
            "no frame: {:?}",
            rx.stats()
        );
    }
    assert_eq!(frame_digest(&frames[0]), frame_digest(&want[0].0));
    assert_eq!(rx.totals().foreign, 1);
    assert_eq!((rx.stats().packets, rx.stats().packets_refused()), (1, 0));
}
