#![doc = include_str!("../README.md")]
#![no_std]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

#[cfg(any(feature = "std", test))]
extern crate std;

#[cfg(all(feature = "std", feature = "embedded"))]
compile_error!(
    "subtrack-bridge: features `std` and `embedded` are mutually exclusive (they select \
     incompatible back ends of the `mavlink` crate); host builds use `std`, firmware builds \
     use `--no-default-features --features embedded`"
);

pub mod convert;
pub mod link;
pub mod params;
pub mod profile;
pub mod px4;
pub mod signing;
pub mod wire;

#[cfg(feature = "std")]
pub mod bridge;
#[cfg(feature = "std")]
pub mod probe;
#[cfg(feature = "sim")]
pub mod sim;
#[cfg(feature = "std")]
pub mod transport;

pub use convert::{Limits, Sanitized, VelocityCommand};
pub use link::{Event, Link, LinkConfig, LinkState, Poll, TransitionError};
pub use profile::{AutopilotKind, Profile, Px4RoverGains};
pub use px4::Px4Mode;
pub use signing::{SigningConfig, SigningKey};
pub use wire::{Codec, Encoder, Frame, FrameParser, ParserStats};

/// The `mavlink` crate's common dialect, re-exported so callers use the same version.
pub use mavlink::dialects::common;
