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
/// warnings reach the same output. A second call does nothing. Two rules hold whatever
/// `RUST_LOG` says: the Zenoh module that prints the whole session config at debug
/// (passwords included) stays at info, and lines of other crates than dexlink's are at most
/// [`OTHERS_PER_S`] a second (a peer that makes Zenoh log an error per message it sends,
/// such as denied liveliness tokens, cannot flood the output; dexlink's own events are
/// rate-limited where they are made).
pub fn init_logging() {
    use tracing_subscriber::prelude::*;
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn,dexlink=info"));
    let _ = tracing_subscriber::registry()
        .with(log_layer(
            filter,
            std::io::stderr,
            std::io::IsTerminal::is_terminal(&std::io::stderr()),
        ))
        .try_init();
}

/// Lines of crates other than dexlink's, a second at most (see [`init_logging`]).
pub const OTHERS_PER_S: u64 = 20;

/// The one formatting layer, writing to `w`, with [`init_logging`]'s two rules on `filter`.
fn log_layer<S, W>(
    filter: tracing_subscriber::EnvFilter,
    w: W,
    ansi: bool,
) -> impl tracing_subscriber::Layer<S>
where
    S: tracing::Subscriber + for<'a> tracing_subscriber::registry::LookupSpan<'a>,
    W: for<'a> tracing_subscriber::fmt::MakeWriter<'a> + Send + Sync + 'static,
{
    use tracing_subscriber::Layer;
    use tracing_subscriber::filter::FilterExt;
    let window = OthersWindow::default();
    // dynamic: judged at every event, never cached per callsite
    let rate = tracing_subscriber::filter::dynamic_filter_fn(move |m, _| window.admit(m));
    tracing_subscriber::fmt::layer()
        .with_writer(w)
        .with_ansi(ansi)
        .with_filter(filter.and(rate))
}

/// The second other crates' lines are counted in, and how many were let through.
#[derive(Debug, Default)]
struct OthersWindow {
    second: std::sync::atomic::AtomicU64,
    n: std::sync::atomic::AtomicU64,
}

impl OthersWindow {
    fn admit(&self, m: &tracing::Metadata<'_>) -> bool {
        use std::sync::atomic::Ordering;
        if m.target().starts_with("dexlink") || !m.is_event() {
            return true;
        }
        // zenoh::api::session prints `Config: {..}` at debug, the user's password in it
        if m.target() == "zenoh::api::session" && *m.level() > tracing::Level::INFO {
            return false;
        }
        let now = wall_ns() / 1_000_000_000;
        if self.second.swap(now, Ordering::AcqRel) != now {
            self.n.store(0, Ordering::Release);
        }
        self.n.fetch_add(1, Ordering::AcqRel) < OTHERS_PER_S
    }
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

#[cfg(test)]
mod tests {
    use std::sync::{Arc, Mutex};

    /// A writer into a shared buffer.
    #[derive(Clone, Default)]
    struct Buf(Arc<Mutex<Vec<u8>>>);

    impl std::io::Write for Buf {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    /// 5000 Zenoh errors in a moment reach the output as OTHERS_PER_S lines (less the one
    /// info line before them; two seconds' worth should the second turn); dexlink's own
    /// lines all pass; the config dump stays out at RUST_LOG=debug, the module's info
    /// lines stay.
    #[test]
    fn other_crates_lines_are_bounded_and_the_config_dump_is_kept_out() {
        use tracing_subscriber::prelude::*;
        let buf = Buf::default();
        let w = buf.clone();
        let layer = super::log_layer(
            tracing_subscriber::EnvFilter::new("debug"),
            move || w.clone(),
            false,
        );
        let subscriber = tracing_subscriber::registry().with(layer);
        tracing::subscriber::with_default(subscriber, || {
            tracing::debug!(target: "zenoh::api::session", "Config: password hunter2");
            tracing::info!(target: "zenoh::api::session", "close session");
            for k in 0..5000 {
                tracing::error!(target: "zenoh::net::routing", "denied token {k}");
            }
            for k in 0..100 {
                tracing::warn!(target: "dexlink::station", "event {k}");
            }
        });
        let text = String::from_utf8(buf.0.lock().unwrap().clone()).unwrap();
        let zenoh = text.lines().filter(|l| l.contains("denied token")).count() as u64;
        assert!(
            (super::OTHERS_PER_S - 1..=2 * super::OTHERS_PER_S).contains(&zenoh),
            "{zenoh}"
        );
        assert_eq!(text.lines().filter(|l| l.contains("event ")).count(), 100);
        assert!(!text.contains("hunter2"), "{text}");
        assert!(
            text.contains("close session"),
            "the module's info lines stay"
        );
    }
}
