//! The latency bench of `subtrack run` (issue 13 item 4), a command, not a timed test:
//! `cargo bench -p subtrack --bench run_latency` (`SUBTRACK_BENCH_SECONDS`, default 20;
//! `SUBTRACK_BENCH_MEVS`, the event rate in Mev/s, default 20).
//!
//! Inside a loopback-only network namespace (DDS discovery is multicast), this process
//! plays the robot at full load and `subtrack run` (the release binary, shipped config
//! with `arm = true`) drives it:
//! - the LiDAR: an OS0-128 in 2048x10, RNG19_RFL8_SIG16_NIR16, as Ouster UDP packets
//!   (the simulator's encoder and metadata; one scene rendered once, a person 3 m ahead,
//!   sent every 100 ms with a new frame id and timestamps; 128 packets of 24,832 B a
//!   frame, spread over the scan period as the sensor sends them);
//! - the event camera: 20 Mev/s of EVT 3.0 over ROS 2 DDS (`/event_camera/events`,
//!   sensor-data QoS), one packet per 4.096 ms (81,920 events of uniform noise over the
//!   1280x720 sensor, encoded once; each later packet is the same words with its time
//!   base moved on);
//! - the autopilot: the simulated PX4 rover over MAVLink UDP, odometry from its
//!   ODOMETRY (`[inputs.odometry] kind = "mavlink"`).
//!
//! It prints `run`'s own figures (latency from the last sensor datum of a cycle to its
//! setpoint leaving the socket, p50/p99/max; cycles; messages per input) with `run`'s
//! CPU time over the wall time, the frames and event packets sent, and the machine.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use std::net::UdpSocket;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use subtrack_bridge::sim::{SimAutopilot, SimConfig, SimFirmware};
use subtrack_core::Pose2;
use subtrack_hil::geom::V2;
use subtrack_hil::lidar::{Actors, LidarConfig, SensorPose, render_scan};
use subtrack_hil::ouster::{cloud_pixels, sim_metadata, sim_metadata_json};
use subtrack_hil::person::{PersonState, Vest};
use subtrack_hil::rng::Rng;
use subtrack_hil::world::Mine;
use subtrack_perception::events::Event;
use subtrack_perception::events::evt3::Encoder;
use subtrack_perception::ouster::{PacketEncoder, Pixel, Profile};
use subtrack_perception::ros::{EventPacket, Header};

const BIN: &str = env!("CARGO_BIN_EXE_subtrack");
/// Events per second by default (the load).
const RATE: u64 = 20_000_000;
/// One event packet's span, µs: a whole EVT 3.0 TIME_HIGH step, so that moving a
/// packet on by one span adds one to each of its TIME_HIGH words.
const SPAN_US: u64 = 4096;

fn main() {
    if !subtrack_testkit::netns::isolate("run_latency") {
        return;
    }
    let seconds: f64 = std::env::var("SUBTRACK_BENCH_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20.0);
    let dir = std::env::temp_dir().join(format!("subtrack-run-latency-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let lidar = LidarConfig::os0(128, 2048, 10.0);
    let ap = UdpSocket::bind("127.0.0.1:0").unwrap();
    let lidar_port = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let meta = sim_metadata(&lidar, Profile::Rng19Rfl8Sig16Nir16, lidar_port, 0x5a_5a5a);
    let meta_path = dir.join("os0-128.json");
    std::fs::write(&meta_path, sim_metadata_json(&meta)).unwrap();
    let cfg = dir.join("bench.toml");
    std::fs::write(&cfg, config(lidar_port, &meta_path)).unwrap();

    let stop = Arc::new(AtomicBool::new(false));
    let base_ns = now_ns();
    let t0 = Instant::now();
    let ap_addr = ap.local_addr().unwrap();
    let autopilot = {
        let stop = stop.clone();
        std::thread::spawn(move || serve_autopilot(&ap, t0, &stop))
    };
    let mut run = std::process::Command::new(BIN)
        .arg("--config")
        .arg(&cfg)
        .args(["run", "--autopilot", &format!("udpout:{ap_addr}")])
        .args(record_args(&dir))
        .args(["--seconds", &seconds.to_string()])
        .stderr(std::fs::File::create(dir.join("run.err")).unwrap())
        .spawn()
        .unwrap();
    let frames = Arc::new(AtomicU64::new(0));
    let lidar_thread = {
        let (stop, frames) = (stop.clone(), frames.clone());
        let meta = meta.clone();
        std::thread::spawn(move || {
            serve_lidar(&lidar, &meta, lidar_port, base_ns, t0, &stop, &frames)
        })
    };
    let rate = std::env::var("SUBTRACK_BENCH_MEVS")
        .ok()
        .and_then(|s| s.parse::<f64>().ok())
        .map_or(RATE, |m| (m * 1e6) as u64);
    let packets = serve_events(rate, base_ns, t0, &stop, &mut run);
    let status = run.wait().unwrap();
    // `run` is this process's only child: its CPU time, now that it was waited for.
    let cpu = cpu_seconds();
    stop.store(true, Ordering::SeqCst);
    lidar_thread.join().unwrap();
    autopilot.join().unwrap();
    let wall = t0.elapsed().as_secs_f64();
    let sent = (frames.load(Ordering::SeqCst), packets, rate);
    report(&dir, status, cpu, wall, sent);
}

/// `run`'s recorder: into `dir/rec`, or off with `SUBTRACK_BENCH_NO_RECORD=1`.
fn record_args(dir: &Path) -> Vec<std::ffi::OsString> {
    if std::env::var_os("SUBTRACK_BENCH_NO_RECORD").is_some_and(|v| v == "1") {
        return vec!["--no-record".into()];
    }
    vec!["--record".into(), dir.join("rec").into_os_string()]
}

fn config(lidar_port: u16, meta: &Path) -> String {
    format!(
        "[mavlink]\narm = true\n[lidar]\nchannels = 128\ncolumns = 2048\nscan_hz = 10.0\n\
         [inputs.lidar]\nkind = \"ouster-udp\"\naddress = \"127.0.0.1\"\nlidar_port = {lidar_port}\n\
         imu_port = {}\nmetadata = \"{}\"\n[inputs.odometry]\nkind = \"mavlink\"\n",
        lidar_port.wrapping_add(1).max(1),
        meta.display()
    )
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// The simulated PX4 rover on `sock`, standing still, until `stop`.
fn serve_autopilot(sock: &UdpSocket, t0: Instant, stop: &AtomicBool) {
    let mut ap = SimAutopilot::new(SimConfig::for_firmware(SimFirmware::Px4Rover));
    ap.set_pose(Pose2::new(0.0, 0.0, 0.0));
    sock.set_read_timeout(Some(Duration::from_millis(5)))
        .unwrap();
    let mut buf = vec![0u8; 65_536];
    let mut peer = None;
    while !stop.load(Ordering::Relaxed) {
        if let Ok((n, from)) = sock.recv_from(&mut buf) {
            peer = Some(from);
            ap.handle_bytes(t0.elapsed().as_micros() as u64, &buf[..n]);
        }
        for frame in ap.poll(t0.elapsed().as_micros() as u64) {
            if let Some(p) = peer {
                let _ = sock.send_to(&frame, p);
            }
        }
    }
}

/// One scene at 128x2048: a person 3 m ahead in the entrance.
fn lidar_image(cfg: &LidarConfig) -> Vec<Pixel> {
    let sensor = |_f: f64| SensorPose {
        origin: V2::new(-40.0, 0.0),
        z: 0.55,
        yaw: 0.0,
    };
    let actors = |_f: f64| Actors {
        person: PersonState {
            position: V2::new(-37.0, 0.0),
            velocity: V2::default(),
            heading: 0.0,
            looking_back: false,
            walked_m: 0.0,
        },
        other: None,
    };
    let mine = Mine::standard();
    let scan = render_scan(
        cfg,
        &mine,
        &Vest::default(),
        0,
        &sensor,
        &actors,
        &mut Rng::new(1),
    );
    cloud_pixels(&scan.to_bytes(), 48)
}

/// A frame every scan period, its packets spread over it, until `stop`.
fn serve_lidar(
    cfg: &LidarConfig,
    meta: &subtrack_perception::ouster::SensorMetadata,
    port: u16,
    base_ns: u64,
    t0: Instant,
    stop: &AtomicBool,
    frames: &AtomicU64,
) {
    let image = lidar_image(cfg);
    let enc = PacketEncoder::for_sensor(meta);
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let period = Duration::from_micros(cfg.period_us());
    let w = u64::from(cfg.columns);
    let mut packets = Vec::new();
    for k in 0u32.. {
        if stop.load(Ordering::Relaxed) {
            return;
        }
        let start = t0 + period * k;
        let stamp = base_ns + (start - t0).as_nanos() as u64;
        let ts = |m: u32| stamp + u64::from(m) * period.as_nanos() as u64 / w;
        packets.clear();
        enc.encode(k as u16, &image, &ts, |b| packets.push(b.to_vec()))
            .unwrap();
        let step = period / packets.len() as u32;
        for (i, p) in (1u32..).zip(&packets) {
            // A packet leaves when its last column has been measured.
            sleep_until(start + step * i);
            let _ = sock.send_to(p, ("127.0.0.1", port));
        }
        frames.fetch_add(1, Ordering::Relaxed);
    }
}

fn sleep_until(t: Instant) {
    let now = Instant::now();
    if t > now {
        std::thread::sleep(t - now);
    }
}

/// One packet's EVT 3.0 words: `rate` events a second of uniform noise over `SPAN_US`.
fn noise_words(rate: u64) -> Vec<u8> {
    let n = rate * SPAN_US / 1_000_000;
    let mut rng = Rng::new(7);
    let mut enc = Encoder::new();
    let mut words = Vec::new();
    for i in 0..n {
        let e = Event {
            t: i * SPAN_US / n,
            x: (rng.uniform() * 1280.0) as u16 % 1280,
            y: (rng.uniform() * 720.0) as u16 % 720,
            p: u8::from(rng.uniform() < 0.5),
        };
        enc.push(e, &mut words).unwrap();
    }
    enc.flush(&mut words);
    words
}

/// Moves `words` (encoded over `[0, SPAN_US)`) on by `k` spans: each TIME_HIGH word
/// (type 0x8) gets `k` more in its 12 bits.
fn moved_on(words: &[u8], k: u64, out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(words);
    for w in out.chunks_exact_mut(2) {
        let v = u16::from_le_bytes([w[0], w[1]]);
        if v >> 12 == 0x8 {
            let high = ((u64::from(v & 0x0fff) + k) & 0x0fff) as u16;
            w.copy_from_slice(&(0x8000 | high).to_le_bytes());
        }
    }
}

/// Publishes `rate` events a second until `run` exits; gives the packets published.
fn serve_events(
    rate: u64,
    base_ns: u64,
    t0: Instant,
    stop: &AtomicBool,
    run: &mut std::process::Child,
) -> u64 {
    let words = noise_words(rate);
    let mut publisher = subtrack_live::publish::SensorPublisher::new(0).unwrap();
    let (topic, ty) = ("/event_camera/events", "event_camera_msgs/msg/EventPacket");
    publisher.advertise(topic, ty).unwrap();
    assert!(
        publisher.wait_matched(Duration::from_secs(30)).is_empty(),
        "run never subscribed to {topic}"
    );
    let span = Duration::from_micros(SPAN_US);
    let mut buf = Vec::new();
    let mut k = 0u64;
    // The stream starts at the next whole span after the subscription.
    let first = (t0.elapsed().as_micros() as u64).div_ceil(SPAN_US);
    while !stop.load(Ordering::Relaxed) {
        if run.try_wait().unwrap().is_some() {
            break;
        }
        let span_k = first + k;
        sleep_until(t0 + span * (span_k as u32 + 1));
        moved_on(&words, span_k, &mut buf);
        let pkt = EventPacket {
            header: Header::new(base_ns + span_k * SPAN_US * 1000, "camera"),
            height: 720,
            width: 1280,
            seq: k,
            time_base: 0,
            encoding: "evt3".into(),
            is_bigendian: false,
            events: buf.as_slice().into(),
        };
        let _ = publisher.publish(topic, ty, &pkt.encode(), None);
        k += 1;
    }
    k
}

/// User + system CPU seconds of this process's children that were waited for (`run`),
/// and of this process (the load generator).
fn cpu_seconds() -> (f64, f64) {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit_once(')').map_or("", |(_, r)| r);
    // proc(5): field 3 (the state) first, then 14 to 17 are utime, stime, cutime and
    // cstime in clock ticks (100 a second).
    let f: Vec<&str> = after.split_whitespace().collect();
    let ticks = |field: usize| {
        f.get(field - 3)
            .and_then(|s| s.parse::<u64>().ok())
            .unwrap_or(0) as f64
            / 100.0
    };
    (ticks(16) + ticks(17), ticks(14) + ticks(15))
}

/// Prints `run`'s figures, the load and the machine; `cpu`: `run`'s and this
/// process's CPU seconds; `sent`: lidar frames, event packets, event rate.
fn report(
    dir: &Path,
    status: std::process::ExitStatus,
    cpu: (f64, f64),
    wall: f64,
    sent: (u64, u64, u64),
) {
    let (frames, packets, rate) = sent;
    let log = std::fs::read_to_string(dir.join("run.err")).unwrap_or_default();
    println!("--- subtrack run (exit {status})");
    let keys = ["latency:", "lidar ", "events ", "odometry ", "stop:"];
    for l in log
        .lines()
        .filter(|l| keys.iter().any(|k| l.starts_with(k)) || l.contains(" cycles, "))
    {
        println!("{l}");
    }
    let stalls = log.lines().filter(|l| l.contains("stalled (")).count();
    println!("watchdog stall reports: {stalls}");
    println!("--- load");
    println!(
        "sent: {frames} lidar frames (OS0-128 2048x10, RNG19_RFL8_SIG16_NIR16, 128 packets \
         each), {packets} event packets ({:.1} Mev/s of EVT 3.0)",
        rate as f64 / 1e6
    );
    println!(
        "CPU over {wall:.1} s wall: run {:.1} s ({:.0} % of one core), load generator {:.1} s",
        cpu.0,
        100.0 * cpu.0 / wall,
        cpu.1
    );
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|c| {
            c.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_owned())
        })
        .unwrap_or_default();
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "machine: {model}, {} CPUs, load average {}",
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        load.split_whitespace()
            .take(3)
            .collect::<Vec<_>>()
            .join(" ")
    );
    let _ = std::fs::remove_dir_all(dir.join("rec"));
}
