//! The station's threads: control (the core's control half on an absolute 4 ms schedule),
//! publisher (contact state, status, event log) and clock sync. Each is a thin loop; what
//! they compute lives in [`super::core`].

use super::core::{ControlLoop, IngressHandle, StationCore};
use super::events::Event;
use super::histogram::Histogram;
use super::{ClockSummary, RunSummary, Shared, StationConfig};
use crate::driver::HandDriver;
use crate::recorder::RecordSink;
use anyhow::{Context as _, Result};
use crossbeam_queue::ArrayQueue;
use dexlink_common::wire::{
    ContactState, ControlMode, FingerContact, Level, LogRecord, Message, Staleness, StationStatus,
};
use dexlink_common::{FingerId, FingerMap, encode};
use dexlink_link::clock::ClockSync;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use zenoh::Wait;

/// The control period, ns (250 Hz).
pub const PERIOD_NS: u64 = 4_000_000;

/// Telemetry from the control thread to the publisher (plain data).
#[derive(Clone, Copy, Debug)]
pub(super) struct Telemetry {
    time_ns: u64,
    tick: u64,
    staleness: Staleness,
    fingers: FingerMap<FingerContact>,
    buffer_target_ms: f64,
    /// Refreshed once a second on the control thread (a quantile scans the histogram).
    latency_p50_us: f64,
    latency_p99_us: f64,
    loop_period_error_p99_us: f64,
    frames_late: u64,
}

/// The bounded queue from the control thread to the publisher.
pub(super) type TelemetryQueue = Arc<ArrayQueue<Telemetry>>;

pub(super) fn telemetry_queue() -> TelemetryQueue {
    Arc::new(ArrayQueue::new(512))
}

/// What the control thread hands back.
#[derive(Debug)]
pub(super) struct ControlResult {
    latency: Histogram,
    period_error: Histogram,
    tick_work: Histogram,
    penetration: [f64; 3],
    object_dropped: bool,
    motion_limited: u64,
    motion_breaches: u64,
    peak_speed_mm_s: f64,
    peak_accel_mm_s2: f64,
    jitter: crate::jitter::JitterCounters,
    final_state: Staleness,
    driver: crate::driver::DriverStats,
}

/// The control thread: the core's control half every 4 ms on an absolute schedule, over
/// whichever hand `build` makes (chosen once: the loop is monomorphic in its driver). On a
/// hand fault the hand is stopped into its safe state and the fault logged before the
/// thread ends with it; at the end of a run the hand is stopped the same way.
pub(super) fn spawn_control<D: HandDriver + 'static>(
    build: impl FnOnce() -> Result<StationCore<D>> + Send + 'static,
    shared: &Shared,
    cfg: &StationConfig,
    sink: Option<RecordSink>,
    telemetry: TelemetryQueue,
    stop: Arc<AtomicBool>,
    ingress: std::sync::mpsc::SyncSender<IngressHandle>,
) -> Result<JoinHandle<Result<ControlResult>>> {
    let sh = shared.clone();
    let (realtime, duration_s) = (cfg.realtime, cfg.duration_s);
    Ok(std::thread::Builder::new()
        .name("dexlink-control".into())
        .spawn(move || -> Result<ControlResult> {
            if realtime {
                tracing::info!(target: "dexlink::station", "{}", crate::realtime::apply(80, None).line);
            } else {
                tracing::info!(target: "dexlink::station", "control thread: normal priority, not pinned (--no-realtime)");
            }
            let (handle, mut control) = build()?.split();
            if let Err(e) = control.start_hand() {
                let why = format!("{e}");
                sh.events.push(sh.clock.now(), Event::HandFault { why });
                return Err(anyhow::Error::from(e).context("starting the hand"));
            }
            ingress
                .send(handle)
                .map_err(|_| anyhow::anyhow!("the station stopped before its control loop"))?;
            let mut period_error = Histogram::new();
            let mut tick_work = Histogram::new();
            let mut live_stats = [0.0f64; 3];
            let start = sh.clock.now();
            let end = duration_s.map(|d| start + (d * 1e9) as u64);
            let mut next = start + PERIOD_NS;
            loop {
                // absolute-time sleep: the deadline does not move with preemptions
                crate::realtime::sleep_until_ns(sh.clock.to_monotonic(next));
                let woke = sh.clock.now();
                let err_us = woke.saturating_sub(next) as f64 * 1e-3;
                period_error.record(err_us);
                if woke > next + PERIOD_NS {
                    sh.counters.missed_deadlines.fetch_add(1, Ordering::Relaxed);
                    next = woke; // resynchronise instead of bursting
                }
                next += PERIOD_NS;
                if stop.load(Ordering::Acquire) || end.is_some_and(|e| woke >= e) {
                    break;
                }
                let events = match control.step(woke, err_us) {
                    Ok(e) => e,
                    Err(e) => {
                        // the step stopped the hand into its safe state
                        let why = format!("{e}");
                        sh.events.push(woke, Event::HandFault { why });
                        return Err(anyhow::Error::from(e).context("the hand failed"));
                    }
                };
                for e in events.events() {
                    sh.events.push(woke, e);
                }
                publish_tick(&control, &sh, sink.as_ref(), &telemetry, live_stats);
                let tick = control.record().tick;
                if tick.is_multiple_of(250) {
                    live_stats = [
                        control.stats().latency.quantile(0.5),
                        control.stats().latency.quantile(0.99),
                        period_error.quantile(0.99),
                    ];
                }
                // the tick's own work, wake-up to here: what a missed deadline is made of
                tick_work.record(sh.clock.now().saturating_sub(woke) as f64 * 1e-3);
            }
            control.stop_hand();
            let final_state = control.state();
            let st = control.stats();
            Ok(ControlResult {
                driver: control.driver_stats(),
                latency: st.latency.clone(),
                period_error,
                tick_work,
                penetration: st.penetration,
                object_dropped: st.object_dropped,
                motion_limited: st.motion_limited,
                motion_breaches: st.motion_breaches,
                peak_speed_mm_s: st.peak_speed_mm_s,
                peak_accel_mm_s2: st.peak_accel_mm_s2,
                jitter: control.jitter_counters(),
                final_state,
            })
        })?)
}

/// Hand one tick on: counters, the record to the recorder, every third tick's telemetry.
fn publish_tick<D: HandDriver>(
    control: &ControlLoop<D>,
    sh: &Shared,
    sink: Option<&RecordSink>,
    telemetry: &TelemetryQueue,
    live_stats: [f64; 3],
) {
    let r = control.record();
    sh.counters.ticks.store(r.tick, Ordering::Relaxed);
    sh.counters
        .state
        .store(r.staleness as u64, Ordering::Relaxed);
    sh.counters
        .staleness_events
        .store(control.stats().staleness_events, Ordering::Relaxed);
    if let Some(s) = sink {
        s.push(*r);
    }
    if !r.tick.is_multiple_of(3) {
        return;
    }
    let out = control.output();
    let a = |v: &dexlink_common::Vec3| [v.x, v.y, v.z];
    let mut fingers = FingerMap::splat(
        out.fingers.len(),
        FingerContact {
            finger: FingerId::THUMB,
            in_contact: false,
            grasping: false,
            x_r: [0.0; 3],
            x_o: [0.0; 3],
            x_g: [0.0; 3],
            normal: [0.0; 3],
            f_act: [0.0; 3],
            f_cmd: [0.0; 3],
            p_xo: 0.0,
            p_xg: 0.0,
        },
    );
    for (f, o) in out.fingers.iter() {
        fingers[f] = FingerContact {
            finger: f,
            in_contact: o.in_contact,
            grasping: o.grasping,
            x_r: a(&o.x_r),
            x_o: a(&o.x_o),
            x_g: a(&o.x_g),
            normal: a(&o.normal),
            f_act: a(&o.f_act),
            f_cmd: a(&o.f_cmd),
            p_xo: o.p_xo,
            p_xg: o.p_xg,
        };
    }
    let _ = telemetry.push(Telemetry {
        time_ns: r.time_ns,
        tick: r.tick,
        staleness: r.staleness,
        fingers,
        buffer_target_ms: r.buffer_target_ms,
        latency_p50_us: live_stats[0],
        latency_p99_us: live_stats[1],
        loop_period_error_p99_us: live_stats[2],
        frames_late: control.jitter_counters().late,
    });
}

/// The publisher thread: the event log (tracing, Zenoh, MCAP), contact state as it comes
/// (every third tick, about 83 Hz), status every 100 ms.
pub(super) fn spawn_publisher(
    session: &zenoh::Session,
    shared: &Shared,
    ingress: &IngressHandle,
    sink: Option<RecordSink>,
    telemetry: TelemetryQueue,
    stop: Arc<AtomicBool>,
) -> Result<JoinHandle<()>> {
    let declare = |k: String| {
        session
            .declare_publisher(k)
            .wait()
            .map_err(anyhow::Error::from_boxed)
            .context("declaring a publisher")
    };
    let contact_pub = declare(shared.robot.state_contact())?;
    let status_pub = declare(shared.robot.state_status())?;
    // the log carries the safety records: a congested link makes it wait (Zenoh closes a
    // link stuck past its block timeout) instead of dropping one, and it goes ahead of the
    // data-priority traffic a flood on state/** is sent with
    let log_pub = session
        .declare_publisher(shared.robot.state_log())
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .priority(zenoh::qos::Priority::InteractiveHigh)
        .wait()
        .map_err(anyhow::Error::from_boxed)
        .context("declaring the log publisher")?;
    let (sh, ing) = (shared.clone(), ingress.clone());
    Ok(std::thread::Builder::new()
        .name("dexlink-publish".into())
        .spawn(move || {
            let mut last_status = Instant::now();
            let mut latest: Option<Telemetry> = None;
            let drain_events = || {
                while let Some(e) = sh.events.pop() {
                    let mut text = e.event.text();
                    text.truncate(dexlink_common::wire::MAX_LOG_TEXT);
                    let level = e.event.level();
                    let (kind, safety) = (e.event.kind(), e.event.is_safety());
                    match level {
                        Level::Info => {
                            tracing::info!(target: "dexlink::station", kind, safety, "{text}")
                        }
                        Level::Warn => {
                            tracing::warn!(target: "dexlink::station", kind, safety, "{text}")
                        }
                        Level::Error => {
                            tracing::error!(target: "dexlink::station", kind, safety, "{text}")
                        }
                    }
                    let r = LogRecord {
                        time_ns: sh.clock.to_wall(e.mono_ns),
                        level,
                        text,
                    };
                    if let Some(s) = &sink {
                        s.log(r.clone());
                    }
                    if let Ok(b) = encode(&Message::Log(r)) {
                        let _ = log_pub.put(b).wait();
                    }
                }
            };
            while !stop.load(Ordering::Acquire) {
                drain_events();
                while let Some(t) = telemetry.pop() {
                    latest = Some(t);
                    let msg = Message::Contact(ContactState {
                        robot: sh.robot.clone(),
                        time_ns: t.time_ns,
                        tick: t.tick,
                        fingers: t.fingers.as_slice().to_vec(),
                    });
                    if let Ok(b) = encode(&msg) {
                        let _ = contact_pub.put(b).wait();
                    }
                }
                if last_status.elapsed() >= Duration::from_millis(100) {
                    last_status = Instant::now();
                    let st = status(&sh, &ing, latest.as_ref(), sink.as_ref());
                    if let Some(s) = &sink {
                        s.status(st.clone());
                    }
                    let msg = Message::Status(st);
                    if let Ok(b) = encode(&msg) {
                        let _ = status_pub.put(b).wait();
                    }
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            drain_events();
        })?)
}

fn status(
    sh: &Shared,
    ing: &IngressHandle,
    t: Option<&Telemetry>,
    sink: Option<&RecordSink>,
) -> StationStatus {
    let c = &sh.counters;
    let (lease_holder, token) = ing
        .holder_token(sh.clock.now())
        .map_or((None, 0), |(h, t)| (Some(h), t));
    let mut st = StationStatus {
        robot: sh.robot.clone(),
        time_ns: t.map_or(0, |t| t.time_ns),
        staleness: t.map_or(Staleness::Hold, |t| t.staleness),
        mode: ControlMode::Proposed,
        lease_holder,
        epoch: 0,
        ticks: t.map_or(0, |t| t.tick),
        missed_deadlines: c.missed_deadlines.load(Ordering::Relaxed),
        loop_period_error_p99_us: t.map_or(0.0, |t| t.loop_period_error_p99_us),
        frames_received: c.frames_received.load(Ordering::Relaxed),
        frames_rejected: c.frames_rejected.load(Ordering::Relaxed),
        frames_late: t.map_or(0, |t| t.frames_late),
        buffer_target_ms: t.map_or(0.0, |t| t.buffer_target_ms),
        latency_p50_us: t.map_or(0.0, |t| t.latency_p50_us),
        latency_p99_us: t.map_or(0.0, |t| t.latency_p99_us),
        dropped_records: sink.map_or(0, |s| s.stats.dropped.load(Ordering::Relaxed)),
        frames_queue_full: c.frames_queue_full.load(Ordering::Relaxed),
        events_suppressed: sh.events.suppressed.load(Ordering::Relaxed),
        events_dropped: sh.events.dropped.load(Ordering::Relaxed),
        events_dropped_safety: sh.events.dropped_safety.load(Ordering::Relaxed),
        holder_proof: 0,
    };
    if token != 0 {
        st.holder_proof = st.proof(token);
    }
    st
}

/// The clock thread: one exchange with the lease holder's station a second (NTP-style, see
/// [`dexlink_link::clock`]); a new holder starts the estimate afresh.
pub(super) fn spawn_clock(
    session: &zenoh::Session,
    shared: &Shared,
    ingress: &IngressHandle,
    stop: Arc<AtomicBool>,
) -> Result<(JoinHandle<()>, Arc<Mutex<ClockSync>>)> {
    let clock = Arc::new(Mutex::new(ClockSync::new()));
    let (session, sh, ing, state) = (
        session.clone(),
        shared.clone(),
        ingress.clone(),
        clock.clone(),
    );
    let handle = std::thread::Builder::new()
        .name("dexlink-clock".into())
        .spawn(move || {
            let mut next = Instant::now();
            let mut last_op = None;
            while !stop.load(Ordering::Acquire) {
                if Instant::now() < next {
                    std::thread::sleep(Duration::from_millis(20));
                    continue;
                }
                next += Duration::from_secs(1);
                let Some(op) = ing.holder(sh.clock.now()) else {
                    continue;
                };
                if last_op.as_ref() != Some(&op) {
                    // another operator station, another clock: start afresh
                    *state.lock().unwrap_or_else(|p| p.into_inner()) = ClockSync::new();
                    sh.clock_offset_ns
                        .store(super::NO_OFFSET, Ordering::Relaxed);
                    last_op = Some(op.clone());
                }
                let timeout = Duration::from_millis(500);
                let Some(x) = dexlink_link::clock::exchange(&session, &sh.robot, &op, timeout)
                else {
                    continue;
                };
                let mut cs = state.lock().unwrap_or_else(|p| p.into_inner());
                cs.add(x);
                if let Some(e) = cs.estimate(x.t3) {
                    let off = super::ingress::usable_offset_ns(e.offset_us);
                    sh.clock_offset_ns
                        .store(off.unwrap_or(super::NO_OFFSET), Ordering::Relaxed);
                }
            }
        })?;
    Ok((handle, clock))
}

/// The run's summary from the control thread's result and the counters.
pub(super) fn summary(
    cfg: &StationConfig,
    sh: &Shared,
    r: ControlResult,
    clock: ClockSummary,
    refused: super::ingress::IngressCounts,
    records_written: u64,
    dropped_records: u64,
) -> RunSummary {
    let c = &sh.counters;
    let pen = r.penetration;
    let finite = |v: f64| if v.is_finite() { v } else { 0.0 };
    RunSummary {
        frames_received: c.frames_received.load(Ordering::Relaxed),
        frames_rejected: c.frames_rejected.load(Ordering::Relaxed),
        xo_penetration_max_mm: finite(pen[0]),
        xg_penetration_min_mm: finite(pen[1]),
        xg_penetration_max_mm: finite(pen[2]),
        latency_p50_us: r.latency.quantile(0.5),
        latency_p99_us: r.latency.quantile(0.99),
        loop_period_error_p50_us: r.period_error.quantile(0.5),
        loop_period_error_p99_us: r.period_error.quantile(0.99),
        loop_period_error_p999_us: r.period_error.quantile(0.999),
        tick_work_p50_us: r.tick_work.quantile(0.5),
        tick_work_p99_us: r.tick_work.quantile(0.99),
        tick_work_max_us: r.tick_work.quantile(1.0),
        missed_deadlines: c.missed_deadlines.load(Ordering::Relaxed),
        driver: r.driver,
        staleness_events: c.staleness_events.load(Ordering::Relaxed),
        motion_limited_ticks: r.motion_limited,
        motion_breaches: r.motion_breaches,
        peak_command_speed_mm_s: r.peak_speed_mm_s,
        peak_command_accel_mm_s2: r.peak_accel_mm_s2,
        jitter: r.jitter,
        dropped_records,
        records_written,
        refused,
        events_suppressed: sh.events.suppressed.load(Ordering::Relaxed),
        events_dropped: sh.events.dropped.load(Ordering::Relaxed),
        events_dropped_safety: sh.events.dropped_safety.load(Ordering::Relaxed),
        frames_queue_full: c.frames_queue_full.load(Ordering::Relaxed),
        frames_over_budget: sh.budget.dropped.load(Ordering::Relaxed),
        ticks: c.ticks.load(Ordering::Relaxed),
        object_dropped: r.object_dropped,
        final_state: format!("{:?}", r.final_state),
        mcap_path: cfg.record.as_ref().map(|p| p.display().to_string()),
        clock,
    }
}
