//! Reading an operator's calibration file (the format and its checks are
//! [`dexlink_common::calibration`], shared with the robot, which parses what is sent).

pub use dexlink_common::calibration::{Calibration, CalibrationError};

/// Load `path`, checking that it is a valid calibration of `operator`.
pub fn load(path: &std::path::Path, operator: &str) -> anyhow::Result<Calibration> {
    use anyhow::Context;
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading calibration {}", path.display()))?;
    Calibration::parse_for(&text, operator).with_context(|| format!("in {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn load_reads_checks_the_owner_and_refuses_a_missing_file() {
        let text = "version = 1\noperator = \"alice\"\nscale = 1.1\n[offset_mm]\nthumb = [1.0, 2.0, 3.0]\n";
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("alice.toml");
        std::fs::write(&p, text).unwrap();
        assert!(load(&p, "alice").is_ok());
        let e = format!("{:#}", load(&p, "bob").unwrap_err());
        assert!(e.contains("not of \"bob\""), "{e}");
        assert!(load(&dir.path().join("missing.toml"), "alice").is_err());
    }
}
