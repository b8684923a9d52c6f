//! Byte transports to the autopilot (std only): UDP in both directions and serial ports.
//!
//! Endpoints are written as URLs:
//! - `udpout:HOST:PORT` — send to the autopilot at HOST:PORT from an ephemeral local port
//!   (PX4 SITL listens on 14580: `udpout:127.0.0.1:14580`); replies come back to that port.
//! - `udpin:ADDR:PORT` — listen on ADDR:PORT and answer whoever sent the latest datagram
//!   (PX4 SITL sends to 14540: `udpin:0.0.0.0:14540`; a telemetry radio or MAVLink router
//!   pushing to us).
//! - `serial:/dev/ttyACM0:921600` — a serial device at the given baud rate, raw 8N1, no
//!   flow control. Configured with termios through `rustix`, which needs no system library
//!   (no libudev); Linux accepts arbitrary rates such as 921600.

use std::fs::{File, OpenOptions};
use std::io::{self, Read, Write};
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::os::unix::fs::OpenOptionsExt;
use std::path::PathBuf;
use std::string::{String, ToString};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use crate::signing::UNIX_TO_SIGNING_EPOCH_US;

/// Where the autopilot is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// Send to this address; listen on an ephemeral port.
    UdpOut(SocketAddr),
    /// Listen on this address; reply to the latest sender.
    UdpIn(SocketAddr),
    /// A serial device.
    Serial {
        /// Device path, e.g. `/dev/ttyACM0`.
        path: PathBuf,
        /// Baud rate, e.g. 921600.
        baud: u32,
    },
}

/// Why an endpoint URL or a transport could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// The URL is not `udpout:HOST:PORT`, `udpin:ADDR:PORT` or `serial:PATH:BAUD`.
    #[error(
        "bad endpoint '{url}': {why} (expected udpout:HOST:PORT, udpin:ADDR:PORT or serial:/dev/ttyACM0:921600)"
    )]
    BadUrl {
        /// The URL as given.
        url: String,
        /// What is wrong with it.
        why: &'static str,
    },
    /// Opening or configuring the socket or device failed.
    #[error("cannot open {what}: {source}")]
    Open {
        /// The endpoint, as text.
        what: String,
        /// The OS error.
        #[source]
        source: io::Error,
    },
}

impl std::str::FromStr for Endpoint {
    type Err = TransportError;

    fn from_str(url: &str) -> Result<Self, Self::Err> {
        let bad = |why| TransportError::BadUrl {
            url: url.to_string(),
            why,
        };
        let (scheme, rest) = url.split_once(':').ok_or_else(|| bad("no scheme"))?;
        let addr = |rest: &str| -> Result<SocketAddr, TransportError> {
            rest.to_socket_addrs()
                .map_err(|_| bad("HOST:PORT does not resolve"))?
                .next()
                .ok_or_else(|| bad("HOST:PORT does not resolve"))
        };
        match scheme {
            "udpout" | "udp-out" => Ok(Self::UdpOut(addr(rest)?)),
            "udpin" | "udp-in" => Ok(Self::UdpIn(addr(rest)?)),
            "serial" => {
                let (path, baud) = rest.rsplit_once(':').ok_or_else(|| bad("missing :BAUD"))?;
                let baud = baud.parse().map_err(|_| bad("baud rate is not a number"))?;
                if path.is_empty() {
                    return Err(bad("empty device path"));
                }
                Ok(Self::Serial {
                    path: PathBuf::from(path),
                    baud,
                })
            }
            _ => Err(bad("unknown scheme")),
        }
    }
}

impl core::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::UdpOut(a) => write!(f, "udpout:{a}"),
            Self::UdpIn(a) => write!(f, "udpin:{a}"),
            Self::Serial { path, baud } => write!(f, "serial:{}:{baud}", path.display()),
        }
    }
}

/// A byte pipe to the autopilot.
pub trait Transport: Send {
    /// Sends one frame (or a few, back to back). A UDP `udpin` transport that has not heard
    /// from anyone yet drops the bytes and returns `Ok(false)`.
    fn send(&mut self, bytes: &[u8]) -> io::Result<bool>;
    /// Waits up to about `timeout` for bytes; `Ok(0)` means none arrived in time.
    fn recv(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize>;
}

/// UDP, either direction.
#[derive(Debug)]
pub struct Udp {
    socket: UdpSocket,
    peer: Option<SocketAddr>,
    /// `udpout`: the peer is fixed; `udpin`: it follows the latest sender.
    fixed: bool,
}

impl Udp {
    /// Binds an ephemeral port on the matching wildcard (or loopback) address and sends to `peer`.
    pub fn out(peer: SocketAddr) -> io::Result<Self> {
        let local: SocketAddr = match peer {
            SocketAddr::V4(a) if a.ip().is_loopback() => "127.0.0.1:0",
            SocketAddr::V4(_) => "0.0.0.0:0",
            SocketAddr::V6(a) if a.ip().is_loopback() => "[::1]:0",
            SocketAddr::V6(_) => "[::]:0",
        }
        .parse()
        .map_err(|_| io::Error::other("bad local address"))?;
        Ok(Self {
            socket: UdpSocket::bind(local)?,
            peer: Some(peer),
            fixed: true,
        })
    }

    /// Listens on `addr` and answers the latest sender.
    pub fn listen(addr: SocketAddr) -> io::Result<Self> {
        Ok(Self {
            socket: UdpSocket::bind(addr)?,
            peer: None,
            fixed: false,
        })
    }

    /// The local address (useful when bound to port 0).
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// The address datagrams go to, if known.
    pub fn peer(&self) -> Option<SocketAddr> {
        self.peer
    }
}

fn timed_out(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
    )
}

impl Transport for Udp {
    fn send(&mut self, bytes: &[u8]) -> io::Result<bool> {
        match self.peer {
            Some(p) => {
                self.socket.send_to(bytes, p)?;
                Ok(true)
            }
            None => Ok(false),
        }
    }

    fn recv(&mut self, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
        self.socket
            .set_read_timeout(Some(timeout.max(Duration::from_micros(100))))?;
        match self.socket.recv_from(buf) {
            Ok((n, from)) => {
                if !self.fixed {
                    self.peer = Some(from);
                }
                Ok(n)
            }
            // A signal (SIGINT/SIGTERM caught by a flag handler) interrupting the wait is
            // not an error: nothing was received, the caller's loop sees its flag.
            Err(e) if timed_out(&e) || e.kind() == io::ErrorKind::Interrupted => Ok(0),
            // An ICMP "port unreachable" from an earlier send (peer not up yet) is not a
            // reason to stop; report nothing received.
            Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => Ok(0),
            Err(e) => Err(e),
        }
    }
}

/// A serial device in raw mode. Reads return after 0.1 s without data (termios `VTIME`),
/// so `recv` timeouts are rounded to that granularity.
#[derive(Debug)]
pub struct Serial {
    file: File,
}

impl Serial {
    /// Opens `path` at `baud`, 8N1 raw, no flow control.
    pub fn open(path: &std::path::Path, baud: u32) -> io::Result<Self> {
        use rustix::termios::{self, ControlModes, OptionalActions, SpecialCodeIndex};
        let file = OpenOptions::new()
            .read(true)
            .write(true)
            .custom_flags(rustix::fs::OFlags::NOCTTY.bits() as i32)
            .open(path)?;
        let mut t = termios::tcgetattr(&file)?;
        t.make_raw();
        t.control_modes |= ControlModes::CLOCAL | ControlModes::CREAD;
        t.control_modes &= !ControlModes::CRTSCTS;
        t.set_speed(baud)?;
        t.special_codes[SpecialCodeIndex::VMIN] = 0;
        t.special_codes[SpecialCodeIndex::VTIME] = 1;
        termios::tcsetattr(&file, OptionalActions::Now, &t)?;
        Ok(Self { file })
    }
}

impl Transport for Serial {
    fn send(&mut self, bytes: &[u8]) -> io::Result<bool> {
        self.file.write_all(bytes)?;
        Ok(true)
    }

    fn recv(&mut self, buf: &mut [u8], _timeout: Duration) -> io::Result<usize> {
        match self.file.read(buf) {
            Ok(n) => Ok(n),
            Err(e) if timed_out(&e) || e.kind() == io::ErrorKind::Interrupted => Ok(0),
            Err(e) => Err(e),
        }
    }
}

/// Opens the transport an endpoint names.
pub fn open(endpoint: &Endpoint) -> Result<std::boxed::Box<dyn Transport>, TransportError> {
    let err = |source| TransportError::Open {
        what: endpoint.to_string(),
        source,
    };
    Ok(match endpoint {
        Endpoint::UdpOut(a) => std::boxed::Box::new(Udp::out(*a).map_err(err)?),
        Endpoint::UdpIn(a) => std::boxed::Box::new(Udp::listen(*a).map_err(err)?),
        Endpoint::Serial { path, baud } => {
            std::boxed::Box::new(Serial::open(path, *baud).map_err(err)?)
        }
    })
}

/// The MAVLink signing timestamp for "now" (10 µs units since 2015-01-01), for
/// [`crate::signing::SigningConfig::timestamp_at_t0`] when link time starts now.
pub fn signing_timestamp_now() -> u64 {
    let unix_us = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64);
    unix_us.saturating_sub(UNIX_TO_SIGNING_EPOCH_US) / 10
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn urls_parse() {
        assert_eq!(
            "udpout:127.0.0.1:14540".parse::<Endpoint>().unwrap(),
            Endpoint::UdpOut("127.0.0.1:14540".parse().unwrap())
        );
        assert_eq!(
            "udpin:0.0.0.0:14550".parse::<Endpoint>().unwrap(),
            Endpoint::UdpIn("0.0.0.0:14550".parse().unwrap())
        );
        assert_eq!(
            "serial:/dev/ttyACM0:921600".parse::<Endpoint>().unwrap(),
            Endpoint::Serial {
                path: "/dev/ttyACM0".into(),
                baud: 921_600
            }
        );
        for bad in [
            "tcp:1.2.3.4:5",
            "udpout:nohost",
            "serial:/dev/ttyACM0",
            "serial::9600",
            "serial:/dev/x:fast",
            "nonsense",
        ] {
            assert!(bad.parse::<Endpoint>().is_err(), "{bad}");
        }
        let e = "serial:/dev/ttyUSB0:57600".parse::<Endpoint>().unwrap();
        assert_eq!(e.to_string(), "serial:/dev/ttyUSB0:57600");
    }

    #[test]
    fn udp_loopback_round_trip_and_udpin_learns_its_peer() {
        let mut server = Udp::listen("127.0.0.1:0".parse().unwrap()).unwrap();
        assert!(!server.send(b"x").unwrap(), "no peer yet");
        let mut client = Udp::out(server.local_addr().unwrap()).unwrap();
        assert!(client.send(b"hello").unwrap());
        let mut buf = [0u8; 16];
        let n = server.recv(&mut buf, Duration::from_secs(2)).unwrap();
        assert_eq!(&buf[..n], b"hello");
        assert!(server.send(b"back").unwrap());
        let n = client.recv(&mut buf, Duration::from_secs(2)).unwrap();
        assert_eq!(&buf[..n], b"back");
        assert_eq!(
            client.recv(&mut buf, Duration::from_millis(20)).unwrap(),
            0,
            "timeout is not an error"
        );
    }

    #[test]
    fn serial_round_trip_through_a_pseudo_terminal() {
        use rustix::pty::{OpenptFlags, grantpt, openpt, ptsname, unlockpt};
        let master = openpt(OpenptFlags::RDWR | OpenptFlags::NOCTTY).unwrap();
        grantpt(&master).unwrap();
        unlockpt(&master).unwrap();
        let name = ptsname(&master, std::vec::Vec::new()).unwrap();
        let path = std::path::PathBuf::from(name.to_str().unwrap());
        let url = std::format!("serial:{}:921600", path.display());
        let mut serial = Serial::open(&path, 921_600).unwrap();
        let speed = rustix::termios::tcgetattr(&serial.file)
            .unwrap()
            .output_speed();
        assert_eq!(speed, 921_600, "{url}");
        let mut master = File::from(master);
        let mut buf = [0u8; 64];
        assert_eq!(
            serial.recv(&mut buf, Duration::from_millis(100)).unwrap(),
            0,
            "VTIME timeout"
        );
        master.write_all(&[0xFD, 0x00, 0x0A, 0xFF]).unwrap();
        let n = serial.recv(&mut buf, Duration::from_millis(100)).unwrap();
        assert_eq!(
            &buf[..n],
            &[0xFD, 0x00, 0x0A, 0xFF],
            "raw mode: no byte translated"
        );
        assert!(serial.send(&[1, 2, 0x0D, 0x0A]).unwrap());
        let n = master.read(&mut buf).unwrap();
        assert_eq!(&buf[..n], &[1, 2, 0x0D, 0x0A]);
    }

    #[test]
    fn serial_open_failure_names_the_device() {
        let e = open(&"serial:/dev/does-not-exist:921600".parse().unwrap())
            .err()
            .unwrap();
        assert!(e.to_string().contains("/dev/does-not-exist"), "{e}");
    }

    #[test]
    fn signing_timestamp_is_after_2025() {
        // 2025-01-01 is 10 years after the signing epoch: 315.6e6 s → 3.156e13 units.
        assert!(signing_timestamp_now() > 31_560_000_000_000);
    }
}
