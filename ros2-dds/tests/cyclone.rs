//! subtrack-dds against an independent DDS: Eclipse Cyclone DDS (its Python binding,
//! `tests-py/dds/ros2_peer.py`) publishes PointCloud2, EventPacket and Odometry under
//! their ROS 2 DDS names and receives a Twist and an Odometry that subtrack publishes.
//! Each test runs in a network namespace of its own with only loopback.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use serde_json::Value;
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use subtrack_dds::{DdsNode, Qos, RawMessage, RawSubscription, types};
use subtrack_perception::ros::{CdrWriter, Header, Odometry, Pose, decode, encode};
use subtrack_testkit::{netns, python, workspace_root};

const COUNT: usize = 20;

fn peer(args: &[&str]) -> (Child, mpsc::Receiver<Value>) {
    let script = workspace_root().join("tests-py/dds/ros2_peer.py");
    let mut child = Command::new(python())
        .arg(script)
        .args(args)
        .stdout(Stdio::piped())
        .spawn()
        .expect("start the Cyclone DDS peer");
    let out = child.stdout.take().unwrap();
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines() {
            let v: Value = serde_json::from_str(&line.unwrap()).expect("peer prints JSON");
            if tx.send(v).is_err() {
                break;
            }
        }
    });
    (child, rx)
}

fn hex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

/// Equal bytes, or a failure naming the first difference (not the whole message).
fn same_bytes(got: &[u8], want: &[u8], what: &str) {
    let first = got.iter().zip(want).position(|(a, b)| a != b);
    assert!(
        got.len() == want.len() && first.is_none(),
        "{what}: {} bytes received, {} sent, first difference at {first:?}: got {:02x?} want {:02x?}",
        got.len(),
        want.len(),
        got.get(..got.len().min(16)),
        want.get(..want.len().min(16)),
    );
}

fn stamp(f: &Value) -> u64 {
    f["stamp_ns"].as_u64().unwrap()
}

/// Floats as the bit patterns the peer prints (exact through JSON).
fn bits(v: &[f64]) -> Value {
    v.iter().map(|x| x.to_bits()).collect()
}

/// Our decoder's reading of a received message equals the peer's own fields.
fn check_fields(topic: &str, cdr: &[u8], f: &Value) {
    match topic {
        "/ouster/points" => {
            let m = decode::point_cloud2(cdr).unwrap();
            assert_eq!(m.header.stamp.as_nanos(), stamp(f));
            assert_eq!(m.header.frame_id, f["frame_id"].as_str().unwrap());
            assert_eq!(u64::from(m.height), f["height"].as_u64().unwrap());
            assert_eq!(u64::from(m.width), f["width"].as_u64().unwrap());
            assert_eq!(u64::from(m.point_step), f["point_step"].as_u64().unwrap());
            assert_eq!(u64::from(m.row_step), f["row_step"].as_u64().unwrap());
            let names: Vec<&str> = m.fields.iter().map(|p| p.name.as_str()).collect();
            let want: Vec<&str> = f["fields"]
                .as_array()
                .unwrap()
                .iter()
                .map(|n| n.as_str().unwrap())
                .collect();
            assert_eq!(names, want);
            assert_eq!(m.data.len() as u64, f["data_len"].as_u64().unwrap());
        }
        "/event_camera/events" => {
            let m = decode::event_packet(cdr).unwrap();
            assert_eq!(m.header.stamp.as_nanos(), stamp(f));
            assert_eq!(m.seq, f["seq"].as_u64().unwrap());
            assert_eq!(m.encoding, f["encoding"].as_str().unwrap());
            assert_eq!(u64::from(m.width), f["width"].as_u64().unwrap());
            assert_eq!(m.events.len() as u64, f["events_len"].as_u64().unwrap());
        }
        "/odom" | "/subtrack/odom" => {
            let m = decode::odometry(cdr).unwrap();
            assert_eq!(m.header.stamp.as_nanos(), stamp(f));
            assert_eq!(m.child_frame_id, f["child_frame_id"].as_str().unwrap());
            assert_eq!(bits(&m.pose.position), f["position"]);
            assert_eq!(bits(&m.pose.orientation), f["orientation"]);
            assert_eq!(bits(&m.linear), f["linear"]);
            assert_eq!(bits(&m.angular), f["angular"]);
        }
        other => panic!("unexpected topic {other}"),
    }
}

fn subscribe_all(node: &DdsNode) -> Vec<(&'static str, RawSubscription)> {
    [
        ("/ouster/points", types::POINT_CLOUD2),
        ("/event_camera/events", types::EVENT_PACKET),
        ("/odom", types::ODOMETRY),
    ]
    .into_iter()
    .map(|(t, ty)| (t, node.subscribe(t, ty, Qos::SensorData).unwrap()))
    .collect()
}

/// Receives from every subscription until the peer has exited and 1 s passed quietly.
fn receive_all(
    subs: &mut [(&'static str, RawSubscription)],
    child: &mut Child,
) -> BTreeMap<&'static str, Vec<RawMessage>> {
    let mut got: BTreeMap<&'static str, Vec<RawMessage>> = BTreeMap::new();
    let end = Instant::now() + Duration::from_secs(60);
    let mut quiet_since: Option<Instant> = None;
    while Instant::now() < end {
        let mut any = false;
        for (t, s) in subs.iter_mut() {
            while let Some(m) = s.recv(Duration::from_millis(2)).unwrap() {
                got.entry(*t).or_default().push(m);
                any = true;
            }
        }
        let exited = child.try_wait().unwrap().is_some();
        match (exited, any, quiet_since) {
            (true, false, None) => quiet_since = Some(Instant::now()),
            (true, false, Some(q)) if q.elapsed() > Duration::from_secs(1) => break,
            (_, true, _) => quiet_since = None,
            _ => {}
        }
    }
    got
}

#[test]
fn cyclone_publishes_to_subtrack() {
    if !netns::isolate("cyclone_publishes_to_subtrack") {
        return;
    }
    let node = DdsNode::new(0).unwrap();
    let mut subs = subscribe_all(&node);
    let count = COUNT.to_string();
    let (mut child, lines) = peer(&["publish", "--count", &count, "--period-ms", "20"]);
    let got = receive_all(&mut subs, &mut child);
    assert!(child.wait().unwrap().success(), "the peer failed");
    let sent: Vec<Value> = lines.try_iter().collect();
    assert_eq!(
        sent.len(),
        3 * COUNT,
        "the peer reports every message it sent"
    );
    for (topic, sub) in &subs {
        let rx = got.get(topic).map_or(&[][..], Vec::as_slice);
        assert_eq!(rx.len(), COUNT, "{topic}: every message sent arrives once");
        assert_eq!(
            sub.lost(),
            0,
            "{topic}: no gap in the writer's sequence numbers"
        );
        let tx = sent.iter().filter(|v| v["topic"] == *topic);
        for (i, (m, s)) in rx.iter().zip(tx).enumerate() {
            assert_eq!(s["index"].as_u64().unwrap(), i as u64);
            let want = hex(s["cdr"].as_str().unwrap());
            // On the wire Cyclone pads the body to a multiple of 4 with zeros and
            // counts the padding in the header's option bits, which RustDDS does not
            // hand over (they read 0): the sent bytes, then that padding.
            let padded = 4 + (want.len() - 4).div_ceil(4) * 4;
            let mut wire = want.clone();
            wire.resize(padded, 0);
            same_bytes(&m.cdr, &wire, &format!("{topic} #{i}"));
            check_fields(topic, &m.cdr, &s["fields"]);
            // Cyclone sends INFO_TS ahead of each sample; RustDDS keeps the timestamp of
            // the datagram that completes a fragmented sample, which carries none.
            let fragmented = m.cdr.len() > 60_000;
            let Some(src) = m.source_time_ns else {
                assert!(fragmented, "{topic} #{i}: no DDS source timestamp");
                continue;
            };
            // One host, one clock: the sample was received after it was written, and
            // within the test's run time.
            assert!(
                m.receive_time_ns + 1_000_000 >= src,
                "{topic}: received before sent"
            );
            assert!(
                m.receive_time_ns - src < 30_000_000_000,
                "{topic}: stamps far apart"
            );
        }
    }
}

/// A `geometry_msgs/msg/Twist` (two Vector3) as little-endian CDR.
fn twist(v: f64, w: f64) -> Vec<u8> {
    let mut c = CdrWriter::new();
    c.f64_array(&[v, 0.0, 0.0, 0.0, 0.0, w]);
    c.finish()
}

fn odometry(i: usize) -> Vec<u8> {
    let h = Header::new(1_700_000_000_000_000_000 + i as u64 * 50_000_000, "odom");
    let pose = Pose::planar(0.25 * i as f64, -0.5, 0.1 * i as f64);
    encode::odometry(&Odometry::planar(h, "base_link", pose, 0.4, -0.1))
}

fn wait_for(what: &str, ok: impl Fn() -> bool) {
    let end = Instant::now() + Duration::from_secs(20);
    while !ok() {
        assert!(
            Instant::now() < end,
            "{what} never matched the Cyclone reader"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn subtrack_publishes_to_cyclone() {
    if !netns::isolate("subtrack_publishes_to_cyclone") {
        return;
    }
    let (mut child, lines) = peer(&["subscribe", "--expect", "5", "--seconds", "30"]);
    let ready = lines.recv_timeout(Duration::from_secs(30)).unwrap();
    assert_eq!(ready["ready"], true);
    let node = DdsNode::new(0).unwrap();
    let cmd = node
        .publisher("/cmd_vel", types::TWIST, Qos::Reliable)
        .unwrap();
    let odom = node
        .publisher("/subtrack/odom", types::ODOMETRY, Qos::SensorData)
        .unwrap();
    wait_for("/cmd_vel", || cmd.matched() > 0);
    wait_for("/subtrack/odom", || odom.matched() > 0);
    std::thread::sleep(Duration::from_millis(500));
    let mut sent: BTreeMap<&str, Vec<Vec<u8>>> = BTreeMap::new();
    for i in 0..5 {
        let t = twist(0.1 * i as f64, -0.2);
        cmd.publish(&t, None).unwrap();
        sent.entry("/cmd_vel").or_default().push(t);
        let o = odometry(i);
        odom.publish(&o, Some(1_700_000_000_000_000_000)).unwrap();
        sent.entry("/subtrack/odom").or_default().push(o);
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(
        child.wait().unwrap().success(),
        "Cyclone did not get 5 of each"
    );
    let got: Vec<Value> = lines.try_iter().collect();
    for (topic, want) in &sent {
        let rx: Vec<&Value> = got.iter().filter(|v| v["topic"] == *topic).collect();
        assert_eq!(rx.len(), want.len(), "{topic}");
        for (i, (r, w)) in rx.iter().zip(want).enumerate() {
            same_bytes(
                &hex(r["cdr"].as_str().unwrap()),
                w,
                &format!("{topic} #{i}"),
            );
        }
    }
    let first = got.iter().find(|v| v["topic"] == "/cmd_vel").unwrap();
    assert_eq!(first["fields"]["angular"], bits(&[0.0, 0.0, -0.2]));
    let odom0 = got.iter().find(|v| v["topic"] == "/subtrack/odom").unwrap();
    check_fields("/subtrack/odom", &odometry(0), &odom0["fields"]);
}

#[test]
fn a_message_that_is_not_little_endian_cdr_is_refused_by_topic() {
    if !netns::isolate("a_message_that_is_not_little_endian_cdr_is_refused_by_topic") {
        return;
    }
    let node = DdsNode::new(0).unwrap();
    let p = node
        .publisher("/cmd_vel", types::TWIST, Qos::Reliable)
        .unwrap();
    let e = p.publish(&[0, 0, 0, 0, 1, 2], None).unwrap_err();
    assert!(e.to_string().contains("/cmd_vel"), "{e}");
    assert!(p.publish(&[0, 1], None).is_err());
    assert!(
        node.subscribe("cmd_vel", types::TWIST, Qos::Reliable)
            .is_err()
    );
}
