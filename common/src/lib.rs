//! # dexlink-common
//!
//! The pure core that every dexlink process shares: finger identities, the hand model
//! (geometry, limits, forward kinematics and the position Jacobian), the wire messages with
//! their single versioned codec entry point, and the Zenoh key expressions.
//!
//! Edges: this crate does no IO beyond parsing a TOML string it is handed, starts no threads,
//! and depends on neither Zenoh nor tokio. Everything here is deterministic.
//!
//! ## Units
//! Positions are millimetres, forces newtons, moments N·mm (so that `m = p × f` holds with
//! positions in mm), angles radians, joint torques N·m, time nanoseconds on the wire. The
//! pipeline and the wire use the same units, as the paper does.

pub mod calibration;
pub mod codec;
pub mod finger;
pub mod hand;
pub mod ik;
pub mod keyexpr;
pub mod layout;
pub mod record;
pub mod resample;
pub mod rng;
pub mod wire;

pub use codec::{CodecError, MAX_MESSAGE_BYTES, PROTOCOL_VERSION, decode, encode};
pub use finger::{FingerId, FingerMap, MAX_FINGERS};
pub use hand::{FingerModel, HandError, HandModel, JOINTS_PER_FINGER};
pub use keyexpr::{IdError, OperatorId, RobotId};

/// The operator's command for one finger at one instant, as the pipeline takes it (after
/// the jitter buffer on the robot, or straight from a scripted operator in the lab).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OperatorSample {
    /// Fingertip position, palm frame, mm.
    pub x_o: Vec3,
    pub valid: bool,
    /// Operator joint angles mapped to the robot's joints, when known (baseline mode).
    pub q_o: Option<[f64; 3]>,
}

/// 3-vector in millimetres (or newtons, by context), on nalgebra.
pub type Vec3 = nalgebra::Vector3<f64>;
/// Rotation matrix.
pub type Mat3 = nalgebra::Matrix3<f64>;
