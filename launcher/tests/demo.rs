//! The one-command demo, end to end: `dexlink demo` starts the real robot station and the
//! real operator station as two processes over Zenoh on loopback, and both its summary and
//! its MCAP recording must say the run went as designed. Bounded waits; processes killed at
//! the end.

use dexlink_common::wire::Staleness;
use dexlink_system_tests::{Kill, finish, mcap_ticks, station_bin};
use std::process::{Command, Stdio};
use std::time::Duration;

const EXE: &str = env!("CARGO_BIN_EXE_dexlink");

#[test]
fn demo_runs_end_to_end_and_records_a_readable_mcap() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("demo.json");
    let mcap = dir.path().join("demo.mcap");
    let k = Kill(
        Command::new(EXE)
            .arg("demo")
            .arg("--bin-dir")
            .arg(station_bin("robot-station").parent().unwrap())
            .arg("--json")
            .arg(&json)
            .arg("--record")
            .arg(&mcap)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let out = finish(k, Duration::from_secs(90));
    assert!(out.contains("dexlink demo"), "{out}");
    let s: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    for key in [
        "frames_sent",
        "frames_received",
        "xo_penetration_max_mm",
        "xg_penetration_min_mm",
        "xg_penetration_max_mm",
        "latency_p50_us",
        "latency_p99_us",
        "staleness_events",
        "dropped_records",
        "mcap_path",
    ] {
        assert!(s.get(key).is_some(), "summary lacks {key}");
    }
    let sent = s["frames_sent"].as_u64().unwrap();
    assert!(sent > 1500);
    assert_eq!(
        s["frames_received"].as_u64().unwrap(),
        sent,
        "loopback must not lose frames: {s}"
    );
    assert_eq!(s["dropped_records"].as_u64().unwrap(), 0);
    assert_eq!(s["object_dropped"].as_bool(), Some(false));
    assert!(
        s["xo_penetration_max_mm"].as_f64().unwrap() > 5.0,
        "the operator pushes into the object"
    );
    let (ticks, schemas) = mcap_ticks(&mcap);
    assert!(
        schemas.contains(&"dexlink.Tick".to_string())
            && schemas.contains(&"foxglove.SceneUpdate".to_string())
            && schemas.contains(&"foxglove.Log".to_string()),
        "{schemas:?}"
    );
    assert_eq!(ticks.len() as u64, s["records_written"].as_u64().unwrap());
    assert!(ticks.iter().any(|t| t.staleness == Staleness::Live));
}
