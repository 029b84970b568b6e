//! `robot-station`: the robot side of dexlink.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use dexlink_common::HandModel;
use dexlink_robot_station::control::ControlConfig;

#[derive(Parser, Debug)]
#[command(name = "robot-station", version, about = "dexlink robot station")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// Load and check a hand description and a control config; print what they hold.
    Check {
        /// Hand description TOML (default: the bundled human-size hand).
        #[arg(long)]
        hand: Option<std::path::PathBuf>,
        /// Control config TOML (default: built-in defaults, as in config/control.toml).
        #[arg(long)]
        config: Option<std::path::PathBuf>,
    },
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    match cli.cmd {
        Cmd::Check { hand, config } => {
            let hand = match hand {
                Some(p) => {
                    let text = std::fs::read_to_string(&p)
                        .with_context(|| format!("reading {}", p.display()))?;
                    HandModel::from_toml(&text).with_context(|| format!("in {}", p.display()))?
                }
                None => HandModel::default_hand(),
            };
            let cfg = match config {
                Some(p) => {
                    let text = std::fs::read_to_string(&p)
                        .with_context(|| format!("reading {}", p.display()))?;
                    ControlConfig::from_toml(&text)
                        .with_context(|| format!("in {}", p.display()))?
                }
                None => ControlConfig::default(),
            };
            println!("hand {:?}: {} fingers", hand.name, hand.n_fingers());
            for f in hand.fingers() {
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
            println!("control: {:?}", cfg);
            Ok(())
        }
    }
}
