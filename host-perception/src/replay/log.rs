//! A bounded, damage-tolerant MCAP reader for logs from the field.
//!
//! Every length field is checked against the bytes left in the file (or the chunk) and
//! [`MAX_RECORD`] before anything is allocated. A damaged chunk (bad length, bad CRC,
//! bad compression, a cut inner record) is skipped whole, its byte offset recorded in
//! [`LogReader::damage`], and reading goes on at the next record that checks out, so
//! the intact chunks after it are still read. Channels and schemas come from the
//! file's summary section too, so messages of a channel first declared in a damaged
//! chunk are still usable. Messages are handed out in log-time order: out-of-order
//! messages are put back in order within a window of [`REORDER_BYTES`]; one that
//! arrives later than that is dropped and counted in [`LogReader::late`].

use super::Stop;
use mcap::read::ChannelAccumulator;
use mcap::records::{ChunkHeader, Record};
use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::io::{self, Read, Seek, SeekFrom};
use std::sync::Arc;

/// The largest record (or uncompressed chunk) the reader allocates for: 256 MiB, over
/// 50 times the largest Ouster OS0-128 cloud and the 768 KiB default chunks of rosbag2.
pub const MAX_RECORD: u64 = 256 << 20;

/// How much message data is held back to put out-of-order messages back in order.
pub const REORDER_BYTES: usize = 256 << 20;

const OP_HEADER: u8 = 0x01;
const OP_FOOTER: u8 = 0x02;
const OP_SCHEMA: u8 = 0x03;
const OP_CHANNEL: u8 = 0x04;
const OP_MESSAGE: u8 = 0x05;
const OP_CHUNK: u8 = 0x06;
/// The last opcode the MCAP specification defines; 0x10..=0x7F are reserved.
const OP_LAST: u8 = 0x0F;
/// A footer record: opcode, length, summary start, summary offset start, CRC.
const FOOTER_LEN: u64 = 1 + 8 + 20;

/// One message of the log, with its channel.
#[derive(Debug, Clone)]
pub struct LogMessage {
    /// Its channel (topic, encoding, schema).
    pub channel: Arc<mcap::Channel<'static>>,
    /// Log time, ns.
    pub log_time: u64,
    /// The payload.
    pub data: Vec<u8>,
}

/// A part of the file that could not be read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Damage {
    /// Byte offset of the record (or where reading gave up).
    pub byte_offset: u64,
    /// What was wrong, and what was skipped.
    pub error: String,
}

struct Queued(Reverse<(u64, u64)>, LogMessage);

impl PartialEq for Queued {
    fn eq(&self, o: &Self) -> bool {
        self.0 == o.0
    }
}
impl Eq for Queued {}
impl PartialOrd for Queued {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Queued {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        self.0.cmp(&o.0)
    }
}

/// Reads the messages of an MCAP file in log-time order, skipping damage.
pub struct LogReader<R> {
    src: R,
    len: u64,
    pos: u64,
    started: bool,
    eof: bool,
    channels: ChannelAccumulator<'static>,
    queue: BinaryHeap<Queued>,
    queued_bytes: usize,
    seq: u64,
    newest_in: u64,
    newest_out: Option<u64>,
    /// Damaged parts skipped so far (first 64 kept).
    pub damage: Vec<Damage>,
    /// How many damaged parts were skipped.
    pub damage_count: u64,
    /// Set when reading ended before the file's end (truncation, no magic).
    pub stopped: Option<Stop>,
    /// Messages read that were older than one before them (put back in order).
    pub reordered: u64,
    /// Messages dropped because they came more than [`REORDER_BYTES`] too late.
    pub late: u64,
    /// Messages read from the file.
    pub messages: u64,
}

impl<R: Read + Seek> LogReader<R> {
    /// A reader over `src`, a file of `len` bytes.
    pub fn new(src: R, len: u64) -> Self {
        Self {
            src,
            len,
            pos: 0,
            started: false,
            eof: false,
            channels: ChannelAccumulator::default(),
            queue: BinaryHeap::new(),
            queued_bytes: 0,
            seq: 0,
            newest_in: 0,
            newest_out: None,
            damage: Vec::new(),
            damage_count: 0,
            stopped: None,
            reordered: 0,
            late: 0,
            messages: 0,
        }
    }

    /// Bytes of the file read so far.
    pub fn position(&self) -> u64 {
        self.pos
    }

    /// The next message in log-time order; `Ok(None)` at the end. Only I/O errors of
    /// the source are errors: damage is recorded and skipped.
    pub fn next_message(&mut self) -> io::Result<Option<LogMessage>> {
        while !self.eof && self.queued_bytes < REORDER_BYTES {
            self.read_record()?;
        }
        while let Some(Queued(Reverse((t, _)), m)) = self.queue.pop() {
            self.queued_bytes -= m.data.len();
            if self.newest_out.is_some_and(|n| t < n) {
                self.late += 1;
                continue;
            }
            self.newest_out = Some(t);
            return Ok(Some(m));
        }
        Ok(None)
    }

    fn damaged(&mut self, byte_offset: u64, error: String) {
        self.damage_count += 1;
        if self.damage.len() < 64 {
            self.damage.push(Damage { byte_offset, error });
        }
    }

    fn stop(&mut self, error: String) {
        self.stopped = Some(Stop {
            byte_offset: self.pos,
            messages: self.messages,
            error,
        });
        self.eof = true;
    }

    fn push(&mut self, m: LogMessage) {
        self.messages += 1;
        if m.log_time < self.newest_in {
            self.reordered += 1;
        }
        self.newest_in = self.newest_in.max(m.log_time);
        self.seq += 1;
        self.queued_bytes += m.data.len();
        self.queue.push(Queued(Reverse((m.log_time, self.seq)), m));
    }

    fn read_exact_at(&mut self, at: u64, n: u64) -> io::Result<Vec<u8>> {
        self.src.seek(SeekFrom::Start(at))?;
        let mut buf = Vec::new();
        (&mut self.src).take(n).read_to_end(&mut buf)?;
        if (buf.len() as u64) < n {
            return Err(io::Error::new(
                io::ErrorKind::UnexpectedEof,
                "the file is shorter than its size said",
            ));
        }
        Ok(buf)
    }

    fn start(&mut self) -> io::Result<()> {
        self.started = true;
        if self.len < mcap::MAGIC.len() as u64 {
            self.stop(format!("not an MCAP file: {} bytes, no magic", self.len));
            return Ok(());
        }
        if self.read_exact_at(0, 8)? != mcap::MAGIC {
            self.stop("not an MCAP file: it does not start with the MCAP magic".into());
            return Ok(());
        }
        self.pos = 8;
        self.read_summary_channels()
    }

    /// Channels and schemas from the summary section, when the footer is intact.
    fn read_summary_channels(&mut self) -> io::Result<()> {
        if self.len < 8 + FOOTER_LEN + 8 {
            return Ok(());
        }
        let at = self.len - 8 - FOOTER_LEN;
        let tail = self.read_exact_at(at, FOOTER_LEN + 8)?;
        if tail[0] != OP_FOOTER || tail[FOOTER_LEN as usize..] != *mcap::MAGIC {
            return Ok(());
        }
        let start = u64::from_le_bytes(tail[9..17].try_into().unwrap_or_default());
        if start < 8 || start >= at || at - start > MAX_RECORD {
            return Ok(());
        }
        let summary = self.read_exact_at(start, at - start)?;
        let mut rest = &summary[..];
        while let Some((op, body, next)) = split_record(rest) {
            match mcap::parse_record(op, body) {
                Ok(Record::Schema { header, data }) => {
                    let _ = self.channels.add_schema(header, data.into_owned().into());
                }
                Ok(Record::Channel(c)) => {
                    let _ = self.channels.add_channel(c);
                }
                _ => {}
            }
            rest = next;
        }
        Ok(())
    }

    fn read_record(&mut self) -> io::Result<()> {
        if !self.started {
            return self.start();
        }
        let at = self.pos;
        let left = self.len - at;
        if left == 0 {
            self.stop(format!(
                "the file ends at byte {at} without a footer (truncated)"
            ));
            return Ok(());
        }
        if left < 9 {
            self.stop(format!(
                "the file ends inside a record header at byte {at} ({left} bytes left)"
            ));
            return Ok(());
        }
        let head = self.read_exact_at(at, 9)?;
        let op = head[0];
        let len = u64::from_le_bytes(head[1..9].try_into().unwrap_or_default());
        if len > left - 9 {
            self.damaged(
                at,
                format!(
                    "record {op:#04x} at byte {at} claims {len} bytes, {} left in the file",
                    left - 9
                ),
            );
            return self.resync(at + 1);
        }
        if len > MAX_RECORD {
            self.damaged(at, format!("record {op:#04x} at byte {at}: {len} bytes, over the {MAX_RECORD}-byte limit; skipped"));
            self.pos = at + 9 + len;
            return Ok(());
        }
        if op == 0 || (op > OP_LAST && op < 0x80) {
            self.damaged(
                at,
                format!("record at byte {at}: reserved opcode {op:#04x}"),
            );
            return self.resync(at + 1);
        }
        let body = self.read_exact_at(at + 9, len)?;
        self.pos = at + 9 + len;
        match op {
            OP_FOOTER => {
                if self.len - self.pos < 8 || self.read_exact_at(self.pos, 8)? != mcap::MAGIC {
                    self.damaged(self.pos, "no MCAP magic after the footer".into());
                }
                self.eof = true;
            }
            OP_CHUNK => self.chunk(at, &body),
            OP_HEADER => {}
            _ => {
                if let Err(e) = self.top_level(op, &body) {
                    self.damaged(at, format!("record {op:#04x} at byte {at}: {e}"));
                }
            }
        }
        Ok(())
    }

    fn top_level(&mut self, op: u8, body: &[u8]) -> Result<(), String> {
        let mut msgs = Vec::new();
        self.record(op, body, &mut msgs)?;
        for m in msgs {
            self.push(m);
        }
        Ok(())
    }

    /// Handles a schema, channel or message record; others are ignored.
    fn record(&mut self, op: u8, body: &[u8], msgs: &mut Vec<LogMessage>) -> Result<(), String> {
        if !matches!(op, OP_SCHEMA | OP_CHANNEL | OP_MESSAGE) {
            return Ok(());
        }
        match mcap::parse_record(op, body).map_err(|e| e.to_string())? {
            Record::Schema { header, data } => self
                .channels
                .add_schema(header, data.into_owned().into())
                .map_err(|e| e.to_string()),
            Record::Channel(c) => self.channels.add_channel(c).map_err(|e| e.to_string()),
            Record::Message { header, data } => {
                let channel = self
                    .channels
                    .get(header.channel_id)
                    .ok_or_else(|| format!("message on unknown channel {}", header.channel_id))?;
                msgs.push(LogMessage {
                    channel,
                    log_time: header.log_time,
                    data: data.into_owned(),
                });
                Ok(())
            }
            _ => Ok(()),
        }
    }

    /// Reads a chunk whole, or skips it whole when any part of it is damaged.
    fn chunk(&mut self, at: u64, body: &[u8]) {
        let mut msgs = Vec::new();
        let r = match mcap::parse_record(OP_CHUNK, body) {
            Ok(Record::Chunk { header, data }) => {
                decompress(&header, &data).and_then(|plain| self.chunk_records(&plain, &mut msgs))
            }
            Ok(_) => Err("not a chunk".into()),
            Err(e) => Err(e.to_string()),
        };
        match r {
            Ok(()) => {
                for m in msgs {
                    self.push(m);
                }
            }
            Err(e) => self.damaged(at, format!("chunk at byte {at} skipped: {e}")),
        }
    }

    fn chunk_records(&mut self, plain: &[u8], msgs: &mut Vec<LogMessage>) -> Result<(), String> {
        let mut rest = plain;
        while !rest.is_empty() {
            let Some((op, body, next)) = split_record(rest) else {
                let off = plain.len() - rest.len();
                return Err(format!(
                    "inner record at chunk byte {off} is cut or too long"
                ));
            };
            self.record(op, body, msgs)?;
            rest = next;
        }
        Ok(())
    }

    /// Looks for the next plausible record from `from` on: a chunk whose length fields
    /// add up, or the footer.
    fn resync(&mut self, from: u64) -> io::Result<()> {
        let footer_at = self.len.saturating_sub(8 + FOOTER_LEN);
        let mut at = from;
        while at < self.len {
            let n = (self.len - at).min(1 << 20);
            let block = self.read_exact_at(at, n)?;
            for (i, &b) in block.iter().enumerate() {
                let c = at + i as u64;
                if (b == OP_FOOTER && c == footer_at)
                    || (b == OP_CHUNK && self.plausible_chunk(c)?)
                {
                    self.pos = c;
                    return Ok(());
                }
            }
            at += n;
        }
        self.pos = from.saturating_sub(1);
        self.stop(format!(
            "no readable record after byte {}: the rest of the file is skipped",
            self.pos
        ));
        Ok(())
    }

    fn plausible_chunk(&mut self, at: u64) -> io::Result<bool> {
        // Opcode, length, start and end times, uncompressed size, CRC, compression
        // (at most 4 bytes: "zstd"), compressed size.
        const HEAD: u64 = 9 + 8 + 8 + 8 + 4 + 4 + 4 + 8;
        let left = self.len - at;
        if left < HEAD {
            return Ok(false);
        }
        let pos = self.src.stream_position()?;
        let h = self.read_exact_at(at, HEAD)?;
        self.src.seek(SeekFrom::Start(pos))?;
        let u64_at = |i: usize| u64::from_le_bytes(h[i..i + 8].try_into().unwrap_or_default());
        let len = u64_at(1);
        let (start, end, usize_) = (u64_at(9), u64_at(17), u64_at(25));
        let clen = u32::from_le_bytes(h[37..41].try_into().unwrap_or_default()) as u64;
        if clen > 4 || start > end || usize_ > MAX_RECORD || len > left - 9 {
            return Ok(false);
        }
        let comp = &h[41..41 + clen as usize];
        if !(comp.is_empty() || comp == b"zstd" || comp == b"lz4") {
            return Ok(false);
        }
        let csize = u64::from_le_bytes(
            h[41 + clen as usize..49 + clen as usize]
                .try_into()
                .unwrap_or_default(),
        );
        Ok(csize.checked_add(40 + clen) == Some(len))
    }
}

/// Splits `buf` into (opcode, body, rest), or `None` if the record is cut.
fn split_record(buf: &[u8]) -> Option<(u8, &[u8], &[u8])> {
    let op = *buf.first()?;
    let len = u64::from_le_bytes(buf.get(1..9)?.try_into().ok()?);
    let len = usize::try_from(len).ok()?;
    let body = buf.get(9..9usize.checked_add(len)?)?;
    Some((op, body, &buf[9 + len..]))
}

/// The chunk's records, decompressed, their CRC checked.
fn decompress(h: &ChunkHeader, data: &[u8]) -> Result<Vec<u8>, String> {
    if h.uncompressed_size > MAX_RECORD {
        return Err(format!(
            "uncompressed size {} over the {MAX_RECORD}-byte limit",
            h.uncompressed_size
        ));
    }
    let n = h.uncompressed_size as usize;
    let plain = match h.compression.as_str() {
        "" => data.to_vec(),
        "zstd" => zstd::bulk::decompress(data, n).map_err(|e| format!("zstd: {e}"))?,
        "lz4" => {
            let mut out = Vec::with_capacity(n);
            lz4::Decoder::new(data)
                .and_then(|d| d.take(n as u64 + 1).read_to_end(&mut out))
                .map_err(|e| format!("lz4: {e}"))?;
            out
        }
        c => return Err(format!("unknown compression `{c}`")),
    };
    if plain.len() != n {
        return Err(format!(
            "{} bytes uncompressed, the header says {n}",
            plain.len()
        ));
    }
    if h.uncompressed_crc != 0 {
        let crc = crc32fast::hash(&plain);
        if crc != h.uncompressed_crc {
            return Err(format!(
                "CRC mismatch (stored {:#010x}, computed {crc:#010x})",
                h.uncompressed_crc
            ));
        }
    }
    Ok(plain)
}
