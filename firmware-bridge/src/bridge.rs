//! The link on a real transport and clock (std only): the loop that a companion process
//! or the probe runs.

use std::boxed::Box;
use std::collections::BTreeMap;
use std::io;
use std::time::{Duration, Instant};
use std::vec::Vec;

use mavlink::Message;
use mavlink::dialects::common::{MavAutopilot, MavMessage, MavType};

use crate::link::{ConfigError, Event, Link, LinkConfig};
use crate::transport::{self, Endpoint, Transport, TransportError};
use crate::wire::{Codec, ParserStats};

/// Why a [`Bridge`] could not be made.
#[derive(Debug, thiserror::Error)]
pub enum BridgeError {
    /// The link configuration breaks a rule.
    #[error("link configuration: {0}")]
    Config(ConfigError),
    /// The transport could not be opened.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// Receiving from the transport failed (not a timeout).
    #[error("link I/O on {what}: {source}")]
    Io {
        /// The endpoint, as text.
        what: std::string::String,
        /// The OS error.
        #[source]
        source: io::Error,
    },
}

/// A component that sent us a heartbeat.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeardComponent {
    /// Its autopilot field.
    pub autopilot: MavAutopilot,
    /// Its type.
    pub vehicle: MavType,
    /// How many heartbeats.
    pub heartbeats: u64,
}

/// The largest UDP payload over IPv4 (65,535 − 8 − 20 bytes): what one receive reads.
pub const MAX_DATAGRAM: usize = 65_507;

/// A [`Link`] with its codec, a transport and a monotonic clock.
pub struct Bridge {
    link: Link,
    codec: Codec,
    transport: Box<dyn Transport>,
    start: Instant,
    rx_counts: BTreeMap<&'static str, u64>,
    tx_counts: BTreeMap<&'static str, u64>,
    heard: BTreeMap<(u8, u8), HeardComponent>,
    send_errors: u64,
    unsent: u64,
}

impl core::fmt::Debug for Bridge {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Bridge")
            .field("link", &self.link)
            .finish_non_exhaustive()
    }
}

impl Bridge {
    /// Opens `endpoint` and makes a link with `cfg`. With signing configured and
    /// `timestamp_at_t0 == 0`, the signing clock is set from the system time.
    pub fn open(endpoint: &Endpoint, cfg: LinkConfig) -> Result<Self, BridgeError> {
        let t = transport::open(endpoint)?;
        Self::with_transport(t, cfg)
    }

    /// Like [`Bridge::open`] with a transport the caller made.
    pub fn with_transport(
        transport: Box<dyn Transport>,
        mut cfg: LinkConfig,
    ) -> Result<Self, BridgeError> {
        if let Some(s) = cfg.signing.as_mut()
            && s.timestamp_at_t0 == 0
        {
            s.timestamp_at_t0 = transport::signing_timestamp_now();
        }
        let link = Link::new(cfg).map_err(BridgeError::Config)?;
        Ok(Self {
            codec: Codec::new(cfg.system_id, cfg.component_id, cfg.signing),
            link,
            transport,
            start: Instant::now(),
            rx_counts: BTreeMap::new(),
            tx_counts: BTreeMap::new(),
            heard: BTreeMap::new(),
            send_errors: 0,
            unsent: 0,
        })
    }

    /// Link time now: microseconds since the bridge was made.
    pub fn now_us(&self) -> u64 {
        self.start.elapsed().as_micros() as u64
    }

    /// The link state machine.
    pub fn link(&self) -> &Link {
        &self.link
    }

    /// The link state machine, to set commands and request transitions.
    pub fn link_mut(&mut self) -> &mut Link {
        &mut self.link
    }

    /// What the parser skipped.
    pub fn parser_stats(&self) -> ParserStats {
        self.codec.parser_stats()
    }

    /// Frames received per message name, from every source.
    pub fn rx_counts(&self) -> &BTreeMap<&'static str, u64> {
        &self.rx_counts
    }

    /// Frames sent per message name.
    pub fn tx_counts(&self) -> &BTreeMap<&'static str, u64> {
        &self.tx_counts
    }

    /// Every component that sent a heartbeat, by (system, component).
    pub fn heard(&self) -> &BTreeMap<(u8, u8), HeardComponent> {
        &self.heard
    }

    /// Sends that failed at the OS level (counted, not fatal: UDP peers come and go), and
    /// frames not sent because a `udpin` endpoint had no peer yet.
    pub fn send_failures(&self) -> (u64, u64) {
        (self.send_errors, self.unsent)
    }

    /// One turn of the loop: waits up to `max_wait` for bytes, acts on every frame, then
    /// sends whatever the link has due. Returns the link's events. I/O errors other than
    /// timeouts on receive are returned; failed sends are counted.
    pub fn step(&mut self, max_wait: Duration) -> io::Result<Vec<Event>> {
        // A whole UDP datagram: a shorter buffer cuts big ones and drops their frames.
        let mut buf = [0u8; MAX_DATAGRAM];
        let n = self.transport.recv(&mut buf, max_wait)?;
        let t = self.now_us();
        let mut frames = Vec::new();
        self.codec.decode(&buf[..n], |f| frames.push(f));
        for f in frames {
            *self.rx_counts.entry(f.message.message_name()).or_default() += 1;
            if let MavMessage::HEARTBEAT(hb) = &f.message {
                let h = self
                    .heard
                    .entry((f.system_id, f.component_id))
                    .or_insert(HeardComponent {
                        autopilot: hb.autopilot,
                        vehicle: hb.mavtype,
                        heartbeats: 0,
                    });
                h.autopilot = hb.autopilot;
                h.vehicle = hb.mavtype;
                h.heartbeats += 1;
            }
            // Ignored frames are counted in the link's stats; nothing more to do here.
            let _ = self.link.handle_frame(t, &f);
        }
        let t = self.now_us();
        let poll = self.link.poll(t);
        for m in &poll.messages {
            let frame = self.codec.encode(t, m);
            match self.transport.send(frame.as_bytes()) {
                Ok(true) => *self.tx_counts.entry(m.message_name()).or_default() += 1,
                Ok(false) => self.unsent += 1,
                Err(_) => self.send_errors += 1,
            }
        }
        Ok(poll.events.into_iter().collect())
    }

    /// Sends one odometry estimate to the autopilot as MAVLink `ODOMETRY` (external
    /// vision, `MAV_FRAME_LOCAL_FRD`, covariances and `reset_counter`, the last two in the
    /// message's MAVLink 2 extension bytes): PX4's EKF2 fuses it when no GPS is there.
    /// Returns whether the frame left (a `udpin` endpoint with no peer yet sends nothing).
    pub fn send_odometry(&mut self, fix: &crate::convert::OdometryFix) -> io::Result<bool> {
        let (message, extensions) = crate::convert::odometry_message(fix);
        let message = MavMessage::ODOMETRY(message);
        let frame = self
            .codec
            .encode_extended(self.now_us(), &message, &extensions);
        let sent = self.transport.send(frame.as_bytes())?;
        if sent {
            *self.tx_counts.entry(message.message_name()).or_default() += 1;
        } else {
            self.unsent += 1;
        }
        Ok(sent)
    }

    /// Sends one message the caller built (e.g. [`Link::hold_command`]), counted like the
    /// link's own. Returns whether the frame left.
    pub fn send_message(&mut self, message: &MavMessage) -> io::Result<bool> {
        let frame = self.codec.encode(self.now_us(), message);
        let sent = self.transport.send(frame.as_bytes())?;
        if sent {
            *self.tx_counts.entry(message.message_name()).or_default() += 1;
        } else {
            self.unsent += 1;
        }
        Ok(sent)
    }

    /// Runs [`Bridge::step`] until `duration` has passed, in turns of at most 5 ms, handing
    /// each event to `on_event`.
    pub fn run_for(
        &mut self,
        duration: Duration,
        mut on_event: impl FnMut(&mut Link, Event),
    ) -> io::Result<()> {
        let end = Instant::now() + duration;
        while Instant::now() < end {
            for e in self.step(Duration::from_millis(5))? {
                on_event(&mut self.link, e);
            }
        }
        Ok(())
    }
}
