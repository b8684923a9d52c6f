//! `subtrack demo`: the short closed-loop run of the README, end to end in seconds.

use anyhow::Context;
use std::path::PathBuf;
use subtrack_hil::{harness, scenario};

/// Arguments of `subtrack demo`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Folder for run.mcap, report.svg and metrics.json.
    #[arg(long, value_name = "DIR", default_value = "subtrack-demo")]
    out: PathBuf,
    /// Seed of every random draw in the simulation.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Point-cloud data kept in run.mcap: `full` (every driver field, 48 B a point),
    /// `compact` (x, y, z, reflectivity: 13 B a point) or `none`.
    #[arg(long, value_name = "full|compact|none", default_value = "compact", value_parser = harness::PointRecord::NAMES)]
    record_points: String,
}

/// Runs the demo scenario and prints its metrics. `config` is refused by name: the
/// simulator runs the shipped defaults, which its thresholds are set for.
pub fn run(args: Args, config: Option<&std::path::Path>) -> anyhow::Result<()> {
    super::sim::refuse_config("demo", config)?;
    let scn = scenario::by_name("demo").context("the demo scenario is missing")?;
    errln!("subtrack demo: {} (seed {})", scn.description, args.seed);
    let points = super::sim::record_points(&args.record_points)?;
    super::sim::stop_on_sigint()?;
    let out = harness::run_to_dir_with(&scn, args.seed, &args.out, points)
        .with_context(|| format!("simulating into {}", args.out.display()))?;
    out!("{}", out.metrics.table(Some(&out.timing)))?;
    super::sim::print_checks(&out)?;
    outln!(
        "\nwrote {0}/run.mcap (replay: subtrack replay {0}/run.mcap --out {0}/replay.mcap), {0}/report.svg, {0}/metrics.json",
        args.out.display()
    )?;
    if out.interrupted_at_s.is_none() {
        anyhow::ensure!(out.passed(), "the demo missed its thresholds (see above)");
    }
    super::sim::verdict(&out, "the demo")
}
