//! # dexlink-operator-station
//!
//! The operator side of dexlink: glove sources, the Zenoh publisher and the monitor. It knows nothing of constraints or forces.
//!
//! Sources behind one trait ([`source::GloveSource`]): replay of a recorded stream (the
//! documented CSV of fingertip positions or joint angles, or a robot station's MCAP, see
//! [`source::CsvReplay`]), the scripted operator of the paper's tasks
//! ([`scripted::ScriptedSource`]) and a live glove bridge over UDP ([`source::UdpGlove`]).
//! Joint angles become fingertips through an operator hand model (a hand TOML). Every frame passes the operator's calibration
//! ([`calibration::Calibration`]) into the robot hand frame. The publisher sends
//! one [`dexlink_common::wire::FingertipCommand`] per glove frame at the source rate, on an
//! express, real-time-priority, drop-on-congestion publisher, with sequence number and
//! capture time, declares a liveliness token the robot watches, and answers the robot's
//! clock-sync exchanges.

pub mod calibration;
pub mod monitor;
pub mod publish;
pub mod scripted;
pub mod source;

/// The bundled recording: the paper's Fig. 5 sequence by the lab's scripted operator.
pub const BUNDLED_RECORDING: &str = include_str!("../assets/fig5-sequence.csv");
