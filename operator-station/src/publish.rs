//! The operator's Zenoh publisher: one frame per glove sample, paced at the source's own
//! timestamps with absolute-time sleeps, under the control lease's token.
//!
//! It watches what the robot does with its stream ([`RobotView`], from the robot's status).
//! It believes a status naming it the holder only with the proof of its own grant
//! ([`dexlink_common::wire::StationStatus::proves`]); any other status (forged, or the lease really lost: expired
//! in a partition, released, the robot restarted) changes nothing by itself: when no proved
//! status has come for a while, it asks the robot, whose `Acquire` renews a lease that is
//! still hers and grants a lost one afresh. When another operator holds the lease it says so
//! on stderr; [`Sent::verdict`] fails the run (a non-zero exit) when the robot did not take
//! its stream, counted from proved statuses only.

use crate::source::GloveSource;
use anyhow::{Context as _, Result, anyhow};
use dexlink_common::wire::{
    FingertipCommand, FingertipTarget, LeaseReply, LeaseRequest, Message, Staleness,
};
use dexlink_common::{FingerId, OperatorId, RobotId, decode, encode};
use dexlink_link::{HostClock, SessionConfig, wall_ns};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// A status older than this says nothing of the robot (it publishes at 10 Hz).
const STATUS_FRESH: Duration = Duration::from_secs(1);

/// What a publishing run did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Sent {
    pub frames: u64,
    /// Frames the robot's statuses do not count as accepted from this station: the sum of
    /// the increments of their `frames_received` while they showed this station holding
    /// the lease (a restarted robot counts from zero), against the frames sent.
    pub unconfirmed: u64,
    /// Grants after the first (the lease came back after it was lost, or a robot SAFE
    /// under it was re-armed).
    pub reacquired: u64,
}

impl Sent {
    /// The last line the operator station prints (the demo and the tests parse it).
    pub fn line(&self) -> String {
        format!(
            "frames_sent {} frames_unconfirmed {} lease_reacquired {}",
            self.frames, self.unconfirmed, self.reacquired
        )
    }

    /// An error when the robot did not take the stream: its statuses counted more than 5 %
    /// of the frames as not accepted from this station.
    pub fn verdict(&self, robot: &RobotId) -> Result<()> {
        if self.frames > 0 && self.unconfirmed * 20 > self.frames {
            return Err(anyhow!(
                "robot {robot} did not play this stream: {} of {} frames were not accepted by it, by its status",
                self.unconfirmed,
                self.frames
            ));
        }
        Ok(())
    }
}

/// The robot as its status shows it, and our lease.
#[derive(Debug)]
struct RobotView {
    /// The latest status proved to be the robot's under our grant: when it came.
    proved: Mutex<Option<Instant>>,
    /// Statuses that named this station without the proof of its grant.
    unproved: AtomicU64,
    /// The current grant's token (0: none) and when it was granted.
    token: AtomicU64,
    granted: Mutex<Option<Instant>>,
    grants: AtomicU64,
    /// Since when the robot's status shows it SAFE under our lease (a partition outlived
    /// its SAFE timeout, not our lease): the keeper re-arms it by acquiring again.
    safe_since: Mutex<Option<Instant>>,
    /// The robot's last `frames_received`, and the frames its statuses counted accepted
    /// while they showed us holding the lease.
    received: Mutex<(Option<u64>, u64)>,
    stop: AtomicBool,
}

impl RobotView {
    fn new() -> RobotView {
        RobotView {
            proved: Mutex::new(None),
            unproved: AtomicU64::new(0),
            token: AtomicU64::new(0),
            granted: Mutex::new(None),
            grants: AtomicU64::new(0),
            safe_since: Mutex::new(None),
            received: Mutex::new((None, 0)),
            stop: AtomicBool::new(false),
        }
    }

    /// Whether the robot, by a proved status newer than our grant, shows us holding the
    /// lease: `Some(false)` when no proved status came for [`STATUS_FRESH`], `None` while
    /// nothing newer than the grant has come.
    fn holds(&self) -> Option<bool> {
        let granted = *self.granted.lock().unwrap_or_else(|p| p.into_inner());
        let proved = *self.proved.lock().unwrap_or_else(|p| p.into_inner());
        let now = Instant::now();
        match (proved, granted) {
            (_, None) => Some(false),
            (Some(at), Some(g)) if at > g => Some(now.duration_since(at) < STATUS_FRESH),
            (_, Some(g)) if now.duration_since(g) > STATUS_FRESH => Some(false),
            _ => None,
        }
    }

    /// The robot answered an `Acquire` with `token`: a renewal when it is the one we hold
    /// (the wait for a proved status starts again), else a new grant. Returns whether new.
    fn answered(&self, token: u64) -> bool {
        if token == self.token.load(Ordering::Acquire) {
            *self.granted.lock().unwrap_or_else(|p| p.into_inner()) = Some(Instant::now());
            return false;
        }
        self.granted(token);
        true
    }

    fn granted(&self, token: u64) {
        self.token.store(token, Ordering::Release);
        *self.granted.lock().unwrap_or_else(|p| p.into_inner()) = Some(Instant::now());
        self.grants.fetch_add(1, Ordering::Relaxed);
    }
}

/// Ask for the lease; `Ok(None)` when someone else holds it.
fn acquire(
    session: &zenoh::Session,
    cfg: &PublishConfig,
) -> Result<std::result::Result<u64, Option<OperatorId>>> {
    let req = LeaseRequest::Acquire {
        operator: cfg.operator.clone(),
        epoch: cfg.epoch,
    };
    // the first request of a session can go unanswered while its links come up (a second,
    // best-effort link, a lossy path): three tries before giving up
    let mut tries = 0;
    let reply = loop {
        tries += 1;
        match dexlink_link::lease::request(session, &cfg.robot, &cfg.operator, req.clone()) {
            Ok(r) => break r,
            Err(e) if tries >= 3 => return Err(e.into()),
            Err(e) => eprintln!("{e}; asking again"),
        }
    };
    match reply {
        LeaseReply::Granted { token, holder, .. } if holder == cfg.operator => Ok(Ok(token)),
        LeaseReply::Granted { holder, .. } => Ok(Err(Some(holder))),
        LeaseReply::Denied { holder } => Ok(Err(holder)),
        LeaseReply::Released => Err(anyhow!("unexpected lease reply")),
    }
}

/// Denied this long at the start, the station gives up: a lease held a moment (a squatter,
/// or an operator on its way out) does not keep it out, one held on does.
const FIRST_GRANT_PATIENCE: Duration = Duration::from_secs(3);

/// The first grant, asked again every 250 ms while denied for up to
/// [`FIRST_GRANT_PATIENCE`]; then up to 500 ms for the first proved status, which sets the
/// base of the robot's count of our frames before the stream starts.
fn first_grant(session: &zenoh::Session, cfg: &PublishConfig, view: &RobotView) -> Result<()> {
    let since = Instant::now();
    loop {
        match acquire(session, cfg)? {
            Ok(token) => {
                view.granted(token);
                break;
            }
            Err(_) if since.elapsed() < FIRST_GRANT_PATIENCE => {
                std::thread::sleep(Duration::from_millis(250));
            }
            Err(holder) => {
                return Err(anyhow!(
                    "robot {} is held by {}; ask its operator to release or hand over the lease",
                    cfg.robot,
                    holder
                        .map(|h| h.to_string())
                        .unwrap_or_else(|| "nobody (refused)".into())
                ));
            }
        }
    }
    let until = Instant::now() + Duration::from_millis(500);
    while view
        .received
        .lock()
        .unwrap_or_else(|p| p.into_inner())
        .0
        .is_none()
        && Instant::now() < until
    {
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(())
}

/// SAFE under our lease this long, while we stream, is re-armed (the robot needs an
/// explicit "follow me again" after a gap longer than its SAFE timeout; the operator is
/// at the glove, its stream live).
const REARM_AFTER: Duration = Duration::from_secs(1);

/// The lease keeper: while the run lasts, ask the robot again when no proved status has
/// come (its `Acquire` renews a lease still ours, grants a lost one afresh), re-arm a robot
/// whose proved status shows it SAFE under our lease while we stream, and say on stderr
/// who holds the lease when someone else does.
fn keep_lease(session: zenoh::Session, cfg: PublishConfig, view: Arc<RobotView>) {
    let mut said: Option<Option<OperatorId>> = None;
    while !view.stop.load(Ordering::Acquire) {
        std::thread::sleep(Duration::from_millis(200));
        let safe_for = view
            .safe_since
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .map(|t| t.elapsed());
        let holds = view.holds();
        let rearm = holds == Some(true) && safe_for.is_some_and(|d| d > REARM_AFTER);
        if !rearm && holds != Some(false) {
            continue;
        }
        if rearm {
            *view.safe_since.lock().unwrap_or_else(|p| p.into_inner()) = None;
        }
        match acquire(&session, &cfg) {
            Ok(Ok(token)) => {
                let new = view.answered(token);
                if rearm {
                    if !new {
                        // a renewal that re-armed the robot counts as a grant
                        view.grants.fetch_add(1, Ordering::Relaxed);
                    }
                    eprintln!(
                        "robot {}: SAFE under this station's lease (a gap in the stream): re-armed",
                        cfg.robot
                    );
                } else if new {
                    eprintln!("robot {}: control lease re-acquired", cfg.robot);
                }
                said = None;
            }
            Ok(Err(holder)) if said.as_ref() != Some(&holder) => {
                eprintln!(
                    "robot {}: the control lease is held by {}; this station's frames are refused",
                    cfg.robot,
                    holder.as_ref().map_or("nobody".into(), |h| h.to_string())
                );
                said = Some(holder);
            }
            Ok(Err(_)) => {}
            Err(e) if said.is_none() => {
                eprintln!("{e:#}");
                said = Some(None);
            }
            Err(_) => {}
        }
    }
}

/// How to reach the robot.
#[derive(Clone, Debug)]
pub struct PublishConfig {
    pub robot: RobotId,
    pub operator: OperatorId,
    /// The Zenoh session: endpoints to connect to (e.g. `tcp/127.0.0.1:7447`) or listen on,
    /// and an optional Zenoh config file.
    pub session: SessionConfig,
    /// Session epoch (sequence numbers restart at 0 in each).
    pub epoch: u32,
    /// Wait this long for the robot before sending, s.
    pub warmup_s: f64,
    /// Ask the robot for the control lease first (and release it at the end). Off only to
    /// test how a robot treats an operator that sends without one.
    pub acquire_lease: bool,
    /// Glove → robot hand frame calibration, applied to every frame and sent to the robot
    /// at the start of the session.
    pub calibration: crate::calibration::Calibration,
    /// The clock that stamps capture times and answers the robot's clock exchanges: this
    /// host's ([`HostClock::real`]), or one set off and drifting, to emulate an operator
    /// host whose clock is wrong.
    pub clock: HostClock,
    /// Send the stream best effort, so that a session with a best-effort link (UDP,
    /// `?rel=0`, `max_links` 2) carries it there (experimental, with the `udp` feature; see
    /// `lab/FINDINGS.md`, "UDP for the command stream"); off, or without the feature, it
    /// is reliable, on whatever link there is.
    pub best_effort: bool,
}

/// The robot's statuses, into `view`: only those proved for our grant count (module doc).
fn watch_robot(
    session: &zenoh::Session,
    cfg: &PublishConfig,
    view: &Arc<RobotView>,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    let view = view.clone();
    let (robot, me) = (cfg.robot.clone(), cfg.operator.clone());
    session
        .declare_subscriber(cfg.robot.state_status())
        .callback(move |sample| {
            let Ok(Message::Status(st)) = decode(&sample.payload().to_bytes()) else {
                return;
            };
            if st.robot != robot || st.lease_holder.as_ref() != Some(&me) {
                return;
            }
            // only the robot, which drew our token, can prove a status for it
            if !st.proves(&me, view.token.load(Ordering::Acquire)) {
                view.unproved.fetch_add(1, Ordering::Relaxed);
                return;
            }
            {
                let mut rx = view.received.lock().unwrap_or_else(|p| p.into_inner());
                // the first proved status sets the base; a counter that went down is
                // a restarted robot, counting from 0
                if let Some(last) = rx.0 {
                    let base = if last <= st.frames_received { last } else { 0 };
                    rx.1 += st.frames_received - base;
                }
                rx.0 = Some(st.frames_received);
            }
            let mut since = view.safe_since.lock().unwrap_or_else(|p| p.into_inner());
            *since = (st.staleness == Staleness::Safe).then(|| since.unwrap_or_else(Instant::now));
            drop(since);
            *view.proved.lock().unwrap_or_else(|p| p.into_inner()) = Some(Instant::now());
        })
        .wait()
        .map_err(anyhow::Error::from_boxed)
        .context("status subscriber")
}

/// The wire frame of glove frame `f`, the `seq`th of the session: its fingertips in the
/// robot hand's frame (the calibration applied), captured at `capture_wall_ns` on this
/// host's wall clock, under the grant's `token`.
fn frame_message(
    cfg: &PublishConfig,
    f: &crate::source::GloveFrame,
    seq: u64,
    capture_wall_ns: u64,
    token: u64,
) -> Message {
    let fingers = (0..f.n)
        .map(|k| {
            let p = cfg.calibration.apply(k, &f.pos[k]);
            FingertipTarget {
                finger: FingerId::new(k).expect("k < MAX_FINGERS"),
                position_mm: [p.x, p.y, p.z],
                valid: f.valid[k],
            }
        })
        .collect();
    Message::Fingertips(FingertipCommand {
        robot: cfg.robot.clone(),
        operator: cfg.operator.clone(),
        epoch: cfg.epoch,
        seq,
        // the frame's own time on this station's clock (not the moment it is sent: a
        // publisher that falls behind sends late frames back to back, and their capture
        // times must still be 10 ms apart for the robot's jitter buffer and speed check)
        capture_time_ns: cfg.clock.at(capture_wall_ns),
        lease_token: token,
        fingers,
    })
}

/// Publish `source` to the robot; returns what was sent (see [`Sent::verdict`]).
pub fn run(cfg: &PublishConfig, source: &mut dyn GloveSource) -> Result<Sent> {
    let session = cfg.session.open()?;
    let _token = session
        .liveliness()
        .declare_token(cfg.robot.operator_liveliness(&cfg.operator))
        .wait()
        .map_err(anyhow::Error::from_boxed)
        .context("liveliness token")?;
    // answer the robot's clock-sync exchanges: t1 on receipt, t2 on reply (this clock)
    let _clock = dexlink_link::clock::serve(&session, &cfg.robot, &cfg.operator, cfg.clock)?;
    let view = Arc::new(RobotView::new());
    let _status = watch_robot(&session, cfg, &view)?;
    let publisher = session
        .declare_publisher(cfg.robot.cmd_fingertips(&cfg.operator))
        .congestion_control(zenoh::qos::CongestionControl::Drop)
        .priority(zenoh::qos::Priority::RealTime)
        .express(true);
    #[cfg(feature = "udp")]
    let publisher = publisher.reliability(if cfg.best_effort {
        zenoh::qos::Reliability::BestEffort
    } else {
        zenoh::qos::Reliability::Reliable
    });
    let publisher = publisher
        .wait()
        .map_err(anyhow::Error::from_boxed)
        .context("publisher")?;
    std::thread::sleep(Duration::from_secs_f64(cfg.warmup_s.max(0.0)));
    if cfg.acquire_lease {
        first_grant(&session, cfg, &view)?;
    }
    let keeper = cfg.acquire_lease.then(|| {
        let (s, c, v) = (session.clone(), cfg.clone(), view.clone());
        std::thread::spawn(move || keep_lease(s, c, v))
    });
    // the session's calibration, for the robot's recording
    session
        .put(
            cfg.robot.session_calibration(&cfg.operator),
            cfg.calibration.text.as_bytes().to_vec(),
        )
        .wait()
        .map_err(anyhow::Error::from_boxed)
        .context("sending the calibration")?;
    let start = Instant::now();
    let start_wall = wall_ns();
    let mut sent = Sent::default();
    while let Some(f) = source.next_frame() {
        // a source's time that no clock can hold is skipped, never a panic
        let Some(due) = Duration::try_from_secs_f64(f.t_s.max(0.0))
            .ok()
            .and_then(|d| start.checked_add(d))
        else {
            continue;
        };
        let now = Instant::now();
        if due > now {
            std::thread::sleep(due - now);
        }
        let capture = start_wall.saturating_add((f.t_s.max(0.0) * 1e9) as u64);
        let token = view.token.load(Ordering::Acquire);
        let msg = frame_message(cfg, &f, sent.frames, capture, token);
        let bytes = encode(&msg)?;
        publisher
            .put(bytes)
            .wait()
            .map_err(anyhow::Error::from_boxed)
            .context("publishing")?;
        sent.frames += 1;
    }
    view.stop.store(true, Ordering::Release);
    if let Some(k) = keeper {
        let _ = k.join();
    }
    sent.reacquired = view.grants.load(Ordering::Relaxed).saturating_sub(1);
    let unproved = view.unproved.load(Ordering::Relaxed);
    if unproved > 0 {
        eprintln!(
            "robot {}: {unproved} statuses named this station without the proof of its grant (not the robot's, or of an earlier grant): ignored",
            cfg.robot
        );
    }
    // let the last frames land before the lease goes and the session closes (samples and
    // queries travel apart; closing at once can cut the last sample off), and a status or
    // two count them
    std::thread::sleep(Duration::from_millis(300));
    if cfg.acquire_lease {
        let accepted = view.received.lock().unwrap_or_else(|p| p.into_inner()).1;
        sent.unconfirmed = sent.frames.saturating_sub(accepted);
    }
    if cfg.acquire_lease {
        let _ = dexlink_link::lease::request(
            &session,
            &cfg.robot,
            &cfg.operator,
            LeaseRequest::Release {
                operator: cfg.operator.clone(),
            },
        );
    }
    Ok(sent)
}

/// Replay a recording, CSV or a robot station's MCAP (`None`: the bundled CSV) with the settings `cfg`; returns the
/// what was sent. What both `operator-station replay` and the demo's operator process run.
/// A joint-angle recording goes through the operator hand model `hand` (default: the bundled
/// human hand).
pub fn replay(
    file: Option<&std::path::Path>,
    hand: Option<&dexlink_common::HandModel>,
    cfg: &PublishConfig,
) -> Result<Sent> {
    let bytes = match file {
        Some(p) => std::fs::read(p).with_context(|| format!("reading {}", p.display()))?,
        None => crate::BUNDLED_RECORDING.as_bytes().to_vec(),
    };
    let default_hand;
    let hand = match hand {
        Some(h) => h,
        None => {
            default_hand = dexlink_common::HandModel::default_hand();
            &default_hand
        }
    };
    let mut src = crate::source::CsvReplay::load(&bytes, hand).context("parsing the recording")?;
    eprintln!(
        "replaying {} frames ({:.1} s) to {}",
        src.len(),
        src.duration_s(),
        cfg.robot
    );
    run(cfg, &mut src)
}

/// Publish the scripted operator of the paper's tasks live (open-loop) with `cfg`; returns
/// what was sent.
pub fn scripted(mut src: crate::scripted::ScriptedSource, cfg: &PublishConfig) -> Result<Sent> {
    eprintln!(
        "scripted operator: {:.1} s at 100 Hz to {}",
        src.duration_s(),
        cfg.robot
    );
    run(cfg, &mut src)
}

impl PublishConfig {
    /// Settings for `robot` and `operator`, in a new epoch taken from the clock unless given.
    pub fn new(
        robot: &str,
        operator: &str,
        connect: Vec<String>,
        listen: Vec<String>,
        epoch: Option<u32>,
        acquire_lease: bool,
    ) -> Result<PublishConfig> {
        Ok(PublishConfig {
            robot: RobotId::new(robot)?,
            operator: OperatorId::new(operator)?,
            session: SessionConfig::endpoints(listen, connect),
            epoch: epoch.unwrap_or((wall_ns() / 1_000_000_000) as u32),
            warmup_s: 0.5,
            acquire_lease,
            calibration: crate::calibration::Calibration::identity(operator),
            clock: HostClock::real(),
            best_effort: false,
        })
    }
}

/// Publish the live frames of a glove bridge process (UDP datagrams on `bind`, format in
/// [`crate::source`]) until it has been quiet for `idle`; returns what was sent.
pub fn live_udp(
    bind: &str,
    idle: Duration,
    cfg: &PublishConfig,
) -> Result<(Sent, crate::source::UdpStats)> {
    live_udp_with_hand(bind, idle, None, cfg)
}

/// [`live_udp`] with the operator hand model for joint-angle (`DXQ1`) datagrams (default:
/// the bundled human hand).
pub fn live_udp_with_hand(
    bind: &str,
    idle: Duration,
    hand: Option<dexlink_common::HandModel>,
    cfg: &PublishConfig,
) -> Result<(Sent, crate::source::UdpStats)> {
    let mut src = crate::source::UdpGlove::bind(bind, idle)
        .context("binding the glove bridge socket {bind}")?;
    if let Some(h) = hand {
        src = src.with_hand(h);
    }
    eprintln!(
        "waiting for glove bridge datagrams on {} for {}",
        src.local_addr().map(|a| a.to_string()).unwrap_or_default(),
        cfg.robot
    );
    let n = run(cfg, &mut src)?;
    Ok((n, src.stats))
}
