//! The control loop without a clock: read → tick → write → advance, as fast as the machine
//! goes. Experiments, learning evaluation and replay run the pipeline this way; the real-time
//! station runs the very same [`Lockstep::step`] paced by its own thread.

use crate::control::{Controller, FingerInput, TickInput, TickOutput};
use crate::driver::{DriverError, HandCommand, HandDriver, HandState, JointCommand};
use dexlink_common::{FingerMap, Vec3};

pub use dexlink_common::OperatorSample;

/// The loop's state: controller, driver and the buffers between them (allocated once).
#[derive(Debug)]
pub struct Lockstep<D: HandDriver> {
    pub controller: Controller,
    pub driver: D,
    pub state: HandState,
    pub input: TickInput,
    pub output: TickOutput,
    cmd: HandCommand,
}

impl<D: HandDriver> Lockstep<D> {
    pub fn new(controller: Controller, driver: D) -> Lockstep<D> {
        let n = controller.n_fingers();
        let g = controller.config().impedance;
        Lockstep {
            state: HandState::new(n),
            input: TickInput {
                time_ns: 0,
                fingers: FingerMap::splat(n, FingerInput::default()),
            },
            output: TickOutput::new(n),
            cmd: HandCommand {
                fingers: FingerMap::splat(
                    n,
                    JointCommand {
                        q_target: [0.0; 3],
                        stiffness: g.stiffness,
                        damping: g.damping,
                        tau_ff: [0.0; 3],
                    },
                ),
            },
            controller,
            driver,
        }
    }

    /// The robot's fingertips now (what a command must be to hold still).
    pub fn output_positions(&self) -> FingerMap<Vec3> {
        let mut m = FingerMap::splat(self.output.fingers.len(), Vec3::zeros());
        let hand = self.controller.hand();
        for (i, s) in self.state.fingers.iter() {
            m[i] = hand.finger(i).fk(&s.q);
        }
        m
    }

    /// One control period. The driver's joint impedance does the torque law (its motors are
    /// implicit, stable at any gain); the feed-forward torques go with it; the tick's full
    /// explicit torques are for torque-controlled hardware and for telemetry.
    pub fn step(
        &mut self,
        operator: &FingerMap<OperatorSample>,
    ) -> Result<&TickOutput, DriverError> {
        self.driver.read(&mut self.state)?;
        self.input.time_ns = self.state.time_ns;
        for i in 0..self.state.fingers.len() {
            let s = &self.state.fingers.as_slice()[i];
            let o = &operator.as_slice()[i];
            self.input.fingers.as_mut_slice()[i] = FingerInput {
                x_o: o.x_o,
                x_o_valid: o.valid,
                q_o: o.q_o,
                q: s.q,
                qd: s.qd,
                wrench: s.wrench,
            };
        }
        self.controller.tick(&self.input, &mut self.output);
        let g = self.controller.config().impedance;
        for i in 0..self.state.fingers.len() {
            let o = &self.output.fingers.as_slice()[i];
            self.cmd.fingers.as_mut_slice()[i] = JointCommand {
                q_target: o.q_cmd,
                stiffness: g.stiffness,
                damping: g.damping,
                tau_ff: o.tau_ff,
            };
        }
        self.driver.write(&self.cmd)?;
        self.driver.advance()?;
        Ok(&self.output)
    }
}
