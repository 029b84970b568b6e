//! The station's loop against the platform, measured in one run: the live station
//! (simulated hand on its thread, recorder on, no operator) for some seconds, then, for as
//! long, a bare absolute-time sleep loop at the same period on a thread with the same
//! priority and CPU. What the bare loop misses is the machine's; what the station misses
//! beyond it is the station's. `dexlink bench` and `lab perf` print it.

use super::{Counters, StationConfig, run};
use crate::settings::StationSettings;
use anyhow::{Result, anyhow};
use dexlink_common::{HandModel, RobotId};
use dexlink_link::SessionConfig;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

/// The two loops' figures, µs and counts.
#[derive(Clone, Debug, serde::Serialize)]
pub struct LoopTiming {
    pub seconds: f64,
    pub station: super::RunSummary,
    pub platform_period_error_p50_us: f64,
    pub platform_period_error_p99_us: f64,
    pub platform_period_error_p999_us: f64,
    pub platform_period_error_max_us: f64,
    pub platform_missed_deadlines: u64,
    /// What the threads got from the OS (SCHED_FIFO, pinning).
    pub realtime: String,
}

impl LoopTiming {
    /// p99 period error, station over platform (goal: at most 1.2).
    pub fn p99_ratio(&self) -> f64 {
        self.station.loop_period_error_p99_us / self.platform_period_error_p99_us.max(1e-9)
    }
}

/// The `q` quantile of `v` (sorted in place); 0 when empty.
pub fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    if v.is_empty() {
        0.0
    } else {
        v[((v.len() - 1) as f64 * q).round() as usize]
    }
}

/// Run the station for `seconds`, then the bare loop for as long.
pub fn measure(seconds: f64) -> Result<LoopTiming> {
    let tmp = std::env::temp_dir().join(format!("dexlink-loop-{}.mcap", std::process::id()));
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let cfg = StationConfig {
        live: None,
        robot: RobotId::new("bench-loop")?,
        link: SessionConfig::endpoints(vec![format!("tcp/127.0.0.1:{port}")], vec![]),
        object: crate::sim::ObjectSpec::load("screwdriver")?,
        record: Some(tmp.clone()),
        settings: StationSettings::default(),
        hand: HandModel::default_hand(),
        duration_s: Some(seconds),
        realtime: true,
    };
    let station = run(
        cfg,
        Arc::new(AtomicBool::new(false)),
        Arc::new(Counters::default()),
    );
    let _ = std::fs::remove_file(&tmp);
    let station = station?;
    let (line, mut bare) = std::thread::spawn(move || {
        let rt = crate::realtime::apply(80, None);
        (
            rt.line,
            crate::realtime::bare_loop_lateness_us(super::threads::PERIOD_NS, seconds),
        )
    })
    .join()
    .map_err(|_| anyhow!("platform loop thread panicked"))?;
    let missed = bare
        .iter()
        .filter(|e| **e > super::threads::PERIOD_NS as f64 * 1e-3)
        .count() as u64;
    let max = bare.iter().copied().fold(0.0, f64::max);
    Ok(LoopTiming {
        seconds,
        station,
        platform_period_error_p50_us: quantile(&mut bare, 0.5),
        platform_period_error_p99_us: quantile(&mut bare, 0.99),
        platform_period_error_p999_us: quantile(&mut bare, 0.999),
        platform_period_error_max_us: max,
        platform_missed_deadlines: missed,
        realtime: line,
    })
}
