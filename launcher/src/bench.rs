//! `dexlink bench`: the station's three figures, measured in one run.
//!
//! 1. **Latency**: operator publish → frame decoded, validated and queued for the control
//!    loop, against a raw Zenoh publisher/subscriber pair with the same session config
//!    (peer, TCP on loopback, scouting off) and a payload of the same size, both paced at
//!    100 Hz and interleaved in the same run. Ratio of dexlink to raw at p50 and p99.
//! 2. **Loop timing**: the station's control thread (simulated hand, recorder on, no
//!    operator) for `loop_seconds`: wake-up lateness p50/p99/p99.9 and missed deadlines.
//!    Beside it, for the same time, a bare absolute-time sleep loop at the same period on a
//!    thread with the same priority and CPU (`platform_*`): what the machine alone gives a
//!    periodic thread. Misses in both are the platform's, not the station's.
//! 3. **Jitter**: the bundled recording sent through a synthetic 40 ± 15 ms jitter channel
//!    with 2 % loss; RMS error of the played-out stream against the original trajectory,
//!    for the jitter buffer and for "latest value wins" (each at its own best constant
//!    delay), and their ratio.

use anyhow::Result;
use dexlink_common::wire::{FingertipCommand, FingertipTarget, Message};
use dexlink_common::{FingerId, HandModel, MAX_FINGERS, OperatorId, RobotId, Vec3, decode, encode};
use dexlink_link::{SessionConfig, wall_ns};
use dexlink_operator_station::source::{CsvReplay, GloveSource};
use dexlink_robot_station::jitter::{Frame, JitterBuffer, JitterConfig, PlayoutKind};
use dexlink_robot_station::station::loop_timing::quantile as pct;
use dexlink_robot_station::station::validate_frame;
use serde::Serialize;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

#[derive(Debug, Clone, Serialize)]
pub struct BenchReport {
    pub frames: usize,
    pub raw_p50_us: f64,
    pub raw_p99_us: f64,
    pub dexlink_p50_us: f64,
    pub dexlink_p99_us: f64,
    pub latency_ratio_p50: f64,
    pub latency_ratio_p99: f64,
    pub loop_seconds: f64,
    pub loop_period_error_p50_us: f64,
    pub loop_period_error_p99_us: f64,
    pub loop_period_error_p999_us: f64,
    pub missed_deadlines: u64,
    /// Ticks that found the simulated hand's step of the last period not yet done.
    pub sim_stale_reads: u64,
    /// The control thread's own work per tick, µs (what a missed deadline is made of).
    pub tick_work_p99_us: f64,
    pub tick_work_max_us: f64,
    /// A bare 250 Hz absolute-time sleep loop, same priority and CPU, same duration.
    pub platform_period_error_p50_us: f64,
    pub platform_period_error_p99_us: f64,
    pub platform_period_error_p999_us: f64,
    pub platform_period_error_max_us: f64,
    pub platform_missed_deadlines: u64,
    /// What the control thread got from the OS (SCHED_FIFO, pinning).
    pub realtime: String,
    pub rms_jitter_buffer_mm: f64,
    pub rms_latest_value_wins_mm: f64,
    pub best_delay_jitter_buffer_ms: f64,
    pub best_delay_latest_value_wins_ms: f64,
    pub jitter_rms_ratio: f64,
}

/// Figure 1.
#[allow(clippy::too_many_lines)] // one benchmark's set-up, run and figures; to split
fn latency(frames: usize) -> Result<(Vec<f64>, Vec<f64>)> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let robot = SessionConfig::endpoints(vec![ep.clone()], vec![]).open()?;
    let op = SessionConfig::endpoints(vec![], vec![ep]).open()?;
    let rid = RobotId::new("bench")?;
    let raw_lat = Arc::new(Mutex::new(Vec::with_capacity(frames)));
    let dl_lat = Arc::new(Mutex::new(Vec::with_capacity(frames)));
    let hand = HandModel::default_hand();
    let (lo, hi) = hand.workspace_bounds();
    let queue = Arc::new(crossbeam_queue::ArrayQueue::<(Frame, u64)>::new(256));
    let _raw_sub = {
        let raw_lat = raw_lat.clone();
        robot
            .declare_subscriber("bench/raw")
            .callback(move |s| {
                let now = wall_ns();
                let b = s.payload().to_bytes();
                if b.len() >= 8 {
                    let t = u64::from_le_bytes(b[..8].try_into().expect("8 bytes"));
                    raw_lat
                        .lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .push(now.saturating_sub(t) as f64 * 1e-3);
                }
            })
            .wait()
            .map_err(anyhow::Error::from_boxed)?
    };
    let _dl_sub = {
        let dl_lat = dl_lat.clone();
        let queue = queue.clone();
        let rid = rid.clone();
        robot
            .declare_subscriber(rid.cmds_fingertips())
            .callback(move |s| {
                // the station's own path: decode, check, validate, queue
                let b = s.payload().to_bytes();
                if let Ok(Message::Fingertips(c)) = decode(&b)
                    && c.robot == rid
                    && let Some(f) = validate_frame(&c, 3, &lo, &hi)
                {
                    let now = wall_ns();
                    if queue.push((f, now)).is_ok() {
                        dl_lat
                            .lock()
                            .unwrap_or_else(|p| p.into_inner())
                            .push(now.saturating_sub(c.capture_time_ns) as f64 * 1e-3);
                    }
                }
                while queue.len() > 128 {
                    let _ = queue.pop();
                }
            })
            .wait()
            .map_err(anyhow::Error::from_boxed)?
    };
    // both with the operator station's publisher settings
    let raw_pub = op
        .declare_publisher("bench/raw")
        .congestion_control(zenoh::qos::CongestionControl::Drop)
        .priority(zenoh::qos::Priority::RealTime)
        .express(true)
        .wait()
        .map_err(anyhow::Error::from_boxed)?;
    let operator = OperatorId::new("bench-op")?;
    let dl_pub = op
        .declare_publisher(rid.cmd_fingertips(&operator))
        .congestion_control(zenoh::qos::CongestionControl::Drop)
        .priority(zenoh::qos::Priority::RealTime)
        .express(true)
        .wait()
        .map_err(anyhow::Error::from_boxed)?;
    std::thread::sleep(Duration::from_millis(500));
    let mut src = CsvReplay::parse(dexlink_operator_station::BUNDLED_RECORDING)?;
    let start = Instant::now();
    for k in 0..frames {
        let f = match src.next_frame() {
            Some(f) => f,
            None => {
                src = CsvReplay::parse(dexlink_operator_station::BUNDLED_RECORDING)?;
                src.next_frame().expect("non-empty")
            }
        };
        let due = start + Duration::from_millis(10 * k as u64);
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
        let fingers = (0..3)
            .map(|i| FingertipTarget {
                finger: FingerId::new(i).expect("i < 3"),
                position_mm: [f.pos[i].x, f.pos[i].y, f.pos[i].z],
                valid: true,
            })
            .collect();
        let msg = Message::Fingertips(FingertipCommand {
            robot: rid.clone(),
            operator: operator.clone(),
            epoch: 1,
            seq: k as u64,
            capture_time_ns: wall_ns(),
            // the bench measures the path, not the lease (it holds none)
            lease_token: 0,
            fingers,
        });
        let bytes = encode(&msg)?;
        dl_pub
            .put(bytes.clone())
            .wait()
            .map_err(anyhow::Error::from_boxed)?;
        // the raw pair: same size, 5 ms later (interleaved, same conditions)
        std::thread::sleep(Duration::from_millis(5));
        let mut raw = bytes;
        raw[..8].copy_from_slice(&wall_ns().to_le_bytes());
        raw_pub.put(raw).wait().map_err(anyhow::Error::from_boxed)?;
    }
    std::thread::sleep(Duration::from_millis(200));
    let raw = raw_lat.lock().unwrap_or_else(|p| p.into_inner()).clone();
    let dl = dl_lat.lock().unwrap_or_else(|p| p.into_inner()).clone();
    Ok((raw, dl))
}

/// Figure 3: RMS (mm) at the best constant delay, and that delay (ms).
fn best_rms(out: &[(f64, [Vec3; 3])], truth: &dyn Fn(f64) -> Option<[Vec3; 3]>) -> (f64, f64) {
    let mut best = (f64::INFINITY, 0.0);
    for d_ms in 0..200 {
        let d = d_ms as f64 * 1e-3;
        let (mut e2, mut n) = (0.0, 0.0);
        for (t, p) in out {
            if let Some(tr) = truth(t - d) {
                for i in 0..3 {
                    e2 += (p[i] - tr[i]).norm_squared();
                }
                n += 3.0;
            }
        }
        if n > 0.0 && (e2 / n).sqrt() < best.0 {
            best = ((e2 / n).sqrt(), d_ms as f64);
        }
    }
    best
}

fn jitter_figure() -> Result<(f64, f64, f64, f64)> {
    let src = CsvReplay::parse(dexlink_operator_station::BUNDLED_RECORDING)?;
    let mut frames = Vec::new();
    let mut s = src.clone();
    while let Some(f) = s.next_frame() {
        frames.push(f);
    }
    let times: Vec<f64> = frames.iter().map(|f| f.t_s).collect();
    let truth = |t: f64| -> Option<[Vec3; 3]> {
        let b = dexlink_common::resample::at(&times, t)?;
        let (fa, fb) = (&frames[b.a], &frames[b.b]);
        Some([0, 1, 2].map(|i| fa.pos[i] + (fb.pos[i] - fa.pos[i]) * b.w))
    };
    // deterministic channel: 40 ± 15 ms uniform delay, 2 % loss
    let mut rng = dexlink_common::rng::Rng::from_state(0x1234_5678);
    let mut rnd = || rng.uniform();
    let mut arrivals: Vec<(u64, Frame)> = Vec::new();
    for (k, f) in frames.iter().enumerate() {
        if rnd() < 0.02 {
            continue;
        }
        let d = 0.040 + 0.015 * (2.0 * rnd() - 1.0);
        let mut pos = [Vec3::zeros(); MAX_FINGERS];
        pos[..3].copy_from_slice(&f.pos[..3]);
        let frame = Frame {
            epoch: 1,
            seq: k as u64,
            capture_ns: (f.t_s * 1e9) as u64,
            n: 3,
            pos,
            valid: [true; MAX_FINGERS],
        };
        arrivals.push((((f.t_s + d) * 1e9) as u64, frame));
    }
    arrivals.sort_by_key(|a| a.0);
    let mut jb = JitterBuffer::new(3, JitterConfig::default());
    let mut latest: Option<[Vec3; 3]> = None;
    let (mut out_jb, mut out_lvw) = (Vec::new(), Vec::new());
    let mut i = 0;
    let mut now = 0u64;
    let end = ((frames.last().map(|f| f.t_s).unwrap_or(0.0) + 0.1) * 1e9) as u64;
    while now < end {
        while i < arrivals.len() && arrivals[i].0 <= now {
            jb.push(arrivals[i].1, arrivals[i].0);
            latest = Some([0, 1, 2].map(|k| arrivals[i].1.pos[k]));
            i += 1;
        }
        let p = jb.playout(now);
        let t = now as f64 * 1e-9;
        if t > 1.0 {
            if p.kind != PlayoutKind::Underrun {
                out_jb.push((t, [0, 1, 2].map(|k| p.positions.as_slice()[k])));
            }
            if let Some(l) = latest {
                out_lvw.push((t, l));
            }
        }
        now += 4_000_000;
    }
    eprintln!(
        "   jitter buffer: target {:.1} ms, received {}, late {}, underruns {}",
        jb.target_ms(),
        jb.counters.received,
        jb.counters.late,
        jb.counters.underruns
    );
    let (rj, dj) = best_rms(&out_jb, &truth);
    let (rl, dl) = best_rms(&out_lvw, &truth);
    Ok((rj, rl, dj, dl))
}

/// Run all three.
pub fn run(frames: usize, loop_seconds: f64) -> Result<BenchReport> {
    eprintln!("1/3 latency: {frames} frames at 100 Hz, dexlink and raw zenoh interleaved ...");
    let (mut raw, mut dl) = latency(frames)?;
    eprintln!(
        "2/3 loop timing: the station's control thread for {loop_seconds} s, then a bare 250 Hz absolute-time sleep loop as long ..."
    );
    let lt = dexlink_robot_station::station::loop_timing::measure(loop_seconds)?;
    let s = &lt.station;
    eprintln!("3/3 jitter: 40 +/- 15 ms, 2 % loss, bundled trajectory ...");
    let (rj, rl, dj, dlw) = jitter_figure()?;
    let (r50, r99, d50, d99) = (
        pct(&mut raw, 0.5),
        pct(&mut raw, 0.99),
        pct(&mut dl, 0.5),
        pct(&mut dl, 0.99),
    );
    Ok(BenchReport {
        frames: dl.len(),
        raw_p50_us: r50,
        raw_p99_us: r99,
        dexlink_p50_us: d50,
        dexlink_p99_us: d99,
        latency_ratio_p50: d50 / r50.max(1e-9),
        latency_ratio_p99: d99 / r99.max(1e-9),
        loop_seconds,
        loop_period_error_p50_us: s.loop_period_error_p50_us,
        loop_period_error_p99_us: s.loop_period_error_p99_us,
        loop_period_error_p999_us: s.loop_period_error_p999_us,
        missed_deadlines: s.missed_deadlines,
        sim_stale_reads: s.driver.stale_reads,
        tick_work_p99_us: s.tick_work_p99_us,
        tick_work_max_us: s.tick_work_max_us,
        platform_period_error_p50_us: lt.platform_period_error_p50_us,
        platform_period_error_p99_us: lt.platform_period_error_p99_us,
        platform_period_error_p999_us: lt.platform_period_error_p999_us,
        platform_period_error_max_us: lt.platform_period_error_max_us,
        platform_missed_deadlines: lt.platform_missed_deadlines,
        realtime: lt.realtime.clone(),
        rms_jitter_buffer_mm: rj,
        rms_latest_value_wins_mm: rl,
        best_delay_jitter_buffer_ms: dj,
        best_delay_latest_value_wins_ms: dlw,
        jitter_rms_ratio: rl / rj.max(1e-12),
    })
}

/// The figures, one line each.
pub fn print(r: &BenchReport) {
    println!(
        "latency publish -> queued ({} frames): dexlink p50 {:.0} us p99 {:.0} us; raw zenoh p50 {:.0} us p99 {:.0} us; ratio p50 {:.2} p99 {:.2}",
        r.frames,
        r.dexlink_p50_us,
        r.dexlink_p99_us,
        r.raw_p50_us,
        r.raw_p99_us,
        r.latency_ratio_p50,
        r.latency_ratio_p99
    );
    println!(
        "loop timing ({:.0} s): period error p50 {:.0} us, p99 {:.0} us, p99.9 {:.0} us; {} missed deadlines; tick work p99 {:.0} us, max {:.0} us",
        r.loop_seconds,
        r.loop_period_error_p50_us,
        r.loop_period_error_p99_us,
        r.loop_period_error_p999_us,
        r.missed_deadlines,
        r.tick_work_p99_us,
        r.tick_work_max_us
    );
    println!(
        "platform, a bare 250 Hz absolute-time sleep loop ({:.0} s, {}): period error p50 {:.0} us, p99 {:.0} us, p99.9 {:.0} us, max {:.0} us; {} missed deadlines",
        r.loop_seconds,
        r.realtime,
        r.platform_period_error_p50_us,
        r.platform_period_error_p99_us,
        r.platform_period_error_p999_us,
        r.platform_period_error_max_us,
        r.platform_missed_deadlines
    );
    println!(
        "loop against the platform: p99 period error {:.2}x, missed deadlines {} vs {} (goal: within 1.2x); {} ticks read a stale simulator sample",
        r.loop_period_error_p99_us / r.platform_period_error_p99_us.max(1e-9),
        r.missed_deadlines,
        r.platform_missed_deadlines,
        r.sim_stale_reads
    );
    println!(
        "jitter 40+/-15 ms, 2 % loss: RMS jitter buffer {:.3} mm (at {:.0} ms), latest-value-wins {:.3} mm (at {:.0} ms): ratio {:.1}",
        r.rms_jitter_buffer_mm,
        r.best_delay_jitter_buffer_ms,
        r.rms_latest_value_wins_mm,
        r.best_delay_latest_value_wins_ms,
        r.jitter_rms_ratio
    );
}
