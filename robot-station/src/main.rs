//! `robot-station`: the robot side of dexlink. `run` is the station; `check` loads and
//! prints the settings `run` would use; `secure-config` writes the Zenoh configs of a
//! secured robot and its users. (The two-process demo is `dexlink demo`, the
//! launcher above both stations.)

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use dexlink_common::RobotId;
use dexlink_link::SessionConfig;
use dexlink_robot_station::settings::StationSettings;
use dexlink_robot_station::sim::ObjectSpec;
use dexlink_robot_station::station::{self, Counters, StationConfig};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

#[derive(Parser, Debug)]
#[command(
    name = "robot-station",
    version,
    about = "dexlink robot station: the hand's 250 Hz loop, teleoperated over Zenoh"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Run the station: simulated hand (default driver), waiting for an operator over Zenoh.
    /// Ctrl-C (or SIGTERM) stops it, finishing its recording and printing its summary.
    Run(RunArgs),
    /// Load and check the settings (and the hand they name) that `run` would use; print them.
    Check {
        /// Station settings (station.toml format); default: the bundled defaults.
        #[arg(long)]
        settings: Option<PathBuf>,
    },
    /// Write the Zenoh configs of a secured robot into --out: `robot.json5` (user/password
    /// dictionary, access control letting each operator write only under its own id),
    /// `users.txt` (the dictionary, fresh random passwords) and `<user>.json5` per operator
    /// and monitor. Run the station with `--zenoh-config robot.json5`, each operator with
    /// its own file.
    SecureConfig(SecureArgs),
    /// Write a complete, indexed MCAP (OUT) from a damaged one (IN): a station killed before
    /// it finished its file. Copies every message of every whole chunk; says what it found.
    Recover { input: PathBuf, output: PathBuf },
}

#[derive(clap::Args, Debug)]
struct SecureArgs {
    #[arg(long, default_value = "hand-01")]
    robot: String,
    /// An operator who may command the hand (repeatable).
    #[arg(long, required = true)]
    operator: Vec<String>,
    /// A user who may only read the robot's state (repeatable).
    #[arg(long)]
    monitor: Vec<String>,
    /// Where the station listens, e.g. tcp/0.0.0.0:7447 (repeatable).
    #[arg(long, required = true)]
    listen: Vec<String>,
    /// Where the users connect to (repeatable), e.g. tcp/robot.lab:7447; default: --listen.
    #[arg(long)]
    connect: Vec<String>,
    /// Folder to write into (created).
    #[arg(long)]
    out: PathBuf,
}

#[derive(clap::Args, Debug)]
struct RunArgs {
    #[arg(long, default_value = "hand-01")]
    robot: String,
    /// Zenoh endpoint to listen on (repeatable), e.g. tcp/0.0.0.0:7447.
    #[arg(long, value_parser = dexlink_link::cli::endpoint)]
    listen: Vec<String>,
    /// Zenoh endpoint to connect to (a router or the operator), repeatable.
    #[arg(long, value_parser = dexlink_link::cli::endpoint)]
    connect: Vec<String>,
    /// Zenoh JSON5 config file (TLS, authentication, ...); default: $ZENOH_CONFIG, else
    /// peer mode with multicast scouting off. --listen/--connect go on top.
    #[arg(long)]
    zenoh_config: Option<PathBuf>,
    /// Built-in object (screwdriver, textured-grip, wavy-grip, plug-adapter) or a .toml file.
    #[arg(long, default_value = "screwdriver")]
    object: String,
    /// MCAP recording to write.
    #[arg(long)]
    record: Option<PathBuf>,
    /// Serve the recording's channels live over Foxglove's WebSocket protocol on HOST:PORT
    /// (open it in Foxglove: "Open connection", ws://HOST:PORT). Read-only; loopback only
    /// unless --insecure.
    #[arg(long, value_name = "HOST:PORT", value_parser = dexlink_link::cli::socket_addr)]
    foxglove: Option<std::net::SocketAddr>,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long, value_parser = dexlink_link::cli::seconds)]
    duration: Option<f64>,
    /// Station settings (station.toml format); default: the bundled defaults.
    #[arg(long)]
    settings: Option<PathBuf>,
    /// Write the summary as JSON here (it is also printed).
    #[arg(long)]
    json: Option<PathBuf>,
    /// Do not ask for SCHED_FIFO and CPU pinning for the control thread.
    #[arg(long)]
    no_realtime: bool,
    /// Stop when standard input closes (how a launcher that started this station, such as
    /// `dexlink demo`, stops it; also stops it if that launcher dies).
    #[arg(long, hide = true)]
    stop_on_stdin_eof: bool,
    /// Listen beyond loopback without authentication (refused otherwise: anyone who
    /// reaches the port could command the hand).
    #[arg(long)]
    insecure: bool,
}

fn main() -> Result<()> {
    dexlink_link::init_logging();
    match Cli::parse().cmd {
        Cmd::Check { settings } => check(settings),
        Cmd::Run(args) => run(args),
        Cmd::SecureConfig(args) => secure_config(args),
        Cmd::Recover { input, output } => {
            let r = dexlink_robot_station::recorder::recover::recover(&input, &output)?;
            println!("{}", serde_json::to_string_pretty(&r)?);
            Ok(())
        }
    }
}

fn secure_config(a: SecureArgs) -> Result<()> {
    use dexlink_common::OperatorId;
    use dexlink_link::secure::{Setup, User};
    let mut users = Vec::new();
    for (names, operator) in [(&a.operator, true), (&a.monitor, false)] {
        for n in names {
            users.push(User::new(OperatorId::new(n.as_str())?, operator)?);
        }
    }
    let setup = Setup {
        robot: RobotId::new(a.robot)?,
        listen: a.listen.clone(),
        users,
    };
    let connect = if a.connect.is_empty() {
        &a.listen
    } else {
        &a.connect
    };
    for p in setup.write(&a.out, connect)? {
        println!("{}", p.display());
    }
    Ok(())
}

fn check(settings: Option<PathBuf>) -> Result<()> {
    let l = StationSettings::load(settings.as_deref())?;
    let from = l
        .path
        .as_ref()
        .map_or("the bundled defaults".to_string(), |p| {
            p.display().to_string()
        });
    println!("settings from {from}");
    println!("hand {:?}: {} fingers", l.hand.name, l.hand.n_fingers());
    for f in l.hand.fingers() {
        let tip = f.fk(&f.mid_range());
        println!(
            "  {:<2} links {:?} mm, contact radius {:.1} mm, tip at mid-range ({:.1}, {:.1}, {:.1}) mm",
            f.id,
            f.links,
            f.contact_radius(),
            tip.x,
            tip.y,
            tip.z
        );
    }
    println!("{:#?}", l.settings);
    Ok(())
}

fn run(a: RunArgs) -> Result<()> {
    let loaded = StationSettings::load(a.settings.as_deref())?;
    let listen = if a.listen.is_empty() && a.connect.is_empty() && a.zenoh_config.is_none() {
        vec!["tcp/127.0.0.1:7447".into()]
    } else {
        a.listen
    };
    let mut link = SessionConfig::endpoints(listen, a.connect).with_file(a.zenoh_config);
    link.insecure = a.insecure;
    if let Some(addr) = a.foxglove {
        dexlink_view::check_live_addr(addr, a.insecure)?;
    }
    // the output files fail now, not after the run (the recorder truncates this one again)
    if let Some(p) = &a.record {
        std::fs::File::create(p).with_context(|| format!("--record {}", p.display()))?;
    }
    let json_out = match &a.json {
        Some(p) => {
            Some(std::fs::File::create(p).with_context(|| format!("--json {}", p.display()))?)
        }
        None => None,
    };
    let cfg = StationConfig {
        robot: RobotId::new(a.robot)?,
        link,
        object: ObjectSpec::load(&a.object)?,
        record: a.record,
        live: a.foxglove,
        settings: loaded.settings,
        hand: loaded.hand,
        duration_s: a.duration,
        realtime: !a.no_realtime,
    };
    tracing::info!(
        target: "dexlink::station",
        "robot-station {} listening on {:?}, connecting to {:?}; Ctrl-C stops",
        cfg.robot,
        cfg.link.listen,
        cfg.link.connect
    );
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, stop.clone()).context("installing a signal handler")?;
    }
    if a.stop_on_stdin_eof {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let _ = std::io::copy(&mut std::io::stdin(), &mut std::io::sink());
            stop.store(true, std::sync::atomic::Ordering::Release);
        });
    }
    let s = station::run(cfg, stop, Arc::new(Counters::default()))?;
    let json = serde_json::to_string_pretty(&s)?;
    println!("{json}");
    if let (Some(mut f), Some(p)) = (json_out, &a.json) {
        use std::io::Write;
        f.write_all(json.as_bytes())
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}
