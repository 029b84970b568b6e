//! # dexlink-link
//!
//! Everything dexlink says over Zenoh that is not a stream: the session configuration both
//! stations and the tests open their sessions with ([`SessionConfig`]), the two query
//! protocols on both of their sides (the control lease, [`lease`], and the NTP-style clock
//! exchange, [`clock`]) and the wall clock the wire's timestamps are taken from
//! ([`wall_ns`]), the logging every dexlink process sets up ([`init_logging`]), and who
//! may reach a station: authentication, access control and the refusal to listen exposed
//! without them ([`secure`]).
//!
//! Edges: this crate knows nothing about control. What a lease request *decides* is the
//! robot station's (its lease table); this crate only carries the request and the reply.
//! Streams (fingertip frames, contact state, logs) are declared by the stations themselves
//! on the key expressions of [`dexlink_common::keyexpr`].

pub mod cli;
pub mod clock;
pub mod config;
pub mod lease;
pub mod secure;

pub use config::{LinkError, MAX_ZENOH_MESSAGE_BYTES, SessionConfig};

/// Log to stderr through `tracing`, filtered by `RUST_LOG` (default: dexlink's events at
/// info, everything else, Zenoh's own warnings included, at warn); colours only on a
/// terminal. Every dexlink binary calls this first, so a station's events and Zenoh's
/// warnings reach the same output. A second call does nothing.
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn,dexlink=info"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .try_init();
}

/// A station's clock as another host's would read it: this host's wall clock moved by
/// `offset_ns` and running `drift_ppm` fast from the moment it was made. What network
/// emulation uses for an operator whose clock is off (an hour, 100 ppm: issue 18's clock
/// skew); a real station uses [`HostClock::real`], this host's own clock.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HostClock {
    pub offset_ns: i64,
    pub drift_ppm: f64,
    /// Where the drift starts, this host's wall clock, ns.
    pub from_ns: u64,
}

impl HostClock {
    /// This host's own wall clock.
    pub fn real() -> HostClock {
        HostClock::skewed(0, 0.0)
    }

    /// This host's clock `offset_ns` off and `drift_ppm` fast from now.
    pub fn skewed(offset_ns: i64, drift_ppm: f64) -> HostClock {
        HostClock {
            offset_ns,
            drift_ppm,
            from_ns: wall_ns(),
        }
    }

    /// The time on this clock now, ns since the Unix epoch.
    pub fn now_ns(&self) -> u64 {
        self.at(wall_ns())
    }

    /// The time on this clock when this host's wall clock reads `wall` (0 before the
    /// epoch): `wall + offset + drift·(wall − from)`.
    pub fn at(&self, wall: u64) -> u64 {
        let drift = (wall.saturating_sub(self.from_ns) as f64 * self.drift_ppm * 1e-6) as i64;
        (wall as i128 + self.offset_ns as i128 + drift as i128).clamp(0, u64::MAX as i128) as u64
    }
}

/// Wall-clock time, ns since the Unix epoch (the capture timestamp on the wire, the clock
/// exchange's four stamps and the log records' time). 0 if the clock reads before 1970.
pub fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}
