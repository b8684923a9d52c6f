//! `subtrack`: the command-line front end. Argument parsing and dispatch only; every
//! job lives in a library crate.

#[macro_use]
mod output;
mod cmd;

use clap::{Parser, Subcommand};
use std::path::PathBuf;
use std::process::ExitCode;
use subtrack_config::RobotConfig;

/// Find and follow a person in a mine by fusing an event camera with a LiDAR.
#[derive(Debug, Parser)]
#[command(name = "subtrack", version, about)]
struct Cli {
    /// Robot configuration (TOML); the built-in defaults describe the paper's robot.
    #[arg(long, global = true, value_name = "FILE")]
    config: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run a short simulated route end to end: writes run.mcap and report.svg, prints metrics.
    Demo(cmd::demo::Args),
    /// Run a simulated scenario (the paper's routes, faults); `--list` lists them.
    Sim(cmd::sim::Args),
    /// Replay a ROS 2 MCAP log through the whole pipeline; writes a Foxglove-ready MCAP.
    Replay(cmd::replay::Args),
    /// Decode Prophesee event streams, or detect blinking reflectors in them.
    #[command(subcommand)]
    Events(cmd::events::Command),
    /// Detect reflector clusters in the point clouds of an MCAP log.
    #[command(subcommand)]
    Lidar(cmd::lidar::Command),
    /// Solve one NMPC problem given as JSON (the tool to tune the controller with).
    Nmpc(cmd::nmpc::Args),
    /// Check a configuration or print the defaults.
    #[command(subcommand)]
    Config(cmd::config::Command),
    /// Talk to the autopilot over MAVLink 2 (`probe` a new robot first).
    #[command(subcommand)]
    Mavlink(cmd::mavlink::Command),
    /// Open the live sensors of `[inputs]`: rates, losses, latency; `--record` a ROS 2 MCAP.
    #[command(subcommand)]
    Sensors(cmd::sensors::Command),
    /// Follow the person on the robot: live inputs, the fusion node, the NMPC, the
    /// autopilot link and the flight recorder; SIGINT/SIGTERM stop safely.
    Run(cmd::run::Args),
    /// Complete a recording cut short by a crash (`NAME.mcap.part`): every message of
    /// its completed chunks into a whole MCAP file.
    Recover(cmd::run::RecoverArgs),
}

fn main() -> ExitCode {
    output::init();
    let cli = match output::parse_args::<Cli>() {
        Ok(cli) => cli,
        Err(code) => return code,
    };
    let result = RobotConfig::load(cli.config.as_deref())
        .map_err(anyhow::Error::from)
        .and_then(|cfg| match cli.command {
            Command::Demo(a) => cmd::demo::run(a, cli.config.as_deref()),
            Command::Sim(a) => cmd::sim::run(a, &cfg, cli.config.as_deref()),
            Command::Replay(a) => cmd::replay::run(a, &cfg),
            Command::Events(c) => cmd::events::run(c, &cfg),
            Command::Lidar(c) => cmd::lidar::run(c, &cfg),
            Command::Nmpc(a) => cmd::nmpc::run(a, &cfg),
            Command::Config(c) => cmd::config::run(c, &cfg),
            Command::Mavlink(c) => cmd::mavlink::run(c, &cfg),
            Command::Sensors(c) => cmd::sensors::run(c, &cfg),
            Command::Run(a) => cmd::run::run(a, &cfg),
            Command::Recover(a) => cmd::run::recover_cmd(a, cli.config.as_deref()),
        });
    // Exit codes: docs/cli.md.
    output::exit(result)
}
