//! Per-operator calibration into the robot hand frame: a versioned TOML file.
//!
//! ```toml
//! # dexlink operator calibration
//! version = 1                # format version; other versions are refused
//! operator = "operator-01"   # whom it belongs to (must match --operator)
//! scale = 1.0                # robot hand size / operator hand size, about the palm origin
//! [offset_mm]                # added after scaling, per finger, robot palm frame, mm
//! thumb = [0.0, 0.0, 0.0]
//! index = [0.0, 0.0, 0.0]
//! middle = [0.0, 0.0, 0.0]
//! ```
//! A fingertip position `p` from the glove becomes `scale · p + offset[finger]`. Fingers not
//! listed get no offset. The operator station sends the file's text with the session, so
//! the robot's recording says how its commands were made; the robot parses it with the same
//! [`Calibration::parse`]. Reading the file from disk is the operator station's.

use crate::{FingerId, MAX_FINGERS, Vec3};
use std::collections::BTreeMap;

/// The format version this station reads and writes.
pub const VERSION: u32 = 1;
/// Largest offset accepted, mm.
pub const MAX_OFFSET_MM: f64 = 100.0;

#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    #[error("calibration is not valid TOML: {0}")]
    Parse(#[from] toml::de::Error),
    #[error("calibration version {0} is not supported (this station reads version {VERSION})")]
    Version(u32),
    #[error("calibration: {0}")]
    Invalid(String),
    #[error("this is the calibration of {owner:?}, not of {operator:?}")]
    NotOwner { owner: String, operator: String },
}

#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    version: u32,
    operator: String,
    #[serde(default = "one")]
    scale: f64,
    #[serde(default)]
    offset_mm: BTreeMap<String, [f64; 3]>,
}

fn one() -> f64 {
    1.0
}

/// A loaded calibration.
#[derive(Clone, Debug, PartialEq)]
pub struct Calibration {
    pub operator: String,
    pub scale: f64,
    pub offset_mm: [Vec3; MAX_FINGERS],
    /// The file as read (recorded with the session).
    pub text: String,
}

impl Calibration {
    /// No scaling, no offsets (what a station without a calibration file uses; its text is
    /// a valid file saying so).
    pub fn identity(operator: &str) -> Calibration {
        Calibration {
            operator: operator.to_string(),
            scale: 1.0,
            offset_mm: [Vec3::zeros(); MAX_FINGERS],
            text: format!(
                "# no calibration file: identity\nversion = {VERSION}\noperator = {operator:?}\nscale = 1.0\n"
            ),
        }
    }

    pub fn parse(text: &str) -> Result<Calibration, CalibrationError> {
        let f: File = toml::from_str(text)?;
        if f.version != VERSION {
            return Err(CalibrationError::Version(f.version));
        }
        if !(f.scale.is_finite() && (0.2..=5.0).contains(&f.scale)) {
            return Err(CalibrationError::Invalid(format!(
                "scale {} outside 0.2..5",
                f.scale
            )));
        }
        let mut offset_mm = [Vec3::zeros(); MAX_FINGERS];
        for (name, v) in &f.offset_mm {
            let id = FingerId::from_name(name).ok_or_else(|| {
                CalibrationError::Invalid(format!("unknown finger {name:?} in offset_mm"))
            })?;
            let v = Vec3::from(*v);
            if !(v.iter().all(|x| x.is_finite()) && v.norm() <= MAX_OFFSET_MM) {
                return Err(CalibrationError::Invalid(format!(
                    "offset of {name} is not finite or longer than {MAX_OFFSET_MM} mm"
                )));
            }
            offset_mm[id.index()] = v;
        }
        Ok(Calibration {
            operator: f.operator,
            scale: f.scale,
            offset_mm,
            text: text.to_string(),
        })
    }

    /// [`Calibration::parse`], checking that the file belongs to `operator`.
    pub fn parse_for(text: &str, operator: &str) -> Result<Calibration, CalibrationError> {
        let c = Calibration::parse(text)?;
        if c.operator != operator {
            return Err(CalibrationError::NotOwner {
                owner: c.operator,
                operator: operator.to_string(),
            });
        }
        Ok(c)
    }

    /// The robot-frame position of finger `k`'s glove position `p`.
    #[inline]
    pub fn apply(&self, k: usize, p: &Vec3) -> Vec3 {
        p * self.scale + self.offset_mm[k]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_apply_and_refusals() {
        let text = "version = 1\noperator = \"alice\"\nscale = 1.1\n[offset_mm]\nthumb = [1.0, 2.0, 3.0]\n";
        let c = Calibration::parse(text).unwrap();
        assert!(
            (c.apply(0, &Vec3::new(10.0, 0.0, -50.0)) - Vec3::new(12.0, 2.0, -52.0)).norm() < 1e-12
        );
        assert!(
            (c.apply(1, &Vec3::new(10.0, 0.0, 0.0)) - Vec3::new(11.0, 0.0, 0.0)).norm() < 1e-12
        );
        assert_eq!(c.text, text);
        assert!(matches!(
            Calibration::parse("version = 2\noperator = \"a\"\n"),
            Err(CalibrationError::Version(2))
        ));
        for bad in [
            "version = 1\noperator = \"a\"\nscale = 0.0\n",
            "version = 1\noperator = \"a\"\nscale = nan\n",
            "version = 1\noperator = \"a\"\n[offset_mm]\ntoe = [0.0, 0.0, 0.0]\n",
            "version = 1\noperator = \"a\"\n[offset_mm]\nindex = [500.0, 0.0, 0.0]\n",
        ] {
            assert!(
                matches!(Calibration::parse(bad), Err(CalibrationError::Invalid(_))),
                "{bad}"
            );
        }
        assert!(matches!(
            Calibration::parse("version = 1\noperator = \"a\"\nshear = 1\n"),
            Err(CalibrationError::Parse(_))
        ));
        assert!(Calibration::parse_for(text, "alice").is_ok());
        let e = Calibration::parse_for(text, "bob").unwrap_err().to_string();
        assert!(e.contains("not of \"bob\""), "{e}");
        // the identity's text is itself a valid calibration of the same operator
        let id = Calibration::identity("carol");
        assert_eq!(Calibration::parse(&id.text).unwrap().operator, "carol");
    }
}
