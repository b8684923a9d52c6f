//! The sensor's side of [`super::packet`]: a frame of pixels to UDP lidar packets, and
//! the metadata JSON that describes them (feature `encode`; the simulator serves its
//! rendered scans this way, `subtrack sim --serve --ouster-udp`).
//!
//! The layouts are [`super::packet`]'s, written field by field as its decoder reads
//! them (checked against ouster-sdk 1.0.1 in `hil-tests/tests/ouster_serve.rs`):
//! the image is given destaggered (row `u`, column `c`: what beam `u` measured in the
//! direction of column `c`, ouster-sdk's `destagger` output) and each packet column
//! with measurement id `m` carries beam `u`'s pixel of column `(m + pixel_shift_by_row[u])
//! mod w`, as the sensor sends it. Non-legacy packets get the 32-byte header (packet
//! type 1, frame id, init_id, serial) and, on firmware 3.x, the footer's CRC-64/XZ.

use super::metadata::{Profile, SensorMetadata};
use super::packet::{CrcCheck, PacketFormat, Pixel, crc64_xz};
use serde_json::{Value, json};
use thiserror::Error;

/// A frame that cannot be encoded; names what and where.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum EncodeError {
    /// The image is not `pixels_per_column × columns_per_frame` pixels.
    #[error("image of {got} pixels for a {h} x {w} frame")]
    ImageSize {
        /// Pixels given.
        got: usize,
        /// Channels.
        h: usize,
        /// Columns.
        w: usize,
    },
    /// A range the profile cannot carry.
    #[error("range {range} mm at row {row}, column {col} exceeds {profile}'s {max} mm")]
    RangeTooLong {
        /// The range, mm.
        range: u32,
        /// Channel.
        row: usize,
        /// Destaggered column.
        col: usize,
        /// The profile.
        profile: &'static str,
        /// Its longest range, mm.
        max: u32,
    },
}

/// Encoder counts per revolution in LEGACY column headers.
const ENCODER_TICKS: u64 = 90_112;

/// Turns frames into the packets of the sensor that `meta` describes.
#[derive(Debug, Clone)]
pub struct PacketEncoder {
    format: PacketFormat,
    shifts: Vec<i32>,
    init_id: u32,
    serial: u64,
    crc: bool,
}

impl PacketEncoder {
    /// The encoder of the sensor `meta` describes (its profile, stagger, ids, and a
    /// CRC where its firmware writes one).
    pub fn for_sensor(meta: &SensorMetadata) -> Self {
        let crc = CrcCheck::for_firmware(meta.format.profile, &meta.firmware) != CrcCheck::Off;
        Self {
            format: PacketFormat::new(&meta.format),
            shifts: meta.format.pixel_shift_by_row.clone(),
            init_id: meta.init_id & 0x00ff_ffff,
            serial: meta.serial & 0xff_ffff_ffff,
            crc,
        }
    }

    /// The packet layout.
    pub fn format(&self) -> &PacketFormat {
        &self.format
    }

    /// The longest range (mm) the profile carries.
    pub fn max_range_mm(&self) -> u32 {
        match self.format.profile {
            Profile::Legacy => 0x000f_ffff,
            Profile::Rng19Rfl8Sig16Nir16 | Profile::Rng19Rfl8Sig16Nir16Dual => 0x0007_ffff,
            Profile::Rng15Rfl8Nir8 => (0x7fff << 3) | 7,
        }
    }

    /// Encodes frame `frame_id` from its destaggered, row-major `image`; `timestamp(m)`
    /// is column `m`'s time (ns, the sensor clock). Each packet of columns that meet
    /// the column window goes to `emit` in measurement-id order (columns outside the
    /// window are marked invalid and left zero). Gives the number of packets.
    pub fn encode(
        &self,
        frame_id: u16,
        image: &[Pixel],
        timestamp: &dyn Fn(u32) -> u64,
        mut emit: impl FnMut(&[u8]),
    ) -> Result<usize, EncodeError> {
        let f = &self.format;
        let (h, w, cpp) = (
            f.pixels_per_column,
            f.columns_per_frame,
            f.columns_per_packet,
        );
        if image.len() != h * w {
            return Err(EncodeError::ImageSize {
                got: image.len(),
                h,
                w,
            });
        }
        self.check_ranges(image)?;
        let mut buf = vec![0u8; f.sizes.packet];
        let mut sent = 0;
        for first in (0..w).step_by(cpp) {
            let cols = first..(first + cpp).min(w);
            if !cols.clone().any(|m| f.window.contains(m as u32)) {
                continue;
            }
            buf.fill(0);
            self.write_header(&mut buf, frame_id);
            for (i, m) in cols.enumerate() {
                let start = f.sizes.header + i * f.sizes.column;
                let col = &mut buf[start..start + f.sizes.column];
                self.write_column(col, m, frame_id, image, timestamp);
            }
            if self.crc {
                let body = buf.len() - 8;
                let crc = crc64_xz(&buf[..body]);
                buf[body..].copy_from_slice(&crc.to_le_bytes());
            }
            emit(&buf);
            sent += 1;
        }
        Ok(sent)
    }

    fn check_ranges(&self, image: &[Pixel]) -> Result<(), EncodeError> {
        let max = self.max_range_mm();
        let w = self.format.columns_per_frame;
        let dual = self.format.profile == Profile::Rng19Rfl8Sig16Nir16Dual;
        match image
            .iter()
            .position(|p| p.range > max || (dual && p.range2 > max))
        {
            None => Ok(()),
            Some(i) => Err(EncodeError::RangeTooLong {
                range: image[i].range.max(image[i].range2),
                row: i / w,
                col: i % w,
                profile: self.format.profile.name(),
                max,
            }),
        }
    }

    /// The 32-byte packet header (none in LEGACY).
    fn write_header(&self, buf: &mut [u8], frame_id: u16) {
        if self.format.profile == Profile::Legacy {
            return;
        }
        buf[0..2].copy_from_slice(&1u16.to_le_bytes());
        buf[2..4].copy_from_slice(&frame_id.to_le_bytes());
        buf[4..7].copy_from_slice(&self.init_id.to_le_bytes()[..3]);
        buf[7..12].copy_from_slice(&self.serial.to_le_bytes()[..5]);
    }

    /// Column `m` into `col` (its header, pixels and LEGACY's status word).
    fn write_column(
        &self,
        col: &mut [u8],
        m: usize,
        frame_id: u16,
        image: &[Pixel],
        timestamp: &dyn Fn(u32) -> u64,
    ) {
        let f = &self.format;
        let (w, s) = (f.columns_per_frame, &f.sizes);
        col[8..10].copy_from_slice(&(m as u16).to_le_bytes());
        if !f.window.contains(m as u32) {
            return;
        }
        col[0..8].copy_from_slice(&timestamp(m as u32).to_le_bytes());
        if f.profile == Profile::Legacy {
            col[10..12].copy_from_slice(&frame_id.to_le_bytes());
            let ticks = (m as u64 * ENCODER_TICKS / w as u64) as u32;
            col[12..16].copy_from_slice(&ticks.to_le_bytes());
            let end = s.column;
            col[end - 4..end].copy_from_slice(&u32::MAX.to_le_bytes());
        } else {
            col[10..12].copy_from_slice(&1u16.to_le_bytes());
        }
        for u in 0..f.pixels_per_column {
            let shift = i64::from(self.shifts.get(u).copied().unwrap_or(0));
            let c = (m as i64 + shift).rem_euclid(w as i64) as usize;
            let at = s.col_header + u * s.pixel;
            write_pixel(f.profile, &image[u * w + c], &mut col[at..at + s.pixel]);
        }
    }
}

/// One pixel in the profile's layout, the inverse of [`super::packet::Column::pixel`]
/// (flags beyond the profile's bits are dropped; RNG15 keeps range / 8 and near-IR / 16,
/// truncated, saturating at 255).
fn write_pixel(profile: Profile, p: &Pixel, out: &mut [u8]) {
    let put16 =
        |out: &mut [u8], at: usize, v: u16| out[at..at + 2].copy_from_slice(&v.to_le_bytes());
    match profile {
        Profile::Legacy => {
            let word = (p.range & 0x000f_ffff) | (u32::from(p.flags & 0x0f) << 28);
            out[0..4].copy_from_slice(&word.to_le_bytes());
            out[4] = p.reflectivity;
            put16(out, 6, p.signal);
            put16(out, 8, p.near_ir);
        }
        Profile::Rng19Rfl8Sig16Nir16 => {
            let word = (p.range & 0x0007_ffff) | (u32::from(p.flags & 0x1f) << 19);
            out[0..3].copy_from_slice(&word.to_le_bytes()[..3]);
            out[4] = p.reflectivity;
            put16(out, 6, p.signal);
            put16(out, 8, p.near_ir);
            out[11] = p.window;
        }
        Profile::Rng19Rfl8Sig16Nir16Dual => {
            let word = (p.range & 0x0007_ffff) | (u32::from(p.flags & 0x1f) << 19);
            out[0..3].copy_from_slice(&word.to_le_bytes()[..3]);
            out[3] = p.reflectivity;
            let word2 = (p.range2 & 0x0007_ffff) | (u32::from(p.flags2 & 0x1f) << 19);
            out[4..7].copy_from_slice(&word2.to_le_bytes()[..3]);
            out[7] = p.reflectivity2;
            put16(out, 8, p.signal);
            put16(out, 10, p.signal2);
            put16(out, 12, p.near_ir);
            out[15] = p.window;
        }
        Profile::Rng15Rfl8Nir8 => {
            let word = ((p.range >> 3) as u16 & 0x7fff) | (u16::from(p.flags & 1) << 15);
            put16(out, 0, word);
            out[2] = p.reflectivity;
            out[3] = (p.near_ir >> 4).min(255) as u8;
        }
    }
}

/// What the metadata JSON says beyond [`SensorMetadata`]: the product line and the
/// IMU port.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SensorIdentity {
    /// `prod_line`, e.g. `OS-0-32-U1`.
    pub prod_line: String,
    /// `udp_port_imu`.
    pub udp_port_imu: u16,
}

/// The metadata JSON of `meta` in firmware 3.x's nested layout (what
/// `GET /api/v1/sensor/metadata` returns and ouster-sdk saves), which
/// [`SensorMetadata::from_json`] reads back unchanged and ouster-sdk's `SensorInfo`
/// accepts.
pub fn metadata_json(meta: &SensorMetadata, id: &SensorIdentity) -> String {
    let df = &meta.format;
    let profile = df.profile.name();
    let mode = meta.lidar_mode.map_or_else(
        || format!("{}x10", df.columns_per_frame),
        |m| format!("{}x{}", m.columns, m.hz),
    );
    let fps = meta.lidar_mode.map_or(10, |m| m.hz);
    let identity: Vec<f64> = (0..16)
        .map(|i| if i % 5 == 0 { 1.0 } else { 0.0 })
        .collect();
    let mut config = json!({
        "lidar_mode": mode,
        "udp_port_imu": id.udp_port_imu,
        "udp_profile_lidar": profile,
        "udp_profile_imu": "LEGACY",
        "columns_per_packet": df.columns_per_packet,
        "timestamp_mode": "TIME_FROM_INTERNAL_OSC",
        "azimuth_window": [0, 360_000],
        "operating_mode": "NORMAL",
    });
    if let (Some(p), Some(c)) = (meta.udp_port_lidar, config.as_object_mut()) {
        c.insert("udp_port_lidar".into(), Value::from(p));
    }
    let doc = json!({
        "sensor_info": {
            "prod_line": id.prod_line,
            "prod_sn": meta.serial.to_string(),
            "initialization_id": meta.init_id,
            "build_rev": meta.firmware,
            "status": "RUNNING",
        },
        "config_params": config,
        "lidar_data_format": {
            "pixels_per_column": df.pixels_per_column,
            "columns_per_packet": df.columns_per_packet,
            "columns_per_frame": df.columns_per_frame,
            "column_window": [df.column_window.start, df.column_window.end],
            "pixel_shift_by_row": df.pixel_shift_by_row,
            "udp_profile_lidar": profile,
            "udp_profile_imu": "LEGACY",
            "fps": fps,
        },
        "beam_intrinsics": {
            "beam_altitude_angles": meta.beam_altitude_angles,
            "beam_azimuth_angles": meta.beam_azimuth_angles,
            "lidar_origin_to_beam_origin_mm": meta.lidar_origin_to_beam_origin_mm,
            "beam_to_lidar_transform": meta.beam_to_lidar_transform.to_vec(),
        },
        "lidar_intrinsics": {
            "lidar_to_sensor_transform": meta.lidar_to_sensor_transform.to_vec(),
        },
        "imu_intrinsics": { "imu_to_sensor_transform": identity },
        // ouster-sdk refuses non-legacy metadata without it; reflectivity is calibrated.
        "calibration_status": { "reflectivity": { "valid": true } },
    });
    serde_json::to_string_pretty(&doc).unwrap_or_default()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::ouster::{Assembler, ColumnWindow, DataFormat, Frame, LidarMode};

    fn meta(profile: Profile, window: ColumnWindow) -> SensorMetadata {
        let (h, w) = (8u32, 64u32);
        let mut m = SensorMetadata {
            format: DataFormat {
                pixels_per_column: h,
                columns_per_packet: 16,
                columns_per_frame: w,
                column_window: window,
                pixel_shift_by_row: vec![3, 1, -1, -3, 3, 1, -1, -3],
                profile,
            },
            lidar_mode: Some(LidarMode { columns: w, hz: 10 }),
            beam_altitude_angles: (0..h).map(|u| 40.0 - 10.0 * f64::from(u)).collect(),
            beam_azimuth_angles: vec![0.5; h as usize],
            lidar_origin_to_beam_origin_mm: 0.0,
            beam_to_lidar_transform: [0.0; 16],
            lidar_to_sensor_transform: [0.0; 16],
            init_id: 0x12_3456,
            serial: 990_000_000_001,
            firmware: "v3.1.0".into(),
            udp_port_lidar: Some(7502),
        };
        for i in 0..4 {
            m.beam_to_lidar_transform[i * 5] = 1.0;
            m.lidar_to_sensor_transform[i * 5] = 1.0;
        }
        m
    }

    fn image(h: usize, w: usize) -> Vec<Pixel> {
        (0..h * w)
            .map(|i| Pixel {
                range: (i as u32 * 37) % 0x7_ffff,
                reflectivity: (i % 251) as u8,
                signal: (i * 7) as u16,
                near_ir: (i * 3) as u16,
                ..Pixel::default()
            })
            .collect()
    }

    #[test]
    fn the_decoder_reads_back_every_pixel_and_the_crc() {
        let full = ColumnWindow { start: 0, end: 63 };
        for p in [Profile::Legacy, Profile::Rng19Rfl8Sig16Nir16] {
            let m = meta(p, full);
            let enc = PacketEncoder::for_sensor(&m);
            let img = image(8, 64);
            let mut packets = Vec::new();
            let n = enc
                .encode(7, &img, &|c| 1_000 + u64::from(c), |b| {
                    packets.push(b.to_vec())
                })
                .unwrap();
            assert_eq!(n, 4);
            let mut asm = Assembler::for_sensor(&m, Frame::for_sensor(&m));
            let mut got = Vec::new();
            for b in &packets {
                asm.push(b, |f, i| got.push((f.clone(), *i)));
            }
            assert_eq!(asm.stats().packets, 4, "{:?}", asm.stats());
            let (f, info) = &got[0];
            assert!(info.is_complete() && info.frame_id == 7);
            for u in 0..8 {
                for v in 0..64 {
                    let c = (v as i64 + i64::from(m.format.pixel_shift_by_row[u])).rem_euclid(64);
                    let want = img[u * 64 + c as usize];
                    assert_eq!(f.range[u * 64 + v], want.range, "{p:?} ({u}, {v})");
                    assert_eq!(f.reflectivity[u * 64 + v], want.reflectivity);
                }
            }
            if p != Profile::Legacy {
                let last = packets[0].len() - 8;
                let crc = u64::from_le_bytes(packets[0][last..].try_into().unwrap());
                assert_eq!(crc, crc64_xz(&packets[0][..last]));
            }
        }
    }

    #[test]
    fn a_window_sends_only_its_packets_and_long_ranges_are_refused() {
        let m = meta(
            Profile::Rng19Rfl8Sig16Nir16,
            ColumnWindow { start: 60, end: 3 },
        );
        let enc = PacketEncoder::for_sensor(&m);
        let mut img = image(8, 64);
        let n = enc.encode(1, &img, &|_| 1, |_| {}).unwrap();
        assert_eq!(n, 2, "the packets of columns 48..63 and 0..15");
        img[9].range = 0x8_0000;
        assert!(matches!(
            enc.encode(1, &img, &|_| 1, |_| {}),
            Err(EncodeError::RangeTooLong { row: 0, col: 9, .. })
        ));
        assert!(matches!(
            enc.encode(1, &img[1..], &|_| 1, |_| {}),
            Err(EncodeError::ImageSize { .. })
        ));
    }

    #[test]
    fn the_metadata_json_reads_back_unchanged() {
        let m = meta(Profile::Rng15Rfl8Nir8, ColumnWindow { start: 60, end: 3 });
        let id = SensorIdentity {
            prod_line: "OS-0-32-U1".into(),
            udp_port_imu: 7503,
        };
        let back = SensorMetadata::from_json(&metadata_json(&m, &id)).unwrap();
        assert_eq!(back, m);
    }
}
