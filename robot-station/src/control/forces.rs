//! Grasp forces in equilibrium among the grasping fingers, and admittance.
//!
//! The paper takes its grasp forces from its ref. [6]: forces on the grasping fingers whose
//! resultant is in equilibrium at a target grasping strength. dexlink computes them as the
//! equilibrium forces closest to pressing along each contact normal at the target strength:
//!
//! ```text
//!   f⁰_i = w_i s n_i                         (strength s, ramp weight w_i ∈ [0, 1])
//!   minimise Σ |f_i − f⁰_i|² / w_i  subject to  G f = 0,   G = [ I … I ; [p_1 − c]× … [p_n − c]× ]
//!   ⇒  f = f⁰ − W Gᵀ (G W Gᵀ)⁻¹ G f⁰,   W = diag(w_i)
//! ```
//!
//! so net force and net moment are zero for any number of fingers, a finger ramping in or
//! out (small w_i) takes only a small share of the correction (no force steps), and where the normals
//! already balance (a pinch across a cylinder) the forces stay exactly along them. The moment
//! rows are scaled by the grasp size so that `G Gᵀ` is well conditioned; one refinement pass
//! brings the residual to round-off. The forces are then rescaled (which keeps equilibrium)
//! so that their mean normal component is the target strength. A finger joining or leaving
//! ramps its weight instead of stepping it (finger gaiting). Each force is checked against
//! the friction cone about its contact normal; a force that would pull flags the grasp
//! infeasible and is dropped.

use dexlink_common::{FingerId, FingerMap, MAX_FINGERS, Vec3};
use nalgebra::{SMatrix, SVector};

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
    /// Some finger would have to pull: its force was dropped, equilibrium is not exact.
    pub infeasible: bool,
    /// Some force is outside its friction cone.
    pub outside_cone: bool,
    /// The forces were capped at `MAX_FORCE_RATIO` × the strength.
    pub capped: bool,
}

/// The external load the grasping fingers carry together (the object's weight, a push from
/// outside), as a wrench they must apply on the object on top of the internal grasp forces:
/// force, N, and moment about the palm origin, N·mm (palm frame).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Load {
    pub force: Vec3,
    pub moment: Vec3,
}

/// No grasp force exceeds this multiple of the target strength.
pub const MAX_FORCE_RATIO: f64 = 2.5;

const COLS: usize = 3 * MAX_FINGERS;
type Grasp = SMatrix<f64, 6, COLS>;
type Forces = SVector<f64, COLS>;

/// The grasp matrix of the force-bearing fingers (`weight > 0`): `G = [I … I; [r_i]× …]` with
/// `r_i = (p_i − c)/size` about the weighted centroid `c`, moment rows scaled by the grasp
/// size so that `G Gᵀ` is well conditioned.
struct GraspGeometry {
    g: Grasp,
    wdiag: Forces,
    c: Vec3,
    size: f64,
    w_sum: f64,
    n: usize,
}

impl GraspGeometry {
    /// `None` with fewer than two force-bearing fingers.
    fn new(point: &FingerMap<Vec3>, weight: &FingerMap<f64>) -> Option<GraspGeometry> {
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
        if n < 2 {
            return None;
        }
        c /= w_sum;
        let mut size2 = 0.0;
        for (f, &w) in weight.iter() {
            if w > 0.0 {
                size2 += (point[f] - c).norm_squared();
            }
        }
        let size = (size2 / n as f64).sqrt().max(1e-6);
        let mut g = Grasp::zeros();
        let mut wdiag = Forces::zeros();
        for (f, &w) in weight.iter() {
            if w > 0.0 {
                let k = 3 * f.index();
                let r = (point[f] - c) / size;
                for a in 0..3 {
                    g[(a, k + a)] = 1.0;
                    wdiag[k + a] = w;
                }
                // rows 3..6: r × f
                g[(3, k + 1)] = -r.z;
                g[(3, k + 2)] = r.y;
                g[(4, k)] = r.z;
                g[(4, k + 2)] = -r.x;
                g[(5, k)] = -r.y;
                g[(5, k + 1)] = r.x;
            }
        }
        Some(GraspGeometry {
            g,
            wdiag,
            c,
            size,
            w_sum,
            n,
        })
    }
}

/// The internal part of per-finger forces `e` (its component with zero net force and zero
/// net moment): `e − W Gᵀ (G W Gᵀ)⁻¹ G e` over the force-bearing fingers; other fingers get
/// zero. With fewer than two bearing fingers nothing is internal: all zero.
pub fn internal_part(
    point: &FingerMap<Vec3>,
    weight: &FingerMap<f64>,
    e: &FingerMap<Vec3>,
    out: &mut FingerMap<Vec3>,
) {
    for o in out.as_mut_slice() {
        *o = Vec3::zeros();
    }
    let Some(geo) = GraspGeometry::new(point, weight) else {
        return;
    };
    let mut ev = Forces::zeros();
    for (f, &w) in weight.iter() {
        if w > 0.0 {
            put(&mut ev, f, &e[f]);
        }
    }
    let ev = project(&geo.g, &geo.wdiag, &ev);
    for (f, &w) in weight.iter() {
        if w > 0.0 {
            out[f] = at(&ev, f);
        }
    }
}

/// Finger `f`'s force in a stacked force vector.
#[inline]
fn at(v: &Forces, f: FingerId) -> Vec3 {
    let k = 3 * f.index();
    Vec3::new(v[k], v[k + 1], v[k + 2])
}

#[inline]
fn put(v: &mut Forces, f: FingerId, x: &Vec3) {
    let k = 3 * f.index();
    v[k] = x.x;
    v[k + 1] = x.y;
    v[k + 2] = x.z;
}

/// Equilibrium grasp forces. `weight[i] > 0` marks a force-bearing finger (its ramp weight),
/// `point` its contact point, `normal` its contact normal (toward the object). `load` is
/// the wrench the fingers must apply together on top of the internal forces: it is shared by
/// the least weighted-norm forces `f_L = W Gᵀ (G W Gᵀ)⁻¹ w_L`, so `G f = w_L` exactly (a
/// finger ramping in takes a small share), and the internal part alone is scaled to the
/// strength. `Load::default()` gives pure internal forces, `G f = 0`.
pub fn equilibrium(
    point: &FingerMap<Vec3>,
    normal: &FingerMap<Vec3>,
    weight: &FingerMap<f64>,
    strength_n: f64,
    friction_mu: f64,
    load: &Load,
    out: &mut FingerMap<FingerForce>,
) -> ForceSummary {
    let mut summary = ForceSummary::default();
    for o in out.as_mut_slice() {
        *o = FingerForce::default();
    }
    let Some(geo) = GraspGeometry::new(point, weight) else {
        // One finger alone cannot hold anything in equilibrium: no grasp force.
        summary.n = weight.as_slice().iter().filter(|&&w| w > 0.0).count();
        return summary;
    };
    summary.n = geo.n;
    let (c, size, w_sum) = (geo.c, geo.size, geo.w_sum);
    let mut g = geo.g;
    let wdiag = geo.wdiag;
    let mut f0 = Forces::zeros();
    for (f, &w) in weight.iter() {
        if w > 0.0 {
            put(&mut f0, f, &(normal[f] * (w * strength_n)));
        }
    }
    let mut fv = project(&g, &wdiag, &f0);
    // A finger that would have to pull cannot: drop it and balance the others once more.
    let mut dropped = false;
    for (f, &w) in weight.iter() {
        if w > 0.0 {
            let k = 3 * f.index();
            if at(&fv, f).dot(&normal[f]) < 0.0 {
                for a in 0..3 {
                    g[(a, k + a)] = 0.0;
                    f0[k + a] = 0.0;
                }
                for row in 3..6 {
                    for a in 0..3 {
                        g[(row, k + a)] = 0.0;
                    }
                }
                dropped = true;
            }
        }
    }
    if dropped {
        summary.infeasible = true;
        fv = project(&g, &wdiag, &f0);
    }
    // Rescale: mean normal component = target strength × mean weight.
    let mut pn_sum = 0.0;
    for (f, &w) in weight.iter() {
        if w > 0.0 {
            pn_sum += at(&fv, f).dot(&normal[f]);
        }
    }
    let scale = if pn_sum > 1e-12 {
        strength_n * w_sum / pn_sum
    } else {
        0.0
    };
    fv *= scale;
    // no internal force above MAX_FORCE_RATIO × the strength (a near-degenerate geometry
    // would otherwise ask one finger for many times it); scaling keeps equilibrium
    let mut f_max: f64 = 0.0;
    for (f, &w) in weight.iter() {
        if w > 0.0 {
            f_max = f_max.max(at(&fv, f).norm());
        }
    }
    if f_max > MAX_FORCE_RATIO * strength_n {
        fv *= MAX_FORCE_RATIO * strength_n / f_max;
        summary.capped = true;
    }
    if *load != Load::default() {
        let m_c = load.moment - c.cross(&load.force);
        let target = SVector::<f64, 6>::new(
            load.force.x,
            load.force.y,
            load.force.z,
            m_c.x / size,
            m_c.y / size,
            m_c.z / size,
        );
        fv += share(&g, &wdiag, &target);
    }
    let half_cone = friction_mu.atan();
    for (f, &w) in weight.iter() {
        if w > 0.0 {
            let fc = at(&fv, f);
            let len = fc.norm();
            let margin = if len > 1e-12 {
                half_cone - (fc.dot(&normal[f]) / len).clamp(-1.0, 1.0).acos()
            } else {
                0.0
            };
            if len > 1e-12 && margin < 0.0 {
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

/// `W Gᵀ` and the Cholesky factor of `G W Gᵀ + εI`, `ε = eps_rel · (trace + 1)`; `None`
/// where it does not factor.
fn factor(
    g: &Grasp,
    w: &Forces,
    eps_rel: f64,
) -> Option<(Grasp, nalgebra::Cholesky<f64, nalgebra::Const<6>>)> {
    let mut gw = *g;
    for (j, mut col) in gw.column_iter_mut().enumerate() {
        col *= w[j];
    }
    let gwgt = gw * g.transpose();
    let eps = eps_rel * (gwgt.trace() + 1.0);
    let ch = (gwgt + SMatrix::<f64, 6, 6>::identity() * eps).cholesky()?;
    Some((gw, ch))
}

/// `f⁰ − W Gᵀ (G W Gᵀ + εI)⁻¹ G f⁰`, refined once so the residual `G f` is at round-off.
fn project(g: &Grasp, w: &Forces, f0: &Forces) -> Forces {
    let Some((gw, ch)) = factor(g, w, 1e-13) else {
        return *f0;
    };
    let mut f = *f0 - gw.transpose() * ch.solve(&(g * f0));
    f -= gw.transpose() * ch.solve(&(g * f));
    f
}

/// `W Gᵀ (G W Gᵀ + εI)⁻¹ w`: the least weighted-norm forces whose net wrench is `w`, refined
/// once. Zero where `G W Gᵀ` is singular (no finger to share it).
fn share(g: &Grasp, w: &Forces, target: &SVector<f64, 6>) -> Forces {
    // ε larger than in `project`: with two fingers the moment about the line through them
    // is out of reach of point forces, and that component of `w` must come out as ~0, not
    // noise
    let Some((gw, ch)) = factor(g, w, 1e-9) else {
        return Forces::zeros();
    };
    let mut f = gw.transpose() * ch.solve(target);
    f += gw.transpose() * ch.solve(&(target - g * f));
    f
}

/// Move each ramp weight toward its target (1 in the grasping set, 0 out of it) by at most
/// `step`. A finger that bears no force (no contact, no contact grace) drops to zero at once:
/// there is nothing to push on. A bearing finger whose contact is not measured on this tick
/// (held by its grace) does not ramp up: a one-tick tap must not become a force the others
/// balance.
pub fn ramp(
    weight: &mut FingerMap<f64>,
    grasping: &FingerMap<bool>,
    bearing: &FingerMap<bool>,
    measured: &FingerMap<bool>,
    step: f64,
) {
    for (i, w) in weight.as_mut_slice().iter_mut().enumerate() {
        let target = if grasping.as_slice()[i] { 1.0 } else { 0.0 };
        if !bearing.as_slice()[i] {
            *w = 0.0;
        } else if *w < target {
            if measured.as_slice()[i] {
                *w = (*w + step).min(target);
            }
        } else {
            *w = (*w - step).max(target);
        }
    }
}

/// Admittance, paper III-A: `x_cmd = x_g + K_p (f_cmd − f_act)`, with the displacement
/// saturated at `max_mm`.
#[inline]
pub fn admittance(x_g: &Vec3, f_cmd: &Vec3, f_act: &Vec3, kp_mm_per_n: f64, max_mm: f64) -> Vec3 {
    x_g + admittance_displacement(f_cmd, f_act, kp_mm_per_n, max_mm)
}

/// The admittance displacement alone, `K_p (f_cmd − f_act)`, saturated at `max_mm`, mm.
pub fn admittance_displacement(f_cmd: &Vec3, f_act: &Vec3, kp_mm_per_n: f64, max_mm: f64) -> Vec3 {
    let mut disp = (f_cmd - f_act) * kp_mm_per_n;
    let len = disp.norm();
    if len > max_mm {
        disp *= max_mm / len;
    }
    disp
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
            let s = equilibrium(&point, &normal, &weight, strength, 0.5, &Load::default(), &mut out);
            let (f, m) = net(&out, &point);
            // Equilibrium holds whatever the geometry, after any infeasible finger is dropped.
            prop_assert!(f.norm() < 1e-9, "net force {}", f.norm());
            prop_assert!(m.norm() < 1e-9 * (1.0 + 100.0 * strength), "net moment {}", m.norm());
            // Nobody pulls.
            for i in 0..n {
                prop_assert!(out.as_slice()[i].f_cmd.dot(&normal.as_slice()[i]) >= -1e-9);
            }
            if !s.infeasible && !s.capped {
                let mean_pn: f64 = (0..n).map(|i| out.as_slice()[i].f_cmd.dot(&normal.as_slice()[i])).sum::<f64>();
                let target: f64 = ws[..n].iter().sum::<f64>() * strength;
                prop_assert!((mean_pn - target).abs() < 1e-9 * (1.0 + target));
            }
        }
    }

    proptest! {
        #[test]
        fn a_load_is_carried_exactly_and_internal_part_has_no_net_wrench(
            pts in proptest::collection::vec(arb_point(), 3..=5),
            ws in proptest::collection::vec(0.05f64..1.0, 5),
            lf in [-2.0f64..2.0, -2.0f64..2.0, -2.0f64..2.0],
            lm in [-50.0f64..50.0, -50.0f64..50.0, -50.0f64..50.0],
            es in proptest::collection::vec([-3.0f64..3.0, -3.0f64..3.0, -3.0f64..3.0], 5),
        ) {
            let n = pts.len();
            let mut point = FingerMap::splat(n, Vec3::zeros());
            let mut weight = FingerMap::splat(n, 0.0);
            let mut e = FingerMap::splat(n, Vec3::zeros());
            for i in 0..n {
                point.as_mut_slice()[i] = Vec3::from(pts[i]);
                weight.as_mut_slice()[i] = ws[i];
                e.as_mut_slice()[i] = Vec3::from(es[i]);
            }
            // three or more points not on one line: any wrench can be carried
            let (a, b, c) = (point.as_slice()[0], point.as_slice()[1], point.as_slice()[2]);
            prop_assume!((b - a).cross(&(c - a)).norm() > 100.0);
            let centre = point.as_slice().iter().sum::<Vec3>() / n as f64;
            let mut normal = FingerMap::splat(n, Vec3::z());
            for i in 0..n {
                let d = centre - point.as_slice()[i];
                if d.norm() > 1e-6 { normal.as_mut_slice()[i] = d.normalize(); }
            }
            let load = Load { force: Vec3::from(lf), moment: Vec3::from(lm) };
            let mut out = FingerMap::splat(n, FingerForce::default());
            let mut plain = FingerMap::splat(n, FingerForce::default());
            let s = equilibrium(&point, &normal, &weight, 3.0, 0.5, &load, &mut out);
            equilibrium(&point, &normal, &weight, 3.0, 0.5, &Load::default(), &mut plain);
            if !s.infeasible {
                let (f, m) = net(&out, &point);
                prop_assert!((f - load.force).norm() < 1e-6, "net force {f} vs {}", load.force);
                prop_assert!((m - load.moment).norm() < 1e-4, "net moment {m} vs {}", load.moment);
                // the load share is what the load adds: the internal part is unchanged
                let mut d = FingerMap::splat(n, Vec3::zeros());
                for i in 0..n {
                    d.as_mut_slice()[i] = out.as_slice()[i].f_cmd - plain.as_slice()[i].f_cmd;
                }
                let mut di = FingerMap::splat(n, Vec3::zeros());
                internal_part(&point, &weight, &d, &mut di);
                for i in 0..n {
                    prop_assert!(di.as_slice()[i].norm() < 1e-6);
                }
            }
            // internal part: zero net wrench, and idempotent
            let mut ei = FingerMap::splat(n, Vec3::zeros());
            internal_part(&point, &weight, &e, &mut ei);
            let mut f = Vec3::zeros();
            let mut m = Vec3::zeros();
            for i in 0..n {
                f += ei.as_slice()[i];
                m += point.as_slice()[i].cross(&ei.as_slice()[i]);
            }
            prop_assert!(f.norm() < 1e-8 && m.norm() < 1e-6, "net {f} {m}");
            let mut eii = FingerMap::splat(n, Vec3::zeros());
            internal_part(&point, &weight, &ei, &mut eii);
            for i in 0..n {
                prop_assert!((eii.as_slice()[i] - ei.as_slice()[i]).norm() < 1e-8);
            }
        }
    }

    #[test]
    fn tripod_on_a_cylinder_presses_along_the_normals() {
        // thumb on one side of a 30 mm handle (axis along y), index and middle on the other
        let mut point = FingerMap::splat(3, Vec3::zeros());
        point.as_mut_slice()[0] = Vec3::new(-15.0, 0.0, 0.0);
        point.as_mut_slice()[1] = Vec3::new(15.0, 11.0, 0.0);
        point.as_mut_slice()[2] = Vec3::new(15.0, -11.0, 0.0);
        let mut normal = FingerMap::splat(3, Vec3::x());
        normal.as_mut_slice()[1] = -Vec3::x();
        normal.as_mut_slice()[2] = -Vec3::x();
        let weight = FingerMap::splat(3, 1.0);
        let mut out = FingerMap::splat(3, FingerForce::default());
        let s = equilibrium(
            &point,
            &normal,
            &weight,
            3.0,
            0.5,
            &Load::default(),
            &mut out,
        );
        assert!(!s.infeasible && !s.outside_cone);
        // along the normals, balanced, mean normal force 3 N
        assert!((out.as_slice()[0].f_cmd - Vec3::new(4.5, 0.0, 0.0)).norm() < 1e-9);
        assert!((out.as_slice()[1].f_cmd - Vec3::new(-2.25, 0.0, 0.0)).norm() < 1e-9);
        assert!((out.as_slice()[2].f_cmd - Vec3::new(-2.25, 0.0, 0.0)).norm() < 1e-9);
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
        let s = equilibrium(
            &point,
            &normal,
            &weight,
            3.0,
            0.5,
            &Load::default(),
            &mut out,
        );
        assert_eq!(s.n, 2);
        assert!((out.as_slice()[0].f_cmd - Vec3::new(0.0, -3.0, 0.0)).norm() < 1e-12);
        assert!((out.as_slice()[2].f_cmd - Vec3::new(0.0, 3.0, 0.0)).norm() < 1e-12);
        assert_eq!(out.as_slice()[1].f_cmd, Vec3::zeros());
        assert!(!s.outside_cone);
        // A normal 45° off with μ = 0.5 (cone half-angle 26.6°) is outside the cone.
        normal.as_mut_slice()[0] = Vec3::new(1.0, -1.0, 0.0).normalize();
        let s = equilibrium(
            &point,
            &normal,
            &weight,
            3.0,
            0.5,
            &Load::default(),
            &mut out,
        );
        assert!(s.outside_cone && out.as_slice()[0].cone_margin < 0.0);
    }

    #[test]
    fn ramp_is_bounded_and_contact_loss_is_immediate() {
        let mut w = FingerMap::splat(3, 0.0);
        let g = FingerMap::splat(3, true);
        let mut c = FingerMap::splat(3, true);
        ramp(&mut w, &g, &c, &c, 0.1);
        assert_eq!(w.as_slice(), &[0.1, 0.1, 0.1]);
        c.as_mut_slice()[1] = false;
        ramp(&mut w, &g, &c, &c, 0.1);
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
