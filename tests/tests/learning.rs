//! Section III-C's chain on a small scale, as a user runs it (`lab learn all`), with what it
//! writes checked by readers nobody here wrote: the demonstrations by the official MCAP
//! readers against their schemas, the policy by the official safetensors reader and a
//! numpy forward pass. The full-size run (30 demonstrations, 5 runs each) is the command
//! `cargo run --release --bin lab -- learn all`, in the lab's findings.

use dexlink_learn::features::FRAME_LEN;
use dexlink_learn::policy::Policy;
use dexlink_system_tests::{lab_json, python_check};
use std::ffi::OsStr;
use std::time::Duration;

#[test]
fn the_learning_chain_runs_from_one_command_and_its_files_open_in_foreign_readers() {
    let dir = tempfile::tempdir().unwrap();
    let work = dir.path().join("learn");
    let mut args: Vec<&OsStr> = [
        "learn", "all", "--demos", "6", "--steps", "300", "--runs", "1",
    ]
    .map(OsStr::new)
    .to_vec();
    args.extend([OsStr::new("--dir"), work.as_os_str()]);
    let v = lab_json(&args, Duration::from_secs(300));
    for c in ["C1", "C2", "C3"] {
        let s = &v[c];
        assert_eq!(s["runs"], 1, "{c}: {s}");
        assert!(s["successes"].as_u64().unwrap() <= 1, "{c}: {s}");
        // a pose held 0.5 s was first reached
        assert!(
            s["successes_without_hold"].as_u64() >= s["successes"].as_u64(),
            "{s}"
        );
        assert!(s["penetration_mean_mm"].is_number(), "{c}: {s}");
        // null when no run succeeded (the paper plots sliding for successes only)
        assert!(s["sliding_mean_mm"].is_number() || s["sliding_mean_mm"].is_null());
        let run = &s["runs_detail"][0];
        assert_eq!(run["seed"], 3001, "the held-out block: {run}");
    }
    for k in [
        "ci_penetration_c2_c3_mm",
        "ci_penetration_c2_c1_mm",
        "ci_sliding_c2_c3_mm",
    ] {
        assert_eq!(v[k].as_array().map(Vec::len), Some(2), "{k}: {}", v[k]);
    }
    // one run each: the penetration interval is over that run's time steps
    let ci = &v["ci_penetration_c2_c1_mm"];
    assert!(ci[0].as_f64().unwrap() <= ci[1].as_f64().unwrap(), "{ci}");
    let goal = v["goal"]["threshold_deg"].as_f64().unwrap();
    assert!(goal > 0.0 && goal < 30.0, "threshold {goal}");
    assert_eq!(v["goal"]["demo_end_deg"].as_array().unwrap().len(), 6);
    for f in [
        "penetration.svg",
        "penetration.png",
        "sliding.svg",
        "sliding.png",
    ] {
        assert!(work.join(f).exists(), "{f} not drawn");
    }

    // the demonstrations: the robot station's recording, every message against its schema
    let demos: Vec<_> = std::fs::read_dir(work.join("demos"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    assert_eq!(demos.len(), 6);
    let c = python_check("check_recording.py", &[demos[0].as_os_str()]);
    let ticks = c["topics"]["/dexlink/tick"]["messages"].as_u64().unwrap();
    let d = dexlink_learn::dataset::read_demo(&demos[0]).unwrap();
    assert_eq!(d.records.len() as u64, ticks, "every tick read back");
    // the fingertip sensors are in the record, and they felt the grasp
    let felt = d
        .records
        .iter()
        .filter(|r| r.ft_force.as_slice()[0].iter().map(|f| f * f).sum::<f64>() > 1.0)
        .count();
    assert!(
        felt > ticks as usize / 2,
        "thumb sensor felt the grasp in {felt} of {ticks}"
    );

    // the policy: the official reader, a numpy forward pass equal to dexlink's own
    let pf = work.join("models/policy-x_g.safetensors");
    let p = Policy::load(&pf).unwrap();
    let d = p.input_len();
    assert_eq!(d, p.lags.len() * FRAME_LEN + usize::from(p.clock));
    let mut rng = dexlink_common::rng::Rng::new(9);
    let inputs: Vec<Vec<f32>> = (0..4)
        .map(|k| {
            (0..d)
                .map(|i| p.x_norm.mean[i] + p.x_norm.std[i] * (rng.normal() as f32) * (k as f32))
                .collect()
        })
        .collect();
    let outputs: Vec<Vec<f32>> = inputs.iter().map(|x| p.act(x).unwrap().to_vec()).collect();
    let cases = dir.path().join("cases.json");
    std::fs::write(
        &cases,
        serde_json::json!({"inputs": inputs, "outputs": outputs}).to_string(),
    )
    .unwrap();
    let r = python_check("check_policy.py", &[pf.as_os_str(), OsStr::new(&cases)]);
    assert_eq!(r["cases"], 4, "{r}");
    assert_eq!(r["layers"].as_array().unwrap().len(), p.layers.len(), "{r}");
}
