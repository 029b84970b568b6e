//! The whole station core on arbitrary network input (`schedule.rs`): ingress, jitter
//! buffer, staleness, motion limits and the controller, with a kinematic hand (joints at
//! their targets, no forces). Nothing may panic; every tick the played command must be
//! finite and within the speed bound, and every joint target finite: no input moves a
//! fingertip faster than the bound.
#![no_main]

#[path = "schedule.rs"]
mod schedule;

use dexlink_common::wire::{LeaseReply, Message};
use dexlink_common::{HandModel, RobotId, encode};
use dexlink_robot_station::control::{ControlConfig, Controller};
use dexlink_robot_station::driver::{DriverError, DriverStats, HandCommand, HandDriver, HandState};
use dexlink_robot_station::station::core::{Inbound, LoopSettings, MotionLimits, StationCore};
use dexlink_robot_station::station::ingress::Ingress;
use libfuzzer_sys::fuzz_target;
use schedule::{MS, Op, WALL0};
use std::sync::OnceLock;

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
            assert!(
                c.q_target.iter().all(|v| v.is_finite()),
                "joint target {:?}",
                c.q_target
            );
            *q = c.q_target;
        }
        Ok(())
    }
    fn advance(&mut self) -> Result<(), DriverError> {
        self.t += 4 * MS;
        Ok(())
    }
    fn stats(&self) -> DriverStats {
        DriverStats {
            states: self.t / (4 * MS),
            ..DriverStats::default()
        }
    }
    /// Every read is of the period just stepped.
    fn state_age_ns(&self) -> u64 {
        0
    }
}

struct Fixture {
    hand: HandModel,
    controller: Controller,
    robot: RobotId,
    q0: Vec<[f64; 3]>,
    tips: Vec<[f64; 3]>,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let hand = HandModel::default_hand();
        let controller = Controller::new(hand.clone(), ControlConfig::default()).unwrap();
        let q0 = hand.fingers().iter().map(|f| f.mid_range()).collect();
        let tips = schedule::rest_tips(&hand);
        Fixture {
            hand,
            controller,
            robot: RobotId::new("hand-01").unwrap(),
            q0,
            tips,
        }
    })
}

fuzz_target!(|data: &[u8]| {
    let fx = fixture();
    let limits = MotionLimits::default();
    let mut core = StationCore::new(
        Ingress::new(fx.robot.clone(), &fx.hand, 2000),
        fx.controller.clone(),
        Kinematic {
            q: fx.q0.clone(),
            t: 0,
        },
        LoopSettings {
            motion: limits,
            ..LoopSettings::default()
        },
    );
    let mut now = 0u64;
    let mut token = 0u64;
    let mut last: Option<(u64, Vec<[f64; 3]>)> = None;
    let mut step = |core: &mut StationCore<Kinematic>, now: u64| {
        core.step(now, 0.0).expect("the kinematic hand never fails");
        let played = core.control.record().x_o_played.as_slice().to_vec();
        for p in &played {
            assert!(p.iter().all(|v| v.is_finite()), "played {p:?}");
        }
        if let Some((t, prev)) = &last {
            let dt = ((now - t) as f64 * 1e-9).clamp(1e-4, 0.008);
            for (a, b) in prev.iter().zip(&played) {
                let d =
                    ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2) + (b[2] - a[2]).powi(2)).sqrt();
                assert!(
                    d <= limits.max_speed_mm_s * dt * (1.0 + 1e-9) + 1e-9,
                    "a played fingertip stepped {d} mm in {dt} s"
                );
            }
        }
        last = Some((now, played));
    };
    step(&mut core, now);
    for op in schedule::decode(data, &fx.robot, &fx.tips) {
        let wall_ns = WALL0 + now;
        match op {
            Op::Frame {
                key,
                mut cmd,
                current_token,
                offset_ns,
            } => {
                if current_token && cmd.operator.as_str() == "alice" {
                    cmd.lease_token = token;
                }
                if let Ok(bytes) = encode(&Message::Fingertips(cmd)) {
                    let f = Inbound::Frame {
                        operator: key,
                        bytes: &bytes,
                        wall_ns,
                        offset_ns,
                    };
                    let _ = core.receive(now, f);
                }
            }
            Op::Raw {
                key,
                bytes,
                offset_ns,
            } => {
                let f = Inbound::Frame {
                    operator: key,
                    bytes: &bytes,
                    wall_ns,
                    offset_ns,
                };
                let _ = core.receive(now, f);
            }
            Op::Lease { key, request } => {
                let r = core.receive(
                    now,
                    Inbound::Lease {
                        operator: key,
                        request,
                    },
                );
                if let Some(LeaseReply::Granted {
                    holder, token: t, ..
                }) = r.reply
                    && holder.as_str() == "alice"
                {
                    token = t;
                }
            }
            Op::Liveliness { operator, declared } => {
                let _ = core.receive(now, Inbound::Liveliness { operator, declared });
            }
            Op::Ticks(n) => {
                for _ in 0..n {
                    now += 4 * MS;
                    step(&mut core, now);
                }
            }
            Op::Jump(ns) => {
                now += ns;
                step(&mut core, now);
            }
        }
    }
});
