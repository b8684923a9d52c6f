//! The ROS 2 messages subtrack reads and writes, with their CDR decoding and encoding.
//!
//! Field order follows the `.msg` definitions exactly (it is the wire order). Large
//! payloads (`PointCloud2::data`, `EventPacket::events`) borrow from the input buffer
//! when decoding, so a 12 MB scan is not copied.

use super::cdr::{CdrError, CdrReader, CdrWriter};
use std::borrow::Cow;

/// `builtin_interfaces/msg/Time`: seconds and nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Time {
    /// Whole seconds.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}

impl Time {
    /// The time from nanoseconds since the epoch (clamped to the message's range).
    pub fn from_nanos(ns: u64) -> Self {
        let sec = i32::try_from(ns / 1_000_000_000).unwrap_or(i32::MAX);
        Self {
            sec,
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }
    /// Nanoseconds since the epoch (negative times read as zero).
    pub fn as_nanos(&self) -> u64 {
        u64::try_from(self.sec).unwrap_or(0) * 1_000_000_000 + u64::from(self.nanosec)
    }
    /// Microseconds since the epoch, the unit of `subtrack_core::TimeUs`.
    pub fn as_micros(&self) -> u64 {
        self.as_nanos() / 1_000
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            sec: r.i32("header.stamp.sec")?,
            nanosec: r.u32("header.stamp.nanosec")?,
        })
    }
    fn write(&self, w: &mut CdrWriter) {
        w.i32(self.sec);
        w.u32(self.nanosec);
    }
}

/// `std_msgs/msg/Header`: stamp and frame.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Header {
    /// Acquisition time.
    pub stamp: Time,
    /// Coordinate frame of the data.
    pub frame_id: String,
}

impl Header {
    /// A header from a time in nanoseconds and a frame name.
    pub fn new(stamp_ns: u64, frame_id: &str) -> Self {
        Self {
            stamp: Time::from_nanos(stamp_ns),
            frame_id: frame_id.to_owned(),
        }
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            stamp: Time::read(r)?,
            frame_id: r.string("header.frame_id")?,
        })
    }
    fn write(&self, w: &mut CdrWriter) {
        self.stamp.write(w);
        w.string(&self.frame_id);
    }
}

/// `sensor_msgs/msg/PointField` datatype codes.
pub mod datatype {
    /// Signed 8-bit integer.
    pub const INT8: u8 = 1;
    /// Unsigned 8-bit integer.
    pub const UINT8: u8 = 2;
    /// Signed 16-bit integer.
    pub const INT16: u8 = 3;
    /// Unsigned 16-bit integer.
    pub const UINT16: u8 = 4;
    /// Signed 32-bit integer.
    pub const INT32: u8 = 5;
    /// Unsigned 32-bit integer.
    pub const UINT32: u8 = 6;
    /// 32-bit float.
    pub const FLOAT32: u8 = 7;
    /// 64-bit float.
    pub const FLOAT64: u8 = 8;

    /// Size in bytes of one element of a datatype, `None` for an unknown code.
    pub const fn size(dt: u8) -> Option<usize> {
        match dt {
            INT8 | UINT8 => Some(1),
            INT16 | UINT16 => Some(2),
            INT32 | UINT32 | FLOAT32 => Some(4),
            FLOAT64 => Some(8),
            _ => None,
        }
    }
}

/// `sensor_msgs/msg/PointField`: one named field of every point.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PointField {
    /// Field name (`x`, `reflectivity`, …).
    pub name: String,
    /// Byte offset within a point.
    pub offset: u32,
    /// Datatype code (see [`datatype`]).
    pub datatype: u8,
    /// Number of elements.
    pub count: u32,
}

impl PointField {
    /// A field with count 1.
    pub fn new(name: &str, offset: u32, datatype: u8) -> Self {
        Self {
            name: name.to_owned(),
            offset,
            datatype,
            count: 1,
        }
    }
}

/// `sensor_msgs/msg/PointCloud2`: a point cloud described by its own field list.
#[derive(Debug, Clone, PartialEq)]
pub struct PointCloud2<'a> {
    /// Stamp (ouster-ros: scan start) and frame.
    pub header: Header,
    /// Rows (1 for an unorganised cloud; channels for an organised Ouster scan).
    pub height: u32,
    /// Points per row (columns).
    pub width: u32,
    /// The layout of one point.
    pub fields: Vec<PointField>,
    /// Byte order of `data`.
    pub is_bigendian: bool,
    /// Bytes per point.
    pub point_step: u32,
    /// Bytes per row.
    pub row_step: u32,
    /// The points, `row_step * height` bytes.
    pub data: Cow<'a, [u8]>,
    /// True when no point is invalid.
    pub is_dense: bool,
}

impl<'a> PointCloud2<'a> {
    /// Decodes a CDR message, borrowing the point data.
    pub fn decode(buf: &'a [u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(buf)?;
        let header = Header::read(&mut r)?;
        let height = r.u32("height")?;
        let width = r.u32("width")?;
        let n = r.sequence_len("fields")?;
        // Each field takes at least 13 bytes; refuse counts the buffer cannot hold.
        if n.saturating_mul(13) > r.remaining() {
            return Err(CdrError::Truncated {
                field: "fields",
                offset: r.position(),
                need: n.saturating_mul(13),
                len: buf.len(),
            });
        }
        let mut fields = Vec::with_capacity(n);
        for _ in 0..n {
            fields.push(PointField {
                name: r.string("fields.name")?,
                offset: r.u32("fields.offset")?,
                datatype: r.u8("fields.datatype")?,
                count: r.u32("fields.count")?,
            });
        }
        Ok(Self {
            header,
            height,
            width,
            fields,
            is_bigendian: r.bool("is_bigendian")?,
            point_step: r.u32("point_step")?,
            row_step: r.u32("row_step")?,
            data: Cow::Borrowed(r.bytes("data")?),
            is_dense: r.bool("is_dense")?,
        })
    }

    /// Encodes as a little-endian CDR message.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        w.reserve(self.data.len() + 64 + 24 * self.fields.len());
        self.header.write(&mut w);
        w.u32(self.height);
        w.u32(self.width);
        w.sequence_len(self.fields.len());
        for f in &self.fields {
            w.string(&f.name);
            w.u32(f.offset);
            w.u8(f.datatype);
            w.u32(f.count);
        }
        w.bool(self.is_bigendian);
        w.u32(self.point_step);
        w.u32(self.row_step);
        w.bytes(&self.data);
        w.bool(self.is_dense);
        w.finish()
    }
}

/// `event_camera_msgs/msg/EventPacket`: a packet of raw camera words.
#[derive(Debug, Clone, PartialEq)]
pub struct EventPacket<'a> {
    /// Stamp (the driver's time of the packet) and frame.
    pub header: Header,
    /// Sensor rows.
    pub height: u32,
    /// Sensor columns.
    pub width: u32,
    /// Packet sequence number, to detect lost packets.
    pub seq: u64,
    /// Time base (undefined for `evt3`: times are inside the words).
    pub time_base: u64,
    /// Encoding of `events` (`evt3`, `evt2`, …).
    pub encoding: String,
    /// Byte order of `events`.
    pub is_bigendian: bool,
    /// The raw words.
    pub events: Cow<'a, [u8]>,
}

impl<'a> EventPacket<'a> {
    /// Decodes a CDR message, borrowing the event bytes.
    pub fn decode(buf: &'a [u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(buf)?;
        Ok(Self {
            header: Header::read(&mut r)?,
            height: r.u32("height")?,
            width: r.u32("width")?,
            seq: r.u64("seq")?,
            time_base: r.u64("time_base")?,
            encoding: r.string("encoding")?,
            is_bigendian: r.bool("is_bigendian")?,
            events: Cow::Borrowed(r.bytes("events")?),
        })
    }

    /// Encodes as a little-endian CDR message.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        w.reserve(self.events.len() + 96);
        self.header.write(&mut w);
        w.u32(self.height);
        w.u32(self.width);
        w.u64(self.seq);
        w.u64(self.time_base);
        w.string(&self.encoding);
        w.bool(self.is_bigendian);
        w.bytes(&self.events);
        w.finish()
    }
}

/// `geometry_msgs/msg/Pose`: position and orientation quaternion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Position x, y, z in metres.
    pub position: [f64; 3],
    /// Orientation quaternion x, y, z, w.
    pub orientation: [f64; 4],
}

impl Default for Pose {
    fn default() -> Self {
        Self {
            position: [0.0; 3],
            orientation: [0.0, 0.0, 0.0, 1.0],
        }
    }
}

impl Pose {
    /// A planar pose: position in the plane and a yaw about z.
    pub fn planar(x: f64, y: f64, yaw: f64) -> Self {
        let (s, c) = (yaw * 0.5).sin_cos();
        Self {
            position: [x, y, 0.0],
            orientation: [0.0, 0.0, s, c],
        }
    }
    /// The yaw (rotation about z) of the orientation, radians.
    pub fn yaw(&self) -> f64 {
        let [x, y, z, w] = self.orientation;
        (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
    }
    fn read(r: &mut CdrReader<'_>) -> Result<Self, CdrError> {
        Ok(Self {
            position: r.f64_array("pose.position")?,
            orientation: r.f64_array("pose.orientation")?,
        })
    }
    fn write(&self, w: &mut CdrWriter) {
        w.f64_array(&self.position);
        w.f64_array(&self.orientation);
    }
}

/// `nav_msgs/msg/Odometry`: the robot's pose and twist.
#[derive(Debug, Clone, PartialEq)]
pub struct Odometry {
    /// Stamp and the odometry (world) frame.
    pub header: Header,
    /// The robot's frame.
    pub child_frame_id: String,
    /// Pose in the header frame.
    pub pose: Pose,
    /// Row-major 6×6 pose covariance.
    pub pose_covariance: [f64; 36],
    /// Linear velocity x, y, z in the child frame, m/s.
    pub linear: [f64; 3],
    /// Angular velocity x, y, z in the child frame, rad/s.
    pub angular: [f64; 3],
    /// Row-major 6×6 twist covariance.
    pub twist_covariance: [f64; 36],
}

impl Odometry {
    /// A planar odometry message with zero covariances.
    pub fn planar(header: Header, child_frame_id: &str, pose: Pose, v: f64, w: f64) -> Self {
        Self {
            header,
            child_frame_id: child_frame_id.to_owned(),
            pose,
            pose_covariance: [0.0; 36],
            linear: [v, 0.0, 0.0],
            angular: [0.0, 0.0, w],
            twist_covariance: [0.0; 36],
        }
    }

    /// Decodes a CDR message.
    pub fn decode(buf: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(buf)?;
        Ok(Self {
            header: Header::read(&mut r)?,
            child_frame_id: r.string("child_frame_id")?,
            pose: Pose::read(&mut r)?,
            pose_covariance: r.f64_array("pose.covariance")?,
            linear: r.f64_array("twist.twist.linear")?,
            angular: r.f64_array("twist.twist.angular")?,
            twist_covariance: r.f64_array("twist.covariance")?,
        })
    }

    /// Encodes as a little-endian CDR message.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        self.header.write(&mut w);
        w.string(&self.child_frame_id);
        self.pose.write(&mut w);
        w.f64_array(&self.pose_covariance);
        w.f64_array(&self.linear);
        w.f64_array(&self.angular);
        w.f64_array(&self.twist_covariance);
        w.finish()
    }
}

/// `geometry_msgs/msg/PoseStamped`: a pose with a header.
#[derive(Debug, Clone, PartialEq)]
pub struct PoseStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The pose.
    pub pose: Pose,
}

impl PoseStamped {
    /// Decodes a CDR message.
    pub fn decode(buf: &[u8]) -> Result<Self, CdrError> {
        let mut r = CdrReader::new(buf)?;
        Ok(Self {
            header: Header::read(&mut r)?,
            pose: Pose::read(&mut r)?,
        })
    }

    /// Encodes as a little-endian CDR message.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        self.header.write(&mut w);
        self.pose.write(&mut w);
        w.finish()
    }
}

/// `geometry_msgs/msg/TransformStamped`: where `child_frame_id` sits in `header.frame_id`.
#[derive(Debug, Clone, PartialEq)]
pub struct TransformStamped {
    /// Stamp and parent frame.
    pub header: Header,
    /// The child frame.
    pub child_frame_id: String,
    /// Translation of the child's origin in the parent, metres.
    pub translation: [f64; 3],
    /// Rotation of the child's axes in the parent, quaternion x, y, z, w.
    pub rotation: [f64; 4],
}

impl TransformStamped {
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.string(&self.child_frame_id);
        w.f64_array(&self.translation);
        w.f64_array(&self.rotation);
    }
}

/// `tf2_msgs/msg/TFMessage`: the transforms of `/tf` and `/tf_static`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TfMessage {
    /// The transforms.
    pub transforms: Vec<TransformStamped>,
}

impl TfMessage {
    /// Encodes as a little-endian CDR message.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        w.sequence_len(self.transforms.len());
        for t in &self.transforms {
            t.write(&mut w);
        }
        w.finish()
    }
}

/// `nav_msgs/msg/Path`: a sequence of stamped poses (the controller's plan).
#[derive(Debug, Clone, PartialEq)]
pub struct Path {
    /// Stamp and frame of the path.
    pub header: Header,
    /// The poses.
    pub poses: Vec<PoseStamped>,
}

impl Path {
    /// Encodes as a little-endian CDR message.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        self.header.write(&mut w);
        w.sequence_len(self.poses.len());
        for p in &self.poses {
            p.header.write(&mut w);
            p.pose.write(&mut w);
        }
        w.finish()
    }
}

/// `visualization_msgs/msg/Marker` (the fields subtrack sets; texture, UV coordinates
/// and mesh are written empty).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Marker {
    /// Stamp and frame.
    pub header: Header,
    /// Namespace.
    pub ns: String,
    /// Identifier within the namespace.
    pub id: i32,
    /// Shape (`Marker::CUBE`, `Marker::SPHERE`, `Marker::ARROW`, `Marker::LINE_STRIP`,
    /// `Marker::TEXT_VIEW_FACING`).
    pub kind: i32,
    /// 0 = add/modify, 3 = delete all.
    pub action: i32,
    /// Pose of the shape.
    pub pose: Pose,
    /// Size along each axis, metres.
    pub scale: [f64; 3],
    /// Colour r, g, b, a in 0..1.
    pub color: [f32; 4],
    /// How long it stays, nanoseconds (0: until replaced).
    pub lifetime_ns: u64,
    /// Points (line strips).
    pub points: Vec<[f64; 3]>,
    /// Text (text markers).
    pub text: String,
}

impl Marker {
    /// `ARROW`.
    pub const ARROW: i32 = 0;
    /// `CUBE`.
    pub const CUBE: i32 = 1;
    /// `SPHERE`.
    pub const SPHERE: i32 = 2;
    /// `LINE_STRIP`.
    pub const LINE_STRIP: i32 = 4;
    /// `TEXT_VIEW_FACING`.
    pub const TEXT_VIEW_FACING: i32 = 9;
    /// `DELETEALL`.
    pub const DELETEALL: i32 = 3;

    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.string(&self.ns);
        w.i32(self.id);
        w.i32(self.kind);
        w.i32(self.action);
        self.pose.write(w);
        w.f64_array(&self.scale);
        for c in self.color {
            w.f32(c);
        }
        w.i32(i32::try_from(self.lifetime_ns / 1_000_000_000).unwrap_or(i32::MAX));
        w.u32((self.lifetime_ns % 1_000_000_000) as u32);
        w.bool(false); // frame_locked
        w.sequence_len(self.points.len());
        for p in &self.points {
            w.f64_array(p);
        }
        w.sequence_len(0); // colors
        w.string(""); // texture_resource
        self.header.write(w); // texture.header
        w.string(""); // texture.format
        w.sequence_len(0); // texture.data
        w.sequence_len(0); // uv_coordinates
        w.string(&self.text);
        w.string(""); // mesh_resource
        w.string(""); // mesh_file.filename
        w.sequence_len(0); // mesh_file.data
        w.bool(false); // mesh_use_embedded_materials
    }
}

/// `visualization_msgs/msg/MarkerArray`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MarkerArray {
    /// The markers.
    pub markers: Vec<Marker>,
}

impl MarkerArray {
    /// Encodes as a little-endian CDR message.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        w.sequence_len(self.markers.len());
        for m in &self.markers {
            m.write(&mut w);
        }
        w.finish()
    }
}

/// `std_msgs/msg/String`: one text (the simulator's JSON records and link events, so
/// a bag carries them in a standard type every ROS 2 tool can play).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct StdString {
    /// The text.
    pub data: String,
}

impl StdString {
    /// Encodes as a little-endian CDR message.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        w.string(&self.data);
        w.finish()
    }
}

/// `geometry_msgs/msg/Twist`: linear and angular velocity (the commanded v, ω).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Twist {
    /// Linear velocity x, y, z, m/s.
    pub linear: [f64; 3],
    /// Angular velocity x, y, z, rad/s.
    pub angular: [f64; 3],
}

impl Twist {
    /// Encodes as a little-endian CDR message.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        w.f64_array(&self.linear);
        w.f64_array(&self.angular);
        w.finish()
    }
}

/// `std_msgs/msg/Float64`: one number (the following distance, so Foxglove plots it).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Float64 {
    /// The value.
    pub data: f64,
}

impl Float64 {
    /// Encodes as a little-endian CDR message.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        w.f64(self.data);
        w.finish()
    }
}

/// `sensor_msgs/msg/Image`: an uncompressed image (the accumulated event frames).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Image<'a> {
    /// Stamp and the camera's optical frame.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Pixel encoding (`rgb8`, `mono8`, … as sensor_msgs/image_encodings names them).
    pub encoding: String,
    /// Whether multi-byte pixels are big-endian.
    pub is_bigendian: bool,
    /// Bytes per row.
    pub step: u32,
    /// The pixels, row by row.
    pub data: Cow<'a, [u8]>,
}

impl Image<'_> {
    /// Encodes as a little-endian CDR message.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        w.reserve(self.data.len() + 64);
        self.header.write(&mut w);
        w.u32(self.height);
        w.u32(self.width);
        w.string(&self.encoding);
        w.u8(u8::from(self.is_bigendian));
        w.u32(self.step);
        w.bytes(&self.data);
        w.finish()
    }
}

/// `sensor_msgs/msg/CameraInfo`: a camera's calibration (for a pinhole camera without
/// distortion: `plumb_bob` with zero coefficients, `K` and `P` from the intrinsics).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct CameraInfo {
    /// Stamp and the camera's optical frame.
    pub header: Header,
    /// Rows of the calibrated image.
    pub height: u32,
    /// Columns of the calibrated image.
    pub width: u32,
    /// Distortion model name.
    pub distortion_model: String,
    /// Distortion coefficients.
    pub d: Vec<f64>,
    /// Intrinsic matrix, row-major.
    pub k: [f64; 9],
    /// Rectification rotation, row-major.
    pub r: [f64; 9],
    /// Projection matrix, row-major 3×4.
    pub p: [f64; 12],
}

impl CameraInfo {
    /// Encodes as a little-endian CDR message (no binning, the whole image as ROI).
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::new();
        self.header.write(&mut w);
        w.u32(self.height);
        w.u32(self.width);
        w.string(&self.distortion_model);
        w.sequence_len(self.d.len());
        w.f64_array(&self.d);
        w.f64_array(&self.k);
        w.f64_array(&self.r);
        w.f64_array(&self.p);
        // binning_x, binning_y, roi (x_offset, y_offset, height, width, do_rectify).
        for v in [0, 0, 0, 0, 0, 0] {
            w.u32(v);
        }
        w.bool(false);
        w.finish()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn point_cloud_round_trip_and_truncation() {
        let pc = PointCloud2 {
            header: Header::new(1_500_000_123, "os_lidar"),
            height: 1,
            width: 2,
            fields: vec![PointField::new("x", 0, datatype::FLOAT32)],
            is_bigendian: false,
            point_step: 4,
            row_step: 8,
            data: Cow::Owned(vec![1, 2, 3, 4, 5, 6, 7, 8]),
            is_dense: true,
        };
        let b = pc.encode();
        assert_eq!(PointCloud2::decode(&b).unwrap(), pc);
        for cut in [3, 10, 20, b.len() - 1] {
            assert!(PointCloud2::decode(&b[..cut]).is_err(), "cut {cut}");
        }
    }

    #[test]
    fn odometry_yaw_round_trip() {
        let o = Odometry::planar(
            Header::new(5, "odom"),
            "base_link",
            Pose::planar(1.0, 2.0, 0.7),
            0.3,
            -0.1,
        );
        let b = o.encode();
        let d = Odometry::decode(&b).unwrap();
        assert_eq!(d, o);
        assert!((d.pose.yaw() - 0.7).abs() < 1e-12);
    }

    #[test]
    fn event_packet_round_trip() {
        let p = EventPacket {
            header: Header::new(42, "camera"),
            height: 720,
            width: 1280,
            seq: 9,
            time_base: 0,
            encoding: "evt3".into(),
            is_bigendian: false,
            events: Cow::Owned(vec![0xAA; 7]),
        };
        assert_eq!(EventPacket::decode(&p.encode()).unwrap(), p);
    }
}
