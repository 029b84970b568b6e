//! Stage 3: the grasp judgement, eq. (1)-(2): the grasping set `N`. A grasping finger
//! whose contact force drops out keeps its last normal within the contact grace.

use super::Scratch;
use crate::control::{Controller, TickOutput, grasp};
use dexlink_common::{FingerId, Vec3};

impl Controller {
    pub(in crate::control) fn judge(
        &mut self,
        time_ns: u64,
        out: &mut TickOutput,
        s: &mut Scratch,
    ) {
        let grace_ns = (self.cfg.contact_grace_s * 1e9) as u64;
        let mut n_grasping = 0;
        for i in 0..self.hand.n_fingers() {
            let f = FingerId::new(i).expect("finger index");
            let o = &mut out.fingers[f];
            let st = &mut self.state[f];
            if o.in_contact {
                st.last_contact_ns = Some(time_ns);
            }
            // contact as the grasp judgement sees it: measured, or a grasping finger's
            // contact within the grace period (last normal kept)
            let held = st.grasping
                && st.normal != Vec3::zeros()
                && st
                    .last_contact_ns
                    .is_some_and(|t| time_ns.saturating_sub(t) <= grace_ns);
            let surface = o.in_contact || held;
            if surface {
                o.p_xo = grasp::penetration(&o.x_o, &o.x_r, &o.normal); // eq. (1)
            }
            let g = grasp::is_grasping(surface, o.p_xo, self.cfg.release_threshold_mm); // eq. (2)
            s.grasping[f] = g;
            o.grasping = g;
            o.joined = g && !st.grasping;
            if o.joined {
                self.counters.joins += 1;
            }
            if !g || o.joined {
                st.settled_s = 0.0;
            }
            if g && o.in_contact {
                st.settled_s += s.dt;
            }
            if !g && st.grasping {
                self.counters.releases += 1;
            }
            n_grasping += g as usize;
        }
        out.n_grasping = n_grasping;
    }
}
