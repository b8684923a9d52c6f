//! The MCAP and CDR fuzz corpora (`fuzz/seeds/mcap`, `fuzz/seeds/cdr`) replayed as
//! tests: every seed goes through the bounded reader and the CDR decoders without a
//! panic, and the intact seeds read back what they were written from. The seeds are
//! made by this crate's writers (a small log, then cuts, flips and huge lengths of it)
//! and rewritten with `SUBTRACK_WRITE_SEEDS=1`.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use std::io::Cursor;
use std::path::PathBuf;
use subtrack_perception::replay::McapLogWriter;
use subtrack_perception::replay::log::LogReader;
use subtrack_perception::ros::{
    EventPacket, Header, Odometry, PointCloud2, Pose, PoseStamped, Time,
};

fn dir(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz/seeds")
        .join(name)
}

fn odometry(i: u64) -> Odometry {
    let t = 1_000_000_000 + i * 50_000_000;
    let header = Header {
        stamp: Time::from_nanos(t),
        frame_id: "odom".into(),
    };
    let pose = Pose {
        position: [i as f64 * 0.1, 0.0, 0.0],
        orientation: [0.0, 0.0, 0.0, 1.0],
    };
    Odometry::planar(header, "base_link", pose, 0.5, 0.0)
}

fn small_log() -> Vec<u8> {
    let mut w = McapLogWriter::new(Cursor::new(Vec::new()), "ros2").unwrap();
    for i in 0..8u64 {
        w.write_odometry("/odom", 1_000_000_000 + i * 50_000_000, &odometry(i))
            .unwrap();
    }
    w.finish().unwrap().into_inner()
}

fn seeds() -> Vec<(&'static str, String, Vec<u8>)> {
    let log = small_log();
    let n = log.len();
    let mut v = vec![("mcap", "log.mcap".to_string(), log.clone())];
    for k in [9, n / 3, n / 2, n - 9] {
        v.push(("mcap", format!("cut-{k}.mcap"), log[..k].to_vec()));
    }
    let mut flip = log.clone();
    flip[n / 2] ^= 0x40;
    v.push(("mcap", "flip.mcap".into(), flip));
    let mut huge = log.clone();
    huge[9..17].copy_from_slice(&(1u64 << 62).to_le_bytes());
    v.push(("mcap", "huge-header.mcap".into(), huge));
    let odom = odometry(3).encode();
    v.push(("cdr", "odometry.cdr".into(), odom.clone()));
    v.push((
        "cdr",
        "odometry-cut.cdr".into(),
        odom[..odom.len() / 2].to_vec(),
    ));
    let mut long = odom.clone();
    long[8..12].copy_from_slice(&u32::MAX.to_le_bytes());
    v.push(("cdr", "odometry-long-string.cdr".into(), long));
    v
}

fn every_seed() -> Vec<(String, Vec<u8>)> {
    let mut files = Vec::new();
    for d in ["mcap", "cdr"] {
        for e in std::fs::read_dir(dir(d)).unwrap() {
            let p = e.unwrap().path();
            files.push((p.display().to_string(), std::fs::read(&p).unwrap()));
        }
    }
    files.sort();
    files
}

/// Rewrites the seeds once per run when `SUBTRACK_WRITE_SEEDS` is set.
fn write_seeds_if_asked() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        if std::env::var_os("SUBTRACK_WRITE_SEEDS").is_some() {
            for (d, name, bytes) in seeds() {
                std::fs::create_dir_all(dir(d)).unwrap();
                std::fs::write(dir(d).join(name), bytes).unwrap();
            }
        }
    });
}

#[test]
fn the_seeds_are_the_ones_the_writers_make() {
    write_seeds_if_asked();
    for (d, name, bytes) in seeds() {
        let p = dir(d).join(&name);
        assert_eq!(
            std::fs::read(&p).unwrap(),
            bytes,
            "{} is stale",
            p.display()
        );
    }
}

#[test]
fn every_seed_reads_without_a_panic_in_log_time_order() {
    write_seeds_if_asked();
    let seeds = every_seed();
    assert!(seeds.len() >= 10, "{} seeds", seeds.len());
    for (name, data) in seeds {
        let mut r = LogReader::new(Cursor::new(&data), data.len() as u64);
        let mut last = 0;
        let mut n = 0;
        while let Some(m) = r.next_message().unwrap() {
            assert!(m.log_time >= last, "{name}");
            last = m.log_time;
            n += 1;
        }
        let _ = (EventPacket::decode(&data), PointCloud2::decode(&data));
        let _ = (Odometry::decode(&data), PoseStamped::decode(&data));
        if name.ends_with("/log.mcap") {
            assert_eq!(n, 8, "{name}");
            assert!(r.damage.is_empty() && r.stopped.is_none(), "{name}");
        } else if name.contains("/cut-") || name.contains("/huge") {
            assert!(
                r.stopped.is_some() || r.damage_count > 0,
                "{name}: damage unreported"
            );
        }
    }
}

#[test]
fn the_intact_cdr_seed_decodes_to_what_was_encoded() {
    write_seeds_if_asked();
    let o = Odometry::decode(&std::fs::read(dir("cdr").join("odometry.cdr")).unwrap()).unwrap();
    assert_eq!(o.pose.position, odometry(3).pose.position);
    assert!(
        Odometry::decode(&std::fs::read(dir("cdr").join("odometry-cut.cdr")).unwrap()).is_err()
    );
}
