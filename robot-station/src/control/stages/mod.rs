//! The stages of one control tick, one file each, in the order of the paper's Fig. 2; the
//! orchestration is [`super::Controller::tick`]. Each stage is a method of the controller
//! that reads what the stages before it left in the [`Scratch`] and the tick's output, and
//! writes its own part.

mod actuate;
mod admittance;
mod constraint;
mod forces;
mod intended_pose;
mod judge;
mod sense;

use super::forces::FingerForce;
use dexlink_common::hand::FingerFrames;
use dexlink_common::{FingerMap, Mat3, Vec3};

/// What one tick's stages hand each other (on the stack; no allocation).
#[derive(Clone, Copy, Debug)]
pub(super) struct Scratch {
    /// Time since the last tick, s.
    pub dt: f64,
    /// The operator command one tick ago and now (held through gaps).
    pub x_o_prev: FingerMap<Vec3>,
    pub x_o_now: FingerMap<Vec3>,
    /// Each finger's frames at its measured joints (stage 1; the Jacobian and gravity
    /// compensation of stage 8 use them too).
    pub frames: FingerMap<FingerFrames>,
    /// Contact point and normal (palm frame), and whether a contact is measured.
    pub contact_pt: FingerMap<Vec3>,
    pub normal: FingerMap<Vec3>,
    pub in_contact: FingerMap<bool>,
    /// The grasping set N of eq. (2).
    pub grasping: FingerMap<bool>,
    /// `T_k T_{k-1}^{-1}` of eq. (6), rotation and translation.
    pub rel: (Mat3, Vec3),
    /// Each finger's force share (ramped on joins and leaves) and its equilibrium force.
    pub weight: FingerMap<f64>,
    pub ff: FingerMap<FingerForce>,
    /// The internal part of the force error, and the weights it was taken with.
    pub w_int: FingerMap<f64>,
    pub e_int: FingerMap<Vec3>,
}

impl Scratch {
    pub fn new(n: usize, dt: f64) -> Scratch {
        let v = FingerMap::splat(n, Vec3::zeros());
        Scratch {
            dt,
            frames: FingerMap::splat(
                n,
                FingerFrames {
                    joints: [Vec3::zeros(); 3],
                    tip: Vec3::zeros(),
                    link_rotations: [Mat3::identity(); 3],
                    abduction_rotation: Mat3::identity(),
                },
            ),
            x_o_prev: v,
            x_o_now: v,
            contact_pt: v,
            normal: v,
            in_contact: FingerMap::splat(n, false),
            grasping: FingerMap::splat(n, false),
            rel: (Mat3::identity(), Vec3::zeros()),
            weight: FingerMap::splat(n, 0.0),
            ff: FingerMap::splat(n, FingerForce::default()),
            w_int: FingerMap::splat(n, 0.0),
            e_int: v,
        }
    }
}
