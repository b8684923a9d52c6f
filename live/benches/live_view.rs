//! What the live view costs the control loop: the loop's work per message (decode, the
//! fusion node with the NMPC, and the hand-offs to the live view `subtrack run` makes)
//! on a synthetic recording played in real time, three ways: no live view; the live
//! view with no client; the live view with a connected client (@foxglove/ws-protocol's,
//! `tests-py/foxglove/live_client.mjs`, subscribed to every channel).
//!
//! `cargo bench -p subtrack-live --bench live_view` prints, per mode, the loop time per
//! message and per message that ended a cycle (p50, p99, max), the cycles the view
//! served and the items it dropped. Figures, not assertions (docs/benchmarks.md).
#![allow(missing_docs, clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::Cursor;
use std::net::SocketAddr;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use subtrack_core::Pose2;
use subtrack_core::nmpc::NmpcParams;
use subtrack_live::live_view::LiveView;
use subtrack_perception::fusion::{
    CycleOutput, FusionNode, Input, NmpcController, PacketDetector, default_rig,
};
use subtrack_perception::replay::ReplayConfig;
use subtrack_perception::replay::log::{LogMessage, LogReader};
use subtrack_perception::replay::synth::{SceneParams, write_scene};
use subtrack_perception::ros::{EventPacket, Odometry, PointCloud2};

const SECONDS: u64 = 10;

fn recording() -> Vec<LogMessage> {
    let p = SceneParams {
        duration_us: SECONDS * 1_000_000,
        ..SceneParams::default()
    };
    let (log, _) = write_scene(Cursor::new(Vec::new()), &p, &default_rig()).unwrap();
    let log = log.into_inner();
    let mut r = LogReader::new(Cursor::new(&log), log.len() as u64);
    let mut out = Vec::new();
    while let Some(m) = r.next_message().unwrap() {
        out.push(m);
    }
    out
}

/// One message through the node as `run` feeds it (header stamp, else the log time).
fn feed(node: &mut Node, m: &LogMessage, cfg: &ReplayConfig, out: &mut Vec<CycleOutput>) {
    let us = |s: u64| if s == 0 { m.log_time / 1_000 } else { s };
    let t = m.channel.topic.as_str();
    if t == cfg.events_topic {
        let p = EventPacket::decode(&m.data).unwrap();
        node.push(Input::Events(us(p.header.stamp.as_micros()), &p), out)
            .unwrap();
    } else if t == cfg.cloud_topic {
        let c = PointCloud2::decode(&m.data).unwrap();
        node.push(Input::Cloud(us(c.header.stamp.as_micros()), &c), out)
            .unwrap();
    } else if t == cfg.odom_topic {
        let o = Odometry::decode(&m.data).unwrap();
        let q = &o.pose;
        let pose = Pose2::new(q.position[0] as f32, q.position[1] as f32, q.yaw() as f32);
        node.push(Input::Pose(us(o.header.stamp.as_micros()), pose), out)
            .unwrap();
    }
}

type Node = FusionNode<PacketDetector, NmpcController>;

struct Figures {
    per_message: Vec<u64>,
    per_cycle: Vec<u64>,
    /// The hand-offs alone (event packet copy and `try_send`, cycle clone and `try_send`).
    handoff: Vec<u64>,
}

/// Plays `msgs` in real time; the loop's time per message, ns.
fn play(msgs: &[LogMessage], cfg: &ReplayConfig, view: Option<&LiveView>) -> Figures {
    let controller = NmpcController::new(NmpcParams::default()).unwrap();
    let mut node = FusionNode::new(
        cfg.fusion.clone(),
        PacketDetector::new(cfg.events),
        controller,
    )
    .unwrap();
    let mut cycles = Vec::new();
    let mut f = Figures {
        per_message: Vec::new(),
        per_cycle: Vec::new(),
        handoff: Vec::new(),
    };
    let (t0, log0) = (Instant::now(), msgs[0].log_time);
    for m in msgs {
        let due = Duration::from_nanos(m.log_time - log0);
        if let Some(w) = due.checked_sub(t0.elapsed()) {
            std::thread::sleep(w);
        }
        let t = Instant::now();
        let mut handoff = Duration::ZERO;
        if let Some(v) = view
            && m.channel.topic == cfg.events_topic
        {
            let th = Instant::now();
            v.events(m.log_time, || m.data.clone());
            handoff += th.elapsed();
        }
        feed(&mut node, m, cfg, &mut cycles);
        let ended = !cycles.is_empty();
        for c in cycles.drain(..) {
            if let Some(v) = view {
                let th = Instant::now();
                v.cycle(&c);
                handoff += th.elapsed();
            }
        }
        let ns = t.elapsed().as_nanos() as u64;
        if view.is_some() {
            f.handoff.push(handoff.as_nanos() as u64);
        }
        f.per_message.push(ns);
        if ended {
            f.per_cycle.push(ns);
        }
    }
    f
}

fn quantiles(v: &mut [u64]) -> String {
    v.sort_unstable();
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize] as f64 * 1e-6;
    format!(
        "p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms (n {})",
        at(0.5),
        at(0.99),
        at(1.0),
        v.len()
    )
}

fn report(mode: &str, mut f: Figures, extra: &str) {
    println!("{mode}:");
    println!("  per message: {}", quantiles(&mut f.per_message));
    println!("  per cycle:   {}", quantiles(&mut f.per_cycle));
    if !f.handoff.is_empty() {
        println!("  hand-offs:   {}", quantiles(&mut f.handoff));
    }
    if !extra.is_empty() {
        println!("  {extra}");
    }
}

fn main() {
    let msgs = recording();
    let cfg = ReplayConfig {
        progress: false,
        ..Default::default()
    };
    println!(
        "{} messages, {SECONDS} s synthetic recording, played in real time",
        msgs.len()
    );
    report("no live view", play(&msgs, &cfg, None), "");

    let any: SocketAddr = "127.0.0.1:0".parse().unwrap();
    let view = LiveView::start(any, &cfg).unwrap();
    let f = play(&msgs, &cfg, Some(&view));
    let r = view.stop();
    report("live view, no client", f, &format!("{r:?}"));

    let view = LiveView::start(any, &cfg).unwrap();
    let out = std::env::temp_dir().join(format!("live-view-bench-{}.mcap", std::process::id()));
    let script = subtrack_testkit::foxglove_validator().with_file_name("live_client.mjs");
    let client = Command::new("node")
        .arg(script)
        .arg(format!("ws://{}", view.address()))
        .arg(&out)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    // Until the client has connected (its subscriptions follow the first messages).
    std::thread::sleep(Duration::from_secs(2));
    let f = play(&msgs, &cfg, Some(&view));
    let r = view.stop();
    let o = client.wait_with_output().unwrap();
    let summary = String::from_utf8_lossy(&o.stdout);
    let received = serde_json::from_str::<serde_json::Value>(summary.trim())
        .map(|v| {
            serde_json::json!({"messages": v["messages"], "by_topic": v["by_topic"], "errors": v["errors"]})
        })
        .unwrap_or_default();
    let _ = std::fs::remove_file(&out);
    report(
        "live view, one client subscribed to every channel",
        f,
        &format!("{r:?}; client received {received}"),
    );
}
