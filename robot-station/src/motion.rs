//! The motion guard: bounds on the fingertip command the control loop plays, whatever the
//! network delivered. It sits after the jitter buffer's playout ([`crate::jitter`]) and the
//! staleness machine ([`crate::staleness`]) in the loop ([`crate::station::core`]): it judges
//! the command from playout (a breach in LIVE moves the station to HOLD) and clamps what is
//! played to the bounds in every state. Pure and allocation-free, time as an argument.

use dexlink_common::{FingerId, FingerMap, Vec3};

/// Bounds on the command the loop plays, whatever arrived (a robot arm's reflexes, as
/// Franka's FCI rejects commands that break its velocity and acceleration limits): no frame,
/// sequence number, epoch or timestamp moves a played fingertip faster or accelerates it
/// harder than this. A LIVE command that would break them moves the station to HOLD, with
/// the finger and the figure as the reason; what is played stays within both bounds.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MotionLimits {
    /// Largest speed of a played fingertip, mm/s: |v_k| = |x_k − x_{k−1}| / dt ≤ this
    /// (dt at most two periods, so a late tick cannot step further).
    pub max_speed_mm_s: f64,
    /// Largest acceleration of a played fingertip, mm/s²: |v_k − v_{k−1}| / τ ≤ this, τ
    /// the time between the middles of the two ticks the velocities span, at least one
    /// period ([`PERIOD_S`]): a short tick after a late one is no harder acceleration.
    pub max_accel_mm_s2: f64,
}

impl Default for MotionLimits {
    fn default() -> Self {
        MotionLimits {
            max_speed_mm_s: 1000.0,
            max_accel_mm_s2: 100_000.0,
        }
    }
}

impl MotionLimits {
    /// Refuses bounds that are not positive finite numbers.
    pub fn validate(&self) -> Result<(), String> {
        for (v, name) in [
            (self.max_speed_mm_s, "max_speed_mm_s"),
            (self.max_accel_mm_s2, "max_accel_mm_s2"),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!(
                    "[motion] {name} must be a positive number, not {v}"
                ));
            }
        }
        Ok(())
    }
}

/// The motion limits applied to the played command, tick by tick (pure, allocation-free;
/// the loop and offline replays of its playout use the same one): [`MotionGuard::judge`]
/// checks the command from playout against the bounds (a breach in LIVE is a HOLD),
/// [`MotionGuard::limit`] clamps what is played to them whatever the state.
#[derive(Clone, Debug)]
pub struct MotionGuard {
    limits: MotionLimits,
    /// The command played last tick, when, and its per-finger velocity (mm/s).
    last_played: Option<(u64, FingerMap<Vec3>, FingerMap<Vec3>)>,
    /// The previous command from playout, its velocity and the length of the tick that
    /// velocity spans (s), for the breach check.
    last_fed: Option<(FingerMap<Vec3>, FingerMap<Vec3>, f64)>,
}

/// The loop's period, s: the shortest span an acceleration is judged over.
pub const PERIOD_S: f64 = 0.004;

/// The length of the tick from `last_ns` to `now_ns`, s, within [0.1 ms, two periods].
fn tick_s(last_ns: u64, now_ns: u64) -> f64 {
    (now_ns.saturating_sub(last_ns) as f64 * 1e-9).clamp(1e-4, 2.0 * PERIOD_S)
}

impl MotionGuard {
    pub fn new(limits: MotionLimits) -> MotionGuard {
        MotionGuard {
            limits,
            last_played: None,
            last_fed: None,
        }
    }

    /// Whether the command from playout breaks a motion limit against the previous tick's
    /// (fingers the glove lost are not judged), and its largest speed and acceleration.
    pub fn judge(
        &mut self,
        now_ns: u64,
        cmd: &FingerMap<Vec3>,
        valid: &FingerMap<bool>,
    ) -> (Option<MotionBreach>, f64, f64) {
        let (mut peak_speed, mut peak_accel) = (0.0f64, 0.0f64);
        let dt = self
            .last_played
            .as_ref()
            .map_or(PERIOD_S, |(t, ..)| tick_s(*t, now_ns));
        let mut v_now = FingerMap::splat(cmd.len(), Vec3::zeros());
        let mut worst: Option<(f64, MotionBreach)> = None;
        if let Some((prev, v_prev, dt_prev)) = &self.last_fed {
            // the two velocities are averages over their ticks: their middles are this far
            // apart (a late tick and the short one after it are a period apart, not 0.1 ms)
            let tau = ((dt + dt_prev) / 2.0).max(PERIOD_S);
            for i in 0..cmd.len().min(prev.len()) {
                let v = (cmd.as_slice()[i] - prev.as_slice()[i]) / dt;
                v_now.as_mut_slice()[i] = v;
                if !valid.as_slice().get(i).copied().unwrap_or(false) {
                    continue;
                }
                let speed = v.norm();
                let accel = (v - v_prev.as_slice()[i]).norm() / tau;
                peak_speed = peak_speed.max(speed);
                peak_accel = peak_accel.max(accel);
                // how far over its bound, as a ratio (NaN counts as over)
                let over =
                    (speed / self.limits.max_speed_mm_s).max(accel / self.limits.max_accel_mm_s2);
                if !(over <= 1.0) && worst.as_ref().is_none_or(|(w, _)| over > *w) {
                    let finger = FingerId::new(i).expect("i < MAX_FINGERS");
                    worst = Some((
                        over,
                        MotionBreach {
                            finger,
                            speed_mm_s: speed,
                            accel_mm_s2: accel,
                            max_speed_mm_s: self.limits.max_speed_mm_s,
                            max_accel_mm_s2: self.limits.max_accel_mm_s2,
                        },
                    ));
                }
            }
        }
        self.last_fed = Some((*cmd, v_now, dt));
        (worst.map(|(_, b)| b), peak_speed, peak_accel)
    }

    /// Play `fed` within the motion limits: each fingertip's velocity changes by at most
    /// `max_accel_mm_s2 × dt` per tick and is at most `max_speed_mm_s` (a non-finite
    /// command holds still).
    pub fn limit(&mut self, now_ns: u64, mut fed: FingerMap<Vec3>) -> (FingerMap<Vec3>, bool) {
        let mut limited = false;
        let mut vel = FingerMap::splat(fed.len(), Vec3::zeros());
        if let Some((t, last, v_last)) = &self.last_played {
            let dt = tick_s(*t, now_ns);
            let (v_max, dv_max) = (self.limits.max_speed_mm_s, self.limits.max_accel_mm_s2 * dt);
            for i in 0..fed.len().min(last.len()) {
                let (x, l, vl) = (
                    &mut fed.as_mut_slice()[i],
                    last.as_slice()[i],
                    v_last.as_slice()[i],
                );
                let want = (*x - l) / dt;
                if !want.iter().all(|c| c.is_finite()) {
                    *x = l;
                    limited = true;
                    continue;
                }
                let mut v = want;
                let dv = v - vl;
                if dv.norm() > dv_max {
                    v = vl + dv * (dv_max / dv.norm());
                }
                if v.norm() > v_max {
                    v *= v_max / v.norm();
                }
                if (v - want).norm() * dt > 1e-9 {
                    limited = true;
                    *x = l + v * dt;
                }
                vel.as_mut_slice()[i] = (*x - l) / dt;
            }
        }
        self.last_played = Some((now_ns, fed, vel));
        (fed, limited)
    }
}

/// Which bound a command broke, on which finger, by how much (the reason for HOLD).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotionBreach {
    pub finger: FingerId,
    /// The command's speed, mm/s, and acceleration, mm/s², as it arrived from playout.
    pub speed_mm_s: f64,
    pub accel_mm_s2: f64,
    pub max_speed_mm_s: f64,
    pub max_accel_mm_s2: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bundled recording's hardest motion, 9.6 m/s² at its peak, as playout gives it: a
    /// 2 Hz swing of 61 mm (764 mm/s at most), 100 Hz frames interpolated linearly, sampled
    /// at the ticks.
    fn honest(t_s: f64) -> f64 {
        let w = 2.0 * std::f64::consts::PI * 2.0;
        let amp = 9600.0 / (w * w); // mm
        let knot = |k: f64| amp * (1.0 - (w * k * 0.01).cos());
        let k = (t_s / 0.01).floor();
        let f = t_s / 0.01 - k;
        knot(k) * (1.0 - f) + knot(k + 1.0) * f
    }

    fn cmd(x: f64) -> FingerMap<Vec3> {
        FingerMap::splat(3, Vec3::new(x, 0.0, 0.0))
    }

    /// A busy machine's loop: one tick 4 ms late, the next 0.1 ms after it, wherever that
    /// falls between the frames. The honest stream is never a breach (the campaign's false
    /// HOLDs read 10^5-10^6 mm/s² here, over the short tick's 0.1 ms).
    #[test]
    fn a_late_tick_is_no_acceleration() {
        let valid = FingerMap::splat(3, true);
        for late_at in 0..40u64 {
            let mut g = MotionGuard::new(MotionLimits::default());
            let mut t_ns = 0u64;
            let mut peak = 0.0f64;
            for k in 0..120u64 {
                t_ns += match k {
                    _ if k == 40 + late_at => 8_000_000,
                    _ if k == 41 + late_at => 100_000,
                    _ => 4_000_000,
                };
                let x = honest(t_ns as f64 * 1e-9);
                let (breach, _, accel) = g.judge(t_ns, &cmd(x), &valid);
                g.limit(t_ns, cmd(x));
                assert!(
                    breach.is_none(),
                    "late tick {late_at}, tick {k}: {breach:?}"
                );
                peak = peak.max(accel);
            }
            assert!(peak < 30_000.0, "late tick {late_at}: {peak} mm/s²");
        }
    }

    /// A real jump is still a breach, on regular ticks and on a short one.
    #[test]
    fn a_jump_is_a_breach() {
        let valid = FingerMap::splat(3, true);
        for short in [4_000_000u64, 100_000] {
            let mut g = MotionGuard::new(MotionLimits::default());
            let mut t = 0;
            for _ in 0..10 {
                t += 4_000_000;
                assert!(g.judge(t, &cmd(0.0), &valid).0.is_none());
            }
            t += short;
            // 2 mm in one tick from rest: 500 mm/s in 4 ms is 125,000 mm/s²
            let b = g.judge(t, &cmd(2.0), &valid).0;
            assert!(b.is_some(), "tick of {short} ns");
        }
    }
}
