//! The dependency tree's shape (the performance issue): one version of each crate the
//! hand's math and physics are built from, so that a fresh build compiles each once and the
//! simulator and the controller pass the same nalgebra types without conversion. Asked of
//! `cargo tree --duplicates` (what is built, not every optional entry of `Cargo.lock`).

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

#[test]
fn one_nalgebra_and_one_of_each_physics_crate() {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = Command::new(cargo)
        .current_dir(&root)
        .args([
            "tree",
            "--workspace",
            "--duplicates",
            "--offline",
            "-e",
            "normal,build,dev",
        ])
        .args(["--depth", "0", "--prefix", "none", "--format", "{p}"])
        .output()
        .expect("cargo tree runs");
    assert!(
        out.status.success(),
        "cargo tree failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let duplicated: Vec<&str> = text
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .collect();
    for name in [
        "nalgebra",
        "simba",
        "rapier3d-f64",
        "parry3d-f64",
        "glam",
        "glamx",
    ] {
        assert!(
            !duplicated.contains(&name),
            "{name} is built in more than one version:\n{text}"
        );
    }
    // the check can fail: the tree has duplicates of other crates (zenoh's and the SDK's)
    assert!(
        !duplicated.is_empty(),
        "cargo tree printed no duplicates at all:\n{text}"
    );
}

/// The feature sets `cargo tree` resolves for each package (name and version: every set it
/// is built with, for the target and for build scripts and proc macros) when `args` select.
fn resolved_features(args: &[&str]) -> BTreeMap<String, BTreeSet<String>> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = Command::new(cargo)
        .current_dir(&root)
        .arg("tree")
        .args(args)
        .args(["--offline", "--prefix", "none", "--format", "{p}|{f}"])
        .output()
        .expect("cargo tree runs");
    assert!(
        out.status.success(),
        "cargo tree failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let mut sets: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let Some((p, f)) = line.split_once('|') else {
            continue;
        };
        // "name vX.Y.Z (path) (*)": the name and version say which artifact
        let id: Vec<&str> = p.split_whitespace().take(2).collect();
        sets.entry(id.join(" "))
            .or_default()
            .insert(f.trim().trim_end_matches("(*)").trim_end().to_string());
    }
    sets
}

/// The README's first command builds the launcher's graph and the demo then the stations';
/// the second builds every member with its dev-dependencies. Each dependency they share must
/// be resolved with the same features in all three, or the second command recompiles it and
/// everything above it (issue 30: 120 crates, zenoh and tokio among them). What keeps them
/// equal is `workspace-hack/`: a difference here names the crate and features to add there.
#[test]
fn the_demo_and_the_tests_build_every_shared_dependency_with_the_same_features() {
    let workspace = resolved_features(&["--workspace", "-e", "normal,build,dev"]);
    let launcher = resolved_features(&["-p", "dexlink-launcher", "-e", "normal,build"]);
    let stations = resolved_features(&[
        "-p",
        "dexlink-robot-station",
        "-p",
        "dexlink-operator-station",
        "-e",
        "normal,build",
    ]);
    assert!(launcher.contains_key("zenoh v1.10.2") && launcher.len() > 100);
    for (name, selection) in [("the launcher", &launcher), ("the stations", &stations)] {
        let differ: Vec<String> = selection
            .iter()
            .filter(|(p, _)| !p.starts_with("dexlink"))
            .filter_map(|(p, f)| {
                let w = workspace.get(p)?;
                (w != f).then(|| format!("{p}: {name} {f:?}, the workspace {w:?}"))
            })
            .collect();
        assert!(
            differ.is_empty(),
            "{name} and the workspace's tests resolve these dependencies differently \
             (add the workspace's features to workspace-hack/Cargo.toml):\n{}",
            differ.join("\n")
        );
    }
}
