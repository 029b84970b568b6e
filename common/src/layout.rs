//! Where a scripted operator holds an object in the lab's tasks (Fig. 5): the optional
//! `[operator]` table of an object description. The simulator ignores it; the lab's
//! scripted operator places its fingers by it. Every field has a default, today's layout
//! of the bundled objects, so a description without the table behaves as before.
//!
//! Palm frame, mm: the grip's axis starts along y, thumb (−x) and middle (+x) pinch it
//! across at `pinch_y_mm`, and the index touches it beyond the pinch on the +y side.

use serde::{Deserialize, Serialize};

/// Where the index touches the object when it joins the grasp.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum IndexContact {
    /// On the grip's side, `index_along_mm` along the axis from the pinch and
    /// `index_elevation_deg` above the equator, pressing toward the axis. Every normal of
    /// the grasp then lies across the axis, so the index cannot hold the grip against a
    /// pinch that slides along it (the slide's hold ratio stays below 1).
    #[default]
    Side,
    /// On an end face of the object `index_along_mm` along the axis from the pinch, at
    /// `index_height_mm` from the axis (toward `index_elevation_deg`), pressing along the
    /// axis back toward the pinch: an anchor for a slide toward the index.
    EndFace,
}

/// The `[operator]` table of an object description.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OperatorLayout {
    /// y of the thumb-middle pinch when the task starts, palm frame, mm.
    pub pinch_y_mm: f64,
    /// The pinch slides toward the index (+y) instead of away from it.
    pub slide_toward_index: bool,
    pub index_contact: IndexContact,
    /// Side: the contact this far along the axis from the pinch; end face: the face this
    /// far. mm.
    pub index_along_mm: f64,
    /// Direction of the index contact about the axis, from the +x equator toward +z (the
    /// back of the hand), deg.
    pub index_elevation_deg: f64,
    /// The same in the pivoting task on its own (side contact: a lower start, from where
    /// the default hand's index can follow the whole pivot).
    pub index_elevation_pivoting_deg: f64,
    /// End face: the contact's distance from the axis toward `index_elevation_deg`, mm
    /// (negative: the other side of the axis).
    pub index_height_mm: f64,
    /// Distance from the axis to the surface where the thumb and middle pinch it (across,
    /// along palm x), mm: where the operator, who sees the object, puts them. 15: the
    /// screwdriver's grip, used for every bundled object.
    pub pinch_radius_mm: f64,
    /// The same where the index touches the side (along its elevation), mm.
    pub index_radius_mm: f64,
    /// The grip's axis starts turned about the pinch line (palm x) by this, its +y end away
    /// from the palm (−z), the pivot's sense, deg; the object description's start pose
    /// must match it. 0: along palm y.
    pub tilt_deg: f64,
}

impl Default for OperatorLayout {
    fn default() -> Self {
        OperatorLayout {
            pinch_y_mm: 0.0,
            slide_toward_index: false,
            index_contact: IndexContact::Side,
            index_along_mm: 20.0,
            index_elevation_deg: 70.0,
            index_elevation_pivoting_deg: 45.0,
            index_height_mm: 0.0,
            pinch_radius_mm: 15.0,
            index_radius_mm: 15.0,
            tilt_deg: 0.0,
        }
    }
}

impl OperatorLayout {
    /// Every number finite, the pinch within reach of a hand (|y| ≤ 100 mm), the radii in
    /// [1, 60] mm and the tilt within ±60 deg.
    pub fn validate(&self) -> Result<(), String> {
        let v = [
            self.pinch_y_mm,
            self.index_along_mm,
            self.index_elevation_deg,
            self.index_elevation_pivoting_deg,
            self.index_height_mm,
            self.pinch_radius_mm,
            self.index_radius_mm,
            self.tilt_deg,
        ];
        if !v.iter().all(|x| x.is_finite()) {
            return Err("[operator]: every number must be finite".into());
        }
        if self.pinch_y_mm.abs() > 100.0 || !(0.0..=100.0).contains(&self.index_along_mm) {
            return Err(format!(
                "[operator]: pinch_y_mm must be within ±100 and index_along_mm in [0, 100], got {} and {}",
                self.pinch_y_mm, self.index_along_mm
            ));
        }
        let radii = [self.pinch_radius_mm, self.index_radius_mm];
        if !radii.iter().all(|r| (1.0..=60.0).contains(r)) || self.tilt_deg.abs() > 60.0 {
            return Err(format!(
                "[operator]: pinch_radius_mm and index_radius_mm must be in [1, 60] and |tilt_deg| at most 60, got {}, {} and {}",
                self.pinch_radius_mm, self.index_radius_mm, self.tilt_deg
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_table_overrides_the_defaults_it_names() {
        let l: OperatorLayout = toml::from_str(
            "pinch_y_mm = -15.0\nslide_toward_index = true\nindex_contact = \"end-face\"\n",
        )
        .unwrap();
        assert_eq!(l.pinch_y_mm, -15.0);
        assert!(l.slide_toward_index);
        assert_eq!(l.index_contact, IndexContact::EndFace);
        assert_eq!(l.index_along_mm, OperatorLayout::default().index_along_mm);
        assert!(l.validate().is_ok());
        assert!(toml::from_str::<OperatorLayout>("pinch_y = 1.0").is_err());
        assert!(toml::from_str::<OperatorLayout>("index_contact = \"top\"").is_err());
        let far = OperatorLayout {
            pinch_y_mm: 150.0,
            ..Default::default()
        };
        assert!(far.validate().is_err());
        let nan = OperatorLayout {
            index_height_mm: f64::NAN,
            ..Default::default()
        };
        assert!(nan.validate().is_err());
        let thin = OperatorLayout {
            pinch_radius_mm: 0.5,
            ..Default::default()
        };
        assert!(thin.validate().unwrap_err().contains("pinch_radius_mm"));
        let steep = OperatorLayout {
            tilt_deg: 75.0,
            ..Default::default()
        };
        assert!(steep.validate().is_err());
    }
}
