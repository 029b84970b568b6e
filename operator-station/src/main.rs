//! `operator-station`: the operator side of dexlink.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use dexlink_common::{OperatorId, RobotId};
use dexlink_operator_station::publish::{PublishConfig, run};
use dexlink_operator_station::source::CsvReplay;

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
    /// Replay a recorded glove stream (CSV of fingertip positions, see the README) to a robot.
    Replay {
        /// CSV recording; default: the bundled Fig. 5 sequence.
        #[arg(long)]
        file: Option<std::path::PathBuf>,
        #[arg(long, default_value = "hand-01")]
        robot: String,
        #[arg(long, default_value = "operator-01")]
        operator: String,
        /// Zenoh endpoint of the robot station or a router, e.g. tcp/127.0.0.1:7447 (repeatable).
        #[arg(long)]
        connect: Vec<String>,
        /// Endpoint to listen on as well (repeatable).
        #[arg(long)]
        listen: Vec<String>,
        /// Session epoch (default: from the clock, so a restart is a new epoch).
        #[arg(long)]
        epoch: Option<u32>,
    },
}

fn main() -> Result<()> {
    match Cli::parse().cmd {
        Cmd::Replay {
            file,
            robot,
            operator,
            connect,
            listen,
            epoch,
        } => {
            let text = match &file {
                Some(p) => std::fs::read_to_string(p)
                    .with_context(|| format!("reading {}", p.display()))?,
                None => dexlink_operator_station::BUNDLED_RECORDING.to_string(),
            };
            let mut src = CsvReplay::parse(&text).context("parsing the recording")?;
            let cfg = PublishConfig {
                robot: RobotId::new(robot)?,
                operator: OperatorId::new(operator)?,
                connect,
                listen,
                epoch: epoch.unwrap_or(
                    (dexlink_operator_station::publish::wall_ns() / 1_000_000_000) as u32,
                ),
                warmup_s: 0.5,
            };
            eprintln!(
                "replaying {} frames ({:.1} s) to {}",
                src.len(),
                src.duration_s(),
                cfg.robot
            );
            let n = run(&cfg, &mut src)?;
            println!("frames_sent {n}");
            Ok(())
        }
    }
}
