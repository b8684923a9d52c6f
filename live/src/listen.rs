//! `subtrack sensors listen`: open every input, show their figures, record them.

use crate::input::{Event, open_ros2, run_ros2, schema_of};
use crate::stats::InputStats;
use crate::{InputPlan, LiveError, Sample, SourcePlan, plan};
use std::fmt;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender};
use std::sync::{
    Arc,
    atomic::{AtomicBool, Ordering},
};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use subtrack_config::RobotConfig;
use subtrack_dds::{DdsNode, RosTopic, resolve_domain_id};
use subtrack_perception::outfile::OutputFile;
use subtrack_perception::replay::writer::McapLogWriter;

/// How `listen` runs.
#[derive(Debug, Clone, Default)]
pub struct ListenOptions {
    /// Stop after this long; `None`: until `interrupt` is set.
    pub duration: Option<Duration>,
    /// Set (by a SIGINT handler) to stop listening; the recording is then finished.
    pub interrupt: Option<Arc<AtomicBool>>,
    /// Record every message to this ROS 2 MCAP file.
    pub record: Option<PathBuf>,
    /// Redraw one live status line (on a terminal).
    pub status_line: bool,
    /// The text of `ROS_DOMAIN_ID`, if set (the caller reads the environment).
    pub ros_domain_env: Option<String>,
}

/// What each input delivered.
#[derive(Debug, Clone)]
pub struct ListenReport {
    /// Per input: its plan and figures; `None` figures for an input not opened here.
    pub inputs: Vec<(InputPlan, Option<InputStats>)>,
    /// How long it listened.
    pub elapsed: Duration,
    /// The recording written, if any.
    pub recorded: Option<PathBuf>,
}

impl ListenReport {
    /// The opened inputs that never delivered a message.
    pub fn missing(&self) -> Vec<String> {
        self.inputs
            .iter()
            .filter(|(_, s)| s.as_ref().is_some_and(|s| s.messages == 0))
            .map(|(p, _)| format!("{} ({})", p.name, describe(&p.source)))
            .collect()
    }

    /// `Err` naming every opened input that never delivered.
    pub fn check(&self) -> Result<(), LiveError> {
        let m = self.missing();
        if m.is_empty() {
            Ok(())
        } else {
            Err(LiveError::Missing(m))
        }
    }
}

impl fmt::Display for ListenReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let secs = self.elapsed.as_secs_f64().max(1e-9);
        for (p, s) in &self.inputs {
            let what = describe(&p.source);
            match s {
                None => writeln!(f, "{:<9} {what}: not opened by sensors listen", p.name)?,
                Some(s) => writeln!(
                    f,
                    "{:<9} {what}: {} messages ({:.1} Hz, {:.1} MB), {} lost, {} without sensor time{}",
                    p.name,
                    s.messages,
                    s.messages as f64 / secs,
                    s.bytes as f64 * 1e-6,
                    s.lost,
                    s.unstamped,
                    s.latency_ms
                        .map(|l| format!(", last latency {l:.1} ms"))
                        .unwrap_or_default()
                )?,
            }
        }
        if let Some(r) = &self.recorded {
            writeln!(f, "recorded {}", r.display())?;
        }
        Ok(())
    }
}

pub(crate) fn describe(s: &SourcePlan) -> String {
    match s {
        SourcePlan::Ros2 { topic } => format!("ros2 {topic}"),
        SourcePlan::OusterUdp(o) => format!("ouster-udp {}:{}", o.address, o.lidar_port),
        SourcePlan::Mavlink => "mavlink".into(),
    }
}

/// A recording in progress: written beside its target, renamed when complete
/// (`subtrack_perception::outfile`).
struct Recorder {
    path: PathBuf,
    out: McapLogWriter<BufWriter<OutputFile>>,
}

fn record_err(path: &Path, reason: impl fmt::Display) -> LiveError {
    LiveError::Record {
        path: path.display().to_string(),
        reason: reason.to_string(),
    }
}

impl Recorder {
    fn create(path: &Path) -> Result<Self, LiveError> {
        let file = OutputFile::create(path, &[]).map_err(|e| record_err(path, e))?;
        let out =
            McapLogWriter::new(BufWriter::new(file), "ros2").map_err(|e| record_err(path, e))?;
        Ok(Self {
            path: path.to_owned(),
            out,
        })
    }

    fn write(&mut self, plan: &InputPlan, s: &Sample) -> Result<(), LiveError> {
        let schema = schema_of(plan.ros_type);
        self.out
            .write_cdr(&plan.topic, schema, s.receive_time_ns, &s.cdr)
            .map_err(|e| record_err(&self.path, e))
    }

    fn finish(self) -> Result<PathBuf, LiveError> {
        let w = self.out.finish().map_err(|e| record_err(&self.path, e))?;
        let file = w
            .into_inner()
            .map_err(|e| record_err(&self.path, e.error()))?;
        file.commit().map_err(|e| record_err(&self.path, e))?;
        Ok(self.path)
    }
}

/// The running inputs: their threads and the channel they report on.
pub(crate) struct Running {
    pub(crate) node: Option<DdsNode>,
    threads: Vec<JoinHandle<()>>,
    stop: Arc<AtomicBool>,
    pub(crate) rx: Receiver<Event>,
    pub(crate) opened: Vec<bool>,
    /// The input threads' stages (`input NAME`), for `run`'s stalled-stage watchdog.
    pub(crate) watchdog: Option<crate::watchdog::Watchdog>,
}

/// How long an input thread may go without a turn before it counts as stalled (its
/// loop turns at least every 200 ms).
pub const INPUT_STALL: Duration = Duration::from_secs(1);

pub(crate) fn start(
    cfg: &RobotConfig,
    plans: &[InputPlan],
    env: Option<&str>,
) -> Result<Running, LiveError> {
    let wants_dds = plans
        .iter()
        .any(|p| matches!(p.source, SourcePlan::Ros2 { .. }));
    let node = if wants_dds {
        let domain = resolve_domain_id(cfg.inputs.domain_id, env).map_err(LiveError::Domain)?;
        Some(DdsNode::new(domain).map_err(LiveError::Domain)?)
    } else {
        None
    };
    let (tx, rx) = mpsc::sync_channel(256);
    let stop = Arc::new(AtomicBool::new(false));
    let mut run = Running {
        node,
        threads: Vec::new(),
        stop,
        rx,
        opened: vec![false; plans.len()],
        watchdog: Some(crate::watchdog::Watchdog::new(Instant::now())),
    };
    for (i, p) in plans.iter().enumerate() {
        run.opened[i] = spawn_input(&mut run, i, p, tx.clone())?;
    }
    Ok(run)
}

/// Starts input `i`'s thread; `false` for an input this command does not open.
fn spawn_input(
    run: &mut Running,
    i: usize,
    p: &InputPlan,
    tx: SyncSender<Event>,
) -> Result<bool, LiveError> {
    let stop = run.stop.clone();
    let thread = std::thread::Builder::new().name(format!("input-{}", p.name));
    let opens = matches!(
        (&p.source, &run.node),
        (SourcePlan::Ros2 { .. }, Some(_)) | (SourcePlan::OusterUdp(_), _)
    );
    if !opens {
        return Ok(false);
    }
    let beat = match run.watchdog.as_mut() {
        Some(w) => w.stage(&format!("input {}", p.name), INPUT_STALL),
        None => crate::watchdog::Watchdog::new(Instant::now()).stage(p.name, INPUT_STALL),
    };
    let handle = match (&p.source, &run.node) {
        (SourcePlan::Ros2 { topic }, Some(node)) => {
            let sub = open_ros2(node, p, topic)?;
            let ty = p.ros_type;
            thread.spawn(move || run_ros2(i, ty, sub, tx, stop, beat))
        }
        (SourcePlan::OusterUdp(o), _) => {
            let input = crate::ouster::open(p.name, o)?;
            thread.spawn(move || crate::ouster::run(i, input, tx, stop, beat))
        }
        _ => return Ok(false),
    };
    run.threads.push(handle.map_err(|source| LiveError::Thread {
        input: p.name,
        source,
    })?);
    Ok(true)
}

impl Running {
    pub(crate) fn stop(self) {
        self.stop.store(true, Ordering::Relaxed);
        drop(self.rx);
        for t in self.threads {
            let _ = t.join();
        }
    }

    /// Why `plan`'s input may be silent, from what discovery has seen.
    pub(crate) fn hint(&self, plan: &InputPlan) -> String {
        let (SourcePlan::Ros2 { topic }, Some(node)) = (&plan.source, &self.node) else {
            return String::new();
        };
        let Ok(t) = RosTopic::new(topic) else {
            return String::new();
        };
        let writers = node.writers_on(&t);
        if writers.is_empty() {
            format!("; no publisher of {} discovered", t.dds())
        } else {
            format!(
                "; {} publisher(s) discovered ({}): check its type and QoS",
                writers.len(),
                writers.join(", ")
            )
        }
    }
}

/// Opens every input of `cfg`, shows their figures on `status` and, with
/// `opts.record`, records them; returns what each delivered. Silent inputs are named on
/// `status` after `inputs.silence_timeout_s`.
pub fn listen(
    cfg: &RobotConfig,
    opts: &ListenOptions,
    status: &mut dyn Write,
) -> Result<ListenReport, LiveError> {
    let plans = plan(cfg);
    let mut recorder = opts.record.as_deref().map(Recorder::create).transpose()?;
    let run = start(cfg, &plans, opts.ros_domain_env.as_deref())?;
    let start_at = Instant::now();
    let mut stats: Vec<InputStats> = plans.iter().map(|_| InputStats::new(start_at)).collect();
    let result = pump(cfg, opts, &plans, &run, &mut stats, &mut recorder, status);
    let opened = run.opened.clone();
    run.stop();
    if opts.status_line {
        let _ = writeln!(status);
    }
    result?;
    let recorded = recorder.map(Recorder::finish).transpose()?;
    Ok(ListenReport {
        inputs: plans
            .into_iter()
            .zip(stats)
            .zip(opened)
            .map(|((p, s), o)| (p, o.then_some(s)))
            .collect(),
        elapsed: start_at.elapsed(),
        recorded,
    })
}

/// The listening loop: samples in, figures and recording out, until the duration ends.
fn pump(
    cfg: &RobotConfig,
    opts: &ListenOptions,
    plans: &[InputPlan],
    run: &Running,
    stats: &mut [InputStats],
    recorder: &mut Option<Recorder>,
    status: &mut dyn Write,
) -> Result<(), LiveError> {
    let start_at = Instant::now();
    let silence = Duration::from_secs_f32(cfg.inputs.silence_timeout_s);
    let mut next_tick = start_at + Duration::from_millis(500);
    loop {
        let now = Instant::now();
        let interrupted = opts
            .interrupt
            .as_ref()
            .is_some_and(|f| f.load(Ordering::Relaxed));
        if interrupted
            || opts
                .duration
                .is_some_and(|d| now.duration_since(start_at) >= d)
        {
            return Ok(());
        }
        match run.rx.recv_timeout(Duration::from_millis(50)) {
            Ok(Event::Sample(s)) => {
                stats[s.input].on_sample(&s, Instant::now());
                if let Some(r) = recorder.as_mut() {
                    r.write(&plans[s.input], &s)?;
                }
            }
            Ok(Event::Failed(i, reason)) => {
                let _ = writeln!(status, "input {} stopped: {reason}", plans[i].name);
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return Ok(()),
        }
        if Instant::now() >= next_tick {
            next_tick += Duration::from_millis(500);
            tick(
                plans,
                run,
                stats,
                start_at,
                silence,
                opts.status_line,
                status,
            );
        }
    }
}

fn tick(
    plans: &[InputPlan],
    run: &Running,
    stats: &mut [InputStats],
    start_at: Instant,
    silence: Duration,
    line: bool,
    status: &mut dyn Write,
) {
    let now = Instant::now();
    let mut parts = Vec::new();
    for (i, (p, s)) in plans.iter().zip(stats.iter_mut()).enumerate() {
        if !run.opened[i] {
            continue;
        }
        s.tick(now);
        parts.push(s.render(p.name, start_at, now));
        let quiet = s.silent_for(start_at, now);
        if quiet >= silence && !s.warned {
            s.warned = true;
            let what = if s.messages == 0 {
                "nothing yet"
            } else {
                "nothing"
            };
            let _ = writeln!(
                status,
                "{}input {} ({}): {what} for {:.1} s{}",
                if line { "\r\x1b[K" } else { "" },
                p.name,
                describe(&p.source),
                quiet.as_secs_f64(),
                run.hint(p)
            );
        }
    }
    if line {
        let _ = write!(status, "\r\x1b[K{}", parts.join(" | "));
        let _ = status.flush();
    }
}
