//! `subtrack sim`: any closed-loop scenario (the paper's routes, the faults).

use anyhow::Context;
use std::path::PathBuf;
use subtrack_config::RobotConfig;
use subtrack_hil::{harness, scenario};

/// Arguments of `subtrack sim`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Scenario to run (see --list); `sweep-N` is the randomized sweep's route N
    /// (with `--seed N` it reproduces that sweep run).
    #[arg(long, value_name = "NAME", required_unless_present = "list")]
    scenario: Option<String>,
    /// List the scenarios and exit.
    #[arg(long)]
    list: bool,
    /// Seed of every random draw in the simulation.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Drive an external autopilot (e.g. PX4 SITL) instead of the simulated one:
    /// `udpin:0.0.0.0:14540` (PX4 SITL sends there) or `udpout:HOST:PORT`; the link
    /// follows the config's `[mavlink]` and `[autopilot]` (arming only with `arm = true`).
    /// Without it the simulation uses the shipped defaults, whatever the config says.
    #[arg(long, value_name = "URL")]
    autopilot: Option<String>,
    /// Serve the scenario live, in real time: the rendered sensors are published over
    /// ROS 2 DDS (`/ouster/points`, `/event_camera/events`, `/odom`, sensor-data QoS) and
    /// the simulated PX4 rover answers MAVLink on `--mavlink`, so `subtrack run` in
    /// another process drives the simulated robot. It starts when a companion has sent
    /// MAVLink and every topic has a subscriber (`--wait`).
    #[arg(long, conflicts_with = "autopilot")]
    serve: bool,
    /// With --serve: the UDP address the simulated autopilot listens on (PX4 SITL's
    /// offboard port is 14580).
    #[arg(
        long,
        value_name = "ADDR:PORT",
        default_value = "127.0.0.1:14580",
        requires = "serve"
    )]
    mavlink: std::net::SocketAddr,
    /// With --serve: play a ROS base driver instead of the simulated PX4: it subscribes
    /// to `geometry_msgs/msg/Twist` on TOPIC (reliable, keep last 10) and keeps the last
    /// Twist until the next, as p2os does; `subtrack run` drives it with `[autopilot]
    /// kind = "ros2-cmd-vel"`. No MAVLink is served.
    #[arg(
        long,
        value_name = "TOPIC",
        requires = "serve",
        conflicts_with = "ouster_udp"
    )]
    base_topic: Option<String>,
    /// With --serve: after the scenario, seconds the autopilot keeps answering the
    /// companion (until it has been silent for 1 s), so that its safe stop completes.
    #[arg(long, value_name = "S", default_value_t = 10.0, requires = "serve")]
    linger: f64,
    /// With --serve: seconds to wait for the companion and the subscribers.
    #[arg(long, value_name = "S", default_value_t = 30.0, requires = "serve")]
    wait: f64,
    /// With --serve: send the LiDAR as the Ouster's own UDP lidar packets to ADDR:PORT
    /// (default 127.0.0.1:7502, the sensor's `udp_port_lidar`), spread over each scan,
    /// instead of publishing `/ouster/points`; `subtrack run` reads them with
    /// `[inputs.lidar] kind = "ouster-udp"` and the metadata of --ouster-metadata.
    #[arg(
        long,
        value_name = "ADDR:PORT",
        num_args = 0..=1,
        default_missing_value = "127.0.0.1:7502",
        requires_all = ["serve", "ouster_metadata"]
    )]
    ouster_udp: Option<std::net::SocketAddr>,
    /// With --ouster-udp: the simulated sensor's metadata JSON is written here before
    /// anything is served (the run side's `inputs.lidar.metadata`).
    #[arg(long, value_name = "FILE", requires = "ouster_udp")]
    ouster_metadata: Option<PathBuf>,
    /// With --ouster-udp: the packet profile (`udp_profile_lidar`): RNG19_RFL8_SIG16_NIR16,
    /// RNG19_RFL8_SIG16_NIR16_DUAL, RNG15_RFL8_NIR8 or LEGACY.
    #[arg(
        long,
        value_name = "PROFILE",
        default_value = "RNG19_RFL8_SIG16_NIR16",
        requires = "ouster_udp"
    )]
    ouster_profile: String,
    /// Folder for run.mcap, report.svg and metrics.json (none written without it).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Print the metrics as JSON instead of a table.
    #[arg(long)]
    json: bool,
    /// Point-cloud data kept in run.mcap: `full` (every driver field, 48 B a point),
    /// `compact` (x, y, z, reflectivity: 13 B a point) or `none`.
    #[arg(long, value_name = "full|compact|none", default_value = "compact", value_parser = harness::PointRecord::NAMES)]
    record_points: String,
}

/// The `--record-points` value.
pub fn record_points(name: &str) -> anyhow::Result<harness::PointRecord> {
    harness::PointRecord::from_name(name)
        .with_context(|| format!("--record-points {name}: expected full, compact or none"))
}

/// Prints each threshold check of a run.
pub fn print_checks(out: &harness::RunOutcome) -> std::io::Result<()> {
    outln!("checks:")?;
    for c in &out.checks {
        outln!(
            "  [{}] {}: {}",
            if c.ok { " ok " } else { "FAIL" },
            c.name,
            c.detail
        )?;
    }
    Ok(())
}

/// Refuses `--config` by name for a simulation that would not read it: the simulated
/// robot, sensors and pipeline run the shipped defaults, which the scenarios' thresholds
/// are set for (an ignored configuration would look applied).
pub fn refuse_config(command: &str, config: Option<&std::path::Path>) -> anyhow::Result<()> {
    match config {
        Some(c) => Err(crate::output::usage(format!(
            "{command} simulates the paper's robot with the shipped defaults and does not read \
             a configuration (only `sim --autopilot` reads its [mavlink] and [autopilot]); drop \
             --config {}",
            c.display()
        ))),
        None => Ok(()),
    }
}

/// Stops the simulations at their next tick on SIGINT (a second SIGINT kills): the run
/// ends there with its files finished, instead of losing run.mcap.
pub fn stop_on_sigint() -> anyhow::Result<()> {
    use signal_hook::consts::SIGINT;
    let flag = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    signal_hook::flag::register_conditional_default(SIGINT, flag.clone())
        .and_then(|_| signal_hook::flag::register(SIGINT, flag.clone()))
        .context("installing the SIGINT handler")?;
    harness::set_stop_flag(flag);
    Ok(())
}

/// The run's result: its checks, or exit 130 when SIGINT ended it early (the checks of a
/// cut run say nothing).
pub fn verdict(out: &harness::RunOutcome, what: &str) -> anyhow::Result<()> {
    if let Some(t) = out.interrupted_at_s {
        return Err(crate::output::interrupted(format!(
            "{what} stopped by SIGINT at {t:.1} s of simulated time; its files are complete up to there"
        )));
    }
    let failed = out.checks.iter().filter(|c| !c.ok).count();
    anyhow::ensure!(failed == 0, "{failed} check(s) failed");
    Ok(())
}

/// Runs the chosen scenario (or lists them); `cfg` sets the link to an external autopilot,
/// and `config` (the file it came from) is refused without one.
pub fn run(args: Args, cfg: &RobotConfig, config: Option<&std::path::Path>) -> anyhow::Result<()> {
    if args.autopilot.is_none() && !args.list {
        refuse_config("sim", config)?;
    }
    if args.list {
        for s in scenario::all() {
            outln!(
                "{:<16} {:>6.0} s  {}",
                s.name,
                s.duration_s(),
                s.description
            )?;
        }
        return Ok(());
    }
    let name = args
        .scenario
        .clone()
        .context("--scenario NAME is required")?;
    stop_on_sigint()?;
    let scn = scenario::by_name(&name).with_context(|| {
        let names: Vec<String> = scenario::all().into_iter().map(|s| s.name).collect();
        format!("no scenario '{name}'; known: {}", names.join(", "))
    })?;
    let out = match (&args.autopilot, &args.out) {
        _ if args.serve && args.base_topic.is_some() => serve_base(&scn, &args)?,
        _ if args.serve => serve(&scn, &args)?,
        (Some(url), dir) => {
            let link = crate::cmd::mavlink::link_config(cfg)?;
            let out = harness::run_external(&scn, args.seed, url, link, dir.as_deref())
                .with_context(|| format!("running {name} against {url}"))?;
            for (t, e) in &out.link_events {
                outln!("link {t:8.3} s  {e}")?;
            }
            out
        }
        (None, Some(dir)) => {
            harness::run_to_dir_with(&scn, args.seed, dir, record_points(&args.record_points)?)
                .with_context(|| format!("simulating {name} into {}", dir.display()))?
        }
        (None, None) => harness::run(
            &scn,
            &harness::SimOptions {
                seed: args.seed,
                log: harness::LogTarget::None,
            },
        )
        .with_context(|| format!("simulating {name}"))?,
    };
    if args.json {
        outln!("{}", out.to_json())?;
    } else {
        out!("{}", out.metrics.table(Some(&out.timing)))?;
        print_checks(&out)?;
    }
    if let Some(dir) = &args.out {
        outln!(
            "wrote {0}/run.mcap, {0}/report.svg, {0}/metrics.json",
            dir.display()
        )?;
    }
    verdict(&out, &name)
}

/// The sensor messages of `sim --serve`, published over ROS 2 DDS as the drivers do.
struct DdsSink(subtrack_live::publish::SensorPublisher);

impl subtrack_hil::serve::SensorSink for DdsSink {
    fn prepare(
        &mut self,
        topics: &[(&str, &str)],
        timeout: std::time::Duration,
    ) -> Result<(), String> {
        for (topic, ty) in topics {
            self.0.advertise(topic, ty).map_err(|e| e.to_string())?;
        }
        let missing = self.0.wait_matched(timeout);
        if missing.is_empty() {
            Ok(())
        } else {
            Err(format!("no subscriber of {} appeared", missing.join(", ")))
        }
    }
    fn publish(&mut self, topic: &str, ty: &str, _stamp_ns: u64, cdr: &[u8]) -> Result<(), String> {
        self.0
            .publish(topic, ty, cdr, None)
            .map_err(|e| e.to_string())
    }
}

/// `sim --serve`: the scenario in real time as a live sensor source and autopilot.
fn serve(
    scn: &subtrack_hil::scenario::Scenario,
    args: &Args,
) -> anyhow::Result<harness::RunOutcome> {
    let wait = std::time::Duration::try_from_secs_f64(args.wait)
        .map_err(|_| crate::output::usage(format!("--wait {}: must be >= 0", args.wait)))?;
    let env = std::env::var("ROS_DOMAIN_ID").ok();
    let dds = DdsSink(subtrack_live::publish::SensorPublisher::from_env(
        env.as_deref(),
    )?);
    let domain = dds.0.domain_id();
    let mut sent = None;
    let mut sink: Box<dyn subtrack_hil::serve::SensorSink> = match args.ouster_udp {
        Some(dest) => {
            let s = ouster_sink(scn, args, dest, dds)?;
            sent = Some(s.stats());
            Box::new(s)
        }
        None => Box::new(dds),
    };
    let linger = std::time::Duration::try_from_secs_f64(args.linger)
        .map_err(|_| crate::output::usage(format!("--linger {}: must be >= 0", args.linger)))?;
    let opts = subtrack_hil::serve::ServeOptions {
        mavlink: args.mavlink,
        wait,
        seed: args.seed,
        linger,
    };
    errln!(
        "serving {}: waiting up to {:.0} s for a companion on udp {} and subscribers of the sensors (ROS domain {domain})",
        scn.name,
        args.wait,
        args.mavlink
    );
    let mut done = |out: &harness::RunOutcome| {
        for (t, e) in &out.link_events {
            errln!("{t:8.3} s  {e}");
        }
        errln!("scenario over; the autopilot answers until the companion is quiet");
    };
    let (out, after) =
        subtrack_hil::serve::run_served(scn, &opts, sink.as_mut(), args.out.as_deref(), &mut done)
            .with_context(|| format!("serving {}", scn.name))?;
    drop(sink); // the Ouster sender finishes its queue
    if let Some(s) = sent {
        use std::sync::atomic::Ordering::Relaxed;
        errln!(
            "ouster udp: {} frames, {} packets sent, {} refused by the socket",
            s.frames.load(Relaxed),
            s.packets.load(Relaxed),
            s.send_errors.load(Relaxed)
        );
    }
    errln!(
        "afterwards: autopilot custom mode 0x{:08x}, {}",
        after.custom_mode,
        if after.armed { "armed" } else { "disarmed" }
    );
    Ok(out)
}

/// The LiDAR of `sim --serve --ouster-udp`: the simulated sensor's metadata written
/// first (beside its target, then renamed), its packets sent to `dest`; the other
/// sensors go to `dds`.
fn ouster_sink(
    scn: &subtrack_hil::scenario::Scenario,
    args: &Args,
    dest: std::net::SocketAddr,
    dds: DdsSink,
) -> anyhow::Result<subtrack_hil::ouster::OusterSink<DdsSink>> {
    use subtrack_perception::ouster::Profile;
    let profile = Profile::from_name(&args.ouster_profile).ok_or_else(|| {
        let names: Vec<&str> = Profile::ALL.iter().map(|p| p.name()).collect();
        crate::output::usage(format!(
            "--ouster-profile {}: expected one of {}",
            args.ouster_profile,
            names.join(", ")
        ))
    })?;
    let path = args
        .ouster_metadata
        .as_ref()
        .context("--ouster-udp needs --ouster-metadata FILE")?;
    // A sensor draws a new init_id at each start; the simulated one from the seed.
    let init_id = ((args.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40) as u32) | 1;
    let meta = subtrack_hil::ouster::sim_metadata(&scn.lidar, profile, dest.port(), init_id);
    let mut part = path.clone().into_os_string();
    part.push(".part");
    let part = PathBuf::from(part);
    std::fs::write(&part, subtrack_hil::ouster::sim_metadata_json(&meta))
        .with_context(|| format!("writing {}", part.display()))?;
    std::fs::rename(&part, path).with_context(|| format!("writing {}", path.display()))?;
    errln!(
        "wrote the simulated OS0's metadata to {}; its lidar packets ({}) go to udp {dest}",
        path.display(),
        profile.name()
    );
    subtrack_hil::ouster::OusterSink::new(dds, meta, scn.lidar.rate_hz, dest)
        .with_context(|| format!("the Ouster UDP socket for {dest}"))
}

/// The simulated ROS base's `cmd_vel` subscription over DDS (reliable, keep last 10, as
/// a base driver's `create_subscription<Twist>(topic, 10, ..)`).
struct DdsTwist(subtrack_live::cmd_vel::TwistSubscriber);

impl subtrack_hil::serve::TwistSource for DdsTwist {
    fn take(&mut self) -> Result<Vec<(f64, f64)>, String> {
        self.0.take()
    }
}

/// `sim --serve --base-topic TOPIC`: the scenario in real time as a live sensor source,
/// driven by a simulated ROS base driver that reads Twists on TOPIC.
fn serve_base(
    scn: &subtrack_hil::scenario::Scenario,
    args: &Args,
) -> anyhow::Result<harness::RunOutcome> {
    let topic = args.base_topic.clone().unwrap_or_default();
    let secs = |flag: &str, v: f64| {
        std::time::Duration::try_from_secs_f64(v)
            .map_err(|_| crate::output::usage(format!("--{flag} {v}: must be >= 0")))
    };
    let env = std::env::var("ROS_DOMAIN_ID").ok();
    let mut sink = DdsSink(subtrack_live::publish::SensorPublisher::from_env(
        env.as_deref(),
    )?);
    let domain = sink.0.domain_id();
    let sub = subtrack_live::cmd_vel::TwistSubscriber::new(domain, &topic)
        .with_context(|| format!("--base-topic {topic}"))?;
    let source = Box::new(DdsTwist(sub));
    let opts = subtrack_hil::serve::ServeOptions {
        mavlink: args.mavlink,
        wait: secs("wait", args.wait)?,
        seed: args.seed,
        linger: secs("linger", args.linger)?,
    };
    errln!(
        "serving {}: a ROS base reading {topic}; waiting up to {:.0} s for subscribers of the sensors (ROS domain {domain})",
        scn.name,
        args.wait
    );
    let mut done = |out: &harness::RunOutcome| {
        for (t, e) in &out.link_events {
            errln!("{t:8.3} s  {e}");
        }
        errln!("scenario over; the base listens until the Twists stop");
    };
    let (out, base) = subtrack_hil::serve::run_served_base(
        scn,
        &opts,
        source,
        &mut sink,
        args.out.as_deref(),
        &mut done,
    )
    .with_context(|| format!("serving {}", scn.name))?;
    let last = base.last.unwrap_or_default();
    errln!(
        "afterwards: base received {} twists ({} zero), left with v {} omega {}",
        base.received,
        base.zeros,
        last.v,
        last.omega
    );
    Ok(out)
}
