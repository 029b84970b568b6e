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

use dexlink_common::{FingerMap, MAX_FINGERS, Vec3};
use nalgebra::{Matrix3, SVector};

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

/// Per-finger forces, indexed by finger (zero for a finger that bears none).
type Forces = [Vec3; MAX_FINGERS];
/// A net wrench `[force; moment / size]` in the scaled frame of [`GraspGeometry`].
type Wrench6 = SVector<f64, 6>;

/// The grasp matrix of the force-bearing fingers (`weight > 0`), `G = [I … I; [r_i]× …]`
/// with `r_i = (p_i − c)/size` about the weighted centroid `c`, moment rows scaled by the
/// grasp size so that `G W Gᵀ` is well conditioned. Held as its columns' `r_i`, `w_i` and
/// which fingers take part (`active`): `G f`, `W Gᵀ λ` and `G W Gᵀ` are then sums over the
/// fingers of 3-vector operations (`G W Gᵀ = Σ w_i [I, −[r_i]×; [r_i]×, |r_i|² I − r_i r_iᵀ]`,
/// solved as in [`Factor`]), not products of 6 × 15 matrices.
struct GraspGeometry {
    r: [Vec3; MAX_FINGERS],
    w: [f64; MAX_FINGERS],
    active: [bool; MAX_FINGERS],
    c: Vec3,
    size: f64,
    w_sum: f64,
    n: usize,
}

/// `G W Gᵀ + εI = [a I, −[s]×; [s]×, M + εI]` (`a = Σ w_i + ε`, `s = Σ w_i r_i`, zero
/// until a finger is dropped), solved by its Schur complement
/// `S = M + εI + [s]×[s]× / a` (symmetric positive definite, factored by Cholesky).
struct Factor {
    a: f64,
    s: Vec3,
    schur: nalgebra::Cholesky<f64, nalgebra::Const<3>>,
}

impl Factor {
    /// `(G W Gᵀ + εI)⁻¹ b`: `y = S⁻¹ (b_m − s × b_f / a)`, `x = (b_f + s × y) / a`.
    fn solve(&self, b: &Wrench6) -> Wrench6 {
        let bf = Vec3::new(b[0], b[1], b[2]);
        let bm = Vec3::new(b[3], b[4], b[5]);
        let y = self.schur.solve(&(bm - self.s.cross(&bf) / self.a));
        let x = (bf + self.s.cross(&y)) / self.a;
        Wrench6::new(x.x, x.y, x.z, y.x, y.y, y.z)
    }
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
        let mut geo = GraspGeometry {
            r: [Vec3::zeros(); MAX_FINGERS],
            w: [0.0; MAX_FINGERS],
            active: [false; MAX_FINGERS],
            c,
            size,
            w_sum,
            n,
        };
        for (f, &w) in weight.iter() {
            if w > 0.0 {
                let k = f.index();
                geo.r[k] = (point[f] - c) / size;
                geo.w[k] = w;
                geo.active[k] = true;
            }
        }
        Some(geo)
    }

    /// `G f`: the net force and the net (scaled) moment of the active fingers' forces.
    fn wrench(&self, f: &Forces) -> Wrench6 {
        let mut force = Vec3::zeros();
        let mut moment = Vec3::zeros();
        for k in 0..MAX_FINGERS {
            if self.active[k] {
                force += f[k];
                moment += self.r[k].cross(&f[k]);
            }
        }
        Wrench6::new(force.x, force.y, force.z, moment.x, moment.y, moment.z)
    }

    /// `f += a · W Gᵀ λ`: finger i gets `a w_i (λ_f + λ_m × r_i)`.
    fn add_wgt(&self, lambda: &Wrench6, a: f64, f: &mut Forces) {
        let lf = Vec3::new(lambda[0], lambda[1], lambda[2]);
        let lm = Vec3::new(lambda[3], lambda[4], lambda[5]);
        for k in 0..MAX_FINGERS {
            if self.active[k] {
                f[k] += (lf + lm.cross(&self.r[k])) * (a * self.w[k]);
            }
        }
    }

    /// `G W Gᵀ + εI` factored, `ε = eps_rel · (trace + 1)`; `None` where it does not factor.
    fn factor(&self, eps_rel: f64) -> Option<Factor> {
        let mut sw = 0.0;
        let mut s = Vec3::zeros();
        let mut m = Matrix3::zeros();
        for k in 0..MAX_FINGERS {
            if self.active[k] {
                let (w, r) = (self.w[k], self.r[k]);
                sw += w;
                s += r * w;
                m += (Matrix3::identity() * r.norm_squared() - r * r.transpose()) * w;
            }
        }
        let eps = eps_rel * (3.0 * sw + m.trace() + 1.0);
        let a = sw + eps;
        if !(a > 0.0) {
            return None;
        }
        let schur = m
            + Matrix3::identity() * eps
            + (s * s.transpose() - Matrix3::identity() * s.norm_squared()) / a;
        Some(Factor {
            a,
            s,
            schur: schur.cholesky()?,
        })
    }

    /// Take finger `k` out of `G` (a finger that would have to pull).
    fn drop_finger(&mut self, k: usize) {
        self.active[k] = false;
    }

    /// `f⁰ − W Gᵀ (G W Gᵀ + εI)⁻¹ G f⁰`, refined once so the residual `G f` is at round-off.
    /// Fingers out of `G` get zero.
    fn project(&self, f0: &Forces) -> Forces {
        let mut f = [Vec3::zeros(); MAX_FINGERS];
        for k in 0..MAX_FINGERS {
            if self.active[k] {
                f[k] = f0[k];
            }
        }
        let Some(ch) = self.factor(1e-13) else {
            return f;
        };
        for _ in 0..2 {
            let lambda = ch.solve(&self.wrench(&f));
            self.add_wgt(&lambda, -1.0, &mut f);
        }
        f
    }

    /// `W Gᵀ (G W Gᵀ + εI)⁻¹ w`: the least weighted-norm forces whose net wrench is `w`,
    /// refined once. Zero where `G W Gᵀ` is singular (no finger to share it).
    fn share(&self, target: &Wrench6) -> Forces {
        let mut f = [Vec3::zeros(); MAX_FINGERS];
        // ε larger than in `project`: with two fingers the moment about the line through
        // them is out of reach of point forces, and that component of `w` must come out as
        // ~0, not noise
        let Some(ch) = self.factor(1e-9) else {
            return f;
        };
        self.add_wgt(&ch.solve(target), 1.0, &mut f);
        let residual = target - self.wrench(&f);
        self.add_wgt(&ch.solve(&residual), 1.0, &mut f);
        f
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
    let mut ev = [Vec3::zeros(); MAX_FINGERS];
    for (f, _) in weight.iter() {
        ev[f.index()] = e[f];
    }
    let ev = geo.project(&ev);
    for (f, &w) in weight.iter() {
        if w > 0.0 {
            out[f] = ev[f.index()];
        }
    }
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
    let Some(mut geo) = GraspGeometry::new(point, weight) else {
        // One finger alone cannot hold anything in equilibrium: no grasp force.
        summary.n = weight.as_slice().iter().filter(|&&w| w > 0.0).count();
        return summary;
    };
    summary.n = geo.n;
    let (c, size, w_sum) = (geo.c, geo.size, geo.w_sum);
    let mut f0 = [Vec3::zeros(); MAX_FINGERS];
    for (f, &w) in weight.iter() {
        if w > 0.0 {
            f0[f.index()] = normal[f] * (w * strength_n);
        }
    }
    let mut fv = geo.project(&f0);
    // A finger that would have to pull cannot: drop it and balance the others once more.
    let mut dropped = false;
    for (f, &w) in weight.iter() {
        if w > 0.0 && fv[f.index()].dot(&normal[f]) < 0.0 {
            geo.drop_finger(f.index());
            dropped = true;
        }
    }
    if dropped {
        summary.infeasible = true;
        fv = geo.project(&f0);
    }
    // Rescale: mean normal component = target strength × mean weight.
    let mut pn_sum = 0.0;
    for (f, &w) in weight.iter() {
        if w > 0.0 {
            pn_sum += fv[f.index()].dot(&normal[f]);
        }
    }
    let scale = if pn_sum > 1e-12 {
        strength_n * w_sum / pn_sum
    } else {
        0.0
    };
    // no internal force above MAX_FORCE_RATIO × the strength (a near-degenerate geometry
    // would otherwise ask one finger for many times it); scaling keeps equilibrium
    let mut f_max: f64 = 0.0;
    for v in &mut fv {
        *v *= scale;
        f_max = f_max.max(v.norm());
    }
    if f_max > MAX_FORCE_RATIO * strength_n {
        for v in &mut fv {
            *v *= MAX_FORCE_RATIO * strength_n / f_max;
        }
        summary.capped = true;
    }
    if *load != Load::default() {
        let m_c = load.moment - c.cross(&load.force);
        let target = Wrench6::new(
            load.force.x,
            load.force.y,
            load.force.z,
            m_c.x / size,
            m_c.y / size,
            m_c.z / size,
        );
        let fl = geo.share(&target);
        for k in 0..MAX_FINGERS {
            fv[k] += fl[k];
        }
    }
    let half_cone = friction_mu.atan();
    for (f, &w) in weight.iter() {
        if w > 0.0 {
            let fc = fv[f.index()];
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
