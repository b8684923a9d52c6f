//! One test per transition of the link state machine, plus the failsafes.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
use super::*;
use crate::convert::MASK_VELOCITY_YAW_RATE;
use crate::profile::{CREEP_SPEED, MASK_BODY_VELOCITY};
use crate::px4::Px4Mode;
use mavlink::dialects::common::{
    ATTITUDE_DATA, COMMAND_ACK_DATA, LOCAL_POSITION_NED_DATA, ODOMETRY_DATA, STATUSTEXT_DATA,
};

const MS: u64 = 1_000;
const S: u64 = 1_000_000;

fn ap_frame(message: MavMessage) -> Frame {
    Frame {
        system_id: 1,
        component_id: 1,
        sequence: 0,
        message,
        signature: SignatureCheck::Unsigned,
        extensions: [0; crate::wire::MAX_EXTENSION_BYTES],
    }
}

fn ap_heartbeat(mode: Px4Mode, armed: bool) -> Frame {
    let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if armed {
        base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    ap_frame(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: mode.to_custom_mode(),
        mavtype: MavType::MAV_TYPE_GROUND_ROVER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: base,
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    }))
}

fn ack(cmd: MavCmd, result: MavResult) -> Frame {
    ap_frame(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command: cmd,
        result,
    }))
}

fn link(cfg: LinkConfig) -> Link {
    Link::new(cfg).unwrap()
}

fn connected(cfg: LinkConfig) -> Link {
    let mut l = link(cfg);
    l.handle_frame(0, &ap_heartbeat(Px4Mode::HOLD, false))
        .unwrap();
    l
}

/// A link streaming to an ArduPilot Rover (velocity + yaw-rate setpoints).
fn streaming_ardupilot(cfg: LinkConfig) -> Link {
    let mut l = link(LinkConfig {
        profile: crate::profile::Profile::new(AutopilotKind::ArduPilotRover),
        ..cfg
    });
    let mut hb = ap_heartbeat(Px4Mode::HOLD, false);
    if let MavMessage::HEARTBEAT(h) = &mut hb.message {
        h.autopilot = MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA;
        h.custom_mode = crate::profile::ARDUPILOT_ROVER_HOLD;
    }
    l.handle_frame(0, &hb).unwrap();
    l.start_streaming(0).unwrap();
    l
}

/// Speed and heading lead (radians clockwise off the nose) of a PX4-rover setpoint.
fn speed_and_lead(
    sp: &mavlink::dialects::common::SET_POSITION_TARGET_LOCAL_NED_DATA,
) -> (f32, f32) {
    (libm::hypotf(sp.vx, sp.vy), libm::atan2f(sp.vy, sp.vx))
}

fn streaming(cfg: LinkConfig) -> Link {
    let mut l = connected(cfg);
    l.start_streaming(0).unwrap();
    l
}

fn commands(p: &Poll) -> std::vec::Vec<&COMMAND_LONG_DATA> {
    p.messages
        .iter()
        .filter_map(|m| {
            if let MavMessage::COMMAND_LONG(c) = m {
                Some(c)
            } else {
                None
            }
        })
        .collect()
}

fn setpoints(
    p: &Poll,
) -> std::vec::Vec<&mavlink::dialects::common::SET_POSITION_TARGET_LOCAL_NED_DATA> {
    p.messages
        .iter()
        .filter_map(|m| {
            if let MavMessage::SET_POSITION_TARGET_LOCAL_NED(c) = m {
                Some(c)
            } else {
                None
            }
        })
        .collect()
}

/// Polls every 10 ms from `from` to `to`, keeping the autopilot's heartbeat alive with `hb`
/// once a second, and collects everything.
fn run(
    l: &mut Link,
    from: u64,
    to: u64,
    hb: Option<Frame>,
) -> (std::vec::Vec<MavMessage>, std::vec::Vec<Event>) {
    let (mut msgs, mut evs) = (std::vec::Vec::new(), std::vec::Vec::new());
    let mut t = from;
    while t <= to {
        if let Some(h) = &hb
            && t.is_multiple_of(S)
        {
            l.handle_frame(t, h).unwrap();
        }
        let p = l.poll(t);
        msgs.extend(p.messages.iter().cloned());
        evs.extend(p.events.iter().cloned());
        t += 10 * MS;
    }
    (msgs, evs)
}

#[test]
fn config_rules_are_enforced() {
    let ok = LinkConfig::default();
    assert!(ok.validate().is_ok());
    let bad = |f: fn(&mut LinkConfig)| {
        let mut c = LinkConfig::default();
        f(&mut c);
        Link::new(c).err()
    };
    assert_eq!(
        bad(|c| c.setpoint_period_us = 200_000),
        Some(ConfigError::SetpointRate)
    );
    assert_eq!(
        bad(|c| c.setpoint_period_us = 0),
        Some(ConfigError::SetpointRate)
    );
    assert_eq!(
        bad(|c| c.offboard_lead_us = 500_000),
        Some(ConfigError::OffboardLead)
    );
    assert_eq!(
        bad(|c| c.command_attempts = 0),
        Some(ConfigError::CommandRetry)
    );
    assert_eq!(bad(|c| c.component_id = 1), Some(ConfigError::SameIdentity));
    assert_eq!(
        bad(|c| c.limits.max_speed = f32::NAN),
        Some(ConfigError::Limits)
    );
    assert_eq!(
        bad(|c| c.heartbeat_timeout_us = 0),
        Some(ConfigError::Timeout)
    );
    assert_eq!(
        bad(|c| c.heartbeat_stale_us = 1_000_000),
        Some(ConfigError::Timeout)
    );
}

#[test]
fn heartbeat_goes_out_at_1hz_in_every_state_with_explicit_fields() {
    let mut l = link(LinkConfig::default());
    let (msgs, _) = run(&mut l, 0, 3 * S - MS, None);
    let hbs: std::vec::Vec<_> = msgs
        .iter()
        .filter_map(|m| {
            if let MavMessage::HEARTBEAT(h) = m {
                Some(h)
            } else {
                None
            }
        })
        .collect();
    assert_eq!(hbs.len(), 3);
    let h = hbs[0];
    assert_eq!(h.mavtype, MavType::MAV_TYPE_ONBOARD_CONTROLLER);
    assert_eq!(h.autopilot, MavAutopilot::MAV_AUTOPILOT_INVALID);
    assert_eq!(h.base_mode.bits(), 0, "no SAFETY_ARMED default trap");
    assert_eq!(h.system_status, MavState::MAV_STATE_ACTIVE);
    assert_eq!(h.custom_mode, 0);
    assert_eq!(h.mavlink_version, 3);
    assert_eq!(l.state(), LinkState::Disconnected);
    assert_eq!(l.stats().setpoints_sent, 0);
}

#[test]
fn disconnected_to_connected_on_autopilot_heartbeat() {
    let mut l = link(LinkConfig::default());
    l.handle_frame(5, &ap_heartbeat(Px4Mode::HOLD, false))
        .unwrap();
    assert_eq!(l.state(), LinkState::Connected);
    let p = l.poll(10);
    assert_eq!(
        p.events[0],
        Event::Connected {
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            vehicle: MavType::MAV_TYPE_GROUND_ROVER
        }
    );
    let ap = l.autopilot().unwrap();
    assert_eq!(ap.mode, Px4Mode::HOLD);
    assert!(!ap.armed);
}

#[test]
fn foreign_heartbeats_are_ignored() {
    let mut l = link(LinkConfig::default());
    let mut f = ap_heartbeat(Px4Mode::HOLD, false);
    f.system_id = 2;
    assert_eq!(l.handle_frame(0, &f), Err(Ignored::Foreign));
    f.system_id = 1;
    f.component_id = 154;
    assert_eq!(l.handle_frame(0, &f), Err(Ignored::Foreign));
    assert_eq!(l.state(), LinkState::Disconnected);
    assert_eq!(l.stats().foreign, 2);
}

#[test]
fn connected_to_disconnected_after_heartbeat_timeout() {
    let mut l = connected(LinkConfig::default());
    l.poll(0);
    assert!(l.poll(1_500_000).events.is_empty());
    assert_eq!(l.state(), LinkState::Connected);
    let p = l.poll(1_500_001);
    assert_eq!(
        p.events.as_slice(),
        &[Event::HeartbeatLost {
            silent_us: 1_500_001,
            heartbeat_age_us: 1_500_001,
        }]
    );
    assert_eq!(l.state(), LinkState::Disconnected);
}

fn ap_odometry() -> Frame {
    ap_frame(MavMessage::ODOMETRY(ODOMETRY_DATA {
        q: [1.0, 0.0, 0.0, 0.0],
        frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
        child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
        ..Default::default()
    }))
}

#[test]
fn a_lost_heartbeat_is_not_a_lost_autopilot_while_other_frames_arrive() {
    // A lossy radio drops one 1 Hz heartbeat: 2 s between heartbeats, but ODOMETRY
    // keeps arriving, so the link stays up.
    let mut l = connected(LinkConfig::default());
    l.poll(0);
    for k in 1..=40 {
        let t = k * 50 * MS;
        l.handle_frame(t, &ap_odometry()).unwrap();
        assert!(l.poll(t).events.is_empty(), "at {t} us");
    }
    assert_eq!(l.state(), LinkState::Connected);
    // Foreign frames do not keep it alive: 1.5 s of only those and it is lost.
    let mut foreign = ap_odometry();
    foreign.system_id = 2;
    for k in 1..=31 {
        let t = 2 * S + k * 50 * MS;
        let _ = l.handle_frame(t, &foreign);
        l.poll(t);
    }
    assert_eq!(l.state(), LinkState::Disconnected);
}

#[test]
fn frames_without_heartbeats_keep_the_link_only_until_the_heartbeat_is_stale() {
    let mut l = connected(LinkConfig::default());
    l.poll(0);
    let mut lost = None;
    for k in 1..=200 {
        let t = k * 50 * MS;
        l.handle_frame(t, &ap_odometry()).unwrap();
        if let Some(Event::HeartbeatLost {
            silent_us,
            heartbeat_age_us,
        }) = l.poll(t).events.first().cloned()
        {
            lost = Some((t, silent_us, heartbeat_age_us));
            break;
        }
    }
    assert_eq!(lost, Some((5_050_000, 0, 5_050_000)));
    assert_eq!(l.state(), LinkState::Disconnected);
    // Odometry alone does not reconnect; the next heartbeat does.
    l.handle_frame(5_100_000, &ap_odometry()).unwrap();
    assert_eq!(l.state(), LinkState::Disconnected);
    l.handle_frame(5_150_000, &ap_heartbeat(Px4Mode::HOLD, false))
        .unwrap();
    assert_eq!(l.state(), LinkState::Connected);
}

#[test]
fn start_streaming_needs_a_connection_and_is_refused_twice() {
    let mut l = link(LinkConfig::default());
    assert_eq!(l.start_streaming(0), Err(TransitionError::NotConnected));
    assert_eq!(l.state(), LinkState::Disconnected);
    let mut l = connected(LinkConfig::default());
    assert_eq!(l.stop_streaming(), Err(TransitionError::NotStreaming));
    l.start_streaming(0).unwrap();
    assert_eq!(l.state(), LinkState::Streaming);
    assert_eq!(l.start_streaming(0), Err(TransitionError::AlreadyStreaming));
}

#[test]
fn streaming_sends_body_velocity_setpoints_at_the_configured_rate() {
    let mut l = streaming(LinkConfig {
        setpoint_period_us: 40_000,
        ..Default::default()
    });
    let hb = ap_heartbeat(Px4Mode::HOLD, false);
    let mut sp = std::vec::Vec::new();
    let mut t = 0;
    while t < S {
        if t.is_multiple_of(500 * MS) {
            l.handle_frame(t, &hb).unwrap();
        }
        l.set_velocity(VelocityCommand { v: 1.2, omega: 0.3 }, t);
        let p = l.poll(t);
        sp.extend(setpoints(&p).into_iter().cloned());
        t += 10 * MS;
    }
    assert_eq!(sp.len(), 25, "25 Hz for one second");
    let s = &sp[3];
    assert_eq!(s.type_mask.bits(), MASK_BODY_VELOCITY);
    #[allow(deprecated)]
    let body = MavFrame::MAV_FRAME_BODY_NED;
    assert_eq!(s.coordinate_frame, body);
    // PX4 rover: speed 1.2 along a heading 0.3·(1/RO_YAW_P + T/2) to the left (FRD −y).
    let (speed, lead) = speed_and_lead(s);
    let g = crate::profile::Px4RoverGains::default();
    assert!((speed - 1.2).abs() < 1e-6);
    assert!((lead + 0.3 * (1.0 / g.yaw_p + 0.02)).abs() < 1e-6, "{lead}");
    assert_eq!((s.vz, s.yaw_rate), (0.0, 0.0));
    assert_eq!((s.target_system, s.target_component), (1, 1));
    assert_eq!(s.time_boot_ms, 120);
}

#[test]
fn ardupilot_gets_forward_speed_and_yaw_rate_in_guided() {
    let mut l = streaming_ardupilot(LinkConfig::default());
    l.set_velocity(
        VelocityCommand {
            v: -0.4,
            omega: 0.3,
        },
        0,
    );
    let p = l.poll(0);
    let s = setpoints(&p)[0];
    assert_eq!(s.type_mask.bits(), MASK_VELOCITY_YAW_RATE);
    assert_eq!(
        (s.vx, s.vy, s.vz, s.yaw_rate),
        (-0.4, 0.0, 0.0, -0.3),
        "reverse allowed"
    );
    // Telemetry at 30 Hz is asked for, LOCAL_POSITION_NED (32) then ATTITUDE (30).
    let ids: std::vec::Vec<f32> = [p, l.poll(10 * MS)]
        .iter()
        .flat_map(|p| {
            commands(p)
                .into_iter()
                .map(|c| (c.command, c.param1, c.param2))
                .collect::<std::vec::Vec<_>>()
        })
        .filter(|c| c.0 == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL && c.2 == 33_333.0)
        .map(|c| c.1)
        .collect();
    assert_eq!(ids, [32.0, 30.0]);
    l.request_offboard().unwrap();
    let p = l.poll(1200 * MS);
    let c = commands(&p);
    assert_eq!(
        (c[0].command, c[0].param2),
        (MavCmd::MAV_CMD_DO_SET_MODE, 15.0),
        "GUIDED"
    );
}

#[test]
fn streaming_to_connected_on_stop() {
    let mut l = streaming(LinkConfig::default());
    l.stop_streaming().unwrap();
    assert_eq!(l.state(), LinkState::Connected);
    let p = l.poll(10 * MS);
    assert!(setpoints(&p).is_empty());
    assert!(p.events.contains(&Event::StreamingStopped));
}

#[test]
fn offboard_request_waits_for_one_second_of_stream_then_sets_mode() {
    let mut l = connected(LinkConfig::default());
    assert_eq!(l.request_offboard(), Err(TransitionError::NotStreaming));
    l.start_streaming(0).unwrap();
    l.request_offboard().unwrap();
    assert_eq!(l.request_offboard(), Err(TransitionError::EntryInProgress));
    let hb = ap_heartbeat(Px4Mode::HOLD, false);
    let (msgs, _) = run(&mut l, 0, 990 * MS, Some(hb.clone()));
    assert!(
        msgs.iter()
            .all(|m| !matches!(m, MavMessage::COMMAND_LONG(_)))
    );
    let p = l.poll(S);
    let c = commands(&p);
    assert_eq!(c.len(), 1);
    assert_eq!(c[0].command, MavCmd::MAV_CMD_DO_SET_MODE);
    assert_eq!(c[0].param1, 1.0, "MAV_MODE_FLAG_CUSTOM_MODE_ENABLED");
    assert_eq!(c[0].param2, 6.0, "PX4 main mode OFFBOARD");
    assert_eq!(c[0].param3, 0.0);
    assert_eq!(
        (c[0].target_system, c[0].target_component, c[0].confirmation),
        (1, 1, 0)
    );
    // Accepted, then the heartbeat shows OFFBOARD: Streaming → Offboard.
    l.handle_frame(
        S + 20 * MS,
        &ack(MavCmd::MAV_CMD_DO_SET_MODE, MavResult::MAV_RESULT_ACCEPTED),
    )
    .unwrap();
    assert_eq!(l.state(), LinkState::Streaming);
    l.handle_frame(S + 30 * MS, &ap_heartbeat(Px4Mode::OFFBOARD, false))
        .unwrap();
    assert_eq!(l.state(), LinkState::Offboard);
    let p = l.poll(S + 40 * MS);
    assert!(p.events.contains(&Event::CommandAccepted {
        command: Px4Command::SetOffboard
    }));
    assert!(p.events.contains(&Event::OffboardEntered));
    assert!(commands(&p).is_empty(), "no arming unless configured");
    assert!(!l.entry_in_progress());
    assert_eq!(l.request_offboard(), Err(TransitionError::AlreadyOffboard));
}

#[test]
fn arming_follows_the_mode_change_only_when_configured() {
    let mut l = streaming(LinkConfig {
        arm: true,
        ..Default::default()
    });
    l.request_offboard().unwrap();
    let (msgs, _) = run(&mut l, 0, S, Some(ap_heartbeat(Px4Mode::HOLD, false)));
    assert_eq!(
        msgs.iter()
            .filter(|m| matches!(m, MavMessage::COMMAND_LONG(_)))
            .count(),
        1
    );
    l.handle_frame(
        S + MS,
        &ack(MavCmd::MAV_CMD_DO_SET_MODE, MavResult::MAV_RESULT_ACCEPTED),
    )
    .unwrap();
    let p = l.poll(S + 10 * MS);
    let c = commands(&p);
    assert_eq!(c.len(), 1);
    assert_eq!(c[0].command, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM);
    assert_eq!((c[0].param1, c[0].param2), (1.0, 0.0));
    l.handle_frame(S + 20 * MS, &ap_heartbeat(Px4Mode::OFFBOARD, false))
        .unwrap();
    assert_eq!(l.state(), LinkState::Offboard);
    assert!(l.entry_in_progress(), "arm still pending");
    l.handle_frame(
        S + 30 * MS,
        &ack(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            MavResult::MAV_RESULT_ACCEPTED,
        ),
    )
    .unwrap();
    l.handle_frame(S + 40 * MS, &ap_heartbeat(Px4Mode::OFFBOARD, true))
        .unwrap();
    let p = l.poll(S + 50 * MS);
    assert!(p.events.contains(&Event::ArmedChanged { armed: true }));
    assert!(!l.entry_in_progress());
}

/// Acks every mode change in `l` with `result` for `dur`; returns the send times.
fn answer_mode_changes(
    l: &mut Link,
    dur: u64,
    result: MavResult,
) -> (std::vec::Vec<u64>, std::vec::Vec<Event>) {
    let hb = ap_heartbeat(Px4Mode::HOLD, false);
    let (mut sent, mut evs) = (std::vec::Vec::new(), std::vec::Vec::new());
    let mut t = 0;
    while t < dur {
        if t.is_multiple_of(S) {
            l.handle_frame(t, &hb).unwrap();
        }
        let p = l.poll(t);
        for _ in commands(&p) {
            sent.push(t);
            l.handle_frame(t + MS, &ack(MavCmd::MAV_CMD_DO_SET_MODE, result))
                .unwrap();
        }
        evs.extend(p.events.iter().cloned());
        t += 10 * MS;
    }
    (sent, evs)
}

#[test]
fn a_denied_mode_change_is_retried_with_back_off() {
    let mut l = streaming(LinkConfig::default());
    l.request_offboard().unwrap();
    let (sent, evs) = answer_mode_changes(&mut l, 20 * S, MavResult::MAV_RESULT_DENIED);
    // First after the 1 s lead, then after 0.5, 1, 2, 4, 8 s: 6 in 20 s, not 80 a second.
    assert_eq!(sent.len(), 6, "{sent:?}");
    let gaps: std::vec::Vec<u64> = sent.windows(2).map(|w| w[1] - w[0]).collect();
    assert_eq!(
        gaps,
        [510 * MS, 1010 * MS, 2010 * MS, 4010 * MS, 8010 * MS],
        "{gaps:?}"
    );
    assert!(evs.contains(&Event::CommandRetrying {
        command: Px4Command::SetOffboard,
        result: MavResult::MAV_RESULT_DENIED,
        retry_in_us: 500_000,
    }));
    assert_eq!(l.state(), LinkState::Streaming);
    assert!(l.entry_in_progress(), "still trying");
    assert_eq!(l.request_offboard(), Err(TransitionError::EntryInProgress));
}

#[test]
fn an_unsupported_mode_change_is_reported_and_abandoned() {
    let mut l = streaming(LinkConfig::default());
    l.request_offboard().unwrap();
    let (sent, evs) = answer_mode_changes(&mut l, 4 * S, MavResult::MAV_RESULT_UNSUPPORTED);
    assert_eq!(sent.len(), 1);
    assert!(evs.contains(&Event::CommandRefused {
        command: Px4Command::SetOffboard,
        result: MavResult::MAV_RESULT_UNSUPPORTED
    }));
    assert!(!l.entry_in_progress());
    l.request_offboard().unwrap();
}

#[test]
fn temporarily_rejected_is_retried_past_the_attempt_count() {
    let cfg = LinkConfig {
        command_attempts: 3,
        ..Default::default()
    };
    let mut l = streaming(cfg);
    l.request_offboard().unwrap();
    let (sent, evs) =
        answer_mode_changes(&mut l, 10 * S, MavResult::MAV_RESULT_TEMPORARILY_REJECTED);
    assert_eq!(sent.len(), 5, "{sent:?}");
    assert!(
        !evs.iter()
            .any(|e| matches!(e, Event::CommandRefused { .. }))
    );
    assert!(l.entry_in_progress());
}

#[test]
fn unanswered_commands_are_retried_then_time_out() {
    let cfg = LinkConfig {
        command_attempts: 4,
        command_timeout_us: 300_000,
        ..Default::default()
    };
    let mut l = streaming(cfg);
    l.request_offboard().unwrap();
    let (msgs, evs) = run(&mut l, 0, 4 * S, Some(ap_heartbeat(Px4Mode::HOLD, false)));
    let cmds: std::vec::Vec<_> = msgs
        .iter()
        .filter_map(|m| {
            if let MavMessage::COMMAND_LONG(c) = m {
                Some(c.confirmation)
            } else {
                None
            }
        })
        .collect();
    assert_eq!(cmds, [0, 1, 2, 3], "confirmation counts the retries");
    assert!(evs.contains(&Event::CommandTimedOut {
        command: Px4Command::SetOffboard,
        attempts: 4
    }));
    assert_eq!(
        evs.iter()
            .filter(|e| matches!(e, Event::CommandSent { .. }))
            .count(),
        4
    );
    assert!(!l.entry_in_progress());
}

#[test]
fn acked_but_never_offboard_is_reported() {
    let mut l = streaming(LinkConfig::default());
    l.request_offboard().unwrap();
    run(&mut l, 0, S, Some(ap_heartbeat(Px4Mode::HOLD, false)));
    l.handle_frame(
        S + MS,
        &ack(MavCmd::MAV_CMD_DO_SET_MODE, MavResult::MAV_RESULT_ACCEPTED),
    )
    .unwrap();
    let (_, evs) = run(
        &mut l,
        S + 10 * MS,
        5 * S,
        Some(ap_heartbeat(Px4Mode::HOLD, false)),
    );
    assert!(evs.contains(&Event::OffboardNotConfirmed));
    assert_eq!(l.state(), LinkState::Streaming);
}

#[test]
fn offboard_to_streaming_when_the_autopilot_leaves_offboard() {
    let mut l = streaming(LinkConfig::default());
    l.handle_frame(10, &ap_heartbeat(Px4Mode::OFFBOARD, true))
        .unwrap();
    assert_eq!(
        l.state(),
        LinkState::Offboard,
        "a pilot may switch to OFFBOARD too"
    );
    l.handle_frame(20, &ap_heartbeat(Px4Mode::HOLD, true))
        .unwrap();
    assert_eq!(l.state(), LinkState::Streaming);
    let p = l.poll(30);
    assert!(p.events.contains(&Event::OffboardLeft {
        mode: Px4Mode::HOLD
    }));
    let (msgs, _) = run(&mut l, 40, 3 * S, Some(ap_heartbeat(Px4Mode::HOLD, true)));
    assert!(
        msgs.iter()
            .all(|m| !matches!(m, MavMessage::COMMAND_LONG(_))),
        "no automatic re-entry"
    );
}

#[test]
fn offboard_to_disconnected_on_heartbeat_loss_stops_motion() {
    let mut l = streaming(LinkConfig::default());
    l.handle_frame(0, &ap_heartbeat(Px4Mode::OFFBOARD, true))
        .unwrap();
    l.set_velocity(VelocityCommand { v: 1.0, omega: 0.0 }, 0);
    assert_eq!(l.state(), LinkState::Offboard);
    let (msgs, evs) = run(&mut l, 0, 3 * S, None);
    assert!(evs.iter().any(|e| matches!(e, Event::HeartbeatLost { .. })));
    assert_eq!(l.state(), LinkState::Disconnected);
    // Setpoints stop at the timeout (1.5 s at 20 Hz is 31 including t = 0) but heartbeats go on.
    let n_sp = msgs
        .iter()
        .filter(|m| matches!(m, MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)))
        .count();
    assert_eq!(n_sp, 31);
    assert_eq!(
        msgs.iter()
            .filter(|m| matches!(m, MavMessage::HEARTBEAT(_)))
            .count(),
        4
    );
    // Reconnecting does not resume streaming by itself.
    l.handle_frame(3 * S, &ap_heartbeat(Px4Mode::HOLD, true))
        .unwrap();
    assert_eq!(l.state(), LinkState::Connected);
}

#[test]
fn stale_perception_becomes_zero_velocity_hold_and_recovers() {
    let mut l = streaming(LinkConfig {
        perception_timeout_us: 200_000,
        ..Default::default()
    });
    let hb = ap_heartbeat(Px4Mode::HOLD, false);
    l.handle_frame(0, &hb).unwrap();
    l.set_velocity(VelocityCommand { v: 1.0, omega: 0.5 }, 0);
    let p = l.poll(0);
    assert!((speed_and_lead(setpoints(&p)[0]).0 - 1.0).abs() < 1e-6);
    let p = l.poll(200 * MS);
    let fresh = speed_and_lead(setpoints(&p)[0]).0;
    assert!((fresh - 1.0).abs() < 1e-6, "at the limit it is still fresh");
    let p = l.poll(250 * MS);
    let s = setpoints(&p)[0];
    assert_eq!(
        (s.vx, s.vy, s.vz),
        (CREEP_SPEED, 0.0, 0.0),
        "hold: creep along the nose"
    );
    assert_eq!(s.type_mask.bits(), MASK_BODY_VELOCITY);
    assert!(p.events.contains(&Event::PerceptionStale {
        age_us: Some(250_000)
    }));
    l.set_velocity(VelocityCommand { v: 0.5, omega: 0.0 }, 290 * MS);
    let p = l.poll(300 * MS);
    let (speed, lead) = speed_and_lead(setpoints(&p)[0]);
    assert!((speed - 0.5).abs() < 1e-6 && lead == 0.0);
    assert!(p.events.contains(&Event::PerceptionFresh));
    assert_eq!(l.stats().holds_sent, 1);
}

#[test]
fn no_command_yet_means_hold() {
    let mut l = streaming(LinkConfig::default());
    let p = l.poll(0);
    assert_eq!(setpoints(&p)[0].vx, CREEP_SPEED);
    assert!(p.events.contains(&Event::PerceptionStale { age_us: None }));
}

#[test]
fn nan_and_out_of_bound_commands_never_reach_the_wire() {
    let mut l = streaming_ardupilot(LinkConfig::default());
    let s = l.set_velocity(
        VelocityCommand {
            v: f32::NAN,
            omega: 100.0,
        },
        0,
    );
    assert_eq!(
        s,
        Sanitized {
            non_finite: 1,
            clamped: 1
        }
    );
    let p = l.poll(0);
    let sp = setpoints(&p)[0];
    assert_eq!((sp.vx, sp.yaw_rate), (0.0, -2.0));
    let s = l.set_position(Pose2::new(0.0, f32::INFINITY, 0.0), 0);
    assert_eq!(s.non_finite, 1);
    let p = l.poll(50 * MS);
    let sp = setpoints(&p)[0];
    assert_eq!(
        sp.type_mask.bits(),
        MASK_VELOCITY_YAW_RATE,
        "unknown position → velocity hold"
    );
    assert!(sp.vx.is_finite() && sp.vx == 0.0);
    assert_eq!(l.stats().non_finite_fields, 2);
    assert_eq!(l.stats().clamped_fields, 1);
}

#[test]
fn position_mode_sends_local_ned_position_and_yaw() {
    let mut l = streaming(LinkConfig::default());
    l.set_position(Pose2::new(2.0, 3.0, 0.0), 0);
    let p = l.poll(0);
    let sp = setpoints(&p)[0];
    assert_eq!(sp.coordinate_frame, MavFrame::MAV_FRAME_LOCAL_NED);
    assert_eq!(sp.type_mask.bits(), crate::convert::MASK_POSITION_YAW);
    assert_eq!((sp.x, sp.y), (3.0, 2.0));
    assert!((sp.yaw - core::f32::consts::FRAC_PI_2).abs() < 1e-6);
}

#[test]
fn pose_from_odometry_or_local_position_plus_attitude() {
    let mut l = connected(LinkConfig::default());
    let yaw_ned: f32 = 0.25;
    let q = [
        libm::cosf(yaw_ned / 2.0),
        0.0,
        0.0,
        libm::sinf(yaw_ned / 2.0),
    ];
    let odo = ODOMETRY_DATA {
        x: 4.0,
        y: -1.0,
        z: -0.1,
        q,
        frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
        child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
        ..Default::default()
    };
    l.handle_frame(10, &ap_frame(MavMessage::ODOMETRY(odo.clone())))
        .unwrap();
    let p = l.pose().unwrap();
    assert_eq!(p.source, PoseSource::Odometry);
    assert_eq!((p.pose.x, p.pose.y), (-1.0, 4.0));
    assert!((p.pose.yaw - (core::f32::consts::FRAC_PI_2 - yaw_ned)).abs() < 1e-5);
    // A global-frame odometry is not a pose we can use.
    let bad = ODOMETRY_DATA {
        frame_id: MavFrame::MAV_FRAME_GLOBAL,
        ..odo.clone()
    };
    assert_eq!(
        l.handle_frame(20, &ap_frame(MavMessage::ODOMETRY(bad))),
        Err(Ignored::Invalid)
    );
    let nan = ODOMETRY_DATA { x: f32::NAN, ..odo };
    assert_eq!(
        l.handle_frame(20, &ap_frame(MavMessage::ODOMETRY(nan))),
        Err(Ignored::Invalid)
    );
    // Without odometry for a while, LOCAL_POSITION_NED + ATTITUDE take over.
    let t = 2 * S;
    let lpn = MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        x: 1.0,
        y: 2.0,
        ..Default::default()
    });
    assert_eq!(
        l.handle_frame(t, &ap_frame(lpn.clone())),
        Err(Ignored::Invalid),
        "no attitude yet"
    );
    l.handle_frame(
        t,
        &ap_frame(MavMessage::ATTITUDE(ATTITUDE_DATA {
            yaw: 0.0,
            ..Default::default()
        })),
    )
    .unwrap();
    l.handle_frame(t + 1, &ap_frame(lpn)).unwrap();
    let p = l.pose().unwrap();
    assert_eq!(p.source, PoseSource::LocalPositionAttitude);
    assert_eq!((p.pose.x, p.pose.y), (2.0, 1.0));
    assert!((p.pose.yaw - core::f32::consts::FRAC_PI_2).abs() < 1e-6);
}

#[test]
fn statustext_is_passed_on() {
    let mut l = connected(LinkConfig::default());
    let st = STATUSTEXT_DATA {
        severity: MavSeverity::MAV_SEVERITY_WARNING,
        text: "Offboard rejected".into(),
    };
    l.handle_frame(1, &ap_frame(MavMessage::STATUSTEXT(st)))
        .unwrap();
    let p = l.poll(2);
    let Some(Event::StatusText { severity, text }) = p
        .events
        .iter()
        .find(|e| matches!(e, Event::StatusText { .. }))
    else {
        panic!("no status text event");
    };
    assert_eq!(*severity, MavSeverity::MAV_SEVERITY_WARNING);
    assert!(text.starts_with(b"Offboard rejected"));
}

#[test]
fn with_signing_required_unsigned_and_bad_frames_are_rejected() {
    let signing = SigningConfig {
        key: crate::signing::SigningKey([9; 32]),
        link_id: 0,
        timestamp_at_t0: 0,
        require_signed_incoming: true,
    };
    let mut l = link(LinkConfig {
        signing: Some(signing),
        ..Default::default()
    });
    let mut hb = ap_heartbeat(Px4Mode::HOLD, false);
    assert_eq!(l.handle_frame(0, &hb), Err(Ignored::Unsigned));
    hb.signature = SignatureCheck::BadSignature;
    assert_eq!(l.handle_frame(0, &hb), Err(Ignored::BadSignature));
    hb.signature = SignatureCheck::Replayed;
    assert_eq!(l.handle_frame(0, &hb), Err(Ignored::Replayed));
    assert_eq!(l.state(), LinkState::Disconnected);
    assert_eq!(l.stats().signature_rejected, 3);
    hb.signature = SignatureCheck::Valid;
    l.handle_frame(0, &hb).unwrap();
    assert_eq!(l.state(), LinkState::Connected);
}

#[test]
fn late_polls_do_not_burst() {
    let mut l = streaming(LinkConfig::default());
    l.poll(0);
    let p = l.poll(700 * MS);
    assert_eq!(setpoints(&p).len(), 1);
    let p = l.poll(720 * MS);
    assert!(setpoints(&p).is_empty());
    let p = l.poll(750 * MS);
    assert_eq!(setpoints(&p).len(), 1);
}

#[test]
fn event_queue_overflow_drops_oldest_and_counts() {
    let mut l = connected(LinkConfig::default());
    let st = STATUSTEXT_DATA {
        severity: MavSeverity::MAV_SEVERITY_INFO,
        text: "x".into(),
    };
    for i in 0..(EVENT_QUEUE as u64 + 5) {
        l.handle_frame(i, &ap_frame(MavMessage::STATUSTEXT(st.clone())))
            .unwrap();
    }
    let p = l.poll(100);
    assert_eq!(p.events.len(), EVENT_QUEUE);
    assert_eq!(l.stats().events_dropped, 6);
}

#[test]
fn a_perception_time_from_another_clock_does_not_keep_a_command_alive() {
    let mut l = streaming(LinkConfig::default());
    l.set_velocity(VelocityCommand { v: 1.0, omega: 0.0 }, 100 * S);
    let p = l.poll(0);
    assert_eq!(
        setpoints(&p)[0].vx,
        CREEP_SPEED,
        "far-future perception time is not fresh"
    );
    l.set_velocity(VelocityCommand { v: 1.0, omega: 0.0 }, 100 * MS);
    let p = l.poll(50 * MS);
    assert_eq!(
        setpoints(&p)[0].vx,
        1.0,
        "slightly ahead (another thread's clock read) is fine"
    );
}

#[test]
fn streaming_into_an_autopilot_already_in_offboard_is_offboard_at_once() {
    let mut l = link(LinkConfig::default());
    l.handle_frame(0, &ap_heartbeat(Px4Mode::OFFBOARD, true))
        .unwrap();
    l.start_streaming(0).unwrap();
    assert_eq!(l.state(), LinkState::Offboard);
    assert!(l.poll(0).events.contains(&Event::OffboardEntered));
}

#[test]
fn events_read_as_clear_reports() {
    let e = Event::CommandRefused {
        command: Px4Command::SetOffboard,
        result: MavResult::MAV_RESULT_DENIED,
    };
    let text = std::format!("{e}");
    assert!(
        text.contains("SetOffboard REFUSED") && text.contains("MAV_RESULT_DENIED"),
        "{text}"
    );
    let mut t = [0u8; 50];
    t[..2].copy_from_slice(b"hi");
    let s = std::format!(
        "{}",
        Event::StatusText {
            severity: MavSeverity::MAV_SEVERITY_INFO,
            text: t
        }
    );
    assert!(s.ends_with(": hi"), "{s}");
}

#[test]
fn memory_budget_for_firmware() {
    // Everything lives on the stack or in a static on the firmware: keep it small.
    assert!(
        core::mem::size_of::<Link>() <= 2048,
        "Link is {} bytes",
        core::mem::size_of::<Link>()
    );
    assert!(
        core::mem::size_of::<Poll>() <= 2560,
        "Poll is {} bytes",
        core::mem::size_of::<Poll>()
    );
    assert!(core::mem::size_of::<crate::wire::Codec>() <= 1024);
}

#[test]
fn an_odometry_reset_counter_change_is_an_event() {
    let mut l = connected(LinkConfig::default());
    let odo = |counter: u8| {
        let (m, mut ext) = crate::convert::odometry_message(&crate::convert::OdometryFix {
            time_usec: 0,
            position: [1.0, 0.0, 0.0],
            orientation: [1.0, 0.0, 0.0, 0.0],
            linear: [0.0; 3],
            angular: [0.0; 3],
            pose_covariance: [f32::NAN; 36],
            twist_covariance: [f32::NAN; 36],
            reset_counter: counter,
        });
        ext[0] = counter;
        let mut f = ap_frame(MavMessage::ODOMETRY(m));
        f.extensions[..3].copy_from_slice(&ext);
        f
    };
    l.handle_frame(10, &odo(4)).unwrap();
    l.handle_frame(20, &odo(4)).unwrap();
    let p = l.poll(30);
    assert!(
        !p.events
            .iter()
            .any(|e| matches!(e, Event::OdometryReset { .. }))
    );
    l.handle_frame(40, &odo(5)).unwrap();
    let p = l.poll(50);
    assert!(p.events.contains(&Event::OdometryReset { from: 4, to: 5 }));
}

/// The PARAM_REQUEST_READs in `msgs`, by name.
fn gain_requests(msgs: &[MavMessage]) -> std::vec::Vec<std::string::String> {
    msgs.iter()
        .filter_map(|m| match m {
            MavMessage::PARAM_REQUEST_READ(r) => {
                assert_eq!(
                    (r.param_index, r.target_system, r.target_component),
                    (-1, 1, 1)
                );
                Some(r.param_id.to_str().unwrap().into())
            }
            _ => None,
        })
        .collect()
}

fn param_value(name: &str, value: f32) -> Frame {
    ap_frame(MavMessage::PARAM_VALUE(
        mavlink::dialects::common::PARAM_VALUE_DATA {
            param_value: value,
            param_count: 1000,
            param_index: 7,
            param_id: name.into(),
            param_type: mavlink::dialects::common::MavParamType::MAV_PARAM_TYPE_REAL32,
        },
    ))
}

/// A PX4-rover link configured with softer gains than the autopilot has.
fn soft_gains() -> LinkConfig {
    let mut cfg = LinkConfig::default();
    cfg.profile.px4_rover = crate::profile::Px4RoverGains {
        yaw_p: 3.0,
        yaw_rate_limit: 90f32.to_radians(),
    };
    cfg
}

#[test]
fn px4_rover_gains_are_read_from_the_autopilot_and_steer_the_lead() {
    let mut l = streaming(soft_gains());
    let p = l.poll(0);
    assert_eq!(gain_requests(&p.messages), ["RO_YAW_P"]);
    l.handle_frame(10 * MS, &param_value("RO_YAW_P", 10.0))
        .unwrap();
    let p = l.poll(10 * MS);
    assert_eq!(gain_requests(&p.messages), ["RO_YAW_RATE_LIM"]);
    assert!(p.events.contains(&Event::GainRead {
        name: "RO_YAW_P",
        value: 10.0,
        configured: 3.0,
        used: true
    }));
    l.handle_frame(20 * MS, &param_value("RO_YAW_RATE_LIM", 360.0))
        .unwrap();
    let g = l.config().profile.px4_rover;
    assert_eq!(g.yaw_p, 10.0);
    assert!((g.yaw_rate_limit - core::f32::consts::TAU).abs() < 1e-5);
    // The heading lead now follows RO_YAW_P = 10: ω·(1/10 + T/2), not ω·(1/3 + T/2).
    l.set_velocity(VelocityCommand { v: 1.0, omega: 0.5 }, 30 * MS);
    let (msgs, evs) = run(&mut l, 30 * MS, 200 * MS, None);
    assert!(evs.iter().any(|e| matches!(
        e,
        Event::GainRead {
            name: "RO_YAW_RATE_LIM",
            used: true,
            ..
        }
    )));
    assert!(
        gain_requests(&msgs).is_empty(),
        "nothing asked once answered"
    );
    let sp = msgs.iter().rev().find_map(|m| match m {
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(s) => Some(s),
        _ => None,
    });
    let (_, lead) = speed_and_lead(sp.unwrap());
    let period = l.config().setpoint_period_us as f32 * 1e-6;
    assert!((lead + 0.5 * (0.1 + period / 2.0)).abs() < 1e-5, "{lead}");
}

#[test]
fn unanswered_or_unusable_gains_keep_the_config() {
    let mut l = connected(soft_gains());
    let hb = ap_heartbeat(Px4Mode::HOLD, false);
    // RO_YAW_P answered with 0 (PX4's own default: each airframe sets it): not usable.
    let (msgs, _) = run(&mut l, 0, 10 * MS, Some(hb.clone()));
    assert_eq!(gain_requests(&msgs), ["RO_YAW_P"]);
    l.handle_frame(15 * MS, &param_value("RO_YAW_P", 0.0))
        .unwrap();
    // RO_YAW_RATE_LIM never answered: three requests a second apart, then the config stays.
    let (msgs, evs) = run(&mut l, 20 * MS, 5 * S, Some(hb));
    assert_eq!(gain_requests(&msgs), ["RO_YAW_RATE_LIM"; 3]);
    assert!(evs.contains(&Event::GainRead {
        name: "RO_YAW_P",
        value: 0.0,
        configured: 3.0,
        used: false
    }));
    let unanswered = evs.iter().find_map(|e| match e {
        Event::GainUnanswered {
            name,
            attempts,
            configured,
        } => Some((*name, *attempts, *configured)),
        _ => None,
    });
    let (name, attempts, configured) = unanswered.unwrap();
    assert_eq!((name, attempts), ("RO_YAW_RATE_LIM", 3));
    assert!((configured - 90.0).abs() < 1e-3, "{configured}");
    assert_eq!(l.config().profile.px4_rover, soft_gains().profile.px4_rover);
}

#[test]
fn ardupilot_gets_no_gain_reads() {
    let mut l = streaming_ardupilot(LinkConfig::default());
    let (msgs, _) = run(&mut l, 0, 3 * S, None);
    assert!(gain_requests(&msgs).is_empty());
}
