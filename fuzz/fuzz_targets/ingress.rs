//! The station core's ingress on arbitrary network input (`schedule.rs`), pure and fast:
//! nothing may panic; an accepted frame must come under its sender's own key from the lease
//! holder with the holder's current grant token, and lie finite inside the hand's
//! workspace; a grant goes only to the key's operator (or, by a hand-over, from the key's
//! operator holding the lease); the counts add up.
#![no_main]

#[path = "schedule.rs"]
mod schedule;

use dexlink_common::wire::{LeaseReply, LeaseRequest, Message};
use dexlink_common::{HandModel, RobotId, encode};
use dexlink_robot_station::station::ingress::Ingress;
use libfuzzer_sys::fuzz_target;
use schedule::{MS, Op, WALL0};
use std::collections::HashMap;
use std::sync::OnceLock;

struct Fixture {
    hand: HandModel,
    robot: RobotId,
    tips: Vec<[f64; 3]>,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let hand = HandModel::default_hand();
        let tips = schedule::rest_tips(&hand);
        Fixture {
            hand,
            robot: RobotId::new("hand-01").unwrap(),
            tips,
        }
    })
}

fuzz_target!(|data: &[u8]| {
    let fx = fixture();
    let (lo, hi) = fx.hand.workspace_bounds();
    let mut ing = Ingress::new(fx.robot.clone(), &fx.hand, 2000);
    let mut now = 0u64;
    let mut frames = 0u64;
    // the token each operator was last granted
    let mut tokens: HashMap<String, u64> = HashMap::new();
    for op in schedule::decode(data, &fx.robot, &fx.tips) {
        let wall = WALL0 + now;
        match op {
            Op::Frame {
                key,
                mut cmd,
                current_token,
                offset_ns,
            } => {
                if current_token {
                    cmd.lease_token = tokens.get(cmd.operator.as_str()).copied().unwrap_or(0);
                }
                let Ok(bytes) = encode(&Message::Fingertips(cmd.clone())) else {
                    continue;
                };
                frames += 1;
                if let Ok(a) = ing.frame(key, &bytes, now, wall, offset_ns) {
                    assert_eq!(cmd.operator.as_str(), key, "accepted under another's key");
                    assert_eq!(
                        ing.lease.holder(now),
                        Some(&cmd.operator),
                        "from a non-holder"
                    );
                    assert_eq!(
                        tokens.get(key).copied(),
                        Some(cmd.lease_token),
                        "stale token"
                    );
                    assert_ne!(cmd.lease_token, 0);
                    for i in 0..a.frame.n {
                        let p = a.frame.pos[i];
                        if a.frame.valid[i] {
                            assert!(
                                (0..3).all(|k| p[k].is_finite() && p[k] >= lo[k] && p[k] <= hi[k])
                            );
                        }
                    }
                    // a latency, or none where the clocks' offset is not known
                    assert!(a.latency_us.is_nan() || a.latency_us >= 0.0);
                }
            }
            Op::Raw {
                key,
                bytes,
                offset_ns,
            } => {
                frames += 1;
                if ing.frame(key, &bytes, now, wall, offset_ns).is_ok() {
                    // only a real frame of the holder with its token can pass
                    assert_eq!(ing.lease.holder(now).map(|h| h.as_str()), Some(key));
                }
            }
            Op::Lease { key, request } => {
                let held = ing.lease.holder(now).cloned();
                let (reply, _) = ing.lease_request(key, &request, now);
                if let LeaseReply::Granted { holder, token, .. } = reply {
                    match &request {
                        LeaseRequest::HandOver { from, .. } => {
                            assert_eq!(from.as_str(), key);
                            assert_eq!(held.as_ref(), Some(from), "handed over by a non-holder");
                        }
                        _ => assert_eq!(holder.as_str(), key, "granted under another's key"),
                    }
                    tokens.insert(holder.to_string(), token);
                }
            }
            Op::Liveliness { operator, declared } => {
                let _ = ing.liveliness(operator, declared, now);
            }
            Op::Ticks(n) => now += n as u64 * 4 * MS,
            Op::Jump(ns) => now += ns,
        }
    }
    let c = ing.counts;
    assert_eq!(c.accepted + c.rejected(), frames, "{c:?}");
});
