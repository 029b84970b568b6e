//! `netem`: the real stations (in one process, real Zenoh sessions and threads) through the
//! user-space link emulator of each named profile (`lan`, `wifi`, `cross-continent`,
//! `lossy`, `flaky`; this kernel has no `netem`), the bundled Fig. 5 recording replayed;
//! prints a table and writes its rows as JSON.
//!
//! ```text
//! cargo run --release -p dexlink-system-tests --bin netem -- [--profile NAME]... \
//!     [--via routers|peer|peer-udp] [--seed N] [--settings STATION_TOML] [--json FILE]
//! ```
//!
//! Seeds: the table's figures are from the default seeds 17.. (one per profile, in order);
//! settings were explored on seeds 1000.. only (see `lab/FINDINGS.md`).
//!
//! `--via routers` (the default): operator → site B's router → the emulated link → site
//! A's router → robot, with the files of `deploy/` (`dexlink-router`, or the `zenohd` that `ZENOHD` names); `--via peer`:
//! operator → the emulated link → robot; `--via peer-udp`: the same with the command stream
//! on a second, UDP, link (best effort; the rest stays on TCP). The rows' keys are those of
//! [`dexlink_system_tests::netem`].

use dexlink_robot_station::settings::StationSettings;
use dexlink_system_tests::Profile;
use dexlink_system_tests::netem::{Via, run};

fn main() -> anyhow::Result<()> {
    let mut names = Vec::new();
    let mut json = None;
    let mut seed = 17;
    let mut via = Via::Routers;
    let mut settings = StationSettings::default();
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--profile" => names.push(
                args.next()
                    .ok_or_else(|| anyhow::anyhow!("--profile NAME"))?,
            ),
            "--json" => json = Some(args.next().ok_or_else(|| anyhow::anyhow!("--json FILE"))?),
            "--seed" => {
                seed = args
                    .next()
                    .and_then(|v| v.parse().ok())
                    .ok_or_else(|| anyhow::anyhow!("--seed N"))?
            }
            "--via" => {
                via = match args.next().as_deref() {
                    Some("routers") => Via::Routers,
                    Some("peer") => Via::Peer,
                    Some("peer-udp") => Via::PeerUdp,
                    _ => anyhow::bail!("--via routers|peer|peer-udp"),
                }
            }
            "--settings" => {
                let path = args
                    .next()
                    .ok_or_else(|| anyhow::anyhow!("--settings FILE"))?;
                settings = StationSettings::load(Some(std::path::Path::new(&path)))?.settings;
            }
            other => anyhow::bail!(
                "unknown argument {other:?}: [--profile NAME]... [--via routers|peer|peer-udp] [--seed N] [--settings FILE] [--json FILE]"
            ),
        }
    }
    let profiles: Vec<Profile> = if names.is_empty() {
        Profile::all()
    } else {
        names
            .iter()
            .map(|n| {
                Profile::named(n).ok_or_else(|| {
                    anyhow::anyhow!(
                        "unknown profile {n:?}: lan, wifi, cross-continent, lossy, flaky"
                    )
                })
            })
            .collect::<anyhow::Result<_>>()?
    };
    let mut rows = Vec::new();
    println!(
        "{:<16} {:>8} {:>8} {:>8} {:>6} {:>6} {:>6} {:>9} {:>8} {:>7} {:>8} {:>8} {:>5} {:>6}",
        "profile",
        "p50 ms",
        "p99 ms",
        "target",
        "live",
        "hold",
        "safe",
        "late+lost",
        "P(x_g)",
        "dropped",
        "track mm",
        "fixed mm",
        "at ms",
        "replay"
    );
    for (k, p) in profiles.iter().enumerate() {
        let r = run(p, seed + k as u64, &settings, via)?;
        let f = |key: &str| r[key].as_f64().unwrap_or(f64::NAN);
        let p99 = r["latency_p99_ms"]
            .as_f64()
            .map_or(">10000".to_string(), |v| format!("{v:.1}"));
        println!(
            "{:<16} {:>8.1} {:>8} {:>8.1} {:>6.3} {:>6.3} {:>6.3} {:>9.4} {:>8.2} {:>7} {:>8.3} {:>8.3} {:>5} {:>6.3}",
            p.name,
            f("latency_p50_ms"),
            p99,
            f("target_ms"),
            f("live_fraction"),
            f("hold_fraction"),
            f("safe_fraction"),
            f("late_loss"),
            f("xg_penetration_max_mm"),
            r["object_dropped"],
            f("tracking_rms_mm"),
            f("fixed_delay_best_rms_mm"),
            f("fixed_delay_best_ms"),
            f("replay_check_mm"),
        );
        rows.push(r);
    }
    if let Some(path) = json {
        std::fs::write(&path, serde_json::to_string_pretty(&rows)?)?;
    }
    Ok(())
}
