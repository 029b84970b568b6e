//! # dexlink-operator-station
//!
//! The operator side of dexlink: glove sources, retargeting into the robot hand frame, the
//! Zenoh publisher and the monitor. It knows nothing of constraints or forces.
