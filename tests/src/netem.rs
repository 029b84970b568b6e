//! One run of the Fig. 5 sequence between the real stations over an emulated link, and its
//! row of figures (what the `netem` binary prints for every profile, and the across-sites
//! tests check in short): the robot station and the operator station in this process
//! (real Zenoh sessions and threads), through both sites' routers with the emulated link
//! between them ([`Via::Routers`]) or peer to peer through it ([`Via::Peer`]).
//!
//! Each row: `profile`, `latency_p50_ms`, `latency_p99_ms` (capture → queued), `target_ms`
//! (the jitter buffer's median playout delay while LIVE), `live_fraction`,
//! `hold_fraction`, `safe_fraction` (of the ticks from the first LIVE one to the end of the
//! stream), `late_loss` (frames the buffer dropped as late, and frames lost, over frames
//! sent), `xg_penetration_max_mm` (thumb and middle while grasping, over the same ticks),
//! `xg_penetration_max_after_mm` (the ticks after them: the operator gone, the grasp held on
//! the frozen command), `object_dropped`, `tracking_rms_mm` (the played command
//! against the operator's stream delayed by the fastest frame and one frame interval) and
//! `fixed_delay_best_rms_mm` with `fixed_delay_best_ms` (dexlink's playout replayed on the
//! same arrivals with a fixed delay, at the delay best in hindsight), both defined in
//! [`crate::tracking`], and `replay_check_mm` (the replay with the station's own settings
//! against what it played); `latency_p99_ms` is `null` where it reaches the end of the
//! station's latency histogram (10 s).

use crate::sites::Sites;
use crate::tracking::{self, Arrived, Sample};
use crate::{DelayProxy, Profile, free_port, mcap_ticks, mcap_topic};
use dexlink_common::record::TickRecord;
use dexlink_common::rng::Rng;
use dexlink_common::wire::Staleness;
use dexlink_common::{FingerId, MAX_FINGERS, Vec3};
use dexlink_link::SessionConfig;
use dexlink_operator_station::publish::{self, PublishConfig};
use dexlink_robot_station::jitter::Frame;
use dexlink_robot_station::settings::StationSettings;
use dexlink_robot_station::station::{self, Counters};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// A UDP port on 127.0.0.1 that was free a moment ago.
fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .expect("bind a loopback UDP port")
}

/// Where the operator reaches the robot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Via {
    /// Operator → router (site B) → emulated link → router (site A) → robot: the files of
    /// `deploy/`, real routers ([`crate::sites::router_bin`]), TLS between the routers.
    Routers,
    /// Operator → emulated link → robot, peer to peer.
    Peer,
    /// [`Via::Peer`] with a second link for the command stream: UDP through
    /// [`crate::udp::UdpProxy`] (the same profile's delay and jitter; loss as missing
    /// datagrams, duplicated 0.1 %), best effort, while the lease, the clock exchange and
    /// the state stay on the TCP link (Zenoh's reliability-selected links, `max_links` 2;
    /// needs this crate's `udp` feature).
    PeerUdp,
}

/// The emulated links a run partitions.
enum Links {
    Tcp(Arc<DelayProxy>),
    Both(Arc<DelayProxy>, Arc<crate::udp::UdpProxy>),
}

impl Links {
    fn partition(&self, d: Duration) {
        match self {
            Links::Tcp(t) => t.partition(d),
            Links::Both(t, u) => {
                t.partition(d);
                u.partition(d);
            }
        }
    }
}

#[allow(clippy::too_many_lines)] // one emulated run, set-up to figures; to split
pub fn run(
    p: &Profile,
    seed: u64,
    settings: &StationSettings,
    via: Via,
) -> anyhow::Result<serde_json::Value> {
    let dir = tempfile::tempdir()?;
    let mcap = dir.path().join("netem.mcap");
    let (robot, operator) = match via {
        Via::Routers => ("hand-01".to_string(), "alice"),
        Via::Peer | Via::PeerUdp => (format!("hand-{}", p.name), "operator-01"),
    };
    let mut cfg = crate::sim_station(&robot, 0, &mcap, 60.0);
    cfg.settings = settings.clone();
    let mut op = PublishConfig::new(&robot, operator, vec![], vec![], Some(1), true)?;
    let (link, _sites) = match via {
        Via::Peer => {
            let port = free_port();
            let proxy = Arc::new(DelayProxy::with_profile(port, *p, seed)?);
            cfg.link = SessionConfig::endpoints(vec![format!("tcp/127.0.0.1:{port}")], vec![]);
            op.session =
                SessionConfig::endpoints(vec![], vec![format!("tcp/127.0.0.1:{}", proxy.port())]);
            (Links::Tcp(proxy), None)
        }
        Via::PeerUdp => {
            anyhow::ensure!(
                cfg!(feature = "udp"),
                "--via peer-udp needs Zenoh's UDP link: build with `--features udp`"
            );
            let (port, udp_port) = (free_port(), free_udp_port());
            let tcp = Arc::new(DelayProxy::with_profile(port, *p, seed)?);
            let udp = Arc::new(crate::udp::UdpProxy::with_profile(
                udp_port,
                *p,
                0.001,
                seed ^ 0x5a5a,
            )?);
            let two_links = dir.path().join("two-links.json5");
            std::fs::write(
                &two_links,
                "{ listen: { endpoints: [] }, scouting: { multicast: { enabled: false } }, transport: { unicast: { max_links: 2 } } }",
            )?;
            cfg.link = SessionConfig {
                file: Some(two_links.clone()),
                listen: vec![
                    format!("tcp/127.0.0.1:{port}"),
                    format!("udp/127.0.0.1:{udp_port}"),
                ],
                ..Default::default()
            };
            op.best_effort = true;
            op.session = SessionConfig {
                file: Some(two_links),
                connect: vec![
                    format!("tcp/127.0.0.1:{}?rel=1", tcp.port()),
                    format!("udp/127.0.0.1:{}?rel=0", udp.port()),
                ],
                ..Default::default()
            };
            (Links::Both(tcp, udp), None)
        }
        Via::Routers => {
            let sites = Sites::with_link(dir.path(), Some((*p, seed)));
            let file = |f: &str| SessionConfig {
                file: Some(sites.s.join(f)),
                ..Default::default()
            };
            cfg.link = SessionConfig {
                connect: vec![sites.a_ep.clone()],
                ..file("site-a/robot.json5")
            };
            op.session = SessionConfig {
                connect: vec![sites.b_ep.clone()],
                ..file("site-b/alice.json5")
            };
            let link = sites.link.clone().expect("the emulated link");
            (Links::Tcp(link), Some(sites))
        }
    };
    let stop = Arc::new(AtomicBool::new(false));
    let stop_robot = stop.clone();
    let station =
        std::thread::spawn(move || station::run(cfg, stop_robot, Arc::new(Counters::default())));
    if let Some(sites) = &_sites {
        sites.wait_for_robot();
    } else {
        std::thread::sleep(Duration::from_millis(500));
    }
    // partitions, if the profile has them, until the stream is over
    let link = Arc::new(link);
    let partitions = p.partitions.map(|(lo, hi, every)| {
        let (stop, link) = (stop.clone(), link.clone());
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
                    link.partition(Duration::from_secs_f64(lo + (hi - lo) * rng.uniform()));
                }
            }
        })
    });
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
    let end = first + window.len();
    let t = tracking_figures(&mcap, &ticks, (first, end), settings)?;
    // P(x_g) over the stream's window, as every other figure of the row; after it the
    // operator has gone and the grasp is held on the frozen command, reported apart
    let xg_max = |recs: &[TickRecord]| -> Option<f64> {
        recs.iter()
            .flat_map(|r| {
                [FingerId::THUMB, FingerId::MIDDLE]
                    .into_iter()
                    .filter(|f| r.grasping[*f])
                    .map(|f| r.p_xg[f])
            })
            .max_by(f64::total_cmp)
    };
    let (xg_window, xg_after) = (xg_max(&ticks[first..end]), xg_max(&ticks[end..]));
    // what went over the UDP link, where there is one
    let udp = match &*link {
        Links::Both(_, u) => Some((
            u.counts.forwarded.load(Ordering::Relaxed),
            u.counts.lost.load(Ordering::Relaxed),
        )),
        Links::Tcp(_) => None,
    };
    if let Some(keep) = std::env::var_os("DEXLINK_NETEM_KEEP") {
        // the run's recording, for a closer look (`DEXLINK_NETEM_KEEP=DIR`)
        let to = std::path::Path::new(&keep).join(format!("{}-{seed}.mcap", p.name));
        std::fs::copy(&mcap, &to)?;
    }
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
        "xg_penetration_max_mm": xg_window,
        "xg_penetration_max_after_mm": xg_after,
        "object_dropped": s.object_dropped,
        "fixed_delay_best_rms_mm": t.fixed_best_rms,
        "fixed_delay_best_ms": t.fixed_best_ms,
        "replay_check_mm": t.replay_mm,
        "frames_sent": sent.frames,
        "frames_received": s.frames_received,
        "refused": s.refused,
        "jitter": s.jitter,
        "udp_datagrams": udp.map(|u| u.0),
        "udp_lost": udp.map(|u| u.1),
    }))
}

/// Every frame the operator station sent (the bundled recording it replays, frame `k`
/// with sequence number `k`), by capture time: `anchor` is one accepted frame's (sequence
/// number, capture time), which places the recording on the operator's clock.
fn sent_frames(anchor: (u64, u64)) -> anyhow::Result<Vec<Sample>> {
    use dexlink_operator_station::source::{CsvReplay, GloveSource};
    let hand = dexlink_common::HandModel::default_hand();
    let mut src = CsvReplay::load(
        dexlink_operator_station::BUNDLED_RECORDING.as_bytes(),
        &hand,
    )?;
    let mut frames = Vec::new();
    while let Some(f) = src.next_frame() {
        frames.push(f);
    }
    let at = frames
        .get(anchor.0 as usize)
        .ok_or_else(|| anyhow::anyhow!("no frame {} in the recording", anchor.0))?;
    let start = anchor.1 as f64 - at.t_s * 1e9;
    Ok(frames
        .iter()
        .map(|f| Sample {
            capture_ns: (start + f.t_s * 1e9) as u64,
            arrival_ns: 0,
            pos: (0..f.n)
                .map(|i| [f.pos[i][0], f.pos[i][1], f.pos[i][2]])
                .collect(),
        })
        .collect())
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
    settings: &StationSettings,
) -> anyhow::Result<Tracking> {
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
            n: v["position_mm"]
                .as_array()
                .map_or(0, Vec::len)
                .min(MAX_FINGERS),
            pos: [Vec3::zeros(); MAX_FINGERS],
            valid: [false; MAX_FINGERS],
        };
        for i in 0..frame.n {
            let p = &v["position_mm"][i];
            frame.pos[i] = Vec3::from(["x", "y", "z"].map(|k| p[k].as_f64().unwrap_or(f64::NAN)));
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
    let sent = sent_frames((arrivals[0].frame.seq, arrivals[0].frame.capture_ns))?;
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
