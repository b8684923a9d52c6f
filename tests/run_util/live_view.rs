//! `subtrack run`'s live view seen by an independent client: @foxglove/ws-protocol's
//! FoxgloveClient (`tests-py/foxglove/live_client.mjs`) subscribes to every advertised
//! channel and writes what it got to an MCAP file, which is then checked against the
//! official Foxglove schemas (validate.mjs) and against replay's output of the run's
//! recording.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, dead_code)]

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use subtrack_perception::replay::log::LogReader;

/// A TCP port free on 127.0.0.1 now.
pub fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap().port()
}

/// Starts the client on `ws://127.0.0.1:port`, writing to `out`; it retries until the
/// server listens and ends when the server closes the connection, or leaves after
/// `max_s` seconds.
pub fn start_client(port: u16, out: &Path, max_s: u32) -> Child {
    let validator = subtrack_testkit::foxglove_validator();
    let script = validator.with_file_name("live_client.mjs");
    Command::new("node")
        .arg(script)
        .arg(format!("ws://127.0.0.1:{port}"))
        .arg(out)
        .arg(max_s.to_string())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("start node live_client.mjs")
}

/// Waits for the client; returns its summary line. `closed_by_server`: it must have
/// ended because the server closed the connection (else it left by itself).
pub fn finish_client(client: Child, closed_by_server: bool) -> serde_json::Value {
    let o = client.wait_with_output().unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success() == closed_by_server,
        "live_client.mjs {:?}: {text}{}",
        o.status,
        String::from_utf8_lossy(&o.stderr)
    );
    serde_json::from_str(text.trim()).unwrap()
}

/// (topic, schema name, schema encoding, schema bytes, message encoding) of every channel,
/// and every message by (topic, log time).
type Channels = BTreeSet<(String, String, String, Vec<u8>, String)>;
type Messages = BTreeMap<(String, u64), Vec<u8>>;

fn read(file: &Path) -> (Channels, Messages, BTreeMap<String, usize>) {
    let f = std::fs::File::open(file).unwrap();
    let len = f.metadata().unwrap().len();
    let mut r = LogReader::new(std::io::BufReader::new(f), len);
    let (mut channels, mut messages, mut counts) =
        (Channels::new(), Messages::new(), BTreeMap::new());
    while let Some(m) = r.next_message().unwrap() {
        let c = &m.channel;
        let (name, enc, data) = c.schema.as_ref().map_or_else(
            || (String::new(), String::new(), Vec::new()),
            |s| (s.name.clone(), s.encoding.clone(), s.data.to_vec()),
        );
        channels.insert((c.topic.clone(), name, enc, data, c.message_encoding.clone()));
        *counts.entry(c.topic.clone()).or_insert(0) += 1;
        // The static tree comes again every second, the same message each time.
        messages.insert((c.topic.clone(), m.log_time), m.data);
    }
    (channels, messages, counts)
}

/// What the client received from the live run is what replay of the run's recording
/// writes: the same channels (topic, schema name, encoding and bytes, message
/// encoding), and every received message byte for byte the one replay wrote on that
/// topic at that time; nearly every cycle arrived; and the official Foxglove schemas
/// (validate.mjs, @foxglove/schemas) accept every received message.
pub fn assert_live_matches_replay(
    live: &Path,
    replay: &Path,
    client: &serde_json::Value,
    run_log: &str,
) {
    println!(
        "live client: {} messages, per topic {}, errors {}, subscriptions refused and made \
         again {}",
        client["messages"], client["by_topic"], client["errors"], client["resubscribed"]
    );
    assert_eq!(client["connected"], true, "{client}");
    let o = Command::new("node")
        .arg(subtrack_testkit::foxglove_validator())
        .arg(live)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "validate.mjs of the live view: {text}");
    let (mut live_ch, mut live_msgs, live_counts) = read(live);
    // The run's health, served live beside replay's topics (replay has no health).
    let health = "/subtrack/health";
    live_ch.retain(|c| c.0 != health);
    let healths: Vec<Vec<u8>> = live_msgs
        .extract_if(.., |(topic, _), _| topic == health)
        .map(|(_, data)| data)
        .collect();
    assert!(
        healths.len() >= 5,
        "{} health messages served",
        healths.len()
    );
    for h in &healths {
        let v: serde_json::Value = serde_json::from_slice(h).unwrap();
        assert!(v["inputs"].is_array() && v["cycles"].is_u64(), "{v}");
    }
    assert!(
        healths
            .iter()
            .any(|h| serde_json::from_slice::<serde_json::Value>(h).unwrap()["started"] == true),
        "no served health says started"
    );
    let (replay_ch, replay_msgs, replay_counts) = read(replay);
    let topics = |c: &Channels| c.iter().map(|c| c.0.clone()).collect::<Vec<_>>();
    assert_eq!(
        topics(&live_ch),
        topics(&replay_ch),
        "advertised topics vs replay's"
    );
    assert_eq!(
        live_ch, replay_ch,
        "advertised channels (schemas, encodings) vs replay's"
    );
    let (mut matched, mut partial_images, mut image_matched) = (0, 0, false);
    // In (topic, time) order: each topic's messages by time.
    for ((topic, t), data) in &live_msgs {
        let Some(r) = replay_msgs.get(&(topic.clone(), *t)) else {
            panic!("{topic} at {t}: served live, not in replay's output");
        };
        // The view keeps events only while a client is connected: the first images
        // after it connected may lack earlier events of their window.
        if topic == "/subtrack/events/image" && !image_matched && r != data {
            partial_images += 1;
            continue;
        }
        image_matched |= topic == "/subtrack/events/image";
        assert!(r == data, "{topic} at {t}: live bytes differ from replay's");
        matched += 1;
    }
    assert!(
        partial_images <= 2,
        "{partial_images} leading images differ from replay's"
    );
    println!(
        "live view: {matched} messages byte-identical to replay's ({partial_images} leading \
         images partial); per topic live/replay: {:?}",
        live_counts
            .iter()
            .map(|(k, n)| (k.clone(), *n, replay_counts.get(k).copied().unwrap_or(0)))
            .collect::<Vec<_>>()
    );
    // Nearly every cycle: only those before the client's subscriptions were answered may
    // be missing (the run started streaming ~2 s after the client connected).
    let cmd = "/subtrack/cmd";
    let (got, all) = (
        live_counts.get(cmd).copied().unwrap_or(0),
        replay_counts[cmd],
    );
    assert!(
        got * 10 >= all * 9,
        "{got} of replay's {all} commands served live\n{run_log}"
    );
    let line = run_log
        .lines()
        .find(|l| l.starts_with("live view: ") && l.contains("served"))
        .unwrap_or_else(|| panic!("no live view report in:\n{run_log}"));
    println!("{line}");
}
