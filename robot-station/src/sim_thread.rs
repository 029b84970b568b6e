//! The simulated hand on a thread of its own, as a real hand behind its bus: the live
//! station's driver.
//!
//! In lockstep ([`crate::lockstep`]) the control thread steps the physics itself, and a
//! step (about 0.1 ms, release build) is part of every tick's work. A real hand does not
//! wait for the loop: its controller runs by itself, the loop reads the latest sample and
//! writes targets. [`SimThread`] gives the simulator that shape: [`HandDriver::advance`]
//! hands the command to the simulator thread and returns at once; the thread steps one
//! period and publishes the state, which the next tick reads. The data flow is the
//! lockstep's (the state read at tick k is the one after the step commanded at tick k−1)
//! whenever the step finishes within the period; when it does not, the tick reads the
//! previous sample (counted as a stale read) and the simulator catches up, as a late bus
//! sample would be. The control thread never blocks on the simulator: both directions go
//! through lock-free queues.
//!
//! Dataflow: control thread `write`/`advance` → request queue → simulator thread
//! (`SimDriver::write`, `advance`, `scenario`, `read`) → reading queue → control thread
//! `read`.

use crate::driver::{
    DriverError, DriverEvent, DriverStats, HandCommand, HandDriver, HandState, JointCommand,
    SimDriver,
};
use crossbeam_queue::ArrayQueue;
use dexlink_common::{FingerMap, Mat3, Vec3};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;

/// Requests the simulator thread may fall behind by before one is dropped (the hand then
/// keeps its last targets one period longer, as hardware that missed a bus cycle).
pub const REQUESTS: usize = 8;

/// Counters of the simulator thread, shared with whoever reports them.
#[derive(Debug, Default)]
pub struct SimThreadCounters {
    /// Physics periods stepped.
    pub steps: AtomicU64,
    /// Ticks that read the sample of an earlier period because the step was not done.
    pub stale_reads: AtomicU64,
    /// Step requests dropped because the simulator was [`REQUESTS`] periods behind.
    pub dropped_requests: AtomicU64,
}

/// One step request: the targets and the grasp count the fixture decides on.
#[derive(Clone, Copy, Debug)]
struct Request {
    cmd: HandCommand,
    n_grasping: usize,
}

/// What the simulator thread publishes after each step.
#[derive(Clone, Copy, Debug)]
struct Sample {
    state: HandState,
    pose: Option<(Vec3, Mat3)>,
    step: u64,
}

/// The channels between the two threads.
#[derive(Debug)]
struct Channels {
    requests: ArrayQueue<Request>,
    samples: ArrayQueue<Sample>,
    events: ArrayQueue<DriverEvent>,
    error: ArrayQueue<DriverError>,
    stop: AtomicBool,
    counters: Arc<SimThreadCounters>,
}

/// [`SimDriver`] on its own thread (see the module doc).
#[derive(Debug)]
pub struct SimThread {
    ch: Arc<Channels>,
    worker: Option<JoinHandle<()>>,
    latest: Sample,
    requested: u64,
    cmd: HandCommand,
    n_grasping: usize,
    /// The simulator's error, once it has failed: every later read fails too (the thread has
    /// stopped; its last sample must not pass for a live hand).
    failed: Option<String>,
    /// When the simulator last answered or, if it had answered every request, when it was
    /// given the next: a late sample's age runs from there (not from a start long past).
    sampled_at: std::time::Instant,
}

impl SimThread {
    /// Start the simulator thread around `driver`, SCHED_FIFO at `priority` when the OS
    /// allows (below the control thread's, so it never delays a tick; unpinned, so it runs
    /// on whichever CPU is free), normal priority otherwise.
    pub fn spawn(mut driver: SimDriver, priority: Option<i32>) -> Result<SimThread, DriverError> {
        let n = driver.n_fingers();
        let mut state = HandState::new(n);
        driver.read(&mut state)?;
        let latest = Sample {
            state,
            pose: driver.object_pose(),
            step: 0,
        };
        let ch = Arc::new(Channels {
            requests: ArrayQueue::new(REQUESTS),
            samples: ArrayQueue::new(4),
            events: ArrayQueue::new(16),
            error: ArrayQueue::new(1),
            stop: AtomicBool::new(false),
            counters: Arc::new(SimThreadCounters::default()),
        });
        let worker_ch = ch.clone();
        let worker = std::thread::Builder::new()
            .name("dexlink-sim".into())
            .spawn(move || {
                if let Some(p) = priority
                    && let Err(e) = crate::realtime::fifo_unpinned(p)
                {
                    tracing::info!(target: "dexlink::station", "simulator thread: normal priority (SCHED_FIFO {p} refused: {e})");
                }
                run(driver, &worker_ch);
            })
            .map_err(|e| DriverError::Hardware(format!("cannot start the simulator thread: {e}")))?;
        let hold = JointCommand {
            q_target: [0.0; 3],
            stiffness: [0.0; 3],
            damping: [0.0; 3],
            tau_ff: [0.0; 3],
        };
        Ok(SimThread {
            ch,
            worker: Some(worker),
            latest,
            requested: 0,
            cmd: HandCommand {
                fingers: FingerMap::splat(n, hold),
            },
            n_grasping: 0,
            failed: None,
            sampled_at: std::time::Instant::now(),
        })
    }

    /// The simulator thread's counters.
    pub fn counters(&self) -> Arc<SimThreadCounters> {
        self.ch.counters.clone()
    }

    /// Wait until every requested step is done and its sample taken (tests, and a clean
    /// stop); gives up after `timeout`. True when caught up.
    pub fn wait_caught_up(&mut self, timeout: std::time::Duration) -> bool {
        let end = std::time::Instant::now() + timeout;
        loop {
            self.take_samples();
            if self.latest.step >= self.requested {
                return true;
            }
            if std::time::Instant::now() > end {
                return false;
            }
            std::thread::sleep(std::time::Duration::from_micros(200));
        }
    }

    fn take_samples(&mut self) {
        let mut new = false;
        while let Some(s) = self.ch.samples.pop() {
            self.latest = s;
            new = true;
        }
        if new {
            self.sampled_at = std::time::Instant::now();
        }
    }
}

/// The simulator thread: step for every request, publish each sample; park between.
fn run(mut driver: SimDriver, ch: &Channels) {
    let n = driver.n_fingers();
    let mut state = HandState::new(n);
    let mut step = 0u64;
    while !ch.stop.load(Ordering::Acquire) {
        let Some(req) = ch.requests.pop() else {
            std::thread::park_timeout(std::time::Duration::from_millis(20));
            continue;
        };
        let result = driver
            .write(&req.cmd)
            .and_then(|()| driver.advance())
            .and_then(|()| driver.read(&mut state));
        if let Err(e) = result {
            // the loop answers by stopping the hand; nothing more to simulate
            let _ = ch.error.push(e);
            return;
        }
        if let Some(ev) = driver.scenario(req.n_grasping) {
            let _ = ch.events.push(ev);
        }
        step += 1;
        ch.counters.steps.fetch_add(1, Ordering::Relaxed);
        ch.samples.force_push(Sample {
            state,
            pose: driver.object_pose(),
            step,
        });
    }
}

impl HandDriver for SimThread {
    fn n_fingers(&self) -> usize {
        self.cmd.fingers.len()
    }

    fn read(&mut self, out: &mut HandState) -> Result<(), DriverError> {
        if let Some(why) = &self.failed {
            return Err(DriverError::Hardware(format!(
                "the simulator thread stopped: {why}"
            )));
        }
        if let Some(e) = self.ch.error.pop() {
            self.failed = Some(e.to_string());
            return Err(e);
        }
        self.take_samples();
        if self.latest.step < self.requested {
            self.ch.counters.stale_reads.fetch_add(1, Ordering::Relaxed);
        }
        *out = self.latest.state;
        Ok(())
    }

    fn write(&mut self, cmd: &HandCommand) -> Result<(), DriverError> {
        self.cmd = *cmd;
        Ok(())
    }

    fn advance(&mut self) -> Result<(), DriverError> {
        if self.latest.step >= self.requested {
            self.sampled_at = std::time::Instant::now();
        }
        let req = Request {
            cmd: self.cmd,
            n_grasping: self.n_grasping,
        };
        if self.ch.requests.push(req).is_ok() {
            self.requested += 1;
        } else {
            self.ch
                .counters
                .dropped_requests
                .fetch_add(1, Ordering::Relaxed);
        }
        if let Some(w) = &self.worker {
            w.thread().unpark();
        }
        Ok(())
    }

    fn object_pose(&self) -> Option<(Vec3, Mat3)> {
        self.latest.pose
    }

    fn stats(&self) -> DriverStats {
        let c = &self.ch.counters;
        DriverStats {
            states: c.steps.load(Ordering::Relaxed),
            stale_reads: c.stale_reads.load(Ordering::Relaxed),
            dropped_commands: c.dropped_requests.load(Ordering::Relaxed),
        }
    }

    /// 0 while the simulator keeps up (the sample read is of the step last asked for);
    /// behind, the time since it last answered or was last caught up.
    fn state_age_ns(&self) -> u64 {
        if self.latest.step >= self.requested {
            return 0;
        }
        u64::try_from(self.sampled_at.elapsed().as_nanos()).unwrap_or(u64::MAX)
    }

    /// The grasp count goes with the next step request (the fixture decides one period
    /// later than in lockstep, 4 ms in a 0.5 s wait); events come back with the samples.
    fn scenario(&mut self, n_grasping: usize) -> Option<DriverEvent> {
        self.n_grasping = n_grasping;
        self.ch.events.pop()
    }
}

impl Drop for SimThread {
    fn drop(&mut self) {
        self.ch.stop.store(true, Ordering::Release);
        if let Some(w) = self.worker.take() {
            w.thread().unpark();
            let _ = w.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dexlink_common::HandModel;
    use dexlink_sim::{ObjectSpec, SimConfig};
    use std::time::Duration;

    fn commands(n: usize, k: usize) -> HandCommand {
        let g = crate::control::ImpedanceGains::default();
        let s = (k as f64 * 0.01).sin();
        HandCommand {
            fingers: FingerMap::splat(
                n,
                JointCommand {
                    q_target: [0.05 * s, 0.4 + 0.3 * s, 0.5 + 0.2 * s],
                    stiffness: g.stiffness,
                    damping: g.damping,
                    tau_ff: [0.0, 0.01, 0.0],
                },
            ),
        }
    }

    /// A sample the simulator has not made yet is as old as the request for it, not as the
    /// thread: a first step asked for long after the start is not a lost hand.
    #[test]
    fn a_late_sample_is_as_old_as_its_request() {
        let hand = HandModel::default_hand();
        let obj = ObjectSpec::load("screwdriver").unwrap();
        let d = SimDriver::new(&hand, Some(&obj), SimConfig::default()).unwrap();
        let mut thr = SimThread::spawn(d, None).unwrap();
        let mut st = HandState::new(3);
        std::thread::sleep(Duration::from_millis(300));
        thr.read(&mut st).unwrap();
        assert_eq!(thr.state_age_ns(), 0, "nothing asked for yet");
        thr.write(&commands(3, 0)).unwrap();
        thr.advance().unwrap();
        // at once: the step may not be done, and its sample is then microseconds late
        thr.read(&mut st).unwrap();
        assert!(
            thr.state_age_ns() < 100_000_000,
            "{} ns",
            thr.state_age_ns()
        );
        assert!(thr.wait_caught_up(Duration::from_secs(5)));
        thr.read(&mut st).unwrap();
        assert_eq!(thr.state_age_ns(), 0, "caught up");
    }

    /// Stepped one request at a time, the thread's trajectory is the lockstep driver's,
    /// bit for bit: same physics, same order, the state of step k read at tick k+1.
    #[test]
    fn caught_up_it_is_the_lockstep_driver() {
        let hand = HandModel::default_hand();
        let obj = ObjectSpec::load("screwdriver").unwrap();
        let mk = || SimDriver::new(&hand, Some(&obj), SimConfig::default()).unwrap();
        let mut lock = mk();
        let mut thr = SimThread::spawn(mk(), None).unwrap();
        let (mut a, mut b) = (HandState::new(3), HandState::new(3));
        for k in 0..300 {
            lock.read(&mut a).unwrap();
            assert!(thr.wait_caught_up(Duration::from_secs(5)));
            thr.read(&mut b).unwrap();
            assert_eq!(a, b, "tick {k}");
            assert_eq!(lock.object_pose(), thr.object_pose(), "tick {k}");
            let c = commands(3, k);
            lock.write(&c).unwrap();
            lock.advance().unwrap();
            thr.write(&c).unwrap();
            thr.advance().unwrap();
        }
        assert!(thr.wait_caught_up(Duration::from_secs(5)));
        assert_eq!(thr.counters().steps.load(Ordering::Relaxed), 300);
    }

    /// A tick never waits: reading before the step is done gives the earlier sample and
    /// counts it; a non-finite command ends in the simulator's error on a later read.
    #[test]
    fn a_read_never_waits_and_an_error_comes_back() {
        let hand = HandModel::default_hand();
        let d = SimDriver::new(&hand, None, SimConfig::default()).unwrap();
        let mut thr = SimThread::spawn(d, None).unwrap();
        let mut s = HandState::new(3);
        for k in 0..50 {
            thr.write(&commands(3, k)).unwrap();
            thr.advance().unwrap();
            thr.read(&mut s).unwrap();
        }
        assert!(thr.wait_caught_up(Duration::from_secs(5)));
        let c = thr.counters();
        // every read above came right after its request: most found the step not done, and
        // requests beyond the queue's depth were dropped, not waited for
        assert!(c.stale_reads.load(Ordering::Relaxed) > 0);
        let (steps, dropped) = (
            c.steps.load(Ordering::Relaxed),
            c.dropped_requests.load(Ordering::Relaxed),
        );
        assert_eq!(steps + dropped, 50, "{steps} + {dropped}");
        let mut bad = commands(3, 0);
        bad.fingers.as_mut_slice()[1].q_target[2] = f64::NAN;
        thr.write(&bad).unwrap();
        thr.advance().unwrap();
        let deadline = std::time::Instant::now() + Duration::from_secs(5);
        let err = loop {
            if let Err(e) = thr.read(&mut s) {
                break e;
            }
            assert!(std::time::Instant::now() < deadline, "no error came back");
            std::thread::sleep(Duration::from_millis(1));
        };
        assert!(matches!(err, DriverError::Sim(_)), "{err}");
        // and from then on every read fails: the last sample is not a live hand
        assert!(thr.read(&mut s).is_err());
    }
}
