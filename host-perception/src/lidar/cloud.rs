//! Reading points out of a `sensor_msgs/PointCloud2` by its own field list.
//!
//! Nothing about the layout is assumed: offsets, datatypes, `point_step`, `row_step`,
//! byte order and organisation (height × width) all come from the message and are
//! checked against each other before any point is read, so a lying field list is an
//! error naming the field rather than a read out of bounds.

use crate::ros::msgs::{PointCloud2, datatype};
use thiserror::Error;

/// A point-cloud layout that cannot be read; names the field or the size at fault.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum CloudError {
    /// A field the detector needs is not in the field list.
    #[error("point cloud has no field `{name}` (fields: {available})")]
    MissingField {
        /// The missing field.
        name: String,
        /// The fields the message has, comma-separated.
        available: String,
    },
    /// A field's datatype code is not one of the eight `PointField` types.
    #[error("point cloud field `{name}` has unknown datatype {datatype}")]
    UnknownDatatype {
        /// The field.
        name: String,
        /// The code found.
        datatype: u8,
    },
    /// A field's count is zero (it holds no value).
    #[error("point cloud field `{name}` has count 0")]
    EmptyField {
        /// The field.
        name: String,
    },
    /// A field ends past the end of a point.
    #[error(
        "point cloud field `{name}` (offset {offset}, {size} bytes) ends past point_step {point_step}"
    )]
    FieldPastPointStep {
        /// The field.
        name: String,
        /// Its offset.
        offset: u32,
        /// Its size in bytes (element size × count).
        size: u64,
        /// The message's point_step.
        point_step: u32,
    },
    /// `row_step` is smaller than `width × point_step`.
    #[error(
        "point cloud row_step {row_step} is smaller than width {width} × point_step {point_step}"
    )]
    RowStep {
        /// The message's row_step.
        row_step: u32,
        /// The message's width.
        width: u32,
        /// The message's point_step.
        point_step: u32,
    },
    /// `data` is not `row_step × height` bytes.
    #[error(
        "point cloud data is {actual} bytes, but row_step {row_step} × height {height} = {expected}"
    )]
    DataLength {
        /// Bytes expected.
        expected: u64,
        /// Bytes present.
        actual: usize,
        /// The message's row_step.
        row_step: u32,
        /// The message's height.
        height: u32,
    },
}

/// How one scalar is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scalar {
    /// `INT8`.
    I8,
    /// `UINT8`.
    U8,
    /// `INT16`.
    I16,
    /// `UINT16`.
    U16,
    /// `INT32`.
    I32,
    /// `UINT32`.
    U32,
    /// `FLOAT32`.
    F32,
    /// `FLOAT64`.
    F64,
}

impl Scalar {
    fn from_code(code: u8) -> Option<Self> {
        Some(match code {
            datatype::INT8 => Self::I8,
            datatype::UINT8 => Self::U8,
            datatype::INT16 => Self::I16,
            datatype::UINT16 => Self::U16,
            datatype::INT32 => Self::I32,
            datatype::UINT32 => Self::U32,
            datatype::FLOAT32 => Self::F32,
            datatype::FLOAT64 => Self::F64,
            _ => return None,
        })
    }
}

/// Where one field sits in a point and how to read it as `f32`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FieldAccess {
    /// Byte offset in the point.
    pub offset: usize,
    /// Storage type.
    pub scalar: Scalar,
    pub(crate) big: bool,
}

impl FieldAccess {
    /// Reads the field of the point that starts at `point` (a slice of at least
    /// `point_step` bytes, as the layout check guarantees), as `f32`.
    #[inline(always)]
    pub fn read(&self, point: &[u8]) -> f32 {
        let o = self.offset;
        macro_rules! get {
            ($t:ty, $n:expr) => {{
                let mut a = [0u8; $n];
                if let Some(s) = point.get(o..o + $n) {
                    a.copy_from_slice(s);
                }
                if self.big {
                    <$t>::from_be_bytes(a)
                } else {
                    <$t>::from_le_bytes(a)
                }
            }};
        }
        match self.scalar {
            Scalar::I8 => get!(i8, 1) as f32,
            Scalar::U8 => get!(u8, 1) as f32,
            Scalar::I16 => get!(i16, 2) as f32,
            Scalar::U16 => get!(u16, 2) as f32,
            Scalar::I32 => get!(i32, 4) as f32,
            Scalar::U32 => get!(u32, 4) as f32,
            Scalar::F32 => get!(f32, 4),
            Scalar::F64 => get!(f64, 8) as f32,
        }
    }
}

/// A checked layout: how to find x, y, z, the filter's value field and (if present)
/// the range of every point.
#[derive(Debug, Clone, PartialEq)]
pub struct CloudLayout {
    /// x in metres.
    pub x: FieldAccess,
    /// y in metres.
    pub y: FieldAccess,
    /// z in metres.
    pub z: FieldAccess,
    /// The field the filter thresholds (reflectivity or intensity).
    pub value: FieldAccess,
    /// The `range` field (ouster-ros: u32 millimetres), if present.
    pub range: Option<FieldAccess>,
    /// Scale from the range field's unit to metres (0.001 for integer millimetres).
    pub range_scale: f32,
    /// Bytes per point.
    pub point_step: usize,
    /// Bytes per row.
    pub row_step: usize,
    /// Points per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
}

impl CloudLayout {
    /// Checks the cloud's field list and sizes and locates the fields, with `value` the
    /// name of the field to threshold.
    pub fn of(cloud: &PointCloud2<'_>, value: &str) -> Result<Self, CloudError> {
        let point_step = cloud.point_step;
        let big = cloud.is_bigendian;
        let find = |name: &str| -> Result<Option<FieldAccess>, CloudError> {
            let Some(f) = cloud.fields.iter().find(|f| f.name == name) else {
                return Ok(None);
            };
            let (Some(scalar), Some(size)) =
                (Scalar::from_code(f.datatype), datatype::size(f.datatype))
            else {
                return Err(CloudError::UnknownDatatype {
                    name: f.name.clone(),
                    datatype: f.datatype,
                });
            };
            if f.count == 0 {
                return Err(CloudError::EmptyField {
                    name: f.name.clone(),
                });
            }
            let bytes = size as u64 * u64::from(f.count);
            if u64::from(f.offset) + bytes > u64::from(point_step) {
                return Err(CloudError::FieldPastPointStep {
                    name: f.name.clone(),
                    offset: f.offset,
                    size: bytes,
                    point_step,
                });
            }
            Ok(Some(FieldAccess {
                offset: f.offset as usize,
                scalar,
                big,
            }))
        };
        let need = |name: &str| -> Result<FieldAccess, CloudError> {
            find(name)?.ok_or_else(|| CloudError::MissingField {
                name: name.to_owned(),
                available: cloud
                    .fields
                    .iter()
                    .map(|f| f.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
        };
        let (x, y, z, value) = (need("x")?, need("y")?, need("z")?, need(value)?);
        let range = find("range")?;
        let range_scale = match range.map(|r| r.scalar) {
            Some(Scalar::F32 | Scalar::F64) => 1.0,
            _ => 0.001,
        };
        if u64::from(cloud.row_step) < u64::from(cloud.width) * u64::from(point_step) {
            return Err(CloudError::RowStep {
                row_step: cloud.row_step,
                width: cloud.width,
                point_step,
            });
        }
        let expected = u64::from(cloud.row_step) * u64::from(cloud.height);
        if expected != cloud.data.len() as u64 {
            return Err(CloudError::DataLength {
                expected,
                actual: cloud.data.len(),
                row_step: cloud.row_step,
                height: cloud.height,
            });
        }
        Ok(Self {
            x,
            y,
            z,
            value,
            range,
            range_scale,
            point_step: point_step as usize,
            row_step: cloud.row_step as usize,
            width: cloud.width as usize,
            height: cloud.height as usize,
        })
    }

    /// Number of points (height × width).
    pub fn len(&self) -> usize {
        self.width * self.height
    }

    /// Whether the cloud has no points.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Calls `f(row, column, point_bytes)` for every point in row-major order.
    #[inline]
    pub fn for_each_point<'d>(&self, data: &'d [u8], mut f: impl FnMut(usize, usize, &'d [u8])) {
        if self.point_step == 0 {
            return;
        }
        for (row, r) in data
            .chunks_exact(self.row_step.max(1))
            .take(self.height)
            .enumerate()
        {
            let pts = &r[..self.width * self.point_step];
            for (col, p) in pts.chunks_exact(self.point_step).enumerate() {
                f(row, col, p);
            }
        }
    }
}

/// The ouster-ros `PointCloud2` layout (`ouster_ros::Point`, point_step 48), the
/// tested default: x, y, z f32 at 0, 4, 8; intensity f32 at 16; t u32 at 20;
/// reflectivity u16 at 24; ring u16 at 26; ambient u16 at 28; range u32 at 32.
pub fn ouster_fields() -> Vec<crate::ros::PointField> {
    use crate::ros::PointField;
    vec![
        PointField::new("x", 0, datatype::FLOAT32),
        PointField::new("y", 4, datatype::FLOAT32),
        PointField::new("z", 8, datatype::FLOAT32),
        PointField::new("intensity", 16, datatype::FLOAT32),
        PointField::new("t", 20, datatype::UINT32),
        PointField::new("reflectivity", 24, datatype::UINT16),
        PointField::new("ring", 26, datatype::UINT16),
        PointField::new("ambient", 28, datatype::UINT16),
        PointField::new("range", 32, datatype::UINT32),
    ]
}

/// Bytes per point of the ouster-ros layout.
pub const OUSTER_POINT_STEP: u32 = 48;

/// One point in the ouster-ros layout, for writers (simulator, fixtures, benches).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct OusterPoint {
    /// x, y, z in metres (zeros for no return, as ouster-ros publishes).
    pub xyz: [f32; 3],
    /// Signal intensity (photon counts).
    pub intensity: f32,
    /// Nanoseconds since the scan's start.
    pub t: u32,
    /// Calibrated reflectivity (0–100 diffuse, 101–255 retro-reflective).
    pub reflectivity: u16,
    /// Beam (row) index.
    pub ring: u16,
    /// Ambient light counts.
    pub ambient: u16,
    /// Range in millimetres (0 for no return).
    pub range_mm: u32,
}

impl OusterPoint {
    /// Appends the point's 48 little-endian bytes to `out`.
    pub fn write_le(&self, out: &mut Vec<u8>) {
        let start = out.len();
        out.resize(start + OUSTER_POINT_STEP as usize, 0);
        let p = &mut out[start..];
        p[0..4].copy_from_slice(&self.xyz[0].to_le_bytes());
        p[4..8].copy_from_slice(&self.xyz[1].to_le_bytes());
        p[8..12].copy_from_slice(&self.xyz[2].to_le_bytes());
        p[16..20].copy_from_slice(&self.intensity.to_le_bytes());
        p[20..24].copy_from_slice(&self.t.to_le_bytes());
        p[24..26].copy_from_slice(&self.reflectivity.to_le_bytes());
        p[26..28].copy_from_slice(&self.ring.to_le_bytes());
        p[28..30].copy_from_slice(&self.ambient.to_le_bytes());
        p[32..36].copy_from_slice(&self.range_mm.to_le_bytes());
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::ros::{Header, PointField};
    use std::borrow::Cow;

    fn cloud(points: &[OusterPoint], fields: Vec<PointField>) -> PointCloud2<'static> {
        let mut data = Vec::new();
        for p in points {
            p.write_le(&mut data);
        }
        PointCloud2 {
            header: Header::new(0, "os_lidar"),
            height: 1,
            width: points.len() as u32,
            fields,
            is_bigendian: false,
            point_step: OUSTER_POINT_STEP,
            row_step: OUSTER_POINT_STEP * points.len() as u32,
            data: Cow::Owned(data),
            is_dense: true,
        }
    }

    #[test]
    fn reads_ouster_fields() {
        let p = OusterPoint {
            xyz: [1.0, -2.0, 0.5],
            intensity: 900.0,
            reflectivity: 240,
            range_mm: 2291,
            ..Default::default()
        };
        let c = cloud(&[p, p], ouster_fields());
        let l = CloudLayout::of(&c, "reflectivity").unwrap();
        let mut seen = Vec::new();
        l.for_each_point(&c.data, |_, col, b| {
            seen.push((
                col,
                l.x.read(b),
                l.y.read(b),
                l.value.read(b),
                l.range.unwrap().read(b),
            ));
        });
        assert_eq!(
            seen,
            vec![(0, 1.0, -2.0, 240.0, 2291.0), (1, 1.0, -2.0, 240.0, 2291.0)]
        );
        let li = CloudLayout::of(&c, "intensity").unwrap();
        assert_eq!(li.value.read(&c.data[..48]), 900.0);
    }

    #[test]
    fn lying_layouts_name_the_field() {
        let mut f = ouster_fields();
        f[5].offset = 47; // reflectivity u16 at 47 ends at 49 > 48
        let c = cloud(&[OusterPoint::default()], f);
        assert!(matches!(
            CloudLayout::of(&c, "reflectivity"),
            Err(CloudError::FieldPastPointStep { ref name, offset: 47, .. }) if name == "reflectivity"
        ));
        let mut c = cloud(&[OusterPoint::default(); 2], ouster_fields());
        c.data.to_mut().pop();
        assert!(matches!(
            CloudLayout::of(&c, "reflectivity"),
            Err(CloudError::DataLength {
                expected: 96,
                actual: 95,
                ..
            })
        ));
        let mut c = cloud(&[OusterPoint::default()], ouster_fields());
        c.fields.retain(|f| f.name != "z");
        let e = CloudLayout::of(&c, "reflectivity").unwrap_err();
        assert!(e.to_string().contains("no field `z`"), "{e}");
        let mut c = cloud(&[OusterPoint::default()], ouster_fields());
        c.fields[0].datatype = 9;
        assert!(matches!(
            CloudLayout::of(&c, "reflectivity"),
            Err(CloudError::UnknownDatatype { datatype: 9, .. })
        ));
        let mut c = cloud(&[OusterPoint::default()], ouster_fields());
        c.row_step = 10;
        assert!(matches!(
            CloudLayout::of(&c, "reflectivity"),
            Err(CloudError::RowStep { .. })
        ));
    }
}
