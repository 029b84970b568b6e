//! The station core in lockstep from a scripted network: the path ingress → jitter buffer →
//! staleness → tick → driver with no IO and an injected clock. A schedule of frame
//! arrivals with a lost frame, a duplicate, a reordered pair, a late frame, a foreign
//! sender, a spoofed frame (alice's id under mallory's key), garbage, a stall of 600 ms, an
//! operator restart (new epoch, new lease token), a replay of the first session's frames
//! after it, and the end of its stream must give the expected states and counts, and two
//! runs of it bit-identical tick records.

use dexlink_common::wire::{
    FingertipCommand, FingertipTarget, LeaseReply, LeaseRequest, Message, Staleness,
};
use dexlink_common::{FingerId, HandModel, OperatorId, RobotId, encode};
use dexlink_robot_station::control::{ControlConfig, Controller};
use dexlink_robot_station::driver::{
    DriverError, DriverStats, FixtureRelease, HandCommand, HandDriver, HandState, SimDriver,
};
use dexlink_robot_station::sim::{ObjectSpec, SimConfig};
use dexlink_robot_station::station::core::{Inbound, LoopSettings, MotionLimits, StationCore};
use dexlink_robot_station::station::events::{Event, StaleCause};
use dexlink_robot_station::station::ingress::Ingress;

const MS: u64 = 1_000_000;
/// The network's one-way delay, ns.
const DELAY: u64 = 20 * MS;

/// One payload the network delivers at `at_ns` (station clock), under `key_op`'s key.
struct Delivery {
    at_ns: u64,
    key_op: &'static str,
    payload: Payload,
}

/// A frame is encoded when it is delivered, with the lease token of its grant (`grant`: 1
/// for the first, 2 for the re-acquired; 0 for none).
enum Payload {
    Frame {
        op: &'static str,
        epoch: u32,
        seq: u64,
        t_ns: u64,
        grant: usize,
    },
    Raw(Vec<u8>),
}

#[allow(clippy::too_many_arguments)]
fn frame(
    robot: &RobotId,
    op: &str,
    epoch: u32,
    seq: u64,
    t_ns: u64,
    token: u64,
    tips: &[[f64; 3]],
) -> Vec<u8> {
    // a slow 2 mm sway, well inside the speed gate
    let dx = 2.0 * (t_ns as f64 * 1e-9 * 3.0).sin();
    let fingers = tips
        .iter()
        .enumerate()
        .map(|(i, p)| FingertipTarget {
            finger: FingerId::new(i).unwrap(),
            position_mm: [p[0] + dx, p[1], p[2]],
            valid: true,
        })
        .collect();
    encode(&Message::Fingertips(FingertipCommand {
        robot: robot.clone(),
        operator: OperatorId::new(op).unwrap(),
        epoch,
        seq,
        capture_time_ns: t_ns,
        lease_token: token,
        fingers,
    }))
    .unwrap()
}

fn alice(epoch: u32, seq: u64, t_ns: u64, grant: usize) -> Payload {
    Payload::Frame {
        op: "alice",
        epoch,
        seq,
        t_ns,
        grant,
    }
}

/// The scripted network: alice streams at 100 Hz from 0.1 s; see the module doc.
fn schedule() -> Vec<Delivery> {
    let mut d = Vec::new();
    let mut push = |at_ns: u64, key_op, payload| {
        d.push(Delivery {
            at_ns,
            key_op,
            payload,
        })
    };
    for k in 0..160u64 {
        let t = 100 * MS + k * 10 * MS;
        match k {
            50 => {} // lost
            60 => {
                push(t + DELAY, "alice", alice(1, k, t, 1));
                push(t + DELAY + 2 * MS, "alice", alice(1, k, t, 1)); // duplicated
            }
            70 => push(t + DELAY + 12 * MS, "alice", alice(1, k, t, 1)), // arrives after 71
            80 => push(t + DELAY + 100 * MS, "alice", alice(1, k, t, 1)), // late
            100..=159 => {}                                              // the stall
            _ => push(t + DELAY, "alice", alice(1, k, t, 1)),
        }
    }
    // a foreign sender, alice's id under mallory's key and garbage, during the stream
    let mallory = Payload::Frame {
        op: "mallory",
        epoch: 9,
        seq: 0,
        t_ns: 500 * MS,
        grant: 0,
    };
    push(500 * MS, "mallory", mallory);
    push(505 * MS, "mallory", alice(1, 41, 505 * MS, 1));
    push(510 * MS, "alice", Payload::Raw(vec![0xff; 17]));
    // alice's station restarts: epoch 2, sequence from 0, after the stall
    for k in 0..60u64 {
        let t = 1_800 * MS + k * 10 * MS;
        push(t + DELAY, "alice", alice(2, k, t, 2));
    }
    // a replay of the first session's frames, verbatim (its grant's token), after that
    for k in 0..5u64 {
        let t = 100 * MS + k * 10 * MS;
        push(
            2_100 * MS + k * MS,
            "alice",
            alice(1, 100 + k, t + 2_000 * MS, 1),
        );
    }
    d.sort_by_key(|x| x.at_ns);
    d
}

struct Run {
    records: Vec<String>,
    states: Vec<(u64, Staleness)>,
    events: Vec<Event>,
    duplicates: u64,
    reordered_or_late: u64,
    rejected: u64,
    accepted: u64,
}

/// A station core around the simulated hand holding the screwdriver, stepped once (no
/// operator yet), and where its fingertips are.
fn new_core() -> (StationCore<SimDriver>, Vec<[f64; 3]>) {
    new_core_on(|d| d)
}

/// [`new_core`] with the simulated hand wrapped in a driver of the test's.
fn new_core_on<D: HandDriver>(
    wrap: impl FnOnce(SimDriver) -> D,
) -> (StationCore<D>, Vec<[f64; 3]>) {
    let hand = HandModel::default_hand();
    let robot = RobotId::new("hand-01").unwrap();
    let driver = SimDriver::new(
        &hand,
        Some(&ObjectSpec::load("screwdriver").unwrap()),
        SimConfig::default(),
    )
    .unwrap()
    .with_fixture_release(FixtureRelease::default());
    let controller = Controller::new(hand.clone(), ControlConfig::default()).unwrap();
    let ingress = Ingress::new(robot, &hand, 2000);
    let mut core = StationCore::new(ingress, controller, wrap(driver), LoopSettings::default());
    // where the hand is: the operator holds it there (first tick, no operator yet)
    core.step(0, 0.0).unwrap();
    let tips = core.control.record().x_r.as_slice().to_vec();
    (core, tips)
}

fn run() -> Run {
    let robot = RobotId::new("hand-01").unwrap();
    let (mut core, tips) = new_core();
    let alice = OperatorId::new("alice").unwrap();
    let acquire = |epoch| LeaseRequest::Acquire {
        operator: alice.clone(),
        epoch,
    };
    let mut events = Vec::new();
    let mut tokens = [0u64; 3];
    tokens[1] = granted(&core.receive(MS, lease(acquire(1))).reply);
    let sched = schedule();
    let mut next = 0;
    let mut records = Vec::new();
    let mut states = Vec::new();
    let mut last = Staleness::Hold;
    let mut reacquired = false;
    for tick in 1..=625u64 {
        let now = tick * 4 * MS;
        if !reacquired && now >= 1_790 * MS {
            // the restarted station asks for the lease again: denied while the old session's
            // lease is live, granted afresh once its liveliness went (the old process died)
            assert!(matches!(
                core.receive(now, lease(acquire(2))).reply,
                Some(LeaseReply::Denied { .. })
            ));
            let gone = Inbound::Liveliness {
                operator: "alice",
                declared: false,
            };
            events.extend(core.receive(now, gone).event);
            tokens[2] = granted(&core.receive(now, lease(acquire(2))).reply);
            assert_ne!(tokens[2], tokens[1]);
            reacquired = true;
        }
        while next < sched.len() && sched[next].at_ns <= now {
            let d = &sched[next];
            let bytes = match &d.payload {
                Payload::Frame {
                    op,
                    epoch,
                    seq,
                    t_ns,
                    grant,
                } => frame(&robot, op, *epoch, *seq, *t_ns, tokens[*grant], &tips),
                Payload::Raw(b) => b.clone(),
            };
            let r = core.receive(
                d.at_ns,
                Inbound::Frame {
                    operator: d.key_op,
                    bytes: &bytes,
                    wall_ns: d.at_ns,
                    offset_ns: Some(0),
                },
            );
            events.extend(r.event);
            next += 1;
        }
        let ev = core.step(now, 0.0).unwrap();
        events.extend(ev.events());
        let rec = core.control.record();
        if rec.staleness != last {
            states.push((now / MS, rec.staleness));
            last = rec.staleness;
        }
        records.push(serde_json::to_string(rec).unwrap());
    }
    let counts = core.ingress.counts();
    let jc = core.control.jitter_counters();
    assert_eq!(
        (
            counts.foreign,
            counts.spoofed,
            counts.malformed,
            counts.token
        ),
        (1, 1, 1, 5),
        "mallory's frame, alice's id under mallory's key, the garbage, the replay"
    );
    Run {
        records,
        states,
        events,
        duplicates: jc.duplicates,
        reordered_or_late: jc.reordered + jc.late,
        rejected: counts.rejected(),
        accepted: counts.accepted,
    }
}

/// A lease request as it comes under alice's key.
fn lease(request: LeaseRequest) -> Inbound<'static> {
    Inbound::Lease {
        operator: "alice",
        request,
    }
}

/// The token of a grant.
fn granted(reply: &Option<LeaseReply>) -> u64 {
    match reply {
        Some(LeaseReply::Granted { token, .. }) => *token,
        other => panic!("not granted: {other:?}"),
    }
}

#[test]
fn a_scripted_network_gives_the_expected_states_and_bit_identical_records() {
    let a = run();
    let b = run();
    assert_eq!(a.records.len(), 625);
    assert!(a.records == b.records, "two runs of one schedule differ");
    let st: Vec<Staleness> = a.states.iter().map(|s| s.1).collect();
    use Staleness::{Hold, Live, Safe};
    assert_eq!(st, [Safe, Live, Hold, Safe, Live, Hold], "{:?}", a.states);
    // SAFE at once with no operator yet (never a frame); LIVE once frames flow (the first
    // lands at 120 ms); HOLD about 50 ms after the stall begins (the last frame before it
    // arrives at 1.11 s); SAFE 500 ms after that; LIVE again only after the restart (epoch 2
    // from 1.82 s); HOLD when its stream ends (last arrival 2.41 s)
    let t = |i: usize| a.states[i].0;
    assert!(t(0) <= 8, "{:?}", a.states);
    assert!(t(1) > 120 && t(1) < 300, "{:?}", a.states);
    assert!(t(2) > 1_110 && t(2) < 1_250, "{:?}", a.states);
    assert!(t(3) > 1_610 && t(3) < 1_700, "{:?}", a.states);
    assert!(t(4) > 1_820 && t(4) < 2_000, "{:?}", a.states);
    assert!(t(5) > 2_410 && t(5) < 2_500, "{:?}", a.states);
    assert!(
        a.duplicates >= 1,
        "the duplicate is dropped by the jitter buffer"
    );
    assert!(
        a.reordered_or_late >= 1,
        "the reordered and late frames are seen"
    );
    assert_eq!(a.rejected, 8, "see the counts in run()");
    assert_eq!(
        a.accepted,
        160 - 1 - 60 + 1 + 60,
        "every frame of alice that arrived"
    );
    let refusals = a
        .events
        .iter()
        .filter(|e| matches!(e, Event::Refused { .. }))
        .count();
    assert_eq!(refusals, 8);
    assert!(
        a.events.iter().any(|e| matches!(
            e,
            Event::Staleness {
                to: Staleness::Safe,
                ..
            }
        )),
        "the SAFE transition is an event"
    );
}

/// Alice's frames as a test sends them: at tick `tick` (4 ms), `Some((epoch, seq, tips))`
/// or nothing.
type Script<'a> = dyn Fn(u64, &[[f64; 3]]) -> Option<(u32, u64, Vec<[f64; 3]>)> + 'a;

/// Run 300 ticks of `script` against a fresh core (alice holds the lease); the played
/// command of every tick, and every event.
/// What [`play`] returns: the played command of every tick, the events, the start tips.
type Played = (Vec<Vec<[f64; 3]>>, Vec<Event>, Vec<[f64; 3]>);

fn play(script: &Script) -> Played {
    let robot = RobotId::new("hand-01").unwrap();
    let (mut core, tips) = new_core();
    let alice = OperatorId::new("alice").unwrap();
    let request = LeaseRequest::Acquire {
        operator: alice,
        epoch: 1,
    };
    let token = granted(&core.receive(MS, lease(request)).reply);
    let mut events = Vec::new();
    let mut played = Vec::new();
    for tick in 1..=300u64 {
        let now = tick * 4 * MS;
        if let Some((epoch, seq, at)) = script(tick, &tips) {
            let bytes = frame(&robot, "alice", epoch, seq, now - DELAY, token, &at);
            let r = core.receive(
                now,
                Inbound::Frame {
                    operator: "alice",
                    bytes: &bytes,
                    wall_ns: now,
                    offset_ns: Some(0),
                },
            );
            events.extend(r.event);
        }
        events.extend(core.step(now, 0.0).unwrap().events());
        played.push(core.control.record().x_o_played.as_slice().to_vec());
    }
    (played, events, tips)
}

/// The largest speed (mm/s) and acceleration (mm/s²) of the played command.
fn peaks(played: &[Vec<[f64; 3]>]) -> (f64, f64) {
    let v = |a: &[f64; 3], b: &[f64; 3]| {
        [
            (b[0] - a[0]) / 0.004,
            (b[1] - a[1]) / 0.004,
            (b[2] - a[2]) / 0.004,
        ]
    };
    let norm = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let (mut speed, mut accel): (f64, f64) = (0.0, 0.0);
    for w in played.windows(3) {
        for i in 0..w[0].len() {
            let (v1, v2) = (v(&w[0][i], &w[1][i]), v(&w[1][i], &w[2][i]));
            speed = speed.max(norm(v2));
            accel = accel.max(norm([v2[0] - v1[0], v2[1] - v1[1], v2[2] - v1[2]]) / 0.004);
        }
    }
    (speed, accel)
}

fn shifted(tips: &[[f64; 3]], dz: f64) -> Vec<[f64; 3]> {
    tips.iter().map(|p| [p[0], p[1], p[2] + dz]).collect()
}

/// A 25 mm step in the operator's stream (2.5 m/s between two frames: under the ingress's
/// plausibility bound, so it is accepted) moves the station to HOLD with the finger and the
/// figure as its reason; the played command never breaks the speed or acceleration bound,
/// and reaches the new position after the station is LIVE again (its rate-limited blend).
#[test]
fn a_jump_in_the_stream_is_a_hold_with_its_reason_and_never_played_faster_than_the_bounds() {
    // a frame every 10 ms from 0.1 s (tick 25), jumping at 0.6 s (tick 150)
    let script = |tick: u64, tips: &[[f64; 3]]| {
        (tick >= 25 && (tick - 25).is_multiple_of(5)).then(|| {
            let at = if tick >= 150 {
                shifted(tips, 25.0)
            } else {
                tips.to_vec()
            };
            (1, tick / 5, at)
        })
    };
    let (played, events, tips) = play(&script);
    let lim = MotionLimits::default();
    let (speed, accel) = peaks(&played);
    assert!(
        speed <= lim.max_speed_mm_s * 1.000_001,
        "played at {speed} mm/s"
    );
    assert!(
        accel <= lim.max_accel_mm_s2 * 1.000_001,
        "accelerated at {accel} mm/s²"
    );
    let breach = events.iter().find_map(|e| match e {
        Event::MotionBreach(b) => Some(*b),
        _ => None,
    });
    let b = breach.expect("the breach is an event");
    assert!(b.speed_mm_s > lim.max_speed_mm_s, "{b:?}");
    assert!(
        events.iter().any(|e| matches!(
            e,
            Event::Staleness {
                from: Staleness::Live,
                to: Staleness::Hold,
                cause: StaleCause::MotionLimit
            }
        )),
        "HOLD, with the motion limit as its cause"
    );
    let last = played.last().unwrap()[0];
    assert!(
        (last[2] - (tips[0][2] + 25.0)).abs() < 1.0,
        "LIVE again, the command still arrives: {last:?}"
    );
}

/// Every form of jump the hostile test found (a far frame accepted a frame later, a lower
/// unused sequence number, a new epoch, a far position every frame) is played within the
/// bounds.
#[test]
fn no_sequence_number_epoch_or_jump_pattern_plays_faster_than_the_bounds() {
    let lim = MotionLimits::default();
    let regular = |tick: u64| tick >= 25 && (tick - 25).is_multiple_of(5);
    let scripts: Vec<(&str, Box<Script>)> = vec![
        (
            "a 60 mm jump, again 10 ms later",
            Box::new(move |tick, tips| {
                regular(tick).then(|| {
                    (
                        1,
                        tick / 5,
                        if tick >= 150 {
                            shifted(tips, 60.0)
                        } else {
                            tips.to_vec()
                        },
                    )
                })
            }),
        ),
        (
            "a far frame under a lower unused sequence number",
            Box::new(move |tick, tips| {
                if tick == 152 {
                    return Some((1, 3, shifted(tips, 40.0)));
                }
                regular(tick).then(|| (1, 1000 + tick / 5, tips.to_vec()))
            }),
        ),
        (
            "a new epoch at a far position",
            Box::new(move |tick, tips| {
                regular(tick).then(|| {
                    if tick >= 150 {
                        (2, tick / 5, shifted(tips, -40.0))
                    } else {
                        (1, tick / 5, tips.to_vec())
                    }
                })
            }),
        ),
        (
            "±30 mm every frame",
            Box::new(move |tick, tips| {
                regular(tick).then(|| {
                    let dz = if (tick / 5) % 2 == 0 { 30.0 } else { -30.0 };
                    (
                        1,
                        tick / 5,
                        if tick >= 100 {
                            shifted(tips, dz)
                        } else {
                            tips.to_vec()
                        },
                    )
                })
            }),
        ),
    ];
    for (name, script) in scripts {
        let (played, events, _) = play(&*script);
        let (speed, accel) = peaks(&played);
        assert!(
            speed <= lim.max_speed_mm_s * 1.000_001,
            "{name}: {speed} mm/s"
        );
        assert!(
            accel <= lim.max_accel_mm_s2 * 1.000_001,
            "{name}: {accel} mm/s²"
        );
        assert!(
            events
                .iter()
                .any(|e| matches!(e, Event::MotionBreach(_)) || matches!(e, Event::Refused { .. })),
            "{name}: neither refused nor a HOLD"
        );
    }
}

/// A stall (HOLD) after which the stream resumes 15 mm away, where the operator's hand went
/// meanwhile: the blend brings the command there with no motion-limit breach (the stream is
/// judged tick to tick through the HOLD, not against the command from before it).
#[test]
fn resuming_after_a_stall_elsewhere_is_no_breach() {
    let script = |tick: u64, tips: &[[f64; 3]]| {
        let on = (25..150).contains(&tick) || tick >= 225;
        (on && (tick - 25).is_multiple_of(5)).then(|| {
            let at = if tick >= 225 {
                shifted(tips, 15.0)
            } else {
                tips.to_vec()
            };
            (1, tick / 5, at)
        })
    };
    let (played, events, tips) = play(&script);
    let holds = events
        .iter()
        .filter(|e| {
            matches!(
                e,
                Event::Staleness {
                    to: Staleness::Hold,
                    ..
                }
            )
        })
        .count();
    assert!(holds >= 1, "the stall is a HOLD: {events:?}");
    assert!(
        !events.iter().any(|e| matches!(e, Event::MotionBreach(_))),
        "{events:?}"
    );
    let last = played.last().unwrap()[0];
    assert!((last[2] - (tips[0][2] + 15.0)).abs() < 1.0, "{last:?}");
}

/// SAFE after the holder's liveliness went (a router restart, a partition), then the same
/// operator session acquires the lease again and streams on in its epoch: the acquisition
/// re-arms SAFE, and the station is LIVE again.
#[test]
fn acquiring_the_lease_again_re_arms_safe_in_the_same_epoch() {
    let robot = RobotId::new("hand-01").unwrap();
    let (mut core, tips) = new_core();
    let alice = OperatorId::new("alice").unwrap();
    let acquire = || {
        lease(LeaseRequest::Acquire {
            operator: alice.clone(),
            epoch: 1,
        })
    };
    let mut token = granted(&core.receive(MS, acquire()).reply);
    let mut states = Vec::new();
    for tick in 1..=400u64 {
        let now = tick * 4 * MS;
        if tick == 150 {
            let gone = Inbound::Liveliness {
                operator: "alice",
                declared: false,
            };
            core.receive(now, gone);
        }
        if tick == 250 {
            token = granted(&core.receive(now, acquire()).reply);
        }
        if tick >= 25 && (tick - 25).is_multiple_of(5) {
            let bytes = frame(&robot, "alice", 1, tick / 5, now - DELAY, token, &tips);
            let f = Inbound::Frame {
                operator: "alice",
                bytes: &bytes,
                wall_ns: now,
                offset_ns: Some(0),
            };
            core.receive(now, f);
        }
        core.step(now, 0.0).unwrap();
        let s = core.control.record().staleness;
        if states.last() != Some(&s) {
            states.push(s);
        }
    }
    use Staleness::{Live, Safe};
    assert_eq!(states, [Safe, Live, Safe, Live], "{states:?}");
}

/// The simulated hand whose state the test makes late: what a real hand does when its bus
/// or its driver stalls.
struct Stalling {
    sim: SimDriver,
    age_ns: u64,
    stopped: bool,
}

impl HandDriver for Stalling {
    fn n_fingers(&self) -> usize {
        self.sim.n_fingers()
    }
    fn read(&mut self, out: &mut HandState) -> Result<(), DriverError> {
        self.sim.read(out)
    }
    fn write(&mut self, cmd: &HandCommand) -> Result<(), DriverError> {
        self.sim.write(cmd)
    }
    fn advance(&mut self) -> Result<(), DriverError> {
        self.sim.advance()
    }
    fn stats(&self) -> DriverStats {
        self.sim.stats()
    }
    fn state_age_ns(&self) -> u64 {
        self.age_ns
    }
    fn stop_safe(&mut self) {
        self.stopped = true;
    }
}

/// A hand whose state is late past `state_hold_ms` (40 ms) holds the operator's command,
/// with the hand as the cause, and comes back to LIVE when it answers again; one whose
/// state is older than `state_lost_ms` (80 ms) ends the step with the fault.
#[test]
fn a_late_hand_is_a_hold_and_a_silent_one_a_fault() {
    let robot = RobotId::new("hand-01").unwrap();
    let (mut core, tips) = new_core_on(|sim| Stalling {
        sim,
        age_ns: 0,
        stopped: false,
    });
    let alice = OperatorId::new("alice").unwrap();
    let request = LeaseRequest::Acquire {
        operator: alice,
        epoch: 1,
    };
    let token = granted(&core.receive(MS, lease(request)).reply);
    let mut events = Vec::new();
    let mut states = Vec::new();
    for tick in 1..=200u64 {
        let now = tick * 4 * MS;
        if tick.is_multiple_of(2) {
            let bytes = frame(&robot, "alice", 1, tick, now - DELAY, token, &tips);
            core.receive(
                now,
                Inbound::Frame {
                    operator: "alice",
                    bytes: &bytes,
                    wall_ns: now,
                    offset_ns: Some(0),
                },
            );
        }
        // ticks 100-119: the hand's state 50 ms old; then fresh again
        core.control.driver_mut().age_ns = if (100..120).contains(&tick) {
            50 * MS
        } else {
            0
        };
        events.extend(core.step(now, 0.0).unwrap().events());
        states.push(core.control.state());
    }
    assert_eq!(states[98], Staleness::Live, "LIVE before the hand is late");
    assert_eq!(states[100], Staleness::Hold, "HOLD while it is");
    assert_eq!(states[199], Staleness::Live, "LIVE again after");
    assert!(
        events.iter().any(|e| matches!(
            e,
            Event::Staleness {
                from: Staleness::Live,
                to: Staleness::Hold,
                cause: StaleCause::HandLate
            }
        )),
        "the hand is the HOLD's cause: {events:?}"
    );
    core.control.driver_mut().age_ns = 81 * MS;
    match core.step(201 * 4 * MS, 0.0) {
        Err(DriverError::StateLost { age_ms, limit_ms }) => {
            assert!((age_ms - 81.0).abs() < 1e-9 && limit_ms == 80.0)
        }
        other => panic!("{other:?}"),
    }
    assert!(core.control.driver().stopped, "the fault stopped the hand");
}
