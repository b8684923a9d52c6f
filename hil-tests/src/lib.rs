#![doc = include_str!("../README.md")]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod camera;
pub mod geom;
pub mod harness;
pub mod lidar;
pub mod metrics;
pub mod ouster;
pub mod person;
pub mod report;
pub mod rng;
pub mod scenario;
pub mod serve;
pub mod vehicle;
pub mod world;
