//! The station's settings: one `station.toml` with a section per part (control, jitter,
//! staleness, motion, lease, hand, simulator, fixture). `run`, `demo` and `check` load exactly this,
//! so what `check` validates is what `run` uses. The bundled `config/station.toml` writes
//! every default out; a test keeps the two equal.

use crate::control::ControlConfig;
use crate::driver::FixtureRelease;
use crate::jitter::JitterConfig;
use crate::staleness::StalenessConfig;
use anyhow::{Context, Result};
use dexlink_common::HandModel;
use dexlink_sim::SimConfig;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The bundled defaults, as a file.
pub const DEFAULT_STATION_TOML: &str = include_str!("../config/station.toml");

/// The control lease.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LeaseSettings {
    /// The lease expires after this long without frames or renewals, ms.
    pub timeout_ms: u64,
}

impl Default for LeaseSettings {
    fn default() -> Self {
        LeaseSettings { timeout_ms: 2000 }
    }
}

/// The hand drivers a station can run (chosen once, when it starts).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DriverKind {
    /// The physics simulation on its own thread ([`crate::sim_thread`]).
    #[default]
    Sim,
}

/// Which hand the station drives, and how late its state may be.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HandSettings {
    /// A hand description TOML, relative to the settings file; `None`: the bundled hand.
    pub file: Option<PathBuf>,
    pub driver: DriverKind,
    /// HOLD while the hand's state is older than this, ms ([`crate::driver::StateLimits`]).
    pub state_hold_ms: f64,
    /// Stop the hand once its state is older than this, ms.
    pub state_lost_ms: f64,
}

impl Default for HandSettings {
    fn default() -> Self {
        let l = crate::driver::StateLimits::default();
        HandSettings {
            file: None,
            driver: DriverKind::Sim,
            state_hold_ms: l.hold_ms,
            state_lost_ms: l.lost_ms,
        }
    }
}

impl HandSettings {
    pub fn state_limits(&self) -> crate::driver::StateLimits {
        crate::driver::StateLimits {
            hold_ms: self.state_hold_ms,
            lost_ms: self.state_lost_ms,
        }
    }
}

/// Everything `station.toml` holds.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StationSettings {
    pub control: ControlConfig,
    pub jitter: JitterConfig,
    pub staleness: StalenessConfig,
    pub motion: crate::station::core::MotionLimits,
    pub lease: LeaseSettings,
    pub hand: HandSettings,
    pub simulator: SimConfig,
    pub fixture: FixtureRelease,
}

/// Settings with the hand they name, loaded and checked.
#[derive(Clone, Debug)]
pub struct Loaded {
    pub settings: StationSettings,
    pub hand: HandModel,
    /// Where they came from (`None`: the bundled defaults).
    pub path: Option<PathBuf>,
}

impl StationSettings {
    /// Parse and check a settings text (unknown fields are refused with their line).
    pub fn from_toml(text: &str) -> Result<StationSettings> {
        let s: StationSettings = toml::from_str(text)?;
        s.control.validate()?;
        s.motion.validate().map_err(anyhow::Error::msg)?;
        let h = &s.hand;
        anyhow::ensure!(
            h.state_hold_ms > 0.0 && h.state_lost_ms > h.state_hold_ms,
            "[hand] state_hold_ms ({}) must be positive and below state_lost_ms ({})",
            h.state_hold_ms,
            h.state_lost_ms
        );
        Ok(s)
    }

    /// Load `path` (default: the bundled settings) and the hand it names.
    pub fn load(path: Option<&Path>) -> Result<Loaded> {
        let Some(p) = path else {
            let settings = StationSettings::from_toml(DEFAULT_STATION_TOML)
                .context("the bundled station.toml")?;
            return Ok(Loaded {
                settings,
                hand: HandModel::default_hand(),
                path: None,
            });
        };
        let text =
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
        let settings =
            StationSettings::from_toml(&text).with_context(|| format!("in {}", p.display()))?;
        let hand = match &settings.hand.file {
            None => HandModel::default_hand(),
            Some(f) => {
                let f = p.parent().unwrap_or(Path::new(".")).join(f);
                let text = std::fs::read_to_string(&f).with_context(|| {
                    format!("reading the hand {} named in {}", f.display(), p.display())
                })?;
                HandModel::from_toml(&text).with_context(|| format!("in {}", f.display()))?
            }
        };
        Ok(Loaded {
            settings,
            hand,
            path: Some(p.to_path_buf()),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bundled_file_is_every_default_written_out() {
        let s = StationSettings::from_toml(DEFAULT_STATION_TOML).unwrap();
        assert_eq!(s, StationSettings::default());
        assert_eq!(
            StationSettings::from_toml("").unwrap(),
            StationSettings::default()
        );
    }

    #[test]
    fn unknown_fields_and_bad_values_are_refused_with_their_line() {
        let e =
            StationSettings::from_toml("[jitter]\nquantile = 0.9\n\n[staleness]\nhold_after = 1\n")
                .unwrap_err();
        let msg = format!("{e:#}");
        assert!(
            msg.contains("line 5") && msg.contains("hold_after"),
            "{msg}"
        );
        assert!(StationSettings::from_toml("[control]\nrelease_threshold_mm = -1.0\n").is_err());
        assert!(StationSettings::from_toml("[nonsense]\n").is_err());
    }

    #[test]
    fn a_file_names_its_hand_relative_to_itself_and_missing_files_say_so() {
        let dir = tempfile::tempdir().unwrap();
        let hand = include_str!("../../common/assets/default_hand.toml");
        std::fs::write(dir.path().join("h.toml"), hand).unwrap();
        let p = dir.path().join("station.toml");
        std::fs::write(&p, "[hand]\nfile = \"h.toml\"\n[lease]\ntimeout_ms = 500\n").unwrap();
        let l = StationSettings::load(Some(&p)).unwrap();
        assert_eq!(l.settings.lease.timeout_ms, 500);
        assert_eq!(l.hand.n_fingers(), HandModel::default_hand().n_fingers());
        std::fs::write(&p, "[hand]\nfile = \"missing.toml\"\n").unwrap();
        let e = format!("{:#}", StationSettings::load(Some(&p)).unwrap_err());
        assert!(e.contains("missing.toml"), "{e}");
        let e = format!(
            "{:#}",
            StationSettings::load(Some(&dir.path().join("nope.toml"))).unwrap_err()
        );
        assert!(e.contains("nope.toml"), "{e}");
    }
}
