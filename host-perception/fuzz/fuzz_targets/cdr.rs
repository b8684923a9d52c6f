#![no_main]
// Any bytes through every CDR message decoder: an error or a message, never a panic.

use libfuzzer_sys::fuzz_target;
use subtrack_perception::ros::{EventPacket, Odometry, PointCloud2, PoseStamped};

fuzz_target!(|data: &[u8]| {
    let _ = EventPacket::decode(data);
    let _ = PointCloud2::decode(data);
    let _ = Odometry::decode(data);
    let _ = PoseStamped::decode(data);
});
