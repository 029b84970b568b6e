//! # dexlink-link
//!
//! Everything dexlink says over Zenoh that is not a stream: the session configuration both
//! stations and the tests open their sessions with ([`SessionConfig`]), the two query
//! protocols on both of their sides (the control lease, [`lease`], and the NTP-style clock
//! exchange, [`clock`]) and the wall clock the wire's timestamps are taken from
//! ([`wall_ns`]).
//!
//! Edges: this crate knows nothing about control. What a lease request *decides* is the
//! robot station's (its lease table); this crate only carries the request and the reply.
//! Streams (fingertip frames, contact state, logs) are declared by the stations themselves
//! on the key expressions of [`dexlink_common::keyexpr`].

pub mod clock;
pub mod config;
pub mod lease;

pub use config::{LinkError, SessionConfig};

/// Wall-clock time, ns since the Unix epoch (the capture timestamp on the wire, the clock
/// exchange's four stamps and the log records' time). 0 if the clock reads before 1970.
pub fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}
