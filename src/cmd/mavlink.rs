//! `subtrack mavlink`: talk to the autopilot over MAVLink 2.

use std::time::Duration;

use anyhow::{Context, Result, bail};
use subtrack_bridge::link::LinkConfig;
use subtrack_bridge::transport::Endpoint;
use subtrack_bridge::{AutopilotKind, Profile, Px4RoverGains, SigningConfig, SigningKey};
use subtrack_config::RobotConfig;

/// MAVLink subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Connect, then print the autopilot's identity, mode, armed state, pose and the
    /// link's message rates. Sends only our heartbeat: never setpoints or commands.
    Probe {
        /// `udpout:HOST:PORT`, `udpin:ADDR:PORT` or `serial:/dev/ttyACM0:921600`;
        /// defaults to `mavlink.url` from the configuration.
        url: Option<String>,
        /// How long to listen.
        #[arg(long, default_value_t = 5.0)]
        seconds: f64,
    },
}

/// The link configuration that `mavlink` in the robot configuration describes.
pub fn link_config(cfg: &RobotConfig) -> Result<LinkConfig> {
    let m = &cfg.mavlink;
    let signing = if m.signing_key_hex.is_empty() {
        None
    } else {
        let key = SigningKey::from_hex(&m.signing_key_hex)
            .context("mavlink.signing_key_hex must be 64 hex digits")?;
        // timestamp 0: the bridge sets the signing clock from the system time.
        Some(SigningConfig {
            key,
            link_id: 0,
            timestamp_at_t0: 0,
            require_signed_incoming: true,
        })
    };
    let lc = LinkConfig {
        system_id: m.system_id,
        component_id: m.component_id,
        autopilot_system_id: m.autopilot_system_id,
        autopilot_component_id: m.autopilot_component_id,
        setpoint_period_us: (1e6 / f64::from(m.setpoint_hz)) as u64,
        heartbeat_timeout_us: (f64::from(m.heartbeat_timeout_s) * 1e6) as u64,
        heartbeat_stale_us: (f64::from(m.heartbeat_stale_s) * 1e6) as u64,
        perception_timeout_us: (f64::from(m.perception_stale_s) * 1e6) as u64,
        arm: m.arm,
        rearm_after_reboot: cfg.autopilot.rearm_after_reboot,
        profile: profile(&cfg.autopilot)?,
        signing,
        ..LinkConfig::default()
    };
    lc.validate()
        .map_err(|e| anyhow::anyhow!("mavlink configuration: {e}"))?;
    Ok(lc)
}

/// The link's autopilot profile from `[autopilot]`; `ros2-cmd-vel` has no MAVLink link
/// and is refused by name.
pub fn profile(a: &subtrack_config::Autopilot) -> Result<Profile> {
    Ok(Profile {
        kind: match a.kind {
            subtrack_config::AutopilotKind::Px4Rover => AutopilotKind::Px4Rover,
            subtrack_config::AutopilotKind::ArdupilotRover => AutopilotKind::ArduPilotRover,
            subtrack_config::AutopilotKind::Ros2CmdVel => bail!(
                "[autopilot] kind = \"ros2-cmd-vel\" drives a ROS base over DDS and has no \
                 MAVLink link; use px4-rover or ardupilot-rover for this command"
            ),
        },
        px4_rover: Px4RoverGains {
            yaw_p: a.yaw_p,
            yaw_rate_limit: a.yaw_rate_limit_deg_s.to_radians(),
        },
    })
}

/// Runs the subcommand.
pub fn run(cmd: Command, cfg: &RobotConfig) -> Result<()> {
    match cmd {
        Command::Probe { url, seconds } => {
            if !(seconds.is_finite() && seconds > 0.0 && seconds <= 3600.0) {
                bail!("--seconds must be in (0, 3600], got {seconds}");
            }
            let url = url.unwrap_or_else(|| cfg.mavlink.url.clone());
            let endpoint: Endpoint = url.parse()?;
            let report = subtrack_bridge::probe::probe(
                &endpoint,
                Duration::from_secs_f64(seconds),
                link_config(cfg)?,
            )?;
            out!("{report}")?;
            if report.autopilot.is_none() {
                bail!(
                    "no heartbeat from the autopilot {}/{} on {url}",
                    cfg.mavlink.autopilot_system_id,
                    cfg.mavlink.autopilot_component_id
                );
            }
            Ok(())
        }
    }
}
