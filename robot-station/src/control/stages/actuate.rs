//! Stage 8: IK to `q_cmd` (warm-started from the last command), then the joint impedance
//! torques with the feed-forward `τ_ff = Jᵀ f_cmd + τ_g` (grasp force and gravity
//! compensation), bounded by the joints' torque limits; then the state carried to the next
//! tick.

use super::Scratch;
use crate::control::{Controller, TickInput, TickOutput, ik, impedance};
use dexlink_common::wire::ControlMode;
use dexlink_common::{FingerId, Vec3};

impl Controller {
    pub(in crate::control) fn actuate(
        &mut self,
        input: &TickInput,
        out: &mut TickOutput,
        s: &Scratch,
    ) {
        for i in 0..self.hand.n_fingers() {
            let f = FingerId::new(i).expect("finger index");
            let model = self.hand.finger(f);
            let fin = &input.fingers[f];
            let st = &mut self.state[f];
            let o = &mut out.fingers[f];
            let warm = if st.has_q_cmd { st.q_cmd } else { fin.q };
            let baseline_q = match self.cfg.mode {
                ControlMode::Baseline => fin.q_o.filter(|q| q.iter().all(|v| v.is_finite())),
                _ => None,
            };
            let q_cmd = match baseline_q {
                Some(q_o) => model.clamp(q_o),
                None => {
                    // the baseline without the operator's joints follows x_o by IK
                    let target = if self.cfg.mode == ControlMode::Baseline {
                        o.x_o
                    } else {
                        o.x_cmd
                    };
                    let r = ik::solve(model, &target, &warm, &self.cfg.ik);
                    o.ik_error_mm = r.error_mm;
                    o.ik_unreachable = r.unreachable;
                    r.q
                }
            };
            if o.ik_unreachable {
                self.counters.ik_unreachable += 1;
            }
            // Feed-forward of the grasp force through the Jacobian transpose (mm·N → N·m),
            // and of the links' weight (gravity compensation).
            let mut t = Vec3::zeros();
            if self.cfg.force_feedforward
                && self.cfg.mode != ControlMode::Baseline
                && o.f_cmd != Vec3::zeros()
            {
                let j = model.tip_jacobian(&s.frames[f]);
                t += j.transpose() * o.f_cmd * 1e-3;
            }
            if self.cfg.gravity_compensation {
                t += Vec3::from(model.gravity_torques_at(
                    &s.frames[f],
                    &self.link_masses[f],
                    &Vec3::from(self.cfg.gravity_mps2),
                ));
            }
            let mut tau_ff = [0.0; 3];
            for k in 0..3 {
                tau_ff[k] = t[k].clamp(-model.torque_limits[k], model.torque_limits[k]);
            }
            o.tau_ff = tau_ff;
            let (tau, sat) = impedance::torques_with_feedforward(
                &self.cfg.impedance,
                &q_cmd,
                &fin.q,
                &fin.qd,
                &tau_ff,
                &model.torque_limits,
            );
            if sat {
                self.counters.torque_saturated += 1;
            }
            o.q_cmd = q_cmd;
            o.tau = tau;
            o.torque_saturated = sat;

            // carry state
            st.x_o = o.x_o;
            st.has_x_o = true;
            st.x_g = o.x_g;
            st.grasping = o.grasping;
            st.in_contact = o.in_contact;
            if o.in_contact {
                st.normal = o.normal;
            }
            st.force_weight = o.force_weight;
            st.q_cmd = q_cmd;
            st.has_q_cmd = true;
        }
    }
}
