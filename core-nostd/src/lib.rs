#![doc = include_str!("../README.md")]
#![no_std]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod error;
pub mod follow;
pub mod frames;
pub mod nmpc;
pub mod pairing;
pub mod reference;
pub mod track;
pub mod types;

pub use error::CoreError;
pub use types::{ImageCentroid, LidarCentroid, Point2, Point3, Pose2, TimeUs, wrap_angle};
