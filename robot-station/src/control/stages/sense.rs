//! Stages 1-2: forward kinematics of the measured joints (`x_r`, the sensor frame) and
//! contact sensing from the fingertip wrench (sphere solution of ref. [19]): contact point,
//! normal `n` toward the object, `f_act`; contact on/off with hysteresis. The operator
//! command is held through gaps.

use super::Scratch;
use crate::control::{Controller, FingerOutput, TickInput, TickOutput, contact};
use dexlink_common::FingerId;

impl Controller {
    pub(in crate::control) fn sense(
        &mut self,
        input: &TickInput,
        out: &mut TickOutput,
        s: &mut Scratch,
    ) {
        let hyst = contact::ContactHysteresis {
            on_n: self.cfg.contact_on_n,
            off_n: self.cfg.contact_off_n,
        };
        for i in 0..self.hand.n_fingers() {
            let f = FingerId::new(i).expect("finger index within MAX_FINGERS");
            let model = self.hand.finger(f);
            let fin = &input.fingers[f];
            let st = &mut self.state[f];
            let frames = model.frames(&fin.q);
            s.frames[f] = frames;
            let x_r = frames.tip;
            let rs = frames.link_rotations[2];
            // Operator command: hold the last valid one through gaps.
            let x_o = if fin.x_o_valid && fin.x_o.iter().all(|v| v.is_finite()) {
                fin.x_o
            } else if st.has_x_o {
                self.counters.held_invalid_xo += 1;
                st.x_o
            } else {
                // Never had a command: hold the robot where it is.
                x_r
            };
            s.x_o_prev[f] = if st.has_x_o { st.x_o } else { x_o };
            s.x_o_now[f] = x_o;
            let est =
                contact::sense_sphere(&fin.wrench, &model.sensor_offset, model.contact_radius());
            let on = hyst.update(st.in_contact, est.map(|e| e.normal_force));
            let sensor_origin = x_r - rs * model.sensor_offset;
            let (pt, nrm, f_act) = match (on, est) {
                (true, Some(e)) => (
                    sensor_origin + rs * e.point,
                    rs * e.normal,
                    -(rs * fin.wrench.force),
                ),
                _ => (x_r, st.normal, dexlink_common::Vec3::zeros()),
            };
            s.contact_pt[f] = pt;
            s.normal[f] = nrm;
            s.in_contact[f] = on;
            out.fingers[f] = FingerOutput {
                in_contact: on,
                x_r,
                x_o,
                contact_point: pt,
                normal: nrm,
                f_act,
                ..FingerOutput::default()
            };
        }
    }
}
