//! Frame assembly: packets in, complete or partial frames out, every fault counted.
//!
//! Columns are placed by their measurement id, never by packet order. A frame ends
//! when a packet of another frame id arrives, or as soon as every column of the
//! column window has arrived, or when the caller flushes. A packet of a frame already
//! ended is late and dropped; lost packets leave a partial frame that is still handed
//! out and counted. Nothing here panics or waits.

use super::packet::{Checks, Column, CrcCheck, Packet, PacketError, PacketFormat};

/// What consumes the columns of a frame: the full [`super::Frame`] (all fields, for
/// recording and exact tests) or [`super::ReflectorScan`] (only bright returns, for the
/// live detector).
pub trait FrameSink {
    /// Clears the sink for frame `frame_id`.
    fn start(&mut self, frame_id: u16);
    /// Takes one valid column (its measurement id is below `columns_per_frame`).
    fn column(&mut self, col: &Column<'_>);
}

/// Why a frame was handed out.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Completion {
    /// Every column of the window arrived.
    AllColumns,
    /// A packet of another frame arrived first.
    NextFrame,
    /// The caller flushed (end of a file, or a receive timeout).
    Flush,
}

/// The frame handed out with a sink.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct FrameInfo {
    /// The frame id.
    pub frame_id: u16,
    /// Valid columns received.
    pub columns_received: u32,
    /// Columns in the column window.
    pub columns_expected: u32,
    /// Why it ended.
    pub completion: Completion,
    /// Smallest column timestamp of the frame, ns (sensor clock; 0 when no column).
    pub first_timestamp: u64,
}

impl FrameInfo {
    /// Whether every column of the window arrived.
    pub fn is_complete(&self) -> bool {
        self.columns_received >= self.columns_expected
    }
}

/// Counts of everything the assembler saw, each fault by name. Never reset by the
/// assembler; subtract two copies for a rate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct FrameStats {
    /// Packets accepted (passed every check).
    pub packets: u64,
    /// Refused: shorter than the profile's packet.
    pub truncated: u64,
    /// Refused: the size of another profile's packet.
    pub wrong_profile: u64,
    /// Refused: any other size.
    pub wrong_size: u64,
    /// Refused: packet type not lidar.
    pub wrong_packet_type: u64,
    /// Refused: init_id differs from the metadata's.
    pub wrong_init_id: u64,
    /// Refused: serial number differs from the metadata's.
    pub wrong_serial: u64,
    /// Refused: CRC-64 mismatch.
    pub crc_mismatch: u64,
    /// Dropped: packet of a frame already handed out (arrived too late, or repeated
    /// after its frame completed).
    pub late_packets: u64,
    /// Accepted packets none of whose valid columns was new (a repeated packet).
    pub duplicate_packets: u64,
    /// Columns already received in the same frame (repeats), not written again.
    pub duplicate_columns: u64,
    /// Packets whose first column comes before the previous packet's in the frame.
    pub reordered_packets: u64,
    /// Columns with a measurement id at or past `columns_per_frame` (dropped).
    pub bad_measurement_id: u64,
    /// Columns the sensor marked invalid (normal outside a column window).
    pub invalid_columns: u64,
    /// Frames handed out with every window column.
    pub frames_complete: u64,
    /// Frames handed out with some window columns missing.
    pub frames_partial: u64,
    /// Window columns missing from the partial frames.
    pub columns_missing: u64,
    /// Frame ids never seen between two consecutive frames (whole frames lost).
    pub frames_skipped: u64,
}

impl FrameStats {
    /// Every refused or dropped packet.
    pub fn packets_refused(&self) -> u64 {
        self.truncated
            + self.wrong_profile
            + self.wrong_size
            + self.wrong_packet_type
            + self.wrong_init_id
            + self.wrong_serial
            + self.crc_mismatch
            + self.late_packets
    }

    /// Packets lost, estimated from the missing columns and skipped frames.
    pub fn packets_lost(&self, format: &PacketFormat) -> u64 {
        let cpp = format.columns_per_packet.max(1) as u64;
        let per_frame = u64::from(format.window.len(format.columns_per_frame as u32));
        self.columns_missing.div_ceil(cpp) + self.frames_skipped * per_frame.div_ceil(cpp)
    }

    fn count(&mut self, e: &PacketError) {
        let c = match e {
            PacketError::Truncated { .. } => &mut self.truncated,
            PacketError::WrongProfile { .. } => &mut self.wrong_profile,
            PacketError::WrongSize { .. } => &mut self.wrong_size,
            PacketError::WrongPacketType(_) => &mut self.wrong_packet_type,
            PacketError::WrongInitId { .. } => &mut self.wrong_init_id,
            PacketError::WrongSerial { .. } => &mut self.wrong_serial,
            PacketError::CrcMismatch { .. } => &mut self.crc_mismatch,
        };
        *c += 1;
    }
}

/// The frame being filled.
#[derive(Debug, Clone)]
struct Current {
    frame_id: u16,
    received: u32,
    first_timestamp: u64,
    last_first_mid: Option<u16>,
}

/// Turns packets into frames for one sensor, into the sink `S`.
#[derive(Debug, Clone)]
pub struct Assembler<S> {
    format: PacketFormat,
    checks: Checks,
    sink: S,
    seen: Vec<bool>,
    current: Option<Current>,
    last_ended: Option<u16>,
    stats: FrameStats,
    last_error: Option<PacketError>,
}

impl<S: FrameSink> Assembler<S> {
    /// An assembler for packets of `format`, checked against `checks`, into `sink`.
    pub fn new(format: PacketFormat, checks: Checks, sink: S) -> Self {
        Self {
            seen: vec![false; format.columns_per_frame],
            format,
            checks,
            sink,
            current: None,
            last_ended: None,
            stats: FrameStats::default(),
            last_error: None,
        }
    }

    /// The counts so far.
    pub fn stats(&self) -> &FrameStats {
        &self.stats
    }

    /// The packet format.
    pub fn format(&self) -> &PacketFormat {
        &self.format
    }

    /// The last refusal, for a log line.
    pub fn last_error(&self) -> Option<PacketError> {
        self.last_error
    }

    /// The sink (the frame being filled, or the last one handed out).
    pub fn sink(&self) -> &S {
        &self.sink
    }

    /// Takes one UDP payload; calls `emit` for each frame it ends (at most two: the
    /// previous frame, and this one if it completes the window at once).
    pub fn push(&mut self, buf: &[u8], mut emit: impl FnMut(&S, &FrameInfo)) {
        let packet = match self.format.parse(buf, &self.checks) {
            Ok(p) => p,
            Err(e) => {
                self.stats.count(&e);
                self.last_error = Some(e);
                return;
            }
        };
        if self.checks.crc == CrcCheck::Auto && packet.crc_valid == Some(true) {
            // This firmware writes a CRC: require it from now on.
            self.checks.crc = CrcCheck::Required;
        }
        if !self.enter_frame(packet.frame_id, &mut emit) {
            self.stats.late_packets += 1;
            return;
        }
        self.stats.packets += 1;
        self.write_columns(&packet);
        let expected = self.expected();
        if self
            .current
            .as_ref()
            .is_some_and(|c| c.received >= expected)
        {
            self.end(Completion::AllColumns, &mut emit);
        }
    }

    /// Ends the frame being filled, if any (end of input, or a long silence).
    pub fn flush(&mut self, mut emit: impl FnMut(&S, &FrameInfo)) {
        self.end(Completion::Flush, &mut emit);
    }

    fn expected(&self) -> u32 {
        self.format.window.len(self.format.columns_per_frame as u32)
    }

    /// Makes `frame_id` the current frame; false when the packet is late.
    fn enter_frame(&mut self, frame_id: u16, emit: &mut impl FnMut(&S, &FrameInfo)) -> bool {
        let late = |reference: u16| (1..=2).contains(&reference.wrapping_sub(frame_id));
        match &self.current {
            Some(c) if c.frame_id == frame_id => return true,
            Some(c) if late(c.frame_id) => return false,
            Some(_) => self.end(Completion::NextFrame, emit),
            None => {}
        }
        if let Some(prev) = self.last_ended {
            if prev == frame_id || late(prev) {
                return false;
            }
            let gap = frame_id.wrapping_sub(prev);
            // A jump of more than a few frames is a restart, not a loss.
            if (2..=16).contains(&gap) {
                self.stats.frames_skipped += u64::from(gap - 1);
            }
        }
        self.seen.fill(false);
        self.sink.start(frame_id);
        self.current = Some(Current {
            frame_id,
            received: 0,
            first_timestamp: u64::MAX,
            last_first_mid: None,
        });
        true
    }

    fn write_columns(&mut self, packet: &Packet<'_>) {
        let Some(cur) = self.current.as_mut() else {
            return;
        };
        let mut fresh = 0u32;
        let mut valid = 0u32;
        let mut first_mid = None;
        for col in packet.columns() {
            if !col.is_valid() {
                self.stats.invalid_columns += 1;
                continue;
            }
            let m = usize::from(col.measurement_id);
            let Some(seen) = self.seen.get_mut(m) else {
                self.stats.bad_measurement_id += 1;
                continue;
            };
            valid += 1;
            first_mid.get_or_insert(col.measurement_id);
            if *seen {
                self.stats.duplicate_columns += 1;
                continue;
            }
            *seen = true;
            fresh += 1;
            if self.format.window.contains(m as u32) {
                cur.received += 1;
            }
            cur.first_timestamp = cur.first_timestamp.min(col.timestamp);
            self.sink.column(&col);
        }
        if valid > 0 && fresh == 0 {
            self.stats.duplicate_packets += 1;
        }
        if let (Some(prev), Some(first)) = (cur.last_first_mid, first_mid)
            && first < prev
        {
            self.stats.reordered_packets += 1;
        }
        if fresh > 0 {
            cur.last_first_mid = first_mid;
        }
    }

    fn end(&mut self, completion: Completion, emit: &mut impl FnMut(&S, &FrameInfo)) {
        let Some(cur) = self.current.take() else {
            return;
        };
        let info = FrameInfo {
            frame_id: cur.frame_id,
            columns_received: cur.received,
            columns_expected: self.expected(),
            completion,
            first_timestamp: if cur.first_timestamp == u64::MAX {
                0
            } else {
                cur.first_timestamp
            },
        };
        if info.is_complete() {
            self.stats.frames_complete += 1;
        } else {
            self.stats.frames_partial += 1;
            self.stats.columns_missing +=
                u64::from(info.columns_expected.saturating_sub(info.columns_received));
        }
        self.last_ended = Some(cur.frame_id);
        emit(&self.sink, &info);
    }
}
