//! Grasp/release judgement, eq. (1)-(2).

use dexlink_common::Vec3;

/// Penetration of `x` into the virtual surface through `x_r` with normal `n`, eq. (1):
/// `P(x) = (x − x_r)·n`, mm. Positive means on the object side.
#[inline]
pub fn penetration(x: &Vec3, x_r: &Vec3, n: &Vec3) -> f64 {
    (x - x_r).dot(n) // eq. (1)
}

/// A finger in contact grasps when its operator command is on the object side of the virtual
/// surface or within the release threshold `m` of it, eq. (2): `P(x_o) ≥ −m`.
/// A finger without contact has no virtual surface and never grasps.
#[inline]
pub fn is_grasping(in_contact: bool, p_xo: f64, release_threshold_mm: f64) -> bool {
    in_contact && p_xo >= -release_threshold_mm // eq. (2)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eq2_threshold() {
        let xr = Vec3::new(0.0, 0.0, 0.0);
        let n = Vec3::new(0.0, 0.0, 1.0);
        let p_in = penetration(&Vec3::new(3.0, 1.0, 5.0), &xr, &n);
        assert_eq!(p_in, 5.0);
        assert!(is_grasping(true, p_in, 10.0));
        assert!(is_grasping(true, -9.99, 10.0));
        assert!(!is_grasping(true, -10.01, 10.0));
        assert!(!is_grasping(false, 5.0, 10.0));
    }
}
