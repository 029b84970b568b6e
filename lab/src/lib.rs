//! # dexlink-lab
//!
//! Offline research on top of the robot station's pipeline: the paper's experiments of
//! section III-B (the scripted operator, both methods on the same trajectory, the paper's
//! metrics, tables, plots and JSON), and section III-C's imitation learning on the
//! recordings of that pipeline ([`learn`]). Never needed at run time by the stations.

pub mod acceptance;
pub mod additions;
pub mod experiment;
pub mod family;
pub mod learn;
/// The scripted operator (it lives in the operator station, which can also publish it).
pub use dexlink_operator_station::scripted as operator;
pub mod parallel;
pub mod perf;
pub mod plot;
pub mod seeds;
