//! The sensor's metadata JSON: what `GET /api/v1/sensor/metadata` returns and what
//! ouster-sdk and ouster-ros save beside a recording.
//!
//! Two layouts exist. Firmware 2.x and old SDKs write one flat object (`data_format`,
//! `beam_altitude_angles`, `lidar_mode`, `prod_sn`, `initialization_id` at the top);
//! firmware 3.x and current SDKs nest them (`lidar_data_format`, `beam_intrinsics`,
//! `lidar_intrinsics`, `sensor_info`, `config_params`). Both are read; a key missing or
//! of the wrong type is an error naming the key.

use serde_json::{Map, Value};
use thiserror::Error;

/// Metadata that cannot be used; names the key at fault.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum MetadataError {
    /// The text is not JSON, or not a JSON object.
    #[error("sensor metadata is not a JSON object: {0}")]
    NotJson(String),
    /// A required key is absent.
    #[error("sensor metadata has no `{key}`")]
    Missing {
        /// The key (dotted path of the layout that was searched).
        key: &'static str,
    },
    /// A key is present but its value cannot be used.
    #[error("sensor metadata `{key}` is invalid: {why}")]
    Invalid {
        /// The key.
        key: &'static str,
        /// What is wrong with it.
        why: String,
    },
}

/// The lidar packet layout (`udp_profile_lidar`; absent on old firmware = `Legacy`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Profile {
    /// Firmware 1.x/2.0 layout: no packet header, per-column frame id, 12-byte pixels,
    /// status word 0xFFFFFFFF for a valid column.
    Legacy,
    /// 19-bit range (mm), 8-bit reflectivity, 16-bit signal and near-IR; 12-byte pixels.
    Rng19Rfl8Sig16Nir16,
    /// Two returns per pixel (range, reflectivity, signal each twice); 16-byte pixels.
    Rng19Rfl8Sig16Nir16Dual,
    /// Low data rate: 15-bit range in 8 mm units, 8-bit reflectivity and near-IR; 4-byte
    /// pixels.
    Rng15Rfl8Nir8,
}

impl Profile {
    /// Every profile this decoder reads.
    pub const ALL: [Profile; 4] = [
        Self::Legacy,
        Self::Rng19Rfl8Sig16Nir16,
        Self::Rng19Rfl8Sig16Nir16Dual,
        Self::Rng15Rfl8Nir8,
    ];

    /// The profile's name as the sensor API spells it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Legacy => "LEGACY",
            Self::Rng19Rfl8Sig16Nir16 => "RNG19_RFL8_SIG16_NIR16",
            Self::Rng19Rfl8Sig16Nir16Dual => "RNG19_RFL8_SIG16_NIR16_DUAL",
            Self::Rng15Rfl8Nir8 => "RNG15_RFL8_NIR8",
        }
    }

    /// The profile of a sensor-API name, if it is one of the four.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|p| p.name() == name)
    }
}

/// A `lidar_mode`: columns per revolution × revolutions per second.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct LidarMode {
    /// Columns per revolution (512, 1024, 2048, or 4096 on some models).
    pub columns: u32,
    /// Revolutions per second (10 or 20; 5 on 4096-column modes).
    pub hz: u32,
}

impl LidarMode {
    /// Parses `"1024x10"`.
    pub fn parse(s: &str) -> Option<Self> {
        let (c, h) = s.split_once('x')?;
        let mode = Self {
            columns: c.parse().ok()?,
            hz: h.parse().ok()?,
        };
        (mode.columns > 0 && mode.hz > 0).then_some(mode)
    }
}

/// The inclusive range of measurement ids the sensor fills (`column_window`); it wraps
/// past column 0 when `start > end`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ColumnWindow {
    /// First column.
    pub start: u32,
    /// Last column (inclusive).
    pub end: u32,
}

impl ColumnWindow {
    /// Whether measurement id `m` lies in the window.
    pub fn contains(&self, m: u32) -> bool {
        if self.start <= self.end {
            (self.start..=self.end).contains(&m)
        } else {
            m >= self.start || m <= self.end
        }
    }

    /// Columns in the window, for a frame of `columns_per_frame` columns.
    pub fn len(&self, columns_per_frame: u32) -> u32 {
        if self.start <= self.end {
            self.end - self.start + 1
        } else {
            columns_per_frame - self.start + self.end + 1
        }
    }
}

/// The lidar data format (`data_format` or `lidar_data_format`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DataFormat {
    /// Channels (beams): 16, 32, 64 or 128.
    pub pixels_per_column: u32,
    /// Columns in one packet (16 on every sensor so far; 8 and 4 are configurable).
    pub columns_per_packet: u32,
    /// Columns in one revolution.
    pub columns_per_frame: u32,
    /// The columns the sensor sends.
    pub column_window: ColumnWindow,
    /// Per-row column shift for destaggering (one per channel).
    pub pixel_shift_by_row: Vec<i32>,
    /// The packet profile.
    pub profile: Profile,
}

/// Everything the decoder and the XYZ lookup take from the metadata.
#[derive(Debug, Clone, PartialEq)]
pub struct SensorMetadata {
    /// The packet layout.
    pub format: DataFormat,
    /// `lidar_mode`, when the file has it.
    pub lidar_mode: Option<LidarMode>,
    /// Beam elevation per channel, degrees.
    pub beam_altitude_angles: Vec<f64>,
    /// Beam azimuth offset per channel, degrees.
    pub beam_azimuth_angles: Vec<f64>,
    /// Distance from the lidar origin to the beam origin, mm.
    pub lidar_origin_to_beam_origin_mm: f64,
    /// Beam to os_lidar, row-major 4×4 (translation in mm); built from
    /// `lidar_origin_to_beam_origin_mm` when the file has none (old layout).
    pub beam_to_lidar_transform: [f64; 16],
    /// os_lidar to os_sensor, row-major 4×4 (translation in mm).
    pub lidar_to_sensor_transform: [f64; 16],
    /// `initialization_id` (0 when absent: old firmware, no packet check).
    pub init_id: u32,
    /// The serial number `prod_sn` (0 when absent: no packet check).
    pub serial: u64,
    /// `build_rev`, e.g. `v2.3.0` (empty when absent).
    pub firmware: String,
    /// `udp_port_lidar` when the file has it.
    pub udp_port_lidar: Option<u16>,
}

/// Which of the two layouts a key is read from.
struct Layout<'a> {
    root: &'a Map<String, Value>,
    nested: bool,
}

impl<'a> Layout<'a> {
    /// The object holding `key`: `section` in the nested layout, the root otherwise.
    fn get(&self, section: &str, key: &str) -> Option<&'a Value> {
        if self.nested {
            self.root.get(section).and_then(|s| s.get(key))
        } else {
            self.root.get(key)
        }
    }
}

fn req<'a>(v: Option<&'a Value>, key: &'static str) -> Result<&'a Value, MetadataError> {
    v.ok_or(MetadataError::Missing { key })
}

fn invalid(key: &'static str, why: impl Into<String>) -> MetadataError {
    MetadataError::Invalid {
        key,
        why: why.into(),
    }
}

fn as_u32(v: &Value, key: &'static str) -> Result<u32, MetadataError> {
    v.as_u64()
        .and_then(|n| u32::try_from(n).ok())
        .ok_or_else(|| invalid(key, format!("expected an unsigned integer, got {v}")))
}

fn as_f64(v: &Value, key: &'static str) -> Result<f64, MetadataError> {
    v.as_f64()
        .filter(|x| x.is_finite())
        .ok_or_else(|| invalid(key, format!("expected a number, got {v}")))
}

fn f64_array(v: &Value, key: &'static str) -> Result<Vec<f64>, MetadataError> {
    let a = v
        .as_array()
        .ok_or_else(|| invalid(key, "expected an array of numbers"))?;
    a.iter().map(|x| as_f64(x, key)).collect()
}

fn matrix(v: &Value, key: &'static str) -> Result<[f64; 16], MetadataError> {
    let a = f64_array(v, key)?;
    <[f64; 16]>::try_from(a.as_slice())
        .map_err(|_| invalid(key, format!("expected 16 numbers, got {}", a.len())))
}

impl SensorMetadata {
    /// Parses the metadata JSON text.
    pub fn from_json(text: &str) -> Result<Self, MetadataError> {
        let root: Value =
            serde_json::from_str(text).map_err(|e| MetadataError::NotJson(e.to_string()))?;
        let root = root
            .as_object()
            .ok_or_else(|| MetadataError::NotJson("the top level is not an object".into()))?;
        let l = Layout {
            root,
            nested: root.contains_key("lidar_data_format"),
        };
        let format = data_format(&l)?;
        let h = format.pixels_per_column as usize;
        let alt = f64_array(
            req(
                l.get("beam_intrinsics", "beam_altitude_angles"),
                "beam_altitude_angles",
            )?,
            "beam_altitude_angles",
        )?;
        let az = f64_array(
            req(
                l.get("beam_intrinsics", "beam_azimuth_angles"),
                "beam_azimuth_angles",
            )?,
            "beam_azimuth_angles",
        )?;
        if alt.len() != h {
            return Err(invalid("beam_altitude_angles", per_channel(alt.len(), h)));
        }
        if az.len() != h {
            return Err(invalid("beam_azimuth_angles", per_channel(az.len(), h)));
        }
        let (origin, beam_to_lidar) = beam_origin(&l)?;
        let l2s = req(
            l.get("lidar_intrinsics", "lidar_to_sensor_transform"),
            "lidar_to_sensor_transform",
        )?;
        let lidar_mode = lidar_mode(&l)?;
        if let Some(m) = lidar_mode
            && m.columns != format.columns_per_frame
        {
            return Err(invalid(
                "lidar_mode",
                format!(
                    "{}x{} disagrees with columns_per_frame {}",
                    m.columns, m.hz, format.columns_per_frame
                ),
            ));
        }
        Ok(Self {
            lidar_mode,
            beam_altitude_angles: alt,
            beam_azimuth_angles: az,
            lidar_origin_to_beam_origin_mm: origin,
            beam_to_lidar_transform: beam_to_lidar,
            lidar_to_sensor_transform: matrix(l2s, "lidar_to_sensor_transform")?,
            init_id: init_id(&l)?,
            serial: serial(&l)?,
            firmware: l
                .get("sensor_info", "build_rev")
                .and_then(Value::as_str)
                .unwrap_or_default()
                .to_owned(),
            udp_port_lidar: l
                .get("config_params", "udp_port_lidar")
                .and_then(Value::as_u64)
                .and_then(|p| u16::try_from(p).ok()),
            format,
        })
    }

    /// Reads and parses a metadata file.
    pub fn from_file(path: &std::path::Path) -> Result<Self, MetadataError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| MetadataError::NotJson(format!("{}: {e}", path.display())))?;
        Self::from_json(&text)
    }
}

fn per_channel(got: usize, h: usize) -> String {
    format!("{got} values for {h} channels (pixels_per_column)")
}

fn data_format(l: &Layout<'_>) -> Result<DataFormat, MetadataError> {
    let df = if l.nested {
        l.root.get("lidar_data_format")
    } else {
        l.root.get("data_format")
    };
    let df = req(df, "data_format")?;
    let get = |k: &'static str| req(df.get(k), k);
    let h = as_u32(get("pixels_per_column")?, "pixels_per_column")?;
    let cpp = as_u32(get("columns_per_packet")?, "columns_per_packet")?;
    let w = as_u32(get("columns_per_frame")?, "columns_per_frame")?;
    if !(1..=256).contains(&h) {
        return Err(invalid("pixels_per_column", format!("{h} channels")));
    }
    if cpp == 0 || w == 0 || cpp > w || w > 65_536 {
        return Err(invalid(
            "columns_per_packet",
            format!("{cpp} columns per packet for {w} columns per frame"),
        ));
    }
    let column_window = match df.get("column_window") {
        None => ColumnWindow {
            start: 0,
            end: w - 1,
        },
        Some(v) => window(v, w)?,
    };
    let shifts = get("pixel_shift_by_row")?
        .as_array()
        .ok_or_else(|| invalid("pixel_shift_by_row", "expected an array"))?
        .iter()
        .map(|v| {
            v.as_i64()
                .and_then(|n| i32::try_from(n).ok())
                .ok_or_else(|| invalid("pixel_shift_by_row", format!("not an integer: {v}")))
        })
        .collect::<Result<Vec<_>, _>>()?;
    if shifts.len() != h as usize {
        return Err(invalid(
            "pixel_shift_by_row",
            per_channel(shifts.len(), h as usize),
        ));
    }
    let profile = match df.get("udp_profile_lidar") {
        None => Profile::Legacy,
        Some(v) => {
            let name = v.as_str().unwrap_or_default();
            Profile::from_name(name)
                .ok_or_else(|| invalid("udp_profile_lidar", format!("unsupported profile {v}")))?
        }
    };
    Ok(DataFormat {
        pixels_per_column: h,
        columns_per_packet: cpp,
        columns_per_frame: w,
        column_window,
        pixel_shift_by_row: shifts,
        profile,
    })
}

fn window(v: &Value, w: u32) -> Result<ColumnWindow, MetadataError> {
    let a = v
        .as_array()
        .filter(|a| a.len() == 2)
        .ok_or_else(|| invalid("column_window", "expected [start, end]"))?;
    let start = as_u32(&a[0], "column_window")?;
    let end = as_u32(&a[1], "column_window")?;
    if start >= w || end >= w {
        return Err(invalid(
            "column_window",
            format!("[{start}, {end}] outside 0..{w}"),
        ));
    }
    Ok(ColumnWindow { start, end })
}

fn beam_origin(l: &Layout<'_>) -> Result<(f64, [f64; 16]), MetadataError> {
    let origin = as_f64(
        req(
            l.get("beam_intrinsics", "lidar_origin_to_beam_origin_mm"),
            "lidar_origin_to_beam_origin_mm",
        )?,
        "lidar_origin_to_beam_origin_mm",
    )?;
    let m = match l.get("beam_intrinsics", "beam_to_lidar_transform") {
        Some(v) => matrix(v, "beam_to_lidar_transform")?,
        // The old layout has only the distance: the beam origin lies on os_lidar's x axis.
        None => {
            let mut m = [0.0; 16];
            for i in 0..4 {
                m[i * 5] = 1.0;
            }
            m[3] = origin;
            m
        }
    };
    Ok((origin, m))
}

fn lidar_mode(l: &Layout<'_>) -> Result<Option<LidarMode>, MetadataError> {
    match l.get("config_params", "lidar_mode") {
        None => Ok(None),
        Some(v) => v
            .as_str()
            .and_then(LidarMode::parse)
            .map(Some)
            .ok_or_else(|| invalid("lidar_mode", format!("expected like \"1024x10\", got {v}"))),
    }
}

fn init_id(l: &Layout<'_>) -> Result<u32, MetadataError> {
    match l.get("sensor_info", "initialization_id") {
        None => Ok(0),
        Some(v) => {
            let id = as_u32(v, "initialization_id")?;
            if id >= 1 << 24 {
                return Err(invalid(
                    "initialization_id",
                    format!("{id} exceeds 24 bits"),
                ));
            }
            Ok(id)
        }
    }
}

fn serial(l: &Layout<'_>) -> Result<u64, MetadataError> {
    let Some(v) = l.get("sensor_info", "prod_sn") else {
        return Ok(0);
    };
    let parsed = match v {
        Value::String(s) if s.is_empty() => Some(0),
        Value::String(s) => s.parse::<u64>().ok(),
        Value::Number(n) => n.as_u64(),
        _ => None,
    };
    parsed.filter(|&n| n < 1 << 40).ok_or_else(|| {
        invalid(
            "prod_sn",
            format!("expected a 40-bit serial number, got {v}"),
        )
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn windows_wrap() {
        let w = ColumnWindow {
            start: 1000,
            end: 23,
        };
        assert!(w.contains(1023) && w.contains(0) && w.contains(23) && !w.contains(24));
        assert_eq!(w.len(1024), 48);
        assert_eq!(ColumnWindow { start: 1, end: 256 }.len(512), 256);
    }

    #[test]
    fn errors_name_the_key() {
        let e = SensorMetadata::from_json(r#"{"data_format": {"pixels_per_column": 32}}"#);
        assert_eq!(
            e,
            Err(MetadataError::Missing {
                key: "columns_per_packet"
            })
        );
        assert!(matches!(
            SensorMetadata::from_json("[1]"),
            Err(MetadataError::NotJson(_))
        ));
    }

    #[test]
    fn modes_parse() {
        assert_eq!(
            LidarMode::parse("2048x10"),
            Some(LidarMode {
                columns: 2048,
                hz: 10
            })
        );
        assert_eq!(LidarMode::parse("x10"), None);
    }
}
