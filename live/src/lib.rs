#![doc = include_str!("../README.md")]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod cmd_vel;
mod error;
pub mod input;
pub mod listen;
pub mod live_view;
pub mod ouster;
pub mod publish;
pub mod recorder;
pub mod run;
pub mod stats;
pub mod watchdog;

pub use error::LiveError;
pub use input::{InputPlan, Sample, SourcePlan, plan};
pub use listen::{ListenOptions, ListenReport, listen};
