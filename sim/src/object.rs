//! Objects, each described by a documented TOML file (see `assets/objects/screwdriver.toml`):
//! a rigid body made of convex primitive parts, with mass, friction and a start pose.

use dexlink_common::{Mat3, Vec3};
use nalgebra::Rotation3;
use serde::{Deserialize, Serialize};

/// The objects bundled with dexlink: the paper's screwdriver, two other grips and a plug adapter.
pub const BUILTIN: [(&str, &str); 4] = [
    (
        "screwdriver",
        include_str!("../assets/objects/screwdriver.toml"),
    ),
    (
        "textured-grip",
        include_str!("../assets/objects/textured-grip.toml"),
    ),
    (
        "wavy-grip",
        include_str!("../assets/objects/wavy-grip.toml"),
    ),
    (
        "plug-adapter",
        include_str!("../assets/objects/plug-adapter.toml"),
    ),
];

/// Why an object description was refused.
#[derive(Debug, thiserror::Error)]
pub enum ObjectError {
    #[error("object description is not valid: {0}")]
    Parse(#[from] toml::de::Error),
    #[error("object {name:?}: {what}")]
    Invalid { name: String, what: String },
    #[error(
        "no built-in object named {0:?} (built in: screwdriver, textured-grip, wavy-grip, plug-adapter); pass a .toml file for your own"
    )]
    Unknown(String),
    #[error("reading {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
}

/// Primitive shapes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Shape {
    Cylinder,
    Capsule,
    Box,
    Sphere,
}

/// One convex part of an object.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Part {
    pub shape: Shape,
    #[serde(default)]
    pub radius_mm: f64,
    #[serde(default)]
    pub length_mm: f64,
    #[serde(default)]
    pub size_mm: [f64; 3],
    #[serde(default)]
    pub position_mm: [f64; 3],
    #[serde(default)]
    pub rpy_deg: [f64; 3],
}

impl Part {
    /// Volume, mm³ (used to spread the mass).
    pub fn volume(&self) -> f64 {
        use std::f64::consts::PI;
        let r = self.radius_mm;
        match self.shape {
            Shape::Cylinder => PI * r * r * self.length_mm,
            Shape::Capsule => PI * r * r * self.length_mm + 4.0 / 3.0 * PI * r * r * r,
            Shape::Box => self.size_mm.iter().product(),
            Shape::Sphere => 4.0 / 3.0 * PI * r * r * r,
        }
    }

    /// Rotation of the part in the object frame.
    pub fn rotation(&self) -> Mat3 {
        let [r, p, y] = self.rpy_deg.map(f64::to_radians);
        *Rotation3::from_euler_angles(r, p, y).matrix()
    }
}

/// An object description.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectSpec {
    pub name: String,
    pub mass_kg: f64,
    pub friction: f64,
    pub start_position_mm: [f64; 3],
    #[serde(default)]
    pub start_rpy_deg: [f64; 3],
    #[serde(default = "default_axis")]
    pub axis: [f64; 3],
    #[serde(rename = "part")]
    pub parts: Vec<Part>,
    /// Fixed parts of the environment the object can rest or push against (a table, a
    /// stop), placed in the palm frame. They touch the object only, not the fingers.
    #[serde(default, rename = "support")]
    pub supports: Vec<Part>,
    /// Where the lab's scripted operator holds the object (ignored by the simulator).
    #[serde(default)]
    pub operator: dexlink_common::layout::OperatorLayout,
}

fn default_axis() -> [f64; 3] {
    [0.0, 0.0, 1.0]
}

impl ObjectSpec {
    pub fn from_toml(text: &str) -> Result<ObjectSpec, ObjectError> {
        let spec: ObjectSpec = toml::from_str(text)?;
        spec.validate()?;
        Ok(spec)
    }

    /// A built-in object by name, or a TOML file when `name_or_path` ends in `.toml`.
    pub fn load(name_or_path: &str) -> Result<ObjectSpec, ObjectError> {
        if name_or_path.ends_with(".toml") {
            let text = std::fs::read_to_string(name_or_path).map_err(|source| ObjectError::Io {
                path: name_or_path.into(),
                source,
            })?;
            return ObjectSpec::from_toml(&text);
        }
        let (_, text) = BUILTIN
            .iter()
            .find(|(n, _)| *n == name_or_path)
            .ok_or_else(|| ObjectError::Unknown(name_or_path.into()))?;
        ObjectSpec::from_toml(text)
    }

    pub fn validate(&self) -> Result<(), ObjectError> {
        let bad = |what: String| ObjectError::Invalid {
            name: self.name.clone(),
            what,
        };
        if !(self.mass_kg.is_finite() && self.mass_kg > 0.0 && self.mass_kg < 10.0) {
            return Err(bad(format!(
                "mass_kg must be in (0, 10), got {}",
                self.mass_kg
            )));
        }
        if !(self.friction.is_finite() && (0.0..=3.0).contains(&self.friction)) {
            return Err(bad(format!(
                "friction must be in [0, 3], got {}",
                self.friction
            )));
        }
        if self.parts.is_empty() {
            return Err(bad("needs at least one [[part]]".into()));
        }
        let all_finite = self
            .start_position_mm
            .iter()
            .chain(&self.start_rpy_deg)
            .chain(&self.axis)
            .all(|v| v.is_finite());
        if !all_finite || Vec3::from(self.axis).norm() < 1e-9 {
            return Err(bad("pose and axis must be finite, axis non-zero".into()));
        }
        self.operator.validate().map_err(bad)?;
        let parts = self.parts.iter().enumerate().map(|(i, p)| ("part", i, p));
        let supports = self.supports.iter().enumerate();
        let supports = supports.map(|(i, p)| ("support", i, p));
        for (kind, i, p) in parts.chain(supports) {
            let ok = match p.shape {
                Shape::Cylinder | Shape::Capsule => p.radius_mm > 0.0 && p.length_mm > 0.0,
                Shape::Sphere => p.radius_mm > 0.0,
                Shape::Box => p.size_mm.iter().all(|s| *s > 0.0),
            };
            let finite = p
                .position_mm
                .iter()
                .chain(&p.rpy_deg)
                .chain(&p.size_mm)
                .all(|v| v.is_finite())
                && p.radius_mm.is_finite()
                && p.length_mm.is_finite();
            if !ok || !finite {
                return Err(bad(format!(
                    "{kind} {i} ({:?}) has missing, non-positive or non-finite dimensions",
                    p.shape
                )));
            }
        }
        Ok(())
    }

    pub fn total_volume(&self) -> f64 {
        self.parts.iter().map(Part::volume).sum()
    }

    pub fn start_rotation(&self) -> Mat3 {
        let [r, p, y] = self.start_rpy_deg.map(f64::to_radians);
        *Rotation3::from_euler_angles(r, p, y).matrix()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtins_parse() {
        for (name, _) in BUILTIN {
            let o = ObjectSpec::load(name).unwrap();
            assert_eq!(o.name, name);
            assert!(o.total_volume() > 1000.0);
        }
    }

    #[test]
    fn bad_descriptions_are_refused() {
        assert!(matches!(
            ObjectSpec::load("anvil"),
            Err(ObjectError::Unknown(_))
        ));
        assert!(matches!(
            ObjectSpec::load("/no/such/file.toml"),
            Err(ObjectError::Io { .. })
        ));
        let text = BUILTIN[0].1.replace("mass_kg = 0.06", "mass_kg = -1.0");
        assert!(matches!(
            ObjectSpec::from_toml(&text),
            Err(ObjectError::Invalid { .. })
        ));
        let text = BUILTIN[0].1.replace("radius_mm = 15.0", "radius_mm = 0.0");
        assert!(matches!(
            ObjectSpec::from_toml(&text),
            Err(ObjectError::Invalid { .. })
        ));
        let text = format!("{}\nextra = 1\n", BUILTIN[0].1);
        assert!(ObjectSpec::from_toml(&text).is_err());
        // a support is checked like a part, and named as one
        let table = |size: &str| {
            format!(
                "{}\n[[support]]\nshape = \"box\"\nsize_mm = {size}\nposition_mm = [0.0, 0.0, -80.0]\n",
                BUILTIN[0].1
            )
        };
        let ok = ObjectSpec::from_toml(&table("[40.0, 200.0, 10.0]")).unwrap();
        assert_eq!(ok.supports.len(), 1);
        assert_eq!(ok.parts.len(), 2);
        match ObjectSpec::from_toml(&table("[40.0, 0.0, 10.0]")) {
            Err(ObjectError::Invalid { what, .. }) => {
                assert!(what.starts_with("support 0 (Box)"), "{what}")
            }
            other => panic!("a flat support was accepted: {other:?}"),
        }
        let nan = table("[40.0, nan, 10.0]");
        assert!(matches!(
            ObjectSpec::from_toml(&nan),
            Err(ObjectError::Invalid { .. })
        ));
        // the bundled objects have none
        assert!(
            BUILTIN
                .iter()
                .all(|(_, t)| ObjectSpec::from_toml(t).unwrap().supports.is_empty())
        );
        // the [operator] table: absent, the default layout; a bad number is refused with the
        // table named; an unknown field is a parse error
        let plain = ObjectSpec::from_toml(BUILTIN[0].1).unwrap();
        assert_eq!(plain.operator, Default::default());
        let op = |body: &str| format!("{}\n[operator]\n{body}\n", BUILTIN[0].1);
        let moved = ObjectSpec::from_toml(&op("pinch_y_mm = -15.0")).unwrap();
        assert_eq!(moved.operator.pinch_y_mm, -15.0);
        match ObjectSpec::from_toml(&op("index_height_mm = nan")) {
            Err(ObjectError::Invalid { what, .. }) => {
                assert!(what.contains("[operator]"), "{what}")
            }
            other => panic!("a NaN layout was accepted: {other:?}"),
        }
        assert!(matches!(
            ObjectSpec::from_toml(&op("pinch = 1.0")),
            Err(ObjectError::Parse(_))
        ));
    }
}
