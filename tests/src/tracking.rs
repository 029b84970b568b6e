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
//!   hand got). The window starts once every played fingertip has first come within
//!   [`CAUGHT_UP_MM`] of the reference ([`caught_up`]): the station's blend from the hand's
//!   rest pose onto the operator's first command is the same on every network.
//! - **Fixed-delay baseline**: a buffer that plays, at `t`, the stream at capture time
//!   `t − L_min − D`, linearly interpolated between the two frames around it when both have
//!   arrived by `t`, otherwise holding the newest arrived frame before it; `D` is chosen in
//!   hindsight (the best of 0..`max_delay_ms` in 1 ms steps) for the run: what a careful
//!   engineer without an adaptive buffer would tune by hand for that network.
//!
//! Times here are one clock (ns); the caller maps the station's ticks and arrivals onto the
//! operator's capture clock.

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

/// What the fixed-delay buffer plays at `t` with delay `delay_ns` beyond `fastest_ns`
/// (`L_min`); `arrived` sorted by capture time.
pub fn fixed_delay_at(arrived: &[Sample], t: f64, fastest_ns: f64, delay_ns: f64) -> Vec<[f64; 3]> {
    let c = t - fastest_ns - delay_ns;
    let here = |f: &Sample| (f.arrival_ns as f64) <= t;
    let j = arrived.partition_point(|f| (f.capture_ns as f64) <= c);
    if j > 0 && j < arrived.len() && here(&arrived[j - 1]) && here(&arrived[j]) {
        return lerp(&arrived[j - 1], &arrived[j], c);
    }
    // hold the newest arrived frame captured before the playout point (or, before any,
    // the first one that has arrived)
    if let Some(f) = arrived[..j].iter().rev().find(|f| here(f)) {
        return f.pos.clone();
    }
    arrived
        .iter()
        .find(|f| here(f))
        .unwrap_or(&arrived[0])
        .pos
        .clone()
}

/// Within this of the reference, every fingertip, the played command has caught up, mm.
pub const CAUGHT_UP_MM: f64 = 1.0;

/// The first tick at which every played fingertip is within [`CAUGHT_UP_MM`] of the
/// reference, if any.
pub fn caught_up(played: &[(u64, Vec<[f64; 3]>)], sent: &[Sample], lag_ns: f64) -> Option<usize> {
    played.iter().position(|(t, x)| {
        let r = at(sent, *t as f64 - lag_ns);
        x.iter()
            .zip(&r)
            .all(|(p, q)| (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f64>().sqrt() < CAUGHT_UP_MM)
    })
}

/// The fixed-delay buffer's RMS against the reference (`lag_ns` = `L_min + T`) at the
/// ticks' times, its delay `delay_ns` beyond `fastest_ns` (`L_min`), mm.
pub fn fixed_delay_rms(
    times: &[u64],
    arrived: &[Sample],
    sent: &[Sample],
    (fastest_ns, lag_ns): (f64, f64),
    delay_ns: f64,
) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for &t in times {
        let t = t as f64;
        let (ds, dn) = sq(
            &fixed_delay_at(arrived, t, fastest_ns, delay_ns),
            &at(sent, t - lag_ns),
        );
        s += ds;
        n += dn;
    }
    (s / n.max(1) as f64).sqrt()
}

/// The best fixed delay in hindsight over 0..=`max_delay_ms` (1 ms steps): (delay ms, RMS mm).
pub fn best_fixed_delay(
    times: &[u64],
    arrived: &[Sample],
    sent: &[Sample],
    lags: (f64, f64),
    max_delay_ms: u32,
) -> (f64, f64) {
    (0..=max_delay_ms)
        .map(|d| {
            let rms = fixed_delay_rms(times, arrived, sent, lags, d as f64 * 1e6);
            (d as f64, rms)
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap_or((f64::NAN, f64::NAN))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A ramp at 100 mm/s sampled every 10 ms, each frame arriving `lat(k)` ms later.
    fn ramp(lat: impl Fn(usize) -> f64) -> Vec<Sample> {
        (0..200)
            .map(|k| {
                let c = k as u64 * 10_000_000;
                Sample {
                    capture_ns: c,
                    arrival_ns: c + (lat(k) * 1e6) as u64,
                    pos: vec![[k as f64, 0.0, 0.0]],
                }
            })
            .collect()
    }

    #[test]
    fn a_perfect_link_tracks_exactly_and_needs_no_delay() {
        let f = ramp(|_| 5.0);
        let fastest = fastest_ns(&f);
        assert!((fastest - 5e6).abs() < 1.0);
        assert_eq!(frame_interval_ns(&f), 10e6);
        let lags = (fastest, fastest + frame_interval_ns(&f));
        let times: Vec<u64> = (50..1800).map(|k| k * 1_000_000).collect();
        let played: Vec<_> = times
            .iter()
            .map(|&t| (t, at(&f, t as f64 - lags.1)))
            .collect();
        assert!(tracking_rms(&played, &f, lags.1) < 1e-9);
        assert_eq!(caught_up(&played, &f, lags.1), Some(0));
        // a command that starts 50 mm off and closes 0.5 mm a tick catches up at tick 99
        let blended: Vec<_> = played
            .iter()
            .enumerate()
            .map(|(k, (t, x))| {
                let off = (50.0 - 0.5 * k as f64).max(0.0);
                (*t, vec![[x[0][0] + off, x[0][1], x[0][2]]])
            })
            .collect();
        assert_eq!(caught_up(&blended, &f, lags.1), Some(99));
        // one frame interval is what interpolation needs, and all it needs
        let (d, rms) = best_fixed_delay(&times, &f, &f, lags, 100);
        assert_eq!(d, 10.0);
        assert!(rms < 1e-9, "{rms}");
        // more delay costs its motion: 20 ms at 100 mm/s is 2 mm
        let late = fixed_delay_rms(&times, &f, &f, lags, 30e6);
        assert!((late - 2.0).abs() < 0.05, "{late}");
        // less holds the last frame: a sawtooth of up to 1 mm
        let early = fixed_delay_rms(&times, &f, &f, lags, 0.0);
        assert!(early > 0.3 && early < 1.0, "{early}");
    }

    #[test]
    fn the_best_fixed_delay_weighs_stalls_against_delay() {
        // every 20th frame 30 ms late (and everything behind it waits, as on TCP)
        let f = ramp(|k| if k % 20 == 0 { 35.0 } else { 5.0 });
        let mut f2 = f.clone();
        for k in 1..f2.len() {
            f2[k].arrival_ns = f2[k].arrival_ns.max(f2[k - 1].arrival_ns);
        }
        let fastest = fastest_ns(&f2);
        let lags = (fastest, fastest + frame_interval_ns(&f));
        let times: Vec<u64> = (50..1800).map(|k| k * 1_000_000).collect();
        let one_frame = fixed_delay_rms(&times, &f2, &f, lags, 10e6);
        let (d, best) = best_fixed_delay(&times, &f2, &f, lags, 100);
        // holding during each stall is an error the reference sees; covering the stalls
        // (30 ms more) costs 3 mm on every tick, more than holding through them
        assert!(one_frame > 0.1, "{one_frame}");
        let covered = fixed_delay_rms(&times, &f2, &f, lags, 40e6);
        assert!((covered - 3.0).abs() < 0.05, "{covered}");
        assert!(one_frame < covered, "{one_frame} vs {covered}");
        assert_eq!(d, 10.0);
        assert!((best - one_frame).abs() < 1e-12, "{best} vs {one_frame}");
    }
}
