//! `netem`: the real stations (in one process, real Zenoh sessions and threads) through the
//! user-space link emulator of each named profile (`lan`, `wifi`, `cross-continent`,
//! `lossy`, `flaky`; this kernel has no `netem`), the bundled Fig. 5 recording replayed;
//! prints a table and writes its rows as JSON.
//!
//!     cargo run --release -p dexlink-system-tests --bin netem -- [--profile NAME]... [--json FILE]
//!
//! Each row: `profile`, `latency_p50_ms`, `latency_p99_ms` (capture → queued), `target_ms`
//! (the jitter buffer's median playout delay while LIVE), `live_fraction`,
//! `hold_fraction`, `safe_fraction` (of the ticks from the first LIVE one to the end of the
//! stream), `late_loss` (frames the buffer dropped as late, and frames lost, over frames
//! sent), `xg_penetration_max_mm`, `object_dropped`; `tracking_rms_mm` and
//! `fixed_delay_best_rms_mm` are `null` until the tracking measurement exists (issue 18),
//! and `latency_p99_ms` is `null` (printed `>10000`) where it reaches the end of the
//! station's latency histogram (10 s).

use dexlink_common::record::TickRecord;
use dexlink_common::rng::Rng;
use dexlink_common::wire::Staleness;
use dexlink_operator_station::publish::{self, PublishConfig};
use dexlink_robot_station::station::{self, Counters};
use dexlink_system_tests::{DelayProxy, Profile, free_port, mcap_ticks};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

fn run(p: &Profile, seed: u64) -> anyhow::Result<serde_json::Value> {
    let dir = tempfile::tempdir()?;
    let mcap = dir.path().join("netem.mcap");
    let port = free_port();
    let proxy = Arc::new(DelayProxy::with_profile(port, *p, seed)?);
    let robot = format!("hand-{}", p.name);
    let cfg = dexlink_system_tests::sim_station(&robot, port, &mcap, 60.0);
    let stop = Arc::new(AtomicBool::new(false));
    let stop_robot = stop.clone();
    let station =
        std::thread::spawn(move || station::run(cfg, stop_robot, Arc::new(Counters::default())));
    std::thread::sleep(Duration::from_millis(500));
    // partitions, if the profile has them, until the stream is over
    let partitions = p.partitions.map(|(lo, hi, every)| {
        let (stop, proxy) = (stop.clone(), proxy.clone());
        std::thread::spawn(move || {
            let mut rng = Rng::new(seed ^ 0x9e37);
            while !stop.load(Ordering::Acquire) {
                let wait = every * (0.5 + rng.uniform());
                let mut waited = 0.0;
                while waited < wait && !stop.load(Ordering::Acquire) {
                    std::thread::sleep(Duration::from_millis(50));
                    waited += 0.05;
                }
                if !stop.load(Ordering::Acquire) {
                    proxy.partition(Duration::from_secs_f64(lo + (hi - lo) * rng.uniform()));
                }
            }
        })
    });
    let op = PublishConfig::new(
        &robot,
        "operator-01",
        vec![format!("tcp/127.0.0.1:{}", proxy.port())],
        vec![],
        Some(1),
        true,
    )?;
    let sent = publish::replay(None, None, &op)?;
    std::thread::sleep(Duration::from_millis(1000));
    stop.store(true, Ordering::Release);
    if let Some(t) = partitions {
        let _ = t.join();
    }
    let s = station
        .join()
        .map_err(|_| anyhow::anyhow!("the station panicked"))??;
    let (ticks, _): (Vec<TickRecord>, _) = mcap_ticks(&mcap);
    let first = ticks
        .iter()
        .position(|t| t.staleness == Staleness::Live)
        .ok_or_else(|| anyhow::anyhow!("{}: never LIVE", p.name))?;
    let end_ns = ticks[first].time_ns + 15_300_000_000;
    let window: Vec<&TickRecord> = ticks[first..]
        .iter()
        .filter(|t| t.time_ns <= end_ns)
        .collect();
    let share = |st: Staleness| {
        window.iter().filter(|t| t.staleness == st).count() as f64 / window.len().max(1) as f64
    };
    let mut targets: Vec<f64> = window
        .iter()
        .filter(|t| t.staleness == Staleness::Live)
        .map(|t| t.buffer_target_ms)
        .collect();
    targets.sort_by(f64::total_cmp);
    let target = targets.get(targets.len() / 2).copied().unwrap_or(f64::NAN);
    let lost = sent.frames.saturating_sub(s.jitter.received);
    let late_loss = (s.jitter.late + lost) as f64 / sent.frames.max(1) as f64;
    Ok(serde_json::json!({
        "profile": p.name,
        "latency_p50_ms": s.latency_p50_us * 1e-3,
        // the station's latency histogram ends at 10 s: a p99 there is a floor, not a figure
        "latency_p99_ms": (s.latency_p99_us < 9_999_000.0).then_some(s.latency_p99_us * 1e-3),
        "target_ms": target,
        "live_fraction": share(Staleness::Live),
        "hold_fraction": share(Staleness::Hold),
        "safe_fraction": share(Staleness::Safe),
        "late_loss": late_loss,
        "tracking_rms_mm": null,
        "xg_penetration_max_mm": s.xg_penetration_max_mm,
        "object_dropped": s.object_dropped,
        "fixed_delay_best_rms_mm": null,
    }))
}

fn main() -> anyhow::Result<()> {
    let mut names = Vec::new();
    let mut json = None;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--profile" => names.push(
                args.next()
                    .ok_or_else(|| anyhow::anyhow!("--profile NAME"))?,
            ),
            "--json" => json = Some(args.next().ok_or_else(|| anyhow::anyhow!("--json FILE"))?),
            other => anyhow::bail!("unknown argument {other:?}: [--profile NAME]... [--json FILE]"),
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
        "{:<16} {:>8} {:>8} {:>8} {:>6} {:>6} {:>6} {:>9} {:>8} {:>7}",
        "profile",
        "p50 ms",
        "p99 ms",
        "target",
        "live",
        "hold",
        "safe",
        "late+lost",
        "P(x_g)",
        "dropped"
    );
    for (k, p) in profiles.iter().enumerate() {
        let r = run(p, 17 + k as u64)?;
        let f = |key: &str| r[key].as_f64().unwrap_or(f64::NAN);
        let p99 = r["latency_p99_ms"]
            .as_f64()
            .map_or(">10000".to_string(), |v| format!("{v:.1}"));
        println!(
            "{:<16} {:>8.1} {:>8} {:>8.1} {:>6.3} {:>6.3} {:>6.3} {:>9.4} {:>8.2} {:>7}",
            p.name,
            f("latency_p50_ms"),
            p99,
            f("target_ms"),
            f("live_fraction"),
            f("hold_fraction"),
            f("safe_fraction"),
            f("late_loss"),
            f("xg_penetration_max_mm"),
            r["object_dropped"]
        );
        rows.push(r);
    }
    if let Some(path) = json {
        std::fs::write(&path, serde_json::to_string_pretty(&rows)?)?;
    }
    Ok(())
}
