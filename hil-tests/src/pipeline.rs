//! Adapters that plug the real decoders, detector and NMPC into the fusion node's
//! traits: event packets are decoded from their EVT 3.0 bytes by the perception
//! crate's decoder and clustered by its detector; the controller is the core's NMPC.

use subtrack_core::nmpc::{Nmpc, NmpcParams, Target, Twist};
use subtrack_core::reference::Reference;
use subtrack_core::{CoreError, Pose2, TimeUs};
use subtrack_perception::events::detector::{Detector, DetectorConfig, Window};
use subtrack_perception::events::evt3::Decoder;
use subtrack_perception::events::{Event, EventSink, Geometry};
use subtrack_perception::fusion::{Command, ControlOutput, Controller, EventSource, EventWindow};
use subtrack_perception::ros::EventPacket;

/// An [`EventSource`] made of the EVT 3.0 decoder and the event detector, carrying the
/// decoder's state across packets as a live stream needs.
pub struct Evt3Source {
    cfg: DetectorConfig,
    decoder: Option<Decoder>,
    detector: Detector,
    batch: Vec<Event>,
    /// Events decoded so far.
    pub events: u64,
}

impl Evt3Source {
    /// A source for a sensor of `cfg.geometry` with the detector settings `cfg`.
    pub fn new(cfg: DetectorConfig) -> Result<Self, String> {
        Ok(Self {
            detector: Detector::new(&cfg).map_err(|e| format!("event detector: {e}"))?,
            cfg,
            decoder: None,
            batch: Vec::new(),
            events: 0,
        })
    }
}

fn window_of(w: &Window<'_>) -> EventWindow {
    EventWindow {
        t_start_us: w.t_start,
        t_end_us: w.t_end,
        centroids: w.clusters.iter().map(|c| c.centroid()).collect(),
    }
}

struct Collect<'a>(&'a mut Vec<Event>);

impl EventSink for Collect<'_> {
    fn event(&mut self, e: Event) {
        self.0.push(e);
    }
}

impl EventSource for Evt3Source {
    fn push_packet(
        &mut self,
        _t_us: TimeUs,
        packet: &EventPacket<'_>,
        out: &mut Vec<EventWindow>,
    ) -> Result<(), String> {
        if packet.encoding != "evt3" {
            return Err(format!("encoding '{}' is not evt3", packet.encoding));
        }
        let g = self.cfg.geometry;
        if packet.width != u32::from(g.width) || packet.height != u32::from(g.height) {
            return Err(format!(
                "packet is {}x{}, the detector expects {}x{}",
                packet.width, packet.height, g.width, g.height
            ));
        }
        let dec = self.decoder.get_or_insert_with(|| Decoder::new(g));
        self.batch.clear();
        let r = dec.decode(&packet.events, &mut Collect(&mut self.batch));
        self.events += self.batch.len() as u64;
        self.detector
            .push_slice(&self.batch, |w| out.push(window_of(w)));
        r.map_err(|e| format!("EVT3: {e}"))
    }

    fn flush(&mut self, out: &mut Vec<EventWindow>) {
        self.detector.finish(|w| out.push(window_of(w)));
    }
}

/// The core's NMPC behind the fusion node's [`Controller`] trait; it remembers the
/// previous command for the rate limits and warm start.
pub struct NmpcController {
    nmpc: Nmpc<f32>,
    u_prev: Twist<f32>,
}

impl NmpcController {
    /// A controller with validated parameters.
    pub fn new(params: NmpcParams) -> Result<Self, CoreError> {
        Ok(Self {
            nmpc: Nmpc::new(params)?,
            u_prev: Twist::default(),
        })
    }

    /// The parameters in use.
    pub fn params(&self) -> &NmpcParams {
        self.nmpc.params()
    }
}

impl Controller for NmpcController {
    fn control(
        &mut self,
        _t_us: TimeUs,
        pose: &Pose2,
        reference: &Reference,
    ) -> Result<ControlOutput, CoreError> {
        let target = Target::from(reference);
        let sol = self.nmpc.solve(pose, self.u_prev, &target)?;
        self.u_prev = sol.command;
        Ok(ControlOutput {
            command: Command {
                v: sol.command.v,
                omega: sol.command.omega,
            },
            path: sol
                .states
                .iter()
                .map(|s| Pose2::new(s.x, s.y, s.yaw))
                .collect(),
            status: match sol.status {
                subtrack_core::nmpc::SolveStatus::Converged => "converged",
                subtrack_core::nmpc::SolveStatus::IterationLimit => "iteration_limit",
                subtrack_core::nmpc::SolveStatus::Infeasible => "infeasible",
                subtrack_core::nmpc::SolveStatus::NumericalError => "numerical_error",
            },
        })
    }
}

/// The detector settings for a camera of `geometry` watching a LiDAR at `scan_hz`.
pub fn detector_config(geometry: Geometry, scan_hz: f64) -> DetectorConfig {
    let mut c = DetectorConfig::new(geometry);
    c.window_us = (1e6 / scan_hz).round() as u64;
    if scan_hz > 15.0 {
        c.filter.band = subtrack_perception::events::filter::Band::OUSTER_20HZ;
    }
    c
}
