//! The scripted operator for the paper's tasks (Fig. 5): a synthetic human whose intended
//! fingertip motion follows an intended object motion, and whose fingers, with no haptic
//! feedback, push into the object (paper: 12-14 mm in-grasp, 5-12 mm sliding, 4-6 mm
//! pivoting), with physiological tremor and trial-to-trial variation from a seed.
//!
//! Like a glove, it produces operator *joint angles* (robot-hand joint space, through the
//! same IK as the robot); the fingertip positions are their forward kinematics. The same
//! trajectory therefore drives the proposed method (fingertips) and the baseline (joint
//! angles), the paper's fair comparison.
//!
//! Geometry (palm frame, mm): the grip's axis starts along y; thumb on the −x side and
//! middle on the +x side pinch it across at y = y_pinch; the index touches 20 mm further
//! along the axis, on the +x side 45° above the equator, so that it can both slide along
//! and push the grip into a pivot.

use dexlink_common::{FingerId, FingerMap, HandModel, Mat3, Vec3};
use dexlink_robot_station::control::ik;
use dexlink_robot_station::lockstep::OperatorSample;
use nalgebra::Rotation3;
use serde::{Deserialize, Serialize};

/// The tasks of Fig. 5.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Task {
    /// (a)→(b): thumb + middle rotate the grip about world z.
    InGrasp,
    /// (b)→(c): the index initializes its contact (finger gaiting).
    Gaiting,
    /// (c)→(d): the thumb-middle pinch slides along the grip.
    Sliding,
    /// (d)→(e): the index pivots the grip about the thumb-middle axis, ending in a tripod.
    Pivoting,
    /// All four, continuously.
    Sequence,
}

impl Task {
    pub fn parse(s: &str) -> Option<Task> {
        Some(match s {
            "in-grasp" => Task::InGrasp,
            "gaiting" => Task::Gaiting,
            "sliding" => Task::Sliding,
            "pivoting" => Task::Pivoting,
            "sequence" => Task::Sequence,
            _ => return None,
        })
    }
    pub fn name(self) -> &'static str {
        match self {
            Task::InGrasp => "in-grasp",
            Task::Gaiting => "gaiting",
            Task::Sliding => "sliding",
            Task::Pivoting => "pivoting",
            Task::Sequence => "sequence",
        }
    }
}

/// One phase of a task, with its time span (s).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Phase {
    pub task: Task,
    pub start: f64,
    /// End of the motion; the hold (steady state) lasts until `end`.
    pub motion_end: f64,
    pub end: f64,
}

/// Trial-to-trial parameters of the synthetic operator.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct OperatorParams {
    pub rotation_deg: f64,
    pub slide_mm: f64,
    pub pivot_deg: f64,
    /// Largest push into the object [thumb, middle] per task, mm.
    pub push_in_grasp: [f64; 2],
    pub push_sliding: [f64; 2],
    pub push_pivoting: [f64; 2],
    /// Index push once it has made contact, mm.
    pub push_index: f64,
    pub tremor_mm: f64,
    pub tremor_phase: [f64; 9],
    /// Duration of each motion, s.
    pub motion_s: f64,
}

impl OperatorParams {
    /// The paper's operator, varied by `seed`: rotation 37 ± 3°, slide 17 ± 1 mm, pivot
    /// 35 ± 4°, pushes as reported in III-B.
    pub fn sample(seed: u64) -> OperatorParams {
        let mut rng = dexlink_common::rng::Rng::from_state(
            seed.wrapping_mul(0x2545_F491_4F6C_DD1D) ^ 0xD1B5_4A32_D192_ED03,
        );
        let mut u = |lo: f64, hi: f64| lo + (hi - lo) * rng.uniform();
        let mut phase = [0.0; 9];
        let rotation_deg = u(34.0, 40.0);
        let slide_mm = u(16.0, 18.0);
        let pivot_deg = u(31.0, 39.0);
        let push_in_grasp = [u(12.0, 14.0), u(10.0, 12.0)];
        let push_sliding = [u(10.0, 12.0), u(5.0, 6.0)];
        let push_pivoting = [u(5.0, 6.0), u(4.0, 5.0)];
        let push_index = u(4.0, 6.0);
        let motion_s = u(2.7, 3.3);
        for p in &mut phase {
            *p = u(0.0, std::f64::consts::TAU);
        }
        OperatorParams {
            rotation_deg,
            slide_mm,
            pivot_deg,
            push_in_grasp,
            push_sliding,
            push_pivoting,
            push_index,
            tremor_mm: 0.2,
            tremor_phase: phase,
            motion_s,
        }
    }
}

/// Minimum-jerk 0→1 profile.
fn mj(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * x * (10.0 - 15.0 * x + 6.0 * x * x)
}

/// Grip radius used by the operator's intention, mm (the screwdriver's).
pub const GRIP_RADIUS: f64 = 15.0;
/// Fingertip contact radius of the default hand, mm.
const TIP: f64 = 10.0;
/// y of the pinch on the grip, palm frame.
const Y_PINCH: f64 = 0.0;
/// Index contact: this far along the grip from the pinch, mm, and this far above the equator.
const INDEX_ALONG: f64 = 20.0;
const INDEX_ELEVATION: f64 = std::f64::consts::FRAC_PI_4;

/// The scripted operator of one trial.
#[derive(Clone, Debug)]
pub struct ScriptedOperator {
    pub task: Task,
    pub params: OperatorParams,
    pub phases: Vec<Phase>,
    /// Object centre at the start, palm frame, mm.
    pub centre: Vec3,
    hand: HandModel,
    q_prev: FingerMap<[f64; 3]>,
}

/// Time the fixture holds the object while the operator closes the grasp, s.
pub const RELEASE_S: f64 = 1.0;
/// Time of the start of the first task motion, s.
pub const TASK_START_S: f64 = 1.5;
const HOLD_S: f64 = 1.0;

/// The operator's intention at one instant (for metrics and plots).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intent {
    /// Intended object rotation about z (in-grasp), and pivot about the pinch axis, rad.
    pub yaw: f64,
    pub pivot: f64,
    /// Slide of the pinch along the grip, mm.
    pub slide: f64,
    /// Index engaged (0 retracted … 1 pushing).
    pub index_engaged: f64,
}

impl ScriptedOperator {
    pub fn new(task: Task, seed: u64, centre: Vec3, hand: HandModel) -> ScriptedOperator {
        let params = OperatorParams::sample(seed);
        let m = params.motion_s;
        let mut phases = Vec::new();
        let mut t = TASK_START_S;
        let order: &[Task] = match task {
            Task::Sequence => &[Task::InGrasp, Task::Gaiting, Task::Sliding, Task::Pivoting],
            t => std::slice::from_ref(match t {
                Task::InGrasp => &Task::InGrasp,
                Task::Gaiting => &Task::Gaiting,
                Task::Sliding => &Task::Sliding,
                _ => &Task::Pivoting,
            }),
        };
        for &p in order {
            let motion = if p == Task::Gaiting { 0.6 * m } else { m };
            phases.push(Phase {
                task: p,
                start: t,
                motion_end: t + motion,
                end: t + motion + HOLD_S,
            });
            t += motion + HOLD_S;
        }
        let n = hand.n_fingers();
        let mut op = ScriptedOperator {
            task,
            params,
            phases,
            centre,
            q_prev: FingerMap::splat(n, [0.0; 3]),
            hand,
        };
        for f in FingerId::all(n) {
            op.q_prev[f] = op.hand.finger(f).mid_range();
        }
        op
    }

    /// End of the trial, s.
    pub fn duration(&self) -> f64 {
        self.phases.last().map(|p| p.end).unwrap_or(TASK_START_S)
    }

    fn progress(&self, task: Task, t: f64) -> f64 {
        match self.phases.iter().find(|p| p.task == task) {
            Some(p) => mj((t - p.start) / (p.motion_end - p.start)),
            None => {
                // a task not in this trial: done before (the standalone task starts from
                // the state the sequence would have reached), or not at all
                0.0
            }
        }
    }

    /// Whether the index takes part from the start (tripod start).
    fn index_from_start(&self) -> bool {
        matches!(self.task, Task::Sliding | Task::Pivoting)
    }

    pub fn intent(&self, t: f64) -> Intent {
        let p = &self.params;
        let index_engaged = if self.index_from_start() {
            1.0
        } else {
            self.progress(Task::Gaiting, t)
        };
        Intent {
            // thumb toward +y, middle toward −y: each toward its own base
            yaw: -p.rotation_deg.to_radians() * self.progress(Task::InGrasp, t),
            pivot: p.pivot_deg.to_radians() * self.progress(Task::Pivoting, t),
            slide: p.slide_mm * self.progress(Task::Sliding, t),
            index_engaged,
        }
    }

    /// Push into the object of the thumb or middle at time t (mm): 3 mm to close the
    /// grasp, then each phase's penetration, blended in over the first half of its motion
    /// (no haptic feedback: it is never taken back).
    fn push(&self, f: FingerId, t: f64) -> f64 {
        let k = if f == FingerId::THUMB { 0 } else { 1 };
        let p = &self.params;
        let mut push = 3.0;
        for ph in &self.phases {
            let target = match ph.task {
                Task::InGrasp => p.push_in_grasp[k],
                Task::Sliding => p.push_sliding[k],
                Task::Pivoting => p.push_pivoting[k],
                Task::Gaiting | Task::Sequence => push,
            };
            let a = mj((t - ph.start) / (0.5 * (ph.motion_end - ph.start)));
            push += a * (target - push);
        }
        push
    }

    /// Push of the index (mm; negative: off the surface).
    fn index_push(&self, engaged: f64, approach: f64) -> f64 {
        if self.index_from_start() {
            -12.0 * (1.0 - approach) + self.params.push_index * approach
        } else {
            (1.0 - engaged) * -15.0 + engaged * self.params.push_index
        }
    }

    /// Intended fingertip targets (palm frame) at time t, before tremor.
    pub fn targets(&self, t: f64) -> FingerMap<Vec3> {
        let it = self.intent(t);
        let n = self.hand.n_fingers();
        let pinch = Vec3::new(self.centre.x, Y_PINCH, self.centre.z);
        // intended object rotation about the pinch point: yaw about world z, then pivot about
        // the (yawed) pinch axis x
        let r: Mat3 = *Rotation3::from_axis_angle(&Vec3::z_axis(), it.yaw).matrix()
            * *Rotation3::from_axis_angle(&Vec3::x_axis(), -it.pivot).matrix();
        let approach = mj(t / 0.6);
        let d = GRIP_RADIUS + TIP;
        let mut out = FingerMap::splat(n, Vec3::zeros());
        for f in FingerId::all(n) {
            // contact point (sphere centre on the surface) and inward normal, object frame
            // relative to the pinch point
            let (c, inward) = match f.index() {
                0 => (Vec3::new(-d, -it.slide, 0.0), Vec3::x()),
                2 => (Vec3::new(d, -it.slide, 0.0), -Vec3::x()),
                1 => {
                    let u = Vec3::new(INDEX_ELEVATION.cos(), 0.0, INDEX_ELEVATION.sin());
                    (u * d + Vec3::new(0.0, INDEX_ALONG, 0.0), -u)
                }
                _ => (Vec3::new(d, -20.0 * f.index() as f64, 0.0), -Vec3::x()),
            };
            let push = match f.index() {
                0 | 2 => -6.0 * (1.0 - approach) + approach * self.push(f, t),
                1 => self.index_push(it.index_engaged, approach),
                _ => -15.0,
            };
            // a finger that is not engaged rests off the object, not moving with it
            let resting = f.index() > 2 || (f == FingerId::INDEX && it.index_engaged == 0.0);
            out[f] = if resting {
                pinch + c + inward * push
            } else {
                pinch + r * (c + inward * push)
            };
        }
        out
    }

    /// The glove frame at time t: tremor added, joint angles by IK (warm-started like a
    /// continuous stream), fingertip positions by FK of those angles.
    pub fn sample(&mut self, t: f64) -> FingerMap<OperatorSample> {
        let targets = self.targets(t);
        let n = self.hand.n_fingers();
        let mut out = FingerMap::splat(
            n,
            OperatorSample {
                x_o: Vec3::zeros(),
                valid: true,
                q_o: None,
            },
        );
        for f in FingerId::all(n) {
            let ph = &self.params.tremor_phase;
            let k = 3 * (f.index() % 3);
            let w = std::f64::consts::TAU * 9.0;
            let tremor = Vec3::new(
                (w * t + ph[k]).sin(),
                (w * 1.1 * t + ph[k + 1]).sin(),
                (w * 0.9 * t + ph[k + 2]).sin(),
            ) * self.params.tremor_mm;
            let m = self.hand.finger(f);
            let r = ik::solve(
                m,
                &(targets[f] + tremor),
                &self.q_prev[f],
                &Default::default(),
            );
            self.q_prev[f] = r.q;
            out[f] = OperatorSample {
                x_o: m.fk(&r.q),
                valid: true,
                q_o: Some(r.q),
            };
        }
        out
    }
}
