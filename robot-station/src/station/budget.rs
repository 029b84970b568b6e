//! The share of the ingress that operators other than the lease holder get: every payload is
//! decoded under the ingress's one lock, so without a bound a non-holder's flood (the
//! campaign: 112k puts/s) took the lock from the holder's frames, and her stream flapped
//! LIVE/HOLD. The wiring asks [`Budget::admit`] before it hands a frame to the ingress: the
//! holder's key (the one the last grant named) always passes; the others together get at
//! most [`NON_HOLDER_PER_WINDOW`] frames per [`WINDOW_NS`], the rest are counted and dropped
//! undecoded. Lock-free: atomics only, checked on Zenoh's receive threads.

use std::sync::RwLock;
use std::sync::atomic::{AtomicU64, Ordering};

/// The window the non-holders' frames are counted over, ns.
pub const WINDOW_NS: u64 = 100_000_000;
/// Frames all non-holders together may hand to the ingress per window (1000 a second: ten
/// operators streaming at 100 Hz while they wait for the lease, each refused with a reason).
pub const NON_HOLDER_PER_WINDOW: u64 = 100;

/// The budget (see the module doc).
#[derive(Debug, Default)]
pub struct Budget {
    /// The operator the last grant named (an id, as its key carries it).
    holder: RwLock<Option<String>>,
    /// The current window's start (ns) and the non-holder frames admitted in it.
    window: AtomicU64,
    admitted: AtomicU64,
    /// Non-holder frames dropped undecoded over the budget.
    pub dropped: AtomicU64,
}

impl Budget {
    /// The lease was granted to `holder`, or released (`None`).
    pub fn holder_is(&self, holder: Option<&str>) {
        *self.holder.write().unwrap_or_else(|p| p.into_inner()) = holder.map(String::from);
    }

    /// Whether a frame under operator `key_operator`'s key, arriving at `now_ns`, goes on
    /// to the ingress.
    pub fn admit(&self, key_operator: &str, now_ns: u64) -> bool {
        let holder = self.holder.read().unwrap_or_else(|p| p.into_inner());
        if holder.as_deref() == Some(key_operator) {
            return true;
        }
        drop(holder);
        let start = self.window.load(Ordering::Relaxed);
        if now_ns.saturating_sub(start) >= WINDOW_NS
            && self
                .window
                .compare_exchange(start, now_ns, Ordering::Relaxed, Ordering::Relaxed)
                .is_ok()
        {
            self.admitted.store(0, Ordering::Relaxed);
        }
        if self.admitted.fetch_add(1, Ordering::Relaxed) < NON_HOLDER_PER_WINDOW {
            true
        } else {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A flood of a million frames from others in one window: the holder's frames all
    /// pass, the others get their budget, and a new window gives them a new one.
    #[test]
    fn the_holder_passes_whatever_others_send() {
        let b = Budget::default();
        b.holder_is(Some("alice"));
        let mut passed = 0;
        for k in 0..1_000_000u64 {
            if b.admit("mallory", 1_000 + k) {
                passed += 1;
            }
            if k % 10_000 == 0 {
                assert!(b.admit("alice", 1_000 + k));
            }
        }
        assert_eq!(passed, NON_HOLDER_PER_WINDOW);
        assert_eq!(
            b.dropped.load(Ordering::Relaxed),
            1_000_000 - NON_HOLDER_PER_WINDOW
        );
        assert!(b.admit("mallory", 1_000 + WINDOW_NS + 1_000_000));
        b.holder_is(None);
        // with no holder, alice is one of the others
        let later = 10 * WINDOW_NS;
        let alice = (0..2 * NON_HOLDER_PER_WINDOW)
            .filter(|k| b.admit("alice", later + k))
            .count();
        assert_eq!(alice as u64, NON_HOLDER_PER_WINDOW);
    }
}
