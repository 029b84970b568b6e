//! The dependency tree's shape (the performance issue): one version of each crate the
//! hand's math and physics are built from, so that a fresh build compiles each once and the
//! simulator and the controller pass the same nalgebra types without conversion. Asked of
//! `cargo tree --duplicates` (what is built, not every optional entry of `Cargo.lock`).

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
