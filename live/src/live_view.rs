//! `subtrack run`'s live view: the official Foxglove SDK's WebSocket server
//! (subprotocol `foxglove.sdk.v1`, the `foxglove.websocket.v1` protocol under its new
//! name; current Foxglove and foxglove_bridge 3 speak it) serving, while the robot
//! runs, the topics `subtrack replay` writes to its output file, and the run's health
//! (`/subtrack/health`, JSON) once a second.
//!
//! One mapping from a cycle to its messages serves both: the server's channels are fed
//! by [`OutputWriter::publish`], the function replay writes its file with, through a
//! [`FoxgloveSink`] that logs to the SDK's channels instead of an MCAP file. So a viewer
//! sees the channels (topic, schema, encoding) and the bytes replay of the recording
//! would write for the same cycles.
//!
//! The control loop never waits for it. The loop hands each event packet and each cycle
//! to a bounded queue with `try_send` and goes on; when the queue
//! is full the item is dropped and counted. A thread of its own turns the items into
//! messages (the event images are rendered there) and logs them; the SDK queues each
//! message per client and drops the oldest when a client falls behind
//! (`WebSocketServer`'s buffering, `send_lossy` in the SDK's `connected_client`), so a
//! slow client costs the loop nothing and one that disconnects is simply forgotten.
//! Without a connected client the loop hands over nothing (an atomic load per message)
//! but the first cycle, whose static frame tree the thread keeps and sends again every
//! [`LATCH_EVERY`], byte for byte as the file has it once. So the images' event history
//! starts when a client connects: the first image after that may lack the events of
//! its window that came before (replay of the recording has them).

use crate::LiveError;
use foxglove::{Context, PartialMetadata, RawChannel, Schema, WebSocketServer};
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use subtrack_perception::fusion::CycleOutput;
use subtrack_perception::replay::output::TOPIC_TF_STATIC;
use subtrack_perception::replay::{FoxgloveSink, OutputWriter, ReplayConfig, WriteError};
use subtrack_perception::ros::EventPacket;

/// Items the queue between the control loop and the view's thread holds at most.
pub const QUEUE: usize = 256;
/// How often the static frame tree is sent again, so that a viewer that connects late
/// still gets it (the file writes it once, at the first cycle).
pub const LATCH_EVERY: Duration = Duration::from_secs(1);

/// What the control loop hands over.
enum Item {
    /// An event packet (CDR) fed to the node at this log time, ns.
    Events { log_ns: u64, cdr: Vec<u8> },
    /// A cycle of the node.
    Cycle(Box<CycleOutput>),
    /// The run's health JSON (`/subtrack/health`) at this log time.
    Health { t_ns: u64, json: String },
}

/// What the live view did, for the run's report.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ViewReport {
    /// Cycles turned into messages (with a client connected).
    pub cycles: u64,
    /// Items the control loop dropped because the queue was full.
    pub dropped: u64,
    /// Items that could not be turned into messages (encoding errors).
    pub errors: u64,
}

/// How often the view's thread looks whether a client is connected when nothing comes.
const POLL: Duration = Duration::from_millis(100);

/// A running live view.
pub struct LiveView {
    tx: Option<SyncSender<Item>>,
    thread: Option<JoinHandle<ViewReport>>,
    address: SocketAddr,
    dropped: AtomicU64,
    /// Whether a client is connected (set by the view's thread): without one the loop
    /// hands over nothing but the first cycle, so an absent viewer costs an atomic load.
    watched: Arc<AtomicBool>,
    first_sent: AtomicBool,
}

impl LiveView {
    /// Starts the server on `address` (port 0: any free one) and its thread, which
    /// turns cycles into messages with `pipeline`'s frames and sensor rig.
    pub fn start(address: SocketAddr, pipeline: &ReplayConfig) -> Result<Self, LiveError> {
        let ctx = Context::new();
        let server = WebSocketServer::new()
            .name("subtrack run")
            .context(&ctx)
            .bind(address.ip().to_string(), address.port())
            .start_blocking()
            .map_err(|e| LiveError::LiveView {
                address,
                reason: e.to_string(),
            })?;
        let bound = SocketAddr::new(address.ip(), server.port());
        let (tx, rx) = std::sync::mpsc::sync_channel(QUEUE);
        let writer = OutputWriter::new(pipeline);
        let watched = Arc::new(AtomicBool::new(false));
        let w2 = watched.clone();
        let thread = std::thread::Builder::new()
            .name("live-view".into())
            .spawn(move || {
                let mut sink = ServerSink::new(ctx);
                let has_client = || {
                    let yes = server.client_count() > 0;
                    w2.store(yes, Ordering::Relaxed);
                    yes
                };
                let report = serve(&rx, &mut sink, writer, has_client);
                // Clients still connected are closed (their tasks aborted).
                drop(server.stop());
                report
            })
            .map_err(|source| LiveError::Thread {
                input: "live view",
                source,
            })?;
        Ok(Self {
            tx: Some(tx),
            thread: Some(thread),
            address: bound,
            dropped: AtomicU64::new(0),
            watched,
            first_sent: AtomicBool::new(false),
        })
    }

    /// Where it listens (the bound port when 0 was asked for).
    pub fn address(&self) -> SocketAddr {
        self.address
    }

    fn hand(&self, item: Item) {
        if let Some(tx) = &self.tx
            && let Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) = tx.try_send(item)
        {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Whether a client is connected (as the view's thread last saw it).
    pub fn watched(&self) -> bool {
        self.watched.load(Ordering::Relaxed)
    }

    /// Hands over an event packet fed to the node at log time `log_ns` (for the images),
    /// while a client is connected. `cdr` is only called then.
    pub fn events(&self, log_ns: u64, cdr: impl FnOnce() -> Vec<u8>) {
        if self.watched() {
            self.hand(Item::Events { log_ns, cdr: cdr() });
        }
    }

    /// Hands over a cycle of the node, while a client is connected; the first always (it
    /// carries the static frame tree, kept for viewers that come later).
    pub fn cycle(&self, c: &CycleOutput) {
        if self.watched() || !self.first_sent.swap(true, Ordering::Relaxed) {
            self.hand(Item::Cycle(Box::new(c.clone())));
        }
    }

    /// Hands over the run's health JSON (`/subtrack/health`, once a second) logged at
    /// `t_ns`, while a client is connected.
    pub fn health(&self, t_ns: u64, json: String) {
        if self.watched() {
            self.hand(Item::Health { t_ns, json });
        }
    }

    /// Lets the thread finish what it was handed, stops the server, and reports.
    pub fn stop(mut self) -> ViewReport {
        self.tx = None;
        let mut report = self
            .thread
            .take()
            .and_then(|t| t.join().ok())
            .unwrap_or_default();
        report.dropped = self.dropped.load(Ordering::Relaxed);
        report
    }
}

/// The view's thread: items in, messages out, the static tree again every
/// [`LATCH_EVERY`], until the control loop lets go of the queue.
fn serve(
    rx: &Receiver<Item>,
    sink: &mut ServerSink,
    mut writer: OutputWriter,
    has_client: impl Fn() -> bool,
) -> ViewReport {
    let mut report = ViewReport::default();
    let mut latched_at = Instant::now();
    loop {
        let watched = has_client();
        match rx.recv_timeout(POLL) {
            Ok(Item::Events { log_ns, cdr }) => match EventPacket::decode(&cdr) {
                // The stamp the node was given (`run::stamp_us`, replay's rule).
                Ok(p) => writer.observe_events(crate::run::stamp_us(&p.header, log_ns), &p),
                Err(_) => report.errors += 1,
            },
            // The first cycle always: it carries the static tree, kept for late viewers.
            Ok(Item::Cycle(c)) if report.cycles == 0 || watched => match writer.publish(sink, &c) {
                Ok(()) => report.cycles += 1,
                Err(_) => report.errors += 1,
            },
            Ok(Item::Cycle(_)) => {}
            Ok(Item::Health { t_ns, json }) => {
                if sink.log_health(t_ns, &json).is_err() {
                    report.errors += 1;
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return report,
        }
        if latched_at.elapsed() >= LATCH_EVERY {
            latched_at = Instant::now();
            sink.relatch();
        }
    }
}

/// A [`FoxgloveSink`] that logs to the SDK's channels (one per topic, made at its first
/// message with the schema and encoding the file writer gives it).
struct ServerSink {
    ctx: Arc<Context>,
    channels: BTreeMap<String, Arc<RawChannel>>,
    buf: Vec<u8>,
    /// The last `/tf_static` message and its log time, sent again every [`LATCH_EVERY`].
    latched: Option<(u64, Vec<u8>)>,
}

impl ServerSink {
    fn new(ctx: Arc<Context>) -> Self {
        Self {
            ctx,
            channels: BTreeMap::new(),
            buf: Vec::new(),
            latched: None,
        }
    }

    /// The channel of `topic`, made with `schema` and `encoding` at its first use.
    fn channel(
        &mut self,
        topic: &str,
        schema: Schema,
        encoding: &str,
    ) -> Result<Arc<RawChannel>, WriteError> {
        if let Some(c) = self.channels.get(topic) {
            return Ok(c.clone());
        }
        let c = self
            .ctx
            .channel_builder(topic)
            .message_encoding(encoding)
            .schema(schema)
            .build_raw()
            .map_err(|e| WriteError::Encode(format!("live view channel {topic}: {e}")))?;
        self.channels.insert(topic.to_owned(), c.clone());
        Ok(c)
    }

    fn log(&mut self, c: &RawChannel, t_ns: u64) {
        if c.topic() == TOPIC_TF_STATIC {
            self.latched = Some((t_ns, self.buf.clone()));
        }
        c.log_with_meta(&self.buf, PartialMetadata::with_log_time(t_ns));
    }

    /// `/subtrack/health`: the run's health JSON, as the recording has it, with its JSON
    /// Schema (`run::HEALTH_SCHEMA`).
    fn log_health(&mut self, t_ns: u64, json: &str) -> Result<(), WriteError> {
        use crate::run::{HEALTH_SCHEMA, HEALTH_SCHEMA_NAME, TOPIC_HEALTH};
        let s = Schema::new(HEALTH_SCHEMA_NAME, "jsonschema", HEALTH_SCHEMA.as_bytes());
        let c = self.channel(TOPIC_HEALTH, s, "json")?;
        self.buf.clear();
        self.buf.extend_from_slice(json.as_bytes());
        self.log(&c, t_ns);
        Ok(())
    }

    fn relatch(&self) {
        if let (Some((t_ns, data)), Some(c)) = (&self.latched, self.channels.get(TOPIC_TF_STATIC)) {
            c.log_with_meta(data, PartialMetadata::with_log_time(*t_ns));
        }
    }
}

impl FoxgloveSink for ServerSink {
    fn write_foxglove<T: foxglove::Encode>(
        &mut self,
        topic: &str,
        t_ns: u64,
        msg: &T,
    ) -> Result<(), WriteError> {
        let schema = T::get_schema().ok_or_else(|| {
            WriteError::UnknownSchema(format!("(no SDK schema for topic {topic})"))
        })?;
        let c = self.channel(topic, schema, &T::get_message_encoding())?;
        self.buf.clear();
        msg.encode(&mut self.buf)
            .map_err(|e| WriteError::Encode(format!("topic {topic}: {e}")))?;
        self.log(&c, t_ns);
        Ok(())
    }

    fn write_json<T: serde::Serialize>(
        &mut self,
        topic: &str,
        schema: &str,
        schema_json: &str,
        t_ns: u64,
        msg: &T,
    ) -> Result<(), WriteError> {
        let s = Schema::new(schema, "jsonschema", schema_json.as_bytes().to_vec());
        let c = self.channel(topic, s, "json")?;
        self.buf.clear();
        serde_json::to_writer(&mut self.buf, msg).map_err(|source| WriteError::Json {
            schema: schema.to_owned(),
            source,
        })?;
        self.log(&c, t_ns);
        Ok(())
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_taken_port_is_an_error_naming_the_address() {
        let cfg = ReplayConfig::default();
        let first = LiveView::start("127.0.0.1:0".parse().unwrap(), &cfg).unwrap();
        let taken = first.address();
        assert_ne!(taken.port(), 0, "the bound port is reported");
        let e = LiveView::start(taken, &cfg).err().unwrap();
        assert!(
            matches!(e, LiveError::LiveView { address, .. } if address == taken),
            "{e}"
        );
        assert!(e.to_string().contains(&taken.to_string()), "{e}");
        // Nothing handed over, nothing served; stopping returns at once.
        assert!(!first.watched());
        assert_eq!(first.stop(), ViewReport::default());
    }
}
