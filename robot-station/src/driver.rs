//! The hand-driver trait: what the control loop needs from a hand, simulated or real.
//!
//! Read state (joint angles and rates, fingertip wrenches, time); write joint impedance
//! targets and feed-forward torques; start, stop into a safe state, count, and say how old its
//! state is. A hardware driver is one more implementation of [`HandDriver`], chosen once when
//! the station starts (the station and the loop are generic over it: no dynamic dispatch in
//! the tick). [`SimDriver`] (lockstep) and [`crate::sim_thread::SimThread`] (the live
//! station's) are the simulator's.

use crate::control::Wrench;
use dexlink_common::{FingerMap, HandModel, Mat3, Vec3};
use dexlink_sim::{FingerCommand, ObjectSpec, SimConfig, SimError, SimHand};

/// One finger's measured state.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FingerState {
    pub q: [f64; 3],
    pub qd: [f64; 3],
    /// Sensor frame: force on the fingertip (N), moment about the sensor origin (N·mm).
    pub wrench: Wrench,
}

/// The hand's measured state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandState {
    /// Driver clock, ns (simulated time for the simulator).
    pub time_ns: u64,
    pub fingers: FingerMap<FingerState>,
}

impl HandState {
    pub fn new(n: usize) -> HandState {
        HandState {
            time_ns: 0,
            fingers: FingerMap::splat(n, FingerState::default()),
        }
    }
}

/// Joint impedance targets and feed-forward torques for one finger's actuated joints.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointCommand {
    pub q_target: [f64; 3],
    pub stiffness: [f64; 3],
    pub damping: [f64; 3],
    pub tau_ff: [f64; 3],
}

/// A command for the whole hand.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HandCommand {
    pub fingers: FingerMap<JointCommand>,
}

/// Why a driver failed. The loop answers any of these by stopping the hand safely.
#[derive(Debug, thiserror::Error)]
pub enum DriverError {
    #[error("simulator: {0}")]
    Sim(#[from] SimError),
    #[error("hand hardware: {0}")]
    Hardware(String),
    /// The hand's state stopped arriving: the loop stops the hand ([`HandDriver::stop_safe`]).
    #[error(
        "the hand's state is {age_ms:.0} ms old (the limit is {limit_ms:.0} ms): the hand stopped answering"
    )]
    StateLost { age_ms: f64, limit_ms: f64 },
}

/// How late the hand's state may be (`[hand]` in `station.toml`): the loop holds the
/// operator's command while the state is older than `hold_ms` and stops the hand past
/// `lost_ms` ([`HandDriver::state_age_ns`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StateLimits {
    pub hold_ms: f64,
    pub lost_ms: f64,
}

impl Default for StateLimits {
    /// 10 and 20 periods of the 250 Hz loop: a stop within 100 ms of the hand's last state.
    fn default() -> Self {
        StateLimits {
            hold_ms: 40.0,
            lost_ms: 80.0,
        }
    }
}

/// A driver's own counts, named alike for every hand (the run summary's `driver`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct DriverStats {
    /// Hand states received (the simulator: periods stepped).
    pub states: u64,
    /// Reads that found no state newer than the read before (the hand's state was late).
    pub stale_reads: u64,
    /// Commands not passed on to the hand (its queue was full; it keeps the last targets).
    pub dropped_commands: u64,
}

/// A hand the control loop can drive.
pub trait HandDriver: Send {
    fn n_fingers(&self) -> usize;
    /// Bring the hand up before the first tick (connect, check that it senses what the loop
    /// needs); an error refuses the start, with its reason.
    fn start(&mut self) -> Result<(), DriverError> {
        Ok(())
    }
    /// Leave the hand in its safe state (holding where it is) and write nothing more: called
    /// once when the loop stops, at the end of a run or on a fault.
    fn stop_safe(&mut self) {}
    /// The driver's counts so far.
    fn stats(&self) -> DriverStats;
    /// How old the state the last [`HandDriver::read`] returned is, ns: the time since the
    /// hand last sent one (the simulator on its thread: the periods it is behind). The loop
    /// holds the operator's command past `[hand] state_hold_ms` and stops the hand past
    /// `state_lost_ms`.
    fn state_age_ns(&self) -> u64;
    /// Latest measured state.
    fn read(&mut self, out: &mut HandState) -> Result<(), DriverError>;
    /// Set the targets that hold until the next write.
    fn write(&mut self, cmd: &HandCommand) -> Result<(), DriverError>;
    /// Let one control period pass. A simulator steps its physics here (so the same loop runs
    /// paced against a clock or lockstep as fast as possible); hardware, whose time passes by
    /// itself, does nothing.
    fn advance(&mut self) -> Result<(), DriverError>;
    /// Motion capture of the object, if the setup has one (used for learning data only).
    fn object_pose(&self) -> Option<(Vec3, Mat3)> {
        None
    }
    /// What the driver's own setup did or saw this period, told how many fingers grasp: the
    /// simulated fixture letting go of the object, the object leaving the hand. Hardware
    /// without such a setup has nothing to say.
    fn scenario(&mut self, n_grasping: usize) -> Option<DriverEvent> {
        let _ = n_grasping;
        None
    }
}

/// Something a driver's setup did or saw (see [`HandDriver::scenario`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DriverEvent {
    FixtureReleased {
        grasping: usize,
    },
    /// The object is farther than `distance_mm` from where it started.
    ObjectDropped {
        distance_mm: f64,
    },
}

/// The simulated setup of a teleoperation session: the object starts in a fixture, which
/// lets go once at least two fingers have grasped it for `release_after_s`; the object
/// counts as dropped once it is `drop_distance_mm` from where it started.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FixtureRelease {
    /// How long the grasp must hold before the fixture lets go, s.
    pub release_after_s: f64,
    /// Distance from its start at which the object counts as dropped, mm.
    pub drop_distance_mm: f64,
}

impl Default for FixtureRelease {
    fn default() -> Self {
        FixtureRelease {
            release_after_s: 0.5,
            drop_distance_mm: 40.0,
        }
    }
}

/// The fixture's state (ticks counted at the simulator's control period).
#[derive(Clone, Copy, Debug)]
struct Fixture {
    cfg: FixtureRelease,
    start_mm: Vec3,
    tick: u64,
    grasp_since: Option<u64>,
    released: bool,
    dropped: bool,
}

/// The simulator as a hand driver.
#[derive(Debug)]
pub struct SimDriver {
    pub sim: SimHand,
    cmd: FingerMap<FingerCommand>,
    fixture: Option<Fixture>,
    steps: u64,
}

impl SimDriver {
    pub fn new(
        hand: &HandModel,
        object: Option<&ObjectSpec>,
        cfg: SimConfig,
    ) -> Result<SimDriver, DriverError> {
        let sim = SimHand::new(hand, object, cfg)?;
        let n = hand.n_fingers();
        let mut cmd = FingerMap::splat(n, FingerCommand::hold([0.0; 3]));
        for (i, f) in sim.reading().fingers.iter() {
            cmd[i] = FingerCommand::hold(f.q);
        }
        Ok(SimDriver {
            sim,
            cmd,
            fixture: None,
            steps: 0,
        })
    }

    /// With the fixture that lets go of the object once it is grasped (the stations' and
    /// the demo's setup; the lab releases its fixture itself).
    pub fn with_fixture_release(mut self, cfg: FixtureRelease) -> SimDriver {
        self.fixture = Some(Fixture {
            cfg,
            start_mm: self.sim.reading().object_position_mm,
            tick: 0,
            grasp_since: None,
            released: false,
            dropped: false,
        });
        self
    }
}

impl HandDriver for SimDriver {
    fn n_fingers(&self) -> usize {
        self.cmd.len()
    }

    fn read(&mut self, out: &mut HandState) -> Result<(), DriverError> {
        let r = self.sim.reading();
        out.time_ns = r.time_ns;
        for (i, f) in r.fingers.iter() {
            out.fingers[i] = FingerState {
                q: f.q,
                qd: f.qd,
                wrench: Wrench {
                    force: f.force_n,
                    torque: f.torque_nmm,
                },
            };
        }
        Ok(())
    }

    fn write(&mut self, cmd: &HandCommand) -> Result<(), DriverError> {
        for (i, c) in cmd.fingers.iter() {
            self.cmd[i] = FingerCommand {
                q_target: c.q_target,
                stiffness: c.stiffness,
                damping: c.damping,
                tau_ff: c.tau_ff,
            };
        }
        Ok(())
    }

    fn advance(&mut self) -> Result<(), DriverError> {
        self.sim.step(&self.cmd)?;
        self.steps += 1;
        Ok(())
    }

    fn stats(&self) -> DriverStats {
        DriverStats {
            states: self.steps,
            ..DriverStats::default()
        }
    }

    /// Lockstep: every read is of the step just taken.
    fn state_age_ns(&self) -> u64 {
        0
    }

    fn object_pose(&self) -> Option<(Vec3, Mat3)> {
        let r = self.sim.reading();
        Some((r.object_position_mm, r.object_rotation))
    }

    fn scenario(&mut self, n_grasping: usize) -> Option<DriverEvent> {
        let f = self.fixture.as_mut()?;
        f.tick += 1;
        let mut event = None;
        if !f.released {
            if n_grasping >= 2 {
                let since = *f.grasp_since.get_or_insert(f.tick);
                // ticks of the simulator's control period
                let dt = self.sim.config().control_dt_s;
                let ticks = (f.cfg.release_after_s / dt).round() as u64;
                if f.tick - since > ticks {
                    self.sim.release_object();
                    f.released = true;
                    event = Some(DriverEvent::FixtureReleased {
                        grasping: n_grasping,
                    });
                }
            } else {
                f.grasp_since = None;
            }
        }
        let moved = (self.sim.reading().object_position_mm - f.start_mm).norm();
        if f.released && !f.dropped && moved > f.cfg.drop_distance_mm {
            f.dropped = true;
            event = event.or(Some(DriverEvent::ObjectDropped {
                distance_mm: f.cfg.drop_distance_mm,
            }));
        }
        event
    }
}
