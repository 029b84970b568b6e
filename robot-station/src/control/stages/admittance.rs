//! Stage 7: the admittance, `τ ẋ + x = K_p (f_cmd − f_act)` (the paper's `K_p` with a
//! first-order damping `admittance_tau_s`) plus the bounded integral of the internal force
//! error: `x_cmd = x_g + x_adm`. The baseline commands the operator's joints instead.

use super::Scratch;
use crate::control::{Controller, TickOutput, forces};
use dexlink_common::wire::ControlMode;
use dexlink_common::{FingerId, Vec3};

impl Controller {
    pub(in crate::control) fn admit(
        &mut self,
        input: &crate::control::TickInput,
        out: &mut TickOutput,
        s: &Scratch,
    ) {
        for i in 0..self.hand.n_fingers() {
            let f = FingerId::new(i).expect("finger index");
            let model = self.hand.finger(f);
            let st = &mut self.state[f];
            let o = &mut out.fingers[f];
            o.force_weight = s.weight[f];
            o.f_cmd = s.ff[f].f_cmd;
            o.cone_margin = s.ff[f].cone_margin;
            if self.cfg.mode == ControlMode::Baseline {
                o.x_cmd = o.x_o;
                if let Some(q_o) = input.fingers[f]
                    .q_o
                    .filter(|q| q.iter().all(|v| v.is_finite()))
                {
                    o.x_cmd = model.fk(&model.clamp(q_o));
                }
                continue;
            }
            // integral while the finger bears force; held through a contact grace; reset
            // when the finger leaves the grasp
            let lim = self.cfg.admittance_max_mm;
            if s.w_int[f] > 0.0 {
                st.adm_int += s.e_int[f] * (self.cfg.admittance_integral_mm_per_ns * s.dt);
                let len = st.adm_int.norm();
                if len > lim {
                    st.adm_int *= lim / len;
                }
            } else if !o.grasping {
                st.adm_int = Vec3::zeros();
            }
            let raw = forces::admittance_displacement(
                &o.f_cmd,
                &o.f_act,
                self.cfg.admittance_mm_per_n,
                lim,
            );
            // the admittance's damping: a first-order step toward the proportional
            // displacement (all of the way with τ = 0)
            st.adm_disp += (raw - st.adm_disp) * (s.dt / (self.cfg.admittance_tau_s + s.dt));
            o.x_cmd = o.x_g + st.adm_disp + st.adm_int;
        }
    }
}
