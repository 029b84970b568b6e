//! The station's events (staleness transitions, the lease, operators coming and going,
//! refused frames, calibrations, the simulated fixture and object) as plain values.
//!
//! Any thread pushes one into the bounded [`EventLog`] (never blocks); the control thread
//! only pushes `Copy` values and formats nothing. The publisher thread turns each into a
//! log record: `tracing` (stderr), Zenoh `dexlink/<robot>/state/log`, and the MCAP's
//! `/dexlink/log`.
//!
//! Safety events (staleness, motion-limit HOLDs, a change of the lease holder, the holder's
//! liveliness lost, the simulated object) have their own queue, drained first, and are
//! never rate-limited: a flood cannot hide them, with one exception: a change of holder is
//! something an operator can cause at will (an acquire/release loop wrote 930 lines a
//! second), so those are limited to [`RATE_PER_S`] a second in a slot of their own; the
//! holder at every moment stays in the status, published and recorded at 10 Hz. Everything
//! else the network can cause at will (refusals, denials, other operators' liveliness,
//! calibrations) is limited per kind to [`RATE_PER_S`] a second; what is suppressed or
//! dropped is counted, and the counts are in the station's status and its recording.

use crate::driver::DriverEvent;
use crossbeam_queue::ArrayQueue;
use dexlink_common::wire::{LeaseReply, LeaseRequest, Level, Staleness};
use std::sync::atomic::{AtomicU64, Ordering};

/// Kinds of refused frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refusal {
    Malformed,
    Foreign,
    OutOfRange,
    Implausible,
    /// Captured too far from now (a poisoned or wildly wrong clock).
    Timestamp,
    /// A liveliness token under a key whose operator id is not a valid id.
    BadId,
    /// A frame whose payload names another operator than its key.
    Spoofed,
    /// A lease request naming another operator than its key (or under an invalid key).
    LeaseSpoofed,
    /// A frame of the lease holder without the current grant's token.
    Token,
}

/// Why the staleness machine changed state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StaleCause {
    FreshFrames,
    Stalled,
    LivelinessLost,
    SafeTimeout,
    /// A LIVE command broke a motion limit (the [`Event::MotionBreach`] says which).
    MotionLimit,
    /// The hand's state is older than `[hand] state_hold_ms`.
    HandLate,
}

/// One event, unformatted.
#[derive(Clone, Debug, PartialEq)]
pub enum Event {
    Started {
        robot: String,
        listen: Vec<String>,
        object: String,
    },
    /// A refused frame; `count` is its kind's total so far.
    Refused {
        kind: Refusal,
        count: u64,
    },
    Liveliness {
        operator: String,
        declared: bool,
        /// Its disappearance revoked the lease.
        revoked: bool,
    },
    Lease {
        request: LeaseRequest,
        reply: LeaseReply,
        /// The request gave the lease to someone else, or freed it.
        holder_changed: bool,
    },
    /// An operator's calibration: its scale when applied, `None` when refused.
    Calibration {
        operator: String,
        scale: Option<f64>,
    },
    Staleness {
        from: Staleness,
        to: Staleness,
        cause: StaleCause,
    },
    Driver(DriverEvent),
    /// The motion limits held the played command back; `count` ticks so far.
    MotionLimited {
        count: u64,
    },
    /// A LIVE command broke a motion limit: the station went to HOLD.
    MotionBreach(crate::motion::MotionBreach),
    /// The hand failed (its driver's error, or its state stopped arriving): the loop stopped
    /// the hand into its safe state and ended.
    HandFault {
        why: String,
    },
}

impl Event {
    /// The event's kind, a field of its `tracing` line (what a log filter selects on).
    pub fn kind(&self) -> &'static str {
        match self {
            Event::Started { .. } => "started",
            Event::Refused { .. } => "refused",
            Event::Liveliness { .. } => "liveliness",
            Event::Lease { .. } => "lease",
            Event::Calibration { .. } => "calibration",
            Event::Staleness { .. } => "staleness",
            Event::Driver(_) => "driver",
            Event::MotionLimited { .. } => "motion_limited",
            Event::MotionBreach(_) => "motion_breach",
            Event::HandFault { .. } => "hand_fault",
        }
    }

    pub fn level(&self) -> Level {
        match self {
            Event::Refused { .. } | Event::MotionLimited { .. } | Event::MotionBreach(_) => {
                Level::Warn
            }
            Event::Liveliness { revoked: true, .. } => Level::Warn,
            Event::Calibration { scale: None, .. } => Level::Warn,
            Event::Staleness { to, .. } if *to != Staleness::Live => Level::Warn,
            Event::Driver(DriverEvent::ObjectDropped { .. }) | Event::HandFault { .. } => {
                Level::Error
            }
            _ => Level::Info,
        }
    }

    /// Whether this is a safety event: its own queue, never rate-limited.
    pub fn is_safety(&self) -> bool {
        match self {
            Event::Started { .. }
            | Event::Staleness { .. }
            | Event::Driver(_)
            | Event::HandFault { .. }
            | Event::MotionBreach(_)
            | Event::Liveliness { revoked: true, .. } => true,
            // a change of holder; a holder's renewals and re-grants are rate-limited
            Event::Lease { holder_changed, .. } => *holder_changed,
            _ => false,
        }
    }

    /// The rate-limit slot of an event the network can cause at will.
    fn rate_slot(&self) -> usize {
        match self {
            Event::Refused { kind, .. } => *kind as usize,
            Event::MotionLimited { .. } => 10,
            Event::Calibration { .. } => 11,
            Event::Lease {
                holder_changed: true,
                ..
            } => 13,
            Event::Lease { .. } => 12,
            _ => 14,
        }
    }

    /// Refusals are logged on their first 5 and then every 100th (a flood must not hide
    /// the other events).
    pub fn worth_logging(&self) -> bool {
        match self {
            Event::Refused { count, .. } | Event::MotionLimited { count } => {
                *count <= 5 || count.is_multiple_of(100)
            }
            _ => true,
        }
    }

    /// The human-readable line.
    pub fn text(&self) -> String {
        match self {
            Event::Started {
                robot,
                listen,
                object,
            } => format!("robot station {robot} up: listening on {listen:?}, object {object}"),
            Event::Refused { kind, count } => {
                let what = match kind {
                    Refusal::Malformed => {
                        "malformed (not a fingertip frame of this robot, or another protocol version)"
                    }
                    Refusal::Foreign => "from an operator without the control lease",
                    Refusal::OutOfRange => "outside the hand's workspace or not finite",
                    Refusal::Implausible => "implausibly fast fingertip motion",
                    Refusal::Timestamp => "capture time more than 10 s from this station's clock",
                    Refusal::Spoofed => "naming another operator than its key",
                    Refusal::LeaseSpoofed => {
                        return format!(
                            "lease request refused: naming another operator than its key ({count} so far)"
                        );
                    }
                    Refusal::Token => {
                        "without the current lease grant's token (replayed, or of an earlier grant)"
                    }
                    Refusal::BadId => {
                        return format!(
                            "liveliness refused: not a valid operator id ({count} so far)"
                        );
                    }
                };
                format!("frame refused: {what} ({count} so far)")
            }
            Event::Liveliness {
                operator,
                declared: true,
                ..
            } => format!("operator {operator}: liveliness declared"),
            Event::Liveliness {
                operator,
                revoked: true,
                ..
            } => format!("operator {operator}: liveliness lost, control lease revoked"),
            Event::Liveliness { operator, .. } => format!("operator {operator}: liveliness gone"),
            Event::Lease { request, reply, .. } => {
                // the token is a secret of the holder's: never logged
                let reply = match reply {
                    LeaseReply::Granted {
                        holder,
                        expires_in_ms,
                        ..
                    } => format!("Granted {{ holder: {holder}, expires_in_ms: {expires_in_ms} }}"),
                    other => format!("{other:?}"),
                };
                format!("lease: {request:?} -> {reply}")
            }
            Event::Calibration {
                operator,
                scale: Some(s),
            } => format!("operator {operator}: calibration applied (scale {s})"),
            Event::Calibration { operator, .. } => {
                format!("operator {operator}: calibration refused (not a valid file of {operator})")
            }
            Event::Staleness { from, to, cause } => {
                let why = match cause {
                    StaleCause::FreshFrames => "fresh frames",
                    StaleCause::Stalled => "the stream stalled: underrun, or no new frame",
                    StaleCause::LivelinessLost => "operator liveliness lost",
                    StaleCause::SafeTimeout => "no frame for the SAFE timeout, or an alarm",
                    StaleCause::MotionLimit => "the command broke a motion limit",
                    StaleCause::HandLate => "the hand's state is late",
                };
                format!("staleness {from:?} -> {to:?} ({why})")
            }
            Event::MotionLimited { count } => {
                format!("played command held to the motion limits ({count} ticks so far)")
            }
            Event::MotionBreach(b) => format!(
                "HOLD: the {} fingertip's command moved at {:.0} mm/s, accelerating at {:.0} mm/s² (limits {:.0} mm/s, {:.0} mm/s²)",
                b.finger, b.speed_mm_s, b.accel_mm_s2, b.max_speed_mm_s, b.max_accel_mm_s2
            ),
            Event::HandFault { why } => {
                format!("hand fault, the hand stopped into its safe state: {why}")
            }
            Event::Driver(DriverEvent::FixtureReleased { grasping }) => {
                format!("fixture released the object ({grasping} fingers grasping)")
            }
            Event::Driver(DriverEvent::ObjectDropped { distance_mm }) => {
                format!("the object left the hand ({distance_mm} mm from its start)")
            }
        }
    }
}

/// An event and when it happened, on the station's monotonic clock (ns since its start).
#[derive(Clone, Debug, PartialEq)]
pub struct Stamped {
    pub mono_ns: u64,
    pub event: Event,
}

/// Events of one kind the network can cause that are logged per second, at most.
pub const RATE_PER_S: u64 = 10;

const SLOTS: usize = 15;

/// The bounded queues from every thread to the publisher.
#[derive(Debug)]
pub struct EventLog {
    safety: ArrayQueue<Stamped>,
    other: ArrayQueue<Stamped>,
    /// Per rate slot: the second (station clock) it counts, and how many it let through.
    window: [(AtomicU64, AtomicU64); SLOTS],
    /// Events dropped on a full queue (of them, safety events: a publisher that stopped).
    pub dropped: AtomicU64,
    pub dropped_safety: AtomicU64,
    /// Events over their kind's rate, or thinned refusals: counted, not logged.
    pub suppressed: AtomicU64,
}

impl Default for EventLog {
    fn default() -> Self {
        EventLog {
            safety: ArrayQueue::new(1024),
            other: ArrayQueue::new(256),
            window: std::array::from_fn(|_| (AtomicU64::new(u64::MAX), AtomicU64::new(0))),
            dropped: AtomicU64::new(0),
            dropped_safety: AtomicU64::new(0),
            suppressed: AtomicU64::new(0),
        }
    }
}

impl EventLog {
    /// Queue `event`; never blocks.
    pub fn push(&self, mono_ns: u64, event: Event) {
        let stamped = Stamped { mono_ns, event };
        if stamped.event.is_safety() {
            if matches!(stamped.event, Event::Lease { .. }) && !self.within_rate(&stamped) {
                self.suppressed.fetch_add(1, Ordering::Relaxed);
                return;
            }
            if self.safety.push(stamped).is_err() {
                self.dropped.fetch_add(1, Ordering::Relaxed);
                self.dropped_safety.fetch_add(1, Ordering::Relaxed);
            }
            return;
        }
        if !stamped.event.worth_logging() || !self.within_rate(&stamped) {
            self.suppressed.fetch_add(1, Ordering::Relaxed);
            return;
        }
        if self.other.push(stamped).is_err() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// At most [`RATE_PER_S`] of the event's kind in its second (racing threads may let a
    /// few more through at a second's turn; never fewer).
    fn within_rate(&self, s: &Stamped) -> bool {
        let (sec, n) = &self.window[s.event.rate_slot()];
        let now = s.mono_ns / 1_000_000_000;
        if sec.swap(now, Ordering::AcqRel) != now {
            n.store(0, Ordering::Release);
        }
        n.fetch_add(1, Ordering::AcqRel) < RATE_PER_S
    }

    /// The next event: safety events first.
    pub fn pop(&self) -> Option<Stamped> {
        self.safety.pop().or_else(|| self.other.pop())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_grant_is_logged_without_its_token() {
        use dexlink_common::OperatorId;
        let alice = OperatorId::new("alice").unwrap();
        let e = Event::Lease {
            request: LeaseRequest::Acquire {
                operator: alice.clone(),
                epoch: 1,
            },
            reply: LeaseReply::Granted {
                holder: alice,
                expires_in_ms: 2000,
                token: 0x1234_5678_9abc_def0,
            },
            holder_changed: true,
        };
        let text = e.text();
        assert!(text.contains("Granted { holder: alice"), "{text}");
        for t in ["1311768467463790320", "123456789abcdef0"] {
            assert!(!text.contains(t), "{text}");
        }
        assert!(e.is_safety());
    }

    /// A flood of calibrations and denials in one second: ten of each kind are logged, the
    /// rest counted; a SAFE transition in the middle of it is logged, and first.
    #[test]
    fn a_flood_is_rate_limited_per_kind_and_never_hides_a_safety_event() {
        let log = EventLog::default();
        let bad_calibration = || Event::Calibration {
            operator: "mallory".into(),
            scale: None,
        };
        for k in 0..10_000u64 {
            log.push(1_000_000_000 + k, bad_calibration());
            if k == 5_000 {
                log.push(
                    1_000_000_000 + k,
                    Event::Staleness {
                        from: Staleness::Hold,
                        to: Staleness::Safe,
                        cause: StaleCause::LivelinessLost,
                    },
                );
            }
        }
        let first = log.pop().unwrap();
        assert!(matches!(
            first.event,
            Event::Staleness {
                to: Staleness::Safe,
                ..
            }
        ));
        let mut rest = 0;
        while log.pop().is_some() {
            rest += 1;
        }
        assert_eq!(rest, RATE_PER_S);
        assert_eq!(log.suppressed.load(Ordering::Relaxed), 10_000 - RATE_PER_S);
        assert_eq!(log.dropped.load(Ordering::Relaxed), 0);
        // the next second lets ten more through
        for k in 0..20 {
            log.push(2_000_000_000 + k, bad_calibration());
        }
        let mut next = 0;
        while log.pop().is_some() {
            next += 1;
        }
        assert_eq!(next, RATE_PER_S);
    }

    /// One operator's acquire/release loop, 1000 changes of holder in a second: ten are
    /// logged, the rest counted; a SAFE transition among them is logged.
    #[test]
    fn lease_churn_is_rate_limited_and_hides_no_other_safety_event() {
        use dexlink_common::OperatorId;
        let log = EventLog::default();
        let m = OperatorId::new("mallory").unwrap();
        for k in 0..1000u64 {
            let (request, reply) = if k % 2 == 0 {
                (
                    LeaseRequest::Acquire {
                        operator: m.clone(),
                        epoch: 1,
                    },
                    LeaseReply::Granted {
                        holder: m.clone(),
                        expires_in_ms: 2000,
                        token: 7,
                    },
                )
            } else {
                (
                    LeaseRequest::Release {
                        operator: m.clone(),
                    },
                    LeaseReply::Released,
                )
            };
            let e = Event::Lease {
                request,
                reply,
                holder_changed: true,
            };
            assert!(e.is_safety());
            log.push(1_000_000_000 + k * 1_000_000, e);
            if k == 500 {
                log.push(
                    1_000_000_000 + k * 1_000_000,
                    Event::Staleness {
                        from: Staleness::Hold,
                        to: Staleness::Safe,
                        cause: StaleCause::LivelinessLost,
                    },
                );
            }
        }
        let mut lease = 0;
        let mut safe = 0;
        while let Some(e) = log.pop() {
            match e.event {
                Event::Lease { .. } => lease += 1,
                Event::Staleness { .. } => safe += 1,
                _ => {}
            }
        }
        assert_eq!((lease, safe), (RATE_PER_S, 1));
        assert_eq!(log.suppressed.load(Ordering::Relaxed), 1000 - RATE_PER_S);
        assert_eq!(log.dropped_safety.load(Ordering::Relaxed), 0);
    }

    #[test]
    fn refusals_are_thinned_and_levels_follow_the_event() {
        let log = EventLog::default();
        for count in 1..=250 {
            log.push(
                0,
                Event::Refused {
                    kind: Refusal::Foreign,
                    count,
                },
            );
        }
        let mut n = 0;
        while let Some(e) = log.pop() {
            assert_eq!(e.event.level(), Level::Warn);
            n += 1;
        }
        assert_eq!(n, 5 + 2, "the first five, the 100th and the 200th");
        assert_eq!(log.suppressed.load(Ordering::Relaxed), 250 - 7);
        let live = Event::Staleness {
            from: Staleness::Hold,
            to: Staleness::Live,
            cause: StaleCause::FreshFrames,
        };
        assert_eq!(live.level(), Level::Info);
        assert_eq!(live.text(), "staleness Hold -> Live (fresh frames)");
        assert_eq!(
            Event::Driver(DriverEvent::ObjectDropped { distance_mm: 40.0 }).level(),
            Level::Error
        );
    }
}
