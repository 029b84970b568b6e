//! # dexlink-robot-station
//!
//! The robot side of dexlink. This library holds [`control`], the pure pipeline of the
//! relative geometrical constraint (one function over plain data, called at 250 Hz by the
//! station's control thread and in lockstep by the simulator experiments, replay and
//! learning evaluation).
//!
//! Edges: the control module does no IO, reads no clock, takes no lock and allocates
//! nothing per tick. The station around it (jitter buffer, staleness, Zenoh link, recorder)
//! lives in its own modules and talks to the tick through plain data.

pub mod control;
pub mod driver;
pub mod lockstep;
pub mod scene;

/// The simulator this station drives by default (re-exported so that benches and tools use
/// the very same build of it).
pub use dexlink_sim as sim;
pub mod bench;
pub mod clock;
pub mod jitter;
pub mod lease;
pub mod realtime;
pub mod recorder;
pub mod staleness;
pub mod station;
