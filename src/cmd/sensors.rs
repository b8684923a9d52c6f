//! `subtrack sensors`: the live inputs of the configuration (`[inputs]`).

use anyhow::{Context, Result};
use signal_hook::consts::SIGINT;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::sync::{Arc, atomic::AtomicBool};
use std::time::Duration;
use subtrack_config::RobotConfig;
use subtrack_live::{ListenOptions, listen};

/// What to do with the live sensors.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Open every input, show each one's rate, losses and latency; optionally record them.
    Listen(ListenArgs),
}

/// Arguments of `subtrack sensors listen`.
#[derive(Debug, clap::Args)]
pub struct ListenArgs {
    /// Stop after this many seconds (default: until Ctrl-C, which finishes the recording).
    #[arg(long, value_name = "S")]
    pub seconds: Option<f64>,
    /// Record every message as a ROS 2 MCAP log that `subtrack replay` reads.
    #[arg(long, value_name = "OUT.mcap")]
    pub record: Option<PathBuf>,
}

/// Runs the subcommand.
pub fn run(cmd: Command, cfg: &RobotConfig) -> Result<()> {
    let Command::Listen(a) = cmd;
    let duration = match a.seconds {
        None => None,
        Some(s) => Some(
            Duration::try_from_secs_f64(s)
                .ok()
                .filter(|d| !d.is_zero())
                .ok_or_else(|| crate::output::usage(format!("--seconds {s}: must be > 0")))?,
        ),
    };
    // Ctrl-C ends listening and finishes the recording; a second one kills.
    let interrupt = Arc::new(AtomicBool::new(false));
    signal_hook::flag::register_conditional_default(SIGINT, interrupt.clone())
        .and_then(|_| signal_hook::flag::register(SIGINT, interrupt.clone()))
        .context("installing the SIGINT handler")?;
    let stderr = std::io::stderr();
    let opts = ListenOptions {
        duration,
        interrupt: Some(interrupt),
        record: a.record,
        status_line: stderr.is_terminal(),
        ros_domain_env: std::env::var("ROS_DOMAIN_ID").ok(),
    };
    let report = listen(cfg, &opts, &mut stderr.lock())?;
    eprint!("{report}");
    Ok(report.check()?)
}
