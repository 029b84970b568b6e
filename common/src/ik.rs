//! Inverse kinematics of one 3-DOF finger: projected Levenberg-Marquardt on the position
//! Jacobian, joint limits enforced at every step, warm-started, bounded iterations. An
//! unreachable target converges to the nearest reachable point found and is flagged.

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
    pub iterations: u32,
    pub unreachable: bool,
}

/// Solve `FK(q) = target` for one finger from the warm start `q0`.
///
/// Each iteration solves the damped normal equations on the joints that are free to move;
/// a joint at a limit whose step would push it further out is frozen for that iteration
/// (an active set), so the solver slides along the limit instead of stalling against it.
pub fn solve(finger: &FingerModel, target: &Vec3, q0: &[f64; 3], cfg: &IkConfig) -> IkResult {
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

    proptest! {
        #[test]
        fn fk_of_ik_is_identity_where_reachable(
            f in 0usize..3, u in [0.0f64..1.0, 0.0f64..1.0, 0.0f64..1.0],
            du in [-0.3f64..0.3, -0.3f64..0.3, -0.3f64..0.3],
        ) {
            let hand = HandModel::default_hand();
            let finger = hand.finger(FingerId::new(f).unwrap());
            let l = finger.limits;
            let q_true = [0, 1, 2].map(|k| l[k][0] + u[k] * (l[k][1] - l[k][0]));
            let x = finger.fk(&q_true);
            // warm start as in the loop: near the last solution, up to 0.3 rad off per joint
            let q0 = [q_true[0] + du[0], q_true[1] + du[1], q_true[2] + du[2]];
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
        let r = solve(finger, &x, &q0, &IkConfig::default());
        assert!(r.error_mm < 1e-3, "{r:?}");
        assert!(!r.unreachable);
        for k in 0..3 {
            assert!((r.q[k] - q_true[k]).abs() < 1e-4, "{r:?} vs {q_true:?}");
        }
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
