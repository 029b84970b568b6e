//! # dexlink-robot-station
//!
//! The robot side of dexlink. [`control`] is the pure pipeline of the relative geometrical
//! constraint, one file per stage (called at 250 Hz by the station's control thread and in
//! lockstep by the lab's experiments, replay and learning evaluation). [`station::core`]
//! composes everything between the network and the hand (ingress validation, the lease,
//! jitter buffer, staleness, the lockstep tick) with no IO and an injected clock;
//! [`station`] runs it live as thin threads around Zenoh. [`driver`] is the hand behind a
//! trait (the simulator by default; the live station steps it on a thread of its own,
//! [`sim_thread`], as a real hand behind its bus), [`recorder`] the MCAP writer,
//! [`settings`] the one `station.toml`.
//!
//! Edges: the control module does no IO, reads no clock, takes no lock and allocates
//! nothing per tick. This crate never depends on the operator station: what both sides
//! share is `dexlink-common` (types, codec, records) and `dexlink-link` (Zenoh).

pub mod control;
pub mod driver;
pub mod lockstep;
pub mod scene;
pub mod sim_thread;

/// The simulator this station drives by default (re-exported so that benches and tools use
/// the very same build of it).
pub use dexlink_sim as sim;
pub mod jitter;
pub mod lease;
pub mod motion;
pub mod realtime;
pub mod recorder;
pub mod settings;
pub mod staleness;
pub mod station;
