//! Tracking figures of a run over an emulated link (the `netem` binary's `tracking_rms_mm`
//! and `fixed_delay_best_rms_mm`): how closely the fingertip command the robot played
//! followed what the operator sent, and how closely a fixed-delay buffer tuned in hindsight
//! would have, on the same arrivals.
//!
//! - **Reference**: the operator's stream (every frame sent, by capture time, linearly
//!   interpolated) delayed by the run's fastest frame, `L_min = min(arrival − capture)`, and
//!   one frame interval `T` (the median between captures; an interpolating buffer needs the
//!   frame after the playout point): `ref(t) = x_op(t − L_min − T)`, what a link without
//!   jitter, loss or partitions would have let a zero-margin buffer play. More delay costs
//!   error (the operator's motion moves on), so the figure weighs buffering delay against
//!   underruns.
//! - **Tracking RMS**: `sqrt(mean over ticks and fingers of |x_played(t) − ref(t)|²)`, mm,
//!   every tick of the window whatever the staleness state (a frozen command is what the
//!   hand got). The window starts once the station's blend from the hand's rest pose onto
//!   the operator's first command is over ([`settled`]): that is the same on every network.
//! - **Fixed-delay baseline**: dexlink's own playout ([`replay_playout`]: the jitter buffer's
//!   interpolation and extrapolation, the staleness machine's HOLD, fresh-frame and blend
//!   rules) replayed on the same arrivals with the buffer's delay fixed at `D` beyond its
//!   base ([`fixed`]); `D` chosen in hindsight, the best for the run: what a careful
//!   engineer without an adaptive buffer would tune by hand for that network. The same
//!   replay with the station's settings reproduces what it played (the `netem` binary
//!   prints the difference), so the two differ only in the delay.
//!
//! Times here are one clock (ns); the caller maps the station's ticks and arrivals onto the
//! operator's capture clock.

use dexlink_common::wire::Staleness;
use dexlink_robot_station::jitter::{Frame, JitterBuffer, JitterConfig, PlayoutKind, Pushed};
use dexlink_robot_station::staleness::{Alarms, StalenessConfig, StalenessMachine};
use dexlink_robot_station::station::core::{MotionGuard, MotionLimits};

/// A played command: (time, fingertips) per tick.
pub type Played = Vec<(u64, Vec<[f64; 3]>)>;

/// One operator frame: capture time, and arrival where it was received, ns.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    pub capture_ns: u64,
    pub arrival_ns: u64,
    pub pos: Vec<[f64; 3]>,
}

/// The stream at capture time `c` (linear between the frames around it, held at the ends);
/// `frames` sorted by capture time, non-empty.
pub fn at(frames: &[Sample], c: f64) -> Vec<[f64; 3]> {
    let j = frames.partition_point(|f| (f.capture_ns as f64) <= c);
    if j == 0 {
        return frames[0].pos.clone();
    }
    if j == frames.len() {
        return frames[j - 1].pos.clone();
    }
    lerp(&frames[j - 1], &frames[j], c)
}

fn lerp(a: &Sample, b: &Sample, c: f64) -> Vec<[f64; 3]> {
    let span = (b.capture_ns as f64 - a.capture_ns as f64).max(1.0);
    let s = ((c - a.capture_ns as f64) / span).clamp(0.0, 1.0);
    a.pos
        .iter()
        .zip(&b.pos)
        .map(|(p, q)| std::array::from_fn(|k| p[k] + s * (q[k] - p[k])))
        .collect()
}

/// The fastest frame's capture → arrival, ns (`L_min`).
pub fn fastest_ns(arrived: &[Sample]) -> f64 {
    arrived
        .iter()
        .map(|f| f.arrival_ns as f64 - f.capture_ns as f64)
        .fold(f64::INFINITY, f64::min)
}

fn sq(a: &[[f64; 3]], b: &[[f64; 3]]) -> (f64, usize) {
    let n = a.len().min(b.len());
    let s = (0..n)
        .map(|i| (0..3).map(|k| (a[i][k] - b[i][k]).powi(2)).sum::<f64>())
        .sum();
    (s, n)
}

/// The median interval between consecutive captures, ns (`T`); `frames` sorted by capture.
pub fn frame_interval_ns(frames: &[Sample]) -> f64 {
    let mut d: Vec<u64> = frames
        .windows(2)
        .map(|w| w[1].capture_ns.saturating_sub(w[0].capture_ns))
        .collect();
    d.sort_unstable();
    d.get(d.len() / 2).map_or(0.0, |&v| v as f64)
}

/// RMS of the played command against the reference, mm: `played` is (time, fingertips);
/// `sent` every frame the operator sent, sorted by capture time; `lag_ns` is `L_min + T`.
pub fn tracking_rms(played: &[(u64, Vec<[f64; 3]>)], sent: &[Sample], lag_ns: f64) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for (t, x) in played {
        let (ds, dn) = sq(x, &at(sent, *t as f64 - lag_ns));
        s += ds;
        n += dn;
    }
    (s / n.max(1) as f64).sqrt()
}

/// Ticks after the initial blend's end that the window still waits (100 ms at 250 Hz).
pub const SETTLE_TICKS: usize = 25;

/// Where the window starts: `from` (the first LIVE tick) plus the ticks the staleness
/// machine's blend needs to close the distance from the hand's rest pose to the operator's
/// command there at `blend_mm_per_tick`, plus [`SETTLE_TICKS`].
pub fn settled(
    played: &[(u64, Vec<[f64; 3]>)],
    sent: &[Sample],
    lag_ns: f64,
    from: usize,
    blend_mm_per_tick: f64,
) -> usize {
    let Some((t, x)) = played.get(from) else {
        return played.len();
    };
    let r = at(sent, *t as f64 - lag_ns);
    let far = x
        .iter()
        .zip(&r)
        .map(|(p, q)| (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f64>().sqrt())
        .fold(0.0, f64::max);
    from + (far / blend_mm_per_tick).ceil() as usize + SETTLE_TICKS
}

/// One accepted frame as the station recorded it (`/dexlink/frames`): the buffer's input.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Arrived {
    /// Station clock, ns.
    pub arrival_ns: u64,
    pub frame: Frame,
}

/// What dexlink's own playout (its jitter buffer, its motion guard's breach check, then its
/// staleness machine: the blend, the HOLD and SAFE rules, then the motion limits) plays at
/// each tick time from `arrivals` (in arrival order), with the station's settings for each.
/// Pure: what the station's loop does with the same arrivals, in the same order; before
/// the first frame it holds `rest` (where the station held the hand: its first tick's
/// played command).
/// `rearmed(k)` says whether the station had been re-armed by tick `k` (its lease
/// acquisitions are not in the arrivals; the recorded states show them).
pub fn replay_playout(
    arrivals: &[Arrived],
    times: &[u64],
    rest: &[[f64; 3]],
    (jitter, staleness, motion): (JitterConfig, StalenessConfig, MotionLimits),
    rearmed: impl Fn(usize) -> bool,
) -> Vec<(Staleness, Vec<[f64; 3]>)> {
    let n = rest.len();
    let mut here = dexlink_common::FingerMap::splat(n, dexlink_common::Vec3::zeros());
    for (h, r) in here.as_mut_slice().iter_mut().zip(rest) {
        *h = dexlink_common::Vec3::from(*r);
    }
    let mut jb = JitterBuffer::new(n, jitter);
    let mut sm = StalenessMachine::new(staleness);
    let mut guard = MotionGuard::new(motion);
    let mut next = 0;
    let mut epoch = None;
    let mut out = Vec::with_capacity(times.len());
    for (k, &t) in times.iter().enumerate() {
        while next < arrivals.len() && arrivals[next].arrival_ns <= t {
            let a = &arrivals[next];
            if epoch != Some(a.frame.epoch) {
                sm.rearm();
                epoch = Some(a.frame.epoch);
            }
            if let Pushed::Accepted | Pushed::NewEpoch = jb.push(a.frame, a.arrival_ns) {
                sm.on_frame(a.arrival_ns);
            }
            next += 1;
        }
        if rearmed(k) {
            sm.rearm();
        }
        let p = jb.playout(t);
        let (breach, ..) = guard.judge(t, &p.positions, &p.valid);
        if breach.is_some() && sm.state == Staleness::Live {
            sm.hold();
        }
        // as the loop: no operator yet, the hand held where it is
        let cmd =
            if p.kind == PlayoutKind::Underrun && sm.state == Staleness::Hold && epoch.is_none() {
                &here
            } else {
                &p.positions
            };
        let (state, fed) = sm.update(t, cmd, p.kind, Alarms::default());
        let (fed, _) = guard.limit(t, fed);
        out.push((
            state,
            fed.as_slice().iter().map(|v| [v[0], v[1], v[2]]).collect(),
        ));
    }
    out
}

/// dexlink's playout with its jitter buffer held at a fixed delay `delay_ms` (the target
/// neither adapts nor chases late frames): the fixed-delay interpolating buffer.
pub fn fixed(delay_ms: f64, jitter: JitterConfig) -> JitterConfig {
    JitterConfig {
        min_delay_ms: delay_ms,
        max_delay_ms: delay_ms,
        ..jitter
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A ramp at `v` mm/s sampled every 10 ms, each frame arriving `lat(k)` ms later, in
    /// order (as on TCP: nothing overtakes a late frame).
    fn ramp(v: f64, lat: impl Fn(usize) -> f64) -> Vec<Sample> {
        let mut out: Vec<Sample> = (0..400)
            .map(|k| {
                let c = 1_000_000_000 + k as u64 * 10_000_000;
                Sample {
                    capture_ns: c,
                    arrival_ns: c + (lat(k) * 1e6) as u64,
                    pos: vec![[v * k as f64 * 0.01, 0.0, 0.0]],
                }
            })
            .collect();
        for k in 1..out.len() {
            out[k].arrival_ns = out[k].arrival_ns.max(out[k - 1].arrival_ns);
        }
        out
    }

    fn arrivals(f: &[Sample]) -> Vec<Arrived> {
        f.iter()
            .enumerate()
            .map(|(k, s)| {
                let mut pos = [dexlink_common::Vec3::zeros(); dexlink_common::MAX_FINGERS];
                pos[0] = dexlink_common::Vec3::from(s.pos[0]);
                Arrived {
                    arrival_ns: s.arrival_ns,
                    frame: Frame {
                        epoch: 1,
                        seq: k as u64,
                        capture_ns: s.capture_ns,
                        n: 1,
                        pos,
                        valid: [true; dexlink_common::MAX_FINGERS],
                    },
                }
            })
            .collect()
    }

    /// RMS of dexlink's playout at a fixed delay (or its defaults) against the reference,
    /// from the tick it caught up.
    fn rms(f: &[Sample], jitter: JitterConfig) -> f64 {
        let fastest = fastest_ns(f);
        let lag = fastest + frame_interval_ns(f);
        let times: Vec<u64> = (0..900).map(|k| 1_000_000_000 + k * 4_000_000).collect();
        let (states, played): (Vec<Staleness>, Played) = replay_playout(
            &arrivals(f),
            &times,
            &[[0.0; 3]],
            (jitter, StalenessConfig::default(), MotionLimits::default()),
            |_| false,
        )
        .into_iter()
        .zip(&times)
        .map(|((s, x), t)| (s, (*t, x)))
        .unzip();
        // from the first LIVE tick, once the blend onto the stream is over
        let live = states
            .iter()
            .position(|s| *s == Staleness::Live)
            .expect("LIVE");
        let start = settled(&played, f, lag, live, 0.5);
        assert!(start < played.len() / 2, "{start}");
        tracking_rms(&played[start..], f, lag)
    }

    #[test]
    fn a_perfect_link_tracks_exactly_at_one_frame_of_delay() {
        let f = ramp(100.0, |_| 5.0);
        let fastest = fastest_ns(&f);
        assert!((fastest - 5e6).abs() < 1.0);
        assert_eq!(frame_interval_ns(&f), 10e6);
        let lag = fastest + 10e6;
        // the reference itself tracks exactly, and is caught up at once
        let times: Vec<u64> = (300..1800).map(|k| k * 1_000_000).collect();
        let exact: Vec<_> = times.iter().map(|&t| (t, at(&f, t as f64 - lag))).collect();
        assert!(tracking_rms(&exact, &f, lag) < 1e-9);
        // a command that starts 50 mm off settles 100 ticks and the margin later
        let mut off = exact.clone();
        off[3].1[0][0] += 50.0;
        assert_eq!(settled(&off, &f, lag, 3, 0.5), 3 + 100 + SETTLE_TICKS);
        // dexlink's buffer at one frame interval interpolates the ramp exactly; more delay
        // costs its motion (20 ms at 100 mm/s: 2 mm)
        let d = JitterConfig::default();
        let one = rms(&f, fixed(10.0, d));
        assert!(one < 0.05, "{one}");
        let late = rms(&f, fixed(30.0, d));
        assert!((late - 2.0).abs() < 0.1, "{late}");
    }

    #[test]
    fn holding_through_stalls_costs_less_than_covering_them() {
        // every 20th frame 40 ms late (everything behind it waits), at 20 mm/s
        let f = ramp(20.0, |k| if k % 20 == 0 { 45.0 } else { 5.0 });
        let d = JitterConfig::default();
        let grid: Vec<(f64, f64)> = (5..40)
            .map(|k| 2.0 * k as f64)
            .map(|ms| (ms, rms(&f, fixed(ms, d))))
            .collect();
        let best = grid
            .iter()
            .copied()
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap();
        let at_ms = |ms: f64| grid.iter().find(|g| g.0 == ms).unwrap().1;
        // at one frame interval each stall runs out the extrapolation: HOLD, then the
        // backlog's fresh frames and the blend back; that costs something, but covering
        // the stalls (40 ms more: 0.8 mm on every tick) costs more
        assert!(at_ms(10.0) > 0.1, "{grid:?}");
        assert!((at_ms(50.0) - 0.8).abs() < 0.05, "{grid:?}");
        assert!(best.0 <= 22.0, "{grid:?}");
        assert!(best.1 < 0.5 * at_ms(50.0), "{grid:?}");
    }
}
