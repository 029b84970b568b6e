//! The robot station at run time: Zenoh link, the 250 Hz control thread, the recorder, and
//! the state streamed back.
//!
//! Threads: Zenoh's callbacks decode and validate incoming frames and hand them to the
//! control thread through a bounded lock-free queue (the loop never blocks on them); the
//! control thread runs read → jitter buffer → staleness → tick → write → advance with
//! absolute-time sleeps; a publisher thread sends contact state (100 Hz) and status (10 Hz);
//! the recorder thread writes MCAP.

use crate::control::ControlConfig;
use crate::driver::SimDriver;
use crate::jitter::{Frame, JitterBuffer, JitterConfig, PlayoutKind, Pushed};
use crate::lockstep::{Lockstep, OperatorSample};
use crate::recorder::{self, RecordSink, SessionNote, TickRecord};
use crate::staleness::{Alarms, StalenessConfig, StalenessMachine};
use anyhow::{Result, anyhow};
use crossbeam_queue::ArrayQueue;
use dexlink_common::wire::{ContactState, FingerContact, Message, Staleness, StationStatus};
use dexlink_common::{FingerId, FingerMap, HandModel, MAX_FINGERS, RobotId, Vec3, decode, encode};
use dexlink_operator_station::calibration::Calibration;
use dexlink_sim::{ObjectSpec, SimConfig};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// What the station needs to run.
#[derive(Clone, Debug)]
pub struct StationConfig {
    pub robot: RobotId,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    pub object: ObjectSpec,
    pub record: Option<PathBuf>,
    pub control: ControlConfig,
    pub jitter: JitterConfig,
    pub staleness: StalenessConfig,
    pub sim: SimConfig,
    /// Stop after this long (s); `None`: until stopped.
    pub duration_s: Option<f64>,
    /// Ask for SCHED_FIFO and CPU pinning for the control thread (see [`crate::realtime`]).
    pub realtime: bool,
}

/// Counters shared between the threads (atomics: nobody blocks).
#[derive(Debug, Default)]
pub struct Counters {
    pub frames_received: AtomicU64,
    pub frames_malformed: AtomicU64,
    pub frames_foreign: AtomicU64,
    pub frames_out_of_range: AtomicU64,
    /// Frames whose fingertips moved implausibly fast since the last accepted frame.
    pub frames_implausible: AtomicU64,
    pub frames_queue_full: AtomicU64,
    pub ticks: AtomicU64,
    pub missed_deadlines: AtomicU64,
    pub staleness_events: AtomicU64,
    pub state: AtomicU64,
}

/// The station's events (staleness transitions, the lease, operators coming and going,
/// refused frames, calibrations, the fixture, the object) as log records: any thread pushes
/// (never blocks: a full queue drops the record and counts it); the publisher thread puts
/// each on `dexlink/<robot>/state/log`, prints it on stderr and records it in the MCAP
/// (`/dexlink/log`, `foxglove.Log`).
#[derive(Debug)]
pub struct EventLog {
    queue: ArrayQueue<dexlink_common::wire::LogRecord>,
    /// Records dropped on a full queue.
    pub dropped: AtomicU64,
}

/// Kinds of refused frames, each logged on its first 5 and then every 100th.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Refusal {
    Malformed,
    Foreign,
    OutOfRange,
    Implausible,
}

impl EventLog {
    fn new() -> EventLog {
        EventLog {
            queue: ArrayQueue::new(256),
            dropped: AtomicU64::new(0),
        }
    }

    fn push(&self, level: dexlink_common::wire::Level, text: String) {
        let mut text = text;
        text.truncate(dexlink_common::wire::MAX_LOG_TEXT);
        let r = dexlink_common::wire::LogRecord {
            time_ns: dexlink_operator_station::publish::wall_ns(),
            level,
            text,
        };
        if self.queue.push(r).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn info(&self, text: String) {
        self.push(dexlink_common::wire::Level::Info, text);
    }

    fn warn(&self, text: String) {
        self.push(dexlink_common::wire::Level::Warn, text);
    }

    /// A refused frame; `count` is its kind's counter after this one.
    fn refused(&self, kind: Refusal, count: u64) {
        if count <= 5 || count.is_multiple_of(100) {
            let what = match kind {
                Refusal::Malformed => {
                    "malformed (not a fingertip frame of this robot, or another protocol version)"
                }
                Refusal::Foreign => "from an operator without the control lease",
                Refusal::OutOfRange => "outside the hand's workspace or not finite",
                Refusal::Implausible => "implausibly fast fingertip motion",
            };
            self.warn(format!("frame refused: {what} ({count} so far)"));
        }
    }
}

/// A validated frame on its way to the control thread.
#[derive(Clone, Copy, Debug)]
struct Incoming {
    frame: Frame,
    arrival_mono_ns: u64,
    latency_us: f64,
}

/// Telemetry from the control thread to the publisher (plain data).
#[derive(Clone, Copy, Debug)]
struct Telemetry {
    time_ns: u64,
    tick: u64,
    staleness: Staleness,
    fingers: [FingerContact; 3],
    buffer_target_ms: f64,
    /// Refreshed once a second on the control thread (a quantile scans the histogram).
    latency_p50_us: f64,
    latency_p99_us: f64,
    loop_period_error_p99_us: f64,
    frames_late: u64,
}

/// What the control thread hands back: latency, period-error and tick-work histograms (µs),
/// penetration extremes [P(x_o) max, P(x_g) min, P(x_g) max], object dropped, final staleness.
type ControlResult = (Histogram, Histogram, Histogram, [f64; 3], bool, Staleness);

/// A fixed histogram of 1 µs bins up to `MAX_US` (larger values land in the last bin):
/// allocated once before the loop starts, so recording a sample on the control thread never
/// allocates and memory stays bounded however long the station runs.
#[derive(Debug)]
pub struct Histogram {
    bins: Vec<u64>,
    n: u64,
}

impl Histogram {
    pub const MAX_US: usize = 100_000;

    pub fn new() -> Histogram {
        Histogram {
            bins: vec![0; Self::MAX_US + 1],
            n: 0,
        }
    }

    pub fn record(&mut self, us: f64) {
        let b = if us.is_finite() && us > 0.0 {
            (us.round() as usize).min(Self::MAX_US)
        } else {
            0
        };
        self.bins[b] += 1;
        self.n += 1;
    }

    /// The q-quantile, µs (to the bin), 0 without samples.
    pub fn quantile(&self, q: f64) -> f64 {
        if self.n == 0 {
            return 0.0;
        }
        let rank = ((self.n - 1) as f64 * q).round() as u64;
        let mut acc = 0u64;
        for (i, c) in self.bins.iter().enumerate() {
            acc += c;
            if acc > rank {
                return i as f64;
            }
        }
        Self::MAX_US as f64
    }
}

impl Default for Histogram {
    fn default() -> Self {
        Histogram::new()
    }
}

/// Results of a run, for the summary.
#[derive(Debug, Clone, serde::Serialize)]
pub struct RunSummary {
    pub frames_received: u64,
    pub frames_rejected: u64,
    pub xo_penetration_max_mm: f64,
    pub xg_penetration_min_mm: f64,
    pub xg_penetration_max_mm: f64,
    pub latency_p50_us: f64,
    pub latency_p99_us: f64,
    pub loop_period_error_p50_us: f64,
    pub loop_period_error_p99_us: f64,
    pub loop_period_error_p999_us: f64,
    /// Time the control thread spends on a tick (wake-up to done), µs.
    pub tick_work_p50_us: f64,
    pub tick_work_p99_us: f64,
    pub tick_work_max_us: f64,
    pub missed_deadlines: u64,
    pub staleness_events: u64,
    pub dropped_records: u64,
    pub records_written: u64,
    pub ticks: u64,
    pub object_dropped: bool,
    pub final_state: String,
    pub mcap_path: Option<String>,
    /// Clock sync with the lease holder (telemetry only).
    pub clock: ClockSummary,
}

/// The clock-sync figures of a run.
#[derive(Debug, Clone, serde::Serialize)]
pub struct ClockSummary {
    pub exchanges: u64,
    /// `None` until a block of exchanges is complete.
    pub estimate: Option<crate::clock::Estimate>,
}

/// Run the station until `stop` is set or the duration passes.
pub fn run(
    cfg: StationConfig,
    stop: Arc<AtomicBool>,
    counters: Arc<Counters>,
) -> Result<RunSummary> {
    let hand = HandModel::default_hand();
    let n = hand.n_fingers().min(3);
    let (ws_lo, ws_hi) = hand.workspace_bounds();
    let incoming: Arc<ArrayQueue<Incoming>> = Arc::new(ArrayQueue::new(256));
    let liveliness_lost = Arc::new(AtomicBool::new(false));
    let lease: Arc<Mutex<crate::lease::LeaseTable>> =
        Arc::new(Mutex::new(crate::lease::LeaseTable::new(2000)));

    let session = zenoh::open(dexlink_operator_station::publish::zenoh_config(
        &cfg.listen,
        &cfg.connect,
    )?)
    .wait()
    .map_err(|e| anyhow!("opening zenoh: {e}"))?;
    let t0 = Instant::now();
    let mono = move || t0.elapsed().as_nanos() as u64;

    // Operator clock minus robot clock, ns, from the clock-sync thread (0 until estimated):
    // corrects the one-way latency figures.
    let clock_offset_ns = Arc::new(AtomicI64::new(0));
    let events = Arc::new(EventLog::new());
    events.info(format!(
        "robot station {} up: listening on {:?}, object {}",
        cfg.robot, cfg.listen, cfg.object.name
    ));

    // Incoming fingertip frames: decode, validate, lease, queue.
    let sub = {
        let clock_offset_ns = clock_offset_ns.clone();
        let counters = counters.clone();
        let incoming = incoming.clone();
        let lease = lease.clone();
        let robot = cfg.robot.clone();
        let events = events.clone();
        let speed_gate = std::sync::Mutex::new(SpeedGate::new(MAX_FINGERTIP_SPEED_MM_S));
        session
            .declare_subscriber(cfg.robot.cmd_fingertips())
            .callback(move |sample| {
                let arrival = mono();
                let wall = dexlink_operator_station::publish::wall_ns();
                let bytes = sample.payload().to_bytes();
                let cmd = match decode(&bytes) {
                    Ok(Message::Fingertips(c)) if c.robot == robot => c,
                    _ => {
                        let c = counters.frames_malformed.fetch_add(1, Ordering::Relaxed) + 1;
                        events.refused(Refusal::Malformed, c);
                        return;
                    }
                };
                {
                    let mut l = lease.lock().unwrap_or_else(|p| p.into_inner());
                    if !l.accepts(&cmd.operator, arrival) {
                        let c = counters.frames_foreign.fetch_add(1, Ordering::Relaxed) + 1;
                        events.refused(Refusal::Foreign, c);
                        return;
                    }
                }
                let Some(f) = validate_frame(&cmd, n, &ws_lo, &ws_hi) else {
                    let c = counters.frames_out_of_range.fetch_add(1, Ordering::Relaxed) + 1;
                    events.refused(Refusal::OutOfRange, c);
                    return;
                };
                if !speed_gate
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .accept(&f)
                {
                    let c = counters.frames_implausible.fetch_add(1, Ordering::Relaxed) + 1;
                    events.refused(Refusal::Implausible, c);
                    return;
                }
                counters.frames_received.fetch_add(1, Ordering::Relaxed);
                let theta = clock_offset_ns.load(Ordering::Relaxed);
                let latency_us = ((wall as i64).saturating_sub(cmd.capture_time_ns as i64) + theta)
                    .max(0) as f64
                    * 1e-3;
                if incoming
                    .push(Incoming {
                        frame: f,
                        arrival_mono_ns: arrival,
                        latency_us,
                    })
                    .is_err()
                {
                    counters.frames_queue_full.fetch_add(1, Ordering::Relaxed);
                }
            })
            .wait()
            .map_err(|e| anyhow!("subscriber: {e}"))?
    };
    // Operator liveliness: losing the lease holder revokes the lease.
    let live_sub = {
        let lost = liveliness_lost.clone();
        let lease = lease.clone();
        let events = events.clone();
        session
            .liveliness()
            .declare_subscriber(cfg.robot.operators_liveliness())
            .callback(move |sample| {
                let key = sample.key_expr().as_str().to_string();
                let op = key.rsplit('/').next().unwrap_or("").to_string();
                let mut l = lease.lock().unwrap_or_else(|p| p.into_inner());
                match sample.kind() {
                    zenoh::sample::SampleKind::Put => {
                        events.info(format!("operator {op}: liveliness declared"));
                        if l.holder(mono()).is_none_or(|h| h.as_str() == op) {
                            lost.store(false, Ordering::Release);
                        }
                    }
                    zenoh::sample::SampleKind::Delete => {
                        if l.revoke(&op) {
                            lost.store(true, Ordering::Release);
                            events.warn(format!(
                                "operator {op}: liveliness lost, control lease revoked"
                            ));
                        } else {
                            events.info(format!("operator {op}: liveliness gone"));
                        }
                    }
                }
            })
            .wait()
            .map_err(|e| anyhow!("liveliness subscriber: {e}"))?
    };
    // The lease queryable.
    let _lease_q = {
        let lease = lease.clone();
        let lost = liveliness_lost.clone();
        let events = events.clone();
        session
            .declare_queryable(cfg.robot.lease())
            .callback(move |query| {
                let reply = match query.payload().map(|p| decode(&p.to_bytes())) {
                    Some(Ok(Message::LeaseRequest(req))) => {
                        let r = lease
                            .lock()
                            .unwrap_or_else(|p| p.into_inner())
                            .handle(&req, mono());
                        if matches!(r, dexlink_common::wire::LeaseReply::Granted { .. }) {
                            lost.store(false, Ordering::Release);
                        }
                        events.info(format!("lease: {req:?} -> {r:?}"));
                        r
                    }
                    _ => dexlink_common::wire::LeaseReply::Denied { holder: None },
                };
                if let Ok(bytes) = encode(&Message::LeaseReply(reply)) {
                    let _ = query.reply(query.key_expr().clone(), bytes).wait();
                }
            })
            .wait()
            .map_err(|e| anyhow!("lease queryable: {e}"))?
    };
    let contact_pub = session
        .declare_publisher(cfg.robot.state_contact())
        .wait()
        .map_err(|e| anyhow!("{e}"))?;
    let status_pub = session
        .declare_publisher(cfg.robot.state_status())
        .wait()
        .map_err(|e| anyhow!("{e}"))?;

    // Recorder.
    let rec_stop = Arc::new(AtomicBool::new(false));
    let (sink, rec_handle): (Option<RecordSink>, _) = match &cfg.record {
        Some(p) => {
            let (s, h) = recorder::start(p, rec_stop.clone())?;
            (Some(s), Some(h))
        }
        None => (None, None),
    };

    // Clock sync with the lease holder once a second (NTP-style, see `crate::clock`).
    let clock = Arc::new(Mutex::new(crate::clock::ClockSync::new()));
    let clock_stop = Arc::new(AtomicBool::new(false));
    let clock_handle = {
        let session = session.clone();
        let lease = lease.clone();
        let clock = clock.clone();
        let stop = clock_stop.clone();
        let off = clock_offset_ns.clone();
        let robot = cfg.robot.clone();
        std::thread::Builder::new()
            .name("dexlink-clock".into())
            .spawn(move || {
                let wall = dexlink_operator_station::publish::wall_ns;
                let mut next = Instant::now();
                let mut last_op = None;
                while !stop.load(Ordering::Acquire) {
                    if Instant::now() < next {
                        std::thread::sleep(Duration::from_millis(20));
                        continue;
                    }
                    next += Duration::from_secs(1);
                    let holder = lease
                        .lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .holder(mono())
                        .cloned();
                    let Some(op) = holder else { continue };
                    if last_op.as_ref() != Some(&op) {
                        // another operator station, another clock: start afresh
                        *clock.lock().unwrap_or_else(|p| p.into_inner()) =
                            crate::clock::ClockSync::new();
                        off.store(0, Ordering::Relaxed);
                        last_op = Some(op.clone());
                    }
                    let t0 = wall();
                    let Ok(q) = encode(&Message::Clock(dexlink_common::wire::ClockSync {
                        t0_ns: t0,
                        t1_ns: 0,
                        t2_ns: 0,
                    })) else {
                        continue;
                    };
                    let Ok(replies) = session
                        .get(robot.clock_sync(&op))
                        .payload(q)
                        .timeout(Duration::from_millis(500))
                        .wait()
                    else {
                        continue;
                    };
                    while let Ok(reply) = replies.recv() {
                        let t3 = wall();
                        if let Ok(sample) = reply.result()
                            && let Ok(Message::Clock(c)) = decode(&sample.payload().to_bytes())
                            && c.t0_ns == t0
                        {
                            let mut cs = clock.lock().unwrap_or_else(|p| p.into_inner());
                            cs.add(crate::clock::Exchange {
                                t0,
                                t1: c.t1_ns,
                                t2: c.t2_ns,
                                t3,
                            });
                            if let Some(e) = cs.estimate(t3) {
                                off.store((e.offset_us * 1e3) as i64, Ordering::Relaxed);
                            }
                            break;
                        }
                    }
                }
            })?
    };

    // Session calibrations from operator stations: validated, then recorded.
    let cal_sub = {
        let sink = sink.clone();
        let counters = counters.clone();
        let events = events.clone();
        session
            .declare_subscriber(cfg.robot.sessions_calibration())
            .callback(move |sample| {
                let key = sample.key_expr().as_str();
                let op = key.rsplit('/').nth(1).unwrap_or("").to_string();
                let bytes = sample.payload().to_bytes();
                let parsed = (bytes.len() <= 4096)
                    .then(|| std::str::from_utf8(&bytes).ok())
                    .flatten()
                    .map(|t| (t, Calibration::parse(t)));
                match parsed {
                    Some((text, Ok(c))) if c.operator == op => {
                        events.info(format!(
                            "operator {op}: calibration applied (scale {})",
                            c.scale
                        ));
                        if let Some(sink) = &sink {
                            sink.note(SessionNote {
                                time_ns: dexlink_operator_station::publish::wall_ns(),
                                operator: op,
                                kind: "calibration",
                                text: text.to_string(),
                            });
                        }
                    }
                    _ => {
                        counters.frames_malformed.fetch_add(1, Ordering::Relaxed);
                        events.warn(format!(
                            "operator {op}: calibration refused (not a valid file of {op})"
                        ));
                    }
                }
            })
            .wait()
            .map_err(|e| anyhow!("calibration subscriber: {e}"))?
    };

    // Publisher thread.
    let pub_rec_stats = sink.as_ref().map(|s| s.stats.clone());
    let telemetry: Arc<ArrayQueue<Telemetry>> = Arc::new(ArrayQueue::new(512));
    let pub_stop = Arc::new(AtomicBool::new(false));
    let log_pub = session
        .declare_publisher(cfg.robot.state_log())
        .wait()
        .map_err(|e| anyhow!("{e}"))?;
    let pub_handle = {
        let telemetry = telemetry.clone();
        let pub_stop = pub_stop.clone();
        let events = events.clone();
        let log_sink = sink.clone();
        let counters = counters.clone();
        let robot = cfg.robot.clone();
        let lease = lease.clone();
        std::thread::Builder::new()
            .name("dexlink-publish".into())
            .spawn(move || {
                let mut last_status = Instant::now();
                let mut latest: Option<Telemetry> = None;
                let drain_events = || {
                    while let Some(e) = events.queue.pop() {
                        eprintln!("[{:?}] {}", e.level, e.text);
                        if let Some(s) = &log_sink {
                            s.log(e.clone());
                        }
                        if let Ok(b) = encode(&Message::Log(e)) {
                            let _ = log_pub.put(b).wait();
                        }
                    }
                };
                while !pub_stop.load(Ordering::Acquire) {
                    drain_events();
                    while let Some(t) = telemetry.pop() {
                        latest = Some(t);
                        let msg = Message::Contact(ContactState {
                            robot: robot.clone(),
                            time_ns: t.time_ns,
                            tick: t.tick,
                            fingers: t.fingers.to_vec(),
                        });
                        if let Ok(b) = encode(&msg) {
                            let _ = contact_pub.put(b).wait();
                        }
                    }
                    if last_status.elapsed() >= Duration::from_millis(100) {
                        last_status = Instant::now();
                        let (staleness, target, t_ns, tick) = latest
                            .map_or((Staleness::Hold, 0.0, 0, 0), |t| {
                                (t.staleness, t.buffer_target_ms, t.time_ns, t.tick)
                            });
                        let (lat50, lat99, loop99, late) = latest.map_or((0.0, 0.0, 0.0, 0), |t| {
                            (
                                t.latency_p50_us,
                                t.latency_p99_us,
                                t.loop_period_error_p99_us,
                                t.frames_late,
                            )
                        });
                        let dropped_records = pub_rec_stats
                            .as_ref()
                            .map_or(0, |s| s.dropped.load(Ordering::Relaxed));
                        let holder = lease
                            .lock()
                            .unwrap_or_else(|p| p.into_inner())
                            .holder(mono())
                            .cloned();
                        let msg = Message::Status(StationStatus {
                            robot: robot.clone(),
                            time_ns: t_ns,
                            staleness,
                            mode: dexlink_common::wire::ControlMode::Proposed,
                            lease_holder: holder,
                            epoch: 0,
                            ticks: tick,
                            missed_deadlines: counters.missed_deadlines.load(Ordering::Relaxed),
                            loop_period_error_p99_us: loop99,
                            frames_received: counters.frames_received.load(Ordering::Relaxed),
                            frames_rejected: counters.frames_malformed.load(Ordering::Relaxed)
                                + counters.frames_foreign.load(Ordering::Relaxed)
                                + counters.frames_out_of_range.load(Ordering::Relaxed)
                                + counters.frames_implausible.load(Ordering::Relaxed),
                            frames_late: late,
                            buffer_target_ms: target,
                            latency_p50_us: lat50,
                            latency_p99_us: lat99,
                            dropped_records,
                        });
                        if let Ok(b) = encode(&msg) {
                            let _ = status_pub.put(b).wait();
                        }
                    }
                    std::thread::sleep(Duration::from_millis(5));
                }
                drain_events();
            })?
    };

    // Control thread.
    let rec_stats = sink.as_ref().map(|s| s.stats.clone());
    let control = {
        let counters = counters.clone();
        let incoming = incoming.clone();
        let liveliness_lost = liveliness_lost.clone();
        let stop = stop.clone();
        let cfg = cfg.clone();
        let telemetry = telemetry.clone();
        let events = events.clone();
        std::thread::Builder::new()
            .name("dexlink-control".into())
            .spawn(move || -> Result<ControlResult> {
                if cfg.realtime {
                    eprintln!("{}", crate::realtime::apply(80, None).line);
                } else {
                    eprintln!("control thread: normal priority, not pinned (--no-realtime)");
                }
                let hand = HandModel::default_hand();
                let driver = SimDriver::new(&hand, Some(&cfg.object), cfg.sim.clone())?;
                let controller =
                    crate::control::Controller::new(hand.clone(), cfg.control.clone())?;
                let mut lock = Lockstep::new(controller, driver);
                let mut jb = JitterBuffer::new(n, cfg.jitter);
                let mut st = StalenessMachine::new(cfg.staleness);
                let mut ops = FingerMap::splat(
                    n,
                    OperatorSample {
                        x_o: Vec3::zeros(),
                        valid: false,
                        q_o: None,
                    },
                );
                let mut latencies = Histogram::new();
                let mut period_err = Histogram::new();
                let mut live_stats = [0.0f64; 3];
                let mut tick_work = Histogram::new();
                let mut pen = [0.0f64, f64::INFINITY, f64::NEG_INFINITY];
                let mut last_received = [[0.0; 3]; 3];
                let mut last_latency = 0.0;
                let mut released = false;
                let mut grasp_since: Option<u64> = None;
                let start_obj = Vec3::from(cfg.object.start_position_mm);
                let mut dropped = false;
                const PERIOD_NS: u64 = 4_000_000;
                let start = Instant::now();
                let mut next_ns = crate::realtime::monotonic_ns() + PERIOD_NS;
                let mut tick = 0u64;
                let mut last_epoch = None;
                loop {
                    // absolute-time sleep: the deadline does not move with preemptions
                    crate::realtime::sleep_until_ns(next_ns);
                    let woke_ns = crate::realtime::monotonic_ns();
                    let woke = Instant::now();
                    let err_us = woke_ns.saturating_sub(next_ns) as f64 * 1e-3;
                    period_err.record(err_us);
                    if woke_ns > next_ns + PERIOD_NS {
                        counters.missed_deadlines.fetch_add(1, Ordering::Relaxed);
                        next_ns = woke_ns; // resynchronise instead of bursting
                    }
                    next_ns += PERIOD_NS;
                    if stop.load(Ordering::Acquire)
                        || cfg
                            .duration_s
                            .is_some_and(|d| start.elapsed().as_secs_f64() >= d)
                    {
                        break;
                    }
                    let now_ns = (woke - start).as_nanos() as u64;
                    while let Some(inc) = incoming.pop() {
                        if last_epoch != Some(inc.frame.epoch) {
                            // a new operator session (epoch) is an explicit re-arm
                            st.rearm();
                            last_epoch = Some(inc.frame.epoch);
                        }
                        match jb.push(inc.frame, inc.arrival_mono_ns) {
                            Pushed::Accepted | Pushed::NewEpoch => {
                                st.on_frame(inc.arrival_mono_ns);
                                latencies.record(inc.latency_us);
                                last_latency = inc.latency_us;
                                for i in 0..n {
                                    last_received[i] = [
                                        inc.frame.pos[i].x,
                                        inc.frame.pos[i].y,
                                        inc.frame.pos[i].z,
                                    ];
                                }
                            }
                            _ => {}
                        }
                    }
                    let mono_now = t0.elapsed().as_nanos() as u64;
                    let p = jb.playout(mono_now);
                    let alarms = Alarms {
                        liveliness_lost: liveliness_lost.load(Ordering::Acquire),
                        ..Alarms::default()
                    };
                    let before = st.state;
                    let (state, fed) = if p.kind == PlayoutKind::Underrun
                        && st.state == Staleness::Hold
                        && last_epoch.is_none()
                    {
                        // no operator yet: hold the robot where it is
                        st.update(mono_now, &lock.output_positions(), p.kind, alarms)
                    } else {
                        st.update(mono_now, &p.positions, p.kind, alarms)
                    };
                    if state != before {
                        counters.staleness_events.fetch_add(1, Ordering::Relaxed);
                        let why = match state {
                            Staleness::Live => "fresh frames",
                            Staleness::Hold => "the stream stalled: underrun, or no new frame",
                            Staleness::Safe if alarms.liveliness_lost => "operator liveliness lost",
                            Staleness::Safe => "no frame for the SAFE timeout, or an alarm",
                        };
                        let text = format!("staleness {before:?} -> {state:?} ({why})");
                        if state == Staleness::Live {
                            events.info(text);
                        } else {
                            events.warn(text);
                        }
                    }
                    counters.state.store(state as u64, Ordering::Relaxed);
                    let have_cmd = last_epoch.is_some();
                    for i in 0..n {
                        ops.as_mut_slice()[i] = OperatorSample {
                            x_o: fed.as_slice()[i],
                            valid: have_cmd && (state != Staleness::Live || p.valid.as_slice()[i]),
                            q_o: None,
                        };
                    }
                    let out = *lock.step(&ops)?;
                    tick += 1;
                    counters.ticks.store(tick, Ordering::Relaxed);
                    // the fixture lets go once the grasp has held for half a second
                    if !released {
                        if out.n_grasping >= 2 {
                            let since = *grasp_since.get_or_insert(tick);
                            if tick - since > 125 {
                                lock.driver.sim.release_object();
                                released = true;
                                events.info(format!(
                                    "fixture released the object ({} fingers grasping)",
                                    out.n_grasping
                                ));
                            }
                        } else {
                            grasp_since = None;
                        }
                    }
                    let r = *lock.driver.sim.reading();
                    if released && !dropped && (r.object_position_mm - start_obj).norm() > 40.0 {
                        dropped = true;
                        events.push(
                            dexlink_common::wire::Level::Error,
                            "the object left the hand (40 mm from its start)".into(),
                        );
                    }
                    for i in [0usize, 2] {
                        let o = &out.fingers.as_slice()[i];
                        if o.grasping {
                            pen[0] = pen[0].max(o.p_xo);
                            pen[1] = pen[1].min(o.p_xg);
                            pen[2] = pen[2].max(o.p_xg);
                        }
                    }
                    let f = out.fingers.as_slice();
                    let a = |v: &Vec3| [v.x, v.y, v.z];
                    if let Some(s) = &sink {
                        let q = ::nalgebra::UnitQuaternion::from_rotation_matrix(
                            &::nalgebra::Rotation3::from_matrix_unchecked(r.object_rotation),
                        );
                        s.push(TickRecord {
                            time_ns: now_ns,
                            tick,
                            staleness: state,
                            x_o_received: last_received,
                            x_o_played: [0, 1, 2].map(|i| a(&fed.as_slice()[i])),
                            x_g: [0, 1, 2].map(|i| a(&f[i].x_g)),
                            x_r: [0, 1, 2].map(|i| a(&f[i].x_r)),
                            normal: [0, 1, 2].map(|i| a(&f[i].normal)),
                            f_act: [0, 1, 2].map(|i| a(&f[i].f_act)),
                            f_cmd: [0, 1, 2].map(|i| a(&f[i].f_cmd)),
                            p_xo: [0, 1, 2].map(|i| f[i].p_xo),
                            p_xg: [0, 1, 2].map(|i| f[i].p_xg),
                            grasping: [0, 1, 2].map(|i| f[i].grasping),
                            in_contact: [0, 1, 2].map(|i| f[i].in_contact),
                            q: [0, 1, 2].map(|i| lock.state.fingers.as_slice()[i].q),
                            q_cmd: [0, 1, 2].map(|i| f[i].q_cmd),
                            tau: [0, 1, 2].map(|i| f[i].tau),
                            buffer_target_ms: p.target_ms,
                            buffer_delay_ms: p.delay_ms,
                            latency_us: last_latency,
                            period_error_us: err_us,
                            object_position_mm: a(&r.object_position_mm),
                            object_quat_xyzw: [q.i, q.j, q.k, q.w],
                        });
                    }
                    if tick.is_multiple_of(3) {
                        let fingers = [0, 1, 2].map(|i| FingerContact {
                            finger: FingerId::new(i).expect("i < 3"),
                            in_contact: f[i].in_contact,
                            grasping: f[i].grasping,
                            x_r: a(&f[i].x_r),
                            x_o: a(&f[i].x_o),
                            x_g: a(&f[i].x_g),
                            normal: a(&f[i].normal),
                            f_act: a(&f[i].f_act),
                            f_cmd: a(&f[i].f_cmd),
                            p_xo: f[i].p_xo,
                            p_xg: f[i].p_xg,
                        });
                        let _ = telemetry.push(Telemetry {
                            time_ns: now_ns,
                            tick,
                            staleness: state,
                            fingers,
                            buffer_target_ms: p.target_ms,
                            latency_p50_us: live_stats[0],
                            latency_p99_us: live_stats[1],
                            loop_period_error_p99_us: live_stats[2],
                            frames_late: jb.counters.late,
                        });
                    }
                    if tick.is_multiple_of(250) {
                        live_stats = [
                            latencies.quantile(0.5),
                            latencies.quantile(0.99),
                            period_err.quantile(0.99),
                        ];
                    }
                    // the tick's own work, wake-up to here: what a missed deadline is made of
                    tick_work.record(woke.elapsed().as_secs_f64() * 1e6);
                }
                Ok((latencies, period_err, tick_work, pen, dropped, st.state))
            })?
    };
    let (lat, perr, work, pen, dropped, final_state) = control
        .join()
        .map_err(|_| anyhow!("the control thread panicked"))??;
    pub_stop.store(true, Ordering::Release);
    let _ = pub_handle.join();
    clock_stop.store(true, Ordering::Release);
    let _ = clock_handle.join();
    let clock = {
        let c = clock.lock().unwrap_or_else(|p| p.into_inner());
        ClockSummary {
            exchanges: c.exchanges,
            estimate: c.estimate(dexlink_operator_station::publish::wall_ns()),
        }
    };
    rec_stop.store(true, Ordering::Release);
    let (records_written, dropped_records) = match (rec_handle, &rec_stats) {
        (Some(h), Some(s)) => {
            let n = h.join().map_err(|_| anyhow!("the recorder panicked"))??;
            (n, s.dropped.load(Ordering::Relaxed))
        }
        _ => (0, 0),
    };
    drop(sub);
    drop(live_sub);
    drop(cal_sub);
    let c = &counters;
    Ok(RunSummary {
        frames_received: c.frames_received.load(Ordering::Relaxed),
        frames_rejected: c.frames_malformed.load(Ordering::Relaxed)
            + c.frames_foreign.load(Ordering::Relaxed)
            + c.frames_out_of_range.load(Ordering::Relaxed)
            + c.frames_implausible.load(Ordering::Relaxed),
        xo_penetration_max_mm: if pen[0].is_finite() { pen[0] } else { 0.0 },
        xg_penetration_min_mm: if pen[1].is_finite() { pen[1] } else { 0.0 },
        xg_penetration_max_mm: if pen[2].is_finite() { pen[2] } else { 0.0 },
        latency_p50_us: lat.quantile(0.5),
        latency_p99_us: lat.quantile(0.99),
        loop_period_error_p50_us: perr.quantile(0.5),
        loop_period_error_p99_us: perr.quantile(0.99),
        loop_period_error_p999_us: perr.quantile(0.999),
        tick_work_p50_us: work.quantile(0.5),
        tick_work_p99_us: work.quantile(0.99),
        tick_work_max_us: work.quantile(1.0),
        missed_deadlines: c.missed_deadlines.load(Ordering::Relaxed),
        staleness_events: c.staleness_events.load(Ordering::Relaxed),
        dropped_records,
        records_written,
        ticks: c.ticks.load(Ordering::Relaxed),
        object_dropped: dropped,
        final_state: format!("{final_state:?}"),
        mcap_path: cfg.record.as_ref().map(|p| p.display().to_string()),
        clock,
    })
}

/// Turn a decoded command into a jitter-buffer frame, refusing positions outside the hand's
/// workspace (the codec has already refused non-finite numbers).
pub fn validate_frame(
    cmd: &dexlink_common::wire::FingertipCommand,
    n: usize,
    lo: &Vec3,
    hi: &Vec3,
) -> Option<Frame> {
    let mut f = Frame {
        epoch: cmd.epoch,
        seq: cmd.seq,
        capture_ns: cmd.capture_time_ns,
        n,
        pos: [Vec3::zeros(); MAX_FINGERS],
        valid: [false; MAX_FINGERS],
    };
    for t in &cmd.fingers {
        let i = t.finger.index();
        if i >= n {
            continue;
        }
        let p = Vec3::from(t.position_mm);
        if !(0..3).all(|k| p[k] >= lo[k] && p[k] <= hi[k]) {
            return None;
        }
        f.pos[i] = p;
        f.valid[i] = t.valid;
    }
    Some(f)
}

/// A fingertip faster than this between two accepted frames (by their capture times) is
/// implausible for a human hand (peaks are about 1-2 m/s): the frame is refused, mm/s.
pub const MAX_FINGERTIP_SPEED_MM_S: f64 = 3000.0;

/// Refuses frames whose fingertips moved implausibly fast since the last accepted frame of
/// the same epoch (a glitching glove, a bad calibration step). Speeds come from the
/// operator's capture times, so clock offset and network jitter do not enter. Frames older
/// than the last accepted one (reordered) are passed to the jitter buffer unchecked; a new
/// epoch starts afresh. A real fast move is accepted again as soon as enough time has
/// passed for it to be plausible.
#[derive(Clone, Debug)]
pub struct SpeedGate {
    max_mm_s: f64,
    last: Option<Frame>,
}

impl SpeedGate {
    pub fn new(max_mm_s: f64) -> SpeedGate {
        SpeedGate {
            max_mm_s,
            last: None,
        }
    }

    pub fn accept(&mut self, f: &Frame) -> bool {
        let Some(last) = &self.last else {
            self.last = Some(*f);
            return true;
        };
        if f.epoch != last.epoch {
            self.last = Some(*f);
            return true;
        }
        if f.seq <= last.seq || f.capture_ns <= last.capture_ns {
            return true;
        }
        let dt = (f.capture_ns - last.capture_ns) as f64 * 1e-9;
        let n = f.n.min(last.n);
        let fast = (0..n).any(|i| {
            f.valid[i] && last.valid[i] && (f.pos[i] - last.pos[i]).norm() > self.max_mm_s * dt
        });
        if fast {
            return false;
        }
        // a finger that was lost keeps its last known position for the next check
        let mut next = *f;
        for i in 0..n {
            if !f.valid[i] && last.valid[i] {
                next.pos[i] = last.pos[i];
                next.valid[i] = true;
            }
        }
        self.last = Some(next);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::Histogram;

    #[test]
    fn speed_gate_refuses_jumps_and_heals() {
        use super::{Frame, SpeedGate};
        use dexlink_common::{MAX_FINGERS, Vec3};
        let frame = |epoch: u32, seq: u64, t_ms: u64, x: f64| Frame {
            epoch,
            seq,
            capture_ns: t_ms * 1_000_000,
            n: 3,
            pos: [Vec3::new(x, 0.0, -50.0); MAX_FINGERS],
            valid: [true; MAX_FINGERS],
        };
        let mut g = SpeedGate::new(3000.0);
        assert!(g.accept(&frame(1, 0, 0, 0.0)));
        // 10 mm in 10 ms = 1 m/s: fine
        assert!(g.accept(&frame(1, 1, 10, 10.0)));
        // 100 mm in 10 ms = 10 m/s: refused
        assert!(!g.accept(&frame(1, 2, 20, 110.0)));
        // reordered old frame: passed on unchecked (the jitter buffer sorts it out)
        assert!(g.accept(&frame(1, 0, 0, 0.0)));
        // the same far position 40 ms after the last accepted one: 2.5 m/s, accepted
        assert!(g.accept(&frame(1, 3, 50, 110.0)));
        // a new epoch starts afresh
        assert!(g.accept(&frame(2, 0, 60, -100.0)));
        // a lost finger keeps its last position for the check
        let mut lost = frame(2, 1, 70, 0.0);
        lost.valid = [false; MAX_FINGERS];
        assert!(g.accept(&lost));
        assert!(!g.accept(&frame(2, 2, 80, 100.0)), "200 mm in 20 ms");
    }

    #[test]
    fn histogram_quantiles() {
        let mut h = Histogram::new();
        assert_eq!(h.quantile(0.5), 0.0);
        for us in 1..=1000 {
            h.record(us as f64);
        }
        assert_eq!(h.quantile(0.5), 501.0);
        assert_eq!(h.quantile(0.99), 990.0);
        h.record(1e9);
        h.record(f64::NAN);
        assert_eq!(
            h.quantile(1.0),
            Histogram::MAX_US as f64,
            "overflow lands in the last bin"
        );
    }
}
