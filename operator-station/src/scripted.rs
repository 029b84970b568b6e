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
//! Geometry (palm frame, mm): the grip's axis starts along y (or turned about the pinch line
//! by the layout's `tilt_deg`); thumb on the −x side and
//! middle on the +x side pinch it across at y = y_pinch; the index touches 20 mm further
//! along the axis, near the top (70° above the equator; 45° in the pivoting task on its
//! own), so that it can both anchor a slide and press the grip into a pivot. While thumb
//! and middle work alone, the index rests forward of the grip and above it. The pivot turns
//! the grip about the pinch axis where the pinch is (after its slide, in the sequence): the
//! thumb and middle stay put while the index presses the grip down.
//!
//! Sight: [`ScriptedOperator::observe`] gives it the object's pose (motion capture), which
//! the index aims at when it joins the grasp; without observations it is open-loop. The lab
//! records trajectories with it watching; the operator station publishes it open-loop
//! ([`ScriptedSource`], `operator-station scripted`).

use dexlink_common::layout::{IndexContact, OperatorLayout};
use dexlink_common::{FingerId, FingerMap, HandModel, Mat3, OperatorSample, Vec3, ik};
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
    /// (b)→(e), the part of the sequence section III-C learns: from a pinch (no in-grasp
    /// rotation), gaiting, sliding and pivoting, continuously.
    Regrasp,
}

impl Task {
    pub fn parse(s: &str) -> Option<Task> {
        Some(match s {
            "in-grasp" => Task::InGrasp,
            "gaiting" => Task::Gaiting,
            "sliding" => Task::Sliding,
            "pivoting" => Task::Pivoting,
            "sequence" => Task::Sequence,
            "regrasp" => Task::Regrasp,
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
            Task::Regrasp => "regrasp",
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

/// Grip radius where the fixture places the fingers before the grasp, mm (the
/// screwdriver's; the operator's own contacts follow the layout's radii).
pub const GRIP_RADIUS: f64 = 15.0;
/// Fingertip contact radius of the default hand, mm.
const TIP: f64 = 10.0;
/// Where the index rests while thumb and middle work alone, relative to the pinch point,
/// mm: extended forward beyond the grip and above it.
const INDEX_REST: [f64; 3] = [65.0, 11.0, 25.0];

/// The scripted operator of one trial.
#[derive(Clone, Debug)]
pub struct ScriptedOperator {
    pub task: Task,
    pub params: OperatorParams,
    pub phases: Vec<Phase>,
    /// Object centre at the start, palm frame, mm.
    pub centre: Vec3,
    /// Where the fingers go on the object (the object description's `[operator]` table).
    /// The default, the bundled objects' layout: the pinch at y = 0 slides away from the
    /// index, which presses the grip's side 20 mm along it and 70 deg above the equator
    /// (45 deg in the pivoting task on its own), near the top, so that the
    /// thumb-middle-to-index distance (the sliding metric) is mostly along the grip and the
    /// index can press the grip into a pivot.
    pub layout: OperatorLayout,
    hand: HandModel,
    q_prev: FingerMap<[f64; 3]>,
    /// What the operator sees of the object (see [`ScriptedOperator::observe`]).
    seen: Option<Seen>,
    /// The index contact as seen when the index engaged: (contact point, inward normal,
    /// intended rotation then).
    index_latch: Option<(Vec3, Vec3, Mat3)>,
}

/// The object pose as the operator sees it, low-passed: centre (palm frame, mm) and rotation
/// since the start.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Seen {
    centre: Vec3,
    rotation: Mat3,
}

/// The index's approach: this far off the contact, mm, reached at this fraction of the
/// gaiting motion.
const INDEX_HOVER_MM: f64 = 12.0;
const HOVER_AT: f64 = 0.6;

/// Time constant of the operator's visual tracking of the object, s.
const SEEN_TAU_S: f64 = 0.15;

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
            Task::Regrasp => &[Task::Gaiting, Task::Sliding, Task::Pivoting],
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
            layout: OperatorLayout::default(),
            q_prev: FingerMap::splat(n, [0.0; 3]),
            hand,
            seen: None,
            index_latch: None,
        };
        for f in FingerId::all(n) {
            op.q_prev[f] = op.hand.finger(f).mid_range();
        }
        op
    }

    /// The same operator on an object held by `layout`.
    pub fn with_layout(mut self, layout: OperatorLayout) -> ScriptedOperator {
        self.layout = layout;
        self
    }

    /// Visual feedback: the operator sees the object at `centre` (palm frame, mm), turned by
    /// `rotation` since the start, every `dt` seconds. The paper's operator watched the robot
    /// hand; without haptic feedback, sight is what tells them where to put the index when
    /// it joins the grasp: a pinch that turns the grip also rolls it (the contacts move at
    /// the fingertip speed on a smaller radius, so the grip turns about 1.4× the fingertip
    /// line), and an index aimed at the intended pose alone would land beside the grip.
    /// Only the index's approach uses it, up to the hover point off the contact; the thumb
    /// and middle move as intended, and from its hover point in the index moves with the
    /// intended motion too. Without observations the operator is open-loop (the intended
    /// pose is taken as seen).
    pub fn observe(&mut self, centre: Vec3, rotation: Mat3, dt: f64) {
        let a = dt / (SEEN_TAU_S + dt);
        self.seen = Some(match self.seen {
            None => Seen { centre, rotation },
            Some(s) => {
                let c = s.centre + (centre - s.centre) * a;
                let q0 = nalgebra::UnitQuaternion::from_rotation_matrix(
                    &Rotation3::from_matrix_unchecked(s.rotation),
                );
                let q1 = nalgebra::UnitQuaternion::from_rotation_matrix(
                    &Rotation3::from_matrix_unchecked(rotation),
                );
                let q = q0.try_slerp(&q1, a, 1e-9).unwrap_or(q1);
                Seen {
                    centre: c,
                    rotation: *q.to_rotation_matrix().matrix(),
                }
            }
        });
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
                Task::Gaiting | Task::Sequence | Task::Regrasp => push,
            };
            let a = mj((t - ph.start) / (0.5 * (ph.motion_end - ph.start)));
            push += a * (target - push);
        }
        push
    }

    /// Push of the index in a tripod start (mm; negative: off the surface): it closes in to
    /// the surface with the pinch, then presses in (a finger slows down to touch; one that
    /// arrived fast would already be deep when it touched, and footnote 2's `x_p = x_r`
    /// keeps that depth out of its command for the rest of the grasp).
    /// In the sliding task the index only holds the grip while the pinch slides, and closes
    /// in and presses in one motion.
    fn index_push(&self, t: f64) -> f64 {
        if self.task == Task::Pivoting {
            -12.0 * (1.0 - mj(t / 0.6)) + self.params.push_index * mj((t - 0.6) / 0.4)
        } else {
            let a = mj(t / 0.6);
            -12.0 * (1.0 - a) + self.params.push_index * a
        }
    }

    /// Intended fingertip targets (palm frame) at time t, before tremor.
    pub fn targets(&mut self, t: f64) -> FingerMap<Vec3> {
        let it = self.intent(t);
        let n = self.hand.n_fingers();
        let lay = self.layout;
        let sgn = if lay.slide_toward_index { 1.0 } else { -1.0 };
        // the grip's frame at the start: along palm y, turned about the pinch line by the
        // layout's tilt
        let tilt: Mat3 =
            *Rotation3::from_axis_angle(&Vec3::x_axis(), -lay.tilt_deg.to_radians()).matrix();
        let pinch = Vec3::new(self.centre.x, lay.pinch_y_mm, self.centre.z);
        // intended object rotation about the pinch point: yaw about world z, then pivot about
        // the (yawed) pinch axis x (the tilt is about the same axis)
        let yaw: Mat3 = *Rotation3::from_axis_angle(&Vec3::z_axis(), it.yaw).matrix();
        let r: Mat3 = yaw * *Rotation3::from_axis_angle(&Vec3::x_axis(), -it.pivot).matrix() * tilt;
        // the pivot turns the grip about the pinch axis where the pinch is, after its slide
        let slid = Vec3::new(0.0, sgn * it.slide, 0.0);
        let about = |c: Vec3| -> Vec3 { yaw * tilt * slid + r * (c - slid) };
        let approach = mj(t / 0.6);
        let d = lay.pinch_radius_mm + TIP;
        let d_index = lay.index_radius_mm + TIP;
        let mut out = FingerMap::splat(n, Vec3::zeros());
        for f in FingerId::all(n) {
            // contact point (sphere centre on the surface) and inward normal, object frame
            // relative to the pinch point
            let (c, inward) = match f.index() {
                0 => (Vec3::new(-d, sgn * it.slide, 0.0), Vec3::x()),
                2 => (Vec3::new(d, sgn * it.slide, 0.0), -Vec3::x()),
                1 => {
                    let el = if self.task == Task::Pivoting {
                        lay.index_elevation_pivoting_deg
                    } else {
                        lay.index_elevation_deg
                    }
                    .to_radians();
                    let u = Vec3::new(el.cos(), 0.0, el.sin());
                    let along = Vec3::new(0.0, lay.index_along_mm, 0.0);
                    match lay.index_contact {
                        IndexContact::Side => (u * d_index + along, -u),
                        IndexContact::EndFace => (
                            u * lay.index_height_mm + along + Vec3::y() * TIP,
                            -Vec3::y(),
                        ),
                    }
                }
                _ => (Vec3::new(d, -20.0 * f.index() as f64, 0.0), -Vec3::x()),
            };
            let push = match f.index() {
                0 | 2 => -6.0 * (1.0 - approach) + approach * self.push(f, t),
                1 => self.index_push(t),
                _ => -15.0,
            };
            // a finger that is not engaged rests off the object, not moving with it
            out[f] = if f.index() > 2 {
                pinch + c + inward * push
            } else if f == FingerId::INDEX && !self.index_from_start() {
                // off the object, the index is held clear of the grip: lifted out and
                // forward, away from where the in-grasp rotation swings the grip, with its
                // proximal phalanx clear of the grip's top
                let e = it.index_engaged;
                let rest = pinch + Vec3::from(INDEX_REST);
                let push = self.params.push_index;
                // the approach: from the rest to a point off the contact (out along its
                // normal and forward, away from the palm), then in to the contact (a finger
                // swept straight in would hit the grip on its way)
                let hover = |p: Vec3, nrm: Vec3| -> Vec3 {
                    let out = (-nrm + Vec3::x()).try_normalize(1e-9).unwrap_or(-nrm);
                    let h = p + out * INDEX_HOVER_MM;
                    if e < HOVER_AT {
                        let a = e / HOVER_AT;
                        rest * (1.0 - a) + h * a
                    } else {
                        let a = (e - HOVER_AT) / (1.0 - HOVER_AT);
                        h * (1.0 - a) + (p + nrm * push) * a
                    }
                };
                match self.index_latch {
                    // going in, or engaged: the contact it chose from the hover point, moved
                    // by the intended motion since
                    Some((p, nrm, r_latch)) => {
                        let m = r * r_latch.transpose();
                        let centre = pinch + yaw * tilt * slid;
                        centre + m * (hover(p, nrm) - centre)
                    }
                    None => {
                        // approaching: the contact on the object where it is seen
                        let (p, nrm) = match self.seen {
                            Some(sn) => (
                                sn.centre + sn.rotation * (pinch + tilt * c - self.centre),
                                sn.rotation * tilt * inward,
                            ),
                            None => (pinch + r * c, r * inward),
                        };
                        // from the hover point in, the finger goes where it aimed: it no
                        // longer chases the object it sees (a grip it knocks while going in
                        // would otherwise pull the target along, and the index after it)
                        if e >= HOVER_AT {
                            self.index_latch = Some((p, nrm, r));
                        }
                        hover(p, nrm)
                    }
                }
            } else {
                pinch + about(c + inward * push)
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

/// The scripted operator as a glove source for the operator station: its frames at 100 Hz,
/// open-loop (the station does not see the object; the lab's recordings are made with the
/// operator watching it, see [`ScriptedOperator::observe`]).
#[derive(Debug)]
pub struct ScriptedSource {
    op: ScriptedOperator,
    k: u64,
}

/// Glove frame period of the scripted operator, s.
pub const SCRIPTED_FRAME_S: f64 = 0.01;

impl ScriptedSource {
    /// `task` with trial seed `seed`, for an object whose centre starts at `centre` (palm
    /// frame, mm), on the operator hand `hand`.
    pub fn new(task: Task, seed: u64, centre: Vec3, hand: HandModel) -> ScriptedSource {
        ScriptedSource {
            op: ScriptedOperator::new(task, seed, centre, hand),
            k: 0,
        }
    }

    /// Length of the stream, s.
    pub fn duration_s(&self) -> f64 {
        self.op.duration()
    }
}

impl crate::source::GloveSource for ScriptedSource {
    fn next_frame(&mut self) -> Option<crate::source::GloveFrame> {
        let t = self.k as f64 * SCRIPTED_FRAME_S;
        if t > self.op.duration() + 1e-9 {
            return None;
        }
        self.k += 1;
        let s = self.op.sample(t);
        let mut f = crate::source::GloveFrame {
            t_s: t,
            n: s.len().min(dexlink_common::MAX_FINGERS),
            pos: [Vec3::zeros(); dexlink_common::MAX_FINGERS],
            valid: [false; dexlink_common::MAX_FINGERS],
        };
        for i in 0..f.n {
            f.pos[i] = s.as_slice()[i].x_o;
            f.valid[i] = s.as_slice()[i].valid;
        }
        Some(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::source::GloveSource;

    #[test]
    fn scripted_source_streams_the_operator_at_100_hz() {
        let centre = Vec3::new(10.0, 0.0, -55.0);
        let mut src = ScriptedSource::new(Task::InGrasp, 2, centre, HandModel::default_hand());
        let mut op = ScriptedOperator::new(Task::InGrasp, 2, centre, HandModel::default_hand());
        let mut n = 0usize;
        let mut last_t = -1.0;
        while let Some(f) = src.next_frame() {
            assert!(
                (f.t_s - n as f64 * 0.01).abs() < 1e-9,
                "frame {n} at {}",
                f.t_s
            );
            assert!(f.t_s > last_t);
            last_t = f.t_s;
            // the same frames as the operator itself
            let s = op.sample(f.t_s);
            for i in 0..3 {
                assert_eq!(f.pos[i], s.as_slice()[i].x_o);
                assert!(f.valid[i]);
            }
            n += 1;
        }
        assert_eq!(n, (op.duration() / 0.01).floor() as usize + 1);
        assert!(src.next_frame().is_none(), "the stream ends");
    }

    #[test]
    fn the_pivot_turns_about_the_pinch_where_it_slid_to() {
        let centre = Vec3::new(10.0, 0.0, -55.0);
        let mut op = ScriptedOperator::new(Task::Sequence, 3, centre, HandModel::default_hand());
        let pivot = *op.phases.iter().find(|p| p.task == Task::Pivoting).unwrap();
        let before = op.targets(pivot.start);
        let after = op.targets(pivot.motion_end);
        // the pinch slid first: it is not where it started
        let slide = *op.phases.iter().find(|p| p.task == Task::Sliding).unwrap();
        let unslid = op.targets(slide.start);
        let moved = (before[FingerId::THUMB] - unslid[FingerId::THUMB]).norm();
        assert!(moved > 10.0, "the thumb slid {moved} mm");
        // thumb and middle are on the pivot axis: the pivot does not lift them (it lifted
        // them by 10 mm when it turned about the pinch's position before the slide)
        for f in [FingerId::THUMB, FingerId::MIDDLE] {
            let dz = after[f].z - before[f].z;
            assert!(dz.abs() < 1e-6, "{f:?} moved {dz} mm in z");
        }
        // the index presses the grip down
        let down = before[FingerId::INDEX].z - after[FingerId::INDEX].z;
        assert!(down > 10.0, "index went down {down} mm");
    }

    #[test]
    fn a_tilted_grip_turns_the_targets_about_the_pinch_line_and_the_slide_along_it() {
        let centre = Vec3::new(10.0, 0.0, -55.0);
        let hand = HandModel::default_hand();
        let level = ScriptedOperator::new(Task::Sliding, 5, centre, hand.clone());
        let tilted =
            ScriptedOperator::new(Task::Sliding, 5, centre, hand).with_layout(OperatorLayout {
                tilt_deg: 30.0,
                ..Default::default()
            });
        let slide = level.phases[0];
        let tilt = Rotation3::from_axis_angle(&Vec3::x_axis(), -30f64.to_radians());
        for t in [slide.start, slide.motion_end] {
            let (a, b) = (level.clone().targets(t), tilted.clone().targets(t));
            for f in [FingerId::THUMB, FingerId::INDEX, FingerId::MIDDLE] {
                // the tilted target is the level one turned about the pinch line
                let want = centre + tilt * (a[f] - centre);
                assert!(
                    (b[f] - want).norm() < 1e-9,
                    "{f:?} at {t}: {} vs {want}",
                    b[f]
                );
            }
        }
        // the thumb slides along the tilted axis, away from the index and up toward the palm
        let (t0, t1) = (
            tilted.clone().targets(slide.start)[FingerId::THUMB],
            tilted.clone().targets(slide.motion_end)[FingerId::THUMB],
        );
        let d = t1 - t0;
        assert!(d.y < -10.0 && d.z > 5.0, "the thumb slid by {d}");
        assert!((d.z / -d.y - 30f64.to_radians().tan()).abs() < 1e-6, "{d}");
    }

    #[test]
    fn the_pinch_closes_on_the_layouts_radius() {
        let centre = Vec3::new(10.0, 0.0, -55.0);
        let hand = HandModel::default_hand();
        let t = TASK_START_S;
        let at = |r: f64| {
            ScriptedOperator::new(Task::InGrasp, 5, centre, hand.clone())
                .with_layout(OperatorLayout {
                    pinch_radius_mm: r,
                    ..Default::default()
                })
                .targets(t)
        };
        let (narrow, wide) = (at(12.0), at(18.0));
        // 6 mm more radius: each of the pinching fingers 6 mm further out, along x
        let dth = wide[FingerId::THUMB] - narrow[FingerId::THUMB];
        let dmi = wide[FingerId::MIDDLE] - narrow[FingerId::MIDDLE];
        assert!((dth - Vec3::new(-6.0, 0.0, 0.0)).norm() < 1e-9, "{dth}");
        assert!((dmi - Vec3::new(6.0, 0.0, 0.0)).norm() < 1e-9, "{dmi}");
    }

    #[test]
    fn the_layout_places_the_pinch_and_an_end_face_index() {
        let centre = Vec3::new(10.0, -25.0, -55.0);
        let layout = OperatorLayout {
            pinch_y_mm: -15.0,
            slide_toward_index: true,
            index_contact: IndexContact::EndFace,
            index_along_mm: 20.0,
            index_elevation_deg: 80.0,
            index_height_mm: -5.0,
            ..Default::default()
        };
        let hand = HandModel::default_hand();
        let mut op = ScriptedOperator::new(Task::Sliding, 2, centre, hand).with_layout(layout);
        let ph = op.phases[0];
        let (slide, push) = (op.params.slide_mm, op.params.push_index);
        let start = op.targets(ph.start);
        let end = op.targets(ph.end);
        // the pinch starts at its y and slides toward the index by the operator's slide
        for f in [FingerId::THUMB, FingerId::MIDDLE] {
            assert!((start[f].y - -15.0).abs() < 1e-9, "{f:?} at {}", start[f].y);
            assert!((end[f].y - (-15.0 + slide)).abs() < 1e-9);
        }
        // the index presses the face 20 mm beyond the pinch, 5 mm below the axis toward
        // 80 deg, along -y by its push: its sphere centre one contact radius off the face
        let el = 80f64.to_radians();
        let expect = Vec3::new(
            centre.x - 5.0 * el.cos(),
            -15.0 + 20.0 + TIP - push,
            centre.z - 5.0 * el.sin(),
        );
        for t in [ph.start, ph.end] {
            let i = op.targets(t)[FingerId::INDEX];
            assert!(
                (i - expect).norm() < 1e-9,
                "index at {i:?}, expected {expect:?}"
            );
        }
        // the default layout: the pinch at y = 0 slides away from the index on the side
        let mut side = ScriptedOperator::new(Task::Sliding, 2, centre, HandModel::default_hand());
        let (s0, s1) = (side.targets(ph.start), side.targets(ph.end));
        assert!(s0[FingerId::THUMB].y.abs() < 1e-9);
        assert!((s1[FingerId::THUMB].y + slide).abs() < 1e-9);
        assert!(
            s0[FingerId::INDEX].z > centre.z + 15.0,
            "the index is on the top side"
        );
    }

    #[test]
    fn from_the_hover_point_the_index_no_longer_chases_the_object() {
        let centre = Vec3::new(10.0, 0.0, -55.0);
        let mut op = ScriptedOperator::new(Task::Gaiting, 1, centre, HandModel::default_hand());
        let ph = op.phases[0];
        // the time the index reaches its hover point (the gaiting progress is min-jerk)
        let mut t_hover = ph.start;
        while op.intent(t_hover).index_engaged < HOVER_AT {
            t_hover += 0.001;
        }
        // watched still until then: the index aims at the object where it is
        for _ in 0..100 {
            op.observe(centre, Mat3::identity(), 0.01);
        }
        let still = op.targets(t_hover);
        // then the grip is knocked 8 mm along x, and seen there
        let mut sees_still = op.clone();
        for _ in 0..100 {
            op.observe(centre + Vec3::new(8.0, 0.0, 0.0), Mat3::identity(), 0.01);
        }
        let t_in = 0.5 * (t_hover + ph.motion_end);
        let a = op.targets(t_in)[FingerId::INDEX];
        let b = sees_still.targets(t_in)[FingerId::INDEX];
        assert!(
            (a - b).norm() < 1e-9,
            "going in, it moved with the object: {a:?} vs {b:?}"
        );
        // and it is going in: between its hover point and the contact
        assert!((a - still[FingerId::INDEX]).norm() > 1.0);
    }

    #[test]
    fn the_index_aims_at_the_object_where_it_is_seen() {
        let centre = Vec3::new(10.0, 0.0, -55.0);
        let hand = HandModel::default_hand();
        let mut blind = ScriptedOperator::new(Task::Gaiting, 1, centre, hand.clone());
        let mut sees = ScriptedOperator::new(Task::Gaiting, 1, centre, hand);
        // the grip is seen 6 mm further along +x and turned 10 deg about z
        let shift = Vec3::new(6.0, 0.0, 0.0);
        let turn = *Rotation3::from_axis_angle(&Vec3::z_axis(), -0.17).matrix();
        for _ in 0..200 {
            sees.observe(centre + shift, turn, 0.01);
        }
        let end = sees.phases[0].motion_end;
        let a = blind.targets(end)[FingerId::INDEX];
        let b = sees.targets(end)[FingerId::INDEX];
        // where the blind operator aims, moved with the object as seen
        let expected = centre + shift + turn * (a - centre);
        assert!(
            (b - expected).norm() < 1e-6,
            "seen target {b:?}, expected {expected:?}"
        );
        assert!((b - a).norm() > 5.0);
        // after the index engaged, it follows the intended motion, not what is seen
        sees.observe(centre, Mat3::identity(), 0.01);
        let later = sees.targets(end + 0.5)[FingerId::INDEX];
        assert!((later - b).norm() < 1e-6, "latched: {later:?} vs {b:?}");
        // thumb and middle do not depend on what is seen
        assert_eq!(
            blind.targets(1.0)[FingerId::THUMB],
            sees.targets(1.0)[FingerId::THUMB]
        );
    }
}
