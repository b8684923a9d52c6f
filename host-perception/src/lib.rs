#![doc = include_str!("../README.md")]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod events;
pub mod fusion;
pub mod lidar;
pub mod ouster;
pub mod outfile;
pub mod replay;
pub mod ros;
