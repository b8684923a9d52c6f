//! A full [`Frame`] as the `sensor_msgs/PointCloud2` ouster-ros publishes: organised
//! `pixels_per_column × columns_per_frame`, destaggered by `pixel_shift_by_row`, in
//! the `ouster_ros::Point` layout ([`crate::lidar::ouster_fields`]), for recording.

use super::fields::Frame;
use super::metadata::SensorMetadata;
use super::xyz::{PointFrame, XyzLut};
use crate::lidar::cloud::{OUSTER_POINT_STEP, OusterPoint, ouster_fields};
use crate::ros::{Header, PointCloud2};
use std::borrow::Cow;

/// Builds the cloud of `frame`; `stamp_ns` is the header stamp (ouster-ros: the
/// frame's first valid column time), `t` of each point is its column's time since
/// then. Missing columns and zero ranges give all-zero points, as ouster-ros does.
pub fn frame_to_cloud(
    frame: &Frame,
    meta: &SensorMetadata,
    lut: &XyzLut,
    point_frame: PointFrame,
    stamp_ns: u64,
) -> PointCloud2<'static> {
    let (h, w) = (frame.height, frame.width);
    let mut data = Vec::with_capacity(h * w * OUSTER_POINT_STEP as usize);
    let shifts = &meta.format.pixel_shift_by_row;
    for u in 0..h {
        let shift = shifts.get(u).copied().unwrap_or(0);
        for v in 0..w {
            let src = Frame::staggered_column(v, shift, w);
            let i = u * w + src;
            let range = frame.range.get(i).copied().unwrap_or(0);
            let ts = frame.timestamp.get(src).copied().unwrap_or(0);
            OusterPoint {
                xyz: lut.point(u, src, range),
                intensity: f32::from(frame.signal.get(i).copied().unwrap_or(0)),
                t: u32::try_from(ts.saturating_sub(stamp_ns)).unwrap_or(u32::MAX),
                reflectivity: u16::from(frame.reflectivity.get(i).copied().unwrap_or(0)),
                ring: u16::try_from(u).unwrap_or(u16::MAX),
                ambient: frame.near_ir.get(i).copied().unwrap_or(0),
                range_mm: range,
            }
            .write_le(&mut data);
        }
    }
    PointCloud2 {
        header: Header::new(stamp_ns, point_frame.frame_id()),
        height: h as u32,
        width: w as u32,
        fields: ouster_fields(),
        is_bigendian: false,
        point_step: OUSTER_POINT_STEP,
        row_step: OUSTER_POINT_STEP * w as u32,
        data: Cow::Owned(data),
        is_dense: true,
    }
}
