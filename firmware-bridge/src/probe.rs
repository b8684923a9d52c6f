//! `subtrack mavlink probe`: listen to an autopilot for a while and describe it — the
//! first thing to run on a new robot (std only).
//!
//! The probe sends only our HEARTBEAT (so a `udpout` peer learns our address); it never
//! streams setpoints or sends commands.

use std::string::{String, ToString};
use std::time::{Duration, Instant};
use std::vec::Vec;

use mavlink::dialects::common::{MavAutopilot, MavType};

use crate::bridge::{Bridge, BridgeError, HeardComponent};
use crate::link::{AutopilotStatus, Event, LinkConfig, PoseFix};
use crate::transport::Endpoint;
use crate::wire::ParserStats;

/// What the probe found.
#[derive(Debug, Clone)]
pub struct ProbeReport {
    /// The endpoint probed.
    pub endpoint: String,
    /// How long it listened, in seconds.
    pub seconds: f64,
    /// The configured autopilot (system, component).
    pub autopilot_id: (u8, u8),
    /// The autopilot's latest heartbeat, if it was heard.
    pub autopilot: Option<AutopilotStatus>,
    /// The robot pose, if ODOMETRY or LOCAL_POSITION_NED + ATTITUDE came.
    pub pose: Option<PoseFix>,
    /// Every component that sent a heartbeat.
    pub heard: Vec<((u8, u8), HeardComponent)>,
    /// Received messages per name: (name, count, rate in Hz).
    pub rates: Vec<(String, u64, f64)>,
    /// STATUSTEXTs received.
    pub status_texts: Vec<String>,
    /// What the parser skipped.
    pub parser: ParserStats,
    /// Frames rejected for signing.
    pub signature_rejected: u64,
}

/// Listens on `endpoint` for `duration` with the link configured by `cfg` (its autopilot
/// ids select which heartbeat is described; signing applies as configured).
pub fn probe(
    endpoint: &Endpoint,
    duration: Duration,
    cfg: LinkConfig,
) -> Result<ProbeReport, BridgeError> {
    let mut b = Bridge::open(endpoint, cfg)?;
    let mut status_texts = Vec::new();
    let start = Instant::now();
    b.run_for(duration, |_, e| {
        if let Event::StatusText { text, .. } = e {
            let end = text.iter().position(|&c| c == 0).unwrap_or(text.len());
            status_texts.push(String::from_utf8_lossy(&text[..end]).into_owned());
        }
    })
    .map_err(|source| BridgeError::Io {
        what: endpoint.to_string(),
        source,
    })?;
    let seconds = start.elapsed().as_secs_f64();
    let rates = b
        .rx_counts()
        .iter()
        .map(|(name, &n)| (String::from(*name), n, n as f64 / seconds.max(1e-9)))
        .collect();
    Ok(ProbeReport {
        endpoint: endpoint.to_string(),
        seconds,
        autopilot_id: (cfg.autopilot_system_id, cfg.autopilot_component_id),
        autopilot: b.link().autopilot().copied(),
        pose: b.link().pose(),
        heard: b.heard().iter().map(|(k, v)| (*k, *v)).collect(),
        rates,
        status_texts,
        parser: b.parser_stats(),
        signature_rejected: b.link().stats().signature_rejected,
    })
}

fn autopilot_name(a: MavAutopilot) -> String {
    let s = std::format!("{a:?}");
    s.trim_start_matches("MAV_AUTOPILOT_").into()
}

fn vehicle_name(v: MavType) -> String {
    let s = std::format!("{v:?}");
    s.trim_start_matches("MAV_TYPE_").into()
}

impl core::fmt::Display for ProbeReport {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        writeln!(
            f,
            "endpoint   {}  (listened {:.1} s)",
            self.endpoint, self.seconds
        )?;
        let (sys, comp) = self.autopilot_id;
        match &self.autopilot {
            Some(a) => {
                writeln!(
                    f,
                    "autopilot  sysid {sys} compid {comp}: {} on a {}",
                    autopilot_name(a.autopilot),
                    vehicle_name(a.vehicle)
                )?;
                let custom = a.base_mode.contains(
                    mavlink::dialects::common::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                );
                let mode = if a.autopilot == MavAutopilot::MAV_AUTOPILOT_PX4 && custom {
                    a.mode.name()
                } else {
                    "(not a PX4 custom mode)"
                };
                writeln!(
                    f,
                    "mode       {mode}  (custom_mode 0x{:08x}, base_mode 0x{:02x})",
                    a.custom_mode,
                    a.base_mode.bits()
                )?;
                writeln!(f, "armed      {}", if a.armed { "yes" } else { "no" })?;
                writeln!(f, "status     {:?}", a.system_status)?;
            }
            None => {
                writeln!(f, "autopilot  sysid {sys} compid {comp}: NOT HEARD")?;
                let other = self
                    .heard
                    .iter()
                    .find(|(_, h)| h.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID);
                if let Some(((s, c), h)) = other {
                    writeln!(
                        f,
                        "hint       an autopilot ({}) is at {s}/{c}: set mavlink.autopilot_system_id / autopilot_component_id",
                        autopilot_name(h.autopilot)
                    )?;
                }
            }
        }
        match &self.pose {
            Some(p) => writeln!(
                f,
                "pose       x {:.3} m, y {:.3} m, yaw {:.1}° (world frame, from {:?})",
                p.pose.x,
                p.pose.y,
                p.pose.yaw.to_degrees(),
                p.source
            )?,
            None => writeln!(
                f,
                "pose       none (no ODOMETRY, nor LOCAL_POSITION_NED + ATTITUDE)"
            )?,
        }
        if !self.heard.is_empty() {
            writeln!(f, "heartbeats from")?;
            for ((s, c), h) in &self.heard {
                writeln!(
                    f,
                    "  {s:>3}/{c:<3} {} {} ({} heartbeats)",
                    autopilot_name(h.autopilot),
                    vehicle_name(h.vehicle),
                    h.heartbeats
                )?;
            }
        }
        writeln!(f, "messages received")?;
        for (name, n, hz) in &self.rates {
            writeln!(f, "  {name:<28} {n:>6}  {hz:>7.1} Hz")?;
        }
        for t in &self.status_texts {
            writeln!(f, "statustext {t}")?;
        }
        let p = &self.parser;
        writeln!(
            f,
            "skipped    {} garbage bytes, {} bad CRC, {} unknown id, {} undecodable, {} MAVLink 1, {} signature rejected",
            p.garbage_bytes,
            p.bad_crc,
            p.unknown_id,
            p.undecodable,
            p.v1_frames,
            self.signature_rejected
        )
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::bridge::HeardComponent;
    use std::string::ToString;

    #[test]
    fn report_names_a_misconfigured_autopilot_id() {
        let r = ProbeReport {
            endpoint: "udpin:0.0.0.0:14540".into(),
            seconds: 1.0,
            autopilot_id: (1, 1),
            autopilot: None,
            pose: None,
            heard: std::vec![(
                (2, 1),
                HeardComponent {
                    autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
                    vehicle: MavType::MAV_TYPE_GROUND_ROVER,
                    heartbeats: 3
                },
            )],
            rates: std::vec![("HEARTBEAT".into(), 3, 1.0)],
            status_texts: Vec::new(),
            parser: ParserStats::default(),
            signature_rejected: 0,
        };
        let text = r.to_string();
        assert!(text.contains("NOT HEARD"), "{text}");
        assert!(text.contains("an autopilot (PX4) is at 2/1"), "{text}");
        assert!(text.contains("HEARTBEAT"), "{text}");
    }
}
