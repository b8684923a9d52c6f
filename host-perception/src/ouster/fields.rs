//! The full frame: every field of every pixel, in ouster-sdk's staggered layout
//! (row-major `pixels_per_column × columns_per_frame`, column = measurement id), for
//! recording, display and exact comparison with ouster-sdk.

use super::frame::FrameSink;
use super::metadata::Profile;
use super::packet::{Column, PacketFormat};

/// One pixel field of a [`Frame`], by ouster-sdk's name.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Field {
    /// First return range, mm (u32).
    Range,
    /// Second return range, mm (u32, dual profile).
    Range2,
    /// First return reflectivity (u8).
    Reflectivity,
    /// Second return reflectivity (u8, dual profile).
    Reflectivity2,
    /// First return signal (u16; not in RNG15).
    Signal,
    /// Second return signal (u16, dual profile).
    Signal2,
    /// Near-infrared ambient (u16).
    NearIr,
    /// First return flags (u8).
    Flags,
    /// Second return flags (u8, dual profile).
    Flags2,
    /// The RNG19 profiles' last pixel byte (u8), which firmware 3.x fills and ouster-sdk
    /// calls WINDOW.
    Window,
}

impl Field {
    /// ouster-sdk's field name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Range => "RANGE",
            Self::Range2 => "RANGE2",
            Self::Reflectivity => "REFLECTIVITY",
            Self::Reflectivity2 => "REFLECTIVITY2",
            Self::Signal => "SIGNAL",
            Self::Signal2 => "SIGNAL2",
            Self::NearIr => "NEAR_IR",
            Self::Flags => "FLAGS",
            Self::Flags2 => "FLAGS2",
            Self::Window => "WINDOW",
        }
    }

    /// The fields a profile carries.
    pub fn of(profile: Profile) -> &'static [Field] {
        use Field::*;
        match profile {
            Profile::Legacy => &[Range, Reflectivity, Signal, NearIr, Flags],
            Profile::Rng19Rfl8Sig16Nir16 => &[Range, Reflectivity, Signal, NearIr, Flags, Window],
            Profile::Rng19Rfl8Sig16Nir16Dual => &[
                Range,
                Range2,
                Reflectivity,
                Reflectivity2,
                Signal,
                Signal2,
                NearIr,
                Flags,
                Flags2,
                Window,
            ],
            Profile::Rng15Rfl8Nir8 => &[Range, Reflectivity, NearIr, Flags],
        }
    }
}

/// Every field of one frame. Columns that did not arrive (or were invalid) hold zeros
/// in every field and header, as in ouster-sdk.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Frame {
    /// Frame id.
    pub frame_id: u16,
    /// The profile the fields came from.
    pub profile: Option<Profile>,
    /// Channels (rows).
    pub height: usize,
    /// Columns.
    pub width: usize,
    /// Column timestamps, ns.
    pub timestamp: Vec<u64>,
    /// Column measurement ids (0 where the column is missing).
    pub measurement_id: Vec<u16>,
    /// Column status words as sent (0 where missing).
    pub status: Vec<u32>,
    /// First return range, mm.
    pub range: Vec<u32>,
    /// Second return range, mm (empty unless dual).
    pub range2: Vec<u32>,
    /// First return reflectivity.
    pub reflectivity: Vec<u8>,
    /// Second return reflectivity (empty unless dual).
    pub reflectivity2: Vec<u8>,
    /// First return signal (empty in RNG15).
    pub signal: Vec<u16>,
    /// Second return signal (empty unless dual).
    pub signal2: Vec<u16>,
    /// Near-infrared.
    pub near_ir: Vec<u16>,
    /// First return flags.
    pub flags: Vec<u8>,
    /// Second return flags (empty unless dual).
    pub flags2: Vec<u8>,
    /// The WINDOW byte (empty unless an RNG19 profile).
    pub window: Vec<u8>,
}

impl Frame {
    /// An empty frame sized for `format`.
    pub fn new(format: &PacketFormat) -> Self {
        let (h, w) = (format.pixels_per_column, format.columns_per_frame);
        let n = h * w;
        let has = |f: Field| Field::of(format.profile).contains(&f);
        let sized = |f: Field| if has(f) { n } else { 0 };
        Self {
            frame_id: 0,
            profile: Some(format.profile),
            height: h,
            width: w,
            timestamp: vec![0; w],
            measurement_id: vec![0; w],
            status: vec![0; w],
            range: vec![0; n],
            range2: vec![0; sized(Field::Range2)],
            reflectivity: vec![0; n],
            reflectivity2: vec![0; sized(Field::Reflectivity2)],
            signal: vec![0; sized(Field::Signal)],
            signal2: vec![0; sized(Field::Signal2)],
            near_ir: vec![0; n],
            flags: vec![0; n],
            flags2: vec![0; sized(Field::Flags2)],
            window: vec![0; sized(Field::Window)],
        }
    }

    /// A field's bytes in ouster-sdk's layout and dtype (little-endian), as its
    /// `FieldDigest` hashes them.
    pub fn field_bytes(&self, f: Field) -> Vec<u8> {
        fn le<T: Copy, const N: usize>(v: &[T], b: impl Fn(T) -> [u8; N]) -> Vec<u8> {
            v.iter().flat_map(|&x| b(x)).collect()
        }
        match f {
            Field::Range => le(&self.range, u32::to_le_bytes),
            Field::Range2 => le(&self.range2, u32::to_le_bytes),
            Field::Reflectivity => self.reflectivity.clone(),
            Field::Reflectivity2 => self.reflectivity2.clone(),
            Field::Signal => le(&self.signal, u16::to_le_bytes),
            Field::Signal2 => le(&self.signal2, u16::to_le_bytes),
            Field::NearIr => le(&self.near_ir, u16::to_le_bytes),
            Field::Flags => self.flags.clone(),
            Field::Flags2 => self.flags2.clone(),
            Field::Window => self.window.clone(),
        }
    }

    /// The destaggered column of `(row, col)`'s pixel, as ouster-ros publishes it:
    /// destaggered column `v` of row `u` holds staggered column `v - shift[u]`.
    pub fn staggered_column(col: usize, shift: i32, width: usize) -> usize {
        let w = width as i64;
        (col as i64 - i64::from(shift)).rem_euclid(w.max(1)) as usize
    }
}

fn clear<T: Default + Copy>(v: &mut [T]) {
    v.fill(T::default());
}

impl FrameSink for Frame {
    fn start(&mut self, frame_id: u16) {
        self.frame_id = frame_id;
        clear(&mut self.timestamp);
        clear(&mut self.measurement_id);
        clear(&mut self.status);
        clear(&mut self.range);
        clear(&mut self.range2);
        clear(&mut self.reflectivity);
        clear(&mut self.reflectivity2);
        clear(&mut self.signal);
        clear(&mut self.signal2);
        clear(&mut self.near_ir);
        clear(&mut self.flags);
        clear(&mut self.flags2);
        clear(&mut self.window);
    }

    fn column(&mut self, col: &Column<'_>) {
        let v = usize::from(col.measurement_id);
        if v >= self.width {
            return;
        }
        self.timestamp[v] = col.timestamp;
        self.measurement_id[v] = col.measurement_id;
        self.status[v] = col.raw_status;
        let dual = !self.range2.is_empty();
        let has_signal = !self.signal.is_empty();
        let has_window = !self.window.is_empty();
        for u in 0..self.height {
            let p = col.pixel(u);
            let i = u * self.width + v;
            self.range[i] = p.range;
            self.reflectivity[i] = p.reflectivity;
            self.near_ir[i] = p.near_ir;
            self.flags[i] = p.flags;
            if has_signal {
                self.signal[i] = p.signal;
            }
            if has_window {
                self.window[i] = p.window;
            }
            if dual {
                self.range2[i] = p.range2;
                self.reflectivity2[i] = p.reflectivity2;
                self.signal2[i] = p.signal2;
                self.flags2[i] = p.flags2;
            }
        }
    }
}
