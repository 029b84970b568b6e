//! Staleness of the operator stream, on the robot's own clock.
//!
//! - **LIVE**: frames arrive; the jitter buffer plays out (extrapolating at most ~20 ms).
//! - **HOLD**: underrun, or no frame for `hold_after_ms` (~50 ms): the operator's command is
//!   frozen; the constraint and the grasp forces keep the object.
//! - **SAFE**: no frame for `safe_after_ms` (~500 ms), operator liveliness lost, lease revoked
//!   or a persistent overload: the grasp is kept, the operator is not followed until re-armed
//!   (a new epoch, or a lease acquired again).
//!
//! Back to LIVE only after `fresh_frames` consecutive fresh frames, then a rate-limited blend
//! from the frozen command to the live one: never a step (each fingertip moves at most
//! `blend_mm_per_tick` per 4 ms tick, a speed: `blend_mm_per_tick / 4 ms`, whatever the time
//! between two ticks, until it has caught up).

use crate::jitter::PlayoutKind;
use dexlink_common::wire::Staleness;
use dexlink_common::{FingerMap, Vec3};
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StalenessConfig {
    pub hold_after_ms: f64,
    pub safe_after_ms: f64,
    pub fresh_frames: u32,
    pub blend_mm_per_tick: f64,
}

impl Default for StalenessConfig {
    fn default() -> Self {
        StalenessConfig {
            hold_after_ms: 50.0,
            safe_after_ms: 500.0,
            fresh_frames: 5,
            blend_mm_per_tick: 0.5,
        }
    }
}

/// The control period the blend's rate is given in (250 Hz), ns.
const PERIOD_NS: u64 = 4_000_000;

/// Why the stream is not followed.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Alarms {
    pub liveliness_lost: bool,
    pub lease_revoked: bool,
    pub overload: bool,
}

/// The state machine and the command it lets through.
#[derive(Clone, Debug)]
pub struct StalenessMachine {
    cfg: StalenessConfig,
    pub state: Staleness,
    last_frame_ns: Option<u64>,
    fresh: u32,
    armed: bool,
    /// The command fed to the controller (frozen in HOLD/SAFE, blended back to LIVE).
    fed: Option<FingerMap<Vec3>>,
    blending: bool,
    /// The last update's time, for the blend's step (a speed, not a distance per tick).
    last_ns: Option<u64>,
    pub transitions: u64,
}

impl StalenessMachine {
    pub fn new(cfg: StalenessConfig) -> StalenessMachine {
        StalenessMachine {
            cfg,
            state: Staleness::Hold,
            last_frame_ns: None,
            fresh: 0,
            armed: true,
            fed: None,
            blending: false,
            last_ns: None,
            transitions: 0,
        }
    }

    /// A fresh frame was accepted at `now_ns`.
    pub fn on_frame(&mut self, now_ns: u64) {
        self.last_frame_ns = Some(now_ns);
        self.fresh = self.fresh.saturating_add(1);
    }

    /// A LIVE command broke a motion limit, or the hand's state is late: HOLD now, the
    /// command frozen where it was, back to LIVE (with the blend) only after `fresh_frames`
    /// more fresh frames.
    pub fn hold(&mut self) {
        if self.state == Staleness::Live {
            self.go(Staleness::Hold);
        }
    }

    /// The operator re-armed (new epoch or lease): SAFE may be left again.
    pub fn rearm(&mut self) {
        self.armed = true;
    }

    fn go(&mut self, s: Staleness) {
        if s != self.state {
            self.transitions += 1;
            if s == Staleness::Safe {
                self.armed = false;
            }
            if s != Staleness::Live {
                self.fresh = 0;
                self.blending = false;
            } else {
                self.blending = true;
            }
            self.state = s;
        }
    }

    /// One tick: decide the state and return the command to feed the controller.
    pub fn update(
        &mut self,
        now_ns: u64,
        playout: &FingerMap<Vec3>,
        kind: PlayoutKind,
        alarms: Alarms,
    ) -> (Staleness, FingerMap<Vec3>) {
        let silent_ms = self
            .last_frame_ns
            .map_or(f64::INFINITY, |t| now_ns.saturating_sub(t) as f64 * 1e-6);
        let underrun = kind == PlayoutKind::Underrun;
        let next = if alarms.liveliness_lost
            || alarms.lease_revoked
            || alarms.overload
            || silent_ms > self.cfg.safe_after_ms
        {
            Staleness::Safe
        } else {
            match self.state {
                Staleness::Live if underrun || silent_ms > self.cfg.hold_after_ms => {
                    Staleness::Hold
                }
                Staleness::Live => Staleness::Live,
                Staleness::Hold | Staleness::Safe => {
                    let may = self.state == Staleness::Hold || self.armed;
                    if may
                        && !underrun
                        && self.fresh >= self.cfg.fresh_frames
                        && silent_ms <= self.cfg.hold_after_ms
                    {
                        Staleness::Live
                    } else {
                        self.state
                    }
                }
            }
        };
        self.go(next);
        // the blend's step for the time since the last update: a tick that wakes late and
        // the short one after it move the same speed (a per-tick step asked 357 mm/s of the
        // motion limiter after a late tick, which held part of it back and released it in
        // one 0.71 mm tick: lab/FINDINGS.md, "A step in LIVE under load"); the period is
        // 4 ms, and no step covers more than two
        let dt_ns = self
            .last_ns
            .map_or(PERIOD_NS, |t| now_ns.saturating_sub(t).min(2 * PERIOD_NS));
        self.last_ns = Some(now_ns);
        let step_mm = self.cfg.blend_mm_per_tick * dt_ns as f64 / PERIOD_NS as f64;
        let fed = match (self.state, self.fed) {
            (_, None) => *playout,
            (Staleness::Live, Some(prev)) if self.blending => {
                // rate-limited blend toward the live command
                let mut out = prev;
                let mut caught_up = true;
                for i in 0..out.len() {
                    let d = playout.as_slice()[i] - prev.as_slice()[i];
                    let len = d.norm();
                    if len > step_mm {
                        out.as_mut_slice()[i] = prev.as_slice()[i] + d * (step_mm / len);
                        caught_up = false;
                    } else {
                        out.as_mut_slice()[i] = playout.as_slice()[i];
                    }
                }
                if caught_up {
                    self.blending = false;
                }
                out
            }
            (Staleness::Live, Some(_)) => *playout,
            (_, Some(prev)) => prev,
        };
        self.fed = Some(fed);
        (self.state, fed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cmd(x: f64) -> FingerMap<Vec3> {
        FingerMap::splat(3, Vec3::new(x, 0.0, 0.0))
    }

    #[test]
    fn live_hold_safe_and_back_without_steps() {
        let mut m = StalenessMachine::new(StalenessConfig::default());
        let mut now = 0u64;
        let tick = 4_000_000u64;
        // frames every 10 ms: goes LIVE after 5 fresh frames
        for k in 0..50 {
            if k % 2 == 0 || k % 5 == 0 {
                m.on_frame(now);
            }
            m.update(now, &cmd(0.0), PlayoutKind::Interpolated, Alarms::default());
            now += tick;
        }
        assert_eq!(m.state, Staleness::Live);
        // silence: HOLD after ~50 ms, SAFE after ~500 ms; the command stays frozen
        let mut hold_at = None;
        let mut safe_at = None;
        for k in 0..150 {
            let (s, fed) = m.update(now, &cmd(100.0), PlayoutKind::Underrun, Alarms::default());
            if s == Staleness::Hold && hold_at.is_none() {
                hold_at = Some(k);
            }
            if s == Staleness::Safe && safe_at.is_none() {
                safe_at = Some(k);
            }
            assert_eq!(fed, cmd(0.0), "frozen while not live");
            now += tick;
        }
        assert_eq!(hold_at, Some(0), "an underrun holds at once");
        // last frame at 192 ms, this loop starts at 200 ms: silence = 8 ms + 4 ms × k
        let silent_at_safe = safe_at.unwrap() as f64 * 4.0 + 8.0;
        assert!(
            silent_at_safe > 500.0 && silent_at_safe <= 504.0,
            "SAFE after {silent_at_safe} ms of silence"
        );
        // frames again, but not re-armed: stays SAFE
        for _ in 0..20 {
            m.on_frame(now);
            let (s, _) = m.update(
                now,
                &cmd(10.0),
                PlayoutKind::Interpolated,
                Alarms::default(),
            );
            assert_eq!(s, Staleness::Safe);
            now += tick;
        }
        m.rearm();
        let mut prev = cmd(0.0);
        let mut went_live = false;
        for _ in 0..100 {
            m.on_frame(now);
            let (s, fed) = m.update(
                now,
                &cmd(10.0),
                PlayoutKind::Interpolated,
                Alarms::default(),
            );
            went_live |= s == Staleness::Live;
            let step = (fed.as_slice()[0] - prev.as_slice()[0]).norm();
            assert!(step <= 0.5 + 1e-12, "step {step} mm in one tick");
            prev = fed;
            now += tick;
        }
        assert!(went_live);
        assert_eq!(prev, cmd(10.0), "caught up with the live command");
    }

    /// The blend is a speed: a tick that wakes late moves further, the short one after it
    /// less, so the command's speed stays the blend's (a per-tick step after a late tick
    /// asked the motion limiter for 357 mm/s).
    #[test]
    fn the_blend_moves_at_its_speed_whatever_the_time_between_ticks() {
        let mut m = StalenessMachine::new(StalenessConfig::default());
        let mut now = 0u64;
        // LIVE at 0, then a jump of the command to 100 mm: the blend
        for _ in 0..10 {
            m.on_frame(now);
            m.update(now, &cmd(0.0), PlayoutKind::Interpolated, Alarms::default());
            now += 4_000_000;
        }
        m.hold();
        for _ in 0..10 {
            m.on_frame(now);
            m.update(
                now,
                &cmd(100.0),
                PlayoutKind::Interpolated,
                Alarms::default(),
            );
            now += 4_000_000;
        }
        assert_eq!(m.state, Staleness::Live);
        let mut last = m.fed.unwrap().as_slice()[0].x;
        // the last update was at `now` - 4 ms
        now -= 4_000_000;
        for dt_ms in [4.0, 6.7, 1.4, 3.9, 4.0, 12.0] {
            now += (dt_ms * 1e6) as u64;
            m.on_frame(now);
            let (_, fed) = m.update(
                now,
                &cmd(100.0),
                PlayoutKind::Interpolated,
                Alarms::default(),
            );
            let x = fed.as_slice()[0].x;
            let speed = (x - last) / (dt_ms * 1e-3);
            // 125 mm/s; a gap longer than two periods moves two periods' worth
            let want = if dt_ms > 8.0 {
                125.0 * 8.0 / dt_ms
            } else {
                125.0
            };
            assert!((speed - want).abs() < 1e-6, "{dt_ms} ms: {speed} mm/s");
            last = x;
        }
    }

    #[test]
    fn alarms_go_safe_at_once() {
        let mut m = StalenessMachine::new(StalenessConfig::default());
        for k in 0..10 {
            m.on_frame(k * 4_000_000);
            m.update(
                k * 4_000_000,
                &cmd(0.0),
                PlayoutKind::Interpolated,
                Alarms::default(),
            );
        }
        assert_eq!(m.state, Staleness::Live);
        let (s, _) = m.update(
            44_000_000,
            &cmd(0.0),
            PlayoutKind::Interpolated,
            Alarms {
                liveliness_lost: true,
                ..Default::default()
            },
        );
        assert_eq!(s, Staleness::Safe);
    }
}
