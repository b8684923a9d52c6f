//! Typed decoding errors: every one says where in the stream (byte offset) and why.

use super::Format;

/// What went wrong with one word (or record) of an event stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum DecodeErrorKind {
    /// The stream ended inside a word or record.
    #[error("stream ends inside a word: {got} of {need} bytes")]
    Truncated {
        /// Bytes a whole word or record needs.
        need: u8,
        /// Bytes that were left.
        got: u8,
    },
    /// A word whose type field no version of the format defines.
    #[error("unknown word type {word_type:#x} (word {word:#x})")]
    UnknownWord {
        /// The whole word.
        word: u32,
        /// Its type field.
        word_type: u8,
    },
    /// An event whose address lies outside the sensor geometry.
    #[error("event at x={x}, y={y} outside the {width}x{height} sensor")]
    OutOfGeometry {
        /// Column of the offending event (or of the highest bit of a vector).
        x: u32,
        /// Row of the offending event.
        y: u32,
        /// Sensor width in pixels.
        width: u16,
        /// Sensor height in pixels.
        height: u16,
    },
    /// A DAT record type other than CD events (or a record size other than 8 bytes).
    #[error("unsupported DAT event type {event_type:#x} of size {size}")]
    UnsupportedDatType {
        /// The event type byte after the header.
        event_type: u8,
        /// The record size byte after the header.
        size: u8,
    },
}

/// A decoding fault: the format, the absolute byte offset of the faulty word and the cause.
///
/// Events decoded before the fault have already been handed to the sink.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("{format} stream, byte {offset}: {kind}")]
pub struct DecodeError {
    /// Format being decoded.
    pub format: Format,
    /// Offset of the first byte of the faulty word, counted from the start of the stream
    /// (for files: from the start of the file, header included).
    pub offset: u64,
    /// Cause.
    pub kind: DecodeErrorKind,
}

/// Everything reading an event recording can fail with.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A word or record could not be decoded.
    #[error(transparent)]
    Decode(#[from] DecodeError),
    /// The `%` header is malformed or contradicts itself.
    #[error("header, byte {offset}: {reason}")]
    Header {
        /// Offset of the start of the faulty header line.
        offset: u64,
        /// What is wrong with it.
        reason: String,
    },
    /// The underlying reader failed.
    #[error("I/O error at byte {offset}: {source}")]
    Io {
        /// Bytes read successfully before the failure.
        offset: u64,
        /// The reader's error.
        #[source]
        source: std::io::Error,
    },
}
