//! `subtrack nmpc --problem FILE.json`: solve one NMPC problem and print the plan as
//! JSON — the tool for tuning the controller. The format is docs/nmpc.md's; what the file
//! leaves out comes from `--config`.

use std::path::PathBuf;

use anyhow::Context;
use subtrack_config::RobotConfig;
use subtrack_nmpc_problem::{Defaults, parse};

/// Arguments of `subtrack nmpc`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The problem to solve (JSON; see docs/nmpc.md).
    #[arg(long, value_name = "FILE")]
    problem: PathBuf,
    /// Solve this many times from the same cold start and report the fastest time.
    #[arg(long, default_value_t = 1)]
    repeat: u32,
}

/// Runs `subtrack nmpc`.
pub fn run(args: Args, cfg: &RobotConfig) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(&args.problem)
        .with_context(|| format!("reading {}", args.problem.display()))?;
    let defaults = Defaults {
        params: cfg.nmpc_params(),
        reference: cfg.reference_params(),
        horizon: cfg.nmpc_steps(),
    };
    let report = parse(&text, &defaults)
        .and_then(|p| p.solve(args.repeat))
        .with_context(|| format!("in {}", args.problem.display()))?;
    outln!("{}", serde_json::to_string_pretty(&report)?)?;
    Ok(())
}
