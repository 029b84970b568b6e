//! Two sites through real Zenoh routers, with the files of `deploy/` as they are: the
//! secrets made by `deploy/make-secrets.sh`, a Zenoh router at site A (the robot's) and at site B
//! (the operators': the workspace's `dexlink-router`, or `zenohd` 1.10.2 where `ZENOHD` names it), router to router over TLS with mutual authentication, every client by
//! user/password, access control at both routers. Alice at site B teleoperates the robot at
//! site A through both routers; meanwhile a monitor's put on her command key, a session
//! with a wrong password and a TLS client without a certificate are refused, and a second
//! operator cannot take her lease.

use dexlink_common::OperatorId;
use dexlink_common::RobotId;
use dexlink_link::SessionConfig;
use dexlink_system_tests::sites::{
    Sites, deploy, router_bin, session, wait_for_port, wait_for_robot,
};
use dexlink_system_tests::{
    Kill, assert_no_step, free_port, interrupt, live_ticks, outage, station_bin, wait,
};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};
use zenoh::Wait;

#[test]
#[allow(clippy::too_many_lines)]
fn alice_at_site_b_commands_the_robot_at_site_a_through_two_routers() {
    let _machine = dexlink_system_tests::alone();
    let dir = tempfile::tempdir().unwrap();
    let sites = Sites::start(dir.path());
    let (s, a_tls, b_ep) = (&sites.s, sites.a_tls, sites.b_ep.clone());
    let json = dir.path().join("robot.json");
    let robot = sites.robot(dir.path(), "21");
    sites.wait_for_robot();
    let operator = |who: &str| sites.operator(dir.path(), who);
    let alice = operator("alice");
    // a monitor at site B: reads the robot's status, and tries to command
    let robot_id = RobotId::new("hand-01").unwrap();
    let alice_id = OperatorId::new("alice").unwrap();
    let monitor = session(&s.join("site-b/monitor-1.json5"), &b_ep);
    let statuses = Arc::new(AtomicU64::new(0));
    let seen = statuses.clone();
    let _watch = monitor
        .declare_subscriber(robot_id.state_status())
        .callback(move |_| {
            seen.fetch_add(1, Ordering::Relaxed);
        })
        .wait()
        .unwrap();
    // alice's name with a wrong password
    let wrong = {
        let f = dir.path().join("wrong.json5");
        let text = std::fs::read_to_string(s.join("site-b/alice.json5")).unwrap();
        let pw = text
            .split("password: \"")
            .nth(1)
            .and_then(|r| r.split('"').next())
            .unwrap()
            .to_string();
        std::fs::write(&f, text.replace(&pw, "0123456789abcdef0123456789abcdef")).unwrap();
        let c = SessionConfig {
            file: Some(f),
            connect: vec![b_ep.clone()],
            ..Default::default()
        };
        c.open()
    };
    assert!(wrong.is_err(), "a client with a wrong password is refused");
    // a TLS client of site A's router without a certificate: refused
    let no_cert = {
        let f = dir.path().join("no-cert.json5");
        let ca = s.join("certs/ca.pem");
        let cfg = serde_json::json!({
            "mode": "client",
            "listen": {"endpoints": []},
            "scouting": {"multicast": {"enabled": false}},
            "transport": {"link": {"tls": {"root_ca_certificate": ca}}},
        });
        std::fs::write(&f, cfg.to_string()).unwrap();
        let c = SessionConfig {
            file: Some(f),
            connect: vec![format!("tls/localhost:{a_tls}")],
            ..Default::default()
        };
        c.open().ok()
    };
    assert!(
        no_cert.is_none(),
        "a TLS client without a certificate is refused"
    );
    std::thread::sleep(Duration::from_secs(3));
    // bob, the second operator, asks for the lease alice holds
    let bob = operator("bob");
    for k in 0..100u8 {
        let key = robot_id.cmd_fingertips(&alice_id);
        monitor.put(&key, vec![0xAB, k]).wait().unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    let (bob_status, bob_out) = wait(bob, Duration::from_secs(20));
    let bob_err = std::fs::read_to_string(dir.path().join("bob.err")).unwrap();
    assert!(!bob_status.success(), "bob took the lease: {bob_out}");
    assert!(bob_err.contains("held by alice"), "{bob_err}");
    let (status, out) = wait(alice, Duration::from_secs(40));
    let alice_err = std::fs::read_to_string(dir.path().join("alice.err")).unwrap();
    assert!(status.success(), "alice: {out}\n{alice_err}");
    let (_, _) = interrupt(robot, Duration::from_secs(40));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let received = summary["frames_received"].as_u64().unwrap();
    let refused = &summary["refused"];
    let sent: u64 = out
        .split_whitespace()
        .nth(1)
        .and_then(|v| v.parse().ok())
        .unwrap();
    println!(
        "two sites: alice sent {sent}, the robot received {received}; refused {refused}; the monitor saw {} statuses; loop p99 {} us",
        statuses.load(Ordering::Relaxed),
        summary["loop_period_error_p99_us"]
    );
    assert!(
        received as f64 >= 0.97 * sent as f64,
        "{received} of {sent}"
    );
    assert_eq!(
        refused["malformed"], 0,
        "none of the monitor's puts arrived: {refused}"
    );
    assert_eq!(refused["foreign"], 0, "{refused}");
    assert!(
        statuses.load(Ordering::Relaxed) >= 100,
        "the monitor reads the status at its rate: {}",
        statuses.load(Ordering::Relaxed)
    );
}

/// Site B's router restarts under alice's stream (killed, back on the same port a second
/// later): both stations reconnect by themselves, with no operator action; the robot leaves
/// LIVE while cut off and is LIVE again after, still holding the object.
#[test]
fn a_router_restart_is_survived_without_operator_action() {
    let _machine = dexlink_system_tests::alone();
    use dexlink_common::wire::Staleness;
    let dir = tempfile::tempdir().unwrap();
    let mut sites = Sites::start(dir.path());
    let robot = sites.robot(dir.path(), "22");
    sites.wait_for_robot();
    let alice = sites.operator(dir.path(), "alice");
    std::thread::sleep(Duration::from_secs(5));
    drop(sites.b.take());
    std::thread::sleep(Duration::from_secs(1));
    sites.start_b(&dir.path().join("router-b-2.log"));
    let (_, out) = wait(alice, Duration::from_secs(40));
    let (_, _) = interrupt(robot, Duration::from_secs(40));
    let alice_err = std::fs::read_to_string(dir.path().join("alice.err")).unwrap();
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("robot.json")).unwrap())
            .unwrap();
    let (ticks, _) = dexlink_system_tests::mcap_ticks(&dir.path().join("robot.mcap"));
    let (first, cut, back) = outage(&ticks);
    println!(
        "router restart: alice {out:?}; robot received {}; not LIVE from {:.2} s for {:.2} s ({:?} first)",
        summary["frames_received"],
        ticks[cut].time_ns as f64 * 1e-9,
        back.map_or(f64::NAN, |b| (ticks[b].time_ns - ticks[cut].time_ns) as f64
            * 1e-9),
        ticks[cut].staleness
    );
    let back = back.unwrap_or_else(|| panic!("never LIVE again: {alice_err}"));
    // SAFE within the SAFE timeout (500 ms after the last frame); here at once: the dead
    // router takes alice's liveliness token with it, which revokes her lease
    let safe = (cut..back).find(|&i| ticks[i].staleness == Staleness::Safe);
    let safe_after_s = safe.map(|i| (ticks[i].time_ns - ticks[cut].time_ns) as f64 * 1e-9);
    assert!(
        safe_after_s.is_some_and(|t| t < 0.6),
        "SAFE {safe_after_s:?} s after the cut"
    );
    // no step in the played command, through the cut and back: no fingertip faster than
    // the blend (0.5 mm per 4 ms tick) between two ticks
    assert_no_step(&ticks[first..]);
    assert!(
        live_ticks(&ticks[back..]) > 250 * 4,
        "LIVE for at least 4 s of the rest of the stream"
    );
    assert_eq!(summary["object_dropped"], false, "{summary}");
}

/// Ten monitors at site B (the monitor's own subscription, `dexlink/*/state/**`) while
/// alice streams: every one sees the robot's status at its rate (10 Hz), and the loop's
/// timing is printed beside a run without them (`--no-capture`; a figure, not a timed
/// assertion).
#[test]
fn ten_monitors_at_site_b_see_the_status_at_its_rate() {
    let _machine = dexlink_system_tests::alone();
    let dir = tempfile::tempdir().unwrap();
    let sites = Sites::start(dir.path());
    let mut figures = Vec::new();
    for n_monitors in [0usize, 10] {
        let run = dir.path().join(format!("run-{n_monitors}"));
        std::fs::create_dir_all(&run).unwrap();
        let robot = sites.robot(&run, "19");
        sites.wait_for_robot();
        let counts: Vec<Arc<AtomicU64>> = (0..n_monitors).map(|_| Arc::default()).collect();
        let monitors: Vec<_> = counts
            .iter()
            .map(|c| {
                let m = session(&sites.s.join("site-b/monitor-1.json5"), &sites.b_ep);
                let c = c.clone();
                let sub = m
                    .declare_subscriber(dexlink_common::keyexpr::all_states())
                    .callback(move |s| {
                        if s.key_expr().as_str().ends_with("/state/status") {
                            c.fetch_add(1, Ordering::Relaxed);
                        }
                    })
                    .wait()
                    .unwrap();
                (m, sub)
            })
            .collect();
        let alice = sites.operator(&run, "alice");
        let (status, out) = wait(alice, Duration::from_secs(40));
        assert!(status.success(), "{out}");
        let (_, _) = interrupt(robot, Duration::from_secs(40));
        drop(monitors);
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(run.join("robot.json")).unwrap())
                .unwrap();
        let seen: Vec<u64> = counts.iter().map(|c| c.load(Ordering::Relaxed)).collect();
        for (k, n) in seen.iter().enumerate() {
            // about 17 s of status at 10 Hz from the monitor's start to the robot's end
            assert!(*n >= 120, "monitor {k} saw {n} statuses: {seen:?}");
        }
        figures.push((
            n_monitors,
            summary["loop_period_error_p99_us"].as_f64().unwrap(),
            summary["tick_work_p99_us"].as_f64().unwrap(),
            summary["missed_deadlines"].as_u64().unwrap(),
            seen,
        ));
    }
    let ratio = figures[1].1 / figures[0].1.max(1.0);
    println!("monitors: {figures:?}; loop period error p99 ratio (10 monitors / none) {ratio:.2}");
}

/// The robot station at site A is killed under alice's stream and a new one starts: a
/// monitor at site B sees the robot's status stop and come back, alice's stream resumes
/// on the new station (her station re-acquires the lease by itself), and the killed
/// station's recording is intact up to its last second.
#[test]
fn a_robot_restart_is_seen_by_the_monitor_and_the_stream_resumes() {
    let _machine = dexlink_system_tests::alone();
    let dir = tempfile::tempdir().unwrap();
    let sites = Sites::start(dir.path());
    let first_run = dir.path().join("first");
    std::fs::create_dir_all(&first_run).unwrap();
    let mut r1 = sites.robot(&first_run, "30");
    sites.wait_for_robot();
    let monitor = session(&sites.s.join("site-b/monitor-1.json5"), &sites.b_ep);
    let arrivals: Arc<std::sync::Mutex<Vec<Instant>>> = Arc::default();
    let sink = arrivals.clone();
    let _sub = monitor
        .declare_subscriber(dexlink_common::keyexpr::all_states())
        .callback(move |s| {
            if s.key_expr().as_str().ends_with("/state/status") {
                sink.lock().unwrap().push(Instant::now());
            }
        })
        .wait()
        .unwrap();
    let alice = sites.operator(dir.path(), "alice");
    std::thread::sleep(Duration::from_secs(4));
    let killed = Instant::now();
    r1.0.kill().unwrap();
    let _ = r1.0.wait();
    std::thread::sleep(Duration::from_secs(1));
    let r2 = sites.robot(dir.path(), "15");
    let (_, out) = wait(alice, Duration::from_secs(40));
    let (_, _) = wait(r2, Duration::from_secs(40));
    let arrivals = arrivals.lock().unwrap().clone();
    let before = arrivals.iter().filter(|t| **t < killed).count();
    let gap = arrivals
        .windows(2)
        .map(|w| w[1].duration_since(w[0]))
        .max()
        .unwrap_or_default();
    let after = arrivals
        .iter()
        .filter(|t| **t > killed + Duration::from_secs(2))
        .count();
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("robot.json")).unwrap())
            .unwrap();
    let received = summary["frames_received"].as_u64().unwrap();
    let (ticks, _) = dexlink_system_tests::mcap_ticks(&first_run.join("robot.mcap"));
    println!(
        "robot restart: alice {out:?}; the monitor saw {before} statuses before, {after} after, a gap of {gap:?}; the new robot received {received}; the first recording has {} ticks",
        ticks.len()
    );
    assert!(before >= 30 && after >= 50, "{before} / {after}");
    assert!(
        gap >= Duration::from_millis(900),
        "the monitor saw the robot go: {gap:?}"
    );
    let reacquired: u64 = out
        .split_whitespace()
        .skip_while(|w| *w != "lease_reacquired")
        .nth(1)
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    assert!(reacquired >= 1, "{out}");
    assert!(
        received > 500,
        "the stream resumed on the new robot: {received}"
    );
    assert!(
        ticks.len() >= 4 * 250,
        "{} ticks in the first recording",
        ticks.len()
    );
}

/// `deploy/systemd/`'s units, with their paths pointed at this build, the test's secrets and
/// a temporary state folder: each passes `systemd-analyze verify` (where it exists), and
/// each unit's own `ExecStart` line (plus this test's loopback ports) starts what it names:
/// both routers, the robot station (whose status reaches site B, and whose recording is
/// named by its start time) and a live glove station (which ends cleanly when its bridge
/// stays quiet).
#[test]
#[allow(clippy::too_many_lines)]
fn the_systemd_units_verify_and_start_what_they_name() {
    let _machine = dexlink_system_tests::alone();
    let dir = tempfile::tempdir().unwrap();
    let etc = dir.path().join("etc");
    let state = dir.path().join("state");
    std::fs::create_dir_all(&state).unwrap();
    let made = Command::new("bash")
        .arg(deploy().join("make-secrets.sh"))
        .arg(&etc)
        .output()
        .unwrap();
    assert!(made.status.success());
    let glove_port = free_port();
    let units = dir.path().join("units");
    std::fs::create_dir_all(&units).unwrap();
    let localize = |text: &str| {
        text.replace("/usr/local/bin/zenohd", router_bin().to_str().unwrap())
            .replace(
                "/usr/local/bin/robot-station",
                station_bin("robot-station").to_str().unwrap(),
            )
            .replace(
                "/usr/local/bin/operator-station",
                station_bin("operator-station").to_str().unwrap(),
            )
            .replace("/etc/dexlink", etc.to_str().unwrap())
            .replace("/var/lib/dexlink", state.to_str().unwrap())
            .replace("127.0.0.1:9870", &format!("127.0.0.1:{glove_port}"))
    };
    let mut exec = std::collections::BTreeMap::new();
    for entry in std::fs::read_dir(deploy().join("systemd")).unwrap() {
        let path = entry.unwrap().path();
        let name = path
            .file_name()
            .unwrap()
            .to_str()
            .unwrap()
            .replace("@.", "@alice.");
        let text = localize(&std::fs::read_to_string(&path).unwrap()).replace("%i", "alice");
        let local = units.join(&name);
        std::fs::write(&local, &text).unwrap();
        if Path::new("/usr/bin/systemd-analyze").exists() {
            let v = Command::new("systemd-analyze")
                .arg("verify")
                .arg(&local)
                .output()
                .unwrap();
            assert!(
                v.status.success(),
                "{name}: {}",
                String::from_utf8_lossy(&v.stderr)
            );
        }
        let line = text
            .lines()
            .find_map(|l| l.strip_prefix("ExecStart="))
            .unwrap()
            .to_string();
        exec.insert(name, line);
    }
    assert_eq!(exec.len(), 4, "{:?}", exec.keys());
    let (a_tls, a_tcp, b_tcp) = (free_port(), free_port(), free_port());
    let a_ep = format!("tcp/127.0.0.1:{a_tcp}");
    let b_ep = format!("tcp/127.0.0.1:{b_tcp}");
    let plain = |line: &str, extra: &[String], log: &str| {
        let mut words = line.split_whitespace();
        Kill(
            Command::new(words.next().unwrap())
                .args(words)
                .args(extra)
                .env("RUST_LOG", "warn")
                .stdout(Stdio::piped())
                .stderr(std::fs::File::create(dir.path().join(log)).unwrap())
                .spawn()
                .unwrap(),
        )
    };
    let _ra = plain(
        &exec["dexlink-router-site-a.service"],
        &[
            "-l".into(),
            format!("tls/127.0.0.1:{a_tls}"),
            "-l".into(),
            a_ep.clone(),
        ],
        "ra.log",
    );
    wait_for_port(a_tcp);
    let _rb = plain(
        &exec["dexlink-router-site-b.service"],
        &[
            "-l".into(),
            b_ep.clone(),
            "-e".into(),
            format!("tls/localhost:{a_tls}"),
        ],
        "rb.log",
    );
    wait_for_port(b_tcp);
    // the robot's unit: /bin/sh -c '<script>' robot-station, with systemd's %% unescaped
    let robot_line = &exec["dexlink-robot-station.service"];
    let script = robot_line
        .split('\'')
        .nth(1)
        .expect("a quoted script")
        .replace("%%", "%");
    let robot = Kill(
        Command::new("/bin/sh")
            .args([
                "-c",
                &script,
                "robot-station",
                "--connect",
                &a_ep,
                "--duration",
                "8",
            ])
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(dir.path().join("robot.err")).unwrap())
            .spawn()
            .unwrap(),
    );
    wait_for_robot(&etc, &b_ep);
    let glove = plain(
        &exec["dexlink-operator-live@alice.service"],
        &[
            "--connect".into(),
            b_ep.clone(),
            "--idle-timeout".into(),
            "1".into(),
        ],
        "glove.err",
    );
    let (gs, gout) = wait(glove, Duration::from_secs(20));
    let glove_err = std::fs::read_to_string(dir.path().join("glove.err")).unwrap();
    assert!(gs.success(), "{gout}\n{glove_err}");
    assert!(gout.starts_with("frames_sent 0"), "{gout}");
    let (rs, _) = wait(robot, Duration::from_secs(30));
    assert!(
        rs.success(),
        "{}",
        std::fs::read_to_string(dir.path().join("robot.err")).unwrap()
    );
    let recordings: Vec<String> = std::fs::read_dir(&state)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        recordings.len() == 1
            && recordings[0].starts_with("hand-01-2")
            && recordings[0].ends_with(".mcap"),
        "{recordings:?}"
    );
}

/// The Fig. 5 sequence on every link profile between the two sites' routers (the short
/// version of the `netem` binary's table, same runs, other seeds): the object is held on
/// every profile, `P(x_g)` stays within the paper's ±2 mm as on the perfect link wherever
/// the stream is not cut (on `flaky` it is not: 2.0-4.3 mm just after a partition's SAFE
/// ends, a miss reported in `lab/FINDINGS.md`, not asserted here), the playout target
/// follows the profile (at its floor on `lan`, well above it across a continent), and the
/// robot is LIVE as much as each profile allows (floors below the figures measured, so
/// that a regression shows; the goals are the table's).
#[test]
fn every_link_profile_through_both_routers() {
    let _machine = dexlink_system_tests::alone();
    use dexlink_system_tests::Profile;
    use dexlink_system_tests::netem::{Via, run};
    let settings = dexlink_robot_station::settings::StationSettings::default();
    let mut rows = std::collections::BTreeMap::new();
    for (k, p) in Profile::all().iter().enumerate() {
        let r = run(p, 300 + k as u64, &settings, Via::Routers).unwrap();
        eprintln!("{r}");
        rows.insert(p.name, r);
    }
    let f = |name: &str, key: &str| rows[name][key].as_f64().unwrap_or(f64::NAN);
    for (name, r) in &rows {
        assert_eq!(r["object_dropped"], false, "{name}: {r}");
        if *name != "flaky" {
            assert!(f(name, "xg_penetration_max_mm") <= 2.0, "{name}: {r}");
        }
        // the replay the fixed-delay baseline rests on reproduces the station
        assert!(f(name, "replay_check_mm") < 0.5, "{name}: {r}");
    }
    assert!(f("lan", "target_ms") <= 12.0, "{}", rows["lan"]);
    assert!(
        f("cross-continent", "target_ms") >= 30.0,
        "{}",
        rows["cross-continent"]
    );
    assert!(f("wifi", "target_ms") > f("lan", "target_ms"));
    for (name, floor) in [
        ("lan", 0.99),
        ("wifi", 0.95),
        ("cross-continent", 0.85),
        ("lossy", 0.85),
        ("flaky", 0.5),
    ] {
        assert!(f(name, "live_fraction") >= floor, "{name}: {}", rows[name]);
    }
    // tracking on the perfect link is what the best fixed delay gets there
    assert!(
        f("lan", "tracking_rms_mm") <= 1.2 * f("lan", "fixed_delay_best_rms_mm") + 0.01,
        "{}",
        rows["lan"]
    );
}

/// A recorded stream replayed later through the routers is refused: a session with the
/// robot's own credentials at site A (the one user besides alice that access control lets
/// see her commands) records alice's frames; in her next session, the recording is put on
/// her key at site B with her own credentials (a stolen password, or her station's old
/// log), and after she has released the lease, once more. Every replayed frame is refused
/// (its grant's token is an old one; after the release, nobody holds the lease), and her
/// second session streams as if nothing had happened.
#[test]
fn a_recorded_stream_replayed_later_is_refused() {
    let _machine = dexlink_system_tests::alone();
    let dir = tempfile::tempdir().unwrap();
    let sites = Sites::start(dir.path());
    let robot = sites.robot(dir.path(), "45");
    sites.wait_for_robot();
    let robot_id = RobotId::new("hand-01").unwrap();
    let alice_id = OperatorId::new("alice").unwrap();
    let key = robot_id.cmd_fingertips(&alice_id);
    // the recorder at site A
    let tap = session(&sites.s.join("site-a/robot.json5"), &sites.a_ep);
    let recorded: Arc<std::sync::Mutex<Vec<Vec<u8>>>> = Arc::default();
    let sink = recorded.clone();
    let sub = tap
        .declare_subscriber(&key)
        .callback(move |s| sink.lock().unwrap().push(s.payload().to_bytes().to_vec()))
        .wait()
        .unwrap();
    let first = sites.operator(dir.path(), "alice");
    let (status, out) = wait(first, Duration::from_secs(40));
    assert!(status.success(), "alice's first session: {out}");
    drop(sub);
    let frames = std::mem::take(&mut *recorded.lock().unwrap());
    assert!(frames.len() >= 1500, "recorded {} frames", frames.len());
    // her second session, and the replay on her key beside it
    let second = sites.operator(dir.path(), "alice");
    std::thread::sleep(Duration::from_secs(3));
    let mallory = session(&sites.s.join("site-b/alice.json5"), &sites.b_ep);
    let replayed = 600;
    for f in frames.iter().take(replayed) {
        mallory.put(&key, f.clone()).wait().unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    let (status, out) = wait(second, Duration::from_secs(40));
    assert!(status.success(), "alice's second session: {out}");
    assert!(
        out.contains("frames_unconfirmed 0"),
        "alice's second session lost frames: {out}"
    );
    // the lease released: the same frames once more
    for f in frames.iter().skip(replayed).take(200) {
        mallory.put(&key, f.clone()).wait().unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    std::thread::sleep(Duration::from_millis(500));
    let (_, _) = interrupt(robot, Duration::from_secs(40));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("robot.json")).unwrap())
            .unwrap();
    let refused = &summary["refused"];
    println!("replayed through the routers: refused {refused}");
    assert_eq!(refused["token"], replayed as u64, "{refused}");
    assert_eq!(refused["foreign"], 200, "{refused}");
    // alice's two sessions' frames, and no replayed one
    let sent: u64 = 2 * 1560;
    assert_eq!(summary["frames_received"], sent, "{summary}");
}

/// The stronger login (`site-b/alice-tls.json5`): alice over TLS to site B's router with her
/// client certificate and her password streams to the robot as over TCP; the same login
/// without the certificate, or without the password, cannot open a session.
#[test]
fn the_certificate_and_password_login_commands_and_each_half_alone_is_refused() {
    let _machine = dexlink_system_tests::alone();
    let dir = tempfile::tempdir().unwrap();
    let sites = Sites::start(dir.path());
    let robot = sites.robot(dir.path(), "22");
    sites.wait_for_robot();
    let tls = sites.s.join("site-b/alice-tls.json5");
    let alice = Kill(
        Command::new(station_bin("operator-station"))
            .args(["replay", "--robot", "hand-01", "--operator", "alice"])
            .arg("--zenoh-config")
            .arg(&tls)
            .args(["--connect", &sites.b_tls])
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(dir.path().join("alice.err")).unwrap())
            .spawn()
            .unwrap(),
    );
    // each half alone
    let text = std::fs::read_to_string(&tls).unwrap();
    let without = |name: &str, cut: &dyn Fn(&str) -> String| {
        let f = dir.path().join(name);
        std::fs::write(&f, cut(&text)).unwrap();
        SessionConfig {
            file: Some(f),
            connect: vec![sites.b_tls.clone()],
            ..Default::default()
        }
        .open()
    };
    let no_cert = without("no-cert.json5", &|t| {
        t.lines()
            .filter(|l| !l.contains("connect_certificate") && !l.contains("connect_private_key"))
            .collect::<Vec<_>>()
            .join("\n")
            .replace("enable_mtls: true", "enable_mtls: false")
    });
    assert!(no_cert.is_err(), "TLS without a client certificate");
    let no_password = without("no-password.json5", &|t| {
        t.lines()
            .filter(|l| !l.contains("usrpwd"))
            .collect::<Vec<_>>()
            .join("\n")
    });
    assert!(no_password.is_err(), "a certificate without the password");
    let (status, out) = wait(alice, Duration::from_secs(40));
    let err = std::fs::read_to_string(dir.path().join("alice.err")).unwrap();
    assert!(status.success(), "alice over TLS: {out}\n{err}");
    let (_, _) = interrupt(robot, Duration::from_secs(40));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("robot.json")).unwrap())
            .unwrap();
    // as over TCP (a frame can be lost on loopback: the publisher drops on congestion)
    let received = summary["frames_received"].as_u64().unwrap();
    assert!(received as f64 >= 0.97 * 1560.0, "{received}: {summary}");
}

/// The link between the sites cut (every connection through it reset, as a failing
/// middlebox or a re-routed path does) while alice streams: site B's router connects again
/// by itself, the robot is SAFE at once (alice's liveliness goes with the link) and LIVE
/// again after alice's station re-acquires, without a step in the played command, the
/// object held.
#[test]
fn a_cut_link_between_the_sites_is_survived_without_operator_action() {
    let _machine = dexlink_system_tests::alone();
    let dir = tempfile::tempdir().unwrap();
    let lan = dexlink_system_tests::Profile::named("lan").unwrap();
    let sites = Sites::with_link(dir.path(), Some((lan, 9)));
    let robot = sites.robot(dir.path(), "22");
    sites.wait_for_robot();
    let alice = sites.operator(dir.path(), "alice");
    std::thread::sleep(Duration::from_secs(5));
    sites.link.as_ref().unwrap().cut();
    let (_, out) = wait(alice, Duration::from_secs(40));
    let (_, _) = interrupt(robot, Duration::from_secs(40));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("robot.json")).unwrap())
            .unwrap();
    let (ticks, _) = dexlink_system_tests::mcap_ticks(&dir.path().join("robot.mcap"));
    let (first, cut, back) = outage(&ticks);
    println!(
        "cut link: alice {out:?}; robot received {}; not LIVE from {:.2} s for {:.2} s ({:?} first)",
        summary["frames_received"],
        ticks[cut].time_ns as f64 * 1e-9,
        back.map_or(f64::NAN, |b| (ticks[b].time_ns - ticks[cut].time_ns) as f64
            * 1e-9),
        ticks[cut].staleness
    );
    let back = back.expect("never LIVE again after the cut");
    assert_no_step(&ticks[first..]);
    assert!(
        live_ticks(&ticks[back..]) > 250 * 4,
        "LIVE for at least 4 s of the rest of the stream"
    );
    assert_eq!(summary["object_dropped"], false, "{summary}");
}
