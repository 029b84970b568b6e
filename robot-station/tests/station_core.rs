//! The station core in lockstep from a scripted network: the path ingress → jitter buffer →
//! staleness → tick → driver with no IO and an injected clock. A schedule of frame
//! arrivals with a lost frame, a duplicate, a reordered pair, a late frame, a foreign
//! sender, garbage, a stall of 600 ms, an operator restart (new epoch) and the end of its
//! stream must give the expected states and counts, and two runs of it bit-identical tick records.

use dexlink_common::wire::{
    FingertipCommand, FingertipTarget, LeaseReply, LeaseRequest, Message, Staleness,
};
use dexlink_common::{FingerId, HandModel, OperatorId, RobotId, encode};
use dexlink_robot_station::control::{ControlConfig, Controller};
use dexlink_robot_station::driver::{FixtureRelease, SimDriver};
use dexlink_robot_station::jitter::JitterConfig;
use dexlink_robot_station::sim::{ObjectSpec, SimConfig};
use dexlink_robot_station::staleness::StalenessConfig;
use dexlink_robot_station::station::core::{Inbound, MotionLimits, StationCore};
use dexlink_robot_station::station::events::Event;
use dexlink_robot_station::station::ingress::Ingress;

const MS: u64 = 1_000_000;
/// The network's one-way delay, ns.
const DELAY: u64 = 20 * MS;

/// One payload the network delivers at `at_ns` (station clock).
struct Delivery {
    at_ns: u64,
    payload: Vec<u8>,
}

fn frame(robot: &RobotId, op: &str, epoch: u32, seq: u64, t_ns: u64, tips: &[[f64; 3]]) -> Vec<u8> {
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
        fingers,
    }))
    .unwrap()
}

/// The scripted network: alice streams at 100 Hz from 0.1 s; see the module doc.
fn schedule(robot: &RobotId, tips: &[[f64; 3]]) -> Vec<Delivery> {
    let mut d = Vec::new();
    let mut push = |at_ns: u64, payload: Vec<u8>| d.push(Delivery { at_ns, payload });
    for k in 0..160u64 {
        let t = 100 * MS + k * 10 * MS;
        let f = frame(robot, "alice", 1, k, t, tips);
        match k {
            50 => {} // lost
            60 => {
                push(t + DELAY, f.clone());
                push(t + DELAY + 2 * MS, f); // duplicated
            }
            70 => push(t + DELAY + 12 * MS, f), // arrives after 71
            80 => push(t + DELAY + 100 * MS, f), // late
            100..=159 => {}                     // the stall
            _ => push(t + DELAY, f),
        }
    }
    // a foreign sender and garbage, during the stream
    push(500 * MS, frame(robot, "mallory", 9, 0, 500 * MS, tips));
    push(510 * MS, vec![0xff; 17]);
    // alice's station restarts: epoch 2, sequence from 0, after the stall
    for k in 0..60u64 {
        let t = 1_800 * MS + k * 10 * MS;
        push(t + DELAY, frame(robot, "alice", 2, k, t, tips));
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
    let mut core = StationCore::new(
        ingress,
        controller,
        driver,
        JitterConfig::default(),
        StalenessConfig::default(),
        MotionLimits::default(),
    );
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
    let r = core.receive(MS, Inbound::Lease(acquire(1)));
    assert!(matches!(r.reply, Some(LeaseReply::Granted { .. })), "{r:?}");
    let sched = schedule(&robot, &tips);
    let mut next = 0;
    let mut records = Vec::new();
    let mut states = Vec::new();
    let mut last = Staleness::Hold;
    let mut reacquired = false;
    for tick in 1..=625u64 {
        let now = tick * 4 * MS;
        if !reacquired && now >= 1_790 * MS {
            // the restarted station asks for the lease again (the old one has expired)
            let r = core.receive(now, Inbound::Lease(acquire(2)));
            assert!(matches!(r.reply, Some(LeaseReply::Granted { .. })), "{r:?}");
            reacquired = true;
        }
        while next < sched.len() && sched[next].at_ns <= now {
            let d = &sched[next];
            let r = core.receive(
                d.at_ns,
                Inbound::Frame {
                    bytes: &d.payload,
                    wall_ns: d.at_ns,
                    offset_ns: 0,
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
    let jc = core.control.jitter.counters;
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
    assert_eq!(a.rejected, 2, "mallory's frame and the garbage");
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
    assert_eq!(refusals, 2);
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

/// A 25 mm step in the operator's stream (2.5 m/s between two frames: under the ingress's
/// plausibility bound, so it is accepted) reaches the played command at no more than the
/// motion limit's speed, and the limit says so.
#[test]
fn a_jump_in_the_stream_is_played_at_the_speed_limit() {
    let robot = RobotId::new("hand-01").unwrap();
    let (mut core, tips) = new_core();
    let alice = OperatorId::new("alice").unwrap();
    let r = core.receive(
        MS,
        Inbound::Lease(LeaseRequest::Acquire {
            operator: alice,
            epoch: 1,
        }),
    );
    assert!(matches!(r.reply, Some(LeaseReply::Granted { .. })));
    let jumped: Vec<[f64; 3]> = tips.iter().map(|p| [p[0], p[1], p[2] + 25.0]).collect();
    let mut events = Vec::new();
    let mut played = Vec::new();
    for tick in 1..=300u64 {
        let now = tick * 4 * MS;
        // a frame every 10 ms from 0.1 s, jumping at 0.6 s
        if now >= 100 * MS && (now - 100 * MS).is_multiple_of(10 * MS) {
            let t = now - DELAY;
            let at = if now >= 600 * MS { &jumped } else { &tips };
            let bytes = frame(&robot, "alice", 1, now / (10 * MS), t, at);
            let r = core.receive(
                now,
                Inbound::Frame {
                    bytes: &bytes,
                    wall_ns: now,
                    offset_ns: 0,
                },
            );
            assert!(r.event.is_none(), "{:?}", r.event);
        }
        events.extend(core.step(now, 0.0).unwrap().events());
        played.push(core.control.record().x_o_played);
    }
    let max_step = MotionLimits::default().max_speed_mm_s * 0.004 + 1e-9;
    let mut largest: f64 = 0.0;
    for w in played.windows(2) {
        for (a, b) in w[0].as_slice().iter().zip(w[1].as_slice()) {
            let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
            largest = largest.max(d);
        }
    }
    assert!(
        largest <= max_step,
        "a played fingertip stepped {largest} mm in a tick"
    );
    assert!(
        largest > 0.9 * max_step,
        "the jump was played at the limit ({largest} mm)"
    );
    let last = played.last().unwrap().as_slice()[0];
    assert!(
        (last[2] - (tips[0][2] + 25.0)).abs() < 1.0,
        "the command still arrives: {last:?}"
    );
    assert!(
        core.control.stats.motion_limited >= 6,
        "{}",
        core.control.stats.motion_limited
    );
    assert!(
        events
            .iter()
            .any(|e| matches!(e, Event::MotionLimited { .. }))
    );
}
