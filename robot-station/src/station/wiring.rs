//! The station's Zenoh declarations: each callback hands its payload to the core's ingress
//! half and pushes what it answers (events, lease replies) on.

use super::Shared;
use super::core::{Inbound, IngressHandle};
use super::events::Event;
use crate::recorder::{FrameNote, RecordSink, SessionNote};
use anyhow::{Result, anyhow};
use dexlink_common::calibration::Calibration;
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
            // dexlink/<robot>/cmd/<operator>/fingertips
            let operator = sample.key_expr().as_str().split('/').nth(3).unwrap_or("");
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
        .map_err(|e| anyhow!("subscriber: {e}"))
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
            let operator = key.rsplit('/').next().unwrap_or("");
            let declared = sample.kind() == zenoh::sample::SampleKind::Put;
            let now = sh.clock.now();
            let r = ing.receive(now, Inbound::Liveliness { operator, declared });
            if let Some(e) = r.event {
                sh.events.push(now, e);
            }
        })
        .wait()
        .map_err(|e| anyhow!("liveliness subscriber: {e}"))
}

/// Session calibrations from operator stations: validated, then recorded.
fn calibration(
    session: &zenoh::Session,
    shared: &Shared,
    sink: Option<RecordSink>,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    let sh = shared.clone();
    session
        .declare_subscriber(shared.robot.sessions_calibration())
        .callback(move |sample| {
            let key = sample.key_expr().as_str();
            let chunk = key.rsplit('/').nth(1).unwrap_or("");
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
        .map_err(|e| anyhow!("calibration subscriber: {e}"))
}
