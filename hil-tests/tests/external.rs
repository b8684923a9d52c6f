//! `--autopilot URL`: the harness drives an external autopilot over real UDP in real
//! time. Here the "external" autopilot is the bridge's simulated PX4 in a thread with
//! its own vehicle model, listening like PX4 SITL does; the harness only sees its
//! MAVLink telemetry.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::net::UdpSocket;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use subtrack_bridge::sim::{SimAutopilot, SimConfig};
use subtrack_core::Pose2;
use subtrack_hil::geom::V2;
use subtrack_hil::harness::run_external;
use subtrack_hil::scenario;
use subtrack_hil::vehicle::{Vehicle, VehicleParams};

/// A stand-in for PX4 SITL: listens on 127.0.0.1, integrates its own vehicle.
fn fake_sitl(stop: Arc<AtomicBool>) -> (u16, std::thread::JoinHandle<f64>) {
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = sock.local_addr().unwrap().port();
    sock.set_read_timeout(Some(Duration::from_millis(2)))
        .unwrap();
    let h = std::thread::spawn(move || {
        let mut ap = SimAutopilot::new(SimConfig::default());
        let mut v = Vehicle::new(V2::default(), 0.0, VehicleParams::default());
        let start = Instant::now();
        let mut peer = None;
        let mut buf = [0u8; 2048];
        let mut last = 0u64;
        let mut driven = 0.0;
        while !stop.load(Ordering::Relaxed) {
            let t = start.elapsed().as_micros() as u64;
            if let Ok((n, from)) = sock.recv_from(&mut buf) {
                peer = Some(from);
                ap.handle_bytes(t, &buf[..n]);
            }
            let dt = (t - last) as f64 * 1e-6;
            last = t;
            let c = ap.commanded_velocity(t).unwrap_or_default();
            let p0 = v.position;
            v.step(f64::from(c.v), f64::from(c.omega), dt);
            driven += p0.dist(v.position);
            ap.set_pose(Pose2::new(
                v.position.x as f32,
                v.position.y as f32,
                v.yaw as f32,
            ));
            if let Some(p) = peer {
                for d in ap.poll(t) {
                    let _ = sock.send_to(&d, p);
                }
            }
        }
        driven
    });
    (port, h)
}

#[test]
#[cfg_attr(debug_assertions, ignore = "real time: run with --release")]
fn follows_through_an_external_autopilot() {
    let stop = Arc::new(AtomicBool::new(false));
    let (port, h) = fake_sitl(stop.clone());
    let out = run_external(
        &scenario::smoke(),
        5,
        &format!("udpout:127.0.0.1:{port}"),
        subtrack_bridge::LinkConfig {
            arm: true,
            ..Default::default()
        },
        None,
    )
    .expect("run");
    stop.store(true, Ordering::Relaxed);
    let driven = h.join().unwrap();
    let m = &out.metrics;
    eprintln!("{}", m.table(Some(&out.timing)));
    assert!(out.timing.real_time_factor < 1.2, "not paced in real time");
    assert!(m.offboard_s > 4.0, "{m:?}");
    assert!(driven > 3.0, "the autopilot's vehicle drove {driven} m");
    assert!(
        (m.robot_distance_m - driven).abs() < 1.0,
        "{} vs {driven}",
        m.robot_distance_m
    );
    assert!(m.fused_cycles > 10 && m.nan_commands == 0, "{m:?}");
    assert!(m.standoff_violation_s == 0.0, "{m:?}");
}
