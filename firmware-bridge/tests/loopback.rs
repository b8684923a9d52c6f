//! The whole link over real UDP sockets on 127.0.0.1 against the simulated autopilot:
//! connection, setpoint stream, offboard entry, arming, pose, heartbeat loss, refusals,
//! ack timeouts, packet loss and signing. Every test is bounded in time and traffic.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use subtrack_bridge::bridge::Bridge;
use subtrack_bridge::common::MavResult;
use subtrack_bridge::link::{Event, LinkConfig, LinkState, Px4Command};
use subtrack_bridge::sim::{SimAutopilot, SimConfig};
use subtrack_bridge::transport::{Endpoint, Transport, Udp};
use subtrack_bridge::{SigningConfig, SigningKey, VelocityCommand};
use subtrack_core::Pose2;

/// The simulated autopilot on its own UDP socket and thread, with optional packet loss.
struct SimServer {
    sim: Arc<Mutex<SimAutopilot>>,
    stop: Arc<AtomicBool>,
    addr: std::net::SocketAddr,
    thread: Option<JoinHandle<()>>,
}

impl SimServer {
    fn start(cfg: SimConfig, loss_percent: u32) -> Self {
        let mut sock = Udp::listen("127.0.0.1:0".parse().unwrap()).unwrap();
        let addr = sock.local_addr().unwrap();
        let sim = Arc::new(Mutex::new(SimAutopilot::new(cfg)));
        let stop = Arc::new(AtomicBool::new(false));
        let (s2, st2) = (sim.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let start = Instant::now();
            let mut rng: u32 = 0x1234_5678;
            let mut lose = move || {
                rng = rng.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
                (rng >> 8) % 100 < loss_percent
            };
            let mut buf = [0u8; 2048];
            // Hard bound: no test runs its peer for more than 20 s.
            while !st2.load(Ordering::Relaxed) && start.elapsed() < Duration::from_secs(20) {
                let n = sock.recv(&mut buf, Duration::from_millis(5)).unwrap();
                let t = start.elapsed().as_micros() as u64;
                let mut sim = s2.lock().unwrap();
                if n > 0 && !lose() {
                    sim.handle_bytes(t, &buf[..n]);
                }
                for d in sim.poll(t) {
                    if !lose() {
                        let _ = sock.send(&d);
                    }
                }
            }
        });
        Self {
            sim,
            stop,
            addr,
            thread: Some(thread),
        }
    }

    fn with<R>(&self, f: impl FnOnce(&mut SimAutopilot) -> R) -> R {
        f(&mut self.sim.lock().unwrap())
    }
}

impl Drop for SimServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn bridge(server: &SimServer, cfg: LinkConfig) -> Bridge {
    Bridge::open(&Endpoint::UdpOut(server.addr), cfg).unwrap()
}

/// Steps the bridge (feeding a fresh command each turn) until `done` or `limit`; returns
/// every event seen.
fn run_until(
    b: &mut Bridge,
    limit: Duration,
    mut done: impl FnMut(&Bridge, &[Event]) -> bool,
) -> Vec<Event> {
    let end = Instant::now() + limit;
    let mut events = Vec::new();
    while Instant::now() < end {
        let t = b.now_us();
        b.link_mut().set_velocity(
            VelocityCommand {
                v: 0.7,
                omega: 0.25,
            },
            t,
        );
        events.extend(b.step(Duration::from_millis(5)).unwrap());
        if done(b, &events) {
            break;
        }
    }
    events
}

fn connect(b: &mut Bridge) {
    run_until(b, Duration::from_secs(3), |b, _| {
        b.link().state() == LinkState::Connected
    });
    assert_eq!(
        b.link().state(),
        LinkState::Connected,
        "no heartbeat from the simulated autopilot"
    );
}

#[test]
fn whole_sequence_reaches_offboard_armed_with_pose_and_rates() {
    let server = SimServer::start(SimConfig::default(), 0);
    server.with(|s| s.set_pose(Pose2::new(3.0, -1.0, 0.4)));
    let mut b = bridge(
        &server,
        LinkConfig {
            arm: true,
            setpoint_period_us: 50_000,
            ..Default::default()
        },
    );
    connect(&mut b);
    let t = b.now_us();
    b.link_mut().start_streaming(t).unwrap();
    b.link_mut().request_offboard().unwrap();
    let t0 = Instant::now();
    let events = run_until(&mut b, Duration::from_secs(5), |b, _| {
        b.link().state() == LinkState::Offboard && b.link().autopilot().is_some_and(|a| a.armed)
    });
    let took = t0.elapsed();
    assert_eq!(b.link().state(), LinkState::Offboard, "events: {events:?}");
    assert!(
        took >= Duration::from_millis(950),
        "OFFBOARD before ~1 s of stream: {took:?}"
    );
    assert!(events.contains(&Event::CommandAccepted {
        command: Px4Command::SetOffboard
    }));
    assert!(events.contains(&Event::CommandAccepted {
        command: Px4Command::Arm
    }));
    assert!(events.contains(&Event::OffboardEntered));
    // Let the stream run one more second and measure what the autopilot saw.
    let before = server.with(|s| s.stats().setpoints);
    let t1 = Instant::now();
    run_until(&mut b, Duration::from_secs(1), |_, _| false);
    let rate = (server.with(|s| s.stats().setpoints) - before) as f64 / t1.elapsed().as_secs_f64();
    assert!(
        (17.0..=23.0).contains(&rate),
        "setpoint rate {rate} Hz, configured 20"
    );
    let t = b.now_us();
    assert!(
        server.with(|s| s.commanded_velocity(t)).is_some(),
        "driven in OFFBOARD and armed"
    );
    // What PX4's rover follows: a body velocity of length v, led by the turn.
    let (sp, _) = server.with(|s| s.last_setpoint().cloned()).unwrap();
    let lead = subtrack_bridge::profile::px4_rover_lead(
        0.25,
        &subtrack_bridge::Px4RoverGains::default(),
        0.05,
    );
    assert!((sp.vx.hypot(sp.vy) - 0.7).abs() < 1e-6, "{sp:?}");
    assert!((sp.vy.atan2(sp.vx) - lead).abs() < 1e-6, "{sp:?}");
    let pose = b.link().pose().expect("pose from ODOMETRY").pose;
    assert!(
        (pose.x - 3.0).abs() < 1e-4 && (pose.y + 1.0).abs() < 1e-4 && (pose.yaw - 0.4).abs() < 1e-4,
        "{pose:?}"
    );
    assert!(b.rx_counts().get("ODOMETRY").copied().unwrap_or(0) > 30);
    assert_eq!(b.parser_stats().bad_crc, 0);
}

#[test]
fn heartbeat_loss_is_reported_and_motion_commands_stop() {
    let server = SimServer::start(SimConfig::default(), 0);
    let mut b = bridge(&server, LinkConfig::default());
    connect(&mut b);
    let t = b.now_us();
    b.link_mut().start_streaming(t).unwrap();
    run_until(&mut b, Duration::from_millis(300), |_, _| false);
    server.with(|s| s.set_silent(true));
    let t0 = Instant::now();
    let events = run_until(&mut b, Duration::from_secs(3), |b, _| {
        b.link().state() == LinkState::Disconnected
    });
    let took = t0.elapsed();
    assert!(
        events
            .iter()
            .any(|e| matches!(e, Event::HeartbeatLost { .. })),
        "{events:?}"
    );
    // The last heartbeat came up to 1 s before silence began; the timeout is 1.5 s.
    assert!(
        took >= Duration::from_millis(450) && took <= Duration::from_millis(1700),
        "{took:?}"
    );
    let frozen = server.with(|s| s.stats().setpoints);
    run_until(&mut b, Duration::from_millis(400), |_, _| false);
    assert!(
        server.with(|s| s.stats().setpoints) <= frozen + 1,
        "setpoints kept coming after the loss"
    );
    assert!(
        server.with(|s| s.stats().heartbeats) >= 1,
        "our heartbeat keeps going"
    );
}

#[test]
fn denied_mode_change_is_retried_with_back_off() {
    let server = SimServer::start(SimConfig::default(), 0);
    server.with(|s| s.refuse_mode_changes(Some(MavResult::MAV_RESULT_DENIED)));
    let mut b = bridge(&server, LinkConfig::default());
    connect(&mut b);
    let t = b.now_us();
    b.link_mut().start_streaming(t).unwrap();
    b.link_mut().request_offboard().unwrap();
    let events = run_until(&mut b, Duration::from_secs(4), |_, ev| {
        ev.iter()
            .any(|e| matches!(e, Event::CommandRetrying { .. }))
    });
    assert!(
        events.contains(&Event::CommandRetrying {
            command: Px4Command::SetOffboard,
            result: MavResult::MAV_RESULT_DENIED,
            retry_in_us: 500_000,
        }),
        "{events:?}"
    );
    // Retried after 0.5 s, then 1 s: three sends in 1.7 s, never at the poll rate.
    run_until(&mut b, Duration::from_millis(1700), |_, _| false);
    assert_eq!(server.with(|s| s.stats().commands), 3);
    assert_eq!(b.link().state(), LinkState::Streaming);
    assert!(!server.with(|s| s.mode().is_offboard()));
}

#[test]
fn lost_acks_are_retried_and_exhausted_retries_time_out() {
    let server = SimServer::start(SimConfig::default(), 0);
    server.with(|s| s.drop_next_acks(2));
    let cfg = LinkConfig {
        command_timeout_us: 200_000,
        command_attempts: 4,
        ..Default::default()
    };
    let mut b = bridge(&server, cfg);
    connect(&mut b);
    let t = b.now_us();
    b.link_mut().start_streaming(t).unwrap();
    b.link_mut().request_offboard().unwrap();
    let events = run_until(&mut b, Duration::from_secs(5), |b, _| {
        b.link().state() == LinkState::Offboard
    });
    assert_eq!(b.link().state(), LinkState::Offboard, "{events:?}");
    assert!(events.contains(&Event::CommandSent {
        command: Px4Command::SetOffboard,
        attempt: 3
    }));
    // Now leave OFFBOARD and make every ack vanish: the retries run out.
    server.with(|s| {
        s.set_mode(subtrack_bridge::Px4Mode::HOLD);
        s.drop_next_acks(1000);
    });
    let events = run_until(&mut b, Duration::from_secs(3), |b, _| {
        b.link().state() == LinkState::Streaming
    });
    assert!(
        events
            .iter()
            .any(|e| matches!(e, Event::OffboardLeft { .. })),
        "{events:?}"
    );
    b.link_mut().request_offboard().unwrap();
    let events = run_until(&mut b, Duration::from_secs(3), |_, ev| {
        ev.iter()
            .any(|e| matches!(e, Event::CommandTimedOut { .. }))
    });
    assert!(
        events.contains(&Event::CommandTimedOut {
            command: Px4Command::SetOffboard,
            attempts: 4
        }),
        "{events:?}"
    );
}

#[test]
fn twenty_percent_packet_loss_still_reaches_offboard() {
    let server = SimServer::start(SimConfig::default(), 20);
    // At 1 Hz a 20 % loss drops a heartbeat every few seconds; the default timeouts
    // hold because every frame from the autopilot (30 Hz ODOMETRY) shows it is alive.
    let mut b = bridge(
        &server,
        LinkConfig {
            command_timeout_us: 200_000,
            command_attempts: 10,
            ..Default::default()
        },
    );
    connect(&mut b);
    let t = b.now_us();
    b.link_mut().start_streaming(t).unwrap();
    b.link_mut().request_offboard().unwrap();
    let events = run_until(&mut b, Duration::from_secs(8), |b, _| {
        b.link().state() == LinkState::Offboard
    });
    assert_eq!(b.link().state(), LinkState::Offboard, "{events:?}");
    assert!(
        !events
            .iter()
            .any(|e| matches!(e, Event::HeartbeatLost { .. }))
    );
}

fn signing(key: [u8; 32], link_id: u8) -> SigningConfig {
    SigningConfig {
        key: SigningKey(key),
        link_id,
        timestamp_at_t0: 0,
        require_signed_incoming: true,
    }
}

#[test]
fn signed_link_works_and_a_wrong_key_is_rejected() {
    let mut sim_signing = signing([5; 32], 1);
    sim_signing.timestamp_at_t0 = subtrack_bridge::transport::signing_timestamp_now();
    let server = SimServer::start(
        SimConfig {
            signing: Some(sim_signing),
            ..Default::default()
        },
        0,
    );
    let mut b = bridge(
        &server,
        LinkConfig {
            signing: Some(signing([5; 32], 2)),
            ..Default::default()
        },
    );
    connect(&mut b);
    let t = b.now_us();
    b.link_mut().start_streaming(t).unwrap();
    b.link_mut().request_offboard().unwrap();
    run_until(&mut b, Duration::from_secs(4), |b, _| {
        b.link().state() == LinkState::Offboard
    });
    assert_eq!(b.link().state(), LinkState::Offboard);
    assert_eq!(server.with(|s| s.stats().signature_rejected), 0);
    drop(b);
    // Same autopilot, companion with another key: neither side accepts the other.
    let mut b = bridge(
        &server,
        LinkConfig {
            signing: Some(signing([6; 32], 2)),
            ..Default::default()
        },
    );
    run_until(&mut b, Duration::from_millis(1500), |_, _| false);
    assert_eq!(b.link().state(), LinkState::Disconnected);
    assert!(b.link().stats().signature_rejected > 0);
    assert!(b.parser_stats().bad_signature > 0);
    assert!(server.with(|s| s.stats().signature_rejected) > 0);
    // And an unsigned companion is rejected by the signed autopilot.
    let before = server.with(|s| s.stats().signature_rejected);
    let mut b = bridge(&server, LinkConfig::default());
    run_until(&mut b, Duration::from_millis(300), |_, _| false);
    assert!(server.with(|s| s.stats().signature_rejected) > before);
}

/// `Bridge::send_odometry` puts one ODOMETRY frame on the wire, counted, whose fields
/// decode as sent (pymavlink_interop checks its extension bytes: frame ids, estimator
/// type, reset counter).
#[test]
fn odometry_reaches_the_autopilot_with_its_reset_counter() {
    use subtrack_bridge::common::MavMessage;
    use subtrack_bridge::convert::OdometryFix;
    use subtrack_bridge::wire::Codec;
    let mut autopilot = Udp::listen("127.0.0.1:0".parse().unwrap()).unwrap();
    let url = format!("udpout:{}", autopilot.local_addr().unwrap());
    let mut bridge =
        Bridge::open(&url.parse::<Endpoint>().unwrap(), LinkConfig::default()).unwrap();
    let fix = OdometryFix {
        time_usec: 42,
        position: [1.5, -2.0, 0.25],
        orientation: [1.0, 0.0, 0.0, 0.0],
        linear: [0.6, 0.0, 0.0],
        angular: [0.0, 0.0, 0.3],
        pose_covariance: [0.0; 36],
        twist_covariance: [f32::NAN; 36],
        reset_counter: 7,
    };
    assert!(bridge.send_odometry(&fix).unwrap());
    assert_eq!(bridge.tx_counts().get("ODOMETRY"), Some(&1));
    let mut buf = [0u8; 512];
    let n = autopilot.recv(&mut buf, Duration::from_secs(2)).unwrap();
    let mut frames = Vec::new();
    Codec::new(1, 1, None).decode(&buf[..n], |f| frames.push(f));
    let [frame] = frames.as_slice() else {
        panic!("{} frames", frames.len())
    };
    let MavMessage::ODOMETRY(m) = &frame.message else {
        panic!("{:?}", frame.message)
    };
    assert_eq!(m.time_usec, 42);
    // The ROS odometry frame (x forward, y left, z up) becomes LOCAL_FRD (y right, z down).
    assert_eq!((m.x, m.y, m.z), (1.5, 2.0, -0.25));
}
