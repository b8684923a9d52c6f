//! Log size and write time by `--record-points` mode and zstd level: re-writes every
//! message of a full-point log (the demo's `run.mcap` written with
//! `--record-points full`) through `McapLogWriter` and prints MB, MB per minute of log
//! and write seconds. The figures behind `ZSTD_LEVEL` (docs/benchmarks.md).
//!
//! `cargo bench -p subtrack-perception --bench log_size -- PATH/run.mcap
//! [--only-compact] [--levels 3,6] [--skip TOPIC,TOPIC]` (without a path it prints this usage and exits).
#![allow(missing_docs, clippy::unwrap_used, clippy::expect_used)]

use std::io::Cursor;
use std::time::Instant;
use subtrack_perception::replay::McapLogWriter;
use subtrack_perception::replay::writer::PointRecord;

/// `--levels 3,6`: only these zstd levels.
fn chosen_levels() -> Option<Vec<u32>> {
    let args: Vec<String> = std::env::args().collect();
    let i = args.iter().position(|a| a == "--levels")?;
    Some(
        args.get(i + 1)?
            .split(',')
            .map(|l| l.parse().expect("--levels takes numbers like 3,6"))
            .collect(),
    )
}

fn main() {
    let Some(path) = std::env::args().skip(1).find(|a| a.ends_with(".mcap")) else {
        eprintln!("usage: cargo bench -p subtrack-perception --bench log_size -- RUN.mcap");
        return;
    };
    let input = std::fs::read(&path).unwrap();
    let msgs: Vec<_> = mcap::MessageStream::new(&input)
        .unwrap()
        .map(|m| m.unwrap())
        .collect();
    let (t0, t1) = (
        msgs.iter().map(|m| m.log_time).min().unwrap(),
        msgs.iter().map(|m| m.log_time).max().unwrap(),
    );
    let minutes = (t1 - t0) as f64 * 1e-9 / 60.0;
    println!(
        "input {path}: {:.1} MB, {} messages, {:.1} s of log",
        input.len() as f64 / 1e6,
        msgs.len(),
        minutes * 60.0
    );
    // `--skip TOPIC,TOPIC`: leave these topics out (to measure what each costs).
    let args: Vec<String> = std::env::args().collect();
    let skipped: Vec<&str> = args
        .iter()
        .position(|a| a == "--skip")
        .and_then(|i| args.get(i + 1))
        .map(|t| t.split(',').collect())
        .unwrap_or_default();
    println!("mode     level      MB   MB/min  write s");
    for (mode, points) in [
        ("full", PointRecord::Full),
        ("compact", PointRecord::Compact),
        ("none", PointRecord::None),
    ] {
        if std::env::args().any(|a| a == "--only-compact") && points != PointRecord::Compact {
            continue;
        }
        let levels: Vec<u32> = if points == PointRecord::None {
            vec![3]
        } else {
            chosen_levels().unwrap_or_else(|| vec![1, 3, 6, 9, 12])
        };
        for level in levels {
            let started = Instant::now();
            let mut w = McapLogWriter::with_level(Cursor::new(Vec::new()), "ros2", level)
                .unwrap()
                .with_points(points);
            for m in &msgs {
                if skipped.contains(&m.channel.topic.as_str()) {
                    continue;
                }
                let s = m.channel.schema.as_ref().unwrap();
                w.write_cdr(&m.channel.topic, &s.name, m.log_time, &m.data)
                    .unwrap();
            }
            let bytes = w.finish().unwrap().into_inner().len() as f64;
            println!(
                "{mode:8} {level:5} {:7.1} {:8.1} {:8.2}",
                bytes / 1e6,
                bytes / 1e6 / minutes,
                started.elapsed().as_secs_f64()
            );
        }
    }
}
