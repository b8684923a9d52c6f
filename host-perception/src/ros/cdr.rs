//! ROS 2 CDR (XCDR1, plain CDR) reading and writing.
//!
//! A serialised ROS 2 message starts with a 4-byte encapsulation header: `00 01 00 00`
//! for little-endian CDR, `00 00 00 00` for big-endian. Primitives are aligned to their
//! own size (1, 2, 4 or 8 bytes), counted from the byte after that header. Strings are a
//! `u32` length that includes a terminating NUL, the bytes, then the NUL. Sequences are
//! a `u32` element count followed by the elements; fixed arrays have no count.

use thiserror::Error;

/// Length of the encapsulation header in front of every CDR message.
pub const ENCAPSULATION_LEN: usize = 4;

/// Why a CDR buffer could not be decoded; offsets are from the start of the message
/// (encapsulation header included) and `field` names the message field being read.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum CdrError {
    /// The buffer is shorter than the 4-byte encapsulation header.
    #[error("CDR message of {len} bytes is shorter than its 4-byte encapsulation header")]
    NoHeader {
        /// Length of the buffer.
        len: usize,
    },
    /// The encapsulation identifier is not plain CDR (big- or little-endian).
    #[error("unsupported CDR encapsulation {id:#06x} (only CDR_BE 0x0000 and CDR_LE 0x0001)")]
    Encapsulation {
        /// The 16-bit representation identifier found.
        id: u16,
    },
    /// The message ended inside a field.
    #[error(
        "CDR message ends inside field `{field}`: needs {need} bytes at offset {offset}, has {len}"
    )]
    Truncated {
        /// The field being read.
        field: &'static str,
        /// Where the field starts.
        offset: usize,
        /// Bytes the field needs.
        need: usize,
        /// Total message length.
        len: usize,
    },
    /// A string field is not NUL-terminated or not UTF-8.
    #[error("CDR string `{field}` at offset {offset} is not a NUL-terminated UTF-8 string")]
    BadString {
        /// The field being read.
        field: &'static str,
        /// Where the string's length prefix starts.
        offset: usize,
    },
    /// A bool was neither 0 nor 1.
    #[error("CDR bool `{field}` at offset {offset} has value {value}")]
    BadBool {
        /// The field being read.
        field: &'static str,
        /// Where the bool is.
        offset: usize,
        /// The byte found.
        value: u8,
    },
}

/// A cursor over one CDR message, honouring its byte order and alignment rules.
#[derive(Debug, Clone)]
pub struct CdrReader<'a> {
    buf: &'a [u8],
    pos: usize,
    little: bool,
}

macro_rules! read_prim {
    ($name:ident, $t:ty, $n:expr) => {
        #[doc = concat!("Reads an aligned `", stringify!($t), "` named `field`.")]
        pub fn $name(&mut self, field: &'static str) -> Result<$t, CdrError> {
            self.align($n);
            let b = self.take($n, field)?;
            let mut a = [0u8; $n];
            a.copy_from_slice(b);
            Ok(if self.little {
                <$t>::from_le_bytes(a)
            } else {
                <$t>::from_be_bytes(a)
            })
        }
    };
}

impl<'a> CdrReader<'a> {
    /// Opens a message: checks the encapsulation header and picks the byte order.
    pub fn new(buf: &'a [u8]) -> Result<Self, CdrError> {
        if buf.len() < ENCAPSULATION_LEN {
            return Err(CdrError::NoHeader { len: buf.len() });
        }
        let id = u16::from_be_bytes([buf[0], buf[1]]);
        let little = match id {
            0x0000 => false,
            0x0001 => true,
            _ => return Err(CdrError::Encapsulation { id }),
        };
        Ok(Self {
            buf,
            pos: ENCAPSULATION_LEN,
            little,
        })
    }

    /// Whether the message body is little-endian.
    pub fn is_little_endian(&self) -> bool {
        self.little
    }

    /// The current offset from the start of the message.
    pub fn position(&self) -> usize {
        self.pos
    }

    /// Bytes left after the cursor.
    pub fn remaining(&self) -> usize {
        self.buf.len().saturating_sub(self.pos)
    }

    fn align(&mut self, n: usize) {
        let rel = self.pos - ENCAPSULATION_LEN;
        let pad = (n - rel % n) % n;
        // Alignment past the end is caught by the next `take`.
        self.pos += pad;
    }

    fn take(&mut self, n: usize, field: &'static str) -> Result<&'a [u8], CdrError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.buf.len());
        match end {
            Some(end) => {
                let s = &self.buf[self.pos..end];
                self.pos = end;
                Ok(s)
            }
            None => Err(CdrError::Truncated {
                field,
                offset: self.pos,
                need: n,
                len: self.buf.len(),
            }),
        }
    }

    /// Reads a `u8` named `field`.
    pub fn u8(&mut self, field: &'static str) -> Result<u8, CdrError> {
        Ok(self.take(1, field)?[0])
    }

    /// Reads a `bool` named `field` (0 or 1; anything else is an error).
    pub fn bool(&mut self, field: &'static str) -> Result<bool, CdrError> {
        let offset = self.pos;
        match self.u8(field)? {
            0 => Ok(false),
            1 => Ok(true),
            value => Err(CdrError::BadBool {
                field,
                offset,
                value,
            }),
        }
    }

    read_prim!(u16, u16, 2);
    read_prim!(u32, u32, 4);
    read_prim!(i32, i32, 4);
    read_prim!(u64, u64, 8);
    read_prim!(f32, f32, 4);
    read_prim!(f64, f64, 8);

    /// Reads a string named `field` (length with NUL, bytes, NUL).
    pub fn string(&mut self, field: &'static str) -> Result<String, CdrError> {
        let offset = self.pos;
        let len = self.u32(field)? as usize;
        let bytes = self.take(len, field)?;
        let bad = CdrError::BadString { field, offset };
        let Some((&0, body)) = bytes.split_last() else {
            // A zero length (no NUL at all) is tolerated as the empty string.
            return if len == 0 {
                Ok(String::new())
            } else {
                Err(bad)
            };
        };
        std::str::from_utf8(body)
            .map(str::to_owned)
            .map_err(|_| bad)
    }

    /// Reads the element count of a sequence named `field`.
    pub fn sequence_len(&mut self, field: &'static str) -> Result<usize, CdrError> {
        Ok(self.u32(field)? as usize)
    }

    /// Reads a `uint8[]` sequence named `field`, borrowing its bytes.
    pub fn bytes(&mut self, field: &'static str) -> Result<&'a [u8], CdrError> {
        let n = self.sequence_len(field)?;
        self.take(n, field)
    }

    /// Reads a fixed array of `N` `f64` named `field`.
    pub fn f64_array<const N: usize>(&mut self, field: &'static str) -> Result<[f64; N], CdrError> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f64(field)?;
        }
        Ok(out)
    }
}

/// Builds one CDR message (little-endian unless asked otherwise).
#[derive(Debug, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
    little: bool,
}

impl Default for CdrWriter {
    fn default() -> Self {
        Self::new()
    }
}

macro_rules! write_prim {
    ($name:ident, $t:ty, $n:expr) => {
        #[doc = concat!("Writes an aligned `", stringify!($t), "`.")]
        pub fn $name(&mut self, v: $t) {
            self.align($n);
            if self.little {
                self.buf.extend_from_slice(&v.to_le_bytes());
            } else {
                self.buf.extend_from_slice(&v.to_be_bytes());
            }
        }
    };
}

impl CdrWriter {
    /// A little-endian message (`CDR_LE`), as ROS 2 on x86 and ARM writes.
    pub fn new() -> Self {
        Self::with_byte_order(true)
    }

    /// A message in the given byte order (`little = false` for `CDR_BE`).
    pub fn with_byte_order(little: bool) -> Self {
        let mut buf = Vec::with_capacity(256);
        buf.extend_from_slice(&[0, u8::from(little), 0, 0]);
        Self { buf, little }
    }

    /// Reserves room for `n` more bytes (for large payloads).
    pub fn reserve(&mut self, n: usize) {
        self.buf.reserve(n);
    }

    fn align(&mut self, n: usize) {
        let rel = self.buf.len() - ENCAPSULATION_LEN;
        let pad = (n - rel % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    /// Writes a `u8`.
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    /// Writes a `bool` as one byte.
    pub fn bool(&mut self, v: bool) {
        self.buf.push(u8::from(v));
    }

    write_prim!(u16, u16, 2);
    write_prim!(u32, u32, 4);
    write_prim!(i32, i32, 4);
    write_prim!(u64, u64, 8);
    write_prim!(f32, f32, 4);
    write_prim!(f64, f64, 8);

    /// Writes a string (length with NUL, bytes, NUL).
    pub fn string(&mut self, s: &str) {
        self.sequence_len(s.len() + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    /// Writes a sequence's element count (saturating at `u32::MAX`).
    pub fn sequence_len(&mut self, n: usize) {
        self.u32(u32::try_from(n).unwrap_or(u32::MAX));
    }

    /// Writes a `uint8[]` sequence.
    pub fn bytes(&mut self, b: &[u8]) {
        self.sequence_len(b.len());
        self.buf.extend_from_slice(b);
    }

    /// Writes a fixed array of `f64`.
    pub fn f64_array(&mut self, v: &[f64]) {
        for &x in v {
            self.f64(x);
        }
    }

    /// The finished message, encapsulation header included.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn alignment_is_relative_to_the_body() {
        let mut w = CdrWriter::new();
        w.u8(7);
        w.f64(1.5);
        w.string("ab");
        w.u16(3);
        let b = w.finish();
        // header 4, u8 at 4, pad to 8 bytes after the header (offset 12), f64 at 12..20.
        assert_eq!(&b[..5], &[0, 1, 0, 0, 7]);
        assert_eq!(&b[12..20], &1.5f64.to_le_bytes());
        let mut r = CdrReader::new(&b).unwrap();
        assert_eq!(r.u8("a").unwrap(), 7);
        assert_eq!(r.f64("b").unwrap(), 1.5);
        assert_eq!(r.string("c").unwrap(), "ab");
        assert_eq!(r.u16("d").unwrap(), 3);
        assert_eq!(r.remaining(), 0);
    }

    #[test]
    fn big_endian_round_trip() {
        let mut w = CdrWriter::with_byte_order(false);
        w.u32(0x0102_0304);
        w.u64(9);
        let b = w.finish();
        assert_eq!(&b[..8], &[0, 0, 0, 0, 1, 2, 3, 4]);
        let mut r = CdrReader::new(&b).unwrap();
        assert!(!r.is_little_endian());
        assert_eq!(r.u32("x").unwrap(), 0x0102_0304);
        assert_eq!(r.u64("y").unwrap(), 9);
    }

    #[test]
    fn truncation_names_field_and_offset() {
        let mut w = CdrWriter::new();
        w.u32(100);
        let b = w.finish();
        let mut r = CdrReader::new(&b).unwrap();
        assert_eq!(
            r.bytes("data"),
            Err(CdrError::Truncated {
                field: "data",
                offset: 8,
                need: 100,
                len: 8
            })
        );
        assert_eq!(
            CdrReader::new(&[0, 1]).err(),
            Some(CdrError::NoHeader { len: 2 })
        );
        assert_eq!(
            CdrReader::new(&[0, 7, 0, 0]).err(),
            Some(CdrError::Encapsulation { id: 7 })
        );
    }

    #[test]
    fn bad_strings_and_bools() {
        let mut w = CdrWriter::new();
        w.u32(2);
        w.u8(b'a');
        w.u8(b'b');
        let b = w.finish();
        assert!(matches!(
            CdrReader::new(&b).unwrap().string("frame_id"),
            Err(CdrError::BadString {
                field: "frame_id",
                offset: 4
            })
        ));
        let b = [0, 1, 0, 0, 2];
        assert!(matches!(
            CdrReader::new(&b).unwrap().bool("is_dense"),
            Err(CdrError::BadBool { value: 2, .. })
        ));
    }
}
