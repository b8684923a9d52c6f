//! The Ouster UDP input: packets decoded with the sensor's metadata, each frame
//! handed over as the PointCloud2 ouster-ros publishes (for recording and replay).

use crate::LiveError;
use crate::input::{Event, Sample};
use std::net::{IpAddr, SocketAddr};
use std::path::Path;
use std::sync::mpsc::SyncSender;
use std::sync::{
    Arc,
    atomic::{AtomicBool, Ordering},
};
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use subtrack_config::OusterUdpInput;
use subtrack_perception::ouster::{
    Assembler, Frame, FrameInfo, OusterReceiver, PointFrame, ReceiverConfig, SensorMetadata,
    XyzLut, frame_to_cloud,
};

/// An opened Ouster input: the socket bound, the metadata read.
pub struct OusterInput {
    rx: OusterReceiver<Frame>,
    meta: SensorMetadata,
    lut: XyzLut,
}

fn err(input: &'static str, reason: impl std::fmt::Display) -> LiveError {
    LiveError::Ouster {
        input,
        reason: reason.to_string(),
    }
}

/// Reads the metadata and binds the lidar port of `cfg`.
pub fn open(input: &'static str, cfg: &OusterUdpInput) -> Result<OusterInput, LiveError> {
    let meta = SensorMetadata::from_file(Path::new(&cfg.metadata))
        .map_err(|e| err(input, format!("metadata {}: {e}", cfg.metadata)))?;
    let ip: IpAddr = cfg
        .address
        .parse()
        .map_err(|e| err(input, format!("address {}: {e}", cfg.address)))?;
    let rc = ReceiverConfig {
        bind: SocketAddr::new(ip, cfg.lidar_port),
        // Short, so the thread sees the stop flag; a partial frame is flushed then.
        timeout: Duration::from_millis(200),
        ..ReceiverConfig::default()
    };
    let frame = Frame::for_sensor(&meta);
    let rx = OusterReceiver::bind(&rc, Assembler::for_sensor(&meta, frame))
        .map_err(|e| err(input, e))?;
    let lut = XyzLut::new(&meta, PointFrame::Sensor);
    Ok(OusterInput { rx, meta, lut })
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// Receives frames until `stop` is set, sending each as a PointCloud2 [`Sample`]
/// stamped with the frame's first column time (the sensor's clock, as ouster-ros does);
/// `beat`s at every turn (at least every 200 ms, the receive timeout).
pub fn run(
    index: usize,
    mut input: OusterInput,
    tx: SyncSender<Event>,
    stop: Arc<AtomicBool>,
    beat: crate::watchdog::Beat,
) {
    while !stop.load(Ordering::Relaxed) {
        beat.beat();
        let mut out = Vec::new();
        let got = input.rx.receive(|frame, info: &FrameInfo| {
            if info.columns_received == 0 {
                return;
            }
            let stamp = info.first_timestamp;
            let cloud = frame_to_cloud(frame, &input.meta, &input.lut, PointFrame::Sensor, stamp);
            out.push((cloud.encode(), (stamp != 0).then_some(stamp)));
        });
        if let Err(e) = got {
            let _ = tx.send(Event::Failed(index, e.to_string()));
            return;
        }
        // Packets never received, counted from the frame and column ids.
        let lost = input.rx.stats().packets_lost(input.rx.assembler().format());
        for (cdr, sensor_time_ns) in out {
            let s = Sample {
                input: index,
                cdr,
                sensor_time_ns,
                receive_time_ns: now_ns(),
                lost,
            };
            if tx.send(Event::Sample(s)).is_err() {
                return;
            }
        }
    }
}
