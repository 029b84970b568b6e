//! The robot station at run time: thin threads around the [`core::StationCore`].
//!
//! - Zenoh's callbacks ([`wiring`]) hand every payload to the core's ingress half, which
//!   queues accepted frames for the control loop (bounded, lock-free);
//! - the control thread ([`threads::control`]) runs the core's control half every 4 ms on
//!   an absolute schedule and hands its records and telemetry on (bounded, lock-free);
//! - the publisher thread sends contact state (100 Hz), status (10 Hz) and the event log;
//! - the clock thread runs the clock exchange with the lease holder once a second;
//! - the recorder thread writes MCAP ([`crate::recorder`]).

pub mod budget;
pub mod core;
pub mod events;
pub mod histogram;
pub mod ingress;
pub mod loop_timing;
mod threads;
mod wiring;

use crate::driver::SimDriver;
use crate::settings::StationSettings;
use crate::sim_thread::SimThread;
use anyhow::{Context, Result};
use dexlink_common::{HandModel, RobotId};
use dexlink_link::SessionConfig;
use dexlink_sim::ObjectSpec;
use events::{Event, EventLog};
pub use histogram::Histogram;
pub use ingress::{MAX_FINGERTIP_SPEED_MM_S, SpeedGate, validate_frame};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};

/// What the station needs to run.
#[derive(Clone, Debug)]
pub struct StationConfig {
    pub robot: RobotId,
    pub link: SessionConfig,
    pub object: ObjectSpec,
    pub record: Option<PathBuf>,
    /// Serve the recorder's channels live over Foxglove's WebSocket protocol here.
    pub live: Option<std::net::SocketAddr>,
    pub settings: StationSettings,
    pub hand: HandModel,
    /// Stop after this long (s); `None`: until stopped.
    pub duration_s: Option<f64>,
    /// Ask for SCHED_FIFO and CPU pinning for the control thread (see [`crate::realtime`]).
    pub realtime: bool,
}

/// Counters shared between the threads (atomics: nobody blocks).
#[derive(Debug, Default)]
pub struct Counters {
    pub frames_received: AtomicU64,
    pub frames_rejected: AtomicU64,
    pub frames_queue_full: AtomicU64,
    pub ticks: AtomicU64,
    pub missed_deadlines: AtomicU64,
    pub staleness_events: AtomicU64,
    /// The staleness state (LIVE 0, HOLD 1, SAFE 2).
    pub state: AtomicU64,
}

/// The station's one clock: CLOCK_MONOTONIC, ns since the station started. Every thread
/// stamps with it; the publisher maps it to wall-clock time for the log records.
#[derive(Clone, Copy, Debug)]
pub struct StationClock {
    t0_ns: u64,
    wall0_ns: u64,
}

impl StationClock {
    pub fn start() -> StationClock {
        StationClock {
            t0_ns: crate::realtime::monotonic_ns(),
            wall0_ns: dexlink_link::wall_ns(),
        }
    }

    pub fn now(&self) -> u64 {
        crate::realtime::monotonic_ns().saturating_sub(self.t0_ns)
    }

    /// Station time as CLOCK_MONOTONIC (for absolute sleeps).
    pub fn to_monotonic(&self, station_ns: u64) -> u64 {
        station_ns + self.t0_ns
    }

    /// Station time as wall-clock time, ns since the Unix epoch.
    /// The wall clock at station time 0, ns since the epoch.
    pub fn wall0_ns(&self) -> u64 {
        self.wall0_ns
    }

    pub fn to_wall(&self, station_ns: u64) -> u64 {
        self.wall0_ns + station_ns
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
    /// The hand driver's counts: states received, ticks that read a state no newer than the
    /// tick before (the simulator: its step was not done in time, [`crate::sim_thread`]),
    /// commands it could not pass on.
    pub driver: crate::driver::DriverStats,
    pub staleness_events: u64,
    /// Ticks on which the motion limits held the played command back.
    pub motion_limited_ticks: u64,
    /// LIVE commands that broke a motion limit (each a HOLD with its reason).
    pub motion_breaches: u64,
    /// The largest speed (mm/s) and acceleration (mm/s²) of a LIVE command, before the
    /// limits: how close the stream came to them.
    pub peak_command_speed_mm_s: f64,
    pub peak_command_accel_mm_s2: f64,
    /// The jitter buffer's counts (received, duplicates, late, reordered, underruns,
    /// epochs).
    pub jitter: crate::jitter::JitterCounters,
    pub dropped_records: u64,
    pub records_written: u64,
    /// What the ingress refused, by kind (`frames_rejected` also counts bad calibrations).
    pub refused: ingress::IngressCounts,
    /// Log events suppressed over their kind's rate, and dropped on a full queue (of them,
    /// safety events).
    pub events_suppressed: u64,
    pub events_dropped: u64,
    pub events_dropped_safety: u64,
    /// Accepted frames dropped on a full queue to the control loop.
    pub frames_queue_full: u64,
    /// Frames of operators other than the holder dropped undecoded over their share
    /// ([`budget`]).
    pub frames_over_budget: u64,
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
    pub estimate: Option<dexlink_link::clock::Estimate>,
}

/// What every thread shares.
#[derive(Clone, Debug)]
struct Shared {
    robot: RobotId,
    clock: StationClock,
    counters: Arc<Counters>,
    events: Arc<EventLog>,
    /// Operator clock minus robot clock, ns, from the clock thread ([`NO_OFFSET`] until
    /// estimated).
    clock_offset_ns: Arc<AtomicI64>,
    /// The non-holders' share of the ingress.
    budget: Arc<budget::Budget>,
}

/// `clock_offset_ns` before the clock sync has an estimate for the lease holder.
const NO_OFFSET: i64 = i64::MIN;

/// The core of `cfg`: controller, simulated hand with its fixture on its own thread (as a
/// real hand behind its bus: [`crate::sim_thread`]), ingress.
fn build_core(cfg: &StationConfig) -> Result<core::StationCore<SimThread>> {
    let s = &cfg.settings;
    let controller = crate::control::Controller::new(cfg.hand.clone(), s.control.clone())?;
    let sim = SimDriver::new(&cfg.hand, Some(&cfg.object), s.simulator.clone())?
        .with_fixture_release(s.fixture);
    // below the control thread's priority 80: the simulator never delays a tick
    let driver = SimThread::spawn(sim, cfg.realtime.then_some(70))?;
    let ingress = ingress::Ingress::new(cfg.robot.clone(), &cfg.hand, s.lease.timeout_ms);
    Ok(core::StationCore::new(
        ingress,
        controller,
        driver,
        core::LoopSettings {
            jitter: s.jitter,
            staleness: s.staleness,
            motion: s.motion,
            hand_state: s.hand.state_limits(),
        },
    ))
}

/// The recorder and live view, when the station has either.
fn start_recorder(
    cfg: &StationConfig,
    shared: &Shared,
    stop: &Arc<AtomicBool>,
) -> Result<Option<crate::recorder::Recorder>> {
    if cfg.record.is_none() && cfg.live.is_none() {
        return Ok(None);
    }
    let rc = crate::recorder::RecorderConfig {
        path: cfg.record.clone(),
        live: cfg.live,
        wall0_ns: shared.clock.wall0_ns(),
        model: crate::recorder::view::SceneModel::new(&cfg.object, &cfg.hand),
    };
    let r = crate::recorder::start(rc, stop.clone())?;
    if let Some(port) = r.live_port {
        tracing::info!(target: "dexlink::station", "live view: Foxglove WebSocket on port {port}");
    }
    Ok(Some(r))
}

/// Run the station until `stop` is set or the duration passes, over the hand driver
/// `[hand] driver` names (chosen here, once: the loop is compiled for each).
pub fn run(
    cfg: StationConfig,
    stop: Arc<AtomicBool>,
    counters: Arc<Counters>,
) -> Result<RunSummary> {
    match cfg.settings.hand.driver {
        crate::settings::DriverKind::Sim => {
            let c = cfg.clone();
            run_with(cfg, stop, counters, move || build_core(&c))
        }
    }
}

fn run_with<D: crate::driver::HandDriver + 'static>(
    cfg: StationConfig,
    stop: Arc<AtomicBool>,
    counters: Arc<Counters>,
    build: impl FnOnce() -> Result<core::StationCore<D>> + Send + 'static,
) -> Result<RunSummary> {
    let session = cfg.link.open()?;
    let shared = Shared {
        robot: cfg.robot.clone(),
        clock: StationClock::start(),
        counters,
        events: Arc::new(EventLog::default()),
        clock_offset_ns: Arc::new(AtomicI64::new(NO_OFFSET)),
        budget: Arc::default(),
    };
    shared.events.push(
        0,
        Event::Started {
            robot: cfg.robot.to_string(),
            listen: cfg.link.listen.clone(),
            object: cfg.object.name.clone(),
        },
    );
    let rec_stop = Arc::new(AtomicBool::new(false));
    let recorder = start_recorder(&cfg, &shared, &rec_stop)?;
    let sink = recorder.as_ref().map(|r| r.sink.clone());
    let telemetry = threads::telemetry_queue();
    // the core is built on the control thread, so that the simulator's memory is that
    // thread's own (glibc's per-thread arenas); its ingress half comes back here
    let (tx, rx) = std::sync::mpsc::sync_channel(1);
    let control = threads::spawn_control(
        build,
        &shared,
        &cfg,
        sink.clone(),
        telemetry.clone(),
        stop,
        tx,
    )?;
    let Ok(ingress) = rx.recv() else {
        let e = control
            .join()
            .map_err(|_| anyhow::anyhow!("the control thread panicked"))?
            .err()
            .unwrap_or_else(|| anyhow::anyhow!("the control thread ended before it started"));
        return Err(e.context("building the station core"));
    };
    let wires = wiring::declare(&session, &shared, &ingress, sink.clone())?;
    let aux_stop = Arc::new(AtomicBool::new(false));
    let publisher = threads::spawn_publisher(
        &session,
        &shared,
        &ingress,
        sink.clone(),
        telemetry.clone(),
        aux_stop.clone(),
    )?;
    let (clock_handle, clock_state) =
        threads::spawn_clock(&session, &shared, &ingress, aux_stop.clone())?;
    let result = control
        .join()
        .map_err(|_| anyhow::anyhow!("the control thread panicked"))
        .and_then(|r| r.context("the control loop stopped"));
    // whatever ended the loop (a hand fault too), the log is published to its end and the
    // record finished before the station says so
    aux_stop.store(true, Ordering::Release);
    let _ = publisher.join();
    let _ = clock_handle.join();
    rec_stop.store(true, Ordering::Release);
    let recorded = recorder.map(|r| {
        let dropped = r.sink.stats.clone();
        r.join()
            .map(|n| (n, dropped.dropped.load(Ordering::Relaxed)))
    });
    let result = result?;
    let (records_written, dropped_records) = recorded.transpose()?.unwrap_or((0, 0));
    drop(wires);
    let clock = {
        let c = clock_state.lock().unwrap_or_else(|p| p.into_inner());
        ClockSummary {
            exchanges: c.exchanges,
            estimate: c.estimate(dexlink_link::wall_ns()),
        }
    };
    Ok(threads::summary(
        &cfg,
        &shared,
        result,
        clock,
        ingress.counts(),
        records_written,
        dropped_records,
    ))
}
