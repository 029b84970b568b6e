//! Proves the control tick allocates nothing: a counting global allocator that counts only
//! on the thread under test, and a thousand ticks of a real grasp (contact sensing, IOP,
//! constraint, forces, admittance, IK, impedance) in every mode.

use dexlink_common::HandModel;
use dexlink_common::wire::ControlMode;
use dexlink_robot_station::control::{ControlConfig, Controller, TickOutput, fixture};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

struct Counting;

static ALLOCS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

// SAFETY: forwards to the system allocator; only adds a counter.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.with(|c| c.get()) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.with(|c| c.get()) {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn tick_allocates_nothing_in_any_mode() {
    for mode in [
        ControlMode::Proposed,
        ControlMode::NoConstraint,
        ControlMode::Baseline,
    ] {
        let cfg = ControlConfig {
            mode,
            ..ControlConfig::default()
        };
        let mut ctl = Controller::new(HandModel::default_hand(), cfg).unwrap();
        let inputs: Vec<_> = (0..1000).map(|k| fixture::grasp_input(&ctl, k)).collect();
        let mut out = TickOutput::new(3);
        ALLOCS.store(0, Ordering::SeqCst);
        COUNTING.with(|c| c.set(true));
        for inp in &inputs {
            ctl.tick(inp, &mut out);
        }
        COUNTING.with(|c| c.set(false));
        assert_eq!(
            ALLOCS.load(Ordering::SeqCst),
            0,
            "{mode:?}: the tick allocated"
        );
        assert!(
            out.n_grasping == 3,
            "{mode:?}: the scene should be a three-finger grasp"
        );
    }
    // The counter itself works: an allocation on the counted thread is seen.
    COUNTING.with(|c| c.set(true));
    let v: Vec<u8> = Vec::with_capacity(16);
    COUNTING.with(|c| c.set(false));
    drop(v);
    assert!(ALLOCS.load(Ordering::SeqCst) >= 1);
}
