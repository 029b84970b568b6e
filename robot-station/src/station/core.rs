//! The station core: everything between the network and the hand, with no IO and time
//! injected, so that the same code runs live (Zenoh's callbacks and the control thread are
//! thin shells around its two halves) and in a test from a scripted schedule.
//!
//! ```text
//! payloads ─▶ IngressHandle (decode, lease, workspace, speed; liveliness alarm)
//!                  │ bounded lock-free queue of Arrivals
//!                  ▼
//!             ControlLoop::step(now): jitter buffer ─▶ staleness ─▶ lockstep tick
//!                  (controller + hand driver) ─▶ TickRecord + control events
//! ```
//!
//! [`StationCore`] holds both halves; the live station [`StationCore::split`]s it across
//! threads, a test calls [`StationCore::receive`] and [`StationCore::step`] on one.

use super::events::{Event, StaleCause};
use super::histogram::Histogram;
use super::ingress::{Arrival, Ingress};
use crate::control::{Controller, TickOutput};
use crate::driver::{DriverError, DriverEvent, DriverStats, HandDriver, StateLimits};
use crate::jitter::{JitterBuffer, JitterConfig, PlayoutKind, Pushed};
use crate::lockstep::{Lockstep, OperatorSample};
pub use crate::motion::{MotionBreach, MotionGuard, MotionLimits};
use crate::staleness::{Alarms, StalenessConfig, StalenessMachine};
use crossbeam_queue::ArrayQueue;
use dexlink_common::record::TickRecord;
use dexlink_common::wire::{LeaseReply, Staleness};
use dexlink_common::{FingerId, FingerMap, Vec3};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

/// Capacity of the queue from ingress to the control loop (frames).
pub const QUEUE_FRAMES: usize = 256;

/// What the network delivered, as the ingress sees it.
#[derive(Clone, Debug, PartialEq)]
pub enum Inbound<'a> {
    /// A payload on `dexlink/<robot>/cmd/<operator>/fingertips` (`operator`: the key's chunk
    /// as it came), with this host's wall clock at arrival and the operator-minus-robot
    /// clock offset.
    Frame {
        operator: &'a str,
        bytes: &'a [u8],
        wall_ns: u64,
        offset_ns: Option<i64>,
    },
    /// A lease request on `dexlink/<robot>/lease/<operator>`.
    Lease {
        operator: &'a str,
        request: dexlink_common::wire::LeaseRequest,
    },
    Liveliness {
        operator: &'a str,
        declared: bool,
    },
}

/// The ingress half, shareable with any number of callback threads.
#[derive(Clone, Debug)]
pub struct IngressHandle {
    ingress: Arc<Mutex<Ingress>>,
    queue: Arc<ArrayQueue<Arrival>>,
    liveliness_lost: Arc<AtomicBool>,
    /// Lease acquisitions granted so far (each re-arms the staleness machine).
    acquired: Arc<AtomicU64>,
}

/// What [`IngressHandle::receive`] answers.
#[derive(Clone, Debug, PartialEq)]
pub struct Received {
    /// For a lease request: the reply to send.
    pub reply: Option<LeaseReply>,
    pub event: Option<Event>,
    /// An accepted frame found the queue full (counted by the caller).
    pub queue_full: bool,
    /// The frame accepted, as it went to the loop (for the recording's `/dexlink/frames`).
    pub accepted: Option<Arrival>,
}

impl IngressHandle {
    fn lock(&self) -> std::sync::MutexGuard<'_, Ingress> {
        self.ingress.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Handle one inbound message at `now_ns` (station clock).
    pub fn receive(&self, now_ns: u64, inbound: Inbound<'_>) -> Received {
        let mut r = Received {
            reply: None,
            event: None,
            queue_full: false,
            accepted: None,
        };
        let mut ing = self.lock();
        match inbound {
            Inbound::Frame {
                operator,
                bytes,
                wall_ns,
                offset_ns,
            } => match ing.frame(operator, bytes, now_ns, wall_ns, offset_ns) {
                Ok(a) => {
                    r.queue_full = self.queue.push(a).is_err();
                    r.accepted = Some(a);
                }
                Err(e) => r.event = Some(e),
            },
            Inbound::Lease { operator, request } => {
                let (reply, e) = ing.lease_request(operator, &request, now_ns);
                r.reply = Some(reply);
                r.event = Some(e);
            }
            Inbound::Liveliness { operator, declared } => {
                r.event = Some(ing.liveliness(operator, declared, now_ns));
            }
        }
        self.liveliness_lost
            .store(ing.liveliness_lost, Ordering::Release);
        self.acquired.store(ing.acquired, Ordering::Release);
        r
    }

    /// The lease holder at `now_ns`.
    pub fn holder(&self, now_ns: u64) -> Option<dexlink_common::OperatorId> {
        self.lock().lease.holder(now_ns).cloned()
    }

    /// The current holder and its grant's token (for the statuses' proof).
    pub fn holder_token(&self, now_ns: u64) -> Option<(dexlink_common::OperatorId, u64)> {
        self.lock().lease.holder_token(now_ns)
    }

    /// What came in so far.
    pub fn counts(&self) -> super::ingress::IngressCounts {
        self.lock().counts
    }
}

/// Per-run figures the control loop keeps (allocated once).
#[derive(Debug)]
pub struct LoopStats {
    /// Capture → arrival latency of accepted frames, µs.
    pub latency: Histogram,
    /// Penetration extremes while grasping (thumb, middle): [P(x_o) max, P(x_g) min,
    /// P(x_g) max], mm.
    pub penetration: [f64; 3],
    pub object_dropped: bool,
    pub staleness_events: u64,
    /// Ticks on which the motion limits held a played fingertip back.
    pub motion_limited: u64,
    /// LIVE commands that broke a motion limit (each moved the station to HOLD).
    pub motion_breaches: u64,
    /// Largest speed (mm/s) and acceleration (mm/s²) of a LIVE command from playout,
    /// before the limits: how close honest streams come to them.
    pub peak_speed_mm_s: f64,
    pub peak_accel_mm_s2: f64,
}

/// What the control half is configured with (`station.toml`'s jitter, staleness, motion and
/// hand sections).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LoopSettings {
    pub jitter: JitterConfig,
    pub staleness: StalenessConfig,
    pub motion: MotionLimits,
    /// How late the hand's state may be ([`HandDriver::state_age_ns`]).
    pub hand_state: StateLimits,
}

/// Control events of one tick (at most one of each kind).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TickEvents {
    pub staleness: Option<(Staleness, Staleness, StaleCause)>,
    pub driver: Option<DriverEvent>,
    /// The motion limits held the command back this tick: the count so far.
    pub motion_limited: Option<u64>,
    /// A LIVE command broke a motion limit this tick: the station went to HOLD.
    pub motion_breach: Option<MotionBreach>,
}

impl TickEvents {
    /// As log events (formatting is the caller's, off the control thread).
    pub fn events(&self) -> impl Iterator<Item = Event> {
        let s = self
            .staleness
            .map(|(from, to, cause)| Event::Staleness { from, to, cause });
        s.into_iter()
            .chain(self.motion_breach.map(Event::MotionBreach))
            .chain(self.driver.map(Event::Driver))
            .chain(
                self.motion_limited
                    .map(|count| Event::MotionLimited { count }),
            )
    }
}

/// The control half: jitter buffer, staleness machine and the lockstep tick.
#[derive(Debug)]
pub struct ControlLoop<D: HandDriver> {
    lock: Lockstep<D>,
    jitter: JitterBuffer,
    staleness: StalenessMachine,
    hand_state: StateLimits,
    queue: Arc<ArrayQueue<Arrival>>,
    liveliness_lost: Arc<AtomicBool>,
    acquired: Arc<AtomicU64>,
    /// The acquisitions the staleness machine was last re-armed for.
    rearmed_for: u64,
    ops: FingerMap<OperatorSample>,
    last_epoch: Option<u32>,
    last_received: FingerMap<Vec3>,
    last_latency_us: f64,
    tick: u64,
    record: TickRecord,
    motion: MotionGuard,
    stats: LoopStats,
}

/// The whole core: both halves in one value.
#[derive(Debug)]
pub struct StationCore<D: HandDriver> {
    pub ingress: IngressHandle,
    pub control: ControlLoop<D>,
}

impl<D: HandDriver> StationCore<D> {
    /// A core around `controller` and `driver`, with `ingress` deciding what comes in.
    pub fn new(
        ingress: Ingress,
        controller: Controller,
        driver: D,
        settings: LoopSettings,
    ) -> StationCore<D> {
        let LoopSettings {
            jitter,
            staleness,
            motion,
            hand_state,
        } = settings;
        let n = controller.n_fingers();
        let queue = Arc::new(ArrayQueue::new(QUEUE_FRAMES));
        let lost = Arc::new(AtomicBool::new(false));
        let acquired = Arc::new(AtomicU64::new(0));
        let lock = Lockstep::new(controller, driver);
        StationCore {
            ingress: IngressHandle {
                ingress: Arc::new(Mutex::new(ingress)),
                queue: queue.clone(),
                liveliness_lost: lost.clone(),
                acquired: acquired.clone(),
            },
            control: ControlLoop {
                lock,
                jitter: JitterBuffer::new(n, jitter),
                staleness: StalenessMachine::new(staleness),
                hand_state,
                queue,
                liveliness_lost: lost,
                acquired,
                rearmed_for: 0,
                ops: FingerMap::splat(
                    n,
                    OperatorSample {
                        x_o: Vec3::zeros(),
                        valid: false,
                        q_o: None,
                    },
                ),
                last_epoch: None,
                last_received: FingerMap::splat(n, Vec3::zeros()),
                last_latency_us: 0.0,
                tick: 0,
                record: TickRecord::empty(n),
                motion: MotionGuard::new(motion),
                stats: LoopStats {
                    latency: Histogram::new(),
                    penetration: [0.0, f64::INFINITY, f64::NEG_INFINITY],
                    object_dropped: false,
                    staleness_events: 0,
                    motion_limited: 0,
                    motion_breaches: 0,
                    peak_speed_mm_s: 0.0,
                    peak_accel_mm_s2: 0.0,
                },
            },
        }
    }

    /// Both halves, for the threads of the live station.
    pub fn split(self) -> (IngressHandle, ControlLoop<D>) {
        (self.ingress, self.control)
    }

    /// [`IngressHandle::receive`].
    pub fn receive(&self, now_ns: u64, inbound: Inbound<'_>) -> Received {
        self.ingress.receive(now_ns, inbound)
    }

    /// [`ControlLoop::step`].
    pub fn step(&mut self, now_ns: u64, period_error_us: f64) -> Result<TickEvents, DriverError> {
        self.control.step(now_ns, period_error_us)
    }
}

impl<D: HandDriver> ControlLoop<D> {
    /// The hand's driver (its counts, its setup's object pose).
    pub fn driver(&self) -> &D {
        &self.lock.driver
    }

    /// The hand's driver, to change (a test's stalled hand; a driver's own commands).
    pub fn driver_mut(&mut self) -> &mut D {
        &mut self.lock.driver
    }

    /// The driver's counts.
    pub fn driver_stats(&self) -> DriverStats {
        self.lock.driver.stats()
    }

    /// Bring the hand up ([`HandDriver::start`]): before the first step.
    pub fn start_hand(&mut self) -> Result<(), DriverError> {
        self.lock.driver.start()
    }

    /// Stop the hand into its safe state ([`HandDriver::stop_safe`]): the loop's last act.
    pub fn stop_hand(&mut self) {
        self.lock.driver.stop_safe();
    }

    /// The run's figures so far.
    pub fn stats(&self) -> &LoopStats {
        &self.stats
    }

    /// The jitter buffer's counts.
    pub fn jitter_counters(&self) -> crate::jitter::JitterCounters {
        self.jitter.counters
    }

    /// The record of the last tick.
    pub fn record(&self) -> &TickRecord {
        &self.record
    }

    /// The controller's output of the last tick.
    pub fn output(&self) -> &TickOutput {
        &self.lock.output
    }

    pub fn state(&self) -> Staleness {
        self.staleness.state
    }

    /// One 4 ms period at `now_ns` (station clock): take the frames that arrived, play out,
    /// decide staleness, tick the controller and the hand, record. Allocation-free. On a
    /// hand fault (the driver's error, or its state older than `state_lost_ms`) the hand is
    /// stopped into its safe state ([`HandDriver::stop_safe`]) before the error returns.
    pub fn step(&mut self, now_ns: u64, period_error_us: f64) -> Result<TickEvents, DriverError> {
        let r = self.tick_once(now_ns, period_error_us);
        if r.is_err() {
            self.lock.driver.stop_safe();
        }
        r
    }

    fn tick_once(&mut self, now_ns: u64, period_error_us: f64) -> Result<TickEvents, DriverError> {
        // a lease acquired (the operator's explicit "follow me": after a partition, a
        // router restart) re-arms SAFE, as a new epoch does
        let acquired = self.acquired.load(Ordering::Acquire);
        if acquired != self.rearmed_for {
            self.rearmed_for = acquired;
            self.staleness.rearm();
        }
        self.take_arrivals();
        let p = self.jitter.playout(now_ns);
        let alarms = Alarms {
            liveliness_lost: self.liveliness_lost.load(Ordering::Acquire),
            ..Alarms::default()
        };
        let mut events = TickEvents::default();
        let before = self.staleness.state;
        // the hand's own state, as of the last read: too old to act on is a fault; late is
        // a HOLD (the operator's command frozen until the hand answers again)
        let age_ms = self.lock.driver.state_age_ns() as f64 * 1e-6;
        if age_ms > self.hand_state.lost_ms {
            return Err(DriverError::StateLost {
                age_ms,
                limit_ms: self.hand_state.lost_ms,
            });
        }
        let hand_late = age_ms > self.hand_state.hold_ms;
        if hand_late {
            self.staleness.hold();
        }
        // the stream's own speed and acceleration, tracked every tick (so that leaving HOLD
        // is not judged against the command from before it), acted upon in LIVE
        let (breach, speed, accel) = self.motion.judge(now_ns, &p.positions, &p.valid);
        if before == Staleness::Live {
            self.stats.peak_speed_mm_s = self.stats.peak_speed_mm_s.max(speed);
            self.stats.peak_accel_mm_s2 = self.stats.peak_accel_mm_s2.max(accel);
            if let Some(b) = breach {
                // a LIVE command breaking a bound: HOLD, with the reason
                self.staleness.hold();
                self.stats.motion_breaches += 1;
                events.motion_breach = Some(b);
            }
        }
        let (state, fed) = if p.kind == PlayoutKind::Underrun
            && self.staleness.state == Staleness::Hold
            && self.last_epoch.is_none()
        {
            // no operator yet: hold the robot where it is
            let here = self.lock.output_positions();
            self.staleness.update(now_ns, &here, p.kind, alarms)
        } else {
            self.staleness.update(now_ns, &p.positions, p.kind, alarms)
        };
        let (fed, limited) = self.motion.limit(now_ns, fed);
        if limited {
            self.stats.motion_limited += 1;
            events.motion_limited = Some(self.stats.motion_limited);
        }
        if state != before {
            self.stats.staleness_events += 1;
            let cause = match state {
                _ if events.motion_breach.is_some() => StaleCause::MotionLimit,
                Staleness::Hold if hand_late => StaleCause::HandLate,
                Staleness::Live => StaleCause::FreshFrames,
                Staleness::Hold => StaleCause::Stalled,
                Staleness::Safe if alarms.liveliness_lost => StaleCause::LivelinessLost,
                Staleness::Safe => StaleCause::SafeTimeout,
            };
            events.staleness = Some((before, state, cause));
        }
        let have_cmd = self.last_epoch.is_some();
        for i in 0..self.ops.len() {
            self.ops.as_mut_slice()[i] = OperatorSample {
                x_o: fed.as_slice()[i],
                valid: have_cmd && (state != Staleness::Live || p.valid.as_slice()[i]),
                q_o: None,
            };
        }
        self.lock.step(&self.ops)?;
        self.tick += 1;
        let n_grasping = self.lock.output.n_grasping;
        events.driver = self.lock.driver.scenario(n_grasping);
        if let Some(DriverEvent::ObjectDropped { .. }) = events.driver {
            self.stats.object_dropped = true;
        }
        self.track_penetration();
        self.fill_record(now_ns, state, &fed, &p, period_error_us);
        Ok(events)
    }

    /// Drain the queue into the jitter buffer; a new epoch re-arms the staleness machine.
    fn take_arrivals(&mut self) {
        while let Some(a) = self.queue.pop() {
            if self.last_epoch != Some(a.frame.epoch) {
                // a new operator session (epoch) is an explicit re-arm
                self.staleness.rearm();
                self.last_epoch = Some(a.frame.epoch);
            }
            if let Pushed::Accepted | Pushed::NewEpoch = self.jitter.push(a.frame, a.arrival_ns) {
                self.staleness.on_frame(a.arrival_ns);
                if a.latency_us.is_finite() {
                    self.stats.latency.record(a.latency_us);
                    self.last_latency_us = a.latency_us;
                }
                for i in 0..self.last_received.len().min(a.frame.n) {
                    self.last_received.as_mut_slice()[i] = a.frame.pos[i];
                }
            }
        }
    }

    /// The demo's penetration figures: thumb and middle while grasping.
    fn track_penetration(&mut self) {
        let pen = &mut self.stats.penetration;
        for f in [FingerId::THUMB, FingerId::MIDDLE] {
            let Some(o) = self.lock.output.fingers.as_slice().get(f.index()) else {
                continue;
            };
            if o.grasping {
                pen[0] = pen[0].max(o.p_xo);
                pen[1] = pen[1].min(o.p_xg);
                pen[2] = pen[2].max(o.p_xg);
            }
        }
    }

    fn fill_record(
        &mut self,
        now_ns: u64,
        state: Staleness,
        fed: &FingerMap<Vec3>,
        p: &crate::jitter::Playout,
        period_error_us: f64,
    ) {
        let r = &mut self.record;
        r.time_ns = now_ns;
        r.tick = self.tick;
        r.staleness = state;
        fill_record(r, &self.lock, fed);
        for i in 0..r.n_fingers() {
            let v = &self.last_received.as_slice()[i];
            r.x_o_received.as_mut_slice()[i] = [v.x, v.y, v.z];
        }
        r.buffer_target_ms = p.target_ms;
        r.buffer_delay_ms = p.delay_ms;
        r.latency_us = self.last_latency_us;
        r.period_error_us = period_error_us;
    }
}

/// The part of a tick's record the loop itself knows, after [`Lockstep::step`]: the
/// controller's output, the hand's measured state (joint angles, the fingertip sensors as
/// read) and the object's pose where the driver has one; `played` is the operator command
/// the controller was given (a finger it lacks records the controller's x_o). The live
/// station and the lab's offline recordings (which have no network: no jitter buffer, no
/// received frames) fill the same fields this way.
pub fn fill_record<D: HandDriver>(
    r: &mut TickRecord,
    lock: &Lockstep<D>,
    played: &FingerMap<Vec3>,
) {
    let a = |v: &Vec3| [v.x, v.y, v.z];
    let out = &lock.output;
    for i in 0..out.fingers.len() {
        let o = &out.fingers.as_slice()[i];
        let s = &lock.state.fingers.as_slice()[i];
        let k = |m: &mut FingerMap<[f64; 3]>, v: [f64; 3]| m.as_mut_slice()[i] = v;
        let x_o = played.as_slice().get(i).map_or(o.x_o, |v| *v);
        k(&mut r.x_o_played, a(&x_o));
        k(&mut r.x_g, a(&o.x_g));
        k(&mut r.x_r, a(&o.x_r));
        k(&mut r.normal, a(&o.normal));
        k(&mut r.f_act, a(&o.f_act));
        k(&mut r.f_cmd, a(&o.f_cmd));
        k(&mut r.q, s.q);
        k(&mut r.q_cmd, o.q_cmd);
        k(&mut r.tau, o.tau);
        k(&mut r.ft_force, a(&s.wrench.force));
        k(&mut r.ft_torque, a(&s.wrench.torque));
        r.p_xo.as_mut_slice()[i] = o.p_xo;
        r.p_xg.as_mut_slice()[i] = o.p_xg;
        r.grasping.as_mut_slice()[i] = o.grasping;
        r.in_contact.as_mut_slice()[i] = o.in_contact;
    }
    if let Some((pos, rot)) = lock.driver.object_pose() {
        let q = nalgebra::UnitQuaternion::from_rotation_matrix(
            &nalgebra::Rotation3::from_matrix_unchecked(rot),
        );
        r.object_position_mm = a(&pos);
        r.object_quat_xyzw = [q.i, q.j, q.k, q.w];
    }
}
