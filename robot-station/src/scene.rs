//! Ready-made simulated scenes: the default hand around an object with a scripted grasp,
//! driven through the real pipeline in lockstep. Used by the acceptance tests, the
//! benchmarks and the lab's experiments.

use crate::control::{ControlConfig, Controller, TickOutput, ik};
use crate::driver::{DriverError, SimDriver};
use crate::lockstep::{Lockstep, OperatorSample};
use dexlink_common::{FingerId, FingerMap, HandModel, Vec3};
use dexlink_sim::{FingerCommand, ObjectSpec, SimConfig};

/// A grasp scene: loop, object centre and grip radius, and which fingers take part.
#[derive(Debug)]
pub struct Scene {
    pub lock: Lockstep<SimDriver>,
    pub centre: Vec3,
    pub radius: f64,
    pub fingers: Vec<FingerId>,
}

/// Contact radius of the default fingertips, mm.
const TIP: f64 = 10.0;

impl Scene {
    /// The default hand around `object` (its start pose), fingers 12 mm off their grasp
    /// points; the object is held by the fixture until [`Scene::release`].
    pub fn new(
        object: &ObjectSpec,
        grip_radius_mm: f64,
        fingers: &[FingerId],
        sim: SimConfig,
        control: ControlConfig,
    ) -> Result<Scene, DriverError> {
        let hand = HandModel::default_hand();
        let centre = Vec3::from(object.start_position_mm);
        let mut driver = SimDriver::new(&hand, Some(object), sim)?;
        let mut q0 = FingerMap::splat(hand.n_fingers(), [0.0; 3]);
        let mut sc_fingers = fingers.to_vec();
        sc_fingers.sort();
        for f in FingerId::all(hand.n_fingers()) {
            let m = hand.finger(f);
            let t = grasp_target(centre, grip_radius_mm, f, -12.0);
            q0[f] = ik::solve(m, &t, &m.mid_range(), &Default::default()).q;
        }
        driver.sim.set_joint_positions(&q0);
        let controller =
            Controller::new(hand, control).map_err(|e| DriverError::Hardware(e.to_string()))?;
        Ok(Scene {
            lock: Lockstep::new(controller, driver),
            centre,
            radius: grip_radius_mm,
            fingers: sc_fingers,
        })
    }

    /// The screwdriver (30 mm grip) in a thumb-index-middle tripod, default settings.
    pub fn tripod_screwdriver(sim: SimConfig) -> Scene {
        let spec = ObjectSpec::load("screwdriver").expect("bundled object");
        Scene::new(
            &spec,
            15.0,
            &[FingerId::THUMB, FingerId::INDEX, FingerId::MIDDLE],
            sim,
            ControlConfig::default(),
        )
        .expect("bundled scene builds")
    }

    /// [`Scene::tripod_screwdriver`] grasped for 1 s, its fixture let go, and held 0.5 s
    /// more: the scene the simulator's benchmarks time (`--bench sim`, `lab perf`).
    pub fn held_tripod_screwdriver(sim: SimConfig) -> Result<Scene, DriverError> {
        let mut sc = Scene::tripod_screwdriver(sim);
        sc.run_until(1.0, 5.0, |_, _, _| {})?;
        sc.release();
        sc.run_until(1.5, 5.0, |_, _, _| {})?;
        Ok(sc)
    }

    /// The last tick's joint commands as the simulator takes them (targets, the
    /// controller's impedance gains, feed-forward): stepping with these freezes the
    /// controller's part, leaving the physics alone.
    pub fn frozen_command(&self) -> FingerMap<FingerCommand> {
        let g = self.lock.controller.config().impedance;
        let mut cmd = FingerMap::splat(
            self.lock.output.fingers.len(),
            FingerCommand::hold([0.0; 3]),
        );
        for (f, o) in self.lock.output.fingers.iter() {
            cmd[f] = FingerCommand {
                q_target: o.q_cmd,
                stiffness: g.stiffness,
                damping: g.damping,
                tau_ff: o.tau_ff,
            };
        }
        cmd
    }

    /// The simulator itself: the ground truth an experiment measures (object pose, contacts
    /// the sensors cannot see), which no hand driver has.
    pub fn sim(&self) -> &dexlink_sim::SimHand {
        &self.lock.driver.sim
    }

    pub fn sim_mut(&mut self) -> &mut dexlink_sim::SimHand {
        &mut self.lock.driver.sim
    }

    pub fn time_s(&self) -> f64 {
        self.sim().time_s()
    }

    /// The fixture lets go of the object.
    pub fn release(&mut self) {
        self.sim_mut().release_object();
    }

    /// Operator command at time t: approach over 0.5 s, then hold `push` mm into the grip.
    pub fn operator(&self, t: f64, push: f64) -> FingerMap<OperatorSample> {
        let n = self.lock.controller.n_fingers();
        let mut ops = FingerMap::splat(
            n,
            OperatorSample {
                x_o: Vec3::zeros(),
                valid: true,
                q_o: None,
            },
        );
        let a = (t / 0.5).min(1.0);
        for f in FingerId::all(n) {
            let p = if self.fingers.contains(&f) {
                -12.0 + a * (12.0 + push)
            } else {
                -12.0
            };
            ops[f].x_o = grasp_target(self.centre, self.radius, f, p);
        }
        ops
    }

    /// Run the scripted grasp until `t_end` (s), calling `each` after every tick.
    pub fn run_until(
        &mut self,
        t_end: f64,
        push: f64,
        mut each: impl FnMut(f64, &TickOutput, &Scene),
    ) -> Result<(), DriverError> {
        loop {
            let t = self.time_s();
            if t >= t_end - 1e-9 {
                return Ok(());
            }
            let ops = self.operator(t, push);
            let out = *self.lock.step(&ops)?;
            each(t, &out, self);
        }
    }
}

/// Fingertip target for finger `f` on a grip of radius `r` centred at `c` (axis along the
/// palm y): thumb on the −x side, the others on the +x side at their own y, pushed `push` mm
/// into the grip (negative: outside it).
pub fn grasp_target(c: Vec3, r: f64, f: FingerId, push: f64) -> Vec3 {
    let d = r + TIP - push;
    match f.index() {
        0 => Vec3::new(c.x - d, c.y, c.z),
        1 => Vec3::new(c.x + d, c.y + 11.0, c.z),
        2 => Vec3::new(c.x + d, c.y - 11.0, c.z),
        k => Vec3::new(c.x + d, c.y - 11.0 - 20.0 * (k as f64 - 2.0), c.z),
    }
}
