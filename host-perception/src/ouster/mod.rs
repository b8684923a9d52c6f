//! Ouster lidar UDP packets, decoded live without ouster-sdk or ROS.
//!
//! - [`metadata`]: the sensor's metadata JSON (both the firmware 2.x flat layout and
//!   the 3.x nested one).
//! - [`packet`]: one packet's layout per profile (`LEGACY`, `RNG19_RFL8_SIG16_NIR16`,
//!   its `_DUAL`, `RNG15_RFL8_NIR8`), its checks (size, packet type, init_id, serial,
//!   CRC-64) and its columns.
//! - [`frame`]: frame assembly by measurement id and frame id, every fault counted in
//!   [`FrameStats`]; the columns go to a [`FrameSink`].
//! - Two sinks: [`Frame`] (every field, ouster-sdk's staggered layout; to a
//!   `PointCloud2` with [`frame_to_cloud`] for recording) and [`ReflectorScan`] (the
//!   live path: only bright returns, as the [`crate::lidar::KeptPoint`]s that
//!   [`crate::lidar::LidarDetector::detect_kept`] clusters).
//! - [`xyz`]: ouster-sdk's XYZ lookup, points in `os_sensor` or `os_lidar`.
//! - [`udp`]: the live receiver on a UDP socket.
//! - `encode` (feature `encode`): the sensor's side, frames to packets and the
//!   metadata JSON, for the simulator.
//!
//! ```no_run
//! use std::sync::Arc;
//! use subtrack_perception::lidar::{LidarDetector, LidarParams};
//! use subtrack_perception::ouster::*;
//!
//! let meta = SensorMetadata::from_file("os0.json".as_ref())?;
//! let params = LidarParams::default();
//! let lut = Arc::new(XyzLut::new(&meta, PointFrame::Sensor));
//! let scan = ReflectorScan::new(lut, ReflectorFilter::from_params(&params.filter)?);
//! let mut rx = OusterReceiver::bind(&ReceiverConfig::default(), Assembler::for_sensor(&meta, scan))?;
//! let mut detector = LidarDetector::new(params);
//! loop {
//!     rx.receive(|scan, info| {
//!         let d = detector.detect_kept(&scan.kept, scan.stats, scan.threshold(), 0);
//!         println!("frame {} ({:?}): {} clusters", info.frame_id, info.completion, d.clusters.len());
//!     })?;
//! }
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod cloud;
#[cfg(feature = "encode")]
pub mod encode;
pub mod fields;
pub mod frame;
pub mod metadata;
pub mod packet;
pub mod reflector;
pub mod udp;
pub mod xyz;

pub use cloud::frame_to_cloud;
#[cfg(feature = "encode")]
pub use encode::{EncodeError, PacketEncoder, SensorIdentity, metadata_json};
pub use fields::{Field, Frame};
pub use frame::{Assembler, Completion, FrameInfo, FrameSink, FrameStats};
pub use metadata::{ColumnWindow, DataFormat, LidarMode, MetadataError, Profile, SensorMetadata};
pub use packet::{Checks, Column, CrcCheck, PacketError, PacketFormat, Pixel, Sizes, crc64_xz};
pub use reflector::{ReflectorError, ReflectorFilter, ReflectorScan};
pub use udp::{OusterReceiver, ReceiveSummary, ReceiverConfig, UdpError};
pub use xyz::{PointFrame, XyzLut};

impl Checks {
    /// The checks the metadata implies: its init_id and serial number (0 = not
    /// checked) and the CRC rule of its firmware.
    pub fn for_sensor(meta: &SensorMetadata) -> Self {
        Self {
            init_id: meta.init_id,
            serial: meta.serial,
            crc: CrcCheck::for_firmware(meta.format.profile, &meta.firmware),
        }
    }
}

impl<S: FrameSink> Assembler<S> {
    /// An assembler for the sensor described by `meta`, with its checks.
    pub fn for_sensor(meta: &SensorMetadata, sink: S) -> Self {
        Self::new(
            PacketFormat::new(&meta.format),
            Checks::for_sensor(meta),
            sink,
        )
    }
}

impl Frame {
    /// An empty frame for the sensor described by `meta`.
    pub fn for_sensor(meta: &SensorMetadata) -> Self {
        Self::new(&PacketFormat::new(&meta.format))
    }
}
