//! Shared by the Ouster tests: the real captures (pcap, IPv4 fragments reassembled),
//! their metadata and ouster-sdk's digests, and the ouster-sdk peer script.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::HashMap;
use std::net::Ipv4Addr;
use std::path::PathBuf;
use subtrack_perception::ouster::{Assembler, Field, Frame, FrameInfo, SensorMetadata};

/// One UDP datagram of a capture.
#[derive(Debug, Clone)]
pub struct Datagram {
    pub src: Ipv4Addr,
    pub dst_port: u16,
    pub payload: Vec<u8>,
}

/// A capture file in the shared data folder; None when the user opted out.
pub fn data(name: &str) -> Option<PathBuf> {
    subtrack_testkit::data_file(&format!("ouster/{name}"))
}

pub fn metadata(name: &str) -> SensorMetadata {
    SensorMetadata::from_file(&data(name).unwrap()).unwrap()
}

/// The UDP datagrams of an Ethernet pcap, IPv4 fragments reassembled, in file order
/// (a fragmented datagram at the place of its last fragment).
pub fn read_pcap(path: &std::path::Path) -> Vec<Datagram> {
    let file = std::fs::File::open(path).unwrap();
    let mut reader = pcap_file::pcap::PcapReader::new(file).unwrap();
    let mut out = Vec::new();
    let mut partial: HashMap<(Ipv4Addr, u16), Vec<Fragment>> = HashMap::new();
    while let Some(pkt) = reader.next_packet() {
        let pkt = pkt.unwrap();
        let d = pkt.data();
        if d.len() < 34 || d[12..14] != [0x08, 0x00] {
            continue;
        }
        let ip = &d[14..];
        let ihl = usize::from(ip[0] & 0x0f) * 4;
        let total = usize::from(u16::from_be_bytes([ip[2], ip[3]])).min(ip.len());
        if ip[9] != 17 || total < ihl {
            continue;
        }
        let src = Ipv4Addr::new(ip[12], ip[13], ip[14], ip[15]);
        let id = u16::from_be_bytes([ip[4], ip[5]]);
        let flags_off = u16::from_be_bytes([ip[6], ip[7]]);
        let more = flags_off & 0x2000 != 0;
        let offset = usize::from(flags_off & 0x1fff) * 8;
        let body = ip[ihl..total].to_vec();
        let udp = if !more && offset == 0 {
            body
        } else {
            let parts = partial.entry((src, id)).or_default();
            parts.push((offset, body, more));
            let Some(whole) = reassemble(parts) else {
                continue;
            };
            partial.remove(&(src, id));
            whole
        };
        if udp.len() < 8 {
            continue;
        }
        let len = usize::from(u16::from_be_bytes([udp[4], udp[5]])).min(udp.len());
        out.push(Datagram {
            src,
            dst_port: u16::from_be_bytes([udp[2], udp[3]]),
            payload: udp[8..len.max(8)].to_vec(),
        });
    }
    out
}

/// An IPv4 fragment: offset, bytes, more fragments follow.
type Fragment = (usize, Vec<u8>, bool);

fn reassemble(parts: &mut [Fragment]) -> Option<Vec<u8>> {
    parts.sort_by_key(|p| p.0);
    let mut whole = Vec::new();
    for (off, body, _) in parts.iter() {
        if *off != whole.len() {
            return None;
        }
        whole.extend_from_slice(body);
    }
    (!parts.last()?.2).then_some(whole)
}

/// The lidar payloads of a capture for a sensor (by its lidar packet size: the IMU
/// packets and the other sensor's are left out only when `only_lidar`).
pub fn lidar_payloads(pcap: &str) -> Vec<Datagram> {
    read_pcap(&data(pcap).unwrap())
}

/// ouster-sdk's frame digest of one frame: md5 of each field in its dtype.
pub fn frame_digest(frame: &Frame) -> HashMap<String, String> {
    let hex = |b: &[u8]| format!("{:x}", md5::compute(b));
    let mut h = HashMap::new();
    h.insert("FRAME_ID".into(), frame.frame_id.to_string());
    let ts: Vec<u8> = frame
        .timestamp
        .iter()
        .flat_map(|t| t.to_le_bytes())
        .collect();
    let st: Vec<u8> = frame
        .status
        .iter()
        .flat_map(|&s| u64::from(s).to_le_bytes())
        .collect();
    let mid: Vec<u8> = frame
        .measurement_id
        .iter()
        .flat_map(|m| m.to_le_bytes())
        .collect();
    h.insert("TIMESTAMP".into(), hex(&ts));
    h.insert("STATUS".into(), hex(&st));
    h.insert("MEASUREMENT_ID".into(), hex(&mid));
    if let Some(p) = frame.profile {
        for &f in Field::of(p) {
            h.insert(f.name().into(), hex(&frame.field_bytes(f)));
        }
    }
    h
}

/// Decodes payloads into full frames the way ouster-sdk's StreamDigest batches them:
/// every frame the batcher ends, then the frame being filled, if any.
pub fn decode_frames(
    meta: &SensorMetadata,
    payloads: impl IntoIterator<Item = Vec<u8>>,
) -> (
    Vec<(Frame, FrameInfo)>,
    subtrack_perception::ouster::FrameStats,
) {
    let mut asm = Assembler::for_sensor(meta, Frame::for_sensor(meta));
    let mut frames = Vec::new();
    for p in payloads {
        asm.push(&p, |f, i| frames.push((f.clone(), *i)));
    }
    asm.flush(|f, i| frames.push((f.clone(), *i)));
    (frames, *asm.stats())
}

/// The committed digests' per-frame hashes (`scans` or `frames`).
pub fn committed_digests(name: &str) -> Vec<HashMap<String, String>> {
    let text = std::fs::read_to_string(data(name).unwrap()).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let frames = v.get("scans").or_else(|| v.get("frames")).unwrap();
    serde_json::from_value(frames.clone()).unwrap()
}

/// A Python with ouster-sdk (its own venv: see `subtrack_testkit::ouster_python`).
pub fn ouster_python() -> PathBuf {
    subtrack_testkit::ouster_python()
}
