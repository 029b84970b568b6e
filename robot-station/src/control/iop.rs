//! Intended object pose (IOP) from the operator's fingertips of the grasping set, eq. (3)-(5).
//!
//! - translation `d_k`: the centre of the grasping fingertips, eq. (3), or (the paper's
//!   experimental variant, III-A) the position of one chosen finger when it is grasping and
//!   three or more fingers grasp;
//! - orientation, three fingers: `e_x` from the reference finger (the thumb when it grasps)
//!   to the centre, eq. (4); `e_z` normal to the fingertip plane, eq. (5); `e_y = e_z × e_x`;
//! - two fingers: the shortest-arc rotation taking the world x axis to `e_x`;
//! - four or more: `e_x` as eq. (4); `e_z` the fan sum of the triangles' normals about the
//!   reference finger (equal to eq. (5) for three), made orthogonal to `e_x`;
//! - one finger: translation only.
//!
//! A degenerate set (coincident or collinear fingertips) reports `degenerate`, and the
//! caller keeps the previous orientation instead of producing NaN.

use dexlink_common::{FingerId, FingerMap, Mat3, Vec3};
use nalgebra::UnitQuaternion;
use serde::{Deserialize, Serialize};

/// How the IOP translation is taken.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum IopTranslation {
    /// eq. (3): centre of the grasping fingertips.
    #[default]
    Centroid,
    /// Paper III-A: `d_k = x_o^in`, the index fingertip, when three or more fingers grasp
    /// and the index is one of them (centroid otherwise).
    Index,
}

/// An intended object pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    pub d: Vec3,
    pub r: Mat3,
}

impl Pose {
    pub fn identity() -> Pose {
        Pose {
            d: Vec3::zeros(),
            r: Mat3::identity(),
        }
    }
}

/// IOP with a flag for a set that defines no orientation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Iop {
    pub pose: Pose,
    /// True when the fingertips cannot define an orientation (n = 1, coincident, collinear).
    pub degenerate: bool,
}

/// Fingertips closer than this (mm) are coincident; planes with twice-area below this
/// (mm²) are collinear.
const EPS_MM: f64 = 1e-6;

/// IOP of the fingers in `set` (membership flags) at positions `x`.
pub fn estimate(
    x: &FingerMap<Vec3>,
    set: &FingerMap<bool>,
    translation: IopTranslation,
) -> Option<Iop> {
    estimate_with(x, set, translation, true)
}

/// [`estimate`], where an [`IopTranslation::Index`] translation is the index only when
/// `index_drives`; otherwise it is the centre of the other grasping fingers (the
/// controller's `iop_index_settle_s`: an index held in the grasp only by its contact grace,
/// before it has settled, is still approaching). The orientation and the centroid
/// translation do not depend on it.
pub fn estimate_with(
    x: &FingerMap<Vec3>,
    set: &FingerMap<bool>,
    translation: IopTranslation,
    index_drives: bool,
) -> Option<Iop> {
    let mut n = 0usize;
    let mut sum = Vec3::zeros();
    let mut reference: Option<FingerId> = None;
    for (f, &member) in set.iter() {
        if member {
            n += 1;
            sum += x[f];
            reference.get_or_insert(f);
        }
    }
    let reference = reference?;
    let x_c = sum / n as f64; // eq. (3)
    let d = match translation {
        IopTranslation::Index if n >= 3 && set.len() > 1 && set[FingerId::INDEX] => {
            if index_drives {
                x[FingerId::INDEX]
            } else {
                (sum - x[FingerId::INDEX]) / (n - 1) as f64
            }
        }
        _ => x_c,
    };
    let x_ref = x[reference];
    let mut pose = Pose {
        d,
        r: Mat3::identity(),
    };
    if n == 1 {
        return Some(Iop {
            pose,
            degenerate: true,
        });
    }
    let ex_raw = x_c - x_ref;
    let ex_len = ex_raw.norm();
    if !(ex_len > EPS_MM) {
        return Some(Iop {
            pose,
            degenerate: true,
        });
    }
    let e_x = ex_raw / ex_len; // eq. (4)
    if n == 2 {
        // Shortest-arc rotation from the world x axis to e_x (antiparallel: half-turn about z).
        let q = UnitQuaternion::rotation_between(&Vec3::x(), &e_x).unwrap_or_else(|| {
            UnitQuaternion::from_axis_angle(&Vec3::z_axis(), std::f64::consts::PI)
        });
        pose.r = *q.to_rotation_matrix().matrix();
        return Some(Iop {
            pose,
            degenerate: false,
        });
    }
    // eq. (5), generalised as a fan about the reference finger: Σ (x_{j+1} − x_ref) × (x_j − x_ref).
    let mut ez_raw = Vec3::zeros();
    let mut prev: Option<Vec3> = None;
    for (f, &member) in set.iter() {
        if !member || f == reference {
            continue;
        }
        let rel = x[f] - x_ref;
        if let Some(p) = prev {
            ez_raw += rel.cross(&p);
        }
        prev = Some(rel);
    }
    let ez_orth = ez_raw - e_x * ez_raw.dot(&e_x);
    let ez_len = ez_orth.norm();
    if !(ez_len > EPS_MM) {
        return Some(Iop {
            pose,
            degenerate: true,
        });
    }
    let e_z = ez_orth / ez_len; // eq. (5)
    let e_y = e_z.cross(&e_x);
    pose.r = Mat3::from_columns(&[e_x, e_y, e_z]); // R_k = (e_x e_y e_z)
    Some(Iop {
        pose,
        degenerate: false,
    })
}

/// `T_k T_{k-1}^{-1}` as (rotation, translation): maps a point `x` to `R x + t`.
/// When either pose is degenerate the orientation is kept (pure translation).
pub fn relative(now: &Iop, before: &Iop) -> (Mat3, Vec3) {
    let r = if now.degenerate || before.degenerate {
        Mat3::identity()
    } else {
        now.pose.r * before.pose.r.transpose()
    };
    (r, now.pose.d - r * before.pose.d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn three(x: [[f64; 3]; 3]) -> (FingerMap<Vec3>, FingerMap<bool>) {
        let mut m = FingerMap::splat(3, Vec3::zeros());
        for (i, p) in x.iter().enumerate() {
            m.as_mut_slice()[i] = Vec3::from(*p);
        }
        (m, FingerMap::splat(3, true))
    }

    #[test]
    fn three_fingers_match_eq_3_to_5() {
        let (x, s) = three([[0.0, 0.0, 0.0], [40.0, 10.0, 0.0], [40.0, -10.0, 0.0]]);
        let iop = estimate(&x, &s, IopTranslation::Centroid).unwrap();
        assert!(!iop.degenerate);
        assert!((iop.pose.d - Vec3::new(80.0 / 3.0, 0.0, 0.0)).norm() < 1e-12);
        assert!((iop.pose.r.column(0) - Vec3::x()).norm() < 1e-12);
        // (x_mi − x_th) × (x_in − x_th) = (40,-10,0)×(40,10,0) = +z·800
        assert!((iop.pose.r.column(2) - Vec3::z()).norm() < 1e-12);
        let v = estimate(&x, &s, IopTranslation::Index).unwrap();
        assert_eq!(v.pose.d, Vec3::new(40.0, 10.0, 0.0));
        assert_eq!(v.pose.r, iop.pose.r);
        // an index not yet settled: the centre of thumb and middle, same orientation; the
        // centroid translation does not depend on it
        let u = estimate_with(&x, &s, IopTranslation::Index, false).unwrap();
        assert!((u.pose.d - Vec3::new(20.0, -5.0, 0.0)).norm() < 1e-12);
        assert_eq!(u.pose.r, iop.pose.r);
        let c = estimate_with(&x, &s, IopTranslation::Centroid, false).unwrap();
        assert_eq!(c, iop);
    }

    #[test]
    fn two_fingers_shortest_arc() {
        let mut x = FingerMap::splat(3, Vec3::zeros());
        x[FingerId::MIDDLE] = Vec3::new(0.0, 30.0, 0.0);
        let mut s = FingerMap::splat(3, false);
        s[FingerId::THUMB] = true;
        s[FingerId::MIDDLE] = true;
        let iop = estimate(&x, &s, IopTranslation::Centroid).unwrap();
        assert!((iop.pose.r * Vec3::x() - Vec3::y()).norm() < 1e-12);
        assert!(
            (iop.pose.r * Vec3::z() - Vec3::z()).norm() < 1e-12,
            "shortest arc keeps z"
        );
        x[FingerId::MIDDLE] = Vec3::new(-30.0, 0.0, 0.0);
        let anti = estimate(&x, &s, IopTranslation::Centroid).unwrap();
        assert!((anti.pose.r * Vec3::x() + Vec3::x()).norm() < 1e-12);
    }

    #[test]
    fn degenerate_sets_are_flagged() {
        let (x, s) = three([[0.0; 3], [10.0, 0.0, 0.0], [20.0, 0.0, 0.0]]);
        assert!(
            estimate(&x, &s, IopTranslation::Centroid)
                .unwrap()
                .degenerate
        );
        let (x, s) = three([[5.0; 3]; 3]);
        assert!(
            estimate(&x, &s, IopTranslation::Centroid)
                .unwrap()
                .degenerate
        );
        let none = FingerMap::splat(3, false);
        assert!(estimate(&x, &none, IopTranslation::Centroid).is_none());
        let (a, b) = (
            estimate(&x, &s, IopTranslation::Centroid).unwrap(),
            estimate(&x, &s, IopTranslation::Centroid).unwrap(),
        );
        let (r, _) = relative(&a, &b);
        assert_eq!(r, Mat3::identity());
    }

    fn arb_point() -> impl Strategy<Value = [f64; 3]> {
        [-100.0f64..100.0, -100.0f64..100.0, -100.0f64..100.0]
    }

    proptest! {
        #[test]
        fn rotation_is_orthonormal_det_one(
            a in arb_point(), b in arb_point(), c in arb_point(), d in arb_point(), four in any::<bool>(),
            two in any::<bool>(),
        ) {
            let n = if four { 4 } else { 3 };
            let mut x = FingerMap::splat(n, Vec3::zeros());
            for (i, p) in [a, b, c, d].iter().take(n).enumerate() {
                x.as_mut_slice()[i] = Vec3::from(*p);
            }
            let mut s = FingerMap::splat(n, true);
            if two { s[FingerId::INDEX] = false; if n == 4 { s[FingerId::RING] = false; } }
            let iop = estimate(&x, &s, IopTranslation::Centroid).unwrap();
            let r = iop.pose.r;
            prop_assert!(r.iter().all(|v| v.is_finite()));
            prop_assert!((r.transpose() * r - Mat3::identity()).norm() < 1e-9);
            prop_assert!((r.determinant() - 1.0).abs() < 1e-9);
        }

        #[test]
        fn rigid_motion_of_fingertips_moves_the_iop_rigidly(
            a in arb_point(), b in arb_point(), c in arb_point(),
            axis in [-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0], angle in -1.0f64..1.0,
            t in arb_point(),
        ) {
            let axis = Vec3::from(axis);
            prop_assume!(axis.norm() > 0.1);
            let (x, s) = three([a, b, c]);
            let before = estimate(&x, &s, IopTranslation::Centroid).unwrap();
            prop_assume!(!before.degenerate);
            let rot = *nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle).matrix();
            let mut y = x;
            for p in y.as_mut_slice() { *p = rot * *p + Vec3::from(t); }
            let after = estimate(&y, &s, IopTranslation::Centroid).unwrap();
            let (r, tr) = relative(&after, &before);
            for p in x.as_slice() {
                let moved = r * p + tr;
                prop_assert!((moved - (rot * p + Vec3::from(t))).norm() < 1e-6);
            }
        }
    }
}
