//! Why a live input could not be opened, read or recorded.

use thiserror::Error;

/// Why listening failed; each variant names the input.
#[derive(Debug, Error)]
pub enum LiveError {
    /// The DDS side failed (participant, topic, reader).
    #[error("input {input}: {source}")]
    Dds {
        /// The input (`lidar`, `events`, `odometry`).
        input: &'static str,
        /// The underlying error.
        source: subtrack_dds::DdsError,
    },
    /// The DDS participant could not be created.
    #[error("joining the ROS 2 domain: {0}")]
    Domain(subtrack_dds::DdsError),
    /// The Ouster UDP input failed.
    #[error("input {input} (Ouster UDP): {reason}")]
    Ouster {
        /// The input.
        input: &'static str,
        /// What failed.
        reason: String,
    },
    /// An input thread could not be started.
    #[error("starting the thread of input {input}: {source}")]
    Thread {
        /// The input.
        input: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// The recording could not be written.
    #[error("recording {path}: {reason}")]
    Record {
        /// The file.
        path: String,
        /// What failed.
        reason: String,
    },
    /// Inputs that never delivered a message.
    #[error("no message from {}", .0.join(", "))]
    Missing(Vec<String>),
    /// The run's configuration was refused (node, controller, autopilot endpoint).
    #[error("configuration: {0}")]
    Config(String),
    /// The autopilot link failed (an I/O error other than a timeout).
    #[error("autopilot link {endpoint}: {reason}")]
    Link {
        /// The endpoint.
        endpoint: String,
        /// What failed.
        reason: String,
    },
    /// The live view's WebSocket server could not be started.
    #[error("live view on {address}: {reason}")]
    LiveView {
        /// The configured address (`live_view.address`).
        address: std::net::SocketAddr,
        /// What failed (e.g. the port is in use).
        reason: String,
    },
}
