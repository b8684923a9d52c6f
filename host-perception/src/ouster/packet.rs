//! One UDP lidar packet: its layout per profile, its checks, and reading its columns.
//!
//! Layouts (checked field by field against ouster-sdk 1.0.1's `PacketFormat`):
//!
//! | profile | packet header | column header | pixel | column footer | packet footer |
//! |---|---|---|---|---|---|
//! | LEGACY | none | 16 B: timestamp u64, measurement id u16, frame id u16, encoder u32 | 12 B | status u32 (0xFFFFFFFF valid) | none |
//! | RNG19_RFL8_SIG16_NIR16 | 32 B | 12 B: timestamp u64, measurement id u16, status u16 (bit 0 valid) | 12 B | none | 32 B |
//! | RNG19_RFL8_SIG16_NIR16_DUAL | 32 B | 12 B | 16 B | none | 32 B |
//! | RNG15_RFL8_NIR8 | 32 B | 12 B | 4 B | none | 32 B |
//!
//! The 32-byte packet header holds the packet type (u16 at 0; 1 = lidar), the frame id
//! (u16 at 2), the init_id (u24 at 4) and the serial number (u40 at 7), little-endian.
//! The packet footer's last 8 bytes are a CRC-64/XZ of everything before them on
//! firmware that writes one (3.x; 2.x leaves filler there, see [`CrcCheck`]).

use super::metadata::{ColumnWindow, DataFormat, Profile};
use thiserror::Error;

/// Why a packet was refused. Every variant is counted by name in
/// [`super::FrameStats`]; none of them stops the stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum PacketError {
    /// Shorter than the profile's packet.
    #[error("packet of {got} bytes is truncated ({expected} expected)")]
    Truncated {
        /// Bytes received.
        got: usize,
        /// The profile's packet size.
        expected: usize,
    },
    /// The size of another profile's packet for this sensor.
    #[error("packet of {got} bytes is a {profile} packet ({expected} expected)")]
    WrongProfile {
        /// Bytes received.
        got: usize,
        /// The profile whose size it has.
        profile: &'static str,
        /// The configured profile's packet size.
        expected: usize,
    },
    /// Longer than the profile's packet, and no other profile's size.
    #[error("packet of {got} bytes does not match the profile ({expected} expected)")]
    WrongSize {
        /// Bytes received.
        got: usize,
        /// The profile's packet size.
        expected: usize,
    },
    /// The header's packet type is not 1 (lidar data).
    #[error("packet type {0} is not a lidar packet")]
    WrongPacketType(u16),
    /// init_id differs from the metadata's (the sensor was reinitialised, or another
    /// sensor shares the port).
    #[error("packet init_id {got} differs from the metadata's {expected}")]
    WrongInitId {
        /// The packet's.
        got: u32,
        /// The metadata's.
        expected: u32,
    },
    /// Serial number differs from the metadata's.
    #[error("packet serial number {got} differs from the metadata's {expected}")]
    WrongSerial {
        /// The packet's.
        got: u64,
        /// The metadata's.
        expected: u64,
    },
    /// The footer's CRC-64 does not match the packet.
    #[error("packet CRC-64 {got:#018x} does not match the computed {computed:#018x}")]
    CrcMismatch {
        /// The footer's value.
        got: u64,
        /// The value computed over the packet.
        computed: u64,
    },
}

/// Whether the packet footer's CRC-64 is checked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CrcCheck {
    /// Never (LEGACY, or firmware known to write no CRC).
    Off,
    /// Every packet must carry a valid CRC.
    Required,
    /// Required from the first packet whose CRC is valid on: firmware 3.x and
    /// development builds. Which 3.x release began writing the CRC is not pinned down
    /// here (the 2.x captures carry filler, a 3.2 build a valid CRC), and a random
    /// footer matches a CRC-64 with odds of 2⁻⁶⁴, so latching on the first valid one is
    /// safe for every release.
    Auto,
}

impl CrcCheck {
    /// The check for a profile and firmware `build_rev` (`v2.3.0`, `v3.1.0`, or a
    /// development hash): off for LEGACY and 2.x (whose footer is filler), otherwise
    /// [`CrcCheck::Auto`].
    pub fn for_firmware(profile: Profile, build_rev: &str) -> Self {
        if profile == Profile::Legacy {
            return Self::Off;
        }
        let mut parts = build_rev.trim_start_matches('v').split('.');
        let major = parts.next().and_then(|s| s.parse::<u32>().ok());
        let minor = parts.next().and_then(|s| s.parse::<u32>().ok());
        match (major, minor) {
            (Some(ma), Some(_)) if ma < 3 => Self::Off,
            _ => Self::Auto,
        }
    }
}

/// Byte sizes of one profile's packet for given channel and column counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sizes {
    /// Packet header.
    pub header: usize,
    /// Column header.
    pub col_header: usize,
    /// One pixel.
    pub pixel: usize,
    /// Column footer (LEGACY's status word).
    pub col_footer: usize,
    /// Packet footer.
    pub footer: usize,
    /// One column.
    pub column: usize,
    /// The whole packet.
    pub packet: usize,
}

impl Sizes {
    /// The sizes for `profile` with `h` channels and `cpp` columns per packet.
    pub fn of(profile: Profile, h: usize, cpp: usize) -> Self {
        let (header, col_header, pixel, col_footer, footer) = match profile {
            Profile::Legacy => (0, 16, 12, 4, 0),
            Profile::Rng19Rfl8Sig16Nir16 => (32, 12, 12, 0, 32),
            Profile::Rng19Rfl8Sig16Nir16Dual => (32, 12, 16, 0, 32),
            Profile::Rng15Rfl8Nir8 => (32, 12, 4, 0, 32),
        };
        let column = col_header + pixel * h + col_footer;
        Self {
            header,
            col_header,
            pixel,
            col_footer,
            footer,
            column,
            packet: header + column * cpp + footer,
        }
    }
}

/// The layout of this sensor's packets, made once from the metadata.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PacketFormat {
    /// The profile.
    pub profile: Profile,
    /// Channels.
    pub pixels_per_column: usize,
    /// Columns per packet.
    pub columns_per_packet: usize,
    /// Columns per frame.
    pub columns_per_frame: usize,
    /// The columns the sensor sends.
    pub window: ColumnWindow,
    /// Byte sizes.
    pub sizes: Sizes,
}

impl PacketFormat {
    /// The format of a data format.
    pub fn new(df: &DataFormat) -> Self {
        let h = df.pixels_per_column as usize;
        let cpp = df.columns_per_packet as usize;
        Self {
            profile: df.profile,
            pixels_per_column: h,
            columns_per_packet: cpp,
            columns_per_frame: df.columns_per_frame as usize,
            window: df.column_window,
            sizes: Sizes::of(df.profile, h, cpp),
        }
    }

    /// The error for a packet whose length is not this profile's.
    fn size_error(&self, got: usize) -> PacketError {
        let expected = self.sizes.packet;
        let other = Profile::ALL.into_iter().find(|&p| {
            p != self.profile
                && Sizes::of(p, self.pixels_per_column, self.columns_per_packet).packet == got
        });
        match other {
            Some(p) => PacketError::WrongProfile {
                got,
                profile: p.name(),
                expected,
            },
            None if got < expected => PacketError::Truncated { got, expected },
            None => PacketError::WrongSize { got, expected },
        }
    }

    /// Checks `buf`'s size, type, ids and CRC, and gives a view of its columns.
    pub fn parse<'a>(&self, buf: &'a [u8], check: &Checks) -> Result<Packet<'a>, PacketError> {
        if buf.len() != self.sizes.packet {
            return Err(self.size_error(buf.len()));
        }
        let (frame_id, crc_valid) = if self.profile == Profile::Legacy {
            (le_u16(buf, self.sizes.header + 10), None)
        } else {
            (le_u16(buf, 2), self.check_header(buf, check)?)
        };
        Ok(Packet {
            buf,
            profile: self.profile,
            sizes: self.sizes,
            pixels_per_column: self.pixels_per_column,
            columns_per_packet: self.columns_per_packet,
            frame_id,
            crc_valid,
        })
    }

    /// Checks a non-legacy header; gives whether the CRC was valid when checked.
    fn check_header(&self, buf: &[u8], check: &Checks) -> Result<Option<bool>, PacketError> {
        let ty = le_u16(buf, 0);
        if ty != 1 {
            return Err(PacketError::WrongPacketType(ty));
        }
        let init_id = le_uint(buf, 4, 3) as u32;
        if check.init_id != 0 && init_id != check.init_id {
            return Err(PacketError::WrongInitId {
                got: init_id,
                expected: check.init_id,
            });
        }
        let serial = le_uint(buf, 7, 5);
        if check.serial != 0 && serial != check.serial {
            return Err(PacketError::WrongSerial {
                got: serial,
                expected: check.serial,
            });
        }
        if check.crc == CrcCheck::Off {
            return Ok(None);
        }
        let body = buf.len() - 8;
        let got = le_uint(buf, body, 8);
        let computed = crc64_xz(&buf[..body]);
        match (got == computed, check.crc) {
            (true, _) => Ok(Some(true)),
            (false, CrcCheck::Required) => Err(PacketError::CrcMismatch { got, computed }),
            (false, _) => Ok(Some(false)),
        }
    }
}

/// What a packet is checked against.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Checks {
    /// Expected init_id (0: not checked).
    pub init_id: u32,
    /// Expected serial number (0: not checked).
    pub serial: u64,
    /// The CRC rule.
    pub crc: CrcCheck,
}

/// A packet that passed its checks.
#[derive(Debug, Clone, Copy)]
pub struct Packet<'a> {
    buf: &'a [u8],
    profile: Profile,
    sizes: Sizes,
    pixels_per_column: usize,
    columns_per_packet: usize,
    /// The frame id (LEGACY: the first column's).
    pub frame_id: u16,
    /// Whether the CRC was valid, when it was checked.
    pub crc_valid: Option<bool>,
}

impl<'a> Packet<'a> {
    /// The `i`-th column (`i < columns_per_packet`).
    pub fn column(&self, i: usize) -> Column<'a> {
        let s = &self.sizes;
        let start = s.header + i * s.column;
        let bytes = self.buf.get(start..start + s.column).unwrap_or_default();
        let raw_status = match self.profile {
            Profile::Legacy => le_u32(bytes, s.column - 4),
            _ => u32::from(le_u16(bytes, 10)),
        };
        let valid = match self.profile {
            Profile::Legacy => raw_status == u32::MAX,
            _ => raw_status & 1 == 1,
        };
        let pixels = s.col_header..s.col_header + s.pixel * self.pixels_per_column;
        Column {
            timestamp: le_uint(bytes, 0, 8),
            measurement_id: le_u16(bytes, 8),
            status: u32::from(valid),
            raw_status,
            pixels: bytes.get(pixels).unwrap_or_default(),
            pixel_size: s.pixel,
            profile: self.profile,
        }
    }

    /// The columns in packet order.
    pub fn columns(&self) -> impl Iterator<Item = Column<'a>> + '_ {
        (0..self.columns_per_packet).map(|i| self.column(i))
    }
}

/// One column of a packet.
#[derive(Debug, Clone, Copy)]
pub struct Column<'a> {
    /// Sensor timestamp, ns (in the sensor's `timestamp_mode` clock).
    pub timestamp: u64,
    /// Column index within the frame (azimuth step).
    pub measurement_id: u16,
    /// 1 when the column is valid, 0 otherwise.
    pub status: u32,
    /// The status word as sent (LEGACY: 0xFFFFFFFF valid; others: bit 0 valid).
    pub raw_status: u32,
    pixels: &'a [u8],
    pixel_size: usize,
    profile: Profile,
}

/// One pixel's fields, scaled as ouster-sdk stores them (range in mm).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Pixel {
    /// Range of the first return, mm (0: no return).
    pub range: u32,
    /// Range of the second return (dual profile only).
    pub range2: u32,
    /// Calibrated reflectivity of the first return.
    pub reflectivity: u8,
    /// Reflectivity of the second return.
    pub reflectivity2: u8,
    /// Signal photons (0 in RNG15).
    pub signal: u16,
    /// Signal of the second return.
    pub signal2: u16,
    /// Ambient near-infrared photons (RNG15: the 8-bit value × 16).
    pub near_ir: u16,
    /// Return flags of the first return.
    pub flags: u8,
    /// Return flags of the second return.
    pub flags2: u8,
    /// The RNG19 profiles' last pixel byte (ouster-sdk's WINDOW).
    pub window: u8,
}

impl Column<'_> {
    /// Whether the sensor marked the column valid.
    pub fn is_valid(&self) -> bool {
        self.status & 1 == 1
    }

    fn px(&self, row: usize) -> &[u8] {
        let start = row * self.pixel_size;
        self.pixels
            .get(start..start + self.pixel_size)
            .unwrap_or_default()
    }

    /// The first return's range (mm) and reflectivity of channel `row`: the two fields
    /// the reflector filter reads, without decoding the rest.
    #[inline(always)]
    pub fn range_reflectivity(&self, row: usize) -> (u32, u8) {
        let p = self.px(row);
        match self.profile {
            Profile::Legacy => (le_u32(p, 0) & 0x000f_ffff, byte(p, 4)),
            Profile::Rng19Rfl8Sig16Nir16 => (le_u32(p, 0) & 0x0007_ffff, byte(p, 4)),
            Profile::Rng19Rfl8Sig16Nir16Dual => (le_u32(p, 0) & 0x0007_ffff, byte(p, 3)),
            Profile::Rng15Rfl8Nir8 => (u32::from(le_u16(p, 0) & 0x7fff) << 3, byte(p, 2)),
        }
    }

    /// Calls `f(row, range_mm)` for each channel whose first-return reflectivity is at
    /// least `min_reflectivity`, and gives how many channels were below it: the live
    /// filter's pass, one byte read per dim pixel.
    #[inline]
    pub fn bright_returns(&self, min_reflectivity: u16, f: impl FnMut(usize, u32)) -> u32 {
        let px = self.pixels;
        match self.profile {
            Profile::Legacy => {
                bright::<12, 4>(px, min_reflectivity, f, |p| le_u32(p, 0) & 0x000f_ffff)
            }
            Profile::Rng19Rfl8Sig16Nir16 => {
                bright::<12, 4>(px, min_reflectivity, f, |p| le_u32(p, 0) & 0x0007_ffff)
            }
            Profile::Rng19Rfl8Sig16Nir16Dual => {
                bright::<16, 3>(px, min_reflectivity, f, |p| le_u32(p, 0) & 0x0007_ffff)
            }
            Profile::Rng15Rfl8Nir8 => bright::<4, 2>(px, min_reflectivity, f, |p| {
                u32::from(le_u16(p, 0) & 0x7fff) << 3
            }),
        }
    }

    /// Every field of channel `row`.
    pub fn pixel(&self, row: usize) -> Pixel {
        let p = self.px(row);
        match self.profile {
            Profile::Legacy => Pixel {
                range: le_u32(p, 0) & 0x000f_ffff,
                flags: byte(p, 3) >> 4,
                reflectivity: byte(p, 4),
                signal: le_u16(p, 6),
                near_ir: le_u16(p, 8),
                ..Pixel::default()
            },
            Profile::Rng19Rfl8Sig16Nir16 => Pixel {
                range: le_u32(p, 0) & 0x0007_ffff,
                flags: byte(p, 2) >> 3,
                reflectivity: byte(p, 4),
                signal: le_u16(p, 6),
                near_ir: le_u16(p, 8),
                window: byte(p, 11),
                ..Pixel::default()
            },
            Profile::Rng19Rfl8Sig16Nir16Dual => Pixel {
                range: le_u32(p, 0) & 0x0007_ffff,
                flags: byte(p, 2) >> 3,
                reflectivity: byte(p, 3),
                range2: le_u32(p, 4) & 0x0007_ffff,
                flags2: byte(p, 6) >> 3,
                reflectivity2: byte(p, 7),
                signal: le_u16(p, 8),
                signal2: le_u16(p, 10),
                near_ir: le_u16(p, 12),
                window: byte(p, 15),
            },
            Profile::Rng15Rfl8Nir8 => Pixel {
                range: u32::from(le_u16(p, 0) & 0x7fff) << 3,
                flags: byte(p, 1) >> 7,
                reflectivity: byte(p, 2),
                near_ir: u16::from(byte(p, 3)) << 4,
                ..Pixel::default()
            },
        }
    }
}

/// The bright-pixel pass for pixels of `PIX` bytes with reflectivity at `REFL`.
#[inline(always)]
fn bright<const PIX: usize, const REFL: usize>(
    pixels: &[u8],
    min: u16,
    mut f: impl FnMut(usize, u32),
    range: impl Fn(&[u8]) -> u32,
) -> u32 {
    const { assert!(REFL < PIX) };
    let mut dim = 0;
    for (u, p) in pixels.chunks_exact(PIX).enumerate() {
        if u16::from(p[REFL]) < min {
            dim += 1;
        } else {
            f(u, range(p));
        }
    }
    dim
}

#[inline(always)]
fn byte(b: &[u8], at: usize) -> u8 {
    b.get(at).copied().unwrap_or(0)
}

#[inline(always)]
fn le_u16(b: &[u8], at: usize) -> u16 {
    match b.get(at..at + 2) {
        Some(s) => u16::from_le_bytes([s[0], s[1]]),
        None => 0,
    }
}

#[inline(always)]
fn le_u32(b: &[u8], at: usize) -> u32 {
    match b.get(at..at + 4) {
        Some(s) => u32::from_le_bytes([s[0], s[1], s[2], s[3]]),
        None => 0,
    }
}

/// Little-endian unsigned integer of `n ≤ 8` bytes at `at` (0 past the end).
fn le_uint(b: &[u8], at: usize, n: usize) -> u64 {
    b.get(at..at + n).map_or(0, |s| {
        s.iter()
            .rev()
            .fold(0u64, |acc, &x| (acc << 8) | u64::from(x))
    })
}

/// CRC-64/XZ (ECMA-182 polynomial, reflected, init and final xor all ones), the
/// footer check of Ouster packets; carry-less multiplication where the CPU has it.
pub fn crc64_xz(data: &[u8]) -> u64 {
    let mut d = crc64fast::Digest::new();
    d.write(data);
    d.sum64()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc64_xz_check_value() {
        // The catalogue's check value for "123456789".
        assert_eq!(crc64_xz(b"123456789"), 0x995D_C9BB_DF19_39FA);
    }

    #[test]
    fn sizes_match_the_sdk() {
        // ouster-sdk 1.0.1's lidar_packet_size for the real captures' formats.
        assert_eq!(Sizes::of(Profile::Legacy, 32, 16).packet, 6464);
        assert_eq!(
            Sizes::of(Profile::Rng19Rfl8Sig16Nir16, 128, 16).packet,
            24832
        );
        assert_eq!(
            Sizes::of(Profile::Rng19Rfl8Sig16Nir16Dual, 32, 16).packet,
            8448
        );
        assert_eq!(Sizes::of(Profile::Rng15Rfl8Nir8, 128, 16).packet, 8448);
    }

    #[test]
    fn firmware_decides_the_crc() {
        let p = Profile::Rng15Rfl8Nir8;
        assert_eq!(CrcCheck::for_firmware(p, "v2.3.0"), CrcCheck::Off);
        assert_eq!(CrcCheck::for_firmware(p, "v3.1.0"), CrcCheck::Auto);
        assert_eq!(CrcCheck::for_firmware(p, "035522cb"), CrcCheck::Auto);
        assert_eq!(
            CrcCheck::for_firmware(Profile::Legacy, "v3.1.0"),
            CrcCheck::Off
        );
    }
}
