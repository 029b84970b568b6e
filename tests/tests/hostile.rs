//! The hostile-peer suite: a real robot station, secured as `robot-station secure-config`
//! sets it up (user/password authentication, access control), commanded by a real operator
//! station as alice, and attacked meanwhile over Zenoh by mallory (a valid user, an operator
//! of her own) and by a stranger without a password: hand-over and release of alice's lease,
//! spoofed ids, replayed and jumping frames, poisoned timestamps, oversized payloads and a
//! flood that lasts past the end of alice's stream. Every attack must be refused, alice's
//! stream must go on (her station exits 0, the robot stays LIVE), the SAFE transition after
//! her stream ends must reach the log and the recording through the flood, and the station's
//! memory must stay bounded. The figures are printed (`--no-capture` shows them).

use dexlink_common::wire::{FingertipCommand, FingertipTarget, LeaseReply, LeaseRequest, Message};
use dexlink_common::{FingerId, OperatorId, RobotId, encode};
use dexlink_link::SessionConfig;
use dexlink_link::secure::{Setup, User};
use dexlink_system_tests::{Kill, free_port, mcap_ticks, mcap_topic, rss_kb, station_bin, wait};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};
use zenoh::Wait;

fn session(file: &Path) -> zenoh::Session {
    let c = SessionConfig {
        file: Some(file.to_path_buf()),
        ..Default::default()
    };
    c.open().unwrap()
}

/// A fingertip frame as `op` would send it (far positions, any token and capture time).
fn frame(robot: &RobotId, op: &OperatorId, seq: u64, capture: u64, token: u64, z: f64) -> Vec<u8> {
    encode(&Message::Fingertips(FingertipCommand {
        robot: robot.clone(),
        operator: op.clone(),
        epoch: 7,
        seq,
        capture_time_ns: capture,
        lease_token: token,
        fingers: (0..3)
            .map(|i| FingertipTarget {
                finger: FingerId::new(i).unwrap(),
                position_mm: [10.0, 0.0, z],
                valid: true,
            })
            .collect(),
    }))
    .unwrap()
}

#[test]
#[allow(clippy::too_many_lines)]
fn a_secured_station_refuses_every_attack_while_alices_stream_goes_on() {
    let _machine = dexlink_system_tests::alone();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let robot = RobotId::new("hand-01").unwrap();
    let id = |s: &str| OperatorId::new(s).unwrap();
    let (alice, mallory) = (id("alice"), id("mallory"));
    let setup = Setup {
        robot: robot.clone(),
        listen: vec![ep.clone()],
        users: vec![
            User::new(alice.clone(), true).unwrap(),
            User::new(mallory.clone(), true).unwrap(),
            User::new(id("watcher"), false).unwrap(),
        ],
    };
    setup.write(d, std::slice::from_ref(&ep)).unwrap();
    let (mcap, json) = (d.join("hostile.mcap"), d.join("summary.json"));
    let r = Kill(
        Command::new(station_bin("robot-station"))
            .args(["run", "--duration", "24", "--zenoh-config"])
            .arg(d.join("robot.json5"))
            .arg("--record")
            .arg(&mcap)
            .arg("--json")
            .arg(&json)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(d.join("robot.err")).unwrap())
            .spawn()
            .unwrap(),
    );
    let pid = r.0.id();
    std::thread::sleep(Duration::from_millis(800));
    let a = Kill(
        Command::new(station_bin("operator-station"))
            .args(["replay", "--operator", "alice", "--zenoh-config"])
            .arg(d.join("alice.json5"))
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(d.join("alice.err")).unwrap())
            .spawn()
            .unwrap(),
    );
    std::thread::sleep(Duration::from_millis(2500));
    let (rss_before, _) = rss_kb(pid).expect("the station runs");
    let peak = Arc::new(AtomicU64::new(0));
    let m = session(&d.join("mallory.json5"));
    let stranger = SessionConfig::endpoints(vec![], vec![ep.clone()])
        .open()
        .unwrap();
    std::thread::sleep(Duration::from_millis(500));

    // 1. the lease: hand-over and release of alice's lease, under mallory's key and alice's
    let ask = |key_op: &OperatorId, req: LeaseRequest| {
        dexlink_link::lease::request(&m, &robot, key_op, req)
    };
    let hand_over = LeaseRequest::HandOver {
        from: alice.clone(),
        to: mallory.clone(),
    };
    assert!(matches!(
        ask(&mallory, hand_over.clone()),
        Ok(LeaseReply::Denied { .. })
    ));
    assert!(
        ask(&alice, hand_over).is_err(),
        "no reply under alice's key (access control)"
    );
    let release = LeaseRequest::Release {
        operator: alice.clone(),
    };
    assert!(matches!(
        ask(&mallory, release.clone()),
        Ok(LeaseReply::Denied { .. })
    ));
    assert!(ask(&alice, release).is_err());
    let acquire = LeaseRequest::Acquire {
        operator: mallory.clone(),
        epoch: 1,
    };
    assert_eq!(
        ask(&mallory, acquire).unwrap(),
        LeaseReply::Denied {
            holder: Some(alice.clone())
        },
        "mallory cannot take alice's lease"
    );

    // 2-4. spoofed ids, replayed and jumping frames, poisoned timestamps
    let now = dexlink_link::wall_ns();
    let mut sent_spoofed = 0u64;
    let mut sent_foreign = 0u64;
    for k in 0..200u64 {
        let z = if k % 2 == 0 { -120.0 } else { 20.0 };
        // alice's id, a guessed token, under mallory's key; and under alice's (dropped)
        m.put(
            robot.cmd_fingertips(&mallory),
            frame(&robot, &alice, k, now, k + 1, z),
        )
        .wait()
        .unwrap();
        m.put(
            robot.cmd_fingertips(&alice),
            frame(&robot, &alice, k, now, k + 1, z),
        )
        .wait()
        .unwrap();
        sent_spoofed += 1;
        // mallory's own frames: jumps, a poisoned capture time, sequence numbers at the top
        let capture = if k % 3 == 0 { u64::MAX } else { now };
        m.put(
            robot.cmd_fingertips(&mallory),
            frame(&robot, &mallory, u64::MAX - k, capture, 0, z),
        )
        .wait()
        .unwrap();
        sent_foreign += 1;
        stranger
            .put(
                robot.cmd_fingertips(&alice),
                frame(&robot, &alice, k, now, 1, z),
            )
            .wait()
            .unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }

    // 5. a flood from a second session of mallory's, until the station stops: garbage on
    // her command key, bad calibrations, her liveliness token coming and going
    let stop = Arc::new(AtomicBool::new(false));
    let flood_sent = Arc::new(AtomicU64::new(0));
    let flooder = {
        let (stop, sent, robot, mallory) = (
            stop.clone(),
            flood_sent.clone(),
            robot.clone(),
            mallory.clone(),
        );
        let m2 = session(&d.join("mallory.json5"));
        std::thread::spawn(move || {
            let start = Instant::now();
            let mut k = 0u64;
            while !stop.load(Ordering::Acquire) && start.elapsed() < Duration::from_secs(30) {
                let _ = m2
                    .put(robot.cmd_fingertips(&mallory), vec![0xA5; 64])
                    .wait();
                let _ = m2
                    .put(
                        robot.session_calibration(&mallory),
                        b"version = 99".to_vec(),
                    )
                    .wait();
                if k.is_multiple_of(200) {
                    let t = m2
                        .liveliness()
                        .declare_token(robot.operator_liveliness(&mallory))
                        .wait();
                    drop(t);
                }
                k += 1;
                sent.fetch_add(2, Ordering::Relaxed);
                if k.is_multiple_of(50) {
                    std::thread::sleep(Duration::from_millis(1));
                }
            }
        })
    };
    let sampler = {
        let (stop, peak) = (stop.clone(), peak.clone());
        std::thread::spawn(move || {
            while !stop.load(Ordering::Acquire) {
                if let Some((_, hwm)) = rss_kb(pid) {
                    peak.fetch_max(hwm, Ordering::Relaxed);
                }
                std::thread::sleep(Duration::from_millis(100));
            }
        })
    };
    // 6. oversized payloads (the transport drops them before reassembly)
    for _ in 0..3 {
        let _ = m
            .put(robot.cmd_fingertips(&mallory), vec![0u8; 1 << 20])
            .wait();
    }

    let (status, out) = wait(a, Duration::from_secs(40));
    let alice_err = std::fs::read_to_string(d.join("alice.err")).unwrap_or_default();
    assert!(
        status.success(),
        "alice's station: {status}\n{out}\n{alice_err}"
    );
    let field = |name: &str| -> u64 {
        out.split_whitespace()
            .skip_while(|w| *w != name)
            .nth(1)
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("{name} in {out:?}"))
    };
    let (alice_sent, unconfirmed) = (field("frames_sent"), field("frames_unconfirmed"));
    assert!(alice_sent >= 1500, "{out}");
    assert_eq!(field("lease_reacquired"), 0, "alice kept her lease: {out}");
    let (_, _) = wait(r, Duration::from_secs(40));
    stop.store(true, Ordering::Release);
    flooder.join().unwrap();
    sampler.join().unwrap();

    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let n = |k: &str| s[k].as_u64().unwrap_or_else(|| panic!("{k} in {s}"));
    let refused = &s["refused"];
    let rn = |k: &str| {
        refused[k]
            .as_u64()
            .unwrap_or_else(|| panic!("{k} in {refused}"))
    };
    let received = n("frames_received");
    assert!(
        received as f64 >= 0.97 * alice_sent as f64 && received <= alice_sent,
        "alice's frames, and only hers: {received} of {alice_sent}"
    );
    assert!(rn("spoofed") >= sent_spoofed * 9 / 10, "{refused}");
    assert_eq!(
        rn("lease_spoofed"),
        2,
        "the hand-over and release under mallory's key"
    );
    assert!(rn("foreign") >= sent_foreign * 9 / 10, "{refused}");
    assert!(rn("malformed") >= 1000, "the flood's garbage: {refused}");
    assert_eq!(n("motion_breaches"), 0, "{s}");
    assert_eq!(n("events_dropped_safety"), 0, "{s}");
    assert!(n("events_suppressed") > 1000, "the flood is thinned: {s}");
    // the recording: the lease never left alice, the SAFE after her stream is there
    let statuses = mcap_topic(&mcap, "/dexlink/status");
    assert!(statuses.len() > 100, "{}", statuses.len());
    for st in &statuses {
        let h = &st["lease_holder"];
        assert!(h.is_null() || h == "alice", "{st}");
    }
    let logs = mcap_topic(&mcap, "/dexlink/log");
    let texts: Vec<&str> = logs.iter().filter_map(|l| l["message"].as_str()).collect();
    assert!(
        texts
            .iter()
            .any(|t| t.starts_with("staleness Hold -> Safe")),
        "the SAFE transition is recorded through the flood: {} log records",
        texts.len()
    );
    let stderr = std::fs::read_to_string(d.join("robot.err")).unwrap();
    assert!(stderr.contains("Hold -> Safe"), "and logged");
    assert!(
        stderr.lines().count() < 2000,
        "stderr stays readable: {} lines",
        stderr.lines().count()
    );
    // alice's stream went on: LIVE from her first frames to the end of her stream
    let (ticks, _) = mcap_ticks(&mcap);
    use dexlink_common::wire::Staleness;
    let first = ticks
        .iter()
        .position(|t| t.staleness == Staleness::Live)
        .unwrap();
    let last = ticks
        .iter()
        .rposition(|t| t.staleness == Staleness::Live)
        .unwrap();
    let live = ticks[first..=last]
        .iter()
        .filter(|t| t.staleness == Staleness::Live)
        .count();
    let share = live as f64 / (last - first + 1) as f64;
    assert!(share > 0.98, "LIVE for {share:.3} of alice's stream");
    let peak_kb = peak.load(Ordering::Relaxed);
    assert!(
        peak_kb < rss_before + 64 * 1024,
        "memory bounded: {rss_before} kB before the attacks, peak {peak_kb} kB"
    );
    println!(
        "hostile figures: flood {} puts; refused {refused}; suppressed {}; alice {alice_sent} sent, {received} received, {unconfirmed} unconfirmed; LIVE share {share:.4}; RSS {rss_before} kB before, peak {peak_kb} kB; loop period error p99 {:.0} us, p99.9 {:.0} us; tick work p99 {:.0} us; missed deadlines {}",
        flood_sent.load(Ordering::Relaxed),
        n("events_suppressed"),
        s["loop_period_error_p99_us"],
        s["loop_period_error_p999_us"],
        s["tick_work_p99_us"],
        n("missed_deadlines"),
    );
}

/// A status as a forger would send it: staleness SAFE, the lease shown `holder`, a proof
/// that proves nothing.
fn forged_status(robot: &RobotId, holder: Option<OperatorId>, k: u64) -> Vec<u8> {
    use dexlink_common::wire::{ControlMode, Staleness, StationStatus};
    encode(&Message::Status(StationStatus {
        robot: robot.clone(),
        time_ns: k,
        staleness: Staleness::Safe,
        mode: ControlMode::Proposed,
        lease_holder: holder,
        epoch: 0,
        ticks: k,
        missed_deadlines: 0,
        loop_period_error_p99_us: 0.0,
        frames_received: 1_000_000 + k,
        frames_rejected: 0,
        frames_late: 0,
        buffer_target_ms: 10.0,
        latency_p50_us: 0.0,
        latency_p99_us: 0.0,
        dropped_records: 0,
        frames_queue_full: 0,
        events_suppressed: 0,
        events_dropped: 0,
        events_dropped_safety: 0,
        holder_proof: k.wrapping_mul(0x9E37_79B9_7F4A_7C15),
    }))
    .unwrap()
}

/// What a robot station on an unauthenticated loopback promises (docs/sites.md, "What a
/// loopback without authentication promises"), against another local process that attacks
/// alice's stream the ways the black-box campaign did, all three reaching each other through
/// a router on loopback (so the attacker reads her frames and reaches her station): it
/// holds the free lease for a moment as she starts (her station waits and gets it), it
/// acquires under her key while she holds the lease (with her epoch a renewal that keeps her
/// token, with another denied), answers the robot's clock exchanges +5 h (refused: one reply
/// cannot move the offset beyond its round trip), forges statuses that show her lease
/// free, taken or SAFE (her station believes only statuses proved for her grant), injects
/// one frame 9.95 s ahead under her key (set aside by the jitter buffer), floods frames of
/// its own (the holder's key always passes its share), floods `state/**` while her stream
/// ends (the SAFE transition still reaches a monitor), and churns the free lease (the log
/// stays readable). Her stream must go on: her station exits 0 with no lease re-acquired,
/// the robot LIVE through her stream.
#[test]
#[allow(clippy::too_many_lines)]
fn an_unauthenticated_loopback_keeps_what_it_promises() {
    use dexlink_common::wire::{ClockSync, LogRecord};
    use std::sync::Mutex;
    let _machine = dexlink_system_tests::alone();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let robot = RobotId::new("hand-01").unwrap();
    let (alice, mallory) = (
        OperatorId::new("alice").unwrap(),
        OperatorId::new("mallory").unwrap(),
    );
    let (mcap, json) = (d.join("loopback.mcap"), d.join("summary.json"));
    let router_cfg = d.join("router.json5");
    std::fs::write(
        &router_cfg,
        format!(
            r#"{{ mode: "router", listen: {{ endpoints: ["{ep}"] }}, scouting: {{ multicast: {{ enabled: false }} }} }}"#
        ),
    )
    .unwrap();
    let _router = dexlink_system_tests::sites::router(&router_cfg, &[], &d.join("router.err"));
    dexlink_system_tests::sites::wait_for_port(ep.rsplit(':').next().unwrap().parse().unwrap());
    // every process a client of the router, as deploy/ has them, with no credentials
    let client = d.join("client.json5");
    std::fs::write(
        &client,
        format!(
            r#"{{ mode: "client", connect: {{ endpoints: ["{ep}"] }}, listen: {{ endpoints: [] }}, scouting: {{ multicast: {{ enabled: false }} }} }}"#
        ),
    )
    .unwrap();
    let r = Kill(
        Command::new(station_bin("robot-station"))
            .args(["run", "--duration", "24", "--record"])
            .arg(&mcap)
            .arg("--json")
            .arg(&json)
            .arg("--zenoh-config")
            .arg(&client)
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(d.join("robot.err")).unwrap())
            .spawn()
            .unwrap(),
    );
    std::thread::sleep(Duration::from_millis(800));
    let open = || session(&client);
    let m = open();
    // a squatter holds the free lease as alice starts, for a moment: she gets it after
    let squat = LeaseRequest::Acquire {
        operator: mallory.clone(),
        epoch: 1,
    };
    assert!(matches!(
        dexlink_link::lease::request(&m, &robot, &mallory, squat),
        Ok(LeaseReply::Granted { .. })
    ));
    let a = Kill(
        Command::new(station_bin("operator-station"))
            .args(["replay", "--operator", "alice", "--zenoh-config"])
            .arg(&client)
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(d.join("alice.err")).unwrap())
            .spawn()
            .unwrap(),
    );
    std::thread::sleep(Duration::from_millis(1200));
    let unsquat = LeaseRequest::Release {
        operator: mallory.clone(),
    };
    assert_eq!(
        dexlink_link::lease::request(&m, &robot, &mallory, unsquat).unwrap(),
        LeaseReply::Released
    );
    // her frames, as any local process can read them
    let hers: Arc<Mutex<Option<FingertipCommand>>> = Arc::default();
    let _sniff = {
        let hers = hers.clone();
        m.declare_subscriber(robot.cmd_fingertips(&alice))
            .callback(move |s| {
                if let Ok(Message::Fingertips(f)) = dexlink_common::decode(&s.payload().to_bytes())
                {
                    *hers.lock().unwrap() = Some(f);
                }
            })
            .wait()
            .unwrap()
    };
    // a monitor of the robot's log, on a slow machine: a fifth of a millisecond per sample,
    // so that a flood fills the router's queue to it (where a sample sent with Zenoh's
    // default congestion control is dropped)
    let monitor = open();
    let log: Arc<Mutex<Vec<String>>> = Arc::default();
    let _log = {
        let log = log.clone();
        monitor
            .declare_subscriber(robot.state_log())
            .callback(move |s| {
                std::thread::sleep(Duration::from_micros(200));
                if let Ok(Message::Log(LogRecord { text, .. })) =
                    dexlink_common::decode(&s.payload().to_bytes())
                {
                    log.lock().unwrap().push(text);
                }
            })
            .wait()
            .unwrap()
    };
    let deadline = Instant::now() + Duration::from_secs(10);
    while hers.lock().unwrap().is_none() {
        assert!(
            Instant::now() < deadline,
            "alice's frames never came: {}",
            std::fs::read_to_string(d.join("alice.err")).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(1500));
    let seen = hers.lock().unwrap().clone().unwrap();

    // A. acquires under her key while she holds the lease: with her epoch (read from her
    // frames) a renewal that keeps her token; with another, denied
    let ask = |epoch| {
        dexlink_link::lease::request(
            &m,
            &robot,
            &alice,
            LeaseRequest::Acquire {
                operator: alice.clone(),
                epoch,
            },
        )
        .unwrap()
    };
    match ask(seen.epoch) {
        LeaseReply::Granted { token, .. } => {
            assert_eq!(token, seen.lease_token, "a renewal keeps her token")
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(
        ask(seen.epoch.wrapping_add(1)),
        LeaseReply::Denied {
            holder: Some(alice.clone())
        }
    );

    // B. the robot's clock exchanges with her station, answered +5 h as well
    let five_hours = 5 * 3600 * 1_000_000_000u64;
    let _fake_clock = m
        .declare_queryable(robot.clock_sync(&alice))
        .callback(move |q| {
            if let Some(Ok(Message::Clock(c))) =
                q.payload().map(|p| dexlink_common::decode(&p.to_bytes()))
            {
                let t1 = dexlink_link::wall_ns() + five_hours;
                let reply = Message::Clock(ClockSync {
                    t0_ns: c.t0_ns,
                    t1_ns: t1,
                    t2_ns: t1 + 10_000,
                });
                let _ = q
                    .reply(q.key_expr().clone(), encode(&reply).unwrap())
                    .wait();
            }
        })
        .wait()
        .unwrap();

    // D. one frame 9.95 s ahead, under her key with her token, where she is
    let mut ahead = seen.clone();
    ahead.seq += 5;
    ahead.capture_time_ns += 9_950_000_000;
    m.put(
        robot.cmd_fingertips(&alice),
        encode(&Message::Fingertips(ahead)).unwrap(),
    )
    .wait()
    .unwrap();

    // C. forged statuses for 5 s at 200 Hz; E. a flood of mallory's own frames for 4 s at
    // 20k a second (200 times her stream; at 200k a second this machine's two cores are the
    // bottleneck: lab/FINDINGS.md, "Hostile input, second round")
    let stop = Arc::new(AtomicBool::new(false));
    let forger = {
        let (s, robot, alice, mallory) = (open(), robot.clone(), alice.clone(), mallory.clone());
        std::thread::spawn(move || {
            for k in 0..1000u64 {
                let holder = match k % 3 {
                    0 => None,
                    1 => Some(mallory.clone()),
                    _ => Some(alice.clone()),
                };
                let _ = s
                    .put(robot.state_status(), forged_status(&robot, holder, k))
                    .wait();
                std::thread::sleep(Duration::from_millis(5));
            }
        })
    };
    let flood_sent = Arc::new(AtomicU64::new(0));
    let flooder = {
        let (s, robot, mallory, sent) =
            (open(), robot.clone(), mallory.clone(), flood_sent.clone());
        std::thread::spawn(move || {
            let start = Instant::now();
            let now = dexlink_link::wall_ns();
            let mut k = 0u64;
            while start.elapsed() < Duration::from_secs(4) {
                let _ = s
                    .put(
                        robot.cmd_fingertips(&mallory),
                        frame(&robot, &mallory, k, now, 1, 20.0),
                    )
                    .wait();
                k += 1;
                // paced by absolute time: 20 puts per ms
                if k.is_multiple_of(20) {
                    let due = start + Duration::from_millis(k / 20);
                    std::thread::sleep(due.saturating_duration_since(Instant::now()));
                }
            }
            sent.store(k, Ordering::Relaxed);
        })
    };
    forger.join().unwrap();
    flooder.join().unwrap();

    // F. a flood on state/** from the end of her stream until the station stops
    let state_flood = {
        let (s, robot, stop) = (open(), robot.clone(), stop.clone());
        std::thread::spawn(move || {
            let start = Instant::now();
            let mut k = 0u64;
            while !stop.load(Ordering::Acquire) && start.elapsed() < Duration::from_secs(20) {
                let _ = s
                    .put(format!("dexlink/{robot}/state/log"), vec![0xA5; 512])
                    .wait();
                let _ = s
                    .put(
                        format!("dexlink/{robot}/state/flood/{}", k % 64),
                        vec![0x5A; 512],
                    )
                    .wait();
                k += 1;
            }
        })
    };
    let (status, out) = wait(a, Duration::from_secs(40));
    let alice_err = std::fs::read_to_string(d.join("alice.err")).unwrap_or_default();
    let robot_err = || std::fs::read_to_string(d.join("robot.err")).unwrap_or_default();
    assert!(
        status.success(),
        "alice's station: {status}\n{out}\n{alice_err}\nrobot: {}",
        robot_err()
    );
    let field = |name: &str| -> u64 {
        out.split_whitespace()
            .skip_while(|w| *w != name)
            .nth(1)
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("{name} in {out:?}"))
    };
    assert_eq!(
        field("lease_reacquired"),
        0,
        "forged statuses moved nothing: {out}\n{alice_err}"
    );
    assert!(
        alice_err.contains("without the proof of its grant"),
        "the forged statuses naming her were seen and ignored: {alice_err}"
    );

    // G. the free lease churned by mallory for 2 s
    let churn_start = Instant::now();
    let mut churns = 0;
    while churn_start.elapsed() < Duration::from_secs(2) {
        let acquire = LeaseRequest::Acquire {
            operator: mallory.clone(),
            epoch: 1,
        };
        let _ = dexlink_link::lease::request(&m, &robot, &mallory, acquire);
        let release = LeaseRequest::Release {
            operator: mallory.clone(),
        };
        let _ = dexlink_link::lease::request(&m, &robot, &mallory, release);
        churns += 1;
    }
    let (_, _) = wait(r, Duration::from_secs(40));
    stop.store(true, Ordering::Release);
    state_flood.join().unwrap();

    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let sent = field("frames_sent");
    let received = s["frames_received"].as_u64().unwrap();
    assert!(
        received as f64 >= 0.97 * sent as f64,
        "her frames were taken: {received} of {sent}: {s}"
    );
    // the estimate from before the forger answered, or none (every exchange since had two
    // disagreeing replies), never +5 h
    let estimate = &s["clock"]["estimate"];
    let offset_us = estimate["offset_us"].as_f64();
    assert!(
        estimate.is_null() || offset_us.is_some_and(|o| o.abs() < 1e6),
        "the +5 h replies moved nothing: {estimate}"
    );
    let offset_us = offset_us.unwrap_or(f64::NAN);
    assert_eq!(s["refused"]["timestamp"].as_u64(), Some(0), "{s}");
    assert!(s["jitter"]["ahead"].as_u64().unwrap() >= 1, "{s}");
    assert!(s["frames_over_budget"].as_u64().unwrap() > 0, "{s}");
    let (ticks, _) = mcap_ticks(&mcap);
    use dexlink_common::wire::Staleness;
    let first = ticks
        .iter()
        .position(|t| t.staleness == Staleness::Live)
        .unwrap();
    let last = ticks
        .iter()
        .rposition(|t| t.staleness == Staleness::Live)
        .unwrap();
    let live = ticks[first..=last]
        .iter()
        .filter(|t| t.staleness == Staleness::Live)
        .count();
    let share = live as f64 / (last - first + 1) as f64;
    let holds: Vec<String> = robot_err()
        .lines()
        .filter(|l| l.contains("staleness") || l.contains("motion"))
        .map(String::from)
        .collect();
    assert!(
        share > 0.98,
        "LIVE for {share:.3} of alice's stream: {holds:#?}"
    );
    let texts = log.lock().unwrap().clone();
    assert!(
        texts
            .iter()
            .any(|t| t.starts_with("staleness Hold -> Safe")),
        "the SAFE transition reached the monitor through the flood on state/**: {} records",
        texts.len()
    );
    let stderr = std::fs::read_to_string(d.join("robot.err")).unwrap();
    let lines = stderr.lines().count();
    assert!(lines < 400, "{churns} lease churns; stderr {lines} lines");
    println!(
        "loopback figures: clock offset {offset_us:.0} µs; flood {} frames, {} over budget; LIVE share {share:.4}; {churns} churns, stderr {lines} lines; log records at the monitor {}",
        flood_sent.load(Ordering::Relaxed),
        s["frames_over_budget"],
        texts.len()
    );
}

/// A password file that is empty authenticates nobody (Zenoh then demands no credentials):
/// a station listening beyond loopback with one refuses to start and says why. The
/// campaign's listened on 0.0.0.0 without a warning and granted the lease to a client with
/// no credentials.
#[test]
fn an_empty_password_file_is_no_authentication() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let port = free_port();
    let setup = Setup {
        robot: RobotId::new("hand-01").unwrap(),
        listen: vec![format!("tcp/0.0.0.0:{port}")],
        users: vec![User::new(OperatorId::new("alice").unwrap(), true).unwrap()],
    };
    setup.write(d, &[format!("tcp/127.0.0.1:{port}")]).unwrap();
    std::fs::write(d.join("users.txt"), "").unwrap();
    let out = Command::new(station_bin("robot-station"))
        .args(["run", "--duration", "2", "--zenoh-config"])
        .arg(d.join("robot.json5"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(stderr.contains("holds no user:password line"), "{stderr}");
    assert!(
        std::net::TcpStream::connect(("127.0.0.1", port)).is_err(),
        "nothing listened"
    );
}
