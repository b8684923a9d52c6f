//! The simulated autopilots against the link, in memory, and against hand-made messages
//! that show each firmware rule.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
use super::*;
use crate::convert::velocity_setpoint;
use crate::link::{Event, Link, LinkConfig, LinkState};
use crate::profile::{AutopilotKind, Profile};
use mavlink::dialects::common::PositionTargetTypemask;

/// A vehicle that follows the autopilot's wheel command exactly (no dynamics), so the
/// firmware's own behaviour is what the tests see.
struct Rig {
    link: Link,
    lc: Codec,
    sim: SimAutopilot,
    pose: Pose2,
    t: u64,
    events: Vec<Event>,
}

impl Rig {
    fn new(link: LinkConfig, sim: SimConfig) -> Self {
        Self {
            link: Link::new(link).unwrap(),
            lc: Codec::new(1, 191, None),
            sim: SimAutopilot::new(sim),
            pose: Pose2::default(),
            t: 0,
            events: Vec::new(),
        }
    }

    /// Runs `dur` µs in 10 ms steps with the command `cmd`.
    fn run(&mut self, dur: u64, cmd: VelocityCommand) {
        let end = self.t + dur;
        while self.t < end {
            let t = self.t;
            self.sim.set_pose(self.pose);
            for d in self.sim.poll(t) {
                let mut fs = Vec::new();
                self.lc.decode(&d, |f| fs.push(f));
                for f in fs {
                    let _ = self.link.handle_frame(t, &f);
                }
            }
            self.link.set_velocity(cmd, t);
            let p = self.link.poll(t);
            self.events.extend(p.events.iter().cloned());
            for m in p.messages {
                self.sim.handle_bytes(t, self.lc.encode(t, &m).as_bytes());
            }
            if let Some(c) = self.sim.commanded_velocity(t) {
                let dt = 0.01;
                let yaw = self.pose.yaw + c.omega * dt;
                self.pose = Pose2::new(
                    self.pose.x + c.v * libm::cosf(yaw) * dt,
                    self.pose.y + c.v * libm::sinf(yaw) * dt,
                    wrap_angle(yaw),
                );
            }
            self.t += 10_000;
        }
    }

    fn enter(&mut self) {
        self.run(200_000, VelocityCommand::default());
        assert_eq!(self.link.state(), LinkState::Connected);
        self.link.start_streaming(self.t).unwrap();
        self.link.request_offboard().unwrap();
        self.run(2_500_000, VelocityCommand::default());
        assert_eq!(self.link.state(), LinkState::Offboard, "{:?}", self.events);
        assert!(self.sim.armed());
    }
}

fn armed_link(kind: AutopilotKind) -> LinkConfig {
    LinkConfig {
        arm: true,
        profile: Profile::new(kind),
        ..Default::default()
    }
}

#[test]
fn px4_rover_turns_at_the_commanded_rate_from_a_yaw_rate_only_command() {
    let mut r = Rig::new(armed_link(AutopilotKind::Px4Rover), SimConfig::default());
    r.pose = Pose2::new(1.0, 2.0, 0.0); // facing east (world +x): north would be +π/2
    r.enter();
    let yaw0 = r.pose.yaw;
    assert!(
        yaw0.abs() < 0.05,
        "standing still it kept its heading: {yaw0}"
    );
    r.run(2_000_000, VelocityCommand { v: 0.0, omega: 0.5 });
    let turned = wrap_angle(r.pose.yaw - yaw0);
    // 0.5 rad/s for 2 s = 1.0 rad, less the P loop's start-up lag (~1/RO_YAW_P).
    assert!((0.8..=1.1).contains(&turned), "turned {turned} rad in 2 s");
    let moved = libm::hypotf(r.pose.x - 1.0, r.pose.y - 2.0);
    assert!(moved < 0.05, "a turn in place creeps at most: {moved} m");
    // The steady rate over the second half of a longer turn is the commanded one.
    let y1 = r.pose.yaw;
    r.run(1_000_000, VelocityCommand { v: 0.0, omega: 0.5 });
    let rate = wrap_angle(r.pose.yaw - y1);
    assert!((rate - 0.5).abs() < 0.05, "steady rate {rate} rad/s");
    assert_eq!(r.link.config().profile.px4_rover, Px4RoverGains::default());
}

#[test]
fn px4_rover_follows_speed_and_turn_together() {
    let mut r = Rig::new(armed_link(AutopilotKind::Px4Rover), SimConfig::default());
    r.enter();
    r.run(
        1_000_000,
        VelocityCommand {
            v: 0.8,
            omega: -0.3,
        },
    );
    let y1 = r.pose.yaw;
    let p1 = r.pose;
    r.run(
        1_000_000,
        VelocityCommand {
            v: 0.8,
            omega: -0.3,
        },
    );
    let rate = wrap_angle(r.pose.yaw - y1);
    let dist = libm::hypotf(r.pose.x - p1.x, r.pose.y - p1.y);
    assert!((rate + 0.3).abs() < 0.05, "rate {rate}");
    assert!((dist - 0.8).abs() < 0.05, "speed {dist}");
}

/// The old mapping (BODY_NED vx + yaw rate, mask 1479) on the PX4 rover: the velocity
/// points along the nose, so the yaw rate never reaches the wheels.
#[test]
fn px4_rover_ignores_the_yaw_rate_of_a_body_velocity_setpoint() {
    let mut sim = SimAutopilot::new(SimConfig::default());
    let mut c = Codec::new(1, 191, None);
    sim.set_mode(Px4Mode::OFFBOARD);
    sim.armed = true;
    let sp = velocity_setpoint(VelocityCommand { v: 0.5, omega: 1.0 }, 0, (1, 1));
    sim.handle_bytes(
        0,
        c.encode(0, &MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp))
            .as_bytes(),
    );
    sim.commanded_velocity(0);
    let v = sim.commanded_velocity(5_000).unwrap();
    assert!((v.v - 0.5).abs() < 1e-6 && v.omega.abs() < 1e-6, "{v:?}");
}

#[test]
fn px4_drops_yaw_only_setpoints_and_they_are_no_proof_of_life() {
    let mut sim = SimAutopilot::new(SimConfig::default());
    let mut c = Codec::new(1, 191, None);
    let mut sp = velocity_setpoint(VelocityCommand { v: 0.0, omega: 0.5 }, 0, (1, 1));
    // Yaw rate only: position, velocity and acceleration ignored.
    sp.type_mask =
        PositionTargetTypemask::from_bits_retain(1 | 2 | 4 | 8 | 16 | 32 | 64 | 128 | 256 | 1024);
    let msg = MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp);
    for k in 0..=12 {
        sim.handle_bytes(k * 100_000, c.encode(k, &msg).as_bytes());
    }
    assert_eq!(sim.stats().setpoints_dropped, 13);
    assert!(
        !sim.stream_valid(1_200_000),
        "a yaw-rate stream does not count"
    );
    // BODY_NED with vy ignored drops the whole velocity.
    let mut sp = velocity_setpoint(VelocityCommand { v: 1.0, omega: 0.0 }, 0, (1, 1));
    sp.type_mask =
        PositionTargetTypemask::from_bits_retain(1 | 2 | 4 | 16 | 64 | 128 | 256 | 1024 | 2048);
    sim.handle_bytes(
        1_300_000,
        c.encode(20, &MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp))
            .as_bytes(),
    );
    assert_eq!(sim.stats().setpoints_dropped, 14);
}

#[test]
fn px4_rover_faces_north_on_an_exactly_zero_velocity() {
    let mut sim = SimAutopilot::new(SimConfig::default());
    let mut c = Codec::new(1, 191, None);
    sim.set_mode(Px4Mode::OFFBOARD);
    sim.armed = true;
    sim.set_pose(Pose2::new(0.0, 0.0, 0.0)); // world yaw 0 = facing east
    let mut sp = crate::profile::px4_rover_setpoint(
        VelocityCommand::default(),
        &Px4RoverGains::default(),
        0.05,
        0,
        (1, 1),
    );
    sp.vx = 0.0;
    sim.handle_bytes(
        0,
        c.encode(0, &MavMessage::SET_POSITION_TARGET_LOCAL_NED(sp))
            .as_bytes(),
    );
    sim.commanded_velocity(0);
    let v = sim.commanded_velocity(5_000).unwrap();
    assert!(
        v.omega > 0.0,
        "turns counter-clockwise, towards north: {v:?}"
    );
}

#[test]
fn px4_offboard_rules_and_the_loss_failsafe() {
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
    let sp = MavMessage::SET_POSITION_TARGET_LOCAL_NED(crate::profile::px4_rover_setpoint(
        VelocityCommand::default(),
        &Px4RoverGains::default(),
        0.05,
        0,
        (1, 1),
    ));
    for k in 0..3 {
        sim.handle_bytes(k * 1_000_000, c.encode(k, &sp).as_bytes());
    }
    sim.handle_bytes(2_000_001, c.encode(1, &set_mode).as_bytes());
    assert!(!sim.mode().is_offboard(), "1 Hz is too slow");
    for k in 0..=10 {
        sim.handle_bytes(3_000_000 + k * 100_000, c.encode(2, &sp).as_bytes());
    }
    sim.handle_bytes(4_000_000, c.encode(3, &set_mode).as_bytes());
    assert!(sim.mode().is_offboard(), "accepted while disarmed (v1.14+)");
    assert!(!sim.armed());
    sim.poll(4_900_000);
    assert!(sim.mode().is_offboard());
    sim.poll(5_000_001);
    assert_eq!(sim.mode(), Px4Mode::HOLD, "COM_OF_LOSS_T");
    assert_eq!(sim.stats().offboard_failsafes, 1);
}

#[test]
fn ardupilot_rover_drives_in_guided_with_reverse_and_stops_after_3_s() {
    let cfg = SimConfig::for_firmware(SimFirmware::ArduPilotRover);
    let mut r = Rig::new(armed_link(AutopilotKind::ArduPilotRover), cfg);
    r.enter();
    assert_eq!(r.sim.custom_mode(), ARDUPILOT_ROVER_GUIDED);
    r.run(
        1_000_000,
        VelocityCommand {
            v: -0.4,
            omega: 0.2,
        },
    );
    let v = r.sim.commanded_velocity(r.t).unwrap();
    assert!(
        (v.v + 0.4).abs() < 1e-6 && (v.omega - 0.2).abs() < 1e-6,
        "{v:?}"
    );
    assert!(r.pose.x < -0.3, "reversed: {:?}", r.pose);
    // The link asked for 30 Hz telemetry; ArduPilot sends LOCAL_POSITION_NED at that rate.
    let fix = r.link.pose().unwrap();
    assert_eq!(fix.source, crate::link::PoseSource::LocalPositionAttitude);
    assert!(r.t - fix.at_us <= 40_000, "pose {} us old", r.t - fix.at_us);
    // Silence the link's setpoints: after 3 s GUIDED stops the rover, still in GUIDED.
    r.link.stop_streaming().unwrap();
    let t0 = r.t;
    r.run(2_900_000, VelocityCommand::default());
    assert!(r.sim.commanded_velocity(r.t).unwrap().v != 0.0);
    r.run(200_000, VelocityCommand::default());
    assert_eq!(
        r.sim.commanded_velocity(r.t).unwrap(),
        VelocityCommand::default()
    );
    assert_eq!(r.sim.custom_mode(), ARDUPILOT_ROVER_GUIDED, "{}", r.t - t0);
}

#[test]
fn ardupilot_ignores_setpoints_outside_guided_and_6_is_follow() {
    let mut sim = SimAutopilot::new(SimConfig::for_firmware(SimFirmware::ArduPilotRover));
    let mut c = Codec::new(1, 191, None);
    let sp = MavMessage::SET_POSITION_TARGET_LOCAL_NED(velocity_setpoint(
        VelocityCommand { v: 1.0, omega: 0.0 },
        0,
        (1, 1),
    ));
    sim.handle_bytes(0, c.encode(0, &sp).as_bytes());
    assert_eq!(sim.stats().setpoints_dropped, 1);
    assert!(
        sim.poll(1).iter().all(|d| d.len() > 12),
        "no answer but telemetry"
    );
    let px4_offboard = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: 1.0,
        param2: 6.0,
        command: MavCmd::MAV_CMD_DO_SET_MODE,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    });
    sim.handle_bytes(10, c.encode(1, &px4_offboard).as_bytes());
    assert_eq!(sim.custom_mode(), 6, "FOLLOW");
    assert!(!sim.in_drive_mode());
}

#[test]
fn a_px4_profile_refuses_an_ardupilot_and_vice_versa() {
    let cfg = SimConfig::for_firmware(SimFirmware::ArduPilotRover);
    let mut r = Rig::new(armed_link(AutopilotKind::Px4Rover), cfg);
    r.run(200_000, VelocityCommand::default());
    assert_eq!(r.link.state(), LinkState::Connected);
    assert!(
        r.events
            .iter()
            .any(|e| matches!(e, Event::FirmwareMismatch { .. }))
    );
    assert_eq!(
        r.link.start_streaming(r.t),
        Err(crate::link::TransitionError::WrongFirmware)
    );
    let mut r = Rig::new(
        armed_link(AutopilotKind::ArduPilotRover),
        SimConfig::default(),
    );
    r.run(200_000, VelocityCommand::default());
    assert!(r.link.start_streaming(r.t).is_err());
}

#[test]
fn a_rebooted_autopilot_is_not_armed_again_without_the_flag() {
    for rearm in [false, true] {
        let cfg = LinkConfig {
            rearm_after_reboot: rearm,
            ..armed_link(AutopilotKind::Px4Rover)
        };
        let mut r = Rig::new(cfg, SimConfig::default());
        r.enter();
        r.sim.reboot(r.t, 3_000_000);
        r.run(3_500_000, VelocityCommand::default());
        assert!(
            r.events
                .iter()
                .any(|e| matches!(e, Event::AutopilotRebooted { .. })),
            "{:?}",
            r.events
        );
        // The caller asks again, as the simulator does after a reconnect.
        if r.link.state() == LinkState::Connected {
            r.link.start_streaming(r.t).unwrap();
        }
        let _ = r.link.request_offboard();
        r.run(3_000_000, VelocityCommand::default());
        assert!(r.sim.mode().is_offboard(), "mode change still allowed");
        assert_eq!(r.sim.armed(), rearm, "rearm_after_reboot = {rearm}");
        assert_eq!(r.events.contains(&Event::ArmSkippedAfterReboot), !rearm);
    }
}

#[test]
fn arming_held_back_is_retried_with_back_off_until_it_passes() {
    let mut r = Rig::new(armed_link(AutopilotKind::Px4Rover), SimConfig::default());
    r.sim.hold_back_arming(6);
    r.run(200_000, VelocityCommand::default());
    r.link.start_streaming(r.t).unwrap();
    r.link.request_offboard().unwrap();
    r.run(26_000_000, VelocityCommand::default());
    assert!(r.sim.armed(), "{:?}", r.events);
    let retries: Vec<u64> = r
        .events
        .iter()
        .filter_map(|e| match e {
            Event::CommandRetrying { retry_in_us, .. } => Some(*retry_in_us),
            _ => None,
        })
        .collect();
    assert_eq!(
        retries.len(),
        6,
        "six refusals, six retries, more than the 5 attempts"
    );
    assert!(retries.windows(2).all(|w| w[1] >= w[0]), "{retries:?}");
    assert_eq!(retries[0], 500_000);
    assert_eq!(retries[5], crate::link::MAX_BACKOFF_US);
}

#[test]
fn px4_rover_gains_come_from_the_autopilot_not_a_stale_config() {
    // The config says RO_YAW_P = 3 and 90 °/s; the autopilot runs 10 and 360 °/s. With
    // the config's gains the lead would be ω·(1/3 + T/2): the firmware's P loop of 10
    // would then turn about three times faster than commanded.
    let mut link = armed_link(AutopilotKind::Px4Rover);
    link.profile.px4_rover = Px4RoverGains {
        yaw_p: 3.0,
        yaw_rate_limit: 90f32.to_radians(),
    };
    let mut r = Rig::new(link, SimConfig::default());
    r.enter();
    let read: Vec<_> = r
        .events
        .iter()
        .filter(|e| matches!(e, Event::GainRead { used: true, .. }))
        .collect();
    assert_eq!(read.len(), 2, "{:?}", r.events);
    r.run(2_000_000, VelocityCommand { v: 0.0, omega: 0.5 });
    let y1 = r.pose.yaw;
    r.run(1_000_000, VelocityCommand { v: 0.0, omega: 0.5 });
    let rate = wrap_angle(r.pose.yaw - y1);
    assert!((rate - 0.5).abs() < 0.05, "steady rate {rate} rad/s");
    assert_eq!(r.link.config().profile.px4_rover, Px4RoverGains::default());
}
