//! Grasp forces in equilibrium among the grasping fingers, and admittance.
//!
//! Following the internal-force scheme of the paper's ref. [6], each force-bearing finger
//! pushes from its contact point toward the weight-averaged centre `c` of the contact points. All such forces
//! pass through `c`, so their moment about `c` is zero by construction; their magnitudes are
//! chosen as the closest (least squares) to the targets `t_i = w_i · s` (strength `s`, ramp
//! weight `w_i ∈ [0, 1]`) that makes the net force exactly zero:
//!
//! ```text
//!   minimise Σ (s_i − t_i)²  subject to  Σ s_i û_i = 0
//!   ⇒  s = t − Uᵀ (U Uᵀ)⁺ U t,    U = (û_1 … û_n)
//! ```
//!
//! then rescaled (which keeps equilibrium) so that the mean magnitude is the target
//! strength. Two fingers get equal and opposite forces; a finger joining or leaving the set
//! ramps its weight instead of stepping it (finger gaiting). Each force is checked against
//! the friction cone about its contact normal.

use dexlink_common::{FingerMap, Mat3, Vec3};

/// Result of the grasp force calculation for one finger.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct FingerForce {
    /// Force command on the object, N.
    pub f_cmd: Vec3,
    /// Friction-cone margin: atan(μ) minus the angle between f_cmd and the normal, rad
    /// (negative: outside the cone). Zero when the finger bears no force.
    pub cone_margin: f64,
}

/// Summary of a grasp force calculation.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct ForceSummary {
    /// Fingers bearing force.
    pub n: usize,
    /// A magnitude came out negative and was clamped: equilibrium is not exact.
    pub infeasible: bool,
    /// Some force is outside its friction cone.
    pub outside_cone: bool,
}

/// Equilibrium grasp forces. `weight[i] > 0` marks a force-bearing finger (its ramp weight),
/// `point` its contact point, `normal` its contact normal (toward the object).
pub fn equilibrium(
    point: &FingerMap<Vec3>,
    normal: &FingerMap<Vec3>,
    weight: &FingerMap<f64>,
    strength_n: f64,
    friction_mu: f64,
    out: &mut FingerMap<FingerForce>,
) -> ForceSummary {
    let mut summary = ForceSummary::default();
    for o in out.as_mut_slice() {
        *o = FingerForce::default();
    }
    // Weighted centre: a finger ramping in or out moves it continuously, so no force
    // direction steps when the set changes.
    let mut c = Vec3::zeros();
    let mut n = 0usize;
    let mut w_sum = 0.0;
    for (f, &w) in weight.iter() {
        if w > 0.0 {
            c += point[f] * w;
            w_sum += w;
            n += 1;
        }
    }
    summary.n = n;
    if n < 2 {
        // One finger alone cannot hold anything in equilibrium: no grasp force.
        return summary;
    }
    c /= w_sum;
    let mut dir = FingerMap::splat(point.len(), Vec3::zeros());
    let mut m = Mat3::zeros();
    let mut v = Vec3::zeros();
    let mut t_sum = 0.0;
    for (f, &w) in weight.iter() {
        if w > 0.0 {
            let to_c = c - point[f];
            let len = to_c.norm();
            // A finger at the centre has no inward direction: use its contact normal.
            let u = if len > 1e-9 { to_c / len } else { normal[f] };
            dir[f] = u;
            let t = w * strength_n;
            m += u * u.transpose();
            v += u * t;
            t_sum += t;
        }
    }
    let lambda = pinv_sym(&m) * v;
    let mut s_sum = 0.0;
    let mut s = FingerMap::splat(point.len(), 0.0);
    for (f, &w) in weight.iter() {
        if w > 0.0 {
            let mut si = w * strength_n - dir[f].dot(&lambda);
            if si < 0.0 {
                summary.infeasible = true;
                si = 0.0;
            }
            s[f] = si;
            s_sum += si;
        }
    }
    let scale = if s_sum > 1e-12 { t_sum / s_sum } else { 0.0 };
    let half_cone = friction_mu.atan();
    for (f, &w) in weight.iter() {
        if w > 0.0 {
            let fc = dir[f] * (s[f] * scale);
            let angle = dir[f].dot(&normal[f]).clamp(-1.0, 1.0).acos();
            let margin = half_cone - angle;
            if margin < 0.0 {
                summary.outside_cone = true;
            }
            out[f] = FingerForce {
                f_cmd: fc,
                cone_margin: margin,
            };
        }
    }
    summary
}

/// Pseudo-inverse of a symmetric positive semi-definite 3×3 matrix.
fn pinv_sym(m: &Mat3) -> Mat3 {
    let eig = m.symmetric_eigen();
    let max = eig.eigenvalues.max().max(0.0);
    let mut out = Mat3::zeros();
    for k in 0..3 {
        let l = eig.eigenvalues[k];
        if l > 1e-10 * max.max(1e-300) {
            let e = eig.eigenvectors.column(k);
            out += e * e.transpose() / l;
        }
    }
    out
}

/// Move each ramp weight toward its target (1 in the grasping set, 0 out of it) by at most
/// `step`. A finger that lost contact drops to zero at once: there is nothing to push on.
pub fn ramp(
    weight: &mut FingerMap<f64>,
    grasping: &FingerMap<bool>,
    in_contact: &FingerMap<bool>,
    step: f64,
) {
    for (i, w) in weight.as_mut_slice().iter_mut().enumerate() {
        let target = if grasping.as_slice()[i] { 1.0 } else { 0.0 };
        if !in_contact.as_slice()[i] {
            *w = 0.0;
        } else if *w < target {
            *w = (*w + step).min(target);
        } else {
            *w = (*w - step).max(target);
        }
    }
}

/// Admittance, paper III-A: `x_cmd = x_g + K_p (f_cmd − f_act)`, with the displacement
/// saturated at `max_mm`.
#[inline]
pub fn admittance(x_g: &Vec3, f_cmd: &Vec3, f_act: &Vec3, kp_mm_per_n: f64, max_mm: f64) -> Vec3 {
    let mut disp = (f_cmd - f_act) * kp_mm_per_n;
    let len = disp.norm();
    if len > max_mm {
        disp *= max_mm / len;
    }
    x_g + disp
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn net(out: &FingerMap<FingerForce>, point: &FingerMap<Vec3>) -> (Vec3, Vec3) {
        let mut f = Vec3::zeros();
        let mut m = Vec3::zeros();
        for (i, o) in out.iter() {
            f += o.f_cmd;
            m += point[i].cross(&o.f_cmd);
        }
        (f, m)
    }

    fn arb_point() -> impl Strategy<Value = [f64; 3]> {
        [-60.0f64..60.0, -60.0f64..60.0, -60.0f64..60.0]
    }

    proptest! {
        #[test]
        fn forces_balance_for_two_three_and_n(
            pts in proptest::collection::vec(arb_point(), 2..=5),
            ws in proptest::collection::vec(0.05f64..1.0, 5),
            strength in 0.5f64..10.0,
        ) {
            let n = pts.len();
            let mut point = FingerMap::splat(n, Vec3::zeros());
            let mut weight = FingerMap::splat(n, 0.0);
            for i in 0..n {
                point.as_mut_slice()[i] = Vec3::from(pts[i]);
                weight.as_mut_slice()[i] = ws[i];
            }
            // Normals toward the centre: the usual case of a convex object between the fingers.
            let c = point.as_slice().iter().sum::<Vec3>() / n as f64;
            let mut normal = FingerMap::splat(n, Vec3::z());
            for i in 0..n {
                let d = c - point.as_slice()[i];
                if d.norm() > 1e-6 { normal.as_mut_slice()[i] = d.normalize(); }
            }
            let mut out = FingerMap::splat(n, FingerForce::default());
            let s = equilibrium(&point, &normal, &weight, strength, 0.5, &mut out);
            let (f, m) = net(&out, &point);
            // Two or three contacts always admit a solution; four or more may not.
            prop_assert!(!s.infeasible || n >= 4);
            if !s.infeasible {
                prop_assert!(f.norm() < 1e-9, "net force {}", f.norm());
                // moments about the origin vanish too (forces meet at c and sum to zero)
                prop_assert!(m.norm() < 1e-7, "net moment {}", m.norm());
                let mean: f64 = out.as_slice().iter().map(|o| o.f_cmd.norm()).sum::<f64>() / n as f64;
                let target: f64 = ws[..n].iter().sum::<f64>() * strength / n as f64;
                prop_assert!((mean - target).abs() < 1e-9 * (1.0 + target));
            }
        }
    }

    #[test]
    fn pinch_is_equal_and_opposite_at_target_strength() {
        let mut point = FingerMap::splat(3, Vec3::zeros());
        point.as_mut_slice()[2] = Vec3::new(0.0, -30.0, 0.0);
        let mut weight = FingerMap::splat(3, 0.0);
        weight.as_mut_slice()[0] = 1.0;
        weight.as_mut_slice()[2] = 1.0;
        let mut normal = FingerMap::splat(3, Vec3::zeros());
        normal.as_mut_slice()[0] = -Vec3::y();
        normal.as_mut_slice()[2] = Vec3::y();
        let mut out = FingerMap::splat(3, FingerForce::default());
        let s = equilibrium(&point, &normal, &weight, 3.0, 0.5, &mut out);
        assert_eq!(s.n, 2);
        assert!((out.as_slice()[0].f_cmd - Vec3::new(0.0, -3.0, 0.0)).norm() < 1e-12);
        assert!((out.as_slice()[2].f_cmd - Vec3::new(0.0, 3.0, 0.0)).norm() < 1e-12);
        assert_eq!(out.as_slice()[1].f_cmd, Vec3::zeros());
        assert!(!s.outside_cone);
        // A normal 45° off with μ = 0.5 (cone half-angle 26.6°) is outside the cone.
        normal.as_mut_slice()[0] = Vec3::new(1.0, -1.0, 0.0).normalize();
        let s = equilibrium(&point, &normal, &weight, 3.0, 0.5, &mut out);
        assert!(s.outside_cone && out.as_slice()[0].cone_margin < 0.0);
    }

    #[test]
    fn ramp_is_bounded_and_contact_loss_is_immediate() {
        let mut w = FingerMap::splat(3, 0.0);
        let g = FingerMap::splat(3, true);
        let mut c = FingerMap::splat(3, true);
        ramp(&mut w, &g, &c, 0.1);
        assert_eq!(w.as_slice(), &[0.1, 0.1, 0.1]);
        c.as_mut_slice()[1] = false;
        ramp(&mut w, &g, &c, 0.1);
        assert_eq!(w.as_slice()[1], 0.0);
        assert!((w.as_slice()[0] - 0.2).abs() < 1e-15);
    }

    #[test]
    fn admittance_saturates() {
        let x = admittance(
            &Vec3::zeros(),
            &Vec3::new(3.0, 0.0, 0.0),
            &Vec3::new(1.0, 0.0, 0.0),
            1.0,
            10.0,
        );
        assert_eq!(x, Vec3::new(2.0, 0.0, 0.0));
        let x = admittance(
            &Vec3::zeros(),
            &Vec3::new(30.0, 0.0, 0.0),
            &Vec3::zeros(),
            1.0,
            8.0,
        );
        assert!((x.norm() - 8.0).abs() < 1e-12);
    }
}
