//! Publishing raw messages on one ROS 2 topic.

use crate::raw::{RawAdapter, RawCdr};
use crate::subscription::timestamp_from_ns;
use crate::{DdsError, names::RosTopic};
use ros2_client::dds::rustdds::{DataWriterStatus, StatusEvented, no_key::DataWriter};
use std::cell::Cell;

/// A publisher of already-serialised messages on one ROS 2 topic.
pub struct RawPublisher {
    topic: RosTopic,
    writer: DataWriter<RawCdr, RawAdapter>,
    matched: Cell<i32>,
}

impl RawPublisher {
    pub(crate) fn new(topic: RosTopic, writer: DataWriter<RawCdr, RawAdapter>) -> Self {
        Self {
            topic,
            writer,
            matched: Cell::new(0),
        }
    }

    /// The topic.
    pub fn topic(&self) -> &RosTopic {
        &self.topic
    }

    /// Publishes one little-endian CDR message (with its `00 01 ..` header, as
    /// `subtrack_perception::ros::encode` makes it), stamped `source_time_ns` (ns since
    /// the Unix epoch; `None` leaves the DDS source timestamp to RustDDS's clock).
    pub fn publish(&self, cdr: &[u8], source_time_ns: Option<u64>) -> Result<(), DdsError> {
        if cdr.len() < 4 || cdr[..2] != [0, 1] {
            return Err(DdsError::Encapsulation {
                topic: self.topic.ros().to_owned(),
                head: cdr.iter().take(4).copied().collect(),
            });
        }
        self.writer
            .write(RawCdr(cdr.to_vec()), source_time_ns.map(timestamp_from_ns))
            .map_err(|e| DdsError::Write {
                topic: self.topic.ros().to_owned(),
                reason: e.to_string(),
            })
    }

    /// How many readers are matched now (discovery done and QoS compatible), from the
    /// writer's publication-matched events.
    pub fn matched(&self) -> usize {
        while let Some(ev) = self.writer.try_recv_status() {
            if let DataWriterStatus::PublicationMatched { current, .. } = ev {
                self.matched.set(current.count());
            }
        }
        usize::try_from(self.matched.get()).unwrap_or(0)
    }
}
