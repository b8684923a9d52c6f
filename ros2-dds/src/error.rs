//! Why a DDS operation failed, naming the topic.

use thiserror::Error;

/// The boxed cause of a failure inside ros2-client or RustDDS.
pub type Cause = Box<dyn std::error::Error + Send + Sync>;

/// Why a ROS 2 topic could not be opened, read or written.
#[derive(Debug, Error)]
pub enum DdsError {
    /// A topic name that ROS 2 does not accept (it must be absolute, e.g. `/ouster/points`).
    #[error("ROS topic name `{name}`: {reason}")]
    BadTopic {
        /// The name given.
        name: String,
        /// What rule it breaks.
        reason: String,
    },
    /// A message type not of the form `package/msg/Type`.
    #[error(
        "ROS message type `{name}`: must be `package/msg/Type`, e.g. `sensor_msgs/msg/PointCloud2`"
    )]
    BadType {
        /// The type given.
        name: String,
    },
    /// A domain id outside what DDS can map to UDP ports.
    #[error("DDS domain id `{value}` (from {origin}): must be an integer 0..={max}", max = crate::MAX_DOMAIN_ID)]
    BadDomain {
        /// The value found.
        value: String,
        /// Where it came from (`ROS_DOMAIN_ID`, a config key).
        origin: String,
    },
    /// The DDS participant, a topic, a reader or a writer could not be created.
    #[error("creating the DDS {what}{}: {source}", topic.as_ref().map(|t| format!(" for topic {t}")).unwrap_or_default())]
    Create {
        /// What was being created (participant, topic, reader, writer).
        what: &'static str,
        /// The ROS topic, if any.
        topic: Option<String>,
        /// The underlying error.
        source: Cause,
    },
    /// Reading a sample failed (the reader's own error, not a decoding one).
    #[error("reading ROS topic {topic}: {source}")]
    Read {
        /// The ROS topic.
        topic: String,
        /// The underlying error.
        source: Cause,
    },
    /// Writing a sample failed.
    #[error("publishing on ROS topic {topic}: {reason}")]
    Write {
        /// The ROS topic.
        topic: String,
        /// What RustDDS reported.
        reason: String,
    },
    /// A message to publish is not little-endian plain CDR with its 4-byte header.
    #[error(
        "message for ROS topic {topic} is not little-endian CDR: starts {head:02x?} (want 00 01 00 00)"
    )]
    Encapsulation {
        /// The ROS topic.
        topic: String,
        /// The first bytes of the message (at most 4).
        head: Vec<u8>,
    },
    /// Waiting for samples failed at the OS level.
    #[error("waiting for samples on ROS topic {topic}: {source}")]
    Wait {
        /// The ROS topic.
        topic: String,
        /// The OS error.
        source: std::io::Error,
    },
}
