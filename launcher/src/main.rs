//! `dexlink`: the launcher, on a floor above both stations.
//!
//! - `dexlink demo`: the real `robot-station` and the real `operator-station` as two
//!   processes talking over Zenoh on this machine (the simulated hand, the bundled Fig. 5
//!   recording), then the run's figures. Run through `cargo run`, it first builds both
//!   station binaries (`cargo build` of the same profile), so the one command builds what it
//!   runs; otherwise it takes them from beside its own executable.
//! - `dexlink bench`: the station's latency, loop-timing and jitter figures in one run.

mod bench;
mod demo;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use std::path::PathBuf;

#[derive(Parser, Debug)]
#[command(
    name = "dexlink",
    version,
    about = "dexlink launcher: the two-station demo and the station benchmarks"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// The one-command demo: a robot station with the simulated hand and an operator station
    /// replaying the bundled Fig. 5 recording, two processes talking over Zenoh here.
    Demo(demo::DemoArgs),
    /// Measure the station: publish→queue latency against raw Zenoh, loop timing against a
    /// bare loop, and the jitter buffer against latest-value-wins. Prints the figures.
    Bench {
        #[arg(long)]
        json: Option<PathBuf>,
        /// Frames for the latency figure (100 Hz).
        #[arg(long, default_value_t = 2000)]
        frames: usize,
        /// Seconds of loop timing.
        #[arg(long, default_value_t = 60.0, value_parser = dexlink_link::cli::seconds)]
        loop_seconds: f64,
    },
}

fn main() -> Result<()> {
    // the bench runs a station in this process: its events and Zenoh's warnings on stderr
    dexlink_link::init_logging();
    match Cli::parse().cmd {
        Cmd::Demo(a) => demo::run(a),
        Cmd::Bench {
            json,
            frames,
            loop_seconds,
        } => {
            let r = bench::run(frames, loop_seconds)?;
            bench::print(&r);
            if let Some(p) = json {
                std::fs::write(&p, serde_json::to_vec_pretty(&r)?)
                    .with_context(|| format!("writing {}", p.display()))?;
            }
            Ok(())
        }
    }
}
