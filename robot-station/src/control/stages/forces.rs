//! Stage 6: grasp forces in equilibrium at the target strength, ramped on joins and
//! leaves, with the load the grasping fingers carry together (measured by their sensors,
//! low-passed, bounded) shared among them; then the internal part of each finger's force
//! error, for the integral admittance.

use super::Scratch;
use crate::control::{Controller, TickOutput, forces};
use dexlink_common::wire::ControlMode;
use dexlink_common::{FingerId, FingerMap, Vec3};

impl Controller {
    pub(in crate::control) fn grasp_forces(&mut self, out: &mut TickOutput, s: &mut Scratch) {
        let n = self.hand.n_fingers();
        for i in 0..n {
            s.weight.as_mut_slice()[i] = self.state.as_slice()[i].force_weight;
        }
        // a finger within its contact grace keeps bearing force (its surface is still there)
        let mut bearing = s.in_contact;
        for i in 0..n {
            bearing.as_mut_slice()[i] |= s.grasping.as_slice()[i];
        }
        forces::ramp(
            &mut s.weight,
            &s.grasping,
            &bearing,
            &s.in_contact,
            s.dt / self.cfg.force_ramp_s,
        );
        let load = self.compensated_load(out, s);
        out.load = load;
        out.forces = forces::equilibrium(
            &s.contact_pt,
            &s.normal,
            &s.weight,
            self.cfg.grasp_strength_n,
            self.cfg.friction_mu,
            &load,
            &mut s.ff,
        );
        if out.forces.infeasible {
            self.counters.force_infeasible += 1;
        }
        // the internal part of the force error of the fingers that bear force and feel it
        let mut f_err = FingerMap::splat(n, Vec3::zeros());
        for i in 0..n {
            let f = FingerId::new(i).expect("finger index");
            let o = &out.fingers[f];
            if o.grasping && o.in_contact && s.weight[f] > 0.0 {
                s.w_int[f] = s.weight[f];
                f_err[f] = s.ff[f].f_cmd - o.f_act;
            }
        }
        if self.cfg.admittance_integral_mm_per_ns > 0.0 {
            forces::internal_part(&s.contact_pt, &s.w_int, &f_err, &mut s.e_int);
        }
    }

    /// The load the force-bearing fingers carry now, from their sensors, low-passed by
    /// `load_compensation_s` and bounded (force, and moment about their centroid).
    fn compensated_load(&mut self, out: &TickOutput, s: &Scratch) -> forces::Load {
        let n = self.hand.n_fingers();
        let mut meas = forces::Load::default();
        let mut n_bearing = 0;
        let mut c = Vec3::zeros();
        let mut size2 = 0.0;
        for i in 0..n {
            let f = FingerId::new(i).expect("finger index");
            if s.weight[f] > 0.0 && s.in_contact[f] {
                let fa = out.fingers[f].f_act;
                meas.force += fa;
                meas.moment += s.contact_pt[f].cross(&fa);
                n_bearing += 1;
                c += s.contact_pt[f];
            }
        }
        if n_bearing >= 2 {
            c /= n_bearing as f64;
            for i in 0..n {
                let f = FingerId::new(i).expect("finger index");
                if s.weight[f] > 0.0 && s.in_contact[f] {
                    size2 += (s.contact_pt[f] - c).norm_squared();
                }
            }
        }
        if !(self.cfg.load_compensation_s > 0.0 && self.cfg.mode != ControlMode::Baseline) {
            self.load = forces::Load::default();
            return self.load;
        }
        let a = s.dt / (self.cfg.load_compensation_s + s.dt);
        let finite = meas
            .force
            .iter()
            .chain(meas.moment.iter())
            .all(|v| v.is_finite());
        let target = if n_bearing >= 2 && finite {
            meas
        } else if n_bearing >= 2 {
            // a non-finite reading never enters the state: keep the last load
            self.load
        } else {
            forces::Load::default()
        };
        self.load.force += (target.force - self.load.force) * a;
        self.load.moment += (target.moment - self.load.moment) * a;
        // anti-windup: bound the force, and the moment about the current centroid
        let f_max = self.cfg.load_max_n;
        if self.load.force.norm() > f_max {
            self.load.force *= f_max / self.load.force.norm();
        }
        let m_max = f_max * (size2 / n_bearing.max(1) as f64).sqrt();
        let m_c = self.load.moment - c.cross(&self.load.force);
        if m_c.norm() > m_max {
            self.load.moment = c.cross(&self.load.force) + m_c * (m_max / m_c.norm());
        }
        self.load
    }
}
