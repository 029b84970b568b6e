//! The network input both station fuzz targets feed: a schedule decoded from the fuzzer's
//! bytes. Fingertip frames (structured: under the holder's key, another operator's or an
//! invalid one; any epoch, sequence number, capture time, token and position, raw f64 bits
//! included), raw payloads, lease requests of every kind under any key, liveliness under any
//! id, control ticks and jumps of the clock.

use dexlink_common::wire::{FingertipCommand, FingertipTarget, LeaseRequest};
use dexlink_common::{FingerId, OperatorId, RobotId};

pub const MS: u64 = 1_000_000;
/// The wall clock at the schedule's start (2027), ns.
pub const WALL0: u64 = 1_800_000_000_000_000_000;

/// Where `hand`'s fingertips rest (joints mid-range), mm: what the schedule's frames move
/// about.
pub fn rest_tips(hand: &dexlink_common::HandModel) -> Vec<[f64; 3]> {
    hand.fingers()
        .iter()
        .map(|f| {
            let p = f.fk(&f.mid_range());
            [p.x, p.y, p.z]
        })
        .collect()
}

/// Key chunks: the holder, another valid operator, a wildcard, a terminal escape.
pub fn key_op(b: u8) -> &'static str {
    ["alice", "mallory", "al*ce", "\u{1b}[2J"][(b % 4) as usize]
}

fn operator(b: u8) -> OperatorId {
    OperatorId::new(if b % 2 == 0 { "alice" } else { "mallory" }).unwrap()
}

/// One thing the network (or the clock) does.
#[derive(Debug)]
pub enum Op {
    /// A frame; `current_token`: the harness puts alice's current token in.
    Frame {
        key: &'static str,
        cmd: FingertipCommand,
        current_token: bool,
        /// The clock-sync estimate the ingress has (none: a holder's first seconds).
        offset_ns: Option<i64>,
    },
    Raw {
        key: &'static str,
        bytes: Vec<u8>,
        offset_ns: Option<i64>,
    },
    Lease {
        key: &'static str,
        request: LeaseRequest,
    },
    Liveliness {
        operator: &'static str,
        declared: bool,
    },
    /// This many control ticks of 4 ms.
    Ticks(u8),
    /// The clock jumps, ns.
    Jump(u64),
}

struct Input<'a>(&'a [u8]);

impl Input<'_> {
    fn u8(&mut self) -> Option<u8> {
        let (b, rest) = self.0.split_first()?;
        self.0 = rest;
        Some(*b)
    }
    fn u64(&mut self) -> Option<u64> {
        let b = self.0.get(..8)?;
        self.0 = &self.0[8..];
        Some(u64::from_le_bytes(b.try_into().ok()?))
    }
    fn i16(&mut self) -> Option<i16> {
        Some(i16::from_le_bytes([self.u8()?, self.u8()?]))
    }
}

/// The schedule in `data`, for `robot` whose fingertips rest at `tips` (frames move about
/// them, mm), `now_wall` telling each frame's arrival wall time.
pub fn decode(data: &[u8], robot: &RobotId, tips: &[[f64; 3]]) -> Vec<Op> {
    let mut input = Input(data);
    let mut ops = Vec::new();
    let mut seq = 0u64;
    let mut t_ms = 0u64;
    while let Some(kind) = input.u8() {
        let op = match kind % 6 {
            0 => {
                let (Some(k), Some(p), Some(flags)) = (input.u8(), input.u8(), input.u8()) else {
                    break;
                };
                let epoch = if flags & 1 == 0 {
                    1
                } else {
                    input.u64().unwrap_or(0) as u32
                };
                seq = if flags & 2 == 0 {
                    seq + 1
                } else {
                    input.u64().unwrap_or(0)
                };
                t_ms += 10;
                let capture = if flags & 4 == 0 {
                    let d = input.i16().unwrap_or(0) as i64;
                    (WALL0 + t_ms * MS).wrapping_add_signed(d * MS as i64)
                } else {
                    input.u64().unwrap_or(0)
                };
                let token = if flags & 8 == 0 {
                    0
                } else {
                    input.u64().unwrap_or(0)
                };
                let count = (flags >> 4) as usize % (tips.len() + 2);
                let mut fingers = Vec::new();
                for i in 0..count {
                    let raw = input.u8().unwrap_or(0);
                    let base = tips[i % tips.len()];
                    let position_mm = if raw == 0xFF {
                        [f64::from_bits(input.u64().unwrap_or(0)), base[1], base[2]]
                    } else {
                        let mut d = || input.i16().unwrap_or(0) as f64 * 0.05;
                        [base[0] + d(), base[1] + d(), base[2] + d()]
                    };
                    fingers.push(FingertipTarget {
                        finger: FingerId::new(i % tips.len()).unwrap(),
                        position_mm,
                        valid: raw & 1 == 0,
                    });
                }
                Op::Frame {
                    key: key_op(k),
                    cmd: FingertipCommand {
                        robot: robot.clone(),
                        operator: operator(p),
                        epoch,
                        seq,
                        capture_time_ns: capture,
                        lease_token: token,
                        fingers,
                    },
                    current_token: flags & 8 == 0,
                    offset_ns: (flags & 16 == 0).then_some(0),
                }
            }
            1 => {
                let (Some(k), Some(len)) = (input.u8(), input.u8()) else {
                    break;
                };
                let n = (len as usize).min(input.0.len());
                let bytes = input.0[..n].to_vec();
                input.0 = &input.0[n..];
                let offset_ns = Some(input.i16().unwrap_or(0) as i64 * 1_000_000_000)
                    .filter(|&o| o != 0);
                Op::Raw {
                    key: key_op(k),
                    bytes,
                    offset_ns,
                }
            }
            2 => {
                let (Some(k), Some(p), Some(r)) = (input.u8(), input.u8(), input.u8()) else {
                    break;
                };
                let (who, other) = (operator(p), operator(p >> 1));
                let request = match r % 4 {
                    0 => LeaseRequest::Acquire {
                        operator: who,
                        epoch: 1,
                    },
                    1 => LeaseRequest::Renew {
                        operator: who,
                        epoch: 1,
                    },
                    2 => LeaseRequest::Release { operator: who },
                    _ => LeaseRequest::HandOver {
                        from: who,
                        to: other,
                    },
                };
                Op::Lease {
                    key: key_op(k),
                    request,
                }
            }
            3 => {
                let (Some(k), Some(d)) = (input.u8(), input.u8()) else {
                    break;
                };
                Op::Liveliness {
                    operator: key_op(k),
                    declared: d % 2 == 0,
                }
            }
            4 => Op::Ticks(input.u8().unwrap_or(0) % 16 + 1),
            _ => Op::Jump(input.i16().unwrap_or(0).unsigned_abs() as u64 * 100_000),
        };
        ops.push(op);
    }
    ops
}
