//! Receiving raw messages from one ROS 2 topic.

use crate::raw::{RawAdapter, RawCdr};
use crate::{DdsError, names::RosTopic};
use ros2_client::dds::rustdds::{
    GUID, Timestamp, mio1,
    no_key::{DeserializedCacheChange, SimpleDataReader},
};
use std::collections::HashMap;
use std::time::{Duration, Instant};

/// One received message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawMessage {
    /// The serialised message: encapsulation header (`00 01 00 00` for little-endian
    /// CDR; the two option bytes always read 0, see the crate docs), then the body.
    pub cdr: Vec<u8>,
    /// The publisher's DDS source timestamp (its wall clock when it wrote), ns since
    /// the Unix epoch; `None` when the writer sent none.
    pub source_time_ns: Option<u64>,
    /// This host's wall clock when RustDDS received the sample, ns since the Unix epoch.
    pub receive_time_ns: u64,
    /// The writer's sequence number of this sample (1, 2, …).
    pub sequence: i64,
}

/// The DDS time as ns since the Unix epoch (`None` for INVALID or INFINITE).
pub fn timestamp_ns(t: Timestamp) -> Option<u64> {
    if t == Timestamp::INVALID || t == Timestamp::INFINITE {
        return None;
    }
    let ticks = t.to_ticks();
    let (sec, frac) = (ticks >> 32, ticks & 0xFFFF_FFFF);
    Some(sec * 1_000_000_000 + ((frac * 1_000_000_000) >> 32))
}

/// A DDS time from ns since the Unix epoch (what a publisher stamps samples with).
pub fn timestamp_from_ns(ns: u64) -> Timestamp {
    let sec = ns / 1_000_000_000;
    let frac = ((ns % 1_000_000_000) << 32) / 1_000_000_000;
    Timestamp::from_ticks((sec << 32) | frac)
}

/// A subscription to one ROS 2 topic, handing over each sample's bytes.
pub struct RawSubscription {
    topic: RosTopic,
    reader: SimpleDataReader<RawCdr, RawAdapter>,
    poll: mio1::Poll,
    events: mio1::Events,
    last_seq: HashMap<GUID, i64>,
    lost: u64,
}

impl RawSubscription {
    pub(crate) fn new(
        topic: RosTopic,
        mut reader: SimpleDataReader<RawCdr, RawAdapter>,
    ) -> Result<Self, DdsError> {
        let wait = |source| DdsError::Wait {
            topic: topic.ros().to_owned(),
            source,
        };
        let poll = mio1::Poll::new().map_err(wait)?;
        poll.registry()
            .register(&mut reader, mio1::Token(0), mio1::Interest::READABLE)
            .map_err(wait)?;
        Ok(Self {
            topic,
            reader,
            poll,
            events: mio1::Events::with_capacity(4),
            last_seq: HashMap::new(),
            lost: 0,
        })
    }

    /// The topic.
    pub fn topic(&self) -> &RosTopic {
        &self.topic
    }

    /// Samples that never reached this reader: gaps in each writer's sequence numbers
    /// (best effort drops them on the wire, or a full history overwrote them).
    pub fn lost(&self) -> u64 {
        self.lost
    }

    /// The next sample if one has arrived, without waiting.
    pub fn try_recv(&mut self) -> Result<Option<RawMessage>, DdsError> {
        self.reader.drain_read_notifications();
        let taken = self.reader.try_take_one().map_err(|e| DdsError::Read {
            topic: self.topic.ros().to_owned(),
            source: Box::new(e),
        })?;
        Ok(taken.map(|dcc| self.message(dcc)))
    }

    /// The next sample, waiting up to `timeout` for it; `None` when none came.
    pub fn recv(&mut self, timeout: Duration) -> Result<Option<RawMessage>, DdsError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(m) = self.try_recv()? {
                return Ok(Some(m));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            match self.poll.poll(&mut self.events, Some(left)) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(source) => {
                    return Err(DdsError::Wait {
                        topic: self.topic.ros().to_owned(),
                        source,
                    });
                }
            }
        }
    }

    fn message(&mut self, dcc: DeserializedCacheChange<RawCdr>) -> RawMessage {
        let sequence = i64::from(dcc.sequence_number);
        if let Some(prev) = self.last_seq.insert(dcc.writer_guid, sequence) {
            // A gap of k means k - 1 samples were never taken; a repeat or an older
            // sample (should not happen on a simple reader) counts nothing.
            self.lost += u64::try_from(sequence - prev - 1).unwrap_or(0);
        }
        RawMessage {
            source_time_ns: dcc.source_timestamp().and_then(timestamp_ns),
            receive_time_ns: timestamp_ns(dcc.receive_instant).unwrap_or(0),
            sequence,
            cdr: dcc.into_value().0,
        }
    }
}
