//! Inverse kinematics of one 3-DOF finger, called once per finger on every control tick.
//!
//! First in closed form ([`analytic`]): the abduction from the target's bearing about the
//! base z axis, the PIP from the target's distance to the MCP (one safeguarded Newton
//! search, the DIP coupled), the MCP from the remaining angle in the finger's plane. Where
//! that has no answer inside the joint limits, or lands far from the warm start (another
//! branch of the solution), projected Levenberg-Marquardt on the position Jacobian takes
//! over ([`solve_lm`]): joint limits enforced at every step, warm-started, bounded
//! iterations; an unreachable target converges to the nearest reachable point found and is
//! flagged.

use crate::{FingerModel, Mat3, Vec3};
use serde::{Deserialize, Serialize};

/// IK settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IkConfig {
    /// Most iterations per call (each is one FK + Jacobian + 3×3 solve).
    pub max_iters: u32,
    /// Stop when the position error is below this, mm.
    pub tolerance_mm: f64,
    /// A final error above this flags the target unreachable, mm.
    pub unreachable_mm: f64,
}

impl Default for IkConfig {
    fn default() -> Self {
        IkConfig {
            max_iters: 30,
            tolerance_mm: 1e-4,
            unreachable_mm: 0.5,
        }
    }
}

/// A stalled joint this close to a limit counts as at it (restart rule in [`solve`]), rad.
const NEAR_LIMIT_RAD: f64 = 1e-3;

/// Result of one IK call.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IkResult {
    pub q: [f64; 3],
    /// Remaining position error, mm.
    pub error_mm: f64,
    /// Levenberg-Marquardt iterations; 0 when the closed form answered.
    pub iterations: u32,
    pub unreachable: bool,
}

/// A closed-form answer further than this from the warm start in any joint is another
/// branch of the solution: Levenberg-Marquardt from the warm start decides instead, rad.
const BRANCH_RAD: f64 = 0.5;

/// Solve `FK(q) = target` for one finger from the warm start `q0`: in closed form where the
/// target is reachable inside the limits near the warm start, else by [`solve_lm`].
pub fn solve(finger: &FingerModel, target: &Vec3, q0: &[f64; 3], cfg: &IkConfig) -> IkResult {
    analytic(finger, target, q0, cfg).unwrap_or_else(|| solve_lm(finger, target, q0, cfg))
}

/// The closed-form solution, `None` where there is none inside the limits within
/// [`BRANCH_RAD`] of the warm start, or where its error (checked by forward kinematics)
/// is above the tolerance.
///
/// In the base frame the tip is `Rz(q_abd) (a, 0, b)` with, in the finger's plane,
/// `(a, −b) = R(q_mcp) F(q_pip)`, `F(θ) = (L0 + L1 cos θ + L2 cos kθ, L1 sin θ + L2 sin kθ)`,
/// `k = 1 + dip_ratio`; `|F(q_pip)|` is the target's distance from the MCP.
pub fn analytic(
    finger: &FingerModel,
    target: &Vec3,
    q0: &[f64; 3],
    cfg: &IkConfig,
) -> Option<IkResult> {
    use std::f64::consts::PI;
    let local = finger.base_rotation.transpose() * (target - finger.base_position);
    // (no overflow at hand scale: plain sqrt, not the slower exact hypot)
    let rho = (local.x * local.x + local.y * local.y).sqrt();
    if !(rho > 1e-9) {
        return None; // on the abduction axis: every abduction angle reaches it
    }
    let [lim0, lim1, lim2] = finger.limits;
    let bearing = local.y.atan2(local.x);
    // the finger's plane points toward the target (a > 0) or away from it (a < 0)
    let wrap = |x: f64| {
        if x > PI {
            x - 2.0 * PI
        } else if x <= -PI {
            x + 2.0 * PI
        } else {
            x
        }
    };
    let mut abd = None;
    for (q, a) in [(bearing, rho), (wrap(bearing - PI), -rho)] {
        if q >= lim0[0] && q <= lim0[1] && (q - q0[0]).abs() < BRANCH_RAD {
            abd = Some((q, a));
        }
    }
    let (qa, a) = abd?;
    let (u, v) = (a, -local.z);
    let d2 = u * u + v * v;
    let [l0, l1, l2] = finger.links;
    let r = finger.dip_ratio;
    let k = 1.0 + r;
    // h(θ) = |F(θ)|² − d², h'(θ), F(θ) and F'(θ); sin/cos of kθ = θ + rθ by the angle sum
    let h = |t: f64| {
        let (s1, c1) = t.sin_cos();
        let (sr, cr) = (r * t).sin_cos();
        let (sk, ck) = (s1 * cr + c1 * sr, c1 * cr - s1 * sr);
        let f2 = l0 * l0 + l1 * l1 + l2 * l2 + 2.0 * (l0 * l1 * c1 + l0 * l2 * ck + l1 * l2 * cr);
        let df = -2.0 * (l0 * l1 * s1 + k * l0 * l2 * sk + r * l1 * l2 * sr);
        let f = (l0 + l1 * c1 + l2 * ck, l1 * s1 + l2 * sk);
        let fd = (-l1 * s1 - k * l2 * sk, l1 * c1 + k * l2 * ck);
        (f2 - d2, df, f, fd)
    };
    // |h''| ≤ h2max: after a last Newton step δ the residual |h| is at most h2max δ² / 2
    let h2max = 2.0 * (l0 * l1 + k * k * l0 * l2 + r * r * l1 * l2);
    // Newton from the warm start: it converges to the root nearest the warm start (the
    // branch Levenberg-Marquardt would take). At the straight finger h' vanishes: start a
    // little inside. A step that would leave the PIP's limits goes half way to the limit
    // instead (near the straight finger h' is small and a full step overshoots; found by the
    // property test below). A search that does not settle gives the answer to
    // Levenberg-Marquardt.
    let (lo, hi) = (lim2[0], lim2[1]);
    let mut t = q0[2].clamp(lo, hi);
    let mut answer = None;
    for i in 0..24 {
        let (ht, dt, f, fd) = h(t);
        if !(dt.abs() > 1e-6 * d2.max(1.0)) {
            if i > 0 {
                return None;
            }
            t = lo + 0.1 * (hi - lo);
            continue;
        }
        let mut step = ht / dt;
        if !(step.is_finite()) {
            return None;
        }
        // a halved step is no Newton step: the residual bound below needs a full one
        let full = t - step >= lo && t - step <= hi;
        if t - step < lo {
            step = 0.5 * (t - lo);
        } else if t - step > hi {
            step = 0.5 * (t - hi);
        }
        t -= step;
        if full && step.abs() < 1e-7 {
            // F at the stepped angle to first order (off by O(δ²): ~1e-12 mm)
            answer = Some((t, step, (f.0 - fd.0 * step, f.1 - fd.1 * step)));
            break;
        }
    }
    let (q_pip, step, (fx, fy)) = answer?;
    // R(q_mcp) F = (u, v): q_mcp = atan2(v, u) − atan2(fy, fx), as one atan2
    let q_mcp = (v * fx - u * fy).atan2(u * fx + v * fy);
    if !(q_mcp >= lim1[0] && q_mcp <= lim1[1]) {
        return None;
    }
    let q = [qa, q_mcp, q_pip];
    if (0..3).any(|j| (q[j] - q0[j]).abs() >= BRANCH_RAD) {
        return None;
    }
    // abduction and MCP are exact by construction: what is left is the distance's residual,
    // | |F| − d | = |h| / (|F| + d), with |h| bounded as above
    let d = d2.sqrt();
    let err = 0.5 * h2max * step * step / d.max(1e-9);
    if !(err <= cfg.tolerance_mm) {
        return None;
    }
    Some(IkResult {
        q,
        error_mm: err,
        iterations: 0,
        unreachable: false,
    })
}

/// Solve `FK(q) = target` for one finger from the warm start `q0` by projected
/// Levenberg-Marquardt.
///
/// Each iteration solves the damped normal equations on the joints that are free to move;
/// a joint at a limit whose step would push it further out is frozen for that iteration
/// (an active set), so the solver slides along the limit instead of stalling against it.
pub fn solve_lm(finger: &FingerModel, target: &Vec3, q0: &[f64; 3], cfg: &IkConfig) -> IkResult {
    let mut q = finger.clamp(*q0);
    let (p, mut j) = finger.fk_jacobian(&q);
    let mut e = target - p;
    let mut err = e.norm();
    let mut best = (q, err);
    let mut mu = 1e-3;
    let mut iters = 0;
    let mut restarts = 0;
    while iters < cfg.max_iters && err > cfg.tolerance_mm {
        iters += 1;
        let stalled;
        match damped_step(finger, &q, &j, &e, mu) {
            None => stalled = true,
            Some(dq) => {
                let qn = finger.clamp([q[0] + dq[0], q[1] + dq[1], q[2] + dq[2]]);
                let (pn, jn) = finger.fk_jacobian(&qn);
                let en = target - pn;
                let errn = en.norm();
                if errn < err {
                    stalled = err - errn < 1e-10;
                    q = qn;
                    j = jn;
                    e = en;
                    err = errn;
                    mu = (mu * 0.3).max(1e-9);
                } else {
                    mu *= 10.0;
                    stalled = mu > 1e6;
                }
            }
        }
        if err < best.1 {
            best = (q, err);
        }
        if stalled {
            // A stall at or next to a joint limit near the straight-finger singularity is a
            // spurious minimum: step the limited joints inside and try again, twice at most.
            // "Next to": LM settles a few nrad off the limit there, where the error's gradient
            // along the flexion vanishes with the singular Jacobian column.
            let at_limit: [bool; 3] = [0, 1, 2].map(|k| {
                q[k] <= finger.limits[k][0] + NEAR_LIMIT_RAD
                    || q[k] >= finger.limits[k][1] - NEAR_LIMIT_RAD
            });
            if restarts >= 2 || !at_limit.iter().any(|&b| b) {
                break;
            }
            restarts += 1;
            for k in 0..3 {
                if at_limit[k] {
                    let [lo, hi] = finger.limits[k];
                    q[k] = if q[k] <= lo + NEAR_LIMIT_RAD {
                        lo + 0.15 * restarts as f64
                    } else {
                        hi - 0.15 * restarts as f64
                    };
                }
            }
            q = finger.clamp(q);
            let (p, jn) = finger.fk_jacobian(&q);
            j = jn;
            e = target - p;
            err = e.norm();
            mu = 1e-3;
        }
    }
    let (q, err) = best;
    IkResult {
        q,
        error_mm: err,
        iterations: iters,
        unreachable: err > cfg.unreachable_mm,
    }
}

/// One damped least-squares step with joints at their limits frozen when the step would
/// push them out.
fn damped_step(
    finger: &FingerModel,
    q: &[f64; 3],
    j: &Mat3,
    e: &Vec3,
    mu: f64,
) -> Option<[f64; 3]> {
    let mut free = [true; 3];
    for _ in 0..3 {
        let mut jm = *j;
        for k in 0..3 {
            if !free[k] {
                jm.set_column(k, &Vec3::zeros());
            }
        }
        let jtj = jm.transpose() * jm;
        let g = jm.transpose() * e;
        let scale = jtj.diagonal().max().max(1e-9);
        let mut a: Mat3 = jtj + Mat3::identity() * (mu * scale);
        for k in 0..3 {
            if !free[k] {
                a[(k, k)] = 1.0;
            }
        }
        let dq = a.cholesky()?.solve(&g);
        let mut changed = false;
        for k in 0..3 {
            let [lo, hi] = finger.limits[k];
            let pushes_out = (q[k] <= lo && dq[k] < 0.0) || (q[k] >= hi && dq[k] > 0.0);
            if free[k] && pushes_out {
                free[k] = false;
                changed = true;
            }
        }
        if !changed {
            return Some([dq[0], dq[1], dq[2]]);
        }
    }
    Some([0.0; 3])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{FingerId, HandModel};
    use proptest::prelude::*;

    /// Joint angles at fractions `u` of each range, their fingertip, and a warm start `du`
    /// off them.
    fn target_and_warm_start(
        finger: &FingerModel,
        u: [f64; 3],
        du: [f64; 3],
    ) -> ([f64; 3], Vec3, [f64; 3]) {
        let l = finger.limits;
        let q_true = [0, 1, 2].map(|k| l[k][0] + u[k] * (l[k][1] - l[k][0]));
        let q0 = [0, 1, 2].map(|k| q_true[k] + du[k]);
        (q_true, finger.fk(&q_true), q0)
    }

    proptest! {
        /// The closed form and Levenberg-Marquardt agree wherever the closed form answers,
        /// and it answers for warm starts as the loop gives them (near the solution).
        #[test]
        fn the_closed_form_agrees_with_levenberg_marquardt(
            f in 0usize..3, u in [0.02f64..0.98, 0.02f64..0.98, 0.02f64..0.98],
            du in [-0.05f64..0.05, -0.05f64..0.05, -0.05f64..0.05],
        ) {
            let hand = HandModel::default_hand();
            let finger = hand.finger(FingerId::new(f).unwrap());
            let (q_true, x, q0) = target_and_warm_start(finger, u, du);
            let cfg = IkConfig::default();
            let a = analytic(finger, &x, &q0, &cfg);
            prop_assert!(a.is_some(), "no closed form for {q_true:?} from {q0:?}");
            let a = a.unwrap();
            let lm = solve_lm(finger, &x, &q0, &cfg);
            let true_err = (finger.fk(&a.q) - x).norm();
            prop_assert!(true_err <= 1e-6, "closed form off by {true_err} mm");
            // the error it reports is a bound on the true one (round-off aside)
            prop_assert!(true_err <= a.error_mm + 1e-9, "says {} mm, is {true_err}", a.error_mm);
            prop_assert!(a.error_mm <= lm.error_mm + 1e-9, "{a:?} vs LM {lm:?}");
            // in joint space LM agrees where the abduction is well determined (the tip well
            // off the abduction axis: LM stops at its tolerance, the closed form does not)
            let local = finger.base_rotation.transpose() * (x - finger.base_position);
            let well_posed = local.x.hypot(local.y) > 10.0;
            for k in 0..3 {
                prop_assert!((a.q[k] - q_true[k]).abs() < 1e-7, "{:?} vs {q_true:?}", a.q);
                prop_assert!(!well_posed || (a.q[k] - lm.q[k]).abs() < 1e-4, "{:?} vs LM {:?}", a.q, lm.q);
            }
        }

        #[test]
        fn fk_of_ik_is_identity_where_reachable(
            f in 0usize..3, u in [0.0f64..1.0, 0.0f64..1.0, 0.0f64..1.0],
            du in [-0.3f64..0.3, -0.3f64..0.3, -0.3f64..0.3],
        ) {
            let hand = HandModel::default_hand();
            let finger = hand.finger(FingerId::new(f).unwrap());
            let l = finger.limits;
            // warm start as in the loop: near the last solution, up to 0.3 rad off per joint
            let (_, x, q0) = target_and_warm_start(finger, u, du);
            let r = solve(finger, &x, &q0, &IkConfig::default());
            let back = finger.fk(&r.q);
            prop_assert!((back - x).norm() < 0.01, "error {} mm after {} iters", (back - x).norm(), r.iterations);
            prop_assert!(!r.unreachable);
            prop_assert!(r.q.iter().zip(&l).all(|(q, l)| *q >= l[0] && *q <= l[1]));
        }
    }

    /// Found by the property above in CI: the index finger almost straight (PIP 4 deg), warm
    /// started with the PIP past its straight limit. LM stalled 3 nrad inside the limit, at the
    /// singularity, 0.108 mm off, and the restart rule (then: within 1e-9 rad) did not fire.
    #[test]
    fn a_stall_just_inside_the_straight_limit_restarts() {
        let hand = HandModel::default_hand();
        let finger = hand.finger(FingerId::INDEX);
        let l = finger.limits;
        let u = [0.047906271906, 0.958142405722, 0.041097378403];
        let du = [-0.002790939476, 0.053431350749, -0.135035026542];
        let q_true = [0, 1, 2].map(|k| l[k][0] + u[k] * (l[k][1] - l[k][0]));
        let x = finger.fk(&q_true);
        let q0 = [0, 1, 2].map(|k| q_true[k] + du[k]);
        let r = solve_lm(finger, &x, &q0, &IkConfig::default());
        assert!(r.error_mm < 1e-3, "{r:?}");
        assert!(!r.unreachable);
        for k in 0..3 {
            assert!((r.q[k] - q_true[k]).abs() < 1e-4, "{r:?} vs {q_true:?}");
        }
    }

    #[test]
    fn a_target_out_of_the_limits_falls_back_to_levenberg_marquardt() {
        let hand = HandModel::default_hand();
        let finger = hand.finger(FingerId::INDEX);
        // reachable in distance, but only with the abduction past its 20 deg limit
        let q_out = [35f64.to_radians(), 0.6, 0.8];
        let target = finger.fk(&q_out);
        let q0 = [0.3, 0.6, 0.8];
        let cfg = IkConfig::default();
        assert!(analytic(finger, &target, &q0, &cfg).is_none());
        let r = solve(finger, &target, &q0, &cfg);
        assert_eq!(r, solve_lm(finger, &target, &q0, &cfg));
        assert!(r.iterations > 0);
        assert!(r.q[0] <= finger.limits[0][1] + 1e-12, "{r:?}");
    }

    #[test]
    fn a_pip_beyond_its_limit_is_not_answered_at_the_limit() {
        let hand = HandModel::default_hand();
        let finger = hand.finger(FingerId::INDEX);
        // the distance needs the PIP 0.3 rad past its upper limit; Newton's halved steps
        // close in on the limit, where the distance is not met
        let hi = finger.limits[2][1];
        let target = finger.fk(&[0.0, 0.6, hi + 0.3]);
        let q0 = [0.0, 0.6, hi - 0.05];
        let cfg = IkConfig::default();
        assert!(analytic(finger, &target, &q0, &cfg).is_none());
        let r = solve(finger, &target, &q0, &cfg);
        assert_eq!(r, solve_lm(finger, &target, &q0, &cfg));
    }

    #[test]
    fn unreachable_goes_to_nearest_and_is_flagged() {
        let hand = HandModel::default_hand();
        let finger = hand.finger(FingerId::INDEX);
        // Far beyond the straight finger along its own direction.
        let target = finger.base_position + Vec3::new(200.0, 0.0, 0.0);
        let r = solve(
            finger,
            &target,
            &finger.mid_range(),
            &IkConfig {
                max_iters: 100,
                ..Default::default()
            },
        );
        assert!(r.unreachable);
        let reach: f64 = finger.links.iter().sum();
        // nearest reachable point: the straight finger, 200 − reach away
        assert!(
            (r.error_mm - (200.0 - reach)).abs() < 0.5,
            "error {}",
            r.error_mm
        );
        assert!(r.iterations <= 100);
    }
}
