//! The station core's ingress, and the loop behind it, on arbitrary network input: a
//! schedule decoded from the fuzzer's bytes of fingertip frames (structured, under the
//! holder's key, another operator's, an invalid one; any epoch, sequence number, capture
//! time, token and position, raw bits included), raw payloads, lease requests, liveliness,
//! ticks and jumps of the clock, against a `StationCore` with a kinematic hand (joints
//! follow their targets). Nothing may panic, and every tick the played command must be
//! finite and within the motion limits: no input moves a fingertip faster than the bound.
#![no_main]

use dexlink_common::wire::{FingertipCommand, FingertipTarget, LeaseReply, LeaseRequest, Message};
use dexlink_common::{FingerId, HandModel, OperatorId, RobotId, encode};
use dexlink_robot_station::control::{ControlConfig, Controller};
use dexlink_robot_station::driver::{DriverError, HandCommand, HandDriver, HandState};
use dexlink_robot_station::jitter::JitterConfig;
use dexlink_robot_station::staleness::StalenessConfig;
use dexlink_robot_station::station::core::{Inbound, MotionLimits, StationCore};
use dexlink_robot_station::station::ingress::Ingress;
use libfuzzer_sys::fuzz_target;

/// Joints at their targets at once; no forces.
struct Kinematic {
    q: Vec<[f64; 3]>,
    t: u64,
}

impl HandDriver for Kinematic {
    fn n_fingers(&self) -> usize {
        self.q.len()
    }
    fn read(&mut self, out: &mut HandState) -> Result<(), DriverError> {
        out.time_ns = self.t;
        for (f, q) in out.fingers.as_mut_slice().iter_mut().zip(&self.q) {
            f.q = *q;
            f.qd = [0.0; 3];
        }
        Ok(())
    }
    fn write(&mut self, cmd: &HandCommand) -> Result<(), DriverError> {
        for (q, c) in self.q.iter_mut().zip(cmd.fingers.as_slice()) {
            assert!(c.q_target.iter().all(|v| v.is_finite()), "non-finite joint target");
            *q = c.q_target;
        }
        Ok(())
    }
    fn advance(&mut self) -> Result<(), DriverError> {
        self.t += 4_000_000;
        Ok(())
    }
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

const MS: u64 = 1_000_000;
const WALL0: u64 = 1_800_000_000_000_000_000;

fn op(b: u8) -> &'static str {
    ["alice", "mallory", "al*ce", "\u{1b}[2J"][(b % 4) as usize]
}

fuzz_target!(|data: &[u8]| {
    let hand = HandModel::default_hand();
    let robot = RobotId::new("hand-01").unwrap();
    let controller = Controller::new(hand.clone(), ControlConfig::default()).unwrap();
    let n = hand.n_fingers();
    let q0: Vec<[f64; 3]> = hand.fingers().iter().map(|f| f.mid_range()).collect();
    let tips: Vec<[f64; 3]> = hand
        .fingers()
        .iter()
        .map(|f| {
            let p = f.fk(&f.mid_range());
            [p.x, p.y, p.z]
        })
        .collect();
    let driver = Kinematic { q: q0, t: 0 };
    let limits = MotionLimits::default();
    let mut core = StationCore::new(
        Ingress::new(robot.clone(), &hand, 2000),
        controller,
        driver,
        JitterConfig::default(),
        StalenessConfig::default(),
        limits,
    );
    let mut now = 0u64;
    let mut token = 0u64;
    let mut seq = 0u64;
    let mut last_played: Option<(u64, Vec<[f64; 3]>)> = None;
    let mut input = Input(data);
    let mut step = |core: &mut StationCore<Kinematic>, now: u64, last: &mut Option<(u64, Vec<[f64; 3]>)>| {
        core.step(now, 0.0).expect("the kinematic hand never fails");
        let played = core.control.record().x_o_played.as_slice().to_vec();
        for p in &played {
            assert!(p.iter().all(|v| v.is_finite()), "played {p:?}");
        }
        if let Some((t, prev)) = last.as_ref() {
            let dt = ((now - t) as f64 * 1e-9).clamp(1e-4, 0.008);
            for (a, b) in prev.iter().zip(&played) {
                let d = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2) + (b[2] - a[2]).powi(2)).sqrt();
                assert!(
                    d <= limits.max_speed_mm_s * dt * (1.0 + 1e-9) + 1e-9,
                    "a played fingertip stepped {d} mm in {dt} s"
                );
            }
        }
        *last = Some((now, played));
    };
    step(&mut core, now, &mut last_played);
    while let Some(kind) = input.u8() {
        let wall = WALL0 + now;
        match kind % 6 {
            0 => {
                let (Some(k), Some(p), Some(flags)) = (input.u8(), input.u8(), input.u8()) else {
                    break;
                };
                let key = op(k);
                let operator = OperatorId::new(if p % 2 == 0 { "alice" } else { "mallory" }).unwrap();
                let epoch = if flags & 1 == 0 { 1 } else { input.u64().unwrap_or(0) as u32 };
                seq = if flags & 2 == 0 { seq + 1 } else { input.u64().unwrap_or(0) };
                let capture = if flags & 4 == 0 {
                    wall.saturating_sub(20 * MS).wrapping_add(input.i16().unwrap_or(0) as i64 as u64 * MS)
                } else {
                    input.u64().unwrap_or(0)
                };
                let tok = if flags & 8 == 0 { token } else { input.u64().unwrap_or(0) };
                let count = (flags >> 4) as usize % (n + 2);
                let mut fingers = Vec::new();
                for i in 0..count {
                    let id = FingerId::new(i % n.max(1)).unwrap();
                    let raw = input.u8().unwrap_or(0);
                    let base = tips[i % tips.len()];
                    let position_mm = if raw == 0xFF {
                        let v = f64::from_bits(input.u64().unwrap_or(0));
                        [v, base[1], base[2]]
                    } else {
                        let d = |x: i16| x as f64 * 0.05;
                        [
                            base[0] + d(input.i16().unwrap_or(0)),
                            base[1] + d(input.i16().unwrap_or(0)),
                            base[2] + d(input.i16().unwrap_or(0)),
                        ]
                    };
                    fingers.push(FingertipTarget {
                        finger: id,
                        position_mm,
                        valid: raw & 1 == 0,
                    });
                }
                let msg = Message::Fingertips(FingertipCommand {
                    robot: robot.clone(),
                    operator,
                    epoch,
                    seq,
                    capture_time_ns: capture,
                    lease_token: tok,
                    fingers,
                });
                if let Ok(bytes) = encode(&msg) {
                    let offset_ns = 0;
                    let _ = core.receive(now, Inbound::Frame { operator: key, bytes: &bytes, wall_ns: wall, offset_ns });
                }
            }
            1 => {
                let len = input.u8().unwrap_or(0) as usize;
                let bytes = input.0.get(..len.min(input.0.len())).unwrap_or(&[]).to_vec();
                input.0 = &input.0[bytes.len()..];
                let _ = core.receive(now, Inbound::Frame { operator: "alice", bytes: &bytes, wall_ns: wall, offset_ns: input.i16().unwrap_or(0) as i64 * 1_000_000_000 });
            }
            2 => {
                let (Some(k), Some(p), Some(r)) = (input.u8(), input.u8(), input.u8()) else {
                    break;
                };
                let who = OperatorId::new(if p % 2 == 0 { "alice" } else { "mallory" }).unwrap();
                let other = OperatorId::new(if p & 2 == 0 { "alice" } else { "mallory" }).unwrap();
                let request = match r % 4 {
                    0 => LeaseRequest::Acquire { operator: who.clone(), epoch: 1 },
                    1 => LeaseRequest::Renew { operator: who.clone(), epoch: 1 },
                    2 => LeaseRequest::Release { operator: who.clone() },
                    _ => LeaseRequest::HandOver { from: who.clone(), to: other },
                };
                let key = op(k);
                let got = core.receive(now, Inbound::Lease { operator: key, request });
                if let Some(LeaseReply::Granted { holder, token: t, .. }) = got.reply {
                    assert!(holder.as_str() == key || r % 4 == 3, "granted under another operator's key");
                    if holder.as_str() == "alice" && t != 0 {
                        token = t;
                    }
                }
            }
            3 => {
                let (Some(k), Some(d)) = (input.u8(), input.u8()) else {
                    break;
                };
                let _ = core.receive(now, Inbound::Liveliness { operator: op(k), declared: d % 2 == 0 });
            }
            4 => {
                let ticks = input.u8().unwrap_or(0) % 16 + 1;
                for _ in 0..ticks {
                    now += 4 * MS;
                    step(&mut core, now, &mut last_played);
                }
            }
            _ => {
                now += input.i16().unwrap_or(0).unsigned_abs() as u64 * 100_000;
                step(&mut core, now, &mut last_played);
            }
        }
    }
});
