//! A simulated PX4 autopilot (std only), for loopback tests and the closed-loop simulator.
//!
//! It speaks MAVLink 2 bytes, like the real thing, and models the PX4 rules the bridge
//! depends on:
//! - OFFBOARD is accepted only while setpoints have arrived for at least
//!   [`SimConfig::offboard_lead_us`] (~1 s) with no gap longer than
//!   [`SimConfig::max_setpoint_gap_us`] (PX4 wants more than 2 Hz, so 0.5 s); otherwise
//!   `MAV_CMD_DO_SET_MODE` is answered `TEMPORARILY_REJECTED`.
//! - Arming is accepted only when allowed and the setpoint stream is valid.
//! - In OFFBOARD, no setpoint for `COM_OF_LOSS_T` (1.0 s) → failsafe to Hold
//!   (AUTO.LOITER), with a `STATUSTEXT`.
//!
//! It publishes HEARTBEAT (1 Hz) and ODOMETRY (30 Hz by default) from a pose the caller
//! supplies in the core's world frame, and reports the velocity it is being commanded in
//! the core's convention, which a simulator integrates. Faults for tests: silence
//! (heartbeat loss), a forced refusal of the mode change, dropped acknowledgements.

use std::vec::Vec;

use mavlink::dialects::common::{
    COMMAND_ACK_DATA, COMMAND_LONG_DATA, HEARTBEAT_DATA, MavAutopilot, MavCmd, MavFrame,
    MavMessage, MavModeFlag, MavResult, MavSeverity, MavState, MavType, ODOMETRY_DATA,
    SET_POSITION_TARGET_LOCAL_NED_DATA, STATUSTEXT_DATA,
};
use subtrack_core::Pose2;

use crate::convert::{
    MASK_VELOCITY_YAW_RATE, VelocityCommand, command_from_setpoint, world_to_ned,
};
use crate::px4::Px4Mode;
use crate::signing::{SignatureCheck, SigningConfig};
use crate::wire::{Codec, Frame};

/// How the simulated autopilot behaves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimConfig {
    /// Its system id.
    pub system_id: u8,
    /// Its component id.
    pub component_id: u8,
    /// Vehicle type in its heartbeat.
    pub vehicle: MavType,
    /// HEARTBEAT period.
    pub heartbeat_period_us: u64,
    /// ODOMETRY period.
    pub odometry_period_us: u64,
    /// Setpoint streaming time needed before OFFBOARD or arming is accepted.
    pub offboard_lead_us: u64,
    /// Largest gap between setpoints for the stream to count as valid (PX4: > 2 Hz).
    pub max_setpoint_gap_us: u64,
    /// `COM_OF_LOSS_T`: setpoint silence in OFFBOARD before the failsafe.
    pub offboard_loss_timeout_us: u64,
    /// Whether arming is allowed at all.
    pub arming_allowed: bool,
    /// Signing: sign what it sends and, if required, reject unsigned commands.
    pub signing: Option<SigningConfig>,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            system_id: 1,
            component_id: 1,
            vehicle: MavType::MAV_TYPE_GROUND_ROVER,
            heartbeat_period_us: 1_000_000,
            odometry_period_us: 33_333,
            offboard_lead_us: 1_000_000,
            max_setpoint_gap_us: 500_000,
            offboard_loss_timeout_us: 1_000_000,
            arming_allowed: true,
            signing: None,
        }
    }
}

/// Counters of what the simulated autopilot saw.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SimStats {
    /// Setpoints received and used.
    pub setpoints: u64,
    /// Companion heartbeats received.
    pub heartbeats: u64,
    /// Commands received.
    pub commands: u64,
    /// Acks sent.
    pub acks_sent: u64,
    /// Acks deliberately dropped.
    pub acks_dropped: u64,
    /// Frames rejected for signing.
    pub signature_rejected: u64,
    /// Times the offboard-loss failsafe fired.
    pub offboard_failsafes: u64,
}

/// The simulated autopilot.
#[derive(Debug)]
pub struct SimAutopilot {
    cfg: SimConfig,
    codec: Codec,
    mode: Px4Mode,
    armed: bool,
    pose: Pose2,
    stream_since: Option<u64>,
    last_setpoint: Option<(SET_POSITION_TARGET_LOCAL_NED_DATA, u64)>,
    next_heartbeat: u64,
    next_odometry: u64,
    outbox: Vec<MavMessage>,
    silent: bool,
    refuse_mode: Option<MavResult>,
    drop_acks: u32,
    stats: SimStats,
}

impl SimAutopilot {
    /// An autopilot in Hold, disarmed, at the world origin.
    pub fn new(cfg: SimConfig) -> Self {
        Self {
            codec: Codec::new(cfg.system_id, cfg.component_id, cfg.signing),
            cfg,
            mode: Px4Mode::HOLD,
            armed: false,
            pose: Pose2::default(),
            stream_since: None,
            last_setpoint: None,
            next_heartbeat: 0,
            next_odometry: 0,
            outbox: Vec::new(),
            silent: false,
            refuse_mode: None,
            drop_acks: 0,
            stats: SimStats::default(),
        }
    }

    /// The current mode.
    pub fn mode(&self) -> Px4Mode {
        self.mode
    }
    /// Armed or not.
    pub fn armed(&self) -> bool {
        self.armed
    }
    /// Counters.
    pub fn stats(&self) -> SimStats {
        self.stats
    }
    /// Sets the pose published in ODOMETRY (core world frame).
    pub fn set_pose(&mut self, pose: Pose2) {
        self.pose = pose;
    }
    /// Switches the mode as a pilot would (e.g. back to Hold from the RC).
    pub fn set_mode(&mut self, mode: Px4Mode) {
        self.mode = mode;
    }
    /// Stops (or resumes) everything it sends, as if its link died.
    pub fn set_silent(&mut self, silent: bool) {
        self.silent = silent;
    }
    /// Answers every mode change with `result` instead of following the rules.
    pub fn refuse_mode_changes(&mut self, result: Option<MavResult>) {
        self.refuse_mode = result;
    }
    /// Drops the next `n` acknowledgements (they are never sent).
    pub fn drop_next_acks(&mut self, n: u32) {
        self.drop_acks = n;
    }

    /// True while the setpoint stream satisfies PX4's rule at time `t`.
    pub fn stream_valid(&self, t: u64) -> bool {
        match (self.stream_since, self.last_setpoint.as_ref()) {
            (Some(since), Some(&(_, last))) => {
                t.saturating_sub(last) <= self.cfg.max_setpoint_gap_us
                    && t.saturating_sub(since) >= self.cfg.offboard_lead_us
            }
            _ => false,
        }
    }

    /// The velocity the vehicle is being commanded, in the core's convention: the latest
    /// body velocity setpoint while in OFFBOARD and armed, otherwise `None` (stand still).
    pub fn commanded_velocity(&self) -> Option<VelocityCommand> {
        if !(self.mode.is_offboard() && self.armed) {
            return None;
        }
        let (sp, _) = self.last_setpoint.as_ref()?;
        (sp.type_mask.bits() == MASK_VELOCITY_YAW_RATE).then(|| command_from_setpoint(sp))
    }

    /// The latest setpoint received, with its arrival time.
    pub fn last_setpoint(&self) -> Option<&(SET_POSITION_TARGET_LOCAL_NED_DATA, u64)> {
        self.last_setpoint.as_ref()
    }

    /// Takes bytes from the companion.
    pub fn handle_bytes(&mut self, t: u64, bytes: &[u8]) {
        let mut frames = Vec::new();
        self.codec.decode(bytes, |f| frames.push(f));
        for f in frames {
            self.handle_frame(t, &f);
        }
    }

    fn handle_frame(&mut self, t: u64, f: &Frame) {
        if self.cfg.signing.is_some_and(|s| s.require_signed_incoming)
            && f.signature != SignatureCheck::Valid
        {
            self.stats.signature_rejected += 1;
            return;
        }
        match &f.message {
            MavMessage::HEARTBEAT(_) => self.stats.heartbeats += 1,
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp)
                if sp.target_system == self.cfg.system_id =>
            {
                self.stats.setpoints += 1;
                let gap_ok = self.last_setpoint.as_ref().is_some_and(|&(_, last)| {
                    t.saturating_sub(last) <= self.cfg.max_setpoint_gap_us
                });
                if !gap_ok {
                    self.stream_since = Some(t);
                }
                self.last_setpoint = Some((sp.clone(), t));
            }
            MavMessage::COMMAND_LONG(c) if c.target_system == self.cfg.system_id => {
                self.stats.commands += 1;
                let result = self.command(t, c);
                if self.drop_acks > 0 {
                    self.drop_acks -= 1;
                    self.stats.acks_dropped += 1;
                } else {
                    self.outbox.push(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                        command: c.command,
                        result,
                    }));
                    self.stats.acks_sent += 1;
                }
            }
            _ => {}
        }
    }

    fn command(&mut self, t: u64, c: &COMMAND_LONG_DATA) -> MavResult {
        match c.command {
            MavCmd::MAV_CMD_DO_SET_MODE => {
                if let Some(r) = self.refuse_mode {
                    return r;
                }
                let custom = c.param1 as u32
                    & u32::from(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits())
                    != 0;
                let wanted = Px4Mode {
                    main: c.param2 as u8,
                    sub: c.param3 as u8,
                };
                if !custom {
                    return MavResult::MAV_RESULT_UNSUPPORTED;
                }
                if wanted.is_offboard() && !self.stream_valid(t) {
                    self.statustext(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "Switching to Offboard is currently not available",
                    );
                    return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
                }
                self.mode = wanted;
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                if c.param1 == 0.0 {
                    self.armed = false;
                    return MavResult::MAV_RESULT_ACCEPTED;
                }
                if !self.cfg.arming_allowed {
                    self.statustext(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "Arming denied: preflight checks",
                    );
                    return MavResult::MAV_RESULT_DENIED;
                }
                if self.mode.is_offboard() && !self.stream_valid(t) {
                    return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
                }
                self.armed = true;
                MavResult::MAV_RESULT_ACCEPTED
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }

    fn statustext(&mut self, severity: MavSeverity, text: &str) {
        self.outbox.push(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: text.into(),
        }));
    }

    fn heartbeat(&self) -> MavMessage {
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if self.armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: self.mode.to_custom_mode(),
            mavtype: self.cfg.vehicle,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: base,
            system_status: if self.armed {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            },
            mavlink_version: 3,
        })
    }

    fn odometry(&self, t: u64) -> MavMessage {
        let (x, y, yaw) = world_to_ned(self.pose);
        let q = [libm::cosf(yaw / 2.0), 0.0, 0.0, libm::sinf(yaw / 2.0)];
        let mut cov = [0.0f32; 21];
        cov[0] = f32::NAN; // "unknown covariance", as PX4 sends it without an estimate
        MavMessage::ODOMETRY(ODOMETRY_DATA {
            time_usec: t,
            x,
            y,
            z: 0.0,
            q,
            vx: 0.0,
            vy: 0.0,
            vz: 0.0,
            rollspeed: 0.0,
            pitchspeed: 0.0,
            yawspeed: 0.0,
            pose_covariance: cov,
            velocity_covariance: cov,
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
        })
    }

    /// Advances to `t` (failsafes, periodic messages) and returns the frames to send,
    /// one datagram each.
    pub fn poll(&mut self, t: u64) -> Vec<Vec<u8>> {
        if self.mode.is_offboard()
            && self
                .last_setpoint
                .as_ref()
                .is_none_or(|&(_, last)| t.saturating_sub(last) > self.cfg.offboard_loss_timeout_us)
        {
            self.mode = Px4Mode::HOLD;
            self.stats.offboard_failsafes += 1;
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Failsafe: offboard signal lost, Hold",
            );
        }
        if t >= self.next_heartbeat {
            let hb = self.heartbeat();
            self.outbox.insert(0, hb);
            self.next_heartbeat = t + self.cfg.heartbeat_period_us;
        }
        if t >= self.next_odometry {
            let o = self.odometry(t);
            self.outbox.push(o);
            self.next_odometry = t + self.cfg.odometry_period_us;
        }
        let msgs = std::mem::take(&mut self.outbox);
        if self.silent {
            return Vec::new();
        }
        msgs.iter()
            .map(|m| self.codec.encode(t, m).as_bytes().to_vec())
            .collect()
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::link::{Link, LinkConfig, LinkState};

    /// Runs a link against the simulator in memory for `dur` µs, 10 ms steps.
    fn pump(
        link: &mut Link,
        lc: &mut Codec,
        sim: &mut SimAutopilot,
        from: u64,
        dur: u64,
        cmd: VelocityCommand,
    ) {
        let mut t = from;
        while t < from + dur {
            for d in sim.poll(t) {
                let mut fs = Vec::new();
                lc.decode(&d, |f| fs.push(f));
                for f in fs {
                    let _ = link.handle_frame(t, &f);
                }
            }
            link.set_velocity(cmd, t);
            for m in link.poll(t).messages {
                sim.handle_bytes(t, lc.encode(t, &m).as_bytes());
            }
            t += 10_000;
        }
    }

    #[test]
    fn follows_px4_offboard_rules_with_the_link() {
        let cfg = LinkConfig {
            arm: true,
            ..Default::default()
        };
        let mut link = Link::new(cfg).unwrap();
        let mut lc = Codec::new(1, 191, None);
        let mut sim = SimAutopilot::new(SimConfig::default());
        sim.set_pose(Pose2::new(1.0, 2.0, 0.5));
        pump(
            &mut link,
            &mut lc,
            &mut sim,
            0,
            200_000,
            VelocityCommand::default(),
        );
        assert_eq!(link.state(), LinkState::Connected);
        link.start_streaming(200_000).unwrap();
        link.set_velocity(
            VelocityCommand {
                v: 0.8,
                omega: -0.2,
            },
            10_000_000,
        );
        link.request_offboard().unwrap();
        let cmd = VelocityCommand {
            v: 0.8,
            omega: -0.2,
        };
        pump(&mut link, &mut lc, &mut sim, 200_000, 2_500_000, cmd);
        assert!(sim.mode().is_offboard());
        assert!(sim.armed());
        assert_eq!(link.state(), LinkState::Offboard);
        let v = sim.commanded_velocity().unwrap();
        assert!((v.v - 0.8).abs() < 1e-6 && (v.omega + 0.2).abs() < 1e-6);
        let p = link.pose().unwrap().pose;
        assert!((p.x - 1.0).abs() < 1e-5 && (p.y - 2.0).abs() < 1e-5 && (p.yaw - 0.5).abs() < 1e-5);
    }

    #[test]
    fn rejects_offboard_without_a_stream_and_fails_safe_on_loss() {
        let mut sim = SimAutopilot::new(SimConfig::default());
        let mut c = Codec::new(1, 191, None);
        let set_mode = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: 1.0,
            param2: 6.0,
            command: MavCmd::MAV_CMD_DO_SET_MODE,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        });
        sim.handle_bytes(0, c.encode(0, &set_mode).as_bytes());
        assert!(!sim.mode().is_offboard());
        let sp = MavMessage::SET_POSITION_TARGET_LOCAL_NED(crate::convert::velocity_setpoint(
            VelocityCommand::default(),
            0,
            (1, 1),
        ));
        // A 1 Hz stream is too slow: never valid.
        for k in 0..3 {
            sim.handle_bytes(k * 1_000_000, c.encode(k, &sp).as_bytes());
        }
        sim.handle_bytes(2_000_001, c.encode(1, &set_mode).as_bytes());
        assert!(!sim.mode().is_offboard());
        // 10 Hz for 1 s is valid.
        for k in 0..=10 {
            sim.handle_bytes(3_000_000 + k * 100_000, c.encode(2, &sp).as_bytes());
        }
        sim.handle_bytes(4_000_000, c.encode(3, &set_mode).as_bytes());
        assert!(sim.mode().is_offboard());
        sim.poll(4_900_000);
        assert!(sim.mode().is_offboard());
        sim.poll(5_000_001);
        assert_eq!(sim.mode(), Px4Mode::HOLD, "COM_OF_LOSS_T");
        assert_eq!(sim.stats().offboard_failsafes, 1);
    }
}
