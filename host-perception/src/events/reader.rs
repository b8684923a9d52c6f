//! Reading a recording from any [`Read`] in fixed-size chunks: a file larger than memory
//! decodes in constant memory.

use std::io::{ErrorKind, Read};
use std::path::Path;

use super::header::{self, Header, MAX_HEADER_BYTES};
use super::{AnyDecoder, DecodeStats, Error, EventSink, Format, Geometry};

/// Bytes read per chunk unless told otherwise.
pub const DEFAULT_CHUNK: usize = 1 << 20;

/// A recording being decoded: its header, and a decoder fed chunk by chunk.
#[derive(Debug)]
pub struct EventReader<R> {
    inner: R,
    header: Header,
    decoder: AnyDecoder,
    buf: Vec<u8>,
    /// Bytes read past the header while looking for its end, not yet decoded.
    pending: Vec<u8>,
    /// Bytes read from `inner` so far.
    read: u64,
    done: bool,
}

impl EventReader<std::fs::File> {
    /// Opens a `.raw` (EVT 3.0 or 2.0, named by its header) or `.dat` file.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, Error> {
        let path = path.as_ref();
        let f = std::fs::File::open(path).map_err(|source| Error::Io { offset: 0, source })?;
        let dat = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("dat"));
        Self::with_format(f, dat.then_some(Format::Dat), None)
    }
}

impl<R: Read> EventReader<R> {
    /// Reads the header of a stream whose format the header names (`% evt`, `% format`,
    /// or DAT's `% Version`/`% Width`/`% Height`).
    pub fn new(inner: R) -> Result<Self, Error> {
        Self::with_format(inner, None, None)
    }

    /// Reads the header; `format` and `geometry`, when given, are used where the header
    /// names none (a header that names another format is an error).
    pub fn with_format(
        mut inner: R,
        format: Option<Format>,
        geometry: Option<Geometry>,
    ) -> Result<Self, Error> {
        let mut head = Vec::new();
        let mut read = 0u64;
        let hlen = loop {
            if let Some(n) = header::header_len(&head) {
                break n;
            }
            if head.len() >= MAX_HEADER_BYTES {
                return Err(Error::Header {
                    offset: 0,
                    reason: format!("no end of header in the first {MAX_HEADER_BYTES} bytes"),
                });
            }
            let mut chunk = [0u8; 4096];
            let n = read_some(&mut inner, &mut chunk, read)?;
            if n == 0 {
                // End of stream inside (or right after) the header.
                break head.len();
            }
            head.extend_from_slice(&chunk[..n]);
            read += n as u64;
        };
        let mut h = header::parse(&head[..hlen])?;
        h.len = hlen;
        let looks_dat =
            h.get("Version").is_some() || h.get("Width").is_some() || h.get("Height").is_some();
        let fmt = match (h.format, format) {
            (Some(a), Some(b)) if a != b => {
                return Err(Error::Header {
                    offset: 0,
                    reason: format!("header says {a}, caller says {b}"),
                });
            }
            (Some(a), _) => a,
            (None, Some(b)) => b,
            (None, None) if looks_dat => Format::Dat,
            (None, None) => {
                return Err(Error::Header {
                    offset: 0,
                    reason: "the header names no format (no `% evt` or `% format` line)".into(),
                });
            }
        };
        let geom = match (h.geometry, geometry) {
            (Some(g), _) | (None, Some(g)) => g,
            (None, None) => h.geometry_or_default(fmt),
        };
        if !geom.is_valid() {
            return Err(Error::Header {
                offset: 0,
                reason: format!("geometry {}x{} is not usable", geom.width, geom.height),
            });
        }
        let pending = head[hlen..].to_vec();
        Ok(Self {
            inner,
            decoder: AnyDecoder::new(fmt, geom, hlen as u64),
            header: h,
            buf: vec![0; DEFAULT_CHUNK],
            pending,
            read,
            done: false,
        })
    }

    /// Sets the chunk size (bytes read per [`EventReader::read_chunk`]).
    pub fn set_chunk_size(&mut self, bytes: usize) {
        self.buf.resize(bytes.max(1), 0);
    }

    /// The parsed header.
    pub fn header(&self) -> &Header {
        &self.header
    }

    /// The format being decoded.
    pub fn format(&self) -> Format {
        self.decoder.format()
    }

    /// The sensor geometry events are checked against.
    pub fn geometry(&self) -> Geometry {
        self.decoder.geometry()
    }

    /// What has been decoded and skipped so far.
    pub fn stats(&self) -> DecodeStats {
        self.decoder.stats()
    }

    /// Reads and decodes one chunk into `sink`. Returns `false` once the stream has ended
    /// (and ended on a word boundary).
    pub fn read_chunk<S: EventSink>(&mut self, sink: &mut S) -> Result<bool, Error> {
        if self.done {
            return Ok(false);
        }
        if !self.pending.is_empty() {
            let p = std::mem::take(&mut self.pending);
            self.decoder.decode(&p, sink)?;
            return Ok(true);
        }
        let n = read_some(&mut self.inner, &mut self.buf, self.read)?;
        if n == 0 {
            self.done = true;
            self.decoder.finish()?;
            return Ok(false);
        }
        self.read += n as u64;
        self.decoder.decode(&self.buf[..n], sink)?;
        Ok(true)
    }

    /// Decodes the rest of the stream into `sink`.
    pub fn read_all<S: EventSink>(&mut self, sink: &mut S) -> Result<DecodeStats, Error> {
        while self.read_chunk(sink)? {}
        Ok(self.stats())
    }
}

fn read_some<R: Read>(r: &mut R, buf: &mut [u8], offset: u64) -> Result<usize, Error> {
    loop {
        match r.read(buf) {
            Ok(n) => return Ok(n),
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(source) => return Err(Error::Io { offset, source }),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;
    use crate::events::{Event, evt3};

    #[test]
    fn small_chunks_and_header() {
        let ev: Vec<Event> = (0..1000u64)
            .map(|i| Event {
                t: 10 + i * 37,
                x: (i % 640) as u16,
                y: (i % 480) as u16,
                p: (i % 2) as u8,
            })
            .collect();
        let mut bytes = evt3::Encoder::header(Geometry::GEN3);
        bytes.extend(evt3::encode(&ev).unwrap());
        for chunk in [1, 3, 4096] {
            let mut r = EventReader::new(&bytes[..]).unwrap();
            r.set_chunk_size(chunk);
            assert_eq!(r.format(), Format::Evt3);
            assert_eq!(r.geometry(), Geometry::GEN3);
            let mut out = Vec::new();
            r.read_all(&mut out).unwrap();
            assert_eq!(out, ev);
        }
        // Truncated last word: the events before it are kept, the error names the offset.
        let mut r = EventReader::new(&bytes[..bytes.len() - 1]).unwrap();
        let mut out = Vec::new();
        let e = r.read_all(&mut out).unwrap_err();
        assert!(matches!(e, Error::Decode(d) if d.offset == bytes.len() as u64 - 2));
        assert!(!out.is_empty());
    }

    #[test]
    fn a_header_that_lies_about_the_geometry_is_caught_at_the_first_event_outside() {
        let ev: Vec<Event> = (0..100u64)
            .map(|i| Event {
                t: 100 + i,
                x: (i * 9) as u16,
                y: 7,
                p: 1,
            })
            .collect();
        let mut bytes = evt3::Encoder::header(Geometry::GENX320);
        let hlen = bytes.len() as u64;
        bytes.extend(evt3::encode(&ev).unwrap());
        let mut r = EventReader::new(&bytes[..]).unwrap();
        assert_eq!(r.geometry(), Geometry::GENX320);
        let mut out = Vec::new();
        let e = r.read_all(&mut out).unwrap_err();
        let Error::Decode(d) = e else { panic!("{e:?}") };
        assert_eq!(
            d.kind,
            crate::events::DecodeErrorKind::OutOfGeometry {
                x: 324,
                y: 7,
                width: 320,
                height: 320
            }
        );
        assert!(d.offset > hlen);
        assert_eq!(out, ev[..36]);
    }

    #[test]
    fn headerless_needs_a_format() {
        assert!(EventReader::new(&[0u8, 0x80][..]).is_err());
        let r =
            EventReader::with_format(&[0u8, 0x80][..], Some(Format::Evt3), Some(Geometry::IMX636))
                .unwrap();
        assert_eq!(r.header().len, 0);
    }
}
