//! Ingress: what the robot does with everything the network sends it, before the control
//! loop sees any of it. Pure (no IO, time passed in): decode a fingertip frame, check that
//! it names the operator of its key (the identity Zenoh access control proves), that this
//! operator holds the control lease and the frame carries the grant's token, that it lies in the hand's workspace and moves at a
//! human speed ([`SpeedGate`]); answer lease requests (the [`LeaseTable`]'s decisions); and
//! follow operators' liveliness (losing the holder revokes the lease and raises the
//! liveliness alarm the staleness machine turns into SAFE).
//!
//! The live station calls it from Zenoh's callbacks, one at a time behind a mutex (see
//! [`super::core::IngressHandle`]); accepted frames go to the control loop as [`Arrival`]s.

use super::events::{Event, Refusal};
use crate::jitter::Frame;
use crate::lease::LeaseTable;
use dexlink_common::wire::{FingertipCommand, LeaseReply, LeaseRequest, Message};
use dexlink_common::{HandModel, MAX_FINGERS, OperatorId, RobotId, Vec3, decode};

/// A validated frame on its way to the control loop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Arrival {
    pub frame: Frame,
    /// When it arrived, station clock, ns.
    pub arrival_ns: u64,
    /// Capture (operator clock, corrected by the clock-offset estimate) to arrival, µs;
    /// NaN where the clocks' offset is not known (no estimate yet, and the capture time
    /// more than [`MAX_CAPTURE_SKEW_NS`] from this host's clock).
    pub latency_us: f64,
}

/// Counts of what came in.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct IngressCounts {
    pub accepted: u64,
    pub malformed: u64,
    pub foreign: u64,
    pub out_of_range: u64,
    pub implausible: u64,
    /// Capture time outside [`MAX_CAPTURE_SKEW_NS`] of now.
    pub timestamp: u64,
    /// Liveliness under a key whose operator id is not a valid id.
    pub bad_id: u64,
    /// A frame whose payload names another operator than its key.
    pub spoofed: u64,
    /// A lease request naming another operator than its key, or under a key that is no
    /// valid id (not a frame: not in [`Self::rejected`]).
    pub lease_spoofed: u64,
    /// A frame of the holder without the current grant's token (replayed, or of an
    /// earlier grant).
    pub token: u64,
}

impl IngressCounts {
    pub fn rejected(&self) -> u64 {
        self.malformed
            + self.foreign
            + self.out_of_range
            + self.implausible
            + self.timestamp
            + self.spoofed
            + self.token
    }

    fn count(&mut self, kind: Refusal) -> u64 {
        let c = match kind {
            Refusal::Malformed => &mut self.malformed,
            Refusal::Foreign => &mut self.foreign,
            Refusal::OutOfRange => &mut self.out_of_range,
            Refusal::Implausible => &mut self.implausible,
            Refusal::Timestamp => &mut self.timestamp,
            Refusal::BadId => &mut self.bad_id,
            Refusal::Spoofed => &mut self.spoofed,
            Refusal::LeaseSpoofed => &mut self.lease_spoofed,
            Refusal::Token => &mut self.token,
        };
        *c += 1;
        *c
    }
}

/// The ingress state.
#[derive(Clone, Debug)]
pub struct Ingress {
    robot: RobotId,
    n: usize,
    lo: Vec3,
    hi: Vec3,
    pub lease: LeaseTable,
    gate: SpeedGate,
    pub counts: IngressCounts,
    /// The lease holder's liveliness went away (cleared by a new grant, or its return).
    pub liveliness_lost: bool,
    /// `Acquire` requests granted so far (each re-arms the staleness machine).
    pub acquired: u64,
    /// The stream (operator, epoch, lease token) whose first accepted frame anchors the
    /// capture-time check without a clock estimate, and that frame's arrival minus capture
    /// (this host's wall clock minus the operator's), ns.
    anchor: Option<((OperatorId, u32, u64), i128)>,
}

impl Ingress {
    /// For `robot` with `hand`'s fingers and workspace.
    pub fn new(robot: RobotId, hand: &HandModel, lease_timeout_ms: u64) -> Ingress {
        let (lo, hi) = hand.workspace_bounds();
        Ingress {
            robot,
            n: hand.n_fingers(),
            lo,
            hi,
            lease: LeaseTable::new(lease_timeout_ms),
            gate: SpeedGate::new(MAX_FINGERTIP_SPEED_MM_S),
            counts: IngressCounts::default(),
            liveliness_lost: false,
            acquired: 0,
            anchor: None,
        }
    }

    /// A fingertip frame's payload under operator `key_operator`'s key (the key's chunk as
    /// it came), arrived at `now_ns` (station clock) and `wall_ns` (this host's wall clock);
    /// `offset_ns` is the operator's clock minus ours.
    pub fn frame(
        &mut self,
        key_operator: &str,
        bytes: &[u8],
        now_ns: u64,
        wall_ns: u64,
        offset_ns: Option<i64>,
    ) -> Result<Arrival, Event> {
        let cmd = match decode(bytes) {
            Ok(Message::Fingertips(c)) if c.robot == self.robot => c,
            _ => return Err(self.refuse(Refusal::Malformed)),
        };
        if cmd.operator.as_str() != key_operator {
            return Err(self.refuse(Refusal::Spoofed));
        }
        match self.lease.accepts(&cmd.operator, cmd.lease_token, now_ns) {
            Ok(()) => {}
            Err(false) => return Err(self.refuse(Refusal::Foreign)),
            Err(true) => return Err(self.refuse(Refusal::Token)),
        }
        let Some(frame) = validate_frame(&cmd, self.n, &self.lo, &self.hi) else {
            return Err(self.refuse(Refusal::OutOfRange));
        };
        // capture time on our clock against our clock, in i128: no received number can
        // overflow it. With a clock-sync estimate, within MAX_CAPTURE_SKEW_NS of our
        // clock; without one (the first seconds of a holder), within MAX_CLOCK_ERROR_NS,
        // and the stream's relative delay within MAX_CAPTURE_SKEW_NS of its first frame's
        // (an operator host an hour off streams from its first frame; a poisoned stamp in
        // an honest stream is refused either way).
        let skew_ns = wall_ns as i128 - cmd.capture_time_ns as i128;
        let mapped_ns = skew_ns + offset_ns.unwrap_or(0) as i128;
        if mapped_ns.abs() > MAX_CLOCK_ERROR_NS as i128
            || (offset_ns.is_some() && mapped_ns.abs() > MAX_CAPTURE_SKEW_NS as i128)
        {
            return Err(self.refuse(Refusal::Timestamp));
        }
        let same_stream = |(op, epoch, token): &(OperatorId, u32, u64)| {
            *op == cmd.operator && *epoch == frame.epoch && *token == cmd.lease_token
        };
        let anchor = match &self.anchor {
            Some((s, d0)) if same_stream(s) => *d0,
            _ => skew_ns,
        };
        if offset_ns.is_none() && (skew_ns - anchor).abs() > MAX_CAPTURE_SKEW_NS as i128 {
            return Err(self.refuse(Refusal::Timestamp));
        }
        if !self.gate.accept(&frame) {
            return Err(self.refuse(Refusal::Implausible));
        }
        if self.anchor.as_ref().is_none_or(|(s, _)| !same_stream(s)) {
            let stream = (cmd.operator.clone(), frame.epoch, cmd.lease_token);
            self.anchor = Some((stream, skew_ns));
        }
        self.counts.accepted += 1;
        let known = offset_ns.is_some() || mapped_ns.abs() <= MAX_CAPTURE_SKEW_NS as i128;
        Ok(Arrival {
            frame,
            arrival_ns: now_ns,
            latency_us: if known {
                mapped_ns.max(0) as f64 * 1e-3
            } else {
                f64::NAN
            },
        })
    }

    fn refuse(&mut self, kind: Refusal) -> Event {
        Event::Refused {
            kind,
            count: self.counts.count(kind),
        }
    }

    /// Answer a lease request under operator `key_operator`'s key; a grant clears the
    /// liveliness alarm (a re-arm). A request under a key that is no valid id, or naming
    /// another operator than its key, is denied and counted as spoofed.
    pub fn lease_request(
        &mut self,
        key_operator: &str,
        req: &LeaseRequest,
        now_ns: u64,
    ) -> (LeaseReply, Event) {
        let Ok(key_op) = OperatorId::new(key_operator) else {
            let reply = LeaseReply::Denied {
                holder: self.lease.holder(now_ns).cloned(),
            };
            return (reply, self.refuse(Refusal::LeaseSpoofed));
        };
        let spoofed = self.lease.spoofed;
        let before = self.lease.holder(now_ns).cloned();
        let reply = self.lease.handle(&key_op, req, now_ns);
        if self.lease.spoofed > spoofed {
            return (reply, self.refuse(Refusal::LeaseSpoofed));
        }
        if matches!(reply, LeaseReply::Granted { .. }) {
            self.liveliness_lost = false;
            if matches!(req, LeaseRequest::Acquire { .. }) {
                self.acquired += 1;
            }
        }
        let event = Event::Lease {
            request: req.clone(),
            reply: reply.clone(),
            holder_changed: self.lease.holder(now_ns) != before.as_ref(),
        };
        (reply, event)
    }

    /// An operator's liveliness token appeared (`declared`) or went away.
    /// An id that is not a valid operator id (only ASCII letters, digits, `-` and `_`: no
    /// terminal escapes, no key-expression wildcards) is refused and changes nothing.
    pub fn liveliness(&mut self, operator: &str, declared: bool, now_ns: u64) -> Event {
        if OperatorId::new(operator).is_err() {
            return self.refuse(Refusal::BadId);
        }
        let mut revoked = false;
        if declared {
            if self
                .lease
                .holder(now_ns)
                .is_none_or(|h| h.as_str() == operator)
            {
                self.liveliness_lost = false;
            }
        } else if self.lease.revoke(operator) {
            self.liveliness_lost = true;
            revoked = true;
        }
        Event::Liveliness {
            operator: operator.to_string(),
            declared,
            revoked,
        }
    }
}

/// Turn a decoded command into a jitter-buffer frame, refusing positions outside the hand's
/// workspace (the codec has already refused non-finite numbers).
pub fn validate_frame(cmd: &FingertipCommand, n: usize, lo: &Vec3, hi: &Vec3) -> Option<Frame> {
    let mut f = Frame {
        epoch: cmd.epoch,
        seq: cmd.seq,
        capture_ns: cmd.capture_time_ns,
        n,
        pos: [Vec3::zeros(); MAX_FINGERS],
        valid: [false; MAX_FINGERS],
    };
    for t in &cmd.fingers {
        let i = t.finger.index();
        if i >= n {
            continue;
        }
        let p = Vec3::from(t.position_mm);
        if !(0..3).all(|k| p[k] >= lo[k] && p[k] <= hi[k]) {
            return None;
        }
        f.pos[i] = p;
        f.valid[i] = t.valid;
    }
    Some(f)
}

/// A frame captured more than this from now (its capture time mapped onto this host's clock
/// by the clock-sync offset), ns, is refused: a poisoned timestamp must not reach the jitter
/// buffer's delay estimate (10 s: far beyond any playout delay, well within clock error
/// before the first sync on hosts that keep NTP time).
pub const MAX_CAPTURE_SKEW_NS: u64 = 10_000_000_000;

/// No operator clock is believed further than this from ours, ns (a day): a capture time
/// beyond it is refused whatever the clock sync says, and so is an offset estimate.
pub const MAX_CLOCK_ERROR_NS: u64 = 86_400_000_000_000;

/// The clock offset (operator minus robot, ns) the ingress may use from a clock-sync
/// estimate: one within [`MAX_CLOCK_ERROR_NS`] (an operator host an hour off is served),
/// else none. The exchange runs only with the lease holder, under its own key (which
/// access control gives to that operator alone, see `secure-config` and `deploy/`).
pub fn usable_offset_ns(offset_us: f64) -> Option<i64> {
    let ns = offset_us * 1e3;
    (ns.is_finite() && ns.abs() <= MAX_CLOCK_ERROR_NS as f64).then_some(ns as i64)
}

/// A fingertip faster than this between two accepted frames (by their capture times) is
/// implausible for a human hand (peaks are about 1-2 m/s): the frame is refused, mm/s.
pub const MAX_FINGERTIP_SPEED_MM_S: f64 = 3000.0;

/// Refuses frames whose fingertips moved implausibly fast since the last accepted frame of
/// the same epoch (a glitching glove, a bad calibration step). Speeds come from the
/// operator's capture times, so clock offset and network jitter do not enter. Frames older
/// than the last accepted one (reordered) are passed to the jitter buffer unchecked; a new
/// epoch starts afresh. A real fast move is accepted again as soon as enough time has
/// passed for it to be plausible.
#[derive(Clone, Debug)]
pub struct SpeedGate {
    max_mm_s: f64,
    last: Option<Frame>,
}

impl SpeedGate {
    pub fn new(max_mm_s: f64) -> SpeedGate {
        SpeedGate {
            max_mm_s,
            last: None,
        }
    }

    pub fn accept(&mut self, f: &Frame) -> bool {
        let Some(last) = &self.last else {
            self.last = Some(*f);
            return true;
        };
        if f.epoch != last.epoch {
            self.last = Some(*f);
            return true;
        }
        if f.seq <= last.seq || f.capture_ns <= last.capture_ns {
            return true;
        }
        let dt = (f.capture_ns - last.capture_ns) as f64 * 1e-9;
        let n = f.n.min(last.n);
        let fast = (0..n).any(|i| {
            f.valid[i] && last.valid[i] && (f.pos[i] - last.pos[i]).norm() > self.max_mm_s * dt
        });
        if fast {
            return false;
        }
        // a finger that was lost keeps its last known position for the next check
        let mut next = *f;
        for i in 0..n {
            if !f.valid[i] && last.valid[i] {
                next.pos[i] = last.pos[i];
                next.valid[i] = true;
            }
        }
        self.last = Some(next);
        true
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn speed_gate_refuses_jumps_and_heals() {
        use super::{Frame, SpeedGate};
        use dexlink_common::{MAX_FINGERS, Vec3};
        let frame = |epoch: u32, seq: u64, t_ms: u64, x: f64| Frame {
            epoch,
            seq,
            capture_ns: t_ms * 1_000_000,
            n: 3,
            pos: [Vec3::new(x, 0.0, -50.0); MAX_FINGERS],
            valid: [true; MAX_FINGERS],
        };
        let mut g = SpeedGate::new(3000.0);
        assert!(g.accept(&frame(1, 0, 0, 0.0)));
        // 10 mm in 10 ms = 1 m/s: fine
        assert!(g.accept(&frame(1, 1, 10, 10.0)));
        // 100 mm in 10 ms = 10 m/s: refused
        assert!(!g.accept(&frame(1, 2, 20, 110.0)));
        // reordered old frame: passed on unchecked (the jitter buffer sorts it out)
        assert!(g.accept(&frame(1, 0, 0, 0.0)));
        // the same far position 40 ms after the last accepted one: 2.5 m/s, accepted
        assert!(g.accept(&frame(1, 3, 50, 110.0)));
        // a new epoch starts afresh
        assert!(g.accept(&frame(2, 0, 60, -100.0)));
        // a lost finger keeps its last position for the check
        let mut lost = frame(2, 1, 70, 0.0);
        lost.valid = [false; MAX_FINGERS];
        assert!(g.accept(&lost));
        assert!(!g.accept(&frame(2, 2, 80, 100.0)), "200 mm in 20 ms");
    }

    /// An ingress with alice holding the lease, and her frame encoder (a thumb in the
    /// workspace, `seq`, capture time `capture`, her grant's token).
    fn alice_holds() -> (super::Ingress, impl Fn(u64, u64) -> Vec<u8>) {
        use dexlink_common::wire::{
            FingertipCommand, FingertipTarget, LeaseReply, LeaseRequest, Message,
        };
        use dexlink_common::{FingerId, HandModel, OperatorId, RobotId, encode};
        let hand = HandModel::default_hand();
        let robot = RobotId::new("hand-01").unwrap();
        let alice = OperatorId::new("alice").unwrap();
        let mut ing = super::Ingress::new(robot.clone(), &hand, 2000);
        let acquire = LeaseRequest::Acquire {
            operator: alice.clone(),
            epoch: 1,
        };
        let token = match ing.lease_request("alice", &acquire, 0).0 {
            LeaseReply::Granted { token, .. } => token,
            other => panic!("{other:?}"),
        };
        let tip = hand
            .finger(FingerId::THUMB)
            .fk(&hand.finger(FingerId::THUMB).mid_range());
        let frame = move |seq: u64, capture: u64| {
            encode(&Message::Fingertips(FingertipCommand {
                robot: robot.clone(),
                operator: alice.clone(),
                epoch: 1,
                seq,
                capture_time_ns: capture,
                lease_token: token,
                fingers: vec![FingertipTarget {
                    finger: FingerId::THUMB,
                    position_mm: [tip.x, tip.y, tip.z],
                    valid: true,
                }],
            }))
            .unwrap()
        };
        (ing, frame)
    }

    fn refused_for_time(r: Result<super::Arrival, crate::station::events::Event>) -> bool {
        use crate::station::events::{Event, Refusal};
        matches!(
            r,
            Err(Event::Refused {
                kind: Refusal::Timestamp,
                ..
            })
        )
    }

    const WALL: u64 = 1_800_000_000_000_000_000; // 2027
    const HOUR: i64 = 3_600_000_000_000;

    #[test]
    fn poisoned_capture_times_are_refused_and_do_not_reach_the_buffer() {
        use super::MAX_CAPTURE_SKEW_NS;
        let (mut ing, frame) = alice_holds();
        // with a clock estimate (here: the clocks agree), a stamp more than 10 s off ours
        for (k, bad) in [i64::MAX as u64, u64::MAX, 0, WALL + MAX_CAPTURE_SKEW_NS + 1]
            .into_iter()
            .enumerate()
        {
            let r = ing.frame("alice", &frame(k as u64, bad), 1_000, WALL, Some(0));
            assert!(refused_for_time(r.clone()), "{bad}: {r:?}");
        }
        // an honest frame 20 ms old is accepted, with its latency; an offset that says the
        // operator's clock runs an hour ahead makes an hour-old stamp plausible again
        let a = ing
            .frame("alice", &frame(10, WALL - 20_000_000), 2_000, WALL, Some(0))
            .unwrap();
        assert!((a.latency_us - 20_000.0).abs() < 1e-6);
        let ahead = WALL + HOUR as u64 - 10_000_000;
        assert!(
            ing.frame("alice", &frame(11, ahead), 3_000, WALL, Some(HOUR))
                .is_ok()
        );
        assert_eq!(ing.counts.timestamp, 4);
        assert_eq!(ing.counts.accepted, 2);
    }

    /// Without a clock estimate (a new holder's first seconds): an operator an hour off is
    /// served from the stream's first frame, with no latency figure; a stamp 11 s off the
    /// stream's own history is refused, and so is one more than a day off our clock.
    #[test]
    fn without_a_clock_estimate_the_stream_is_judged_by_its_own_history() {
        let (mut ing, frame) = alice_holds();
        let ahead = WALL + HOUR as u64 - 20_000_000;
        let first = ing
            .frame("alice", &frame(0, ahead), 1_000, WALL, None)
            .unwrap();
        assert!(first.latency_us.is_nan());
        let later = WALL + 1_000_000_000;
        assert!(
            ing.frame(
                "alice",
                &frame(1, ahead + 1_000_000_000),
                2_000,
                later,
                None
            )
            .is_ok()
        );
        let poisoned = ahead + 12_000_000_000;
        assert!(refused_for_time(ing.frame(
            "alice",
            &frame(2, poisoned),
            3_000,
            later,
            None
        )));
        let day = super::MAX_CLOCK_ERROR_NS;
        assert!(refused_for_time(ing.frame(
            "alice",
            &frame(3, WALL + day + 1),
            3_000,
            later,
            None
        )));
        assert_eq!(ing.counts.accepted, 2);
        assert_eq!(ing.counts.timestamp, 2);
    }

    #[test]
    fn liveliness_under_an_invalid_id_is_refused_and_revokes_nothing() {
        use super::Ingress;
        use crate::station::events::{Event, Refusal};
        use dexlink_common::wire::LeaseRequest;
        use dexlink_common::{HandModel, OperatorId, RobotId};
        let mut ing = Ingress::new(
            RobotId::new("hand-01").unwrap(),
            &HandModel::default_hand(),
            2000,
        );
        let alice = OperatorId::new("alice").unwrap();
        let _ = ing.lease_request(
            "alice",
            &LeaseRequest::Acquire {
                operator: alice.clone(),
                epoch: 1,
            },
            0,
        );
        for bad in ["\u{1b}[2Jalice", "al*ce", "", "al ice"] {
            let e = ing.liveliness(bad, false, 10);
            assert!(
                matches!(
                    e,
                    Event::Refused {
                        kind: Refusal::BadId,
                        ..
                    }
                ),
                "{bad:?}: {e:?}"
            );
            assert!(!e.text().contains('\u{1b}'), "no escape reaches a log line");
        }
        assert_eq!(
            ing.lease.holder(20),
            Some(&alice),
            "the lease stays alice's"
        );
        assert!(!ing.liveliness_lost);
        assert_eq!(ing.counts.bad_id, 4);
        assert!(matches!(
            ing.liveliness("alice", false, 30),
            Event::Liveliness { revoked: true, .. }
        ));
    }

    #[test]
    fn only_a_plausible_clock_offset_is_used() {
        use super::usable_offset_ns;
        assert_eq!(usable_offset_ns(1500.0), Some(1_500_000));
        assert_eq!(usable_offset_ns(-9.9e6), Some(-9_900_000_000));
        assert_eq!(usable_offset_ns(3.6e9), Some(3_600_000_000_000), "an hour");
        assert_eq!(usable_offset_ns(8.7e10), None, "more than a day");
        assert_eq!(usable_offset_ns(f64::NAN), None);
        assert_eq!(usable_offset_ns(f64::INFINITY), None);
    }
}
