//! The lab's issue-22 commands as a user runs them, small: `lab family` (its table's JSON,
//! the objects it writes, one of them run by `lab experiment --object FILE`), `lab additions`
//! (one row per addition), and the paper's layout (`--palm up` on the tilted screwdriver)
//! meeting section III-C's end angle. The full-size runs are the commands in the lab's
//! findings.

use dexlink_sim::ObjectSpec;
use dexlink_system_tests::lab_json;
use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::time::Duration;

fn lab(args: &[&str], extra: &[&Path]) -> serde_json::Value {
    let all: Vec<&OsStr> = args
        .iter()
        .map(OsStr::new)
        .chain(extra.iter().map(|p| p.as_os_str()))
        .collect();
    lab_json(&all, Duration::from_secs(300))
}

fn repo(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(path)
}

#[test]
fn the_object_family_is_tabled_per_shape_and_its_objects_run_on_their_own() {
    let objects = tempfile::tempdir().unwrap();
    let v = lab(
        &[
            "family",
            "--per-kind",
            "1",
            "--trials",
            "1",
            "--write-objects",
        ],
        &[objects.path()],
    );
    let kinds = v["kinds"].as_array().unwrap();
    assert_eq!(kinds.len(), 5, "{v}");
    let names: Vec<&str> = kinds.iter().map(|k| k["name"].as_str().unwrap()).collect();
    assert_eq!(
        names,
        [
            "cylinder",
            "capsule",
            "box, roll 0 deg",
            "box, roll 22.5 deg",
            "box, roll 45 deg"
        ]
    );
    for k in kinds {
        assert_eq!(k["trials"], 1, "{k}");
        let failed: u64 = k["failed_in"]
            .as_object()
            .unwrap()
            .values()
            .map(|c| c.as_u64().unwrap())
            .sum();
        // every trial is a success or a failure with its phase
        assert_eq!(k["successes"].as_u64().unwrap() + failed, 1, "{k}");
    }
    let members = v["members"].as_array().unwrap();
    assert_eq!(members.len(), 5);
    for m in members {
        let across = m["across_mm"].as_f64().unwrap();
        assert!((24.0..=36.0).contains(&across), "{m}");
        let f = m["failures"].as_array().unwrap();
        assert_eq!(m["successes"].as_u64().unwrap() + f.len() as u64, 1, "{m}");
        for f in f {
            assert!(!f["causes"].as_array().unwrap().is_empty(), "{f}");
        }
        // the object is written out as a description that loads
        let file = objects
            .path()
            .join(format!("{}.toml", m["name"].as_str().unwrap()));
        let spec = ObjectSpec::load(file.to_str().unwrap()).unwrap();
        assert_eq!(spec.name, m["name"].as_str().unwrap());
        assert!((spec.friction - m["friction"].as_f64().unwrap()).abs() < 1e-12);
    }
    // a user runs one of them as their own object
    let boxed = objects
        .path()
        .join(format!("{}.toml", members[4]["name"].as_str().unwrap()));
    let e = lab(
        &[
            "experiment",
            "--task",
            "in-grasp",
            "--trials",
            "1",
            "--object",
        ],
        &[&boxed],
    );
    assert_eq!(e["object"], members[4]["name"]);
    assert_eq!(e["method_trials"].as_array().unwrap().len(), 1);
}

#[test]
fn each_addition_has_a_row_with_both_settings_on_the_same_trials() {
    let v = lab(&["additions", "--task", "in-grasp", "--trials", "1"], &[]);
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 9, "{v}");
    assert!(
        rows[0]["addition"].is_null(),
        "the first row is the defaults / the paper"
    );
    for r in rows {
        for c in ["defaults_without", "paper_with"] {
            assert_eq!(r[c]["trials"], 1, "{r}");
        }
    }
    assert!(rows[1..].iter().all(|r| r["addition"].is_string()));
    // measured on the held-out seeds: the paper's method as written drops the grip, the
    // defaults hold it (lab/FINDINGS.md, "The paper's method as written")
    assert_eq!(rows[0]["paper_with"]["successes"], 0, "{}", rows[0]);
    assert_eq!(rows[0]["defaults_without"]["successes"], 1, "{}", rows[0]);
}

#[test]
fn the_papers_layout_ends_the_pivot_within_section_iii_cs_angle() {
    let layout = repo("lab/objects/screwdriver-paper-layout.toml");
    let v = lab(
        &[
            "experiment",
            "--task",
            "pivoting",
            "--trials",
            "1",
            "--palm",
            "up",
            "--object",
        ],
        &[&layout],
    );
    let t = &v["method_trials"][0];
    let end = t["final_axis_to_vertical_deg"].as_f64().unwrap();
    // measured 27-29 deg on 1001-1010; today's level layout ends at 32-34
    assert!(end <= 30.0, "axis {end} deg from the vertical");
    assert!(t["palm_contact_share"].is_number(), "{t}");
    let today = lab(&["experiment", "--task", "pivoting", "--trials", "1"], &[]);
    let level = today["method_trials"][0]["final_axis_to_vertical_deg"]
        .as_f64()
        .unwrap();
    assert!(
        level > 30.0,
        "the level layout ended {level} deg from the vertical"
    );
}
