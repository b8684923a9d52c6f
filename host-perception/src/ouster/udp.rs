//! The live receiver: a UDP socket on the sensor's lidar port (7502 by default),
//! with its receive buffer raised so a scan's burst of packets is not dropped by the
//! kernel while a frame is being clustered.
//!
//! [`OusterReceiver::receive`] blocks until at least one frame ends or the socket is
//! silent for the configured timeout (then the partial frame, if any, is handed out
//! as [`Completion::Flush`](super::Completion::Flush)); it never spins and never
//! swallows an I/O error. Run it on its own thread and send the results on.
//! The IMU port (7503) is not read: subtrack takes the robot's motion from odometry.

use super::frame::{Assembler, FrameInfo, FrameSink, FrameStats};
use std::io::ErrorKind;
use std::net::{IpAddr, SocketAddr, UdpSocket};
use std::time::Duration;
use thiserror::Error;

/// A socket that cannot be opened or read.
#[derive(Debug, Error)]
pub enum UdpError {
    /// Binding the address failed.
    #[error("cannot bind the Ouster lidar socket {addr}: {source}")]
    Bind {
        /// The address.
        addr: SocketAddr,
        /// The error.
        source: std::io::Error,
    },
    /// Setting a socket option failed.
    #[error("cannot set {option} on the Ouster lidar socket: {source}")]
    Option {
        /// The option.
        option: &'static str,
        /// The error.
        source: std::io::Error,
    },
    /// Receiving failed.
    #[error("receiving on the Ouster lidar socket {addr} failed: {source}")]
    Recv {
        /// The local address.
        addr: SocketAddr,
        /// The error.
        source: std::io::Error,
    },
}

/// Where and how to listen.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReceiverConfig {
    /// Local address (`0.0.0.0:7502`: the sensor's default `udp_port_lidar`).
    pub bind: SocketAddr,
    /// Accept only datagrams from this address (two sensors on one port); `None`: any.
    pub source: Option<IpAddr>,
    /// Receive buffer asked for, bytes (the kernel may grant less; see
    /// [`OusterReceiver::recv_buffer_bytes`]).
    pub recv_buffer_bytes: usize,
    /// Silence after which the partial frame is handed out and `receive` returns.
    pub timeout: Duration,
}

impl Default for ReceiverConfig {
    fn default() -> Self {
        Self {
            bind: SocketAddr::from(([0, 0, 0, 0], 7502)),
            source: None,
            // Two seconds of an OS0-128 at 2048x10 in RNG19 (≈ 32 MB/s) is 64 MiB; 16 MiB
            // holds half a second, many scans' worth of a stall.
            recv_buffer_bytes: 16 << 20,
            timeout: Duration::from_millis(200),
        }
    }
}

/// Datagram counts of the socket (the assembler's [`FrameStats`] count the packets).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct ReceiveSummary {
    /// Datagrams read.
    pub datagrams: u64,
    /// Datagrams from another source than the configured one (ignored).
    pub foreign: u64,
    /// Frames handed out.
    pub frames: u64,
    /// Times the socket was silent for the timeout.
    pub timeouts: u64,
}

/// Largest UDP payload.
const MAX_DATAGRAM: usize = 65_536;

/// A live Ouster lidar input: socket plus [`Assembler`].
#[derive(Debug)]
pub struct OusterReceiver<S> {
    socket: UdpSocket,
    local: SocketAddr,
    source: Option<IpAddr>,
    assembler: Assembler<S>,
    buf: Vec<u8>,
    granted: usize,
    totals: ReceiveSummary,
}

impl<S: FrameSink> OusterReceiver<S> {
    /// Binds `cfg.bind`, raises the receive buffer (forced past `net.core.rmem_max` when
    /// the process may, otherwise up to it) and sets the timeout.
    pub fn bind(cfg: &ReceiverConfig, assembler: Assembler<S>) -> Result<Self, UdpError> {
        let socket = UdpSocket::bind(cfg.bind).map_err(|source| UdpError::Bind {
            addr: cfg.bind,
            source,
        })?;
        let option = |option| move |source| UdpError::Option { option, source };
        let granted =
            raise_recv_buffer(&socket, cfg.recv_buffer_bytes).map_err(option("SO_RCVBUF"))?;
        socket
            .set_read_timeout(Some(cfg.timeout.max(Duration::from_millis(1))))
            .map_err(option("SO_RCVTIMEO"))?;
        let local = socket.local_addr().map_err(option("local address"))?;
        Ok(Self {
            socket,
            local,
            source: cfg.source,
            assembler,
            buf: vec![0; MAX_DATAGRAM],
            granted,
            totals: ReceiveSummary::default(),
        })
    }

    /// The bound address (its port, when bound to port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.local
    }

    /// The receive buffer the kernel granted, bytes (Linux reports twice the payload
    /// room, its bookkeeping included).
    pub fn recv_buffer_bytes(&self) -> usize {
        self.granted
    }

    /// The assembler's packet and frame counts.
    pub fn stats(&self) -> &FrameStats {
        self.assembler.stats()
    }

    /// The socket's datagram counts since `bind`.
    pub fn totals(&self) -> ReceiveSummary {
        self.totals
    }

    /// The assembler (its format, last error and sink).
    pub fn assembler(&self) -> &Assembler<S> {
        &self.assembler
    }

    /// Reads datagrams until at least one frame ended (`on_frame` is called for each)
    /// or the socket was silent for the timeout (the partial frame, if any, is then
    /// flushed to `on_frame`). Gives this call's counts.
    pub fn receive(
        &mut self,
        mut on_frame: impl FnMut(&S, &FrameInfo),
    ) -> Result<ReceiveSummary, UdpError> {
        let mut now = ReceiveSummary::default();
        while now.frames == 0 {
            let (n, from) = match self.socket.recv_from(&mut self.buf) {
                Ok(r) => r,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                    now.timeouts += 1;
                    self.assembler.flush(|s, i| {
                        now.frames += 1;
                        on_frame(s, i);
                    });
                    break;
                }
                Err(source) => {
                    return Err(UdpError::Recv {
                        addr: self.local,
                        source,
                    });
                }
            };
            now.datagrams += 1;
            if self.source.is_some_and(|s| s != from.ip()) {
                now.foreign += 1;
                continue;
            }
            let data = self.buf.get(..n).unwrap_or_default();
            self.assembler.push(data, |s, i| {
                now.frames += 1;
                on_frame(s, i);
            });
        }
        self.totals.datagrams += now.datagrams;
        self.totals.foreign += now.foreign;
        self.totals.frames += now.frames;
        self.totals.timeouts += now.timeouts;
        Ok(now)
    }
}

/// Asks for `bytes` of receive buffer (forced when permitted) and gives what was
/// granted.
fn raise_recv_buffer(socket: &UdpSocket, bytes: usize) -> std::io::Result<usize> {
    use rustix::net::sockopt;
    if sockopt::set_socket_recv_buffer_size_force(socket, bytes).is_err() {
        sockopt::set_socket_recv_buffer_size(socket, bytes)?;
    }
    Ok(sockopt::socket_recv_buffer_size(socket)?)
}
