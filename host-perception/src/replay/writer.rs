//! Writing MCAP logs: ROS 2 messages (`ros2msg` schemas, `cdr` encoding) for the
//! simulator and the fixtures, and Foxglove messages (the official SDK's schemas,
//! protobuf) for replay results.
//!
//! Output is deterministic: single-threaded zstd at a fixed level, a fixed library
//! string, no wall-clock time anywhere, channels numbered in order of first use.

use crate::ros::{EventPacket, Odometry, PointCloud2, PoseStamped, schemas};
use mcap::records::MessageHeader;
use std::collections::BTreeMap;
use std::io::{Seek, Write};
use thiserror::Error;

/// Why a log could not be written.
#[derive(Debug, Error)]
pub enum WriteError {
    /// The MCAP writer failed (I/O or a format rule), on this topic if any.
    #[error("writing MCAP{}: {source}", topic.as_ref().map(|t| format!(" topic {t}")).unwrap_or_default())]
    Mcap {
        /// The topic being written.
        topic: Option<String>,
        /// The underlying error.
        source: mcap::McapError,
    },
    /// A message could not be serialised to JSON.
    #[error("serialising a {schema} message to JSON: {source}")]
    Json {
        /// The schema.
        schema: String,
        /// The underlying error.
        source: serde_json::Error,
    },
    /// A payload could not be encoded (e.g. events the format cannot hold).
    #[error("encoding a payload: {0}")]
    Encode(String),
    /// A ROS schema this writer has no definition for.
    #[error("no ros2msg definition for schema {0}")]
    UnknownSchema(String),
}

struct Chan {
    id: u16,
    seq: u32,
}

/// An MCAP log writer with one channel per topic, deterministic output.
pub struct McapLogWriter<W: Write + Seek> {
    out: mcap::Writer<W>,
    channels: BTreeMap<String, Chan>,
    buf: Vec<u8>,
}

impl<W: Write + Seek> McapLogWriter<W> {
    /// A writer with `profile` (`ros2` for ROS 2 logs, empty for mixed output), zstd chunks.
    pub fn new(w: W, profile: &str) -> Result<Self, WriteError> {
        let opts = mcap::WriteOptions::new()
            .profile(profile)
            .library(concat!("subtrack-perception/", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(3)
            .compression_threads(0);
        Ok(Self {
            out: opts.create(w).map_err(|source| WriteError::Mcap {
                topic: None,
                source,
            })?,
            channels: BTreeMap::new(),
            buf: Vec::new(),
        })
    }

    fn channel(
        &mut self,
        topic: &str,
        schema: &str,
        schema_encoding: &str,
        schema_data: &[u8],
        message_encoding: &str,
    ) -> Result<&mut Chan, WriteError> {
        if !self.channels.contains_key(topic) {
            let err = |source| WriteError::Mcap {
                topic: Some(topic.to_owned()),
                source,
            };
            let sid = self
                .out
                .add_schema(schema, schema_encoding, schema_data)
                .map_err(err)?;
            let id = self
                .out
                .add_channel(sid, topic, message_encoding, &BTreeMap::new())
                .map_err(err)?;
            self.channels.insert(topic.to_owned(), Chan { id, seq: 0 });
        }
        // Inserted just above when missing.
        self.channels
            .get_mut(topic)
            .ok_or_else(|| WriteError::UnknownSchema(schema.to_owned()))
    }

    fn put(
        &mut self,
        topic: &str,
        id: u16,
        seq: u32,
        t_ns: u64,
        data: &[u8],
    ) -> Result<(), WriteError> {
        self.out
            .write_to_known_channel(
                &MessageHeader {
                    channel_id: id,
                    sequence: seq,
                    log_time: t_ns,
                    publish_time: t_ns,
                },
                data,
            )
            .map_err(|source| WriteError::Mcap {
                topic: Some(topic.to_owned()),
                source,
            })
    }

    /// Writes an already-encoded CDR message of a ROS schema this crate knows
    /// (see [`schemas::definition`]) at `t_ns` (log and publish time).
    pub fn write_cdr(
        &mut self,
        topic: &str,
        schema: &str,
        t_ns: u64,
        cdr: &[u8],
    ) -> Result<(), WriteError> {
        let def = schemas::definition(schema)
            .ok_or_else(|| WriteError::UnknownSchema(schema.to_owned()))?;
        let c = self.channel(topic, schema, "ros2msg", def.as_bytes(), "cdr")?;
        let (id, seq) = (c.id, c.seq);
        c.seq = c.seq.wrapping_add(1);
        self.put(topic, id, seq, t_ns, cdr)
    }

    /// Copies a message of any schema as it is (for passing inputs through).
    #[allow(clippy::too_many_arguments)]
    pub fn write_raw(
        &mut self,
        topic: &str,
        schema: &str,
        schema_encoding: &str,
        schema_data: &[u8],
        message_encoding: &str,
        t_ns: u64,
        data: &[u8],
    ) -> Result<(), WriteError> {
        let c = self.channel(
            topic,
            schema,
            schema_encoding,
            schema_data,
            message_encoding,
        )?;
        let (id, seq) = (c.id, c.seq);
        c.seq = c.seq.wrapping_add(1);
        self.put(topic, id, seq, t_ns, data)
    }

    /// Writes a `sensor_msgs/msg/PointCloud2`.
    pub fn write_point_cloud(
        &mut self,
        topic: &str,
        t_ns: u64,
        msg: &PointCloud2<'_>,
    ) -> Result<(), WriteError> {
        self.write_cdr(topic, schemas::POINT_CLOUD2, t_ns, &msg.encode())
    }

    /// Writes an `event_camera_msgs/msg/EventPacket`.
    pub fn write_event_packet(
        &mut self,
        topic: &str,
        t_ns: u64,
        msg: &EventPacket<'_>,
    ) -> Result<(), WriteError> {
        self.write_cdr(topic, schemas::EVENT_PACKET, t_ns, &msg.encode())
    }

    /// Writes a `nav_msgs/msg/Odometry`.
    pub fn write_odometry(
        &mut self,
        topic: &str,
        t_ns: u64,
        msg: &Odometry,
    ) -> Result<(), WriteError> {
        self.write_cdr(topic, schemas::ODOMETRY, t_ns, &msg.encode())
    }

    /// Writes a `geometry_msgs/msg/PoseStamped`.
    pub fn write_pose_stamped(
        &mut self,
        topic: &str,
        t_ns: u64,
        msg: &PoseStamped,
    ) -> Result<(), WriteError> {
        self.write_cdr(topic, schemas::POSE_STAMPED, t_ns, &msg.encode())
    }

    /// Writes a JSON message whose schema is the JSON Schema `schema_json` named
    /// `schema` (e.g. `foxglove.SceneUpdate`).
    pub fn write_json<T: serde::Serialize>(
        &mut self,
        topic: &str,
        schema: &str,
        schema_json: &str,
        t_ns: u64,
        msg: &T,
    ) -> Result<(), WriteError> {
        let data = serde_json::to_vec(msg).map_err(|source| WriteError::Json {
            schema: schema.to_owned(),
            source,
        })?;
        let c = self.channel(topic, schema, "jsonschema", schema_json.as_bytes(), "json")?;
        let (id, seq) = (c.id, c.seq);
        c.seq = c.seq.wrapping_add(1);
        self.put(topic, id, seq, t_ns, &data)
    }

    /// Writes a message of one of the official Foxglove SDK's schemas (protobuf, with
    /// the SDK's own descriptor as the channel's schema) at `t_ns`.
    pub fn write_foxglove<T: foxglove::Encode>(
        &mut self,
        topic: &str,
        t_ns: u64,
        msg: &T,
    ) -> Result<(), WriteError> {
        self.buf.clear();
        msg.encode(&mut self.buf)
            .map_err(|e| WriteError::Encode(format!("topic {topic}: {e}")))?;
        if !self.channels.contains_key(topic) {
            let schema = T::get_schema().ok_or_else(|| {
                WriteError::UnknownSchema(format!("(no SDK schema for topic {topic})"))
            })?;
            let enc = T::get_message_encoding();
            self.channel(topic, &schema.name, &schema.encoding, &schema.data, &enc)?;
        }
        let c = self.channel(topic, "", "", &[], "")?;
        let (id, seq) = (c.id, c.seq);
        c.seq = c.seq.wrapping_add(1);
        let data = std::mem::take(&mut self.buf);
        let r = self.put(topic, id, seq, t_ns, &data);
        self.buf = data;
        r
    }

    /// Writes the summary and closes the file; returns the inner writer.
    pub fn finish(mut self) -> Result<W, WriteError> {
        self.out.finish().map_err(|source| WriteError::Mcap {
            topic: None,
            source,
        })?;
        let mut w = self.out.into_inner();
        w.flush().map_err(|e| WriteError::Mcap {
            topic: None,
            source: mcap::McapError::Io(e),
        })?;
        Ok(w)
    }
}
