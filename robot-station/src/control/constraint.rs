//! The relative geometrical constraint, eq. (6)-(7).

use dexlink_common::{Mat3, Vec3};

/// eq. (6): `x_p,k = T_k T_{k-1}^{-1} x_g,k-1`, with the relative transform given as
/// `(R, t)` so that `T_k T_{k-1}^{-1} x = R x + t` (see [`super::iop::relative`]).
#[inline]
pub fn iop_target(rel: &(Mat3, Vec3), x_g_prev: &Vec3) -> Vec3 {
    rel.0 * x_g_prev + rel.1 // eq. (6)
}

/// eq. (7): keep the sliding (tangential) part of `x_o − x_p` and drop its part along the
/// contact normal: `x_g = x_o − {(x_o − x_p)·n} n`.
#[inline]
pub fn constrain(x_o: &Vec3, x_p: &Vec3, n: &Vec3) -> Vec3 {
    x_o - n * (x_o - x_p).dot(n) // eq. (7)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eq7_projects_out_the_normal_part_only() {
        let n = Vec3::new(0.0, 0.0, 1.0);
        let xg = constrain(&Vec3::new(3.0, 4.0, 12.0), &Vec3::new(0.0, 0.0, 0.0), &n);
        assert_eq!(xg, Vec3::new(3.0, 4.0, 0.0));
        let xp = iop_target(
            &(Mat3::identity(), Vec3::new(1.0, 0.0, 0.0)),
            &Vec3::new(0.0, 2.0, 0.0),
        );
        assert_eq!(xp, Vec3::new(1.0, 2.0, 0.0));
    }
}
