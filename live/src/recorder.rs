//! The flight recorder of `subtrack run`: every input message as it was received and
//! every output, in ROS 2 MCAP files (`ros2` profile, `cdr` messages) that rotate by
//! size and time.
//!
//! Crash safety: the MCAP writer emits each chunk followed by its message indexes as
//! soon as the chunk is full, and the file is written without a user-space buffer, so
//! after `kill -9` or a power cut every completed chunk is on disk. A file being
//! written is named `NAME.mcap.part` and renamed to `NAME.mcap` when its footer is
//! written; `subtrack recover NAME.mcap.part` turns a file cut short into a complete
//! MCAP with every message of its completed chunks.

use crate::LiveError;
use std::cell::Cell;
use std::fs::File;
use std::io::{self, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::rc::Rc;
use subtrack_perception::replay::log::LogReader;
use subtrack_perception::replay::writer::McapLogWriter;
use subtrack_perception::ros::CdrWriter;

/// Schemas of the outputs: commands as `TwistStamped`, text (JSON health, link events,
/// the latency summary) as `String`.
pub use subtrack_perception::ros::schemas::{STRING, TWIST_STAMPED};

/// When a recording file is closed and the next one begun.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordOptions {
    /// The folder the files go to (created if missing).
    pub dir: PathBuf,
    /// File name prefix; files are `PREFIX-NNN.mcap`.
    pub prefix: String,
    /// Close a file once it holds this many bytes.
    pub max_bytes: u64,
    /// Close a file once its messages span this long, ns of log time.
    pub max_span_ns: u64,
}

/// A file that counts what is written through it (for size rotation). No buffer: each
/// chunk the MCAP writer hands over goes straight to the kernel.
struct Counted {
    file: File,
    bytes: Rc<Cell<u64>>,
}

impl Write for Counted {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.file.write(buf)?;
        self.bytes.set(self.bytes.get() + n as u64);
        Ok(n)
    }
    fn flush(&mut self) -> io::Result<()> {
        self.file.flush()
    }
}

impl Seek for Counted {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        self.file.seek(pos)
    }
}

struct Open {
    part: PathBuf,
    done: PathBuf,
    out: McapLogWriter<Counted>,
    bytes: Rc<Cell<u64>>,
    first_ns: Option<u64>,
}

/// The recorder: one open file at a time, rotated by size and log time.
pub struct Recorder {
    opts: RecordOptions,
    index: u32,
    open: Option<Open>,
    /// The files completed so far.
    pub files: Vec<PathBuf>,
}

fn rec_err(path: &Path, reason: impl std::fmt::Display) -> LiveError {
    LiveError::Record {
        path: path.display().to_string(),
        reason: reason.to_string(),
    }
}

impl Recorder {
    /// A recorder writing into `opts.dir`; the first file is opened at once, so a
    /// folder that cannot be written fails before anything starts.
    pub fn create(opts: RecordOptions) -> Result<Self, LiveError> {
        std::fs::create_dir_all(&opts.dir).map_err(|e| rec_err(&opts.dir, e))?;
        let mut r = Self {
            opts,
            index: 0,
            open: None,
            files: Vec::new(),
        };
        r.open_next()?;
        Ok(r)
    }

    fn open_next(&mut self) -> Result<(), LiveError> {
        let name = format!("{}-{:03}.mcap", self.opts.prefix, self.index);
        self.index += 1;
        let done = self.opts.dir.join(&name);
        let part = self.opts.dir.join(format!("{name}.part"));
        if done.exists() {
            return Err(rec_err(
                &done,
                "exists already; choose another --record folder",
            ));
        }
        let file = File::create(&part).map_err(|e| rec_err(&part, e))?;
        let bytes = Rc::new(Cell::new(0));
        let counted = Counted {
            file,
            bytes: bytes.clone(),
        };
        let out = McapLogWriter::new(counted, "ros2").map_err(|e| rec_err(&part, e))?;
        self.open = Some(Open {
            part,
            done,
            out,
            bytes,
            first_ns: None,
        });
        Ok(())
    }

    /// Path of the file being written (`.part` until it is complete).
    pub fn current(&self) -> Option<&Path> {
        self.open.as_ref().map(|o| o.part.as_path())
    }

    /// Records one CDR message of a schema the perception crate defines: an input as
    /// received, or an output (`TwistStamped`, `String`).
    pub fn record(
        &mut self,
        topic: &str,
        schema: &str,
        t_ns: u64,
        cdr: &[u8],
    ) -> Result<(), LiveError> {
        self.rotate_if_due(t_ns)?;
        let Some(o) = self.open.as_mut() else {
            return Ok(());
        };
        o.first_ns.get_or_insert(t_ns);
        o.out
            .write_cdr(topic, schema, t_ns, cdr)
            .map_err(|e| rec_err(&o.part, e))
    }

    fn rotate_if_due(&mut self, t_ns: u64) -> Result<(), LiveError> {
        let due = self.open.as_ref().is_some_and(|o| {
            o.bytes.get() >= self.opts.max_bytes
                || o.first_ns
                    .is_some_and(|f| t_ns.saturating_sub(f) >= self.opts.max_span_ns)
        });
        if due {
            self.close_current()?;
            self.open_next()?;
        }
        Ok(())
    }

    fn close_current(&mut self) -> Result<(), LiveError> {
        let Some(o) = self.open.take() else {
            return Ok(());
        };
        let w = o.out.finish().map_err(|e| rec_err(&o.part, e))?;
        w.file.sync_all().map_err(|e| rec_err(&o.part, e))?;
        std::fs::rename(&o.part, &o.done).map_err(|e| rec_err(&o.done, e))?;
        self.files.push(o.done);
        Ok(())
    }

    /// Writes the last file's footer and renames it; returns every file written.
    pub fn finish(mut self) -> Result<Vec<PathBuf>, LiveError> {
        self.close_current()?;
        Ok(self.files)
    }
}

/// `geometry_msgs/msg/TwistStamped` CDR: the command (v, ω) of the cycle at `t_ns`.
pub fn twist_stamped(t_ns: u64, frame: &str, v: f32, omega: f32) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.i32(i32::try_from(t_ns / 1_000_000_000).unwrap_or(i32::MAX));
    w.u32((t_ns % 1_000_000_000) as u32);
    w.string(frame);
    w.f64_array(&[f64::from(v), 0.0, 0.0, 0.0, 0.0, f64::from(omega)]);
    w.finish()
}

/// `std_msgs/msg/String` CDR.
pub fn string_msg(text: &str) -> Vec<u8> {
    let mut w = CdrWriter::new();
    w.string(text);
    w.finish()
}

/// What `recover` saved from a file cut short.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recovered {
    /// Messages written to the new file.
    pub messages: u64,
    /// Where and why reading stopped (a file cut by a crash stops in its last chunk).
    pub stopped: Option<String>,
    /// Damaged parts skipped.
    pub damaged: u64,
}

/// Copies every readable message of `input` (an MCAP file without its footer, say)
/// into a complete MCAP file at `output`, written beside it and renamed when done.
pub fn recover(input: &Path, output: &Path) -> Result<Recovered, LiveError> {
    use subtrack_perception::outfile::{OutputFile, check_target};
    check_target(output, &[input]).map_err(|e| rec_err(output, e))?;
    let f = File::open(input).map_err(|e| rec_err(input, e))?;
    let len = f.metadata().map_err(|e| rec_err(input, e))?.len();
    let mut reader = LogReader::new(io::BufReader::new(f), len);
    let o = OutputFile::create(output, &[input]).map_err(|e| rec_err(output, e))?;
    let mut out =
        McapLogWriter::new(io::BufWriter::new(o), "ros2").map_err(|e| rec_err(output, e))?;
    let mut messages = 0;
    while let Some(m) = reader.next_message().map_err(|e| rec_err(input, e))? {
        let (name, enc, data) = match m.channel.schema.as_ref() {
            Some(s) => (s.name.as_str(), s.encoding.as_str(), &s.data[..]),
            None => ("", "", &[][..]),
        };
        out.write_raw(
            &m.channel.topic,
            name,
            enc,
            data,
            &m.channel.message_encoding,
            m.log_time,
            &m.data,
        )
        .map_err(|e| rec_err(output, e))?;
        messages += 1;
    }
    let w = out.finish().map_err(|e| rec_err(output, e))?;
    let file = w.into_inner().map_err(|e| rec_err(output, e.error()))?;
    file.commit().map_err(|e| rec_err(output, e))?;
    Ok(Recovered {
        messages,
        stopped: reader
            .stopped
            .as_ref()
            .map(|s| format!("byte {}: {}", s.byte_offset, s.error)),
        damaged: reader.damage_count,
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use subtrack_perception::ros::schemas;

    fn temp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("subtrack-rec-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    fn messages(p: &Path) -> (Vec<(String, u64)>, bool) {
        let f = File::open(p).unwrap();
        let len = f.metadata().unwrap().len();
        let mut r = LogReader::new(io::BufReader::new(f), len);
        let mut v = Vec::new();
        while let Some(m) = r.next_message().unwrap() {
            v.push((m.channel.topic.clone(), m.log_time));
        }
        (v, r.stopped.is_none() && r.damage_count == 0)
    }

    /// 200 messages of 20 kB (incompressible), 10 ms apart: 4 MB over 2 s.
    fn fill(r: &mut Recorder) {
        let mut x = 0x9E37_79B9_7F4A_7C15u64;
        for i in 0..200u64 {
            let data: Vec<u8> = (0..20_000)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    x as u8
                })
                .collect();
            let t = 1_000_000_000 + i * 10_000_000;
            r.record("/odom", schemas::ODOMETRY, t, &data).unwrap();
            r.record(
                TOPIC,
                TWIST_STAMPED,
                t + 1,
                &twist_stamped(t, "base_link", 0.5, -0.25),
            )
            .unwrap();
        }
    }
    const TOPIC: &str = "/subtrack/run/cmd";

    #[test]
    fn files_rotate_by_size_and_time_and_each_is_complete() {
        for (name, max_bytes, max_span_ns, at_least) in [
            ("size", 1_000_000, u64::MAX, 3),
            ("time", u64::MAX, 500_000_000, 4),
        ] {
            let dir = temp(name);
            let mut r = Recorder::create(RecordOptions {
                dir: dir.clone(),
                prefix: "t".into(),
                max_bytes,
                max_span_ns,
            })
            .unwrap();
            fill(&mut r);
            let files = r.finish().unwrap();
            assert!(files.len() >= at_least, "{name}: {} files", files.len());
            let mut all = Vec::new();
            for f in &files {
                let (m, clean) = messages(f);
                assert!(clean, "{} is not a clean MCAP", f.display());
                if max_span_ns != u64::MAX {
                    let span = m.last().unwrap().1 - m[0].1;
                    assert!(
                        span < max_span_ns + 20_000_000,
                        "{} spans {span} ns",
                        f.display()
                    );
                }
                all.extend(m);
            }
            assert_eq!(all.len(), 400, "{name}: every message in exactly one file");
            assert!(all.windows(2).all(|w| w[0].1 < w[1].1), "files in order");
            let parts = std::fs::read_dir(&dir)
                .unwrap()
                .filter(|e| {
                    e.as_ref()
                        .unwrap()
                        .path()
                        .extension()
                        .is_some_and(|x| x == "part")
                })
                .count();
            assert_eq!(parts, 0, "no .part left");
            let _ = std::fs::remove_dir_all(&dir);
        }
    }

    #[test]
    fn recover_saves_every_completed_chunk_of_a_cut_file() {
        let dir = temp("cut");
        let mut r = Recorder::create(RecordOptions {
            dir: dir.clone(),
            prefix: "t".into(),
            max_bytes: u64::MAX,
            max_span_ns: u64::MAX,
        })
        .unwrap();
        fill(&mut r);
        let whole = r.finish().unwrap().remove(0);
        let (all, _) = messages(&whole);
        // A crash: the footer, the summary and half of the last chunk never reached disk.
        let bytes = std::fs::read(&whole).unwrap();
        let cut = dir.join("cut.mcap.part");
        std::fs::write(&cut, &bytes[..bytes.len() * 9 / 10]).unwrap();
        let out = dir.join("cut.mcap");
        let rec = recover(&cut, &out).unwrap();
        let (saved, clean) = messages(&out);
        assert!(clean, "the recovered file is a clean MCAP");
        assert_eq!(rec.messages as usize, saved.len());
        assert!(
            saved.len() > all.len() / 2,
            "{} of {} saved",
            saved.len(),
            all.len()
        );
        assert_eq!(
            saved[..],
            all[..saved.len()],
            "a prefix of the recording, in order"
        );
        assert!(rec.stopped.is_some(), "the cut chunk is reported");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
