//! Jitter buffer for the operator's fingertip stream (NetEq-style).
//!
//! - Dedupe by sequence number; frames are kept ordered by capture time, so reordering is
//!   undone; a new epoch (operator restart) resets the stream.
//! - Delay estimation on *relative* delay: `d = arrival (robot clock) − capture (operator
//!   clock)`. Its windowed minimum is the base (clock offset + the fastest path), so the
//!   unknown clock offset cancels; `d − base` is the jitter, accumulated in a forgetting
//!   histogram. The target delay is a high quantile of it plus a margin, bounded.
//! - Playout: the playout point (in operator time) is `now − base − delay`; `delay` slews
//!   toward the target at a bounded rate, never jumps. Frames around the playout point are
//!   interpolated with Catmull-Rom (linear at the edges); past the newest frame it
//!   extrapolates for at most `extrapolate_max_ms`, then reports an underrun.
//! - Frames that arrive after their playout point are late-loss; when late-loss exceeds
//!   `late_loss_target` the target is raised.
//! - A frame whose relative delay is below the base by more than `max_delay_ms` (captured
//!   "in the future": a forged or broken timestamp, or the operator's clock stepped forward)
//!   would move the base, and with it the playout point, past every honest frame. It is set
//!   aside (counted `ahead`) until [`AHEAD_CONFIRM`] consecutive frames agree on the new
//!   base; any frame in between that fits the old base ends the run.
//!
//! Pure and allocation-free after construction: the control thread calls it every tick.

use dexlink_common::{FingerMap, MAX_FINGERS, Vec3};
use serde::{Deserialize, Serialize};

/// Jitter buffer settings (documented defaults).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct JitterConfig {
    /// Quantile of the jitter distribution the target delay covers.
    pub quantile: f64,
    /// Added to that quantile, ms.
    pub margin_ms: f64,
    pub min_delay_ms: f64,
    pub max_delay_ms: f64,
    /// Window of the minimum relative delay (the base), s.
    pub base_window_s: f64,
    /// Histogram forgetting factor per frame.
    pub forgetting: f64,
    /// Largest playout-rate change: the delay moves at most this fraction of elapsed time.
    pub slew: f64,
    /// Late-loss rate above which the target is raised.
    pub late_loss_target: f64,
    /// Longest extrapolation past the newest frame before an underrun, ms.
    pub extrapolate_max_ms: f64,
}

impl Default for JitterConfig {
    fn default() -> Self {
        JitterConfig {
            quantile: 0.97,
            margin_ms: 5.0,
            min_delay_ms: 10.0,
            max_delay_ms: 150.0,
            base_window_s: 10.0,
            forgetting: 0.998,
            slew: 0.1,
            late_loss_target: 0.01,
            extrapolate_max_ms: 20.0,
        }
    }
}

/// One operator frame as the buffer stores it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Frame {
    pub epoch: u32,
    pub seq: u64,
    /// Operator clock, ns.
    pub capture_ns: u64,
    pub n: usize,
    pub pos: [Vec3; MAX_FINGERS],
    pub valid: [bool; MAX_FINGERS],
}

/// What happened to a pushed frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pushed {
    Accepted,
    Duplicate,
    /// Arrived after its playout point.
    Late,
    /// A new epoch started: the buffer was reset, then the frame accepted.
    NewEpoch,
    /// Captured too far ahead of the base to be believed yet (module doc): set aside.
    Ahead,
}

/// Consecutive frames ahead of the base, agreeing with each other, before the base moves
/// to them (50 ms of a 100 Hz stream).
pub const AHEAD_CONFIRM: u32 = 5;

/// How the playout value was produced.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PlayoutKind {
    Interpolated,
    /// Past the newest frame by this many ms (within the limit).
    Extrapolated(f64),
    /// Past the newest frame beyond the limit (or no frame yet): hold the last value.
    Underrun,
}

/// The playout at one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Playout {
    pub kind: PlayoutKind,
    pub positions: FingerMap<Vec3>,
    pub valid: FingerMap<bool>,
    /// Delay currently applied and its target, ms.
    pub delay_ms: f64,
    pub target_ms: f64,
}

const CAP: usize = 64;
const BINS: usize = 200; // 1 ms bins
const RECENT: usize = 256;

/// Counters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct JitterCounters {
    pub received: u64,
    pub duplicates: u64,
    pub late: u64,
    pub reordered: u64,
    pub underruns: u64,
    pub epochs: u64,
    /// Frames set aside as captured too far ahead of the base.
    pub ahead: u64,
}

/// The buffer.
#[derive(Clone, Debug)]
pub struct JitterBuffer {
    cfg: JitterConfig,
    n: usize,
    frames: [Option<Frame>; CAP],
    len: usize,
    epoch: Option<u32>,
    recent: [u64; RECENT],
    recent_len: usize,
    max_seq: Option<u64>,
    /// windowed minimum of relative delay: (arrival_ns, d_ns) candidates, monotone deque
    min_q: [(u64, i64); CAP],
    min_len: usize,
    /// Consecutive frames ahead of the base: how many, and the largest relative delay
    /// among them (ns).
    ahead: (u32, i64),
    hist: [f64; BINS],
    hist_total: f64,
    late_rate: f64,
    extra_ms: f64,
    delay_ms: Option<f64>,
    /// Playout offset `base + delay`, ns (robot clock minus operator clock): what slews.
    offset_ns: Option<f64>,
    last_now: Option<u64>,
    last_play_capture: Option<i64>,
    last_out: Option<(FingerMap<Vec3>, FingerMap<bool>)>,
    /// The last arrival (robot clock), and the capture time (operator clock) up to which
    /// frames are an outage's backlog, kept out of the delay statistics.
    last_arrival_ns: Option<u64>,
    backlog_until_capture: Option<i64>,
    pub counters: JitterCounters,
}

impl JitterBuffer {
    pub fn new(n_fingers: usize, cfg: JitterConfig) -> JitterBuffer {
        JitterBuffer {
            cfg,
            n: n_fingers,
            frames: [None; CAP],
            len: 0,
            epoch: None,
            recent: [0; RECENT],
            recent_len: 0,
            max_seq: None,
            min_q: [(0, 0); CAP],
            min_len: 0,
            ahead: (0, 0),
            hist: [0.0; BINS],
            hist_total: 0.0,
            late_rate: 0.0,
            extra_ms: 0.0,
            delay_ms: None,
            offset_ns: None,
            last_now: None,
            last_play_capture: None,
            last_out: None,
            last_arrival_ns: None,
            backlog_until_capture: None,
            counters: JitterCounters::default(),
        }
    }

    fn reset_stream(&mut self) {
        self.frames = [None; CAP];
        self.len = 0;
        self.recent_len = 0;
        self.max_seq = None;
        self.last_play_capture = None;
    }

    fn base_ns(&self) -> Option<i64> {
        (self.min_len > 0).then(|| self.min_q[0].1)
    }

    /// Target delay from the histogram, ms.
    pub fn target_ms(&self) -> f64 {
        let mut q_ms = 0.0;
        if self.hist_total > 0.0 {
            let goal = self.cfg.quantile * self.hist_total;
            let mut acc = 0.0;
            for (i, h) in self.hist.iter().enumerate() {
                acc += h;
                if acc >= goal {
                    q_ms = i as f64 + 1.0;
                    break;
                }
            }
        }
        (q_ms + self.cfg.margin_ms + self.extra_ms)
            .clamp(self.cfg.min_delay_ms, self.cfg.max_delay_ms)
    }

    /// A frame arrived at `arrival_ns` (robot clock).
    pub fn push(&mut self, f: Frame, arrival_ns: u64) -> Pushed {
        self.counters.received += 1;
        let mut result = Pushed::Accepted;
        if self.epoch != Some(f.epoch) {
            if self.epoch.is_some() {
                self.counters.epochs += 1;
            }
            self.epoch = Some(f.epoch);
            self.reset_stream();
            // a new session may run on another clock: its own frames set the base
            self.min_len = 0;
            self.ahead = (0, 0);
            result = Pushed::NewEpoch;
        }
        // set aside before its sequence number counts: a frame from the future must not make
        // the honest frame of the same number a duplicate
        let d = arrival_ns as i64 - f.capture_ns as i64;
        if self.set_aside(d) {
            self.counters.ahead += 1;
            return Pushed::Ahead;
        }
        if self.recent[..self.recent_len].contains(&f.seq) {
            self.counters.duplicates += 1;
            return Pushed::Duplicate;
        }
        if self.recent_len < RECENT {
            self.recent[self.recent_len] = f.seq;
            self.recent_len += 1;
        } else {
            self.recent.copy_within(1.., 0);
            self.recent[RECENT - 1] = f.seq;
        }
        // delay statistics (also for late frames: they are the evidence for a larger delay)
        if self.max_seq.is_some_and(|m| f.seq < m) {
            self.counters.reordered += 1;
        }
        self.max_seq = Some(self.max_seq.map_or(f.seq, |m| m.max(f.seq)));
        let window = (self.cfg.base_window_s * 1e9) as u64;
        while self.min_len > 0 && self.min_q[self.min_len - 1].1 >= d {
            self.min_len -= 1;
        }
        if self.min_len == CAP {
            self.min_q.copy_within(1.., 0);
            self.min_len -= 1;
        }
        self.min_q[self.min_len] = (arrival_ns, d);
        self.min_len += 1;
        while self.min_len > 1 && arrival_ns.saturating_sub(self.min_q[0].0) > window {
            self.min_q.copy_within(1..self.min_len, 0);
            self.min_len -= 1;
        }
        let base = self.base_ns().unwrap_or(d);
        let jitter_ms = ((d - base) as f64 * 1e-6).max(0.0);
        // late: its playout point has passed
        let late = self
            .last_play_capture
            .is_some_and(|p| (f.capture_ns as i64) <= p);
        // An outage's backlog (the first arrival after a silence longer than the largest
        // target, and every frame captured before it: a partition, a stall longer than
        // the ceiling) could not have been covered by any target: it says nothing about
        // where below the ceiling the target should sit, so it enters neither the jitter
        // histogram nor the late-loss rate (it is still counted late). Without this, one
        // 3 s partition's backlog pinned the target at its ceiling for minutes.
        let max_ns = (self.cfg.max_delay_ms * 1e6) as u64;
        if self
            .last_arrival_ns
            .is_some_and(|t| arrival_ns.saturating_sub(t) > max_ns)
        {
            self.backlog_until_capture = Some(arrival_ns as i64 - base);
        }
        self.last_arrival_ns = Some(
            self.last_arrival_ns
                .map_or(arrival_ns, |t| t.max(arrival_ns)),
        );
        let backlog = self
            .backlog_until_capture
            .is_some_and(|c| (f.capture_ns as i64) <= c);
        if !backlog && jitter_ms <= self.cfg.max_delay_ms {
            for h in &mut self.hist {
                *h *= self.cfg.forgetting;
            }
            self.hist_total *= self.cfg.forgetting;
            let bin = (jitter_ms as usize).min(BINS - 1);
            self.hist[bin] += 1.0;
            self.hist_total += 1.0;
            self.late_rate = 0.99 * self.late_rate + if late { 0.01 } else { 0.0 };
            // late-loss above target: raise the target gently (0.1 ms per frame while
            // above); relax it only once late-loss is well below target (a quarter of
            // it), and slowly (0.05 ms/s at 100 Hz), so that the playout delay settles
            // instead of drifting
            if self.late_rate > self.cfg.late_loss_target {
                self.extra_ms = (self.extra_ms + 0.1).min(self.cfg.max_delay_ms);
            } else if self.late_rate < 0.25 * self.cfg.late_loss_target {
                self.extra_ms = (self.extra_ms - 0.0005).max(0.0);
            }
        }
        if late {
            self.counters.late += 1;
            return Pushed::Late;
        }
        // insert ordered by capture time; drop the oldest when full
        if self.len == CAP {
            self.frames.copy_within(1.., 0);
            self.len -= 1;
        }
        let mut i = self.len;
        while i > 0 && self.frames[i - 1].is_some_and(|g| g.capture_ns > f.capture_ns) {
            self.frames[i] = self.frames[i - 1];
            i -= 1;
        }
        self.frames[i] = Some(f);
        self.len += 1;
        result
    }

    /// Whether a frame of relative delay `d` is set aside as too far ahead of the base
    /// (module doc); the [`AHEAD_CONFIRM`]th that agree move the base to them.
    fn set_aside(&mut self, d: i64) -> bool {
        let bound = (self.cfg.max_delay_ms * 1e6) as i64;
        let Some(base) = self.base_ns() else {
            return false;
        };
        if base.saturating_sub(d) <= bound {
            self.ahead = (0, 0);
            return false;
        }
        let (n, top) = self.ahead;
        self.ahead = if n > 0 && (d - top).abs() <= bound {
            (n + 1, top.max(d))
        } else {
            (1, d)
        };
        if self.ahead.0 < AHEAD_CONFIRM {
            return true;
        }
        // they agree: the path got faster or the operator's clock stepped; the old
        // minima say nothing of the new base
        self.ahead = (0, 0);
        self.min_len = 0;
        false
    }

    /// The playout delay now, ms: the offset (base + delay) slews toward base + target at
    /// the slew rate, as one, so neither a new base nor a new target jumps the playout.
    fn slew_delay(&mut self, now_ns: u64, target: f64) -> f64 {
        let elapsed_ms = self
            .last_now
            .map_or(0.0, |t| now_ns.saturating_sub(t) as f64 * 1e-6);
        self.last_now = Some(now_ns);
        let base_now = self.base_ns();
        match (base_now, self.offset_ns) {
            (Some(b), Some(o)) => {
                let goal = b as f64 + target * 1e6;
                let step = self.cfg.slew * elapsed_ms * 1e6;
                let o = o + (goal - o).clamp(-step, step);
                self.offset_ns = Some(o);
                (o - b as f64) * 1e-6
            }
            (Some(b), None) => {
                self.offset_ns = Some(b as f64 + target * 1e6);
                target
            }
            (None, _) => self.delay_ms.unwrap_or(target),
        }
    }

    /// Frames k and k+1 around the playout point `play`, interpolated by Catmull-Rom with
    /// k−1 and k+2 (tangents scaled to the possibly uneven frame spacing).
    fn catmull_rom(&self, play: i64, pos: &mut FingerMap<Vec3>, valid: &mut FingerMap<bool>) {
        let fr = |k: usize| self.frames[k].expect("within len");
        let mut k = 0;
        while k + 1 < self.len && (fr(k + 1).capture_ns as i64) < play {
            k += 1;
        }
        let (p1, p2) = (fr(k), fr(k + 1));
        let p0 = if k > 0 { fr(k - 1) } else { p1 };
        let p3 = if k + 2 < self.len { fr(k + 2) } else { p2 };
        let span = (p2.capture_ns - p1.capture_ns).max(1) as f64;
        let u = ((play - p1.capture_ns as i64) as f64 / span).clamp(0.0, 1.0);
        // tangents scaled to the (possibly uneven) frame spacing
        let d01 = (p1.capture_ns.saturating_sub(p0.capture_ns)).max(1) as f64;
        let d23 = (p3.capture_ns.saturating_sub(p2.capture_ns)).max(1) as f64;
        let (u2, u3) = (u * u, u * u * u);
        let (h00, h10, h01, h11) = (
            2.0 * u3 - 3.0 * u2 + 1.0,
            u3 - 2.0 * u2 + u,
            -2.0 * u3 + 3.0 * u2,
            u3 - u2,
        );
        for i in 0..self.n {
            let m1 = if k > 0 {
                (p2.pos[i] - p0.pos[i]) * (span / (span + d01))
            } else {
                p2.pos[i] - p1.pos[i]
            };
            let m2 = if k + 2 < self.len {
                (p3.pos[i] - p1.pos[i]) * (span / (span + d23))
            } else {
                p2.pos[i] - p1.pos[i]
            };
            pos.as_mut_slice()[i] = p1.pos[i] * h00 + m1 * h10 + p2.pos[i] * h01 + m2 * h11;
            valid.as_mut_slice()[i] = p1.valid[i] && p2.valid[i];
        }
    }

    /// The operator's fingertips to play out at `now_ns` (robot clock).
    pub fn playout(&mut self, now_ns: u64) -> Playout {
        let target = self.target_ms();
        let delay = self.slew_delay(now_ns, target);
        self.delay_ms = Some(delay);
        let hold = |s: &Self, kind| {
            let (positions, valid) = s.last_out.unwrap_or((
                FingerMap::splat(s.n, Vec3::zeros()),
                FingerMap::splat(s.n, false),
            ));
            Playout {
                kind,
                positions,
                valid,
                delay_ms: delay,
                target_ms: target,
            }
        };
        let Some(base) = self.base_ns() else {
            self.counters.underruns += 1;
            return hold(self, PlayoutKind::Underrun);
        };
        if self.len == 0 {
            self.counters.underruns += 1;
            return hold(self, PlayoutKind::Underrun);
        }
        let play = now_ns as i64 - self.offset_ns.map_or(base, |o| o as i64);
        // never play backwards (slewing keeps it monotone in practice)
        let play = self.last_play_capture.map_or(play, |p| play.max(p));
        self.last_play_capture = Some(play);
        // drop frames well behind the playout point (keep two for interpolation)
        while self.len > 2
            && self.frames[1].is_some_and(|f| (f.capture_ns as i64) < play)
            && self.frames[2].is_some_and(|f| (f.capture_ns as i64) <= play)
        {
            self.frames.copy_within(1..self.len, 0);
            self.len -= 1;
            self.frames[self.len] = None;
        }
        let fr = |k: usize| self.frames[k].expect("within len");
        let newest = fr(self.len - 1);
        let mut pos = FingerMap::splat(self.n, Vec3::zeros());
        let mut valid = FingerMap::splat(self.n, false);
        let kind;
        if (newest.capture_ns as i64) <= play {
            let ahead_ms = (play - newest.capture_ns as i64) as f64 * 1e-6;
            if ahead_ms > self.cfg.extrapolate_max_ms || self.len < 2 {
                if ahead_ms > self.cfg.extrapolate_max_ms {
                    self.counters.underruns += 1;
                    return hold(self, PlayoutKind::Underrun);
                }
                for i in 0..self.n {
                    pos.as_mut_slice()[i] = newest.pos[i];
                    valid.as_mut_slice()[i] = newest.valid[i];
                }
                kind = PlayoutKind::Extrapolated(ahead_ms);
            } else {
                let prev = fr(self.len - 2);
                let span = (newest.capture_ns - prev.capture_ns).max(1) as f64;
                let a = (play - prev.capture_ns as i64) as f64 / span;
                for i in 0..self.n {
                    pos.as_mut_slice()[i] = prev.pos[i] + (newest.pos[i] - prev.pos[i]) * a;
                    valid.as_mut_slice()[i] = newest.valid[i] && prev.valid[i];
                }
                kind = PlayoutKind::Extrapolated(ahead_ms);
            }
        } else if (fr(0).capture_ns as i64) >= play {
            // before the oldest frame (start of stream): hold it
            let f0 = fr(0);
            for i in 0..self.n {
                pos.as_mut_slice()[i] = f0.pos[i];
                valid.as_mut_slice()[i] = f0.valid[i];
            }
            kind = PlayoutKind::Interpolated;
        } else {
            self.catmull_rom(play, &mut pos, &mut valid);
            kind = PlayoutKind::Interpolated;
        }
        self.last_out = Some((pos, valid));
        Playout {
            kind,
            positions: pos,
            valid,
            delay_ms: delay,
            target_ms: target,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic pseudo-random stream (SplitMix64), no sleeps, no clock.
    struct Lcg(dexlink_common::rng::Rng);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0.uniform()
        }
    }

    /// The operator's true trajectory (mm) at operator time t (s).
    fn truth(t: f64) -> Vec3 {
        Vec3::new(
            20.0 * (1.3 * t).sin(),
            10.0 * (0.7 * t).cos(),
            -60.0 + 5.0 * (2.1 * t).sin(),
        )
    }

    fn frame(seq: u64, t_s: f64, epoch: u32) -> Frame {
        let mut pos = [Vec3::zeros(); MAX_FINGERS];
        pos[0] = truth(t_s);
        Frame {
            epoch,
            seq,
            capture_ns: (t_s * 1e9) as u64,
            n: 1,
            pos,
            valid: [true; MAX_FINGERS],
        }
    }

    /// Schedule: 100 Hz frames, delay = offset + base + jitter, with loss, reorder, dups.
    struct Net {
        offset_ns: i64,
        drift_ppm: f64,
        base_ms: f64,
        jitter_ms: f64,
        loss: f64,
        dup: f64,
        burst_every: Option<u64>,
    }

    /// Run 20 s; returns RMS tracking error of the playout (mm) against the truth at the
    /// playout instant, and the buffer.
    fn run(net: &Net, seed: u64) -> (f64, JitterBuffer, f64) {
        let mut rng = Lcg(dexlink_common::rng::Rng::from_state(seed));
        let mut arrivals: Vec<(u64, Frame)> = Vec::new();
        for k in 0..2000u64 {
            let t = k as f64 * 0.01;
            if rng.next() < net.loss {
                continue;
            }
            let mut d = net.base_ms + net.jitter_ms * rng.next() * 2.0;
            if let Some(b) = net.burst_every.filter(|b| k % b < 5) {
                d += 60.0 - (k % b) as f64 * 10.0; // a stall that then flushes as a burst
            }
            let robot_t =
                (t * 1e9 * (1.0 + net.drift_ppm * 1e-6)) as i64 + net.offset_ns + (d * 1e6) as i64;
            arrivals.push((robot_t as u64, frame(k, t, 1)));
            if rng.next() < net.dup {
                arrivals.push((robot_t as u64 + 3_000_000, frame(k, t, 1)));
            }
        }
        arrivals.sort_by_key(|a| a.0);
        let mut jb = JitterBuffer::new(1, JitterConfig::default());
        let mut i = 0;
        let mut err2 = 0.0;
        let mut n = 0.0;
        let start = arrivals[0].0;
        let mut now = start;
        let mut max_delay: f64 = 0.0;
        while now < start + 19_000_000_000 {
            while i < arrivals.len() && arrivals[i].0 <= now {
                jb.push(arrivals[i].1, arrivals[i].0);
                i += 1;
            }
            let p = jb.playout(now);
            if now > start + 3_000_000_000 && p.kind != PlayoutKind::Underrun {
                // the operator time being played: robot time − offset − applied delay
                let op_t = ((now as i64 - net.offset_ns) as f64 / (1.0 + net.drift_ppm * 1e-6))
                    * 1e-9
                    - (net.base_ms + p.delay_ms) * 1e-3;
                let e = (p.positions.as_slice()[0] - truth(op_t)).norm();
                err2 += e * e;
                n += 1.0;
            }
            max_delay = max_delay.max(p.delay_ms);
            now += 4_000_000;
        }
        ((err2 / n).sqrt(), jb, max_delay)
    }

    #[test]
    fn smooth_playout_under_jitter_loss_reordering_and_duplicates() {
        let net = Net {
            offset_ns: 123_456_789_000,
            drift_ppm: 0.0,
            base_ms: 5.0,
            jitter_ms: 15.0,
            loss: 0.02,
            dup: 0.02,
            burst_every: None,
        };
        let (rms, jb, _) = run(&net, 1);
        assert!(rms < 0.3, "rms {rms} mm");
        assert!(
            jb.counters.duplicates > 10,
            "duplicates were sent and must be counted"
        );
        assert!(
            jb.counters.reordered > 10,
            "30 ms of jitter at 100 Hz reorders frames"
        );
        // late-loss stays around the target
        assert!(
            (jb.counters.late as f64) < 0.03 * jb.counters.received as f64,
            "late {} of {}",
            jb.counters.late,
            jb.counters.received
        );
    }

    #[test]
    fn clock_offset_and_drift_cancel() {
        let a = run(
            &Net {
                offset_ns: 0,
                drift_ppm: 0.0,
                base_ms: 5.0,
                jitter_ms: 10.0,
                loss: 0.0,
                dup: 0.0,
                burst_every: None,
            },
            2,
        );
        let b = run(
            &Net {
                offset_ns: -987_654_321_000,
                drift_ppm: 50.0,
                base_ms: 5.0,
                jitter_ms: 10.0,
                loss: 0.0,
                dup: 0.0,
                burst_every: None,
            },
            2,
        );
        assert!(a.0 < 0.3 && b.0 < 0.3, "rms {} / {}", a.0, b.0);
        assert!(
            (a.1.target_ms() - b.1.target_ms()).abs() < 3.0,
            "target {} vs {}",
            a.1.target_ms(),
            b.1.target_ms()
        );
    }

    #[test]
    fn target_follows_the_jitter_and_stays_bounded() {
        let (_, small, _) = run(
            &Net {
                offset_ns: 0,
                drift_ppm: 0.0,
                base_ms: 5.0,
                jitter_ms: 2.0,
                loss: 0.0,
                dup: 0.0,
                burst_every: None,
            },
            3,
        );
        let (_, big, max_d) = run(
            &Net {
                offset_ns: 0,
                drift_ppm: 0.0,
                base_ms: 5.0,
                jitter_ms: 40.0,
                loss: 0.0,
                dup: 0.0,
                burst_every: None,
            },
            3,
        );
        assert!(
            small.target_ms() < 15.0,
            "small jitter target {}",
            small.target_ms()
        );
        assert!(
            big.target_ms() > 60.0,
            "big jitter target {}",
            big.target_ms()
        );
        assert!(max_d <= 150.0);
    }

    #[test]
    fn bursts_raise_the_delay_by_slewing_not_jumping() {
        let net = Net {
            offset_ns: 0,
            drift_ppm: 0.0,
            base_ms: 5.0,
            jitter_ms: 2.0,
            loss: 0.0,
            dup: 0.0,
            burst_every: Some(300),
        };
        let (rms, jb, _) = run(&net, 4);
        assert!(rms < 1.0, "rms {rms}");
        assert!(
            jb.target_ms() > 20.0,
            "bursts of 60 ms must show in the target: {}",
            jb.target_ms()
        );
        // slewing: the applied delay changes by at most slew × 4 ms per tick
        let mut b = JitterBuffer::new(1, JitterConfig::default());
        b.push(frame(0, 0.0, 1), 5_000_000);
        let d0 = b.playout(10_000_000).delay_ms;
        for k in 1..50 {
            b.push(
                frame(k, k as f64 * 0.01, 1),
                (k as f64 * 1e7) as u64 + 5_000_000 + if k % 2 == 0 { 80_000_000 } else { 0 },
            );
        }
        let d1 = b.playout(14_000_000).delay_ms;
        assert!(
            (d1 - d0).abs() <= 0.1 * 4.0 + 1e-9,
            "delay jumped {d0} -> {d1}"
        );
    }

    #[test]
    fn underrun_after_the_extrapolation_limit_and_new_epoch_resets() {
        let mut b = JitterBuffer::new(1, JitterConfig::default());
        for k in 0..20 {
            b.push(frame(k, k as f64 * 0.01, 1), k * 10_000_000 + 5_000_000);
        }
        let mut now = 200_000_000;
        let mut kinds = Vec::new();
        for _ in 0..40 {
            kinds.push(b.playout(now).kind);
            now += 4_000_000;
        }
        assert!(
            kinds
                .iter()
                .any(|k| matches!(k, PlayoutKind::Extrapolated(_)))
        );
        assert_eq!(*kinds.last().unwrap(), PlayoutKind::Underrun);
        assert_eq!(b.push(frame(0, 10.0, 2), now), Pushed::NewEpoch);
        assert_eq!(b.push(frame(0, 10.0, 2), now), Pushed::Duplicate);
    }

    /// A partition's backlog (frames seconds late, delivered at once when the link heals)
    /// cannot be covered by any target: it must not pin the target at its ceiling after.
    #[test]
    fn a_partition_backlog_does_not_pin_the_target() {
        let cfg = JitterConfig::default();
        let mut b = JitterBuffer::new(1, cfg);
        let mut now = 0u64;
        let mut seq = 0u64;
        // playing out every 4 ms up to `until`
        let play_until = |b: &mut JitterBuffer, now: &mut u64, until: u64| {
            while *now < until {
                b.playout(*now);
                *now += 4_000_000;
            }
        };
        // 2 s of a clean stream (5 ms latency)
        let clean = |b: &mut JitterBuffer, now: &mut u64, seq: &mut u64| {
            for _ in 0..200 {
                let c = *seq * 10_000_000;
                play_until(b, now, c + 5_000_000);
                b.push(frame(*seq, *seq as f64 * 0.01, 1), c + 5_000_000);
                *seq += 1;
            }
        };
        clean(&mut b, &mut now, &mut seq);
        let before = b.target_ms();
        assert!(before <= cfg.min_delay_ms + 1.0, "{before}");
        // a 3 s partition: 300 frames held, then delivered together
        let healed = (seq + 300) * 10_000_000 + 5_000_000;
        play_until(&mut b, &mut now, healed);
        for _ in 0..300 {
            b.push(frame(seq, seq as f64 * 0.01, 1), healed);
            seq += 1;
        }
        assert!(b.counters.late >= 250, "{:?}", b.counters);
        // then 2 s of the clean stream again: the target is where it was
        clean(&mut b, &mut now, &mut seq);
        let after = b.target_ms();
        assert!(
            after <= before + 1.0,
            "target {before} ms before, {after} ms after"
        );
    }

    /// The campaign's frame captured 9.95 s ahead, inside the ingress's 10 s bound: set
    /// aside, the honest frames after it are played on time (before, every one was late
    /// for 10 s). A lasting step of the operator's clock moves the base after
    /// AHEAD_CONFIRM frames.
    #[test]
    fn one_frame_from_the_future_does_not_stall_the_stream() {
        let mut b = JitterBuffer::new(1, JitterConfig::default());
        let mut now = 0u64;
        let mut played = 0;
        for seq in 0..400u64 {
            let c = seq * 10_000_000;
            while now < c + 5_000_000 {
                if !matches!(b.playout(now).kind, PlayoutKind::Underrun) {
                    played += 1;
                }
                now += 4_000_000;
            }
            if seq == 100 {
                // the number of a frame still to come
                let forged = frame(seq + 3, (seq as f64) * 0.01 + 9.95, 1);
                assert_eq!(b.push(forged, c + 5_000_000), Pushed::Ahead);
            }
            let r = b.push(frame(seq, seq as f64 * 0.01, 1), c + 5_000_000);
            assert!(
                matches!(r, Pushed::Accepted | Pushed::NewEpoch),
                "frame {seq}: {r:?}"
            );
        }
        assert_eq!(b.counters.late, 0, "{:?}", b.counters);
        assert_eq!(b.counters.ahead, 1);
        assert!(played > 950, "{played} ticks played");
        // the operator's clock steps 3 s forward: after AHEAD_CONFIRM frames, followed
        for seq in 400..420u64 {
            let c = seq * 10_000_000;
            let r = b.push(frame(seq, seq as f64 * 0.01 + 3.0, 1), c + 5_000_000);
            if seq < 400 + AHEAD_CONFIRM as u64 - 1 {
                assert_eq!(r, Pushed::Ahead, "frame {seq}");
            } else {
                assert_eq!(r, Pushed::Accepted, "frame {seq}");
            }
        }
    }

    /// A faster path showing up (the windowed minimum of the relative delay drops by 25 ms)
    /// moves the playout point at the slew rate, not in one step.
    #[test]
    fn a_new_delay_minimum_slews_the_playout_point() {
        // a ramp: x = 100 mm per second of operator time, so x reads the playout point
        let ramp = |seq: u64| {
            let mut f = frame(seq, seq as f64 * 0.01, 1);
            f.pos[0] = Vec3::new(seq as f64, 0.0, 0.0);
            f
        };
        let mut b = JitterBuffer::new(1, JitterConfig::default());
        let mut last: Option<f64> = None;
        let mut worst: f64 = 0.0;
        let mut k = 0u64;
        let mut now = 0u64;
        let delay = |k: u64| if k < 150 { 30_000_000 } else { 5_000_000 };
        while now < 3_000_000_000 {
            // frames every 10 ms; relative delay 30 ms, then 5 ms from 1.5 s on
            while k * 10_000_000 + delay(k) <= now {
                b.push(ramp(k), k * 10_000_000 + delay(k));
                k += 1;
            }
            let p = b.playout(now);
            let x = p.positions.as_slice()[0].x;
            if p.kind != PlayoutKind::Underrun {
                if let Some(l) = last {
                    worst = worst.max(x - l);
                }
                last = Some(x);
            }
            now += 4_000_000;
        }
        // 4 ms of operator time is 0.4 mm; slewing may add slew × 4 ms
        let allowed = 0.4 * (1.0 + JitterConfig::default().slew);
        assert!(
            worst <= allowed + 1e-6,
            "playout jumped {worst} mm in a tick, slewing allows {allowed}"
        );
    }
}
