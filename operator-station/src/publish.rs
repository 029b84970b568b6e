//! The operator's Zenoh publisher: one frame per glove sample, paced at the source's own
//! timestamps with absolute-time sleeps.

use crate::source::GloveSource;
use anyhow::{Result, anyhow};
use dexlink_common::wire::{FingertipCommand, FingertipTarget, LeaseReply, LeaseRequest, Message};
use dexlink_common::{FingerId, OperatorId, RobotId, encode};
use dexlink_link::{SessionConfig, wall_ns};
use std::time::{Duration, Instant};
use zenoh::Wait;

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
}

/// Publish `source` to the robot; returns the number of frames sent.
pub fn run(cfg: &PublishConfig, source: &mut dyn GloveSource) -> Result<u64> {
    let session = cfg.session.open()?;
    let _token = session
        .liveliness()
        .declare_token(cfg.robot.operator_liveliness(&cfg.operator))
        .wait()
        .map_err(|e| anyhow!("liveliness token: {e}"))?;
    // answer the robot's clock-sync exchanges: t1 on receipt, t2 on reply (this clock)
    let _clock = dexlink_link::clock::serve(&session, &cfg.robot, &cfg.operator)?;
    let publisher = session
        .declare_publisher(cfg.robot.cmd_fingertips())
        .congestion_control(zenoh::qos::CongestionControl::Drop)
        .priority(zenoh::qos::Priority::RealTime)
        .express(true)
        .wait()
        .map_err(|e| anyhow!("publisher: {e}"))?;
    std::thread::sleep(Duration::from_secs_f64(cfg.warmup_s.max(0.0)));
    if cfg.acquire_lease {
        match dexlink_link::lease::request(
            &session,
            &cfg.robot,
            LeaseRequest::Acquire {
                operator: cfg.operator.clone(),
                epoch: cfg.epoch,
            },
        )? {
            LeaseReply::Granted { .. } => {}
            LeaseReply::Denied { holder } => {
                return Err(anyhow!(
                    "robot {} is held by {}; ask its operator to release or hand over the lease",
                    cfg.robot,
                    holder
                        .map(|h| h.to_string())
                        .unwrap_or_else(|| "nobody (refused)".into())
                ));
            }
            LeaseReply::Released => return Err(anyhow!("unexpected lease reply")),
        }
    }
    // the session's calibration, for the robot's recording
    session
        .put(
            cfg.robot.session_calibration(&cfg.operator),
            cfg.calibration.text.as_bytes().to_vec(),
        )
        .wait()
        .map_err(|e| anyhow!("sending the calibration: {e}"))?;
    let start = Instant::now();
    let start_wall = wall_ns();
    let mut seq = 0u64;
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
        let mut fingers = Vec::with_capacity(f.n);
        for k in 0..f.n {
            fingers.push(FingertipTarget {
                finger: FingerId::new(k).expect("k < MAX_FINGERS"),
                position_mm: {
                    let p = cfg.calibration.apply(k, &f.pos[k]);
                    [p.x, p.y, p.z]
                },
                valid: f.valid[k],
            });
        }
        let msg = Message::Fingertips(FingertipCommand {
            robot: cfg.robot.clone(),
            operator: cfg.operator.clone(),
            epoch: cfg.epoch,
            seq,
            // the frame's own time on this station's clock (not the moment it is sent: a
            // publisher that falls behind sends late frames back to back, and their capture
            // times must still be 10 ms apart for the robot's jitter buffer and speed check)
            capture_time_ns: start_wall + (f.t_s.max(0.0) * 1e9) as u64,
            fingers,
        });
        let bytes = encode(&msg)?;
        publisher
            .put(bytes)
            .wait()
            .map_err(|e| anyhow!("publishing: {e}"))?;
        seq += 1;
    }
    // let the last frames land before the lease goes and the session closes (samples and
    // queries travel apart; closing at once can cut the last sample off)
    std::thread::sleep(Duration::from_millis(200));
    if cfg.acquire_lease {
        let _ = dexlink_link::lease::request(
            &session,
            &cfg.robot,
            LeaseRequest::Release {
                operator: cfg.operator.clone(),
            },
        );
    }
    Ok(seq)
}

/// Replay a recording, CSV or a robot station's MCAP (`None`: the bundled CSV) with the settings `cfg`; returns the
/// frames sent. What both `operator-station replay` and the demo's operator process run.
/// A joint-angle recording goes through the operator hand model `hand` (default: the bundled
/// human hand).
pub fn replay(
    file: Option<&std::path::Path>,
    hand: Option<&dexlink_common::HandModel>,
    cfg: &PublishConfig,
) -> Result<u64> {
    let bytes = match file {
        Some(p) => std::fs::read(p).map_err(|e| anyhow!("reading {}: {e}", p.display()))?,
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
    let mut src = crate::source::CsvReplay::load(&bytes, hand)
        .map_err(|e| anyhow!("parsing the recording: {e}"))?;
    eprintln!(
        "replaying {} frames ({:.1} s) to {}",
        src.len(),
        src.duration_s(),
        cfg.robot
    );
    run(cfg, &mut src)
}

/// Publish the scripted operator of the paper's tasks live (open-loop) with `cfg`; returns
/// the frames sent.
pub fn scripted(mut src: crate::scripted::ScriptedSource, cfg: &PublishConfig) -> Result<u64> {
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
        })
    }
}

/// Publish the live frames of a glove bridge process (UDP datagrams on `bind`, format in
/// [`crate::source`]) until it has been quiet for `idle`; returns the frames sent.
pub fn live_udp(
    bind: &str,
    idle: Duration,
    cfg: &PublishConfig,
) -> Result<(u64, crate::source::UdpStats)> {
    live_udp_with_hand(bind, idle, None, cfg)
}

/// [`live_udp`] with the operator hand model for joint-angle (`DXQ1`) datagrams (default:
/// the bundled human hand).
pub fn live_udp_with_hand(
    bind: &str,
    idle: Duration,
    hand: Option<dexlink_common::HandModel>,
    cfg: &PublishConfig,
) -> Result<(u64, crate::source::UdpStats)> {
    let mut src = crate::source::UdpGlove::bind(bind, idle)
        .map_err(|e| anyhow!("binding the glove bridge socket {bind}: {e}"))?;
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
