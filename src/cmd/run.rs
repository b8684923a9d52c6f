//! `subtrack run`: the follower on the robot (live inputs → fusion → NMPC → autopilot),
//! with the flight recorder; and `subtrack recover`, which completes a recording cut
//! short by a crash.

use anyhow::{Context, Result};
use signal_hook::consts::{SIGINT, SIGTERM};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::{Arc, atomic::AtomicBool};
use std::time::{Duration, SystemTime, UNIX_EPOCH};
use subtrack_bridge::transport::Endpoint;
use subtrack_config::RobotConfig;
use subtrack_live::recorder::{RecordOptions, recover};
use subtrack_live::run::{RunOptions, run as run_live};

/// Arguments of `subtrack run`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Folder of the flight recorder (ROS 2 MCAP files, rotated).
    #[arg(long, value_name = "DIR", default_value = "recordings")]
    pub record: PathBuf,
    /// Record nothing (not advised on a robot).
    #[arg(long)]
    pub no_record: bool,
    /// Start a new recording file after this many MB.
    #[arg(long, value_name = "MB", default_value_t = 512)]
    pub rotate_mb: u64,
    /// Start a new recording file after this many seconds.
    #[arg(long, value_name = "S", default_value_t = 300)]
    pub rotate_s: u64,
    /// Autopilot endpoint (default: `mavlink.url` of the configuration).
    #[arg(long, value_name = "URL")]
    pub autopilot: Option<String>,
    /// Stop (safely) after this many seconds; default: until SIGINT or SIGTERM.
    #[arg(long, value_name = "S")]
    pub seconds: Option<f64>,
    /// Fault drill: the pipeline (fusion node, solver, link) stops turning for FOR
    /// seconds, AT seconds after the start; the stalled-stage watchdog must report it
    /// and keep the robot stopped (docs/deploy.md).
    #[arg(long, value_name = "AT:FOR")]
    pub fault_stall_pipeline: Option<String>,
}

/// `AT:FOR` in seconds, both finite and ≥ 0.
fn stall_fault(text: &str) -> Result<subtrack_live::run::StallFault> {
    let bad = || {
        crate::output::usage(format!(
            "--fault-stall-pipeline {text}: expected AT:FOR in seconds, e.g. 5:1.5"
        ))
    };
    let (a, f) = text.split_once(':').ok_or_else(bad)?;
    let secs = |x: &str| {
        x.trim()
            .parse::<f64>()
            .ok()
            .and_then(|v| Duration::try_from_secs_f64(v).ok())
            .ok_or_else(bad)
    };
    Ok(subtrack_live::run::StallFault {
        at: secs(a)?,
        duration: secs(f)?,
    })
}

/// The `ros2-cmd-vel` profile's settings from `[autopilot]` (`None` for the MAVLink
/// profiles); `--autopilot URL` is refused by name with it (there is no MAVLink link).
fn cmd_vel_options(
    cfg: &RobotConfig,
    autopilot: Option<&str>,
) -> Result<Option<subtrack_live::cmd_vel::CmdVelOptions>> {
    let a = &cfg.autopilot;
    if a.kind != subtrack_config::AutopilotKind::Ros2CmdVel {
        return Ok(None);
    }
    if let Some(url) = autopilot {
        return Err(crate::output::usage(format!(
            "--autopilot {url}: [autopilot] kind = \"ros2-cmd-vel\" publishes Twists on {} \
             and has no MAVLink link; drop --autopilot",
            a.cmd_vel_topic
        )));
    }
    // Validated by the config: hz in 10..=1000, timeout > 0 and finite.
    Ok(Some(subtrack_live::cmd_vel::CmdVelOptions {
        topic: a.cmd_vel_topic.clone(),
        period: Duration::from_secs_f64(1.0 / f64::from(a.cmd_vel_hz)),
        timeout: Duration::from_secs_f64(f64::from(a.cmd_vel_timeout_s)),
    }))
}

/// Arguments of `subtrack recover`.
#[derive(Debug, clap::Args)]
pub struct RecoverArgs {
    /// A recording cut short (`NAME.mcap.part`, or any MCAP without its footer).
    pub input: PathBuf,
    /// Where to write the complete file (default: the input without `.part`, or
    /// `NAME.recovered.mcap`).
    #[arg(long, value_name = "OUT.mcap")]
    pub out: Option<PathBuf>,
}

/// Runs `subtrack run`.
pub fn run(args: Args, cfg: &RobotConfig) -> Result<()> {
    let duration = match args.seconds {
        None => None,
        Some(s) => Some(
            Duration::try_from_secs_f64(s)
                .ok()
                .filter(|d| !d.is_zero())
                .ok_or_else(|| crate::output::usage(format!("--seconds {s}: must be > 0")))?,
        ),
    };
    let autopilot_flag = args.autopilot.clone();
    let url = args.autopilot.unwrap_or_else(|| cfg.mavlink.url.clone());
    let endpoint: Endpoint = url
        .parse()
        .with_context(|| format!("autopilot endpoint {url}"))?;
    // SIGINT and SIGTERM stop safely; a second SIGINT kills.
    let interrupt = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register_conditional_default(SIGINT, interrupt.clone())
        .and_then(|_| signal_hook::flag::register(SIGINT, interrupt.clone()))
        .and_then(|_| signal_hook::flag::register(SIGTERM, interrupt.clone()))
        .context("installing the SIGINT/SIGTERM handlers")?;
    let stamp = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let record = (!args.no_record).then(|| RecordOptions {
        dir: args.record.clone(),
        prefix: format!("run-{stamp}"),
        max_bytes: args.rotate_mb.saturating_mul(1_000_000),
        max_span_ns: args.rotate_s.saturating_mul(1_000_000_000),
    });
    let mut pipeline = crate::cmd::replay::replay_config(cfg);
    pipeline.progress = false;
    let stderr = std::io::stderr();
    let cmd_vel = cmd_vel_options(cfg, autopilot_flag.as_deref())?;
    let opts = RunOptions {
        pipeline,
        nmpc: cfg.nmpc_params(),
        link: match cmd_vel {
            // No MAVLink link: only the perception timeout (input watchdog) is used.
            Some(_) => subtrack_bridge::link::LinkConfig {
                perception_timeout_us: (f64::from(cfg.mavlink.perception_stale_s) * 1e6) as u64,
                ..Default::default()
            },
            None => crate::cmd::mavlink::link_config(cfg)?,
        },
        endpoint,
        cmd_vel,
        record,
        duration,
        interrupt,
        status_line: stderr.is_terminal(),
        ros_domain_env: std::env::var("ROS_DOMAIN_ID").ok(),
        stall_fault: args
            .fault_stall_pipeline
            .as_deref()
            .map(stall_fault)
            .transpose()?,
        live_view: cfg.live_view.enabled.then_some(cfg.live_view.address),
    };
    // Not locked for the whole run: the watchdog thread prints a stall at once.
    let report = run_live(cfg, &opts, &mut std::io::stderr())?;
    err!("{report}");
    Ok(())
}

/// Runs `subtrack recover`. It reads no configuration: `--config` is refused by name.
pub fn recover_cmd(args: RecoverArgs, config: Option<&std::path::Path>) -> Result<()> {
    if let Some(c) = config {
        return Err(crate::output::usage(format!(
            "recover copies a recording as it is and reads no configuration; drop --config {}",
            c.display()
        )));
    }
    let out = args.out.unwrap_or_else(|| {
        let s = args.input.to_string_lossy();
        match s.strip_suffix(".part") {
            Some(base) => PathBuf::from(base),
            None => args.input.with_extension("recovered.mcap"),
        }
    });
    let r = recover(&args.input, &out)?;
    errln!(
        "recovered {} messages into {}{}{}",
        r.messages,
        out.display(),
        r.stopped
            .as_ref()
            .map(|s| format!("; the input ends in a cut chunk ({s})"))
            .unwrap_or_default(),
        if r.damaged > 0 {
            format!("; {} damaged part(s) skipped", r.damaged)
        } else {
            String::new()
        }
    );
    Ok(())
}
