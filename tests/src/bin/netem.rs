//! `netem`: the real stations (in one process, real Zenoh sessions and threads) through the
//! user-space link emulator of each named profile (`lan`, `wifi`, `cross-continent`,
//! `lossy`, `flaky`; this kernel has no `netem`), the bundled Fig. 5 recording replayed;
//! prints a table and writes its rows as JSON.
//!
//!     cargo run --release -p dexlink-system-tests --bin netem -- [--profile NAME]... \
//!         [--seed N] [--settings STATION_TOML] [--json FILE]
//!
//! Seeds: the table's figures are from the default seeds 17.. (one per profile, in order);
//! settings were explored on seeds 1000.. only (see `lab/FINDINGS.md`).
//!
//! Each row: `profile`, `latency_p50_ms`, `latency_p99_ms` (capture → queued), `target_ms`
//! (the jitter buffer's median playout delay while LIVE), `live_fraction`,
//! `hold_fraction`, `safe_fraction` (of the ticks from the first LIVE one to the end of the
//! stream), `late_loss` (frames the buffer dropped as late, and frames lost, over frames
//! sent), `xg_penetration_max_mm`, `object_dropped`, `tracking_rms_mm` (the played command
//! against the operator's stream delayed by the fastest frame and one frame interval, over
//! the same ticks) and `fixed_delay_best_rms_mm` with `fixed_delay_best_ms` (a fixed-delay
//! interpolating buffer on the same arrivals at the delay best in hindsight; both defined in
//! [`dexlink_system_tests::tracking`]); `latency_p99_ms` is `null` (printed `>10000`) where
//! it reaches the end of the station's latency histogram (10 s).
//!
//! The operator's stream (the reference) is what a tap session saw of the operator's frames
//! (the operator station connects to it directly, beside the emulated link); the arrivals are the station's own
//! record of the frames it accepted (`/dexlink/frames`).

use dexlink_common::record::TickRecord;
use dexlink_common::rng::Rng;
use dexlink_common::wire::Staleness;
use dexlink_common::{MAX_FINGERS, Vec3};
use dexlink_operator_station::publish::{self, PublishConfig};
use dexlink_robot_station::jitter::Frame;
use dexlink_robot_station::settings::StationSettings;
use dexlink_robot_station::station::{self, Counters};
use dexlink_system_tests::tracking::{self, Arrived, Sample};
use dexlink_system_tests::{DelayProxy, Profile, free_port, mcap_ticks, mcap_topic};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use zenoh::Wait;

fn run(p: &Profile, seed: u64, settings: &StationSettings) -> anyhow::Result<serde_json::Value> {
    let dir = tempfile::tempdir()?;
    let mcap = dir.path().join("netem.mcap");
    let port = free_port();
    let proxy = Arc::new(DelayProxy::with_profile(port, *p, seed)?);
    let robot = format!("hand-{}", p.name);
    let mut cfg = dexlink_system_tests::sim_station(&robot, port, &mcap, 60.0);
    cfg.settings = settings.clone();
    let stop = Arc::new(AtomicBool::new(false));
    let stop_robot = stop.clone();
    let station =
        std::thread::spawn(move || station::run(cfg, stop_robot, Arc::new(Counters::default())));
    std::thread::sleep(Duration::from_millis(500));
    let tap_port = free_port();
    let (tap, sent_frames) = tap(&robot, tap_port)?;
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
        // the station through the link; the tap directly
        vec![
            format!("tcp/127.0.0.1:{}", proxy.port()),
            format!("tcp/127.0.0.1:{tap_port}"),
        ],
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
    drop(tap);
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
    let end = first + window.len();
    let t = tracking_figures(&mcap, &ticks, (first, end), sent_frames, settings)?;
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
        "tracking_rms_mm": t.rms,
        "xg_penetration_max_mm": s.xg_penetration_max_mm,
        "object_dropped": s.object_dropped,
        "fixed_delay_best_rms_mm": t.fixed_best_rms,
        "fixed_delay_best_ms": t.fixed_best_ms,
        "replay_check_mm": t.replay_mm,
    }))
}

/// Every frame the operator sent, by capture time, as a session beside the station (the
/// operator station connects to it directly, not through the link) saw them.
type Tapped = Arc<std::sync::Mutex<Vec<Sample>>>;

/// The tap: its session (closed when dropped) and subscriber.
type Tap = (zenoh::Session, zenoh::pubsub::Subscriber<()>);

fn tap(robot: &str, port: u16) -> anyhow::Result<(Tap, Tapped)> {
    let cfg = dexlink_link::SessionConfig::endpoints(vec![format!("tcp/127.0.0.1:{port}")], vec![]);
    let session = cfg.open()?;
    let seen: Tapped = Default::default();
    let out = seen.clone();
    let key = dexlink_common::RobotId::new(robot)?.cmds_fingertips();
    let sub = session
        .declare_subscriber(key)
        .callback(move |sample| {
            if let Ok(dexlink_common::wire::Message::Fingertips(c)) =
                dexlink_common::decode(&sample.payload().to_bytes())
            {
                let pos = c.fingers.iter().map(|f| f.position_mm).collect();
                out.lock().unwrap_or_else(|p| p.into_inner()).push(Sample {
                    capture_ns: c.capture_time_ns,
                    arrival_ns: dexlink_link::wall_ns(),
                    pos,
                });
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("tap: {e}"))?;
    Ok(((session, sub), seen))
}

/// The tracking figures of one run, mm and ms.
struct Tracking {
    rms: f64,
    fixed_best_rms: f64,
    fixed_best_ms: f64,
    /// dexlink's playout replayed offline with the station's settings against what the
    /// station played: how faithful the replay the baseline rests on is, mm RMS.
    replay_mm: f64,
}

/// The tracking figures over the ticks from `first` (the first LIVE one) to `end`.
fn tracking_figures(
    mcap: &std::path::Path,
    ticks: &[TickRecord],
    (first, end): (usize, usize),
    sent: Tapped,
    settings: &StationSettings,
) -> anyhow::Result<Tracking> {
    let mut sent = std::mem::take(&mut *sent.lock().unwrap_or_else(|p| p.into_inner()));
    sent.sort_by_key(|f| f.capture_ns);
    sent.dedup_by_key(|f| f.capture_ns);
    anyhow::ensure!(!sent.is_empty(), "the tap saw no frame");
    // arrivals as the station recorded them: on its clock for the replay, on the wall
    // clock (the operator's, here) for the fastest frame
    let mut arrivals = Vec::new();
    let mut fastest = f64::INFINITY;
    let mut wall_minus_station = None;
    for v in mcap_topic(mcap, "/dexlink/frames") {
        let g = |k: &str| v[k].as_u64().unwrap_or(0);
        let mut frame = Frame {
            epoch: g("epoch") as u32,
            seq: g("seq"),
            capture_ns: g("capture_ns"),
            n: (g("n") as usize).min(MAX_FINGERS),
            pos: [Vec3::zeros(); MAX_FINGERS],
            valid: [false; MAX_FINGERS],
        };
        for i in 0..frame.n {
            frame.pos[i] = Vec3::from(std::array::from_fn(|k| {
                v["position_mm"][i][k].as_f64().unwrap_or(f64::NAN)
            }));
            frame.valid[i] = v["valid"][i].as_bool().unwrap_or(false);
        }
        fastest = fastest.min(g("arrival_wall_ns") as f64 - frame.capture_ns as f64);
        wall_minus_station.get_or_insert(g("arrival_wall_ns") as i128 - g("arrival_ns") as i128);
        arrivals.push(Arrived {
            arrival_ns: g("arrival_ns"),
            frame,
        });
    }
    let offset = wall_minus_station.ok_or_else(|| anyhow::anyhow!("no frame recorded"))?;
    let lag = fastest + tracking::frame_interval_ns(&sent);
    let wall = |t: u64| (t as i128 + offset).max(0) as u64;
    let times: Vec<u64> = ticks.iter().map(|t| t.time_ns).collect();
    let as_played = |x: &dexlink_common::FingerMap<[f64; 3]>| x.as_slice().to_vec();
    let recorded: tracking::Played = ticks
        .iter()
        .map(|t| (wall(t.time_ns), as_played(&t.x_o_played)))
        .collect();
    let start = tracking::settled(
        &recorded,
        &sent,
        lag,
        first,
        settings.staleness.blend_mm_per_tick,
    );
    anyhow::ensure!(
        start < end,
        "the played command never settled onto the stream"
    );
    let rest = ticks[0].x_o_played.as_slice().to_vec();
    let rearmed = |k: usize| ticks[k].staleness != Staleness::Safe;
    let replay = |jitter| -> tracking::Played {
        let cfgs = (jitter, settings.staleness, settings.motion);
        tracking::replay_playout(&arrivals, &times, &rest, cfgs, rearmed)
            .into_iter()
            .zip(&times)
            .map(|((_, x), t)| (wall(*t), x))
            .collect()
    };
    let rms = tracking::tracking_rms(&recorded[start..end], &sent, lag);
    let mine = replay(settings.jitter);
    let replay_mm = {
        let (mut s, mut k) = (0.0, 0usize);
        for (a, b) in mine[start..end].iter().zip(&recorded[start..end]) {
            for (p, q) in a.1.iter().zip(&b.1) {
                s += (0..3).map(|j| (p[j] - q[j]).powi(2)).sum::<f64>();
                k += 1;
            }
        }
        (s / k.max(1) as f64).sqrt()
    };
    let (fixed_best_ms, fixed_best_rms) = (5..=150)
        .map(|k| 2.0 * k as f64)
        .map(|ms| {
            let x = replay(tracking::fixed(ms, settings.jitter));
            (ms, tracking::tracking_rms(&x[start..end], &sent, lag))
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap_or((f64::NAN, f64::NAN));
    Ok(Tracking {
        rms,
        fixed_best_rms,
        fixed_best_ms,
        replay_mm,
    })
}
fn main() -> anyhow::Result<()> {
    let mut names = Vec::new();
    let mut json = None;
    let mut seed = 17;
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
            "--settings" => {
                let path = args
                    .next()
                    .ok_or_else(|| anyhow::anyhow!("--settings FILE"))?;
                settings = StationSettings::load(Some(std::path::Path::new(&path)))?.settings;
            }
            other => anyhow::bail!(
                "unknown argument {other:?}: [--profile NAME]... [--seed N] [--settings FILE] [--json FILE]"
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
        let r = run(p, seed + k as u64, &settings)?;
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
