//! Multi-process system tests on localhost: robot station and operator station as separate
//! processes talking over Zenoh (explicit endpoints, multicast scouting off). Every wait is
//! bounded; every process is killed at the end.

use dexlink_common::record::TickRecord;
use dexlink_common::wire::Staleness;
use dexlink_system_tests::{Kill, finish, free_port, mcap_ticks, station_bin};
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn robot(port: u16, duration: f64, record: &Path) -> Kill {
    Kill(
        Command::new(station_bin("robot-station"))
            .args([
                "run",
                "--listen",
                &format!("tcp/127.0.0.1:{port}"),
                "--duration",
                &duration.to_string(),
                "--record",
            ])
            .arg(record)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    )
}

fn operator(port: u16, id: &str) -> Kill {
    operator_with(port, id, &[])
}

fn operator_with(port: u16, id: &str, extra: &[&str]) -> Kill {
    Kill(
        Command::new(station_bin("operator-station"))
            .args([
                "replay",
                "--connect",
                &format!("tcp/127.0.0.1:{port}"),
                "--operator",
                id,
            ])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    )
}

fn t_s(v: &TickRecord) -> f64 {
    v.time_ns as f64 * 1e-9
}

#[test]
fn killed_operator_goes_safe_keeps_the_object_and_comes_back_without_steps() {
    let _machine = dexlink_system_tests::alone();
    let dir = tempfile::tempdir().unwrap();
    let mcap = dir.path().join("kill.mcap");
    let port = free_port();
    let r = robot(port, 17.0, &mcap);
    std::thread::sleep(Duration::from_millis(500));
    let mut a = operator(port, "alice");
    std::thread::sleep(Duration::from_secs(5));
    a.0.kill().unwrap(); // SIGKILL: no goodbye
    let _ = a.0.wait();
    std::thread::sleep(Duration::from_secs(6));
    let b = operator(port, "alice");
    let summary = finish(r, Duration::from_secs(40));
    drop(b);
    assert!(summary.contains("frames_received"), "{summary}");
    let (ticks, _) = mcap_ticks(&mcap);
    // the last frame before the kill: x_o_received stops changing
    let live_start = ticks
        .iter()
        .position(|t| t.staleness == Staleness::Live)
        .expect("went live");
    let mut last_change = live_start;
    for i in live_start + 1..ticks.len() {
        if ticks[i].x_o_received != ticks[i - 1].x_o_received {
            last_change = i;
        }
        if ticks[i].staleness == Staleness::Safe {
            break;
        }
    }
    let safe = (last_change..ticks.len())
        .find(|&i| ticks[i].staleness == Staleness::Safe)
        .expect("went SAFE");
    let dt_ms = (t_s(&ticks[safe]) - t_s(&ticks[last_change])) * 1e3;
    assert!(dt_ms <= 600.0, "SAFE {dt_ms} ms after the last frame");
    // the object is still held 5 s later
    let at = |i: usize| -> [f64; 3] { ticks[i].object_position_mm };
    let later = (safe..ticks.len())
        .find(|&i| t_s(&ticks[i]) >= t_s(&ticks[safe]) + 5.0)
        .expect("5 s of recording after SAFE");
    let (p0, p1) = (at(safe), at(later));
    let moved =
        ((p1[0] - p0[0]).powi(2) + (p1[1] - p0[1]).powi(2) + (p1[2] - p0[2]).powi(2)).sqrt();
    assert!(moved < 5.0, "object moved {moved} mm while SAFE");
    assert!(
        ticks[safe..later]
            .iter()
            .all(|t| t.staleness == Staleness::Safe),
        "stays SAFE until re-armed"
    );
    // the operator comes back (new epoch): LIVE again, with no fingertip step above 1 mm/tick
    let back = (later..ticks.len())
        .find(|&i| ticks[i].staleness == Staleness::Live)
        .expect("LIVE again after the operator came back");
    let fed = |i: usize| -> &[[f64; 3]] { ticks[i].x_o_played.as_slice() };
    for i in back.saturating_sub(5)..ticks.len() {
        if i == 0 {
            continue;
        }
        let (a, b) = (fed(i - 1), fed(i));
        for f in 0..3 {
            let step = ((a[f][0] - b[f][0]).powi(2)
                + (a[f][1] - b[f][1]).powi(2)
                + (a[f][2] - b[f][2]).powi(2))
            .sqrt();
            assert!(step <= 1.0, "fingertip {f} stepped {step} mm at tick {i}");
        }
    }
}

#[test]
fn second_operator_and_malformed_frames_are_rejected_and_counted() {
    let _machine = dexlink_system_tests::alone();
    use zenoh::Wait;
    let dir = tempfile::tempdir().unwrap();
    let mcap = dir.path().join("lease.mcap");
    let port = free_port();
    let r = robot(port, 7.0, &mcap);
    std::thread::sleep(Duration::from_millis(500));
    let a = operator(port, "alice");
    std::thread::sleep(Duration::from_secs(1));
    // bob asks for the lease: refused (asked again for 3 s: a lease held only a moment does
    // not keep him out), his station says why and stops
    let refused = Command::new(station_bin("operator-station"))
        .args([
            "replay",
            "--connect",
            &format!("tcp/127.0.0.1:{port}"),
            "--operator",
            "bob",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // bob sends anyway, without a lease: every frame refused and counted
    let b = operator_with(port, "bob", &["--no-lease"]);
    // garbage, a foreign protocol version, and a truncated frame, straight onto the key
    let s = dexlink_link::SessionConfig::endpoints(vec![], vec![format!("tcp/127.0.0.1:{port}")])
        .open()
        .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let key = dexlink_common::RobotId::new("hand-01")
        .unwrap()
        .cmd_fingertips(&dexlink_common::OperatorId::new("bob").unwrap());
    for i in 0..60u8 {
        let payload: Vec<u8> = match i % 3 {
            0 => vec![0xFF; 17],
            1 => vec![7, 0, 1, 2, 3],
            _ => vec![1],
        };
        s.put(&key, payload).wait().unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    let refused = refused.wait_with_output().unwrap();
    assert!(!refused.status.success());
    assert!(
        String::from_utf8_lossy(&refused.stderr).contains("held by alice"),
        "{}",
        String::from_utf8_lossy(&refused.stderr)
    );
    let out = finish(r, Duration::from_secs(30));
    drop(a);
    drop(b);
    let summary: serde_json::Value = serde_json::from_str(&out).unwrap();
    let rejected = summary["frames_rejected"].as_u64().unwrap();
    let received = summary["frames_received"].as_u64().unwrap();
    // bob sent for ~3 s at 100 Hz: all of it refused, plus the 60 bad payloads
    assert!(rejected >= 60 + 200, "rejected {rejected}");
    assert!(
        (300..=700).contains(&received),
        "alice's frames only: {received}"
    );
    // clock sync with the lease holder ran once a second: on one machine the operator's
    // clock is the robot's, so the offset is ~0 and the round trip sub-millisecond-ish
    let clock = &summary["clock"];
    assert!(clock["exchanges"].as_u64().unwrap() >= 4, "{clock}");
    let est = &clock["estimate"];
    assert!(est["offset_us"].as_f64().unwrap().abs() < 2000.0, "{clock}");
    assert!(est["min_delay_us"].as_f64().unwrap() < 20_000.0, "{clock}");
}

#[test]
fn monitors_see_the_robots_live_state() {
    let _machine = dexlink_system_tests::alone();
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let r = robot(port, 6.0, &dir.path().join("mon.mcap"));
    std::thread::sleep(Duration::from_millis(500));
    let a = operator(port, "alice");
    // two independent monitors
    let cfg = || {
        dexlink_link::SessionConfig::endpoints(vec![], vec![format!("tcp/127.0.0.1:{port}")])
            .open()
            .unwrap()
    };
    let s1 = cfg();
    let s2 = cfg();
    let v1: dexlink_operator_station::monitor::Views = Default::default();
    let v2: dexlink_operator_station::monitor::Views = Default::default();
    let _m1 = dexlink_operator_station::monitor::watch(&s1, v1.clone(), None).unwrap();
    let _m2 = dexlink_operator_station::monitor::watch(&s2, v2.clone(), None).unwrap();
    let deadline = Instant::now() + Duration::from_secs(5);
    let mut saw_live = false;
    while Instant::now() < deadline && !saw_live {
        std::thread::sleep(Duration::from_millis(100));
        let v = v1.lock().unwrap();
        if let Some(view) = v.get("hand-01") {
            saw_live = view
                .status
                .as_ref()
                .is_some_and(|s| s.staleness == dexlink_common::wire::Staleness::Live)
                && view.contact.as_ref().is_some_and(|c| c.fingers.len() == 3);
        }
    }
    assert!(
        saw_live,
        "monitor 1 never saw hand-01 LIVE with three fingers"
    );
    // the status carries live figures, not placeholders: after a second of frames the
    // latency percentiles and the loop timing are filled in
    let deadline = Instant::now() + Duration::from_secs(3);
    let mut filled = false;
    while Instant::now() < deadline && !filled {
        std::thread::sleep(Duration::from_millis(100));
        let v = v1.lock().unwrap();
        filled = v
            .get("hand-01")
            .and_then(|view| view.status.as_ref())
            .is_some_and(|s| {
                s.latency_p50_us > 0.0
                    && s.latency_p99_us >= s.latency_p50_us
                    && s.loop_period_error_p99_us > 0.0
                    && s.frames_received > 0
            });
    }
    assert!(filled, "status latency and loop figures stay zero");
    let text = dexlink_operator_station::monitor::render(&v2.lock().unwrap());
    assert!(
        text.contains("hand-01") && text.contains("th") && text.contains("mi"),
        "{text}"
    );
    drop(a);
    drop(r);
}

/// The operator's calibration file is applied to every frame it sends and recorded, as
/// written, in the robot's MCAP on `/dexlink/session`.
#[test]
fn operator_calibration_is_applied_and_recorded() {
    let _machine = dexlink_system_tests::alone();
    let dir = tempfile::tempdir().unwrap();
    let mcap_path = dir.path().join("cal.mcap");
    let cal = dir.path().join("alice.toml");
    let text = "# alice, measured 2026-12-14\nversion = 1\noperator = \"alice\"\nscale = 1.0\n[offset_mm]\nindex = [0.0, 0.0, 3.0]\n";
    std::fs::write(&cal, text).unwrap();
    let port = free_port();
    let r = robot(port, 4.0, &mcap_path);
    std::thread::sleep(Duration::from_millis(500));
    let a = operator_with(port, "alice", &["--calibration", cal.to_str().unwrap()]);
    let _ = finish(r, Duration::from_secs(30));
    drop(a);
    let bytes = std::fs::read(&mcap_path).unwrap();
    let mut notes = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic == "/dexlink/session" {
            notes.push(serde_json::from_slice::<serde_json::Value>(&m.data).unwrap());
        }
    }
    assert_eq!(notes.len(), 1, "{notes:?}");
    assert_eq!(notes[0]["operator"], "alice");
    assert_eq!(notes[0]["kind"], "calibration");
    assert_eq!(notes[0]["text"], text);
    // every index position the robot received is a recorded one moved 3 mm up
    let rec = dexlink_operator_station::source::CsvReplay::parse(
        dexlink_operator_station::BUNDLED_RECORDING,
    )
    .unwrap();
    let mut src = rec.clone();
    let mut index = Vec::new();
    use dexlink_operator_station::source::GloveSource;
    while let Some(f) = src.next_frame() {
        index.push(f.pos[1]);
    }
    let (ticks, _) = mcap_ticks(&mcap_path);
    let mut checked = 0;
    for t in &ticks {
        let x = t.x_o_received.as_slice()[1];
        if x == [0.0, 0.0, 0.0] {
            continue; // nothing received yet
        }
        let p = dexlink_common::Vec3::new(x[0], x[1], x[2] - 3.0);
        let nearest = index
            .iter()
            .map(|q| (q - p).norm())
            .fold(f64::INFINITY, f64::min);
        // to the record's precision (f32: 7 significant digits, under 1e-5 mm here)
        assert!(
            nearest < 1e-5,
            "index at {x:?} is no recorded position + 3 mm"
        );
        checked += 1;
    }
    assert!(checked > 200, "only {checked} ticks with frames");
}

/// The robot station dies under alice's stream and a new one starts on the same port: her
/// station sees the lease free in the new robot's status and re-acquires it (the new robot
/// plays the rest of her stream), says so, and exits non-zero because the robot did not
/// play the part of her stream sent while it was gone.
#[test]
fn the_operator_re_acquires_after_a_robot_restart_and_reports_the_gap() {
    let _machine = dexlink_system_tests::alone();
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let mut r1 = robot(port, 30.0, &dir.path().join("r1.mcap"));
    std::thread::sleep(Duration::from_millis(500));
    let err = dir.path().join("alice.err");
    let a = Kill(
        Command::new(station_bin("operator-station"))
            .args(["replay", "--connect", &format!("tcp/127.0.0.1:{port}")])
            .args(["--operator", "alice"])
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(&err).unwrap())
            .spawn()
            .unwrap(),
    );
    std::thread::sleep(Duration::from_secs(4));
    r1.0.kill().unwrap();
    let _ = r1.0.wait();
    std::thread::sleep(Duration::from_secs(1));
    let r2 = robot(port, 14.0, &dir.path().join("r2.mcap"));
    let start = Instant::now();
    let mut a = a;
    let status = loop {
        if let Some(s) = a.0.try_wait().unwrap() {
            break s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "alice did not finish"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut out = String::new();
    std::io::Read::read_to_string(&mut a.0.stdout.take().unwrap(), &mut out).unwrap();
    let stderr = std::fs::read_to_string(&err).unwrap();
    let summary: serde_json::Value =
        serde_json::from_str(&finish(r2, Duration::from_secs(30))).unwrap();
    let received = summary["frames_received"].as_u64().unwrap();
    assert!(stderr.contains("re-acquired"), "{stderr}");
    assert!(!status.success(), "the gap is an error: {out}\n{stderr}");
    assert!(stderr.contains("did not play this stream"), "{stderr}");
    let reacquired: u64 = out
        .split_whitespace()
        .skip_while(|w| *w != "lease_reacquired")
        .nth(1)
        .and_then(|v| v.parse().ok())
        .unwrap();
    assert!(reacquired >= 1, "{out}");
    assert!(
        received > 500,
        "the new robot plays the rest of the stream: {received}"
    );
}
