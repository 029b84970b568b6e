//! The station's Zenoh declarations: each callback hands its payload to the core's ingress
//! half and pushes what it answers (events, lease replies) on.

use super::Shared;
use super::core::{Inbound, IngressHandle};
use super::events::Event;
use crate::recorder::{FrameNote, RecordSink, SessionNote};
use anyhow::{Context as _, Result};
use dexlink_common::calibration::Calibration;
use dexlink_common::keyexpr::OperatorKey;
use dexlink_common::wire::LeaseReply;
use std::sync::atomic::Ordering;
use zenoh::Wait;

/// The declarations, held only to keep them; dropping it undeclares them.
pub(super) struct Wires {
    _frames: zenoh::pubsub::Subscriber<()>,
    _liveliness: zenoh::pubsub::Subscriber<()>,
    _lease: zenoh::query::Queryable<()>,
    _calibration: zenoh::pubsub::Subscriber<()>,
}

impl std::fmt::Debug for Wires {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Wires")
    }
}

pub(super) fn declare(
    session: &zenoh::Session,
    shared: &Shared,
    ingress: &IngressHandle,
    sink: Option<RecordSink>,
) -> Result<Wires> {
    Ok(Wires {
        _frames: frames(session, shared, ingress, sink.clone())?,
        _liveliness: liveliness(session, shared, ingress)?,
        _lease: {
            let (sh, ing) = (shared.clone(), ingress.clone());
            dexlink_link::lease::serve(session, &shared.robot, move |operator, req| {
                let request = req.clone();
                let r = ing.receive(sh.clock.now(), Inbound::Lease { operator, request });
                if let Some(e) = r.event {
                    sh.events.push(sh.clock.now(), e);
                }
                match &r.reply {
                    Some(LeaseReply::Granted { holder, .. }) => {
                        sh.budget.holder_is(Some(holder.as_str()));
                    }
                    Some(LeaseReply::Released) => sh.budget.holder_is(None),
                    _ => {}
                }
                r.reply.unwrap_or(LeaseReply::Denied { holder: None })
            })?
        },
        _calibration: calibration(session, shared, sink)?,
    })
}

/// Incoming fingertip frames: decode, validate, lease, queue.
fn frames(
    session: &zenoh::Session,
    shared: &Shared,
    ingress: &IngressHandle,
    sink: Option<RecordSink>,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    let (sh, ing) = (shared.clone(), ingress.clone());
    session
        .declare_subscriber(shared.robot.cmds_fingertips())
        .callback(move |sample| {
            let now = sh.clock.now();
            let operator = sh
                .robot
                .operator_in(sample.key_expr().as_str(), OperatorKey::Fingertips)
                .unwrap_or("");
            if !sh.budget.admit(operator, now) {
                return;
            }
            let bytes = sample.payload().to_bytes();
            let r = ing.receive(
                now,
                Inbound::Frame {
                    operator,
                    bytes: &bytes,
                    wall_ns: dexlink_link::wall_ns(),
                    offset_ns: Some(sh.clock_offset_ns.load(Ordering::Relaxed))
                        .filter(|&o| o != super::NO_OFFSET),
                },
            );
            match r.event {
                Some(e) => {
                    sh.counters.frames_rejected.fetch_add(1, Ordering::Relaxed);
                    sh.events.push(now, e);
                }
                None => {
                    sh.counters.frames_received.fetch_add(1, Ordering::Relaxed);
                }
            }
            if let (Some(a), Some(sink)) = (&r.accepted, &sink) {
                sink.frame(FrameNote::new(a, sh.clock.to_wall(a.arrival_ns)));
            }
            if r.queue_full {
                sh.counters
                    .frames_queue_full
                    .fetch_add(1, Ordering::Relaxed);
            }
        })
        .wait()
        .map_err(anyhow::Error::from_boxed)
        .context("subscriber")
}

/// Operator liveliness: losing the lease holder revokes the lease.
fn liveliness(
    session: &zenoh::Session,
    shared: &Shared,
    ingress: &IngressHandle,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    let (sh, ing) = (shared.clone(), ingress.clone());
    session
        .liveliness()
        .declare_subscriber(shared.robot.operators_liveliness())
        .callback(move |sample| {
            let key = sample.key_expr().as_str();
            let operator = sh
                .robot
                .operator_in(key, OperatorKey::Liveliness)
                .unwrap_or("");
            let declared = sample.kind() == zenoh::sample::SampleKind::Put;
            let now = sh.clock.now();
            let r = ing.receive(now, Inbound::Liveliness { operator, declared });
            if let Some(e) = r.event {
                sh.events.push(now, e);
            }
        })
        .wait()
        .map_err(anyhow::Error::from_boxed)
        .context("liveliness subscriber")
}

/// Calibrations recorded per second at most, from all operators together: an honest
/// station sends one per session; a sender of valid calibrations in a loop once wrote
/// 0.76 MB/s into the recording.
const CALIBRATIONS_PER_S: u64 = 4;

/// Which calibrations go into the recording: not one its operator already sent, and at most
/// [`CALIBRATIONS_PER_S`] a second (the others are counted as suppressed events).
#[derive(Debug, Default)]
struct CalibrationGate {
    /// The second counted, and the calibrations recorded in it.
    window: (u64, u64),
    /// The last recorded calibration's hash per operator (at most 64 operators kept).
    last: std::collections::VecDeque<(String, u64)>,
}

impl CalibrationGate {
    fn admit(&mut self, operator: &str, text: &str, now_ns: u64) -> bool {
        use std::hash::{Hash, Hasher};
        let mut h = std::collections::hash_map::DefaultHasher::new();
        text.hash(&mut h);
        let hash = h.finish();
        if self.last.iter().any(|(o, x)| o == operator && *x == hash) {
            return false;
        }
        let second = now_ns / 1_000_000_000;
        if self.window.0 != second {
            self.window = (second, 0);
        }
        if self.window.1 >= CALIBRATIONS_PER_S {
            return false;
        }
        self.window.1 += 1;
        self.last.retain(|(o, _)| o != operator);
        if self.last.len() == 64 {
            self.last.pop_front();
        }
        self.last.push_back((operator.to_string(), hash));
        true
    }
}

/// Session calibrations from operator stations: validated, then recorded (see
/// [`CalibrationGate`]).
fn calibration(
    session: &zenoh::Session,
    shared: &Shared,
    sink: Option<RecordSink>,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    let sh = shared.clone();
    let gate = std::sync::Mutex::new(CalibrationGate::default());
    session
        .declare_subscriber(shared.robot.sessions_calibration())
        .callback(move |sample| {
            let key = sample.key_expr().as_str();
            let chunk = sh
                .robot
                .operator_in(key, OperatorKey::Calibration)
                .unwrap_or("");
            // an invalid id is never printed or recorded as it came (escapes, wildcards)
            let operator = dexlink_common::OperatorId::new(chunk)
                .map_or_else(|_| "(invalid id)".to_string(), |o| o.to_string());
            let bytes = sample.payload().to_bytes();
            let parsed = (bytes.len() <= 4096)
                .then(|| std::str::from_utf8(&bytes).ok())
                .flatten()
                .and_then(|t| Calibration::parse_for(t, &operator).ok().map(|c| (t, c)));
            let now = sh.clock.now();
            match parsed {
                Some((text, _))
                    if !gate
                        .lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .admit(&operator, text, now) =>
                {
                    sh.events.suppressed.fetch_add(1, Ordering::Relaxed);
                }
                Some((text, c)) => {
                    if let Some(sink) = &sink {
                        sink.note(SessionNote {
                            time_ns: sh.clock.to_wall(now),
                            operator: operator.clone(),
                            kind: "calibration",
                            text: text.to_string(),
                        });
                    }
                    let scale = Some(c.scale);
                    sh.events.push(now, Event::Calibration { operator, scale });
                }
                None => {
                    sh.counters.frames_rejected.fetch_add(1, Ordering::Relaxed);
                    sh.events.push(
                        now,
                        Event::Calibration {
                            operator,
                            scale: None,
                        },
                    );
                }
            }
        })
        .wait()
        .map_err(anyhow::Error::from_boxed)
        .context("calibration subscriber")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sender of valid calibrations in a loop: the same text once, new texts at most
    /// CALIBRATIONS_PER_S a second; another operator's first calibration in the next second
    /// is recorded.
    #[test]
    fn calibrations_are_recorded_once_and_at_a_bounded_rate() {
        let mut g = CalibrationGate::default();
        let s = 1_000_000_000u64;
        assert!(g.admit("alice", "version = 1", s));
        assert!(!g.admit("alice", "version = 1", s + 1), "the same again");
        let recorded = (0..10_000u64)
            .filter(|k| g.admit("mallory", &format!("scale = {k}"), s + k))
            .count() as u64;
        assert_eq!(recorded, CALIBRATIONS_PER_S - 1);
        assert!(g.admit("bob", "version = 1", 2 * s));
        assert!(!g.admit("alice", "version = 1", 3 * s), "alice's is kept");
    }
}
