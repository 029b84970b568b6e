//! Stage 5: the constraint. `x_p = T_k T_{k-1}^{-1} x_g,k-1` (eq. 6), or `x_p = x_r` when
//! the finger has just joined (footnote 2); `x_g = x_o − {(x_o − x_p)·n} n` (eq. 7) with the
//! normal carried with the IOP (`normal_follow_s`); fingers outside `N` pass `x_o` through.

use super::Scratch;
use crate::control::{Controller, TickOutput, constraint, grasp};
use dexlink_common::wire::ControlMode;
use dexlink_common::{FingerId, Vec3};

impl Controller {
    pub(in crate::control) fn constrain(&mut self, out: &mut TickOutput, s: &Scratch) {
        let constrained = self.cfg.mode == ControlMode::Proposed;
        let follow = if self.cfg.normal_follow_s > 0.0 {
            s.dt / (self.cfg.normal_follow_s + s.dt)
        } else {
            1.0
        };
        for i in 0..self.hand.n_fingers() {
            let f = FingerId::new(i).expect("finger index");
            let o = &mut out.fingers[f];
            if o.grasping && constrained {
                o.x_p = if o.joined {
                    o.x_r // footnote 2: x_p,0 = x_r at initial contact
                } else {
                    constraint::iop_target(&s.rel, &self.state[f].x_g) // eq. (6)
                };
                let st = &mut self.state[f];
                st.n_int = if o.joined || st.n_int == Vec3::zeros() {
                    o.normal
                } else {
                    let carried = s.rel.0 * st.n_int;
                    let n = carried + (o.normal - carried) * follow;
                    n.try_normalize(1e-9).unwrap_or(o.normal)
                };
                o.n_g = st.n_int;
                o.x_g = constraint::constrain(&o.x_o, &o.x_p, &st.n_int); // eq. (7)
            } else {
                o.x_p = o.x_o;
                o.x_g = o.x_o;
                self.state[f].n_int = Vec3::zeros();
            }
            if o.in_contact || o.grasping {
                o.p_xg = grasp::penetration(&o.x_g, &o.x_r, &o.normal); // eq. (1)
            }
        }
    }
}
