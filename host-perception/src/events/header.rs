//! The text header of Prophesee `.raw` and `.dat` files: lines `% key value\n`.
//!
//! Recognised keys: `evt` (`2.0`, `3.0`), `format` (`EVT3;height=720;width=1280`),
//! `geometry` (`1280x720`), `Width`/`Height`/`Version` (DAT), `plugin_name` and
//! `sensor_generation` (to guess the geometry of files that give none).

use super::{Error, Format, Geometry};

/// Longest header accepted (bytes); real headers are a few hundred bytes.
pub const MAX_HEADER_BYTES: usize = 64 * 1024;

/// The parsed header of a recording.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Header {
    /// Encoding named by the header, if any.
    pub format: Option<Format>,
    /// Geometry named by the header, if any (`geometry`, `format`'s `width`/`height`, DAT's
    /// `Width`/`Height`).
    pub geometry: Option<Geometry>,
    /// Every `key value` pair, in file order.
    pub fields: Vec<(String, String)>,
    /// Length of the header in bytes (where the binary data starts).
    pub len: usize,
}

impl Header {
    /// The value of the first field named `key` (ASCII case-insensitive).
    pub fn get(&self, key: &str) -> Option<&str> {
        self.fields
            .iter()
            .find(|(k, _)| k.eq_ignore_ascii_case(key))
            .map(|(_, v)| v.as_str())
    }

    /// The geometry to decode with: the header's, else a guess from the plugin or sensor
    /// name, else the format's usual sensor (EVT 3.0: 1280x720 IMX636; EVT 2.0 and DAT:
    /// 640x480 Gen3).
    pub fn geometry_or_default(&self, format: Format) -> Geometry {
        if let Some(g) = self.geometry {
            return g;
        }
        let plugin = self.get("plugin_name").unwrap_or("").to_ascii_lowercase();
        if plugin.contains("imx636") || plugin.contains("gen4") || plugin.contains("gen41") {
            return Geometry::IMX636;
        }
        if plugin.contains("genx320") {
            return Geometry::GENX320;
        }
        if plugin.contains("gen3") {
            return Geometry::GEN3;
        }
        match format {
            Format::Evt3 => Geometry::IMX636,
            Format::Evt2 | Format::Dat => Geometry::GEN3,
        }
    }
}

fn bad(offset: usize, reason: impl Into<String>) -> Error {
    Error::Header {
        offset: offset as u64,
        reason: reason.into(),
    }
}

fn parse_dim(s: &str, what: &str, offset: usize) -> Result<u16, Error> {
    let v: u32 = s
        .trim()
        .parse()
        .map_err(|_| bad(offset, format!("{what} {s:?} is not a number")))?;
    if v == 0 || v > Geometry::MAX_SIDE as u32 {
        return Err(bad(
            offset,
            format!("{what} {v} outside 1..={}", Geometry::MAX_SIDE),
        ));
    }
    Ok(v as u16)
}

/// Finds where the header ends: the offset of the first byte of the first line that does
/// not start with `%`, or just after a `% end` line. `None` when `bytes` ends inside the
/// header (read more).
pub fn header_len(bytes: &[u8]) -> Option<usize> {
    let mut pos = 0;
    while pos < bytes.len() {
        if bytes[pos] != b'%' {
            return Some(pos);
        }
        let nl = bytes[pos..].iter().position(|&b| b == b'\n')?;
        let line = &bytes[pos..pos + nl];
        pos += nl + 1;
        if line.trim_ascii_end() == b"% end" {
            return Some(pos);
        }
    }
    None
}

/// Why a `%` line holding binary data is refused: it is no header, and guessing would
/// decode from the wrong byte.
const NOT_TEXT: &str = "a '%' header line holding binary data: a recording without a text \
header whose first byte happens to be 0x25 ('%') cannot be told from a header; Prophesee \
recordings start with one (`% evt 3.0` … `% end`): add it";

/// A header line is text: UTF-8 without control characters other than tab and CR.
fn is_text(line: &[u8]) -> bool {
    std::str::from_utf8(line)
        .is_ok_and(|s| !s.chars().any(|c| c.is_control() && c != '\t' && c != '\r'))
}

/// Parses a complete header (the first `len` bytes, as found by [`header_len`]).
pub fn parse(bytes: &[u8]) -> Result<Header, Error> {
    let mut h = Header::default();
    let mut pos = 0;
    let mut width: Option<(u16, usize)> = None;
    let mut height: Option<(u16, usize)> = None;
    while pos < bytes.len() && bytes[pos] == b'%' {
        let start = pos;
        let Some(nl) = bytes[pos..].iter().position(|&b| b == b'\n') else {
            let rest = &bytes[pos + 1..];
            return Err(bad(
                start,
                if is_text(rest) {
                    "header line without end of line"
                } else {
                    NOT_TEXT
                },
            ));
        };
        let raw = &bytes[pos + 1..pos + nl];
        if !is_text(raw) {
            return Err(bad(start, NOT_TEXT));
        }
        pos += nl + 1;
        let line = String::from_utf8_lossy(raw);
        let line = line.trim();
        if line == "end" {
            break;
        }
        let (key, value) = match line.split_once(char::is_whitespace) {
            Some((k, v)) => (k.trim(), v.trim()),
            None => (line, ""),
        };
        match key.to_ascii_lowercase().as_str() {
            "evt" => {
                let f = match value {
                    "3.0" | "3" => Format::Evt3,
                    "2.0" | "2" => Format::Evt2,
                    other => return Err(bad(start, format!("unsupported evt version {other:?}"))),
                };
                set_format(&mut h, f, start)?;
            }
            "format" => {
                let mut parts = value.split(';');
                let name = parts.next().unwrap_or("").trim().to_ascii_uppercase();
                let f = match name.as_str() {
                    "EVT3" | "EVT3.0" => Format::Evt3,
                    "EVT2" | "EVT2.0" => Format::Evt2,
                    other => return Err(bad(start, format!("unsupported format {other:?}"))),
                };
                set_format(&mut h, f, start)?;
                for p in parts {
                    if let Some((k, v)) = p.split_once('=') {
                        match k.trim() {
                            "width" => width = Some((parse_dim(v, "width", start)?, start)),
                            "height" => height = Some((parse_dim(v, "height", start)?, start)),
                            _ => {}
                        }
                    }
                }
            }
            "geometry" => {
                let (w, hh) = value
                    .split_once('x')
                    .ok_or_else(|| bad(start, format!("geometry {value:?} is not WxH")))?;
                let g = Geometry::new(
                    parse_dim(w, "width", start)?,
                    parse_dim(hh, "height", start)?,
                );
                set_geometry(&mut h, g, start)?;
            }
            "width" => width = Some((parse_dim(value, "width", start)?, start)),
            "height" => height = Some((parse_dim(value, "height", start)?, start)),
            _ => {}
        }
        h.fields.push((key.to_string(), value.to_string()));
    }
    match (width, height) {
        (Some((w, _)), Some((hh, at))) => set_geometry(&mut h, Geometry::new(w, hh), at)?,
        (Some((_, at)), None) | (None, Some((_, at))) => {
            return Err(bad(
                at,
                "width given without height or height without width",
            ));
        }
        (None, None) => {}
    }
    h.len = pos;
    Ok(h)
}

fn set_format(h: &mut Header, f: Format, at: usize) -> Result<(), Error> {
    match h.format {
        Some(old) if old != f => Err(bad(at, format!("format {f} contradicts {old}"))),
        _ => {
            h.format = Some(f);
            Ok(())
        }
    }
}

fn set_geometry(h: &mut Header, g: Geometry, at: usize) -> Result<(), Error> {
    match h.geometry {
        Some(old) if old != g => Err(bad(
            at,
            format!(
                "geometry {}x{} contradicts {}x{}",
                g.width, g.height, old.width, old.height
            ),
        )),
        _ => {
            h.geometry = Some(g);
            Ok(())
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use super::*;

    #[test]
    fn evt3_header() {
        let b =
            b"% evt 3.0\n% format EVT3;height=720;width=1280\n% geometry 1280x720\n% end\n\x00\x80";
        let n = header_len(b).unwrap();
        assert_eq!(n, b.len() - 2);
        let h = parse(&b[..n]).unwrap();
        assert_eq!(h.format, Some(Format::Evt3));
        assert_eq!(h.geometry, Some(Geometry::IMX636));
        assert_eq!(h.len, n);
    }

    #[test]
    fn gen3_without_geometry_is_640x480() {
        let b = b"% evt 2.0\n% plugin_name hal_plugin_gen3_fx3\n";
        let h = parse(b).unwrap();
        assert_eq!(h.geometry, None);
        assert_eq!(h.geometry_or_default(Format::Evt2), Geometry::GEN3);
    }

    #[test]
    fn contradictions_are_errors() {
        assert!(parse(b"% evt 3.0\n% format EVT2\n").is_err());
        assert!(parse(b"% geometry 1280x720\n% format EVT3;height=480;width=640\n").is_err());
        assert!(parse(b"% geometry 0x720\n").is_err());
        assert!(parse(b"% geometry 99999x720\n").is_err());
        assert!(parse(b"% Width 640\n").is_err());
    }

    #[test]
    fn a_binary_stream_starting_with_0x25_is_no_header() {
        // EVT 3.0 words of a header-less stream: the first one's low byte is '%'.
        let mut b = Vec::new();
        for w in [0x8025u16, 0x6000, 0x0012, 0x2034, 0x000A, 0x4001] {
            b.extend_from_slice(&w.to_le_bytes());
        }
        for bytes in [&b[..], &b[..4]] {
            let e = parse(bytes).unwrap_err().to_string();
            assert!(e.contains("binary data") && e.contains("0x25"), "{e}");
        }
        // A text line is still a header line, tabs and CR included.
        assert!(parse(b"% evt 3.0\r\n% serial\t00ca0009\n% end\n").is_ok());
    }

    #[test]
    fn unterminated_header_needs_more() {
        assert_eq!(header_len(b"% evt 3.0\n% geom"), None);
        assert_eq!(header_len(b""), None);
        assert_eq!(header_len(b"\x00"), Some(0));
    }
}
