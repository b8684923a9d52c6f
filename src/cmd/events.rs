//! `subtrack events`: decode Prophesee recordings, and find the reflectors that blink at
//! the LiDAR's scan rate in them.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use subtrack_config::RobotConfig;
use subtrack_perception::events::csv::{CsvSink, HEADER};
use subtrack_perception::events::detector::{Detector, DetectorConfig, Window};
use subtrack_perception::events::filter::Band;
use subtrack_perception::events::{Error as EventsError, EventReader};
use subtrack_perception::outfile::OutputFile;

/// Event-camera subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Decode a recording (`.raw` EVT 3.0 or 2.0, or `.dat`) to CSV `t_us,x,y,polarity`,
    /// one event per line in stream order.
    Decode {
        /// The recording.
        input: PathBuf,
        /// Output file (default: standard output).
        #[arg(short, long, value_name = "OUT.csv")]
        output: Option<PathBuf>,
    },
    /// Detect blinking reflectors: one JSON object per window on standard output, a
    /// summary with the event rate on standard error.
    Detect {
        /// The recording.
        input: PathBuf,
        /// Pass band in hertz (default: `events.band_hz` of the configuration).
        #[arg(long, value_name = "LO:HI")]
        band: Option<String>,
        /// Window length in milliseconds (default: `events.window_ms`).
        #[arg(long, value_name = "W")]
        window_ms: Option<f64>,
    },
}

/// Runs one subcommand.
pub fn run(cmd: Command, cfg: &RobotConfig) -> Result<()> {
    // A reader that stops early (`| head`) ends the run quietly (src/output.rs).
    match cmd {
        Command::Decode { input, output } => decode(&input, output.as_ref()),
        Command::Detect {
            input,
            band,
            window_ms,
        } => detect(&input, band.as_deref(), window_ms, cfg),
    }
}

/// A decoding fault is damaged input (exit 3); an I/O error is a plain failure.
fn fault(input: &Path, e: EventsError) -> anyhow::Error {
    let msg = format!("decoding {}: {e}", input.display());
    match e {
        EventsError::Io { .. } => {
            anyhow::Error::new(e).context(format!("decoding {}", input.display()))
        }
        _ => crate::output::damaged(msg),
    }
}

fn open(input: &PathBuf) -> Result<EventReader<File>> {
    EventReader::open(input).map_err(|e| match e {
        EventsError::Io { .. } => {
            anyhow::Error::new(e).context(format!("opening {}", input.display()))
        }
        _ => crate::output::damaged(format!("opening {}: {e}", input.display())),
    })
}

fn decode(input: &PathBuf, output: Option<&PathBuf>) -> Result<()> {
    // Output = input is refused before anything is opened for writing; the file is
    // written beside its target and renamed when complete.
    let mut file = match output {
        Some(p) => Some(OutputFile::create(p, &[input.as_path()])?),
        None => None,
    };
    let mut reader = open(input)?;
    let mut out: Box<dyn Write + '_> = match file.as_mut() {
        Some(f) => Box::new(BufWriter::with_capacity(1 << 16, f)),
        None => Box::new(crate::output::stdout()?),
    };
    out.write_all(HEADER.as_bytes())?;
    let mut sink = CsvSink::default();
    let result = loop {
        let more = reader.read_chunk(&mut sink);
        // Events decoded before a fault are written before the fault is reported.
        out.write_all(&sink.buf)?;
        sink.buf.clear();
        match more {
            Ok(true) => {}
            Ok(false) => break Ok(()),
            Err(e) => break Err(fault(input, e)),
        }
    };
    out.flush()?;
    drop(out);
    if let Some(f) = file {
        f.commit()?;
    }
    let s = reader.stats();
    errln!(
        "{}: {} {}x{}, {} events, {} skipped before the first time word, {} triggers",
        input.display(),
        reader.format(),
        reader.geometry().width,
        reader.geometry().height,
        s.events,
        s.skipped_before_time,
        s.triggers
    );
    result
}

fn detect(
    input: &PathBuf,
    band: Option<&str>,
    window_ms: Option<f64>,
    cfg: &RobotConfig,
) -> Result<()> {
    let mut reader = open(input)?;
    let mut dc = DetectorConfig::new(reader.geometry());
    dc.filter.band = match band {
        Some(b) => Band::parse(b).map_err(|e| crate::output::usage(format!("--band {b}: {e}")))?,
        None => Band {
            lo_hz: cfg.events.band_hz[0],
            hi_hz: cfg.events.band_hz[1],
        },
    };
    let (ms, source) = match window_ms {
        Some(ms) => (ms, "--window-ms"),
        None => (
            f64::from(cfg.events.window_ms),
            "events.window_ms of the configuration",
        ),
    };
    if !(ms.is_finite() && ms >= 1.0) {
        return Err(crate::output::usage(format!(
            "{source} must be at least 1, got {ms}"
        )));
    }
    dc.window_us = (ms * 1000.0).round() as u64;
    dc.cluster.tolerance = cfg.events.freq_tolerance;
    dc.cluster.min_pixels = cfg.events.min_pixels;
    let mut det = Detector::new(&dc).context("detector settings")?;
    let mut out = crate::output::stdout()?;
    let mut lines = String::new();
    let (mut windows, mut clusters) = (0u64, 0u64);
    let start = Instant::now();
    let result = loop {
        let more = {
            let mut sink = det.sink(|w| report(w, &mut lines, &mut windows, &mut clusters));
            reader.read_chunk(&mut sink)
        };
        out.write_all(lines.as_bytes())?;
        lines.clear();
        match more {
            Ok(true) => {}
            Ok(false) => break Ok(()),
            Err(e) => break Err(e),
        }
    };
    det.finish(|w| report(w, &mut lines, &mut windows, &mut clusters));
    out.write_all(lines.as_bytes())?;
    out.flush()?;
    let secs = start.elapsed().as_secs_f64();
    let n = reader.stats().events;
    errln!(
        "{}: {n} events in {secs:.3} s ({:.1} Mev/s decode+filter+cluster), {windows} windows, {clusters} clusters, band {}:{} Hz, window {ms} ms",
        input.display(),
        n as f64 / secs.max(1e-9) / 1e6,
        dc.filter.band.lo_hz,
        dc.filter.band.hi_hz,
    );
    result.map_err(|e| fault(input, e))
}

/// Formats one window as a JSON line, keys in the documented order.
fn report(w: &Window<'_>, lines: &mut String, windows: &mut u64, clusters: &mut u64) {
    use std::fmt::Write as _;
    *windows += 1;
    *clusters += w.clusters.len() as u64;
    let _ = write!(lines, "{{\"t_us\":{},\"clusters\":[", w.t_start);
    for (i, c) in w.clusters.iter().enumerate() {
        let _ = write!(
            lines,
            "{}{{\"x\":{},\"y\":{},\"freq_hz\":{},\"pixels\":{},\"events\":{}}}",
            if i == 0 { "" } else { "," },
            c.u,
            c.v,
            c.freq_hz,
            c.pixels,
            c.events
        );
    }
    lines.push_str("]}\n");
}
