//! The camera-to-host clock (issue 19): the offset is re-estimated from every packet (a
//! minimum filter over the drivers' delays), so 150 ppm of drift over three hours stays
//! within a few milliseconds of the truth, far inside the 100 ms alignment (a fixed
//! offset from the first packet is 1.6 s off by then); a window mapping before the host
//! clock's zero is an error, not time 0; a change of geometry or encoding starts a new
//! stream and later packets are used again.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use std::borrow::Cow;
use subtrack_perception::events::Event;
use subtrack_perception::events::evt3::Encoder;
use subtrack_perception::fusion::align::EventWindow;
use subtrack_perception::fusion::{EventSource, PacketDetector};
use subtrack_perception::lidar::kmeans::SplitMix64;
use subtrack_perception::ros::{EventPacket, Header};

/// One packet of `encoding` holding a few events from camera time `cam_us`.
fn packet(enc: &mut Encoder, cam_us: u64, stamp_us: u64, seq: u64) -> EventPacket<'static> {
    let mut bytes = Vec::new();
    for (i, dt) in [0u64, 300, 600].into_iter().enumerate() {
        let e = Event {
            t: cam_us + dt,
            x: 100 + i as u16,
            y: 200,
            p: (i % 2) as u8,
        };
        enc.push(e, &mut bytes).unwrap();
    }
    enc.flush(&mut bytes);
    EventPacket {
        header: Header::new(stamp_us * 1_000, "camera"),
        height: 720,
        width: 1280,
        seq,
        time_base: 0,
        encoding: "evt3".into(),
        is_bigendian: false,
        events: Cow::Owned(bytes),
    }
}

/// A driver's delay: mostly under a millisecond, sometimes tens of ms (a busy host).
fn delay_us(rng: &mut SplitMix64) -> u64 {
    let r = rng.next_u64();
    if r.is_multiple_of(10) {
        10_000 + r % 30_000
    } else {
        50 + (r >> 8) % 900
    }
}

#[test]
fn drift_of_150_ppm_over_three_hours_is_followed() {
    const PPM: f64 = 150.0;
    const HOURS: u64 = 3;
    let host0 = 1_700_000_000_000_000u64;
    let cam0 = 500_000u64;
    // The camera's clock runs fast: host time of camera time c.
    let host_of = |c: u64| host0 + ((c - cam0) as f64 / (1.0 + PPM * 1e-6)).round() as u64;
    let mut det = PacketDetector::default();
    let mut enc = Encoder::new();
    let mut rng = SplitMix64::new(3);
    let mut out: Vec<EventWindow> = Vec::new();
    let (mut worst, mut checked) = (0i128, 0u64);
    let step = 100_000u64; // one packet per 100 ms of camera time
    let n = HOURS * 3_600_000_000 / step;
    for k in 0..n {
        let cam = cam0 + k * step;
        let p = packet(&mut enc, cam, host_of(cam) + delay_us(&mut rng), k);
        det.push_packet(p.header.stamp.as_micros(), &p, &mut out)
            .unwrap();
        if k >= 50 {
            let mapped = det.clock().map(cam).unwrap();
            worst = worst.max((i128::from(mapped) - i128::from(host_of(cam))).abs());
            checked += 1;
        }
    }
    // The window minimum lags the drift by SPAN · ppm = 0.3 ms, plus the smallest
    // delays' spread (under 1 ms): 2 ms is 50 times inside the alignment tolerance.
    eprintln!("150 ppm, {HOURS} h: worst mapping error {worst} us over {checked} packets");
    assert!(
        worst <= 2_000,
        "worst mapping error {worst} us over {checked} packets"
    );
    assert!(checked > 100_000);
    assert_eq!(det.clock().resets, 0);
    // The windows' times follow the host clock too: their mapped ends never run ahead
    // of the last packet's stamp and are increasing.
    assert!(out.windows(2).all(|w| w[0].t_start_us < w[1].t_start_us));
    let last = out.last().unwrap();
    let end_truth = host_of(cam0 + (n - 1) * step);
    assert!(
        last.t_end_us.abs_diff(end_truth) <= step + 2_000,
        "last window ends at {}, the stream at {end_truth}",
        last.t_end_us
    );
}

#[test]
fn a_window_before_the_host_clocks_zero_is_an_error_not_time_zero() {
    let mut det = PacketDetector::default();
    let mut enc = Encoder::new();
    let mut out = Vec::new();
    // First event at camera 950 ms stamped at host 1 ms: its window starts at camera
    // 900 ms, which is host -49 ms.
    let p = packet(&mut enc, 950_000, 1_000, 0);
    det.push_packet(1_000, &p, &mut out).unwrap();
    let p = packet(&mut enc, 1_050_000, 101_000, 1);
    let err = det.push_packet(101_000, &p, &mut out).unwrap_err();
    assert!(
        matches!(
            err,
            subtrack_perception::fusion::EventPacketError::Clock {
                host_us: -49_000,
                ..
            }
        ) && err.to_string().contains("maps to -49000 us"),
        "{err}"
    );
    assert!(out.iter().all(|w| w.t_start_us > 0), "{out:?}");
    assert_eq!(det.refused_windows, 1);
}

#[test]
fn a_change_of_geometry_or_encoding_starts_a_new_stream() {
    let mut det = PacketDetector::default();
    let mut enc = Encoder::new();
    let mut out = Vec::new();
    let host0 = 1_000_000_000u64;
    for k in 0..20u64 {
        let p = packet(&mut enc, 10_000_000 + k * 100_000, host0 + k * 100_000, k);
        det.push_packet(p.header.stamp.as_micros(), &p, &mut out)
            .unwrap();
    }
    let before = out.len();
    // The camera restarts at 640x480 with its clock back at zero.
    let mut enc = Encoder::new();
    for k in 0..20u64 {
        let mut p = packet(
            &mut enc,
            200_000 + k * 100_000,
            host0 + 2_100_000 + k * 100_000,
            k,
        );
        p.width = 640;
        p.height = 480;
        det.push_packet(p.header.stamp.as_micros(), &p, &mut out)
            .unwrap_or_else(|e| panic!("packet {k} after the change: {e}"));
    }
    assert_eq!(det.stream_changes, 1);
    assert!(
        out.len() > before + 15,
        "{} windows after the change",
        out.len() - before
    );
    // The new stream's windows are on the host clock, after the old ones.
    let new = &out[before + 1..];
    for w in new {
        assert!(w.t_start_us >= host0 + 2_000_000, "{w:?}");
        assert!(w.t_start_us <= host0 + 4_200_000, "{w:?}");
    }
    // And back to EVT 2.0 is a change too, recovered the same way.
    let p = EventPacket {
        encoding: "evt2".into(),
        events: Cow::Owned(Vec::new()),
        ..packet(&mut Encoder::new(), 0, host0 + 5_000_000, 99)
    };
    det.push_packet(host0 + 5_000_000, &p, &mut out).unwrap();
    assert_eq!(det.stream_changes, 2);
}
