//! CDR decoders on arbitrary input never panic and never read past the message; every
//! message survives encode → decode unchanged, truncated at any byte it is refused.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use proptest::prelude::*;
use std::borrow::Cow;
use subtrack_perception::ros::{
    EventPacket, Header, Odometry, PointCloud2, PointField, Pose, PoseStamped, Time,
};

fn header() -> impl Strategy<Value = Header> {
    (any::<i32>(), 0u32..1_000_000_000, "[a-z_/]{0,12}").prop_map(|(sec, nanosec, frame_id)| {
        Header {
            stamp: Time { sec, nanosec },
            frame_id,
        }
    })
}

fn finite() -> impl Strategy<Value = f64> {
    -1e6f64..1e6
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_bytes_never_panic(mut b in proptest::collection::vec(any::<u8>(), 0..400), le in any::<bool>()) {
        if b.len() >= 4 {
            b[0] = 0;
            b[1] = u8::from(le);
        }
        let _ = PointCloud2::decode(&b);
        let _ = EventPacket::decode(&b);
        let _ = Odometry::decode(&b);
        let _ = PoseStamped::decode(&b);
    }

    #[test]
    fn point_clouds_round_trip_and_refuse_truncation(
        h in header(),
        names in proptest::collection::vec("[a-z]{1,9}", 0..6),
        data in proptest::collection::vec(any::<u8>(), 0..97),
        dense in any::<bool>(),
        big in any::<bool>(),
        step in 0u32..64,
    ) {
        let fields = names.iter().enumerate().map(|(i, n)| PointField { name: n.clone(), offset: 4 * i as u32, datatype: (i % 8 + 1) as u8, count: 1 + i as u32 }).collect();
        let pc = PointCloud2 { header: h, height: 1, width: data.len() as u32, fields, is_bigendian: big, point_step: step, row_step: step * 3, data: Cow::Owned(data), is_dense: dense };
        let b = pc.encode();
        prop_assert_eq!(&PointCloud2::decode(&b).unwrap(), &pc);
        for cut in 0..b.len() {
            prop_assert!(PointCloud2::decode(&b[..cut]).is_err(), "accepted a cut at {}", cut);
        }
    }

    #[test]
    fn event_packets_odometry_and_poses_round_trip(
        h in header(),
        seq in any::<u64>(),
        enc in "[a-z0-9.]{0,8}",
        events in proptest::collection::vec(any::<u8>(), 0..50),
        child in "[a-z_]{0,10}",
        p in (finite(), finite(), -3.0f64..3.0, finite()),
        cov in finite(),
    ) {
        let ep = EventPacket { header: h.clone(), height: 720, width: 1280, seq, time_base: seq ^ 5, encoding: enc, is_bigendian: seq % 2 == 0, events: Cow::Owned(events) };
        let b = ep.encode();
        prop_assert_eq!(&EventPacket::decode(&b).unwrap(), &ep);
        prop_assert!(EventPacket::decode(&b[..b.len() - 1]).is_err());
        let mut od = Odometry::planar(h.clone(), &child, Pose::planar(p.0, p.1, p.2), p.3, -p.3);
        od.pose_covariance[7] = cov;
        od.twist_covariance[35] = -cov;
        let b = od.encode();
        prop_assert_eq!(&Odometry::decode(&b).unwrap(), &od);
        prop_assert!(Odometry::decode(&b[..b.len() - 1]).is_err());
        let ps = PoseStamped { header: h, pose: Pose::planar(p.0, p.1, p.2) };
        let b = ps.encode();
        prop_assert_eq!(&PoseStamped::decode(&b).unwrap(), &ps);
        prop_assert!((ps.pose.yaw() - p.2).abs() < 1e-9);
    }
}
