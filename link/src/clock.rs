//! Clock offset between the robot and its operator station, NTP-style, for telemetry and
//! one-way latency figures (never for playout: the jitter buffer works on relative delay).
//!
//! One exchange: the robot sends at `t0` (its wall clock), the operator stamps receipt `t1`
//! and reply `t2` (its clock), the robot receives at `t3`:
//! `offset θ = ((t1 − t0) + (t2 − t3)) / 2` (operator minus robot), `delay δ = (t3 − t0) −
//! (t2 − t1)`. Queueing only ever adds delay, and the samples with the least delay have the
//! least error in θ, so the estimate is a **minimum-delay filter**: in each block of
//! exchanges the one with the smallest δ is kept; a **drift fit** (least squares of those
//! kept offsets against robot time over a window) gives `θ(t) = a + b·t`.
//!
//! **What one reply may do.** An honest exchange brackets the true offset: the request
//! cannot arrive before it was sent, nor the reply before it was made, so θ lies in
//! `[t2 − t3, t1 − t0]`, an interval as wide as δ. Once there is an estimate, an exchange
//! whose interval (widened by the estimate's own half-delay, the largest drift believed
//! since its last sample and [`SLACK_NS`]) misses it is refused as inconsistent: one
//! reply, forged or not, cannot move the offset beyond what its round trip allows. A real
//! step of the operator's clock is followed only after [`RESYNC`] consecutive exchanges
//! agree with each other and not with the estimate. When two replies to one query bracket
//! disjoint offsets, somebody else answers under the operator's key and neither is used.
//!
//! The estimator is pure and allocation-free. The exchange itself is a Zenoh query on
//! `dexlink/<robot>/clock/<operator>`: [`serve`] is the operator's side, [`exchange`] the
//! robot's.

/// Exchanges per block (the minimum-delay filter keeps one of each).
pub const BLOCK: usize = 4;
/// Blocks the drift fit spans.
pub const WINDOW: usize = 16;
/// An exchange claiming an offset beyond this is refused, ns (a day: an operator host an
/// hour off, or on another time base, is served; one further off is misconfigured). The
/// exchange runs only with the lease holder, under its key, which access control gives to
/// that operator alone.
pub const MAX_OFFSET_NS: f64 = 86_400e9;
/// An exchange whose round trip took longer than this is refused, ns.
pub const MAX_DELAY_NS: f64 = 1e9;
/// A drift fit steeper than this is not believed, ppm (quartz clocks are within ±100 ppm):
/// the estimate falls back to the latest kept offset, with no drift.
pub const MAX_DRIFT_PPM: f64 = 500.0;

/// Slack around an estimate before an exchange is inconsistent with it, ns.
pub const SLACK_NS: f64 = 1e6;
/// Consecutive exchanges that agree with each other and not with the estimate before the
/// estimate starts afresh from them (a step of the operator's clock).
pub const RESYNC: u32 = (2 * BLOCK) as u32;

/// One completed exchange, ns.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Exchange {
    pub t0: u64,
    pub t1: u64,
    pub t2: u64,
    pub t3: u64,
}

impl Exchange {
    /// Operator clock minus robot clock, ns.
    pub fn offset_ns(&self) -> f64 {
        ((self.t1 as f64 - self.t0 as f64) + (self.t2 as f64 - self.t3 as f64)) / 2.0
    }
    /// Round-trip delay excluding the operator's turnaround, ns.
    pub fn delay_ns(&self) -> f64 {
        (self.t3 as f64 - self.t0 as f64) - (self.t2 as f64 - self.t1 as f64)
    }
    /// The offsets this exchange allows, `[t2 − t3, t1 − t0]`, ns.
    pub fn bracket_ns(&self) -> (f64, f64) {
        (
            self.t2 as f64 - self.t3 as f64,
            self.t1 as f64 - self.t0 as f64,
        )
    }
}

/// Whether two offset brackets overlap.
fn overlap(a: (f64, f64), b: (f64, f64)) -> bool {
    a.0 <= b.1 && b.0 <= a.1
}

/// The estimator.
#[derive(Clone, Debug)]
pub struct ClockSync {
    block: [Option<Exchange>; BLOCK],
    block_len: usize,
    /// Kept samples: (robot time t0, offset, delay), oldest first.
    kept: [(f64, f64, f64); WINDOW],
    kept_len: usize,
    /// Consecutive exchanges inconsistent with the estimate: how many, and the offsets
    /// they all allow.
    stepped: (u32, (f64, f64)),
    pub exchanges: u64,
    pub refused: u64,
    /// Of `refused`, the exchanges inconsistent with the estimate.
    pub inconsistent: u64,
    /// Estimates started afresh after [`RESYNC`] exchanges agreed on a new offset.
    pub resyncs: u64,
}

impl Default for ClockSync {
    fn default() -> Self {
        ClockSync::new()
    }
}

/// The current estimate.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Estimate {
    /// Operator clock minus robot clock at robot time `at_ns`, µs.
    pub offset_us: f64,
    /// Drift of the operator clock against the robot's, ppm (0 with fewer than 3 samples).
    pub drift_ppm: f64,
    /// Smallest round-trip delay among the kept samples, µs.
    pub min_delay_us: f64,
    pub samples: usize,
    /// The fit's drift was beyond [`MAX_DRIFT_PPM`] and not used.
    pub drift_refused: bool,
}

impl ClockSync {
    pub fn new() -> ClockSync {
        ClockSync {
            block: [None; BLOCK],
            block_len: 0,
            kept: [(0.0, 0.0, 0.0); WINDOW],
            kept_len: 0,
            stepped: (0, (0.0, 0.0)),
            exchanges: 0,
            refused: 0,
            inconsistent: 0,
            resyncs: 0,
        }
    }

    /// Whether `e` brackets the current estimate (true while there is none).
    fn consistent(&self, e: &Exchange) -> bool {
        let Some(est) = self.estimate(e.t0) else {
            return true;
        };
        let last_t = self.kept[self.kept_len - 1].0;
        let since = (e.t0 as f64 - last_t).max(0.0);
        let widen = est.min_delay_us * 1e3 / 2.0 + since * MAX_DRIFT_PPM * 1e-6 + SLACK_NS;
        let (lo, hi) = e.bracket_ns();
        let at = est.offset_us * 1e3;
        lo - widen <= at && at <= hi + widen
    }

    /// Add an exchange; impossible ones (reply before request, turnaround longer than the
    /// round trip), implausible ones (offset beyond [`MAX_OFFSET_NS`], round trip beyond
    /// [`MAX_DELAY_NS`]) and ones inconsistent with the estimate (module doc) are refused
    /// and counted.
    pub fn add(&mut self, e: Exchange) {
        if e.t3 < e.t0
            || e.t2 < e.t1
            || !(e.delay_ns() >= 0.0 && e.delay_ns() <= MAX_DELAY_NS)
            || !(e.offset_ns().abs() <= MAX_OFFSET_NS)
        {
            self.refused += 1;
            return;
        }
        if self.consistent(&e) {
            self.stepped.0 = 0;
        } else {
            let b = e.bracket_ns();
            let (n, both) = self.stepped;
            self.stepped = if n > 0 && overlap(both, b) {
                (n + 1, (both.0.max(b.0), both.1.min(b.1)))
            } else {
                (1, b)
            };
            if self.stepped.0 < RESYNC {
                self.refused += 1;
                self.inconsistent += 1;
                return;
            }
            // the operator's clock stepped: start afresh from this exchange
            self.resyncs += 1;
            self.stepped.0 = 0;
            self.block_len = 0;
            self.kept_len = 0;
        }
        self.exchanges += 1;
        self.block[self.block_len] = Some(e);
        self.block_len += 1;
        if self.block_len == BLOCK {
            let best = self
                .block
                .iter()
                .flatten()
                .min_by(|a, b| a.delay_ns().total_cmp(&b.delay_ns()))
                .copied()
                .expect("a full block");
            if self.kept_len == WINDOW {
                self.kept.copy_within(1.., 0);
                self.kept_len -= 1;
            }
            self.kept[self.kept_len] = (best.t0 as f64, best.offset_ns(), best.delay_ns());
            self.kept_len += 1;
            self.block_len = 0;
        }
    }

    /// The estimate at robot time `at_ns`, once a block is complete.
    pub fn estimate(&self, at_ns: u64) -> Option<Estimate> {
        let k = &self.kept[..self.kept_len];
        if k.is_empty() {
            return None;
        }
        let min_delay = k.iter().map(|s| s.2).fold(f64::INFINITY, f64::min);
        let at = at_ns as f64;
        if k.len() < 3 {
            let last = k[k.len() - 1];
            return Some(Estimate {
                offset_us: last.1 * 1e-3,
                drift_ppm: 0.0,
                min_delay_us: min_delay * 1e-3,
                samples: k.len(),
                drift_refused: false,
            });
        }
        // least squares θ = a + b (t − t̄), times relative to their mean for conditioning
        let n = k.len() as f64;
        let tm = k.iter().map(|s| s.0).sum::<f64>() / n;
        let om = k.iter().map(|s| s.1).sum::<f64>() / n;
        let (mut sxy, mut sxx) = (0.0, 0.0);
        for s in k {
            sxy += (s.0 - tm) * (s.1 - om);
            sxx += (s.0 - tm) * (s.0 - tm);
        }
        let b = if sxx > 0.0 { sxy / sxx } else { 0.0 };
        if !(b.abs() * 1e6 <= MAX_DRIFT_PPM) {
            return Some(Estimate {
                offset_us: k[k.len() - 1].1 * 1e-3,
                drift_ppm: 0.0,
                min_delay_us: min_delay * 1e-3,
                samples: k.len(),
                drift_refused: true,
            });
        }
        Some(Estimate {
            offset_us: (om + b * (at - tm)) * 1e-3,
            drift_ppm: b * 1e6,
            min_delay_us: min_delay * 1e-3,
            samples: k.len(),
            drift_refused: false,
        })
    }
}

/// Operator side: answer the robot's clock exchanges, stamping `t1` on receipt and `t2` on
/// reply with the station's clock (`clock`: this host's, [`crate::HostClock::real`]).
pub fn serve(
    session: &zenoh::Session,
    robot: &dexlink_common::RobotId,
    operator: &dexlink_common::OperatorId,
    clock: crate::HostClock,
) -> Result<zenoh::query::Queryable<()>, crate::LinkError> {
    use dexlink_common::wire::{ClockSync as Wire, Message};
    use dexlink_common::{decode, encode};
    use zenoh::Wait;
    session
        .declare_queryable(robot.clock_sync(operator))
        .callback(move |q| {
            let t1 = clock.now_ns();
            let t0 = match q.payload().map(|p| decode(&p.to_bytes())) {
                Some(Ok(Message::Clock(c))) => c.t0_ns,
                _ => return,
            };
            let reply = Message::Clock(Wire {
                t0_ns: t0,
                t1_ns: t1,
                t2_ns: clock.now_ns(),
            });
            if let Ok(b) = encode(&reply) {
                let _ = q.reply(q.key_expr().clone(), b).wait();
            }
        })
        .wait()
        .map_err(|source| crate::LinkError::Declare {
            what: "the clock-sync queryable",
            source,
        })
}

/// Robot side: one exchange with `operator`'s station, `None` if it did not answer within
/// `timeout` (or answered something else), or if two replies bracket disjoint offsets
/// (somebody else answers under its key: neither can be believed). Of several agreeing
/// replies, the one with the least delay.
pub fn exchange(
    session: &zenoh::Session,
    robot: &dexlink_common::RobotId,
    operator: &dexlink_common::OperatorId,
    timeout: std::time::Duration,
) -> Option<Exchange> {
    use dexlink_common::wire::{ClockSync as Wire, Message};
    use dexlink_common::{decode, encode};
    use zenoh::Wait;
    let t0 = crate::wall_ns();
    let q = encode(&Message::Clock(Wire {
        t0_ns: t0,
        t1_ns: 0,
        t2_ns: 0,
    }))
    .ok()?;
    // every reply, not Zenoh's default consolidation, which keeps one reply per key (the
    // last to arrive) and so would hand over a forger's answer alone
    let replies = session
        .get(robot.clock_sync(operator))
        .payload(q)
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(timeout)
        .wait()
        .ok()?;
    let mut best: Option<Exchange> = None;
    // a bounded wait: the query ends when every queryable answered, or at `timeout`
    while let Ok(reply) = replies.recv() {
        let t3 = crate::wall_ns();
        if let Ok(sample) = reply.result()
            && let Ok(Message::Clock(c)) = decode(&sample.payload().to_bytes())
            && c.t0_ns == t0
            // a reply that turned around before it was received, or took longer than the
            // whole round trip, is no clock exchange
            && c.t2_ns >= c.t1_ns
            && c.t2_ns - c.t1_ns <= t3.saturating_sub(t0)
        {
            let x = Exchange {
                t0,
                t1: c.t1_ns,
                t2: c.t2_ns,
                t3,
            };
            match best {
                Some(b) if !overlap(b.bracket_ns(), x.bracket_ns()) => return None,
                Some(b) if b.delay_ns() <= x.delay_ns() => {}
                _ => best = Some(x),
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use dexlink_common::rng::Rng;

    /// Synthetic exchanges once a second: operator clock 123.456 ms ahead and 50 ppm fast,
    /// asymmetric delays (0.2-1 ms each way) with a queueing spike of 5-20 ms one time in
    /// four. The estimate recovers the offset within 0.2 ms and the drift within 5 ppm.
    #[test]
    fn offset_and_drift_through_asymmetric_spiky_delays() {
        let mut rng = Rng::new(3);
        let offset0 = 123_456_000.0;
        let drift = 50e-6;
        let op = |t_robot: f64| t_robot + offset0 + drift * t_robot;
        let mut c = ClockSync::new();
        assert!(c.estimate(0).is_none());
        let mut t = 1_000_000_000.0f64;
        for _ in 0..BLOCK * WINDOW * 2 {
            let mut leg = || {
                let base = 200_000.0 + 800_000.0 * rng.uniform();
                if rng.uniform() < 0.25 {
                    base + 5e6 + 15e6 * rng.uniform()
                } else {
                    base
                }
            };
            let up = leg();
            let turn = 50_000.0;
            let down = leg();
            let e = Exchange {
                t0: t as u64,
                t1: op(t + up) as u64,
                t2: op(t + up + turn) as u64,
                t3: (t + up + turn + down) as u64,
            };
            c.add(e);
            t += 1e9;
        }
        let e = c.estimate(t as u64).unwrap();
        let truth = (op(t) - t) * 1e-3;
        assert!(
            (e.offset_us - truth).abs() < 200.0,
            "offset {} µs vs {truth}",
            e.offset_us
        );
        assert!(
            (e.drift_ppm - 50.0).abs() < 5.0,
            "drift {} ppm",
            e.drift_ppm
        );
        assert_eq!(e.samples, WINDOW);
        assert!(e.min_delay_us < 2000.0);
        // inconsistent exchanges are refused
        c.add(Exchange {
            t0: 10,
            t1: 5,
            t2: 100,
            t3: 20,
        });
        assert_eq!(c.refused, 1);
        // a reply two days off, and a 2 s round trip
        let t0 = t as u64;
        c.add(Exchange {
            t0,
            t1: t0 + 172_800_000_000_000,
            t2: t0 + 172_800_000_000_100,
            t3: t0 + 1_000_000,
        });
        c.add(Exchange {
            t0,
            t1: t0 + 1_000_000_000,
            t2: t0 + 1_000_000_000,
            t3: t0 + 2_000_000_000,
        });
        assert_eq!(c.refused, 3);
        assert_eq!(c.estimate(t as u64).unwrap().offset_us, e.offset_us);
    }

    /// An exchange at robot time `t0` with the operator `off` ns ahead, 100 µs each way.
    fn honest(t0: u64, off: i64) -> Exchange {
        let op = |t: u64| (t as i64 + off) as u64;
        Exchange {
            t0,
            t1: op(t0 + 100_000),
            t2: op(t0 + 150_000),
            t3: t0 + 250_000,
        }
    }

    /// The campaign's forged reply: +5 h with a round trip of 0.25 ms, once the estimate
    /// stands. Refused, the estimate unmoved; only a lasting step (RESYNC exchanges that
    /// agree) moves it.
    #[test]
    fn one_reply_cannot_move_the_offset_beyond_its_round_trip() {
        let mut c = ClockSync::new();
        let s = 1_000_000_000u64;
        for k in 0..(BLOCK * 3) as u64 {
            c.add(honest(s + k * s, 2_000_000));
        }
        let before = c.estimate(20 * s).unwrap();
        assert!((before.offset_us - 2000.0).abs() < 1.0, "{before:?}");
        let five_hours = 5 * 3600 * s as i64;
        for k in 0..RESYNC as u64 - 1 {
            // forged replies interleaved with honest ones never accumulate
            c.add(honest(20 * s + k * s, five_hours));
            c.add(honest(20 * s + k * s + s / 2, 2_000_000));
        }
        assert_eq!(c.inconsistent, RESYNC as u64 - 1);
        assert_eq!(c.estimate(40 * s).unwrap().offset_us, before.offset_us);
        // a small honest wander within the round trip's bracket is taken
        c.add(honest(41 * s, 2_100_000));
        assert_eq!(c.inconsistent, RESYNC as u64 - 1, "within its bracket");
        // the operator's clock really stepped by 3 s: followed after RESYNC exchanges
        for k in 0..RESYNC as u64 + BLOCK as u64 {
            c.add(honest(50 * s + k * s, 3_002_000_000));
        }
        assert_eq!(c.resyncs, 1);
        let after = c.estimate(80 * s).unwrap();
        assert!((after.offset_us - 3_002_000.0).abs() < 1.0, "{after:?}");
    }

    /// Exchanges ten a second from an operator clock 1000 ppm fast (twice what quartz
    /// does): each is consistent with the estimate, but the fit's drift is refused and the
    /// latest offset used without drift.
    #[test]
    fn an_implausible_drift_is_not_believed() {
        let mut c = ClockSync::new();
        for k in 0..(BLOCK * 4) as u64 {
            let t0 = 1_000_000_000 + k * 100_000_000;
            let off = (t0 as f64 * 1e-3) as i64;
            c.add(honest(t0, off));
        }
        assert_eq!(c.refused, 0);
        let e = c.estimate(2_600_000_000).unwrap();
        assert!(e.drift_refused, "{e:?}");
        assert_eq!(e.drift_ppm, 0.0);
    }
}
