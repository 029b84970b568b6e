//! Network emulation between the two stations: real Zenoh sessions, real threads, real
//! sockets, in one process. The operator station reaches the robot station only through a
//! user-space delay proxy (this kernel has no `netem`) that holds every TCP chunk for
//! 40 ± 15 ms and releases them in order, so frames arrive late, jittered and bunched. The
//! robot's jitter buffer must absorb it: a played-out command as smooth as the operator's,
//! no SAFE while the operator streams, and the delay visible in the latency figure.
//! Bounded: the station stops after its duration, the scripted operator after its task.

use dexlink_common::wire::{Level, Message};
use dexlink_common::{HandModel, RobotId, Vec3, decode};
use dexlink_operator_station::publish::{self, PublishConfig};
use dexlink_operator_station::scripted::{ScriptedSource, Task};
use dexlink_robot_station::station::{self, Counters};
use dexlink_system_tests::{Delay, DelayProxy, free_port};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use zenoh::Wait;

fn ticks(path: &std::path::Path) -> Vec<serde_json::Value> {
    let bytes = std::fs::read(path).unwrap();
    let mut out = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let Ok(m) = m else { break };
        if m.channel.topic == "/dexlink/tick" {
            out.push(serde_json::from_slice(&m.data).unwrap());
        }
    }
    out
}

/// The recording's `/dexlink/log` messages (`foxglove.Log`): level and message.
fn events_in(path: &std::path::Path) -> Vec<(i64, String)> {
    dexlink_system_tests::mcap_topic(path, "/dexlink/log")
        .iter()
        .map(|v| {
            assert!(
                v["timestamp"]["sec"]
                    .as_u64()
                    .is_some_and(|s| s > 1_600_000_000),
                "{v}"
            );
            (
                v["level"].as_i64().unwrap_or(0),
                v["message"].as_str().unwrap_or("").to_string(),
            )
        })
        .collect()
}

fn finger(v: &serde_json::Value, key: &str, i: usize) -> Option<Vec3> {
    let a = v[key].get(i)?;
    Some(Vec3::new(
        a["x"].as_f64()?,
        a["y"].as_f64()?,
        a["z"].as_f64()?,
    ))
}

#[test]
#[allow(clippy::too_many_lines)] // a test scenario read top to bottom
fn a_jittered_link_is_absorbed_by_the_jitter_buffer() {
    let _machine = dexlink_system_tests::alone();
    let dir = tempfile::tempdir().unwrap();
    let mcap = dir.path().join("netem.mcap");
    let port = free_port();
    let proxy = DelayProxy::start(
        port,
        Delay {
            base_ms: 40.0,
            jitter_ms: 15.0,
        },
        11,
    )
    .unwrap();
    // stopped from here once the stream has ended and SAFE has had time to follow (a fixed
    // duration left that tail to the start-up time: a slow start once ended the station
    // before its SAFE warning reached the watcher); the 30 s bound it
    let cfg = dexlink_system_tests::sim_station("hand-net", port, &mcap, 30.0);
    let stop = Arc::new(AtomicBool::new(false));
    let stop_robot = stop.clone();
    let robot =
        std::thread::spawn(move || station::run(cfg, stop_robot, Arc::new(Counters::default())));
    std::thread::sleep(Duration::from_millis(500));
    // a log watcher connected straight to the robot (no proxy)
    let watcher =
        dexlink_link::SessionConfig::endpoints(vec![], vec![format!("tcp/127.0.0.1:{port}")])
            .open()
            .unwrap();
    let logs: Arc<std::sync::Mutex<Vec<(Level, String)>>> = Arc::default();
    let sink = logs.clone();
    let _log_sub = watcher
        .declare_subscriber(RobotId::new("hand-net").unwrap().state_log())
        .callback(move |s| {
            if let Ok(Message::Log(r)) = decode(&s.payload().to_bytes()) {
                sink.lock().unwrap().push((r.level, r.text));
            }
        })
        .wait()
        .unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let op = PublishConfig::new(
        "hand-net",
        "operator-01",
        vec![format!("tcp/127.0.0.1:{}", proxy.port())],
        vec![],
        Some(1),
        true,
    )
    .unwrap();
    let src = ScriptedSource::new(
        Task::InGrasp,
        1,
        Vec3::new(10.0, 0.0, -55.0),
        HandModel::default_hand(),
    );
    let stream_s = src.duration_s();
    let sent = publish::scripted(src, &op).unwrap().frames;
    // the SAFE timeout (500 ms) after the last frame, and a second for its log to arrive
    std::thread::sleep(Duration::from_millis(1500));
    stop.store(true, Ordering::Release);
    let s = robot.join().unwrap().unwrap();
    drop(proxy);
    println!(
        "sent {sent}, received {}, latency p50 {:.1} ms p99 {:.1} ms, staleness events {}, final {}",
        s.frames_received,
        s.latency_p50_us * 1e-3,
        s.latency_p99_us * 1e-3,
        s.staleness_events,
        s.final_state
    );
    // TCP through the proxy loses nothing; the publisher may drop on congestion
    assert!(
        s.frames_received as f64 >= 0.98 * sent as f64,
        "received {} of {sent}",
        s.frames_received
    );
    // the delay is in the path: capture → queued is about 40 ms (clock-sync corrected)
    assert!(
        (25_000.0..70_000.0).contains(&s.latency_p50_us),
        "latency p50 {} us",
        s.latency_p50_us
    );
    assert!(!s.object_dropped);
    // the station's events came as log records
    let logs = logs.lock().unwrap().clone();
    for (level, text) in &logs {
        println!("log [{level:?}] {text}");
    }
    let has = |needle: &str| logs.iter().any(|(_, t)| t.contains(needle));
    assert!(has("lease: Acquire"), "lease event");
    assert!(has("-> Live"), "staleness event");
    assert!(has("fixture released"), "fixture event");
    assert!(
        has("lease: Release"),
        "the operator releases the lease at its end"
    );
    assert!(
        logs.iter()
            .any(|(l, t)| *l == Level::Warn && t.contains("-> Safe")),
        "SAFE after the stream, as a warning"
    );
    // and they are in the recording
    let recorded = events_in(&mcap);
    assert!(
        recorded
            .iter()
            .any(|(l, t)| *l == 2 && t.contains("fixture released")),
        "{recorded:?}"
    );
    assert!(
        recorded
            .iter()
            .any(|(l, t)| *l == 3 && t.contains("-> Safe")),
        "a warning is level 3: {recorded:?}"
    );
    let t = ticks(&mcap);
    assert_eq!(t.len() as u64, s.records_written);
    // while the operator streams (from its first frame to its last), the robot stays out
    // of SAFE, the buffer covers the jitter, and the played-out command is smooth
    let live: Vec<&serde_json::Value> = t.iter().filter(|v| v["staleness"] == "Live").collect();
    assert!(live.len() > 500, "{} live ticks", live.len());
    let t_first = live[0]["time_ns"].as_u64().unwrap();
    let streaming = |v: &&serde_json::Value| {
        let tn = v["time_ns"].as_u64().unwrap();
        tn >= t_first && (tn - t_first) as f64 * 1e-9 < stream_s - 0.5
    };
    let during: Vec<&serde_json::Value> = t.iter().filter(streaming).collect();
    let safe = during.iter().filter(|v| v["staleness"] == "Safe").count();
    assert_eq!(safe, 0, "SAFE while the operator streamed");
    let targets: Vec<f64> = live
        .iter()
        .filter_map(|v| v["buffer_target_ms"].as_f64())
        .collect();
    let settled = targets[targets.len() / 2..].iter().copied();
    let (lo, hi) = settled.fold((f64::INFINITY, 0.0f64), |(a, b), x| (a.min(x), b.max(x)));
    println!("buffer target in the second half: {lo:.1}..{hi:.1} ms");
    assert!(
        lo >= 20.0,
        "target {lo} ms does not cover a 30 ms jitter spread"
    );
    assert!(hi <= 150.0, "target {hi} ms beyond its bound");
    // once the buffer has settled (the second half of the stream, all LIVE): the received
    // (latest-value) stream jumps when bunched frames arrive; the played-out one moves as
    // smoothly as the operator
    let settled: Vec<&serde_json::Value> = during[during.len() / 2..].to_vec();
    // (the failure says which ticks left, and what the buffer and the loop's own timing
    // were then: a late robot tick shows as period_error_us, a late frame as latency_us)
    let left: Vec<String> = settled
        .iter()
        .filter(|v| v["staleness"] != "Live")
        .map(|v| {
            format!(
                "t+{:.3} s {} target {:.1} ms delay {:.1} ms latency {:.1} ms period error {:.0} us",
                (v["time_ns"].as_u64().unwrap() - t_first) as f64 * 1e-9,
                v["staleness"],
                v["buffer_target_ms"].as_f64().unwrap_or(f64::NAN),
                v["buffer_delay_ms"].as_f64().unwrap_or(f64::NAN),
                v["latency_us"].as_f64().unwrap_or(f64::NAN) * 1e-3,
                v["period_error_us"].as_f64().unwrap_or(f64::NAN),
            )
        })
        .collect();
    assert!(
        left.is_empty(),
        "left LIVE once settled, {} of {} ticks: {:#?}",
        left.len(),
        settled.len(),
        &left[..left.len().min(20)]
    );
    // speed between consecutive ticks, mm/s (a late tick stretches its interval, it does
    // not make a step)
    let step = |key: &str| -> f64 {
        let mut worst: f64 = 0.0;
        for w in settled.windows(2) {
            let dt = (w[1]["time_ns"].as_u64().unwrap() - w[0]["time_ns"].as_u64().unwrap()) as f64
                * 1e-9;
            for i in 0..3 {
                if let (Some(a), Some(b)) = (finger(w[0], key, i), finger(w[1], key, i)) {
                    worst = worst.max((b - a).norm() / dt);
                }
            }
        }
        worst
    };
    let transitions: Vec<(f64, &str)> = t
        .windows(2)
        .filter(|w| w[0]["staleness"] != w[1]["staleness"])
        .map(|w| {
            (
                w[1]["time_ns"].as_u64().unwrap() as f64 * 1e-9,
                w[1]["staleness"].as_str().unwrap_or("?"),
            )
        })
        .collect();
    println!("staleness transitions: {transitions:?}");
    let (received, played) = (step("x_o_received"), step("x_o_played"));
    println!(
        "fastest motion between ticks: received {received:.0} mm/s, played out {played:.0} mm/s"
    );
    // the operator's own fastest fingertip motion, frame to frame
    let mut script = dexlink_operator_station::scripted::ScriptedOperator::new(
        Task::InGrasp,
        1,
        Vec3::new(10.0, 0.0, -55.0),
        HandModel::default_hand(),
    );
    let mut prev = script.sample(0.0);
    let mut operator: f64 = 0.0;
    for k in 1..(stream_s / 0.01) as usize {
        let cur = script.sample(k as f64 * 0.01);
        for i in 0..3 {
            operator = operator.max((cur.as_slice()[i].x_o - prev.as_slice()[i].x_o).norm() / 0.01);
        }
        prev = cur;
    }
    println!("the operator's fastest motion: {operator:.0} mm/s");
    assert!(
        played < 2.0 * operator,
        "played out {played} mm/s, the operator {operator} mm/s"
    );
    assert!(
        received > 3.0 * operator,
        "received {received} mm/s: no bunching to absorb (operator {operator} mm/s)"
    );
    // the recording replays as an operator-station source: what the robot played out,
    // from its first to its last LIVE tick, at 100 Hz
    let bytes = std::fs::read(&mcap).unwrap();
    let replay =
        dexlink_operator_station::source::CsvReplay::load(&bytes, &HandModel::default_hand())
            .unwrap();
    let live_t: Vec<u64> = live
        .iter()
        .map(|v| v["time_ns"].as_u64().unwrap())
        .collect();
    let span = (live_t[live_t.len() - 1] - live_t[0]) as f64 * 1e-9;
    assert_eq!(replay.len(), (span / 0.01).floor() as usize + 1);
    let f0 = replay.frames()[0];
    for i in 0..3 {
        let p = finger(live[0], "x_o_played", i).unwrap();
        assert!((f0.pos[i] - p).norm() < 1e-9, "finger {i}");
    }
}

/// A link that goes silent for 2 s, both ways, and heals (the proxy holds what is sent
/// meanwhile and delivers it after, as TCP does after a stall): the robot goes HOLD, then
/// SAFE within its SAFE timeout, keeps the object, and is LIVE again after the link heals
/// (the lease expired: the operator station re-acquires it by itself), the played command
/// never stepping more than the blend's 0.5 mm in a tick.
#[test]
fn a_two_second_partition_is_hold_then_safe_and_live_again_without_a_step() {
    let _machine = dexlink_system_tests::alone();
    partition(Duration::from_secs(2), "hand-part");
}

/// The same with a 0.8 s partition: longer than the SAFE timeout, shorter than the lease
/// and than the operator station's patience with a silent robot, so the robot is SAFE
/// under a lease still held, its stream flowing again; the operator station re-arms it.
#[test]
fn a_partition_within_the_lease_is_re_armed_by_the_operator_station() {
    let _machine = dexlink_system_tests::alone();
    partition(Duration::from_millis(800), "hand-part2");
}

fn partition(length: Duration, robot_id: &str) {
    use dexlink_common::record::TickRecord;
    use dexlink_common::wire::Staleness;
    let dir = tempfile::tempdir().unwrap();
    let mcap = dir.path().join("partition.mcap");
    let port = free_port();
    let delay = Delay {
        base_ms: 5.0,
        jitter_ms: 1.0,
    };
    let proxy = DelayProxy::start(port, delay, 5).unwrap();
    let cfg = dexlink_system_tests::sim_station(robot_id, port, &mcap, 40.0);
    let stop = Arc::new(AtomicBool::new(false));
    let stop_robot = stop.clone();
    let robot =
        std::thread::spawn(move || station::run(cfg, stop_robot, Arc::new(Counters::default())));
    std::thread::sleep(Duration::from_millis(500));
    let op = PublishConfig::new(
        robot_id,
        "operator-01",
        vec![format!("tcp/127.0.0.1:{}", proxy.port())],
        vec![],
        Some(1),
        true,
    )
    .unwrap();
    let operator = std::thread::spawn(move || publish::replay(None, None, &op));
    std::thread::sleep(Duration::from_secs(5));
    proxy.partition(length);
    let sent = operator.join().unwrap().unwrap();
    std::thread::sleep(Duration::from_millis(1000));
    stop.store(true, Ordering::Release);
    let s = robot.join().unwrap().unwrap();
    drop(proxy);
    let t: Vec<TickRecord> = dexlink_system_tests::mcap_ticks(&mcap).0;
    let live = |i: usize| t[i].staleness == Staleness::Live;
    let first = (0..t.len()).find(|&i| live(i)).expect("went LIVE");
    // the partition: the first SAFE after LIVE, and the HOLD run just before it
    let safe_at = (first..t.len())
        .find(|&i| t[i].staleness == Staleness::Safe)
        .expect("SAFE in the partition");
    let mut cut = safe_at;
    while cut > first && t[cut - 1].staleness == Staleness::Hold {
        cut -= 1;
    }
    let safe = Some(safe_at);
    let back = (safe_at..t.len()).find(|&i| live(i));
    let at = |i: usize| (t[i].time_ns - t[cut].time_ns) as f64 * 1e-9;
    println!(
        "partition: {sent:?}; {:?} first, SAFE after {:?} s, LIVE again after {:?} s; received {}",
        t[cut].staleness,
        safe.map(at),
        back.map(at),
        s.frames_received
    );
    assert_eq!(
        t[cut].staleness,
        Staleness::Hold,
        "a silent link is HOLD first"
    );
    assert!(
        safe.is_some_and(|i| at(i) < 0.6),
        "SAFE within the SAFE timeout"
    );
    let back = back.expect("LIVE again after the link heals");
    assert!(at(back) < 6.0, "LIVE again {} s after the cut", at(back));
    assert!(sent.reacquired >= 1, "re-acquired or re-armed: {sent:?}");
    assert!(
        dexlink_system_tests::live_ticks(&t[back..]) > 4 * 250,
        "LIVE for at least 4 s after"
    );
    // no step: no fingertip faster than the blend between two ticks
    dexlink_system_tests::assert_no_step(&t[first..]);
    assert!(!s.object_dropped);
}

/// The operator's host clock an hour ahead and running 100 ppm fast (issue 18): the robot
/// streams it from its first frame (no frame refused for its time stamp), the clock sync
/// finds the offset, the latency figure is the link's delay (not an hour),
/// and the jitter buffer plays as on a link without skew (it works on relative delay).
#[test]
fn an_operator_clock_an_hour_off_and_drifting_changes_no_figure() {
    let _machine = dexlink_system_tests::alone();
    let dir = tempfile::tempdir().unwrap();
    let mcap = dir.path().join("skew.mcap");
    let port = free_port();
    let proxy = DelayProxy::start(
        port,
        Delay {
            base_ms: 20.0,
            jitter_ms: 1.0,
        },
        5,
    )
    .unwrap();
    let cfg = dexlink_system_tests::sim_station("hand-skew", port, &mcap, 17.5);
    let robot = std::thread::spawn(move || {
        station::run(
            cfg,
            Arc::new(AtomicBool::new(false)),
            Arc::new(Counters::default()),
        )
    });
    std::thread::sleep(Duration::from_millis(500));
    let mut op = PublishConfig::new(
        "hand-skew",
        "operator-01",
        vec![format!("tcp/127.0.0.1:{}", proxy.port())],
        vec![],
        Some(1),
        true,
    )
    .unwrap();
    let hour_ns = 3_600_000_000_000i64;
    op.clock = dexlink_link::HostClock::skewed(hour_ns, 100.0);
    let sent = publish::replay(None, None, &op).unwrap();
    let s = robot.join().unwrap().unwrap();
    eprintln!(
        "sent {} received {} refused {:?} latency p50 {:.1} ms clock {:?}",
        sent.frames,
        s.frames_received,
        s.refused,
        s.latency_p50_us * 1e-3,
        s.clock
    );
    assert_eq!(s.refused.timestamp, 0, "{:?}", s.refused);
    assert_eq!(s.frames_received, sent.frames);
    assert_eq!(sent.unconfirmed, 0);
    let e = s.clock.estimate.expect("a clock estimate");
    assert!(
        (e.offset_us * 1e3 - hour_ns as f64).abs() < 5e6,
        "offset {} µs",
        e.offset_us
    );
    // the drift is printed, not asserted: four kept exchanges over 16 s resolve 100 ppm
    // (1.6 ms over the run) only to tens of ppm against the exchanges' own noise (measured
    // 79, 35 and 35 ppm); the estimator's drift is tested on synthetic exchanges over its
    // whole window in `dexlink_link::clock`
    // the link's 20 ms, not an hour (frames before the first estimate have no latency)
    let p50_ms = s.latency_p50_us * 1e-3;
    assert!((19.0..30.0).contains(&p50_ms), "latency p50 {p50_ms} ms");
    assert!(s.latency_p99_us * 1e-3 < 60.0, "{}", s.latency_p99_us);
    // the jitter buffer: LIVE throughout the stream, at a target set by the 1 ms jitter
    let t = ticks(&mcap);
    let first = t
        .iter()
        .position(|v| v["staleness"] == "Live")
        .expect("LIVE");
    let stream: Vec<_> = t[first..first + 3500].iter().collect();
    let live = stream.iter().filter(|v| v["staleness"] == "Live").count();
    assert!(live as f64 >= 0.995 * stream.len() as f64, "{live}");
    let mut targets: Vec<f64> = stream
        .iter()
        .filter_map(|v| v["buffer_target_ms"].as_f64())
        .collect();
    targets.sort_by(f64::total_cmp);
    assert!(targets[targets.len() / 2] <= 15.0, "{:?}", targets.last());
}
