//! The recording and the live view, checked with readers and clients nobody here wrote
//! (`tests/python`: the official MCAP readers, Foxglove's official protobuf schemas,
//! `jsonschema`, `websockets`). Real processes on loopback; every wait is bounded.

use dexlink_system_tests::{Kill, free_port, python, python_check, station_bin, wait};
use std::ffi::OsStr;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Every channel the recorder writes.
const TOPICS: [&str; 8] = [
    "/dexlink/tick",
    "/dexlink/scene",
    "/dexlink/tf",
    "/dexlink/joints",
    "/dexlink/log",
    "/dexlink/status",
    "/dexlink/session",
    "/dexlink/frames",
];

fn robot(port: u16, extra: &[&str]) -> Kill {
    Kill(
        Command::new(station_bin("robot-station"))
            .args(["run", "--listen", &format!("tcp/127.0.0.1:{port}")])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    )
}

fn operator(port: u16) -> Kill {
    Kill(
        Command::new(station_bin("operator-station"))
            .args(["replay", "--connect", &format!("tcp/127.0.0.1:{port}")])
            .args(["--operator", "alice"])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    )
}

fn wall_ns() -> u64 {
    dexlink_link::wall_ns()
}

fn check(file: &Path, extra: &[&str]) -> serde_json::Value {
    let mut args: Vec<&OsStr> = vec![file.as_os_str()];
    args.extend(extra.iter().map(OsStr::new));
    python_check("check_recording.py", &args)
}

#[test]
fn the_demos_recording_opens_in_the_official_readers_with_every_channel_checked() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("demo.mcap");
    let bins = station_bin("robot-station");
    let demo = Kill(
        Command::new(station_bin("dexlink"))
            .arg("demo")
            .arg("--record")
            .arg(&file)
            .arg("--bin-dir")
            .arg(bins.parent().unwrap())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let (st, _) = wait(demo, Duration::from_secs(90));
    assert!(st.success(), "the demo failed: {st}");
    // every message of every channel against its schema, by the official readers
    let c = check(&file, &[]);
    assert_eq!(c["summary"], true, "{c}");
    assert_eq!(c["compression"], serde_json::json!(["zstd"]), "{c}");
    for t in TOPICS {
        assert!(
            c["topics"][t]["messages"].as_u64().unwrap_or(0) >= 1,
            "{t} empty: {c}"
        );
    }
    let span = c["span_s"].as_f64().unwrap();
    // one time base: the whole file spans the demo (two bases spanned 56 years)
    assert!(span > 10.0 && span < 60.0, "span {span} s: {c}");
    let ticks = &c["topics"]["/dexlink/tick"];
    let tick_s =
        (ticks["last_ns"].as_u64().unwrap() - ticks["first_ns"].as_u64().unwrap()) as f64 * 1e-9;
    let rate = (ticks["messages"].as_u64().unwrap() - 1) as f64 / tick_s;
    assert!((rate - 250.0).abs() < 5.0, "ticks at {rate} Hz");
    let bytes = c["bytes"].as_u64().unwrap();
    println!(
        "demo recording: {bytes} bytes over {span:.1} s: {:.2} MB per minute",
        bytes as f64 / span * 60.0 / 1e6
    );
    assert!(
        bytes <= 4_000_000,
        "the demo's recording is {bytes} bytes (goal: at most 4 MB)"
    );
    // the learning's dataset reader takes this file as it takes the lab's: every tick read,
    // the ones before the operator came (HOLD) flagged and left out of the pairs
    let demo = dexlink_learn::dataset::read_demo(&file).unwrap();
    assert_eq!(
        demo.records.len() as u64,
        ticks["messages"].as_u64().unwrap()
    );
    let spec = dexlink_learn::dataset::InputSpec {
        lags: vec![0, 25],
        from_s: 0.0,
        clock: false,
    };
    let hand = dexlink_common::HandModel::default_hand();
    let (pairs, counts) = dexlink_learn::dataset::build(
        std::slice::from_ref(&demo),
        &[0],
        &spec,
        dexlink_learn::features::ActionSource::Constrained,
        &hand,
    )
    .unwrap();
    assert!(counts.hold_or_safe > 0 && pairs.len() > 1000, "{counts:?}");
    assert_eq!(
        counts.pairs + counts.hold_or_safe + counts.not_finite,
        demo.records.len(),
        "{counts:?}"
    );
}

/// `dexlink demo --settings FILE`, FILE naming only the bundled five-finger hand: the demo
/// picks the scripted operator on that hand (five stream fingers), the station plays every
/// frame and keeps the object, and the official readers find five fingers in the ticks,
/// fifteen joints and five fingertip frames.
#[test]
fn the_five_finger_demo_records_five_fingers() {
    let _machine = dexlink_system_tests::alone();
    let dir = tempfile::tempdir().unwrap();
    let hand = Path::new(env!("CARGO_MANIFEST_DIR")).join("../common/assets/five_finger_hand.toml");
    let settings = dir.path().join("station.toml");
    std::fs::write(
        &settings,
        format!("[hand]\nfile = {:?}\n", hand.to_str().unwrap()),
    )
    .unwrap();
    let (file, json) = (dir.path().join("five.mcap"), dir.path().join("five.json"));
    let bins = station_bin("robot-station");
    let demo = Kill(
        Command::new(station_bin("dexlink"))
            .arg("demo")
            .arg("--settings")
            .arg(&settings)
            .arg("--record")
            .arg(&file)
            .arg("--json")
            .arg(&json)
            .arg("--bin-dir")
            .arg(bins.parent().unwrap())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let (st, out) = wait(demo, Duration::from_secs(90));
    assert!(st.success(), "the demo failed: {st}\n{out}");
    assert!(out.contains("scripted Fig. 5 sequence, 5 fingers"), "{out}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(v["frames_sent"].as_u64().unwrap() > 1000, "{v}");
    assert_eq!(v["frames_sent"], v["frames_received"], "{v}");
    assert_eq!(v["frames_rejected"], 0, "{v}");
    assert_eq!(v["object_dropped"], false, "{v}");
    let c = check(&file, &[]);
    assert_eq!(c["summary"], true, "{c}");
    assert_eq!(c["tick_fingers"], 5, "{c}");
    assert_eq!(c["joint_names"].as_array().unwrap().len(), 15, "{c}");
    for tip in ["thumb", "index", "middle", "ring", "little"] {
        let frame = format!("{tip}_tip");
        assert!(
            c["tf_frames"]
                .as_array()
                .unwrap()
                .iter()
                .any(|f| f == &frame[..]),
            "{frame}: {c}"
        );
    }
}

#[test]
fn a_killed_station_leaves_a_file_every_reader_opens_and_recover_makes_it_whole() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("killed.mcap");
    let port = free_port();
    let mut r = robot(
        port,
        &["--duration", "30", "--record", file.to_str().unwrap()],
    );
    let a = operator(port);
    std::thread::sleep(Duration::from_secs(6));
    let killed_at = wall_ns();
    r.0.kill().unwrap(); // SIGKILL: no chance to finish the file
    let _ = r.0.wait();
    drop(a);
    // the streaming reader reads every record to the end without an error
    let s = check(&file, &["--streaming"]);
    let last = s["topics"]["/dexlink/tick"]["last_ns"].as_u64().unwrap();
    let lost_s = (killed_at as f64 - last as f64) * 1e-9;
    println!("kill -9: the last {lost_s:.3} s of ticks lost ({s})");
    assert!(
        lost_s < 1.2,
        "{lost_s} s lost (at most the last second's chunk)"
    );
    let streamed: u64 = TOPICS
        .iter()
        .map(|t| s["topics"][t]["messages"].as_u64().unwrap_or(0))
        .sum();
    // recover: a complete, indexed file with every message the killed one had
    let out = dir.path().join("recovered.mcap");
    let rec = Command::new(station_bin("robot-station"))
        .arg("recover")
        .arg(&file)
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        rec.status.success(),
        "{}",
        String::from_utf8_lossy(&rec.stderr)
    );
    let said: serde_json::Value = serde_json::from_slice(&rec.stdout).unwrap();
    assert_eq!(said["messages"].as_u64(), Some(streamed), "{said}");
    let c = check(&out, &[]);
    assert_eq!(c["summary"], true);
    let indexed: u64 = TOPICS
        .iter()
        .map(|t| c["topics"][t]["messages"].as_u64().unwrap_or(0))
        .sum();
    assert_eq!(indexed, streamed, "{c}");
    // recover refuses what is not an MCAP, with one line
    let junk = dir.path().join("junk.mcap");
    std::fs::write(&junk, b"not an mcap").unwrap();
    let bad = Command::new(station_bin("robot-station"))
        .arg("recover")
        .arg(&junk)
        .arg(dir.path().join("x.mcap"))
        .env("RUST_BACKTRACE", "0")
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("not an MCAP file"));
}

#[test]
fn sigint_and_sigterm_finish_the_recording() {
    let dir = tempfile::tempdir().unwrap();
    for sig in ["INT", "TERM"] {
        let file = dir.path().join(format!("{sig}.mcap"));
        let port = free_port();
        let r = robot(port, &["--record", file.to_str().unwrap()]);
        std::thread::sleep(Duration::from_secs(3));
        let st = Command::new("kill")
            .arg(format!("-{sig}"))
            .arg(r.0.id().to_string())
            .status()
            .unwrap();
        assert!(st.success());
        let (st, summary) = wait(r, Duration::from_secs(15));
        assert!(st.success(), "SIG{sig}: {st}");
        assert!(
            summary.contains("records_written"),
            "SIG{sig}: the summary: {summary}"
        );
        let c = check(&file, &[]);
        assert_eq!(c["summary"], true, "SIG{sig}: {c}");
        assert!(c["topics"]["/dexlink/tick"]["messages"].as_u64().unwrap() > 250);
    }
}

#[test]
fn the_live_view_serves_every_channel_at_its_rate_to_a_foreign_client() {
    // the Python environment first: made on a fresh machine, it takes longer than the run
    let _ = python();
    let port = free_port();
    let ws = free_port();
    let addr = format!("127.0.0.1:{ws}");
    let r = robot(port, &["--duration", "14", "--foxglove", &addr]);
    let start = Instant::now();
    let a = operator(port);
    std::thread::sleep(Duration::from_secs(2));
    let v = python_check("live_view.py", &[OsStr::new(&addr), OsStr::new("5")]);
    println!("live view: {v}");
    drop(a);
    for (t, hz) in [
        ("/dexlink/tick", 250.0),
        ("/dexlink/scene", 25.0),
        ("/dexlink/tf", 50.0),
    ] {
        let got = v[t]["rate_hz"].as_f64().unwrap_or(0.0);
        assert!((got - hz).abs() < 0.04 * hz, "{t}: {got} Hz, not {hz}: {v}");
    }
    assert!(
        v["/dexlink/status"]["rate_hz"].as_f64().unwrap_or(0.0) > 8.0,
        "{v}"
    );
    assert!(
        v["/dexlink/frames"]["messages"].as_u64().unwrap_or(0) > 200,
        "{v}"
    );
    let (st, summary) = wait(r, Duration::from_secs(30));
    assert!(st.success(), "{st}");
    let s: serde_json::Value = serde_json::from_str(&summary).unwrap();
    println!(
        "loop with a viewer, {:.0} s: period error p99 {} us, missed deadlines {}",
        start.elapsed().as_secs_f64(),
        s["loop_period_error_p99_us"],
        s["missed_deadlines"]
    );
    // the live view has no authentication: beyond loopback only when asked for
    let out = Command::new(station_bin("robot-station"))
        .args(["run", "--duration", "1", "--foxglove", "0.0.0.0:8765"])
        .env("RUST_BACKTRACE", "0")
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("loopback only"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A monitor across the network serves what it sees of a robot: the hand's scene and
/// frames from the contact state (about 83 Hz), the status (10 Hz), the log.
#[test]
fn a_monitor_serves_the_robots_live_state_to_a_foreign_client() {
    // the Python environment first: made on a fresh machine, it takes longer than the run
    let _ = python();
    let port = free_port();
    let ws = free_port();
    let addr = format!("127.0.0.1:{ws}");
    let r = robot(port, &["--duration", "14"]);
    let a = operator(port);
    let m = Kill(
        Command::new(station_bin("operator-station"))
            .args(["monitor", "--connect", &format!("tcp/127.0.0.1:{port}")])
            .args([
                "--duration",
                "12",
                "--refresh-ms",
                "1000",
                "--foxglove",
                &addr,
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    std::thread::sleep(Duration::from_secs(2));
    let v = python_check(
        "live_view.py",
        &[
            OsStr::new(&addr),
            OsStr::new("5"),
            OsStr::new("--monitor"),
            OsStr::new("hand-01"),
        ],
    );
    println!("monitor's live view: {v}");
    drop((a, m));
    let rate = |t: &str| {
        v[format!("/dexlink/hand-01/{t}")]["rate_hz"]
            .as_f64()
            .unwrap_or(0.0)
    };
    // contact state every third tick: 83 Hz; the status at 10 Hz
    for t in ["scene", "tf"] {
        assert!(
            (rate(t) - 250.0 / 3.0).abs() < 8.0,
            "{t}: {} Hz: {v}",
            rate(t)
        );
    }
    assert!((rate("status") - 10.0).abs() < 1.5, "{v}");
    drop(r);
    // beyond loopback only when asked for
    let out = Command::new(station_bin("operator-station"))
        .args(["monitor", "--duration", "1", "--foxglove", "0.0.0.0:8765"])
        .env("RUST_BACKTRACE", "0")
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("loopback only"));
}
