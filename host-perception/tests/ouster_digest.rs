//! Every real Ouster capture decodes exactly: the MD5 of each decoded field equals
//! ouster-sdk's committed per-frame digest (../shared/data/ouster/*_digest.json).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod ouster_util;
use ouster_util::*;

fn check_capture(name: &str) {
    let Some(_) = data(&format!("{name}.pcap")) else {
        eprintln!("SKIPPED {name}: data opted out");
        return;
    };
    let meta = metadata(&format!("{name}.json"));
    let payloads = lidar_payloads(&format!("{name}.pcap"))
        .into_iter()
        .filter(|d| Some(d.dst_port) == meta.udp_port_lidar.or(Some(7502)))
        .map(|d| d.payload);
    let (frames, stats) = decode_frames(&meta, payloads);
    let want = committed_digests(&format!("{name}_digest.json"));
    assert_eq!(frames.len(), want.len(), "{name}: frames ({stats:?})");
    for (i, ((frame, _), want)) in frames.iter().zip(&want).enumerate() {
        let got = frame_digest(frame);
        for (k, v) in want {
            if k == "ENCODER_COUNT" {
                continue; // deprecated; ouster-sdk's own check skips it
            }
            assert_eq!(got.get(k), Some(v), "{name} frame {i} field {k}");
        }
    }
    assert_eq!(stats.packets_refused(), 0, "{name}: {stats:?}");
}

#[test]
fn os0_128_rng15() {
    check_capture("OS-0-128-U1_v2.3.0_1024x10");
}

#[test]
fn os0_32_rng19_dual() {
    check_capture("OS-0-32-U1_v2.2.0_1024x10");
}

#[test]
fn os1_32_legacy() {
    check_capture("OS-1-32-G_v2.1.1_1024x10");
}

#[test]
fn os2_128_rng19() {
    check_capture("OS-2-128-U1_v2.3.0_1024x10");
}

/// A CRC capture with one byte of one packet changed: that packet is refused as a CRC
/// mismatch, and its frame is handed out partial.
#[test]
fn corrupted_crc_packet_is_counted() {
    let Some(_) = data("crc_test.pcap") else {
        return;
    };
    let meta = metadata("crc_test.json");
    let mut payloads: Vec<Vec<u8>> = lidar_payloads("crc_test.pcap")
        .into_iter()
        .filter(|d| d.dst_port == 7502)
        .map(|d| d.payload)
        .collect();
    let (_, clean) = decode_frames(&meta, payloads.clone());
    assert_eq!(clean.crc_mismatch, 0);
    payloads[5][1000] ^= 0x10;
    let (_, stats) = decode_frames(&meta, payloads);
    assert_eq!(stats.crc_mismatch, 1, "{stats:?}");
    assert_eq!(stats.packets, clean.packets - 1);
    assert_eq!(stats.columns_missing, clean.columns_missing + 16);
}
