//! `subtrack config`: check a robot configuration, or print the defaults as TOML.

use anyhow::Result;
use subtrack_config::RobotConfig;

/// What to do with the configuration.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Validate the file given by `--config` (or the defaults) and print it in full.
    Check,
    /// Print the built-in defaults (the paper's robot) as TOML.
    Defaults,
}

/// Runs the subcommand on the loaded configuration.
pub fn run(cmd: Command, cfg: &RobotConfig) -> Result<()> {
    match cmd {
        Command::Check => {
            out!("{}", cfg.to_toml()?)?;
            errln!("configuration is valid");
        }
        Command::Defaults => out!("{}", RobotConfig::default().to_toml()?)?,
    }
    Ok(())
}
