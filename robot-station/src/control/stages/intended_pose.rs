//! Stage 4: the intended object pose, eq. (3)-(5): `T_k` from `x_o,k` and `T_{k-1}` from
//! `x_o,k-1`, both over the current grasping set (so a change of set never makes the other
//! fingers jump), and their relative motion for eq. (6).

use super::Scratch;
use crate::control::{Controller, TickOutput, iop};
use dexlink_common::{FingerId, Mat3, Vec3};

impl Controller {
    pub(in crate::control) fn intended_pose(&mut self, out: &mut TickOutput, s: &mut Scratch) {
        let n = self.hand.n_fingers();
        // the index drives an `Index` translation when its contact is measured, or held by
        // its grace once settled; the same choice on both ticks, so that the switch itself
        // is not read as object motion
        let index_drives = n <= FingerId::INDEX.index()
            || s.in_contact[FingerId::INDEX]
            || self.state[FingerId::INDEX].settled_s >= self.cfg.iop_index_settle_s - 1e-9;
        let tr = self.cfg.iop_translation;
        let iop_now = iop::estimate_with(&s.x_o_now, &s.grasping, tr, index_drives);
        let iop_before = iop::estimate_with(&s.x_o_prev, &s.grasping, tr, index_drives);
        out.iop = iop_now.map(|i| i.pose);
        out.iop_degenerate = iop_now.is_some_and(|i| i.degenerate);
        if out.iop_degenerate && out.n_grasping > 1 {
            self.counters.degenerate_iop += 1;
        }
        s.rel = match (iop_now, iop_before) {
            (Some(a), Some(b)) => iop::relative(&a, &b),
            _ => (Mat3::identity(), Vec3::zeros()),
        };
    }
}
