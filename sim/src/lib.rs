//! # dexlink-sim
//!
//! The simulated hand and objects, the embedded default driver of the robot station.
//!
//! - rapier3d (f64) world built from the one hand description of `dexlink-common`: one
//!   multibody per finger (reduced coordinates), DIP coupled to PIP by a holonomic DoF
//!   coupling, force-based joint motors as joint impedance plus a feed-forward torque input,
//!   joint limits; spherical fingertips whose radius includes the compliant skin; Coulomb
//!   friction; torsional friction at each fingertip contact as an elasto-plastic stick
//!   (a spring-damper on the relative spin, bounded by the Coulomb torque; rapier has no
//!   spin friction at a single point contact); the object's contacts with bodies that have
//!   no sensor (palm, phalanges) reported apart ([`SimHand::unsensed_contacts`]).
//! - Objects from documented TOML files ([`object`]), gravity on.
//! - Sensors as the real robot has them: joint encoders, a 6-axis force/torque sensor in each
//!   fingertip rebuilt from the contact manifolds (with seeded bias, noise and a filter),
//!   and the object pose as a motion-capture system gives it.
//!
//! Edges: fixed-step and deterministic (same seed and inputs give bit-identical
//! trajectories); it never reads the wall clock. Internally SI metres; everything crossing
//! the API is in dexlink's units (mm, N, N·mm, rad).

pub mod object;
/// The seeded generator (lives in `dexlink-common`, shared with the lab).
pub use dexlink_common::rng;
pub mod world;

pub use object::{ObjectError, ObjectSpec};
pub use world::{
    ContactBody, FingerCommand, SensorConfig, SimConfig, SimError, SimHand, SimReading,
    UnsensedContact,
};
