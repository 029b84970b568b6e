//! `operator-station`: the operator side of dexlink.

use anyhow::{Context as _, Result};
use clap::{Parser, Subcommand};
use dexlink_operator_station::publish::{self, PublishConfig};

#[derive(Parser, Debug)]
#[command(
    name = "operator-station",
    version,
    about = "dexlink operator station: glove sources and publisher"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Watch every robot's live state (read-only; run as many as you like, anywhere).
    Monitor {
        /// Zenoh endpoint of a robot station or router (repeatable).
        #[arg(long, value_parser = dexlink_link::cli::endpoint)]
        connect: Vec<String>,
        #[arg(long, value_parser = dexlink_link::cli::endpoint)]
        listen: Vec<String>,
        /// Zenoh JSON5 config file (TLS, authentication, ...); default: $ZENOH_CONFIG, else
        /// peer mode with multicast scouting off. --connect/--listen go on top.
        #[arg(long)]
        zenoh_config: Option<std::path::PathBuf>,
        /// Listen beyond loopback without authentication.
        #[arg(long)]
        insecure: bool,
        /// A robot always shown, however many others publish (repeatable): on a network
        /// without authentication, fake robots could otherwise fill the table first.
        #[arg(long)]
        robot: Vec<String>,
        /// Redraw period, ms.
        #[arg(long, default_value_t = 250)]
        refresh_ms: u64,
        /// Stop after this many seconds (default: until Ctrl-C).
        #[arg(long, value_parser = dexlink_link::cli::seconds)]
        duration: Option<f64>,
        /// Serve every robot seen over Foxglove's WebSocket protocol on HOST:PORT
        /// (`/dexlink/<robot>/{scene,tf,status,log}`); loopback only unless --insecure.
        #[arg(long, value_name = "HOST:PORT", value_parser = dexlink_link::cli::socket_addr)]
        foxglove: Option<std::net::SocketAddr>,
    },
    /// Publish a live glove: UDP datagrams from a glove SDK bridge process (format in the
    /// README), until the bridge has been quiet for --idle-timeout seconds.
    Live {
        /// Address to receive the bridge's datagrams on.
        #[arg(long, default_value = "127.0.0.1:9870")]
        udp: String,
        #[arg(long, default_value_t = 2.0, value_parser = dexlink_link::cli::seconds)]
        idle_timeout: f64,
        /// Operator hand model for joint-angle (DXQ1) datagrams (hand TOML); default: the
        /// bundled human hand.
        #[arg(long)]
        hand: Option<std::path::PathBuf>,
        #[command(flatten)]
        target: Target,
    },
    /// Replay a recorded glove stream to a robot: a CSV of fingertip positions or of joint
    /// angles, or a robot station's own MCAP recording (the command it played out), see the
    /// README.
    Replay {
        /// CSV or MCAP recording; default: the bundled Fig. 5 sequence (CSV).
        #[arg(long)]
        file: Option<std::path::PathBuf>,
        /// Operator hand model for a joint-angle recording (hand TOML); default: the bundled
        /// human hand.
        #[arg(long)]
        hand: Option<std::path::PathBuf>,
        #[command(flatten)]
        target: Target,
        /// Send without asking for the control lease (to test a robot's refusal).
        #[arg(long)]
        no_lease: bool,
    },
    /// Publish the scripted operator of the paper's tasks (Fig. 5) live, open-loop: a
    /// synthetic human whose fingers push into the object, with tremor, varied by the seed.
    Scripted {
        /// in-grasp | gaiting | sliding | pivoting | sequence
        #[arg(long, default_value = "sequence")]
        task: String,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Where the object's centre starts in the robot hand frame, mm (default: the
        /// simulator's screwdriver).
        #[arg(long, value_delimiter = ',', num_args = 3, default_values_t = [10.0, 0.0, -55.0])]
        object_centre: Vec<f64>,
        /// The robot's hand model (hand TOML) the fingertips are for, one stream finger per
        /// hand finger (the fingers beyond thumb, index and middle rest off the object);
        /// default: the bundled three-finger hand.
        #[arg(long)]
        hand: Option<std::path::PathBuf>,
        #[command(flatten)]
        target: Target,
    },
}

/// Which robot a glove stream goes to, as whom, and over which endpoints.
#[derive(clap::Args, Debug)]
struct Target {
    #[arg(long, default_value = "hand-01")]
    robot: String,
    #[arg(long, default_value = "operator-01")]
    operator: String,
    /// Zenoh endpoint of the robot station or a router, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[arg(long, value_parser = dexlink_link::cli::endpoint)]
    connect: Vec<String>,
    /// Endpoint to listen on as well (repeatable).
    #[arg(long, value_parser = dexlink_link::cli::endpoint)]
    listen: Vec<String>,
    /// Zenoh JSON5 config file (TLS, authentication, ...); default: $ZENOH_CONFIG, else
    /// peer mode with multicast scouting off. --connect/--listen go on top.
    #[arg(long)]
    zenoh_config: Option<std::path::PathBuf>,
    /// Session epoch (default: from the clock, so a restart is a new epoch).
    #[arg(long)]
    epoch: Option<u32>,
    /// This operator's calibration into the robot hand frame (versioned TOML, see the
    /// README); default: identity.
    #[arg(long)]
    calibration: Option<std::path::PathBuf>,
    /// Listen beyond loopback without authentication (refused otherwise).
    #[arg(long)]
    insecure: bool,
}

impl Target {
    fn config(self, acquire_lease: bool) -> Result<PublishConfig> {
        let calibration = self
            .calibration
            .as_deref()
            .map(|p| dexlink_operator_station::calibration::load(p, &self.operator))
            .transpose()?;
        let mut cfg = PublishConfig::new(
            &self.robot,
            &self.operator,
            self.connect,
            self.listen,
            self.epoch,
            acquire_lease,
        )?;
        cfg.session = cfg.session.with_file(self.zenoh_config);
        cfg.session.insecure = self.insecure;
        if let Some(c) = calibration {
            cfg.calibration = c;
        }
        Ok(cfg)
    }
}

/// The operator hand model of `--hand`, if given.
fn load_hand(path: Option<std::path::PathBuf>) -> Result<Option<dexlink_common::HandModel>> {
    path.map(|p| -> Result<dexlink_common::HandModel> {
        let text =
            std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
        dexlink_common::HandModel::from_toml(&text)
            .with_context(|| format!("operator hand model {}", p.display()))
    })
    .transpose()
}

fn main() -> Result<()> {
    dexlink_link::init_logging();
    match Cli::parse().cmd {
        Cmd::Monitor {
            connect,
            listen,
            zenoh_config,
            insecure,
            robot,
            refresh_ms,
            duration,
            foxglove,
        } => {
            let watching = robot
                .iter()
                .map(|r| dexlink_common::RobotId::new(r.as_str()))
                .collect::<Result<Vec<_>, _>>()?;
            if let Some(addr) = foxglove {
                dexlink_view::check_live_addr(addr, insecure)?;
            }
            let mut link =
                dexlink_link::SessionConfig::endpoints(listen, connect).with_file(zenoh_config);
            link.insecure = insecure;
            dexlink_operator_station::monitor::run(
                &link,
                &watching,
                std::time::Duration::from_millis(refresh_ms),
                duration.map(std::time::Duration::from_secs_f64),
                foxglove,
            )
        }
        Cmd::Live {
            udp,
            idle_timeout,
            hand,
            target,
        } => {
            if !(idle_timeout.is_finite() && idle_timeout > 0.0) {
                anyhow::bail!("--idle-timeout must be a positive number of seconds");
            }
            let cfg = target.config(true)?;
            let (n, stats) = publish::live_udp_with_hand(
                &udp,
                std::time::Duration::from_secs_f64(idle_timeout),
                load_hand(hand)?,
                &cfg,
            )?;
            println!(
                "{} datagrams_accepted {} refused_version {} refused_malformed {} stale {}",
                n.line(),
                stats.accepted,
                stats.version,
                stats.malformed,
                stats.stale
            );
            n.verdict(&cfg.robot)
        }
        Cmd::Replay {
            file,
            hand,
            target,
            no_lease,
        } => {
            let hand = load_hand(hand)?;
            let cfg = target.config(!no_lease)?;
            let n = publish::replay(file.as_deref(), hand.as_ref(), &cfg)?;
            println!("{}", n.line());
            n.verdict(&cfg.robot)
        }
        Cmd::Scripted {
            task,
            seed,
            object_centre,
            hand,
            target,
        } => {
            use dexlink_operator_station::scripted::{ScriptedSource, Task};
            let task = Task::parse(&task).ok_or_else(|| {
                anyhow::anyhow!(
                    "unknown task {task:?}: in-grasp, gaiting, sliding, pivoting or sequence"
                )
            })?;
            let c = dexlink_common::Vec3::new(object_centre[0], object_centre[1], object_centre[2]);
            if !c.iter().all(|v| v.is_finite() && v.abs() <= 500.0) {
                anyhow::bail!("--object-centre must be three finite numbers within 500 mm");
            }
            let hand = load_hand(hand)?.unwrap_or_else(dexlink_common::HandModel::default_hand);
            let src = ScriptedSource::new(task, seed, c, hand);
            let cfg = target.config(true)?;
            let n = publish::scripted(src, &cfg)?;
            println!("{}", n.line());
            n.verdict(&cfg.robot)
        }
    }
}
