//! `subtrack events detect` as a whole process against faery's decoder on the same file.
//!
//! The file: the benches' `uniform` scene (six reflectors of two robots at 10 and 20 Hz in
//! 20 Mev/s of uniform noise) for 1.55 s, about 31 M events in EVT 3.0 (written once into
//! the target folder and reused). Each side runs three times, alternating; the fastest
//! run of each is kept (that removes the other processes' pre-emption on a shared
//! machine, not work). subtrack: the whole process, from start to exit (open, header,
//! detector set-up, decode + filter + cluster, JSON lines to a file). faery 0.7.1 (from
//! the Python package index, `tests-py/requirements.txt`): the decoding loop only, timed
//! inside the interpreter (iterating `faery.events_stream_from_file` over the file, every
//! event packet materialised as faery's numpy array), so its start-up is not counted
//! against it; its whole process is printed beside.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;

use subtrack_perception::events::evt3;

/// Length of the generated recording.
const SECS_US: u64 = 1_550_000;

/// faery's side: prints the events decoded and the seconds its decoding loop took.
const FAERY: &str = r#"
import sys, time
import faery
t = time.perf_counter()
n = 0
for packet in faery.events_stream_from_file(sys.argv[1]):
    n += len(packet)
print(n, time.perf_counter() - t)
"#;

/// The generated file, written once (it is about 125 MB).
fn recording(dir: &Path) -> (PathBuf, u64) {
    let path = dir.join(format!("vs_faery_uniform_{SECS_US}us.raw"));
    let count = dir.join(format!("vs_faery_uniform_{SECS_US}us.events"));
    if let (true, Ok(n)) = (path.exists(), std::fs::read_to_string(&count)) {
        return (path, n.trim().parse().unwrap());
    }
    eprintln!("writing {} ...", path.display());
    let sc = super::scene("uniform");
    let mut f = std::io::BufWriter::new(std::fs::File::create(&path).unwrap());
    f.write_all(&evt3::Encoder::header(super::G)).unwrap();
    let (mut enc, mut out, mut ev, mut n) = (evt3::Encoder::new(), Vec::new(), Vec::new(), 0u64);
    for s in (0..SECS_US).step_by(50_000) {
        ev.clear();
        sc.generate(s, (s + 50_000).min(SECS_US), &mut ev);
        for &e in &ev {
            enc.push(e, &mut out).unwrap();
        }
        n += ev.len() as u64;
        f.write_all(&out).unwrap();
        out.clear();
    }
    enc.flush(&mut out);
    f.write_all(&out).unwrap();
    f.flush().unwrap();
    std::fs::write(&count, n.to_string()).unwrap();
    (path, n)
}

/// The `subtrack` binary: `$SUBTRACK_BIN`, else beside this bench's own folder.
fn subtrack_bin() -> PathBuf {
    if let Some(p) = std::env::var_os("SUBTRACK_BIN") {
        return PathBuf::from(p);
    }
    let exe = std::env::current_exe().unwrap();
    let bin = exe
        .parent()
        .and_then(Path::parent)
        .unwrap()
        .join("subtrack");
    assert!(
        bin.exists(),
        "{} not found: build it first (cargo build --release -p subtrack) or set SUBTRACK_BIN",
        bin.display()
    );
    bin
}

/// Runs both sides and prints their rates and the ratio.
pub fn run() {
    let exe = std::env::current_exe().unwrap();
    let dir = exe
        .parent()
        .and_then(Path::parent)
        .unwrap()
        .join("subtrack-bench");
    std::fs::create_dir_all(&dir).unwrap();
    let (file, n) = recording(&dir);
    let bin = subtrack_bin();
    let py = subtrack_testkit::python();
    let json = dir.join("vs_faery_detect.jsonl");
    let (mut ours, mut faery, mut faery_proc) = (f64::MAX, f64::MAX, f64::MAX);
    for round in 0..3 {
        let t = Instant::now();
        let st = Command::new(&bin)
            .args(["events", "detect"])
            .arg(&file)
            .args(["--band", "8:12"])
            .stdout(std::fs::File::create(&json).unwrap())
            .stderr(Stdio::piped())
            .output()
            .unwrap();
        let secs = t.elapsed().as_secs_f64();
        assert!(
            st.status.success(),
            "subtrack failed: {}",
            String::from_utf8_lossy(&st.stderr)
        );
        ours = ours.min(secs);
        let t = Instant::now();
        let out = Command::new(&py)
            .args(["-c", FAERY])
            .arg(&file)
            .output()
            .unwrap();
        let proc_secs = t.elapsed().as_secs_f64();
        assert!(
            out.status.success(),
            "faery failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = String::from_utf8_lossy(&out.stdout);
        let mut it = text.split_whitespace();
        let fn_: u64 = it.next().unwrap().parse().unwrap();
        let fs: f64 = it.next().unwrap().parse().unwrap();
        assert_eq!(fn_, n, "faery decoded another number of events");
        faery = faery.min(fs);
        faery_proc = faery_proc.min(proc_secs);
        eprintln!(
            "round {round}: subtrack {secs:.3} s, faery decode {fs:.3} s (process {proc_secs:.3} s)"
        );
    }
    let windows = std::fs::read_to_string(&json).unwrap().lines().count();
    let mev = |s: f64| n as f64 / s / 1e6;
    println!(
        "file: {} ({n} events, {windows} windows reported)",
        file.display()
    );
    println!(
        "subtrack events detect, whole process: {:.3} s, {:.1} Mev/s",
        ours,
        mev(ours)
    );
    println!(
        "faery 0.7.1 decode loop:              {:.3} s, {:.1} Mev/s",
        faery,
        mev(faery)
    );
    println!(
        "faery 0.7.1 whole process:            {:.3} s, {:.1} Mev/s",
        faery_proc,
        mev(faery_proc)
    );
    println!("ratio subtrack / faery decode: {:.2}x", faery / ours);
}
