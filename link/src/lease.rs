//! The control lease's query protocol, both sides: an operator station asks under its own
//! key (`dexlink/<robot>/lease/<op>`, a [`LeaseRequest`] as the query's payload) and the
//! robot station answers with a [`LeaseReply`]. What the robot answers is its lease table's
//! decision, passed in as `decide` with the key's operator chunk; a query it cannot decode
//! is denied.

use crate::LinkError;
use dexlink_common::wire::{LeaseReply, LeaseRequest, Message};
use dexlink_common::{OperatorId, RobotId, decode, encode};
use std::time::Duration;
use zenoh::Wait;

/// How long an operator waits for the robot's answer.
pub const REPLY_TIMEOUT: Duration = Duration::from_secs(2);

/// Operator side: send one request as `operator` and wait (bounded) for the robot's answer.
pub fn request(
    session: &zenoh::Session,
    robot: &RobotId,
    operator: &OperatorId,
    req: LeaseRequest,
) -> Result<LeaseReply, LinkError> {
    let replies = session
        .get(robot.lease(operator))
        .payload(encode(&Message::LeaseRequest(req))?)
        .timeout(REPLY_TIMEOUT)
        .wait()
        .map_err(|source| LinkError::Declare {
            what: "the lease query",
            source,
        })?;
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result()
            && let Ok(Message::LeaseReply(r)) = decode(&sample.payload().to_bytes())
        {
            return Ok(r);
        }
    }
    Err(LinkError::NoLeaseReply(robot.clone(), REPLY_TIMEOUT))
}

/// Robot side: answer every lease query on `robot`'s keys with `decide`'s reply to the
/// key's operator chunk (as it came: `decide` validates it) and the request.
pub fn serve<F>(
    session: &zenoh::Session,
    robot: &RobotId,
    decide: F,
) -> Result<zenoh::query::Queryable<()>, LinkError>
where
    F: Fn(&str, &LeaseRequest) -> LeaseReply + Send + Sync + 'static,
{
    let me = robot.clone();
    session
        .declare_queryable(robot.leases())
        .callback(move |query| {
            let key = query.key_expr().as_str();
            let key_op = me
                .operator_in(key, dexlink_common::keyexpr::OperatorKey::Lease)
                .unwrap_or("");
            let reply = match query.payload().map(|p| decode(&p.to_bytes())) {
                Some(Ok(Message::LeaseRequest(req))) => decide(key_op, &req),
                _ => LeaseReply::Denied { holder: None },
            };
            if let Ok(bytes) = encode(&Message::LeaseReply(reply)) {
                let _ = query.reply(query.key_expr().clone(), bytes).wait();
            }
        })
        .wait()
        .map_err(|source| LinkError::Declare {
            what: "the lease queryable",
            source,
        })
}
