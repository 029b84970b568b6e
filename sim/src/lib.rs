//! # dexlink-sim
//!
//! The simulated hand and objects (rapier3d), with emulated fingertip force/torque sensors.
//! Fixed-step and deterministic; it never reads the wall clock.
